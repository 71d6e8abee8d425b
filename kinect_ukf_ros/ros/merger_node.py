"""merger_node: pairs the two chains' results of each frame and publishes the merged skeleton.

Topics
  sub  kinect_ukf/lower/state, kinect_ukf/upper/state   sensor_msgs/JointState (conversions layout)
  sub  kinect_ukf/lower/status, kinect_ukf/upper/status diagnostic_msgs/DiagnosticStatus
  pub  kinect_ukf/joint_states   sensor_msgs/JointState: name = DOFs (both chains, lower first),
                                 position = angle (rad), velocity = angular velocity (rad/s)
  pub  kinect_ukf/skeleton       visualization_msgs/MarkerArray of the merged joint positions
                                 (id = joint index, body index 0; conversions convention), built
                                 and published only while someone subscribes (RViz): it is the
                                 costliest message of a frame
  pub  kinect_ukf/link_lengths   sensor_msgs/JointState: name = link, position = length (m); built
                                 and published only while someone subscribes
  pub  kinect_ukf/joint_states_sd  sensor_msgs/JointState: joint_states' names, position = angle SD
                                 (rad), velocity = angular-velocity SD (rad/s), from the filters' covariance;
                                 built and published only while someone subscribes
  pub  kinect_ukf/person         std_msgs/String JSON, latched: {"tracking_id", "since_stamp_ns",
                                 "changes"} each time the followed person changes
  pub  /humans/bodies/<id>/joint_states, /humans/bodies/tracked, TF body_<id>   with ``rep155``: the
                                 followed person as a REP-155 body (ros/rep155.py)
  pub  /diagnostics              diagnostic_msgs/DiagnosticArray every ``diagnostics_period_s``
  pub  kinect_ukf/fitness        std_msgs/String, JSON, latched: the fitness test's live score after every
                                 merged frame while someone subscribes (kinect_ukf_ros.fitness; layout in
                                 docs/fitness.md); frames are scored all the same, and a subscriber that
                                 appears gets the latest score within FLUSH_PERIOD_S
  srv  ~/reset                   std_srvs/Trigger: restart the fitness scorer (a new test)
  param exercise                 fitness test scored (2MS, 30SCS, 8FUAG, US; '' = the lower filter's
                                 profile); a change restarts the scorer
Every output carries the capture stamp of its input frame. The results of one frame are
paired by stamp and merged by core.merge.merge_step (the roots averaged), as the offline
core.pipeline.assemble does. A frame one chain has not delivered within
``chain_timeout_s`` is published with the other chain's part only (merge_step(x, None)),
and while one chain is silent and the other is not, diagnostics report it as ERROR.
Nothing non-finite is published: such a frame is skipped and counted.
Per chain, /diagnostics also carries the chain filter's counters (one key per field of
core.counters.ChainCounters, as of its last result), the filter's drops by reason (``filter_frames_dropped_*``,
``filter_markers_dropped_*``) and the merger's own (``merger_dropped_queue_overflow``: state
messages lost on the way, from DDS sequence gaps, and once the filter's status says the driver finished, the
ones after the last taken, also alone as ``merger_queue_overflow_at_end``; ``merger_dropped_late``: results whose frame
had gone out without them; ``merger_dropped_non_finite``); a chain whose drops grew since the
last report is WARN, naming the reasons. ``max_pending_frames`` bounds the frames waiting for
their other chain. The driver's status (kinect/driver_status) is carried as ``<merger>: driver``.
"""

from __future__ import annotations

import json
import sys
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..core.chains import CHAIN_NAMES, get_chain
from ..core.counters import ChainCounters
from ..core.merge import merge_step
from ..core.skeleton import JOINT_INDEX
from ..fitness import EXERCISES as FITNESS_EXERCISES
from ..fitness import make_scorer, sample_from_merged
from . import cdr, drops, graph
from . import conversions as conv
from . import param_checks as pc
from .node_util import (
    FRAME_QOS,
    LATCHED_QOS,
    SERVICE_QOS,
    STATE_QOS,
    declare,
    declare_drop_log_period,
    refusal,
    run,
    with_message_info,
)
from .rep155 import Rep155Output

#: Live fitness score (std_msgs/String holding JSON; docs/fitness.md).
FITNESS_TOPIC = "kinect_ukf/fitness"
#: Longest period (s) of the timer that sends out frames whose other chain fell silent (it runs at a
#: quarter of ``chain_timeout_s`` when that is shorter) and the latest fitness score to a new subscriber.
FLUSH_PERIOD_S = 0.25


class _ChainIn:
    """What the merger knows about one chain's input."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.chain = get_chain(name)
        self.last_arrival: float | None = None  # monotonic s
        self.count = 0
        self.window = deque()  # (arrival monotonic s, latency s, nis or None)
        self.last = None  # last StepResult
        self.status: dict[str, str] = {}
        self.seq = drops.SequenceGaps()  # messages of this chain lost on the way (queue overflow)
        self.late = 0  # results whose frame had already gone out without them
        self.non_finite = 0  # results holding NaN/inf (not from our filter_node): ignored
        self.reported_drops = 0  # drops counted up to the last diagnostics (WARN when it grows)

    def lost_at_end(self) -> int:
        """State messages the filter published after the last one taken here that never came: its
        ``results_out`` (one state message each) minus the last sequence number taken, once its status says the
        driver finished (before that more are on their way, and a gap before a later one counts them); 0 before
        anything was taken. Recomputed at each status, so a state still on its way is counted once, where it
        ends."""
        out = self.status.get("results_out", "")
        if self.status.get("driver_finished") != "true" or self.seq.last is None or not out.isdigit():
            return 0
        return max(0, int(out) - self.seq.last)

    def drops(self) -> dict[str, int]:
        """Frames this chain dropped or lost, by reason: the filter's own (its status) and the merger's."""
        out = {
            k[len("frames_dropped_") :]: int(v)
            for k, v in self.status.items()
            if k.startswith("frames_dropped_") and v.lstrip("-").isdigit()
        }
        out["merger_queue_overflow"] = self.seq.lost + self.lost_at_end()
        out["merger_late"] = self.late
        out["merger_non_finite"] = self.non_finite
        return out


class MergerNode(Node):
    def destroy_node(self) -> None:
        # One line for whoever started the graph (kinect-ukf launch, the demo): plain stderr, as
        # rclpy logging may already be shut down by Ctrl-C.
        print(_summary(self), file=sys.stderr, flush=True)
        super().destroy_node()

    def __init__(self, **kwargs) -> None:
        super().__init__("kinect_ukf_merger", **kwargs)
        self.done = False
        self.exit_code = 0
        declare(
            self,
            "chain_timeout_s",
            1.0,
            "A chain silent this long (s) is reported as ERROR and frames are published without it.",
            pc.number(0.05, 3600.0),
        )
        declare(
            self,
            "startup_timeout_s",
            5.0,
            "Like chain_timeout_s, for a chain not heard from yet (its first results come as one "
            "calibration burst, which a loaded machine may delay).",
            pc.number(0.05, 3600.0),
        )
        declare(
            self, "diagnostics_period_s", 1.0, "Period (s) of /diagnostics.", pc.number(0.01, 3600.0), read_only=True
        )
        declare(
            self,
            "frame_id",
            conv.DEFAULT_FRAME_ID,
            "frame_id of kinect_ukf/skeleton when the chains' messages carry none.",
            pc.TEXT,
        )
        declare(
            self,
            "max_pending_frames",
            1000,
            "Frames waiting for their other chain are capped at this many: beyond it the oldest go out "
            "with the chain they have (bounded memory whatever the input).",
            pc.integer(1, 1_000_000),
            read_only=True,
        )
        declare_drop_log_period(self)
        declare(
            self,
            "min_rate_hz",
            5.0,
            "/diagnostics '<node>: <chain> chain' is WARN below this rate of results (per s); 0: no check.",
            pc.number(0.0, 1000.0),
        )
        declare(
            self,
            "max_latency_s",
            0.5,
            "/diagnostics '<node>: <chain> chain' is WARN when the latency from capture stamp to arrival of "
            "its newest result exceeds this (s; a calibration burst's older results do not count).",
            pc.number(0.001, 3600.0),
        )
        rep155 = declare(
            self,
            "rep155",
            False,
            "Also publish the followed person as a REP-155 (ROS4HRI) body: /humans/bodies/<id>/"
            "joint_states, /humans/bodies/tracked where hri_msgs is installed, body_<id> TF frames "
            "where tf2_ros is (ros/rep155.py).",
            pc.FLAG,
            read_only=True,
        )
        self._drops = drops.DropLog(float(self.get_parameter("drop_log_period_s").value))
        self.inputs = {c: _ChainIn(c) for c in CHAIN_NAMES}
        self.pending: dict[int, dict] = {}  # stamp ns -> {"arrival": s, "stamp": Time, "frame_id": str, chain: result}
        self.out = {
            "merged": 0,
            "partial": 0,
            "non_finite_skipped": 0,
            "late_dropped": 0,
            "pending_overflow": 0,
            "lower_only": 0,
            "upper_only": 0,
            "skeleton_published": 0,
        }
        self.last_out_ns = -1
        self._name_runs: dict[tuple, bytes] = {}  # DOF names -> their serialized joint_states name field
        self.time_jumps_back = 0
        self.timeline_jumps = 0  # the highest time_jumps_back a chain's state message carried
        self.person_id: int | None = None  # tracking id of the person in the last frame sent out
        self.person_changes = 0
        self.first_arrival: float | None = None
        self.pub_joint_states = self.create_publisher(JointState, graph.JOINT_STATES_TOPIC, FRAME_QOS)
        self.pub_skeleton = self.create_publisher(MarkerArray, graph.SKELETON_TOPIC, FRAME_QOS)
        self.pub_lengths = self.create_publisher(JointState, graph.LINK_LENGTHS_TOPIC, FRAME_QOS)
        self.pub_sd = self.create_publisher(JointState, graph.JOINT_STATES_SD_TOPIC, FRAME_QOS)
        self.pub_person = self.create_publisher(String, graph.PERSON_TOPIC, LATCHED_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, graph.DIAGNOSTICS_TOPIC, 10)
        self.rep155 = Rep155Output(self, FRAME_QOS) if rep155 else None
        for c in CHAIN_NAMES:
            # Taken serialized and read from the bytes (conv.state_from_serialized): the names repeat in every
            # message and are parsed once, where rclpy would build a hundred strings and the message each time.
            self.create_subscription(
                JointState,
                graph.CHAIN_STATE_TOPIC.format(chain=c),
                with_message_info(lambda msg, info, c=c: self._on_state(c, msg, info)),
                STATE_QOS,
                raw=True,
            )
            self.create_subscription(
                DiagnosticStatus,
                graph.CHAIN_STATUS_TOPIC.format(chain=c),
                lambda msg, c=c: self._on_status(c, msg),
                LATCHED_QOS,
            )
        self.driver_status: DiagnosticStatus | None = None
        self.create_subscription(
            DiagnosticStatus, graph.DRIVER_STATUS_TOPIC, lambda msg: setattr(self, "driver_status", msg), LATCHED_QOS
        )
        flush_period = min(FLUSH_PERIOD_S, float(self.get_parameter("chain_timeout_s").value) / 4)
        self.create_timer(flush_period, self._on_flush_timer)
        self.create_timer(self.get_parameter("diagnostics_period_s").value, self._publish_diagnostics)
        self._init_fitness()

    # -- fitness score -------------------------------------------------------------------
    def _init_fitness(self) -> None:
        declare(
            self,
            "exercise",
            "",
            "Fitness test scored on kinect_ukf/fitness: 2MS, 30SCS, 8FUAG or US; empty: the lower-body "
            "filter's profile as its status reports it. A change restarts the scorer.",
        )
        self.fitness = None  # (exercise, FitnessScorer)
        self._fitness_unsent = None  # (stamp, frame_time_s) of the last frame scored while nobody subscribed
        self.pub_fitness = self.create_publisher(String, FITNESS_TOPIC, LATCHED_QOS)
        self.create_service(Trigger, "~/reset", self._on_fitness_reset, qos_profile=SERVICE_QOS)
        # Registered after declaring: declare_parameter runs these callbacks too.
        self.add_on_set_parameters_callback(self._validate_fitness)
        self.add_post_set_parameters_callback(self._apply_fitness)

    def _validate_fitness(self, params) -> SetParametersResult:
        reason = refusal(self, params)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        for p in params:
            if p.name == "exercise" and p.value not in ("", *FITNESS_EXERCISES):
                return SetParametersResult(
                    successful=False,
                    reason=(
                        f"exercise {p.value!r}: expected one of {', '.join(FITNESS_EXERCISES)} "
                        "or '' (follow the filter)"
                    ),
                )
        return SetParametersResult(successful=True)

    def _apply_fitness(self, params) -> None:
        if any(p.name == "exercise" for p in params):
            self._restart_fitness(self._fitness_exercise(None))

    def _fitness_exercise(self, merged) -> str:
        ex = self.get_parameter("exercise").value
        if ex:
            return ex
        if merged is not None and "lower" in merged.results:
            return merged.results["lower"].profile
        return self.inputs["lower"].status.get("profile", "")

    def _restart_fitness(self, exercise: str, stamp=None) -> None:
        """A fresh scorer for ``exercise`` (none if it is not a fitness test); its empty score goes out."""
        self.fitness = (exercise, make_scorer(exercise)) if exercise in FITNESS_EXERCISES else None
        if self.fitness is not None:
            self._publish_fitness(stamp)

    def _on_fitness_reset(self, request, response):
        self._restart_fitness(self._fitness_exercise(None))
        response.success = True
        response.message = f"fitness scorer restarted ({self.fitness[0] if self.fitness else 'no fitness test'})"
        return response

    def _score_frame(self, merged, stamp) -> None:
        exercise = self._fitness_exercise(merged)
        if self.fitness is None or self.fitness[0] != exercise:
            self._restart_fitness(exercise, stamp)
        if self.fitness is None:
            return
        self.fitness[1].push(sample_from_merged(merged))
        if self.pub_fitness.get_subscription_count() > 0:
            self._publish_fitness(stamp, merged.time_s)
        else:  # building and sending the score costs more than scoring the frame: only for someone
            self._fitness_unsent = (stamp, merged.time_s)

    def _publish_fitness(self, stamp=None, frame_time_s=None) -> None:
        self._fitness_unsent = None
        doc = self.fitness[1].score().to_dict()
        doc["stamp_ns"] = conv.ns_from_time_msg(stamp) if stamp is not None else None
        doc["frame_time_s"] = frame_time_s
        self.pub_fitness.publish(String(data=json.dumps(doc, allow_nan=False)))

    # -- input ---------------------------------------------------------------------------
    def _on_status(self, chain: str, msg: DiagnosticStatus) -> None:
        self.inputs[chain].status = {kv.key: kv.value for kv in msg.values}

    def _drop(self, reason: str, n: int = 1, what: str = "") -> None:
        line = self._drops.add(reason, n, time.monotonic(), what)
        if line:
            self.get_logger().warning(line)

    def _on_state(self, chain: str, msg, info=None) -> None:  # msg: a serialized JointState (or one)
        now = time.monotonic()
        inp = self.inputs[chain]
        lost = inp.seq.update(drops.sequence_number(info))
        self._drop(
            f"{chain}_queue_overflow",
            lost,
            f"kinect_ukf/{chain}/state messages lost before this node took them: it is not keeping up",
        )
        try:
            if isinstance(msg, bytes):
                msg = conv.state_from_serialized(msg)
            result = conv.result_from_state_msg(msg, inp.chain, inp.status.get("profile", ""))
        except (KeyError, IndexError, ValueError, TypeError):
            self.get_logger().warning(
                f"{chain} state message without the expected entries: ignored", throttle_duration_sec=5.0
            )
            return
        if not (np.isfinite(msg.position).all() and np.isfinite(msg.velocity).all()):
            inp.non_finite += 1
            self._drop(f"{chain}_non_finite", 1, "state messages holding NaN/inf")
            return
        stamp_ns = conv.ns_from_time_msg(msg.header.stamp)
        latency = (self.get_clock().now().nanoseconds - stamp_ns) * 1e-9
        inp.last_arrival = now
        if self.first_arrival is None:
            self.first_arrival = now
        inp.count += 1
        inp.last = result
        inp.window.append((now, latency, None if result.predict_only else result.nis))
        axes, person, jumps = conv.state_extras(msg)
        # A filter's input time jumped back (it counts them) and this result is of the new time: the frames
        # waiting are of the old one. The first chain to report a jump starts the new timeline, the other's
        # same jump does not start another; a restarted filter's count starts again at 0, and its calibration
        # burst, late as it is, is no jump.
        if jumps > self.timeline_jumps:
            self.timeline_jumps = jumps
            if stamp_ns <= self.last_out_ns:
                self._new_timeline(chain, stamp_ns)
        if stamp_ns <= self.last_out_ns:  # its frame already went out without it
            self.out["late_dropped"] += 1
            inp.late += 1
            self._drop(
                f"{chain}_late",
                1,
                "results whose frame had gone out without them (a calibration "
                "burst after a restart, or a chain lagging more than chain_timeout_s)",
            )
            return
        entry = self.pending.setdefault(
            stamp_ns, {"arrival": now, "stamp": msg.header.stamp, "frame_id": msg.header.frame_id, "axes": axes}
        )
        entry[chain] = result
        entry[f"{chain}_person"] = person
        if all(c in entry for c in CHAIN_NAMES):
            self._emit_until(stamp_ns)
        elif self._silent(self._other(chain), now):
            self._emit_until(stamp_ns)
        elif len(self.pending) > int(self.get_parameter("max_pending_frames").value):
            oldest = min(self.pending)
            self.out["pending_overflow"] += 1
            self._drop("pending_overflow", 1, "frames sent out with one chain: the other never delivered them")
            self._emit_until(oldest)

    def _new_timeline(self, chain: str, stamp_ns: int) -> None:
        """Time went back (the filters calibrated again on it): what waits goes out, the new time starts."""
        self._emit_until(max(self.pending, default=-1))
        self.time_jumps_back += 1
        self.last_out_ns = -1
        self.get_logger().warning(
            f"{chain} chain: time jumped back to stamp {stamp_ns} ns; a new timeline starts "
            f"(time_jumps_back {self.time_jumps_back})"
        )
        if self.fitness is not None:
            self._restart_fitness(self.fitness[0])

    @staticmethod
    def _other(chain: str) -> str:
        return "upper" if chain == "lower" else "lower"

    def _silent(self, chain: str, now: float) -> bool:
        """No message from ``chain`` for longer than chain_timeout_s (counted, for a chain never
        heard from, since the first message of any chain)."""
        last = self.inputs[chain].last_arrival
        timeout = float(self.get_parameter("chain_timeout_s").value)
        if last is None:  # never heard from: give its first (calibration) burst longer
            last = self.first_arrival
            timeout = max(timeout, float(self.get_parameter("startup_timeout_s").value))
        return last is None or now - last > timeout

    def _on_flush_timer(self) -> None:
        """Frames whose other chain fell silent go out; a new fitness subscriber gets the latest score."""
        self._flush_stale()
        if (
            self._fitness_unsent is not None
            and self.fitness is not None
            and self.pub_fitness.get_subscription_count() > 0
        ):
            self._publish_fitness(*self._fitness_unsent)

    def _flush_stale(self) -> None:
        if not self.pending:
            return
        now = time.monotonic()
        timeout = float(self.get_parameter("chain_timeout_s").value)
        stale = [
            s
            for s, e in self.pending.items()
            if now - e["arrival"] > timeout and all(self._silent(c, now) for c in CHAIN_NAMES if c not in e)
        ]
        if stale:
            self._emit_until(max(stale))

    # -- output --------------------------------------------------------------------------
    def _emit_until(self, stamp_ns: int) -> None:
        """Publish every pending frame up to ``stamp_ns``, in stamp order."""
        for s in sorted(k for k in self.pending if k <= stamp_ns):
            entry = self.pending.pop(s)
            self._publish(s, entry)

    def _publish(self, stamp_ns: int, entry: dict) -> None:
        merged = merge_step(entry.get("lower"), entry.get("upper"))
        values = [merged.angles_rad, merged.velocities_rad_s, merged.lengths_m, merged.positions_m]
        if not all(np.isfinite(v).all() for v in values):
            self.out["non_finite_skipped"] += 1
            return
        stamp = entry["stamp"]
        header = Header(stamp=stamp, frame_id="")
        # joint_states first: it is what the coaching stack waits for; the skeleton markers
        # (the costliest message to build) last.
        names = self._name_runs.get(merged.dof_names)
        if names is None:  # serialized once per set of DOFs (both chains, or one)
            names = self._name_runs[merged.dof_names] = cdr.names_run(merged.dof_names)
        self.pub_joint_states.publish(
            cdr.joint_state_bytes(
                stamp.sec, stamp.nanosec, "", names, merged.angles_rad, merged.velocities_rad_s
            )  # JointState(header=header, name=dof_names, position=angles, velocity=their rates), serialized
        )
        # The other per-frame outputs (volatile: nobody would get a frame sent before subscribing) are built
        # only for someone.
        if self.pub_lengths.get_subscription_count() > 0:
            self.pub_lengths.publish(
                JointState(
                    header=header,
                    name=list(merged.link_names),
                    position=np.asarray(merged.lengths_m, dtype=float).tolist(),
                )
            )
        if self.pub_sd.get_subscription_count() > 0:
            self.pub_sd.publish(_sd_msg(header, merged.dof_names, entry))
        person = entry.get("lower_person") if "lower" in entry else entry.get("upper_person")
        if self.rep155 is not None or self.pub_skeleton.get_subscription_count() > 0:
            frame_id = entry["frame_id"] or self.get_parameter("frame_id").value
            positions = conv.input_axes_from_kinect(merged.positions_m, entry.get("axes", "kinect_v2"))
            built = []

            def markers():  # the frame's skeleton markers, built at most once
                if not built:
                    built.append(
                        conv.markers_from_positions(
                            {JOINT_INDEX[n]: p for n, p in zip(merged.joint_names, positions)}, stamp, frame_id
                        )
                    )
                return built[0]

            if self.rep155 is not None:
                self.rep155.publish(
                    header,
                    frame_id,
                    person,
                    merged.dof_names,
                    merged.angles_rad,
                    merged.velocities_rad_s,
                    dict(zip(merged.joint_names, positions)),
                    markers,
                )
            if self.pub_skeleton.get_subscription_count() > 0:
                self.pub_skeleton.publish(markers())
                self.out["skeleton_published"] += 1
        if person != self.person_id:
            self.person_id = person
            self.person_changes += 1
            self.pub_person.publish(
                String(
                    data=json.dumps({"tracking_id": person, "since_stamp_ns": stamp_ns, "changes": self.person_changes})
                )
            )
        self.last_out_ns = stamp_ns
        self.out["merged" if len(merged.chains) == 2 else "partial"] += 1
        self._score_frame(merged, stamp)
        if len(merged.chains) == 1:
            self.out[f"{merged.chains[0]}_only"] += 1

    # -- diagnostics ---------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        period = max(float(self.get_parameter("diagnostics_period_s").value), 1.0)
        silent = {c: self._silent(c, now) for c in CHAIN_NAMES}
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [self._chain_diagnostics(inp, now, period, silent) for inp in self.inputs.values()]
        arr.status.append(self._output_diagnostics())
        if self.driver_status is not None:  # the driver's own counts (frames published, late)
            drv = self.driver_status
            arr.status.append(
                DiagnosticStatus(
                    name=f"{self.get_name()}: driver",
                    hardware_id=drv.hardware_id,
                    level=drv.level,
                    message=drv.message,
                    values=list(drv.values),
                )
            )
        self.pub_diag.publish(arr)

    def _chain_diagnostics(self, inp: _ChainIn, now: float, period: float, silent: dict) -> DiagnosticStatus:
        """``<node>: <chain> chain``: its results' rate, latency and NIS over the last ``period`` s, its
        counters (core.counters, from its last state message) and its drops by reason."""
        while inp.window and now - inp.window[0][0] > period:
            inp.window.popleft()
        n = len(inp.window)
        lat = np.array([w[1] for w in inp.window]) * 1e3
        nis = [w[2] for w in inp.window if w[2] is not None]
        st = DiagnosticStatus(name=f"{self.get_name()}: {inp.name} chain", hardware_id="kinect_v2")
        st.level, st.message = self._chain_level(inp, n / period, lat, silent)
        values = {
            "profile": inp.status.get("profile", ""),
            "rate_hz": f"{n / period:.2f}",
            "latency_ms_mean": f"{lat.mean():.2f}" if n else "",
            "latency_ms_max": f"{lat.max():.2f}" if n else "",
            "latency_ms_last": f"{lat[-1]:.2f}" if n else "",
            "nis_mean": f"{np.mean(nis):.4g}" if nis else "",
            "nis_dof": str(3 * inp.chain.n_obs),
            "messages": str(inp.count),
            # The chain filter's counters (cumulative since its calibration), as of its last result.
            **{k: str(v) for k, v in (inp.last or ChainCounters()).counts().items()},
            # Frames dropped, by reason: the filter's (filter_frames_dropped_*) and the merger's.
            "merger_dropped_queue_overflow": str(inp.seq.lost + inp.lost_at_end()),
            "merger_queue_overflow_at_end": str(inp.lost_at_end()),
            "merger_dropped_late": str(inp.late),
            "merger_dropped_non_finite": str(inp.non_finite),
        }
        for k, v in inp.status.items():
            if k.startswith(("frames_", "markers_")) or k in ("results_out", "no_participant"):
                values[f"filter_{k}"] = v
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return st

    def _chain_level(self, inp: _ChainIn, rate_hz: float, latency_ms: np.ndarray, silent: dict) -> tuple[int, str]:
        """Level and message of a chain's diagnostics, the first that holds of: silent while the other
        is not (ERROR), silent, calibrating, drops since the last report, rate, latency (WARN), else OK."""
        drops = inp.drops()
        new_drops = sum(drops.values()) - inp.reported_drops
        inp.reported_drops += new_drops
        min_rate = float(self.get_parameter("min_rate_hz").value)
        max_latency_ms = 1e3 * float(self.get_parameter("max_latency_s").value)
        if silent[inp.name] and not silent[self._other(inp.name)]:
            return DiagnosticStatus.ERROR, (
                f"no {inp.name} chain message for more than "
                f"{self.get_parameter('chain_timeout_s').value} s; "
                "publishing the other chain only"
            )
        if silent[inp.name]:
            return DiagnosticStatus.WARN, "no input"
        if inp.status.get("calibrated") == "false":
            return DiagnosticStatus.WARN, "calibrating"
        if new_drops > 0:
            return DiagnosticStatus.WARN, f"{new_drops} frames dropped in the last period: " + ", ".join(
                f"{k} {v}" for k, v in drops.items() if v
            )
        if rate_hz < min_rate:
            return DiagnosticStatus.WARN, f"result rate {rate_hz:.1f} Hz below {min_rate:g} Hz"
        if len(latency_ms) and latency_ms[-1] > max_latency_ms:
            return DiagnosticStatus.WARN, f"latency {latency_ms[-1]:.0f} ms above {max_latency_ms:g} ms"
        return DiagnosticStatus.OK, "ok"

    def _output_diagnostics(self) -> DiagnosticStatus:
        """``<node>: output``: frames sent out (merged, partial, ...), waiting, timelines, the person."""
        out = DiagnosticStatus(
            name=f"{self.get_name()}: output", hardware_id="kinect_v2", level=DiagnosticStatus.OK, message="ok"
        )
        values = {
            **self.out,
            "pending": len(self.pending),
            "time_jumps_back": self.time_jumps_back,
            "person_id": "" if self.person_id is None else self.person_id,
            "person_changes": self.person_changes,
        }
        out.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        return out


def _sd_msg(header, dof_names, entry) -> JointState:
    """kinect_ukf/joint_states_sd: the names of joint_states; position = angle SD (rad), velocity = angular
    velocity SD (rad/s), each DOF from the chain it belongs to (0 where a chain sent none)."""
    sd_angle, sd_vel = {}, {}
    for c in CHAIN_NAMES:
        r = entry.get(c)
        if r is None or r.angle_sd_rad is None:
            continue
        names = get_chain(c).dof_names
        sd_angle.update(zip(names, r.angle_sd_rad))
        sd_vel.update(zip(names, r.velocity_sd_rad_s))
    return JointState(
        header=header,
        name=list(dof_names),
        position=conv.finite_or_zero([sd_angle.get(n, 0.0) for n in dof_names]),
        velocity=conv.finite_or_zero([sd_vel.get(n, 0.0) for n in dof_names]),
    )


def main(args: list[str] | None = None) -> int:
    return run(MergerNode, args)


def _summary(node: MergerNode) -> str:
    o = node.out
    return (
        f"[{node.get_name()}] published {o['merged'] + o['partial']} frames on {graph.JOINT_STATES_TOPIC} "
        f"({o['merged']} with both chains, {o['partial']} with one); "
        f"skipped non-finite {o['non_finite_skipped']}, late {o['late_dropped']}"
    )


if __name__ == "__main__":
    sys.exit(main())
