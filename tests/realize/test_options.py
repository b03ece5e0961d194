"""The realization options own their defaults and checks, read TOML tables strictly, and feed the
compiled flow in its parameter layout."""

import dataclasses

import pytest

from mnbv_opt.errors import InputError
from mnbv_opt.io.tomlfile import Table
from mnbv_opt.realize.flow_graph import NPAR, PAR
from mnbv_opt.realize.options import IPOPT_DEFAULTS, FlowOptions, NLPOptions, check_ipopt_options, ipopt_option_types


def test_frozen_with_defaults():
    o = FlowOptions()
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.max_iter = 3
    assert o.with_() is o
    assert o.with_(max_iter=5).max_iter == 5 and o.max_iter == 20000
    frames = FlowOptions.for_frames()
    assert (frames.view_tol, frames.stall_steps, frames.balance_tol) == (1e-6, 0, 0.0)
    assert frames.step_tol == o.step_tol  # everything else as a single realization


@pytest.mark.parametrize("kw, match", [
    ({"max_iter": -1}, "max_iter must be an integer >= 0"),
    ({"max_iter": 2.5}, "max_iter must be an integer"),
    ({"stall_steps": True}, "stall_steps must be an integer"),
    ({"grad_tol": -1e-3}, "grad_tol must be a finite number >= 0"),
    ({"step_tol": float("nan")}, "step_tol must be a finite number"),
    ({"dt0": 0.0}, "dt0 must be positive"),
    ({"max_travel": float("inf")}, "max_travel must be a finite number"),
    ({"max_turn": -1.0}, "max_turn must be a finite number >= 0"),
    ({"max_turn": "fast"}, "max_turn must be a number of radians"),
    ({"chunk": 0}, "chunk must be an integer >= 1"),
    ({"native": "yes"}, "native must be"),
    ({"balance_tol": "x"}, "balance_tol must be a number"),
])
def test_bad_flow_options(kw, match):
    with pytest.raises(InputError, match=match):
        FlowOptions(**kw)


def test_stop_vector_has_the_graph_layout():
    o = FlowOptions(grad_tol=1e-9, psi_tol=2e-13, max_iter=7, view_tol=2e-6, stall_steps=3, stall_rtol=4e-3,
                    stall_hat_rtol=5e-6, balance_tol=0.1, step_tol=3e-4, floor_factor=1.5)
    v = o.stop_vector()
    names = PAR[PAR.index("grad_tol"):]
    assert len(v) == len(names)
    assert NPAR == len(PAR) + 4  # p_o and x_o are 3-vectors, the rest scalars
    d = dict(zip(names, v, strict=True))
    assert d == {"grad_tol": 1e-9, "psi_tol": 2e-13, "max_iter": 7.0, "grow": 2.0, "shrink": 0.2, "dt_max": 1e3,
                 "view_tol": 2e-6, "stall_rtol": 4e-3, "stall_steps": 3.0, "stall_hat_rtol": 5e-6, "balance_tol": 0.1,
                 "step_tol": 3e-4, "floor_factor": 1.5}


def test_flow_options_from_table():
    t = Table({"max_iter": 100, "view_tol": 1e-10, "native": False}, "f [planner.flow]")
    o = FlowOptions.from_table(t)
    assert o == FlowOptions(max_iter=100, view_tol=1e-10, native=False)
    with pytest.raises(InputError, match=r"\[planner.flow\]: unknown key 'steps'"):
        FlowOptions.from_table(Table({"steps": 3}, "f [planner.flow]"))
    with pytest.raises(InputError, match="'max_iter' must be a whole number"):
        FlowOptions.from_table(Table({"max_iter": 1.5}, "f [planner.flow]"))
    base = FlowOptions.for_frames()
    assert FlowOptions.from_table(Table({"step_tol": 1e-5}, "t"), base) == base.with_(step_tol=1e-5)
    assert FlowOptions.from_table(Table({"max_turn": 0.01}, "t")).max_turn == 0.01
    with pytest.raises(InputError, match="'max_turn' must be >= 0"):
        FlowOptions.from_table(Table({"max_turn": -0.01}, "f [planner.flow]"))


def test_nlp_options():
    o = NLPOptions(ipopt={"max_iter": 3})
    assert o.ipopt == (("max_iter", 3),) and o.ipopt_options == {"max_iter": 3}
    assert hash(o) == hash(NLPOptions(ipopt=(("max_iter", 3),)))  # hashable: a solver cache key
    with pytest.raises(InputError, match="tol must be positive"):
        NLPOptions(tol=0.0)
    with pytest.raises(InputError, match="'print_level' must be a number or a string"):
        NLPOptions(ipopt={"print_level": [1]})
    t = Table({"motion_weight": 1e-5, "ipopt": {"max_iter": 50}}, "f [planner.nlp]")
    assert NLPOptions.from_table(t) == NLPOptions(motion_weight=1e-5, ipopt={"max_iter": 50})
    with pytest.raises(InputError, match="unknown key 'tolerance'"):
        NLPOptions.from_table(Table({"tolerance": 1.0}, "f [planner.nlp]"))
    assert IPOPT_DEFAULTS["bound_relax_factor"] == 0.0  # hard field-of-view constraints, never relaxed
    assert NLPOptions.from_table(Table({"max_turn": 0.02}, "f [planner.nlp]")) == NLPOptions(max_turn=0.02)
    assert NLPOptions(max_turn=float("inf")).max_turn is None
    with pytest.raises(InputError, match="max_turn must be a finite number >= 0"):
        NLPOptions(max_turn=-1e-3)


# ------------------------------------------------------------------------------------ Ipopt options
@pytest.mark.parametrize("ipopt, match", [
    ({"max_iterr": 3}, r"unknown Ipopt option 'max_iterr' \(did you mean 'max_iter'\?\)"),
    ({"no_such_option": 1}, "unknown Ipopt option 'no_such_option'"),
    ({"max_iter": "abc"}, "Ipopt option 'max_iter' takes an integer, got 'abc'"),
    ({"max_iter": 2.5}, "Ipopt option 'max_iter' must be a whole number, got 2.5"),
    ({"max_iter": 10**12}, "Ipopt option 'max_iter' must be an integer within"),
    ({"max_iter": -5}, r"Ipopt option 'max_iter': '-5' is not a valid setting \(valid: 0 <= max_iter <= \+inf\)"),
    ({"tol": "small"}, "Ipopt option 'tol' takes a number, got 'small'"),
    ({"tol": float("nan")}, "Ipopt option 'tol' must be finite"),
    ({"acceptable_tol": float("inf")}, "Ipopt option 'acceptable_tol' must be finite"),
    ({"mu_strategy": "fast"}, r"Ipopt option 'mu_strategy': 'fast' is not a valid setting \(valid: monotone, adaptive\)"),
    ({"mu_strategy": 1}, "Ipopt option 'mu_strategy' takes a string, got 1"),
    ({"print_level": True}, "Ipopt option 'print_level' has no true/false setting"),
    ({"print_level": [1]}, "Ipopt option 'print_level' must be a number or a string"),
    ({"max_iter": 3, "ipopt.max_iter": 4}, "Ipopt option 'max_iter' is given twice"),
    ({"print_time": 1}, "CasADi option 'print_time' must be true or false"),
    ({"jit_options": "x"}, "CasADi option 'jit_options' takes a dict, which cannot be given here"),
])
def test_ipopt_options_are_checked_on_construction(ipopt, match):
    """Unknown names, wrong types and invalid values are refused when the options are built (not when
    an Ipopt solver is built, much later, as an internal RuntimeError)."""
    with pytest.raises(InputError, match=match):
        NLPOptions(ipopt=ipopt)


def test_ipopt_linear_solver_that_cannot_be_loaded():
    """HSL's MA27 is a valid setting but its library is loaded only when a solve starts: the probe
    solves once, so a missing library is refused up front (skipped where HSL is installed)."""
    try:
        NLPOptions(ipopt={"linear_solver": "ma27"})
    except InputError as e:
        assert "Invalid_Option" in str(e) and "\n" not in str(e)
    else:
        pytest.skip("HSL's MA27 is installed here")


def test_ipopt_options_normalized_and_cached():
    o = NLPOptions(ipopt={"max_iter": 30.0, "tol": 1, "ipopt.mu_strategy": "monotone", "sb": "yes",
                          "print_time": False})
    assert o.ipopt == (("max_iter", 30), ("tol", 1.0), ("ipopt.mu_strategy", "monotone"), ("sb", "yes"),
                       ("print_time", False))
    assert type(o.ipopt[0][1]) is int and type(o.ipopt[1][1]) is float
    assert check_ipopt_options(o.ipopt) is check_ipopt_options(o.ipopt)  # the second call is a lookup
    assert check_ipopt_options(()) == ()
    types = ipopt_option_types()
    assert types["max_iter"] == "integer" and types["tol"] == "real" and types["mu_strategy"] == "string"
    for k in IPOPT_DEFAULTS:
        assert k == "sb" or k in types  # 'sb' is one Ipopt leaves undocumented


def test_ipopt_options_in_a_table_name_the_table():
    t = Table({"ipopt": {"max_iter": "many"}}, "f.toml [planner] [nlp]")
    with pytest.raises(InputError, match=r"^f.toml \[planner\] \[nlp\] \[ipopt\]: Ipopt option 'max_iter' takes an integer"):
        NLPOptions.from_table(t)
