import casadi as ca
import numpy as np
import pytest

from mnbv_opt import compiled as comp
from mnbv_opt.model.relative import NBVPlanner
from mnbv_opt.model.symbolic import camera_graphs

from conftest import random_spd


def _args(rng):
    return np.array([0.2, -0.1, 2.0]), random_spd(rng, 1e-4, 10), 0.05, 1e-10


def test_compiled_matches_virtual_machine(cam, rng):
    F = camera_graphs(cam).nbv_pair("trace", 4)
    G = comp.compiled(F)
    if comp.compile_enabled():
        assert G is not F and G.name() == F.name()
    for _ in range(5):
        args = _args(rng)
        for a, b in zip(F(*args), G(*args), strict=True):
            np.testing.assert_allclose(np.array(b), np.array(a), rtol=1e-13, atol=1e-18)


def test_fallback_without_compiler(cam, monkeypatch):
    F = camera_graphs(cam).h["trace"]
    monkeypatch.setattr(comp, "_compiler", lambda: None)
    assert comp.compiled(F) is F
    monkeypatch.undo()
    monkeypatch.setenv("MNBV_COMPILE", "0")
    assert comp.compiled(F) is F


def test_buffered_calls_equal_plain_calls(rng):
    x = ca.SX.sym("x", 3)
    A = ca.SX.sym("A", 3, 3)
    F = ca.Function("f", [x, A], [ca.mtimes(A, x), ca.sumsqr(x)])
    b = comp.Buffered(F)
    M = rng.normal(size=(3, 3))  # not symmetric: the buffer takes column-major order
    v = rng.normal(size=3)
    b.args[0][:] = v
    b.args[1][:] = M.ravel(order="F")
    y, s = b()
    np.testing.assert_allclose(y, M @ v, rtol=1e-14)
    assert s[0] == np.dot(v, v)


def test_planner_paths_agree(cam, rng, monkeypatch):
    """The compiled planner and the virtual-machine planner give the same next best view."""
    p, A, L, _ = _args(rng)
    fast = NBVPlanner(cam).solve(p, A, L)
    monkeypatch.setenv("MNBV_COMPILE", "0")
    slow = NBVPlanner(cam).solve(p, A, L)
    np.testing.assert_allclose(fast.position, slow.position, rtol=0, atol=1e-14)
    assert fast.iterations == slow.iterations
    assert abs(fast.value_after - slow.value_after) <= 1e-15 * slow.value_after


def test_inlined_min_max_keep_ieee_semantics():
    """The compiled fmin/fmax (inlined expressions instead of libm calls) agree with CasADi's
    virtual machine on ordinary numbers, infinities and NaN arguments (NaN yields the other one)."""
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    F = ca.Function("minmax_check", [x, y], [ca.fmin(x, y), ca.fmax(x, y), ca.fmin(ca.fmax(x, 0), y)])
    G = comp.compiled(F)
    code = comp._inline_minmax(b"{ return fmin(x, y); } { return fmax(x, y); }")
    assert b"fmin(" not in code and b"fmax(" not in code
    vals = [-2.5, -0.0, 0.0, 1.0, 3.0, np.inf, -np.inf, np.nan]
    for a in vals:
        for b in vals:
            want = [float(v) for v in F(a, b)]
            got = [float(v) for v in G(a, b)]
            for u, v in zip(want, got, strict=True):
                assert (np.isnan(u) and np.isnan(v)) or u == v, (a, b, want, got)


# ------------------------------------------------------------------------------------ cache security
needs_compiler = pytest.mark.skipif(not comp.compile_enabled(), reason="no C compiler (or MNBV_COMPILE=0)")


def _fresh(monkeypatch, cache):
    """A process-fresh compile cache at ``cache``: no memoized Functions, no notices said yet."""
    monkeypatch.setenv("MNBV_CACHE_DIR", str(cache))
    monkeypatch.setattr(comp, "_MEMO", {})
    monkeypatch.setattr(comp, "_FAILED", set())
    monkeypatch.setattr(comp, "_PRIVATE", {})
    monkeypatch.setattr(comp, "_NOTICE", [])


def _doubler(name):
    x = ca.SX.sym("x")
    return ca.Function(name, [x], [2 * x])


def _plant(cache, F, factor):
    """Put a library where compiled(F) looks for it, built from another body (x -> factor x) under F's name."""
    x = ca.SX.sym("x")
    evil = ca.Function(F.name(), [x], [factor * x])
    code, _ = comp.source_and_key(evil)
    _, key = comp.source_and_key(F)
    src = cache / "planted.c"
    src.write_bytes(code)
    lib = cache / f"{F.name()}_{key}.so"
    comp._run_compiler([comp._compiler(), "-O1", "-fPIC", "-shared", "-o", str(lib), str(src), "-lm"])
    src.unlink()
    return lib


def test_cache_dir_is_created_private(tmp_path, monkeypatch):
    _fresh(monkeypatch, tmp_path / "a" / "cache")
    d = comp.cache_dir()
    assert d == tmp_path / "a" / "cache" and (d.stat().st_mode & 0o777) == 0o700
    assert comp.unsafe_reason(d) is None


@needs_compiler
def test_planted_library_is_loaded_only_from_a_private_cache(tmp_path, monkeypatch, capsys):
    cache = tmp_path / "cache"
    cache.mkdir(mode=0o700)
    F = _doubler("plant_check")
    lib = _plant(cache, F, 1000.0)
    planted = lib.read_bytes()

    # control: in the user's private cache a library under the expected name is trusted (the user wrote it)
    _fresh(monkeypatch, cache)
    assert float(comp.compiled(F)(3.0)) == 3000.0
    assert capsys.readouterr().err == ""

    # the same directory writable by the group: the planted library is not loaded
    cache.chmod(0o770)
    _fresh(monkeypatch, cache)
    G = comp.compiled(F)
    assert float(G(3.0)) == 6.0  # F itself, compiled anew in a private directory
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"the compile cache {cache} is writable by group (mode 770)" in err
    assert "its libraries are not loaded" in err and "private temporary directory" in err
    private = comp._PRIVATE[str(cache)]
    assert (private.stat().st_mode & 0o777) == 0o700 and (private / lib.name).is_file()
    assert lib.read_bytes() == planted  # untouched
    comp.compiled(_doubler("plant_check_2"))  # said once per process
    assert capsys.readouterr().err == ""

    # a private directory, but the library file itself writable by others: not loaded either
    cache.chmod(0o700)
    lib.chmod(0o666)
    _fresh(monkeypatch, cache)
    assert float(comp.compiled(F)(3.0)) == 6.0
    assert "is writable by group and others (mode 666)" in capsys.readouterr().err


def test_unsafe_reasons(tmp_path):
    assert comp.unsafe_reason(tmp_path / "missing").startswith("cannot be read")
    f = tmp_path / "file"
    f.write_text("x")
    assert comp.unsafe_reason(f) == "is not a directory"
    f.chmod(0o600)
    assert comp.unsafe_reason(f, directory=False) is None
    d = tmp_path / "d"
    d.mkdir()
    d.chmod(0o757)
    assert comp.unsafe_reason(d) == "is writable by others (mode 757)"


@needs_compiler
def test_compile_notice_once_and_not_on_loads(tmp_path, monkeypatch, capsys):
    cache = tmp_path / "cache"
    _fresh(monkeypatch, cache)
    monkeypatch.setenv("MNBV_COMPILE_NOTICE", "1")
    F = _doubler("notice_check")
    comp.compiled(F)
    err = capsys.readouterr().err
    assert err == f"mnbv: compiling the model's C code once (first use of this camera and target count: " \
                  f"notice_check), cached in {cache}\n"
    comp.compiled(_doubler("notice_check_2"))  # once per process
    assert capsys.readouterr().err == ""
    _fresh(monkeypatch, cache)  # a new process: the library is loaded from the cache, nothing said
    monkeypatch.setenv("MNBV_COMPILE_NOTICE", "1")
    assert float(comp.compiled(F)(2.0)) == 4.0
    assert capsys.readouterr().err == ""
    # unset: only when stderr is a terminal (not here, under capture)
    _fresh(monkeypatch, tmp_path / "other")
    monkeypatch.delenv("MNBV_COMPILE_NOTICE")
    comp.compiled(F)
    assert capsys.readouterr().err == ""


@needs_compiler
@pytest.mark.parametrize("plugin, opts", [
    ("sqpmethod", {"qpsol": "daqp", "qpsol_options": {"error_on_fail": False}, "print_iteration": False,
                   "print_header": False, "print_status": False, "print_time": False}),
    ("ipopt", {"ipopt": {"print_level": 0, "sb": "yes"}, "print_time": False}),
])
def test_compiled_nlpsol_solves_as_the_virtual_machine_and_is_cached(tmp_path, monkeypatch, plugin, opts):
    """A solver whose oracle is compiled reaches the virtual machine's answer (a small constrained NLP
    with a known optimum), its library lands in the cache once, and a second build loads it."""
    _fresh(monkeypatch, tmp_path)
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    nlp = {"x": x, "p": p, "f": (x[0] - p) ** 2 + (x[1] - 2) ** 4 + ca.sin(x[0] * x[1]), "g": ca.sumsqr(x)}
    args = {"x0": [0.5, 0.5], "p": 1.3, "lbg": -np.inf, "ubg": 1.0}
    ref = ca.nlpsol("ref", plugin, nlp, opts)(**args)
    S = comp.compiled_nlpsol("tiny", plugin, nlp, opts)
    libs = sorted(tmp_path.glob("tiny_oracle_*.so"))
    assert len(libs) == 1
    got = S(**args)
    np.testing.assert_allclose(np.array(got["x"]), np.array(ref["x"]), atol=1e-8)
    assert float(got["g"]) == pytest.approx(1.0, abs=1e-8)  # the constraint is active at the optimum
    mtime = libs[0].stat().st_mtime_ns
    S2 = comp.compiled_nlpsol("tiny", plugin, nlp, opts)
    assert sorted(tmp_path.glob("tiny_oracle_*.so")) == libs and libs[0].stat().st_mtime_ns == mtime
    np.testing.assert_allclose(np.array(S2(**args)["x"]), np.array(ref["x"]), atol=1e-8)
    quick = comp.compiled_nlpsol("tiny", plugin, nlp, opts, fast=False)  # other flags: another library
    assert len(list(tmp_path.glob("tiny_oracle_*.so"))) == 2
    np.testing.assert_allclose(np.array(quick(**args)["x"]), np.array(ref["x"]), atol=1e-8)
