"""The scenario facts of docs/scenarios.md (mnbv_opt.sim.scenario_facts): each checked against a direct
computation from the loaded scenario."""

import math

import numpy as np
import pytest

from mnbv_opt.errors import InputError
from mnbv_opt.sim import scenario_facts as sf
from mnbv_opt.sim.loop import start_view
from mnbv_opt.sim.scenarios import bundled_scenario, load_scenario

NAMES = ["olympic_rings", "asymmetric_outlier_sim", "swarm", "crossing"]

LONE = """
[scenario]
fps = 30.0
duration_s = 1.0
[camera]
baseline = 0.1
width = 1024
fov_deg = 70.0
speed = 1.0
[start]
center = [0.1, -0.2, 0.3]
radius = 1.5
[filter]
q = 0.1
velocity_std = 0.5
acceleration_std = 1.0
[[targets]]
path = "static"
position = [0.1, -0.2, 0.3]
"""


@pytest.mark.parametrize("name", NAMES)
def test_worst_start_slack_is_the_minimum_over_sampled_starts(name):
    """The worst slack is attained at the point returned (on the sphere), no seeded uniform start
    does worse, and the best of 300 such starts comes within 1 cm of it (it is not loose); the file's
    radius is the rule's: the worst slack there is at least the allowance, 0.5 m closer in it is not."""
    s = bundled_scenario(name)
    f = sf.start_facts(s)
    X0 = s.truth(1)[0]
    assert np.linalg.norm(f["where"] - s.start_center) == pytest.approx(s.start_radius, rel=1e-12)
    # (to rounding: the search evaluates the slack in batches, whose BLAS kernels round differently on
    # different CPUs than the single evaluation here)
    assert start_view(s, f["where"], X0)[1] == pytest.approx(f["worst"], rel=1e-12, abs=1e-15)
    rng = np.random.default_rng(np.random.SeedSequence(7, spawn_key=(NAMES.index(name),)))
    v = np.array([sf.start_slack(s, u, X0=X0) for u in rng.normal(size=(300, 3))])
    assert v.min() >= f["worst"] - 1e-9
    assert v.min() - f["worst"] < 0.01
    assert f["rule_holds"] and f["worst"] >= sf.START_ALLOWANCE > f["worst_closer"]
    assert f["closer_radius"] == s.start_radius - sf.RADIUS_STEP


def test_worst_start_slack_against_a_dense_lattice_and_a_closed_form(tmp_path):
    from mnbv_opt.geometry import fibonacci_sphere

    s = bundled_scenario("olympic_rings")
    worst = sf.worst_start_slack(s, 1.0)[0]
    X0 = s.truth(1)[0]
    dense = min(sf.start_slack(s, u, 1.0, X0) for u in fibonacci_sphere(2000))
    assert worst <= dense + 1e-12 and dense - worst < 2e-3
    # one target at the sphere's centre: seen straight ahead at the radius from every start
    p = tmp_path / "lone.toml"
    p.write_text(LONE)
    lone = load_scenario(p)
    want = float(lone.camera.fov_slacks(np.array([0.0, 0.0, 1.5])).min())
    assert sf.worst_start_slack(lone)[0] == pytest.approx(want, abs=1e-12)


def test_the_allowance_terms_are_the_range_sigma_and_a_frame():
    s = bundled_scenario("olympic_rings")
    f = sf.start_facts(s)
    # the range's standard deviation of a centred target, σ_z = z² √2 σ_px / (f b) to first order
    cam = s.camera
    first_order = 1.5**2 * math.sqrt(2) / (cam.focal * cam.baseline)
    assert sf.range_sigma(cam, 1.5, 1.0) == pytest.approx(first_order, rel=1e-3)
    assert f["frame_motion"] == pytest.approx(0.5 / 30)
    assert f["allowance_paper"] == pytest.approx(4 * sf.range_sigma(cam, 1.5, 1.0) + 0.5 / 30)
    assert f["allowance_file"] < f["allowance_paper"]


def test_swarm_facts_match_a_direct_computation():
    s = bundled_scenario("swarm")
    f = sf.swarm_facts(s)
    X, t = s.truth(), s.times()
    n = s.n
    assert f["count"] == n == 20 and f["pairs"] == n * (n - 1) // 2
    speed = [sum(np.linalg.norm(X[k + 1, i] - X[k, i]) for k in range(len(t) - 1)) / t[-1] for i in range(n)]
    np.testing.assert_allclose(f["mean_speed"], speed, rtol=1e-12)
    closest = {(i, j): np.linalg.norm(X[:, i] - X[:, j], axis=1).min() for i in range(n) for j in range(i + 1, n)}
    assert f["closest"] == pytest.approx(min(closest.values()), rel=1e-12)
    assert f["near_pairs"] == sum(d < 0.10 for d in closest.values())
    X0 = X[0]
    assert f["closest_start"] == pytest.approx(min(np.linalg.norm(X0[i] - X0[j]) for i, j in closest), rel=1e-12)
    for i, p in enumerate(s.targets):
        w = 2 * math.pi * p.frequency
        assert f["jerk"][i] == pytest.approx(math.sqrt(sum((p.amplitude * w**3) ** 2)), rel=1e-12)
        assert f["acceleration"][i] == pytest.approx(math.sqrt(sum((p.amplitude * w**2) ** 2)), rel=1e-12)
        assert f["slowest_period"][i] == pytest.approx(1 / min(p.frequency), rel=1e-12)
        np.testing.assert_array_equal(f["amplitude"][i], p.amplitude)
    np.testing.assert_allclose(f["periods_per_run"], s.duration / f["slowest_period"])
    assert f["spacing"] == pytest.approx((1.6 * 1.6 * 0.8 / 20) ** (1 / 3), rel=1e-12)  # the file's box and count
    assert f["min_separation"] == 0.25
    # the table's overrides are applied: a larger count keeps the first targets
    more = sf.swarm_facts(load_scenario("swarm", ["swarm.count=21"]))
    assert more["count"] == 21 and more["spacing"] < f["spacing"]


def test_crossing_facts_match_the_files_parameters():
    s = bundled_scenario("crossing")
    f = sf.crossing_facts(s)
    A, fr = 0.375, s.targets[0].frequency[0]
    T = 1 / fr
    want = [T / 4 + k * T / 2 for k in range(10) if T / 4 + k * T / 2 <= s.times()[-1]]
    np.testing.assert_allclose(f["meetings"], want, atol=1e-9)
    assert len(want) == 4
    xs = np.array([p.center[0] for p in s.targets])
    assert f["width_max"] == pytest.approx(np.ptp(xs) + 2 * A, abs=1e-9)  # t = 0, the groups at their farthest
    assert f["width_start"] == f["width_max"]
    assert f["width_min"] == pytest.approx(np.ptp(xs), abs=1e-9)  # where they meet
    assert f["start_gap"] == pytest.approx(2 * A - np.ptp(xs), abs=1e-12)
    assert f["shape"]["A"] == pytest.approx({"width": 0.3, "height": 0.25, "plane": 0.1})
    assert f["shape"]["B"] == pytest.approx({"width": 0.3, "height": 0.25, "plane": -0.1})
    np.testing.assert_allclose(f["periods_per_run"], s.duration / T)
    assert f["centroid_drift"] < 1e-12
    w = 2 * math.pi * fr
    assert (f["speed"], f["acceleration"], f["jerk"]) == pytest.approx((A * w, A * w**2, A * w**3))
    X = s.truth()
    frames_min = min(np.linalg.norm(X[:, i] - X[:, j], axis=1).min() for i in range(6) for j in range(i + 1, 6))
    assert 0.2 <= f["closest"] <= frames_min


def test_layout_run_and_noise_facts():
    a = sf.layout_facts(bundled_scenario("asymmetric_outlier_sim"))
    assert a["farthest"] == 4 and a["farthest_distance"] > 1.4
    s = bundled_scenario("olympic_rings")
    f = sf.layout_facts(s)
    pts = s.truth().reshape(-1, 3)
    np.testing.assert_allclose(f["extent"], pts.max(axis=0) - pts.min(axis=0))
    assert f["extent"][0] == pytest.approx(1.6, abs=1e-3)  # 2 (0.55 + 0.25); ring tops at frames
    r = sf.run_facts(s)
    assert (r["frames"], r["warmup_frames"], r["travel"]) == (283, 94, pytest.approx(1 / 30))
    b = sf.motion_bounds(s)
    assert np.allclose(b["jerk"], 0.5**3 / 0.25**2) and b["kinds"] == ("circle",)


def test_the_kinds_render_and_refuse_bad_arguments():
    text = sf.render("scenario-noise", ["olympic_rings", "crossing"])
    lines = text.splitlines()
    assert len(lines) == 4 and lines[2].startswith("| `olympic_rings` | 0.36 |")
    assert sf.render("scenario-run", ["olympic_rings"]).count("\n") == 2
    with pytest.raises(InputError, match="one scenario"):
        sf.render("swarm-facts", ["swarm", "crossing"])
    with pytest.raises(InputError, match="one or more"):
        sf.render("scenario-layout", [])
    with pytest.raises(InputError, match="no swarm targets"):
        sf.render("swarm-facts", ["olympic_rings"])
    with pytest.raises(InputError, match="two labelled target groups"):
        sf.render("crossing-facts", ["swarm"])
    with pytest.raises(InputError, match="no such scenario"):
        sf.render("scenario-run", ["no_such_scenario"])


def test_report_blocks_of_these_kinds(tmp_path):
    from pathlib import Path

    from mnbv_opt.sim import report

    root = Path(__file__).resolve().parents[2]
    assert report.render("scenario-run olympic_rings crossing", root) == sf.render("scenario-run", ["olympic_rings",
                                                                                                   "crossing"])
    # a scenario file relative to the root
    assert "`olympic_rings`" in report.render("scenario-noise problems/olympic_rings.toml", root)
    text = "<!-- report: scenario-run olympic_rings -->\nstale\n<!-- /report -->\n"
    new, changed = report.update_text(text, root)
    assert changed == ["scenario-run olympic_rings"] and "| `olympic_rings` | 9.425 | 283 |" in new
