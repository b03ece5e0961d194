"""Scenario files: the bundled scenarios (Olympic rings, asymmetric set, swarm, crossing groups), trajectories,
the sines path and the seeded swarm, and strict loading."""

import math

import numpy as np
import pytest

from mnbv_opt.errors import InputError
from mnbv_opt.sim.loop import sample_start, simulate_run
from mnbv_opt.sim.scenario_facts import START_ALLOWANCE
from mnbv_opt.sim.scenarios import bundled_scenario, load_scenario, problems_dir, resolve_scenario

MINIMAL = """
[scenario]
fps = 30.0
duration_s = 1.0
[camera]
baseline = 0.1
width = 1024
fov_deg = 70.0
speed = 1.0
[start]
radius = 1.5
[filter]
q = 0.1
velocity_std = 0.5
acceleration_std = 1.0
[[targets]]
path = "circle"
center = [0.0, 0.0, 0.0]
radius = 0.25
speed = 0.5
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_olympic_rings_is_the_papers_setup():
    s = bundled_scenario("olympic_rings")
    cam = s.camera
    assert (cam.width, cam.baseline, cam.fov_deg) == (1024, 0.10, 70.0)
    assert cam.pixel_sigma == pytest.approx(1 / 12**0.5, rel=1e-12)  # ours: the rounding error's (docs/tuning.md)
    o = s.planner_options
    assert s.planner == "mnbv" and o.realization == "flow"
    assert (o.rho, o.gain, s.fps, s.camera_speed, s.runs, o.criterion) == (1e-2, 0.1, 30.0, 1.0, 100, "trace")
    assert s.max_travel == pytest.approx(1 / 30)
    assert s.n == 5
    assert all(p.kind == "circle" and p.speed == 0.5 for p in s.targets)
    assert [p.direction for p in s.targets] == [1, 1, 1, -1, -1]  # three upper ccw, two lower cw
    assert s.frames == 283 and s.warmup_frames == 94
    assert set(s.objectives) == {"supremum", "centroid"}


def test_olympic_trajectories_speed_and_direction():
    s = bundled_scenario("olympic_rings")
    X = s.truth()
    v = np.diff(X, axis=0) * s.fps
    speed = np.linalg.norm(v, axis=2)
    assert np.allclose(speed, 0.5, rtol=1e-3)
    # the ring plane is y = 0; seen from -y (x right, z up) a counter-clockwise turn has
    # angular momentum along u x v = x × z = -y
    for i, p in enumerate(s.targets):
        rel = X[:-1, i] - p.center
        L = np.cross(rel, v[:, i]).mean(axis=0)
        assert np.sign(-L[1]) == p.direction
        assert np.allclose(X[:, i, 1], 0.0)
    # upper ring centres above the lower ones; the formation is centred at the origin
    centers = np.array([p.center for p in s.targets])
    assert centers[:3, 2].min() > centers[3:, 2].max()
    assert np.allclose(centers.mean(axis=0), 0.0, atol=1e-12)


@pytest.mark.parametrize("name", ["olympic_rings", "asymmetric_outlier_sim", "swarm", "crossing"])
def test_every_start_sees_every_target(name):
    s = bundled_scenario(name)
    X0 = s.truth(2)[0]
    for i in range(300):
        rng = np.random.default_rng(np.random.SeedSequence(s.seed, spawn_key=(i,)))
        r, R, tries = sample_start(s, rng, X0)
        assert tries == 1  # the radius is chosen so that no start is rejected
        assert np.linalg.norm(r - s.start_center) == pytest.approx(s.start_radius)
        slack = s.camera.fov_slacks((X0 - r) @ R).min()
        assert slack >= START_ALLOWANCE  # the start-radius rule's allowance, 0.2 m (docs/scenarios.md)
        # oriented toward the centroid
        c = X0.mean(axis=0)
        assert np.allclose(R[:, 2], (c - r) / np.linalg.norm(c - r))


def test_asymmetric_scenario_has_an_outlier():
    s = bundled_scenario("asymmetric_outlier_sim")
    centers = np.array([p.center for p in s.targets])
    d = np.linalg.norm(centers - centers[:4].mean(axis=0), axis=1)
    assert d[4] > 1.4 and np.all(d[:4] < 0.5)


def test_resolve_by_name_and_path(tmp_path):
    assert resolve_scenario("olympic_rings").name == "olympic_rings"
    assert resolve_scenario(str(problems_dir() / "olympic_rings.toml")).n == 5
    with pytest.raises(InputError, match="no such scenario"):
        resolve_scenario(str(tmp_path / "missing.toml"))


def test_minimal_file_and_defaults(tmp_path):
    s = load_scenario(write(tmp_path, MINIMAL))
    assert s.name == "s" and s.frames == 30 and s.realization == "flow" and s.margin_sigmas == 3.0
    assert s.targets[0].direction == 1


@pytest.mark.parametrize(
    "edit, match",
    [
        (("[scenario]\n", "[scenario]\nfoo = 1\n"), "unknown key 'foo'"),
        (("speed = 1.0\n", "speed = 1.0\nzoom = 2\n"), r"\[camera\]: unknown key 'zoom'"),
        (("speed = 0.5\n", "speed = 0.5\ncolour = 'red'\n"), r"\[\[targets\]\] #1: unknown key 'colour'"),
        (("radius = 0.25", "radius = -0.25"), "'radius' must be positive"),
        (("fps = 30.0", "fps = 'fast'"), "'fps' must be a number"),
        (("speed = 0.5\n", "speed = 0.5\ndirection = 'up'\n"), "'direction' must be one of"),
        (("center = [0.0, 0.0, 0.0]", "center = [0.0, 0.0]"), "'center' must have shape"),
        (("[scenario]\n", "[scenario]\nwarmup_s = 2.0\n"), "'warmup_s'"),
        (("q = 0.1", "q = 0.1\nprocess_noise = 'pink'"), "'process_noise' must be one of"),
        (("[scenario]\n", "[scenario]\nobjectives = ['best']\n"), "'objectives'"),
        (("speed = 0.5\n", "speed = 0.5\naxes = [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]\n"), "non-parallel"),
        (("path = \"circle\"", "path = \"spiral\""), "'path' must be one of"),
        (("[start]\nradius = 1.5", "[start]"), "missing key 'radius'"),
    ],
)
def test_bad_files_give_one_line_input_errors(tmp_path, edit, match):
    text = MINIMAL.replace(*edit, 1)
    assert text != MINIMAL
    p = write(tmp_path, text)
    with pytest.raises(InputError, match=match) as e:
        load_scenario(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg


def test_missing_tables_and_files(tmp_path):
    with pytest.raises(InputError, match="nope.toml: no such scenario file"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(InputError, match="invalid TOML"):
        load_scenario(write(tmp_path, "[scenario\n"))
    no_targets = MINIMAL[: MINIMAL.index("[[targets]]")]
    with pytest.raises(InputError, match="no \\[\\[targets\\]\\]"):
        load_scenario(write(tmp_path, no_targets))
    with pytest.raises(InputError, match=r"missing table \[scenario\]"):
        load_scenario(write(tmp_path, MINIMAL.replace("[scenario]\nfps = 30.0\nduration_s = 1.0\n", "")))


def test_static_and_line_paths(tmp_path):
    text = MINIMAL + '\n[[targets]]\npath = "static"\nposition = [0.1, 0.2, 0.3]\n' \
        '\n[[targets]]\npath = "line"\nposition = [0.0, 0.0, 0.0]\nvelocity = [0.3, 0.0, 0.0]\n'
    s = load_scenario(write(tmp_path, text))
    X = s.truth()
    assert np.allclose(X[:, 1], [0.1, 0.2, 0.3])
    assert np.allclose(X[-1, 2], [0.3 * (s.frames - 1) / s.fps, 0, 0])


def test_camera_values_are_checked_with_the_file_named(tmp_path):
    for old, new, match in [
        ("fov_deg = 70.0", "fov_deg = 175.0", r"\[camera\]: camera field of view must be in \(0, 170\) degrees"),
        ("width = 1024", "width = 1024.5", r"\[camera\]: camera width must be a whole number of pixels"),
        ("width = 1024", "width = 4", r"\[camera\]: camera width must be at least 8 pixels"),
    ]:
        f = write(tmp_path, MINIMAL.replace(old, new))
        with pytest.raises(InputError, match=match) as exc:
            load_scenario(f)
        assert str(exc.value).startswith(str(f))


def test_load_scenario_takes_bundled_names_and_refuses_problem_files(tmp_path):
    assert load_scenario("olympic_rings").name == "olympic_rings"  # a bundled name, as Problem.from_toml takes
    assert load_scenario("olympic_rings").source == str(problems_dir() / "olympic_rings.toml")
    for arg in ("olympic_instance", str(problems_dir() / "single_target.toml")):
        with pytest.raises(InputError, match=r"is a problem file \(one instance, no \[scenario\] table\), not a "
                           r"simulation scenario; solve it with 'mnbv solve'"):
            load_scenario(arg)
        with pytest.raises(InputError, match="is a problem file"):
            resolve_scenario(arg)
    with pytest.raises(InputError, match="no_such_scenario: no such scenario file"):
        load_scenario("no_such_scenario")
    with pytest.raises(InputError, match="is a directory"):
        load_scenario(tmp_path)
    with pytest.raises(InputError, match=r"missing table \[scenario\]"):
        load_scenario(write(tmp_path, "x = 1\n"))


def test_simulate_names_a_problem_file(capsys):
    from mnbv_opt.cli.app import main

    code = main(["simulate", "olympic_instance", "--frames", "2", "--runs", "1", "--workers", "1", "--no-plots",
                 "--quiet"])
    out, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1
    assert "olympic_instance.toml: is a problem file" in err and "mnbv solve" in err


def test_ipopt_options_checked_on_load_even_for_the_flow(tmp_path):
    """[planner.nlp.ipopt] is checked against Ipopt's options when the file is read, whichever
    realization the scenario runs (here the flow)."""
    f = write(tmp_path, MINIMAL + '\n[planner]\nrealization = "flow"\n[planner.nlp.ipopt]\nmu_strategy = "fastest"\n')
    with pytest.raises(InputError, match=r"\[planner\] \[nlp\] \[ipopt\]: Ipopt option 'mu_strategy': 'fastest' is "
                       r"not a valid setting \(valid: monotone, adaptive\)"):
        load_scenario(f)
    f = write(tmp_path, MINIMAL + "\n[planner.nlp.ipopt]\nmax_iter = 2.5\n")
    with pytest.raises(InputError, match="Ipopt option 'max_iter' must be a whole number, got 2.5"):
        load_scenario(f)


def test_numbers_beyond_1e9_are_refused(tmp_path):
    f = write(tmp_path, MINIMAL.replace("radius = 1.5", "radius = 1e300"))
    with pytest.raises(InputError, match=r"\[start\]: 'radius' must be within ±1e\+09, got 1e\+300"):
        load_scenario(f)
    f = write(tmp_path, MINIMAL.replace("center = [0.0, 0.0, 0.0]", "center = [0.0, 2e9, 0.0]"))
    with pytest.raises(InputError, match=r"'center' has an entry beyond ±1e\+09"):
        load_scenario(f)


def test_frame_rate_and_circle_radius_bounds(tmp_path):
    """Found by fuzzing: fps = 1e-300 overflowed the motion model's Δt⁵, a circle of radius 5e-324
    gave an infinite angular rate; both are refused with the bound."""
    f = write(tmp_path, MINIMAL.replace("fps = 30.0", "fps = 1e-300"))
    with pytest.raises(InputError, match=r"\[scenario\]: 'fps' must be between 0.001 and 1e\+06 frames per second"):
        load_scenario(f)
    f = write(tmp_path, MINIMAL.replace("radius = 0.25", "radius = 5e-324"))
    with pytest.raises(InputError, match=r"\[\[targets\]\] #1: 'radius' must be at least 1e-06 m"):
        load_scenario(f)


def test_targets_beyond_the_stereo_range_are_refused(tmp_path):
    """Found by fuzzing: a target 100 m away was in view but its disparity rounded to 0 px, and the
    loop stopped with 'targets [0] not seen at the first frame' (exit 1). f·b = 73.1 m here."""
    f = write(tmp_path, MINIMAL.replace("center = [0.0, 0.0, 0.0]\nradius = 0.25", "center = [0.0, 0.0, 100.0]\nradius = 0.25"))
    with pytest.raises(InputError, match=r"target 0 starts up to 101.5 m from the start sphere, beyond the stereo range "
                       r"f·b = 73.12 m"):
        load_scenario(f)
    ok = write(tmp_path, MINIMAL.replace("center = [0.0, 0.0, 0.0]\nradius = 0.25", "center = [0.0, 0.0, 70.0]\nradius = 0.25"))
    assert load_scenario(ok).n == 1


# -------------------------------------------------------------------------- overrides (--set)
def test_overrides_change_the_loaded_values_and_are_recorded():
    base = bundled_scenario("olympic_rings")
    sets = ["filter.q=0.4", "camera.pixel_sigma=0.288675", "planner.rho=1e-3", 'planner.realization="nlp"',
            "scenario.runs=40"]
    s = load_scenario("olympic_rings", sets)
    assert (s.q, s.camera.pixel_sigma, s.planner_options.rho, s.realization, s.runs) == (0.4, 0.288675, 1e-3, "nlp", 40)
    assert s.overrides == (("filter.q", 0.4), ("camera.pixel_sigma", 0.288675), ("planner.rho", 0.001),
                           ("planner.realization", "nlp"), ("scenario.runs", 40))
    # everything not overridden is the file's
    assert (s.fps, s.duration, s.planner_options.gain, s.n, s.seed) == (base.fps, base.duration, base.planner_options.gain,
                                                                        base.n, base.seed)
    assert base.overrides == ()
    # a mapping of Python values, the shell's unquoted string, bundled_scenario and resolve_scenario: the same
    same = [bundled_scenario("olympic_rings", {"filter.q": 0.4, "planner.realization": "nlp"}),
            resolve_scenario("olympic_rings", ["filter.q=0.4", "planner.realization=nlp"]),
            load_scenario("olympic_rings", [("filter.q", np.float64(0.4)), ("planner.realization", "nlp")])]
    assert all((x.q, x.realization, x.overrides) == (0.4, "nlp", (("filter.q", 0.4), ("planner.realization", "nlp")))
               for x in same)


def test_overrides_may_create_a_table_the_file_lacks(tmp_path):
    s = load_scenario("olympic_rings", ["planner.flow.max_iter=50", "planner.nlp.ipopt.max_iter=7"])
    assert s.planner_options.flow.max_iter == 50
    assert bundled_scenario("olympic_rings").planner_options.flow.max_iter != 50
    m = load_scenario(write(tmp_path, MINIMAL), ["planner.rho=0.002", "scenario.seed=9"])  # no [planner] in the file
    assert (m.planner_options.rho, m.seed) == (0.002, 9)


def test_overrides_change_the_fingerprint():
    from mnbv_opt.sim import store

    def fp(scn):
        return store.fingerprint(scn, seed=1, frames=12, realization="flow", objectives=("centroid",), runs=2)

    base = fp(bundled_scenario("olympic_rings"))
    q = fp(load_scenario("olympic_rings", ["filter.q=0.4"]))
    assert base["overrides"] == {} and q["overrides"] == {"filter.q": 0.4}
    assert q["digest"] != base["digest"]
    assert fp(load_scenario("olympic_rings", {"filter.q": 0.4}))["digest"] == q["digest"]
    assert fp(load_scenario("olympic_rings", ["filter.q=0.5"]))["digest"] != q["digest"]


@pytest.mark.parametrize(
    "override, match",
    [
        ("filter.qq=1", r"olympic_rings.toml \[filter\]: unknown key 'qq' \(overrides: filter.qq=1\)"),
        ("nosuch.key=1", r"olympic_rings.toml: unknown key 'nosuch'"),
        ("filter.q=abc", r"\[filter\]: 'q' must be a number, got 'abc'"),
        ('filter.q="0.4"', r"\[filter\]: 'q' must be a number, got '0.4'"),
        ("filter.q=-1", r"\[filter\]: 'q' must be >= 0"),
        ("scenario.warmup_s=100", r"'warmup_s' \(100.0\) must be shorter than 'duration_s'"),
        ("planner.realization=bogus", "unknown realization 'bogus'"),
        ("planner.flow.nosuch=1", "nosuch"),
        ("filter.q=[1", r"filter.q=\[1: '\[1' is not a TOML value"),
        ("filter.q=", "'' is not a TOML value"),
        ("filter.q.x=1", r"filter.q.x=1: 'filter.q' is a float, not a table"),
        ("targets.speed=1", r"'targets' is an array of tables, not a table"),
        ("filter.q", r"'filter.q': expected KEY=VALUE"),
        ("=1", "is not a dotted TOML key"),
        ("filter..q=1", "is not a dotted TOML key"),
    ],
)
def test_bad_overrides_give_one_line_input_errors(override, match):
    with pytest.raises(InputError, match=match) as e:
        load_scenario("olympic_rings", [override])
    assert "\n" not in str(e.value)


def test_a_key_overridden_twice_is_refused():
    with pytest.raises(InputError, match="filter.q: given twice"):
        load_scenario("olympic_rings", ["filter.q=1", 'filter."q"=2'])


def test_angular_speed_is_optional_and_checked():
    import math

    scn = load_scenario("olympic_rings")
    assert scn.camera_angular_speed == math.inf and scn.max_turn == math.inf
    capped = load_scenario("olympic_rings", {"camera.angular_speed": 60.0})
    assert capped.max_turn == pytest.approx(math.radians(60.0) / capped.fps, rel=1e-15)
    for bad in (0.0, -5.0, "fast"):
        with pytest.raises(InputError, match="angular_speed"):
            load_scenario("olympic_rings", {"camera.angular_speed": bad})


# ------------------------------------------------------------------------------- the sines path
SINES = """
[[targets]]
path = "sines"
center = [0.1, -0.2, 0.3]
amplitude = [0.3, 0.2, 0.1]
frequency = [0.2, 0.35, 0.5]
phase_deg = [0.0, 90.0, 200.0]
"""


def sines_path(amplitude, frequency, phase_deg=(0.0, 0.0, 0.0), center=(0.0, 0.0, 0.0)):
    from mnbv_opt.sim.scenarios import TargetPath

    return TargetPath("sines", np.array(center, float), amplitude=np.array(amplitude, float),
                      frequency=np.array(frequency, float), phases=np.radians(phase_deg))


def test_sines_positions_are_the_closed_form(tmp_path):
    s = load_scenario(write(tmp_path, MINIMAL + SINES))
    p = s.targets[1]
    assert p.kind == "sines" and s.n == 2
    c, a, f, ph = (0.1, -0.2, 0.3), (0.3, 0.2, 0.1), (0.2, 0.35, 0.5), (0.0, 90.0, 200.0)
    t = np.array([0.0, 0.37, 1.0, 2.5, 11.0])
    want = [[c[j] + a[j] * math.sin(2 * math.pi * f[j] * tk + math.radians(ph[j])) for j in range(3)] for tk in t]
    np.testing.assert_allclose(p.positions(t), want, rtol=0, atol=1e-13)
    np.testing.assert_allclose(s.truth()[:, 1], p.positions(s.times()))
    # never outside the box c ± a
    X = p.positions(np.linspace(0, 60, 20001))
    assert np.all(np.abs(X - c) <= np.array(a) + 1e-15)


def _fd_max(p, t, order):
    """The largest norm of the order-th central finite difference of the path (step h) at times t."""
    h = 1e-3
    k = {1: [(-0.5, -1), (0.5, 1)], 2: [(1, -1), (-2, 0), (1, 1)],
         3: [(-0.5, -2), (1, -1), (-1, 1), (0.5, 2)]}[order]
    d = sum(w * p.positions(t + j * h) for w, j in k) / h**order
    return float(np.linalg.norm(d, axis=1).max())


@pytest.mark.parametrize("seed", range(6))
def test_sines_bounds_hold_against_finite_differences(seed):
    """max_speed, max_acceleration and max_jerk are at least the largest central finite difference
    of the sampled path (random sines, 60 s at 1 kHz; 1e-5 relative for the differences' error)."""
    rng = np.random.default_rng(seed)
    p = sines_path(rng.uniform(0.0, 0.5, 3), rng.uniform(0.05, 1.0, 3), rng.uniform(0, 360, 3), rng.normal(size=3))
    t = np.arange(0.0, 60.0, 1e-3)
    for order, bound in ((1, p.max_speed), (2, p.max_acceleration), (3, p.max_jerk)):
        fd = _fd_max(p, t, order)
        assert fd <= bound * (1 + 1e-5), (order, fd, bound)
        assert fd > 0.5 * bound  # and not loose: the phases come near the corner over 60 s


def test_sines_bounds_are_exact_on_one_axis_and_sups_for_independent_frequencies():
    one = sines_path([0.375, 0.0, 0.0], [0.2, 0.0, 0.0], [90.0, 0.0, 0.0])
    w = 2 * math.pi * 0.2
    assert (one.max_speed, one.max_acceleration, one.max_jerk) == pytest.approx((0.375 * w, 0.375 * w**2, 0.375 * w**3))
    t = np.arange(0.0, 5.0, 1e-3)
    for order, bound in ((1, one.max_speed), (2, one.max_acceleration), (3, one.max_jerk)):
        assert _fd_max(one, t, order) == pytest.approx(bound, rel=1e-5)
    # frequencies 1 : √2 : √3 (rationally independent): over a long time the acceleration nears the bound
    ind = sines_path([0.2, 0.2, 0.2], [0.1, 0.1 * math.sqrt(2), 0.1 * math.sqrt(3)])
    assert _fd_max(ind, np.arange(0.0, 3000.0, 0.01), 2) > 0.99 * ind.max_acceleration
    # equal frequencies a quarter period apart: a circle, |a| constant, the bound is the circle's
    circ = sines_path([0.25, 0.25, 0.0], [0.2, 0.2, 0.0], [0.0, 90.0, 0.0])
    assert _fd_max(circ, t, 2) == pytest.approx(0.25 * w**2, rel=1e-5)
    assert circ.max_acceleration == pytest.approx(math.sqrt(2) * 0.25 * w**2)  # an upper bound there


@pytest.mark.parametrize(
    "edit, match",
    [
        (("amplitude = [0.3, 0.2, 0.1]", "amplitude = [-0.3, 0.2, 0.1]"), "'amplitude' must be >= 0 m"),
        (("frequency = [0.2, 0.35, 0.5]", "frequency = [0.2, -0.35, 0.5]"), "'frequency' must be >= 0 Hz"),
        (("frequency = [0.2, 0.35, 0.5]", "frequency = [0.2, 15.0, 0.5]"), "'frequency' 15 Hz is not below the Nyquist"),
        (("frequency = [0.2, 0.35, 0.5]", "frequency = [0.2, 0.35]"), "'frequency' must have shape"),
        (("phase_deg = [0.0, 90.0, 200.0]", "phase_deg = 90.0"), "'phase_deg' must have shape"),
        (("amplitude = [0.3, 0.2, 0.1]\n", ""), "missing key 'amplitude'"),
        (("center = [0.1, -0.2, 0.3]", "center = [0.1, 'a', 0.3]"), "'center' must be a numeric array"),
        (("phase_deg", "phase"), "unknown key 'phase'"),
        (("path = \"sines\"", "path = \"sines\"\ngroup = 3"), "'group' must be a string"),
    ],
)
def test_bad_sines_give_one_line_input_errors(tmp_path, edit, match):
    text = MINIMAL + SINES.replace(*edit, 1)
    assert text != MINIMAL + SINES
    p = write(tmp_path, text)
    with pytest.raises(InputError, match=match) as e:
        load_scenario(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg and "[[targets]] #2" in msg


def test_group_labels_are_kept_for_every_kind(tmp_path):
    text = MINIMAL.replace('path = "circle"', 'path = "circle"\ngroup = "ring"') + SINES.replace(
        'path = "sines"', 'path = "sines"\ngroup = "A"')
    s = load_scenario(write(tmp_path, text))
    assert [p.group for p in s.targets] == ["ring", "A"]
    assert load_scenario(write(tmp_path, MINIMAL)).targets[0].group == ""


# ------------------------------------------------------------------------------------ the swarm
SWARM = """
[swarm]
count = 12
seed = 3
center = [0.0, 0.0, 0.0]
half_widths = [0.6, 0.6, 0.3]
amplitude_fraction = [0.25, 0.75]
speed = 0.5
frequency_ratio = 2.0
min_separation = 0.2
"""
NO_TARGETS = MINIMAL[: MINIMAL.index("[[targets]]")]


def swarm(tmp_path, overrides=None, text=None):
    return load_scenario(write(tmp_path, NO_TARGETS + (SWARM if text is None else text)), overrides)


def test_swarm_count_box_speed_and_separation(tmp_path):
    s = swarm(tmp_path)
    assert s.n == 12 and all(p.kind == "sines" and p.group == "swarm" for p in s.targets)
    h = np.array([0.6, 0.6, 0.3])
    X0 = s.truth(1)[0]
    d = np.linalg.norm(X0[:, None] - X0[None], axis=-1)[np.triu_indices(s.n, 1)]
    assert d.min() >= 0.2
    for p in s.targets:
        assert np.all(np.abs(p.center) + p.amplitude <= h + 1e-12)  # the box c ± a inside center ± h
        assert np.all((p.amplitude >= 0.25 * h - 1e-12) & (p.amplitude <= 0.75 * h + 1e-12))
        assert p.max_speed == pytest.approx(0.5, rel=1e-12)
        assert p.frequency.max() <= 2.0 * p.frequency.min() * (1 + 1e-12)
    X = s.truth(2000)
    assert np.all(np.abs(X) <= h + 1e-12)


def test_swarm_is_reproducible_under_its_seed_and_changes_with_it(tmp_path):
    a, b = swarm(tmp_path).truth(), swarm(tmp_path).truth()
    assert np.array_equal(a, b)
    c = swarm(tmp_path, ["swarm.seed=4"]).truth()
    assert np.abs(a - c).max() > 0.1
    more = swarm(tmp_path, ["swarm.count=13"])
    assert more.n == 13 and np.array_equal(more.truth()[:, :12], a)  # a larger count keeps the first targets
    # the scenario's seed (the camera's starts) does not change the swarm
    assert np.array_equal(swarm(tmp_path, ["scenario.seed=9"]).truth(), a)


def test_swarm_appends_to_explicit_targets(tmp_path):
    s = load_scenario(write(tmp_path, MINIMAL + SWARM))
    assert s.n == 13 and s.targets[0].kind == "circle" and s.targets[1].kind == "sines"


@pytest.mark.parametrize(
    "edit, match",
    [
        (("count = 12", "count = 0"), "'count' must be positive"),
        (("count = 12", "count = 2.5"), "'count' must be a whole number"),
        (("seed = 3", "seed = -1"), "'seed' must be >= 0"),
        (("half_widths = [0.6, 0.6, 0.3]", "half_widths = [0.6, 0.0, 0.3]"), "'half_widths' must be positive"),
        (("amplitude_fraction = [0.25, 0.75]", "amplitude_fraction = [0.75, 0.25]"), "'amplitude_fraction' must be"),
        (("amplitude_fraction = [0.25, 0.75]", "amplitude_fraction = [0.0, 0.5]"), "'amplitude_fraction' must be"),
        (("amplitude_fraction = [0.25, 0.75]", "amplitude_fraction = [0.5, 1.5]"), "'amplitude_fraction' must be"),
        (("speed = 0.5", "speed = 0.0"), "'speed' must be positive"),
        (("speed = 0.5", "speed = 500.0"), "'speed' gives a target a frequency of .* Nyquist"),
        (("frequency_ratio = 2.0", "frequency_ratio = 0.5"), "'frequency_ratio' must be at least 1"),
        (("min_separation = 0.2", "min_separation = -0.2"), "'min_separation' must be >= 0"),
        # the box's diagonal is 1.8 m: no second target can start 2 m from the first
        (("min_separation = 0.2", "min_separation = 2.0"), "cannot place target 1 of 12 at least 2 m"),
        (("min_separation = 0.2\n", ""), "missing key 'min_separation'"),
        (("seed = 3", "seed = 3\nshape = 'ball'"), "unknown key 'shape'"),
    ],
)
def test_bad_swarms_give_one_line_input_errors(tmp_path, edit, match):
    text = SWARM.replace(*edit, 1)
    assert text != SWARM
    p = write(tmp_path, NO_TARGETS + text)
    with pytest.raises(InputError, match=match) as e:
        load_scenario(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg and "[swarm]" in msg


def test_no_targets_and_no_swarm_is_refused(tmp_path):
    with pytest.raises(InputError, match=r"no \[\[targets\]\] and no \[swarm\]"):
        load_scenario(write(tmp_path, NO_TARGETS))


# ------------------------------------------------------------------- the swarm and crossing files
@pytest.mark.parametrize("name", ["swarm", "crossing"])
def test_new_bundled_scenarios_are_the_papers_setup_and_run(name):
    s = bundled_scenario(name)
    ref = bundled_scenario("olympic_rings")
    cam = s.camera
    assert (cam.width, cam.baseline, cam.fov_deg, cam.pixel_sigma) == (1024, 0.10, 70.0, ref.camera.pixel_sigma)
    assert (s.fps, s.camera_speed, s.runs, s.frames, s.warmup_frames, s.objectives) == (
        ref.fps, ref.camera_speed, ref.runs, ref.frames, ref.warmup_frames, ref.objectives)
    assert s.planner_options == ref.planner_options
    assert (s.planner, s.margin_sigmas, s.margin_floor) == (ref.planner, ref.margin_sigmas, ref.margin_floor)
    assert all(p.kind == "sines" for p in s.targets)
    assert max(p.max_speed for p in s.targets) == pytest.approx(0.5)  # the paper's target speed, at its peak
    assert max(p.max_acceleration for p in s.targets) < s.acceleration_std
    r = simulate_run(s, "supremum", 0, frames=5)
    assert r.fov_violations == 0 and r.observed.all()


def test_swarm_file_has_twenty_separated_targets():
    s = bundled_scenario("swarm")
    assert s.n == 20 and {p.group for p in s.targets} == {"swarm"}
    X0 = s.truth(1)[0]
    assert np.linalg.norm(X0[:, None] - X0[None], axis=-1)[np.triu_indices(20, 1)].min() >= 0.25
    assert all(p.max_speed == pytest.approx(0.5, rel=1e-12) for p in s.targets)
    # 3-D paths: every target moves along every axis
    assert all(np.all(p.amplitude > 0) for p in s.targets)


def test_crossing_groups_cross_at_least_twice():
    """Two groups; each time one group lies wholly on one side of the other in world x and later
    wholly on the other side counts as a crossing: at least two per run, as many as the groups'
    period gives (seen from ±y, the groups' images pass through each other as often)."""
    s = bundled_scenario("crossing")
    groups = sorted({p.group for p in s.targets})
    assert len(groups) == 2
    X = s.truth()
    idx = [[i for i, p in enumerate(s.targets) if p.group == g] for g in groups]
    assert len(idx[0]) == len(idx[1]) == 3
    xa, xb = X[:, idx[0], 0], X[:, idx[1], 0]
    side = np.where(xa.min(axis=1) > xb.max(axis=1), 1, np.where(xa.max(axis=1) < xb.min(axis=1), -1, 0))
    seq = side[side != 0]
    swaps = int(np.count_nonzero(np.diff(seq)))
    assert swaps >= 2, swaps
    # as many as the sine gives: the groups meet at T/4 + k T/2 (phases 90° and 270°) within the run
    T = 1.0 / s.targets[0].frequency[0]
    last = s.times()[-1]
    assert swaps == int(np.floor((last - T / 4) / (T / 2))) + 1
    # the centroid of all six stays put; no two targets come closer than 0.2 m
    np.testing.assert_allclose(X.mean(axis=1), 0.0, atol=1e-12)
    iu, ju = np.triu_indices(s.n, 1)
    assert np.linalg.norm(X[:, iu] - X[:, ju], axis=-1).min() >= 0.2


def test_with_planner_keeps_the_scenarios_shared_options():
    from mnbv_opt.sim.scenarios import with_planner

    scn = load_scenario("olympic_rings")
    ind = with_planner(scn, "independent", {"realization": "nlp"})
    o = ind.planner_options
    assert ind.planner == "independent" and o.belief == "independent" and o.realization == "nlp"
    assert o.frame_stop == scn.planner_options.frame_stop == "floor" and o.rho == scn.planner_options.rho
    same = with_planner(scn, "mnbv", {"objective": "centroid"})
    assert same.planner_options.frame_stop == "floor" and same.planner_options.objective == "centroid"
    assert with_planner(scn, "static").planner_options == type(with_planner(scn, "static").planner_options)()
    with pytest.raises(InputError, match="tries"):
        with_planner(scn, "random", {"tries": 0})
    with pytest.raises(InputError, match="belief"):
        with_planner(scn, "independent", {"belief": "stereo"})
