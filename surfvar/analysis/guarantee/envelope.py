"""One guaranteed band, from its class to its maps (the orchestration; the method is written
down in docs/guaranteed-envelope.md).

A :class:`GuaranteeRun` holds what every band of one analysis shares: the check rays, each
analysed surface's :class:`~surfvar.api.ClassSpace` and basis at the check rays, the pointwise
LP (kept warm between bands) and the slope factors of the classes met so far. ``band(...)``:

1. bind the class on every surface; per check ray the class's bound of the local slope, and from
   it the margins (:mod:`.model`);
2. no envelope exists when the nominal with its margins exceeds W at a check field; the band is
   *unbounded* when the class alone cannot exceed W (:func:`.certify.class_alone`);
3. otherwise the shape: the pointwise envelope at W (:mod:`.lp`), its coefficients rounded to a
   fixed quantum (so the same inputs give the same bits on any machine);
4. the scale: the largest σ on the fixed grid ``2^(k/64)`` whose envelope ``σ·[l1, u1]`` is
   certified (:func:`.certify.certify`; σ < 1 when the mid fields or the rounding need it). The
   certificate is monotone in σ (a larger envelope holds more errors), so a bisection over k finds
   it; a band nested in a steeper one starts from the steeper band's σ (its certificate covers the
   nested class), so it is never narrower;
5. the worst errors: each field's top pairs, solved, as the real-ray search's starting points.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ...errors import AnalysisError
from .adversary import class_pair_error, search_field
from .certify import certify, class_alone, lsq_field, tighten
from .lp import PointwiseLP
from .model import Surface, build_model, nominal_room
from .rays import check_rays
from .space import footprint_space

__all__ = ["GuaranteeRun", "BandGuarantee", "SIGMA_STEPS", "QUANTUM_UM"]

SIGMA_STEPS = 64          # σ lives on the grid 2^(k / SIGMA_STEPS)
SIGMA_MAX_K = 6 * SIGMA_STEPS   # at most σ = 64
QUANTUM_UM = 1e-9         # envelope coefficients are rounded to this (µm)
LP_INSIDE = 1e-6          # the pointwise LP aims at W·(1 − this)
ENVELOPE_TERMS = 45       # envelope maps: the first 45 columns of the uniform basis (Zernike n ≤ 8) by default
CLASS_REPORT_BLOCKS = 40  # a bounded band's class-alone figure (report only): cluster pairs solved per field, then an upper bound
ADVERSARY_WINDOW = 0.05   # waves: fields whose certified bound is within this of W are searched with real rays
ADVERSARY_FIELDS = 4      # at most this many fields searched per band (the ones with the largest bounds)
REAL_RAY_ROUNDS = 3       # real-ray search rounds: an excess over W lowers the target by it and the band is found again


@dataclass
class BandGuarantee:
    """What one guaranteed band found (see the module docstring)."""

    classes: list                     # per surface: the BoundClass
    unbounded: bool
    exists: bool
    au: list | None                   # per surface: envelope coefficients (mm) on the uniform basis
    al: list | None
    sigma: float | None
    bound: np.ndarray                 # (F,) waves: first-order-plus-margins bound per check field
    class_worst: np.ndarray           # (F,) waves: the class alone
    pairs: list                       # (F,) top pairs [(bound, i, j)]
    primal: dict                      # {(i, j): ([(a_terms, a_uncapped) per surface], value)}
    t0: float                         # mm (before weights)
    margins_max: float                # waves: the largest margin (up + down) of any ray
    smallest_threshold: float | None = None
    history: list = field(default_factory=list)
    class_upper: np.ndarray | None = None     # (F,) waves: upper bound of the class alone where cut short
    worst: list = field(default_factory=list)  # adversary.WorstError per searched field
    target: float | None = None               # the W the certificate aimed at (W less any real-ray excess)
    real_excess: float = 0.0                  # waves: the real-ray worst above W left after the real-ray loop
    seconds: dict = field(default_factory=dict)


def _full_coef(s, a_terms, a_unc) -> np.ndarray:
    a = np.zeros(s.n)
    a[s.cls.terms] = a_terms
    if s.cls.uncapped.size:
        a[s.cls.uncapped] = a_unc
    return a


def _width(au, al, weights) -> float:
    """The smallest mean width relative to its surface's weight (column 0 is the uniform mean)."""
    return min((float(a[0]) - float(b[0])) / w for a, b, w in zip(au, al, weights))


class GuaranteeRun:
    """The shared part of one analysis (see the module docstring)."""

    def __init__(self, system, surfaces: list, fields, pupil, wavelength_um: float, basis_factory, terms: int,
                 footprints: list, alignment: str, labels=None, dense: bool = True, options=None,
                 envelope_terms: int | None = None):
        t = time.perf_counter()
        self.system = system
        self.alignment = alignment
        self.cr = check_rays(system, surfaces, fields, pupil, wavelength_um, dense=dense, labels=labels)
        self.seconds = {"check_rays": time.perf_counter() - t}
        t = time.perf_counter()
        self.spaces, self.grids, self.B = [], [], []
        for si, fp in enumerate(footprints):
            basis = basis_factory(int(terms))
            sp, grid = footprint_space(basis, fp, self.cr, si, alignment, options)
            self.spaces.append(sp)
            self.grids.append(grid)
            sr = self.cr.surfaces[si]
            self.B.append(sp.err.design(sr.x, sr.y, derivatives=False)[0])
        self.seconds["spaces"] = time.perf_counter() - t
        self._grad_cache: dict = {}
        self.lp = None
        self.weights = [1.0] * len(surfaces)
        self.envelope_terms = [min(int(envelope_terms or ENVELOPE_TERMS), sp.n) for sp in self.spaces]
        self.priority: list = []          # fields that failed a certificate lately (tried first)
        self.tilt_tight = False           # also the tilt-removed certificate when tightening the report's bounds

    # -- per-ray slope bounds of a class, with the gradient design computed once per run --------
    def _slope(self, si: int, cls) -> np.ndarray:
        sr = self.cr.surfaces[si]
        key = (si, cls.name, tuple(int(t) for t in cls.terms), repr(sorted(getattr(cls, "options", {}).items())))
        fixed = getattr(cls, "slope_bound_constant", None)
        if fixed is not None:
            return np.full(sr.x.size, float(fixed))
        L, radius = cls.ellipsoid()
        if math.isinf(radius):
            return np.full(sr.x.size, math.inf)
        fac = self._grad_cache.get(key)
        if fac is None:
            from ...api import spectral_norm_2xp

            fac = np.empty(sr.x.size)
            err = self.spaces[si].err
            for k in range(0, sr.x.size, 32768):
                _, Bx, By = err.design(sr.x[k:k + 32768], sr.y[k:k + 32768])
                fac[k:k + 32768] = spectral_norm_2xp(Bx[:, cls.terms] @ L, By[:, cls.terms] @ L)
            self._grad_cache[key] = fac
        return fac * radius

    def bind(self, registry_class, lo: float, hi: float, options=None) -> list:
        return [registry_class.bind(sp, lo, hi, options) for sp in self.spaces]

    def model(self, classes: list):
        surfs = []
        for si, (sp, cls) in enumerate(zip(self.spaces, classes)):
            sr = self.cr.surfaces[si]
            surfs.append(Surface(sr.k, sr.label, sp, self.grids[si], cls, self.B[si], sr.g, self._slope(si, cls),
                                 self.weights[si], self.envelope_terms[si]))
        return build_model(self.cr, surfs, self.alignment)

    # -- one band --------------------------------------------------------------------------------
    def band(self, classes: list, threshold: float, containing=None, progress=None) -> BandGuarantee:
        """The guaranteed envelope of one band (its classes bound per surface). ``containing``:
        the envelope ``(au, al)`` of a band whose class contains this one's (certified for a larger
        class, so for this one too): the wider of it and this band's own is the answer, so a band
        nested in a steeper one is never narrower.

        The real-ray loop: when the adversarial search finds an error inside the envelope whose
        real-ray PV exceeds W (the margins were not enough), the certificate's target is lowered
        by that excess (and a little more) and the band is found again, at most
        :data:`REAL_RAY_ROUNDS` times; ``target`` of the result is the W the certificate aimed at,
        ``real_excess`` what is left (> 0: the band is not trusted)."""
        target = float(threshold)
        for rnd in range(REAL_RAY_ROUNDS):
            r = self._band(classes, threshold, target, containing if rnd == 0 else None, progress)
            real = max((w.pv_waves for w in r.worst), default=-math.inf)
            r.real_excess = max(real - threshold, 0.0) if math.isfinite(real) else 0.0
            if r.real_excess <= 0.0 or not r.exists:
                return r
            target = target - r.real_excess - 1e-4 * threshold
        return r

    def _band(self, classes: list, threshold: float, target: float, containing, progress) -> BandGuarantee:
        """One pass of :meth:`band`: certified against ``target`` (≤ W), searched against W."""
        secs: dict = {}
        t = time.perf_counter()
        model = self.model(classes)
        secs["model"] = time.perf_counter() - t
        F = model.F
        margins_max = float(np.max(model.up + model.down) / model.lam)
        if np.any(model.pvm > target):
            return BandGuarantee(classes, False, False, None, None, None, model.pvm.copy(), np.full(F, math.nan), [],
                                 {}, math.nan, margins_max, float(model.pvm.max()), seconds=secs)
        t = time.perf_counter()
        _, _, quick = class_alone(model, target, exact=False)
        # per field an upper bound of the class alone (where the search was cut short, the bound of
        # the next cluster pair): -inf no pair above W; +inf an uncapped class; NaN not searched
        unbounded = bool(np.all(quick <= target))
        # the class's own worst case for the report: exact when the band is unbounded, else the best
        # pair found by a bounded search and an upper bound
        cw, cpairs, cw_up = class_alone(model, target, exact=True, max_blocks=400 if unbounded else CLASS_REPORT_BLOCKS)
        secs["class_alone"] = time.perf_counter() - t
        t0 = nominal_room(model, target)
        if unbounded:
            # the class's own worst pair errors of the fields nearest W, traced with real rays
            t = time.perf_counter()
            order = np.argsort(-np.nan_to_num(cw, nan=-np.inf), kind="stable")[:ADVERSARY_FIELDS]
            worst = [class_pair_error(model, int(f), *cpairs[int(f)]) for f in order if cpairs[int(f)]]
            secs["real_rays"] = time.perf_counter() - t
            return BandGuarantee(classes, True, True, None, None, None, cw.copy(), cw.copy(),
                                 [[(float(cw[f]), *cpairs[f])] if cpairs[f] else [] for f in range(F)], {}, t0,
                                 margins_max, seconds=secs, worst=worst, target=target)
        t = time.perf_counter()
        if self.lp is None:
            self.lp = PointwiseLP(model)
        floors = [t0 * w * (1.0 - 1e-6) for w in self.weights]
        # the programme's rows hold to HiGHS's tolerance and the coefficients are rounded below:
        # aim just inside W
        au1, al1, _ = self.lp.solve(model, target * (1.0 - LP_INSIDE), floors)
        au1 = [np.round(a * 1e3 / QUANTUM_UM) * QUANTUM_UM * 1e-3 for a in au1]
        al1 = [np.round(a * 1e3 / QUANTUM_UM) * QUANTUM_UM * 1e-3 for a in al1]
        secs["lp"] = time.perf_counter() - t
        t = time.perf_counter()
        hist = []
        failing: list = []           # pairs that failed by their inner problem (at a smaller σ: again at a larger)

        def cert(k):
            sigma = 2.0 ** (k / SIGMA_STEPS)
            c = certify(model, au1, al1, sigma, target, priority=self.priority, priority_pairs=failing)
            if not c.ok and c.failed_field is not None:
                self.priority = [c.failed_field] + [f for f in self.priority if f != c.failed_field][:7]
            if not c.ok and c.failed_pair is not None and c.failed_pair not in failing:
                failing.insert(0, c.failed_pair)
            hist.append({"sigma": sigma, "certified": bool(c.ok), "solves": c.solves, "why": c.reason,
                         "worst_waves": float(np.max(c.bound)) if c.ok else None})
            if progress is not None:
                progress(sigma, c.ok)
            return c.ok

        def bisect(k_lo, k_hi):
            while k_hi - k_lo > 1:
                mid = (k_lo + k_hi) // 2
                if cert(mid):
                    k_lo = mid
                else:
                    k_hi = mid
            return k_lo

        if cert(0):
            # upward: doubling steps from one grid step, then bisection on the integer grid
            k_lo, step = 0, 1
            while True:
                k = k_lo + step
                if k > SIGMA_MAX_K:
                    break
                if cert(k):
                    k_lo, step = k, step * 2
                else:
                    k_lo = bisect(k_lo, k)
                    break
        else:
            # downward (mid fields, rounding): doubling steps, then bisection
            k_hi, step = 0, 1
            while True:
                k = -step
                if k < -20 * SIGMA_STEPS:
                    raise AnalysisError("the pointwise envelope could not be certified at any scale (numerical "
                                        "trouble in the certificate)")
                if cert(k):
                    k_lo = bisect(k, k_hi)
                    break
                k_hi, step = k, step * 2
        sigma = 2.0 ** (k_lo / SIGMA_STEPS)
        if containing is not None and _width(containing[0], containing[1], self.weights) > \
                _width([sigma * a for a in au1], [sigma * a for a in al1], self.weights):
            au1, al1, sigma = list(containing[0]), list(containing[1]), 1.0
            hist.append({"containing_band": True})
        final = certify(model, au1, al1, sigma, target, want_primal=True)
        if not final.ok:
            raise AnalysisError(f"the envelope certified at σ = {sigma:.4g} failed its final check ({final.reason})")
        secs["certificate"] = time.perf_counter() - t
        au = [sigma * a for a in au1]
        al = [sigma * a for a in al1]
        t = time.perf_counter()
        worst = self.search(model, au, al, final, target)
        secs["real_rays"] = time.perf_counter() - t
        return BandGuarantee(classes, False, True, au, al, sigma, final.bound, cw, final.pairs, final.primal, t0,
                             margins_max, history=hist, seconds=secs, class_upper=cw_up, worst=worst,
                             target=target)

    def search(self, model, au, al, cert, threshold):
        """The adversarial real-ray search (:mod:`.adversary`) of the fields whose certified bound is
        within ADVERSARY_WINDOW of W, from their top pairs' errors."""
        order = np.argsort(-np.nan_to_num(cert.bound, nan=-np.inf), kind="stable")
        out = []
        for f in order[:ADVERSARY_FIELDS]:
            f = int(f)
            if not cert.bound[f] >= threshold - ADVERSARY_WINDOW:
                break
            b, pairs, primal = tighten(model, au, al, f)
            cert.primal.update(primal)
            if model.reference == "best-tilt" and self.tilt_tight:
                ok2, b2, pairs2, primal2 = lsq_field(model, au, al, 1.0, f, threshold, budget=4, tight=True)
                cert.primal.update(primal2)
                if ok2 and b2 < b:
                    b, pairs = b2, pairs2 + pairs
            cert.bound[f] = min(float(cert.bound[f]), b)
            cert.pairs[f] = pairs
            starts = []
            for (_, i, j) in cert.pairs[f][:2]:
                got = cert.primal.get((i, j))
                if got is None:
                    continue
                coefs, _ = got
                starts.append([_full_coef(s, at, au_) for s, (at, au_) in zip(model.surfaces, coefs)])
            if not starts:
                continue
            out.append(search_field(model, au, al, f, starts))
        return out
