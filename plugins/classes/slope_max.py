"""``slope-max``: the errors whose slope is at most S at every point — the form of an ISO 10110-5
style slope tolerance and of a deflectometry or profilometry acceptance.

The slope is the gradient ``|∇e|`` itself (sampling length ``L = 0``, the default), or, with
``--sampling-length L`` (mm), the difference quotient of e over L along x and along y
(``|e(x + L, y) − e(x, y)| ≤ S·L`` and the same in y), as a profilometer with that sampling
length reports it. It is stated over the convex hull of the beam footprint (the footprint itself
when convex, as for an unobscured beam), of the error after the alignment fit.

What the guaranteed envelope uses (all valid for every member, so the bounds stay bounds):

* the ellipsoid it implies — the RMS of the slope over the hull is at most the maximum — so every
  closed form of the SlopeRMS class applies (radius S for the gradient, √2·S for the two
  difference quotients);
* for ``L = 0``, the Lipschitz bound ``|e(p) − e(q)| ≤ S·|p − q|`` on the hull (a segment of a
  convex set stays in it): a gentle error cannot reach the upper map at one ray and the lower one
  at a close neighbour;
* the linear rows ``d·∇e(p) ≤ S`` (unit d, grid points p of the hull) or ``±Δ_L e(p)/L ≤ S``, as
  cutting planes of the inner problems (a polyhedral outer approximation of the class: its
  error only makes the bounds larger);
* the largest local slope: S (``L = 0``); for ``L > 0`` the ellipsoid's pointwise bound.
"""
from __future__ import annotations

import math

import numpy as np

from surfvar.api import ClassSpace, EllipsoidClass, InputError

from .common import error_columns, fit, removed

CUTS_PER_CALL = 24     # rows returned by one call of ``cuts`` (the most violated, spread over points)


class SlopeMax:
    """The ``slope-max`` class family (LO:HI in µrad; option ``sampling_length_mm``, default 0)."""

    name = "slope-max"
    unit = "urad"
    quantity = "max slope"

    def bind(self, space: ClassSpace, lo: float, hi: float, options=None) -> "SlopeMaxBand":
        return SlopeMaxBand(space, lo, hi, options)


def _inside_hull(hx, hy, px, py):
    """Points (px, py) inside the convex polygon hull (hx, hy) (counter-clockwise), with a tiny
    tolerance."""
    inside = np.ones(np.size(px), bool)
    n = hx.size
    for i in range(n):
        j = (i + 1) % n
        cross = (hx[j] - hx[i]) * (py - hy[i]) - (hy[j] - hy[i]) * (px - hx[i])
        inside &= cross >= -1e-9 * (abs(hx[j] - hx[i]) + abs(hy[j] - hy[i]) + 1.0)
    return inside


class SlopeMaxBand(EllipsoidClass):
    name = "slope-max"
    unit = "urad"
    quantity = "max slope"
    scale = 1e-6
    ellipsoid_exact = False

    def __init__(self, space: ClassSpace, lo: float, hi: float, options=None):
        options = dict(options or {})
        L = float(options.get("sampling_length_mm", 0.0) or 0.0)
        if not (L >= 0 and math.isfinite(L)):
            raise InputError(f"slope-max: the sampling length must be a finite length >= 0 mm, got {L!r}")
        options["sampling_length_mm"] = L
        self.sampling_length = L
        terms, uncapped = error_columns(space, needs_slope=True)
        xh, yh, Bh, Bxh, Byh = space.hull_points()
        if L == 0.0:
            self._Px, self._Py = Bxh[:, terms], Byh[:, terms]
            G = (self._Px.T @ self._Px + self._Py.T @ self._Py) / xh.size
            factor = 1.0
            self.lipschitz = float(hi) * 1e-6
        else:
            from scipy.spatial import ConvexHull

            pts = np.column_stack([xh, yh])
            hv = ConvexHull(pts).vertices
            hx, hy = pts[hv, 0], pts[hv, 1]
            rows = []
            for dx, dy in ((L, 0.0), (0.0, L)):
                ok = _inside_hull(hx, hy, xh + dx, yh + dy)
                if not ok.any():
                    raise InputError(f"slope-max: the sampling length {L:g} mm is longer than the footprint")
                Bs = space.err.design(xh[ok] + dx, yh[ok] + dy, derivatives=False)[0]
                rows.append((Bs[:, terms] - Bh[ok][:, terms]) / L)
            self._Px, self._Py = rows
            G = self._Px.T @ self._Px / self._Px.shape[0] + self._Py.T @ self._Py / self._Py.shape[0]
            factor = math.sqrt(2.0)        # each quotient ≤ S: their mean squares sum to ≤ 2 S²
            self.lipschitz = math.inf
        self._setup(space, lo, hi, terms, G, options, uncapped)
        self.radius *= factor
        self.radius_lo *= factor
        self._S = float(hi) * 1e-6

    # -- the class's own measure: the largest slope ---------------------------------------------
    def _slopes(self, A):
        """(T, P) slope magnitudes of coefficient rows A (T, q) at the hull points (L = 0) or the
        larger of the two quotients' magnitudes (L > 0)."""
        A = np.atleast_2d(np.asarray(A, float))
        if self.sampling_length == 0.0:
            return np.hypot(A @ self._Px.T, A @ self._Py.T)
        return np.maximum(np.max(np.abs(A @ self._Px.T), axis=1, keepdims=True),
                          np.max(np.abs(A @ self._Py.T), axis=1, keepdims=True))

    def measure_coefficients(self, a) -> float:
        return float(np.max(self._slopes(a))) / self.scale

    def value(self, x, y, e, w) -> float:
        return self.measure_coefficients(fit(self.space, x, y, e, w)[self.terms])

    def cuts(self, a):
        a = np.asarray(a, float)
        S = self._S
        if self.sampling_length == 0.0:
            gx, gy = self._Px @ a, self._Py @ a
            m = np.hypot(gx, gy)
            bad = np.flatnonzero(m > S * (1 + 1e-9))
            if bad.size == 0:
                return np.zeros((0, a.size)), np.zeros(0)
            bad = bad[np.argsort(-m[bad])[:CUTS_PER_CALL]]
            dx, dy = gx[bad] / m[bad], gy[bad] / m[bad]
            return dx[:, None] * self._Px[bad] + dy[:, None] * self._Py[bad], np.full(bad.size, S)
        out_A, out_b = [], []
        for P in (self._Px, self._Py):
            q = P @ a
            bad = np.flatnonzero(np.abs(q) > S * (1 + 1e-9))
            bad = bad[np.argsort(-np.abs(q[bad]))[:CUTS_PER_CALL // 2]]
            out_A.append(np.sign(q[bad])[:, None] * P[bad])
            out_b.append(np.full(bad.size, S))
        return np.vstack(out_A), np.concatenate(out_b)

    def slope_bound(self, x, y):
        if self.sampling_length == 0.0:
            return np.full(np.size(x), self._S)
        return super().slope_bound(x, y)

    def draw(self, xi, u):
        """ξ whitened by the ellipsoid (a SlopeRMS-normalized shape), scaled so that its largest
        slope is s ~ U[LO, HI]."""
        xi = np.asarray(xi, float)
        A = xi @ self.L.T
        m = np.max(self._slopes(A), axis=1)
        s = (self.lo + np.asarray(u, float) * (self.hi - self.lo)) * self.scale
        return A * (s / m)[:, None]

    def words(self) -> dict:
        hi = "∞" if math.isinf(self.hi) else f"{self.hi:g}"
        where = "over the footprint" if self.space.hull is None else "over the footprint's convex hull"
        how = ("|∇e| (the gradient)" if self.sampling_length == 0 else
               f"the difference quotient over {self.sampling_length:g} mm along x and along y")
        return {"summary": f"max slope ≤ {hi} µrad {where}, {removed(self.space)}",
                "definition": f"{how} at every point {where}, of the error after its least-squares alignment fit "
                              f"({removed(self.space)})",
                "drawing_note": (f"Slope ≤ {hi} µrad" + ("" if self.sampling_length == 0 else
                                 f" (sampling length {self.sampling_length:g} mm)") + f" {where}")}
