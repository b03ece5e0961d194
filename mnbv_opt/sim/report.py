"""The numbers of ``README.md`` and ``docs/*.md``, written from the files the studies save.

A Markdown file holds generated blocks between two comments::

    <!-- report: KIND ARG ... -->
    (generated text)
    <!-- /report -->

and ``python -m mnbv_opt.sim.report --write`` rewrites every block from the files its arguments
name (paths relative to the repository's root); without ``--write`` it only checks that each block
is what the files give and exits 1 naming the stale ones (``tests/test_docs.py`` runs the check,
so the prose's tables cannot drift from the study's files). The kinds:

``study DIR``
    a study's summary.json: per objective the mean error after the warm-up with its 95 % interval,
    the worst target, the trace, the correlation, violations, how frames ended, range and motion.
``claims SCENARIO_DIR [SWEEP_DIR ...]``
    the paper's Section V claims (:data:`CLAIMS`) against the studies in ``SCENARIO_DIR/<variant>/``
    (``flow``, ``nlp``, and the variants of :data:`VARIANTS` when present), each cell the value and whether it holds by the claim's stated rule; with sweeps, the
    last column lists the sweep points (``SWEEP_DIR/sweep.json``) at which the claim fails.
``file PATH``
    a text file, verbatim (e.g. a ``sweep.md`` or ``tuning.md`` a command wrote).
``code PATH``
    a text file in a fenced code block (its suffix as the language), e.g. a study file.
``speed DIR``
    a study's time per frame and stage, wall time and throughput.
``tuning DIR ...``
    the choices of ``mnbv tune-filter`` (``DIR/tuning.json``), one row per calibration.
``leaderboard DIR``
    a planner comparison (``mnbv study``, ``DIR/leaderboard.json``) in one table: a row per planner,
    a column per scenario, each cell the mean error after the warm-up with its 95 % interval and the
    verdict against the reference by :data:`VERDICT_ALPHA` (:func:`comparison_table`), then the
    paired comparisons of ``pair_with``.
``leaderboard-tables DIR``
    the same comparison's full per-scenario tables (``leaderboard.md`` with its headings two levels
    down, for a section of a document).
``scenario-layout | scenario-run | scenario-starts | scenario-noise NAME ...``
    a table with a row per scenario (a bundled name or a file) of facts computed from the loaded
    file, not from a study's files (:mod:`mnbv_opt.sim.scenario_facts`).
``swarm-facts NAME``, ``crossing-facts NAME``
    the same for a swarm's paths, for two groups crossing each other.
"""

from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from mnbv_opt.errors import InputError
from mnbv_opt.sim.results import PAPER

BLOCK = re.compile(r"(<!-- report: (?P<args>[^>]*?) -->\n)(?P<body>.*?)(<!-- /report -->)", re.S)
#: the study variants a ``claims`` block looks for in a scenario folder, with their column headings
VARIANTS = {
    "flow": "barrier flow",
    "nlp": "Ipopt NLP",
    "flow_paper_sigma": "flow, paper's σ = 1 px",
    "nlp_paper_sigma": "NLP, paper's σ = 1 px",
    "flow_view_tol": "flow, old frame stop",
}
#: a correlation "reaches" the paper's when it is at least the paper's value minus this
CORRELATION_SLACK = 0.05
#: a planner is better / worse than a comparison's reference when the Wilcoxon test's p-value
#: (Holm-adjusted over the scenario's planners) is below this and the Hodges-Lehmann estimate of the
#: paired differences is negative / positive; otherwise the two are not told apart ("≈")
VERDICT_ALPHA = 0.05


def _load(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: cannot read ({e})") from None


def _cm(v) -> str:
    return "–" if v is None else f"{100 * v:.2f}"


def _ci(v) -> str:
    return "–" if not v else f"{100 * v[0]:.2f}–{100 * v[1]:.2f}"


def _r(v) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def _ordered(names):
    from mnbv_opt.viz.style import ordered

    return ordered(names)


# ============================================================================================ study
def study_table(summary: dict) -> str:
    """The ``study`` block: one column per objective."""
    obj = summary["objectives"]
    names = _ordered(obj)
    rows = [
        ("mean error after the warm-up (cm)", lambda s: _cm(s["mean_error_m"])),
        ("its 95 % interval over runs (cm)", lambda s: _ci(s.get("mean_error_ci95_m"))),
        ("worst target per frame (cm)", lambda s: _cm(s["max_error_m"])),
        ("final mean / max error (cm)", lambda s: f"{_cm(s['final_mean_error_m'])} / {_cm(s['final_max_error_m'])}"),
        ("mean trace after the warm-up (cm²)", lambda s: f"{1e4 * s['mean_trace_m2']:.2f}"),
        ("corr(mean error, trace), all frames", lambda s: _r(s["correlation_error_trace"])),
        ("target-frames out of view", lambda s: str(s["fov_violations"])),
        ("frames realized / at the travel limit", lambda s: _ends(s)),
        ("camera–target range after the warm-up / at the end (m)",
         lambda s: f"{s['mean_range_m']:.2f} / {s['final_range_m']:.2f}" if s.get("mean_range_m") is not None else "–"),
        ("path / rotation per frame (cm / °)",
         lambda s: "–" if s.get("mean_path_length_per_frame_m") is None
         else f"{100 * s['mean_path_length_per_frame_m']:.2f} / {s['mean_turn_per_frame_deg']:.2f}"),
        ("wall time, 2 workers (s)", lambda s: "–" if s["wall_seconds"] is None else f"{s['wall_seconds']:.1f}"),
    ]
    head = "| " + " | ".join(["", *[f"{o} ({obj[o]['runs']} runs)" for o in names]]) + " |"
    lines = [head, "|" + "---|" * (len(names) + 1)]
    for label, fn in rows:
        lines.append("| " + " | ".join([label, *[fn(obj[o]) for o in names]]) + " |")
    return "\n".join(lines)


def _ends(s: dict) -> str:
    e = s.get("frame_ends")
    if e is None:
        return "–"
    total = sum(e.values())
    return f"{s['realized_frames']} / {e.get('travel_limit', 0)} of {total}"


# =========================================================================================== claims
@dataclass(frozen=True)
class Claim:
    """One claim of the paper's Section V and the rule that decides it from a summary."""

    key: str
    text: str
    rule: str
    scenario: str  # "symmetric" (the Olympic rings) or "asymmetric"

    def judge(self, summary: dict) -> tuple[str, bool | None]:
        """``(value text, holds)``; ``holds`` None when the summary cannot decide it."""
        obj = summary["objectives"]
        if self.key == "bound":
            cis = {o: obj[o].get("mean_error_ci95_m") for o in _ordered(obj)}
            txt = " / ".join(_cm(obj[o]["mean_error_m"]) for o in cis) + " cm"
            b = PAPER["error_bound_m"]
            if any(ci is None for ci in cis.values()):
                return txt, all(obj[o]["mean_error_m"] < b for o in cis)
            if all(ci[1] < b for ci in cis.values()):
                return txt, True
            if any(ci[0] > b for ci in cis.values()):
                return txt, False
            return txt + " (interval spans 1.5)", None
        if self.key == "correlation":
            vals = {o: obj[o]["correlation_error_trace"] for o in _ordered(obj)}
            txt = " / ".join(_r(v) for v in vals.values())
            if any(v is None for v in vals.values()):
                return txt, None
            return txt, all(vals[o] >= PAPER["correlation"][o] - CORRELATION_SLACK for o in vals if o in PAPER["correlation"])
        if "centroid" not in obj or "supremum" not in obj:
            return "–", None
        c, s = obj["centroid"], obj["supremum"]
        if self.key == "trace":
            return f"{1e4 * s['mean_trace_m2']:.2f} / {1e4 * c['mean_trace_m2']:.2f} cm²", c["mean_trace_m2"] < s["mean_trace_m2"]
        if self.key == "gap":
            gs, gc = s["max_error_m"] - s["mean_error_m"], c["max_error_m"] - c["mean_error_m"]
            return f"{_cm(gs)} / {_cm(gc)} cm", gs < gc
        if self.key == "outlier":
            return f"{_cm(s['max_error_m'])} / {_cm(c['max_error_m'])} cm", s["max_error_m"] < c["max_error_m"]
        if self.key == "view":
            v = sum(o["fov_violations"] for o in obj.values())
            return str(v), v == 0
        raise AssertionError(self.key)


#: the claims, in the order of the paper's Section V; values are "supremum / centroid"
CLAIMS = (
    Claim("bound", "mean error below 1.5 cm for both objectives",
          "the 95 % interval of each objective's mean error after the warm-up lies below 1.5 cm (above: fails)",
          "symmetric"),
    Claim("correlation", "error and trace correlate, 0.90 (supremum) / 0.98 (centroid)",
          f"each objective's Pearson r of the run-averaged error and trace curves is at least the paper's minus "
          f"{CORRELATION_SLACK}", "symmetric"),
    Claim("trace", "the centroid objective's trace is lower on the symmetric rings (Fig. 7)",
          "the centroid's mean trace after the warm-up is below the supremum's", "symmetric"),
    Claim("gap", "the supremum objective narrows the gap between the worst and the mean target",
          "the supremum's (worst − mean) error after the warm-up is below the centroid's", "symmetric"),
    Claim("view", "every target stays in view", "no target-frame outside the true field of view", "symmetric"),
    Claim("outlier", "the supremum objective does better on an asymmetric set with an outlier",
          "on the asymmetric set, the supremum's worst-target error after the warm-up is below the centroid's",
          "asymmetric"),
)


def _mark(holds: bool | None) -> str:
    return {True: "✓", False: "✗", None: "?"}[holds]


def _variants(folder: Path) -> dict:
    return {v: _load(folder / v / "summary.json") for v in VARIANTS if (folder / v / "summary.json").is_file()}


def _sweep_failures(claim: Claim, sweep_dir: Path) -> tuple[int, list[str]]:
    """``(points, names of the points where the claim fails or is undecided)`` of one sweep."""
    table = _load(sweep_dir / "sweep.json")
    bad = []
    for p in table["points"]:
        text, holds = claim.judge(_load(sweep_dir / p["name"] / "summary.json"))
        if holds is not True:
            vals = ", ".join(f"{k.split('.')[-1]} = {v:g}" if isinstance(v, float) else f"{k.split('.')[-1]} = {v}"
                             for k, v in p["values"].items() if k in p["varied"])
            bad.append(f"{vals} ({_mark(holds)})")
    return len(table["points"]), bad


def claims_table(folder: Path, sweeps=(), asymmetric: Path | None = None) -> str:
    """The ``claims`` block for the studies in ``folder`` (and, for the outlier claim, ``asymmetric``)."""
    studies = _variants(folder)
    if not studies:
        raise InputError(f"{folder}: no study folder ({', '.join(VARIANTS)}) with a summary.json")
    other = _variants(asymmetric) if asymmetric is not None else {}
    cols = list(studies)
    head = ["claim (values: supremum / centroid)", *[VARIANTS[v] for v in cols]]
    if sweeps:
        head.append("sweep points where it does not hold (✗ fails, ? undecided)")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in CLAIMS:
        source = studies if c.scenario == "symmetric" else other
        if not source:
            continue
        cells = []
        for v in cols:
            if v in source:
                txt, holds = c.judge(source[v])
                cells.append(f"{_mark(holds)} {txt}")
            else:
                cells.append("–")
        row = [c.text, *cells]
        if sweeps:
            parts = []
            for sd in sweeps:
                if c.scenario != "symmetric":
                    parts = ["(sweeps are of the rings)"]
                    break
                n, bad = _sweep_failures(c, Path(sd))
                label = Path(sd).name
                parts.append(f"{label}: " + (f"none of {n}" if not bad else f"{len(bad)} of {n}: " + "; ".join(bad)))
            row.append("<br>".join(parts))
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    lines.append("Rules: " + "; ".join(f"*{c.text}*: {c.rule}" for c in CLAIMS) + ".")
    return "\n".join(lines)


# ============================================================================================ speed
def speed_table(summary: dict) -> str:
    """The ``speed`` block: in-worker time per frame and stage (µs), wall time and throughput."""
    from mnbv_opt.sim.loop import STAGES

    obj = summary["objectives"]
    names = _ordered(obj)
    lines = ["| per frame | " + " | ".join(names) + " |", "|" + "---|" * (len(names) + 1)]
    for st in STAGES:
        lines.append(f"| {st} | " + " | ".join(f"{1e6 * obj[o]['seconds_per_frame_by_stage'][st]:.0f} µs" for o in names) + " |")
    lines.append("| **total** | " + " | ".join(
        f"**{1e6 * sum(obj[o]['seconds_per_frame_by_stage'].values()):.0f} µs**" for o in names) + " |")
    lines.append("| wall time of the batch | " + " | ".join(
        "–" if obj[o]["wall_seconds"] is None else f"{obj[o]['wall_seconds']:.1f} s" for o in names) + " |")
    lines.append("| frames per second (wall, all workers) | " + " | ".join(
        "–" if obj[o].get("frames_per_second_wall") is None else f"{obj[o]['frames_per_second_wall']:.0f}" for o in names) + " |")
    lines.append(f"\n({summary['workers']} workers, {obj[names[0]]['runs']} runs × {summary['frames']} frames per objective)")
    return "\n".join(lines)


# =========================================================================================== tuning
def tuning_table(dirs) -> str:
    """The ``tuning`` block: one row per ``tuning.json``."""
    head = ("| scenario | residual std (px), model 0.2887 | chosen σ (px) | chosen q (m²/s⁵) | NEES / NIS there | "
            "95 % band of the means | command |")
    lines = [head, "|---|---|---|---|---|---|---|"]
    for d in dirs:
        t = _load(Path(d) / "tuning.json")
        ch, res, band = t["choice"], t["residual"], t["band"]
        std = res.get("std_px", res.get("std"))
        z = res.get("z")
        lines.append(f"| `{t['scenario']}` | {std:.4f}" + (f" (z = {z:.2f})" if z is not None else "")
                     + f" | {ch['sigma_px']:.4f} | {ch['q']:.3g} | {ch['nees']:.2f} / {ch['nis']:.2f} | "
                     f"{band[0]:.3f}–{band[1]:.3f} | `{t['command']}` |")
    return "\n".join(lines)


# ========================================================================================= blocks
def _verdict(cmp: dict | None, key: str = "wilcoxon_p_holm") -> str:
    if cmp is None:
        return ""
    p = cmp.get(key)
    if p is None or not p < VERDICT_ALPHA:
        return "≈"
    # the direction the signed-rank test speaks about: its Hodges-Lehmann estimate (the mean may differ)
    return "better" if cmp.get("hodges_lehmann", cmp["mean_difference"]) < 0 else "worse"


def comparison_table(board: dict) -> str:
    """A planner comparison's leaderboard in one table (the ``leaderboard`` block kind): rows in the
    study file's order, the reference first; per scenario the mean error after the warm-up (cm)
    with its 95 % interval, the verdict against the reference (:data:`VERDICT_ALPHA`, Holm-adjusted)
    and the field-of-view violations when there are any; then the ``pair_with`` comparisons."""
    from mnbv_opt.sim.leaderboard import format_p

    names = list(board["scenarios"])
    ref = board["reference"]
    labels = [p["label"] for p in board["planners"]]
    labels = [ref] + [lab for lab in labels if lab != ref]
    rows = {n: {r["planner"]: r for r in board["scenarios"][n]["rows"]} for n in names}
    runs = {n: board["scenarios"][n]["rows"][0]["runs"] for n in names}
    head = ["planner", *[f"{n} ({board['scenarios'][n]['targets']} targets, {runs[n]} runs)" for n in names]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for lab in labels:
        cells = [f"**{lab}** (reference)" if lab == ref else lab]
        for n in names:
            r = rows[n][lab]
            v = r["vs_reference"]
            text = f"{_cm(r['mean_error_m'])} ({_ci(r['mean_error_ci95_m'])})"
            if v is not None:
                text += f" {_verdict(v['mean_error'])}"
            if r["fov_violations"]:
                text += f", **{r['fov_violations']} FOV viol.**"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    pairs = [(lab, n) for lab in labels for n in names if rows[n][lab].get("vs_pair")]
    if pairs:
        lines += ["", "| planner | paired with | " + " | ".join(f"{n}: Δ mean (cm)" for n in names) + " |",
                  "|" + "---|" * (2 + len(names))]
        for lab in dict.fromkeys(lab for lab, _ in pairs):
            other = next(rows[n][lab]["vs_pair"]["planner"] for n in names if rows[n][lab].get("vs_pair"))
            cells = [lab, other]
            for n in names:
                v = rows[n][lab].get("vs_pair")
                if v is None:
                    cells.append("–")
                    continue
                me = v["mean_error"]
                cells.append(f"{100 * me['mean_difference']:+.3f} ({_ci(me['mean_difference_ci95'])}) "
                             f"{_verdict(me, 'wilcoxon_p')}, p {format_p(me['wilcoxon_p'])}")
            lines.append("| " + " | ".join(cells) + " |")
    m = max(len(board["scenarios"][n]["rows"]) - 1 for n in names)
    n_runs = min(runs.values())
    lines += ["", f"Mean error after the warm-up (cm) with its 95 % interval over runs. Verdict against the reference "
              f"(paired runs): better / worse when the two-sided Wilcoxon signed-rank test, Holm-adjusted over the "
              f"scenario's planners, gives p < {VERDICT_ALPHA:g} (a pair_with comparison: unadjusted) and the "
              f"Hodges–Lehmann estimate of the differences is negative / positive; ≈ otherwise. Power of the test at "
              f"{n_runs} paired runs for a shift of {EFFECT_SD:g} standard deviations of the differences: "
              f"{100 * signed_rank_power(n_runs, EFFECT_SD, VERDICT_ALPHA):.0f} % at p < {VERDICT_ALPHA:g} (the last "
              f"Holm step and a pair_with comparison), {100 * signed_rank_power(n_runs, EFFECT_SD, VERDICT_ALPHA / m):.0f}"
              f" % at p < {VERDICT_ALPHA:g}/{m} (the first Holm step); normal approximation with the signed-rank "
              f"test's efficiency 3/π."]
    return "\n".join(lines)


#: the paired effect the study file sizes its runs for (standard deviations of the differences)
EFFECT_SD = 0.4


def signed_rank_power(n: int, effect_sd: float, alpha: float) -> float:
    """The power of the two-sided signed-rank test for a shift of ``effect_sd`` standard deviations
    of normal paired differences at ``n`` pairs and level ``alpha``: the t-test's normal
    approximation with ``n · 3/π`` effective pairs (the test's asymptotic relative efficiency)."""
    import math

    from scipy.special import ndtr, ndtri

    z = ndtri(1 - alpha / 2)
    shift = effect_sd * math.sqrt(n * 3 / math.pi)
    return float(ndtr(shift - z) + ndtr(-shift - z))


def render(args: str, root: Path) -> str:
    """The generated text of one block (``KIND ARG ...``), without a trailing newline."""
    parts = args.split()
    if not parts:
        raise InputError("an empty report block")
    kind, rest = parts[0], parts[1:]
    if kind == "study" and len(rest) == 1:
        return study_table(_load(root / rest[0] / "summary.json"))
    if kind == "claims" and rest:
        asym = next((root / a.split("=", 1)[1] for a in rest if a.startswith("asymmetric=")), None)
        plain = [a for a in rest if not a.startswith("asymmetric=")]
        return claims_table(root / plain[0], [root / s for s in plain[1:]], asym)
    if kind == "file" and len(rest) == 1:
        try:
            return (root / rest[0]).read_text().rstrip("\n")
        except OSError as e:
            raise InputError(f"{rest[0]}: cannot read ({e})") from None
    if kind == "code" and len(rest) == 1:
        try:
            text = (root / rest[0]).read_text().rstrip("\n")
        except OSError as e:
            raise InputError(f"{rest[0]}: cannot read ({e})") from None
        return f"```{Path(rest[0]).suffix.lstrip('.')}\n{text}\n```"
    if kind == "speed" and len(rest) == 1:
        return speed_table(_load(root / rest[0] / "summary.json"))
    if kind == "tuning" and rest:
        return tuning_table([root / d for d in rest])
    if kind == "leaderboard" and len(rest) == 1:
        return comparison_table(_load(root / rest[0] / "leaderboard.json"))
    if kind == "leaderboard-tables" and len(rest) == 1:
        from mnbv_opt.sim.leaderboard import to_markdown

        return to_markdown(_load(root / rest[0] / "leaderboard.json"), level=3).rstrip("\n")
    from mnbv_opt.sim import scenario_facts

    if kind in scenario_facts.KINDS:
        return scenario_facts.render(kind, rest, root)
    raise InputError(f"unknown report block {args!r} (kinds: study DIR, claims DIR [SWEEP ...], speed DIR, file PATH, code PATH, tuning DIR ..., leaderboard DIR, leaderboard-tables DIR)")


def update_text(text: str, root: Path) -> tuple[str, list[str]]:
    """``(new text, the blocks that changed)``."""
    changed = []

    def sub(m):
        new = render(m.group("args"), root) + "\n"
        if new != m.group("body"):
            changed.append(m.group("args"))
        return m.group(1) + new + m.group(4)

    return BLOCK.sub(sub, text), changed


def default_files(root: Path) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m mnbv_opt.sim.report", description=__doc__.split("\n\n")[0])
    p.add_argument("files", nargs="*", help="Markdown files (default: README.md and docs/*.md)")
    p.add_argument("--root", default=".", help="the repository's root (paths in blocks are relative to it)")
    p.add_argument("--write", action="store_true", help="rewrite the stale blocks (default: only check)")
    a = p.parse_args(argv)
    root = Path(a.root)
    files = [Path(f) for f in a.files] or default_files(root)
    stale = 0
    try:
        for f in files:
            text = f.read_text()
            new, changed = update_text(text, root)
            for c in changed:
                print(f"{f}: {'rewrote' if a.write else 'stale'}: {c}")
            stale += len(changed)
            if a.write and new != text:
                f.write_text(new)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0 if (a.write or stale == 0) else 1


if __name__ == "__main__":
    raise SystemExit(main())
