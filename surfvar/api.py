"""surfvar's public plugin protocol: what an error basis or an inner-problem solver must provide.

This module is the one surfvar module a plugin may import (besides numpy/scipy). It defines

* :class:`Basis` — an error-surface basis (entry-point group ``surfvar.bases``),
* :class:`Footprint` — the circle that maps a surface's local ``(x, y)`` (mm) to the unit disk,
* :class:`ErrorSurface` — a basis + footprint (+ optional orthonormalizing matrix) + coefficients,
  usable as an overlay part of a surface shape, and :func:`orthonormalize`,
* :class:`InnerProblem`, :class:`SolverResult`, :class:`Solver` — the inner-problem solver protocol
  (entry-point group ``surfvar.solvers``),
* :class:`ClassSpace`, :class:`AdmissibleClass`, :class:`BoundClass` and the helper base
  :class:`EllipsoidClass` — the admissible error classes of the guaranteed envelope (entry-point
  group ``surfvar.classes``; docs/classes.md),
* re-exports for basis authors: :func:`zernike_terms`, :func:`noll_to_nm`, :func:`fringe_to_nm`
  (from :mod:`surfvar.zernike`) and the error classes :class:`SurfvarError`, :class:`InputError`,
  :class:`AnalysisError`, :class:`PluginError`.

Registering a plugin
--------------------
A third-party distribution declares, in its ``pyproject.toml``::

    [project.entry-points."surfvar.bases"]
    chebyshev = "surfvar_chebyshev:ChebyshevBasis"

    [project.entry-points."surfvar.solvers"]
    my-solver = "my_package.solver:MySolver"

The object behind a ``surfvar.bases`` entry point is a *factory*: a callable
``factory(n_terms: int, **params) -> Basis`` (a class is fine). The object behind a
``surfvar.solvers`` entry point is a :class:`Solver` instance or a class that can be called
without arguments to make one. ``surfvar plugins`` lists what is registered and what is broken.
See ``docs/plugins.md`` for a worked example.

Coordinates and units
---------------------
A basis works on normalized, dimensionless coordinates ``(u, v)``; the footprint maps a surface's
local ``x, y`` (mm) by ``u = (x - cx) / R``, ``v = (y - cy) / R``, so the unit disk covers every
nominal ray hit. Basis values are dimensionless; a coefficient carries the unit of sag (mm), so an
:class:`ErrorSurface` returns sag in mm and slopes in rad (mm/mm). Frequencies are in cycles per
footprint diameter (``2 R``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Protocol, runtime_checkable

import numpy as np

from surfvar.errors import AnalysisError, InputError, PluginError, SurfvarError
from surfvar.footprint import smallest_enclosing_circle

__all__ = [
    "Basis", "BasisFactory", "Footprint", "ErrorSurface", "orthonormalize", "basis_spec",
    "build_basis", "check_basis",
    "InnerProblem", "SolverResult", "Solver",
    "ClassSpace", "AdmissibleClass", "BoundClass", "EllipsoidClass", "spectral_norm_2xp",
    "zernike_terms", "zernike_series", "noll_to_nm", "fringe_to_nm",
    "SurfvarError", "InputError", "AnalysisError", "PluginError",
]


# ------------------------------------------------------------------------------------------------
# Re-exports for basis authors
# ------------------------------------------------------------------------------------------------

def zernike_terms(u, v, n_terms: int, ordering: str = "noll", normalized: bool | None = None,
                  derivatives: bool = True):
    """Zernike terms ``j = 1..n_terms`` and their gradients at normalized points ``(u, v)``.

    Thin re-export of :func:`surfvar.zernike.zernike_terms` (imported on first use so that
    ``import surfvar.api`` stays light).

    Parameters
    ----------
    u, v : array_like
        Normalized coordinates, broadcastable; ``rho = hypot(u, v)``, ``phi = atan2(v, u)`` from +u.
    n_terms : int
        Number of terms.
    ordering : {"noll", "standard", "fringe"}
        "noll" = Zemax Zernike Standard (RMS-normalized by default), "fringe" = University of
        Arizona / Zemax Fringe / CODE V ZFR (unnormalized by default).
    normalized : bool or None
        Unit-RMS normalization over the unit disk; ``None`` follows the ordering's convention.
    derivatives : bool
        Also return ``dZ/du``, ``dZ/dv`` (else ``None``).

    Returns
    -------
    Z, dZdu, dZdv : ndarray, shape (N, n_terms)
        ``N = u.size``; column ``j - 1`` is term ``j``.
    """
    from surfvar.zernike import zernike_terms as _zt
    return _zt(u, v, n_terms, ordering=ordering, normalized=normalized, derivatives=derivatives)


def zernike_series(u, v, coefficients, ordering: str = "noll", normalized: bool | None = None,
                   derivatives: bool = True):
    """``sum_j c_j Z_j(u, v)`` and its gradient without forming the term matrix (O(N) memory).

    Re-export of :func:`surfvar.zernike.zernike_series`.

    Parameters
    ----------
    u, v : array_like
        Normalized coordinates, broadcastable.
    coefficients : sequence of float
        ``c_1, c_2, ...`` in the given ordering; zeros are skipped cheaply.
    ordering, normalized
        As in :func:`zernike_terms`.
    derivatives : bool
        Also return the gradient.

    Returns
    -------
    z, dz_du, dz_dv : ndarray, shape = broadcast shape of ``u, v``
        The gradients are ``None`` when ``derivatives`` is false.
    """
    from surfvar.zernike import zernike_series as _zs
    return _zs(u, v, coefficients, ordering=ordering, normalized=normalized, derivatives=derivatives)


def noll_to_nm(j: int) -> tuple[int, int]:
    """Noll (Zemax Standard) index ``j >= 1`` -> ``(n, m)``, signed ``m`` (``m > 0`` cos, ``m < 0`` sin).

    Re-export of :func:`surfvar.zernike.noll_to_nm`.
    """
    from surfvar.zernike import noll_to_nm as _f
    return _f(j)


def fringe_to_nm(j: int) -> tuple[int, int]:
    """Fringe (University of Arizona) index ``j >= 1`` -> ``(n, m)``, signed ``m``.

    Re-export of :func:`surfvar.zernike.fringe_to_nm`.
    """
    from surfvar.zernike import fringe_to_nm as _f
    return _f(j)


# ------------------------------------------------------------------------------------------------
# Basis protocol
# ------------------------------------------------------------------------------------------------

@runtime_checkable
class Basis(Protocol):
    """An error-surface basis over the unit disk of normalized coordinates ``(u, v)``.

    Attributes
    ----------
    name : str
        The entry-point name it is registered under (e.g. ``"zernike"``); used to rebuild it.
    n_terms : int
        Number of terms (columns of :meth:`evaluate`).
    orthonormalize : bool, optional
        If present and true, the analysis orthonormalizes the terms over the actual footprint
        points (:func:`orthonormalize`) before solving. Absent means false.
    evaluate_sum : method, optional
        ``evaluate_sum(u, v, coefficients, derivatives=True) -> (z, zu, zv)``, each (N,): the
        combination ``sum_i c_i b_i`` and its gradient without forming the (N, n_terms) matrix.
        If present, :class:`ErrorSurface` uses it for ``sag``/``sag_gradient`` (what the tracer
        calls in every intersection iteration); it must agree with ``evaluate(...) @ c``.

    Notes
    -----
    The footprint maps a surface's local ``(x, y)`` (mm) to ``u = (x - cx)/R``, ``v = (y - cy)/R``;
    the unit disk encloses every nominal ray hit, but the hits need not fill it (an off-axis
    mirror's footprint may be an ellipse or an annulus inside it). Perturbed rays may land slightly
    outside the unit disk: ``evaluate`` must return finite values and gradients there too (a
    polynomial continuation is fine; do not mask).
    """

    name: str
    n_terms: int

    def evaluate(self, u: np.ndarray, v: np.ndarray, derivatives: bool = True
                 ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Values and analytic ``d/du``, ``d/dv`` of every term.

        Parameters
        ----------
        u, v : ndarray, shape (N,)
            Normalized coordinates (dimensionless), 1-D float arrays of equal length.
        derivatives : bool
            If false, only the values are needed; return ``(B, None, None)``.

        Returns
        -------
        B, Bu, Bv : ndarray, shape (N, n_terms)
            ``B[p, i] = b_i(u_p, v_p)``, ``Bu = dB/du``, ``Bv = dB/dv`` (analytic, not differenced).
        """
        ...

    def frequencies(self) -> np.ndarray:
        """Characteristic spatial frequency of each term, cycles per footprint diameter.

        Returns
        -------
        ndarray, shape (n_terms,)
            Non-negative. A frequency band ``[f_lo, f_hi]`` selects the terms whose frequency lies
            in it, so the definition must be one an optician recognises; each built-in basis
            documents its own (Zernike: radial order ``n / 2``; XY polynomial: degree ``d / 2``;
            Gaussian RBF: lattice Nyquist frequency).
        """
        ...

    def params(self) -> dict:
        """Plain (YAML-safe) keyword arguments that rebuild the basis.

        Returns
        -------
        dict
            Everything except ``n_terms``, so that ``factory(basis.n_terms, **basis.params())``
            rebuilds an equal basis. Values are ``str``, ``int``, ``float``, ``bool``, ``None`` or
            lists/dicts of them. Stored in result files.
        """
        ...


#: A basis factory: the object an entry point of group ``surfvar.bases`` names.
BasisFactory = Callable[..., Basis]


def basis_spec(basis: Basis) -> dict:
    """``{"name": ..., "n_terms": ..., "params": {...}}`` — a YAML-safe description of ``basis``."""
    return {"name": str(basis.name), "n_terms": int(basis.n_terms), "params": dict(basis.params())}


def build_basis(spec: Mapping[str, Any], lookup: Callable[[str], BasisFactory] | None = None) -> Basis:
    """Rebuild a basis from :func:`basis_spec` output.

    Parameters
    ----------
    spec : mapping
        ``name``, ``n_terms`` and optional ``params``.
    lookup : callable, optional
        ``name -> factory``; default :func:`surfvar.registry.get_basis`.
    """
    if lookup is None:
        from surfvar.registry import get_basis as lookup
    try:
        name, n_terms = spec["name"], int(spec["n_terms"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"basis description needs 'name' and an integer 'n_terms', got {dict(spec)!r}") from None
    basis = lookup(name)(n_terms, **dict(spec.get("params") or {}))
    check_basis(basis, where=f"basis {name!r}")
    return basis


def check_basis(basis: Any, where: str = "basis") -> None:
    """Raise :class:`PluginError` if ``basis`` does not look like a :class:`Basis`.

    Checks the attributes and methods and evaluates it at two points for shapes and finiteness.
    """
    missing = [a for a in ("name", "n_terms", "evaluate", "frequencies", "params") if not hasattr(basis, a)]
    if missing:
        raise PluginError(f"{where}: the object {basis!r} lacks {', '.join(missing)} (see surfvar.api.Basis)")
    n = basis.n_terms
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise PluginError(f"{where}: n_terms must be a positive integer, got {n!r}")
    u = np.array([0.1, -0.3])
    v = np.array([0.2, 0.5])
    out = basis.evaluate(u, v, derivatives=True)
    if not (isinstance(out, tuple) and len(out) == 3):
        raise PluginError(f"{where}: evaluate() must return a tuple (B, Bu, Bv)")
    for label, a in zip(("B", "Bu", "Bv"), out):
        a = np.asarray(a)
        if a.shape != (2, n):
            raise PluginError(f"{where}: evaluate() returned {label} of shape {a.shape}, expected (2, {n})")
        if not np.all(np.isfinite(a)):
            raise PluginError(f"{where}: evaluate() returned non-finite {label}")
    f = np.asarray(basis.frequencies(), dtype=float)
    if f.shape != (n,) or np.any(~np.isfinite(f)) or np.any(f < 0):
        raise PluginError(f"{where}: frequencies() must return {n} finite non-negative values")


# ------------------------------------------------------------------------------------------------
# Footprint
# ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Footprint:
    """The circle (in a surface's local x, y plane) that normalizes an error basis.

    Parameters
    ----------
    cx, cy : float
        Centre in the surface's local coordinates (mm).
    radius : float
        Radius (mm), finite and > 0.
    """

    cx: float
    cy: float
    radius: float

    def __post_init__(self):
        for k in ("cx", "cy", "radius"):
            val = getattr(self, k)
            try:
                val = float(val)
            except (TypeError, ValueError):
                raise InputError(f"footprint {k} must be a number, got {val!r}") from None
            if not math.isfinite(val):
                raise InputError(f"footprint {k} must be finite, got {val!r}")
            object.__setattr__(self, k, val)
        if self.radius <= 0:
            raise InputError(f"footprint radius must be > 0 mm, got {self.radius!r}")

    def normalize(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Map local ``(x, y)`` (mm, any matching shapes) to ``u = (x-cx)/R``, ``v = (y-cy)/R``."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        return (x - self.cx) / self.radius, (y - self.cy) / self.radius

    def denormalize(self, u, v) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of :meth:`normalize`: ``x = cx + R u``, ``y = cy + R v`` (mm)."""
        u = np.asarray(u, dtype=float)
        v = np.asarray(v, dtype=float)
        return self.cx + self.radius * u, self.cy + self.radius * v

    @classmethod
    def enclosing(cls, x, y) -> "Footprint":
        """The smallest circle enclosing all points ``(x, y)`` (mm).

        Exact up to ~1e-12 of the cloud's extent (Welzl's algorithm, :mod:`surfvar.footprint`);
        1e5 points take a few tens of ms.

        Raises
        ------
        AnalysisError
            No points, non-finite points, or all points coincide (radius 0).
        """
        cx, cy, r = smallest_enclosing_circle(x, y)
        if not r > 0:
            raise AnalysisError(
                f"footprint: all {np.size(x)} points coincide at ({cx:.6g}, {cy:.6g}) mm; "
                "a basis needs a footprint of non-zero size (more rays or fields?)")
        return cls(cx, cy, r)

    def to_dict(self) -> dict:
        """``{"cx": .., "cy": .., "radius": ..}`` (mm)."""
        return {"cx": self.cx, "cy": self.cy, "radius": self.radius}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Footprint":
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(d["cx"], d["cy"], d["radius"])
        except (KeyError, TypeError):
            raise InputError(f"footprint needs cx, cy, radius (mm), got {d!r}") from None


# ------------------------------------------------------------------------------------------------
# Error surface (an overlay on a surface shape)
# ------------------------------------------------------------------------------------------------

def _flat_xy(x, y):
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape:
        x, y = np.broadcast_arrays(x, y)
    return x.ravel(), y.ravel(), x.shape


@dataclass(frozen=True, eq=False)
class ErrorSurface:
    """An error overlay ``e(x, y) = sum_i alpha_i (B_raw(u, v) T)_i`` on a surface (mm).

    Parameters
    ----------
    basis : Basis
        The basis, evaluated at normalized ``(u, v)``.
    footprint : Footprint
        Maps local ``(x, y)`` (mm) to ``(u, v)``.
    T : ndarray, shape (n_terms, p), optional
        Mixing matrix applied to the raw terms (e.g. from :func:`orthonormalize`);
        ``None`` means the identity (``p = n_terms``).
    coefficients : ndarray, shape (p,), optional
        ``alpha`` in mm; default zeros.

    Notes
    -----
    It has the interface of a surface shape part, so it can be added to a nominal shape:
    ``sag``, ``gradient``, ``sag_gradient`` (vectorized, analytic), ``base_curvature = 0``,
    ``base_conic = 0`` and ``is_base_conic_exact = False`` (the tracer must not take a conic
    closed-form hit from this part alone).
    """

    basis: Any
    footprint: Footprint
    T: np.ndarray | None = None
    coefficients: np.ndarray | None = None

    base_curvature = 0.0
    base_conic = 0.0
    is_base_conic_exact = False

    def __post_init__(self):
        n = int(self.basis.n_terms)
        T = self.T
        if T is not None:
            T = np.asarray(T, dtype=float)
            if T.flags.writeable:  # copy what the caller may still change; share frozen ones
                T = T.copy()
            if T.ndim != 2 or T.shape[0] != n or T.shape[1] < 1:
                raise InputError(
                    f"error surface: T must have shape ({n}, p) for basis {self.basis.name!r} "
                    f"with {n} terms, got {T.shape}")
            T.setflags(write=False)
            object.__setattr__(self, "T", T)
        p = n if T is None else T.shape[1]
        a = np.zeros(p) if self.coefficients is None else np.array(self.coefficients, dtype=float).ravel()
        if a.shape != (p,):
            raise InputError(
                f"error surface: {a.size} coefficients given, basis {self.basis.name!r} needs {p}")
        a.setflags(write=False)
        object.__setattr__(self, "coefficients", a)

    @property
    def n_coefficients(self) -> int:
        """Number of coefficients ``p`` (columns of :meth:`design`)."""
        return self.coefficients.size

    @property
    def alpha(self) -> np.ndarray:
        """Alias of :attr:`coefficients` (mm)."""
        return self.coefficients

    def design(self, x, y, derivatives: bool = True):
        """Design matrices in physical local coordinates.

        Parameters
        ----------
        x, y : array_like
            Local coordinates (mm), any matching shapes (flattened in C order).
        derivatives : bool
            Also return the gradient matrices.

        Returns
        -------
        B, Bx, By : ndarray, shape (N, p)
            ``B = B_raw(u, v) @ T``, ``Bx = Bu @ T / R`` (1/mm), ``By = Bv @ T / R``;
            ``Bx, By`` are ``None`` if ``derivatives`` is false.
        """
        xf, yf, _ = _flat_xy(x, y)
        u, v = self.footprint.normalize(xf, yf)
        B, Bu, Bv = self.basis.evaluate(u, v, derivatives=derivatives)
        B = np.asarray(B)
        if derivatives:
            s = 1.0 / self.footprint.radius
            Bx, By = np.asarray(Bu) * s, np.asarray(Bv) * s
        else:
            Bx = By = None
        if self.T is not None:
            B = B @ self.T
            if derivatives:
                Bx, By = Bx @ self.T, By @ self.T
        return B, Bx, By

    def _raw_coefficients(self) -> np.ndarray:
        return self.coefficients if self.T is None else self.T @ self.coefficients

    def _combination(self, u, v, derivatives: bool):
        a = self._raw_coefficients()
        fast = getattr(self.basis, "evaluate_sum", None)
        if fast is not None:
            z, zu, zv = fast(u, v, a, derivatives=derivatives)
            return np.asarray(z), zu, zv
        B, Bu, Bv = self.basis.evaluate(u, v, derivatives=derivatives)
        if not derivatives:
            return np.asarray(B) @ a, None, None
        return np.asarray(B) @ a, np.asarray(Bu) @ a, np.asarray(Bv) @ a

    def sag(self, x, y) -> np.ndarray:
        """Error sag ``e(x, y)`` (mm), same shape as the broadcast ``x, y``."""
        xf, yf, shape = _flat_xy(x, y)
        u, v = self.footprint.normalize(xf, yf)
        z, _, _ = self._combination(u, v, derivatives=False)
        return z.reshape(shape)

    def gradient(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """``(de/dx, de/dy)`` (rad), each the shape of the broadcast ``x, y``."""
        _, ex, ey = self.sag_gradient(x, y)
        return ex, ey

    def sag_gradient(self, x, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(e, de/dx, de/dy)`` (mm, rad, rad), each the shape of the broadcast ``x, y``."""
        xf, yf, shape = _flat_xy(x, y)
        u, v = self.footprint.normalize(xf, yf)
        z, zu, zv = self._combination(u, v, derivatives=True)
        s = 1.0 / self.footprint.radius
        return (z.reshape(shape), (np.asarray(zu) * s).reshape(shape), (np.asarray(zv) * s).reshape(shape))

    def frequencies(self) -> np.ndarray:
        """Frequency (cycles per footprint diameter) of each coefficient's term, shape (p,).

        With a mixing matrix ``T``, a column's frequency is the highest frequency of the raw
        terms it combines (for the upper-triangular ``T`` of :func:`orthonormalize`, column ``i``
        mixes raw terms ``0..i`` only, so ordering by frequency is preserved).
        """
        f = np.asarray(self.basis.frequencies(), dtype=float)
        if self.T is None:
            return f
        used = np.abs(self.T) > 1e-14 * np.max(np.abs(self.T), axis=0, keepdims=True)
        return np.array([f[used[:, j]].max() if used[:, j].any() else 0.0 for j in range(self.T.shape[1])])

    def with_coefficients(self, alpha) -> "ErrorSurface":
        """A copy with coefficients ``alpha`` (shape (p,), mm); basis, footprint and T are shared."""
        return ErrorSurface(self.basis, self.footprint, self.T, alpha)

    def to_dict(self) -> dict:
        """A YAML-safe dict: basis spec, footprint, ``T`` (list of rows or None), coefficients."""
        return {
            "basis": basis_spec(self.basis),
            "footprint": self.footprint.to_dict(),
            "T": None if self.T is None else self.T.tolist(),
            "coefficients": self.coefficients.tolist(),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], lookup: Callable[[str], BasisFactory] | None = None
                  ) -> "ErrorSurface":
        """Inverse of :meth:`to_dict`; ``lookup`` maps a basis name to its factory (default: registry)."""
        try:
            bspec, fp = d["basis"], d["footprint"]
        except (KeyError, TypeError):
            raise InputError(f"error surface description needs 'basis' and 'footprint', got keys "
                             f"{sorted(d) if isinstance(d, Mapping) else d!r}") from None
        basis = build_basis(bspec, lookup)
        return cls(basis, Footprint.from_dict(fp), d.get("T"), d.get("coefficients"))

    def __repr__(self) -> str:
        return (f"ErrorSurface(basis={self.basis.name!r}, n_terms={self.basis.n_terms}, "
                f"footprint={self.footprint}, orthonormalized={self.T is not None})")


def orthonormalize(basis: Basis, footprint: Footprint, x, y, *, rank_tol: float = 1e-10,
                   drop: bool = False) -> np.ndarray:
    """Mixing matrix ``T`` making the basis orthonormal over the given footprint points.

    The columns of ``B_raw(u, v) @ T`` satisfy ``(B T)^T (B T) / N = I`` at the ``N`` points.
    ``T`` is upper triangular with a positive diagonal (Gram-Schmidt order: orthonormal term
    ``i`` combines raw terms ``0..i``), computed by Householder QR and repeated once on the result
    ("twice is enough") so the orthonormality holds to rounding even for ill-conditioned bases.

    Parameters
    ----------
    basis : Basis
    footprint : Footprint
    x, y : array_like
        The actual points (local mm), e.g. all nominal ray hits on the surface.
    rank_tol : float
        A raw term whose component orthogonal to the earlier terms is below ``rank_tol`` times
        its own norm counts as dependent.
    drop : bool
        False (default): raise :class:`AnalysisError` on rank deficiency. True: drop dependent
        terms (their rows of ``T`` are zero) and return ``T`` of shape ``(n_terms, rank)``.

    Returns
    -------
    T : ndarray, shape (n_terms, n_terms), or (n_terms, rank) with ``drop=True``
    """
    xf, yf, _ = _flat_xy(x, y)
    u, v = footprint.normalize(xf, yf)
    B = np.asarray(basis.evaluate(u, v, derivatives=False)[0], dtype=float)
    N, n = B.shape
    name = getattr(basis, "name", type(basis).__name__)
    norms = np.linalg.norm(B, axis=0)
    keep = norms > 0
    Bs = B[:, keep] / norms[keep]
    kept = np.flatnonzero(keep)
    if Bs.shape[1]:
        R = _qr_r(Bs)
        rd = np.abs(np.diag(R))
        if rd.size < Bs.shape[1]:  # fewer points than terms
            rd = np.concatenate([rd, np.zeros(Bs.shape[1] - rd.size)])
        good = rd > rank_tol
        kept = kept[good]
    rank = kept.size
    if rank < n:
        if not drop:
            raise AnalysisError(
                f"basis {name!r} with {n} terms has numerical rank {rank} over the {N} footprint "
                f"points (tolerance {rank_tol:g}); use fewer terms, more rays, or drop dependent terms")
        if rank == 0:
            raise AnalysisError(f"basis {name!r}: every term vanishes at the {N} footprint points")
    Bk = B[:, kept]
    Tk = _qr_inverse_factor(Bk, N)
    T = np.zeros((n, rank))
    T[kept] = Tk
    return T


def _qr_r(A: np.ndarray, chunk: int = 8192) -> np.ndarray:
    """Triangular factor R (positive diagonal) of the QR of a tall ``A``.

    CholeskyQR2 through BLAS (:func:`surfvar.linalg.cholesky_r`): orthogonal to rounding for
    condition numbers up to ~1e7 and an order of magnitude faster than Householder QR on tall
    matrices here; a rank-deficient ``A`` (Gram matrix not positive definite) falls back to
    Householder QR by row blocks, whose diagonal then reveals the rank.
    """
    from .linalg import gram
    from scipy.linalg import cho_factor, LinAlgError

    try:
        cho_factor(gram(A), lower=False, check_finite=False)
    except LinAlgError:
        if A.shape[0] <= 2 * chunk:
            return np.linalg.qr(A, mode="r")
        Rs = [np.linalg.qr(A[i:i + chunk], mode="r") for i in range(0, A.shape[0], chunk)]
        return np.linalg.qr(np.vstack(Rs), mode="r")
    from .linalg import cholesky_r
    return cholesky_r(A)


def _qr_inverse_factor(B: np.ndarray, N: int) -> np.ndarray:
    """``sqrt(N) R^{-1}`` with ``B = Q R``, diag(R) > 0 (so ``B @ result`` has orthonormal columns / sqrt(N))."""
    R = _qr_r(B)
    sgn = np.where(np.diag(R) < 0, -1.0, 1.0)
    R = R * sgn[:, None]
    from scipy.linalg import solve_triangular
    return math.sqrt(N) * solve_triangular(R, np.eye(R.shape[0]), lower=False)


# ------------------------------------------------------------------------------------------------
# Solver protocol
# ------------------------------------------------------------------------------------------------

@dataclass
class InnerProblem:
    """One inner problem of the analysis: an objective in the coefficients ``x`` and the slope band.

    Exactly one of two kinds:

    * **least squares** (DESIGN §5.4, ``kind == "least_squares"``): ``J`` and ``r`` given.
      The linearized residual at ``alpha + delta`` is ``J delta + r``; with ``x = alpha + delta``
      the objective is ``F(x) = |J x - b|^2 + damping |x - alpha|^2``, ``b = J alpha - r``.
    * **general** (DESIGN §5.3, ``kind == "general"``): ``fun(x) -> (value, grad)`` given,
      ``F = fun``; ``grad`` is the analytic gradient, shape (n,).

    Constraint (Eq. 8, both kinds): ``s_low^2 <= x^T G x <= s_high^2`` (``x^T G x = S(x)^2``, rad^2).

    Parameters
    ----------
    G : ndarray, shape (n, n)
        Symmetric positive semi-definite slope Gram matrix (may be singular: piston has no slope).
        It is symmetrized on construction.
    s_low, s_high : float
        Slope band (rad); ``0 <= s_low <= s_high``, ``s_high`` may be ``inf``.
    J : ndarray, shape (M, n), optional
        Jacobian of the residual w.r.t. the coefficients.
    r : ndarray, shape (M,), optional
        Residual at ``alpha``.
    alpha : ndarray, shape (n,), optional
        Current coefficients (default zeros).
    fun : callable, optional
        ``fun(x) -> (float, ndarray (n,))`` for the general kind.
    damping : float
        Levenberg-Marquardt ``mu >= 0`` (least-squares kind only).
    x0 : ndarray, shape (n,), optional
        Starting point for iterative solvers (default ``alpha``).

    Solvers return the new coefficient vector ``x`` (not the step).
    """

    G: np.ndarray
    s_low: float = 0.0
    s_high: float = math.inf
    J: np.ndarray | None = None
    r: np.ndarray | None = None
    alpha: np.ndarray | None = None
    fun: Callable[[np.ndarray], tuple[float, np.ndarray]] | None = None
    damping: float = 0.0
    x0: np.ndarray | None = None

    def __post_init__(self):
        G = np.array(self.G, dtype=float)
        if G.ndim != 2 or G.shape[0] != G.shape[1]:
            raise AnalysisError(f"inner problem: G must be square, got shape {G.shape}")
        n = G.shape[0]
        if not np.all(np.isfinite(G)):
            raise AnalysisError("inner problem: G has non-finite entries")
        self.G = 0.5 * (G + G.T)
        self.s_low = float(self.s_low)
        self.s_high = float(self.s_high)
        if not (self.s_low >= 0 and self.s_high >= self.s_low) or math.isnan(self.s_high) \
                or not math.isfinite(self.s_low):
            raise AnalysisError(
                f"inner problem: need 0 <= s_low <= s_high (rad), got s_low={self.s_low}, s_high={self.s_high}")
        self.damping = float(self.damping)
        if not (self.damping >= 0 and math.isfinite(self.damping)):
            raise AnalysisError(f"inner problem: damping must be finite and >= 0, got {self.damping}")
        has_ls = self.J is not None or self.r is not None
        if has_ls == (self.fun is not None):
            raise AnalysisError("inner problem: give either J and r (least squares) or fun (general), not both/neither")
        if has_ls:
            if self.J is None or self.r is None:
                raise AnalysisError("inner problem: the least-squares kind needs both J and r")
            J = np.asarray(self.J, dtype=float)
            r = np.asarray(self.r, dtype=float).ravel()
            if J.ndim != 2 or J.shape[1] != n or r.shape != (J.shape[0],):
                raise AnalysisError(
                    f"inner problem: J must be (M, {n}) and r (M,), got J {J.shape}, r {r.shape}")
            if not (np.all(np.isfinite(J)) and np.all(np.isfinite(r))):
                raise AnalysisError("inner problem: J or r has non-finite entries (invalid rays?)")
            self.J, self.r = J, r
        a = np.zeros(n) if self.alpha is None else np.asarray(self.alpha, dtype=float).ravel()
        if a.shape != (n,):
            raise AnalysisError(f"inner problem: alpha must have {n} entries, got {a.size}")
        self.alpha = a
        if self.x0 is not None:
            x0 = np.asarray(self.x0, dtype=float).ravel()
            if x0.shape != (n,):
                raise AnalysisError(f"inner problem: x0 must have {n} entries, got {x0.size}")
            self.x0 = x0

    @property
    def n(self) -> int:
        """Number of unknowns."""
        return self.G.shape[0]

    @property
    def kind(self) -> str:
        """``"least_squares"`` or ``"general"``."""
        return "general" if self.fun is not None else "least_squares"

    @property
    def b(self) -> np.ndarray:
        """``J alpha - r`` (least-squares kind)."""
        return self.J @ self.alpha - self.r

    def objective(self, x) -> tuple[float, np.ndarray]:
        """``(F(x), grad F(x))`` for either kind."""
        x = np.asarray(x, dtype=float)
        if self.fun is not None:
            f, g = self.fun(x)
            return float(f), np.asarray(g, dtype=float)
        res = self.J @ (x - self.alpha) + self.r
        d = x - self.alpha
        f = float(res @ res + self.damping * (d @ d))
        g = 2.0 * (self.J.T @ res + self.damping * d)
        return f, g

    def slope2(self, x) -> float:
        """``x^T G x`` (rad^2)."""
        x = np.asarray(x, dtype=float)
        return float(x @ self.G @ x)

    def violation(self, x) -> float:
        """Constraint violation relative to the violated bound (0 if feasible)."""
        s2 = self.slope2(x)
        lo, hi = self.s_low ** 2, self.s_high ** 2
        if s2 < lo:
            return (lo - s2) / lo
        if s2 > hi:
            return (s2 - hi) / hi if hi > 0 else s2
        return 0.0

    def active_bound(self, x, rtol: float = 1e-6) -> str:
        """``"lower"``, ``"upper"`` or ``"none"``: which bound ``x^T G x`` sits on (relative ``rtol``)."""
        s2 = self.slope2(x)
        lo, hi = self.s_low ** 2, self.s_high ** 2
        if lo > 0 and abs(s2 - lo) <= rtol * lo:
            return "lower"
        if math.isfinite(hi) and (abs(s2 - hi) <= rtol * hi if hi > 0 else s2 <= rtol):
            return "upper"
        return "none"

    def kkt_multiplier(self, x) -> float:
        """Least-squares estimate of ``lam`` in ``grad F(x) + 2 lam G x = 0`` (0 if ``G x = 0``)."""
        _, g = self.objective(x)
        Gx = self.G @ np.asarray(x, dtype=float)
        den = 2.0 * float(Gx @ Gx)
        return 0.0 if den == 0 else -float(g @ Gx) / den


@dataclass
class SolverResult:
    """What a solver returns (modelled on ``scipy.optimize.OptimizeResult``).

    Attributes
    ----------
    x : ndarray, shape (n,)
        The new coefficients.
    success : bool
        Whether the solver met its convergence criteria with ``x`` feasible.
    status : int
        Solver-specific code (0 = converged for the built-ins; see each solver).
    message : str
        Why it stopped, in words (also notes such as an added ridge).
    nit : int
        Iterations (secular-equation iterations for gauss-newton, optimizer iterations otherwise).
    fun : float
        Objective ``F(x)`` (see :class:`InnerProblem`).
    constraint_active : str
        ``"lower"``, ``"upper"`` or ``"none"``.
    multiplier : float
        ``lam`` with ``grad F(x) + 2 lam G x = 0``: ``> 0`` on the upper bound, ``< 0`` on the lower,
        0 when no bound is active (``inf`` if ``s_high = 0`` forces ``G x = 0``).
    slope : float
        ``S(x) = sqrt(x^T G x)`` (rad).
    info : dict
        Extra solver-specific details.
    """

    x: np.ndarray
    success: bool
    status: int
    message: str
    nit: int
    fun: float
    constraint_active: str = "none"
    multiplier: float = 0.0
    slope: float = float("nan")
    info: dict = field(default_factory=dict)


@runtime_checkable
class Solver(Protocol):
    """An inner-problem solver (entry-point group ``surfvar.solvers``).

    Attributes
    ----------
    name : str
        Registered name (e.g. ``"gauss-newton"``).
    supports : set of str
        Subset of ``{"least_squares", "general"}``: the :attr:`InnerProblem.kind` values it solves.
    """

    name: str
    supports: set[str]

    def solve(self, problem: InnerProblem, **options) -> SolverResult:
        """Solve ``problem``; options are solver-specific (unknown ones raise :class:`InputError`)."""
        ...


# ------------------------------------------------------------------------------------------------
# Admissible error classes (entry-point group ``surfvar.classes``)
# ------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class ClassSpace:
    """Where a class is bound: the error surface of one analysed surface over its footprint.

    ``err``'s columns are orthonormal over the footprint grid with **uniform area weight** (the
    mean over the grid points of ``column_i · column_j`` is δ_ij), in Gram–Schmidt order of the
    basis, so column 0 is piston and, for a basis that starts with piston and tilt, columns 1, 2
    are the two tilts. The RMS over the footprint of an error with coefficients α is ``‖α‖``.

    Attributes
    ----------
    err : ErrorSurface
        The surface's error basis (mm per unit coefficient; slopes in rad).
    x, y : ndarray (M,)
        The footprint grid points (local mm), a square grid of spacing ``spacing`` masked to the
        beam footprint.
    B, Bx, By : ndarray (M, n)
        Sag and slope of every column at the grid points.
    free : tuple of int
        Columns the alignment removes (``()``, ``(0,)`` or ``(0, 1, 2)``): they are not part of
        the error, the residual after their least-squares removal (uniform over the footprint) is.
    spacing : float
        Grid spacing (mm).
    hull : tuple or None
        ``(x, y, B, Bx, By)`` at the grid points inside the footprint's convex hull (for classes
        stated over the hull), or None when the footprint is convex to the grid's resolution.
    diameter : float
        The footprint's diameter (2 × the normalization radius, mm): frequencies are in cycles
        per this length.
    options : dict
        Class options given by the user (e.g. ``sampling_length_mm``, ``frequency``).
    """

    err: Any
    x: np.ndarray
    y: np.ndarray
    B: np.ndarray
    Bx: np.ndarray
    By: np.ndarray
    free: tuple
    spacing: float
    hull: Any = None
    diameter: float = 1.0
    options: Mapping = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.B.shape[1])

    @property
    def error_terms(self) -> np.ndarray:
        """Columns that are part of the error (all but the alignment's)."""
        return np.array([j for j in range(self.n) if j not in self.free], dtype=np.intp)

    def frequencies(self) -> np.ndarray:
        """Cycles per footprint diameter of each column (the basis's own frequencies)."""
        return np.asarray(self.err.frequencies(), dtype=float)

    def hull_points(self):
        """``(x, y, B, Bx, By)`` over the footprint's convex hull (the footprint itself when convex)."""
        if self.hull is None:
            return self.x, self.y, self.B, self.Bx, self.By
        return self.hull


@runtime_checkable
class AdmissibleClass(Protocol):
    """What the object behind a ``surfvar.classes`` entry point provides (a class is fine: it is
    called without arguments to make one).

    Attributes
    ----------
    name : str
        Registered name (``slope-rms``).
    unit : str
        Unit of the band's ``LO:HI`` as the user types them (``urad``, ``nm``).
    quantity : str
        What LO:HI bound, in words (``SlopeRMS``).
    """

    name: str
    unit: str
    quantity: str

    def bind(self, space: ClassSpace, lo: float, hi: float, options: Mapping | None = None) -> "BoundClass":
        """The class of the band ``[lo, hi]`` (in :attr:`unit`) on ``space``."""
        ...


@runtime_checkable
class BoundClass(Protocol):
    """An admissible class bound to one surface and band: what the guaranteed envelope, the Monte
    Carlo and ``surfvar check`` ask of it. Coefficient vectors ``a`` are over :attr:`terms`
    (columns of the space); every member has ``a`` in the set described here.

    * ``terms`` (q,): columns spanned by the class's errors; ``uncapped``: error columns the class
      does not bound (a piston that is part of the error: only the envelope bounds it).
    * ``ellipsoid()``: ``(L, radius)`` with every member ``a = L y``, ``‖y‖ ≤ radius`` (a
      relaxation is allowed: the set may be larger than the class); ``radius = inf`` for none.
      ``ellipsoid_exact``: the class *is* that ellipsoid (its maxima have closed forms).
    * ``lipschitz``: ``|e(p) − e(q)| ≤ lipschitz·|p − q|`` for points of the footprint's hull
      (inf when the class says nothing of the kind).
    * ``cuts(a)``: linear rows ``(A, b)`` over ``a`` valid for every member (``A a' ≤ b``) that
      ``a`` violates — the class's convex description beyond the ellipsoid, as a separation
      oracle; empty arrays when none is violated.
    * ``slope_bound(x, y)``: an upper bound of ``|∇e|`` (rad) at the points for every member
      (for the second-order bound of the real-ray guarantee).
    * ``value(e, ex, ey, w)``: the class's measure of a map (sag, slopes and area weights at
      points of the footprint), in :attr:`unit` — what a shop checks.
    * ``draw(xi, u)``: Monte Carlo trials: ``xi`` (T, q) standard normals, ``u`` (T,) uniforms →
      (T, q) coefficients of members whose measure lies in ``[lo, hi]``.
    * ``words()``: ``{"summary", "definition", "drawing_note"}`` for the report and the
      specification sheet. ``to_dict()``: a YAML-safe description (name, lo, hi, unit, options).
    """

    name: str
    lo: float
    hi: float
    unit: str
    terms: np.ndarray
    uncapped: np.ndarray
    ellipsoid_exact: bool
    lipschitz: float

    def ellipsoid(self) -> tuple[np.ndarray, float]: ...

    def cuts(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def slope_bound(self, x: np.ndarray, y: np.ndarray) -> np.ndarray: ...

    def value(self, e: np.ndarray, ex: np.ndarray, ey: np.ndarray, w: np.ndarray) -> float: ...

    def draw(self, xi: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def words(self) -> dict: ...

    def to_dict(self) -> dict: ...


def spectral_norm_2xp(Px: np.ndarray, Py: np.ndarray) -> np.ndarray:
    """Per row k the largest singular value of the 2×p matrix ``[Px[k]; Py[k]]`` — e.g. the
    largest slope ``|∇e|`` at a point per unit ``‖y‖`` of a whitened error (vectorized)."""
    a = np.einsum("ij,ij->i", Px, Px)
    b = np.einsum("ij,ij->i", Py, Py)
    c = np.einsum("ij,ij->i", Px, Py)
    return np.sqrt(np.maximum(0.5 * (a + b) + np.sqrt(0.25 * (a - b) ** 2 + c * c), 0.0))


class EllipsoidClass:
    """A helper base for classes that are (or are relaxed to) an ellipsoid ``aᵀ G a ≤ radius²``
    over their terms: whitening, the pointwise slope bound, the Monte Carlo draw and the
    dictionary form. A subclass sets ``name``, ``unit``, ``quantity``, ``scale`` (user unit → the
    ellipsoid's: 1e-6 for µrad → rad, 1e-6 for nm → mm) and calls :meth:`_setup`.
    """

    name = "ellipsoid"
    unit = ""
    quantity = ""
    scale = 1.0
    ellipsoid_exact = True
    lipschitz = math.inf

    def _setup(self, space: ClassSpace, lo: float, hi: float, terms, G: np.ndarray, options=None,
               uncapped=()):
        lo, hi = float(lo), float(hi)
        if not (0 <= lo <= hi) or math.isnan(hi):
            raise InputError(f"class {self.name}: need 0 <= LO <= HI, got {lo:g}:{hi:g}")
        self.space, self.lo, self.hi = space, lo, hi
        self.options = dict(options or {})
        self.terms = np.asarray(terms, dtype=np.intp)
        self.uncapped = np.asarray(uncapped, dtype=np.intp)
        if self.terms.size == 0:
            raise AnalysisError(f"class {self.name} {lo:g}:{hi:g}: no error term is left once the alignment "
                                "terms are removed")
        G = 0.5 * (np.asarray(G, float) + np.asarray(G, float).T)
        try:
            C = np.linalg.cholesky(G)
        except np.linalg.LinAlgError:
            raise AnalysisError(f"class {self.name}: one of its terms has no {self.quantity} (e.g. piston under a "
                                "slope cap); the class cannot bound it") from None
        self.G = G
        self.L = np.linalg.inv(C.T)            # a = L y  ⇒  aᵀ G a = ‖y‖²
        self.radius = hi * self.scale
        self.radius_lo = lo * self.scale
        return self

    def ellipsoid(self):
        return self.L, self.radius

    def cuts(self, a):
        return np.zeros((0, self.terms.size)), np.zeros(0)

    def measure_coefficients(self, a) -> float:
        """The class's measure (its unit) of coefficients ``a`` over :attr:`terms`."""
        a = np.asarray(a, float)
        return float(math.sqrt(max(float(a @ self.G @ a), 0.0))) / self.scale

    def slope_bound(self, x, y):
        _, Bx, By = self.space.err.design(x, y)
        if math.isinf(self.radius):
            return np.full(np.size(x), math.inf)
        return spectral_norm_2xp(Bx[:, self.terms] @ self.L, By[:, self.terms] @ self.L) * self.radius

    def draw(self, xi, u):
        xi = np.asarray(xi, float)
        s = (self.radius_lo + np.asarray(u, float) * (self.radius - self.radius_lo))
        nrm = np.sqrt(np.einsum("ij,ij->i", xi, xi))
        return (xi * (s / nrm)[:, None]) @ self.L.T

    def to_dict(self) -> dict:
        return {"name": self.name, "lo": self.lo, "hi": self.hi, "unit": self.unit,
                "quantity": self.quantity, "options": dict(self.options),
                "terms": [int(t) for t in self.terms], "uncapped": [int(t) for t in self.uncapped],
                "free": [int(t) for t in self.space.free]}
