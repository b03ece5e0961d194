"""The hybrid loop and the Monte Carlo driver: observation model, filter fast path, short studies,
reproducibility across workers, saved files, the NLP realization, targets lost from view, the CLI."""

import json

import numpy as np
import pytest

from mnbv_opt.camera import paper_camera
from mnbv_opt.errors import InputError
from mnbv_opt.filter import MotionModel, filter_bank, initialize, predict, update
from mnbv_opt.realization import RealizationSpec
from mnbv_opt.results import load_study, save_study
from mnbv_opt.scenarios import bundled_scenario
from mnbv_opt.simulation import (
    ST_LAST,
    clip_motion,
    fov_slack_min,
    kf_predict,
    kf_update,
    observe,
    observe_numpy,
    predicted_guard,
    run_study,
    safety_margin,
    simulate_run,
)

from conftest import random_rotation, random_spd

FRAMES = 24  # 0.8 s of flight


@pytest.fixture(scope="module")
def scn():
    return bundled_scenario("olympic_rings")


@pytest.fixture(scope="module")
def study(scn):
    return run_study(scn, runs=3, frames=FRAMES, workers=2, progress=False)


# ------------------------------------------------------------------------------ building blocks
@pytest.mark.parametrize("obs", [observe, observe_numpy], ids=["compiled", "numpy"])
def test_observe_matches_the_camera_model(rng, obs):
    cam = paper_camera()
    R = random_rotation(rng)
    r = rng.normal(size=3)
    P = np.column_stack([rng.uniform(-0.4, 0.4, 6), rng.uniform(-0.4, 0.4, 6), rng.uniform(0.8, 2.0, 6)])
    P[5] = [3.0, 0.0, 1.0]  # outside the view
    X = P @ R.T + r
    y, S, vis, slack = obs(cam, r, R, X)
    assert vis.tolist() == [True] * 5 + [False]
    assert np.allclose(slack, cam.fov_slacks(P).min(axis=1))
    px = cam.quantize(cam.project(P[:5]))
    assert np.allclose(y[:5], cam.triangulate(px) @ R.T + r, atol=1e-12)
    J = cam.jacobian(px)
    assert np.allclose(S[:5], R @ J @ cam.Q @ np.swapaxes(J, 1, 2) @ R.T, rtol=1e-12, atol=1e-18)
    assert np.all(np.isfinite(y)) and np.all(np.isfinite(S))
    # behind the camera: not observed, no NaN
    y, S, vis, _ = obs(cam, np.zeros(3), np.eye(3), np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [np.nan, 0.0, 1.0]]))
    assert not vis.any() and np.all(np.isfinite(y)) and np.all(np.isfinite(S))
    assert np.all(y == 0) and np.all(S == np.eye(3))  # the placeholders


def test_compiled_observe_and_guard_agree_with_numpy(rng):
    """The one-call compiled observation and the predicted-target guard (slack, largest covariance
    eigenvalue) against their numpy versions, on many points in and out of the field of view."""
    cam = paper_camera()
    for _ in range(20):
        n = int(rng.integers(1, 40))
        R, r = random_rotation(rng), rng.normal(size=3)
        P = np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-0.5, 4.0, n)])
        X = P @ R.T + r
        a, b = observe(cam, r, R, X), observe_numpy(cam, r, R, X)
        assert np.array_equal(a[2], b[2]) and 0 < a[2].sum() < n or n < 5
        np.testing.assert_allclose(a[3], b[3], rtol=0, atol=1e-14)
        np.testing.assert_allclose(a[0], b[0], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(a[1], b[1], rtol=1e-11, atol=1e-20)
        C = np.stack([random_spd(rng, 1e-4, 10) for _ in range(n)])
        C[0] = 0.3 * np.eye(3)  # isotropic: the closed form's degenerate case
        slack, lam = predicted_guard(cam, r, R, X, C)
        np.testing.assert_allclose(slack, fov_slack_min(cam, (X - r) @ R), rtol=0, atol=1e-14)
        np.testing.assert_allclose(lam, np.linalg.eigvalsh(C)[:, -1], rtol=1e-12)


def test_fast_filter_equals_the_reference(rng):
    n = 6
    y0 = rng.normal(size=(n, 3))
    S0 = np.stack([random_spd(rng, 1e-4) for _ in range(n)])
    f = initialize(y0, S0, 0.5, 1.0)
    m = MotionModel(1 / 30, "jerk", 0.13)
    for _ in range(5):
        a, b = predict(f, m), kf_predict(f, m.F, m.W)
        assert np.allclose(a.x, b.x) and np.allclose(a.P, b.P)
        y = a.x[:, :3] + rng.normal(scale=0.01, size=(n, 3))
        S = np.stack([random_spd(rng, 1e-4) for _ in range(n)])
        obs = rng.random(n) > 0.3
        u1, u2 = update(a, y, S, observed=obs), kf_update(b, y, S, obs)
        assert np.allclose(u1.x, u2.x, rtol=1e-10, atol=1e-14)
        assert np.allclose(u1.P, u2.P, rtol=1e-8, atol=1e-14)
        f = u1


def test_loop_filter_bank_masks_unobserved_targets(rng):
    """The loop's filter stage (filter_bank(...).step): observed targets are updated and predicted as
    by the numpy reference; an unobserved target is not updated, only predicted (bit for bit)."""
    n = 5
    m = MotionModel(1 / 30, "jerk", 0.13)
    bank = filter_bank(m, n)
    f = predict(initialize(rng.normal(size=(n, 3)), np.stack([random_spd(rng, 1e-4) for _ in range(n)]), 0.5, 1.0), m)
    for _ in range(4):
        y = f.x[:, :3] + rng.normal(scale=0.01, size=(n, 3))
        S = np.stack([random_spd(rng, 1e-4) for _ in range(n)])
        obs = np.array([True, False, True, True, False])
        S[~obs] = np.eye(3)  # observe()'s placeholders
        y[~obs] = 0.0
        u, p = bank.step(f, y, S, obs)
        u_ref = kf_update(f, y, S, obs)
        p_ref = kf_predict(u_ref, m.F, m.W)
        assert np.allclose(u.x, u_ref.x, rtol=1e-10, atol=1e-14) and np.allclose(u.P, u_ref.P, rtol=1e-8, atol=1e-14)
        assert np.allclose(p.x, p_ref.x, rtol=1e-10, atol=1e-14) and np.allclose(p.P, p_ref.P, rtol=1e-8, atol=1e-14)
        assert np.array_equal(u.x[~obs], f.x[~obs]) and np.array_equal(u.P[~obs], f.P[~obs])
        f = p


def test_trusted_spec_and_inline_slacks_equal_the_checked_path(rng):
    cam = paper_camera()
    R = random_rotation(rng)
    r = rng.normal(size=3)
    P = np.column_stack([rng.uniform(-0.5, 0.5, 7), rng.uniform(-0.5, 0.5, 7), rng.uniform(-0.5, 2.0, 7)])
    X = P @ R.T + r
    assert np.array_equal(fov_slack_min(cam, (X - r) @ R), cam.fov_slacks((X - r) @ R).min(axis=1))
    args = (cam, r, R, X, X[0], np.array([0.0, 0.0, 1.0]))
    a = RealizationSpec(*args, rho=0.01, gain=0.1, margin=0.02)
    b = RealizationSpec._trusted(*args, 0.01, 0.1, 0.02)
    assert type(b) is RealizationSpec
    for k in ("position", "rotation", "targets", "objective", "view"):
        assert np.array_equal(getattr(a, k), getattr(b, k))
    assert (a.rho, a.gain, a.margin, a.n) == (b.rho, b.gain, b.margin, b.n)


def test_safety_margin_and_clip_motion(scn):
    C = np.stack([np.diag([4e-4, 1e-4, 1e-4]), np.diag([1e-4, 9e-4, 1e-4])])
    assert safety_margin(scn, C) == pytest.approx(3 * 0.03 + scn.margin_floor)
    cam = scn.camera
    X = np.array([[0.0, 0.0, 1.5], [0.3, 0.1, 1.6]])
    spec = RealizationSpec(cam, np.zeros(3), np.eye(3), X, X[0], [0, 0, 1.0], margin=0.01)
    from mnbv_opt.io import look_at_rotation

    r1 = np.array([0.5, 0.0, 0.2])
    R1 = look_at_rotation(r1, X.mean(axis=0))
    r, R, t = clip_motion(spec, r1, R1, 1 / 30)
    assert 0 < t < 1
    assert np.linalg.norm(r) <= 1 / 30 + 1e-12
    assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    assert cam.fov_slacks((X - r) @ R).min() >= 0.01
    r, R, t = clip_motion(spec, np.array([0.01, 0, 0]), R1, 1 / 30)
    assert t == 1.0 and np.allclose(R, R1)


# ------------------------------------------------------------------------------------ the loop
def test_short_study_bounded_and_in_view(study, scn):
    for o in ("supremum", "centroid"):
        runs = study.runs[o]
        assert len(runs) == 3
        for rr in runs:
            assert rr.error.shape == (FRAMES, 5) and np.all(np.isfinite(rr.error))
            assert np.all(np.isfinite(rr.trace)) and np.all(rr.trace > 0)
            assert rr.error.max() < 0.10  # bounded: 10 cm in the worst target-frame
            assert rr.fov_violations == 0
            assert rr.status[-1] == ST_LAST
            assert np.all(rr.travel <= scn.max_travel + 1e-9)
            R = rr.camera_rotation
            assert np.allclose(np.swapaxes(R, 1, 2) @ R, np.eye(3), atol=1e-9)
        # the same starts for both objectives (common random numbers), different across runs
    a, b = study.runs["supremum"], study.runs["centroid"]
    for i in range(3):
        assert np.array_equal(a[i].camera_position[0], b[i].camera_position[0])
    assert not np.allclose(a[0].camera_position[0], a[1].camera_position[0])


def test_results_identical_for_one_and_two_workers(study, scn):
    one = run_study(scn, runs=3, frames=FRAMES, workers=1, progress=False)
    for o in study.runs:
        for x, y in zip(study.runs[o], one.runs[o], strict=True):
            for k in ("error", "trace", "estimate", "camera_position", "camera_rotation", "observed", "status"):
                assert np.array_equal(getattr(x, k), getattr(y, k)), k


def test_seed_changes_the_starts(scn):
    a = simulate_run(scn, "centroid", 0, frames=2, seed=1)
    b = simulate_run(scn, "centroid", 0, frames=2, seed=2)
    assert not np.allclose(a.camera_position[0], b.camera_position[0])


def test_saved_files_reload(study, tmp_path):
    summary = save_study(study, tmp_path)
    s2, arrays = load_study(tmp_path)
    assert s2 == json.loads(json.dumps(summary))
    for o in ("supremum", "centroid"):
        d = np.load(tmp_path / f"{o}.npz")
        assert d["error"].shape == (3, FRAMES, 5)
        assert d["trace"].shape == (3, FRAMES, 5)
        assert d["estimate"].shape == (3, FRAMES, 5, 3)
        assert d["camera_position"].shape == (3, FRAMES, 3)
        assert d["camera_rotation"].shape == (3, FRAMES, 3, 3)
        assert d["truth"].shape == (FRAMES, 5, 3) and d["time"].shape == (FRAMES,)
        assert d["observed"].dtype == bool
        assert np.array_equal(d["error"], arrays[o]["error"])
        s = summary["objectives"][o]
        for key in ("runs", "frames", "final_mean_error_m", "final_max_error_m", "mean_error_m", "fov_violations",
                    "correlation_error_trace", "wall_seconds"):
            assert key in s
        assert s["runs"] == 3 and s["frames"] == FRAMES and s["fov_violations"] == 0
        assert s["final_max_error_m"] >= s["final_mean_error_m"] > 0
        # the summary is recomputed from the saved arrays
        assert s["final_mean_error_m"] == pytest.approx(d["error"][:, -1].mean())


def test_nlp_realization_short_run(scn):
    rr = simulate_run(scn, "supremum", 0, frames=15, realize="nlp")
    assert np.all(np.isfinite(rr.error)) and rr.error.max() < 0.10
    assert rr.fov_violations == 0
    assert np.all(rr.travel <= scn.max_travel + 1e-9)
    assert (rr.status[:-1] <= 3).all()  # every frame realized (possibly clipped), none failed


def test_fast_flow_path_equals_the_checked_realization(scn, monkeypatch):
    """The loop's direct call of the flow's runner gives the same run as realize_flow on a checked
    RealizationSpec with the same inputs (every target in view: the same compiled graph)."""
    from mnbv_opt import simulation

    fast = simulate_run(scn, "centroid", 1, frames=FRAMES)
    monkeypatch.setattr(simulation, "_FAST_FLOW", False)
    slow = simulate_run(scn, "centroid", 1, frames=FRAMES)
    assert fast.observed.all()
    np.testing.assert_array_equal(fast.camera_position, slow.camera_position)
    np.testing.assert_array_equal(fast.camera_rotation, slow.camera_rotation)
    np.testing.assert_array_equal(fast.status, slow.status)
    assert fast.travel[:-1].min() > 0  # the camera moves every frame


def test_target_forced_out_of_view_is_handled(scn):
    X = scn.truth(30).copy()
    # target 4 jumps 10 m sideways (a bolt at a few m/s no longer shakes the camera off: it can
    # rotate as far as it needs within a frame)
    X[8:, 4] += np.array([10.0, 0.0, 0.0])
    rr = simulate_run(scn, "supremum", 0, truth=X)
    lost = ~rr.observed[:, 4]
    assert lost.sum() > 0 and rr.fov_violations == int(lost.sum())
    assert rr.observed[:, :4].all()  # the others stay in view
    assert np.all(np.isfinite(rr.error)) and np.all(np.isfinite(rr.trace)) and np.all(np.isfinite(rr.camera_position))
    k = int(np.argmax(lost))
    assert np.all(np.diff(rr.trace[k:, 4]) > 0)  # the lost target's filter only predicts: its covariance grows


def test_bad_study_options(scn):
    with pytest.raises(InputError):
        run_study(scn, ["best"], runs=1, frames=2, progress=False)
    with pytest.raises(InputError):
        run_study(scn, runs=1, frames=2, realize="teleport", progress=False)
    with pytest.raises(InputError):
        run_study(scn, runs=0, frames=2, progress=False)


def test_dask_local_cluster_matches_local_runs(scn):
    distributed = pytest.importorskip("distributed")
    a = run_study(scn, ["centroid"], runs=3, frames=10, workers=1, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        b = run_study(scn, ["centroid"], runs=3, frames=10, scheduler=cl.scheduler_address, progress=False)
    assert b.scheduler == cl.scheduler_address
    for x, y in zip(a.runs["centroid"], b.runs["centroid"], strict=True):
        assert np.array_equal(x.error, y.error) and np.array_equal(x.camera_rotation, y.camera_rotation)


# ---------------------------------------------------------------------------------------- CLI
def test_cli_simulate_writes_everything(tmp_path, capsys):
    from mnbv_opt.cli import main

    out = tmp_path / "out"
    rc = main(["simulate", "olympic_rings", "--runs", "2", "--frames", "8", "--workers", "1", "--objective",
               "centroid", "--out", str(out), "--quiet", "--seed", "5"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "centroid" in text and "summary.json" in text
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["objectives"]) == ["centroid"] and summary["seed"] == 5
    assert (out / "centroid.npz").is_file() and (out / "fig5_errors_centroid.png").is_file()


def test_cli_errors_are_one_line(tmp_path, capsys):
    from mnbv_opt.cli import main

    assert main(["simulate", str(tmp_path / "nope.toml"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no such scenario" in err and len(err.splitlines()) == 1
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario]\nfps = 30.0\nduration_s = 1.0\nbogus = 1\n")
    assert main(["simulate", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown key 'bogus'" in err and len(err.splitlines()) == 1
    assert main(["simulate", "olympic_rings", "--runs", "0"]) == 2
