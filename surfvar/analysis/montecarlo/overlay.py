"""Overlay models: an error basis evaluated once at the nominal hits (values, slopes and the
directional second derivatives the fast trace needs), the envelope data of a band, the
traditional Zernike basis, and :class:`BatchedOverlay`, the exact per-trial overlay shape.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import AnalysisError, InputError
from .constants import TRADITIONAL_TERMS
from .context import RayContext
from .kernels import cholesky, dmm, dmv, inverse_transpose_lower, slope


@dataclass
class OverlayModel:
    """An ErrorSurface basis evaluated once at the nominal hits, for fast block traces.

    Attributes
    ----------
    err : ErrorSurface
        The template (basis, footprint, T; zero coefficients). A trial is a coefficient row α.
    stack : ndarray, shape (p, 5 N)
        Transposed ``[B0 | Bx0 | By0 | HBx | HBy]``: values (mm per mm of coefficient), slopes
        (1/mm... i.e. rad per mm of coefficient) and ``H_B·(l, m)`` along each ray at the nominal hits.
    B0 : ndarray, shape (N, p)
        Values at the footprint points (the nominal hits).
    G : ndarray, shape (p, p)
        Eq. 8 slope Gram matrix at the nominal hits (rad² per mm²).
    Q : ndarray, shape (p, p)
        Area mean of ``e²`` over the footprint grid: ``rms(α)² = αᵀ Q α`` (mm²).
    envelope : dict or None
        For an envelope model: ``U, L`` (p,), ``lo, hi`` (N,) at the footprint points, slope
        band ``s_lo, s_hi`` (rad) used, the whitening ``Wd`` (p, q) and diagnostics.
    """

    key: str
    err: object
    p: int
    stack: np.ndarray
    B0: np.ndarray
    G: np.ndarray
    Q: np.ndarray
    envelope: dict | None = None

    @property
    def N(self) -> int:
        return self.B0.shape[0]


def overlay_model(ctx: RayContext, err, key: str) -> OverlayModel:
    """The ErrorSurface ``err``'s basis evaluated at the nominal hits and the footprint grid."""
    from ..engine import slope_gram

    B, Bx, By, G = slope_gram(err, ctx.x0, ctx.y0)       # G: Eq. 8 at the nominal hits, as the analysis
    N, p = B.shape
    stack = np.empty((p, 5 * N))                           # [B0 | Bx0 | By0 | HBx | HBy], transposed
    for i, X in enumerate((B, Bx, By)):
        stack[:, i * N:(i + 1) * N] = X.T
    del Bx, By
    # H_B·(l, m): the central difference of the raw basis gradients along each ray's lateral
    # direction, mixed by T once (the values at the shifted points are not needed)
    h = ctx.fd_step
    fp = err.footprint
    up, vp = fp.normalize(ctx.x0 + h * ctx.ux, ctx.y0 + h * ctx.uy)
    um, vm = fp.normalize(ctx.x0 - h * ctx.ux, ctx.y0 - h * ctx.uy)
    _, Bup, Bvp = err.basis.evaluate(up, vp, derivatives=True)
    _, Bum, Bvm = err.basis.evaluate(um, vm, derivatives=True)
    lat = ctx.lat[:, None] / (2 * h * fp.radius)
    for i, (dp, dm) in enumerate(((Bup, Bum), (Bvp, Bvm)), start=3):
        D = (np.asarray(dp) - np.asarray(dm)) * lat
        stack[:, i * N:(i + 1) * N] = (D if err.T is None else D @ err.T).T
    del Bup, Bvp, Bum, Bvm
    Bg = err.design(ctx.grid_x, ctx.grid_y, derivatives=False)[0]
    Q = (Bg.T @ Bg) / max(Bg.shape[0], 1)
    return OverlayModel(key, err, p, stack, np.ascontiguousarray(B), G, 0.5 * (Q + Q.T))


def envelope_model(ctx: RayContext, upper: dict, lower: dict, band, key: str | None = None) -> OverlayModel:
    """The overlay model and sampler data of one band.

    Parameters
    ----------
    ctx : RayContext
    upper, lower : dict
        ``ErrorSurface.to_dict()`` of the band's sides (``bands/<key>.yaml: error_surface``).
    band : Band
        Its ``slope_bounds_rad`` give the Eq. 8 band (a frequency band has none).
    """
    from ...api import ErrorSurface

    eu = ErrorSurface.from_dict(upper)
    el = ErrorSurface.from_dict(lower)
    if eu.n_coefficients != el.n_coefficients or (eu.T is None) != (el.T is None) or \
            (eu.T is not None and not np.array_equal(eu.T, el.T)) or eu.basis.name != el.basis.name:
        raise AnalysisError(f"band {band.label}: the upper and lower surfaces use different bases; "
                            "the run directory is inconsistent (re-run the analysis)")
    err = eu.with_coefficients(np.zeros(eu.n_coefficients))
    model = overlay_model(ctx, err, key or band.key)
    U = np.array(eu.coefficients, float)
    L = np.array(el.coefficients, float)
    eU, eL = dmv(model.B0, U), dmv(model.B0, L)
    lo, hi = np.minimum(eU, eL), np.maximum(eU, eL)
    sU, sL = slope(model.G, np.stack([U, L]))
    b_lo, b_hi = band.slope_bounds_rad
    s_lo = min(b_lo, float(sU), float(sL))
    s_hi = max(b_hi, float(sU), float(sL))
    # whitening of the terms over the footprint points, RMS(B0 W g) = |g|: the identity for the
    # analysis' orthonormalized terms, else W = L⁻ᵀ with M = L Lᵀ
    M = (model.B0.T @ model.B0) / model.N
    M = 0.5 * (M + M.T)
    if float(np.max(np.abs(M - np.eye(model.p)))) <= 1e-9:
        Wd = np.eye(model.p)
    else:
        Wd = inverse_transpose_lower(cholesky(M))
    # slope-free terms (a zero row of G: piston, for the Zernike bases), unit RMS over the points;
    # moves along them keep S. A slope-free combination of several terms is not looked for.
    gd = np.diag(model.G)
    null = np.flatnonzero(gd <= 1e-24 * max(float(gd.max()), 1e-300))
    Vnull = np.zeros((model.p, null.size))
    Vnull[null, np.arange(null.size)] = 1.0 / np.sqrt(np.maximum(np.diag(M)[null], 1e-300))
    half = 0.5 * (hi - lo)
    model.envelope = {
        "U": U, "L": L, "lo": lo, "hi": hi, "s_lo": s_lo, "s_hi": s_hi, "Wd": np.ascontiguousarray(Wd),
        "Vnull": np.ascontiguousarray(Vnull),
        "band_slope_rad": (b_lo, b_hi), "slope_upper_rad": float(sU), "slope_lower_rad": float(sL),
        "widened": bool(s_lo < b_lo or s_hi > b_hi),
        "half_width_um": {"min": float(half.min() * 1e3), "median": float(np.median(half) * 1e3),
                          "max": float(half.max() * 1e3)},
        "crossing_share": float(np.mean(eU < eL)),
    }
    return model


def traditional_model(ctx: RayContext, terms: tuple[int, int] = TRADITIONAL_TERMS) -> OverlayModel:
    """Standard (Noll) Zernike terms ``terms[0]..terms[1]`` on the analysis footprint, raw (T = None)."""
    from ... import registry
    from ...api import ErrorSurface

    j0, j1 = int(terms[0]), int(terms[1])
    if not 1 <= j0 <= j1:
        raise InputError(f"traditional terms {terms}: need 1 <= first <= last Noll index")
    basis = registry.get_basis("zernike")(j1 - j0 + 1, start=j0)
    err = ErrorSurface(basis, ctx.footprint, None)
    return overlay_model(ctx, err, f"traditional_Z{j0}-Z{j1}")


class BatchedOverlay:
    """An error overlay with one coefficient row per trial: ``e(x, y) = Σ_i b_i(x, y) A[trial, i]``.

    It has the shape-part interface of :class:`~surfvar.api.ErrorSurface` (``sag``, ``gradient``,
    ``sag_gradient``, ``base_curvature = 0``, ``base_conic = 0``, ``is_base_conic_exact = False``)
    and is added to a nominal shape with ``SumShape(base, (overlay,))``. Each call evaluates the
    basis once for all points and takes a row-wise product with the points' coefficient rows.

    Parameters
    ----------
    template : ErrorSurface
        Basis, footprint and mixing matrix T (its coefficients are ignored).
    coefficients : ndarray, shape (B, p)
        One coefficient row per trial (mm), in the template's coefficient space.
    rows : ndarray of int, shape (M,)
        The trial of every ray of the stacked ray set.

    Notes
    -----
    A call with M points uses ``rows``; a call with fewer points (a Newton loop that iterates
    only its unconverged rays) needs ``active_rows`` set to the rows of those points first;
    anything else raises :class:`AnalysisError` rather than mixing up trials.
    """

    base_curvature = 0.0
    base_conic = 0.0
    is_base_conic_exact = False

    def __init__(self, template, coefficients, rows):
        self.basis = template.basis
        self.footprint = template.footprint
        A = np.atleast_2d(np.asarray(coefficients, float))
        self.raw = A if template.T is None else dmm(A, np.ascontiguousarray(template.T.T))
        self.rows = np.asarray(rows, np.intp)
        self.active_rows: np.ndarray | None = None

    def _rows_for(self, n: int) -> np.ndarray:
        if self.active_rows is not None:
            if self.active_rows.size != n:
                raise AnalysisError(f"BatchedOverlay: {n} points but {self.active_rows.size} active rows")
            return self.active_rows
        if n != self.rows.size:
            raise AnalysisError(f"BatchedOverlay: called with {n} points, expected {self.rows.size} "
                                "(set active_rows for a subset)")
        return self.rows

    def sag_gradient(self, x, y):
        """``(e, de/dx, de/dy)`` (mm, rad, rad) at the points, each of their shape."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        shape = x.shape
        u, v = self.footprint.normalize(x.ravel(), y.ravel())
        C = self.raw[self._rows_for(u.size)]
        Bv, Bu, Bw = self.basis.evaluate(u, v, derivatives=True)
        s = 1.0 / self.footprint.radius
        z = np.add.reduce(np.asarray(Bv) * C, axis=1)
        zu = np.add.reduce(np.asarray(Bu) * C, axis=1) * s
        zv = np.add.reduce(np.asarray(Bw) * C, axis=1) * s
        return z.reshape(shape), zu.reshape(shape), zv.reshape(shape)

    def sag(self, x, y):
        """``e`` (mm) at the points."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        u, v = self.footprint.normalize(x.ravel(), y.ravel())
        C = self.raw[self._rows_for(u.size)]
        Bv = self.basis.evaluate(u, v, derivatives=False)[0]
        return np.add.reduce(np.asarray(Bv) * C, axis=1).reshape(x.shape)

    def gradient(self, x, y):
        _, ex, ey = self.sag_gradient(x, y)
        return ex, ey
