"""``kinect-ukf bench --ros``: the four-process ROS graph under a 30 Hz replay, timed end to end.

A recording of ``seconds`` at exactly 30 Hz is made from the shipped one (played forward,
then backward, and so on, so the motion has no jumps), written as a project CSV, and
replayed through driver_node -> two filter_nodes -> merger_node, each its own process,
on a ROS domain of its own (LOCALHOST discovery). A probe node in this process counts the
frames the driver publishes and the ``kinect_ukf/joint_states`` messages that come out,
and takes each output's latency: arrival time minus its capture stamp (the driver stamps
a frame with the time it is due, so the latency includes the driver's own lateness).
The first ``calibration_frames`` frames come out together when the calibration window
fills (about 1 s late by construction), and the frames behind them wait for that burst; the
steady-state figures leave out the frames captured in the first calibration window plus 1 s.

Wire format (``wire``): ``points``, the graph as it runs by default (the filters read the compact
``kinect/body_points``, nobody subscribes to a MarkerArray, so neither the driver's ``kinect/bodies``
nor the merger's ``kinect_ukf/skeleton`` is built); ``markers``, the graph as it ran before the
compact frame: the filters read the MarkerArray on ``kinect/bodies`` and the probe subscribes to
``kinect_ukf/skeleton`` as RViz would (so the merger builds it). The probe counts the frames on the
topic the filters read.

CPU per frame: each node process's own CPU time (utime + stime from ``/proc/<pid>/stat``),
sampled when the first steady-state output arrives and again at each later one, so start-up
(imports, discovery, the calibration burst) is left out; the difference over the outputs in
between, per node and summed over the four.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

#: The driver waits for a subscriber on this topic, which the probe creates once its own
#: subscriptions are matched, so no frame is missed at the start.
READY_TOPIC = "kinect_ukf_bench/ready"


def make_bench_recording(path: Path, seconds: float, source: Path | None = None) -> int:
    """Write ``seconds`` of 30 Hz frames (ping-pong over ``source``'s frames) as a project CSV.

    Returns the number of frames written.
    """
    from ..core.skeleton import FRAME_PERIOD_S, Frame
    from ..io import read_recording, write_recording_csv
    from .graph import default_replay_file

    frames = read_recording(source or default_replay_file()).frames
    n_src = len(frames)
    cycle = list(range(n_src)) + list(range(n_src - 2, 0, -1))
    n = max(1, int(round(seconds / FRAME_PERIOD_S)))
    out = [Frame(time_s=k * FRAME_PERIOD_S, bodies=frames[cycle[k % len(cycle)]].bodies) for k in range(n)]
    write_recording_csv(path, out)
    return n


def process_cpu_s(pid: int) -> float | None:
    """CPU time (s, user + system) a live process has used, from ``/proc/<pid>/stat``;
    None where it cannot be read (no procfs, the process has ended)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return cpu_s_from_stat(f.read())
    except OSError:
        return None


def cpu_s_from_stat(stat: bytes) -> float:
    """utime + stime (s) from the text of ``/proc/<pid>/stat`` (proc(5)): fields 14 and 15, in
    clock ticks, counted after the command name in parentheses (which may hold spaces and ')')."""
    fields = stat[stat.rindex(b")") + 2 :].split()  # from field 3 on
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class CpuWindow:
    """CPU time of a set of processes over a window of frames.

    ``sample(frames)`` reads every process's CPU time; the first complete sample opens the
    window and each later one moves its end, so a process that has since ended leaves the
    last sample taken while all were alive. ``per_frame_ms()`` is ``{name: ms}`` of CPU per
    frame over the window, plus ``total``, or None if fewer than two samples were taken.
    """

    def __init__(self, pids: dict[str, int]) -> None:
        self.pids = dict(pids)
        self.first: tuple[int, dict[str, float]] | None = None
        self.last: tuple[int, dict[str, float]] | None = None

    def sample(self, frames: int) -> None:
        cpu = {name: process_cpu_s(pid) for name, pid in self.pids.items()}
        if any(v is None for v in cpu.values()):
            return
        if self.first is None:
            self.first = (frames, cpu)
        else:
            self.last = (frames, cpu)

    def per_frame_ms(self) -> dict[str, float] | None:
        if self.first is None or self.last is None or self.last[0] <= self.first[0]:
            return None
        n = self.last[0] - self.first[0]
        out = {name: round(1e3 * (self.last[1][name] - self.first[1][name]) / n, 3) for name in self.pids}
        out["total"] = round(sum(out.values()), 3)
        out["frames"] = n
        return out


def _percentiles(values_ms: list[float]) -> dict[str, float | None]:
    if not values_ms:
        return {"p50": None, "p99": None, "max": None, "mean": None}
    a = np.asarray(values_ms)
    return {
        "p50": round(float(np.percentile(a, 50)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "max": round(float(a.max()), 3),
        "mean": round(float(a.mean()), 3),
    }


#: Wire formats the bench compares (module docstring).
WIRES = ("points", "markers")


def run_ros_bench(
    seconds: float = 120.0,
    rate: float = 1.0,
    exercise: str = "US",
    domain_id: int | None = None,
    verbose: bool = False,
    wire: str = "points",
    executor: str | None = None,
) -> dict:
    """Replay ``seconds`` of 30 Hz input through the four ROS processes and time it.

    ``wire``: ``points`` (the default graph) or ``markers`` (MarkerArray input and a skeleton subscriber,
    the graph before the compact frame); see the module docstring. ``executor``: what every node spins
    (node_util.EXECUTORS, set in the nodes' environment); None: as this process's environment says.

    Returns
    -------
    dict
        ``frames_in`` (published by the driver), ``frames_out`` (joint_states received),
        ``frames_dropped`` (in - out), ``partial_frames`` (outputs with one chain only),
        ``latency_ms`` and ``latency_ms_steady`` (``p50``/``p99``/``max``/``mean``, from the
        capture stamp to the joint_states arrival; steady leaves out the calibration burst),
        ``cpu_ms_per_frame`` (``{node name: ms, "total": ms, "frames": n}``: each node process's
        CPU time per output frame over the steady state, see the module docstring; None where
        procfs is missing), ``wall_s``, ``rate``, ``exercise``, ``wire``, ``domain_id``, ``load_average``
        (before, after), ``exit_codes``.
    """
    if wire not in WIRES:
        raise ValueError(f"wire must be one of {WIRES}, got {wire!r}")
    from ..config import load_profile
    from . import graph
    from .node_util import EXECUTOR_ENV, executor_name
    from .processes import isolated_env, probe_node, start_nodes, stop_nodes

    if domain_id is None:  # the caller's ROS_DOMAIN_ID where set (several benches on one machine), else by pid
        env_id = os.environ.get("ROS_DOMAIN_ID", "")
        domain_id = int(env_id) if env_id.isdigit() else (os.getpid() % 97) + 1
    env = isolated_env(domain_id)
    env[EXECUTOR_ENV] = executor_kind = executor_name({EXECUTOR_ENV: executor} if executor else env)
    calib = load_profile(exercise).calibration_frames
    load_before = os.getloadavg()

    with tempfile.TemporaryDirectory(prefix="kinect_ukf_bench_") as tmp:
        rec = Path(tmp) / "bench_30hz.csv"
        n_frames = make_bench_recording(rec, seconds)
        with probe_node("kinect_ukf_bench_probe", domain_id) as (node, executor):
            outputs = _OutputProbe(node, steady_after_ns=round((calib / 30.0 + 1.0) * 1e9 / rate), wire=wire)
            specs = graph.graph_nodes(
                exercise=exercise,
                source="replay",
                replay_file=rec,
                rate=rate,
                extra={graph.DRIVER_NAME: {"wait_timeout_s": 60.0, "end_grace_s": 1.0}},
                wait_for_topics=(READY_TOPIC,),
                input_format=wire,
            )
            log = None if verbose else open(Path(tmp) / "nodes.log", "wb")
            procs = start_nodes(specs, env=env, stdout=log, stderr=log)
            outputs.cpu = CpuWindow({s.name: p.pid for s, p in zip(specs, procs)})
            try:
                wall_s = _play(node, executor, outputs, procs, seconds / rate)
            finally:
                stop_nodes(procs)
                if log is not None:
                    log.close()
        codes = {s.name: p.returncode for s, p in zip(specs, procs)}

    steady = [lat for lat, s in zip(outputs.latencies_ms, outputs.stamps_ns) if s >= (outputs.steady_from_ns or 0)]
    return {
        "seconds": seconds,
        "rate": rate,
        "exercise": exercise,
        "wire": wire,
        "executor": executor_kind,
        "frames_recording": n_frames,
        "frames_in": outputs.frames_in,
        "frames_out": len(outputs.latencies_ms),
        "frames_dropped": outputs.frames_in - len(outputs.latencies_ms),
        "partial_frames": outputs.partial,
        "latency_ms": _percentiles(outputs.latencies_ms),
        "latency_ms_steady": _percentiles(steady),
        "cpu_ms_per_frame": outputs.cpu.per_frame_ms(),
        "wall_s": round(wall_s, 2),
        "domain_id": domain_id,
        "load_average": [round(load_before[0], 2), round(os.getloadavg()[0], 2)],
        "cpu_count": os.cpu_count(),
        "exit_codes": codes,
    }


class _OutputProbe:
    """Subscribes the probe ``node`` to the driver's frames on the topic of ``wire`` (counted) and to
    joint_states (each output's capture stamp and its latency: arrival time minus stamp; outputs with
    fewer names than the fullest seen so far are partial); with ``wire`` markers also to the merger's
    skeleton (as RViz would). Outputs stamped ``steady_after_ns`` or more after the first one are the
    steady state; each of them samples ``cpu`` (a CpuWindow, once set)."""

    def __init__(self, node, steady_after_ns: int, wire: str = "points") -> None:
        from sensor_msgs.msg import JointState, PointCloud2
        from visualization_msgs.msg import MarkerArray

        from . import graph
        from .node_util import FRAME_QOS

        self.frames_in = 0
        self.latencies_ms: list[float] = []
        self.stamps_ns: list[int] = []
        self.partial = 0
        self.steady_from_ns: int | None = None  # capture stamp (ns) from which outputs count as steady state
        self.cpu: CpuWindow | None = None
        self._steady_after_ns = steady_after_ns
        self._full_names = 0
        frames_type = PointCloud2 if wire == "points" else MarkerArray
        self.subscriptions = [
            node.create_subscription(frames_type, graph.input_topic_of(wire), self._on_bodies, FRAME_QOS),
            node.create_subscription(JointState, graph.JOINT_STATES_TOPIC, self._on_joint_states, FRAME_QOS),
        ]
        if wire == "markers":
            self.subscriptions.append(
                node.create_subscription(MarkerArray, graph.SKELETON_TOPIC, lambda _: None, FRAME_QOS)
            )

    def _on_bodies(self, msg) -> None:
        self.frames_in += 1

    def _on_joint_states(self, msg) -> None:
        from .conversions import ns_from_time_msg

        now_ns = time.time_ns()
        stamp_ns = ns_from_time_msg(msg.header.stamp)
        self.latencies_ms.append((now_ns - stamp_ns) * 1e-6)
        self.stamps_ns.append(stamp_ns)
        self._full_names = max(self._full_names, len(msg.name))
        if len(msg.name) < self._full_names:
            self.partial += 1
        if self.steady_from_ns is None:
            self.steady_from_ns = stamp_ns + self._steady_after_ns
        if stamp_ns >= self.steady_from_ns and self.cpu is not None:
            self.cpu.sample(len(self.latencies_ms))


def _play(node, executor, outputs: _OutputProbe, procs, play_s: float) -> float:
    """Release the driver (READY_TOPIC) once the probe sees every publisher, spin until the
    driver has ended and every frame it published came out (or a node failed, or the replay
    overran ``play_s`` by half plus a minute), then 1 s more for late outputs. Returns the
    wall time (s) from here."""
    from std_msgs.msg import Empty

    from .processes import wait_for_publishers

    t_start = time.monotonic()
    wait_for_publishers(executor, outputs.subscriptions, procs)
    node.create_subscription(Empty, READY_TOPIC, lambda _: None, 1)
    driver = procs[0]
    deadline = time.monotonic() + 60.0 + play_s * 1.5
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        if driver.poll() is not None and len(outputs.latencies_ms) >= outputs.frames_in:
            break
        if any(p.poll() not in (None, 0) for p in procs):
            break
    end = time.monotonic() + 1.0  # late outputs
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    return time.monotonic() - t_start


def format_ros_bench(result: dict) -> str:
    """The bench result as a few lines of text."""
    lat, st = result["latency_ms"], result["latency_ms_steady"]

    def f(d):
        return "n/a" if d["p50"] is None else f"p50 {d['p50']:.2f}  p99 {d['p99']:.2f}  max {d['max']:.2f}"

    return "\n".join(
        [
            f"ROS graph bench: {result['seconds']:g} s of 30 Hz input at rate {result['rate']:g}, "
            f"exercise {result['exercise']}, wire {result.get('wire', 'markers')}, "
            f"executor {result.get('executor', 'single')}, 4 processes "
            f"({result['cpu_count']} CPUs, load {result['load_average']})",
            f"frames in {result['frames_in']}  out {result['frames_out']}  dropped {result['frames_dropped']}  "
            f"partial {result['partial_frames']}",
            f"latency capture stamp -> kinect_ukf/joint_states (ms): {f(lat)}",
            f"  steady state (without the calibration burst):      {f(st)}",
            *_cpu_lines(result.get("cpu_ms_per_frame")),
            f"wall {result['wall_s']:.1f} s; exit codes {result['exit_codes']}",
        ]
    )


def _cpu_lines(cpu: dict | None) -> list[str]:
    if not cpu:
        return ["CPU per frame: n/a (no /proc, or too few steady-state outputs)"]
    nodes = [k for k in cpu if k not in ("total", "frames")]
    return [
        f"CPU per frame, steady state over {cpu['frames']} frames (ms, the process's user + system time):",
        "  " + "  ".join(f"{k} {cpu[k]:.2f}" for k in nodes) + f"  total {cpu['total']:.2f}",
    ]


def run_label(result: dict) -> str:
    """A bench run's name in a comparison: its wire format and executor (``points/single``)."""
    return f"{result.get('wire', 'markers')}/{result.get('executor', 'single')}"


def format_ros_bench_comparison(results: list[dict]) -> str:
    """Several bench results (one per wire format and executor, in one run) side by side: CPU per frame per
    node and in total, latency, frames dropped."""
    cpus = [r.get("cpu_ms_per_frame") or {} for r in results]
    nodes = [k for k in (cpus[0] or {}) if k not in ("total", "frames")]
    width = max([len(n) for n in nodes] + [28])
    head = f"{'':{width}}" + "".join(f"{run_label(r):>16}" for r in results)

    def row(label, values):
        return f"{label:{width}}" + "".join(f"{v:>16}" for v in values)

    def num(v, fmt="{:.2f}"):
        return "n/a" if v is None else fmt.format(v)

    lines = [
        f"ROS graph bench, runs side by side ({results[0]['seconds']:g} s each at rate "
        f"{results[0]['rate']:g}, exercise {results[0]['exercise']}, {results[0]['cpu_count']} CPUs; load "
        + ", ".join(f"{run_label(r)} {r['load_average']}" for r in results)
        + ")",
        head,
        "CPU per frame, steady state (ms):",
    ]
    lines += [row(f"  {n}", [num(c.get(n)) for c in cpus]) for n in nodes]
    lines.append(row("  total", [num(c.get("total")) for c in cpus]))
    lines.append(row("latency steady p50 (ms)", [num(r["latency_ms_steady"]["p50"]) for r in results]))
    lines.append(row("latency steady p99 (ms)", [num(r["latency_ms_steady"]["p99"]) for r in results]))
    lines.append(row("frames in / dropped", [f"{r['frames_in']}/{r['frames_dropped']}" for r in results]))
    return "\n".join(lines)
