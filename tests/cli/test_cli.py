"""The ``mnbv`` command line: solve (human and JSON), compare, and the error contract."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

import mnbv_opt.io.problem as problem_mod
from mnbv_opt.cli.app import build_parser, main
from mnbv_opt.cli.instance import lower_psi
from mnbv_opt.io.problem import PROBLEMS_DIR
from mnbv_opt.realize.spec import Realization

RESULT_KEYS = ["status", "position", "rotation", "psi", "psi_hat", "min_fov_margin", "iterations", "seconds"]
TOP_KEYS = ["problem", "objective", "criterion", "objective_target", "relative"]
REL_KEYS = ["start", "next_best_view", "value_before", "value_after"]
DIRECT_KEYS = ["ok", "message", "status", "end", "objective", "criterion", "position", "rotation", "moved",
               "turned_deg", "iterations", "seconds", "posterior", "in_view", "supremum"]


def _is_num(v):
    return isinstance(v, float) or (isinstance(v, int) and not isinstance(v, bool))


def check_direct(d, methods, n):
    """The "direct" object of `mnbv solve --json` (docs/files.md)."""
    assert list(d) == DIRECT_KEYS
    assert isinstance(d["ok"], bool) and isinstance(d["message"], str) and "\n" not in d["message"]
    names = ["current", *methods] + (["direct"] if d["ok"] else [])
    for k in ("posterior", "in_view", "supremum"):
        assert list(d[k]) == names, k
    for nm in names:
        vals = d["posterior"][nm]
        assert len(vals) == n and all(_is_num(v) and math.isfinite(v) and v > 0 for v in vals)
        assert len(d["in_view"][nm]) == n and all(isinstance(v, bool) for v in d["in_view"][nm])
        assert d["supremum"][nm] == max(vals)
    if d["ok"]:
        assert d["message"] == ""
        assert len(d["position"]) == 3 and all(_is_num(v) for v in d["position"])
        R = np.array(d["rotation"])
        assert R.shape == (3, 3) and np.allclose(R.T @ R, np.eye(3), atol=1e-10)
        assert _is_num(d["moved"]) and _is_num(d["turned_deg"]) and d["moved"] >= 0
    else:
        assert d["message"] and d["position"] is None and d["rotation"] is None and d["moved"] is None


def check_schema(d, methods, direct=True):
    """The JSON object of `mnbv solve --json`, exactly (with the "direct" object unless --no-direct)."""
    assert list(d) == TOP_KEYS + list(methods) + (["direct"] if direct else [])
    if direct:
        check_direct(d["direct"], methods, len(d["direct"]["posterior"]["current"]))
    assert isinstance(d["problem"], str) and d["objective"] in ("supremum", "centroid")
    assert d["criterion"] in ("trace", "det", "max_eig")
    assert d["objective_target"] is None or (isinstance(d["objective_target"], int) and d["objective_target"] >= 0)
    rel = d["relative"]
    assert list(rel) == REL_KEYS
    for k in ("start", "next_best_view"):
        assert isinstance(rel[k], list) and len(rel[k]) == 3 and all(_is_num(v) for v in rel[k])
    assert _is_num(rel["value_before"]) and _is_num(rel["value_after"])
    for m in methods:
        r = d[m]
        assert list(r) == RESULT_KEYS
        assert isinstance(r["status"], str) and r["status"]
        assert len(r["position"]) == 3 and all(_is_num(v) for v in r["position"])
        assert len(r["rotation"]) == 3 and all(len(row) == 3 and all(_is_num(v) for v in row) for row in r["rotation"])
        for k in ("psi", "min_fov_margin", "seconds"):
            assert _is_num(r[k]), k
        assert r["psi_hat"] is None or _is_num(r["psi_hat"])  # null when not finite (target on the boundary)
        assert isinstance(r["iterations"], int) and not isinstance(r["iterations"], bool)
        R = np.array(r["rotation"])
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-8)


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# ------------------------------------------------------------------------------------------ solve
def test_solve_default_json_schema(capsys):
    code, out, err = run(capsys, "solve", "--json")
    assert code == 0, err
    assert err == ""
    assert out.endswith("\n") and out.count("\n") == 1  # exactly one JSON object and nothing else
    d = json.loads(out)
    check_schema(d, ["flow", "nlp"])
    assert d["problem"] == "olympic_instance" and d["objective_target"] == 3
    assert d["nlp"]["psi"] < 1e-12 and d["flow"]["min_fov_margin"] > 0
    assert d["relative"]["value_after"] <= d["relative"]["value_before"]


def test_solve_direct_json(capsys):
    code, out, err = run(capsys, "solve", "olympic_instance", "--json")
    assert code == 0, err
    d = json.loads(out)["direct"]
    assert d["ok"] and d["objective"] == "supremum" and d["criterion"] == "trace"
    assert d["moved"] <= 1 / 30 * (1 + 1e-9)
    # the direct pose is the best of the four on the true objective (the supremum of the posterior traces)
    assert d["supremum"]["direct"] <= min(d["supremum"]["flow"], d["supremum"]["nlp"]) * (1 + 1e-9)
    assert d["supremum"]["direct"] < d["supremum"]["current"]


def test_solve_no_direct(capsys):
    code, out, err = run(capsys, "solve", "single_target", "--no-direct", "--json")
    assert code == 0, err
    check_schema(json.loads(out), ["flow", "nlp"], direct=False)
    code, out, err = run(capsys, "solve", "single_target", "--no-direct")
    assert code == 0 and "direct planner" not in out and "posterior" not in out


def test_solve_direct_failure_is_one_line_and_keeps_the_rest(capsys, monkeypatch):
    from mnbv_opt.planners.direct import DirectPlanner

    def boom(self, frame):
        raise RuntimeError("no pose today\nsecond line")

    monkeypatch.setattr(DirectPlanner, "plan", boom)
    code, out, err = run(capsys, "solve", "single_target")
    assert code == 0 and err == "" and "Traceback" not in out
    assert "  direct planner failed: RuntimeError: no pose today\n" in out and "second line" not in out
    assert "world-frame realization" in out and "psi (m^2)" in out  # the paper's report is all there
    assert "supremum (max over targets)" in out and "lowest supremum: nlp" in out
    code, out, err = run(capsys, "solve", "single_target", "--json")
    assert code == 0 and err == ""
    d = json.loads(out)
    check_schema(d, ["flow", "nlp"])
    assert d["direct"]["ok"] is False and d["direct"]["message"] == "RuntimeError: no pose today"


@pytest.mark.parametrize("method", ["flow", "nlp"])
def test_solve_one_method_json(capsys, method):
    code, out, err = run(capsys, "solve", str(PROBLEMS_DIR / "single_target.toml"), "--method", method, "--json")
    assert code == 0, err
    check_schema(json.loads(out), [method])


def test_solve_bundled_problem_by_name(capsys):
    code, out, err = run(capsys, "solve", "fov_binding", "--json")  # a bundled problem by name
    assert code == 0, err
    d = json.loads(out)
    check_schema(d, ["flow", "nlp"])
    assert d["nlp"]["psi"] <= d["flow"]["psi"] + 1e-12


def test_solve_human_output(capsys):
    code, out, err = run(capsys, "solve", "fov_binding")
    assert code == 0 and err == ""
    for text in ("problem fov_binding", "objective supremum -> target 0 ('centre')", "next best view (m)",
                 "path length", "trace", "status", "position (m)", "rotation row 1", "psi (m^2)", "psi_hat",
                 "min FOV margin (m)", "iterations", "time (s)", "Solve_Succeeded"):
        assert text in out, text
    header = next(line for line in out.splitlines() if "flow" in line and "nlp" in line)
    status = next(line for line in out.splitlines() if line.strip().startswith("status"))
    # the two columns are aligned
    assert status.index("Solve_Succeeded") == header.index("nlp")
    # the header's step budget is the relative view's, and the report says the realizations' own travel
    assert "step budget 0.1 m" in out and "camera travel of the realizations: flow unlimited, nlp unlimited" in out
    # the direct planner's pose and the table of posterior traces, one column per pose
    for text in ("direct planner (the next pose on every target's trace", "moved (m)", "turned (deg)",
                 "posterior trace of each target after the next image pair", "supremum (max over targets)",
                 "vs current", "lowest supremum: direct"):
        assert text in out, text
    head = next(line for line in out.splitlines() if line.strip().startswith("target ") and "current" in line)
    assert head.split() == ["target", "current", "flow", "nlp", "direct"]
    rows = [line for line in out.splitlines() if line.strip().startswith("target ") and "'" in line]
    assert len(rows) == 5 and all(len(r.split("   ")) > 1 for r in rows)


def test_solve_subprocess_json():
    env = dict(os.environ)
    r = subprocess.run([sys.executable, "-m", "mnbv_opt.cli", "solve", "single_target", "--json"],
                       capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr
    check_schema(json.loads(r.stdout), ["flow", "nlp"])
    r = subprocess.run([sys.executable, "-m", "mnbv_opt.cli", "solve", "no/such/file.toml"],
                       capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and "no such file" in r.stderr and "Traceback" not in r.stderr


# ------------------------------------------------------------------------------------------ errors
def _one_line_error(err, *fragments):
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for f in fragments:
        assert f in err, (f, err)


def test_bad_inputs_exit_2(capsys, tmp_path):
    code, out, err = run(capsys, "solve", str(tmp_path / "missing.toml"))
    assert code == 2 and out == ""
    _one_line_error(err, "missing.toml", "no such file")

    bad = tmp_path / "bad.toml"
    bad.write_text((PROBLEMS_DIR / "single_target.toml").read_text().replace("pixel_sigma", "pixel_noise"))
    code, out, err = run(capsys, "solve", str(bad), "--json")
    assert code == 2 and out == ""
    _one_line_error(err, "bad.toml", "[camera]", "pixel_noise")

    behind = tmp_path / "behind.toml"
    behind.write_text((PROBLEMS_DIR / "single_target.toml").read_text().replace(
        "position = [0.4, 2.5, 1.1]", "position = [0.4, -2.5, 1.1]"))
    code, out, err = run(capsys, "solve", str(behind))
    assert code == 2 and out == ""
    _one_line_error(err, "behind.toml", "target 0 ('object')", "outside the field of view at the start")

    scen = tmp_path / "scen.toml"
    scen.write_text('[scenario]\nname = "a simulation"\n')
    code, out, err = run(capsys, "solve", str(scen))
    assert code == 2 and out == ""
    _one_line_error(err, "scen.toml", "scenario")

    code, out, err = run(capsys, "solve", "--method", "simplex")
    assert code == 2 and out == ""
    _one_line_error(err, "invalid choice")

    code, out, err = run(capsys, "compare", "--random", "many")
    assert code == 2
    _one_line_error(err, "--random")

    code, out, err = run(capsys, "compare", "--random", "-3")
    assert code == 2
    _one_line_error(err, "--random must be >= 0")

    code, out, err = run(capsys, "compare", str(behind))
    assert code == 2 and out == ""
    _one_line_error(err, "behind.toml", "outside the field of view")


def test_missing_bundled_problem(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(problem_mod, "PROBLEMS_DIR", tmp_path)
    code, out, err = run(capsys, "solve")
    assert code == 2
    _one_line_error(err, "olympic_instance.toml", "missing", "give a PROBLEM file")
    code, out, err = run(capsys, "compare")
    assert code == 2
    _one_line_error(err, "no problem files")


def test_solver_failure_exit_1(capsys, monkeypatch):
    import mnbv_opt.twostage as solve_mod

    def failing(spec, options=None, **kw):
        return Realization("nlp", "Infeasible_Problem_Detected", False, spec.position, spec.rotation,
                           1.0, float("inf"), -0.5, 42, 0.01, message="Ipopt did not solve the realization NLP")

    monkeypatch.setattr(solve_mod, "realize_nlp", failing)
    code, out, err = run(capsys, "solve", "single_target")
    assert code == 1
    assert "Infeasible_Problem_Detected" in out
    _one_line_error(err, "nlp failed (Infeasible_Problem_Detected)", "Ipopt did not solve")
    code, out, err = run(capsys, "solve", "single_target", "--json")
    assert code == 1
    d = json.loads(out)
    check_schema(d, ["flow", "nlp"])
    assert d["nlp"]["status"] == "Infeasible_Problem_Detected" and d["nlp"]["psi_hat"] is None
    _one_line_error(err, "nlp failed")


def test_unexpected_error_is_one_line(capsys, monkeypatch):
    import mnbv_opt.twostage as solve_mod

    def broken(spec, options=None, **kw):
        raise ZeroDivisionError("oops")

    monkeypatch.setattr(solve_mod, "realize_flow", broken)
    monkeypatch.delenv("MNBV_DEBUG", raising=False)
    code, out, err = run(capsys, "solve", "single_target", "--method", "flow")
    assert code == 1
    _one_line_error(err, "internal error: ZeroDivisionError: oops")


def test_demo_still_works(capsys):
    code, out, err = run(capsys, "demo")
    assert code == 0 and "next best view" in out


@pytest.mark.parametrize("argv, fragments", [
    (["demo", "--position", "5", "0", "1"], ["--position [5.0, 0.0, 1.0] is outside the field of view",
                                            "at z = 1 m the view spans |x| <= 0.6502 m"]),
    (["demo", "--position", "0", "0", "0.01"], ["outside the field of view", "only beyond z = 0.07141 m"]),
    (["demo", "--position", "0", "0", "-1"], ["outside the field of view"]),
    (["demo", "--position", "nan", "0", "1"], ["--position must be three finite numbers"]),
    (["demo", "--travel", "2"], ["--travel must be >= 0 and shorter than the target's range z = 1 m"]),
    (["demo", "--travel", "-0.1"], ["--travel must be >= 0"]),
    (["compare", "--seed", "-1"], ["mnbv compare: error: --seed must be >= 0, got -1"]),
    (["compare", "--random", "2", "--seed", "-5"], ["--seed must be >= 0, got -5"]),
])
def test_bad_flags_exit_2_with_one_line(capsys, argv, fragments):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    _one_line_error(err, *fragments)


@pytest.mark.parametrize("argv, sub", [
    (["solve", "--bogus"], "solve"), (["solve", "a", "b"], "solve"), (["compare", "--randoms", "3"], "compare"),
    (["demo", "--position", "1", "2"], "demo"), (["bench", "--slow"], "bench"),
])
def test_usage_errors_point_at_the_subcommand_help(capsys, argv, sub):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    _one_line_error(err, f"mnbv {sub}: error:", f"(see 'mnbv {sub} --help')")


def test_every_flag_has_help():
    """Every option of demo, solve, compare and bench says what it does (and none mentions the
    issue tracker's wording)."""
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in ("demo", "solve", "compare", "bench"):
        p = sub.choices[name]
        assert p.description, name
        for a in p._actions:
            assert a.help, (name, a.option_strings or a.dest)
            assert "issue" not in a.help.lower(), (name, a.help)
        assert "issue" not in p.format_help().lower()


def test_solve_that_ends_at_max_iter_fails(capsys, tmp_path):
    """A flow cut off by max_iter (here 1 step) is reported as not succeeded: status max_iter, exit 1."""
    f = tmp_path / "one_step.toml"
    f.write_text((PROBLEMS_DIR / "single_target.toml").read_text() + "\n[planner.flow]\nmax_iter = 1\n")
    code, out, err = run(capsys, "solve", str(f), "--realization", "flow", "--json")
    assert code == 1
    assert json.loads(out)["flow"]["status"] == "max_iter"
    _one_line_error(err, "flow failed (max_iter)", "iteration cap reached after 1 steps")
    code, out, err = run(capsys, "solve", str(f), "--realization", "flow")
    assert code == 1 and "max_iter" in out and "iteration cap reached" in out


def test_bad_ipopt_option_refused_even_for_the_flow(capsys, tmp_path):
    f = tmp_path / "ipopt.toml"
    f.write_text((PROBLEMS_DIR / "single_target.toml").read_text() + "\n[planner.nlp.ipopt]\nmax_iters = 5\n")
    code, out, err = run(capsys, "solve", str(f), "--realization", "flow")
    assert code == 2 and out == ""
    _one_line_error(err, "ipopt.toml [planner] [nlp] [ipopt]: unknown Ipopt option 'max_iters' (did you mean 'max_iter'?)")
    assert "internal error" not in err


def test_parser_is_extensible():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {"demo", "solve", "compare"} <= set(sub.choices)


# ---------------------------------------------------------------------------------------- compare
def test_compare_files_and_random(capsys):
    code, out, err = run(capsys, "compare", "single_target", "fov_binding", "--random", "4", "--seed", "1")
    for text in ("single_target", "fov_binding", "random-000-easy", "random-001-binding", "random-003-binding",
                 "summary over 6 instances", "median / max", "reaches the lower psi", "ties:"):
        assert text in out, text
    # the flow on random-001-binding drifts along psi's minimizers until max_iter: not a success, so
    # the table says FAILED, the summary counts 5 of 6, and compare exits 1 naming it
    assert code == 1
    _one_line_error(err, "1 of 12 solves failed; first: flow on random-001-binding (max_iter)")
    assert "max_iter (FAILED)" in out
    succeeded = next(line for line in out.splitlines() if line.strip().startswith("succeeded"))
    assert succeeded.split()[1:] == ["5/6", "6/6"]


def test_compare_json(capsys):
    code, out, err = run(capsys, "compare", "fov_binding", "--random", "2", "--seed", "1", "--json")
    assert code == 1  # the flow on random-001-binding ends at max_iter (see test_compare_files_and_random)
    _one_line_error(err, "1 of 6 solves failed; first: flow on random-001-binding (max_iter)")
    d = json.loads(out)
    assert list(d) == ["instances", "summary"]
    assert [i["problem"] for i in d["instances"]] == ["fov_binding", "random-000-easy", "random-001-binding"]
    for inst in d["instances"]:
        check_schema({k: inst[k] for k in TOP_KEYS + ["flow", "nlp"]}, ["flow", "nlp"], direct=False)  # compare runs no direct planner
        assert inst["lower_psi"] in ("flow", "nlp", "tie", "none")
        assert isinstance(inst["n"], int) and isinstance(inst["source"], str)
    s = d["summary"]
    assert s["instances"] == 3
    assert s["flow"]["succeeded"] == 2 and s["nlp"]["succeeded"] == 3  # max_iter is not a success
    assert d["instances"][2]["flow"]["status"] == "max_iter" and d["instances"][2]["lower_psi"] in ("nlp", "none")
    for m in ("flow", "nlp"):
        for k in ("psi", "min_fov_margin", "iterations", "seconds"):
            assert set(s[m][k]) == {"median", "min", "max"}
    assert s["flow"]["lower_psi"] + s["nlp"]["lower_psi"] + s["ties"] + s["neither"] == 3
    assert d["instances"][0]["lower_psi"] == "nlp"  # the binding instance: the NLP's psi is lower


def test_compare_default_skips_scenarios(capsys, tmp_path, monkeypatch):
    (tmp_path / "one.toml").write_text((PROBLEMS_DIR / "single_target.toml").read_text())
    (tmp_path / "scen.toml").write_text('[scenario]\nname = "sim"\n')
    monkeypatch.setattr(problem_mod, "PROBLEMS_DIR", tmp_path)
    code, out, err = run(capsys, "compare", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert [i["problem"] for i in d["instances"]] == ["single_target"]


def test_lower_psi_rule():
    def R(psi, ok=True):
        return Realization("x", "s", ok, np.zeros(3), np.eye(3), psi, psi, 1.0, 1, 0.0)

    assert lower_psi({"flow": R(1e-3), "nlp": R(1e-4)}) == "nlp"
    assert lower_psi({"flow": R(1e-4), "nlp": R(1e-3)}) == "flow"
    assert lower_psi({"flow": R(1.0), "nlp": R(1.0 + 1e-7)}) == "tie"
    assert lower_psi({"flow": R(1e-16), "nlp": R(5e-13)}) == "tie"
    assert lower_psi({"flow": R(1e-16, ok=False), "nlp": R(1.0)}) == "nlp"
    assert lower_psi({"flow": R(1e-16, ok=False), "nlp": R(1.0, ok=False)}) == "none"
