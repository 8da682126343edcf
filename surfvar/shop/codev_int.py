"""CODE V INT grid files (interferogram / surface deformation): :func:`read_int`, :func:`write_int`.

Layout as surfvar reads and writes it (docs/formats-shop.md)::

    ! comment lines start with '!'
    title line (at most 80 characters)
    GRD nx ny SUR WVL <um> SSZ <integers per wave> NDA <no-data integer>
    nx*ny integers, free format

value (µm) = integer * WVL / SSZ; an integer equal to NDA marks a point without data. ``SUR``
is a surface deformation (sag along the surface's local +z); ``WFR`` (wavefront) and ``FIL``
(filter) grids are not surfaces and are refused by default.

Choices where public readers disagree (both tested with an asymmetric map):

* ``GRD nx ny`` gives the number of **columns (x) first**, then rows (y);
* the first row of integers is the **+y** edge, each row from -x to +x, rows going down to -y
  -- the Zemax Grid Sag order, and the raster order of an interferogram picture seen along -z.

The file has no lateral scale. :func:`read_int` takes the nodes' extent (mm, local frame) from the
caller, or from the ``! surfvar extent_mm: xmin xmax ymin ymax`` comment :func:`write_int` adds.
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ..errors import InputError
from .grid import SurfaceMap

__all__ = ["read_int", "write_int", "render_int", "parse_int", "MAX_COUNT", "DEFAULT_NODATA", "EXTENT_COMMENT"]

#: largest |integer| the writer uses (CODE V's INT integers are 16-bit in the oldest readers)
MAX_COUNT = 32766
#: the no-data integer the writer uses
DEFAULT_NODATA = 32767
#: the comment the writer adds and the reader understands: the nodes' extent in mm
EXTENT_COMMENT = "surfvar extent_mm:"
_TYPES = ("SUR", "WFR", "FIL")
_EXTENT_RE = re.compile(r"^surfvar\s+extent_mm:\s*(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s*$", re.I)


def _ascii(text: str) -> str:
    text = str(text).replace("µ", "u").replace("λ", "lambda").replace("−", "-")
    return text.encode("ascii", "replace").decode("ascii").replace("\r", " ").replace("\n", " ")


def render_int(m: SurfaceMap, wavelength_um: float, title: str = "", comments: Iterable[str] = (),
               ssz: int | None = None, nodata: int = DEFAULT_NODATA) -> tuple[str, dict]:
    """The text of an INT file for ``m`` and what was chosen: ``{"ssz", "resolution_um",
    "max_abs_um"}`` (see :func:`write_int`)."""
    if not (wavelength_um > 0 and math.isfinite(wavelength_um)):
        raise InputError(f"write_int: wavelength must be > 0 µm, got {wavelength_um!r}")
    z_um = m.z * 1e3
    ok = np.isfinite(z_um)
    peak = float(np.max(np.abs(z_um[ok]))) if ok.any() else 0.0
    if ssz is None:
        ssz = int(math.floor(MAX_COUNT * wavelength_um / peak)) if peak > 0 else 10000
        ssz = max(1, min(ssz, 2 ** 31 - 1))
    ssz = int(ssz)
    if ssz < 1:
        raise InputError(f"write_int: SSZ must be a positive integer, got {ssz}")
    counts = np.where(ok, np.rint(np.where(ok, z_um, 0.0) * ssz / wavelength_um), nodata)
    real = counts[ok]
    if real.size and (np.max(np.abs(real)) >= abs(nodata) or np.any(real == nodata)):
        raise InputError(f"write_int: SSZ {ssz} makes the largest value {int(np.max(np.abs(real)))} counts, not "
                         f"below the no-data value {nodata}; give a smaller SSZ")
    t = _ascii(title or m.meta.get("title", "") or "surfvar deformation")[:80]
    x0, x1, y0, y1 = m.extent
    lines = [f"! {_ascii(c)}" for c in comments]
    lines.append(f"! {EXTENT_COMMENT} {x0!r} {x1!r} {y0!r} {y1!r}")
    lines.append(t)
    lines.append(f"GRD {m.nx} {m.ny} SUR WVL {wavelength_um!r} SSZ {ssz} NDA {nodata}")
    rows = counts[::-1].astype(np.int64)          # first row = +y
    per = 10
    for r in range(m.ny):
        row = rows[r]
        for k in range(0, m.nx, per):
            lines.append(" ".join(str(int(v)) for v in row[k:k + per]))
    info = {"ssz": ssz, "resolution_um": wavelength_um / ssz, "max_abs_um": peak}
    return "\r\n".join(lines) + "\r\n", info


def write_int(path, m: SurfaceMap, wavelength_um: float, title: str = "", comments: Iterable[str] = (),
              ssz: int | None = None, nodata: int = DEFAULT_NODATA) -> dict:
    """Write ``m`` as a CODE V INT surface-deformation grid, atomically.

    Parameters
    ----------
    path : str or Path
    m : SurfaceMap
        The deformation (mm, local frame); NaN nodes get the no-data integer.
    wavelength_um : float
        WVL: the integers count 1/SSZ of this wavelength (µm).
    title : str
        The title line (cut to 80 characters, ASCII).
    comments : iterable of str
        ``!`` lines at the top; an ``! surfvar extent_mm: ...`` line with the nodes' extent is
        always added (the INT format has no lateral scale).
    ssz : int, optional
        Integers per wave; default the largest that keeps every |integer| <= :data:`MAX_COUNT`
        (a quantization step of max|z| / 32766).
    nodata : int

    Returns
    -------
    dict
        ``path``, ``ssz``, ``resolution_um`` (WVL / SSZ), ``max_abs_um``.
    """
    from ..native import atomic_write_text

    text, info = render_int(m, wavelength_um, title, comments, ssz, nodata)
    p = Path(path)
    try:
        atomic_write_text(p, text)
    except OSError as exc:
        raise InputError(f"{p}: cannot write file ({exc.strerror or exc})") from None
    return {"path": p, **info}


def _grd(toks: list[str], where: str) -> dict:
    """The GRD line's fields."""
    if len(toks) < 3:
        raise InputError(f"{where}: GRD line must be 'GRD nx ny SUR|WFR|FIL WVL <um> SSZ <n> NDA <n>'")
    out = {"nnb": False, "xsc": 1.0}
    try:
        out["nx"], out["ny"] = int(toks[1]), int(toks[2])
    except ValueError:
        raise InputError(f"{where}: GRD: nx, ny must be integers, got {toks[1]!r} {toks[2]!r}") from None
    if out["nx"] < 2 or out["ny"] < 2:
        raise InputError(f"{where}: GRD: nx, ny must be >= 2, got {out['nx']} {out['ny']}")
    i = 3
    while i < len(toks):
        w = toks[i].upper()
        if w in _TYPES:
            out["type"] = w
            i += 1
        elif w in ("NNB", "NNR"):
            out["nnb"] = True
            i += 1
        elif w in ("WVL", "SSZ", "NDA", "XSC"):
            if i + 1 >= len(toks):
                raise InputError(f"{where}: GRD: {w} needs a value")
            try:
                v = float(toks[i + 1])
            except ValueError:
                raise InputError(f"{where}: GRD: {w} {toks[i + 1]!r} is not a number") from None
            out[w.lower()] = v
            i += 2
        else:
            raise InputError(f"{where}: GRD: unknown word {toks[i]!r} (expected SUR/WFR/FIL, WVL, SSZ, NDA, "
                             "NNB, XSC)")
    for need in ("type", "wvl", "ssz"):
        if need not in out:
            raise InputError(f"{where}: GRD line has no {need.upper()} "
                             f"({'SUR, WFR or FIL' if need == 'type' else 'value'} expected)")
    if not out["wvl"] > 0:
        raise InputError(f"{where}: GRD: WVL must be > 0 µm, got {out['wvl']:g}")
    if out["ssz"] == 0:
        raise InputError(f"{where}: GRD: SSZ must not be 0")
    if out["xsc"] != 1.0:
        raise InputError(f"{where}: GRD: XSC {out['xsc']:g} (unequal x and y spacing) is not supported")
    return out


def parse_int(text: str, source: str = "<INT>", extent: Sequence[float] | None = None,
              accept: Sequence[str] = ("SUR",)) -> SurfaceMap:
    """The :class:`SurfaceMap` (mm) of an INT file's text; see :func:`read_int`."""
    comments: list[str] = []
    title = None
    grd = None
    counts: list[str] = []
    count_lines: list[int] = []
    for no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if grd is None and line.startswith("!"):
            comments.append(line[1:].strip())
            continue
        if grd is None and not line:
            continue
        where = f"{source}:{no}"
        toks = line.split()
        if grd is None and toks and toks[0].upper() == "GRD":
            grd = _grd(toks, where)
            grd["line"] = no
            continue
        if grd is None and toks and toks[0].upper() == "ZFR":
            raise InputError(f"{where}: a ZFR (Fringe Zernike) INT file; surfvar reads GRD grids only")
        if grd is None:
            if title is not None:
                raise InputError(f"{where}: expected the GRD line after the title {title!r}, got {line[:40]!r}")
            title = line
            continue
        if line.startswith("!"):
            continue
        counts.extend(toks)
        count_lines.extend([no] * len(toks))
    if grd is None:
        raise InputError(f"{source}: no GRD line ('GRD nx ny SUR WVL <um> SSZ <n> NDA <n>'): not a CODE V INT grid")
    if grd["type"] not in accept:
        raise InputError(f"{source}:{grd['line']}: a {grd['type']} grid ("
                         f"{'wavefront' if grd['type'] == 'WFR' else 'filter'}), not a surface deformation (SUR)")
    nx, ny = grd["nx"], grd["ny"]
    n = nx * ny
    if len(counts) != n:
        where = f"{source}:{count_lines[n]}" if len(counts) > n else source
        raise InputError(f"{where}: GRD (line {grd['line']}) announces {nx} x {ny} = {n} values, the file has "
                         f"{len(counts)}" + (" (truncated?)" if len(counts) < n else ""))
    try:
        vals = np.array([int(c) for c in counts], dtype=np.int64)
    except ValueError:
        bad = next(i for i, c in enumerate(counts) if not re.fullmatch(r"[-+]?\d+", c))
        raise InputError(f"{source}:{count_lines[bad]}: INT values must be integers, got {counts[bad]!r}") from None
    nda = grd.get("nda")
    grid = vals.reshape(ny, nx)[::-1].astype(float)      # row 0 = -y
    nod = grid == nda if nda is not None else np.zeros_like(grid, bool)
    z = np.where(nod, np.nan, grid * grd["wvl"] / grd["ssz"] * 1e-3)
    if extent is None:
        for c in comments:
            mm = _EXTENT_RE.match(c)
            if mm:
                try:
                    extent = [float(v) for v in mm.groups()]
                except ValueError:
                    raise InputError(f"{source}: malformed '{EXTENT_COMMENT}' comment: {c!r}") from None
                break
    if extent is None:
        raise InputError(f"{source}: an INT file has no lateral scale and this one has no '! {EXTENT_COMMENT}' "
                         "comment: give the grid's extent (xmin, xmax, ymin, ymax in mm of the surface's local frame)")
    x0, x1, y0, y1 = (float(v) for v in extent)
    if not (x1 > x0 and y1 > y0) or not all(math.isfinite(v) for v in (x0, x1, y0, y1)):
        raise InputError(f"{source}: extent {list(extent)} must be xmin < xmax, ymin < ymax (mm)")
    meta = {"format": "codev-int", "source": source, "title": title or "", "comments": comments,
            "wavelength_um": grd["wvl"], "ssz": grd["ssz"], "nodata": nda, "type": grd["type"],
            "derivatives": "estimated (INT grids carry none)"}
    if grd["nnb"]:
        meta["interpolation_flag"] = "NNB (nearest neighbour in CODE V; surfvar interpolates bicubically)"
    return SurfaceMap(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny), z, meta=meta)


def read_int(path, extent: Sequence[float] | None = None, accept: Sequence[str] = ("SUR",)) -> SurfaceMap:
    """Read a CODE V INT grid file (see the module docstring for the layout chosen).

    Parameters
    ----------
    path : str or Path
    extent : (xmin, xmax, ymin, ymax), optional
        The nodes' extent in the surface's local frame (mm): the first and last column's x, the
        lowest and highest row's y. Default: the file's ``! surfvar extent_mm:`` comment; without
        either the file cannot be placed and an InputError says so.
    accept : sequence of {"SUR", "WFR", "FIL"}
        Grid types accepted (default surface deformations only).

    Returns
    -------
    SurfaceMap
        Sag (mm) without derivatives (estimated by the interpolant); ``meta``: format, source,
        title, comments, wavelength_um, ssz, nodata, type.
    """
    from ..importing import read_text

    p = Path(path)
    text, _ = read_text(p)
    return parse_int(text, str(p), extent, accept)
