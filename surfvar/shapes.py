"""Surface shapes: sag and analytic gradient, vectorized over points.

Every shape is a frozen, hashable dataclass in the surface's local frame: ``z = sag(x, y)`` along
local +z (positive toward +z), all lengths in mm. Shapes know only geometry.

Common base conic (docs/formats-zemax.md)::

    zc(r) = c r^2 / (1 + sqrt(1 - (1 + k) c^2 r^2)),   r^2 = x^2 + y^2
    dzc/dx = c x / sqrt(1 - (1 + k) c^2 r^2)           (same for y)

Outside the conic's domain (``1 - (1+k) c^2 r^2 < 0``) sag and gradient are NaN; the tracer marks
such rays as missed. Nothing in ``sag``/``gradient``/``sag_gradient`` raises for array input, and
numpy floating-point warnings are suppressed there.

Kinds (the YAML ``kind`` string, keys, defaults):

==================  ===========================================================================
``plane``           no parameters
``sphere``          ``curvature``
``conic``           ``curvature``, ``conic`` [0]
``even_asphere``    ``curvature``, ``conic`` [0], ``coefficients`` [[]]: alpha_i on r^(2i), i = 1..
                    (Zemax EVENASPH: the first coefficient is the r^2 term)
``odd_asphere``     ``curvature``, ``conic`` [0], ``coefficients`` [[]]: beta_i on r^i, i = 1..
                    (Zemax ODDASPHE)
``xy_polynomial``   ``curvature``, ``conic`` [0], ``norm_radius`` [1], ``coefficients`` [[]]: A_t on
                    (x/Rn)^m (y/Rn)^n, Zemax XPOLYNOM order t = d(d+1)/2 + n, d = m + n (any degree)
``zernike_sag``     ``curvature``, ``conic`` [0], ``asphere`` [[]] (alpha_i on r^(2i), r in mm),
                    ``norm_radius``, ``coefficients`` [[]] (mm), ``ordering`` ["standard"|"fringe"],
                    ``decenter`` [[0, 0]] (mm), ``extrapolate`` [true]
``toroidal``        ``curvature`` (y profile), ``conic`` [0], ``radius_of_rotation`` [0 = infinite],
                    ``coefficients`` [[]]: alpha_i on y^(2i) (Zemax TOROIDAL)
``sum``             ``base`` (a shape dict), ``parts`` [[]] (shape dicts): sag = base + sum(parts)
``paraxial``        ``focal_length`` (mm, non-zero), ``opd_mode`` [1]: an ideal thin lens on the plane
                    z = 0 (Zemax PARAXIAL); the tracer bends rays by it, the shape is a plane
``grid_sag``        ``base`` (a shape dict), ``grid`` ({x, y, z [, zx, zy, zxy]}: a
                    :class:`surfvar.shop.grid.SurfaceMap`): sag = base + bicubic interpolant of the
                    grid (Zemax GRID_SAG, CODE V INT deformation); NaN off the grid
==================  ===========================================================================

Numbers in dicts may be ints, floats or numeric strings (PyYAML reads ``1e-3`` without a dot as
a string); they must be finite.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from . import zernike as _zk
from .errors import InputError
from .shop.grid import SurfaceMap

__all__ = [
    "Shape", "Plane", "Sphere", "Conic", "EvenAsphere", "OddAsphere", "XYPolynomial",
    "ZernikeSag", "Toroidal", "SumShape", "ParaxialLens", "GridSagShape", "PARAXIAL_OPD_MODES", "SHAPE_KINDS",
    "shape_from_dict", "xy_index", "xy_exponents",
]

_REQUIRED = object()
_CHUNK = 16384          # points per block in the polynomial evaluations (cache-sized temporaries)


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------

def _xy(x, y) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape:
        x, y = np.broadcast_arrays(x, y)
    return x, y


def _conic(x, y, s, c: float, k: float, grad: bool):
    """Base conic sag (and gradient) at points with ``s = x^2 + y^2``; new arrays."""
    if c == 0.0:
        z = np.zeros_like(s)
        return (z, np.zeros_like(s), np.zeros_like(s)) if grad else (z, None, None)
    q = s * (-(1.0 + k) * c * c)
    q += 1.0
    np.sqrt(q, out=q)                 # NaN outside the domain
    z = q + 1.0
    np.divide(s, z, out=z)
    z *= c
    if not grad:
        return z, None, None
    g = np.divide(c, q, out=q)       # c / sqrt(...)
    zx = g * x
    np.multiply(g, y, out=g)
    return z, zx, g


def _poly_s(s: np.ndarray, coeffs: tuple[float, ...], grad: bool):
    """``P(s) = sum_i coeffs[i-1] s^i`` (i >= 1) and ``dP/ds`` by Horner; new arrays."""
    nc = len(coeffs)
    p = np.full_like(s, coeffs[-1])
    dp = np.zeros_like(s) if grad else None
    for i in range(nc - 2, -1, -1):
        if grad:
            dp *= s
            dp += p
        p *= s
        p += coeffs[i]
    # now p = T(s) = sum coeffs[i] s^i (i from 0), dp = T'(s); P = s T, P' = T + s T'
    if grad:
        dp *= s
        dp += p
    p *= s
    return p, dp


def _last_nonzero(coeffs: tuple[float, ...]) -> int:
    """Length of ``coeffs`` without trailing zeros."""
    n = len(coeffs)
    while n and coeffs[n - 1] == 0.0:
        n -= 1
    return n


def _horner_columns(C: np.ndarray) -> tuple[tuple[float, ...], ...]:
    """Coefficients ``C[i, j]`` of ``u^i v^j`` as the columns used by :func:`_horner2d`:
    ``cols[j] = (C[0, j], ..., C[I_j, j])`` without trailing zeros, for ``j = 0..J`` (the last
    column non-empty; ``()`` when C is all zero)."""
    C = np.asarray(C, dtype=float)
    cols = [tuple(float(c) for c in C[:_last_nonzero(tuple(C[:, j])), j]) for j in range(C.shape[1])]
    while cols and not cols[-1]:
        cols.pop()
    return tuple(cols)


def _horner2d(cols: tuple[tuple[float, ...], ...], u: np.ndarray, v: np.ndarray, grad: bool):
    """``p(u, v) = sum_j v^j r_j(u)``, ``r_j(u) = sum_i cols[j][i] u^i``, and its gradient.

    Nested Horner: Horner in ``u`` for every column ``r_j`` (with ``r_j'`` by the derivative
    recurrence), then Horner in ``v`` over the columns; only elementwise ufuncs on arrays of the
    size of ``u`` (no BLAS, no power tables).

    Parameters
    ----------
    cols : tuple of tuple of float
        From :func:`_horner_columns`.
    u, v : ndarray, shape (N,)
        Points (dimensionless).
    grad : bool
        Also return ``dp/du`` and ``dp/dv``.

    Returns
    -------
    p, pu, pv : ndarray, shape (N,)
        New arrays; ``pu, pv`` are None when ``grad`` is false.
    """
    p = np.zeros_like(u)
    pu = np.zeros_like(u) if grad else None
    pv = np.zeros_like(u) if grad else None
    r = np.empty_like(u)
    dr = np.empty_like(u) if grad else None
    started = False
    for j in range(len(cols) - 1, -1, -1):
        if started:
            # p <- p v + r_j, pv <- pv v + p (d/dv of p v), pu <- pu v + r_j'
            if grad:
                pv *= v
                pv += p
                pu *= v
            p *= v
        col = cols[j]
        top = len(col) - 1
        if top < 0:
            continue
        started = True
        if top == 0:
            p += col[0]
            continue
        np.multiply(u, col[top], out=r)          # r = c_I u + c_(I-1), r' = c_I
        r += col[top - 1]
        if grad:
            dr.fill(col[top])
        for i in range(top - 2, -1, -1):
            if grad:
                dr *= u
                dr += r
            r *= u
            r += col[i]
        p += r
        if grad:
            pu += dr
    return p, pu, pv


def _horner_blocks(cols, u: np.ndarray, v: np.ndarray, grad: bool):
    """:func:`_horner2d` on flat ``u, v`` of any length, in blocks of ``_CHUNK`` points so that
    the temporaries stay in cache; returns new arrays ``(p, pu, pv)`` of shape (N,)."""
    npts = u.size
    if npts <= _CHUNK:
        return _horner2d(cols, u, v, grad)
    p = np.empty(npts)
    pu = np.empty(npts) if grad else None
    pv = np.empty(npts) if grad else None
    for i0 in range(0, npts, _CHUNK):
        sl = slice(i0, min(npts, i0 + _CHUNK))
        a, au, av = _horner2d(cols, u[sl], v[sl], grad)
        p[sl] = a
        if grad:
            pu[sl] = au
            pv[sl] = av
    return p, pu, pv


def _zernike_monomials(coefficients: tuple[float, ...], ordering: str) -> np.ndarray:
    """``C[i, j]``: coefficient of ``u^i v^j`` in ``sum_t A_t Z_t(u, v)`` (Zemax "standard" = Noll
    order, RMS-normalized; "fringe" = unnormalized), shape ``(n_max + 1, n_max + 1)``.

    Each term is expanded exactly in integers, ``Z = N R_n^|m|(rho) {cos, sin}(|m| phi)`` with
    ``R_n^|m| = sum_k (-1)^k (n-k)! / (k! ((n+|m|)/2-k)! ((n-|m|)/2-k)!) rho^(n-2k)``,
    ``rho^(n-2k-|m|) = (u² + v²)^e`` (binomial) and ``rho^|m| {cos, sin} = {Re, Im} (u + i v)^|m|``;
    only the final scaling by ``A_t N`` and the sum over terms round.
    """
    to_nm = _zk.noll_to_nm if ordering == "standard" else _zk.fringe_to_nm
    terms = [(to_nm(t), a) for t, a in enumerate(coefficients, start=1) if a != 0.0]
    nmax = max((nm[0] for nm, _ in terms), default=0)
    C = np.zeros((nmax + 1, nmax + 1))
    for (n, m), a in terms:
        am = abs(m)
        # harmonic Re/Im (u + i v)^|m| = sum_p binom(|m|, p) u^(|m|-p) (i v)^p
        harm = {}
        for q in range(am + 1):
            if (q % 2 == 0) != (m >= 0):
                continue                 # cos takes the even powers of i v, sin the odd ones
            sign = -1 if (q // 2) % 2 else 1
            harm[(am - q, q)] = sign * math.comb(am, q)
        # radial part in s = u² + v²: R = rho^|m| sum_k c_k s^(h-k), h = (n - |m|)/2
        h = (n - am) // 2
        rad = {}
        for k in range(h + 1):
            ck = (-1) ** k * math.factorial(n - k) // (
                math.factorial(k) * math.factorial((n + am) // 2 - k) * math.factorial(h - k))
            e = h - k
            for r in range(e + 1):
                key = (2 * r, 2 * (e - r))
                rad[key] = rad.get(key, 0) + ck * math.comb(e, r)
        scale = a * (_zk.normalization(n, m) if ordering == "standard" else 1.0)
        prod: dict = {}
        for (i1, j1), c1 in rad.items():
            for (i2, j2), c2 in harm.items():
                prod[(i1 + i2, j1 + j2)] = prod.get((i1 + i2, j1 + j2), 0) + c1 * c2
        for (i, j), c in prod.items():
            if c:
                C[i, j] += scale * c
    return C


def xy_index(m: int, n: int) -> int:
    """Zemax XPOLYNOM / CODE V XYP (minus one) term index of ``x^m y^n``: ``t = d(d+1)/2 + n``, d = m+n.

    ``x -> 1, y -> 2, x^2 -> 3, xy -> 4, y^2 -> 5, x^3 -> 6, ..., x^2 y^2 -> 12, x y^3 -> 13``.
    ``(0, 0) -> 0`` is the constant term (which XPOLYNOM itself does not have).
    """
    if m < 0 or n < 0:
        raise InputError(f"xy_index: exponents must be >= 0, got ({m}, {n})")
    d = m + n
    return d * (d + 1) // 2 + n


def xy_exponents(t: int) -> tuple[int, int]:
    """Inverse of :func:`xy_index`: term index ``t >= 0`` -> exponents ``(m, n)`` of ``x^m y^n``."""
    if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or t < 0:
        raise InputError(f"xy_exponents: term index must be an integer >= 0, got {t!r}")
    t = int(t)
    d = (math.isqrt(8 * t + 1) - 1) // 2
    n = t - d * (d + 1) // 2
    return d - n, n


# ----------------------------------------------------------------------------------------------
# value checking for constructors and from_dict
# ----------------------------------------------------------------------------------------------

def _num(value, name: str) -> float:
    if isinstance(value, bool) or value is None:
        raise InputError(f"'{name}' must be a number, got {value!r}")
    if isinstance(value, numbers.Real):
        f = float(value)
    elif isinstance(value, str):
        try:
            f = float(value)
        except ValueError:
            raise InputError(f"'{name}' must be a number, got {value!r}") from None
    else:
        raise InputError(f"'{name}' must be a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(f):
        raise InputError(f"'{name}' must be finite, got {value!r}")
    return f


def _nums(value, name: str) -> tuple[float, ...]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
        raise InputError(f"'{name}' must be a list of numbers, got {value!r}")
    return tuple(_num(v, f"{name}[{i}]") for i, v in enumerate(value))


def _flag(value, name: str) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise InputError(f"'{name}' must be true or false, got {value!r}")


def _pos(value: float, name: str) -> float:
    if not value > 0.0:
        raise InputError(f"'{name}' must be > 0, got {value!r}")
    return value


# ----------------------------------------------------------------------------------------------
# base class
# ----------------------------------------------------------------------------------------------

class Shape:
    """Abstract surface shape (sag along local +z, mm). Subclasses are frozen dataclasses.

    Subclasses implement ``_eval(x, y, grad)`` on float arrays of one common shape, returning
    ``(z, zx, zy)`` (the gradients ``None`` when ``grad`` is false), and list their parameters in
    ``_FIELDS`` as ``(name, type, default)`` with type one of ``"float"``, ``"floats"``,
    ``"bool"``, ``"pair"``, ``"ordering"``, ``"shape"``, ``"shapes"``.
    """

    kind: ClassVar[str] = ""
    _FIELDS: ClassVar[tuple] = ()

    # -- evaluation ---------------------------------------------------------------------------
    def sag(self, x, y) -> np.ndarray:
        """Sag ``z(x, y)`` (mm) at points ``x, y`` (mm, broadcastable arrays); shape = broadcast shape."""
        x, y = _xy(x, y)
        if x.ndim == 0:                 # numpy scalars break in-place ops; evaluate as 1 point
            return self.sag(x.reshape(1), y.reshape(1)).reshape(())
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return self._eval(x, y, False)[0]

    def gradient(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """``(dz/dx, dz/dy)`` (dimensionless) at points ``x, y`` (mm)."""
        _, zx, zy = self.sag_gradient(x, y)
        return zx, zy

    def sag_gradient(self, x, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fused ``(z, dz/dx, dz/dy)`` at points ``x, y`` (mm); each of the broadcast shape."""
        x, y = _xy(x, y)
        if x.ndim == 0:
            z, zx, zy = self.sag_gradient(x.reshape(1), y.reshape(1))
            return z.reshape(()), zx.reshape(()), zy.reshape(())
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return self._eval(x, y, True)

    def _eval(self, x: np.ndarray, y: np.ndarray, grad: bool):  # pragma: no cover - abstract
        raise NotImplementedError

    # -- base conic ---------------------------------------------------------------------------
    @property
    def base_curvature(self) -> float:
        """Curvature c (1/mm) of the base conic (start of the tracer's Newton iteration)."""
        return float(getattr(self, "curvature", 0.0))

    @property
    def base_conic(self) -> float:
        """Conic constant k of the base conic."""
        return float(getattr(self, "conic", 0.0))

    @property
    def is_base_conic_exact(self) -> bool:
        """True when the sag equals the base conic exactly (the tracer may skip Newton)."""
        return False

    # -- serialization ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """``{"kind": ..., params...}`` with plain Python floats/lists/bools/strings only."""
        out: dict[str, Any] = {"kind": self.kind}
        for name, typ, _ in self._FIELDS:
            val = getattr(self, name)
            if typ == "float":
                out[name] = float(val)
            elif typ in ("floats", "pair"):
                out[name] = [float(v) for v in val]
            elif typ == "bool":
                out[name] = bool(val)
            elif typ == "ordering":
                out[name] = str(val)
            elif typ == "shape":
                out[name] = val.to_dict()
            elif typ == "shapes":
                out[name] = [p.to_dict() for p in val]
            else:  # pragma: no cover
                raise AssertionError(typ)
        return out

    @classmethod
    def _from_params(cls, d: dict, where: str) -> "Shape":
        known = {name for name, _, _ in cls._FIELDS}
        unknown = sorted(str(k) for k in d if k != "kind" and k not in known)
        if unknown:
            exp = ", ".join(sorted(known)) or "none"
            raise InputError(f"{_pre(where)}{cls.kind} shape: unknown key(s) {', '.join(map(repr, unknown))}"
                             f" (expected: {exp})")
        kwargs = {}
        for name, typ, default in cls._FIELDS:
            if name not in d:
                if default is _REQUIRED:
                    raise InputError(f"{_pre(where)}{cls.kind} shape: missing required key '{name}'")
                continue
            val = d[name]
            try:
                if typ == "float":
                    kwargs[name] = _num(val, name)
                elif typ == "floats":
                    kwargs[name] = _nums(val, name)
                elif typ == "pair":
                    pair = _nums(val, name)
                    if len(pair) != 2:
                        raise InputError(f"'{name}' must be a list of two numbers [x, y], got {val!r}")
                    kwargs[name] = pair
                elif typ == "bool":
                    kwargs[name] = _flag(val, name)
                elif typ == "ordering":
                    kwargs[name] = val
                elif typ == "shape":
                    kwargs[name] = shape_from_dict(val, _join(where, name))
                elif typ == "shapes":
                    if not isinstance(val, (list, tuple)):
                        raise InputError(f"'{name}' must be a list of shapes, got {val!r}")
                    kwargs[name] = tuple(shape_from_dict(p, _join(where, f"{name}[{i}]"))
                                         for i, p in enumerate(val))
            except InputError as e:
                if typ in ("shape", "shapes") and where and str(e).startswith(where):
                    raise
                raise InputError(f"{_pre(where)}{cls.kind} shape: {e}") from None
        try:
            return cls(**kwargs)
        except InputError as e:
            raise InputError(f"{_pre(where)}{cls.kind} shape: {e}") from None


def _pre(where: str) -> str:
    return f"{where}: " if where else ""


def _join(where: str, sub: str) -> str:
    return f"{where}: {sub}" if where else sub


def _setf(obj, name, value):
    object.__setattr__(obj, name, value)


# ----------------------------------------------------------------------------------------------
# plane, sphere, conic, aspheres
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Plane(Shape):
    """Flat surface, ``z = 0``."""

    kind: ClassVar[str] = "plane"
    _FIELDS: ClassVar[tuple] = ()

    def _eval(self, x, y, grad):
        z = np.zeros(x.shape)
        return (z, np.zeros(x.shape), np.zeros(x.shape)) if grad else (z, None, None)

    @property
    def is_base_conic_exact(self) -> bool:
        return True


@dataclass(frozen=True)
class Conic(Shape):
    """Conic of revolution ``z = c r^2 / (1 + sqrt(1 - (1+k) c^2 r^2))``.

    Attributes
    ----------
    curvature : float
        c = 1/R (1/mm); 0 is flat.
    conic : float
        k (0 sphere, -1 paraboloid, < -1 hyperboloid, (-1, 0) prolate, > 0 oblate ellipsoid).
    """

    kind: ClassVar[str] = "conic"
    _FIELDS: ClassVar[tuple] = (("curvature", "float", _REQUIRED), ("conic", "float", 0.0))
    curvature: float
    conic: float = 0.0

    def __post_init__(self):
        _setf(self, "curvature", _num(self.curvature, "curvature"))
        _setf(self, "conic", _num(self.conic, "conic"))

    def _eval(self, x, y, grad):
        s = x * x
        s += y * y
        return _conic(x, y, s, self.curvature, self.conic, grad)

    @property
    def is_base_conic_exact(self) -> bool:
        return True


@dataclass(frozen=True)
class Sphere(Conic):
    """Sphere ``z = R - sgn(R) sqrt(R^2 - r^2)``, R = 1/c; ``curvature`` in 1/mm."""

    kind: ClassVar[str] = "sphere"
    _FIELDS: ClassVar[tuple] = (("curvature", "float", _REQUIRED),)
    curvature: float
    conic: float = field(default=0.0, init=False)

    def __post_init__(self):
        _setf(self, "curvature", _num(self.curvature, "curvature"))


@dataclass(frozen=True)
class _RadialAsphere(Shape):
    """What the even and odd aspheres share: a base conic plus a power series in r whose
    coefficients are ``coefficients`` (trailing zeros dropped from evaluation)."""

    _FIELDS: ClassVar[tuple] = (("curvature", "float", _REQUIRED), ("conic", "float", 0.0),
                                ("coefficients", "floats", ()))
    curvature: float
    conic: float = 0.0
    coefficients: tuple[float, ...] = ()
    _n: int = field(default=0, init=False, repr=False, compare=False)

    def __post_init__(self):
        _setf(self, "curvature", _num(self.curvature, "curvature"))
        _setf(self, "conic", _num(self.conic, "conic"))
        _setf(self, "coefficients", _nums(self.coefficients, "coefficients"))
        _setf(self, "_n", _last_nonzero(self.coefficients))

    @property
    def is_base_conic_exact(self) -> bool:
        return self._n == 0


@dataclass(frozen=True)
class EvenAsphere(_RadialAsphere):
    """Zemax EVENASPH: ``z = zc(r) + sum_i alpha_i r^(2i)``, i = 1.. (first coefficient on r^2).

    Attributes
    ----------
    curvature, conic : float
        Base conic (1/mm, -).
    coefficients : tuple of float
        alpha_1, alpha_2, ... in mm^(1-2i).
    """

    kind: ClassVar[str] = "even_asphere"

    def _eval(self, x, y, grad):
        s = x * x
        s += y * y
        z, zx, zy = _conic(x, y, s, self.curvature, self.conic, grad)
        if self._n:
            p, dp = _poly_s(s, self.coefficients[:self._n], grad)
            z += p
            if grad:
                dp *= 2.0
                zx += dp * x
                dp *= y
                zy += dp
        return z, zx, zy


@dataclass(frozen=True)
class OddAsphere(_RadialAsphere):
    """Zemax ODDASPHE: ``z = zc(r) + sum_i beta_i r^i``, i = 1...

    The ``beta_1 r`` term is a cone: its gradient ``beta_1 (x, y)/r`` is undefined at r = 0,
    where this implementation returns the symmetric limit 0 for that term.
    """

    kind: ClassVar[str] = "odd_asphere"

    def _eval(self, x, y, grad):
        s = x * x
        s += y * y
        z, zx, zy = _conic(x, y, s, self.curvature, self.conic, grad)
        nc = self._n
        if not nc:
            return z, zx, zy
        b = self.coefficients
        r = np.sqrt(s)
        q = np.full_like(r, b[nc - 1])
        for i in range(nc - 2, -1, -1):       # q = sum_i b_i r^(i-1)
            q *= r
            q += b[i]
        q *= r
        z += q
        if grad:
            # dQ/dx = x * (b_1 / r + sum_{i>=2} i b_i r^(i-2))
            ratio = np.zeros_like(r)
            if nc >= 2:
                ratio.fill(nc * b[nc - 1])
                for i in range(nc - 1, 1, -1):
                    ratio *= r
                    ratio += i * b[i - 1]
            if b[0] != 0.0:
                cone = np.divide(b[0], r, out=np.zeros_like(r), where=r > 0)
                ratio += cone
            zx += ratio * x
            ratio *= y
            zy += ratio
        return z, zx, zy


# ----------------------------------------------------------------------------------------------
# XY polynomial
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class XYPolynomial(Shape):
    """Zemax XPOLYNOM (extended polynomial) / CODE V XYP.

    ``z = zc(r) + sum_{t=1..N} A_t (x/Rn)^m (y/Rn)^n`` with ``t = d(d+1)/2 + n``, ``d = m + n``:
    ``x, y, x^2, xy, y^2, x^3, ...`` (see :func:`xy_index`); any degree.

    Attributes
    ----------
    curvature, conic : float
        Base conic (1/mm, -).
    norm_radius : float
        Rn (mm), > 0.
    coefficients : tuple of float
        A_1.. A_N (mm; the coordinates are dimensionless).
    """

    kind: ClassVar[str] = "xy_polynomial"
    _FIELDS: ClassVar[tuple] = (("curvature", "float", _REQUIRED), ("conic", "float", 0.0),
                                ("norm_radius", "float", 1.0), ("coefficients", "floats", ()))
    curvature: float
    conic: float = 0.0
    norm_radius: float = 1.0
    coefficients: tuple[float, ...] = ()
    _degree: int = field(default=-1, init=False, repr=False, compare=False)
    _cols: tuple = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self):
        _setf(self, "curvature", _num(self.curvature, "curvature"))
        _setf(self, "conic", _num(self.conic, "conic"))
        _setf(self, "norm_radius", _pos(_num(self.norm_radius, "norm_radius"), "norm_radius"))
        _setf(self, "coefficients", _nums(self.coefficients, "coefficients"))
        nt = _last_nonzero(self.coefficients)
        if nt == 0:
            return
        D = sum(xy_exponents(nt))
        C = np.zeros((D + 1, D + 1))             # C[m, n]: A_t of (x/Rn)^m (y/Rn)^n
        for t in range(1, nt + 1):
            m, n = xy_exponents(t)
            C[m, n] = self.coefficients[t - 1]
        _setf(self, "_degree", D)
        _setf(self, "_cols", _horner_columns(C))

    def _poly(self, x, y, grad):
        """The polynomial part at points of any (common) shape: ``(z, zx, zy)`` in mm and mm/mm
        (new arrays; gradients None unless ``grad``).

        Nested Horner on the coefficients ``C[m, n]`` of ``u^m v^n``, ``u = x/Rn``, ``v = y/Rn``
        (:func:`_horner2d`), in blocks of ``_CHUNK`` points. Elementwise numpy only: a BLAS
        product would start threads of its own and slow down on a loaded machine.
        """
        shape = x.shape
        inv = 1.0 / self.norm_radius
        z, zx, zy = _horner_blocks(self._cols, np.ravel(x) * inv, np.ravel(y) * inv, grad)
        if not grad:
            return z.reshape(shape), None, None
        zx *= inv
        zy *= inv
        return z.reshape(shape), zx.reshape(shape), zy.reshape(shape)

    def _eval(self, x, y, grad):
        s = x * x
        s += y * y
        z, zx, zy = _conic(x, y, s, self.curvature, self.conic, grad)
        if self._degree >= 0:
            p, px, py = self._poly(x, y, grad)
            z += p
            if grad:
                zx += px
                zy += py
        return z, zx, zy

    @property
    def is_base_conic_exact(self) -> bool:
        return self._degree < 0


# ----------------------------------------------------------------------------------------------
# Zernike sag
# ----------------------------------------------------------------------------------------------

_SAG_ORDERINGS = ("standard", "fringe")

#: Highest radial order n up to which :class:`ZernikeSag` evaluates its series through the
#: monomial expansion (nested Horner); above it the Jacobi recurrence of :mod:`surfvar.zernike`.
ZERNIKE_MONOMIAL_MAX_ORDER = 12


@dataclass(frozen=True)
class ZernikeSag(Shape):
    """Zemax SZERNSAG / FZERNSAG (and CODE V ZRN / ZFR) Zernike sag.

    ``z = zc(r) + sum_i alpha_i r^(2i) + sum_j A_j Z_j(u, v)``, with ``u = (x - dx)/Rn``,
    ``v = (y - dy)/Rn`` and ``Z_j`` from :mod:`surfvar.zernike`: "standard" = Noll order, RMS
    normalized; "fringe" = University of Arizona order, unnormalized.

    With ``extrapolate = False`` the Zernike part (value and gradient) is 0 where ``u^2 + v^2 > 1``,
    as in OpticStudio; the sag is then in general **discontinuous** at the normalization circle
    (``rho = 1`` itself counts as inside), so rays crossing it may trouble a Newton intersection.

    Evaluation: when no term has radial order above ``ZERNIKE_MONOMIAL_MAX_ORDER`` (12) the series
    is expanded once, at construction, into monomials ``u^i v^j`` (exact integer arithmetic per
    term; the cache is left out of equality, hashing and ``repr``) and evaluated by nested Horner,
    about 4x faster than the Jacobi recurrence of :mod:`surfvar.zernike`, which is used above that
    order. Measured accuracy of the monomial path (random coefficients A_j in mm): against exact
    rational evaluation of the same series on the unit disk the sag error is <= 2e-15 sum|A_j| for
    n <= 6 and <= 8e-14 sum|A_j| for n <= 12 (Jacobi path: <= 1e-15 sum|A_j|); the gradient in
    u, v agrees with the Jacobi path to 1.5e-14 sum|A_j| (n <= 6) and 5e-13 sum|A_j| (n <= 12).
    Beyond the disk the cancellation grows like rho^n: at rho <= 1.5 both paths are within
    3e-12 sum|A_j| of the exact sag for n <= 12.

    Attributes
    ----------
    curvature, conic : float
        Base conic (1/mm, -).
    asphere : tuple of float
        alpha_1.. on r^2, r^4, ... with r the unnormalized radius from the vertex (mm).
    norm_radius : float
        Rn (mm), > 0.
    coefficients : tuple of float
        Zernike coefficients A_1.. (mm).
    ordering : {"standard", "fringe"}
    decenter : (float, float)
        Centre (dx, dy) of the Zernike terms in local x, y (mm).
    extrapolate : bool
        Evaluate the Zernike terms beyond rho = 1 (default) or drop them there.
    """

    kind: ClassVar[str] = "zernike_sag"
    _FIELDS: ClassVar[tuple] = (("curvature", "float", _REQUIRED), ("conic", "float", 0.0),
                                ("asphere", "floats", ()), ("norm_radius", "float", _REQUIRED),
                                ("coefficients", "floats", ()), ("ordering", "ordering", "standard"),
                                ("decenter", "pair", (0.0, 0.0)), ("extrapolate", "bool", True))
    curvature: float
    conic: float = 0.0
    asphere: tuple[float, ...] = ()
    norm_radius: float = 1.0
    coefficients: tuple[float, ...] = ()
    ordering: str = "standard"
    decenter: tuple[float, float] = (0.0, 0.0)
    extrapolate: bool = True
    _plan: tuple = field(default=(), init=False, repr=False, compare=False)
    _mono: tuple = field(default=(), init=False, repr=False, compare=False)
    _na: int = field(default=0, init=False, repr=False, compare=False)

    def __post_init__(self):
        _setf(self, "curvature", _num(self.curvature, "curvature"))
        _setf(self, "conic", _num(self.conic, "conic"))
        _setf(self, "asphere", _nums(self.asphere, "asphere"))
        _setf(self, "norm_radius", _pos(_num(self.norm_radius, "norm_radius"), "norm_radius"))
        _setf(self, "coefficients", _nums(self.coefficients, "coefficients"))
        if not isinstance(self.ordering, str) or self.ordering.lower() not in _SAG_ORDERINGS:
            raise InputError(f"'ordering' must be one of {_SAG_ORDERINGS}, got {self.ordering!r}")
        _setf(self, "ordering", self.ordering.lower())
        dec = _nums(self.decenter, "decenter")
        if len(dec) != 2:
            raise InputError(f"'decenter' must be two numbers [x, y], got {self.decenter!r}")
        _setf(self, "decenter", dec)
        _setf(self, "extrapolate", _flag(self.extrapolate, "extrapolate"))
        order = "noll" if self.ordering == "standard" else "fringe"
        _setf(self, "_plan", _zk.series_plan(self.coefficients, order))
        to_nm = _zk.noll_to_nm if order == "noll" else _zk.fringe_to_nm
        n_max = max((to_nm(j)[0] for j, a in enumerate(self.coefficients, start=1) if a != 0.0), default=-1)
        if 0 <= n_max <= ZERNIKE_MONOMIAL_MAX_ORDER:
            _setf(self, "_mono", _horner_columns(_zernike_monomials(self.coefficients, self.ordering)))
        _setf(self, "_na", _last_nonzero(self.asphere))

    def _eval(self, x, y, grad):
        s = x * x
        s += y * y
        z, zx, zy = _conic(x, y, s, self.curvature, self.conic, grad)
        if self._na:
            p, dp = _poly_s(s, self.asphere[:self._na], grad)
            z += p
            if grad:
                dp *= 2.0
                zx += dp * x
                dp *= y
                zy += dp
        if self._plan:
            inv = 1.0 / self.norm_radius
            dx, dy = self.decenter
            u = np.ravel(x) - dx if dx else np.ravel(x).copy()
            u *= inv
            v = np.ravel(y) - dy if dy else np.ravel(y).copy()
            v *= inv
            if self._mono:
                w, wu, wv = _horner_blocks(self._mono, u, v, grad)
            else:
                w, wu, wv = _zk.series_eval(u, v, self._plan, grad)
            if not self.extrapolate:
                outside = u * u + v * v > 1.0
                w[outside] = 0.0
                if grad:
                    wu[outside] = 0.0
                    wv[outside] = 0.0
            z += w.reshape(z.shape)
            if grad:
                wu *= inv
                wv *= inv
                zx += wu.reshape(z.shape)
                zy += wv.reshape(z.shape)
        return z, zx, zy

    @property
    def is_base_conic_exact(self) -> bool:
        return not self._plan and self._na == 0


# ----------------------------------------------------------------------------------------------
# toroidal
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Toroidal(Shape):
    """Zemax TOROIDAL: a y-profile curve rotated about an axis parallel to y.

    ``zy(y) = c y^2 / (1 + sqrt(1 - (1+k) c^2 y^2)) + sum_i alpha_i y^(2i)``; with radius of
    rotation ``R = 0`` (infinite) ``z = zy(y)`` (a cylinder-like surface with power in y only),
    otherwise ``z = R - sgn(R) sqrt((R - zy)^2 - x^2)``. ``R = 1/c`` with ``k = 0`` and no
    coefficients is a sphere.

    Attributes
    ----------
    curvature : float
        c of the y profile (1/mm).
    conic : float
        k of the y profile.
    radius_of_rotation : float
        R (mm); 0 means infinite.
    coefficients : tuple of float
        alpha_1.. on y^2, y^4, ... (Zemax allows 7; any number is accepted here).
    """

    kind: ClassVar[str] = "toroidal"
    _FIELDS: ClassVar[tuple] = (("curvature", "float", _REQUIRED), ("conic", "float", 0.0),
                                ("radius_of_rotation", "float", 0.0), ("coefficients", "floats", ()))
    curvature: float
    conic: float = 0.0
    radius_of_rotation: float = 0.0
    coefficients: tuple[float, ...] = ()
    _n: int = field(default=0, init=False, repr=False, compare=False)

    def __post_init__(self):
        _setf(self, "curvature", _num(self.curvature, "curvature"))
        _setf(self, "conic", _num(self.conic, "conic"))
        _setf(self, "radius_of_rotation", _num(self.radius_of_rotation, "radius_of_rotation"))
        _setf(self, "coefficients", _nums(self.coefficients, "coefficients"))
        _setf(self, "_n", _last_nonzero(self.coefficients))

    def _eval(self, x, y, grad):
        sy = y * y
        zy_, _, dzy = _conic(y, y, sy, self.curvature, self.conic, grad)
        if self._n:
            p, dp = _poly_s(sy, self.coefficients[:self._n], grad)
            zy_ += p
            if grad:
                dp *= 2.0
                dp *= y
                dzy += dp
        R = self.radius_of_rotation
        if R == 0.0:
            if x.shape != zy_.shape:  # pragma: no cover - _xy broadcasts
                zy_ = np.broadcast_to(zy_, x.shape).copy()
            return (zy_, np.zeros_like(zy_), dzy) if grad else (zy_, None, None)
        sg = 1.0 if R > 0 else -1.0
        a = R - zy_                    # R - zy
        w = a * a
        w -= x * x
        np.sqrt(w, out=w)              # NaN where (R - zy)^2 < x^2
        z = R - sg * w
        if not grad:
            return z, None, None
        inv = np.divide(sg, w, out=w)  # sgn(R) / W
        zx = x * inv
        a *= dzy
        a *= inv
        return z, zx, a

    @property
    def is_base_conic_exact(self) -> bool:
        if self._n:
            return False
        c, R = self.curvature, self.radius_of_rotation
        if c == 0.0:
            return R == 0.0                          # plane
        return self.conic == 0.0 and R != 0.0 and R * c == 1.0   # sphere


# ----------------------------------------------------------------------------------------------
# ideal thin lens
# ----------------------------------------------------------------------------------------------

#: Zemax PARAXIAL OPD modes surfvar reproduces: 0 / 3 the design conjugate from a parabasal /
#: paraxial ray, 1 the conjugate the traced rays have, 2 infinite conjugates (tracer.py's
#: ``_paraxial_conjugate``; docs/formats-zemax.md)
PARAXIAL_OPD_MODES = (0, 1, 2, 3)


@dataclass(frozen=True)
class ParaxialLens(Shape):
    """An ideal thin lens of focal length ``focal_length`` (mm) on the plane ``z = 0``.

    Geometrically a plane. The tracer maps each ray's direction tangents by ``t' = t - (x, y)/f``
    (every object point is imaged to a point, at any conjugate) and adds the optical path that
    makes the wavefront perfect for the conjugates chosen by ``opd_mode``
    (:data:`PARAXIAL_OPD_MODES`). The medium must be the same on both sides.
    """

    kind: ClassVar[str] = "paraxial"
    _FIELDS: ClassVar[tuple] = (("focal_length", "float", _REQUIRED), ("opd_mode", "float", 1.0))
    focal_length: float
    opd_mode: float = 1.0

    def __post_init__(self):
        f = _num(self.focal_length, "focal_length")
        if f == 0.0:
            raise InputError("'focal_length' of a paraxial lens must be non-zero")
        m = _num(self.opd_mode, "opd_mode")
        if m not in PARAXIAL_OPD_MODES:
            raise InputError(f"'opd_mode' {m:g} of a paraxial lens is not supported (supported: "
                             f"{', '.join(map(str, PARAXIAL_OPD_MODES))})")
        _setf(self, "focal_length", f)
        _setf(self, "opd_mode", float(m))

    def _eval(self, x, y, grad):
        z = np.zeros(x.shape)
        return (z, np.zeros(x.shape), np.zeros(x.shape)) if grad else (z, None, None)

    @property
    def is_base_conic_exact(self) -> bool:
        return True


# ----------------------------------------------------------------------------------------------
# sum (nominal + overlay)
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SumShape(Shape):
    """``z = base.sag + sum(part.sag for part in parts)``; the base conic is the base's.

    Used to add an error overlay to a nominal shape. Each part's full sag is added; parts are
    normally pure sag departures without a base conic (curvature 0, e.g. a ``zernike_sag`` or
    ``xy_polynomial`` with ``curvature: 0``). The tracer starts its Newton iteration from the
    base's conic only.
    """

    kind: ClassVar[str] = "sum"
    _FIELDS: ClassVar[tuple] = (("base", "shape", _REQUIRED), ("parts", "shapes", ()))
    base: Shape
    parts: tuple[Shape, ...] = ()

    def __post_init__(self):
        if not isinstance(self.base, Shape):
            raise InputError(f"'base' must be a Shape, got {type(self.base).__name__}")
        parts = tuple(self.parts)
        for i, p in enumerate(parts):
            # a Shape, or an overlay with the shape interface (sag, sag_gradient), such as the
            # analysis' surfvar.api.ErrorSurface
            if not isinstance(p, Shape) and not (hasattr(p, "sag_gradient") and hasattr(p, "sag")):
                raise InputError(f"'parts[{i}]' must be a Shape, got {type(p).__name__}")
        _setf(self, "parts", parts)

    def _eval(self, x, y, grad):
        z, zx, zy = self.base._eval(x, y, grad)
        for p in self.parts:
            if isinstance(p, Shape):
                pz, px, py = p._eval(x, y, grad)
            elif grad:
                pz, px, py = p.sag_gradient(x, y)
            else:
                pz, px, py = p.sag(x, y), None, None
            z = _iadd(z, pz)
            if grad:
                zx = _iadd(zx, px)
                zy = _iadd(zy, py)
        return z, zx, zy

    @property
    def base_curvature(self) -> float:
        return self.base.base_curvature

    @property
    def base_conic(self) -> float:
        return self.base.base_conic

    @property
    def is_base_conic_exact(self) -> bool:
        return self.base.is_base_conic_exact and all(
            getattr(p, "is_base_conic_exact", False) and p.base_curvature == 0.0 for p in self.parts)


def _iadd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if a.shape == b.shape and a.flags.writeable:
        a += b
        return a
    return a + b


# ----------------------------------------------------------------------------------------------
# grid sag (Zemax GRID_SAG, CODE V INT deformation)
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class GridSagShape(Shape):
    """A base shape plus a sag grid: ``z = base.sag(x, y) + g(x, y)``.

    ``g`` is the bicubic Hermite interpolant of ``grid`` (:class:`surfvar.shop.grid.SurfaceMap`,
    in this surface's local frame), the interpolation of OpticStudio's Grid Sag surface: per grid
    cell the bicubic matching z, dz/dx, dz/dy and d2z/dxdy at the four corners, with the grid's
    own derivatives when it has them (a Grid Sag file's columns) and finite-difference estimates
    when not (a file whose derivative columns are all 0, a CODE V INT grid). The gradient is the
    interpolant's own (analytic), so rays see a C1 surface. Outside the grid, and in a cell with
    a corner without data, sag and gradient are NaN: the tracer counts such rays as missed.

    Zemax's GRID_SAG base is a plane, sphere, conic or even asphere; CODE V attaches an INT
    deformation to any surface, so ``base`` may be any non-grid shape here.
    """

    kind: ClassVar[str] = "grid_sag"
    _FIELDS: ClassVar[tuple] = (("base", "shape", _REQUIRED), ("grid", "grid", _REQUIRED))
    base: Shape
    grid: SurfaceMap

    def __post_init__(self):
        if not isinstance(self.base, Shape):
            raise InputError(f"'base' must be a Shape, got {type(self.base).__name__}")
        if isinstance(self.base, GridSagShape):
            raise InputError("'base' of a grid_sag shape cannot itself be a grid_sag shape")
        if isinstance(self.grid, dict):
            _setf(self, "grid", SurfaceMap.from_dict(self.grid))
        if not isinstance(self.grid, SurfaceMap):
            raise InputError(f"'grid' must be a SurfaceMap, got {type(self.grid).__name__}")

    def _eval(self, x, y, grad):
        z, zx, zy = self.base._eval(x, y, grad)
        g = self.grid.evaluate(x, y, gradient=grad)
        if grad:
            gz, gx, gy = g
            return _iadd(z, gz), _iadd(zx, gx), _iadd(zy, gy)
        return _iadd(z, g), None, None

    def to_dict(self) -> dict:
        return {"kind": self.kind, "base": self.base.to_dict(), "grid": self.grid.to_dict()}

    @classmethod
    def _from_params(cls, d: dict, where: str) -> "Shape":
        unknown = sorted(str(k) for k in d if k not in ("kind", "base", "grid"))
        if unknown:
            raise InputError(f"{_pre(where)}grid_sag shape: unknown key(s) {', '.join(map(repr, unknown))}"
                             " (expected: base, grid)")
        for k in ("base", "grid"):
            if k not in d:
                raise InputError(f"{_pre(where)}grid_sag shape: missing required key '{k}'")
        base = shape_from_dict(d["base"], _join(where, "base"))
        grid = d["grid"]
        if not isinstance(grid, SurfaceMap):
            grid = SurfaceMap.from_dict(grid, _join(where, "grid"))
        try:
            return cls(base, grid)
        except InputError as e:
            raise InputError(f"{_pre(where)}grid_sag shape: {e}") from None

    @property
    def base_curvature(self) -> float:
        return self.base.base_curvature

    @property
    def base_conic(self) -> float:
        return self.base.base_conic


# ----------------------------------------------------------------------------------------------
# registry and parsing
# ----------------------------------------------------------------------------------------------

#: kind string -> shape class
SHAPE_KINDS: dict[str, type[Shape]] = {
    cls.kind: cls for cls in (Plane, Sphere, Conic, EvenAsphere, OddAsphere, XYPolynomial,
                              ZernikeSag, Toroidal, SumShape, ParaxialLens, GridSagShape)
}


def shape_from_dict(d: dict, where: str = "") -> Shape:
    """Build a shape from ``{"kind": ..., params...}`` (the inverse of ``Shape.to_dict``).

    Parameters
    ----------
    d : dict
        Mapping with a ``kind`` key (see :data:`SHAPE_KINDS`) and that kind's parameters.
    where : str
        Location for error messages, e.g. ``"system.yaml: surface 3"``.

    Raises
    ------
    InputError
        Unknown kind, unknown or missing keys, wrong types, non-finite numbers; the message
        starts with ``where``.
    """
    if not isinstance(d, dict):
        raise InputError(f"{_pre(where)}a shape must be a mapping with a 'kind' key, got {d!r}")
    if "kind" not in d:
        raise InputError(f"{_pre(where)}shape has no 'kind' (expected one of {', '.join(SHAPE_KINDS)})")
    kind = d["kind"]
    cls = SHAPE_KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise InputError(f"{_pre(where)}unknown shape kind {kind!r} (expected one of {', '.join(SHAPE_KINDS)})")
    return cls._from_params(d, where)
