"""The filter's noise models from calibration runs (mnbv_opt.sim.tuning): the maximum-likelihood q
recovers a known process noise, the χ² bands are scipy's, the rounding residuals are uniform's, the
log-likelihood is the Gaussian one, the search is deterministic, bad input is refused, and the
saved reports in docs/ are what their tuning.json renders to."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from mnbv_opt.errors import InputError
from mnbv_opt.model.filter import MotionModel, initialize, predict, update
from mnbv_opt.sim.calibration import calibration_runs, default_ranges, observe_runs
from mnbv_opt.sim.measurement import UNIFORM_SIGMA, mean_chi2_band
from mnbv_opt.sim.scenarios import bundled_scenario
from mnbv_opt.sim.tuning import tune_filter
from mnbv_opt.sim.tuning_report import tuning_markdown

ROOT = Path(__file__).resolve().parents[2]
FPS = 30.0


def short(frames: int = 60, warmup: int = 20):
    """The bundled Olympic scenario with short runs (frames, warm-up in frames)."""
    scn = bundled_scenario("olympic_rings")
    return scn.replace(duration=frames / FPS, warmup=warmup / FPS)


def jerk_truth(scn, q: float, frames: int, seed: int) -> np.ndarray:
    """(frames, n, 3) positions of the scenario's targets, started at rest where the scenario starts
    them, then driven by the discrete white-noise-jerk model of intensity q (the filter's own model)."""
    model = MotionModel(scn.dt, "jerk", q)
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(model.W)
    z = np.zeros((scn.n, 9))
    z[:, :3] = scn.truth(1)[0]
    X = np.zeros((frames, scn.n, 3))
    for k in range(frames):
        X[k] = z[:, :3]
        z = z @ model.F.T + rng.normal(size=(scn.n, 9)) @ L.T
    return X


GRID = tuple(np.geomspace(0.01, 10.0, 10))


@pytest.mark.parametrize("q_true", [0.05, 0.5])
def test_maximum_likelihood_recovers_a_known_process_noise(q_true):
    """Targets that move by the filter's own white-noise-jerk model with intensity q*: the chosen q
    is within a factor 2 of q*, strictly inside the grid, and the refinement only improves on the
    grid's best point."""
    scn = short(60, 20)
    X = jerk_truth(scn, q_true, 60, seed=3)
    r = tune_filter(scn, truth=X, ranges=(2.0, 2.5), q_grid=GRID, runs=3, sigmas=())
    assert len(r.tables) == 1 and r.sigma == UNIFORM_SIGMA
    t = r.chosen
    assert not t.at_edge and t.evaluations > 0
    assert q_true / 2 < r.q < 2 * q_true, (r.q, q_true)
    grid_best = max(t.grid, key=lambda f: f.loglik)
    assert t.best.loglik >= grid_best.loglik
    i = t.grid.index(grid_best)
    assert GRID[i - 1] < r.q < GRID[i + 1]


def test_a_static_target_takes_the_smallest_q_of_the_grid():
    """Targets that do not move: the likelihood rises as q falls, down to the grid's edge, which is
    reported (and not refined)."""
    scn = short(45, 15)
    X = np.broadcast_to(scn.truth(1), (45, scn.n, 3)).copy()
    r = tune_filter(scn, truth=X, ranges=(2.0,), q_grid=GRID[:5], runs=2, sigmas=())
    ll = [f.loglik for f in r.chosen.grid]
    assert np.all(np.diff(ll) < 0), ll
    assert r.q == GRID[0] and r.chosen.at_edge and r.chosen.evaluations == 0
    assert r.to_dict()["choice"]["at_edge"] and "edge of the grid" in r.to_markdown()


def test_the_quantization_sigma_is_more_likely_than_one_pixel_and_the_bands_are_scipys():
    """On the scenario's own rings, the rounding residuals have the uniform error's standard deviation
    (within 4 standard errors); the likelihood prefers σ = 1/√12 px to the paper's 1 px at every q;
    with σ = 1 px the filter is pessimistic (NEES and NIS below the band at the largest q); N counts
    every target-frame after the warm-up and the band is scipy's χ² quantiles of 3N over N."""
    scn = short(60, 20)
    r = tune_filter(scn, ranges=(1.5, 2.5), q_grid=(0.1, 0.4, 1.6), runs=2, refine=False)
    res = r.residual
    assert res.samples == 3 * 2 * 2 * scn.n * 60  # every coordinate of every target at every frame of every run
    assert abs(res.std_px - 1 / np.sqrt(12)) < 4 * res.standard_error_px, res
    assert res.consistent and abs(res.mean_px) < 4 * res.std_px / np.sqrt(res.samples)
    fitted, paper = r.tables
    assert fitted.sigma == UNIFORM_SIGMA and paper.sigma == 1.0
    assert all(a.loglik > b.loglik for a, b in zip(fitted.grid, paper.grid, strict=True))
    assert r.samples == 2 * 2 * scn.n * (60 - 20)
    lo, hi = stats.chi2.ppf([0.025, 0.975], df=3 * r.samples) / r.samples
    np.testing.assert_allclose(r.band, (lo, hi), rtol=1e-12)
    assert paper.grid[-1].nees < lo and paper.grid[-1].nis < lo
    assert paper.scenario is not None and paper.scenario.q == scn.q


def test_mean_chi2_band_covers_95_percent_of_means():
    """The band of the mean of N independent χ²(3) values holds 95 % of such means (Monte Carlo with
    4000 replicates: within 1.5 percentage points), for a small N where the χ² is skewed."""
    N = 4
    lo, hi = mean_chi2_band(3, N)
    means = np.random.default_rng(5).chisquare(3, size=(4000, N)).mean(axis=1)
    inside = np.mean((means >= lo) & (means <= hi))
    assert abs(inside - 0.95) < 0.015, inside
    lo99, hi99 = mean_chi2_band(3, N, level=0.99)
    assert lo99 < lo < 3 < hi < hi99
    with pytest.raises(ValueError):
        mean_chi2_band(3, 0)


def test_log_likelihood_is_the_gaussian_innovation_density():
    """One calibration run, a few frames: the pass's log-likelihood, NEES and NIS equal the sums of
    scipy's multivariate normal log-densities and the quadratic forms of the package's filter."""
    scn = short(12, 4)
    q = 0.3
    r = tune_filter(scn, ranges=(2.0,), q_grid=(q,), runs=1, sigmas=(), refine=False)
    cal = calibration_runs(scn, (2.0,), 1)
    from dataclasses import replace

    y, S, seen = observe_runs(replace(scn.camera, pixel_sigma=UNIFORM_SIGMA), cal)
    assert seen.all()
    model = MotionModel(scn.dt, "jerk", q)
    filt = initialize(y[0], S[0], scn.velocity_std, scn.acceleration_std)
    ll = nees = nis = 0.0
    for k in range(1, 12):
        pred = predict(filt, model)
        filt = update(pred, y[k], S[k])
        if k < 4:
            continue
        for i in range(scn.n):
            C = pred.P[i, :3, :3] + S[k, i]
            nu = y[k, i] - pred.x[i, :3]
            ll += stats.multivariate_normal(np.zeros(3), C).logpdf(nu)
            nis += nu @ np.linalg.inv(C) @ nu
            e = filt.x[i, :3] - cal.truth[k, i]
            nees += e @ np.linalg.inv(filt.P[i, :3, :3]) @ e
    f = r.chosen.best
    assert f.samples == 8 * scn.n
    np.testing.assert_allclose([f.loglik, f.nees, f.nis], [ll, nees / f.samples, nis / f.samples], rtol=1e-9)


def test_deterministic_under_the_seed_and_directions_change_with_it():
    scn = short(30, 10)
    kw = dict(ranges=(2.0,), q_grid=(0.2, 0.8), runs=2, refine=False)
    a, b = tune_filter(scn, seed=4, **kw).to_dict(), tune_filter(scn, seed=4, **kw).to_dict()
    c = tune_filter(scn, seed=5, **kw).to_dict()
    for d in (a, b, c):
        d.pop("seconds")
    assert a == b
    assert a["camera_positions_m"] != c["camera_positions_m"] and a["tables"] != c["tables"]


def test_calibration_cameras_look_at_the_centroid_from_the_ranges():
    scn = short(30, 10)
    assert default_ranges(bundled_scenario("olympic_rings")) == pytest.approx((1.5, 2.0, 2.5))
    cal = calibration_runs(scn, (1.5, 2.5), 3, seed=2)
    c = scn.truth(30).reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(cal.centroid, c)
    d = np.linalg.norm(cal.positions - c, axis=1)
    np.testing.assert_allclose(d, [1.5] * 3 + [2.5] * 3)
    np.testing.assert_allclose(cal.rotations[:, :, 2],
                               (c - cal.positions) / d[:, None], atol=1e-12)  # +z toward the centroid
    np.testing.assert_allclose(cal.positions[3:] - c, (cal.positions[:3] - c) * 2.5 / 1.5)  # same directions


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(ranges=(-1.0,)), "ranges must be positive"),
        (dict(ranges=(0.3,)), "no viewing direction"),
        (dict(q_grid=(0.0, 1.0)), "q values must be positive"),
        (dict(q_grid=(1.0, 1.0)), "distinct"),
        (dict(sigmas=(float("nan"),)), "pixel sigmas"),
        (dict(runs=0), "whole number >= 1"),
        (dict(truth=np.zeros((5, 2, 3))), "truth must be"),
    ],
)
def test_bad_input(kw, match):
    with pytest.raises(InputError, match=match):
        tune_filter(short(30, 10), **{"q_grid": (0.2,), "runs": 1, **kw})


def test_warmup_must_leave_frames():
    with pytest.raises(InputError, match="warm-up"):
        tune_filter(short(30, 10).replace(warmup=40 / FPS), ranges=(2.0,), q_grid=(0.2,), runs=1)


@pytest.mark.parametrize("name", ["olympic_rings", "asymmetric_outlier_sim", "swarm", "crossing"])
def test_docs_report_is_what_its_tuning_json_renders(name):
    """docs/tuning/<name>/tuning.md and its copy in docs/tuning.md are the rendering of the saved
    tuning.json (the report was not edited by hand), and the JSON is the bundled scenario's,
    searched with the default settings."""
    folder = ROOT / "docs" / "tuning" / name
    d = json.loads((folder / "tuning.json").read_text())
    text = tuning_markdown(d)
    assert (folder / "tuning.md").read_text() == text
    # docs/tuning.md includes it as a generated block (tests/sim/test_report.py checks the blocks)
    assert f"<!-- report: file docs/tuning/{name}/tuning.md -->" in (ROOT / "docs" / "tuning.md").read_text()
    scn = bundled_scenario(name)
    assert d["scenario"] == scn.name and d["source"] == f"problems/{name}.toml"
    assert d["ranges_m"] == pytest.approx(default_ranges(scn)) and d["frames"] == scn.frames
    assert d["command"] == f"mnbv tune-filter {name} --out docs/tuning/{name}"
    assert d["choice"]["sigma_px"] == pytest.approx(UNIFORM_SIGMA)


def test_a_wiener_scenario_is_searched_in_its_own_form_and_unit():
    scn = short(30, 10).replace(process_noise="wiener")
    r = tune_filter(scn, ranges=(2.0,), q_grid=(0.5, 2.0, 8.0), runs=1, sigmas=(), refine=False)
    assert r.process_noise == "wiener"
    text = r.to_markdown()
    assert "| q ((m/s²)²) |" in text and "Wiener-sequence acceleration" in text and "m²/s⁵" not in text
    jerk = tune_filter(short(30, 10), ranges=(2.0,), q_grid=(0.5, 2.0, 8.0), runs=1, sigmas=(), refine=False)
    assert [f.loglik for f in r.chosen.grid] != [f.loglik for f in jerk.chosen.grid]


@pytest.mark.parametrize("name", ["olympic_rings", "asymmetric_outlier_sim", "swarm", "crossing"])
def test_bundled_scenarios_use_the_tuned_noise_models(name):
    """The scenario's pixel noise and q are the calibration's choice (q to three significant digits)."""
    d = json.loads((ROOT / "docs" / "tuning" / name / "tuning.json").read_text())
    scn = bundled_scenario(name)
    assert scn.camera.pixel_sigma == pytest.approx(d["choice"]["sigma_px"], rel=1e-12)
    assert scn.q == float(f"{d['choice']['q']:.3g}")
    assert f"mnbv tune-filter {name}" in (ROOT / "problems" / f"{name}.toml").read_text()


@pytest.mark.parametrize("name", ["olympic_rings", "asymmetric_outlier_sim", "swarm", "crossing"])
def test_saved_calibration_is_of_the_scenario_as_it_loads_today(name):
    """The calibration cameras saved in tuning.json are where calibration_runs puts them for the
    bundled scenario now. They depend on every path (the centroid of the run, and which directions
    keep all targets in view), so a changed path, e.g. a swarm drawn differently by another NumPy
    build from its [swarm] table, fails here: the noise models must then be tuned again."""
    d = json.loads((ROOT / "docs" / "tuning" / name / "tuning.json").read_text())
    scn = bundled_scenario(name)
    assert d["targets"] == scn.n
    cal = calibration_runs(scn, d["ranges_m"], d["directions"], seed=d["seed"])
    np.testing.assert_allclose(cal.positions, d["camera_positions_m"], rtol=0, atol=1e-9)
