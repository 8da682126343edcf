"""The guaranteed envelope: the default answer of ``surfvar analyze`` (``--envelope guaranteed``).

Question answered, per band: how far may the analyzed surface deviate upwards, ``u(x) ≥ 0``, and
downwards, ``l(x) ≤ 0``, such that **every admissible error of the band** that lies between ``l``
and ``u`` at every check point keeps every field's wavefront PV ≤ W? What is admissible, the PV
reference and the alignment are stated by an :class:`ErrorClass`; the method, its choices and its
limits are written down in docs/guaranteed-envelope.md. In short:

* First order on the Fermat Jacobian (the ray's OPL changes by ``g_r e(x_r)``,
  ``g = (n_in d_in − n_out d_out)·ẑ``), fixed nominal reference spheres; with
  ``--alignment piston-tilt`` each field's least-squares piston and tilt over the pupil is
  removed (the "centroid" reference of the Monte Carlo).
* For an envelope, the worst case of a field is the maximum over ray pairs (i, j) of
  ``T⁰_i − T⁰_j + max{(d_i − d_j)ᵀα : α admissible, l ≤ e(α) ≤ u}``; each inner maximum is a
  linear function over the SlopeRMS ball and the envelope's box (:mod:`.ballbox`, with a dual
  certificate, so the value used is an upper bound). The worst pair of each field is found by an
  ascent over pairs (start pairs, then the extreme rays of the worst error found, repeated).
* The envelope family: the widest *pointwise-guaranteed* envelope at a threshold ``W′ ≥ W``
  (a linear programme: every ray's OPL range stays in a window of width ``λW′`` of its field;
  it is tight where rays with little margin pass); ``W′`` is the largest for which the band's
  worst case is ≤ W. Steep bands get ``W′ ≈ W`` (the pointwise guarantee itself), gentle ones a
  larger ``W′`` and so a wider envelope; a band whose class alone cannot exceed W is
  *unbounded* (any error of the band passes), reported with the largest SlopeRMS for which
  that holds.
* The worst errors are then traced with real rays; if one exceeds W, the target is lowered by
  the excess and ``W′`` found again (the stated margin closes the second-order error).

Units inside: mm, rad and waves as named; the LP works in µm and waves for conditioning.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import AnalysisError, InputError
from . import ballbox
from .bands import frequency_terms

__all__ = ["ALIGNMENTS", "ErrorClass", "FirstOrderModel", "GuaranteeResult", "build_model", "error_class",
           "certify", "worst_errors", "class_worst_case", "PointwiseLP", "best_tilt_pv", "lsq_tilt", "guaranteed_envelope", "constant_tolerance"]

ALIGNMENTS = ("none", "piston", "piston-tilt")
REAL_RAY_TOL = 1e-3       # relative excess of a real-ray worst case over W that is accepted
W_PRIME_RTOL = 1e-2       # relative tolerance of the threshold W′ search
MAX_W_PRIME = 1e3         # waves: beyond this the family's envelope is wider than any test error
LP_ADD_PER_FIELD = 6      # rays added per field and round of the pointwise LP's constraint generation
LP_SEED = 24              # spread rays per field in the first working set
NOMINAL_SEED_STRIDE = 16  # every 16th grid point holds the nominal inside the envelope from the start
INNER_ROWS = 1500         # at most this many grid points constrain an inner problem (a relaxation)
MAX_SOLVES = 8            # inner problems per field and threshold before a pair counts as failing
MAX_DECISIONS = 7         # thresholds W′ tried above W by the search
TILT_LP_SEED = 24         # pupil points from each end in the best-tilt LP's first working set
MAX_PAIRS_OVER = 100_000  # pairs of a field above the target by the pointwise bound beyond which W′ fails at once
CUT_ROUNDS = 6            # rounds of dual constraints added per threshold before it counts as failed


# ---------------------------------------------------------------------------------------------
# the admissible class
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ErrorClass:
    """What counts as an admissible error of a band.

    ``terms``: columns of the analysis ErrorSurface spanned by the error's shape (capped by
    ``cap``); ``piston``: the piston column (slope-free, never capped); ``piston_is_error``: the
    piston is part of the error (alignment ``none``: it changes the PV, and only the envelope
    bounds it) — otherwise piston (and with ``piston-tilt`` the tilts) are removed by a
    least-squares fit over the footprint, as interferometry software does, and the class is the
    residual, which is what must lie between the maps; ``cap``: ``slope`` (SlopeRMS over the
    footprint ≤ ``cap_value`` rad) or ``none``; ``reference``: ``fixed`` (the nominal reference
    spheres) or ``best-tilt`` (PV minimized over a wavefront tilt per field).
    """

    kind: str                 # band kind: slope | frequency
    lo: float
    hi: float
    alignment: str
    terms: tuple
    piston: int
    piston_is_error: bool
    cap: str
    cap_value: float
    reference: str

    def to_dict(self) -> dict:
        return {"band_kind": self.kind, "lo": self.lo, "hi": self.hi, "alignment": self.alignment,
                "terms": [int(t) for t in self.terms], "piston_term": int(self.piston),
                "piston_is_error": bool(self.piston_is_error), "cap": self.cap,
                "cap_value": (None if math.isinf(self.cap_value) else float(self.cap_value)),
                "cap_unit": "rad" if self.cap == "slope" else None, "reference": self.reference}

    @classmethod
    def from_dict(cls, d: dict) -> "ErrorClass":
        cv = d.get("cap_value")
        return cls(d["band_kind"], float(d["lo"]), float(d["hi"]), d["alignment"], tuple(int(t) for t in d["terms"]),
                   int(d["piston_term"]), bool(d["piston_is_error"]), d["cap"],
                   math.inf if cv is None else float(cv), d["reference"])


def error_class(err, band, alignment: str) -> ErrorClass:
    """The admissible class of ``band`` on the analysis error surface ``err`` (all its terms).

    The surface's columns are orthonormal over the footprint in Gram–Schmidt order, so for the
    bundled bases column 0 is piston and columns 1, 2 the two tilts; a basis whose first columns
    are not piston and tilt cannot be used with the guaranteed envelope (checked).
    """
    if alignment not in ALIGNMENTS:
        raise InputError(f"alignment {alignment!r} unknown; choose one of {', '.join(ALIGNMENTS)}")
    u, v = _probe_uv()
    x, y = err.footprint.denormalize(u, v)
    B = err.design(x, y, derivatives=False)[0]
    lin = np.stack([np.ones_like(u), u, v], axis=-1)
    for j in range(3 if alignment == "piston-tilt" else 1):
        col = B[:, j]
        fit = lin[:, : j + 1] @ np.linalg.lstsq(lin[:, : j + 1], col, rcond=None)[0]
        if not np.linalg.norm(col) > 0 or np.linalg.norm(col - fit) > 1e-6 * np.linalg.norm(col):
            raise AnalysisError(f"basis {getattr(err.basis, 'name', '?')!r}: its term {j + 1} is not "
                                f"{['piston', 'x tilt', 'y tilt'][j]}, so the guaranteed envelope cannot treat it "
                                "as alignment; use a basis that starts with piston and tilt (zernike, xy-polynomial)")
    p = err.n_coefficients
    if band.kind == "slope":
        cols = np.arange(p)
        cap, cap_value = "slope", band.hi * 1e-6
    else:
        cols = frequency_terms(err, band)
        cap, cap_value = "none", math.inf
    drop = {0} | ({1, 2} if alignment == "piston-tilt" else set())
    terms = tuple(int(c) for c in cols if c not in drop)
    if not terms:
        raise AnalysisError(f"band {band.label} with alignment {alignment}: no error term is left once "
                            "piston/tilt are removed")
    ref = "best-tilt" if alignment == "piston-tilt" else "fixed"
    return ErrorClass(band.kind, float(band.lo), float(band.hi), alignment, terms, 0, alignment == "none",
                      cap, cap_value, ref)


def _probe_uv():
    t = np.linspace(0, 2 * np.pi, 13)[:-1]
    r = np.array([0.2, 0.5, 0.8])
    R, Tt = np.meshgrid(r, t)
    return (R * np.cos(Tt)).ravel(), (R * np.sin(Tt)).ravel()


# ---------------------------------------------------------------------------------------------
# the first-order model of one band
# ---------------------------------------------------------------------------------------------

@dataclass
class FirstOrderModel:
    """Everything the guarantee of one class needs, in the class's own coordinates.

    Per ray r (F fields × R rays, field-major): ``T0`` the nominal OPL (mm, each field's mean
    removed) on the reference of the rule used, ``Dy`` (N, p) its change per unit of the whitened
    shape y (``α_terms = Linv y``; ``|y|`` is the SlopeRMS over the footprint), ``Da`` (N, 1) per mm
    of piston when the piston is part of the error (else zeros). The ``fixed`` reference is the
    nominal reference spheres; for ``best-tilt`` (PV minimized over a wavefront tilt per field) the
    rule bounds that PV from above by removing the *nominal's* least-squares tilt only — the tilt
    is then fixed, so every ray pair stays a linear function of the error.

    Check points, where an admissible error must lie inside the envelope: the nominal hits of all
    analysis rays and the map grid inside the footprint. The inner problems use the grid rows
    (``P``, ``A``, ``Qe``: (m, p) sag per y, (m, 1) per mm of piston, (m, n) the envelope basis) —
    fewer constraints, so their maxima are upper bounds — and the pointwise bounds use the rays.
    ``S``: the cap (inf = none).
    """

    cls: ErrorClass
    F: int
    R: int
    lam: float
    T0: np.ndarray
    Dy: np.ndarray
    Da: np.ndarray
    P: np.ndarray
    A: np.ndarray
    Qe: np.ndarray
    Linv: np.ndarray
    S: float
    g: np.ndarray            # (N,) Fermat factor at the nominal hits
    Pr: np.ndarray           # (N, p) sag at the nominal hits per unit of y
    B: np.ndarray            # (N, n) envelope basis at the nominal hits
    grid_B: np.ndarray       # (M, n) envelope basis at the map grid points inside the footprint
    pv0: np.ndarray          # (F,) nominal PV on the rule (waves)
    pupil: object = None

    def field(self, f: int) -> slice:
        return slice(f * self.R, (f + 1) * self.R)

    def coefficients(self, y, a) -> np.ndarray:
        """Analysis-surface coefficients (mm) of the error with shape ``y`` and piston ``a``;
        a free-fit piston is left out (it is removed by the alignment)."""
        n = self.Qe.shape[1]
        alpha = np.zeros(n)
        alpha[list(self.cls.terms)] = self.Linv @ y
        if self.cls.piston_is_error:
            alpha[self.cls.piston] += float(np.ravel(a)[0])
        return alpha

    def field_pv(self, T: np.ndarray) -> float:
        """PV (waves) of one field's OPL ``T`` (R,) on the class's reference (best-tilt: minimized
        over the tilt exactly, a 4-variable linear programme)."""
        T = np.asarray(T, float)
        if self.cls.reference == "fixed":
            return float(T.max() - T.min()) / self.lam
        return best_tilt_pv(T, self.pupil.px, self.pupil.py) / self.lam


def best_tilt_pv(T, px, py) -> float:
    """``min over (a, b) of PV(T − a·px − b·py)``: the PV of a wavefront with its tilt free.

    A linear programme (HiGHS) over a working set of pupil points: the highest and lowest after
    a least-squares tilt removal, then every point the tilt found puts outside the LP's window,
    until none is (the optimum is held by at most four points, so a few dozen rows suffice; the
    answer is that of the programme over all points). Worked in units of T's own range, so
    HiGHS's feasibility tolerance (1e-7) is relative; the value returned is the PV of the tilt
    found, evaluated on all the data."""
    from scipy.optimize import linprog

    T0 = np.asarray(T, float)
    px, py = np.asarray(px, float), np.asarray(py, float)
    span = float(T0.max() - T0.min())
    if not span > 0:
        return 0.0
    T = (T0 - T0.min()) / span
    M = np.stack([np.ones_like(px), px, py], axis=-1)
    r0 = T - M @ np.linalg.lstsq(M, T, rcond=None)[0]
    k = min(T.size, TILT_LP_SEED)
    order = np.argsort(r0)
    work = np.unique(np.concatenate([order[:k], order[-k:]]))
    best = span
    for _ in range(50):
        tw, xw, yw = T[work], px[work], py[work]
        ones, zeros = np.ones_like(tw), np.zeros_like(tw)
        # variables a, b, h (top), l (bottom): minimize h - l with l <= T - a px - b py <= h
        A_ub = np.vstack([np.stack([-xw, -yw, -ones, zeros], axis=-1), np.stack([xw, yw, zeros, ones], axis=-1)])
        r = linprog([0, 0, 1, -1], A_ub=A_ub, b_ub=np.concatenate([-tw, tw]), bounds=[(None, None)] * 4,
                    method="highs")
        if r.status != 0:
            return best
        a, b, h, lo = r.x
        D = T - a * px - b * py
        best = min(best, float(D.max() - D.min()) * span)
        out = np.flatnonzero((D > h + 1e-12) | (D < lo - 1e-12))
        out = out[~np.isin(out, work)]
        if out.size == 0:
            break
        add = out[np.argsort(-np.maximum(D[out] - h, lo - D[out]))[:TILT_LP_SEED]]
        work = np.union1d(work, add)
    D0 = T0 - (a * span) * px - (b * span) * py
    return float(min(D0.max() - D0.min(), best, span))


def lsq_tilt(pupil):
    """``T ↦`` its weighted least-squares piston + tilt over the pupil, as a callable on (R,) or
    (R, n) arrays (PV-only nodes of zero weight get the fitted plane too)."""
    px, py = np.asarray(pupil.px, float), np.asarray(pupil.py, float)
    w = np.asarray(pupil.weights, float)
    A = np.stack([np.ones_like(px), px, py], axis=-1)
    M = np.linalg.solve(A.T @ (A * w[:, None]), (A * w[:, None]).T)      # (3, R)
    return lambda T: A @ (M @ np.asarray(T, float))


def build_model(setup, err, cls: ErrorClass, grid=None) -> FirstOrderModel:
    """The first-order model of ``cls`` on the analysis of ``setup`` (engine.Setup) with the
    error surface ``err`` (all analysis terms, orthonormal over the nominal hits)."""
    from .engine import footprint_grid

    F, R = setup.F, setup.R
    lam = setup.wavelength_mm
    g = np.asarray(setup.ev0.g, float)
    B = err.design(setup.x0, setup.y0, derivatives=False)[0]
    X, Y, mask = grid if grid is not None else footprint_grid(setup)
    Gb, Gx, Gy = err.design(X[mask], Y[mask])
    terms = list(cls.terms)
    if cls.cap == "slope":
        G = (Gx[:, terms].T @ Gx[:, terms] + Gy[:, terms].T @ Gy[:, terms]) / Gb.shape[0]
        try:
            Lc = np.linalg.cholesky(0.5 * (G + G.T))
        except np.linalg.LinAlgError:
            raise AnalysisError("the band's terms include one without slope besides piston; the SlopeRMS cap "
                                "cannot bound it") from None
        Linv = np.linalg.inv(Lc.T)           # α_terms = Linv y,  αᵀGα = |y|²
        S = float(cls.cap_value)
    else:
        Linv = np.eye(len(terms))
        S = math.inf
    D = g[:, None] * B                       # OPL change per mm of each term, per ray
    T0 = np.asarray(setup.T0, float)
    if cls.reference == "best-tilt":
        K = lsq_tilt(setup.pupil)
        T0 = T0 - np.concatenate([K(T0[f * R:(f + 1) * R]) for f in range(F)])
    T0 = T0 - np.repeat(T0.reshape(F, R).mean(axis=1), R)
    Dy = D[:, terms] @ Linv
    # alignment none: the piston is an error term (uncapped, bounded by the envelope only); with
    # piston (and tilt) aligned out, the class is the residual after their least-squares removal
    # and nothing else is free: the residual itself must lie between the maps
    pc = [cls.piston] if cls.piston_is_error else []
    Da = D[:, pc]
    # the inner problems see every k-th grid point only: fewer constraints, so their maxima stay
    # upper bounds (the envelope is a little narrower than with every point), and each solve is
    # k times cheaper
    Qe = Gb[:: max(1, -(-Gb.shape[0] // INNER_ROWS))]
    P = Qe[:, terms] @ Linv
    A = Qe[:, pc]
    Tm = T0.reshape(F, R)
    pv0 = (Tm.max(axis=1) - Tm.min(axis=1)) / lam
    Pr = B[:, terms] @ Linv
    return FirstOrderModel(cls, F, R, lam, T0, Dy, Da, P, A, Qe, Linv, S, g, Pr, B, Gb, pv0, setup.pupil)


def constant_tolerance(model: FirstOrderModel, threshold: float) -> float:
    """t₀ = min_f (W − PV⁰_f)·λ / (2 max|g|) (mm): the zero-centred constant tolerance every
    envelope must beat (any error with |e| ≤ t₀ changes no ray's OPL by more than max|g|·t₀)."""
    return float(np.min(threshold - model.pv0) * model.lam / (2.0 * np.max(np.abs(model.g))))


# ---------------------------------------------------------------------------------------------
# worst cases
# ---------------------------------------------------------------------------------------------

def _pair_distances(a: np.ndarray, rows=None, cols=None) -> np.ndarray:
    """‖a_i − a_j‖ for i in ``rows``, j in ``cols`` (all by default), by one matrix product."""
    ai = a if rows is None else a[rows]
    aj = a if cols is None else a[cols]
    d2 = np.einsum("ij,ij->i", ai, ai)[:, None] + np.einsum("ij,ij->i", aj, aj)[None, :] - 2.0 * (ai @ aj.T)
    return np.sqrt(np.maximum(d2, 0.0))


@dataclass
class ClassWorst:
    """The class's own worst case (no envelope): per field PV (waves), and for a capped class the
    largest cap for which every field stays within the threshold."""

    pv: np.ndarray           # (F,) waves
    pairs: list              # (F,) the worst pair (i, j) of each field
    cap_star: float          # largest cap (rad) with worst PV ≤ W (nan where it does not apply)
    starts: list             # (F,) start pairs for the envelope search


def class_worst_case(model: FirstOrderModel, threshold: float, n_starts: int = 3) -> ClassWorst:
    """Worst PV of the class alone, exactly (first order): for a ball of radius S the inner
    maximum of a pair is ``S ‖b_ij‖`` in closed form; a piston that is part of the error is not
    bounded without an envelope (PV inf unless its sensitivity is the same for both rays)."""
    F, R, lam = model.F, model.R, model.lam
    pv = np.zeros(F)
    pairs, starts = [], []
    star = np.full(F, math.inf)
    capped = not math.isinf(model.S) and not model.cls.piston_is_error
    for f in range(F):
        s = model.field(f)
        t0 = model.T0[s]
        dist = _pair_distances(model.Dy[s])
        dT = t0[:, None] - t0[None, :]
        val = np.where(dist > 0, np.inf, dT) if math.isinf(model.S) else dT + model.S * dist
        if model.cls.piston_is_error:
            da = model.Da[s, 0]
            val = np.where(np.abs(da[:, None] - da[None, :]) > 0, np.inf, val)
        flat = val.ravel()
        kk = min(4 * n_starts, flat.size)
        top = np.argpartition(flat, flat.size - kk)[flat.size - kk:]
        top = top[np.argsort(flat[top])[::-1]]
        pv[f] = float(flat[top[0]]) / lam
        pairs.append(divmod(int(top[0]), R))
        st = [divmod(int(q), R) for q in top]
        starts.append(list(dict.fromkeys([(int(np.argmax(t0)), int(np.argmin(t0)))] + st))[: n_starts + 1])
        if capped:
            ok = dist > 0
            if ok.any():
                star[f] = float(np.min((lam * threshold - dT[ok]) / dist[ok]))
    cap_star = float(np.min(star)) if capped else math.nan
    return ClassWorst(pv, pairs, cap_star, starts)


@dataclass
class Certificate:
    """Whether the class's worst case inside an envelope stays ≤ a target (first order)."""

    ok: bool
    bound: np.ndarray       # (F,) waves: upper bounds of each field's worst case (inf once failed)
    reached: np.ndarray     # (F,) waves: the largest value reached by an error found (-inf: none)
    y: list                 # (F,) whitened shape of that error
    a: list                 # (F,) its piston
    solves: int


def _pointwise_pairs(model: FirstOrderModel, f: int, u: np.ndarray, l: np.ndarray):
    """Per-ray OPL bounds of field f for any error between l and u at its rays:
    ``T_i − T_j ≤ hi_i − lo_j``."""
    s = model.field(f)
    g, t0 = model.g[s], model.T0[s]
    hi = t0 + np.maximum(g * u[s], g * l[s])
    lo = t0 + np.minimum(g * u[s], g * l[s])
    return hi, lo


def two_point_bound(gi, gj, pi, pj, li, ui, lj, uj, S):
    """Upper bounds of ``g_i e_i − g_j e_j`` over the errors ``e = pᵀy`` with ``‖y‖ ≤ S`` that lie
    in the envelope at the two points only (``l ≤ e ≤ u`` there), for arrays of pairs.

    The pair's sags ``(e_i, e_j)`` range over the ellipse ``eᵀH⁻¹e ≤ S²`` (``H`` the Gram matrix of
    ``p_i``, ``p_j``) cut by the box; the maximum of a linear function there is the ellipse's own
    maximum when it lies in the box, else on an edge of the box (the end of the edge's chord of
    the ellipse). Two check points instead of all: an upper bound of the pair's inner problem,
    and below both the pointwise bound (box only) and the class bound (ellipse only). It is
    what separates gentle from steep classes: a gentle error cannot be at ``u`` at one ray and at
    ``l`` at a close neighbour."""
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
        # e_b range on the line e_a = c0 inside the ellipse: kb e_b² + 2 kab c0 e_b + ka c0² ≤ S²
        disc = (kab * c0) ** 2 - kb * (ka * c0 * c0 - S2)
        r = np.sqrt(np.maximum(disc, 0.0))
        return disc >= 0, (-kab * c0 - r) / kb, (-kab * c0 + r) / kb

    for c0 in (li, ui):                          # edges e_i = c0: maximize -g_j e_j over the chord
        ok, a, b = chord(c0, k11, k22, k12)
        lo_, hi_ = np.maximum(a, lj), np.minimum(b, uj)
        ok &= lo_ <= hi_
        ej = np.where(gj > 0, lo_, hi_)
        best = np.where(ok, np.maximum(best, c1 * c0 + c2 * ej), best)
    for c0 in (lj, uj):                          # edges e_j = c0: maximize g_i e_i over the chord
        ok, a, b = chord(c0, k22, k11, k12)
        lo_, hi_ = np.maximum(a, li), np.minimum(b, ui)
        ok &= lo_ <= hi_
        ei = np.where(gi > 0, hi_, lo_)
        best = np.where(ok, np.maximum(best, c1 * ei + c2 * c0), best)
    return best


def _inner(model, f, lo_ck, hi_ck, u, l, i, j, level=None):
    """The inner problem of pair (i, j) of field f: the grid rows of the model and the pair's own
    two rays (whose sags the objective reads), stopped early at ``level`` when given."""
    s = model.field(f)
    Dy, Da = model.Dy[s], model.Da[s]
    k = np.array([f * model.R + i, f * model.R + j])
    P = np.vstack([model.P, model.Pr[k]])
    A = np.vstack([model.A, model.B[k][:, [model.cls.piston]] if model.cls.piston_is_error
                   else np.zeros((2, model.A.shape[1]))])
    return ballbox.maximize(Dy[i] - Dy[j], Da[i] - Da[j], P, A, np.concatenate([lo_ck, l[k]]),
                            np.concatenate([hi_ck, u[k]]), model.S, stop_above=level, clear_below=level)


def _dual_cut(model, f, i, j, r, target):
    """The pair's dual bound with its multipliers ν held fixed, as a linear constraint on the
    envelope: ``Σ_{ν>0} ν_k u(x_k) + Σ_{ν<0} ν_k l(x_k) + S‖b − Pᵀν‖ + ΔT⁰ ≤ λ·target``. Any ν
    gives an upper bound of the pair's worst case (weak duality), so an envelope that meets the
    constraint keeps this pair within the target. Returns (row on α_u, row on α_l, upper bound)
    in the LP's units (waves per µm, waves), or None when the bound is not finite."""
    s = model.field(f)
    k = np.array([f * model.R + i, f * model.R + j])
    rows = np.vstack([model.Qe, model.B[k]])
    P = np.vstack([model.P, model.Pr[k]])
    A = np.vstack([model.A, model.B[k][:, [model.cls.piston]] if model.cls.piston_is_error
                   else np.zeros((2, model.A.shape[1]))])
    b = model.Dy[s][i] - model.Dy[s][j]
    c = np.ravel(model.Da[s][i] - model.Da[s][j])
    nu = ballbox.fix_aux(np.asarray(r.nu, float), A, c)
    res = b - P.T @ nu
    if math.isinf(model.S):
        if np.linalg.norm(res) > 1e-9 * (np.linalg.norm(b) + 1e-300):
            return None
        tail = 0.0
    else:
        tail = model.S * float(np.linalg.norm(res))
    dT = float(model.T0[s][i] - model.T0[s][j])
    scale = 1e-3 / model.lam
    return (rows.T @ np.maximum(nu, 0.0) * scale, rows.T @ np.minimum(nu, 0.0) * scale,
            target - (dT + tail) / model.lam)


def certify(model: FirstOrderModel, au: np.ndarray, al: np.ndarray, target: float,
            max_solves: int = MAX_SOLVES, cuts: list | None = None) -> Certificate:
    """Is every field's worst PV over the class inside ``[al, au]`` ≤ ``target`` (waves)?

    Per field, every ray pair has two cheap upper bounds: the pointwise one (any error between the
    maps at the two rays, ``hi_i − lo_j``) and the two-point one (the class's SlopeRMS ellipse cut
    by the envelope at the two rays, :func:`two_point_bound`). Pairs whose cheap bound exceeds
    the target are solved, largest first (the inner problem of :mod:`.ballbox` over a subset of
    the grid and the pair's rays, stopped as soon as its dual bound clears the pair). More than
    ``max_solves`` such pairs in a field count as a no (conservative). A yes is a proof: each
    field's bound is the largest of the cheap bounds left and the dual bounds of the pairs solved.

    With ``cuts`` (a list), a no does not stop the check: every failing pair solved is solved to
    its optimum and its dual constraint (:func:`_dual_cut`) appended, for the envelope LP."""
    u, l = model.B @ au, model.B @ al
    lo_ck, hi_ck = model.Qe @ al, model.Qe @ au
    F, lam = model.F, model.lam
    level = target * lam
    bound = np.full(F, -np.inf)
    reached = np.full(F, -np.inf)
    ys, as_ = [None] * F, [None] * F
    n = 0
    ok = True
    for f in range(F):
        s = model.field(f)
        t0 = model.T0[s]
        hi, lo = _pointwise_pairs(model, f, u, l)
        pw = hi[:, None] - lo[None, :]
        over = pw > level
        bound[f] = float(np.max(np.where(over, -np.inf, pw)))
        cand = np.argwhere(over)
        if not cand.size:
            continue
        if cand.shape[0] > MAX_PAIRS_OVER:
            # far too wide for this W′: no use bounding every pair (a conservative no)
            bound[f] = math.inf
            return Certificate(False, bound, reached, ys, as_, n)
        cb = pw[cand[:, 0], cand[:, 1]]
        if not math.isinf(model.S) and not model.cls.piston_is_error:
            # the class and the envelope at the pair's two rays together (in chunks)
            Pr, gg, uu, ll = model.Pr[s], model.g[s], u[s], l[s]
            for k in range(0, cand.shape[0], 200_000):
                i_, j_ = cand[k:k + 200_000, 0], cand[k:k + 200_000, 1]
                tp = (t0[i_] - t0[j_]) + two_point_bound(gg[i_], gg[j_], Pr[i_], Pr[j_], ll[i_], uu[i_],
                                                         ll[j_], uu[j_], model.S)
                cb[k:k + 200_000] = np.minimum(cb[k:k + 200_000], tp)
        left = cb > level
        bound[f] = max(bound[f], float(np.max(np.where(left, -np.inf, cb))))
        cand, cb = cand[left], cb[left]
        if cand.shape[0] > max_solves:
            bound[f] = math.inf
            ok = False
            if cuts is None or cand.shape[0] > 4 * max_solves:
                return Certificate(False, bound, reached, ys, as_, n)
        for q in np.argsort(-cb)[:max_solves]:
            i, j = int(cand[q, 0]), int(cand[q, 1])
            dT = float(t0[i] - t0[j])
            r = _inner(model, f, lo_ck, hi_ck, u, l, i, j, level - dT)
            n += 1
            # the inner problem is a relaxation (a subset of the check points): an error it
            # finds above the level may not be admissible, so only its bound decides, and a
            # bound above the level is a conservative no
            if min(dT + r.bound, float(cb[q])) > level:
                bound[f] = math.inf
                ok = False
                if cuts is None:
                    return Certificate(False, bound, reached, ys, as_, n)
                if not r.converged:
                    r = _inner(model, f, lo_ck, hi_ck, u, l, i, j)
                    n += 1
                cut = _dual_cut(model, f, i, j, r, target)
                if cut is not None:
                    cuts.append(cut)
            else:
                bound[f] = max(bound[f], min(dT + r.bound, float(cb[q])))
            if dT + r.value > reached[f] * lam:
                reached[f], ys[f], as_[f] = (dT + r.value) / lam, r.y, r.a
    return Certificate(ok, bound / lam, reached, ys, as_, n)


def worst_errors(model: FirstOrderModel, au: np.ndarray, al: np.ndarray, starts: list, steps: int = 2):
    """Per field, the worst error of the class inside ``[al, au]`` an ascent over ray pairs finds
    (solve the start pair's inner problem exactly, move to the extreme rays of the error found,
    ``steps`` times): the errors the real-ray check traces. Returns (value waves, y, a) lists."""
    lo_ck, hi_ck = model.Qe @ al, model.Qe @ au
    u, l = model.B @ au, model.B @ al
    out_v, out_y, out_a = [], [], []
    for f in range(model.F):
        s = model.field(f)
        t0, Dy, Da = model.T0[s], model.Dy[s], model.Da[s]
        best = (-math.inf, None, None)
        for (i, j) in starts[f][:2]:
            for _ in range(steps):
                r = _inner(model, f, lo_ck, hi_ck, u, l, i, j)
                v = float(t0[i] - t0[j] + r.value) / model.lam
                if v > best[0]:
                    best = (v, r.y, r.a)
                T = t0 + Dy @ r.y + Da @ r.a
                i2, j2 = int(np.argmax(T)), int(np.argmin(T))
                if (i2, j2) == (i, j):
                    break
                i, j = i2, j2
        out_v.append(best[0])
        out_y.append(best[1])
        out_a.append(best[2])
    return out_v, out_y, out_a


# ---------------------------------------------------------------------------------------------
# the envelope family: pointwise guarantee at a threshold W′
# ---------------------------------------------------------------------------------------------

class PointwiseLP:
    """The widest envelope (mean width over the footprint grid) whose every ray keeps its OPL in a
    window of width ``λ·W′`` of its field, with ``l ≤ −t₀`` and ``u ≥ t₀`` at every map grid point: a
    linear programme in the envelope coefficients and one window position per field, solved by
    constraint generation over rays and grid points. The OPL is that of the model's first view
    (the fixed reference, or the fixed reference with the nominal's own tilt removed for the
    best-tilt PV, which bounds that PV from above), so for ``W′ = W`` the envelope is a guarantee
    for any error between its maps, and a fortiori for the band's class.

    HiGHS (highspy) keeps the model and its basis between rounds and between thresholds, so each
    re-solve after adding rows or moving ``W′`` is a few dual-simplex iterations (a fresh solve of
    the same programme per round is 10–50× slower; benchmarks/guarantee_time.py).
    Variables: α_u, α_l (µm) on the analysis terms, b_f (waves); OPL in waves.
    """

    def __init__(self, model: FirstOrderModel):
        import highspy

        self.model = model
        F, R = model.F, model.R
        self.n = n = model.B.shape[1]
        self.nv = 2 * n + F
        self.gw = model.g * 1e-3 / model.lam           # waves per µm of sag
        self.T0w = model.T0 / model.lam
        self.fr = np.repeat(np.arange(F), R)
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        inf = highspy.kHighsInf
        self.inf = inf
        wbar = model.grid_B.mean(axis=0)
        cost = np.concatenate([-wbar, wbar, np.zeros(F)])
        h.addVars(self.nv, np.full(self.nv, -inf), np.full(self.nv, inf))
        h.changeColsCost(self.nv, np.arange(self.nv, dtype=np.int32), cost)
        self.h = h
        self.rays: list[int] = []          # rays in the programme, in insertion order
        self.lo_rows: list[int] = []       # the row of each one's window-bottom constraint (moves with W′)
        self.ray_set: set = set()
        self.grid_set: set = set()
        self.threshold_p = None
        self.floor = 0.0                   # µm: u ≥ floor, l ≤ −floor at every check point
        self.cut_rows: list[int] = []     # dual constraints of the pairs that failed at this W′
        self.u_rows: list[int] = []       # rows u(x_k) ≥ floor
        self.l_rows: list[int] = []       # rows l(x_k) ≤ −floor
        self._add_nominal(model.grid_B[::NOMINAL_SEED_STRIDE])
        self.grid_set |= set(range(0, model.grid_B.shape[0], NOMINAL_SEED_STRIDE))   # the rest when violated (grid rows)

    def _add_rows(self, A: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        A = np.asarray(A, float)
        nz = A != 0
        starts = np.concatenate([[0], np.cumsum(nz.sum(axis=1))[:-1]]).astype(np.int32)
        idx = np.nonzero(nz)[1].astype(np.int32)
        self.h.addRows(A.shape[0], lower, upper, int(nz.sum()), starts, idx, A[nz])

    def _add_nominal(self, Q: np.ndarray) -> None:
        n, inf, k = self.n, self.inf, Q.shape[0]
        A = np.zeros((2 * k, self.nv))
        A[:k, :n] = Q                                    # u ≥ floor
        A[k:, n:2 * n] = Q                               # l ≤ −floor
        first = self.h.getNumRow()
        lower = np.concatenate([np.full(k, self.floor), np.full(k, -inf)])
        upper = np.concatenate([np.full(k, inf), np.full(k, -self.floor)])
        self._add_rows(A, lower, upper)
        self.u_rows += list(range(first, first + k))
        self.l_rows += list(range(first + k, first + 2 * k))

    def set_floor(self, floor_mm: float) -> None:
        """Hold ``[−floor, floor]`` inside the envelope at every check point. With the constant
        tolerance t₀ of the target as the floor no point of the map is tighter than the
        zero-centred constant tolerance (feasible for every W′ ≥ that target)."""
        self.floor = max(float(floor_mm) * 1e3, 0.0)
        for rows, lo, hi in ((self.u_rows, self.floor, self.inf), (self.l_rows, -self.inf, -self.floor)):
            if rows:
                r = np.asarray(rows, dtype=np.int32)
                self.h.changeRowsBounds(r.size, r, np.full(r.size, lo), np.full(r.size, hi))

    def _ray_rows(self, idx: np.ndarray, threshold_p: float):
        n, inf = self.n, self.inf
        gi, Bi, fi = self.gw[idx], self.model.B[idx], self.fr[idx]
        neg = gi < 0
        A = np.zeros((2 * idx.size, self.nv))
        hi, lo = A[0::2], A[1::2]
        # hi row: T0 + max(g u, g l) - b_f <= 0 ; lo row: T0 + min(g u, g l) - b_f >= -W'
        hi[neg, n:2 * n] = gi[neg, None] * Bi[neg]
        hi[~neg, :n] = gi[~neg, None] * Bi[~neg]
        lo[neg, :n] = gi[neg, None] * Bi[neg]
        lo[~neg, n:2 * n] = gi[~neg, None] * Bi[~neg]
        hi[np.arange(idx.size), 2 * n + fi] = -1.0
        lo[np.arange(idx.size), 2 * n + fi] = -1.0
        lower = np.empty(2 * idx.size)
        upper = np.empty(2 * idx.size)
        lower[0::2], upper[0::2] = -inf, -self.T0w[idx]
        lower[1::2], upper[1::2] = -self.T0w[idx] - threshold_p, inf
        return A, lower, upper

    def add_cuts(self, cuts: list) -> None:
        """Append dual constraints of failing pairs (:func:`_dual_cut`); they hold until the
        threshold moves (:meth:`drop_cuts`)."""
        if not cuts:
            return
        A = np.zeros((len(cuts), self.nv))
        ub = np.empty(len(cuts))
        for q, (cu, cl, up) in enumerate(cuts):
            A[q, :self.n], A[q, self.n:2 * self.n], ub[q] = cu, cl, up
        first = self.h.getNumRow()
        self._add_rows(A, np.full(len(cuts), -self.inf), ub)
        self.cut_rows += list(range(first, first + len(cuts)))

    def drop_cuts(self) -> None:
        if self.cut_rows:
            r = np.asarray(self.cut_rows, dtype=np.int32)
            self.h.changeRowsBounds(r.size, r, np.full(r.size, -self.inf), np.full(r.size, self.inf))
            self.cut_rows = []

    def _set_threshold(self, threshold_p: float) -> None:
        if self.threshold_p != threshold_p:
            self.drop_cuts()
        if self.threshold_p == threshold_p or not self.rays:
            self.threshold_p = threshold_p
            return
        k = np.asarray(self.rays)
        rows = np.asarray(self.lo_rows, dtype=np.int32)
        self.h.changeRowsBounds(rows.size, rows, -self.T0w[k] - threshold_p, np.full(k.size, self.inf))
        self.threshold_p = threshold_p

    def solve(self, threshold_p: float, max_rounds: int = 200):
        """Envelope coefficients ``(au, al)`` (mm) at threshold ``W′`` (waves)."""
        model = self.model
        F, R = model.F, model.R
        self._set_threshold(threshold_p)
        if not self.rays:
            seed = []
            for f in range(F):
                ii = np.arange(f * R, (f + 1) * R)
                o = np.argsort(self.T0w[ii])
                seed += list(ii[o[:3]]) + list(ii[o[-3:]]) + list(ii[:: max(1, R // LP_SEED)])
            self._add_rays(np.unique(seed))
        n = self.n
        for _ in range(max_rounds):
            self.h.run()
            status = self.h.getModelStatus()
            if str(status).split(".")[-1] != "kOptimal":
                self.h.clearSolver()             # a warm start HiGHS could not use: once from scratch
                self.h.run()
                status = self.h.getModelStatus()
            if str(status).split(".")[-1] != "kOptimal":
                raise AnalysisError(f"the pointwise envelope LP failed ({self.h.modelStatusToString(status)})")
            x = np.asarray(self.h.getSolution().col_value)
            au, al, b = x[:n], x[n:2 * n], x[2 * n:]
            u, l = model.B @ au, model.B @ al
            gw = self.gw
            hi_ = self.T0w + np.where(gw < 0, gw * l, gw * u)
            lo_ = self.T0w + np.where(gw < 0, gw * u, gw * l)
            v = np.maximum(hi_ - b[self.fr], (b[self.fr] - threshold_p) - lo_)
            gv = np.maximum(self.floor - model.grid_B @ au, model.grid_B @ al + self.floor)
            # rows already in the programme hold to HiGHS's own feasibility tolerance (1e-7):
            # only points not yet in it are violations to add
            bad = np.flatnonzero(v > 1e-7)
            bad = bad[~np.isin(bad, self.rays)]
            gbad = np.flatnonzero(gv > 1e-7)
            gbad = gbad[~np.isin(gbad, np.fromiter(self.grid_set, int, len(self.grid_set)))]
            if bad.size == 0 and gbad.size == 0:
                return au * 1e-3, al * 1e-3
            if bad.size:
                add = []
                for f in np.unique(self.fr[bad]):
                    jj = bad[self.fr[bad] == f]
                    add += list(jj[np.argsort(-v[jj])[:LP_ADD_PER_FIELD]])
                self._add_rays(np.asarray(add))
            if gbad.size:
                new = [int(j) for j in gbad[np.argsort(-gv[gbad])[:40]] if int(j) not in self.grid_set]
                self.grid_set |= set(new)
                if new:
                    self._add_nominal(model.grid_B[np.asarray(new)])
        raise AnalysisError("the pointwise envelope LP did not settle in its round limit")

    def _add_rays(self, idx: np.ndarray) -> None:
        idx = np.asarray([int(i) for i in idx if int(i) not in self.ray_set], int)
        if idx.size == 0:
            return
        A, lower, upper = self._ray_rows(idx, self.threshold_p)
        first = self.h.getNumRow()
        self._add_rows(A, lower, upper)
        self.lo_rows += (first + 2 * np.arange(idx.size) + 1).tolist()
        self.rays += idx.tolist()
        self.ray_set |= set(idx.tolist())


# ---------------------------------------------------------------------------------------------
# the guaranteed envelope of one band
# ---------------------------------------------------------------------------------------------

@dataclass
class GuaranteeResult:
    cls: ErrorClass
    unbounded: bool
    au: np.ndarray | None           # envelope coefficients (mm) on the analysis terms
    al: np.ndarray | None
    threshold_p: float | None       # W′ of the family member chosen (waves)
    worst_first_order: np.ndarray   # (F,) waves (over the envelope, or over the class if unbounded)
    worst_real: np.ndarray          # (F,) waves, the same errors traced with real rays
    target: float                   # the W the first-order search aimed at (W less the margin)
    cap_star: float                 # largest cap (rad) for which the class alone passes (nan: n/a)
    class_worst: np.ndarray         # (F,) the class's own worst case without an envelope (waves)
    t0: float                       # mm
    history: list = field(default_factory=list)
    seconds: float = 0.0
    worst_alpha: list = field(default_factory=list)   # (F,) coefficients of each field's worst error
    exact: bool = True                                # every field's bound closed by solving pairs
    exists: bool = True                               # False: the nominal alone exceeds W, no envelope
    smallest_threshold: float | None = None           # then: the smallest W (waves) with an envelope


def _real_pv(setup, err, model: FirstOrderModel, alphas) -> np.ndarray:
    """Real-ray PV (waves, on the class's reference) of each field f under the error alphas[f],
    tracing only that field's rays (from the cached state in front of the analyzed surface)."""
    from .engine import evaluate_rays

    F, R = model.F, model.R
    out = np.full(F, np.nan)
    for f, a in enumerate(alphas):
        if a is None:
            continue
        T, valid = evaluate_rays(setup, err.with_coefficients(a), slice(f * R, (f + 1) * R))
        out[f] = model.field_pv(T) if valid.all() else math.inf
    return out


def guaranteed_envelope(setup, err, band, threshold: float, alignment: str = "piston-tilt",
                        progress=None, grid=None) -> GuaranteeResult:
    """The guaranteed envelope of ``band`` (see the module docstring). ``grid``: the map grid
    ``(X, Y, mask)`` whose points are check points besides the ray hits (default: the analysis
    map grid, :func:`surfvar.analysis.engine.footprint_grid`)."""
    from .montecarlo.blas import OneBlasThread

    t_start = time.perf_counter()
    cls = error_class(err, band, alignment)
    with OneBlasThread():
        model = build_model(setup, err, cls, grid)
        t0 = constant_tolerance(model, threshold)
        if t0 <= 0:
            # a result, not an error: no envelope exists (not even the nominal surface alone
            # passes); the smallest W for which one does is the nominal's own PV on the rule used
            nan = np.full(model.F, math.nan)
            return GuaranteeResult(cls, False, None, None, None, model.pv0.copy(), model.pv0.copy(), threshold,
                                   math.nan, nan, t0, [], time.perf_counter() - t_start, [None] * model.F, True,
                                   exists=False, smallest_threshold=float(model.pv0.max()))
        cw = class_worst_case(model, threshold)
        hist: list = []
        if np.all(cw.pv <= threshold):
            # any error of the band passes: trace the class's own worst errors with real rays
            alphas = []
            for f in range(model.F):
                i, j = cw.pairs[f]
                s = model.field(f)
                b = model.Dy[s][i] - model.Dy[s][j]
                y = model.S * b / max(float(np.linalg.norm(b)), 1e-300)
                alphas.append(model.coefficients(y, np.zeros(1)))
            real = _real_pv(setup, err, model, alphas)
            return GuaranteeResult(cls, True, None, None, None, cw.pv, real, threshold, cw.cap_star, cw.pv, t0,
                                   hist, time.perf_counter() - t_start, alphas, True)
        target = threshold
        lp = PointwiseLP(model)
        starts = [list(x) for x in cw.starts]
        for rnd in range(4):
            lp.set_floor(constant_tolerance(model, target) * (1.0 - 1e-6))
            wp, cert, au, al = _search_threshold(model, lp, target, hist, progress)
            vals, ys, as_ = worst_errors(model, au, al, starts)
            for f in range(model.F):        # the certificate's own errors, where they reach further
                if cert.y[f] is not None and cert.reached[f] > vals[f]:
                    ys[f], as_[f] = cert.y[f], cert.a[f]
            alphas = [_admissible(model, model.coefficients(ys[f], as_[f]), au, al) if ys[f] is not None else None
                      for f in range(model.F)]
            real = _real_pv(setup, err, model, alphas)
            excess = float(np.nanmax(real - threshold))
            hist.append({"round": rnd, "target_waves": target, "threshold_p_waves": wp,
                         "worst_first_order_waves": float(cert.bound.max()),
                         "worst_real_waves": float(np.nanmax(real))})
            if excess <= REAL_RAY_TOL * threshold:
                break
            target = target - excess - 0.25 * REAL_RAY_TOL * threshold
        return GuaranteeResult(cls, False, au, al, wp, cert.bound, real, target, cw.cap_star, cw.pv, t0, hist,
                               time.perf_counter() - t_start, alphas, True)


def _admissible(model: FirstOrderModel, alpha: np.ndarray, au: np.ndarray, al: np.ndarray) -> np.ndarray:
    """``alpha`` scaled down (towards the nominal, which is inside) until it lies between the maps
    at every check point — ray hits and the whole grid. The inner problems see a subset of the
    grid, so the errors they find may leave the envelope between those points; scaled, they are
    admissible errors that the real-ray check may trace."""
    t = 1.0
    for Bq in (model.B, model.grid_B):
        e, u, l = Bq @ alpha, Bq @ au, Bq @ al
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(e > u, u / e, np.where(e < l, l / e, 1.0))
        t = min(t, float(np.min(np.clip(r, 0.0, 1.0))))
    return alpha * t


def _search_threshold(model, lp, target, hist, progress):
    """The largest threshold W′ ≥ ``target`` whose pointwise envelope is certified (:func:`certify`)
    to keep the band's worst case ≤ ``target``: W′ = target holds by construction (every ray's
    OPL stays in its window); then up by steps of 1.3 until one fails, then bisection (geometric)
    to 1 %, at most ``MAX_DECISIONS`` thresholds in all. Returns (W′, certificate, au, al)."""
    def ev(wp):
        # the pointwise envelope at W′, then the dual constraints of the pairs that fail added
        # and the programme solved again, until certified or CUT_ROUNDS rounds
        cuts_total = 0
        for rnd in range(CUT_ROUNDS + 1):
            try:
                au, al = lp.solve(wp)
            except AnalysisError:            # the cuts left no envelope at this W′
                lp.drop_cuts()
                lp.solve(wp)
                c = Certificate(False, np.full(model.F, math.inf), np.full(model.F, -math.inf), [None] * model.F,
                                [None] * model.F, 0)
                break
            cuts: list = []
            c = certify(model, au, al, target, cuts=cuts if rnd < CUT_ROUNDS else None)
            if c.ok or not cuts:
                break
            lp.add_cuts(cuts)
            cuts_total += len(cuts)
        hist.append({"threshold_p_waves": wp, "certified": bool(c.ok),
                     "worst_waves": float(c.bound.max()) if c.ok else None, "cuts": cuts_total,
                     "mean_width_um": float(model.grid_B.mean(axis=0) @ (au - al)) * 1e3, "solves": c.solves})
        if progress is not None:
            progress(wp, float(c.bound.max()) if c.ok else math.inf)
        return c, au, al

    # the LP keeps each window to its threshold within its own tolerance: start just inside
    first = target * (1.0 - 1e-6)
    c, au, al = ev(first)
    if not c.ok:
        raise AnalysisError("the pointwise envelope at the threshold itself was not certified (numerical "
                            "trouble in the envelope LP)")
    best = (first, c, au, al)
    lo_w, hi_w = first, None
    for _ in range(MAX_DECISIONS):
        if hi_w is None:
            wp = lo_w * 1.3
            if wp > MAX_W_PRIME:
                break
        else:
            if hi_w / lo_w - 1.0 <= W_PRIME_RTOL:
                break
            wp = math.sqrt(lo_w * hi_w)
        c, au, al = ev(wp)
        if c.ok:
            lo_w, best = wp, (wp, c, au, al)
        else:
            hi_w = wp
    return best
