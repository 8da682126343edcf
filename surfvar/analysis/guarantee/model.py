"""The first-order model of one band: check rays, analysed surfaces, classes and margins.

For ray r (a check ray, field f) and errors ``e_s`` on the analysed surfaces s, the real OPL to
the field's fixed nominal reference sphere is

    T_r = T0_r + Σ_s g_{s,r} e_s(x_{s,r}) + ρ_r,     −down_r ≤ ρ_r ≤ up_r,

where ``g`` is the Fermat factor and ρ everything beyond first order in the sag: the response
to the slope change at each hit (the first-order slope term ``∇V·δ`` and the second order, from
the traced per-ray response of :mod:`.rays`, for |∇e_s(x_{s,r})| ≤ the class's slope bound), and
the change of the hit on a later analysed surface caused by a slope change on an earlier one
(``|g| · s₂ · shift · s₁``). ``up`` and ``down`` are the *margins*: rigorous for the class,
independent of the envelope. On the best-tilt reference (``--alignment piston-tilt``) the nominal's
own least-squares tilt is removed from ``T0`` and then held fixed, which bounds the best-tilt PV
from above and keeps every ray pair linear in the errors.

The envelope of surface s is ``σ·[l1_s, u1_s]`` (coefficients ``σ·al1_s``, ``σ·au1_s`` on the
uniform basis of its :class:`~surfvar.api.ClassSpace`). Per ray the pointwise range of the
first-order term over every error between the maps at its hit is ``[σ·lo1_r, σ·hi1_r]`` with
``hi1 = Σ_s max(g u1, g l1)`` and ``lo1 = Σ_s min(g u1, g l1)``.

Units: mm inside; the LP works in µm and waves.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Surface", "Model", "build_model"]


@dataclass
class Surface:
    """One analysed surface of a band: its space, class and per-check-ray data."""

    k: int
    label: str
    space: object            # surfvar.api.ClassSpace
    grid: tuple              # (X, Y, mask) the map grid
    cls: object              # surfvar.api.BoundClass
    B: np.ndarray            # (N, n) the uniform basis at the check-ray hits
    g: np.ndarray            # (N,)
    slope: np.ndarray        # (N,) rad: the class's bound of |∇e| at the hits
    weight: float = 1.0
    n_env: int = 0           # the envelope maps use the first n_env columns (0: all)

    @property
    def n(self) -> int:
        return int(self.B.shape[1])

    @property
    def m(self) -> int:
        """Number of envelope coefficients."""
        return int(self.n_env) if self.n_env else self.n

    def error_columns(self) -> np.ndarray:
        """Columns that are part of the error (the class's terms and its uncapped ones)."""
        return np.concatenate([self.cls.terms, self.cls.uncapped]).astype(np.intp)


@dataclass
class Model:
    """A band's first-order model over the check rays (see the module docstring)."""

    cr: object               # .rays.CheckRays
    surfaces: list
    reference: str           # "fixed" | "best-tilt"
    T0: np.ndarray           # (N,) nominal OPL on the reference rule (mm), each field's mean removed
    up: np.ndarray           # (N,) margins (mm)
    down: np.ndarray
    lam: float               # wavelength (mm)
    pv0: np.ndarray = field(default=None)   # (F,) nominal PV on the rule (waves)
    pvm: np.ndarray = field(default=None)   # (F,) nominal PV with the margins (waves)

    @property
    def F(self) -> int:
        return self.cr.F

    @property
    def N(self) -> int:
        return self.cr.N

    def rays_of(self, f: int) -> slice:
        return self.cr.rays_of(f)

    def pointwise(self, au1, al1):
        """``(hi1, lo1)`` (N,) mm per unit scale: the pointwise range of the first-order term."""
        hi = np.zeros(self.N)
        lo = np.zeros(self.N)
        for s, a_u, a_l in zip(self.surfaces, au1, al1):
            gu, gl = s.g * (s.B @ a_u), s.g * (s.B @ a_l)
            hi += np.maximum(gu, gl)
            lo += np.minimum(gu, gl)
        return hi, lo


def build_model(cr, surfaces: list, alignment: str) -> Model:
    """The model of a band from the check rays and its analysed surfaces (their classes bound)."""
    ref = "best-tilt" if alignment == "piston-tilt" else "fixed"
    T0 = np.asarray(cr.T0, float)
    if ref == "best-tilt":
        T0 = cr.tilt_projector()(T0)
    T0 = T0.copy()
    for f in range(cr.F):
        s = cr.rays_of(f)
        T0[s] -= T0[s].mean()
    up = np.zeros(cr.N)
    down = np.zeros(cr.N)
    by_k = {s.k: s for s in surfaces}
    for s, sr in zip(surfaces, cr.surfaces):
        u, d = sr.slope_margins(s.slope)
        up += u
        down += d
        for k2, shift in sr.shift.items():
            s2 = by_k.get(k2)
            if s2 is None:
                continue
            cross = np.abs(s2.g) * s2.slope * shift * s.slope
            up += cross
            down += cross
    lam = cr.wavelength_mm
    pv0 = np.empty(cr.F)
    pvm = np.empty(cr.F)
    for f in range(cr.F):
        sl = cr.rays_of(f)
        pv0[f] = (T0[sl].max() - T0[sl].min()) / lam
        pvm[f] = ((T0[sl] + up[sl]).max() - (T0[sl] - down[sl]).min()) / lam
    return Model(cr, surfaces, ref, T0, up, down, lam, pv0, pvm)


def slope_bounds_finite(model: Model) -> bool:
    return all(np.all(np.isfinite(s.slope)) for s in model.surfaces)


def nominal_room(model: Model, threshold: float) -> float:
    """The largest zero-centred constant tolerance scale t (mm, before weights) with
    ``Σ_s w_s |g_s| t`` per ray within each field's room (W − PV with margins)·λ/2."""
    gsum = np.zeros(model.N)
    for s in model.surfaces:
        gsum += np.abs(s.g) * s.weight
    per = []
    for f in range(model.F):
        sl = model.rays_of(f)
        per.append((threshold - model.pvm[f]) * model.lam / (2.0 * float(gsum[sl].max())))
    return float(min(per)) if per else math.nan
