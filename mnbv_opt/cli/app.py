"""The ``mnbv`` command line.

Subcommands are registered by ``add_*_parser(sub)`` functions called from :func:`build_parser`:
``demo``, ``solve``, ``compare`` (:mod:`mnbv_opt.cli.instance`), ``simulate``, ``reproduce``
(:mod:`mnbv_opt.cli.simulate`), ``sweep`` (:mod:`mnbv_opt.cli.sweep`), ``study`` (:mod:`mnbv_opt.cli.study`), ``plot`` (:mod:`mnbv_opt.cli.plot`),
``tune-filter`` (:mod:`mnbv_opt.cli.tune`) and ``bench`` (:mod:`mnbv_opt.bench.report`).
Exit codes: 0 success; 1 a solver failed (its status is shown, one line on stderr says why);
2 bad input — a missing or invalid file, bad options, an instance that starts infeasible — with one
line on stderr. Never a traceback (set ``MNBV_DEBUG=1`` to see one for an unexpected error).
"""

from __future__ import annotations

import argparse
import os
import sys

from mnbv_opt.errors import InputError, SolverError

EXIT_OK, EXIT_SOLVER, EXIT_INPUT = 0, 1, 2


class CommandFailed(Exception):
    """A subcommand finished but a solver failed: ``code`` is the exit code, the message one line."""

    def __init__(self, message: str, code: int = EXIT_SOLVER):
        super().__init__(message)
        self.code = code


class UsageError(Exception):
    """A command-line usage error (argparse's), reported as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (subparsers inherit the class) that point at the
    subcommand's ``--help``: ``mnbv solve: error: unrecognized arguments: --x (see 'mnbv solve --help')``."""

    def error(self, message):
        raise UsageError(f"{self.prog}: error: {message} (see '{self.prog} --help')")

    def parse_args(self, args=None, namespace=None):
        # argparse reports unrecognized arguments from the top-level parser; name the subcommand instead
        args, extra = self.parse_known_args(args, namespace)
        if extra:
            sub = next((a for a in self._actions if isinstance(a, argparse._SubParsersAction)), None)
            owner = sub.choices.get(getattr(args, "command", None)) if sub is not None else None
            (owner or self).error(f"unrecognized arguments: {' '.join(extra)}")
        return args


# ------------------------------------------------------------------------------------------ bench
def add_bench_parser(sub) -> None:
    def cmd(args) -> int:
        from mnbv_opt.bench.report import command

        return command(args)

    p = sub.add_parser(
        "bench",
        help="benchmark the hot paths against NumPy, SLSQP and pymanopt peers",
        description="Time the relative next best view, both realizations, one frame of the hybrid loop, Monte "
        "Carlo throughput and the frame's cost against n, with the peers, in this process (medians and "
        "10th-90th percentiles); the speed targets pass or fail.",
    )
    # the options of mnbv_opt.bench.report.add_arguments (not imported here: a light start-up for other commands)
    p.add_argument("--quick", action="store_true", help="few repetitions and tiny runs (well under a minute)")
    p.add_argument("--json", action="store_true", help="print one JSON object (times in seconds) and nothing else")
    p.add_argument("--full-study", action="store_true",
                   help="measure the whole study (2 objectives x 100 runs, 2 workers) instead of extrapolating it")
    p.set_defaults(func=cmd)


# ----------------------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mnbv", description="mobile Next-Best-View for stereo localization")
    sub = parser.add_subparsers(dest="command", required=True)
    from mnbv_opt.cli.instance import add_compare_parser, add_demo_parser, add_solve_parser

    add_demo_parser(sub)
    add_solve_parser(sub)
    add_compare_parser(sub)
    add_bench_parser(sub)
    from mnbv_opt.cli.simulate import add_simulate_parsers  # simulate, reproduce

    add_simulate_parsers(sub)
    from mnbv_opt.cli.plot import add_plot_parser

    add_plot_parser(sub)
    from mnbv_opt.cli.sweep import add_sweep_parser

    add_sweep_parser(sub)
    from mnbv_opt.cli.study import add_study_parser

    add_study_parser(sub)
    from mnbv_opt.cli.tune import add_tune_parser  # tune-filter

    add_tune_parser(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as e:
        print(str(e), file=sys.stderr)
        return EXIT_INPUT
    except SystemExit as e:  # --help, --version
        return int(e.code or 0)
    try:
        return args.func(args)
    except CommandFailed as e:
        print(f"mnbv {args.command}: error: {e}", file=sys.stderr)
        return e.code
    except (InputError, OSError) as e:
        print(f"mnbv {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_INPUT
    except SolverError as e:
        kind = "error" if type(e).__name__ == "StudyAborted" else "solver error"
        print(f"mnbv {args.command}: {kind}: {_one_line(e)}", file=sys.stderr)
        return EXIT_SOLVER
    except KeyboardInterrupt as e:  # a study says how far it got and where its runs are
        print(f"mnbv {args.command}: {_one_line(e) if str(e) else 'interrupted'}", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - the CLI never shows a traceback unless asked to
        if os.environ.get("MNBV_DEBUG"):
            raise
        print(f"mnbv {args.command}: internal error: {type(e).__name__}: {_one_line(e)} "
              "(set MNBV_DEBUG=1 for a traceback)", file=sys.stderr)
        return EXIT_SOLVER


def _one_line(e: Exception) -> str:
    s = str(e).strip()
    return " ".join(s.split("\n")) if s else type(e).__name__

