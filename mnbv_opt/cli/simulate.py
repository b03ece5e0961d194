"""``mnbv simulate`` and ``mnbv reproduce``: the hybrid loop and the paper's Monte Carlo study.

Registered in :func:`mnbv_opt.cli.app.build_parser` by :func:`add_simulate_parsers`. Errors are raised
as InputError / SolverError and printed by the cli's main as one line (exit code 2).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mnbv_opt.planners import PLANNERS
from mnbv_opt.sim.results import PAPER, paper_verdicts


def _int_at_least(lo: int):
    """An argparse type: a whole number >= lo, else a one-line usage error."""

    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {s!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"expected a number >= {lo}, got {v}")
        return v

    return parse


_positive_int = _int_at_least(1)
_nonneg_int = _int_at_least(0)


def add_set_option(p: argparse.ArgumentParser) -> None:
    """``--set KEY=VALUE`` (repeatable): a dotted key of the scenario file set before it is read."""
    p.add_argument("--set", action="append", default=None, metavar="KEY=VALUE", dest="overrides",
                   help="set a dotted key of the scenario file before it is read, VALUE as TOML (filter.q=0.4, "
                        "planner.rho=1e-3, planner.realization=nlp); repeatable; every check of the file applies")


def add_study_options(p: argparse.ArgumentParser) -> None:
    """The options of a Monte Carlo study shared by simulate, reproduce and sweep."""
    p.add_argument("--runs", type=_positive_int, default=None, help="runs per objective (default: the scenario's)")
    p.add_argument("--workers", type=_positive_int, default=None, help="worker processes (default: os.cpu_count())")
    p.add_argument("--frames", type=_positive_int, default=None, help="frames per run (default: the scenario's duration)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on a Dask cluster: a dask.distributed scheduler address, or 'local' for a LocalCluster")
    p.add_argument("--worker-timeout", type=float, default=60.0, metavar="S",
                   help="with --scheduler: seconds to wait for a first Dask worker before giving up (default 60)")
    p.add_argument("--resume", action="store_true",
                   help="continue the study in --out from the runs it has finished (the same scenario, seed, "
                        "frames, objectives and runs); the result is identical to an uninterrupted study")
    p.add_argument("--force", action="store_true", help="replace a previous study's files in --out")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_animate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--animate", action="store_true",
                   help="also write an animation of run 0 per objective (animation_<objective>.gif)")


def add_simulate_parsers(sub) -> None:
    """Add the ``simulate`` and ``reproduce`` subcommands to an argparse subparsers object."""
    sim = sub.add_parser("simulate", help="simulate the moving camera over many frames (Monte Carlo)",
                         description="Simulate the hybrid mNBV loop on a scenario file; write runs, summary.json and figures.")
    sim.add_argument("scenario", metavar="SCENARIO", help="a scenario .toml file, or the name of a bundled one (olympic_rings)")
    sim.add_argument("--objective", choices=("supremum", "centroid", "both"), default="both",
                     help="the objective of the paper's planner: supremum (5), centroid (6), or both, one after "
                          "the other on the same starts (default)")
    sim.add_argument("--seed", type=_nonneg_int, default=None, help="master seed (default: the scenario's)")
    sim.add_argument("--realization", "--realize", dest="realization", choices=("flow", "nlp", "barrier"), default=None,
                     help="the paper's planner's realization: the barrier flow ('flow', default; 'barrier' is the same) "
                          "or the Ipopt NLP with the frame's travel as a constraint")
    sim.add_argument("--planner", choices=sorted(PLANNERS), default=None,
                     help="the planner (default: the scenario's [planner] kind; another kind runs with its defaults and the options it shares with the scenario's, e.g. the frame stop)")
    sim.add_argument("--out", default=None, metavar="DIR", help="output directory (default: results/<scenario name>)")
    add_set_option(sim)
    add_study_options(sim)
    _add_animate(sim)
    sim.set_defaults(func=cmd_simulate)

    rep = sub.add_parser("reproduce", help="the paper's whole study: Olympic rings, both objectives, 100 runs",
                         description="Run problems/olympic_rings.toml with both objectives and print the table next to the paper's figures.")
    rep.add_argument("--out", default="results/reproduce", metavar="DIR", help="output directory (default: results/reproduce)")
    rep.add_argument("--seed", type=_nonneg_int, default=None, help="master seed (default: the scenario's)")
    add_study_options(rep)
    _add_animate(rep)
    rep.set_defaults(func=cmd_reproduce)


def _run(scn, objectives, args, out_dir, realization=None, seed=None):
    from mnbv_opt.sim.montecarlo import run_study
    from mnbv_opt.sim.results import save_study

    study = run_study(
        scn, objectives, runs=args.runs, seed=seed, workers=args.workers, realization=realization,
        frames=args.frames, scheduler=args.scheduler, progress=not args.quiet, out_dir=out_dir,
        resume=args.resume, force=args.force, worker_timeout=args.worker_timeout,
    )
    summary = save_study(study, out_dir, figures=not args.no_plots, animate=args.animate)
    return summary


def format_table(summary: dict, paper: bool = False) -> str:
    """A short text table of summary.json (errors in cm)."""
    rows = []
    head = f"{'objective':<10} {'runs':>4} {'frames':>6} {'final mean':>10} {'final max':>9} {'mean':>7} {'max':>7} " \
           f"{'FOV viol.':>9} {'corr':>6}"
    if paper:
        head += f" {'paper':>6}"
    head += f" {'wall s':>7} {'frames/s':>8}"
    rows.append(head)
    for o, s in summary["objectives"].items():
        corr = s["correlation_error_trace"]
        line = (f"{o:<10} {s['runs']:>4} {s['frames']:>6} {100 * s['final_mean_error_m']:>8.2f}cm "
                f"{100 * s['final_max_error_m']:>7.2f}cm {100 * s['mean_error_m']:>5.2f}cm {100 * s['max_error_m']:>5.2f}cm "
                f"{s['fov_violations']:>9} {f'{corr:.3f}' if corr is not None else 'n/a':>6}")
        if paper:
            pc = PAPER["correlation"].get(o)
            line += f" {f'{pc:.2f}' if pc is not None else '':>6}"
        fps = s.get("frames_per_second_wall")
        line += f" {s['wall_seconds'] or 0:>7.1f} {fps or 0:>8.0f}"
        rows.append(line)
    w = summary.get("warmup_s", 0)
    rows.append(f"(final: last frame, averaged over runs; mean/max: over targets/worst target, frames after the "
                f"{w:.2f} s warm-up, averaged over runs; corr: Pearson r of the run-averaged mean-error and "
                f"trace curves over all frames)")
    return "\n".join(rows)


def format_frame_ends(summary: dict) -> str:
    """One line per objective: how its frames ended (the counts of summary.json's ``frame_ends``, the
    names with none left out) and the camera's mean path and rotation per frame; empty for a summary
    without them (a study saved before they were recorded)."""
    rows = []
    for o, s in summary["objectives"].items():
        ends = s.get("frame_ends")
        if ends is None:
            continue
        counts = ", ".join(f"{k} {v}" for k, v in ends.items() if v)
        line = f"{o:<10} frame ends: {counts}"
        if s.get("mean_path_length_per_frame_m") is not None:
            line += (f"; per frame {100 * s['mean_path_length_per_frame_m']:.2f} cm of path, "
                     f"{s['mean_turn_per_frame_deg']:.2f} deg of rotation")
        if s.get("final_range_m") is not None:
            line += f"; range to the targets {s['final_range_m']:.2f} m at the end"
        rows.append(line)
    if rows and summary.get("frame_stop"):
        rows.insert(0, f"frame stop: {summary['frame_stop']}")
    return "\n".join(rows)


def _claims(summary: dict) -> list[str]:
    return ["  " + line for line in paper_verdicts(summary)]


def _with_cli_planner(args):
    """The scenario of ``args`` with ``--set`` applied; with ``--planner`` another kind than the
    file's, the ``planner.*`` overrides are that planner's keys (``--planner horizon --set
    planner.steps=5``), the rest apply to the file."""
    from mnbv_opt.io.tomlfile import apply_overrides, normalize_overrides
    from mnbv_opt.sim.scenarios import resolve_scenario, with_planner

    if args.planner is None:
        return resolve_scenario(args.scenario, args.overrides)
    pairs = normalize_overrides(args.overrides)
    mine = [(k, v) for k, v in pairs if k.startswith("planner.")]
    scn = resolve_scenario(args.scenario, [(k, v) for k, v in pairs if not k.startswith("planner.")])
    if args.planner == scn.planner:  # the file's own kind: its planner.* keys are the file's
        return resolve_scenario(args.scenario, args.overrides)
    table = apply_overrides({}, [(k[len("planner."):], v) for k, v in mine])
    where = f"--planner {args.planner}" + (f" --set {', '.join(k for k, _ in mine)}" if mine else "")
    return with_planner(scn, args.planner, table, where)


def cmd_simulate(args) -> int:
    from mnbv_opt.sim.scenarios import format_overrides

    scn = _with_cli_planner(args)
    objectives = None if args.objective == "both" else (args.objective,)
    out = Path(args.out) if args.out else Path("results") / scn.name
    summary = _run(scn, objectives, args, out, realization=args.realization, seed=args.seed)
    print(f"scenario {scn.name} ({scn.source}), seed {summary['seed']}, planner {summary['planner']}"
          + (f" ({r})" if (r := summary["planner_options"].get("realization")) else "") + ", "
          f"{summary['frames']} frames of {1 / scn.fps:.4f} s"
          + (f", with {format_overrides(scn.overrides)}" if scn.overrides else ""))
    print(format_table(summary))
    if ends := format_frame_ends(summary):
        print(ends)
    print(f"wrote {out}/: {', '.join(summary['files'])} and runs/ (one file per run)")
    return 0


def cmd_reproduce(args) -> int:
    from mnbv_opt.sim.scenarios import bundled_scenario

    scn = bundled_scenario("olympic_rings")
    out = Path(args.out)
    summary = _run(scn, ("centroid", "supremum"), args, out, realization="flow", seed=args.seed)
    print(f"The paper's study (Section V) on {scn.source}: {summary['objectives']['centroid']['runs']} runs x 2 objectives, "
          f"{summary['frames']} frames ({summary['duration_s']:.2f} s) each, seed {summary['seed']}")
    print(format_table(summary, paper=True))
    if ends := format_frame_ends(summary):
        print(ends)
    print("Against the paper's claims:")
    for line in _claims(summary):
        print(line)
    print(f"wrote {out}/: {', '.join(summary['files'])}")
    sys.stdout.flush()
    return 0
