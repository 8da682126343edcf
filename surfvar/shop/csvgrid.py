"""The CSV grid ``surfvar export --format csv`` writes: a header of ``#`` lines, then one row per
grid node.

Layout (docs/formats-shop.md)::

    # surfvar export: upper map
    # key: value                       <- W, band, class, alignment, units, frame, sign, ...
    x_mm,y_mm,z_um,in_footprint
    -51.5,-48.1,nan,0                  <- rows with y increasing, x increasing within a row

``z_um`` is the sag in µm along the surface's local +z (``nan`` where there is no data);
``in_footprint`` is 1 on the beam footprint, 0 on the margin the maps extend over for
interpolation (and on nodes without data).
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import InputError
from .grid import SurfaceMap

__all__ = ["render_csv_grid", "write_csv_grid", "COLUMNS"]

COLUMNS = ("x_mm", "y_mm", "z_um", "in_footprint")


def _clean(text) -> str:
    return str(text).replace("\r", " ").replace("\n", " ")


def render_csv_grid(m: SurfaceMap, header: Iterable[tuple[str, object]], in_footprint=None, title: str = "") -> str:
    """The CSV text of ``m``: ``# title``, ``# key: value`` lines, the column names, the rows."""
    foot = np.ones(m.z.shape, bool) if in_footprint is None else np.asarray(in_footprint, bool)
    if foot.shape != m.z.shape:
        raise InputError(f"write_csv_grid: footprint mask shape {foot.shape} != {m.z.shape}")
    lines = [f"# {_clean(title)}"] if title else []
    lines += [f"# {_clean(k)}: {_clean(v)}" for k, v in header]
    lines.append(",".join(COLUMNS))
    xs = [repr(float(v)) for v in m.x]
    z_um = m.z * 1e3
    for j in range(m.ny):
        yv = repr(float(m.y[j]))
        for i in range(m.nx):
            z = float(z_um[j, i])
            lines.append(f"{xs[i]},{yv},{z!r},{int(bool(foot[j, i]) and np.isfinite(z))}")
    return "\n".join(lines) + "\n"


def write_csv_grid(path, m: SurfaceMap, header: Iterable[tuple[str, object]], in_footprint=None,
                   title: str = "") -> Path:
    """Write ``m`` as a CSV grid (see the module docstring), atomically."""
    from ..native import atomic_write_text

    p = Path(path)
    try:
        atomic_write_text(p, render_csv_grid(m, header, in_footprint, title))
    except OSError as exc:
        raise InputError(f"{p}: cannot write file ({exc.strerror or exc})") from None
    return p
