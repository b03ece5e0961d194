"""Planner comparison studies: the study file, common random numbers, the paired statistics and a
leaderboard that does not depend on how the runs were spread."""

import json
from pathlib import Path

import numpy as np
import pytest

from mnbv_opt.errors import InputError
from mnbv_opt.sim.comparison import load_study_file, run_comparison, study_cells
from mnbv_opt.sim.leaderboard import deterministic_part, holm, load_leaderboard, paired

ROOT = Path(__file__).resolve().parents[2]

STUDY = """
[study]
name = "tiny"
reference = "paper (flow)"
runs = 3
frames = 12
angular_speed_factor = 2.0

[[scenarios]]
name = "olympic_rings"
set = { "scenario.warmup_s" = 0.2 }

[[planners]]
label = "paper (flow)"
objective = "supremum"

[[planners]]
label = "static"
kind = "static"

[[planners]]
label = "random"
kind = "random"
pair_with = "static"
"""


@pytest.fixture
def study_file(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(STUDY)
    return p


def test_holm_matches_its_definition():
    p = [0.01, None, 0.04, 0.03]
    # sorted 0.01, 0.03, 0.04 (m = 3): 0.03, max(0.03, 0.06), max(0.06, 0.04)
    h = holm(p)
    assert h[1] is None
    assert [h[0], h[2], h[3]] == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.9]) == [1.0, 1.0]


def test_paired_uses_the_signed_rank_test_of_the_differences():
    from scipy.stats import wilcoxon

    rng = np.random.default_rng(0)
    ref = rng.uniform(size=30)
    x = ref - 0.1 + 0.05 * rng.normal(size=30)
    out = paired(x, ref)
    assert out["wilcoxon_p"] == pytest.approx(wilcoxon(x - ref).pvalue, rel=1e-12)
    assert out["mean_difference"] == pytest.approx((x - ref).mean())
    assert out["better_fraction"] == pytest.approx(((x - ref) < 0).mean())
    assert paired(ref, ref)["wilcoxon_p"] is None  # no difference: no test


def test_the_study_file_gives_every_cell_the_same_scenario_and_the_rule_limit(study_file, tmp_path):
    spec = load_study_file(study_file)
    cells = study_cells(spec, tmp_path / "out")
    assert [c.planner.label for c in cells] == ["paper (flow)", "static", "random"]
    seeds = {c.scenario.seed for c in cells}
    assert len(seeds) == 1
    for c in cells:  # the rule: factor * speed / start radius
        assert c.scenario.max_turn == pytest.approx(2.0 * c.scenario.camera_speed / c.scenario.start_radius / c.scenario.fps)
    # the paper's planner keeps the scenario's tuned options (its frame stop) with the entry's objective
    assert cells[0].scenario.planner_options.frame_stop == "floor" and cells[0].objectives == ("supremum",)
    assert cells[1].objectives is None


def test_leaderboard_is_the_same_for_one_and_two_workers_and_on_dask(study_file, tmp_path):
    a = run_comparison(study_file, out_dir=tmp_path / "w1", workers=1, progress=False, figures=False)
    b = run_comparison(study_file, out_dir=tmp_path / "w2", workers=2, progress=False, figures=True)
    assert deterministic_part(a) == deterministic_part(b)
    pytest.importorskip("distributed")
    c = run_comparison(study_file, out_dir=tmp_path / "dask", workers=2, scheduler="local", progress=False,
                       figures=False)
    assert deterministic_part(a) == deterministic_part(c)
    # the files hold it; the figures were written
    back = load_leaderboard(tmp_path / "w2")
    assert deterministic_part(back) == deterministic_part(b)
    for f in ("leaderboard.md", "leaderboard.csv", "fig_bars.png", "fig_error_time_olympic_rings.png"):
        assert (tmp_path / "w2" / f).is_file()
    rows = a["scenarios"]["olympic_rings"]["rows"]
    assert [r["rank"] for r in rows] == [1, 2, 3]
    assert sorted(r["mean_error_m"] for r in rows) == [r["mean_error_m"] for r in rows]
    ref = [r for r in rows if r["reference"]]
    assert len(ref) == 1 and ref[0]["vs_reference"] is None
    (rnd,) = [r for r in rows if r["planner"] == "random"]
    assert rnd["vs_pair"]["planner"] == "static" and rnd["vs_pair"]["mean_error"]["wilcoxon_p"] is not None
    assert "Paired with another planner" in (tmp_path / "w2" / "leaderboard.md").read_text()
    # common random numbers: every planner's run 0 starts at the same pose
    starts = [np.load(tmp_path / "w1" / "olympic_rings" / f / f"{o}.npz")["camera_position"][:, 0]
              for f, o in (("paper__flow_", "supremum"), ("static", "static"), ("random", "random"))]
    np.testing.assert_array_equal(starts[0], starts[1])
    np.testing.assert_array_equal(starts[0], starts[2])


def test_resume_reads_finished_cells(study_file, tmp_path):
    a = run_comparison(study_file, out_dir=tmp_path / "o", workers=1, progress=False, figures=False)
    b = run_comparison(study_file, out_dir=tmp_path / "o", workers=1, progress=False, figures=False, resume=True)
    assert deterministic_part(a) == deterministic_part(b)
    with pytest.raises(InputError, match="--resume"):
        run_comparison(study_file, out_dir=tmp_path / "o", workers=1, progress=False, figures=False)


@pytest.mark.parametrize("change, match", [
    (("reference = \"paper (flow)\"", "reference = \"nobody\""), "reference"),
    (("kind = \"static\"", "kind = \"teleport\""), "unknown planner"),
    (("label = \"random\"", "label = \"static\""), "two planners"),
    (("objective = \"supremum\"", "objective = \"best\""), "objective"),
    (("kind = \"random\"", "kind = \"random\"\ntries = 0"), "tries"),
    (("name = \"olympic_rings\"", "name = \"nowhere\""), "nowhere"),
    (("runs = 3", "runs = 1"), "at least 2 runs"),
    (("pair_with = \"static\"", "pair_with = \"random\""), "pair_with"),
    (("set = { \"scenario.warmup_s\" = 0.2 }", "set = { \"camera.angular_speed\" = 10.0 }"), "angular_speed_factor"),
    (("set = { \"scenario.warmup_s\" = 0.2 }", "set = { \"filter.q\" = -1.0 }"), "q"),
    (("set = { \"scenario.warmup_s\" = 0.2 }", ""), "warm-up"),
])
def test_bad_study_files_are_one_line_errors(tmp_path, change, match):
    p = tmp_path / "bad.toml"
    p.write_text(STUDY.replace(*change))
    with pytest.raises(InputError, match=match) as e:
        load_study_file(p)
    assert "\n" not in str(e.value)


def test_the_cli_runs_a_study_and_reports_bad_files(study_file, tmp_path, capsys):
    from mnbv_opt.cli.app import main

    assert main(["study", str(study_file), "--out", str(tmp_path / "cli"), "--workers", "1", "--quiet",
                 "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "reference" in out and "static" in out
    d = json.loads((tmp_path / "cli" / "leaderboard.json").read_text())
    assert d["study"] == "tiny" and "curves" not in d
    bad = tmp_path / "bad.toml"
    bad.write_text("[study]\nname = 1\n")
    assert main(["study", str(bad), "--out", str(tmp_path / "x"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "name" in err


def test_the_bundled_study_follows_its_stated_rules():
    """runs: 80 % power for a 0.4-sd paired effect at 5 % (t-test size over Wilcoxon's efficiency 3/pi);
    every scenario bundled; the reference is the paper's flow with the supremum."""
    import math

    from scipy.stats import norm

    spec = load_study_file("baselines")
    n = ((norm.ppf(0.975) + norm.ppf(0.8)) / 0.4) ** 2 / (3 / math.pi)
    assert spec.runs == math.ceil(n)
    ref = spec.planner(spec.reference)
    assert ref.kind == "mnbv" and ref.table.get("objective") == "supremum" and "realization" not in ref.table
    assert spec.angular_speed_factor == 2.0


@pytest.mark.parametrize("name, runs, realization", [("true_objective", 100, None), ("horizon_pilot", 20, "nlp")])
def test_the_true_objective_studies_follow_their_stated_rules(name, runs, realization):
    """The runs detect the paired shift the file states with 80 % power at 5 % (the baselines rule
    solved for the shift); the reference is the paper's planner with the stated realization; every
    planner plans for the supremum under the rotation limit 2 v / d."""
    import math

    from scipy.stats import norm

    spec = load_study_file(name)
    assert spec.runs == runs
    shift = (norm.ppf(0.975) + norm.ppf(0.8)) / math.sqrt(spec.runs * 3 / math.pi)
    text = (ROOT / "problems" / "studies" / f"{name}.toml").read_text()
    assert f"shift of {shift:.2f}" in " ".join(text.replace("#", " ").split())
    ref = spec.planner(spec.reference)
    assert ref.kind == "mnbv" and ref.table.get("realization") == realization
    assert all(p.table.get("objective") == "supremum" for p in spec.planners)
    assert spec.angular_speed_factor == 2.0


def test_a_scenario_with_one_run_is_refused_without_study_runs(tmp_path):
    p = tmp_path / "one.toml"
    p.write_text(STUDY.replace("runs = 3\n", "").replace('"scenario.warmup_s" = 0.2', '"scenario.warmup_s" = 0.2, '
                                                                                        '"scenario.runs" = 1'))
    with pytest.raises(InputError, match="at least 2 runs"):
        load_study_file(p)


def test_the_shared_options_never_carry_a_fixed_belief_back():
    from mnbv_opt.sim.scenarios import load_scenario, with_planner

    ind = with_planner(load_scenario("olympic_rings"), "independent")
    back = with_planner(ind, "mnbv")
    assert back.planner_options.belief == "stereo" and back.planner_options.frame_stop == "floor"


def test_signed_rank_power_matches_a_simulation():
    """The power formula of the leaderboard's note against a Monte Carlo of the signed-rank test."""
    from scipy.stats import wilcoxon

    from mnbv_opt.sim.report import signed_rank_power

    rng = np.random.default_rng(1)
    n, effect = 30, 0.5
    hits = [wilcoxon(rng.normal(effect, 1.0, n)).pvalue < 0.05 for _ in range(400)]
    assert abs(np.mean(hits) - signed_rank_power(n, effect, 0.05)) < 0.07
