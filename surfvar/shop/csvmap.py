"""A measured map in CSV as a :class:`~surfvar.shop.grid.SurfaceMap`. Two layouts (docs/checking.md):

**Points** — a header row naming the columns, then one row per point::

    # optional comment lines
    x_mm,y_mm,z_nm
    -10.0,-10.0,12.5
    ...

``x``/``x_mm`` and ``y``/``y_mm`` in mm, the height column ``z``, ``sag`` or ``height`` with an
optional unit suffix (``_mm``, ``_um``, ``_nm``, ``_waves``); other columns are ignored. The points
must lie on a regular grid (any order; a grid point that is missing, or whose height is empty or
``nan``, has no data). Its coordinates are the surface's local frame (``meta["located"]``).

**Matrix** — no header row; comment lines ``# key: value`` may state ``units`` (mm, um, nm,
waves), ``pixel_mm`` (grid step, or ``pixel_x_mm`` and ``pixel_y_mm``), ``centre_mm: X, Y`` (where
the grid centre sits in the local frame) and ``wavelength_um`` (for waves); then one line per row of
the map, values separated by commas (or blanks). The first row is the top (+y), the first value of
a row its left (−x), as the map is displayed and as a Zemax Grid Sag file runs; an empty value or
``nan`` is no data.

The height unit comes from the file (column suffix, ``units:``) or from ``units`` (``--units``);
both given and different, or neither, is an error. ``waves`` are waves of surface height at
``wavelength_um`` (the file's, else the argument; a fringe is half a wave).
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from .grid import SurfaceMap

__all__ = ["read_csv_map", "UNITS", "unit_scale_mm"]

UNITS = ("mm", "um", "nm", "waves")
_UNIT_ALIASES = {"mm": "mm", "um": "um", "µm": "um", "micron": "um", "microns": "um", "nm": "nm", "waves": "waves",
                 "wave": "waves"}
_HEIGHT = re.compile(r"^(z|sag|height)(?:_(mm|um|µm|nm|waves))?$", re.IGNORECASE)
_COMMENT = re.compile(r"^\s*#\s*([A-Za-z_]+)\s*[:=]\s*(.*?)\s*$")


def unit_scale_mm(unit: str, wavelength_um: float | None, where: str) -> float:
    """mm per unit of height."""
    u = _UNIT_ALIASES.get(str(unit).strip().lower())
    if u is None:
        raise InputError(f"{where}: unit {unit!r} unknown; expected one of {', '.join(UNITS)}")
    if u == "waves":
        if wavelength_um is None or not wavelength_um > 0:
            raise InputError(f"{where}: heights in waves need the test wavelength (--wavelength UM or a "
                             "'# wavelength_um:' line)")
        return float(wavelength_um) * 1e-3
    return {"mm": 1.0, "um": 1e-3, "nm": 1e-6}[u]


def _number(tok: str, where: str) -> float:
    t = tok.strip()
    if t == "" or t.lower() in ("nan", "na", "nodata"):
        return np.nan
    try:
        v = float(t)
    except ValueError:
        raise InputError(f"{where}: {t!r} is not a number") from None
    if not np.isfinite(v):
        raise InputError(f"{where}: {t!r} is not a finite number (write nan or leave it empty for no data)")
    return v


def _is_number(tok: str) -> bool:
    t = tok.strip()
    if t == "" or t.lower() in ("nan", "na", "nodata"):
        return True
    try:
        float(t)
    except ValueError:
        return False
    return True


def _regular(values: np.ndarray, name: str, where: str) -> np.ndarray:
    """The regular grid (increasing) the coordinate values lie on."""
    u = np.unique(values)
    if u.size < 2:
        raise InputError(f"{where}: all points have the same {name}; a map needs a 2-D grid")
    step = float(np.min(np.diff(u)))
    n = int(round((u[-1] - u[0]) / step)) + 1
    g = u[0] + step * np.arange(n)
    idx = np.rint((u - u[0]) / step)
    if np.max(np.abs(u - (u[0] + step * idx))) > 1e-6 * max(step, 1e-12) + 1e-9 or n > 20000:
        raise InputError(f"{where}: the {name} values are not on a regular grid (step {step:g} mm does not divide "
                         "their spacings)")
    return g


def _split(line: str) -> list[str]:
    return line.split(",") if "," in line else line.split()


def read_csv_map(path, units: str | None = None, wavelength_um: float | None = None,
                 pixel_mm: float | None = None) -> SurfaceMap:
    """Read a CSV map in either layout (see the module docstring)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read the map ({exc})") from None
    lines = text.splitlines()
    header: dict = {}
    body = []
    for i, line in enumerate(lines, 1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            m = _COMMENT.match(s)
            if m:
                header[m.group(1).lower()] = (m.group(2), i)
            continue
        body.append((i, s))
    if not body:
        raise InputError(f"{p}: no data rows")
    wl = wavelength_um
    if "wavelength_um" in header:
        wl = _number(header["wavelength_um"][0], f"{p}:{header['wavelength_um'][1]}")
    first_line, first = body[0]
    tokens = [t.strip() for t in _split(first)]
    is_header = any(not _is_number(t) for t in tokens)
    file_unit = None
    if is_header:
        names = [t.lower() for t in tokens]
        def col(*opts):
            for o in opts:
                if o in names:
                    return names.index(o)
            return None
        ix, iy = col("x_mm", "x"), col("y_mm", "y")
        hz = [(j, _HEIGHT.match(t)) for j, t in enumerate(tokens) if _HEIGHT.match(t)]
        if ix is None or iy is None or not hz:
            raise InputError(f"{p}:{first_line}: header {first!r}: expected columns x_mm, y_mm and a height column "
                             "z (z_mm, z_um, z_nm, z_waves; or sag_*, height_*)")
        if len(hz) > 1:
            raise InputError(f"{p}:{first_line}: more than one height column ({', '.join(tokens[j] for j, _ in hz)})")
        iz, m = hz[0]
        file_unit = m.group(2)
        rows = []
        for ln, s in body[1:]:
            t = _split(s)
            if len(t) < len(tokens):
                raise InputError(f"{p}:{ln}: {len(t)} values, the header names {len(tokens)} columns")
            rows.append((_number(t[ix], f"{p}:{ln}"), _number(t[iy], f"{p}:{ln}"), _number(t[iz], f"{p}:{ln}")))
        if not rows:
            raise InputError(f"{p}: a header but no data rows")
        a = np.array(rows)
        if np.isnan(a[:, :2]).any():
            ln = body[1 + int(np.flatnonzero(np.isnan(a[:, :2]).any(axis=1))[0])][0]
            raise InputError(f"{p}:{ln}: x and y must be numbers")
        gx, gy = _regular(a[:, 0], "x", str(p)), _regular(a[:, 1], "y", str(p))
        z = np.full((gy.size, gx.size), np.nan)
        jx = np.rint((a[:, 0] - gx[0]) / (gx[1] - gx[0])).astype(int)
        jy = np.rint((a[:, 1] - gy[0]) / (gy[1] - gy[0])).astype(int)
        if np.unique(jy * gx.size + jx).size != jx.size:
            raise InputError(f"{p}: some grid point is given twice")
        z[jy, jx] = a[:, 2]
        located = True
        x, y = gx, gy
        centre = None
    else:
        if "units" in header:
            file_unit = header["units"][0]
        rows = []
        for ln, s in body:
            rows.append([_number(t, f"{p}:{ln}") for t in _split(s)])
        widths = {len(r) for r in rows}
        if len(widths) != 1:
            n0 = len(rows[0])
            ln = next(body[i][0] for i, r in enumerate(rows) if len(r) != n0)
            raise InputError(f"{p}:{ln}: rows of different lengths (the first has {n0} values)")
        zf = np.array(rows, float)            # row 0 = top (+y)
        if min(zf.shape) < 2:
            raise InputError(f"{p}: a {zf.shape[0]}×{zf.shape[1]} matrix is not a map")
        pxh = header.get("pixel_x_mm", header.get("pixel_mm"))
        pyh = header.get("pixel_y_mm", header.get("pixel_mm"))
        if pixel_mm is not None:
            px = py = float(pixel_mm)
        elif pxh is not None and pyh is not None:
            px = _number(pxh[0], f"{p}:{pxh[1]}")
            py = _number(pyh[0], f"{p}:{pyh[1]}")
        else:
            raise InputError(f"{p}: a matrix map needs its grid step: a '# pixel_mm: STEP' line or --pixel MM")
        if not (px > 0 and py > 0):
            raise InputError(f"{p}: the grid step must be positive (got {px:g}, {py:g} mm)")
        ny, nx = zf.shape
        x = (np.arange(nx) - (nx - 1) / 2.0) * px
        y = (np.arange(ny) - (ny - 1) / 2.0) * py
        z = zf[::-1].copy()
        centre = None
        located = False
        if "centre_mm" in header or "center_mm" in header:
            v, ln = header.get("centre_mm", header.get("center_mm"))
            parts = [t for t in re.split(r"[,\s]+", v.strip()) if t]
            if len(parts) != 2:
                raise InputError(f"{p}:{ln}: centre_mm needs two numbers X, Y")
            centre = (_number(parts[0], f"{p}:{ln}"), _number(parts[1], f"{p}:{ln}"))
            x, y = x + centre[0], y + centre[1]
            located = True
    if units is not None and file_unit is not None and _UNIT_ALIASES.get(units.lower()) != _UNIT_ALIASES.get(file_unit.lower()):
        raise InputError(f"{p}: the file states heights in {file_unit}, --units says {units}; drop one")
    unit = units or file_unit
    if unit is None:
        raise InputError(f"{p}: the height unit is not stated: name the column z_um / z_nm / z_mm / z_waves, add "
                         "a '# units: nm' line, or give --units")
    scale = unit_scale_mm(unit, wl, str(p))
    meta = {"format": "csv-points" if is_header else "csv-matrix", "source": str(p), "located": located,
            "unit_in_file": file_unit, "unit": _UNIT_ALIASES[unit.lower()], "wavelength_um": wl,
            "pixel_mm": [float(x[1] - x[0]), float(y[1] - y[0])]}
    return SurfaceMap(x, y, z * scale, meta=meta)
