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
# # 05 — Does planning with the quantization model pay off?
#
# The paper's mNBV planner against baselines on the same targets and starts (common random
# numbers): cameras that move by a rule and only look at the targets (`static`, `orbit`,
# `approach`, `random`), and the paper's planner believing a simpler measurement noise in its next
# best view (`independent`: range and bearing errors uncorrelated; `isotropic`: σ_z(z)² I). The
# committed study is `mnbv study baselines --out docs/studies/baselines` (the study file
# `problems/studies/baselines.toml` states its rules); this notebook reads its leaderboard and draws
# its figures, then runs a small study of its own to show the API.

# %% tags=["parameters"]
# Parameters. The test suite runs this notebook with MNBV_NOTEBOOK_QUICK=1 (small sizes).
import os
from pathlib import Path

QUICK = os.environ.get("MNBV_NOTEBOOK_QUICK", "0") == "1"
OUT = Path(os.environ.get("MNBV_NOTEBOOK_OUT", "notebook_out")) / "05_baselines"
RUNS = 3 if QUICK else 10          # runs per planner of the small study of section 3
FRAMES = 30 if QUICK else 120      # frames per run of the small study

# %%
# %matplotlib inline
from IPython.display import Markdown, display

from mnbv_opt.io.tomlfile import bundled_dir
from mnbv_opt.sim.leaderboard import load_leaderboard, to_markdown
from mnbv_opt.sim.report import comparison_table
from mnbv_opt.viz.comparison import fig_bars, fig_error_time

ROOT = bundled_dir().parent          # the repository (problems/ lives there)
STUDY = ROOT / "docs" / "studies" / "baselines"
board = load_leaderboard(STUDY)
print(f"{board['study']}: {board['description']}")
print(f"reference: {board['reference']}; scenarios: {', '.join(board['scenarios'])}")

# %% [markdown]
# ## 1. The leaderboard
# Mean error after the warm-up per planner and scenario, with its 95 % interval and the verdict of
# the paired Wilcoxon test against the reference (Holm-adjusted over the scenario's planners).

# %%
display(Markdown(comparison_table(board)))

# %% [markdown]
# The mean and worst-target errors with their intervals, sorted per scenario:

# %%
display(fig_bars(board))

# %% [markdown]
# ## 2. Error over time
# Run-averaged mean target error with its 95 % band and the worst target, per scenario.

# %%
for name in board["scenarios"]:
    display(fig_error_time(board, name))

# %% [markdown]
# The full tables, with the rotation and path per frame, the time per frame and every paired test:

# %%
display(Markdown(to_markdown(board)))

# %% [markdown]
# ## 3. A small study of one's own
# The same machinery from Python: a study file with two scenarios and three planners, a few short
# runs (with a warm-up shortened to fit them), in this process. `run_comparison` writes the same files as `mnbv study`.

# %%
from mnbv_opt.sim.comparison import run_comparison

OUT.mkdir(parents=True, exist_ok=True)
study_file = OUT / "small.toml"
study_file.write_text(f'''
[study]
name = "small"
reference = "paper (flow)"
runs = {RUNS}
frames = {FRAMES}
angular_speed_factor = 2.0

[[scenarios]]
name = "olympic_rings"
set = {{ "scenario.warmup_s" = 0.5 }}

[[scenarios]]
name = "crossing"
set = {{ "scenario.warmup_s" = 0.5 }}

[[planners]]
label = "paper (flow)"
objective = "supremum"

[[planners]]
label = "static"
kind = "static"

[[planners]]
label = "approach"
kind = "approach"
''')
small = run_comparison(study_file, out_dir=OUT / "small", workers=1, progress=False, force=True, figures=False)
display(Markdown(comparison_table(small)))
display(fig_bars(small))
