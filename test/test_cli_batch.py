"""``kinect-ukf filter DIR -o OUT/``: resume, manifest, failures, a killed worker, an interrupted run.

The killed-worker and interrupted-run tests hold one file's worker at a gate (a ``sitecustomize``
put on the subprocesses' PYTHONPATH wraps ``batch._filter``): the worker writes ``started.<pid>``
and waits for ``release``; the test acts on those files, so nothing depends on timing.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kinect_ukf_ros.cli import main
from kinect_ukf_ros.io import read_filtered_csv

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "Ges01_wavehand.csv"
CLI = [sys.executable, "-c", "import sys; from kinect_ukf_ros.cli import main; sys.exit(main(sys.argv[1:]))"]
MANIFEST = "kinect-ukf-manifest.json"

GATE = """
import os, time
if os.environ.get("KUKF_TEST_GATE"):
    import kinect_ukf_ros.cli.batch as batch
    _real, _gate, _dir = batch._filter, os.environ["KUKF_TEST_GATE"], os.environ["KUKF_TEST_GATE_DIR"]

    def _gated(input_path, output_path, options):
        if input_path.name == os.environ.get("KUKF_TEST_DIE"):
            os.kill(os.getpid(), 9)
        if input_path.name == _gate:
            open(os.path.join(_dir, f"started.{os.getpid()}"), "w").close()
            while not os.path.exists(os.path.join(_dir, "release")):
                time.sleep(0.02)
        summary = _real(input_path, output_path, options)
        with open(os.path.join(_dir, "log"), "a") as log:
            log.write(input_path.name + "\\n")
        return summary

    batch._filter = _gated
"""


def messages(stderr: str) -> list[str]:
    """stderr but the progress lines a slow run prints every few seconds (stderr is not a terminal)."""
    return [ln for ln in stderr.splitlines() if not re.match(r"^.*: \d+ of \d+ files \(\d+ %\)", ln)]


def short_copy(folder: Path, name: str, n_lines: int = 40) -> Path:
    path = folder / name
    path.write_text("\n".join(SAMPLE.read_text().splitlines()[:n_lines]) + "\n")
    return path


def manifest(out: Path) -> tuple[dict, dict[str, dict]]:
    doc = json.loads((out / MANIFEST).read_text())
    return doc["run"], {e["input"]: e for e in doc["files"]}


def statuses(out: Path) -> dict[str, str]:
    return {name: e["status"] for name, e in manifest(out)[1].items()}


def outputs_whole(out: Path, names) -> None:
    """Each output reads back as a valid filtered CSV, and nothing half-written is left."""
    for name in names:
        read_filtered_csv(out / f"{Path(name).stem}_filtered.csv")
    assert [p.name for p in out.iterdir() if p.name.endswith(".tmp")] == []


def test_recursive_mirrors_sub_folders_keys_the_manifest_by_place_and_resumes(tmp_path, capsys):
    """A dataset in folders (KIMORE's person/exercise/Raw): without --recursive a folder with none of its
    own is one line that says where they are; with it, each output lands in the input's sub-folder, two
    inputs of one name in different sub-folders stay apart, and a second run skips them all."""
    inputs, out = tmp_path / "in", tmp_path / "out"
    for sub in ("p1/Es5", "p2/Es5", "p2"):
        (inputs / sub).mkdir(parents=True, exist_ok=True)
    short_copy(inputs / "p1" / "Es5", "take.csv"), short_copy(inputs / "p2" / "Es5", "take.csv", 30)
    short_copy(inputs / "p2", "other.csv", 35)
    args = ["filter", str(inputs), "--exercise", "US", "-o", str(out), "--jobs", "1"]
    assert main(args) == 2
    assert f"3 of its sub-folders hold some (e.g. {inputs / 'p1' / 'Es5'}): add --recursive" in capsys.readouterr().err
    assert not out.exists()

    assert main(args + ["--recursive"]) == 0
    run, files = manifest(out)
    assert {n: (e["output"], e["status"], e["frames"]) for n, e in files.items()} == {
        "p1/Es5/take.csv": ("p1/Es5/take_filtered.csv", "done", 40),
        "p2/other.csv": ("p2/other_filtered.csv", "done", 35),
        "p2/Es5/take.csv": ("p2/Es5/take_filtered.csv", "done", 30),
    }
    assert len(read_filtered_csv(out / "p2" / "Es5" / "take_filtered.csv")[1]) == 30
    capsys.readouterr()
    assert main(args + ["--recursive"]) == 0
    assert set(statuses(out).values()) == {"skipped"}
    assert "filtered 0 of 3 recordings" in capsys.readouterr().out


def test_resume_skips_complete_outputs_and_redoes_the_rest(tmp_path, capsys):
    inputs, out = tmp_path / "in", tmp_path / "out"
    inputs.mkdir()
    short_copy(inputs, "a.csv"), short_copy(inputs, "b.csv", 30)
    bad = inputs / "c.csv"
    bad.write_text("time,oops\n")
    args = ["filter", str(inputs), "--exercise", "US", "-o", str(out), "--jobs", "1"]

    assert main(args) == 1
    run, files = manifest(out)
    assert run["state"] == "finished" and run["counts"] == {"done": 2, "skipped": 0, "failed": 1, "pending": 0}
    assert {n: (e["status"], e.get("frames")) for n, e in files.items()} == {
        "a.csv": ("done", 40),
        "b.csv": ("done", 30),
        "c.csv": ("failed", None),
    }
    assert files["c.csv"]["error"] == f"{bad}: line 1: header lacks column 'spine_base_x' (and 99 more)"
    assert files["a.csv"]["profile"] == "US" and files["a.csv"]["duration_s"] > 0 and files["a.csv"]["wall_s"] > 0
    before = {p: os.stat(out / f"{p}_filtered.csv").st_mtime_ns for p in "ab"}
    capsys.readouterr()

    # Again: the complete outputs are left alone (not rewritten), the failure is tried and reported again.
    assert main(args) == 1
    assert statuses(out) == {"a.csv": "skipped", "b.csv": "skipped", "c.csv": "failed"}
    assert {p: os.stat(out / f"{p}_filtered.csv").st_mtime_ns for p in "ab"} == before
    assert manifest(out)[1]["a.csv"]["frames"] == 40  # the figures carried over
    text = capsys.readouterr()
    assert "filtered 0 of 3 recordings" in text.out and "; 2 skipped (complete before); 1 failed;" in text.out
    assert messages(text.err) == [f"kinect-ukf: error: {bad}: line 1: header lacks column 'spine_base_x' (and 99 more)"]

    # A changed input, a damaged output, a fixed file: those three are done; nothing is skipped wrongly.
    short_copy(inputs, "a.csv", 35)
    with open(out / "b_filtered.csv", "a") as f:
        f.write("1")
    short_copy(inputs, "c.csv", 20)
    assert main(args) == 0
    assert statuses(out) == {"a.csv": "done", "b.csv": "done", "c.csv": "done"}
    assert [e["frames"] for e in manifest(out)[1].values()] == [35, 30, 20]
    outputs_whole(out, ["a", "b", "c"])

    # Other settings make every output stale; --force redoes complete ones.
    assert main(args[:3] + ["2MS"] + args[4:]) == 0
    assert set(statuses(out).values()) == {"done"}
    assert main(args[:3] + ["2MS"] + args[4:]) == 0
    assert set(statuses(out).values()) == {"skipped"}
    assert main(args[:3] + ["2MS"] + args[4:] + ["--force"]) == 0
    assert set(statuses(out).values()) == {"done"}


def test_a_manifest_of_something_else_is_refused_unless_forced(tmp_path, capsys):
    inputs, out = tmp_path / "in", tmp_path / "out"
    inputs.mkdir()
    out.mkdir()
    short_copy(inputs, "a.csv", 20)
    (out / MANIFEST).write_text("{}")
    args = ["filter", str(inputs), "--exercise", "US", "-o", str(out), "--jobs", "1"]
    assert main(args) == 2
    assert capsys.readouterr().err == (
        f"kinect-ukf: error: {out / MANIFEST}: not a manifest of kinect-ukf filter "
        "(kinect-ukf filter manifest 1); move it away, or run with --force to start "
        "a new one\n"
    )
    assert sorted(p.name for p in out.iterdir()) == [f".{MANIFEST}.lock", MANIFEST]
    assert main(args + ["--force"]) == 0
    assert statuses(out) == {"a.csv": "done"}


def wait_for(condition, what: str, timeout_s: float = 120.0, proc: subprocess.Popen | None = None):
    """Poll ``condition`` until it returns something true (a generous timeout: the CI machine is slow)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the command ended ({proc.returncode}) before {what}: {proc.communicate()}")
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def gated_env(gate_dir: Path, gate: str) -> dict:
    (gate_dir / "sitecustomize.py").write_text(GATE)
    env = dict(os.environ, KUKF_TEST_GATE=gate, KUKF_TEST_GATE_DIR=str(gate_dir))
    env["PYTHONPATH"] = os.pathsep.join([str(gate_dir)] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


def started(gate_dir: Path) -> list[int]:
    return sorted(int(p.name.split(".")[1]) for p in gate_dir.glob("started.*"))


def dataset(tmp_path: Path, n: int) -> tuple[Path, Path, list[str]]:
    inputs = tmp_path / "in"
    inputs.mkdir()
    names = [f"r{i:02d}.csv" for i in range(n)]
    for name in names:
        short_copy(inputs, name, 30)
    return inputs, tmp_path / "out", names


def others_done(out: Path, names: list[str]) -> bool:
    """Whether the manifest (kept up to date while the run waits on r00) shows every file but r00 done."""
    return (out / MANIFEST).exists() and all(statuses(out).get(n) == "done" for n in names[1:])


def finished_once(gate_dir: Path, out: Path, names: list[str]) -> dict:
    """Every file filtered exactly once to the end (the log), its output whole, its manifest entry done."""
    assert sorted((gate_dir / "log").read_text().split()) == names
    outputs_whole(out, names)
    run, files = manifest(out)
    assert run["state"] == "finished" and {n: e["status"] for n, e in files.items()} == {n: "done" for n in names}
    return files


def test_a_killed_local_worker_costs_only_a_retry(tmp_path):
    gate_dir = tmp_path / "gate"
    gate_dir.mkdir()
    inputs, out, names = dataset(tmp_path, 6)
    proc = subprocess.Popen(
        CLI + ["filter", str(inputs), "--exercise", "US", "-o", str(out), "--jobs", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=gated_env(gate_dir, names[0]),
        start_new_session=True,
    )
    try:
        victim = wait_for(lambda: started(gate_dir), "the worker to reach the gate", proc=proc)[0]
        os.kill(victim, signal.SIGKILL)
        (gate_dir / "release").touch()
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, stderr
    files = finished_once(gate_dir, out, names)
    assert files[names[0]]["attempts"] == 2 and len(started(gate_dir)) == 2  # the victim, then a new worker
    assert "filtered 6 of 6 recordings" in stdout


def test_a_file_that_kills_its_worker_each_time_fails_alone(tmp_path):
    gate_dir = tmp_path / "gate"
    gate_dir.mkdir()
    inputs, out, names = dataset(tmp_path, 3)
    env = gated_env(gate_dir, "none") | {"KUKF_TEST_DIE": names[1]}
    proc = subprocess.run(
        CLI + ["filter", str(inputs), "--exercise", "US", "-o", str(out), "--jobs", "1"],
        capture_output=True,
        text=True,
        env=env,
        timeout=240,
    )
    assert proc.returncode == 1
    error = f"{inputs / names[1]}: the worker filtering it died 3 times (killed, or out of memory?)"
    assert messages(proc.stderr) == [f"kinect-ukf: error: {error}"]
    files = manifest(out)[1]
    assert [(e["status"], e["attempts"], e["error"]) for e in files.values()] == [
        ("done", 1, None),
        ("failed", 3, error),
        ("done", 1, None),
    ]
    outputs_whole(out, [names[0], names[2]])


def test_an_interrupted_run_picks_up_where_it_stopped(tmp_path):
    gate_dir = tmp_path / "gate"
    gate_dir.mkdir()
    inputs, out, names = dataset(tmp_path, 4)
    proc = subprocess.Popen(
        CLI + ["filter", str(inputs), "--exercise", "US", "-o", str(out), "--jobs", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=gated_env(gate_dir, names[0]),
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:  # one worker holds r00 at the gate while the other does the rest; then Ctrl-C
        wait_for(
            lambda: started(gate_dir) and others_done(out, names), "the manifest to show the others done", proc=proc
        )
        os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and stderr.splitlines()[-1] == "kinect-ukf: interrupted", stderr
    run, files = manifest(out)
    assert run["state"] == "interrupted"
    assert {n: e["status"] for n, e in files.items()} == {names[0]: "pending"} | {n: "done" for n in names[1:]}
    assert not (out / "r00_filtered.csv").exists() and [p for p in out.iterdir() if p.name.endswith(".tmp")] == []

    again = subprocess.run(
        CLI + ["filter", str(inputs), "--exercise", "US", "-o", str(out), "--jobs", "2"],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert again.returncode == 0, again.stderr
    assert statuses(out) == {names[0]: "done"} | {n: "skipped" for n in names[1:]}
    outputs_whole(out, names)


@contextlib.contextmanager
def dask_cluster(tmp_path: Path, env: dict, workers: int = 2):
    """A scheduler and ``workers`` workers (one thread each, under nannies) started here; yields the
    scheduler's address once every worker has joined; all stopped (their process groups) at the end."""
    distributed = pytest.importorskip("distributed")
    scheduler_file = tmp_path / "scheduler.json"
    quiet = {
        "env": env,
        "cwd": tmp_path,
        "start_new_session": True,
        "stdout": subprocess.DEVNULL,
        "stderr": subprocess.DEVNULL,
    }
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "distributed.cli.dask_scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(scheduler_file),
            ],
            **quiet,
        )
    ]
    try:
        wait_for(scheduler_file.exists, "the scheduler to start", proc=procs[0])
        for i in range(workers):
            procs.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "distributed.cli.dask_worker",
                        "--scheduler-file",
                        str(scheduler_file),
                        "--nthreads",
                        "1",
                        "--nworkers",
                        "1",
                        "--local-directory",
                        str(tmp_path / f"w{i}"),
                        "--death-timeout",
                        "60",
                        "--no-dashboard",
                    ],
                    **quiet,
                )
            )
        with distributed.Client(scheduler_file=str(scheduler_file), timeout=120) as client:
            client.wait_for_workers(workers, timeout=180)
            address = client.scheduler.address
        yield address
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
        for proc in reversed(procs):
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def stopped(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_a_dask_cluster_losing_a_worker_still_does_every_file_once(tmp_path):
    """The worker holding r00 is killed (SIGKILL) at the gate; the scheduler gives r00 to another
    worker (or the one its nanny restarts) and the job finishes."""
    gate_dir = tmp_path / "gate"
    gate_dir.mkdir()
    inputs, out, names = dataset(tmp_path, 6)
    env = gated_env(gate_dir, names[0])
    with dask_cluster(tmp_path, env) as address:
        cli = subprocess.Popen(
            CLI + ["filter", str(inputs), "--exercise", "US", "-o", str(out), "--scheduler", address],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            start_new_session=True,
        )
        try:
            victim = wait_for(lambda: started(gate_dir), "a worker to reach the gate", proc=cli)[0]
            os.kill(victim, signal.SIGKILL)
            (gate_dir / "release").touch()
            stdout, stderr = cli.communicate(timeout=240)
        finally:
            stopped(cli)
    assert cli.returncode == 0, stderr
    files = finished_once(gate_dir, out, names)
    assert len(started(gate_dir)) == 2 and files[names[0]]["worker"].split(":")[1] != str(victim)
    assert manifest(out)[0]["executor"] == f"the Dask cluster at {address}"
    assert f"filtered 6 of 6 recordings into {out} in " in stdout and f"with the Dask cluster at {address}" in stdout


def test_ctrl_c_on_a_dask_run_then_a_rerun_finishes_it(tmp_path):
    """Ctrl-C while a worker holds r00 at the gate: exit 130, r00 pending in the manifest. Dask cannot
    stop the running task: released, it finishes r00 on its worker, and its file does not become the
    output (only the run renames a task's staged file into place). The rerun does r00 only (the
    others are complete) and leaves no temporary."""
    gate_dir = tmp_path / "gate"
    gate_dir.mkdir()
    inputs, out, names = dataset(tmp_path, 4)
    env = gated_env(gate_dir, names[0])
    args = CLI + ["filter", str(inputs), "--exercise", "US", "-o", str(out)]
    with dask_cluster(tmp_path, env) as address:
        cli = subprocess.Popen(
            args + ["--scheduler", address],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            start_new_session=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        try:
            wait_for(
                lambda: started(gate_dir) and others_done(out, names), "the manifest to show the others done", proc=cli
            )
            os.killpg(cli.pid, signal.SIGINT)
            _, stderr = cli.communicate(timeout=120)
        finally:
            stopped(cli)
        assert cli.returncode == 130 and stderr.splitlines()[-1] == "kinect-ukf: interrupted", stderr
        run, files = manifest(out)
        assert run["state"] == "interrupted"
        assert {n: e["status"] for n, e in files.items()} == {names[0]: "pending"} | {n: "done" for n in names[1:]}
        (gate_dir / "release").touch()  # the task already running finishes its file on the worker
        wait_for(lambda: "r00.csv" in (gate_dir / "log").read_text().split(), "the cancelled task to finish")
        assert not (out / "r00_filtered.csv").exists()
        again = subprocess.run(args + ["--scheduler", address], capture_output=True, text=True, env=env, timeout=240)
    assert again.returncode == 0, again.stderr
    assert statuses(out) == {names[0]: "done"} | {n: "skipped" for n in names[1:]}
    outputs_whole(out, names)


def test_an_unreachable_scheduler_is_one_line_exit_2(tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    import kinect_ukf_ros.cli.batch as batch

    monkeypatch.setattr(batch, "CONNECT_TIMEOUT_S", 1)
    inputs, out, _ = dataset(tmp_path, 1)
    assert main(["filter", str(inputs), "--exercise", "US", "-o", str(out), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert (
        err.startswith("kinect-ukf: error: tcp://127.0.0.1:9: cannot reach the Dask scheduler: ")
        and err.count("\n") == 1
    )
    assert statuses(out) == {"r00.csv": "pending"} and manifest(out)[0]["state"] == "stopped"


def test_one_run_at_a_time_per_output_folder(tmp_path, capsys):
    from kinect_ukf_ros.io.manifest import folder_lock

    inputs, out, _ = dataset(tmp_path, 1)
    out.mkdir()
    with folder_lock(out):  # as another run would hold it
        assert main(["filter", str(inputs), "--exercise", "US", "-o", str(out)]) == 2
    assert (
        capsys.readouterr().err
        == f"kinect-ukf: error: {out}: another kinect-ukf filter run is writing to this folder\n"
    )
    assert [p.name for p in out.iterdir()] == [f".{MANIFEST}.lock"]


def test_the_temporaries_a_run_removes(tmp_path):
    """An atomic writer's, a cluster task's staged file and the atomic writer's of that; nothing else."""
    from kinect_ukf_ros.cli.batch import staged_output
    from kinect_ukf_ros.io.manifest import remove_temporaries

    output = tmp_path / "r00_filtered.csv"
    staged = Path(staged_output(str(output), "3f2a1b9c0d"))
    left = [".r00_filtered.csv.k2j_3x.tmp", staged.name, f".{staged.name}.a8_bq1.tmp"]
    kept = ["r00_filtered.csv", ".r01_filtered.csv.k2j_3x.tmp", f".{MANIFEST}.lock", ".other.tmp"]
    for name in left + kept:
        (tmp_path / name).write_text("x")
    assert remove_temporaries(tmp_path, ["r00_filtered.csv", MANIFEST]) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(kept)


def _probe_worker():
    import sys

    return signal.getsignal(signal.SIGINT) == signal.SIG_IGN, "kinect_ukf_ros.core.chain_filter" in sys.modules


def test_local_workers_come_with_the_chain_filter_imported_and_ignore_ctrl_c():
    """The pool's workers fork from a server that imported the chain filter once (not one import per
    worker), and ignore SIGINT as spawned workers started in ``children_ignore_sigint`` do."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from kinect_ukf_ros.cli import batch
    from kinect_ukf_ros.core.pipeline import children_ignore_sigint

    context = batch._pool_context()
    if "forkserver" not in multiprocessing.get_all_start_methods():
        assert context.get_start_method() == "spawn"
        return
    assert context.get_start_method() == "forkserver"
    pool = ProcessPoolExecutor(2, mp_context=context, initializer=batch._worker_init)
    try:
        with children_ignore_sigint():
            futures = [pool.submit(_probe_worker) for _ in range(2)]
        assert [f.result(timeout=120) for f in futures] == [(True, True)] * 2
    finally:
        pool.shutdown()
