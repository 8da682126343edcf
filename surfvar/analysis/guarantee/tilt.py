"""The best-tilt PV of a wavefront and the least-squares piston + tilt over a pupil.

``best_tilt_pv(T, px, py)`` is ``min over (a, b) of PV(T − a·px − b·py)``: the PV with the
wavefront tilt free (what a refocus/re-point of the image gives), a small linear programme solved
exactly over a working set of pupil points. ``lsq_tilt(pupil)`` is the weighted least-squares
piston + tilt removal (an upper bound of the best-tilt PV when its PV is taken).
"""
from __future__ import annotations

import numpy as np

__all__ = ["best_tilt_pv", "best_tilt", "lsq_tilt", "TILT_LP_SEED"]

TILT_LP_SEED = 24     # pupil points from each end in the best-tilt LP's first working set
TILT_LP_ADD = 24      # violated points added per round (the worst first)


def best_tilt(T, px, py):
    """``(pv, a, b, top, bottom)``: the best-tilt PV of ``T`` (its units), the tilt (a, b) that
    attains it, and the pupil points holding the optimum on the upper and the lower side (the
    support of the LP's optimal duals: a subgradient of the best-tilt PV with respect to ``T`` is
    ``Σ_top w⁺ e_i − Σ_bottom w⁻ e_j`` with the returned weights summing to one on each side).

    A linear programme (HiGHS) over a working set of pupil points: the highest and lowest after a
    least-squares tilt removal, then every point the tilt found puts outside the LP's window,
    until none is. Worked in units of T's own range (HiGHS's feasibility tolerance is relative);
    the value is the PV of the tilt found, evaluated on all the data."""
    from scipy.optimize import linprog

    T0 = np.asarray(T, float)
    px, py = np.asarray(px, float), np.asarray(py, float)
    span = float(T0.max() - T0.min())
    if not span > 0:
        return 0.0, 0.0, 0.0, (np.array([0]), np.array([1.0])), (np.array([0]), np.array([1.0]))
    T = (T0 - T0.min()) / span
    M = np.stack([np.ones_like(px), px, py], axis=-1)
    r0 = T - M @ np.linalg.lstsq(M, T, rcond=None)[0]
    k = min(T.size, TILT_LP_SEED)
    order = np.argsort(r0, kind="stable")
    work = np.unique(np.concatenate([order[:k], order[-k:]]))
    best = (span, 0.0, 0.0)
    top = bottom = (np.array([int(np.argmax(T0))]), np.array([1.0]))
    bottom = (np.array([int(np.argmin(T0))]), np.array([1.0]))
    a = b = 0.0
    for _ in range(50):
        tw, xw, yw = T[work], px[work], py[work]
        ones, zeros = np.ones_like(tw), np.zeros_like(tw)
        # variables a, b, h (top), l (bottom): minimize h - l with l <= T - a px - b py <= h
        A_ub = np.vstack([np.stack([-xw, -yw, -ones, zeros], axis=-1), np.stack([xw, yw, zeros, ones], axis=-1)])
        r = linprog([0, 0, 1, -1], A_ub=A_ub, b_ub=np.concatenate([-tw, tw]), bounds=[(None, None)] * 4,
                    method="highs")
        if r.status != 0:
            break
        a, b, h, lo = r.x
        D = T - a * px - b * py
        pv = float(D.max() - D.min()) * span
        if pv <= best[0]:               # ties: the latest LP's tilt and its supports belong together
            best = (pv, a, b)
            m = np.asarray(r.ineqlin.marginals, float)
            nw = work.size
            wt, wb = -m[:nw], -m[nw:]
            st, sb = wt > 1e-12, wb > 1e-12
            if st.any() and sb.any():
                top = (work[st], wt[st] / wt[st].sum())
                bottom = (work[sb], wb[sb] / wb[sb].sum())
        out = np.flatnonzero((D > h + 1e-12) | (D < lo - 1e-12))
        out = out[~np.isin(out, work)]
        if out.size == 0:
            break
        add = out[np.argsort(-np.maximum(D[out] - h, lo - D[out]), kind="stable")[:TILT_LP_ADD]]
        work = np.union1d(work, add)
    pv, a, b = best
    D0 = T0 - (a * span) * px - (b * span) * py
    return float(min(D0.max() - D0.min(), pv, span)), a * span, b * span, top, bottom


def best_tilt_pv(T, px, py) -> float:
    """``min over (a, b) of PV(T − a·px − b·py)``: the PV of a wavefront with its tilt free (see
    :func:`best_tilt`)."""
    return best_tilt(T, px, py)[0]


def lsq_tilt(pupil):
    """``T ↦`` its weighted least-squares piston + tilt over the pupil, as a callable on (R,) or
    (R, n) arrays (PV-only nodes of zero weight get the fitted plane too)."""
    px, py = np.asarray(pupil.px, float), np.asarray(pupil.py, float)
    w = np.asarray(pupil.weights, float)
    A = np.stack([np.ones_like(px), px, py], axis=-1)
    M = np.linalg.solve(A.T @ (A * w[:, None]), (A * w[:, None]).T)      # (3, R)
    return lambda T: A @ (M @ np.asarray(T, float))
