"""The dense QP of the receding-horizon planner's SQP (:mod:`mnbv_opt.planners.horizon_sqp`): its solvers
(DAQP, qpOASES when DAQP fails; every answer checked against all rows), the pruning of rows that cannot
bind in the trust box, and the convexification that keeps the Lagrangian's Hessian on the tangent
space of the active rows."""

from __future__ import annotations

import contextlib
import os
import sys
import threading

import casadi as ca
import numpy as np

from mnbv_opt.compiled import Buffered

#: the smallest eigenvalue the QP's Hessian is clipped to (scaled variables; the objective is of order one)
MIN_EIG = 1e-6
#: a QP solution off its rows or bounds by more than this is a failed QP
QP_FEAS_TOL = 1e-9
_LOCK = threading.Lock()


_QP: dict = {}


#: the QP solvers: DAQP (dense dual active set, fast), qpOASES (primal active set with its
#: degeneracy handling) when DAQP fails (cycling on degenerate rows, measured)
QP_PLUGINS = {"daqp": {"daqp": {"primal_tol": 1e-10}}, "qpoases": {"printLevel": "none", "sparse": False}}


def _qp(nv: int, nc: int, plugin: str = "daqp") -> Buffered:
    """The cached dense QP solver of this size; qpOASES afresh every time (CasADi hot-starts it from
    its previous call, which makes a plan depend on the ones before it at the 1e-9 level)."""
    with _LOCK:
        B = None if plugin == "qpoases" else _QP.get((nv, nc, plugin))
        if B is None:  # (qpOASES is not stored: built afresh every time)
            with _stdout_silenced():  # (qpOASES prints its licence banner on stdout when it sets up)
                S = ca.conic("horizon_qp", plugin, {"h": ca.Sparsity.dense(nv, nv), "a": ca.Sparsity.dense(nc, nv)},
                             {"error_on_fail": False, "print_time": False, **QP_PLUGINS[plugin]})
                B = Buffered(S)
                if plugin != "qpoases":
                    _QP[(nv, nc, plugin)] = B
            B.names = dict(zip(S.name_in(), range(S.n_in()), strict=True))
            B.outnames = dict(zip(S.name_out(), range(S.n_out()), strict=True))
        return B


def active_rows(rows_epi, om, mu, lam, has_turn: bool) -> np.ndarray:
    """The QP rows whose multipliers (of the last QP, or the warm start) are nonzero, in the QP's row order."""
    act = [om[i, j] > 0 for i, j in rows_epi]
    act = np.r_[np.asarray(act, bool), (mu != 0).ravel(), (lam > 0).ravel()]
    if not has_turn:
        act[-2 * len(lam) + 1::2] = False
    return act


def solve_qp(H, g, A, lba, uba, lbx, ubx, keep) -> tuple[bool, np.ndarray, np.ndarray]:
    """The QP on the rows ``keep`` (DAQP, else qpOASES): ``(ok, x, lam_a)`` with the multipliers of
    the dropped rows 0. A solution off any row (dropped ones included) or bound by more than
    :data:`QP_FEAS_TOL` is a failure."""
    Ak, lbk, ubk = A[keep], lba[keep], uba[keep]
    d = np.zeros(len(g))
    for plugin in QP_PLUGINS:
        QP = _qp(len(g), len(Ak), plugin)
        a, nm = QP.args, QP.names
        a[nm["h"]][:] = H.ravel(order="F")
        a[nm["g"]][:] = g
        a[nm["a"]][:] = Ak.ravel(order="F")
        a[nm["lba"]][:], a[nm["uba"]][:] = lbk, ubk
        a[nm["lbx"]][:], a[nm["ubx"]][:] = lbx, ubx
        a[nm["x0"]][:] = 0.0
        if plugin == "qpoases":
            with _stdout_silenced():  # (qpOASES prints its licence banner on stdout when it sets up)
                QP()
        else:
            QP()
        d = QP.res[QP.outnames["x"]].copy()
        if not (QP.stats().get("success", False) and np.all(np.isfinite(d))):
            continue
        Ad = A @ d
        if max(float((lba - Ad).max(initial=0.0)), float((Ad - uba).max(initial=0.0)), float((lbx - d).max()),
               float((d - ubx).max())) <= QP_FEAS_TOL:
            lam = np.zeros(len(A))
            lam[keep] = QP.res[QP.outnames["lam_a"]]
            return True, d, lam
    return False, d, np.zeros(len(A))


@contextlib.contextmanager
def _stdout_silenced():
    """File descriptor 1 pointed at /dev/null for the duration (C libraries' prints included)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def fov_rows(nc: int, n_epi: int, nfov: int) -> np.ndarray:
    """The mask of the field-of-view rows among the QP's ``nc`` rows."""
    m = np.zeros(nc, bool)
    m[n_epi: n_epi + nfov] = True
    return m


def may_bind(A: np.ndarray, lba: np.ndarray, uba: np.ndarray, delta: float, ny: int, nt: int, n_epi: int,
              N: int) -> np.ndarray:
    """The QP rows that can be active somewhere in the trust box ``|y| <= delta`` (the others are
    dropped from the QP: DAQP's set-up costs grow with the rows, and most field-of-view rows are far
    from their bound). A field-of-view or limit row is kept when its bound is within
    ``delta ‖a_y‖₁`` of its value at y = 0; an epigraph row (frame j's target i) when its largest value
    over the box reaches the smallest largest-value of frame j's rows (else another target is the
    frame's supremum everywhere in the box)."""
    reach = delta * np.abs(A[:, :ny]).sum(1)
    keep = np.ones(len(A), bool)
    # rows g + a y >= lo (the field of view: lba finite, uba inf) and g + a y <= hi (limits, epigraph)
    lo_rows = np.isfinite(lba) & ~np.isfinite(uba)
    keep[lo_rows] = -lba[lo_rows] - reach[lo_rows] <= 1e-12  # (lba = -value at y = 0, before the slack)
    hi_rows = np.isfinite(uba) & ~np.isfinite(lba)
    hi_rows[:n_epi] = False
    keep[hi_rows] = uba[hi_rows] - reach[hi_rows] <= 1e-12
    keep[~np.isfinite(lba) & ~np.isfinite(uba)] = False
    if n_epi:  # epigraph rows: value at 0 is -uba (t - s h), per frame
        j = np.argmax(A[:n_epi, ny:ny + nt] != 0, axis=1)  # (each row's frame: its -1 on δt_j)
        top = -uba[:n_epi] + reach[:n_epi]
        bottom = -uba[:n_epi] - reach[:n_epi]
        best = np.full(N, -np.inf)
        np.maximum.at(best, j, bottom)
        keep[:n_epi] = top >= best[j] - 1e-12
    return keep


def _is_pd(H: np.ndarray) -> bool:
    try:
        np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        return False
    return True


def convexified(H: np.ndarray, A: np.ndarray, active: np.ndarray) -> np.ndarray:
    """A positive definite stand-in for the Lagrangian's Hessian H that keeps its curvature on the
    tangent space of the active rows: ``H + ρ Σ_active â âᵀ`` (â the rows normalized), which has the
    same reduced Hessian and, when that is positive definite, is positive definite itself for ρ large
    enough (Debreu's lemma); ρ is multiplied by 4 from ``max(10 |λ_min(H)|, 10 MIN_EIG)`` until it is
    (three times at most), and what negative
    curvature remains (none on the tangent space if the reduced Hessian is PD) is clipped to
    :data:`MIN_EIG`. Near a solution the added term costs nothing: the step's component along the
    active normals is the constraints' residual, of second order."""
    H = 0.5 * (H + H.T)
    I = np.eye(len(H)) * MIN_EIG
    if _is_pd(H - I):
        return H
    if active.any():
        Aa = A[active]
        Aa = Aa / np.maximum(np.linalg.norm(Aa, axis=1), 1e-300)[:, None]
        AtA = Aa.T @ Aa
        rho = max(10.0 * abs(float(np.linalg.eigvalsh(H)[0])), 10.0 * MIN_EIG)
        for _ in range(3):
            Hr = H + rho * AtA
            if _is_pd(Hr - I):
                return Hr
            rho *= 4.0
        H = Hr
    ev, Q = np.linalg.eigh(H)
    return (Q * np.maximum(ev, MIN_EIG)) @ Q.T


__all__ = ["QP_PLUGINS", "MIN_EIG", "QP_FEAS_TOL", "solve_qp", "may_bind", "convexified", "active_rows", "fov_rows"]
