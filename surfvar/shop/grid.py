"""A sag map on a regular grid in a surface's local frame, and its bicubic interpolant.

:class:`SurfaceMap` is the one grid model the shop formats share: the Grid Sag and CODE V INT
readers return it, their writers take it, :class:`surfvar.shapes.GridSagShape` traces it and
``surfvar check`` compares a measured one with a run's maps.

* ``x`` (nx,), ``y`` (ny,): grid coordinates in the surface's **local** frame (mm, increasing,
  evenly spaced); ``z`` (ny, nx): sag along local +z (mm), ``z[j, i]`` at ``(x[i], y[j])``, NaN
  where there is no data. Optional ``zx``, ``zy`` (dimensionless) and ``zxy`` (1/mm): the
  derivatives a Grid Sag file can carry.
* Interpolation is **bicubic Hermite** per cell, the scheme of OpticStudio's Grid Sag surface: in
  each cell the unique bicubic polynomial matching z, ∂z/∂x, ∂z/∂y and ∂²z/∂x∂y at its four
  corners (Numerical Recipes' ``bcuint``). With the file's derivatives it reproduces any function
  that is cubic in x and in y exactly; without them the derivatives are estimated by finite
  differences (:meth:`SurfaceMap.derivatives`), as OpticStudio does when a file's derivative
  columns are all zero. The interpolant is C¹, its gradient is analytic.
* Outside the grid, or in a cell with a corner without data, the value is NaN: a ray there misses
  the surface and is counted, never traced on a guessed sag.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..errors import InputError

__all__ = ["SurfaceMap", "sample_shape", "hermite_bicubic"]

#: relative tolerance on the spacing of a regular grid
SPACING_RTOL = 1e-9


def _axis(v, name: str) -> np.ndarray:
    a = np.array(v, dtype=float).reshape(-1)
    if a.size < 2:
        raise InputError(f"SurfaceMap: '{name}' needs at least 2 grid coordinates, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"SurfaceMap: '{name}' grid coordinates must be finite")
    a += 0.0
    d = np.diff(a)
    if not np.all(d > 0):
        raise InputError(f"SurfaceMap: '{name}' grid coordinates must increase")
    h = (a[-1] - a[0]) / (a.size - 1)
    if np.max(np.abs(d - h)) > SPACING_RTOL * max(abs(h), 1e-300) + 1e-12 * max(abs(a[0]), abs(a[-1])):
        raise InputError(f"SurfaceMap: '{name}' grid coordinates must be evenly spaced (spacing {d.min():g} "
                         f"to {d.max():g} mm)")
    a.setflags(write=False)
    return a


def _plane(v, shape, name: str, allow_nan: bool) -> np.ndarray:
    a = np.array(v, dtype=float)
    if a.shape != shape:
        raise InputError(f"SurfaceMap: '{name}' must have shape (ny, nx) = {shape}, got {a.shape}")
    bad = ~np.isfinite(a) if not allow_nan else np.isinf(a)
    if np.any(bad):
        raise InputError(f"SurfaceMap: '{name}' has {int(bad.sum())} non-finite values"
                         + ("" if allow_nan else " (only z may be NaN, where there is no data)"))
    a[np.isnan(a)] = np.nan            # one NaN bit pattern (YAML's .nan has the sign bit set)
    a += 0.0                           # and no negative zeros: equal maps hash equal
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class SurfaceMap:
    """A sag map on a regular grid (see the module docstring for the conventions).

    Attributes
    ----------
    x : ndarray, shape (nx,)
        Local x of the columns (mm), increasing, evenly spaced.
    y : ndarray, shape (ny,)
        Local y of the rows (mm), increasing, evenly spaced.
    z : ndarray, shape (ny, nx)
        Sag along local +z (mm); NaN where there is no data.
    zx, zy : ndarray, shape (ny, nx), or None
        ∂z/∂x, ∂z/∂y (dimensionless) at the nodes, when known (a Grid Sag file's columns);
        None: estimated by finite differences when needed.
    zxy : ndarray, shape (ny, nx), or None
        ∂²z/∂x∂y (1/mm) at the nodes, or None.
    meta : dict
        Free description (system, surface, band, sign, source file, ...); not part of equality.
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    zx: np.ndarray | None = None
    zy: np.ndarray | None = None
    zxy: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    _key: str = field(default="", init=False, repr=False)
    _derivs: tuple = field(default=(), init=False, repr=False)

    def __post_init__(self):
        x = _axis(self.x, "x")
        y = _axis(self.y, "y")
        shape = (y.size, x.size)
        z = _plane(self.z, shape, "z", allow_nan=True)
        given = [d is not None for d in (self.zx, self.zy, self.zxy)]
        if any(given) and not all(given):
            raise InputError("SurfaceMap: give all three derivatives zx, zy, zxy or none")
        set_ = object.__setattr__
        set_(self, "x", x)
        set_(self, "y", y)
        set_(self, "z", z)
        if all(given):
            for name in ("zx", "zy", "zxy"):
                a = _plane(getattr(self, name), shape, name, allow_nan=True)
                set_(self, name, a)
        set_(self, "meta", dict(self.meta or {}))
        h = hashlib.sha256()
        for a in (x, y, z, self.zx, self.zy, self.zxy):
            h.update(b"-" if a is None else np.ascontiguousarray(a).tobytes())
        set_(self, "_key", h.hexdigest())

    # -- identity -------------------------------------------------------------------------------
    def __eq__(self, other) -> bool:
        return isinstance(other, SurfaceMap) and self._key == other._key

    def __hash__(self) -> int:
        return hash(self._key)

    def __repr__(self) -> str:
        return (f"SurfaceMap({self.nx}x{self.ny}, x {self.x[0]:g}..{self.x[-1]:g} mm, "
                f"y {self.y[0]:g}..{self.y[-1]:g} mm, {int(self.valid.sum())} points with data"
                f"{', with derivatives' if self.has_derivatives else ''})")

    # -- geometry -------------------------------------------------------------------------------
    @property
    def nx(self) -> int:
        return int(self.x.size)

    @property
    def ny(self) -> int:
        return int(self.y.size)

    @property
    def dx(self) -> float:
        """Column spacing (mm)."""
        return float((self.x[-1] - self.x[0]) / (self.nx - 1))

    @property
    def dy(self) -> float:
        """Row spacing (mm)."""
        return float((self.y[-1] - self.y[0]) / (self.ny - 1))

    @property
    def centre(self) -> tuple[float, float]:
        """The grid's centre (mm, local frame): Grid Sag's ``xdec, ydec``."""
        return float(0.5 * (self.x[0] + self.x[-1])), float(0.5 * (self.y[0] + self.y[-1]))

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` of the nodes (mm)."""
        return float(self.x[0]), float(self.x[-1]), float(self.y[0]), float(self.y[-1])

    @property
    def valid(self) -> np.ndarray:
        """(ny, nx) bool: nodes with data."""
        return np.isfinite(self.z)

    @property
    def has_derivatives(self) -> bool:
        return self.zx is not None

    def meshgrid(self) -> tuple[np.ndarray, np.ndarray]:
        """``X, Y`` of shape (ny, nx)."""
        return np.meshgrid(self.x, self.y)

    # -- copies ---------------------------------------------------------------------------------
    def with_meta(self, **meta) -> "SurfaceMap":
        return SurfaceMap(self.x, self.y, self.z, self.zx, self.zy, self.zxy, {**self.meta, **meta})

    def without_derivatives(self) -> "SurfaceMap":
        return SurfaceMap(self.x, self.y, self.z, meta=self.meta)

    def scaled(self, factor: float) -> "SurfaceMap":
        """The map times ``factor`` (derivatives too)."""
        d = [None if a is None else a * factor for a in (self.zx, self.zy, self.zxy)]
        return SurfaceMap(self.x, self.y, self.z * factor, *d, meta=self.meta)

    def masked(self, keep) -> "SurfaceMap":
        """The map with the nodes where ``keep`` (ny, nx) is false set to no data."""
        keep = np.asarray(keep, bool)
        if keep.shape != self.z.shape:
            raise InputError(f"SurfaceMap.masked: mask shape {keep.shape} != {self.z.shape}")
        d = [None if a is None else np.where(keep, a, np.nan) for a in (self.zx, self.zy, self.zxy)]
        return SurfaceMap(self.x, self.y, np.where(keep, self.z, np.nan), *d, meta=self.meta)

    # -- derivatives ----------------------------------------------------------------------------
    def derivatives(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(zx, zy, zxy)`` at the nodes: the given ones, else finite-difference estimates.

        The estimate: central differences where both neighbours have data, else second-order
        one-sided differences, else first-order ones, else NaN; ``zxy`` is the y difference of
        the estimated ``zx``. (OpticStudio documents that it estimates missing derivatives by
        finite differences, not which; this is the natural choice, exact for quadratics.)
        """
        if self.zx is not None:
            return self.zx, self.zy, self.zxy
        if not self._derivs:
            zx = _difference(self.z, self.dx, axis=1)
            zy = _difference(self.z, self.dy, axis=0)
            zxy = _difference(zx, self.dy, axis=0)
            for a in (zx, zy, zxy):
                a.setflags(write=False)
            object.__setattr__(self, "_derivs", (zx, zy, zxy))
        return self._derivs

    def with_derivatives(self) -> "SurfaceMap":
        """The map with its (given or estimated) derivatives attached."""
        return SurfaceMap(self.x, self.y, self.z, *self.derivatives(), meta=self.meta)

    # -- evaluation -----------------------------------------------------------------------------
    def evaluate(self, x, y, gradient: bool = False):
        """The bicubic interpolant at points ``x, y`` (mm, broadcastable).

        Returns ``z`` (mm) or, with ``gradient``, ``(z, dz/dx, dz/dy)``; NaN outside the grid and
        in cells with a corner without data.
        """
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        zx, zy, zxy = self.derivatives()
        z, gx, gy = hermite_bicubic(self.x[0], self.dx, self.y[0], self.dy, self.z, zx, zy, zxy,
                                    x.ravel(), y.ravel(), gradient)
        if not gradient:
            return z.reshape(x.shape)
        return z.reshape(x.shape), gx.reshape(x.shape), gy.reshape(x.shape)

    def resample(self, x, y) -> "SurfaceMap":
        """The interpolant on another grid (with its analytic derivatives)."""
        X, Y = np.meshgrid(np.asarray(x, float), np.asarray(y, float))
        z, zx, zy = self.evaluate(X, Y, gradient=True)
        h = 1e-4 * min(self.dx, self.dy)
        _, zxp, _ = self.evaluate(X, Y + h, gradient=True)
        _, zxm, _ = self.evaluate(X, Y - h, gradient=True)
        zxy = (zxp - zxm) / (2 * h)
        d = [np.where(np.isfinite(z), a, np.nan) for a in (zx, zy, zxy)]
        return SurfaceMap(x, y, z, *d, meta=self.meta)

    # -- plain data -----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain lists (YAML-safe; NaN where there is no data)."""
        d: dict[str, Any] = {"x": [float(v) for v in self.x], "y": [float(v) for v in self.y],
                             "z": [[float(v) for v in row] for row in self.z]}
        if self.zx is not None:
            for name in ("zx", "zy", "zxy"):
                d[name] = [[float(v) for v in row] for row in getattr(self, name)]
        return d

    @classmethod
    def from_dict(cls, d, where: str = "") -> "SurfaceMap":
        pre = f"{where}: " if where else ""
        if not isinstance(d, dict):
            raise InputError(f"{pre}a grid must be a mapping with x, y, z, got {type(d).__name__}")
        unknown = sorted(set(d) - {"x", "y", "z", "zx", "zy", "zxy"})
        if unknown:
            raise InputError(f"{pre}grid: unknown key(s) {', '.join(map(repr, unknown))} (expected x, y, z, "
                             "zx, zy, zxy)")
        missing = [k for k in ("x", "y", "z") if k not in d]
        if missing:
            raise InputError(f"{pre}grid: missing {', '.join(missing)}")
        try:
            arrays = {k: np.array(_floats(v, k), dtype=float) for k, v in d.items()}
            return cls(**arrays)
        except (InputError, ValueError) as exc:
            raise InputError(f"{pre}grid: {exc}") from None


def _floats(v, name):
    """Nested lists of numbers (numeric strings, ``.nan`` allowed) -> nested lists of floats."""
    if isinstance(v, (list, tuple)):
        return [_floats(u, name) for u in v]
    if isinstance(v, bool) or v is None:
        raise InputError(f"'{name}' must hold numbers, got {v!r}")
    try:
        return float(v)
    except (TypeError, ValueError):
        raise InputError(f"'{name}' must hold numbers, got {v!r}") from None


def _difference(z: np.ndarray, h: float, axis: int) -> np.ndarray:
    """d z / d(axis) by finite differences, NaN-aware (see :meth:`SurfaceMap.derivatives`)."""
    a = np.moveaxis(np.asarray(z, float), axis, 0)
    n = a.shape[0]
    nan = np.full_like(a[:1], np.nan)
    p1 = np.concatenate([a[1:], nan])            # a[i+1]
    m1 = np.concatenate([nan, a[:-1]])           # a[i-1]
    p2 = np.concatenate([a[2:], nan, nan]) if n > 2 else np.full_like(a, np.nan)
    m2 = np.concatenate([nan, nan, a[:-2]]) if n > 2 else np.full_like(a, np.nan)
    with np.errstate(invalid="ignore"):
        cen = (p1 - m1) / (2 * h)
        fwd2 = (-3 * a + 4 * p1 - p2) / (2 * h)
        bwd2 = (3 * a - 4 * m1 + m2) / (2 * h)
        fwd1 = (p1 - a) / h
        bwd1 = (a - m1) / h
    out = cen
    for alt in (fwd2, bwd2, fwd1, bwd1):
        out = np.where(np.isfinite(out), out, alt)
    out = np.where(np.isfinite(a), out, np.nan)
    return np.moveaxis(out, 0, axis)


def hermite_bicubic(x0: float, hx: float, y0: float, hy: float, z, zx, zy, zxy, px: np.ndarray,
                    py: np.ndarray, gradient: bool):
    """Bicubic Hermite interpolation on a regular grid, vectorized over points.

    Parameters
    ----------
    x0, hx, y0, hy : float
        First node and spacing along x (columns) and y (rows), mm.
    z, zx, zy, zxy : ndarray, shape (ny, nx)
        Values and derivatives at the nodes.
    px, py : ndarray, shape (N,)
        Query points (mm).
    gradient : bool
        Also return dz/dx, dz/dy of the interpolant.

    Returns
    -------
    z, zx, zy : ndarray, shape (N,)
        Interpolated values (``zx, zy`` None without ``gradient``); NaN outside the nodes' hull and
        where a corner of the cell has no data.
    """
    ny, nx = z.shape
    fx = (px - x0) / hx
    fy = (py - y0) / hy
    eps = 1e-9
    inside = (fx >= -eps) & (fx <= nx - 1 + eps) & (fy >= -eps) & (fy <= ny - 1 + eps)
    with np.errstate(invalid="ignore"):
        i = np.clip(np.floor(np.where(inside, fx, 0.0)), 0, nx - 2).astype(np.intp)
        j = np.clip(np.floor(np.where(inside, fy, 0.0)), 0, ny - 2).astype(np.intp)
    t = np.where(inside, fx - i, 0.0)
    u = np.where(inside, fy - j, 0.0)
    k00 = j * nx + i
    corners = (k00, k00 + 1, k00 + nx, k00 + nx + 1)        # (i,j), (i+1,j), (i,j+1), (i+1,j+1)
    Zf, Xf, Yf, XYf = (np.ravel(a) for a in (z, zx, zy, zxy))
    # Hermite basis in t (x) and u (y): value at 0 / 1, slope at 0 / 1
    t2, u2 = t * t, u * u
    t3, u3 = t2 * t, u2 * u
    H = ((2 * t3 - 3 * t2 + 1, -2 * t3 + 3 * t2), (t3 - 2 * t2 + t, t3 - t2))
    K = ((2 * u3 - 3 * u2 + 1, -2 * u3 + 3 * u2), (u3 - 2 * u2 + u, u3 - u2))
    if gradient:
        dH = ((6 * t2 - 6 * t, -6 * t2 + 6 * t), (3 * t2 - 4 * t + 1, 3 * t2 - 2 * t))
        dK = ((6 * u2 - 6 * u, -6 * u2 + 6 * u), (3 * u2 - 4 * u + 1, 3 * u2 - 2 * u))
    out = np.zeros_like(t)
    gx = np.zeros_like(t) if gradient else None
    gy = np.zeros_like(t) if gradient else None
    for c, k in enumerate(corners):
        a, b = c & 1, c >> 1                       # corner offsets along x and y
        v, vx, vy, vxy = Zf[k], Xf[k] * hx, Yf[k] * hy, XYf[k] * (hx * hy)
        out += v * H[0][a] * K[0][b] + vx * H[1][a] * K[0][b] + vy * H[0][a] * K[1][b] + vxy * H[1][a] * K[1][b]
        if gradient:
            gx += v * dH[0][a] * K[0][b] + vx * dH[1][a] * K[0][b] + vy * dH[0][a] * K[1][b] \
                + vxy * dH[1][a] * K[1][b]
            gy += v * H[0][a] * dK[0][b] + vx * H[1][a] * dK[0][b] + vy * H[0][a] * dK[1][b] \
                + vxy * H[1][a] * dK[1][b]
    out[~inside] = np.nan
    if gradient:
        gx /= hx
        gy /= hy
        gx[~inside] = np.nan
        gy[~inside] = np.nan
    return out, gx, gy


def sample_shape(f: Callable | Any, x, y, meta: dict | None = None, cross_step: float | None = None) -> SurfaceMap:
    """A :class:`SurfaceMap` of a smooth sag on the grid ``x`` (nx,), ``y`` (ny,) with exact
    first derivatives (from ``f.sag_gradient(X, Y)``, or ``f(X, Y) -> (z, zx, zy)``) and the
    cross derivative ∂²z/∂x∂y by central differences of the analytic gradient (the mean of
    ∂(zx)/∂y and ∂(zy)/∂x, step ``cross_step``, default 1e-3 of the finer spacing).

    NaN values of the function stay NaN (no data); so do their derivatives.
    """
    fn = f.sag_gradient if hasattr(f, "sag_gradient") else f
    xa = np.asarray(x, float)
    ya = np.asarray(y, float)
    X, Y = np.meshgrid(xa, ya)
    z, zx, zy = (np.asarray(a, float) for a in fn(X, Y))
    h = cross_step if cross_step is not None else 1e-3 * min(np.diff(xa).min(), np.diff(ya).min())
    _, zxp, _ = fn(X, Y + h)
    _, zxm, _ = fn(X, Y - h)
    _, _, zyp = fn(X + h, Y)
    _, _, zym = fn(X - h, Y)
    zxy = 0.5 * ((np.asarray(zxp) - np.asarray(zxm)) + (np.asarray(zyp) - np.asarray(zym))) / (2 * h)
    ok = np.isfinite(z) & np.isfinite(zx) & np.isfinite(zy) & np.isfinite(zxy)
    z = np.where(ok, z, np.nan)
    d = [np.where(ok, a, np.nan) for a in (zx, zy, zxy)]
    return SurfaceMap(xa, ya, z, *d, meta=dict(meta or {}))
