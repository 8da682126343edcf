"""Zemax Grid Sag ``.DAT`` files: :func:`read_grid_sag` and :func:`write_grid_sag`.

Layout (OpticStudio's sequential Grid Sag surface; docs/formats-shop.md)::

    ! comment lines start with '!'
    nx ny delx dely unitflag xdec ydec
    z dz/dx dz/dy d2z/dxdy [nodata]          <- nx*ny lines

unitflag 0 mm, 1 cm, 2 in, 3 m (delx, dely, xdec, ydec and z in that unit; dz/dx, dz/dy
dimensionless; d2z/dxdy per that unit). The first data line is the -x, +y corner, then left to
right (x increasing), then the next row down (y decreasing). nodata 1 marks a point without data
(its z is written 0). Node (c, r) of the file (column c, data row r, both from 0) is at
``x = xdec + (c - (nx-1)/2) delx``, ``y = ydec + ((ny-1)/2 - r) dely`` in the surface's local
frame. A file whose derivative columns are all 0 carries no derivatives: OpticStudio then
estimates them, and so does :class:`~surfvar.shop.grid.SurfaceMap`.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import InputError
from .grid import SurfaceMap

__all__ = ["read_grid_sag", "write_grid_sag", "render_grid_sag", "parse_grid_sag", "locate_file", "fold_for_grid_sag",
           "UNIT_FLAGS", "MIN_POINTS", "GRID_SAG_BASE_KINDS", "GRID_SAG_ASPHERE_TERMS"]

#: unitflag -> (name, mm per unit)
UNIT_FLAGS = {0: ("mm", 1.0), 1: ("cm", 10.0), 2: ("in", 25.4), 3: ("m", 1000.0)}
_UNIT_OF_NAME = {name: (flag, s) for flag, (name, s) in UNIT_FLAGS.items()}
#: the fewest nodes per axis OpticStudio accepts in a Grid Sag file
MIN_POINTS = 5
#: shape kinds OpticStudio's Grid Sag surface can have as its base (an even asphere, PARM 1..8)
GRID_SAG_BASE_KINDS = ("plane", "sphere", "conic", "even_asphere")
GRID_SAG_ASPHERE_TERMS = 8


def _ascii(text: str) -> str:
    text = str(text).replace("µ", "u").replace("λ", "lambda").replace("′", "'").replace("−", "-")
    return text.encode("ascii", "replace").decode("ascii").replace("\r", " ").replace("\n", " ")


def _num(v: float) -> str:
    return repr(float(v))


def render_grid_sag(m: SurfaceMap, unit: str = "mm", comments: Iterable[str] = ()) -> str:
    """The text of a Grid Sag file for ``m`` (CRLF line ends; see :func:`write_grid_sag`)."""
    if unit not in _UNIT_OF_NAME:
        raise InputError(f"write_grid_sag: unit {unit!r} unknown (expected one of {', '.join(_UNIT_OF_NAME)})")
    if m.nx < MIN_POINTS or m.ny < MIN_POINTS:
        raise InputError(f"write_grid_sag: a {m.nx} x {m.ny} grid; OpticStudio's Grid Sag needs at least "
                         f"{MIN_POINTS} x {MIN_POINTS} points")
    flag, s = _UNIT_OF_NAME[unit]
    xc, yc = m.centre
    zx, zy, zxy = m.derivatives()
    lines = [f"! {_ascii(c)}" for c in comments]
    lines.append(f"{m.nx} {m.ny} {_num(m.dx / s)} {_num(m.dy / s)} {flag} {_num(xc / s)} {_num(yc / s)}")
    # rows from +y down, each from -x to +x
    z = m.z[::-1]
    cols = [z / s, zx[::-1], zy[::-1], zxy[::-1] * s]
    ok = np.isfinite(z)
    nodata = not bool(ok.all())
    for r in range(m.ny):
        for c in range(m.nx):
            if not ok[r, c]:
                lines.append("0 0 0 0 1")
                continue
            vals = [a[r, c] for a in cols]
            vals = [v if math.isfinite(v) else 0.0 for v in vals]
            lines.append(" ".join(_num(v) for v in vals) + (" 0" if nodata else ""))
    return "\r\n".join(lines) + "\r\n"


def write_grid_sag(path, m: SurfaceMap, unit: str = "mm", comments: Iterable[str] = ()) -> Path:
    """Write ``m`` as a Zemax Grid Sag ``.DAT`` file, atomically.

    Parameters
    ----------
    path : str or Path
    m : SurfaceMap
        The sag map (local frame, mm). Its derivatives are written when it has them, else the
        finite-difference estimates the interpolant uses, so that OpticStudio and surfvar
        interpolate the same numbers. Nodes without data get ``0 0 0 0 1``.
    unit : {"mm", "cm", "in", "m"}
        The file's unit (unitflag 0, 1, 2, 3).
    comments : iterable of str
        ``!`` comment lines at the top (ASCII; other characters are replaced).

    Returns
    -------
    Path
    """
    from ..native import atomic_write_text

    text = render_grid_sag(m, unit, comments)
    p = Path(path)
    try:
        atomic_write_text(p, text)
    except OSError as exc:
        raise InputError(f"{p}: cannot write file ({exc.strerror or exc})") from None
    return p


def _numbers(tokens: list[str], where: str, what: str) -> list[float]:
    out = []
    for t in tokens:
        try:
            v = float(t)
        except ValueError:
            raise InputError(f"{where}: {what}: {t!r} is not a number") from None
        if not math.isfinite(v):
            raise InputError(f"{where}: {what}: {t!r} is not a finite number")
        out.append(v)
    return out


def parse_grid_sag(text: str, source: str = "<grid sag>") -> SurfaceMap:
    """The :class:`SurfaceMap` of a Grid Sag file's text (``source`` names it in errors)."""
    comments: list[str] = []
    header = None
    rows: list[list[float]] = []
    lines_of_rows: list[int] = []
    for no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("!"):
            comments.append(line[1:].strip())
            continue
        where = f"{source}:{no}"
        toks = line.split()
        if header is None:
            if len(toks) != 7:
                raise InputError(f"{where}: Grid Sag header must be 'nx ny delx dely unitflag xdec ydec' "
                                 f"(7 numbers), got {len(toks)}: {line[:60]!r}")
            v = _numbers(toks, where, "header")
            nx, ny, flag = v[0], v[1], v[4]
            for name, n in (("nx", nx), ("ny", ny)):
                if n != int(n) or n < 2:
                    raise InputError(f"{where}: Grid Sag header: {name} = {toks[0 if name == 'nx' else 1]} must be "
                                     "an integer >= 2")
            if flag not in UNIT_FLAGS:
                raise InputError(f"{where}: Grid Sag header: unitflag {toks[4]} unknown (0 mm, 1 cm, 2 in, 3 m)")
            if not (v[2] > 0 and v[3] > 0):
                raise InputError(f"{where}: Grid Sag header: delx, dely must be > 0, got {toks[2]}, {toks[3]}")
            header = (int(nx), int(ny), v[2], v[3], int(flag), v[5], v[6], no)
            continue
        if len(toks) not in (4, 5):
            raise InputError(f"{where}: Grid Sag data line must be 'z dz/dx dz/dy d2z/dxdy [nodata]' (4 or 5 "
                             f"numbers), got {len(toks)}")
        v = _numbers(toks, where, "data")
        if len(toks) == 5 and v[4] not in (0.0, 1.0):
            raise InputError(f"{where}: Grid Sag nodata flag must be 0 or 1, got {toks[4]}")
        rows.append(v if len(v) == 5 else v + [0.0])
        lines_of_rows.append(no)
    if header is None:
        raise InputError(f"{source}: no Grid Sag header ('nx ny delx dely unitflag xdec ydec'): empty file or "
                         "comments only")
    nx, ny, delx, dely, flag, xdec, ydec, hline = header
    n = nx * ny
    if len(rows) != n:
        where = f"{source}:{lines_of_rows[n]}" if len(rows) > n else source
        raise InputError(f"{where}: the header (line {hline}) announces {nx} x {ny} = {n} data lines, the file has "
                         f"{len(rows)}" + (" (truncated?)" if len(rows) < n else ""))
    unit, s = UNIT_FLAGS[flag]
    a = np.array(rows, dtype=float).reshape(ny, nx, 5)[::-1]      # row 0 = -y
    nod = a[..., 4] == 1.0
    z = np.where(nod, np.nan, a[..., 0] * s)
    ok = ~nod
    derivs = a[..., 1:4][ok]
    x = xdec * s + (np.arange(nx) - (nx - 1) / 2.0) * delx * s
    y = ydec * s + (np.arange(ny) - (ny - 1) / 2.0) * dely * s
    meta = {"format": "grid-sag", "source": source, "unit": unit, "comments": comments}
    if derivs.size == 0 or not np.any(derivs != 0.0):
        return SurfaceMap(x, y, z, meta={**meta, "derivatives": "estimated (the file's are all 0)"})
    zx = np.where(nod, np.nan, a[..., 1])
    zy = np.where(nod, np.nan, a[..., 2])
    zxy = np.where(nod, np.nan, a[..., 3] / s)
    return SurfaceMap(x, y, z, zx, zy, zxy, meta={**meta, "derivatives": "from the file"})


def read_grid_sag(path) -> SurfaceMap:
    """Read a Zemax Grid Sag ``.DAT`` file (see the module docstring).

    Returns
    -------
    SurfaceMap
        In mm, local frame; ``meta``: ``format``, ``source``, ``unit`` (the file's), ``comments``
        (the ``!`` lines), ``derivatives`` (from the file, or estimated when its columns are 0).

    Raises
    ------
    InputError
        Unreadable file, a malformed header or data line (named ``file:line``), a data count
        that does not match ``nx * ny``.
    """
    from ..importing import read_text

    p = Path(path)
    text, _ = read_text(p)
    return parse_grid_sag(text, str(p))


def locate_file(name: str, folder) -> Path | None:
    """The data file a prescription names (a Grid Sag ``.DAT``, a CODE V INT file): ``name`` as
    given (absolute, or relative to ``folder``, the prescription's folder), else its last path
    component in ``folder`` (a Windows path written on another machine), else the same
    case-insensitively (``x.DAT`` for ``x.dat``); None when none exists."""
    from pathlib import PureWindowsPath

    folder = Path(folder)
    raw = Path(name)
    cands = [raw if raw.is_absolute() else folder / raw]
    base = PureWindowsPath(name).name if "\\" in name else raw.name
    cands.append(folder / base)
    for c in cands:
        if c.is_file():
            return c
    try:
        low = base.lower()
        for c in sorted(folder.iterdir()):
            if c.name.lower() == low and c.is_file():
                return c
    except OSError:
        pass
    return None


def fold_for_grid_sag(shape, error, x, y, meta: dict | None = None):
    """A Zemax-writable Grid Sag shape equal to ``shape + error`` on the grid ``x``, ``y``.

    OpticStudio's Grid Sag base is an even asphere, so a base of another kind (an XY polynomial,
    Zernike sag, ...) keeps only its base conic and the rest of its departure goes into the grid
    with the error: ``grid = shape - conic + error``, sampled with exact first derivatives
    (:func:`surfvar.shop.grid.sample_shape`). A plane / sphere / conic / even-asphere base (at
    most 8 terms) stays the base and the grid holds the error alone. ``error`` may be None.
    """
    from ..shapes import Conic, GridSagShape, Plane

    kind = shape.kind
    fits = kind in GRID_SAG_BASE_KINDS and (kind != "even_asphere"
                                            or len(shape.coefficients) <= GRID_SAG_ASPHERE_TERMS)
    if fits:
        base = shape
    elif shape.base_curvature == 0.0 and shape.base_conic == 0.0:
        base = Plane()
    else:
        base = Conic(curvature=shape.base_curvature, conic=shape.base_conic)

    def departure(X, Y):
        z, zx, zy = (0.0, 0.0, 0.0) if fits else tuple(
            a - b for a, b in zip(shape.sag_gradient(X, Y), base.sag_gradient(X, Y)))
        if error is not None:
            ez, ex, ey = error.sag_gradient(X, Y)
            z, zx, zy = z + ez, zx + ex, zy + ey
        shape_ = np.shape(X)
        return tuple(np.broadcast_to(np.asarray(a, float), shape_) for a in (z, zx, zy))

    from .grid import sample_shape

    return GridSagShape(base, sample_shape(departure, x, y, meta=meta))
