"""The benchmark suite (``mnbv bench``) runs and reports, and the fast paths it times agree with the
reference paths. No timing assertions: the machine decides the numbers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mnbv_opt.bench import frame, pose, report, suite
from mnbv_opt.cli.app import main
from mnbv_opt.model.filter import MotionModel, filter_bank, initialize, predict, update
from mnbv_opt.model.relative import next_best_view, planner, planner_chunk, planner_pair, sx_trace_h_grad
from mnbv_opt.model.symbolic import camera_graphs

from conftest import random_rotation, random_spd

KEYS = ["relative_nbv", "flow_realization", "nlp_realization", "frame", "monte_carlo", "frame_scaling", "peers",
        "pose_planners", "full_study", "targets", "machine"]
STAT_KEYS = {"median", "p10", "p90", "mean", "n"}


@pytest.fixture(scope="module")
def quick_json(tmp_path_factory):
    """One ``mnbv bench --quick --json`` run through the CLI, parsed."""
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["bench", "--quick", "--json"])
    assert code == 0
    out = buf.getvalue()
    assert out.count("\n") == 1  # exactly one JSON object, one line
    return json.loads(out)


def _is_stats(d):
    return isinstance(d, dict) and STAT_KEYS <= set(d) and 0 <= d["p10"] <= d["median"] <= d["p90"]


def test_quick_json_has_every_item(quick_json):
    d = quick_json
    for k in KEYS:
        assert k in d, k
    assert d["quick"] is True
    assert _is_stats(d["relative_nbv"]["public"]) and _is_stats(d["relative_nbv"]["planner"])
    assert _is_stats(d["flow_realization"]["time"]) and d["flow_realization"]["steps"] > 0
    for k in ("cold", "warm", "warm_same"):
        assert _is_stats(d["nlp_realization"][k]["time"]) and d["nlp_realization"][k]["success"]
    fr = d["frame"]
    assert _is_stats(fr["simulate_run"]["per_frame"]) and _is_stats(fr["composed"]["total"])
    assert set(fr["composed"]) >= {"observe", "filter", "objective", "nbv", "realize_setup", "flow"}
    assert fr["numpy_peer"]["speedup"] > 0
    for w in (1, 2):
        assert d["monte_carlo"][f"workers_{w}"]["frames_per_s"] > 0
    assert d["full_study"]["wall_s"] > 0 and d["full_study"]["how"]
    sc = d["frame_scaling"]
    assert sc["n"] == list(suite.SCALING_N)
    for n in sc["n"]:
        assert _is_stats(sc["simulate_run"][str(n)]["per_frame"]) and _is_stats(sc["composed"][str(n)]["total"])
    pe = d["peers"]
    assert set(pe) == {"numpy_nbv", "numpy_flow", "slsqp", "pymanopt"}
    assert pe["numpy_nbv"]["rk4_steps"][0] == pe["numpy_nbv"]["rk4_steps"][1]
    assert pe["numpy_flow"]["steps"][0] == pe["numpy_flow"]["steps"][1]  # like with like
    assert pe["numpy_nbv"]["ratio_vs_planner"] > 0 and pe["slsqp"]["ratio_vs_cold"] > 0
    assert "ratio" in pe["pymanopt"] or "skipped" in pe["pymanopt"]
    keys = [t["key"] for t in d["targets"]]
    assert keys == [k for k in suite.TARGETS if k not in suite.QUICK_SKIPS]  # --quick: no N = 10, no fresh build
    assert all(isinstance(t["pass"], bool) for t in d["targets"])


def test_human_report(quick_json):
    text = report.format_report(quick_json)
    for word in ("relative NBV", "flow realization", "NLP", "frame", "Monte Carlo", "whole study",
                 "Where the time goes", "Peers", "Pose planners", "direct, one frame ahead", "horizon, N = 2",
                 "Targets"):
        assert word in text, word
    # one verdict per target, the same as in the JSON
    verdicts = [ln.split()[-1] for ln in text.splitlines() if ln.rstrip().endswith(("PASS", "FAIL"))]
    assert verdicts == ["PASS" if t["pass"] else "FAIL" for t in quick_json["targets"]]


def test_quick_pose_planners(quick_json):
    """The pose planners' section of --quick: every planner on the same recorded frames, finite positive
    times, ratios to the paper's planner, fallbacks counted for the NLP planners, the target judged."""
    po = quick_json["pose_planners"]
    assert po["targets"] == 5 and po["frames"] == pose.FRAMES[1] and po["steps"] == list(pose.QUICK_STEPS)
    assert po["max_turn_rad"] == pytest.approx(pose.ANGULAR_SPEED_FACTOR * 1.0 / 1.5 / 30)
    labels = ["mnbv_flow", "mnbv_nlp", "direct", *(f"horizon_{n}" for n in pose.QUICK_STEPS)]
    assert list(po["planners"]) == labels
    for label, d in po["planners"].items():
        assert _is_stats(d["time"]) and d["time"]["median"] > 0 and np.isfinite(d["time"]["p90"]), label
        assert d["frames_timed"] == d["time"]["n"] and 1 <= d["frames_timed"] <= d["frames_recorded"] == po["frames"] - 1
        assert d["first_plan_s"] > 0 and d["ratio_vs_nlp"] > 0 and d["ratio_vs_flow"] > 0
        assert sum(d["statuses"].values()) == d["frames_timed"]
        if label.startswith("mnbv"):
            assert d["fallback_frames"] is None  # no "tried" record
        else:
            assert 0 <= d["fallback_frames"] <= d["solved_frames"] <= d["frames_timed"]
    assert po["planners"]["mnbv_nlp"]["ratio_vs_nlp"] == pytest.approx(1.0)
    assert po["planners"]["mnbv_flow"]["ratio_vs_flow"] == pytest.approx(1.0)
    assert "skipped" in po["build"]
    rp = po["rockit_peer"]  # (the rockit peer of the horizon planner, when rockit is installed)
    if "skipped" not in rp:
        assert list(rp) == [f"horizon_{n}" for n in pose.QUICK_STEPS]
        for d in rp.values():
            assert _is_stats(d["ours"]) and _is_stats(d["peer"]) and d["ratio_of_medians"] > 0, d
            assert sum(d["peer_statuses"].values()) == d["frames_timed"] == d["peer"]["n"]
    assert list(po["closed_loop"]) == [f"horizon_{n}" for n in pose.QUICK_STEPS]
    for d in po["closed_loop"].values():  # the horizon flying its own run
        assert _is_stats(d["time"]) and d["frames"] == d["time"]["n"] >= 1 and d["time"]["median"] > 0
        assert 0 <= d["budget_frames"] <= d["frames"] + 1 and 0 <= d["fallback_frames"] <= d["frames"] + 1
        assert d["iterations_median"] >= 1
    t = {x["key"]: x for x in quick_json["targets"]}
    assert t["direct_warm"]["value"] == po["planners"]["direct"]["time"]["median"]
    assert isinstance(t["direct_warm"]["pass"], bool)


def test_pose_targets_and_build_rows():
    """The pose targets from a full result (fake numbers), and the build table's rows."""
    st = {"median": 2e-3, "p10": 1e-3, "p90": 3e-3, "mean": 2e-3, "n": 3}
    row = {"planner": "x", "time": st, "frames_timed": 3, "frames_recorded": 60, "first_plan_s": 1.0,
           "fallback_build_s": 0.0, "statuses": {"converged": 3}, "fallback_frames": 1, "solved_frames": 3,
           "budget_s": 60.0, "ratio_vs_nlp": 1.0, "ratio_vs_flow": 10.0}
    build = {"first_plan_s": 20.0, "fallback_build_s": 5.0, "total_s": 25.0, "cached_s": 1.0, "process_s": 27.0,
             "oracles_compiled": 2, "libraries": []}
    res = {"scenario": "s", "targets": 5, "frames": 61, "max_turn_rad": 0.04, "recorded_by": "mnbv (flow)",
           "planners": {k: {**row, "planner": k} for k in ("mnbv_flow", "mnbv_nlp", "direct", "horizon_10")},
           "build": {"direct": {**build, "planner": "direct"},
                     "horizon_10": {**build, "total_s": 45.0, "oracles_compiled": 0, "planner": "horizon"}}}
    t = {x["key"]: (x["value"], x["pass"]) for x in report.evaluate_targets({"pose_planners": res})}
    assert t == {"direct_warm": (2e-3, False), "horizon_10_warm": (2e-3, True), "direct_build": (25.0, True),
                 "horizon_10_build": (45.0, False)}
    # a build under the limit that caches nothing (its oracle too large to compile) does not meet "once, cached"
    res["build"]["horizon_10"]["total_s"] = 20.0
    rows = {x["key"]: x for x in report.evaluate_targets({"pose_planners": res})}
    assert rows["horizon_10_build"]["value"] == 20.0 and not rows["horizon_10_build"]["pass"]
    assert "nothing cached" in rows["horizon_10_build"]["target"] and rows["direct_build"]["pass"]
    text = "\n".join(pose.format_pose(res))
    assert "Build + compile" in text and "virtual machine" in text and "timed on the first frames only" in text


def test_script_and_cli_share_options():
    import argparse

    from mnbv_opt.cli.app import build_parser

    p = argparse.ArgumentParser()
    report.add_arguments(p)
    script = {a.dest for a in p._actions} - {"help"}
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices["bench"]
    cli = {a.dest for a in sub._actions} - {"help", "func"}
    assert script == cli == {"quick", "json", "full_study"}


def test_stats_fit_and_targets():
    s = suite.stats([3.0, 1.0, 2.0, 4.0, 5.0])
    assert s["median"] == 3.0 and s["n"] == 5 and s["p10"] < s["median"] < s["p90"]
    f = frame._linear_fit([5, 20, 100, 500], [1e-3 + 1e-5 * n for n in (5, 20, 100, 500)])
    assert f["per_target_s"] == pytest.approx(1e-5) and f["max_rel_residual"] < 1e-9
    fake = {"relative_nbv": {"public": {"median": 40e-6}}, "flow_realization": {"time": {"median": 3e-4}}}
    t = {x["key"]: x["pass"] for x in report.evaluate_targets(fake)}
    assert t == {"relative_nbv": True, "flow_realization": False}
    assert report.fmt_time(2.5e-6) == "2.5 us" and report.fmt_time(0.012) == "12 ms"
    assert report.finite_or_null({"a": [float("inf"), np.float64(1.0)]}) == {"a": [None, 1.0]}


def test_synthetic_scenario_sees_every_target():
    from mnbv_opt.sim.loop import sample_start

    scn = suite.synthetic_scenario(60)
    assert scn.n == 60
    X = scn.truth(3)
    r, R, tries = sample_start(scn, np.random.default_rng(0), X[0])
    assert scn.camera.fov_slacks((X[0] - r) @ R).min() >= scn.start_min_slack


# ----------------------------------------------------------- fast paths against the references
def test_closed_form_trace_gradient_matches_ad(cam, rng):
    import casadi as ca

    p, A = ca.SX.sym("p", 3), ca.SX.sym("A", 3, 3)
    F = ca.Function("f", [p, A], list(sx_trace_h_grad(cam, p, A)))
    G = camera_graphs(cam).h_grad["trace"]
    for _ in range(20):
        Am = random_spd(rng, scale=rng.uniform(1e-5, 1e-3), cond=100)
        pp = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(0.5, 5.0)])
        h1, g1 = (np.array(v).ravel() for v in F(pp, Am))
        h2, g2 = (np.array(v).ravel() for v in G(pp, Am))
        assert h1[0] == pytest.approx(h2[0], rel=1e-12)
        np.testing.assert_allclose(g1, g2, rtol=1e-9, atol=1e-11 * np.linalg.norm(g2))


@pytest.mark.parametrize("criterion", ["trace", "det"])
def test_planner_graphs_match_the_reference_flow(cam, rng, criterion):
    """The hot path's pair and chunk integrate the same flow as CameraGraphs.nbv_pair / nbv_rk4."""
    g = camera_graphs(cam)
    pair, ref = planner_pair(cam, criterion), g.nbv_pair(criterion, 4)
    for _ in range(5):
        A, R = random_spd(rng, 1e-4, 20), random_rotation(rng)
        p0, L = np.array([0.2, -0.1, rng.uniform(1.0, 4.0)]), 0.05
        out = [np.array(v).ravel() for v in pair(p0, R @ A @ R.T, R, L, 1e-10)]
        h0, gn, pa, pb, lb, hb, err, A_rel, ok = out
        want = [np.array(v).ravel() for v in ref(p0, A, L, 1e-10)]
        np.testing.assert_allclose(A_rel.reshape(3, 3, order="F"), A, rtol=1e-12, atol=1e-18)
        assert ok[0] == 1.0
        for a, b in zip((h0, gn, pa, pb, lb, hb), (want[0], want[1], want[2], want[4], want[5], want[6]), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-15)
        assert err[0] == pytest.approx(np.linalg.norm(want[4] - want[2]) / 15, rel=1e-6, abs=1e-15)
        chunk = planner_chunk(cam, criterion, 16)
        y, h = (np.array(v).ravel() for v in chunk(np.r_[p0, 0.0], A, L / 16, 1e-14))
        p_ref, l_ref, h_ref = (np.array(v).ravel() for v in g.nbv_rk4(criterion, 16)(p0, A, L, 1e-14))
        np.testing.assert_allclose(y[:3], p_ref, rtol=0, atol=1e-13)
        assert y[3] == pytest.approx(l_ref[0], rel=1e-12) and h[0] == pytest.approx(h_ref[0], rel=1e-10)


def test_public_fast_path_equals_the_checked_path(cam, rng):
    """next_best_view's compiled input check: valid inputs give the planner's answer on R^T A R,
    invalid ones still raise the Python checks' errors (see tests/test_relative.py)."""
    from mnbv_opt.errors import InputError

    for _ in range(5):
        A, R = random_spd(rng, 1e-4, 20), random_rotation(rng)
        p0 = np.array([0.1, 0.05, rng.uniform(1.0, 4.0)])
        a = next_best_view(cam, A, p0, R, 0.03, tol=1e-9)
        b = planner(cam).solve(p0, R.T @ A @ R, 0.03, 1e-9)
        np.testing.assert_allclose(a.position, b.position, rtol=0, atol=1e-12)
        assert a.iterations == b.iterations
    A, p0 = 1e-4 * np.eye(3), np.array([0.0, 0.0, 2.0])
    bad = [
        (dict(prior=A + np.array([[0, 1e-6, 0], [0, 0, 0], [0, 0, 0]])), "symmetric"),
        (dict(prior=np.diag([1e-4, 1e-4, -1e-8])), "positive definite"),
        (dict(p_start=np.array([0.0, 0.0, np.nan])), "non-finite"),
        (dict(R=np.diag([1.0, -1.0, -1.0]) * 1.001), "not a rotation"),
        (dict(max_travel=np.float64(np.inf)), "max_travel"),
        (dict(max_travel="far"), "max_travel"),
    ]
    for kw, msg in bad:
        args = dict(prior=A, p_start=p0, R=np.eye(3), max_travel=0.03)
        args.update(kw)
        with pytest.raises(InputError, match=msg):
            next_best_view(cam, **args)
    # a 3x3 list and a float32 travel take the Python path and give the same answer
    c = next_best_view(cam, A.tolist(), p0.tolist(), None, np.float32(0.03))
    d = next_best_view(cam, A, p0, None, 0.03)
    np.testing.assert_allclose(c.position, d.position, atol=1e-9)


def test_filter_bank_equals_numpy_filters(rng):
    m = MotionModel(1 / 30, "jerk", 0.13)
    for n in (1, 7):
        bank = filter_bank(m, n)
        f = predict(initialize(rng.normal(size=(n, 3)), np.stack([random_spd(rng) for _ in range(n)]), 0.5, 1.0), m)
        for _ in range(6):
            y = f.x[:, :3] + rng.normal(scale=0.01, size=(n, 3))
            S = np.stack([random_spd(rng, 1e-5) for _ in range(n)])
            obs = rng.random(n) > 0.3
            u, p = bank.step(f, y, S, obs)
            u2 = update(f, y, S, obs)
            p2 = predict(u2, m)
            for a, b in ((u, u2), (p, p2)):
                np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-15)
                np.testing.assert_allclose(a.P, b.P, rtol=1e-10, atol=1e-15 * np.abs(b.P).max())
            f = p
        with pytest.raises(ValueError, match="targets"):
            bank.step(predict(initialize(np.zeros((n + 1, 3)), np.stack([np.eye(3)] * (n + 1))), m), np.zeros((n + 1, 3)),
                      np.stack([np.eye(3)] * (n + 1)))


def test_filter_bank_without_compiler(rng, monkeypatch):
    monkeypatch.setenv("MNBV_COMPILE", "0")
    from mnbv_opt.model.filter import FilterBank

    m = MotionModel(1 / 30, "wiener", 0.5)
    bank = FilterBank(m, 3)
    assert not bank.native
    f = initialize(rng.normal(size=(3, 3)), np.stack([random_spd(rng) for _ in range(3)]))
    y, S = rng.normal(size=(3, 3)), np.stack([random_spd(rng) for _ in range(3)])
    u, p = bank.step(f, y, S)
    np.testing.assert_array_equal(p.P, predict(update(f, y, S), m).P)


def test_pymanopt_peer_stops_at_the_cost_target():
    pytest.importorskip("pymanopt")
    from mnbv_opt.bench.peers import pymanopt_realize
    from mnbv_opt.realize.flow import realize_flow

    _, _, _, spec = suite.olympic_instance()
    target = realize_flow(spec, max_iter=50).psi_hat
    out = pymanopt_realize(spec, max_iterations=2000, cost_target=target)
    assert out.status == "cost_target reached" and out.psi_hat <= target and out.success
    assert out.extra["cost_evaluations"] > 0


def test_numpy_peer_frame_takes_the_same_flow_steps():
    """The frame peer solves the same problems: from the same saved states its NumPy flow takes the
    compiled flow's steps."""
    scn = suite.olympic_scenario()
    T, saved = frame._frame_states(scn, "supremum", 14, peers_at=(6, 12))
    X = scn.truth(14)
    for k in (6, 12):
        peer = frame._peer_frame(scn, "supremum", k, saved[k], X)
        assert peer["flow_steps"] == T["flow_steps"][k - 1]
