"""What the built-in classes share: which columns are the error, fitting a map to the space's
basis, and the words that say what was removed."""
from __future__ import annotations

import numpy as np

from surfvar.api import ClassSpace


def error_columns(space: ClassSpace, needs_slope: bool):
    """``(terms, uncapped)``: the error's columns a class bounds, and those it cannot (piston,
    when it is part of the error, has no slope: a slope class leaves it to the envelope)."""
    cols = space.error_terms
    if needs_slope and 0 in cols:
        return cols[cols != 0], np.array([0], dtype=np.intp)
    return cols, np.zeros(0, dtype=np.intp)


def fit(space: ClassSpace, x, y, e, w) -> np.ndarray:
    """Least-squares coefficients (all columns of the space) of the map ``e`` (mm) at points
    ``(x, y)`` with area weights ``w``."""
    B = space.err.design(x, y, derivatives=False)[0]
    sw = np.sqrt(np.asarray(w, float) / np.sum(w))
    return np.linalg.lstsq(B * sw[:, None], np.asarray(e, float) * sw, rcond=None)[0]


def removed(space: ClassSpace) -> str:
    return {(): "nothing removed (the piston is part of the error)", (0,): "piston removed",
            (0, 1, 2): "piston and tilt removed"}.get(tuple(space.free), f"columns {list(space.free)} removed")
