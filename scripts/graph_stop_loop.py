#!/usr/bin/env python3
"""Start, replay and stop the four-node graph again and again, as test_ros_graph does, and catch a node that
does not exit after SIGINT: it gets SIGABRT, so faulthandler (armed in every node) writes each of its threads'
Python stacks into its log, then SIGKILL. A developer's command, not a test: it asserts nothing.

    .venv/bin/python scripts/graph_stop_loop.py [--runs 40] [--input-format markers] [--domain 40]

Why: test_replayed_graph_reproduces_offline_filter_in_both_wire_formats failed once (2026-12-22) with the merger
SIGKILLed 5 s after SIGINT, after its destroy_node summary had printed; 70 runs of this loop did not show it
again. Logs: --log-dir (default a new temporary folder), one sub-folder per run; the folders of runs with a node
that hung are kept and named on stdout.
"""

from __future__ import annotations

import argparse
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "data" / "Ges01_wavehand.csv"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=40)
    p.add_argument("--input-format", choices=("points", "markers"), default="markers")
    p.add_argument("--domain", type=int, default=40, help="first ROS_DOMAIN_ID; runs cycle over 20 from it")
    p.add_argument("--stop-timeout-s", type=float, default=6.0)
    p.add_argument("--log-dir", type=Path)
    a = p.parse_args(argv)
    sys.path.insert(0, str(REPO / "test"))
    from diagnostic_msgs.msg import DiagnosticArray
    from ros_helpers import Probe, Procs, graph_for_test, ros_env
    from sensor_msgs.msg import JointState

    from kinect_ukf_ros.ros import graph

    root = a.log_dir or Path(tempfile.mkdtemp(prefix="graph_stop_loop_"))
    hung_runs = 0
    for run in range(a.runs):
        domain = a.domain + run % 20
        logs = root / f"run{run:03d}"
        logs.mkdir(parents=True, exist_ok=True)
        procs = Procs(ros_env(domain, {"PYTHONFAULTHANDLER": "1"}), logs)
        probe = Probe(domain)
        js = probe.subscribe(JointState, graph.JOINT_STATES_TOPIC, keep=lambda m: True)
        probe.subscribe(JointState, graph.LINK_LENGTHS_TOPIC, keep=lambda m: True)
        probe.subscribe(JointState, graph.JOINT_STATES_SD_TOPIC, keep=lambda m: True)
        probe.subscribe(DiagnosticArray, graph.DIAGNOSTICS_TOPIC, 10, keep=lambda m: True)
        ready = f"test_probe/ready_{a.input_format}"
        specs = graph_for_test(
            exercise="US",
            source="replay",
            replay_file=SHIPPED,
            rate=1.0,
            input_format=a.input_format,
            wait_for_topics=(ready,),
            extra={graph.MERGER_NAME: {"diagnostics_period_s": 0.2}},
        )
        procs.start_graph(specs)
        probe.release_when_matched(ready_topic=ready)
        probe.spin_until(lambda js=js: len(js) >= 154, 25.0)
        probe.spin_until(lambda: False, 1.0)
        nodes = [(n, proc) for n, proc, _ in procs.procs]
        for _, proc in nodes:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        sent = time.monotonic()
        deadline = sent + a.stop_timeout_s
        hung = []
        exit_s = {}
        for n, proc in nodes:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                exit_s[n] = time.monotonic() - sent
            except subprocess.TimeoutExpired:
                hung.append((n, proc))
        for _, proc in hung:
            proc.send_signal(signal.SIGABRT)
        for _, proc in hung:
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        probe.close()
        codes = {n: proc.returncode for n, proc in nodes}
        # Exit times are upper bounds for all but the first node waited on (each wait starts after the last).
        slowest = max(exit_s.values(), default=0.0)
        line = f"run {run}: {len(js)} joint_states, exit codes {codes}, all exited by {slowest:.2f} s"
        if hung:
            hung_runs += 1
            line += f"; HUNG after SIGINT: {', '.join(n for n, _ in hung)} (stacks in {logs})"
        else:
            shutil.rmtree(logs, ignore_errors=True)
        print(line, flush=True)
    print(f"{hung_runs} of {a.runs} runs had a node that did not exit within {a.stop_timeout_s:g} s of SIGINT")
    return 0


if __name__ == "__main__":
    sys.exit(main())
