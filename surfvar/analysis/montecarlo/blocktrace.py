"""Tracing a block of trials together: the fast path (a second-order local hit on the analyzed
surface, spot-checked against the exact surface), the exact path (Newton with
:class:`~.overlay.BatchedOverlay`), and the PV per field under every reference
(docs/montecarlo.md, "Tracing" and "PV per field").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import AnalysisError, InputError
from .blas import OneBlasThread
from .constants import CHECK_RAYS, CHUNK, MODEL_SAG_TOL, MODEL_SLOPE_TOL, REFERENCES
from .context import RayContext
from .overlay import BatchedOverlay, OverlayModel


def _intersect_rows(shape, overlay: BatchedOverlay, xb, yb, zb, l, m, n, t_start, rows):
    """The tracer's Newton intersection (:func:`surfvar.tracer.intersect`), with the overlay told
    which rows (trials) the points it evaluates belong to. ``bad`` is always an array."""
    from ...tracer import intersect

    def select(positions):
        overlay.active_rows = rows if positions is None else rows[positions]

    try:
        t, zx, zy, bad = intersect(shape, xb, yb, zb, l, m, n, np.array(t_start, float), select=select)
    finally:
        overlay.active_rows = None
    return t, zx, zy, (np.zeros(t.shape, bool) if bad is None else bad)


@dataclass
class BlockTrace:
    """The traced trials of one batch.

    Attributes
    ----------
    pv : dict of ndarray, shape (nb, F)
        PV (waves) per trial and field under each reference of :data:`REFERENCES` (``"fixed"``,
        ``"centroid"``, ``"chief"``; docs/montecarlo.md); NaN if a ray was lost.
    lost : ndarray of int, shape (nb,)
        Lost rays per trial.
    T_fixed : ndarray, shape (nb, N)
        OPL (mm) to the fixed nominal reference spheres (what engine.evaluate returns as T).
    valid : ndarray of bool, shape (nb, N)
    model_sag_error, model_slope_error : ndarray, shape (nb,)
        Largest differences between the second-order model and the exact surface at the
        spot-checked rays (mm, rad); 0 for the exact path.
    exact : ndarray of bool, shape (nb,)
        Trials traced with the exact overlay.
    """

    pv: dict
    lost: np.ndarray
    T_fixed: np.ndarray
    valid: np.ndarray
    model_sag_error: np.ndarray
    model_slope_error: np.ndarray
    exact: np.ndarray


def _local_hits(ctx: RayContext, model: OverlayModel, A: np.ndarray, r0: int = 0, r1: int | None = None):
    """Second-order surface model along every ray: hit parameter and sag gradient, (nb, n) for the
    rays ``r0:r1`` (default all; one matrix product for the block, else one per basis part on
    the rays' columns)."""
    N = ctx.N
    r1 = N if r1 is None else r1
    if r0 == 0 and r1 == N:
        P = A @ model.stack                                   # (nb, 5N): one product for the block
        E0, EX, EY, HX, HY = (P[:, i * N:(i + 1) * N] for i in range(5))
    else:
        S = model.stack
        E0, EX, EY, HX, HY = (A @ S[:, i * N + r0:i * N + r1] for i in range(5))
    rs = slice(r0, r1)
    l, m = ctx.l[rs], ctx.m[rs]
    # the same operations in the same order as written out in docs/montecarlo.md, in place
    c0 = ctx.r0[rs] - E0                                    # c0 = r0 - E0
    c1 = l * EX                                             # c1 = c1_0 - (l EX + m EY)
    w = m * EY
    c1 += w
    np.subtract(ctx.c1[rs], c1, out=c1)
    c2 = l * HX                                             # c2 = -(s2 + 0.5 (l HX + m HY))
    np.multiply(m, HY, out=w)
    c2 += w
    c2 *= 0.5
    np.add(ctx.s2[rs], c2, out=c2)
    np.negative(c2, out=c2)
    with np.errstate(invalid="ignore", divide="ignore"):
        np.multiply(c1, c1, out=w)                          # root = sqrt(c1² - 4 c2 c0)
        c2 *= 4.0
        c2 *= c0
        w -= c2
        np.sqrt(w, out=w)
        np.copysign(w, c1, out=w)                           # delta = -2 c0 / (c1 + copysign(root, c1))
        w += c1
        delta = c0 * -2.0
        delta /= w
    t = ctx.t0[rs] + delta
    zx = ctx.hsx[rs] + HX                                   # zx = sx0 + EX + delta (hsx + HX)
    zx *= delta
    np.add(ctx.sx0[rs] + EX, zx, out=zx)
    zy = ctx.hsy[rs] + HY
    zy *= delta
    np.add(ctx.sy0[rs] + EY, zy, out=zy)
    return t, zx, zy, delta


def _farthest(ctx: RayContext, delta, r0: int = 0):
    """Per trial, the :data:`CHECK_RAYS` rays of ``delta`` (nb, n; rays ``r0..``) that moved
    farthest along the surface (a ray whose move is not finite counts as the farthest): their
    indices (nb, K), columns in ``delta`` (nb, K) and moves."""
    nb, n = delta.shape
    K = min(CHECK_RAYS, n)
    mv = np.abs(delta)
    mv *= ctx.lat[r0:r0 + n]
    # NaN sorts last: the K largest moves and every NaN are at the end of the partition
    idx = np.argpartition(mv, n - K, axis=1)[:, n - K:] if K < n else np.tile(np.arange(n), (nb, 1))
    return idx + r0, idx, np.take_along_axis(mv, idx, axis=1)


def _spot_check(ctx: RayContext, model: OverlayModel, A, t, zx, zy, delta, picked=None):
    """Exact surface vs the model at the CHECK_RAYS rays per trial that moved farthest.
    ``picked``: those rays already chosen, ``(j, t, zx, zy)`` each (nb, K) (the chunked trace);
    else they are chosen from the full (nb, N) arrays."""
    if picked is None:
        idx, _, _ = _farthest(ctx, delta)
        rows = np.repeat(np.arange(t.shape[0]), idx.shape[1])
        j = idx.ravel()
        tt, zxj, zyj = t[rows, j], zx[rows, j], zy[rows, j]
    else:
        idx, tt, zxj, zyj = picked
        rows = np.repeat(np.arange(idx.shape[0]), idx.shape[1])
        j, tt, zxj, zyj = idx.ravel(), tt.ravel(), zxj.ravel(), zyj.ravel()
    nb, K = idx.shape
    xh = ctx.xb[j] + tt * ctx.l[j]
    yh = ctx.yb[j] + tt * ctx.m[j]
    zh = ctx.zb[j] + tt * ctx.n[j]
    ov = BatchedOverlay(model.err, A, rows)
    s, sx, sy = ctx.system.surfaces[ctx.k].shape.sag_gradient(xh, yh)
    e, ex, ey = ov.sag_gradient(xh, yh)
    dz = np.abs(zh - (s + e)).reshape(nb, K)
    ds = np.maximum(np.abs(sx + ex - zxj), np.abs(sy + ey - zyj)).reshape(nb, K)
    dz = np.where(np.isfinite(dz), dz, 0.0).max(axis=1)
    ds = np.where(np.isfinite(ds), ds, 0.0).max(axis=1)
    return dz, ds


def _after_k(ctx: RayContext, t, zx, zy, bad=None, r0: int = 0, r1: int | None = None):
    """The rays ``r0:r1`` (default all) of a block of trials (flattened, trial-major) from their
    hits on surface k to the image, all by the tracer: :func:`surfvar.tracer.interact` at k
    (move, apertures, reflection or refraction), then :func:`surfvar.tracer.propagate`.
    ``t, zx, zy``: (nb, n) hit parameters and sag gradients on k; ``bad``: (nb, n) rays whose
    intersection did not converge."""
    from ...tracer import RayState, index_after, interact, propagate

    system = ctx.system
    k = ctx.k
    nb = t.shape[0]
    b = ctx.before
    rs = slice(r0, ctx.N if r1 is None else r1)
    x, y, z, l, m, n, opl = (np.tile(a[rs], nb) for a in (b.x, b.y, b.z, b.l, b.m, b.n, b.opl))
    M = x.size
    status = np.zeros(M, np.int8)
    where = np.full(M, -1, np.int32)
    n_in = ctx.index_in
    n_out = index_after(system, k, n_in, ctx.indices)
    interact(system.surfaces[k], k, x, y, z, l, m, n, opl, status, where, t.ravel(), zx.ravel(), zy.ravel(),
             None if bad is None else bad.ravel(), index_in=n_in, index_out=n_out)
    st = RayState(x, y, z, l, m, n, opl, status, where, k, n_out)
    propagate(system, st, len(system.surfaces) - 1, indices=ctx.indices)
    return st


def _pv_and_T(ctx: RayContext, st, nb: int, f0: int = 0, f1: int | None = None):
    """PV per trial and field under every reference of :data:`REFERENCES`, the OPL to the fixed
    spheres, lost rays and the valid mask (docs/montecarlo.md, "PV per field"), for the rays of
    fields ``f0:f1`` (default all) in ``st``."""
    from ...wavefront import opl_at_reference_components

    R = ctx.R
    fs = slice(f0, ctx.F if f1 is None else f1)
    F = fs.stop - fs.start
    sh = (nb, F, R)
    x, y, z = st.x.reshape(sh), st.y.reshape(sh), st.z.reshape(sh)
    l, m, n = st.l.reshape(sh), st.m.reshape(sh), st.n.reshape(sh)
    T = st.opl.reshape(sh)
    V = st.valid.reshape(sh)
    r = ctx.ref_radius[fs][None, :, None]
    # chief: a sphere of the nominal radius centred on the trial's own chief-ray image point
    c = slice(0, 1)
    Tc = opl_at_reference_components(x[:, :, c], y[:, :, c], z[:, :, c], r, l[:, :, c], m[:, :, c], n[:, :, c],
                                     ctx.n_image, x, y, z, l, m, n, T)
    # fixed: the nominal reference spheres the analysis holds fixed (engine.evaluate's T)
    C = ctx.ref_centre[fs][None, :, None, :]
    U = ctx.ref_direction[fs][None, :, None, :]
    Tf = opl_at_reference_components(C[..., 0], C[..., 1], C[..., 2], r, U[..., 0], U[..., 1], U[..., 2],
                                     ctx.n_image, x, y, z, l, m, n, T)
    # centroid: the chief-referenced OPL less its area-weighted least-squares piston and tilt
    sw = ctx.tilt_sw
    with np.errstate(invalid="ignore"):
        Y = Tc * sw
        Tt = Tc - ((Y @ ctx.tilt_q) @ ctx.tilt_q.T) / sw
    ok = V.all(axis=2)
    pv = {}
    for name, O in (("fixed", Tf), ("centroid", Tt), ("chief", Tc)):
        with np.errstate(invalid="ignore"):
            p = (O.max(axis=2) - O.min(axis=2)) / ctx.wavelength_mm
        pv[name] = np.where(ok & np.isfinite(p), p, np.nan)
    lost = (~V).reshape(nb, -1).sum(axis=1)
    return pv, lost, Tf.reshape(nb, -1), V.reshape(nb, -1)


def nominal_pv(ctx: RayContext) -> dict:
    """PV (waves) per field of the nominal system under every reference: ``{name: (F,)}``."""
    with OneBlasThread():
        st = _after_k(ctx, ctx.t0[None, :], ctx.sx0[None, :], ctx.sy0[None, :])
        pv, *_ = _pv_and_T(ctx, st, 1)
    return {name: v[0] for name, v in pv.items()}


def _trace_exact(ctx: RayContext, model: OverlayModel, A: np.ndarray):
    from ...shapes import SumShape

    nb = A.shape[0]
    N = ctx.N
    rows = np.repeat(np.arange(nb), N)
    ov = BatchedOverlay(model.err, A, rows)
    shape = SumShape(ctx.system.surfaces[ctx.k].shape, (ov,))
    t, zx, zy, bad = _intersect_rows(shape, ov, np.tile(ctx.xb, nb), np.tile(ctx.yb, nb), np.tile(ctx.zb, nb),
                                     np.tile(ctx.l, nb), np.tile(ctx.m, nb), np.tile(ctx.n, nb),
                                     np.tile(ctx.t0, nb), rows)
    st = _after_k(ctx, t.reshape(nb, N), zx.reshape(nb, N), zy.reshape(nb, N), bad.reshape(nb, N))
    return _pv_and_T(ctx, st, nb)


def _field_chunks(ctx: RayContext, nb: int, chunk: int | None) -> list[tuple[int, int]]:
    """Field ranges ``(f0, f1)`` of about ``chunk`` ray-trials each (whole fields; at least one)."""
    F = ctx.F
    if chunk is None:
        return [(0, F)]
    per = max(1, int(chunk) // max(1, nb * ctx.R))
    return [(f0, min(F, f0 + per)) for f0 in range(0, F, per)]


def trace_trials(ctx: RayContext, model: OverlayModel, A, method: str = "local",
                 chunk: int | None = CHUNK) -> BlockTrace:
    """Trace trials (coefficient rows ``A``, shape (nb, p), mm) from the rays in front of k.

    ``method="local"``: the second-order surface model along each ray with the spot check and
    exact re-trace of any trial that fails it (docs/montecarlo.md, "Tracing"); ``"exact"``: the exact overlay
    for every trial (Newton iteration, :class:`BatchedOverlay`).

    ``chunk``: the local path works through the block's rays a few fields at a time (about
    ``chunk`` ray-trials, :data:`CHUNK`), so that the temporaries of the hit, the tracer's step
    and the PV stay in the CPU cache; each ray's arithmetic is the same (``None``: all fields in
    one pass, one matrix product for the block).
    """
    A = np.atleast_2d(np.asarray(A, float))
    nb = A.shape[0]
    if A.shape[1] != model.p:
        raise AnalysisError(f"trace_trials: coefficient rows have {A.shape[1]} entries, the model {model.p}")
    if method == "exact":
        pv, lost, T, V = _trace_exact(ctx, model, A)
        z = np.zeros(nb)
        return BlockTrace(pv, lost, T, V, z, z.copy(), np.ones(nb, bool))
    if method != "local":
        raise InputError(f"trace method {method!r}: choose local or exact")
    chunks = _field_chunks(ctx, nb, chunk)
    if len(chunks) == 1:
        t, zx, zy, delta = _local_hits(ctx, model, A)
        dz, ds = _spot_check(ctx, model, A, t, zx, zy, delta)
        st = _after_k(ctx, t, zx, zy)
        pv, lost, T, V = _pv_and_T(ctx, st, nb)
    else:
        N, R = ctx.N, ctx.R
        T = np.empty((nb, N))
        V = np.empty((nb, N), bool)
        pv = {name: np.empty((nb, ctx.F)) for name in REFERENCES}
        lost = np.zeros(nb, np.intp)
        cand = []                      # per chunk: the rays that moved farthest, for the spot check
        for f0, f1 in chunks:
            r0, r1 = f0 * R, f1 * R
            tc, zxc, zyc, dc = _local_hits(ctx, model, A, r0, r1)
            j, col, mv = _farthest(ctx, dc, r0)
            cand.append((mv, j, *(np.take_along_axis(a, col, axis=1) for a in (tc, zxc, zyc))))
            st = _after_k(ctx, tc, zxc, zyc, None, r0, r1)
            pvc, lc, Tc, Vc = _pv_and_T(ctx, st, nb, f0, f1)
            for name in pv:
                pv[name][:, f0:f1] = pvc[name]
            lost += lc
            T[:, r0:r1], V[:, r0:r1] = Tc, Vc
        mv, j, tt, zxj, zyj = (np.concatenate([c[i] for c in cand], axis=1) for i in range(5))
        K, M = min(CHECK_RAYS, N), mv.shape[1]
        top = np.argpartition(mv, M - K, axis=1)[:, M - K:] if K < M else np.tile(np.arange(K), (nb, 1))
        dz, ds = _spot_check(ctx, model, A, None, None, None, None,
                             picked=tuple(np.take_along_axis(a, top, axis=1) for a in (j, tt, zxj, zyj)))
    redo = np.flatnonzero((dz > MODEL_SAG_TOL) | (ds > MODEL_SLOPE_TOL))
    exact = np.zeros(nb, bool)
    for i in redo:
        pv_i, lost_i, T_i, V_i = _trace_exact(ctx, model, A[i:i + 1])
        for name in pv:
            pv[name][i] = pv_i[name][0]
        lost[i], V[i], T[i] = lost_i[0], V_i[0], T_i[0]
        exact[i] = True
    return BlockTrace(pv, lost, T, V, dz, ds, exact)
