"""``slope-rms``: the errors whose SlopeRMS over the footprint is at most S (the paper's band).

SlopeRMS here is the RMS of |∇e| over the beam footprint with **uniform area weight** (the map
grid inside the footprint), of the error as an optician's software reports it: after the
least-squares piston (and, with ``--alignment piston-tilt``, tilt) fit over the footprint. It is
the quantity an interferometer or deflectometer map gives; the paper's Eq. 8 (the RMS over ray
hits, F·R − 1 in the denominator) is what ``--envelope paper`` uses. The class is the ellipsoid
``aᵀ G a ≤ S²`` over the error's terms, G the slope Gram matrix over the grid, so its maxima have
closed forms; piston (alignment ``none``) has no slope and is left to the envelope.
"""
from __future__ import annotations

import math

import numpy as np

from surfvar.api import ClassSpace, EllipsoidClass

from .common import error_columns, fit, removed


class SlopeRMS:
    """The ``slope-rms`` class family (LO:HI in µrad)."""

    name = "slope-rms"
    unit = "urad"
    quantity = "SlopeRMS"

    def bind(self, space: ClassSpace, lo: float, hi: float, options=None) -> "SlopeRMSBand":
        return SlopeRMSBand(space, lo, hi, options)


class SlopeRMSBand(EllipsoidClass):
    name = "slope-rms"
    unit = "urad"
    quantity = "SlopeRMS"
    scale = 1e-6

    def __init__(self, space: ClassSpace, lo: float, hi: float, options=None):
        terms, uncapped = error_columns(space, needs_slope=True)
        Bx, By = space.Bx[:, terms], space.By[:, terms]
        G = (Bx.T @ Bx + By.T @ By) / space.x.size
        self._setup(space, lo, hi, terms, G, options, uncapped)

    def value(self, x, y, e, w) -> float:
        a = fit(self.space, x, y, e, w)[self.terms]
        return self.measure_coefficients(a)

    def words(self) -> dict:
        hi = "∞" if math.isinf(self.hi) else f"{self.hi:g}"
        return {"summary": f"SlopeRMS ≤ {hi} µrad over the footprint, {removed(self.space)}",
                "definition": "RMS of |∇e| over the beam footprint, uniform area weight, of the error after its "
                              f"least-squares alignment fit over the footprint ({removed(self.space)}); e in the "
                              "span of the analysis basis",
                "drawing_note": f"Slope error RMS ≤ {hi} µrad over the footprint ({removed(self.space)})"}
