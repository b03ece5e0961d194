#!/usr/bin/env bash
# Every study, sweep and calibration whose numbers appear in README.md and docs/: run from the
# repository's root (about an hour on 2 cores). Each command writes its folder's summary.json /
# sweep.json / tuning.json and figures; `python -m mnbv_opt.sim.report --write` then rewrites the
# generated blocks of README.md and docs/*.md from those files (a test checks they agree).
#
# The plan was fixed before any of these ran: the tuned set-up (the bundled scenarios: sigma and q
# from `mnbv tune-filter`, the floor frame stop), 100 runs per study (the paper's count), 50 runs per
# sweep point (compute budget), seed 1 (the scenarios'), 2 workers (results do not depend on it).
set -euo pipefail
F=docs/figures
W="--workers 2 --force --quiet"

# the filter's noise models, from calibration runs (no planner, no closed-loop study)
mnbv tune-filter olympic_rings --out docs/tuning/olympic_rings --quiet > /dev/null
mnbv tune-filter asymmetric_outlier_sim --out docs/tuning/asymmetric_outlier_sim --quiet > /dev/null
mnbv tune-filter swarm --out docs/tuning/swarm --quiet > /dev/null
mnbv tune-filter crossing --out docs/tuning/crossing --quiet > /dev/null

# the bundled scenarios' trajectories (docs/scenarios.md)
python -m mnbv_opt.viz.scenario olympic_rings asymmetric_outlier_sim swarm crossing --out docs/figures/scenarios > /dev/null

# the paper's study at the tuned set-up, both realizations, and with the paper's sigma / the old frame stop
mnbv simulate olympic_rings --runs 100 $W --out $F/olympic_rings/flow --animate
mnbv simulate olympic_rings --runs 100 $W --out $F/olympic_rings/nlp --realization nlp
mnbv simulate olympic_rings --runs 100 $W --out $F/olympic_rings/flow_view_tol --set planner.frame_stop=view_tol
mnbv simulate olympic_rings --runs 100 $W --out $F/olympic_rings/flow_paper_sigma --set camera.pixel_sigma=1
mnbv simulate olympic_rings --runs 100 $W --out $F/olympic_rings/nlp_paper_sigma --set camera.pixel_sigma=1 --realization nlp
# a baseline: the camera keeps its start position and only turns toward the targets (planner "static")
mnbv simulate olympic_rings --runs 100 $W --out $F/olympic_rings/static --planner static
mnbv simulate asymmetric_outlier_sim --runs 100 $W --out $F/asymmetric_outlier_sim/flow
mnbv simulate asymmetric_outlier_sim --runs 100 $W --out $F/asymmetric_outlier_sim/nlp --realization nlp
mnbv simulate asymmetric_outlier_sim --runs 100 $W --out $F/asymmetric_outlier_sim/flow_view_tol --set planner.frame_stop=view_tol

# overlays: flow vs NLP, and the two frame stops
for s in olympic_rings asymmetric_outlier_sim; do
  mnbv plot $F/$s/flow $F/$s/nlp --out $F/$s/compare_realizations
  mnbv plot $F/$s/flow $F/$s/flow_view_tol --labels "floor stop,view_tol stop" --out $F/$s/compare_frame_stops
done
# the planner comparison (docs/studies.md): the paper's planner against baselines on four scenarios,
# its rules in problems/studies/baselines.toml
mnbv study baselines --workers 2 --force --quiet --out docs/studies/baselines > /dev/null
mnbv study true_objective --workers 2 --force --quiet --out docs/studies/true_objective > /dev/null
mnbv study horizon_pilot --workers 2 --force --quiet --out docs/studies/horizon_pilot > /dev/null

# sensitivity around the tuned set-up (one parameter at a time; rho does not enter the NLP)
mnbv sweep olympic_rings --vary filter.q=0.1,0.36,1,3,10 --vary camera.pixel_sigma=0.288675134594813,1 \
  --vary planner.rho=0.001,0.01,0.1 --runs 50 $W --out docs/sweeps/olympic_rings/flow
mnbv sweep olympic_rings --set planner.realization=nlp --vary filter.q=0.1,0.36,1,3,10 \
  --vary camera.pixel_sigma=0.288675134594813,1 --runs 50 $W --out docs/sweeps/olympic_rings/nlp

# robustness of the tuning (docs/tuning.md): other seeds, more directions, one range at a time
R=docs/tuning/robustness
mnbv tune-filter olympic_rings --seed 2 --out $R/olympic_rings_seed2 --quiet
mnbv tune-filter olympic_rings --seed 3 --out $R/olympic_rings_seed3 --quiet
mnbv tune-filter olympic_rings --runs 16 --out $R/olympic_rings_runs16 --quiet
for r in 1.5 2 2.5; do mnbv tune-filter olympic_rings --ranges $r --out $R/olympic_rings_range$r --quiet; done
mnbv tune-filter asymmetric_outlier_sim --seed 2 --out $R/asymmetric_outlier_sim_seed2 --quiet
for r in 3 4 5; do mnbv tune-filter asymmetric_outlier_sim --ranges $r --out $R/asymmetric_outlier_sim_range$r --quiet; done
