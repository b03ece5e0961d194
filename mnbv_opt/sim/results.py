"""Saving, loading and summarizing simulation studies.

``save_study(study, out_dir)`` writes, for each objective ``<objective>.npz`` (reload with
``np.load(path)``), with R runs, F frames, n targets:

==================  ===============  ==============================================================
array               shape            meaning
==================  ===============  ==============================================================
time                (F,)             frame times t_k = k / fps, s
truth               (F, n, 3)        true world positions x_i(t_k), m (the same for every run)
error               (R, F, n)        localization error ‖x̂_{k|k} - x_k‖ of the updated estimate, m
trace               (R, F, n)        tr(H U_{k|k} Hᵀ) of the updated position covariance, m²
estimate            (R, F, n, 3)     updated estimates x̂_{k|k} (the filters' outputs), m
camera_position     (R, F, 3)        camera position r_k at the observation of frame k, m
camera_rotation     (R, F, 3, 3)     camera rotation R_k (columns: camera axes in the world)
observed            (R, F, n)        bool; False = outside the true field of view (a violation)
fov_slack           (R, F, n)        smallest true signed slack of (14) at frame k, m (> 0: in view)
margin              (R, F)           safety margin the plan kept for frame k -> k+1, m (0: none)
status              (R, F)           the plan's status, names in ``status_names`` (index = code)
frame_end           (R, F)           how the frame's motion ended, names in ``frame_end_names`` (index = code)
travel              (R, F)           camera displacement ‖r_{k+1} - r_k‖, m
path_length         (R, F)           the camera's path k -> k+1 (the flow's steps summed; else = travel), m
turn_deg            (R, F)           the rotation angle along it (the flow's steps; else the angle of R_kᵀ R_{k+1}), deg
start_tries         (R,)             start samples drawn until one saw every target
run_seconds         (R,)             wall time of each run inside its worker, s
stage_seconds       (R, 4)           time per stage (observe, filter, plan, realize), s
status_names        (9,)             str
frame_end_names     (11,)            str
==================  ===============  ==============================================================

``frame_end``, ``path_length``, ``turn_deg`` and ``frame_end_names`` are missing from studies saved
before they were recorded (and from a study with a run loaded from such a folder); their summary
entries are then None.

and ``summary.json`` (see :func:`summarize`).
"""

from __future__ import annotations

import json
import platform
from pathlib import Path

import numpy as np

from mnbv_opt.planners.base import FAILURE_STATUSES, FRAME_ENDS, PLAN_STATUSES
from mnbv_opt.sim.loop import STAGES
from mnbv_opt.sim.montecarlo import StudyResult

ARRAYS_PER_RUN = (
    "error", "trace", "estimate", "camera_position", "camera_rotation", "observed", "fov_slack",
    "margin", "status", "travel",
)
#: per-run arrays added later (None in runs loaded from older folders: then left out)
ARRAYS_PER_RUN_OPTIONAL = ("frame_end", "path_length", "turn_deg")


def stack_runs(study: StudyResult, objective: str) -> dict:
    """The runs of one objective as the arrays of the module docstring."""
    rr = study.runs[objective]
    d = {k: np.stack([getattr(r, k) for r in rr]) for k in ARRAYS_PER_RUN}
    for k in ARRAYS_PER_RUN_OPTIONAL:
        if all(getattr(r, k) is not None for r in rr):
            d[k] = np.stack([getattr(r, k) for r in rr])
    if "frame_end" in d:
        d["frame_end_names"] = np.array(FRAME_ENDS)
    d["time"] = study.scenario.times(study.frames)
    d["truth"] = study.scenario.truth(study.frames)
    d["start_tries"] = np.array([r.start_tries for r in rr])
    d["run_seconds"] = np.array([r.seconds for r in rr])
    d["stage_seconds"] = np.stack([r.stage_seconds for r in rr])
    d["status_names"] = np.array(PLAN_STATUSES)
    return d


def _pearson(a: np.ndarray, b: np.ndarray) -> float | None:
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.size < 2 or np.std(a) == 0 or np.std(b) == 0:
        return None
    return float(np.corrcoef(a, b)[0, 1])


def warmup_index(warmup_frames: int, frames: int) -> int:
    """The first frame after the warm-up that the statistics use (at least the last frame)."""
    return min(int(warmup_frames), int(frames) - 1)


def run_mean_errors(error: np.ndarray, warmup_frames: int) -> np.ndarray:
    """Per run, the error averaged over the targets and the frames after the warm-up.

    Parameters
    ----------
    error : ndarray, shape (R, F, n)
        The ``error`` array of a study (m).
    warmup_frames : int
        Frames of the warm-up (:func:`warmup_index`).

    Returns
    -------
    ndarray, shape (R,)
        m; their mean is ``mean_error_m`` (every run has the same frames and targets), and their
        spread gives ``mean_error_ci95_m`` (:func:`mean_ci95`).
    """
    err = np.asarray(error, float)
    return err[:, warmup_index(warmup_frames, err.shape[1]):, :].mean(axis=(1, 2))


def mean_ci95(values) -> list | None:
    """The 95 % Student-t confidence interval of the mean of independent ``values``.

    ``mean ± t(0.975, R−1) · s / √R`` with ``s`` the sample standard deviation (ddof 1) of the R
    values; ``[low, high]``, or None for fewer than two values.
    """
    from scipy.special import stdtrit  # the t quantile; scipy.stats takes seconds to import

    v = np.asarray(values, float).reshape(-1)
    if v.size < 2:
        return None
    m = float(v.mean())
    half = float(stdtrit(v.size - 1, 0.975) * v.std(ddof=1) / np.sqrt(v.size))
    return [m - half, m + half]


def summarize_arrays(d: dict, warmup_frames: int, wall_seconds: float | None = None) -> dict:
    """The statistics of one objective (keys of summary.json); every average is over ALL runs.

    - ``final_mean_error_m``: the mean over targets of the error at the last frame, averaged over runs;
    - ``final_max_error_m``: the largest target error at the last frame, averaged over runs (the
      end of the "max" curve of Figs. 5-6); ``final_worst_error_m``: the largest over runs too;
    - ``mean_error_m``: the error averaged over targets, runs and the frames after the warm-up;
      ``mean_error_ci95_m``: its 95 % t-interval ``[low, high]`` over the per-run means
      (:func:`run_mean_errors`, :func:`mean_ci95`; None for one run);
      ``max_error_m``: the largest target error per frame averaged the same way;
    - ``fov_violations``: target-frames outside the true field of view (all runs, all frames);
    - ``correlation_error_trace``: Pearson correlation, over all frames, between the run-averaged
      mean-error curve (Figs. 5-6) and the run-averaged trace of the average updated covariance
      (Fig. 7, ``tr(mean_i U_i) = mean_i tr U_i``); ``..._after_warmup`` the same after the warm-up;
    - ``frame_ends``: how many frames (all runs) ended each way, every name of ``FRAME_ENDS`` (they
      sum to runs × frames; the last frame of a run is ``last_frame``); ``realized_frames``: those that
      ended with the view realized (``view_reached`` or ``at_floor``);
    - ``mean_path_length_per_frame_m``, ``mean_turn_per_frame_deg``: the camera's path and rotation
      angle per frame (``path_length``, ``turn_deg``), averaged over runs and all frames but the last;
    - ``mean_range_m``: the camera's distance to the true targets, averaged over targets, runs and the
      frames after the warm-up; ``final_range_m`` the same at the last frame.

    The frame-end and motion entries are None for arrays saved before they were recorded.
    """
    err, tr = d["error"], d["trace"]
    R, F, n = err.shape
    w = warmup_index(warmup_frames, F)
    mean_curve = err.mean(axis=2).mean(axis=0)
    max_curve = err.max(axis=2).mean(axis=0)
    min_curve = err.min(axis=2).mean(axis=0)
    trace_curve = tr.mean(axis=2).mean(axis=0)
    status = d["status"]
    names = [str(s) for s in d["status_names"]]
    counts = {names[c]: int((status == c).sum()) for c in range(len(names)) if (status == c).any()}
    frames_total = R * F
    ends = None
    if "frame_end" in d:
        end_names = [str(s) for s in d["frame_end_names"]]
        fe = d["frame_end"]
        ends = {name: int((fe == c).sum()) for c, name in enumerate(end_names)}
    rng = np.linalg.norm(d["truth"][None, :F] - d["camera_position"][:, :, None, :], axis=3)  # (R, F, n)
    run_sec = d["run_seconds"]
    stage = d["stage_seconds"].sum(axis=0)
    out = {
        "runs": int(R),
        "frames": int(F),
        "targets": int(n),
        "warmup_frames": int(w),
        "final_mean_error_m": float(err[:, -1, :].mean()),
        "final_max_error_m": float(err[:, -1, :].max(axis=1).mean()),
        "final_worst_error_m": float(err[:, -1, :].max()),
        "mean_error_m": float(err[:, w:, :].mean()),
        "mean_error_ci95_m": mean_ci95(run_mean_errors(err, w)),
        "max_error_m": float(max_curve[w:].mean()),
        "min_error_m": float(min_curve[w:].mean()),
        "mean_trace_m2": float(trace_curve[w:].mean()),
        "final_trace_m2": float(trace_curve[-1]),
        "fov_violations": int((~d["observed"]).sum()),
        "runs_with_violations": int((~d["observed"]).any(axis=(1, 2)).sum()),
        "min_true_fov_slack_m": float(d["fov_slack"].min()),
        "correlation_error_trace": _pearson(mean_curve, trace_curve),
        "correlation_error_trace_after_warmup": _pearson(mean_curve[w:], trace_curve[w:]),
        "plan_status": counts,
        "failed_frames": int(sum(counts.get(k, 0) for k in (*FAILURE_STATUSES, "no_target_in_view"))),
        "mean_travel_per_frame_m": float(d["travel"][:, :-1].mean()),
        "frame_ends": ends,
        "realized_frames": None if ends is None else ends.get("view_reached", 0) + ends.get("at_floor", 0),
        "mean_path_length_per_frame_m": float(d["path_length"][:, :-1].mean()) if "path_length" in d else None,
        "mean_turn_per_frame_deg": float(d["turn_deg"][:, :-1].mean()) if "turn_deg" in d else None,
        "mean_range_m": float(rng[:, w:].mean()),
        "final_range_m": float(rng[:, -1].mean()),
        "wall_seconds": None if wall_seconds is None else float(wall_seconds),
        "cpu_seconds": float(run_sec.sum()),
        "frames_per_second_per_worker": float(frames_total / run_sec.sum()) if run_sec.sum() > 0 else None,
        "frames_per_second_wall": float(frames_total / wall_seconds) if wall_seconds else None,
        "seconds_per_frame_by_stage": {s: float(stage[i] / frames_total) for i, s in enumerate(STAGES)},
    }
    return out


def curves(d: dict) -> dict:
    """Run-averaged curves over frames: min/mean/max error (m) and the trace (m²)."""
    err = d["error"]
    return {
        "min": err.min(axis=2).mean(axis=0),
        "mean": err.mean(axis=2).mean(axis=0),
        "max": err.max(axis=2).mean(axis=0),
        "trace": d["trace"].mean(axis=2).mean(axis=0),
    }


def summarize(study: StudyResult, arrays: dict | None = None) -> dict:
    """summary.json: the scenario's settings and, per objective, :func:`summarize_arrays`."""
    scn = study.scenario
    arrays = arrays or {o: stack_runs(study, o) for o in study.runs}
    per = {o: summarize_arrays(arrays[o], scn.warmup_frames, study.wall_seconds.get(o)) for o in study.runs}
    options = study.planner_options or scn.planner_options
    return {
        "scenario": scn.name,
        "source": portable_source(scn.source),
        "overrides": dict(scn.overrides),
        "seed": study.seed,
        "planner": scn.planner,
        # the flow's frame stop (None for the NLP, which has none, and for planners without one)
        "frame_stop": getattr(options, "frame_stop", None) if getattr(options, "realization", None) != "nlp" else None,
        "planner_options": _options_record(options),
        "workers": study.workers,
        "resumed_runs": study.resumed,
        "scheduler": study.scheduler,
        "fps": scn.fps,
        "frames": study.frames,
        "duration_s": study.frames / scn.fps,
        "warmup_s": min(scn.warmup_frames, study.frames - 1) / scn.fps,
        "targets": scn.n,
        "camera": camera_record(scn.camera),
        "camera_speed_m_s": scn.camera_speed,
        "max_travel_m": scn.max_travel,
        "python": platform.python_version(),
        "objectives": per,
    }


def camera_record(camera) -> dict:
    """The stereo camera as JSON (summary.json's ``camera``); :func:`camera_from_summary` reads it back."""
    return {k: float(getattr(camera, k)) for k in ("baseline", "width", "fov_deg", "pixel_sigma")}


def camera_from_summary(summary: dict):
    """The study's StereoCamera from summary.json, or None for a study saved before it was recorded."""
    from mnbv_opt.model.camera import StereoCamera

    c = summary.get("camera")
    return None if c is None else StereoCamera(**c)


def _options_record(options) -> dict:
    """A planner's options as JSON (nested dataclasses as dicts, tuples as lists)."""
    import dataclasses

    def plain(v):
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        return v

    return plain(options)


def portable_source(source: str) -> str:
    """A bundled scenario's file as ``problems/<name>.toml`` (not this machine's absolute path); any
    other file as given."""
    from mnbv_opt.io.tomlfile import bundled_dir

    try:
        return f"problems/{Path(source).resolve().relative_to(bundled_dir().resolve())}"
    except ValueError:
        return source


def save_study(study: StudyResult, out_dir, figures: bool = False, animate: bool = False) -> dict:
    """Write ``<objective>.npz`` for every objective, the figures (with ``figures``:
    :func:`mnbv_opt.viz.study.write_figures`, PNG and PDF), an animation of run 0 per objective (with
    ``animate``: ``animation_<objective>.gif``) and ``summary.json`` into out_dir, each atomically;
    return the summary. ``summary["files"]`` lists exactly the files of this study (the per-run
    files under ``runs/`` and ``study.json`` aside)."""
    from mnbv_opt.sim.store import atomic_npz, atomic_text

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    arrays = {o: stack_runs(study, o) for o in study.runs}
    files = []
    for o, d in arrays.items():
        files.append(atomic_npz(out / f"{o}.npz", d).name)
    if figures:
        from mnbv_opt.viz.study import write_figures

        files += [p.name for p in write_figures(arrays, out, run=0, warmup_frames=study.scenario.warmup_frames,
                                                camera=study.scenario.camera)]
    if animate:
        from mnbv_opt.viz.animate import animate_run

        for o in arrays:
            files.append(animate_run(arrays, out / f"animation_{o}.gif", o, run=0, camera=study.scenario.camera).name)
    summary = summarize(study, arrays)
    summary["files"] = sorted(files) + ["summary.json"]
    atomic_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def load_study(out_dir) -> tuple[dict, dict]:
    """``(summary, arrays)``: summary.json and, per objective, a dict of the saved arrays."""
    out = Path(out_dir)
    summary = json.loads((out / "summary.json").read_text())
    arrays = {}
    for o in summary["objectives"]:
        with np.load(out / f"{o}.npz") as z:
            arrays[o] = {k: z[k] for k in z.files}
    return summary, arrays


#: the paper's Section V numbers the study is compared with
PAPER = {
    "error_bound_m": 0.015,
    "correlation": {"centroid": 0.98, "supremum": 0.90},
}


def paper_verdicts(summary: dict) -> list[str]:
    """One line per claim of the paper's Section V: does this study's summary agree?"""
    obj = summary["objectives"]
    bound = PAPER["error_bound_m"]
    out = []
    for o, s in obj.items():
        e = s["mean_error_m"]
        out.append(f"{o}: mean error after the warm-up {100 * e:.2f} cm -> "
                   f"{'below' if e < bound else 'NOT below'} the paper's {100 * bound:.1f} cm")
        c, pc = s["correlation_error_trace"], PAPER["correlation"].get(o)
        if pc is not None:
            out.append(f"{o}: correlation of mean error and trace {'n/a' if c is None else f'{c:.3f}'} "
                       f"(paper {pc:.2f})")
    viol = sum(s["fov_violations"] for s in obj.values())
    out.append(f"target-frames outside the view: {viol} -> {'as the paper (all in view)' if viol == 0 else 'NOT as the paper'}")
    if "centroid" in obj and "supremum" in obj:
        c, s_ = obj["centroid"]["mean_trace_m2"], obj["supremum"]["mean_trace_m2"]
        out.append(f"mean trace after the warm-up: centroid {1e4 * c:.2f} cm², supremum {1e4 * s_:.2f} cm² -> "
                   f"{'centroid lower, as the paper' if c < s_ else 'supremum lower (paper: centroid lower)'}")
        gc = obj["centroid"]["max_error_m"] - obj["centroid"]["mean_error_m"]
        gs = obj["supremum"]["max_error_m"] - obj["supremum"]["mean_error_m"]
        out.append(f"max - mean error after the warm-up: centroid {100 * gc:.2f} cm, supremum {100 * gs:.2f} cm -> "
                   f"{'supremum smaller, as the paper' if gs < gc else 'centroid smaller (paper: supremum smaller)'}")
    return out
