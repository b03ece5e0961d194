"""``mnbv sweep`` and ``mnbv simulate --set``: the files they write and the error contract."""

import json
import re

import numpy as np
import pytest

from mnbv_opt.cli.app import main

TINY = ["--set", "scenario.warmup_s=0.2", "--runs", "2", "--frames", "12", "--workers", "1", "--quiet"]


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_sweep_grid_writes_the_table_and_a_figure_per_key(tmp_path, capsys, monkeypatch):
    import matplotlib.pyplot as plt

    figures, close = [], plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: figures.append(fig) or close(fig))
    out = tmp_path / "s"
    code, stdout, err = run(capsys, "sweep", "olympic_rings", "--vary", "planner.realization=flow,nlp", "--vary",
                            "planner.rho=1e-3,1e-1", "--grid", *TINY, "--out", out)
    assert code == 0, err
    record = json.loads((out / "sweep.json").read_text())
    assert record["mode"] == "grid" and len(record["points"]) == 4 and len(record["rows"]) == 8
    assert {(r["values"]["planner.realization"], r["values"]["planner.rho"]) for r in record["rows"]} == \
        {(a, b) for a in ("flow", "nlp") for b in (1e-3, 1e-1)}
    for r in record["rows"]:  # the realization the point ran is the one it asked for
        assert r["realization"] == r["values"]["planner.realization"]
        s = json.loads((out / r["point"] / "summary.json").read_text())
        assert s["objectives"][r["objective"]]["mean_error_m"] == r["mean_error_m"]
    import matplotlib.image as mpimg

    for key in ("planner.realization", "planner.rho"):
        png = mpimg.imread(out / f"fig_sweep_{key}.png")
        assert png.shape[1] == 2100  # 10.5 in at 200 dpi
        assert (out / f"fig_sweep_{key}.pdf").read_bytes()[:5] == b"%PDF-"
    # plain tick labels (0.001, not 10^-3); categories by name; the log axis for rho (1e-3 .. 1e-1)
    assert len(figures) == 2
    (real_e, _), (rho_e, rho_c) = (f.axes for f in figures)
    assert [t.get_text() for t in real_e.get_xticklabels()] == ["flow", "nlp"]
    assert rho_e.get_xscale() == "log"
    lo, hi = rho_e.get_xlim()
    for ax in (rho_e, rho_c):
        labels = [t.get_text() for t in ax.get_xticklabels() if lo <= t.get_position()[0] <= hi]
        assert labels == ["0.001", "0.01", "0.1"]
        assert all(re.fullmatch(r"-?[0-9.]+", t.get_text()) for t in ax.get_yticklabels() if t.get_text())
    assert rho_e.get_xlabel() == "barrier weight ρ, planner.rho (m⁴)"
    assert rho_e.get_ylabel() == "mean error after the warm-up (cm)"
    # stdout: one line per row between the header and the legend
    lines = stdout.strip().splitlines()
    assert lines[0].startswith("sweep of olympic_rings") and "grid, 4 points" in lines[0]
    assert sum(" supremum " in ln or " centroid " in ln for ln in lines) == 8
    assert lines[-1].startswith(f"wrote {out}/")


def test_sweep_resume_force_and_the_folder_check(tmp_path, capsys):
    out = tmp_path / "s"
    argv = ["sweep", "olympic_rings", "--vary", "planner.rho=1e-3,1e-1", *TINY, "--no-plots", "--out", out]
    assert run(capsys, *argv)[0] == 0
    first = (out / "sweep.csv").read_text()
    code, _, err = run(capsys, *argv)
    assert code == 2 and err.count("\n") == 1 and "holds a sweep" in err and "--resume" in err
    code, stdout, err = run(capsys, *argv, "--resume")
    assert code == 0 and "(2 finished before)" in stdout
    assert (out / "sweep.csv").read_text() == first  # read back, not run: even the wall times are the same
    code, stdout, err = run(capsys, *argv, "--force")
    assert code == 0 and "finished before" not in stdout
    assert not list(out.glob("fig_sweep_*"))


@pytest.mark.parametrize(
    "argv, match",
    [
        (["sweep", "olympic_rings", "--vary", "filter.qq=1,2"], r"\[filter\]: unknown key 'qq'"),
        (["sweep", "olympic_rings", "--vary", "filter.q=abc,1"], r"'q' must be a number, got 'abc'"),
        (["sweep", "olympic_rings", "--vary", "filter.q"], "expected KEY=V1,V2"),
        (["sweep", "olympic_rings", "--vary", "filter.q=1,2", "--set", "filter.q=3"], "both --set and --vary"),
        (["sweep", "olympic_rings", "--vary", "filter.q=1", "--set", "filter.q.x=3"], "'filter.q' is a float, not a table"),
        (["sweep", "olympic_rings", "--vary", "filter.q=1", "--grid", "--one-at-a-time"], "not allowed with argument"),
        (["sweep", "olympic_rings"], "--vary"),
        (["sweep", "no_such", "--vary", "filter.q=1"], "no such scenario file"),
        (["simulate", "olympic_rings", "--set", "filter.q=abc"], r"\[filter\]: 'q' must be a number, got 'abc'"),
        (["simulate", "olympic_rings", "--set", "camera.zoom=2"], r"\[camera\]: unknown key 'zoom'"),
        (["simulate", "olympic_rings", "--set", "filter.q"], "expected KEY=VALUE"),
    ],
)
def test_bad_keys_and_values_are_one_line_and_exit_2(tmp_path, capsys, argv, match):
    code, out, err = run(capsys, *argv, "--runs", "1", "--frames", "2", "--quiet", "--out", tmp_path / "o")
    assert code == 2 and err.count("\n") == 1 and re.search(match, err), err
    assert not (tmp_path / "o").exists()  # refused before any work


def test_simulate_set_is_recorded_in_the_study_folder(tmp_path, capsys):
    out = tmp_path / "o"
    code, stdout, err = run(capsys, "simulate", "olympic_rings", "--objective", "centroid", "--set", "filter.q=0.4",
                            "--set", "planner.realization=nlp", *TINY, "--no-plots", "--out", out)
    assert code == 0, err
    assert 'with filter.q=0.4, planner.realization="nlp"' in stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["overrides"] == {"scenario.warmup_s": 0.2, "filter.q": 0.4, "planner.realization": "nlp"}
    assert summary["planner_options"]["realization"] == "nlp"
    assert json.loads((out / "study.json").read_text())["overrides"] == summary["overrides"]
    ci = summary["objectives"]["centroid"]["mean_error_ci95_m"]
    assert ci[0] < summary["objectives"]["centroid"]["mean_error_m"] < ci[1]
    # the same folder without the overrides is another study: refused on --resume, naming the overrides
    code, _, err = run(capsys, "simulate", "olympic_rings", "--objective", "centroid", *TINY, "--no-plots", "--out", out,
                       "--resume")
    assert code == 2 and "holds another study" in err and "overrides" in err
    with np.load(out / "centroid.npz") as z:
        assert z["error"].shape == (2, 12, 5)


def test_simulate_another_planner_takes_its_own_keys_from_set(tmp_path, capsys):
    """--planner with another kind than the file's: the planner.* overrides are that planner's keys."""
    out = tmp_path / "h"
    code, stdout, err = run(capsys, "simulate", "olympic_rings", "--objective", "supremum", "--planner", "horizon",
                            "--set", "planner.steps=1", "--set", "filter.q=0.4", *TINY, "--no-plots", "--out", out)
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["planner"] == "horizon" and summary["planner_options"]["steps"] == 1
    assert summary["overrides"]["filter.q"] == 0.4
    code, _, err = run(capsys, "simulate", "olympic_rings", "--planner", "horizon", "--set", "planner.stepz=2",
                       *TINY, "--no-plots", "--out", tmp_path / "bad")
    assert code == 2 and err.count("\n") == 1 and "stepz" in err
