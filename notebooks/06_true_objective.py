# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 06 — Beyond the paper: the camera pose on the true objective
#
# The paper plans a relative next best view for one target and then realizes it while keeping the
# others in view. The planners `direct` and `horizon` choose the pose itself on the uncertainty of
# every target after the next image pair, or after the next N (docs/planners.md). This notebook
# (1) solves one frame both ways and compares every target's posterior trace, (2) reads the
# committed study `mnbv study true_objective --out docs/studies/true_objective` and draws its
# figures, (3) runs a small study of its own.

# %% tags=["parameters"]
# Parameters. The test suite runs this notebook with MNBV_NOTEBOOK_QUICK=1 (small sizes).
import os
from pathlib import Path

QUICK = os.environ.get("MNBV_NOTEBOOK_QUICK", "0") == "1"
OUT = Path(os.environ.get("MNBV_NOTEBOOK_OUT", "notebook_out")) / "06_true_objective"
RUNS = 2 if QUICK else 10          # runs per planner of the small study of section 3
FRAMES = 30 if QUICK else 150      # frames per run of the small study
STEPS = 2 if QUICK else 5          # N of the horizon planner in the small study

# %%
# %matplotlib inline
import math

import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Markdown, display

from mnbv_opt.io.tomlfile import bundled_dir
from mnbv_opt.planners import DirectOptions, MNBVOptions, make_planner
from mnbv_opt.sim.leaderboard import load_leaderboard, to_markdown
from mnbv_opt.sim.report import comparison_table
from mnbv_opt.twostage import posterior_criteria
from mnbv_opt.viz.comparison import fig_bars, fig_error_time

ROOT = bundled_dir().parent          # the repository (problems/ lives there)

# %% [markdown]
# ## 1. One frame, two answers
# A frame of the Olympic scenario as the hybrid loop builds it (the filters after a first
# observation, predicted a frame ahead), with a rotation limit of 2.5° per frame. The paper's
# planner (NLP realization) and the direct planner each return a pose within the same limits; the
# posterior trace of every target is then evaluated at both poses with Lemma 2.1 in numpy
# (`posterior_criteria`).

# %%
from mnbv_opt.model.filter import initialize, predict
from mnbv_opt.model.observe import observe, predicted_guard
from mnbv_opt.planners import Frame
from mnbv_opt.sim.loop import sample_start
from mnbv_opt.sim.scenarios import bundled_scenario

scn = bundled_scenario("olympic_rings")
cam = scn.camera
X = scn.truth(2)
r0, R0, _ = sample_start(scn, np.random.default_rng(0), X[0])
y, S, vis, _ = observe(cam, r0, R0, X[0])
pred = predict(initialize(y, S, scn.velocity_std, scn.acceleration_std), scn.motion_model)
slack, lam = predicted_guard(cam, r0, R0, pred.x[:, :3], pred.P[:, :3, :3])
frame = Frame(k=0, camera=cam, position=r0, rotation=R0, predicted=pred, motion=scn.motion_model,
              max_travel=scn.max_travel, margin=scn.safety_margin(float(lam.max())), slack=slack,
              keep=slack > 0, all_in_view=bool((slack > 0).all()), max_turn=math.radians(2.5))


plans = {"current pose": (r0, R0),
         "paper (NLP)": make_planner("mnbv", cam, MNBVOptions(realization="nlp")).plan(frame),
         "direct": make_planner("direct", cam, DirectOptions()).plan(frame)}
plans = {k: (v if isinstance(v, tuple) else (v.position, v.rotation)) for k, v in plans.items()}
# tr(A - A (A + S)⁻¹ A) of every target at each pose, S = R σ² J Jᵀ Rᵀ, in numpy (not the optimizers' values)
traces = {k: posterior_criteria(cam, frame.positions, frame.covariances, r, R)[0] * 1e4 for k, (r, R) in plans.items()}
rows = ["| target | " + " | ".join(traces) + " |", "|---" * (len(traces) + 1) + "|"]
rows += [f"| {i} | " + " | ".join(f"{t[i]:.4f}" for t in traces.values()) + " |" for i in range(frame.n)]
rows += ["| **worst** | " + " | ".join(f"**{t.max():.4f}**" for t in traces.values()) + " |"]
display(Markdown("Posterior trace after the next image pair (cm²):\n\n" + "\n".join(rows)))

# %%
fig, ax = plt.subplots(figsize=(6.4, 3.2))
now = traces["current pose"]
colors = {"paper (NLP)": "tab:purple", "direct": "tab:red"}  # as in the study's figures
for j, label in enumerate(colors):
    change = 100 * (traces[label] / now - 1)
    ax.bar(np.arange(frame.n) + (j - 0.5) * 0.38, change, 0.38, label=label, color=colors[label])
worst = int(np.argmax(now))
ax.axvline(worst, color="0.5", lw=0.8, ls=":", label=f"worst target now ({worst})")
ax.axhline(0, color="k", lw=0.8)
ax.set_xlabel("target")
ax.set_ylabel("posterior trace vs current pose (%)")
ax.set_title("After the next image pair, one frame of the Olympic scenario")
ax.legend(frameon=False, fontsize=8)
fig.tight_layout()
display(fig)
plt.close(fig)

# %% [markdown]
# ## 2. The study
# 100 paired runs per planner on the Olympic rings and the asymmetric set, every planner under the
# same travel and rotation limits (problems/studies/true_objective.toml states the rules).

# %%
STUDY = ROOT / "docs" / "studies" / "true_objective"
board = load_leaderboard(STUDY)
print(f"{board['study']}: {board['description']}")
display(Markdown(comparison_table(board)))
display(fig_bars(board))
for name in board["scenarios"]:
    display(fig_error_time(board, name))

# %% [markdown]
# The full tables, with the rotation each planner used per frame and its time per frame:

# %%
display(Markdown(to_markdown(board)))

# %% [markdown]
# ## 3. A small study of one's own
# The paper's planner, the direct planner and a short horizon on a few short runs (the warm-up
# shortened to fit them), in this process.

# %%
from mnbv_opt.sim.comparison import run_comparison

OUT.mkdir(parents=True, exist_ok=True)
study_file = OUT / "small.toml"
study_file.write_text(f'''
[study]
name = "small"
reference = "paper (NLP)"
runs = {RUNS}
frames = {FRAMES}
angular_speed_factor = 2.0

[[scenarios]]
name = "olympic_rings"
set = {{ "scenario.warmup_s" = 0.5 }}

[[planners]]
label = "paper (NLP)"
objective = "supremum"
realization = "nlp"

[[planners]]
label = "direct"
kind = "direct"
objective = "supremum"

[[planners]]
label = "horizon N={STEPS}"
kind = "horizon"
objective = "supremum"
steps = {STEPS}
''')
small = run_comparison(study_file, out_dir=OUT / "small", workers=1, progress=False, force=True, figures=False)
display(Markdown(comparison_table(small)))
display(fig_bars(small))
