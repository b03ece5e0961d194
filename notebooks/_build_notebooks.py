"""Build notebooks 01-03 (unexecuted) from the cell texts below: ``python notebooks/_build_notebooks.py``.

The notebooks are generated so that their text and code stay reviewable as plain Python; edit the
cells here and rerun. The test suite executes every ``notebooks/*.ipynb`` (tests/test_notebooks.py).
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent


def md(text: str):
    return new_markdown_cell(text.strip("\n"))


def code(text: str, tags=()):
    c = new_code_cell(text.strip("\n"))
    if tags:
        c.metadata["tags"] = list(tags)
    return c


def write(name: str, cells: list) -> Path:
    nb = new_notebook(cells=cells)
    nb.metadata["kernelspec"] = {"display_name": "Python 3", "language": "python", "name": "python3"}
    nb.metadata["language_info"] = {"name": "python"}
    path = HERE / name
    # stable cell ids, so that rebuilding an unchanged notebook gives the same file
    for i, c in enumerate(nb.cells):
        c["id"] = f"cell-{i:02d}"
    nbformat.validate(nb)
    path.write_text(nbformat.writes(nb) + "\n", encoding="utf-8")
    return path


# ============================================================================ 01 single instance
NB01 = [
    md(r"""
# 01 — One mNBV instance, step by step

One planning step of the mobile next best view on the bundled problem `olympic_instance`: five
targets on the Olympic rings, 4.4–4.9 m in front of a stereo camera. The camera, ρ, K and the
travel budget (1 m/s at 30 fps = 3.33 cm) are the paper's; the ring layout, the camera pose and the
targets' predicted covariances are ours (the file's header says which is which).

The mNBV has two stages, both run by `mnbv_opt.solve`:

1. **Relative next best view (10)–(12).** In the camera frame, the objective (here the supremum (5):
   the target whose predicted covariance has the largest trace) sits at `p_start`. The uncertainty
   potential `h(p) = tr Ξ(p)`, `Ξ = [A⁻¹ + Σ(p)⁻¹]⁻¹`, is what the fused covariance would be if the
   next observation saw the objective at `p`. Its gradient flow (11), integrated over a path of
   length `max_travel`, gives the next best view `p_o`.
2. **Realization (13)–(25).** A camera pose `(r, R)` that puts the objective at `p_o`
   (ψ = ‖R p_o − x̂_o + r‖² = 0) and keeps every target in the stereo field of view (14): by the
   paper's barrier gradient flow (19)–(20), and by an Ipopt NLP with the field of view as hard
   constraints.
"""),
    code(r"""
# Parameters. The test suite runs this notebook with MNBV_NOTEBOOK_QUICK=1 (coarser grids, fewer
# path points; the solve itself is the same). For the full version run it as is (or set
# MNBV_NOTEBOOK_QUICK=0): a few seconds.
import os
from pathlib import Path

QUICK = os.environ.get("MNBV_NOTEBOOK_QUICK", "0") == "1"
PROBLEM = "olympic_instance"          # any problem file in problems/ (m.bundled_problems() lists them)
PATH_SAMPLES = 8 if QUICK else 30     # points on the next-best-view path
GRID = 31 if QUICK else 81            # grid points per axis of the contour slices
EXTEND = 10.0                         # also draw the flow continued to EXTEND x max_travel
OUT = Path(os.environ.get("MNBV_NOTEBOOK_OUT", "notebook_out")) / "01_single_instance"
""", tags=["parameters"]),
    code(r"""
%matplotlib inline
import numpy as np
from IPython.display import Markdown, display

import mnbv_opt as m
from mnbv_opt import viz
from mnbv_opt.cli import format_solve
from mnbv_opt.problem import PROBLEMS_DIR
from mnbv_opt.realize_flow import realize_flow

OUT.mkdir(parents=True, exist_ok=True)
path = PROBLEMS_DIR / f"{PROBLEM}.toml"
problem = m.Problem.from_toml(path)
prior = problem.prior()
print(f"{problem.name}: {problem.n} targets, objective {problem.objective}, criterion {problem.criterion}, "
      f"max travel {problem.max_travel:.4g} m, rho {problem.rho:g}, K {problem.gain:g}")
print(f"camera at {problem.position}, f = {problem.camera.focal:.2f} px")
rel = problem.relative_targets()
slack = problem.start_margins()
rows = [[problem.label(i) + (" ← objective" if i == prior.target else ""),
         np.array2string(problem.targets[i], precision=3), f"{rel[i, 2]:.2f}",
         f"{100 * np.sqrt(np.trace(problem.covariances[i])):.2f}", f"{slack[i]:.2f}"] for i in range(problem.n)]
display(Markdown(viz.markdown_table(
    ["target", "world position (m)", "range z (m)", "√tr(predicted covariance) (cm)", "field-of-view slack (m)"], rows)))
"""),
    md(r"""
## 1. The uncertainty potential and the next best view

`solve` runs both stages; the report below is the one `mnbv solve` prints. The relative stage
first: start, next best view, and the criterion before and after the step.
"""),
    code(r"""
result = m.solve(problem)
nbv = result.nbv
step = nbv.position - nbv.start
ray0, ray1 = nbv.start / np.linalg.norm(nbv.start), nbv.position / np.linalg.norm(nbv.position)
print(f"start p = {np.round(nbv.start, 4)} m   ->   next best view p_o = {np.round(nbv.position, 4)} m")
print(f"step {np.round(100 * step, 2)} cm (|step| = {100 * np.linalg.norm(step):.2f} cm, path length {100 * nbv.path_length:.2f} cm)")
print(f"range change {100 * step[2]:+.2f} cm, line of sight turns by {np.degrees(np.arccos(min(1, ray0 @ ray1))):.3f} deg")
print(f"h = tr Xi: {1e4 * nbv.value_before:.4f} cm² -> {1e4 * nbv.value_after:.4f} cm² "
      f"({100 * (nbv.value_after / nbv.value_before - 1):+.3f} %)")
"""),
    md(r"""
The contours show `h` (in cm²) on two slices of the camera frame through the objective's current
position: the x–z plane (baseline and range) and the y–z plane. The thick red curve is the path of
the next best view, obtained by integrating the flow (11) to growing path lengths
(`viz.nbv_path` calls `next_best_view` with `max_travel` from 0 to the budget); the dotted curve
continues the same flow ten times further, to show where the gradient leads. Both are 3-D curves
drawn projected onto each slice.

What to read off: the path descends `h` across its level sets. It is not a pure approach in
range: the objective's prior is long along the old line of sight (stereo measures range worst), so a
new observation helps most when its own long axis — the new line of sight — turns away from the
prior's. The gradient therefore has a large sideways part as well as the expected pull toward
shorter range (Σ shrinks with range). Over a single 3.3 cm step at ~4.7 m, `h` changes by a
fraction of a percent: one frame's move changes the viewing geometry only a little.
"""),
    code(r"""
fig = viz.fig_potential_slices(problem, result, OUT / "potential_slices.png", extend=EXTEND,
                               samples=PATH_SAMPLES, grid=GRID)
display(fig)
"""),
    md(r"""
## 2. Realizing the view: barrier flow and NLP in 3-D

The barrier flow is run once more with `record=True` (same instance and options as inside
`solve`, hence the same result) to get its path. The figure shows

* **(a)** the scene: the targets, the objective (ringed) and the stereo field of view (14) — the
  pyramid seen by both cameras — at the start pose (dotted) and at the two realized poses;
* **(b)** the camera positions relative to the start, in centimetres, with the flow's path and each
  pose's optical axis;
* **(c)** the desired view `p_o` carried to the world from each pose, `R p_o + r`, relative to the
  objective in millimetres. It sits on the objective exactly when ψ = 0; its distance is √ψ.
"""),
    code(r"""
flow = realize_flow(result.spec, record=True, **problem.barrier_options)
assert np.allclose(flow.position, result.results["barrier"].position)
fig = viz.fig_realizations(problem, result, flow.extra, OUT / "realizations.png")
display(fig)
b, q = result.results["barrier"], result.results["nlp"]
print(f"barrier vs NLP pose: {100 * np.linalg.norm(b.position - q.position):.2f} cm apart, "
      f"{viz.rotation_angle_deg(b.rotation, q.rotation):.3f} deg apart")
"""),
    md(r"""
On this instance every target is more than a metre inside the view, so the field of view does not
constrain the realization and both methods find a pose that realizes the view. The frusta in (a)
practically coincide: the barrier flow moves the camera 4 cm and turns it about a degree, the NLP
1.4 cm and 0.3° (the two poses are ~4 cm and ~1° apart). The two methods land on slightly different poses of ψ's family of minimizers (any `R` with
`r = x̂_o − R p_o` has ψ = 0): the NLP's small motion term picks the one nearest to the start, the
barrier flow the one its descent reaches.
"""),
    md(r"""
## 3. The comparison table
"""),
    code(r"""
print(format_solve(problem, path, result))
"""),
    code(r"""
d = result.to_dict()           # the JSON object of `mnbv solve --json`
spec = result.spec
rows = []
for mth in ("barrier", "nlp"):
    r = result.results[mth]       # seconds exclude the barrier's one-off graph build (extra["build_seconds"])
    rows.append([mth, d[mth]["status"], f"{d[mth]['psi']:.3e}", f"{1000 * np.sqrt(d[mth]['psi']):.3g}",
                 f"{d[mth]['psi_hat']:.4e}", f"{d[mth]['min_fov_margin']:.3f}", d[mth]["iterations"],
                 f"{1000 * d[mth]['seconds']:.2f}",
                 f"{100 * np.linalg.norm(r.position - spec.position):.2f}",
                 f"{viz.rotation_angle_deg(spec.rotation, r.rotation):.3f}"])
display(Markdown(viz.markdown_table(
    ["method", "status", "ψ (m²)", "√ψ (mm)", "ψ̂", "min FOV slack (m)", "iterations",
     "time (ms, no graph build)", "moved (cm)", "turned (deg)"], rows)))
z = result.nbv.position[2]
print(f"for scale, at z = {z:.2f} m one pixel is {1000 * z / problem.camera.focal:.1f} mm across the image "
      f"and one pixel of disparity is {100 * z**2 / (problem.camera.focal * problem.camera.baseline):.0f} cm of range")
"""),
    md(r"""
How to read the table:

* **ψ.** The NLP drives ψ to rounding level (its motion term, weight 1e-6, leaves ~1e-16 m²). The
  barrier flow stops at a floor set by ρ: where its gradient in `r` vanishes, the barrier's push
  balances ψ's pull, so ψ settles near `((ρ/2n)|Σᵢ aᵢ|)²` — √ψ ≈ 0.7 mm here. The default
  *balance* stop ends the flow there: it counts an accepted step only where the flow changes ψ at
  less than 5 % of the rate ψ alone would, ψ̂'s translational gradient is at most half of ψ's (the
  barrier holds ψ) and ψ̂ falls at a relative rate below 1e-4 per unit of flow time, and after 20
  such steps in a row the view is realized as closely as the barrier allows. Both are far below
  what one pixel means at this range, so for the next observation the two poses are equivalent.
* **ψ̂.** Nearly all of ψ̂ is the barrier term (ρ/n)Σ1/φ; it is about the same at both poses.
* **Effort.** The flow takes about seventy cheap compiled steps (linearly implicit Euler steps with
  local error control, under a microsecond each; the last 20 are the balance stop's window), and
  its path is about 5 cm long. The NLP takes a handful of Ipopt iterations that
  each cost more. Neither time includes the one-off build of the barrier's compiled functions on
  the first call in a process (reported separately in `extra["build_seconds"]`); the barrier's
  time here is that first call's, and repeated calls on this instance take about 0.06 ms.

Notebook 02 repeats this comparison over many random instances, including ones where the field of
view binds and the two methods part ways.
"""),
]


# ========================================================================= 02 barrier vs NLP
NB02 = [
    md(r"""
# 02 — The barrier flow against the NLP

The world-frame realization can be computed two ways:

* the paper's **barrier gradient flow** (19)–(20): descend ψ̂ = ψ + (ρ/n) Σᵢⱼ 1/φᵢⱼ on R³ × SO(3),
  integrated by linearly implicit Euler steps with local error control, stopped when the barrier
  balances ψ's pull (the package's default *balance* rule: for 20 accepted steps in a row the flow
  has changed ψ at less than 5 % of the rate ψ alone would, ψ̂'s translational gradient has been at
  most half of ψ's and ψ̂ has fallen at a relative rate below 1e-4 per unit of flow time), with
  ρ = 1e-2 as in the paper;
* an **Ipopt NLP**: minimize ψ with the field of view (14) as hard constraints (plus a 1e-6 motion
  term that picks the nearest of ψ's minimizers). It is a local method.

This notebook runs both on many random instances of two kinds (`mnbv_opt.random_problem`):

* **easy**: 3–8 targets well inside the view, 3–5 m away, the paper's step of 1/30 m;
* **binding**: well-localized targets 2–6 cm inside the edges of the view, one poorly localized
  target in the middle that the supremum objective picks, and a step of 0.1 m toward it — closing
  in shrinks the view, so usually the field of view binds.

It shows the distributions of ψ, margin, iterations and time; convergence traces of the flow; and
what happens to the barrier's answer as ρ shrinks.
"""),
    code(r"""
# Parameters. The test suite runs this notebook with MNBV_NOTEBOOK_QUICK=1 (a few instances).
# For the full study run it as is (or set MNBV_NOTEBOOK_QUICK=0): about half a minute on 2 cores.
import os
from pathlib import Path

QUICK = os.environ.get("MNBV_NOTEBOOK_QUICK", "0") == "1"
N_EASY = 6 if QUICK else 100              # random easy instances
N_BINDING = 6 if QUICK else 100           # random field-of-view-binding instances
N_SWEEP = 3 if QUICK else 20              # binding instances in the rho sweep
RHOS = (1e-2, 1e-3, 1e-4, 1e-5)           # barrier weights of the sweep (the paper's is 1e-2)
SEED = 0
OUT = Path(os.environ.get("MNBV_NOTEBOOK_OUT", "notebook_out")) / "02_barrier_vs_nlp"
""", tags=["parameters"]),
    code(r"""
%matplotlib inline
import numpy as np
from IPython.display import Markdown, display

import mnbv_opt as m
from mnbv_opt import viz
from mnbv_opt.realize_flow import realize_flow

OUT.mkdir(parents=True, exist_ok=True)
rng = np.random.default_rng(SEED)
problems = [m.random_problem(rng, kind="easy", name=f"easy-{i:03d}") for i in range(N_EASY)]
problems += [m.random_problem(rng, kind="binding", name=f"binding-{i:03d}") for i in range(N_BINDING)]
kinds = ["easy"] * N_EASY + ["binding"] * N_BINDING
# build (or load) the compiled functions for every target count once, outside the timings
for n in sorted({p.n for p in problems}):
    m.solve(next(p for p in problems if p.n == n))
records = viz.method_records(problems, kinds)
print(f"{len(problems)} instances, {len(records)} solves")
"""),
    md(r"""
## 1. Distributions over the instances

Empirical distribution functions (the fraction of instances at or below a value) of ψ at the
returned pose, the smallest signed field-of-view slack over all targets, the iterations (flow
steps attempted / Ipopt iterations) and the time of one solve (graph building excluded). Colour:
method; line style: kind of instance.
"""),
    code(r"""
fig = viz.fig_method_distributions(records, OUT / "distributions.png")
display(fig)


def med(kind, method, key, fn=np.median):
    v = [r[key] for r in records if r["kind"] == kind and r["method"] == method]
    return fn(v)


rows = []
for kind in ("easy", "binding"):
    for mth in ("barrier", "nlp"):
        sel = [r for r in records if r["kind"] == kind and r["method"] == mth]
        rows.append([kind, mth, f"{sum(r['success'] for r in sel)}/{len(sel)}",
                     f"{med(kind, mth, 'psi'):.2e}", f"{med(kind, mth, 'psi_start'):.2e}",
                     f"{med(kind, mth, 'margin'):.3g}", f"{med(kind, mth, 'margin', np.min):.3g}",
                     f"{med(kind, mth, 'iterations'):.0f}", f"{1000 * med(kind, mth, 'seconds'):.2f}",
                     sum(r["psi"] > r["psi_start"] for r in sel)])
display(Markdown(viz.markdown_table(
    ["kind", "method", "succeeded", "median ψ (m²)", "median ψ at the start", "median margin (m)",
     "min margin (m)", "median iterations", "median time (ms)", "ψ above its start value"], rows)))
pairs = [r for r in records if r["method"] == "nlp"]
start = {p.name: p for p in problems}
for kind in ("easy", "binding"):
    sel = [r for r in pairs if r["kind"] == kind]
    d_ = [r["pose_distance"] for r in sel]
    moved = [np.linalg.norm(r["position"] - start[r["problem"]].position) for r in sel]
    turned = [viz.rotation_angle_deg(start[r["problem"]].rotation, r["rotation"]) for r in sel]
    print(f"{kind:8s}: barrier vs NLP camera positions: median {100 * np.median(d_):.2f} cm apart, max {100 * np.max(d_):.1f} cm;"
          f" the NLP moved the camera by up to {np.max(moved):.2f} m and turned it by up to {np.max(turned):.1f} deg")
"""),
    md(r"""
What the distributions show:

* **Easy instances.** Both methods realize the view. The NLP reaches ψ at rounding level; the
  barrier flow stops at its floor, which scales with ρ² (about 1e-7–1e-5 m², i.e. a fraction of a
  millimetre to a few millimetres — see notebook 01 for why) after about seventy steps (60–165).
  The field of view does not bind: both keep a metre or more of slack, and the margins agree to a
  few centimetres except where the flow has drifted far (see *Motion*).
* **Binding instances.** The two methods answer different questions. The NLP puts one or more
  targets exactly on the edge of the view (margin ~1e-10 m, Ipopt's tolerance) and gets as close
  to the view as the constraints allow. With the paper's ρ = 1e-2 the barrier term dominates ψ̂ at
  this scale: descending ψ̂ pushes the targets *inward*, which moves the objective *away* from its
  desired view. ψ rises, and the default balance rule stops the flow once the barrier holds it
  there, after one to a few thousand steps (median ~1800, from ~360; 10 of the 100 reach the
  flow's 20,000-step cap first) — look at the column "ψ above its start value": typically the
  barrier pose realizes the view *worse* than not moving at all. Nothing guarantees the NLP against
  that either: Ipopt's interior-point iterates do not descend monotonically from a feasible start,
  and it can return a distant local minimizer (the same column counts the cases; none here).
* **Motion.** Neither method in `solve` has a limit on how far the camera moves (the travel budget
  bounds the relative step only). The barrier flow mostly creeps (a few centimetres), but it also
  drifts along ψ's family of minimizers until the balance stop, and on a few instances (here two
  binding ones and one easy one, which ends 2.35 m away: the 235 cm between the two methods above)
  it ends a metre or more from the start; the NLP goes wherever its local minimizer is, and on a binding instance that can be metres away and tens of degrees of turn
  when that lets it put the objective exactly at the view (see the last lines above). The
  simulation (notebook 03) clips the motion to the travel limit.
* **Effort.** The flow's steps are compiled and cost about a microsecond or less each, so the ~70
  steps of an easy instance (~0.1 ms) and even the one to a few thousand of a binding one (~1 ms
  median, ~9 ms at the step cap) are cheaper than the NLP's few Ipopt iterations (milliseconds per solve,
  most of it Ipopt's overhead; median ~4 ms easy, ~10 ms binding). Iteration counts are
  not comparable between the two methods; time is.
"""),
    md(r"""
## 2. Convergence of the flow

ψ̂ and ψ after each accepted step, with the NLP's ψ for reference, on one easy and one binding
instance with the default stop, and on the same binding instance run on to the stationarity of ψ̂
(`stall_steps=0, balance_tol=0.0`: neither of the two "realized as closely as the barrier allows"
stops).
"""),
    code(r"""
easy = m.solve(problems[0])
bind = m.solve(problems[N_EASY])
items = [
    (f"{problems[0].name} (default stop)", realize_flow(easy.spec, record=True), easy.results["nlp"].psi),
    (f"{problems[N_EASY].name} (default stop)", realize_flow(bind.spec, record=True), bind.results["nlp"].psi),
    (f"{problems[N_EASY].name} (to stationarity)",
     realize_flow(bind.spec, record=True, stall_steps=0, balance_tol=0.0, max_iter=1_000_000), bind.results["nlp"].psi),
]
fig = viz.fig_flow_traces(items, OUT / "flow_traces.png")
display(fig)
for label, res, nlp_psi in items:
    print(f"{label:42s} {res.status:13s} {res.iterations:7d} steps  psi {res.psi:.3e}  (NLP {nlp_psi:.3e})  "
          f"margin {res.min_fov_margin:.4f} m   stop: {res.extra['stop']}")
"""),
    md(r"""
On the easy instance ψ falls by orders of magnitude in a few dozen steps while ψ̂ barely moves
(ψ̂ is mostly barrier) until ψ reaches its floor; there the balance rule counts its 20 steps and
stops the flow, 70 steps in. On the binding instance ψ *rises* from the first steps while ψ̂ falls
and the smallest slack grows: the barrier wins. ψ and the smallest slack overshoot (peaking a few
hundred steps in) and fall back a little while ψ̂ levels off; the balance rule lets this
transient pass and stops the flow only once ψ̂ has nearly settled, about 2,000 steps in. Run on,
the `psi_tol` stop comes about 6,400 steps later (8,500) at nearly the same ψ and margin as the
default stop (compare the lines above). Either way the barrier's pose keeps
centimetres of slack where the NLP uses all of it.
"""),
    md(r"""
## 3. Shrinking ρ

ρ is the only thing between the barrier's answer and the constrained one: as ρ → 0 the minimizer
of ψ̂ tends to the minimizer of ψ over the field of view (the interior-point argument). For a few
binding instances the barrier is run for each ρ, with the default stop and to stationarity, and
compared with the NLP (which does not depend on ρ). Basin check: the NLP is restarted from the
barrier's stationary pose at the smallest ρ; if it lands back on the cold NLP's pose, both methods
are heading to the same local minimizer; if not (grey lines), they are in different basins.
"""),
    code(r"""
sweep_problems = problems[N_EASY:N_EASY + N_SWEEP]
sweeps = [viz.rho_sweep(m.solve(p, method="nlp"), RHOS) for p in sweep_problems]
fig = viz.fig_rho_sweep(sweeps, OUT / "rho_sweep.png")
display(fig)
rows = []
for k, rho in enumerate(RHOS):
    col = lambda key, k=k: np.median([s[key][k] for s in sweeps])  # noqa: E731
    capped = sum(s["stationary_status"][k] == "max_iter" for s in sweeps)
    rows.append([f"{rho:g}", f"{col('stationary_dpsi'):.2e}", f"{100 * col('stationary_distance'):.2f}",
                 f"{100 * col('stationary_margin'):.2f}", f"{col('stationary_iterations'):.0f}", capped,
                 f"{1000 * col('stationary_seconds'):.1f}", f"{col('default_dpsi'):.2e}",
                 f"{100 * col('default_distance'):.2f}", f"{col('default_iterations'):.0f}"])
display(Markdown(viz.markdown_table(
    ["ρ", "ψ_b − ψ_nlp (m²)", "pose distance (cm)", "barrier margin (cm)", "iterations", "runs at max_iter",
     "time (ms)", "default stop: ψ_b − ψ_nlp", "default stop: pose distance (cm)", "default stop: iterations"], rows)))
print("medians over", len(sweeps), "instances; to stationarity (max_iter 1e6) unless marked 'default stop'")
other = [s["problem"] for s in sweeps if not s["same_basin"]]
print(f"basin check: {len(sweeps) - len(other)} of {len(sweeps)} instances head for the NLP's minimizer"
      + (f"; in another basin: {', '.join(other)}" if other else ""))
"""),
    md(r"""
What the sweep shows (medians; single instances scatter around them):

* **The gap closes slowly.** Run to stationarity, ψ_barrier − ψ_nlp and the barrier's smallest
  slack both shrink roughly like √ρ (the dotted guide): with a 1/φ barrier the optimal distance
  from an active edge grows like √ρ. Going from the paper's ρ = 1e-2 to 1e-5 buys a factor of about
  20–40, not 1000, and the pose distance shrinks by a similar factor.
* **It costs iterations.** Run to stationarity, the flow needs thousands to tens of thousands of
  steps, and more the smaller ρ: the steps to stationarity grow several-fold over the sweep, and
  single instances can run into the cap of a million steps. The linearly implicit step damps only
  ψ's stiff modes (its Jacobian is ψ's); near an active edge the barrier gets stiffer as ρ
  shrinks, and the error control keeps the steps small there. In time this is still cheap
  (compiled steps, milliseconds to tens of milliseconds per solve).
* **The default stop.** The balance rule stops the flow after one to several thousand steps
  (median ~1,600 at ρ = 1e-2, ~6,500 at 1e-4), well before stationarity; a few runs reach the
  default 20,000-step cap first (2 of 20 at ρ = 1e-2 to 1e-4), at ρ = 1e-5 most of them (13 of
  20). Its pose tracks the stationary one: at ρ = 1e-2 it is even slightly *closer* to the NLP's
  answer (it stops before the barrier has pushed all the way), at small ρ it falls a little behind
  (by a millimetre or two at ρ = 1e-5).
* **Basins.** The NLP is local, and so is the flow. Run to stationarity without a travel limit, the
  flow can wander far along ψ's family of minimizers; where the basin check fails (grey lines), it
  ends near a different local minimizer than the cold NLP, and where ψ_barrier < ψ_nlp (open
  triangles) it found a *better* one. The next section shows how common that is.
"""),
    md(r"""
## 4. How local is the NLP?

The NLP starts from the current pose and returns the local minimizer it reaches. An independent
check (`mnbv_opt.realize_nlp.slsqp_check`: scipy's SLSQP on the same program, written in numpy, from
eight deterministic starts — the current pose rolled by 0°, ±45° and 90° about the optical axis,
each from the current position and from the position that makes ψ = 0) tells whether a better
pose exists on the binding instances.
"""),
    code(r"""
from mnbv_opt.realize_nlp import slsqp_check

ROLLS = (0, 45, -45, 90)
rows, better = [], 0
nlp_psi = {r["problem"]: r["psi"] for r in records if r["method"] == "nlp"}
for p in problems[N_EASY:]:
    res = m.solve(p, method="nlp")
    chk = slsqp_check(res.spec)
    b = chk.extra["best_start"]
    roll = f"{ROLLS[b // 2]}°" if b < 8 else "random"
    lower = chk.success and nlp_psi[p.name] > 1e-6 and chk.psi < 0.1 * nlp_psi[p.name]
    better += lower
    rows.append([p.name, p.n, f"{nlp_psi[p.name]:.2e}", f"{chk.psi:.2e}", roll, "yes" if lower else ""])
show = rows if len(rows) <= 12 else [r for r in rows if r[-1]][:6] + [r for r in rows if not r[-1]][:6]
display(Markdown(viz.markdown_table(
    ["instance", "n", "ψ of the NLP (m²)", "best ψ of multi-start SLSQP", "roll of the best start",
     "NLP ψ > 1e-6 m² and a 10x lower ψ exists"], show)))
print(f"{better} of {len(rows)} binding instances: the NLP leaves ψ above 1e-6 m² (1 mm) and a pose with a ψ "
      f"at least 10 times lower exists" + ("" if len(rows) <= 12 else " (table: a sample)"))
"""),
    md(r"""
On a sizeable share of the "binding" instances the field of view binds only for the pose the NLP
starts from: rolled about the optical axis (a square view is widest along its diagonals) the
camera can realize the view exactly. A local method started at the current pose does not find
that — which is also what a camera that must move continuously, one frame at a time, can reach.
So the comparison of sections 1–3 is between two *local* answers: the NLP's is the best pose
nearby, the barrier's trades view accuracy for slack, and neither is the global optimum.

## Summary

* Where the field of view does not bind, both methods realize the view far below the pixel
  scale; the flow is cheaper per solve, the NLP exact.
* Where it binds, the paper's ρ = 1e-2 makes the barrier keep centimetres of slack at the price
  of the view: ψ typically ends above its starting value, and the default balance stop ends the
  flow after one to a few thousand steps (some runs reach the 20,000-step cap first).
* Shrinking ρ closes the gap only like √ρ, at a growing cost in steps.
* Both methods are local; on binding instances a multi-start search often finds better poses
  than either.
"""),
]


# ====================================================================== 03 paper reproduction
NB03 = [
    md(r"""
# 03 — The paper's simulation study (Section V)

Five targets fly the Olympic rings at 0.5 m/s, the three upper rings counter-clockwise and the two
lower ones clockwise; a stereo camera starting on a sphere around them localizes them with one
constant-acceleration Kalman filter per target and moves, frame by frame, to the mNBV (relative
next best view, then the barrier flow with a travel limit of 1 m/s at 30 fps; each frame runs the
flow until the view is realized, ψ < 1e-6 m², or the frame's travel is used up). Observations are
rounded to whole pixels. Both objectives, supremum (5) and centroid (6), fly from the same random
starts.

The scenario file `problems/olympic_rings.toml` says what is the paper's (camera, ρ, K, fps, speeds,
ring directions, 100 runs, the trace criterion, the random start) and what is ours (ring size and
layout, the plane of flight, the sphere radius, the run length and warm-up, the process noise, the
filter initialization, the safety margin, the seed). The paper reports: both objectives localize to
under 1.5 cm; the centroid objective has the lower trace on the symmetric rings (Fig. 7); the
supremum keeps max − mean error smaller; the correlation between mean error and the trace of the
mean covariance is 0.98 (centroid) and 0.90 (supremum); on asymmetric sets and outliers the
supremum did better.

Sections: 1. the Olympic study with Figs. 3–7 and the paper's numbers; 2. how much the outcome
depends on the barrier weight ρ; 3. our asymmetric scenario (`problems/asymmetric_outlier_sim.toml`,
entirely ours: the paper gives no such set).
"""),
    code(r"""
# Parameters. The test suite runs this notebook with MNBV_NOTEBOOK_QUICK=1: 2 runs of 4 s each.
# Full study: run it as is (or set MNBV_NOTEBOOK_QUICK=0): RUNS runs of the scenario's full
# duration (9.4 s, 283 frames) for each scenario and rho; RUNS = 100 is the paper's count (about
# ten seconds per study on 2 cores; `mnbv reproduce` is the command-line equivalent of section 1).
import os
from pathlib import Path

QUICK = os.environ.get("MNBV_NOTEBOOK_QUICK", "0") == "1"
RUNS = 2 if QUICK else 20                 # runs per objective
FRAMES = 120 if QUICK else None           # None: the scenario's duration
WORKERS = 1 if QUICK else os.cpu_count()  # processes (results do not depend on it)
SEED = None                               # None: the scenario's seed
RHO_ALTERNATIVES = (1e-3, 1e-4)           # section 2: the study again with these barrier weights
OUT = Path(os.environ.get("MNBV_NOTEBOOK_OUT", "notebook_out")) / "03_paper_reproduction"
""", tags=["parameters"]),
    code(r"""
%matplotlib inline
import dataclasses

import numpy as np
from IPython.display import Image, Markdown, display

from mnbv_opt import viz
from mnbv_opt.cli_simulate import format_table
from mnbv_opt.plots import fig7_trace, fig_errors, fig_target_errors, write_figures
from mnbv_opt.results import load_study, save_study, stack_runs, summarize
from mnbv_opt.scenarios import bundled_scenario
from mnbv_opt.simulation import run_study

OUT.mkdir(parents=True, exist_ok=True)
scn = bundled_scenario("olympic_rings")
print(f"{scn.name}: {scn.description}")
print(f"{scn.n} targets, {scn.fps:g} fps, camera {scn.camera_speed:g} m/s (travel limit {100 * scn.max_travel:.2f} cm/frame), "
      f"rho {scn.rho:g}, K {scn.gain:g}, start sphere radius {scn.start_radius:g} m, "
      f"{scn.frames} frames ({scn.duration:.2f} s), warm-up {scn.warmup_frames} frames, realization {scn.realize}")
"""),
    md(r"""
## 1. The Olympic-rings study

`run_study` simulates every run of both objectives; `save_study` writes the runs
(`<objective>.npz`) and `summary.json` into the output folder. The table is the one
`mnbv reproduce` prints (errors in cm; `corr` is the correlation the paper reports).
"""),
    code(r"""
study = run_study(scn, runs=RUNS, frames=FRAMES, workers=WORKERS, seed=SEED, progress=False)
summary = save_study(study, OUT / "olympic")
_, arrays = load_study(OUT / "olympic")
print(format_table(summary, paper=True))
"""),
    md(r"""
### Figs. 3–7

The paper's figures, drawn by `mnbv_opt.plots.write_figures` from the saved arrays: the camera
trajectories of run 0 with the targets' paths and the filters' outputs (Fig. 3), the final
estimates against the truth (Fig. 4), the minimum, mean and maximum error over time for each
objective (Figs. 5 and 6), the trace of the average updated covariance (Fig. 7), and the error per
target.
"""),
    code(r"""
paths = write_figures(arrays, OUT / "olympic", run=0, warmup_frames=scn.warmup_frames)
for p in paths:
    display(Image(filename=str(p)))
"""),
    md(r"""
### Against the paper's numbers
"""),
    code(r"""
display(Markdown(viz.markdown_table(viz.paper_header(summary), viz.paper_rows(summary))))
for line in viz.paper_verdicts(summary):
    print(line)
"""),
    md(r"""
The verdict lines are computed from this run; with few runs or a short flight the numbers move.
What to look for:

* **Field of view.** The realization keeps every predicted target three predicted standard
  deviations (plus 5 mm) inside the view, and true targets do stay in view.
* **The error level.** In our runs of this scenario with the paper's ρ the mean error does not stay
  below 1.5 cm: it falls during the first few tenths of a second, while the camera observes from
  its start, then grows to 2–4 cm (Figs. 5 and 6; in our 100-run study 2.64 cm for the centroid
  and 3.50 cm for the supremum objective after the warm-up). The run-averaged error and trace
  curves then do not track each other closely, so the correlations are lower than the paper's
  (100 runs: −0.10 centroid, 0.78 supremum).
* **The orderings** (Fig. 7: which objective has the lower trace; which has the smaller max − mean
  gap) are the paper's claims that do not depend on the absolute error level; the verdict lines say
  whether this run agrees.

The next figure shows why the error grows.
"""),
    code(r"""
fig = viz.fig_camera_distance(arrays, OUT / "olympic" / "camera_distance.png",
                              title=f"Olympic rings, rho = {scn.rho:g}: where the camera goes")
display(fig)
for o, d in arrays.items():
    c = d["truth"].mean(axis=1)
    dist = np.linalg.norm(d["camera_position"] - c[None], axis=2).mean(axis=0)
    print(f"{o:9s}: camera distance {dist[0]:.2f} m at the start -> {dist[-1]:.2f} m at the end (mean over runs)")
"""),
    md(r"""
The camera does not close in on the formation: on average it backs away, steadily under the
supremum objective (from 1.5 m to about 3.2 m), a little under the centroid objective (to about
1.8 m). The relative next best view alone always prefers a shorter range (Σ shrinks with range),
but the realization descends ψ̂, and with ρ = 1e-2 at these distances the barrier term — every
target prefers to sit deeper inside a wider view, which a camera farther away has — outweighs ψ's
pull toward a view only 3.3 cm away (notebook 02 shows the same on single instances). At 1.5–3 m
the barrier also holds ψ above the frame's 1e-6 m² "realized" threshold, so almost every frame
(all but a handful of the 28,200 per objective in our 100-run study) ends at its travel limit,
spending the whole 3.3 cm on descending ψ̂. Farther away every observation is worse (the range
variance grows with z⁴), and the errors grow with the distance.

## 2. How much depends on ρ

The paper's ρ = 1e-2 is a number without a scale: how strong the barrier is against ψ depends on
the scene's size in metres, which the paper does not give for its simulation. The same study with
smaller ρ (everything else unchanged):
"""),
    code(r"""
studies = {scn.rho: (summary, arrays)}
for rho in RHO_ALTERNATIVES:
    st = run_study(dataclasses.replace(scn, rho=rho), runs=RUNS, frames=FRAMES, workers=WORKERS, seed=SEED,
                   progress=False)
    arr = {o: stack_runs(st, o) for o in st.runs}
    studies[rho] = (summarize(st, arr), arr)
rows = []
for rho, (s, arr) in studies.items():
    for o, v in s["objectives"].items():
        d = arr[o]
        dist = np.linalg.norm(d["camera_position"] - d["truth"].mean(axis=1)[None], axis=2).mean(axis=0)
        corr = v["correlation_error_trace"]
        rows.append([f"{rho:g}" + (" (paper)" if rho == scn.rho else ""), o, f"{100 * v['mean_error_m']:.2f}",
                     f"{100 * v['max_error_m']:.2f}", f"{1e4 * v['mean_trace_m2']:.2f}",
                     "n/a" if corr is None else f"{corr:.3f}", v["fov_violations"],
                     v["realization"].get("nbv_failed", 0) + v["realization"].get("realization_failed", 0),
                     f"{dist[-1]:.2f}"])
display(Markdown(viz.markdown_table(
    ["ρ", "objective", "mean error (cm)", "max error (cm)", "mean trace (cm²)", "corr(error, trace)",
     "target-frames out of view", "failed frames", "final camera distance (m)"], rows)))
print(f"{RUNS} runs per objective and rho; errors and traces after the warm-up, averaged over runs")
"""),
    md(r"""
Read the table for the trade-off, not for a tuned answer: a weaker barrier lets the camera approach,
which sharpens every observation, but also lets targets come closer to the edges, and with a margin
of a few standard deviations an approaching camera starts to lose targets (out-of-view
target-frames, frames where the objective falls behind the camera and no view can be planned). In
our runs an intermediate ρ gives errors around the paper's 1.5 cm while keeping every target in
view, and the smallest ρ loses targets; check the rows above for this run. Nothing here was tuned
beyond trying these values.

## 3. The asymmetric scenario: a cluster and an outlier

Four targets circle in a compact cluster around the origin, a fifth circles 1.5 m away (all on
0.25 m rings at 0.5 m/s); everything else as in the Olympic scenario (with the paper's ρ), except
a larger start sphere so that the whole set fits in the view. The paper reports that the supremum
objective does better on asymmetric sets and outliers.
"""),
    code(r"""
scn_a = bundled_scenario("asymmetric_outlier_sim")
study_a = run_study(scn_a, runs=RUNS, frames=FRAMES, workers=WORKERS, seed=SEED, progress=False)
summary_a = save_study(study_a, OUT / "asymmetric")
_, arrays_a = load_study(OUT / "asymmetric")
print(format_table(summary_a))
display(Markdown(viz.markdown_table(viz.paper_header(summary_a), viz.paper_rows(summary_a))))
w = min(scn_a.warmup_frames, next(iter(arrays_a.values()))["error"].shape[1] - 1)
rows = []
for o, d in arrays_a.items():
    e = d["error"][:, w:, :].mean(axis=(0, 1))
    tr = d["trace"][:, w:, :].mean(axis=(0, 1))
    rows.append([o] + [f"{100 * v:.2f} cm / {1e4 * t:.1f} cm²" for v, t in zip(e, tr, strict=True)])
display(Markdown(viz.markdown_table(
    ["objective"] + [f"target {i}" + (" (outlier)" if i == scn_a.n - 1 else "") for i in range(scn_a.n)], rows)))
print("per target after the warm-up: mean error / mean trace of the updated covariance, averaged over runs and frames")
"""),
    code(r"""
odir = OUT / "asymmetric"
for o, k in (("centroid", 5), ("supremum", 6)):
    display(Image(filename=str(fig_errors(arrays_a[o], o, odir / f"fig{k}_errors_{o}.png", k))))
display(Image(filename=str(fig7_trace(arrays_a, odir / "fig7_trace.png", title="asymmetric set: tr(mean covariance)"))))
display(Image(filename=str(fig_target_errors(arrays_a, odir / "fig_target_errors.png", w))))
display(viz.fig_camera_distance(arrays_a, odir / "camera_distance.png", title="asymmetric set: where the camera goes"))
"""),
    md(r"""
The camera has to stay far enough back to keep the outlier and the cluster in one view (it starts
about 3 m away, the start sphere's radius), so every error is larger than on the rings. The
per-target table is where the objectives should differ: the supremum objective spends its moves on
the worst-localized target, which is often the outlier. Whether it really gives the outlier a
smaller trace and error than the centroid objective, and whether that adds up to a lower mean or
maximum error, is what the tables say for this run; with only a few runs the comparison is noisy.
In our 100-run study (paper's ρ) it did not: under the supremum objective the camera backed away
(to about 3.9 m, the centroid objective's closed in to about 2.5 m), and every target, the outlier
included, ended with a larger error and trace (outlier 9.5 cm / 92 cm² against 6.0 cm / 33 cm²);
the mean error was 8.69 cm against 4.80 cm and the worst target's 16.5 cm against 10.1 cm, with
no target out of view under either. The advantage the paper reports did not show. As with the
Olympic study, the settings the paper does not give are ours, and the outcome depends on them.
"""),
]


def main():
    for name, cells in (("01_single_instance.ipynb", NB01), ("02_barrier_vs_nlp.ipynb", NB02),
                        ("03_paper_reproduction.ipynb", NB03)):
        print("wrote", write(name, cells))


if __name__ == "__main__":
    main()
