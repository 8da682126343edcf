"""Slope and spatial-frequency bands and the error basis over a footprint.

How a band is interpreted
-------------------------
``--band-kind slope`` (default): ``LO:HI`` is a SlopeRMS interval in µrad. Every basis term is
used and the solution must satisfy Eq. 8, ``LO ≤ S(α) ≤ HI``, where S is the RMS of the error
slope |∇e| over all sampled ray hits on the analyzed surface (F·R − 1 in the denominator, as in
the paper). ``HI`` may be ``inf``.

``--band-kind frequency``: ``LO:HI`` is a spatial-frequency interval in cycles per footprint
diameter. Only the basis terms whose characteristic frequency (reported by the basis plugin; for
Zernike terms ``n/2`` for radial order n) lies in ``[LO, HI]`` are used, and no slope bound is
applied. A frequency band that holds no term of the chosen basis is refused with the list of
frequencies available.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import AnalysisError, InputError

__all__ = ["Band", "parse_band", "make_error_surface", "frequency_terms"]

BAND_KINDS = ("slope", "frequency")


@dataclass(frozen=True)
class Band:
    """A band: ``[lo, hi]`` of a band kind (``slope``: the paper's SlopeRMS band; ``frequency``:
    cycles per footprint diameter) and, for the guaranteed envelope, the admissible class it is
    read in (``cls``, a ``surfvar.classes`` plugin name; ``slope-rms`` reads a slope band as the
    paper does). ``unit``: the unit of lo and hi."""

    lo: float
    hi: float
    kind: str = "slope"
    cls: str = "slope-rms"
    unit: str = ""

    @property
    def label(self) -> str:
        if self.cls != "slope-rms" and self.kind == "slope":
            return f"{self.lo:g}-{self.hi:g} {self.unit or 'urad'} ({self.cls})"
        unit = "urad" if self.kind == "slope" else "cyc/D"
        return f"{self.lo:g}-{self.hi:g} {unit}"

    @property
    def key(self) -> str:
        head = self.kind if (self.cls == "slope-rms" or self.kind != "slope") else self.cls.replace("-", "")
        return f"{head}_{self.lo:g}_{self.hi:g}".replace(".", "p").replace("inf", "inf")

    @classmethod
    def from_dict(cls, d: dict) -> "Band":
        return cls(float(d["lo"]), float(d["hi"]), d.get("kind", "slope"), d.get("class", "slope-rms"),
                   d.get("class_unit", ""))

    @property
    def slope_bounds_rad(self) -> tuple[float, float]:
        if self.kind == "slope":
            return self.lo * 1e-6, self.hi * 1e-6
        return 0.0, math.inf

    def to_dict(self) -> dict:
        d = {"lo": self.lo, "hi": self.hi, "kind": self.kind,
             "unit": (self.unit or "urad") if self.kind == "slope" else "cycles per footprint diameter"}
        if self.cls != "slope-rms":
            d["class"] = self.cls
            d["class_unit"] = self.unit
        return d


def parse_band(text: str, kind: str = "slope", cls: str = "slope-rms", unit: str = "") -> Band:
    """``"LO:HI"`` → Band (in the unit of the band kind, or of the class ``cls``). LO > HI,
    negative or non-numeric values are refused."""
    if kind not in BAND_KINDS:
        raise InputError(f"band kind {kind!r} unknown; choose slope or frequency")
    parts = str(text).split(":")
    if len(parts) != 2:
        raise InputError(f"band {text!r}: expected LO:HI, e.g. 1:1.5")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise InputError(f"band {text!r}: LO and HI must be numbers") from None
    if math.isnan(lo) or math.isnan(hi) or lo < 0:
        raise InputError(f"band {text!r}: need 0 <= LO <= HI")
    if lo > hi:
        raise InputError(f"band {text!r}: LO ({lo:g}) is greater than HI ({hi:g})")
    return Band(lo, hi, kind, cls, unit)


def make_error_surface(basis_name: str, n_terms: int, footprint, x, y, orthonormalize: bool = True,
                       band: Band | None = None, basis_params: dict | None = None):
    """The ErrorSurface for an analysis: basis from the registry, normalized by ``footprint``,
    orthonormalized over the nominal hits (x, y) when asked, restricted to the band's terms for
    a frequency band."""
    from .. import registry
    from ..api import ErrorSurface, orthonormalize as ortho

    factory = registry.get_basis(basis_name)
    try:
        basis = factory(int(n_terms), **(basis_params or {}))
    except TypeError as exc:
        raise InputError(f"basis {basis_name!r}: {exc}") from None
    T = ortho(basis, footprint, x, y, drop=True) if orthonormalize else np.eye(basis.n_terms)
    err = ErrorSurface(basis, footprint, T)
    if band is not None and band.kind == "frequency":
        sel = frequency_terms(err, band, f"basis {basis_name!r} with {n_terms} terms")
        err = ErrorSurface(basis, footprint, err.T[:, sel])
    return err


def frequency_terms(err, band: Band, what: str = "the basis") -> np.ndarray:
    """Columns of the error surface ``err`` whose frequency (cycles per footprint diameter) lies in
    the frequency band; AnalysisError naming ``what`` and the frequencies there are when none does."""
    f = err.frequencies()
    sel = np.flatnonzero((f >= band.lo - 1e-12) & (f <= band.hi + 1e-12))
    if sel.size == 0:
        avail = ", ".join(f"{v:g}" for v in sorted(set(np.round(f, 6))))
        raise AnalysisError(f"frequency band {band.lo:g}:{band.hi:g} cycles per footprint diameter holds no term of "
                            f"{what} (term frequencies: {avail})")
    return sel
