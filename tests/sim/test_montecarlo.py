"""Monte Carlo studies that lose no work: runs on disk as they finish, resume, prompt interrupts,
Dask faults (a killed worker, a lost scheduler, no worker, a malformed address)."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from mnbv_opt.errors import InputError
from mnbv_opt.sim import montecarlo, store
from mnbv_opt.sim.montecarlo import StudyInterrupted, run_study
from mnbv_opt.sim.scenarios import bundled_scenario

ROOT = Path(__file__).resolve().parents[2]
KEYS = ("error", "trace", "estimate", "camera_position", "camera_rotation", "observed", "fov_slack", "margin", "status",
        "travel")


@pytest.fixture(scope="module")
def scn():
    return bundled_scenario("olympic_rings")


def same_runs(a, b):
    assert a.runs.keys() == b.runs.keys()
    for o in a.runs:
        for x, y in zip(a.runs[o], b.runs[o], strict=True):
            for k in KEYS:
                np.testing.assert_array_equal(getattr(x, k), getattr(y, k), err_msg=f"{o} run {x.run} {k}")


def cli(*args, **kw):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "mnbv_opt", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, **kw)


def wait_for(cond, timeout=120.0):
    t_end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > t_end:
            raise AssertionError("timed out")
        time.sleep(0.05)


# --------------------------------------------------------------------------------- no lost work
def test_interrupted_study_resumes_to_the_same_result(scn, tmp_path, monkeypatch):
    ref = run_study(scn, runs=4, frames=12, workers=1, progress=False)
    real = montecarlo._task
    calls = []

    def interrupted_after_three(t, stop=None):
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append(t.run)
        return real(t, stop)

    monkeypatch.setattr(montecarlo, "_task", interrupted_after_three)
    with pytest.raises(StudyInterrupted, match=r"after 3 of 8 runs; kept in .* \(continue with --resume\)"):
        run_study(scn, runs=4, frames=12, workers=1, progress=False, out_dir=tmp_path)
    monkeypatch.setattr(montecarlo, "_task", real)
    assert sorted(p.name for p in (tmp_path / "runs" / "supremum").glob("*.npz")) == [
        "run_00000.npz", "run_00001.npz", "run_00002.npz"]
    assert not list(tmp_path.rglob("*.tmp"))  # every file complete or absent
    with pytest.raises(InputError, match="use --resume to continue it or --force"):
        run_study(scn, runs=4, frames=12, workers=1, progress=False, out_dir=tmp_path)
    resumed = run_study(scn, runs=4, frames=12, workers=2, progress=False, out_dir=tmp_path, resume=True)
    assert resumed.resumed == 3
    same_runs(ref, resumed)


def test_other_studies_are_refused_or_replaced(scn, tmp_path):
    run_study(scn, ["centroid"], runs=2, frames=6, workers=1, progress=False, out_dir=tmp_path)
    with pytest.raises(InputError, match=r"holds another study \(objectives \['centroid'\] -> \['supremum'\]\)"):
        run_study(scn, ["supremum"], runs=2, frames=6, workers=1, progress=False, out_dir=tmp_path, resume=True)
    (tmp_path / "notes.txt").write_text("mine")
    st = run_study(scn, ["supremum"], runs=2, frames=6, workers=1, progress=False, out_dir=tmp_path, force=True)
    assert list(st.runs) == ["supremum"] and not (tmp_path / "runs" / "centroid").exists()
    assert (tmp_path / "notes.txt").read_text() == "mine"  # nothing but the study's files is removed
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    with pytest.raises(InputError, match="is a file, not a folder"):
        run_study(scn, runs=1, frames=2, workers=1, progress=False, out_dir=a_file)
    with pytest.raises(InputError, match="need an output folder"):
        run_study(scn, runs=1, frames=2, workers=1, progress=False, resume=True)


def test_unwritable_output_is_refused_before_any_work(tmp_path):
    if os.geteuid() == 0:  # root writes anywhere: a path below a file stands in for an unwritable place
        (tmp_path / "f").write_text("")
        bad = tmp_path / "f" / "out"
    else:
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        bad = ro / "out"
    t0 = time.perf_counter()
    with pytest.raises(InputError, match="--out .*: (cannot write there|is a file)"):
        store.check_writable(bad)
    assert time.perf_counter() - t0 < 1


def test_summary_lists_exactly_this_studys_files(tmp_path):
    p = cli("simulate", "olympic_rings", "--runs", "2", "--frames", "6", "--workers", "1", "--objective", "centroid",
            "--out", str(tmp_path), "--quiet")
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    import json

    s = json.loads((tmp_path / "summary.json").read_text())
    on_disk = sorted(f.name for f in tmp_path.iterdir() if f.is_file() and f.name != "study.json")
    assert sorted(s["files"]) == on_disk and "supremum.npz" not in s["files"]


# ----------------------------------------------------------------------------- prompt interrupts
@pytest.mark.parametrize("workers", [2, 1])
def test_ctrl_c_ends_the_study_promptly_and_keeps_the_finished_runs(scn, tmp_path, workers):
    """Ctrl-C to the process group, as a terminal sends it: exit 130 within seconds, one line on
    stderr, no solver warning, the finished runs on disk; --resume then completes the study with the
    numbers of an uninterrupted one."""
    args = ["simulate", "olympic_rings", "--objective", "supremum", "--realization", "nlp", "--runs", "16", "--frames",
            "40", "--workers", str(workers), "--out", str(tmp_path), "--quiet", "--no-plots"]
    # SIGINT at its default in the study, as a terminal starts it (a test run in the background of a
    # non-interactive shell has SIGINT ignored, and an ignored SIGINT is inherited across exec)
    p = cli(*args, start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    runs = tmp_path / "runs" / "supremum"
    wait_for(lambda: runs.is_dir() and len(list(runs.glob("*.npz"))) >= 1 or p.poll() is not None)
    assert p.poll() is None, p.communicate()
    t0 = time.monotonic()
    os.killpg(p.pid, signal.SIGINT)
    out, err = p.communicate(timeout=60)
    latency = time.monotonic() - t0
    print(f"interrupt latency with {workers} worker(s): {latency:.2f} s")
    assert p.returncode == 130, err
    assert len(err.strip().splitlines()) == 1 and "interrupted after" in err and "--resume" in err, err
    assert "WARNING" not in err + out and "Traceback" not in err
    assert latency < 5.0
    kept = len(list(runs.glob("*.npz")))
    assert 1 <= kept < 16 and not list(tmp_path.rglob("*.tmp"))
    q = cli(*args, "--resume")
    out, err = q.communicate(timeout=600)
    assert q.returncode == 0, err
    resumed = store.load_run(runs / "run_00015.npz")
    ref = run_study(scn, ["supremum"], runs=16, frames=40, workers=2, realization="nlp", progress=False)
    for i in range(16):
        got = store.load_run(runs / f"run_{i:05d}.npz")
        for k in KEYS:
            np.testing.assert_array_equal(getattr(got, k), getattr(ref.runs["supremum"][i], k))
    assert resumed.run == 15


# ------------------------------------------------------------------------------------ Dask faults
distributed = pytest.importorskip("distributed")


def test_a_killed_worker_does_not_change_the_numbers(scn, tmp_path):
    ref = run_study(scn, ["centroid"], runs=8, frames=40, workers=1, realization="nlp", progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        with distributed.Client(cl) as c:
            pids = c.run(os.getpid)
        box = {}

        def study():
            box["st"] = run_study(scn, ["centroid"], runs=8, frames=40, realization="nlp", scheduler=cl.scheduler_address,
                                  progress=False, out_dir=tmp_path)

        th = threading.Thread(target=study)
        th.start()
        wait_for(lambda: len(list((tmp_path / "runs" / "centroid").glob("*.npz"))) >= 1 if (tmp_path / "runs").exists()
                 else False)
        os.kill(next(iter(pids.values())), signal.SIGKILL)  # the nanny restarts it; its runs are retried
        th.join(timeout=600)
    assert "st" in box
    same_runs(ref, box["st"])


def _scheduler(port):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port",
                             str(port), "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=env)


def _free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_no_worker_and_malformed_addresses(tmp_path):
    port = _free_port()
    sched = _scheduler(port)
    try:
        addr = f"tcp://127.0.0.1:{port}"
        wait_for(lambda: distributed_ready(addr), 30)
        p = cli("simulate", "olympic_rings", "--runs", "1", "--frames", "4", "--scheduler", addr, "--worker-timeout", "2",
                "--out", str(tmp_path / "a"), "--quiet")
        out, err = p.communicate(timeout=120)
        assert p.returncode == 1 and len(err.strip().splitlines()) == 1 and "no Dask worker connected" in err, err
    finally:
        sched.terminate()
        sched.wait(timeout=30)
    for bad in ("bogus://x:1", "tcp://127.0.0.1:notaport"):
        p = cli("simulate", "olympic_rings", "--runs", "1", "--frames", "4", "--scheduler", bad, "--out",
                str(tmp_path / "b"), "--quiet", "--force")
        out, err = p.communicate(timeout=120)
        assert p.returncode == 2 and len(err.strip().splitlines()) == 1 and "not a scheduler address" in err, err


def distributed_ready(addr):
    try:
        with distributed.Client(addr, timeout="2s"):
            return True
    except (OSError, TimeoutError):
        return False


def test_a_lost_scheduler_keeps_the_finished_runs(tmp_path):
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    sched = _scheduler(port)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    worker = None
    try:
        wait_for(lambda: distributed_ready(addr), 30)
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", addr, "--nworkers", "1",
                                   "--nthreads", "1", "--no-dashboard"], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, env=env)
        p = cli("simulate", "olympic_rings", "--objective", "supremum", "--realization", "nlp", "--runs", "30",
                "--frames", "40", "--scheduler", addr, "--out", str(tmp_path), "--quiet", "--no-plots")
        runs = tmp_path / "runs" / "supremum"
        wait_for(lambda: runs.is_dir() and len(list(runs.glob("*.npz"))) >= 1 or p.poll() is not None, 180)
        sched.kill()
        out, err = p.communicate(timeout=120)
        assert p.returncode == 1, err
        assert len(err.strip().splitlines()) == 1 and "lost the Dask scheduler" in err and "--resume" in err, err
        assert len(list(runs.glob("*.npz"))) >= 1
    finally:
        for proc in (worker, sched):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)


def test_summary_records_the_clusters_worker_count(scn):
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        st = run_study(scn, ["centroid"], runs=2, frames=4, workers=7, scheduler=cl.scheduler_address, progress=False)
    assert st.workers == 2
