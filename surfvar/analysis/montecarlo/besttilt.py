"""The best-tilt PV of many wavefronts at once, exactly: ``min over (a, b) of PV(T − a·px − b·py)``
per row of T, by the exchange algorithm of discrete Chebyshev approximation, with a certificate
and the linear programme as the fallback (docs/montecarlo.md, "Best-tilt PV").

The PV with the tilt free is twice the best uniform (Chebyshev) approximation error of T by a
plane c + a·px + b·py over the pupil points. For any four points in general position the plane
that levels them (equal and opposite errors ±E in the signs their affine dependency gives) has a
levelled error E that no plane beats on those four points (de la Vallée Poussin), so E is a lower
bound of the minimum over all points; the exchange step swaps the point of largest error into the
reference — it is the dual simplex step of the linear programme, with the ratio test done by
trying the four swaps — and E grows until no point exceeds it. Then the plane's PV over all points
is within rounding of 2E: the value is certified, not trusted. Rows whose certificate fails (after
``max_iter`` swaps, or an exchange that stops gaining) are solved by the linear programme
(:func:`surfvar.analysis.guarantee.best_tilt_pv`).

Work per row is a few swaps over a working set of pupil points (the extremes of the
least-squares-tilt residual), one full pass to verify, and more swaps over all points only for
rows where the verification finds a point outside. Everything is vectorized over rows; the
arithmetic of a row does not depend on the other rows (results are the same bits however rows are
batched).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Half the pupil points of the first working set: the 2·WORKING_POINTS farthest from the middle
#: of the least-squares-tilt residual's range (from both ends).
WORKING_POINTS = 24
#: Exchange steps before a row falls back to the linear programme.
MAX_SWAPS = 60
#: Relative gap between the plane's PV over all points and the levelled lower bound 2E that
#: certifies a row (the data are scaled to their range, so this is relative to the row's range).
CERT_RTOL = 1e-12
CERT_ATOL = 4e-15
#: A reference point of weight below this share of the largest (three points on a line) keeps its
#: sign from when it entered.
DEGENERATE = 1e-12
#: Exchange steps in a row that may leave E where it was (degenerate references) before a row is
#: given up (to the certificate, then the LP).
FLAT_STEPS = 6

_TRIANGLES = np.array([(1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2)])


@dataclass
class BestTilt:
    """Result of :func:`best_tilt_pv_rows` for n rows.

    Attributes
    ----------
    pv : ndarray (n,)
        ``min over (a, b) of max(T − a px − b py) − min(...)``, in the units of T.
    a, b : ndarray (n,)
        The tilt coefficients found (units of T per unit of px, py); NaN where the LP was used.
    lower : ndarray (n,)
        The certified lower bound 2E (units of T); ``pv − lower`` is the certificate's gap.
    certified : ndarray of bool (n,)
        Rows settled by the exchange algorithm (the others by the linear programme).
    swaps : ndarray of int (n,)
        Exchange steps taken.
    """

    pv: np.ndarray
    a: np.ndarray
    b: np.ndarray
    lower: np.ndarray
    certified: np.ndarray
    swaps: np.ndarray

    @property
    def lp_fallbacks(self) -> int:
        return int(np.sum(~self.certified))


def _area2(X, Y, a, b, c):
    """Twice the signed area of the triangles (a, b, c) of the rows' four points."""
    return (X[..., b] - X[..., a]) * (Y[..., c] - Y[..., a]) - (X[..., c] - X[..., a]) * (Y[..., b] - Y[..., a])


def _levelled(X, Y, Z, stored=None):
    """The affine dependency w (…, 4) of four points (Σ w = 0, Σ w x = 0, Σ w y = 0), the levelled
    error E ≥ 0 of values Z on them and the signs σ of the levelled residuals. A point of zero
    weight (the other three on a line: a degenerate reference) keeps its ``stored`` sign, the sign
    it entered with, so that the reference still fixes one plane."""
    w = np.stack([_area2(X, Y, 1, 2, 3), -_area2(X, Y, 0, 2, 3), _area2(X, Y, 0, 1, 3), -_area2(X, Y, 0, 1, 2)],
                 axis=-1)
    s = np.add.reduce(w * Z, axis=-1)
    aw = np.add.reduce(np.abs(w), axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        E = np.abs(s) / aw
    sigma = np.sign(w) * np.where(s < 0, -1.0, 1.0)[..., None]
    if stored is not None:
        zero = np.abs(w) <= DEGENERATE * np.max(np.abs(w), axis=-1, keepdims=True)
        sigma = np.where(zero, stored, sigma)
    return w, E, sigma


def _plane(X, Y, Z, w, E, sigma):
    """The levelling plane c + a x + b y of a reference: through the points (x_j, y_j, Z_j − σ_j E)
    of the triangle of largest area (the one opposite the largest |w_j|)."""
    n = X.shape[0]
    tri = _TRIANGLES[np.argmax(np.abs(w), axis=1)]
    r = np.arange(n)[:, None]
    x, y, z = X[r, tri], Y[r, tri], (Z - sigma * E[:, None])[r, tri]
    ux, uy, uz = x[:, 1] - x[:, 0], y[:, 1] - y[:, 0], z[:, 1] - z[:, 0]
    vx, vy, vz = x[:, 2] - x[:, 0], y[:, 2] - y[:, 0], z[:, 2] - z[:, 0]
    nx = uy * vz - uz * vy
    ny = uz * vx - ux * vz
    nz = ux * vy - uy * vx
    with np.errstate(invalid="ignore", divide="ignore"):
        a = -nx / nz
        b = -ny / nz
    c = z[:, 0] - a * x[:, 0] - b * y[:, 0]
    return c, a, b


def _start(px, py):
    """Four pupil points in general position to start every row from: the extreme points in x
    and y (or in the diagonal directions), or None."""
    for u, v in ((px, py), (px + py, py - px)):
        idx = np.array([np.argmax(u), np.argmax(v), np.argmin(u), np.argmin(v)])
        if np.unique(idx).size == 4:
            w, _, _ = _levelled(px[idx][None], py[idx][None], np.zeros((1, 4)))
            scale = float(np.ptp(px) * np.ptp(py)) or 1.0
            if np.all(np.abs(w) > 1e-6 * scale):
                return idx
    return None


def _exchange(Tn, px, py, S, I, sig, max_iter):
    """Exchange steps for rows of ``Tn`` (n, R) over their working sets ``S`` (n, m) of point
    indices (``None``: all points), from references ``I`` (n, 4) with signs ``sig`` (n, 4).
    Returns the final references and signs, their planes (c, a, b), levelled errors E and the
    steps taken — without deciding about points outside the set. A step that does not raise E
    (a degenerate reference) is allowed :data:`FLAT_STEPS` times in a row."""
    n = Tn.shape[0]
    I = I.copy()
    sig = sig.copy()
    C, A, B, E = (np.zeros(n) for _ in range(4))
    steps = np.zeros(n, np.intp)
    flat = np.zeros(n, np.intp)
    act = np.arange(n)
    E_prev = np.full(n, -np.inf)
    for it in range(max_iter + 1):
        if act.size == 0:
            break
        Ii = I[act]
        rows = act[:, None]
        X, Y, Z = px[Ii], py[Ii], Tn[rows, Ii]
        w, Ei, sg = _levelled(X, Y, Z, sig[act])
        c, a, b = _plane(X, Y, Z, w, Ei, sg)
        C[act], A[act], B[act], E[act] = c, a, b, Ei
        sig[act] = sg
        if S is None:
            pts = Tn[act]
            xs, ys = px[None, :], py[None, :]
        else:
            Si = S[act]
            pts = Tn[rows, Si]
            xs, ys = px[Si], py[Si]
        r = pts - c[:, None] - a[:, None] * xs - b[:, None] * ys
        ar = np.abs(r)
        j = np.argmax(ar, axis=1)
        rk = ar[np.arange(act.size), j]
        bad = ~np.isfinite(Ei) | ~np.isfinite(rk)
        done = ~bad & (rk <= Ei * (1.0 + CERT_RTOL) + CERT_ATOL)
        gain = Ei > E_prev[act] * (1.0 + CERT_RTOL)
        flat[act] = np.where(gain, 0, flat[act] + 1)
        keep = ~(done | bad) & (flat[act] <= FLAT_STEPS)
        if not keep.any() or it == max_iter:
            break
        rsign = np.sign(r[np.arange(act.size), j])
        act, Ii, j, rsign = act[keep], Ii[keep], j[keep], rsign[keep]
        k = j if S is None else S[act, j]
        E_prev[act] = Ei[keep]
        steps[act] += 1
        # the swap: the one of the four that levels highest (it includes the dual simplex step);
        # among equals (a degenerate reference) the first, in the order of the reference
        cand = np.repeat(Ii[None], 4, axis=0)                     # (4, m, 4)
        cand[np.arange(4), :, np.arange(4)] = k[None, :]
        _, Ec, _ = _levelled(px[cand], py[cand], Tn[act[None, :, None], cand])
        Ec = np.where(np.isfinite(Ec), Ec, -np.inf)
        jbest = np.argmax(Ec, axis=0)
        m = np.arange(act.size)
        Ii = Ii.copy()
        Ii[m, jbest] = k
        I[act] = Ii
        sg_new = sig[act]
        sg_new[m, jbest] = rsign
        sig[act] = sg_new
    return I, sig, C, A, B, E, steps


def best_tilt_pv_rows(T, px, py, hint=None, working_points: int = WORKING_POINTS,
                      max_iter: int = MAX_SWAPS) -> BestTilt:
    """The best-tilt PV of every row of ``T`` (n, R): ``min over (a, b) of PV(T − a·px − b·py)``.

    ``hint`` (n, R), optional: the rows less some tilt (e.g. their least-squares tilt), only to
    choose the first working set (the points at its two ends); without it the rows' unweighted
    least-squares-tilt residual is computed here. It changes how fast a row is settled, not the
    result.

    Rows must be finite. Exact to the certificate (:data:`CERT_RTOL` of the row's range, plus
    rounding): the same value as the linear programme of
    :func:`surfvar.analysis.guarantee.best_tilt_pv`, which solves the rows the certificate does
    not settle. The rows are worked in units of their own range (``(T − min) / range``, the
    subtraction exact), so the result does not carry the rounding of a large common offset such
    as a total optical path.
    """
    T = np.atleast_2d(np.asarray(T, float))
    px = np.asarray(px, float)
    py = np.asarray(py, float)
    n, R = T.shape
    pv = np.zeros(n)
    a_out = np.full(n, np.nan)
    b_out = np.full(n, np.nan)
    lower = np.zeros(n)
    cert = np.ones(n, bool)
    swaps = np.zeros(n, np.intp)
    if n == 0:
        return BestTilt(pv, a_out, b_out, lower, cert, swaps)
    mn = T.min(axis=1)
    span = T.max(axis=1) - mn
    live = np.flatnonzero(span > 0)
    if live.size == 0:
        return BestTilt(pv, np.zeros(n), np.zeros(n), lower, cert, swaps)
    a_out[span <= 0] = 0.0
    b_out[span <= 0] = 0.0
    start = _start(px, py) if R >= 4 else None
    if start is None:
        _fallback(T, px, py, live, pv, cert)
        return BestTilt(pv, a_out, b_out, lower, cert, swaps)
    Tn = (T[live] - mn[live, None]) / span[live, None]
    m = live.size
    kk = min(int(working_points), R)
    if 2 * kk + 4 < R:
        # working set: the two ends of the rows less a tilt, and the start
        if hint is not None:
            r0 = np.asarray(hint, float)[live]
        else:
            P = np.stack([np.ones(R), px, py], axis=1)
            coef = np.add.reduce(Tn[:, :, None] * np.linalg.pinv(P).T[None, :, :], axis=1)
            r0 = Tn - np.add.reduce(coef[:, None, :] * P[None, :, :], axis=2)
        # the 2·kk points farthest from the middle of the residual's range (both ends)
        dev = np.abs(r0 - 0.5 * (r0.max(axis=1) + r0.min(axis=1))[:, None])
        far = np.argpartition(-dev, 2 * kk - 1, axis=1)[:, :2 * kk]
        S = np.concatenate([far, np.tile(start, (m, 1))], axis=1)
    else:
        S = None
    I0 = np.tile(start, (m, 1))
    _, sig0 = _levelled(px[start][None], py[start][None], Tn[:, start])[::2]
    I, sig, C, A, B, E, st = _exchange(Tn, px, py, S, I0, sig0, max_iter)
    total = st.copy()
    # verify over every point; continue over every point where a point lies outside the window
    D = Tn - A[:, None] * px[None, :] - B[:, None] * py[None, :]
    rng = D.max(axis=1) - D.min(axis=1)
    ok = np.isfinite(rng) & (rng <= 2.0 * E * (1.0 + CERT_RTOL) + 2.0 * CERT_ATOL)
    redo = np.flatnonzero(~ok)
    if redo.size and S is not None:
        I2, _, C2, A2, B2, E2, st2 = _exchange(Tn[redo], px, py, None, I[redo], sig[redo], max_iter)
        A[redo], B[redo], E[redo] = A2, B2, E2
        total[redo] += st2
        D2 = Tn[redo] - A2[:, None] * px[None, :] - B2[:, None] * py[None, :]
        rng[redo] = D2.max(axis=1) - D2.min(axis=1)
        ok[redo] = np.isfinite(rng[redo]) & (rng[redo] <= 2.0 * E2 * (1.0 + CERT_RTOL) + 2.0 * CERT_ATOL)
    pv[live] = rng * span[live]
    a_out[live] = A * span[live]
    b_out[live] = B * span[live]
    lower[live] = 2.0 * E * span[live]
    swaps[live] = total
    bad = live[~ok]
    cert[bad] = False
    if bad.size:
        a_out[bad] = np.nan
        b_out[bad] = np.nan
        lower[bad] = 0.0
        _fallback(T, px, py, bad, pv, cert)
    return BestTilt(pv, a_out, b_out, lower, cert, swaps)


def _fallback(T, px, py, rows, pv, cert) -> None:
    from ..guarantee import best_tilt_pv

    for i in rows:
        pv[i] = best_tilt_pv(T[i], px, py)
        cert[i] = False
