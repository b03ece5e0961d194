"""The ``mnbv`` command line. Every failure on bad input ends with one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from mnbv_opt.errors import InputError, SolverError


def _cmd_demo(args) -> int:
    """The core model on one target: its stereo covariance and the relative next best view."""
    from mnbv_opt import next_best_view, paper_camera

    cam = paper_camera()
    p = np.array(args.position, dtype=float)
    S = cam.covariance(p)
    prior = S * 4.0  # a prior four times as uncertain as one observation from here
    res = next_best_view(cam, prior, p, max_travel=args.travel)
    print(f"camera: b = {cam.baseline} m, w = {cam.width:g} px, fov = {cam.fov_deg:g} deg, f = {cam.focal:.2f} px")
    print(f"target at p = {p.tolist()} m: per-axis std {np.round(np.sqrt(np.diag(S)) * 1e3, 3).tolist()} mm")
    print(f"next best view within {args.travel:.4f} m: p_o = {np.round(res.position, 6).tolist()} m")
    print(f"tr Ξ: {res.value_before:.6e} -> {res.value_after:.6e} m² ({res.iterations} RK4 steps)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mnbv", description="mobile Next-Best-View for stereo localization")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="stereo covariance and relative next best view of one target")
    demo.add_argument("--position", type=float, nargs=3, default=[0.1, -0.05, 1.0], metavar=("X", "Y", "Z"))
    demo.add_argument("--travel", type=float, default=1 / 30, help="path-length budget (m)")
    demo.set_defaults(func=_cmd_demo)
    return parser




def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse prints its own one-line usage error and exits 2
        return int(e.code or 0)
    try:
        return args.func(args)
    except (InputError, SolverError, FileNotFoundError, OSError) as e:
        print(f"mnbv {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
