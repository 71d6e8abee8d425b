"""filter_node: one kinematic chain's UKF over the live skeleton stream.

Run twice: ``lower_body_filter`` (``chain:=lower``) and ``upper_body_filter``
(``chain:=upper``). A thin shell: skeleton frame -> Frame (conversions), main participant
(core.participant.ParticipantTracker), core.chain_filter.ChainFilter, StepResult ->
JointState. The offline path (core.pipeline) calls the same pieces in the same order.

Topics
  sub  kinect/body_points        sensor_msgs/PointCloud2, the compact frame of this package's driver
                                 (``input_format:=points``, the default; io.body_points layout), or
       kinect/bodies             visualization_msgs/MarkerArray (``input_format:=markers``: another
                                 driver, a bag; conversions module docstring). One of the two, so the
                                 driver builds no MarkerArray for the filters.
  pub  kinect_ukf/<chain>/state  sensor_msgs/JointState, one per filtered frame, stamp = the
                                 frame's capture stamp (layout: conversions.state_msg_from_result)
  pub  kinect_ukf/<chain>/status diagnostic_msgs/DiagnosticStatus, latched, every
                                 ``status_period_s`` and at once when the profile changes
  pub  /diagnostics              diagnostic_msgs/DiagnosticArray: ``<node>: input`` (rate, latency)
                                 and ``<node>: filter`` (the status), every ``status_period_s``
Services
  ~/reset                        std_srvs/Trigger: forget the person, calibrate again
Parameters (defaults in config/nodes.yaml; each declared with its range, checked before it applies)
  chain, exercise, profiles_file, input_format, lost_timeout_s, marker_convention, frame_id,
  status_period_s, max_future_stamp_s, time_jump_s, drop_log_period_s, min_rate_hz, max_latency_s, the
  input QoS (qos_overrides./kinect/body_points.subscription.*, or ./kinect/bodies. with markers) and
  the profiles as ``profiles.<token>.*``.
A SetParameters call changing ``exercise`` (or a value of the running profile) is checked
first (unknown exercise / malformed profile: refused with the reason, nothing changes) and
takes effect from the next frame, keeping the filter state (ChainFilter.set_profile).

Drops (each counted in the status by reason, each reason logged once and then at most every
``drop_log_period_s``): whole frames ``frames_dropped_<reason>``: ``stale_stamp`` (up to
``time_jump_s`` before the last frame's), ``duplicate_stamp``, ``outlier_stamp`` (one frame
further than ``time_jump_s`` from a stream that went on without it; stamps.StampScreen),
``future_stamp`` (more than ``max_future_stamp_s`` ahead of this node's clock), ``no_stamp``
(an empty MarkerArray), ``bad_cloud`` (a PointCloud2 without the skeleton layout's fields or with
fewer bytes than its size), ``queue_overflow`` (lost before this node took them: gaps in the DDS
sequence numbers, and once this package's driver reports a replay finished, those it published after the last
one taken: its final count in kinect/driver_status, also shown alone as ``queue_overflow_at_end``); single markers
(points) ``markers_dropped_<reason>``: ``unknown_marker``,
``nan_pose``. Time jumping back by more than ``time_jump_s`` restarts calibration
(``time_jumps_back``). Every frame taken in is accounted for:
``frames_in = results_out + frames_dropped_{stale,duplicate,future,outlier,no}_stamp +
frames_dropped_bad_cloud + frames_before_person + frames_dropped_filter + frames_discarded_reset + frames_pending``.
The status also carries the chain filter's counters (one key per field of core.counters.ChainCounters:
repairs, reinits, divergences, gated_total, swaps_total, ...) and ``input_rate_hz`` (the median interval of the
last 2 s of frames, core.rate); a rate more than 1.5x from the profiles' 30 Hz makes it WARN.
"""

from __future__ import annotations

import sys
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import JointState, PointCloud2
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..config import load_limits, load_profiles
from ..core.chain_filter import ChainFilter
from ..core.chains import CHAIN_NAMES, get_chain
from ..core.errors import ProfileError
from ..core.participant import LOST_AFTER_S, ParticipantTracker
from ..core.profiles import profile_from_dict
from ..core.rate import RATE_WINDOW, input_rate_hz, rate_warning
from ..core.skeleton import N_JOINTS
from . import conversions as conv
from . import drops, graph, stamps
from . import param_checks as pc
from . import profile_params as pp
from .node_util import (
    LATCHED_QOS,
    SENSOR_QOS,
    SERVICE_QOS,
    STATE_QOS,
    StartupError,
    declare,
    declare_drop_log_period,
    refusal,
    run,
    with_message_info,
)

_EDITABLE = ("exercise", "lost_timeout_s", "status_period_s", "frame_id", "marker_convention")
#: Why a whole input frame is not filtered (status key ``frames_dropped_<reason>``).
FRAME_DROP_REASONS = (
    "stale_stamp",
    "duplicate_stamp",
    "future_stamp",
    "outlier_stamp",
    "no_stamp",
    "bad_cloud",
    "queue_overflow",
)
#: Why single markers of a frame are not used (status key ``markers_dropped_<reason>``).
MARKER_DROP_REASONS = ("unknown_marker", "nan_pose")


class FilterNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("chain_filter", **kwargs)
        self.done = False
        self.exit_code = 0
        exercise, profiles_file = self._declare_parameters()
        self._declare_profiles(profiles_file)
        try:
            profile, _ = self._profile_from_params(exercise, {})
        except (ProfileError, ValueError, TypeError, OverflowError) as exc:
            raise StartupError(f"exercise {exercise!r}: {exc}", code=2) from None
        self.filter = ChainFilter(self.chain, profile, limits=load_limits())
        self.tracker = ParticipantTracker(lost_after_s=self.get_parameter("lost_timeout_s").value)
        self._origin_ns: int | None = None
        self._pending: dict[float, object] = {}  # time_s -> input stamp, until its result is out
        self._stamps: deque[float] = deque(maxlen=RATE_WINDOW)  # recent frame times, for the input rate
        self._profile_since_ns = 0
        self._profile_pending_since = True
        # Accounting of every frame taken from the input topic (status): frames_in = results_out +
        # frames_dropped_{stale,duplicate,future,outlier,no}_stamp + frames_dropped_bad_cloud + frames_before_person +
        # frames_dropped_filter + frames_discarded_reset + frames_pending. frames_dropped_queue_overflow never
        # reached the node.
        self._stats = {
            "frames_in": 0,
            "results_out": 0,
            "no_participant": 0,
            "frames_before_person": 0,
            "frames_dropped_filter": 0,
            "frames_discarded_reset": 0,
            "frames_pending": 0,
        }
        self._drops = drops.DropLog(float(self.get_parameter("drop_log_period_s").value))
        self._seq = drops.SequenceGaps()
        self._screen = stamps.StampScreen(float(self.get_parameter("time_jump_s").value))
        self._axes = "kinect_v2"  # the axes of the last input frame (outputs go back into them)
        self._time_jumps = {"back": 0, "forward": 0}
        self._last_jump_log = -1e18
        self._nis_sum, self._nis_n = 0.0, 0
        self._person_id: int | None = None  # tracking id of the followed body in the last frame
        self._person_changes = 0
        self._input_window: deque = deque()  # (arrival monotonic s, stamp-to-arrival latency s)
        self._connect()
        # Registered after declaring: declare_parameter runs these callbacks too.
        self.add_on_set_parameters_callback(self._validate)
        self.add_post_set_parameters_callback(self._apply)
        self._publish_status()
        self.get_logger().info(f"{self.chain.name} chain, exercise {profile.name}")

    def _declare_parameters(self) -> tuple[str, str]:
        """Declare the node's own parameters (each with its range); returns (exercise, profiles_file)."""
        chain_name = declare(
            self,
            "chain",
            "lower",
            "Kinematic chain this node filters: 'lower' or 'upper'.",
            pc.choice(*CHAIN_NAMES),
            read_only=True,
        )
        self.chain = get_chain(chain_name)
        exercise = declare(
            self,
            "exercise",
            "US",
            "Exercise profile (a name under profiles.*: 2MS, 30SCS, 8FUAG, US, or a site's own). "
            "Changing it at run time takes effect on the next frame and keeps the state.",
            pc.TEXT,
        )
        profiles_file = declare(
            self,
            "profiles_file",
            "",
            "Profiles YAML declared as the profiles.* parameters; empty: config/profiles.yaml.",
            pc.TEXT,
            read_only=True,
        )
        declare(
            self,
            "input_format",
            "points",
            "Input: 'points' (sensor_msgs/PointCloud2 on kinect/body_points, the compact frame of this "
            "package's driver) or 'markers' (visualization_msgs/MarkerArray on kinect/bodies: another driver, "
            "a bag).",
            pc.choice(*graph.INPUT_FORMATS),
            read_only=True,
        )
        declare(
            self,
            "lost_timeout_s",
            LOST_AFTER_S,
            "Seconds the followed person may be out of view before the closest body is taken instead "
            "(the filter itself re-initialises after the profile's reinit_after_s).",
            pc.number(0.001, 3600.0),
        )
        declare(
            self,
            "marker_convention",
            "kinect_v2",
            "Joint ids and axes of incoming markers without this package's 'body_<id>' ns: 'kinect_v2' or "
            "'azure_k4abt' (Azure Kinect ROS driver body_tracking_data; outputs go back into its axes).",
            pc.choice(*conv.CONVENTIONS),
        )
        declare(
            self,
            "frame_id",
            conv.DEFAULT_FRAME_ID,
            "frame_id of the published state when the input markers carry none.",
            pc.TEXT,
        )
        declare(
            self,
            "status_period_s",
            1.0,
            "Period (s) of the status message and of /diagnostics.",
            pc.number(0.01, 3600.0),
        )
        declare(
            self,
            "max_future_stamp_s",
            10.0,
            "A frame stamped more than this (s) ahead of the node's clock is dropped (future_stamp); "
            "0 disables the check.",
            pc.number(0.0, 1.0e6),
        )
        declare(
            self,
            "time_jump_s",
            1.0,
            "A stamp further than this (s) from the last frame's is held back one frame: if the stream "
            "goes on from it, time jumped (back: the chain calibrates again, counted as time_jumps_back; "
            "forward: the filter predicts over the gap), else it was one wild stamp (outlier_stamp).",
            pc.number(0.05, 3600.0),
        )
        declare_drop_log_period(self)
        declare(
            self,
            "min_rate_hz",
            5.0,
            "/diagnostics '<node>: input' is WARN below this input rate (frames/s taken); 0: no check.",
            pc.number(0.0, 1000.0),
        )
        declare(
            self,
            "max_latency_s",
            0.5,
            "/diagnostics '<node>: input' is WARN when the median stamp-to-arrival latency exceeds this (s).",
            pc.number(0.001, 3600.0),
        )
        return exercise, profiles_file

    def _declare_profiles(self, profiles_file: str) -> None:
        """Declare every profile value as a ``profiles.<token>.*`` parameter (the shipped or given YAML, plus
        the profile entries only a parameter file holds), each checked first: a bad one stops the node (exit 2)."""
        try:
            defaults = load_profiles(profiles_file or None)
        except ProfileError as exc:
            raise StartupError(str(exc), code=2) from None
        flat = pp.flatten_profiles(defaults)
        # Profile entries given only in a parameter file (a site's new profile) are declared too.
        overrides = getattr(self, "_parameter_overrides", {}) or {}
        for name in overrides:
            if pp.profile_of_param(name) is not None and name not in flat:
                flat[name] = overrides[name].value
        for name, value in flat.items():
            reason = pc.check_profile_value(name, value)
            if reason:
                raise StartupError(f"parameter {reason}", code=2)
            declare(
                self,
                name,
                value,
                "Exercise profile value (see config/profiles.yaml); checked (finite, "
                "bounded, whole frames where it counts frames) before it is applied.",
                dynamic_typing=True,
            )
        self._profile_param_names = set(flat)

    def _connect(self) -> None:
        """Publishers, the input subscription, the reset service and the status timer."""
        self.pub_state = self.create_publisher(
            JointState, graph.CHAIN_STATE_TOPIC.format(chain=self.chain.name), STATE_QOS
        )
        self.pub_status = self.create_publisher(
            DiagnosticStatus, graph.CHAIN_STATUS_TOPIC.format(chain=self.chain.name), LATCHED_QOS
        )
        self.pub_diag = self.create_publisher(DiagnosticArray, graph.DIAGNOSTICS_TOPIC, 10)
        # Sensor data QoS (best effort) matches reliable and best-effort publishers alike; its reliability,
        # depth and history can be overridden (qos_overrides./<input topic>.subscription.* parameters).
        # One input only: a subscription to kinect/bodies would make the driver build its MarkerArray.
        input_format = self.get_parameter("input_format").value
        self._input_topic = graph.input_topic_of(input_format)
        # The compact cloud is taken serialized and read from its bytes (conversions.frame_from_serialized_points):
        # rclpy would first build the message, its header and twelve PointField objects for every frame.
        msg_type = PointCloud2 if input_format == "points" else MarkerArray
        self.create_subscription(
            msg_type,
            self._input_topic,
            with_message_info(self._on_bodies),
            SENSOR_QOS,
            qos_overriding_options=QoSOverridingOptions.with_default_policies(),
            raw=input_format == "points",
        )
        # This package's driver says, once a replay is over, how many frames it published on each topic: frames
        # lost after the last one taken (which no later sequence number reveals) are then counted too.
        self._driver_final_seq: int | None = None
        self.create_subscription(DiagnosticStatus, graph.DRIVER_STATUS_TOPIC, self._on_driver_status, LATCHED_QOS)
        self.create_service(Trigger, "~/reset", self._on_reset, qos_profile=SERVICE_QOS)
        self._status_timer = self.create_timer(self.get_parameter("status_period_s").value, self._publish_status)

    # -- profiles ------------------------------------------------------------------------
    def _profile_from_params(self, exercise: str, changes: dict):
        """The validated Profile ``exercise`` would have with ``changes`` applied."""
        values = {n: self.get_parameter(n).value for n in self._profile_param_names}
        values.update({n: v for n, v in changes.items() if pp.profile_of_param(n) is not None})
        profiles = pp.unflatten_profiles(values)
        if exercise not in profiles:
            raise ProfileError(f"unknown exercise {exercise!r}: expected one of {', '.join(sorted(profiles))}")
        return profile_from_dict(exercise, profiles[exercise]), profiles

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        """on-set callback: check only, no side effects; any refusal keeps every old value."""
        reason = refusal(self, params)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        changes = {p.name: p.value for p in params}
        for name, value in changes.items():
            if pp.profile_of_param(name) is not None:
                reason = pc.check_profile_value(name, value)
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
        exercise = changes.get("exercise", self.get_parameter("exercise").value)
        try:
            _, profiles = self._profile_from_params(exercise, changes)
            for name in {pp.profile_of_param(n) for n in changes} - {None}:
                profile_from_dict(name, profiles.get(name, {}))
        except ProfileError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        except (ValueError, TypeError, OverflowError) as exc:  # never let a value reach the filter unchecked
            return SetParametersResult(successful=False, reason=f"refused: {exc}")
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        """post-set callback: act on accepted changes."""
        names = {p.name for p in params}
        exercise = self.get_parameter("exercise").value
        if "exercise" in names or any(pp.profile_of_param(n) == exercise for n in names):
            profile, _ = self._profile_from_params(exercise, {})
            self.filter.set_profile(profile)
            self._profile_pending_since = True
            self.get_logger().info(f"exercise {exercise}: applies from the next frame")
            self._publish_status()
        if "lost_timeout_s" in names:
            self.tracker.lost_after_s = float(self.get_parameter("lost_timeout_s").value)
        if "time_jump_s" in names:
            self._screen.jump_ns = int(round(float(self.get_parameter("time_jump_s").value) * 1e9))
        if "status_period_s" in names:
            self._status_timer.cancel()
            self._status_timer = self.create_timer(self.get_parameter("status_period_s").value, self._publish_status)

    # -- frames --------------------------------------------------------------------------
    def _drop(self, reason: str, n: int = 1, what: str = "") -> None:
        """Count ``n`` dropped items of ``reason``; log one line now and then (DropLog), never a flood."""
        if n <= 0:  # the usual frame: nothing dropped
            return
        line = self._drops.add(reason, n, time.monotonic(), what)
        if line:
            self.get_logger().warning(line)

    def _ahead_of_clock(self, stamp_ns: int, now_ns: int) -> bool:
        """True (and counted) for a frame stamped more than max_future_stamp_s ahead of this node's clock
        (``now_ns``)."""
        max_future = float(self.get_parameter("max_future_stamp_s").value)
        ahead_s = (stamp_ns - now_ns) * 1e-9
        if max_future > 0 and now_ns > 0 and ahead_s > max_future:  # now 0: sim time with no /clock yet
            self._drop("future_stamp", what=f"stamp {ahead_s:.1f} s ahead of this node's clock")
            return True
        return False

    def _on_bodies(self, msg, info) -> None:  # msg: a serialized PointCloud2 or a MarkerArray; info: message info
        self._drop(
            "queue_overflow",
            self._seq.update(drops.sequence_number(info)),
            f"{self._input_topic} messages lost before this node took them: it is not keeping up",
        )
        self._stats["frames_in"] += 1
        if isinstance(msg, (bytes, PointCloud2)):
            try:
                decoded = (
                    conv.frame_from_serialized_points(msg) if isinstance(msg, bytes) else conv.frame_from_points(msg)
                )
            except conv.CloudLayoutError as exc:
                self._drop("bad_cloud", what=str(exc))
                return
        elif not msg.markers:
            # A foreign publisher's "no body" frame has no header, so no capture stamp. Stamping it with
            # this node's clock would mix time bases (a live driver's stamps lag the clock by its latency,
            # so the next real frames would look stale): it is left out; the next stamped frame predicts
            # over the whole gap.
            self._drop("no_stamp", what="empty MarkerArray: no header, so no capture stamp")
            return
        else:
            decoded = conv.frame_from_markers(msg, convention=self.get_parameter("marker_convention").value)
        self._drop("unknown_marker", decoded.dropped_unknown_id, "markers (points) whose id is no joint")
        self._drop("nan_pose", decoded.dropped_non_finite, "markers (points) with a non-finite position")
        now = time.monotonic()
        now_ns = self.get_clock().now().nanoseconds
        self._input_window.append((now, (now_ns - decoded.stamp_ns) * 1e-9))
        if self._ahead_of_clock(decoded.stamp_ns, now_ns):
            return
        for action, item, stamp_ns in self._screen.push(decoded.stamp_ns, decoded):
            if action == stamps.DUPLICATE:
                self._drop("duplicate_stamp", what=f"stamp {stamp_ns} ns again")
            elif action == stamps.STALE:
                self._drop(
                    "stale_stamp",
                    what=f"stamp {(self._screen.last_ns - stamp_ns) * 1e-9:.3f} s before the last frame's",
                )
            elif action == stamps.OUTLIER:
                self._drop(
                    "outlier_stamp",
                    what=f"one stamp {(stamp_ns - self._screen.last_ns) * 1e-9:+.3f} s "
                    "from the stream's, which went on without it",
                )
            else:
                if action in (stamps.JUMP_BACK, stamps.JUMP_FORWARD):
                    self._time_jump(action, stamp_ns)
                self._filter_frame(item)

    def _on_driver_status(self, msg: DiagnosticStatus) -> None:
        """kinect/driver_status: once it says ``finished``, the count it published on this node's input topic
        is the last sequence number there was to take (one per message of the driver's writer)."""
        values = {kv.key: kv.value for kv in msg.values}
        key = "points_published" if self.get_parameter("input_format").value == "points" else "markers_published"
        final = values.get(key, "")
        self._driver_final_seq = int(final) if values.get("finished") == "true" and final.isdigit() else None

    def _lost_at_end(self) -> int:
        """Input messages the driver published after the last one this node took and that never came: its final
        count (kinect/driver_status, once finished) minus the last sequence number taken; 0 before that, without
        that driver, or before this node took anything (a node that joined late does not count what it never
        could have taken). Recomputed at each status, so a frame still on its way when the driver finished is
        counted once, where it ends."""
        final, last = self._driver_final_seq, self._seq.last
        if final is None or last is None:
            return 0
        return max(0, final - last)

    def _time_jump(self, action: str, stamp_ns: int) -> None:
        """Time jumped by more than time_jump_s (StampScreen): back, the chain calibrates again on the new
        time; forward, the filter predicts over the gap (and re-initialises past reinit_after_s)."""
        back = action == stamps.JUMP_BACK
        self._time_jumps["back" if back else "forward"] += 1
        if back:
            self._stats["frames_discarded_reset"] += self._frames_pending()
            self.filter.reset()
            self.tracker.reset()
            self._pending.clear()
            self._origin_ns = None
        now = time.monotonic()
        if now - self._last_jump_log >= float(self.get_parameter("drop_log_period_s").value):
            self._last_jump_log = now
            self.get_logger().warning(
                f"time jumped {'back' if back else 'forward'} to stamp {stamp_ns} ns"
                + ("; calibrating again" if back else "; predicting over the gap")
                + f" (time_jumps_back {self._time_jumps['back']}, time_jumps_forward {self._time_jumps['forward']} "
                "in the status; repeats logged at most every drop_log_period_s)"
            )

    def _filter_frame(self, decoded) -> None:
        """One accepted frame through the participant tracker and the chain filter; results published."""
        self._axes = decoded.axes
        if self._origin_ns is None:
            self._origin_ns = decoded.stamp_ns
        time_s = (decoded.stamp_ns - self._origin_ns) * 1e-9
        decoded.frame.time_s = time_s
        self._stamps.append(time_s)
        if self._profile_pending_since:
            self._profile_since_ns = decoded.stamp_ns
            self._profile_pending_since = False
        body = self.tracker.update(decoded.frame)
        if body is None:
            self._stats["no_participant"] += 1
            positions = np.full((N_JOINTS, 3), np.nan)
            states = np.zeros(N_JOINTS, dtype=np.int8)
        else:
            positions, states = body.positions_m, body.states
        # The followed id, kept while the person is briefly out of view (lost_timeout_s), None after.
        person = None if self.tracker.tracking_id is None else int(self.tracker.tracking_id)
        if person != self._person_id:
            self._person_changes += person is not None
            self._person_id = person
        self._pending[time_s] = (decoded.stamp, person)
        frame_id = decoded.frame_id or self.get_parameter("frame_id").value
        counters = self.filter.counters
        ignored, dropped = counters.ignored, counters.dropped
        results = self.filter.push(time_s, positions, states)
        counters = self.filter.counters
        self._stats["frames_before_person"] += counters.ignored - ignored
        self._stats["frames_dropped_filter"] += counters.dropped - dropped
        for result in results:
            stamp, person = self._pending.get(result.time_s, (None, None))
            if stamp is None:  # not expected: the filter echoes the pushed times
                stamp = conv.time_msg_from_ns(self._origin_ns + round(result.time_s * 1e9))
            self.pub_state.publish(
                conv.serialized_state_from_result(
                    result,
                    self.chain,
                    stamp,
                    frame_id,
                    axes=decoded.axes,
                    person_id=person,
                    time_jumps_back=self._time_jumps["back"],
                )
            )
            self._stats["results_out"] += 1
            if not result.predict_only:
                self._nis_sum += result.nis
                self._nis_n += 1
            for t in [t for t in self._pending if t <= result.time_s]:
                del self._pending[t]
        if len(self._pending) > 10 * max(1, self.filter.calibration_frames):
            for t in sorted(self._pending)[: -self.filter.calibration_frames]:
                del self._pending[t]

    def _on_reset(self, request, response):
        """Answer every call (the service's queue holds SERVICE_QOS's depth of concurrent requests)."""
        self._stats["frames_discarded_reset"] += self._frames_pending()
        self.filter.reset()
        self.tracker.reset()
        self._pending.clear()
        response.success = True
        response.message = f"{self.chain.name} chain: calibration restarts with the next frames"
        self.get_logger().info(response.message)
        self._publish_status()
        return response

    # -- status --------------------------------------------------------------------------
    def _frames_pending(self) -> int:
        """Frames taken in and not yet out (the calibration window, until it fills)."""
        s = self._stats
        dropped = sum(self._drops.counts.get(r, 0) for r in FRAME_DROP_REASONS if r != "queue_overflow")
        return (
            s["frames_in"]
            - s["results_out"]
            - dropped
            - s["frames_before_person"]
            - s["frames_dropped_filter"]
            - s["frames_discarded_reset"]
        )

    def _publish_status(self) -> None:
        nis_mean = self._nis_sum / self._nis_n if self._nis_n else 0.0
        self._nis_sum, self._nis_n = 0.0, 0
        values = {
            "chain": self.chain.name,
            "profile": self.filter.profile.name,
            "profile_since_stamp_ns": str(self._profile_since_ns if not self._profile_pending_since else -1),
            "calibrated": str(self.filter.calibrated).lower(),
            "nis_mean": f"{nis_mean:.6g}",
            "nis_dof": str(3 * self.chain.n_obs),
            # The chain filter's counters (core.counters, cumulative since its last reset / re-calibration).
            **{k: str(v) for k, v in self.filter.counters.counts().items()},
            **{k: str(v) for k, v in self._stats.items() if k != "frames_pending"},
            "frames_pending": str(self._frames_pending()),
            **{f"frames_dropped_{k}": str(self._drops.counts.get(k, 0)) for k in FRAME_DROP_REASONS},
            "frames_dropped_queue_overflow": str(self._drops.counts.get("queue_overflow", 0) + self._lost_at_end()),
            "queue_overflow_at_end": str(self._lost_at_end()),
            # The driver said it finished: results_out then tells the merger how many states there were.
            "driver_finished": str(self._driver_final_seq is not None).lower(),
            **{f"markers_dropped_{k}": str(self._drops.counts.get(k, 0)) for k in MARKER_DROP_REASONS},
            "time_jumps_back": str(self._time_jumps["back"]),
            "time_jumps_forward": str(self._time_jumps["forward"]),
            "person_id": "" if self._person_id is None else str(self._person_id),
            "person_changes": str(self._person_changes),
        }
        st = DiagnosticStatus()
        st.name = self.get_fully_qualified_name()
        st.hardware_id = "kinect_v2"
        st.level = DiagnosticStatus.OK if self.filter.calibrated else DiagnosticStatus.WARN
        st.message = "filtering" if self.filter.calibrated else "calibrating"
        rate = input_rate_hz(self._stamps)
        values["input_rate_hz"] = f"{rate:.4g}"
        warning = rate_warning(rate)
        if warning:
            st.level = DiagnosticStatus.WARN
            st.message += f"; {warning}"
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        self.pub_status.publish(st)
        self._publish_diagnostics(st)

    def _input_check(self) -> DiagnosticStatus:
        """``<node>: input``: rate of the input topic and the latency from capture stamp to arrival."""
        now = time.monotonic()
        window_s = max(float(self.get_parameter("status_period_s").value), 1.0)
        while self._input_window and now - self._input_window[0][0] > window_s:
            self._input_window.popleft()
        n = len(self._input_window)
        rate = n / window_s
        lat = np.array([w[1] for w in self._input_window]) if n else np.zeros(0)
        min_rate = float(self.get_parameter("min_rate_hz").value)
        max_lat = float(self.get_parameter("max_latency_s").value)
        st = DiagnosticStatus(name=f"{self.get_name()}: input", hardware_id="kinect_v2")
        if n == 0:
            st.level, st.message = DiagnosticStatus.WARN, f"no input on {self.resolve_topic_name(self._input_topic)}"
        elif rate < min_rate:
            st.level, st.message = DiagnosticStatus.WARN, f"input rate {rate:.1f} Hz below {min_rate:g} Hz"
        elif np.median(lat) > max_lat:
            st.level, st.message = (
                DiagnosticStatus.WARN,
                f"median latency {np.median(lat) * 1e3:.0f} ms above {max_lat * 1e3:.0f} ms",
            )
        else:
            st.level, st.message = DiagnosticStatus.OK, "ok"
        values = {
            "rate_hz": f"{rate:.2f}",
            "min_rate_hz": f"{min_rate:g}",
            "latency_ms_p50": f"{np.median(lat) * 1e3:.2f}" if n else "",
            "latency_ms_max": f"{lat.max() * 1e3:.2f}" if n else "",
            "max_latency_ms": f"{max_lat * 1e3:g}",
            "frames_in": str(self._stats["frames_in"]),
        }
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return st

    def _publish_diagnostics(self, status: DiagnosticStatus) -> None:
        """This node's own /diagnostics (so it is seen whether or not the merger runs)."""
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        own = DiagnosticStatus(
            name=f"{self.get_name()}: filter",
            hardware_id=status.hardware_id,
            level=status.level,
            message=status.message,
            values=list(status.values),
        )
        arr.status = [self._input_check(), own]
        self.pub_diag.publish(arr)


def main(args: list[str] | None = None) -> int:
    return run(FilterNode, args)


if __name__ == "__main__":
    sys.exit(main())
