"""The certificate: is every field's worst PV over the class inside ``σ·[l1, u1]`` at most W?

Per field f the PV of any admissible error (first order plus margins, see :mod:`.model`) is at
most ``max over ray pairs (i, j) of ΔT0_ij + up_i + down_j + v_ij``, ``v_ij`` the largest
``Σ_s (g_i e_s(x_i) − g_j e_s(x_j))`` over the class and the envelope. Each pair has upper bounds
of increasing cost, and a pair is done as soon as one of them is below the level ``λW``:

1. **pointwise** ``σ (hi1_i − lo1_j)`` (any error between the maps at the two rays) — by sorting,
   only the pairs above the level are ever formed;
2. **class alone** ``S‖c_i − c_j‖`` (an ellipsoid class: the closed form);
3. **two points** — the pair's two sags over the class's ellipse cut by the envelope's box at the
   two rays (closed form), and the box cut by the Lipschitz strip of a slope-max class;
4. **the pair's inner problem** — the maximum over the class's ellipsoid, its linear rows and the
   envelope at a subset of the grid and the pair's rays (:func:`surfvar.analysis.ballbox.maximize`,
   whose *dual* bound is used: a relaxation and weak duality, so an upper bound however the
   iteration ends).

A field with more than ``budget`` pairs left for step 4, or a pair whose step-4 bound is above the
level, is a *no* (conservative). A yes is a proof; the bounds per field are kept for the report,
and the pairs with the largest bounds are kept for the real-ray search of :mod:`.adversary`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import ballbox

__all__ = ["Certificate", "certify", "class_alone", "two_point_bound", "box_strip_bound", "candidate_pairs"]

INNER_ROWS = 800           # at most this many grid rows in an inner problem (a relaxation)
SOLVE_BUDGET = 12          # inner problems per field and σ before the field counts as a no
PAIR_CAP = 4_000_000       # candidate pairs per field beyond which the field counts as a no
CUT_ROUNDS = 4             # rounds of class cuts added to an inner problem
KEEP_PAIRS = 4             # pairs kept per field for the worst-error search
TILT_CERTIFICATE = False   # give failing fields the tilt-removed certificate (exact but slow: many inner problems)


@dataclass
class Certificate:
    ok: bool
    sigma: float
    bound: np.ndarray          # (F,) waves: each field's worst-PV bound (inf: failed)
    pairs: list                # (F,) [(bound_waves, i, j)] the pairs with the largest bounds
    solves: int
    reason: str = ""
    primal: dict = field(default_factory=dict)     # {(i, j): [a per surface]} errors found by inner problems
    failed_field: int | None = None
    failed_pair: tuple | None = None


def candidate_pairs(hi: np.ndarray, lo: np.ndarray, level: float, cap: int = PAIR_CAP):
    """Pairs (i, j) (local indices) with ``hi_i − lo_j > level``, by sorting; None when more than
    ``cap`` (the caller treats that as a no)."""
    oi = np.argsort(-hi, kind="stable")
    oj = np.argsort(lo, kind="stable")
    los = lo[oj]
    need = hi[oi] - level                           # j qualifies when lo_j < hi_i − level
    counts = np.searchsorted(los, need, side="left")
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    if total > cap:
        return None
    keep = counts > 0
    ii = np.repeat(oi[keep], counts[keep])
    starts = np.repeat(np.cumsum(counts[keep]) - counts[keep], counts[keep])
    jj = oj[np.arange(total) - starts]
    return ii, jj


def _below_level_max(hi, lo, level) -> float:
    """``max (hi_i − lo_j)`` over the pairs with ``hi_i − lo_j ≤ level`` (by sorting)."""
    los = np.sort(lo)
    k = np.searchsorted(los, hi - level, side="left")
    ok = k < los.size
    return float(np.max(hi[ok] - los[k[ok]])) if ok.any() else -math.inf


def two_point_bound(gi, gj, pi, pj, li, ui, lj, uj, S):
    """Upper bounds of ``g_i e_i − g_j e_j`` over ``e = pᵀy``, ``‖y‖ ≤ S``, with ``l ≤ e ≤ u`` at
    the two points only, for arrays of pairs: the pair's sags range over the ellipse
    ``eᵀH⁻¹e ≤ S²`` (H the Gram matrix of p_i, p_j) cut by the box; a linear function's maximum
    there is the ellipse's own when inside the box, else on an edge (an end of the edge's chord)."""
    h11 = np.einsum("ij,ij->i", pi, pi)
    h22 = np.einsum("ij,ij->i", pj, pj)
    h12 = np.einsum("ij,ij->i", pi, pj)
    eps = 1e-12 * (h11 + h22) + 1e-300          # a slightly larger ellipse: still a bound
    h11, h22 = h11 + eps, h22 + eps
    det = h11 * h22 - h12 * h12
    k11, k22, k12 = h22 / det, h11 / det, -h12 / det
    c1, c2 = gi, -gj
    q = np.sqrt(np.maximum(c1 * (h11 * c1 + h12 * c2) + c2 * (h12 * c1 + h22 * c2), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        e1 = S * (h11 * c1 + h12 * c2) / q
        e2 = S * (h12 * c1 + h22 * c2) / q
    inside = (e1 >= li) & (e1 <= ui) & (e2 >= lj) & (e2 <= uj)
    best = np.where(inside, S * q, -np.inf)
    S2 = S * S

    def chord(c0, ka, kb, kab):
        disc = (kab * c0) ** 2 - kb * (ka * c0 * c0 - S2)
        r = np.sqrt(np.maximum(disc, 0.0))
        return disc >= 0, (-kab * c0 - r) / kb, (-kab * c0 + r) / kb

    for c0 in (li, ui):
        ok, a, b = chord(c0, k11, k22, k12)
        lo_, hi_ = np.maximum(a, lj), np.minimum(b, uj)
        ok &= lo_ <= hi_
        ej = np.where(gj > 0, lo_, hi_)
        best = np.where(ok, np.maximum(best, c1 * c0 + c2 * ej), best)
    for c0 in (lj, uj):
        ok, a, b = chord(c0, k22, k11, k12)
        lo_, hi_ = np.maximum(a, li), np.minimum(b, ui)
        ok &= lo_ <= hi_
        ei = np.where(gi > 0, hi_, lo_)
        best = np.where(ok, np.maximum(best, c1 * ei + c2 * c0), best)
    return best


def box_strip_bound(gi, gj, li, ui, lj, uj, D):
    """Largest ``g_i e_i − g_j e_j`` over the box ``[li, ui] × [lj, uj]`` cut by the strip
    ``|e_i − e_j| ≤ D`` (arrays of pairs): the maximum of a linear function over a convex polygon
    is at one of its vertices, which are among the box corners and the strip lines' crossings of
    the box edges."""
    c1, c2 = gi, -gj
    best = np.full(np.shape(gi), -np.inf)

    def consider(a, b):
        nonlocal best
        tol = 1e-15 * (np.abs(a) + np.abs(b) + D + 1e-300)
        ok = (a >= li - tol) & (a <= ui + tol) & (b >= lj - tol) & (b <= uj + tol) & (np.abs(a - b) <= D + tol)
        best = np.where(ok, np.maximum(best, c1 * a + c2 * b), best)

    for a in (li, ui):
        for b in (lj, uj):
            consider(a, b)
        for sgn in (1.0, -1.0):
            consider(a, a - sgn * D)
    for b in (lj, uj):
        for sgn in (1.0, -1.0):
            consider(b + sgn * D, b)
    return best


CHUNK = 100_000            # pairs bounded at once


def _pair_bounds(model, gi, gj, dT, cb, u1s, l1s, sigma):
    """Steps 1–3 of the module docstring for the pairs (gi, gj) (global ray indices): the smallest
    of the pointwise, class-alone and two-point bounds (mm)."""
    cls_b = np.zeros(gi.size)
    tp = np.zeros(gi.size)
    finite_cls = True
    rows = np.union1d(gi, gj)
    li = np.searchsorted(rows, gi)
    lj = np.searchsorted(rows, gj)
    for si, s in enumerate(model.surfaces):
        L, S = s.cls.ellipsoid()
        if s.cls.uncapped.size or math.isinf(S):
            finite_cls = False
        Pw, _ = whitened_rows(s, rows)
        pi, pj = Pw[li], Pw[lj]
        g_i, g_j = s.g[gi], s.g[gj]
        if finite_cls:
            c = g_i[:, None] * pi - g_j[:, None] * pj
            cls_b += S * np.sqrt(np.einsum("ij,ij->i", c, c))
        ui_, li_ = sigma * u1s[si][gi], sigma * l1s[si][gi]
        uj_, lj_ = sigma * u1s[si][gj], sigma * l1s[si][gj]
        if finite_cls:
            t = two_point_bound(g_i, g_j, pi, pj, li_, ui_, lj_, uj_, S)
        else:
            t = np.maximum(g_i * ui_, g_i * li_) - np.minimum(g_j * uj_, g_j * lj_)
        lip = getattr(s.cls, "lipschitz", math.inf)
        if math.isfinite(lip):
            hx, hy = model.cr.surfaces[si].x, model.cr.surfaces[si].y
            d = np.hypot(hx[gi] - hx[gj], hy[gi] - hy[gj])
            t = np.minimum(t, box_strip_bound(g_i, g_j, li_, ui_, lj_, uj_, lip * d))
        tp += t
    best = np.minimum(cb, dT + tp)
    if finite_cls:
        best = np.minimum(best, dT + cls_b)
    return best


def whitened_rows(s, rows):
    """Per surface: sag of the class's whitened coordinates at the rays ``rows`` (len, q) and of
    its uncapped columns (len, u)."""
    L, _ = s.cls.ellipsoid()
    Br = s.B[rows]
    return Br[:, s.cls.terms] @ L, Br[:, s.cls.uncapped]


class InnerProblem:
    """The inner problems of one surface for one envelope: grid rows (a subset), class cuts."""

    def __init__(self, s, u1, l1, sigma):
        sp = s.space
        M = sp.B.shape[0]
        step = max(1, -(-M // INNER_ROWS))
        L, radius = s.cls.ellipsoid()
        self.s, self.L, self.S = s, L, radius
        Q = sp.B[::step]
        self.P = Q[:, s.cls.terms] @ L
        self.A = Q[:, s.cls.uncapped]
        self.lo = sigma * (Q @ l1)
        self.hi = sigma * (Q @ u1)
        self.cutP = np.zeros((0, self.P.shape[1]))
        self.cutA = np.zeros((0, self.A.shape[1]))
        self.cutb = np.zeros(0)
        self.u1, self.l1, self.sigma = u1, l1, sigma

    def maximize(self, b, c, rays):
        """Max of ``bᵀy + cᵀa`` (whitened shape y, uncapped a) over the class ∩ envelope; returns
        (upper bound, value, coefficients on the class's terms and uncapped columns)."""
        s = self.s
        Br = s.B[rays]
        Pr = Br[:, s.cls.terms] @ self.L
        Ar = Br[:, s.cls.uncapped]
        lo_r, hi_r = self.sigma * (Br @ self.l1), self.sigma * (Br @ self.u1)
        best = None
        for _ in range(CUT_ROUNDS + 1):
            P = np.vstack([self.P, Pr, self.cutP])
            A = np.vstack([self.A, Ar, self.cutA])
            lo = np.concatenate([self.lo, lo_r, -self.cutb])
            hi = np.concatenate([self.hi, hi_r, self.cutb])
            r = ballbox.maximize(b, c, P, A, np.minimum(lo, 0.0), np.maximum(hi, 0.0), self.S)
            a_terms = self.L @ r.y
            best = r
            if s.cls.ellipsoid_exact:
                break
            Ac, bc = s.cls.cuts(a_terms)
            if Ac.shape[0] == 0:
                break
            # a cut row over the class's terms becomes a row over the whitened y
            self.cutP = np.vstack([self.cutP, Ac @ self.L])
            self.cutA = np.vstack([self.cutA, np.zeros((Ac.shape[0], self.A.shape[1]))])
            self.cutb = np.concatenate([self.cutb, bc])
        return best.bound, best.value, (self.L @ best.y, best.a)


def certify(model, au1: list, al1: list, sigma: float, threshold: float, budget: int = SOLVE_BUDGET,
            fields=None, keep: int = KEEP_PAIRS, want_primal: bool = False, priority=(),
            priority_pairs=()) -> Certificate:
    """The certificate of the envelope ``σ·[l1, u1]`` (coefficients per surface, mm) against W.
    ``priority``: fields tried first (a no stops at the first field that fails);
    ``priority_pairs``: ray pairs (global indices) whose inner problem is solved before anything
    else (a pair that failed at a smaller σ fails again at a larger one: a quick no). On the
    best-tilt reference a field that the fixed-tilt certificate cannot pass is given the
    tilt-removed one (:func:`lsq_field`)."""
    lam = model.lam
    level = threshold * lam
    N = model.N
    u1s = [s.B @ a for s, a in zip(model.surfaces, au1)]
    l1s = [s.B @ a for s, a in zip(model.surfaces, al1)]
    hi1 = np.zeros(N)
    lo1 = np.zeros(N)
    for s, u, l in zip(model.surfaces, u1s, l1s):
        gu, gl = s.g * u, s.g * l
        hi1 += np.maximum(gu, gl)
        lo1 += np.minimum(gu, gl)
    hi = model.T0 + model.up + sigma * hi1
    lo = model.T0 - model.down + sigma * lo1
    F = model.F
    bound = np.full(F, -np.inf)
    kept = [[] for _ in range(F)]
    ctx = {"solves": 0, "inners": None, "primal": {}}

    def inners():
        if ctx["inners"] is None:
            ctx["inners"] = [InnerProblem(s, u, l, sigma) for s, u, l in zip(model.surfaces, au1, al1)]
        return ctx["inners"]

    if not want_primal and priority_pairs:
        for (i, j) in priority_pairs:
            dT = (model.T0[i] + model.up[i]) - (model.T0[j] - model.down[j])
            if dT + sigma * (hi1[i] - lo1[j]) <= level:
                continue
            tot_b = 0.0
            for s, inn in zip(model.surfaces, inners()):
                Pw, Aw = whitened_rows(s, np.array([i, j]))
                rb, _, _ = inn.maximize(s.g[i] * Pw[0] - s.g[j] * Pw[1], s.g[i] * Aw[0] - s.g[j] * Aw[1],
                                        np.array([i, j]))
                tot_b += rb
            ctx["solves"] += 1
            if dT + tot_b > level:
                f = int(model.cr.field[i])
                if model.reference == "best-tilt" and TILT_CERTIFICATE:
                    ok2, b2, _, _ = lsq_field(model, au1, al1, sigma, f, threshold, budget, inners())
                    if ok2:
                        continue
                bound[f] = math.inf
                return Certificate(False, float(sigma), bound, kept, ctx["solves"],
                                   f"field {f}: pair ({i}, {j}) reaches {(dT + tot_b) / lam:.4f} λ by its inner "
                                   "problem's bound", ctx["primal"], f, (i, j))
    order_f = list(range(F)) if fields is None else list(fields)
    pri = [f for f in priority if f in set(order_f)]
    order_f = pri + [f for f in order_f if f not in set(pri)]
    for f in order_f:
        ok_f, b_f, kept_f, why, pair = _fixed_field(model, f, hi, lo, level, u1s, l1s, sigma, budget, keep,
                                                    want_primal, inners, ctx)
        if not ok_f and model.reference == "best-tilt" and TILT_CERTIFICATE:
            ok2, b2, kept2, primal2 = lsq_field(model, au1, al1, sigma, f, threshold, budget, inners())
            ctx["primal"].update(primal2)
            if ok2:
                ok_f, b_f, kept_f, why = True, b2, kept2, ""
        if not ok_f:
            bound[f] = math.inf
            return Certificate(False, float(sigma), bound, kept, ctx["solves"], f"field {f}: {why}", ctx["primal"],
                               f, pair)
        bound[f] = b_f
        kept[f] = kept_f
    return Certificate(True, float(sigma), bound, kept, ctx["solves"], "", ctx["primal"], None, None)


def _fixed_field(model, f, hi, lo, level, u1s, l1s, sigma, budget, keep, want_primal, inners, ctx):
    """The fixed-tilt certificate of field f: (ok, bound waves, kept pairs, why, failing pair)."""
    lam = model.lam
    sl = model.rays_of(f)
    off = sl.start
    hf, lf = hi[sl], lo[sl]
    pw = float(hf.max() - lf.min())
    if pw <= level and not want_primal:
        return True, pw / lam, [], "", None
    cand = candidate_pairs(hf, lf, level)
    if cand is None:
        return False, math.inf, [], "too many pairs above W by the pointwise bound", None
    ii, jj = cand
    if ii.size == 0:
        kept = []
        if want_primal:
            o_hi = np.argsort(-hf, kind="stable")[:keep]
            o_lo = np.argsort(lf, kind="stable")[:keep]
            kept = [((hf[i] - lf[j]) / lam, off + int(i), off + int(j)) for i, j in zip(o_hi, o_lo)]
        return True, pw / lam, kept, "", None
    pwv = hf[ii] - lf[jj]
    o = np.argsort(-pwv, kind="stable")
    gi, gj, cb = off + ii[o], off + jj[o], pwv[o]
    dT = (model.T0[gi] + model.up[gi]) - (model.T0[gj] - model.down[gj])
    best = np.full(gi.size, np.inf)
    cap_left = budget * (4 if want_primal else 1)
    pair_bounds = {}
    n_solved = 0

    def solve(q):
        i, j = int(gi[q]), int(gj[q])
        tot_b, tot_v, coefs = 0.0, 0.0, []
        for s, inn in zip(model.surfaces, inners()):
            Pw, Aw = whitened_rows(s, np.array([i, j]))
            rb, rv, co = inn.maximize(s.g[i] * Pw[0] - s.g[j] * Pw[1], s.g[i] * Aw[0] - s.g[j] * Aw[1],
                                      np.array([i, j]))
            tot_b += rb
            tot_v += rv
            coefs.append(co)
        ctx["solves"] += 1
        pb = min(float(best[q]), float(dT[q]) + tot_b)
        pair_bounds[q] = pb
        ctx["primal"][(i, j)] = (coefs, (float(dT[q]) + tot_v) / lam)
        return pb

    # chunks in decreasing pointwise order, the pairs left by the cheap bounds solved as soon as they
    # are found: a failing pair stops the field at once
    k, size = 0, 2048
    while k < gi.size:
        sl_ = slice(k, min(gi.size, k + size))
        best[sl_] = _pair_bounds(model, gi[sl_], gj[sl_], dT[sl_], cb[sl_], u1s, l1s, sigma)
        for q in sl_.start + np.flatnonzero(best[sl_] > level):
            if n_solved >= cap_left:
                return False, math.inf, [], f"more than {cap_left} pairs need inner problems", None
            n_solved += 1
            pb = solve(int(q))
            if pb > level:
                return (False, math.inf, [], f"pair ({int(gi[q])}, {int(gj[q])}) reaches {pb / lam:.4f} λ by its "
                        "inner problem's bound", (int(gi[q]), int(gj[q])))
        k, size = sl_.stop, min(4 * size, CHUNK)
    bnd = _below_level_max(hf, lf, level)
    for q, pb in pair_bounds.items():
        best[q] = pb
    if want_primal:
        order = np.argsort(-best, kind="stable")
        for q in order[:keep]:
            if int(q) not in pair_bounds:
                best[q] = solve(int(q))
    allb = best
    b_f = max(bnd, float(allb.max()) if allb.size else -np.inf) / lam
    top = np.argsort(-allb, kind="stable")[:keep]
    return True, b_f, [(float(allb[q]) / lam, int(gi[q]), int(gj[q])) for q in top], "", None


def _clusters(px, py, n: int = 8):
    """Rays of one field grouped into about n×n cells of the pupil square (deterministic)."""
    ix = np.clip(((px + 1.0) * 0.5 * n).astype(int), 0, n - 1)
    iy = np.clip(((py + 1.0) * 0.5 * n).astype(int), 0, n - 1)
    key = iy * n + ix
    order = np.argsort(key, kind="stable")
    ks = key[order]
    first = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    return [order[a:b] for a, b in zip(first, np.r_[first[1:], ks.size])]


def _field_class_max(A, C, Cs, groups, level, max_blocks: int = 400):
    """``max over pairs of A_i − C_j + Σ_s ‖c_s,i − c_s,j‖`` of one field by branch and bound over
    clusters of rays: a cluster pair's bound is ``max A − min C + Σ_s (‖m_a − m_b‖ + ρ_a + ρ_b)``
    (means m and radii ρ of the clusters; the triangle inequality), and only cluster pairs whose
    bound exceeds the best exact value found (or ``level``, when only "above the level?" is asked:
    pass the level, the search stops at the first pair above it) are solved pair by pair.
    At most ``max_blocks`` cluster pairs are solved; then the bound of the next is the upper end.
    Returns (value, i, j, upper): the exact value of the best pair found, and an upper bound of the
    field's maximum (equal to value when the search finished); value > level means "above"."""
    K = len(groups)
    means = [np.stack([c[g].mean(axis=0) for g in groups]) for c in Cs]
    rads = [np.array([float(np.sqrt(np.max(np.einsum("ij,ij->i", c[g] - m[k], c[g] - m[k])))) for k, g in enumerate(groups)])
            for c, m in zip(Cs, means)]
    Amax = np.array([A[g].max() for g in groups])
    Cmin = np.array([C[g].min() for g in groups])
    ub = Amax[:, None] - Cmin[None, :]
    for m, r in zip(means, rads):
        d2 = np.einsum("ij,ij->i", m, m)[:, None] + np.einsum("ij,ij->i", m, m)[None, :] - 2.0 * (m @ m.T)
        ub = ub + np.sqrt(np.maximum(d2, 0.0)) + r[:, None] + r[None, :]
    order = np.argsort(-ub, axis=None, kind="stable")
    best, bi, bj = -math.inf, -1, -1
    upper = None
    for n_done, q in enumerate(order):
        a, b = divmod(int(q), K)
        if ub[a, b] <= max(best, level if level is not None else -math.inf):
            break
        if n_done >= max_blocks:
            upper = float(ub[a, b])
            break
        ga, gb = groups[a], groups[b]
        val = A[ga][:, None] - C[gb][None, :]
        for c in Cs:
            ca, cb = c[ga], c[gb]
            d2 = np.einsum("ij,ij->i", ca, ca)[:, None] + np.einsum("ij,ij->i", cb, cb)[None, :] - 2.0 * (ca @ cb.T)
            val = val + np.sqrt(np.maximum(d2, 0.0))
        k = int(np.argmax(val))
        v = float(val.flat[k])
        if v > best:
            best, bi, bj = v, int(ga[k // gb.size]), int(gb[k % gb.size])
            if level is not None and best > level:
                break
    return best, bi, bj, (best if upper is None else max(best, upper))


def class_alone(model, threshold: float, exact: bool = True, max_blocks: int = 400):
    """The class's own worst case (no envelope), first order plus margins: per field the largest
    ``ΔT0 + up_i + down_j + Σ_s S_s ‖c_s,i − c_s,j‖`` over ray pairs (ellipsoid classes — a
    relaxation of the others, so still a bound; a class with an uncapped term is unbounded alone),
    by branch and bound over clusters of rays (:func:`_field_class_max`). ``exact=False`` only
    answers "is any field above W?" (each field stops at its first pair above, and the whole
    search at the first field above). Returns (pv (F,) waves, worst pair per field, upper (F,)
    waves: an upper bound of each field's maximum where the search was cut short)."""
    lam = model.lam
    F = model.F
    pv = np.full(F, -np.inf)
    upper = np.full(F, -np.inf)
    pairs = [None] * F
    for s in model.surfaces:
        if s.cls.uncapped.size or math.isinf(s.cls.ellipsoid()[1]):
            return np.full(F, math.inf), pairs, np.full(F, math.inf)
    level = None if exact else threshold * lam
    cr = model.cr
    for f in range(F):
        sl = model.rays_of(f)
        rows = np.arange(sl.start, sl.stop)
        A = model.T0[rows] + model.up[rows]
        C = model.T0[rows] - model.down[rows]
        Cs = []
        for s in model.surfaces:
            Pw, _ = whitened_rows(s, rows)
            Cs.append(s.cls.ellipsoid()[1] * (s.g[rows][:, None] * Pw))
        groups = _clusters(cr.px[rows], cr.py[rows])
        v, i, j, up = _field_class_max(A, C, Cs, groups, level, max_blocks)
        if model.reference == "best-tilt" and (level is None or v > level):
            # the tilt of the whole wavefront removed, margins per field
            _, parts = _tilt_rows(model, f)
            mf = float(np.max(model.up[sl]) + np.max(model.down[sl]))
            Ct = [s.cls.ellipsoid()[1] * c for s, (c, _) in zip(model.surfaces, parts)]
            T0 = model.T0[rows]
            v2, i2, j2, up2 = _field_class_max(T0, T0, Ct, groups, None if level is None else level - mf, max_blocks)
            if v2 + mf < v:
                v, i, j, up = v2 + mf, i2, j2, up2 + mf
        pv[f] = v / lam
        upper[f] = up / lam
        pairs[f] = (sl.start + i, sl.start + j)
        if level is not None and v > level:
            pv[f + 1:] = math.nan
            upper[f + 1:] = math.nan
            break
    return pv, pairs, upper


def tighten(model, au: list, al: list, f: int, max_solves: int = 16, start_pairs: int = 64):
    """The bound of field f's worst PV at the envelope ``[al, au]`` made tight by solving the inner
    problems of its top pairs: pairs in decreasing order of their cheap bound (steps 1–3), solved
    until the next cheap bound is below the largest solved one. Every pair outside the set formed
    has a pointwise bound below the set's threshold, which the result accounts for. Returns
    (bound waves, [(bound waves, i, j)], {(i, j): (coefficients per surface, first-order value)})."""
    lam = model.lam
    sl = model.rays_of(f)
    off = sl.start
    u1s = [s.B[sl] @ a for s, a in zip(model.surfaces, au)]
    l1s = [s.B[sl] @ a for s, a in zip(model.surfaces, al)]
    hi = model.T0[sl] + model.up[sl]
    lo = model.T0[sl] - model.down[sl]
    for s, u, l in zip(model.surfaces, u1s, l1s):
        gu, gl = s.g[sl] * u, s.g[sl] * l
        hi = hi + np.maximum(gu, gl)
        lo = lo - 0.0 + np.minimum(gu, gl)
    pw_max = float(hi.max() - lo.min())
    delta = 1e-4 * lam
    while True:
        cand = candidate_pairs(hi, lo, pw_max - delta, cap=PAIR_CAP)
        if cand is None or cand[0].size >= start_pairs or delta > pw_max:
            break
        delta *= 2.0
    if cand is None:
        return pw_max / lam, [], {}
    ii, jj = cand
    gi, gj = off + ii, off + jj
    dT = (model.T0[gi] + model.up[gi]) - (model.T0[gj] - model.down[gj])
    cb = hi[ii] - lo[jj]
    full_u = [s.B @ a for s, a in zip(model.surfaces, au)]
    full_l = [s.B @ a for s, a in zip(model.surfaces, al)]
    best = _pair_bounds(model, gi, gj, dT, cb, full_u, full_l, 1.0)
    order = np.argsort(-best, kind="stable")
    inners = [InnerProblem(s, u, l, 1.0) for s, u, l in zip(model.surfaces, au, al)]
    solved, primal = {}, {}
    top_inner = -math.inf
    n = 0
    rest = -math.inf
    for pos, q in enumerate(order):
        if best[q] <= top_inner:
            break
        if n >= max_solves:
            rest = float(best[q])
            break
        i, j = int(gi[q]), int(gj[q])
        tot_b, tot_v, coefs = 0.0, 0.0, []
        for s, inn in zip(model.surfaces, inners):
            Pw, Aw = whitened_rows(s, np.array([i, j]))
            rb, rv, co = inn.maximize(s.g[i] * Pw[0] - s.g[j] * Pw[1], s.g[i] * Aw[0] - s.g[j] * Aw[1],
                                      np.array([i, j]))
            tot_b += rb
            tot_v += rv
            coefs.append(co)
        n += 1
        pb = min(float(best[q]), float(dT[q]) + tot_b)
        solved[q] = pb
        primal[(i, j)] = (coefs, (float(dT[q]) + tot_v) / lam)
        top_inner = max(top_inner, pb)
    bound = max(top_inner, rest, pw_max - delta if cand[0].size else pw_max)
    pairs = sorted(((pb / lam, int(gi[q]), int(gj[q])) for q, pb in solved.items()), reverse=True)
    return bound / lam, pairs, primal


# ---------------------------------------------------------------------------------------------
# the best-tilt PV with the tilt of the whole wavefront removed (a second certificate per field)
# ---------------------------------------------------------------------------------------------
#
# For the best-tilt reference, any tilt gives an upper bound of the PV. The certificate above uses
# the nominal's least-squares tilt, fixed: every pair is a function of the errors at its two rays,
# which the pointwise and two-point bounds exploit — but an error whose own wavefront carries a
# tilt is charged for it. The second certificate removes the least-squares tilt of the *whole*
# wavefront, nominal and error: ``T̃ = (I − Π)(T0 + Σ_s D_s α_s)``, still linear in the errors, so
# pair by pair ``ΔT̃0_ij + (c̃_i − c̃_j)·α`` with ``c̃ = (I − Π)D`` (Π the field's weighted
# least-squares piston + tilt over the pupil). Its pairs have the class-alone closed form and the
# inner problem; the margins enter per field (best-tilt PV is subadditive: PV(T_lin + ρ) ≤ PV(T_lin)
# + PV(ρ) ≤ … + max up + max down). A field passes when either certificate does.

def _tilt_rows(model, f):
    """Per surface, at field f's rays: whitened, tilt-removed sensitivities (R, q) and their
    uncapped part (R, u)."""
    cr = model.cr
    sl = model.rays_of(f)
    rows = np.arange(sl.start, sl.stop)
    A = np.stack([np.ones(rows.size), cr.px[rows], cr.py[rows]], axis=-1)
    w = cr.w[rows]
    M = np.linalg.solve(A.T @ (A * w[:, None]), (A * w[:, None]).T)        # (3, R)
    out = []
    for s in model.surfaces:
        Pw, Aw = whitened_rows(s, rows)
        c = s.g[rows][:, None] * Pw
        cu = s.g[rows][:, None] * Aw
        out.append((c - A @ (M @ c), cu - A @ (M @ cu) if cu.size else cu))
    return rows, out


def _pairs_above(A, C, Cs, groups, level, cap):
    """Every pair (i, j) (local) with ``A_i − C_j + Σ_s ‖c_i − c_j‖ > level``, by branch and bound
    over clusters (see :func:`_field_class_max`); None when more than ``cap``. Returns the pairs in
    decreasing order of that value, and the values."""
    K = len(groups)
    means = [np.stack([c[g].mean(axis=0) for g in groups]) for c in Cs]
    rads = [np.array([float(np.sqrt(np.max(np.einsum("ij,ij->i", c[g] - m[k], c[g] - m[k])))) for k, g in enumerate(groups)])
            for c, m in zip(Cs, means)]
    ub = np.array([A[g].max() for g in groups])[:, None] - np.array([C[g].min() for g in groups])[None, :]
    for m, r in zip(means, rads):
        d2 = np.einsum("ij,ij->i", m, m)[:, None] + np.einsum("ij,ij->i", m, m)[None, :] - 2.0 * (m @ m.T)
        ub = ub + np.sqrt(np.maximum(d2, 0.0)) + r[:, None] + r[None, :]
    got_i, got_j, got_v = [], [], []
    n = 0
    for q in np.flatnonzero(ub.ravel() > level):
        a, b = divmod(int(q), K)
        ga, gb = groups[a], groups[b]
        val = A[ga][:, None] - C[gb][None, :]
        for c in Cs:
            ca, cb = c[ga], c[gb]
            d2 = np.einsum("ij,ij->i", ca, ca)[:, None] + np.einsum("ij,ij->i", cb, cb)[None, :] - 2.0 * (ca @ cb.T)
            val = val + np.sqrt(np.maximum(d2, 0.0))
        ia, ib = np.nonzero(val > level)
        if ia.size:
            got_i.append(ga[ia])
            got_j.append(gb[ib])
            got_v.append(val[ia, ib])
            n += ia.size
            if n > cap:
                return None
    if not got_i:
        return np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0)
    ii, jj, vv = np.concatenate(got_i), np.concatenate(got_j), np.concatenate(got_v)
    o = np.argsort(-vv, kind="stable")
    return ii[o], jj[o], vv[o]


def lsq_field(model, au: list, al: list, sigma: float, f: int, threshold: float, budget: int = SOLVE_BUDGET,
              inners=None, tight: bool = False):
    """The second certificate of field f (see above): (ok, bound waves, [(bound, i, j)], primal).
    ``tight``: also solve the pairs below the level in decreasing order until the next one's
    class bound is below the largest solved (so the bound is the field's maximum, not only ≤ W)."""
    lam = model.lam
    rows, parts = _tilt_rows(model, f)
    sl = model.rays_of(f)
    mf = float(np.max(model.up[sl]) + np.max(model.down[sl]))
    level = threshold * lam - mf
    T0 = model.T0[rows]
    finite = all(not (s.cls.uncapped.size or math.isinf(s.cls.ellipsoid()[1])) for s in model.surfaces)
    if not finite:
        return False, math.inf, [], {}
    Cs = [s.cls.ellipsoid()[1] * c for s, (c, _) in zip(model.surfaces, parts)]
    groups = _clusters(model.cr.px[rows], model.cr.py[rows])
    lv = level
    if tight:
        # the pairs above a level just under the class's own maximum
        v, _, _, _ = _field_class_max(T0, T0, Cs, groups, None, max_blocks=80)
        lv = min(level, v - 0.02 * lam)
    got = _pairs_above(T0, T0, Cs, groups, lv, cap=PAIR_CAP)
    if got is None:
        return False, math.inf, [], {}
    ii, jj, vv = got
    above = int(np.sum(vv > level))
    if above > budget * (4 if tight else 1):
        return False, math.inf, [], {}
    if inners is None:
        inners = [InnerProblem(s, u, l, sigma) for s, u, l in zip(model.surfaces, au, al)]
    cap = budget * (4 if tight else 1)
    top, nxt = -math.inf, -math.inf
    pairs, primal = [], {}
    for q in range(ii.size):
        if vv[q] <= top or len(pairs) >= cap:
            nxt = float(vv[q])
            break
        i, j = int(ii[q]), int(jj[q])
        tot_b, tot_v, coefs = 0.0, 0.0, []
        for s, inn, (c, cu) in zip(model.surfaces, inners, parts):
            rb, rv, co = inn.maximize(c[i] - c[j], (cu[i] - cu[j]) if cu.size else np.zeros(0), rows[[i, j]])
            tot_b += rb
            tot_v += rv
            coefs.append(co)
        pb = min(float(vv[q]), float(T0[i] - T0[j]) + tot_b)
        gi, gj = int(rows[i]), int(rows[j])
        pairs.append(((pb + mf) / lam, gi, gj))
        primal[(gi, gj)] = (coefs, (float(T0[i] - T0[j]) + tot_v + mf) / lam)
        top = max(top, pb)
        if pb > level:
            return False, (pb + mf) / lam, pairs, primal
    # pairs never formed have a class bound ≤ lv; those formed but not solved ≤ nxt
    bound = max(top, nxt, lv)
    return bound <= level + 1e-15, (bound + mf) / lam, sorted(pairs, reverse=True), primal
