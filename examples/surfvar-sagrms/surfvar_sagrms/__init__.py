"""``sag-rms``: the errors whose RMS height over the footprint (uniform area, after the alignment
fit) is at most HI nm — an example of a third-party admissible class for the guaranteed envelope.

The space's basis is orthonormal over the footprint grid, so the RMS height of an error is the
norm of its coefficients on the error's columns: the class is a ball, which
:class:`surfvar.api.EllipsoidClass` turns into every closed form the envelope needs (slope bound
per ray, Monte Carlo draw, dictionary form). Only the public API is used.
"""
from __future__ import annotations

import numpy as np

from surfvar.api import ClassSpace, EllipsoidClass


class SagRMS:
    """The class family (LO:HI in nm)."""

    name = "sag-rms"
    unit = "nm"
    quantity = "RMS height"

    def bind(self, space: ClassSpace, lo: float, hi: float, options=None) -> "SagRMSBand":
        return SagRMSBand(space, lo, hi, options)


class SagRMSBand(EllipsoidClass):
    name = "sag-rms"
    unit = "nm"
    quantity = "RMS height"
    scale = 1e-6                     # nm -> mm

    def __init__(self, space: ClassSpace, lo: float, hi: float, options=None):
        cols = np.asarray(space.error_terms, dtype=np.intp)
        self._setup(space, lo, hi, cols, np.eye(cols.size), options)

    def value(self, x, y, e, w) -> float:
        """The class's measure (nm) of a map ``e`` (mm) sampled at ``(x, y)`` with area weights w."""
        B = self.space.err.design(x, y, derivatives=False)[0]
        sw = np.sqrt(np.asarray(w, float) / np.sum(w))
        a = np.linalg.lstsq(B * sw[:, None], np.asarray(e, float) * sw, rcond=None)[0]
        return self.measure_coefficients(a[self.terms])

    def words(self) -> dict:
        return {"summary": f"RMS height ≤ {self.hi:g} nm over the footprint",
                "definition": "RMS over the beam footprint (uniform area) of the error after its alignment fit",
                "drawing_note": f"RMS height ≤ {self.hi:g} nm over the clear aperture"}
