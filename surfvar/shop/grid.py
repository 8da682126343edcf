"""``SurfaceMap``: a sag map on a regular grid in a surface's local frame (mm).

Provisional copy of the interface part A of issue 23 (branch wip-export) defines in this module;
when that branch is merged its version replaces this one.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

__all__ = ["SurfaceMap"]


@dataclass(frozen=True)
class SurfaceMap:
    """``z[iy, ix]`` (mm, NaN = no data) at ``(x[ix], y[iy])`` (mm, strictly increasing, evenly
    spaced), sag along the surface's local +z; ``meta`` says where it came from."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        x = np.asarray(self.x, float)
        y = np.asarray(self.y, float)
        z = np.asarray(self.z, float)
        if x.ndim != 1 or y.ndim != 1 or z.shape != (y.size, x.size):
            raise InputError(f"surface map: z must have shape (ny, nx) = ({y.size}, {x.size}), got {z.shape}")
        if x.size < 2 or y.size < 2 or np.any(np.diff(x) <= 0) or np.any(np.diff(y) <= 0):
            raise InputError("surface map: x and y must each hold at least 2 strictly increasing values")
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "z", z)
