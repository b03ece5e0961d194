"""The generated blocks of the docs: the claims' rules, the tables, and the check that the docs
agree with the study files they name."""

from pathlib import Path

import pytest

from mnbv_opt.errors import InputError
from mnbv_opt.sim import report
from mnbv_opt.sim.report import CLAIMS, claims_table, main, update_text

ROOT = Path(__file__).resolve().parents[2]


def summary(sup=0.01, cen=0.01, ci=0.001, corr=(0.95, 0.99), trace=(2e-4, 1e-4), maxe=(0.02, 0.03), viol=0):
    def obj(e, c, t, m):
        return {"mean_error_m": e, "mean_error_ci95_m": [e - ci, e + ci], "correlation_error_trace": c,
                "mean_trace_m2": t, "max_error_m": m, "fov_violations": viol}

    return {"objectives": {"centroid": obj(cen, corr[1], trace[1], maxe[1]), "supremum": obj(sup, corr[0], trace[0], maxe[0])}}


def judge(key, s):
    return next(c for c in CLAIMS if c.key == key).judge(s)[1]


def test_the_bound_is_decided_by_the_intervals():
    assert judge("bound", summary(0.010, 0.012)) is True
    assert judge("bound", summary(0.010, 0.0149, ci=0.001)) is None  # the interval spans 1.5 cm
    assert judge("bound", summary(0.010, 0.020)) is False


def test_correlations_within_the_stated_slack():
    assert judge("correlation", summary(corr=(0.86, 0.94))) is True   # paper 0.90 / 0.98, slack 0.05
    assert judge("correlation", summary(corr=(0.84, 0.99))) is False
    assert judge("correlation", summary(corr=(None, 0.99))) is None


def test_orderings():
    assert judge("trace", summary(trace=(2e-4, 1e-4))) is True
    assert judge("trace", summary(trace=(1e-4, 2e-4))) is False
    assert judge("gap", summary(sup=0.01, cen=0.01, maxe=(0.02, 0.03))) is True
    assert judge("gap", summary(sup=0.01, cen=0.01, maxe=(0.04, 0.03))) is False
    assert judge("outlier", summary(maxe=(0.02, 0.03))) is True
    assert judge("view", summary(viol=0)) is True and judge("view", summary(viol=3)) is False


def _study_dir(tmp_path, name, s):
    import json

    d = tmp_path / name
    d.mkdir(parents=True)
    (d / "summary.json").write_text(json.dumps(s))
    return d


def test_claims_table_marks_each_variant(tmp_path):
    _study_dir(tmp_path / "rings", "flow", summary(0.03, 0.02))
    _study_dir(tmp_path / "rings", "nlp", summary(0.01, 0.01))
    table = claims_table(tmp_path / "rings")
    line = next(ln for ln in table.splitlines() if ln.startswith("| mean error below 1.5 cm"))
    assert "✗ 3.00 / 2.00 cm" in line and "✓ 1.00 / 1.00 cm" in line
    with pytest.raises(InputError, match="no study folder"):
        claims_table(tmp_path / "nothing")


def test_blocks_are_rewritten_and_checked(tmp_path):
    _study_dir(tmp_path, "s", {"objectives": {"centroid": {**summary()["objectives"]["centroid"], "runs": 3,
               "max_error_m": 0.02, "final_mean_error_m": 0.01, "final_max_error_m": 0.02,
               "wall_seconds": 1.5}}})
    doc = tmp_path / "doc.md"
    doc.write_text("intro\n<!-- report: study s -->\nold numbers 1.23\n<!-- /report -->\nend\n")
    assert main(["--root", str(tmp_path), str(doc)]) == 1  # stale
    assert main(["--root", str(tmp_path), "--write", str(doc)]) == 0
    text = doc.read_text()
    assert "old numbers" not in text and "| mean error after the warm-up (cm) | 1.00 |" in text
    assert text.startswith("intro\n") and text.endswith("<!-- /report -->\nend\n")
    assert main(["--root", str(tmp_path), str(doc)]) == 0
    new, changed = update_text(text, tmp_path)
    assert new == text and changed == []


def test_a_bad_block_is_an_error(tmp_path):
    with pytest.raises(InputError, match="unknown report block"):
        report.render("nonsense x", tmp_path)


def test_the_docs_agree_with_the_files_they_name():
    files = report.default_files(ROOT)
    blocks = sum(f.read_text().count("<!-- report:") for f in files)
    assert blocks >= 5, "the README and docs should carry their numbers in generated blocks"
    assert main(["--root", str(ROOT), *map(str, files)]) == 0, (
        "README.md / docs/*.md disagree with the study files: run `python -m mnbv_opt.sim.report --write`")


def _board():
    def row(name, mean, p, diff, viol=0, ref=False):
        cmp = None if ref else {"mean_error": {"mean_difference": diff, "mean_difference_ci95": [diff - 1e-4, diff + 1e-4],
                                               "better_fraction": 0.5, "wilcoxon_p": p, "wilcoxon_p_holm": p},
                                "worst_error": {"mean_difference": diff, "mean_difference_ci95": None,
                                                "better_fraction": 0.5, "wilcoxon_p": p, "wilcoxon_p_holm": p}}
        return {"planner": name, "mean_error_m": mean, "mean_error_ci95_m": [mean - 1e-4, mean + 1e-4],
                "fov_violations": viol, "vs_reference": cmp, "runs": 10}

    rows = [row("ref", 0.01, None, 0.0, ref=True), row("good", 0.005, 0.001, -0.005),
            row("bad", 0.02, 0.01, 0.01, viol=3), row("same", 0.0101, 0.2, 0.0001)]
    return {"reference": "ref", "planners": [{"label": r["planner"]} for r in rows],
            "scenarios": {"s": {"targets": 5, "rows": rows}}}


def test_comparison_table_gives_the_verdict_by_the_stated_rule():
    from mnbv_opt.sim.report import VERDICT_ALPHA, comparison_table

    assert VERDICT_ALPHA == 0.05
    text = comparison_table(_board())
    lines = {ln.split(" | ")[0].strip("| *").split("*")[0]: ln for ln in text.splitlines() if ln.startswith("| ")}
    assert "(reference)" in lines["ref"]
    assert lines["good"].endswith("better |") and "worse" in lines["bad"] and "3 FOV viol." in lines["bad"]
    assert lines["same"].endswith("≈ |")


def test_code_blocks_are_fenced(tmp_path):
    from mnbv_opt.sim.report import render

    (tmp_path / "a.toml").write_text("x = 1\n")
    assert render("code a.toml", tmp_path) == "```toml\nx = 1\n```"
