"""``height-rms``: the errors whose RMS height over the footprint, in a band of spatial
frequencies, is at most σ — the band-limited RMS of a PSD specification.

The band (``--frequency LO:HI``, cycles per footprint diameter; default every term) selects the
basis terms whose frequency lies in it (Zernike radial order n counts as n/2 cycles per
diameter); LO:HI of the band itself is the RMS height in nm. The basis is orthonormal over the
footprint (uniform area), so the RMS height of the selected terms is the norm of their
coefficients: the class is the ball ``‖a‖ ≤ σ``.
"""
from __future__ import annotations

import math

import numpy as np

from surfvar.api import AnalysisError, ClassSpace, EllipsoidClass

from .common import error_columns, fit, removed


class HeightRMS:
    """The ``height-rms`` class family (LO:HI in nm; option ``frequency``: (lo, hi) cycles per
    footprint diameter)."""

    name = "height-rms"
    unit = "nm"
    quantity = "band RMS height"

    def bind(self, space: ClassSpace, lo: float, hi: float, options=None) -> "HeightRMSBand":
        return HeightRMSBand(space, lo, hi, options)


class HeightRMSBand(EllipsoidClass):
    name = "height-rms"
    unit = "nm"
    quantity = "band RMS height"
    scale = 1e-6

    def __init__(self, space: ClassSpace, lo: float, hi: float, options=None):
        options = dict(options or {})
        cols, _ = error_columns(space, needs_slope=False)
        band = options.get("frequency")
        f = space.frequencies()
        if band is not None:
            flo, fhi = float(band[0]), float(band[1])
            cols = cols[(f[cols] >= flo - 1e-12) & (f[cols] <= fhi + 1e-12)]
            if cols.size == 0:
                avail = ", ".join(f"{v:g}" for v in sorted(set(np.round(f[space.error_terms], 6))))
                raise AnalysisError(f"height-rms: the frequency band {flo:g}:{fhi:g} cycles per footprint diameter "
                                    f"holds no error term of the basis (term frequencies: {avail})")
            options["frequency"] = [flo, fhi]
        self._band = band
        self._setup(space, lo, hi, cols, np.eye(cols.size), options)

    def value(self, x, y, e, w) -> float:
        a = fit(self.space, x, y, e, w)[self.terms]
        return self.measure_coefficients(a)

    def words(self) -> dict:
        hi = "∞" if math.isinf(self.hi) else f"{self.hi:g}"
        if self._band is None:
            band = "every term of the basis"
        else:
            d = self.space.diameter
            band = (f"{self._band[0]:g}–{self._band[1]:g} cycles per footprint diameter "
                    f"({self._band[0] / d:.3g}–{self._band[1] / d:.3g} cycles/mm)")
        return {"summary": f"band RMS height ≤ {hi} nm over the footprint ({band}), {removed(self.space)}",
                "definition": f"RMS over the beam footprint (uniform area) of the error's terms in {band}, after "
                              f"the alignment fit ({removed(self.space)})",
                "drawing_note": f"RMS height ≤ {hi} nm in {band} ({removed(self.space)})"}
