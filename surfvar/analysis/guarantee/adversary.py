"""The adversarial real-ray check: per field, the largest real-ray PV an admissible error inside
the envelope reaches, searched by an optimizer (not drawn at random).

Start: the field's worst pairs of the certificate, each with the error its inner problem found.
Each step (a sequential convex ascent):

1. trace the field's check rays with real rays for the current error and take its PV on the
   band's reference; for the best-tilt PV, the small LP's optimal duals give a subgradient: weights
   w⁺ on the rays holding the top of the window and w⁻ on those holding its bottom;
2. linearize every ray's real OPL in the error's coefficients at the current error: the Fermat
   term ``g·b(x)`` plus the slope response of :mod:`.rays` at the current local slope,
   ``(∇V + 2 H ∇e)·∇b(x)`` — so the search exploits the second-order decrease of steep rays;
3. maximize ``Σ w⁺ J_i − Σ w⁻ J_j`` over the class and the envelope (the inner problem of
   :mod:`.certify`): the vertex the linearization points to; then a line search from the current
   error towards it (the admissible set is convex) keeps the best real-ray PV.

Every candidate is made admissible before it is traced: scaled towards the nominal (which is
inside) until it lies between the maps at every check point (grid points and every check ray's hit)
and its class measure is within the band. The largest value found is what ``worst_pv_waves``
reports; the certified bound (first order plus margins) is an upper bound of it when the margins
are right — the search is the test of that claim.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .certify import InnerProblem, whitened_rows
from .rays import trace_field
from .tilt import best_tilt

__all__ = ["WorstError", "search_field", "admissible", "real_pv", "class_pair_error", "ADVERSARY_STEPS"]

ADVERSARY_STEPS = 3         # ascent steps per start
LINE_SEARCH = (1.0, 0.5)


@dataclass
class WorstError:
    field: int
    pv_waves: float                 # real rays, on the band's reference
    first_order_waves: float        # the first-order model (+ nothing) of the same error
    coefficients: list              # per surface: coefficients (mm) on its uniform basis
    steps: int


def _full(s, a_terms, a_unc) -> np.ndarray:
    a = np.zeros(s.n)
    a[s.cls.terms] = a_terms
    if s.cls.uncapped.size:
        a[s.cls.uncapped] = a_unc
    return a


def admissible(model, alphas: list, au: list, al: list) -> list:
    """``alphas`` scaled towards zero until each surface's error lies between its maps at every
    check point (grid points, check-ray hits) and within its class's measure."""
    t = 1.0
    for s, a, u, l in zip(model.surfaces, alphas, au, al):
        for Bq in (s.space.B, s.B):
            e, uu, ll = Bq @ a, Bq @ u, Bq @ l
            with np.errstate(divide="ignore", invalid="ignore"):
                r = np.where(e > uu, uu / e, np.where(e < ll, ll / e, 1.0))
            t = min(t, float(np.min(np.clip(r, 0.0, 1.0))))
        meas = getattr(s.cls, "measure_coefficients", None)
        if meas is not None:
            v = meas(a[s.cls.terms])
            if v > s.cls.hi > 0:
                t = min(t, s.cls.hi / v)
    return [a * t for a in alphas]


def real_pv(model, alphas: list, f: int):
    """(PV waves on the band's reference, T, top support, bottom support) of field f traced with
    real rays for the errors ``alphas`` (per surface)."""
    cr = model.cr
    errs = {s.k: s.space.err.with_coefficients(a) for s, a in zip(model.surfaces, alphas)}
    T, valid = trace_field(cr, errs, f)
    if not valid.all():
        return math.inf, T, None, None
    sl = cr.rays_of(f)
    if model.reference == "best-tilt":
        pv, _, _, top, bot = best_tilt(T, cr.px[sl], cr.py[sl])
    else:
        top = (np.array([int(np.argmax(T))]), np.array([1.0]))
        bot = (np.array([int(np.argmin(T))]), np.array([1.0]))
        pv = float(T.max() - T.min())
    return pv / model.lam, T, top, bot


def _jacobian_rows(model, alphas, f, rows_local):
    """Per surface: the linearized real OPL of the rays ``rows_local`` of field f in the error's
    coefficients at ``alphas`` (rows, n): Fermat term plus the slope response."""
    cr = model.cr
    sl = cr.rays_of(f)
    g_rows = sl.start + np.asarray(rows_local)
    out = []
    for si, (s, a) in enumerate(zip(model.surfaces, alphas)):
        sr = cr.surfaces[si]
        x, y = sr.x[g_rows], sr.y[g_rows]
        B, Bx, By = s.space.err.design(x, y)
        ex, ey = Bx @ a, By @ a
        h11, h12, h22 = sr.quad[g_rows].T
        gx = sr.lin[g_rows, 0] + 2.0 * (h11 * ex + h12 * ey)
        gy = sr.lin[g_rows, 1] + 2.0 * (h12 * ex + h22 * ey)
        out.append(s.g[g_rows][:, None] * B + gx[:, None] * Bx + gy[:, None] * By)
    return out


def search_field(model, au: list, al: list, f: int, starts: list, steps: int = ADVERSARY_STEPS) -> WorstError:
    """The adversarial search of field f from the start errors ``starts`` (each a list of
    coefficient vectors per surface)."""
    cr = model.cr
    sl = cr.rays_of(f)
    inners = [InnerProblem(s, u, l, 1.0) for s, u, l in zip(model.surfaces, au, al)]
    best = None
    for start in starts:
        cur = admissible(model, [np.array(a, float) for a in start], au, al)
        pv, T, top, bot = real_pv(model, cur, f)
        n_steps = 0
        for _ in range(steps):
            if top is None:
                break
            rows = np.concatenate([top[0], bot[0]])
            J = _jacobian_rows(model, cur, f, rows)
            nt = top[0].size
            cand = []
            for s, inn, Js in zip(model.surfaces, inners, J):
                c = (top[1][:, None] * Js[:nt]).sum(axis=0) - (bot[1][:, None] * Js[nt:]).sum(axis=0)
                L, _ = s.cls.ellipsoid()
                b = L.T @ c[s.cls.terms]
                cu = c[s.cls.uncapped] if s.cls.uncapped.size else np.zeros(0)
                _, _, (a_t, a_u) = inn.maximize(b, cu, sl.start + rows)
                cand.append(_full(s, a_t, a_u))
            vertex = admissible(model, cand, au, al)
            improved = False
            for t in LINE_SEARCH:
                trial = admissible(model, [c0 + t * (v - c0) for c0, v in zip(cur, vertex)], au, al)
                pv2, T2, top2, bot2 = real_pv(model, trial, f)
                if pv2 > pv + 1e-9:
                    cur, pv, T, top, bot = trial, pv2, T2, top2, bot2
                    improved = True
                    break
            n_steps += 1
            if not improved:
                break
        # the same error on the first-order model, for the report
        fo = _first_order_pv(model, cur, f)
        if best is None or pv > best.pv_waves:
            best = WorstError(f, float(pv), float(fo), [np.array(a) for a in cur], n_steps)
    return best


def _first_order_pv(model, alphas, f) -> float:
    cr = model.cr
    sl = cr.rays_of(f)
    T = np.array(cr.T0[sl], float)
    for s, a in zip(model.surfaces, alphas):
        T = T + s.g[sl] * (s.B[sl] @ a)
    if model.reference == "best-tilt":
        return best_tilt(T, cr.px[sl], cr.py[sl])[0] / model.lam
    return float(T.max() - T.min()) / model.lam


def class_pair_error(model, f: int, i: int, j: int) -> WorstError:
    """The class alone's worst error of the ray pair (i, j) of field f — per surface the member of
    its ellipsoid that maximizes the pair's first-order path difference, ``y = S·v/‖v‖`` with
    ``v = g_i p_i − g_j p_j`` in whitened coordinates (closed form) — traced with real rays."""
    alphas = []
    for s in model.surfaces:
        L, radius = s.cls.ellipsoid()
        Pw, _ = whitened_rows(s, np.array([i, j]))
        v = s.g[i] * Pw[0] - s.g[j] * Pw[1]
        nv = float(np.linalg.norm(v))
        a = np.zeros(s.n)
        if nv > 0 and math.isfinite(radius):
            a[s.cls.terms] = L @ (radius * v / nv)
        alphas.append(a)
    pv, _, _, _ = real_pv(model, alphas, f)
    return WorstError(f, float(pv), float(_first_order_pv(model, alphas, f)), alphas, 0)
