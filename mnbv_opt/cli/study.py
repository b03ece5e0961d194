"""``mnbv study``: planners × scenarios × runs from one study file, and their leaderboard.

Registered in :func:`mnbv_opt.cli.app.build_parser` by :func:`add_study_parser`; the work is
:func:`mnbv_opt.sim.comparison.run_comparison`. Errors are raised as InputError / SolverError and
printed by the cli's main as one line (exit code 2 for bad input).
"""

from __future__ import annotations

from pathlib import Path

from mnbv_opt.cli.simulate import add_study_options


def add_study_parser(sub) -> None:
    """Add the ``study`` subcommand to an argparse subparsers object."""
    from mnbv_opt.sim.comparison import bundled_studies

    p = sub.add_parser(
        "study", help="a planner comparison: planners x scenarios x runs from a study file, and a leaderboard",
        description="Run every planner of a study file on every scenario with common random numbers (the same "
                    "truths and starts for each planner in a run) into OUT/<scenario>/<planner>/, "
                    "then write OUT/leaderboard.md, .csv, .json (with paired Wilcoxon tests against the reference "
                    "planner), curves.json and the figures fig_bars.png and fig_error_time_<scenario>.png.")
    p.add_argument("study", metavar="STUDY", help="a study .toml file, or the name of a bundled one "
                   f"({', '.join(bundled_studies())})")
    p.add_argument("--out", default=None, metavar="DIR", help="output directory (default: results/<study name>)")
    add_study_options(p)
    p.set_defaults(func=cmd_study)


def cmd_study(args) -> int:
    from mnbv_opt.sim.comparison import folder_name, load_study_file, run_comparison

    spec = load_study_file(args.study, args.runs, args.frames)
    out = Path(args.out) if args.out else Path("results") / folder_name(spec.name)
    board = run_comparison(spec, out_dir=out, workers=args.workers, scheduler=args.scheduler,
                           worker_timeout=args.worker_timeout, resume=args.resume, force=args.force,
                           progress=not args.quiet, figures=not args.no_plots)
    print(f"study {board['study']} ({board['source']}), reference {board['reference']}, "
          f"{board['wall_seconds']:.1f} s")
    for name, s in board["scenarios"].items():
        print(f"{name}:")
        for r in s["rows"]:
            v = (r["vs_reference"] or {}).get("mean_error")
            cmp = "reference" if v is None else (
                f"{100 * v['mean_difference']:+.2f} cm vs ref., better in {100 * v['better_fraction']:.0f} % of runs, "
                f"p = {'n/a' if v['wilcoxon_p'] is None else format(v['wilcoxon_p'], '.2g')}")
            print(f"  {r['rank']:>2}. {r['planner']:<24} mean {100 * r['mean_error_m']:6.2f} cm, worst "
                  f"{100 * r['worst_error_m']:6.2f} cm, FOV viol. {r['fov_violations']:>4}, {cmp}")
    figs = "" if args.no_plots else "fig_bars.png, fig_error_time_<scenario>.png (and PDFs), "
    print(f"wrote {out}/: leaderboard.md, leaderboard.csv, leaderboard.json, curves.json, {figs}"
          "and one folder per scenario and planner")
    return 0
