"""Importer for OpticStudio "Ray Trace Data" text exports (Analyze > Rays & Spots > Single Ray
Trace, Text tab, saved as .txt) -> :class:`surfvar.model.RayTable`.

Structure of the export (studied on all 15 ray files in ``shared/lenses/batoid-zemax-exports``:
HSC_raytrace_1..3 (UTF-8, 2017), DECam_raytrace_0..2, LSST_trace_0..2, CBP_SRT1..4,
ComCam_SRT1..2_R (UTF-16LE with BOM, CRLF, 2019-2024); one ray per file)::

    Ray Trace Data
    File : <lens file>        Title: <title>        Date : <date>
    Configuration 4 of 6                            (multi-configuration files only)
    Units       :  Millimeters
    Wavelength  :  0.700000  µm
    Coordinates :  Global coordinates relative to surface  18
    Direction cosines are after refraction or reflection from the surface or object.
    Angles are in degrees.
    Normalized X Field Coord (Hx) :  1.0000000000          (likewise Hy, Px, Py)
    Real Ray Trace Data:
    Surf  X-coordinate Y-coordinate Z-coordinate X-cosine Y-cosine Z-cosine X-normal Y-normal
          Z-normal Angle in Path length Comment          (one header line, tab separated)
    OBJ   Infinity Infinity Infinity <l m n> - - - - -  <comment>
      1   <x y z: %.10E> <l m n: %.10f> <normal l m n: %.10f> <angle in: %.9f> <path: %.10E> <comment>
    ...
    Paraxial Ray Trace Data:                        (newer files only; 6 numbers + comment per row)

Columns (units): X, Y, Z coordinates of the intercept (lens units, converted here to mm);
X/Y/Z-cosine = direction cosines *after* refraction/reflection at the surface; X/Y/Z-normal =
surface normal direction cosines at the intercept (``-`` on the OBJ row -> NaN); "Angle in" =
angle of incidence (degrees); "Path length" (lens units); Comment = the surface comment, to
which OpticStudio appends the word ``Vignetted`` on rows where the ray fails a surface aperture
(it keeps tracing past it). The last surface is printed with its number (not ``IMA``) in all
samples; ``OBJ``, ``STO`` and ``IMA`` labels are accepted.

Every sample says "Global coordinates relative to surface k" (k = 1, 4, 5 or 18); coordinates,
direction cosines and normals are then all in the frame of surface k's vertex. No local export
was available; a "Coordinates" line containing "local" is read as ``frame="local"`` (each row in
its own surface's frame) - the exact wording of such a line was not seen, so check the notes.

What the numbers show (checked in tests/test_raydumps.py):

* **Path length is per segment, geometric, signed** - not a cumulative OPL. For every segment of
  every file, ``| |P_k - P_{k-1}| - |t_k| | <= 6e-7 mm`` (printing precision), including
  segments inside glass (an OPL would be n times longer), and ``t`` is 0 on surfaces that share
  a position (coordinate breaks). ``RayTable.opl`` is therefore NaN; the segment lengths are
  kept in :attr:`ZemaxRayTrace.path_length`.
* **Sign**: in 12 of 15 files ``P_k - P_{k-1} = t_k * d_{k-1}`` holds to <= 3.3e-7 mm
  (d = printed direction cosines), so a negative path length means the printed direction points
  against the displacement (e.g. LSST after M1: d = (-0.029, 0, +0.99957), t = -6161.6 mm while
  the ray travels to z = -6159 mm). The printed cosines thus follow OpticStudio's sign
  bookkeeping rather than always the physical propagation direction. In the three DECam files
  the relation holds with the opposite sign on segments 2-6, 10-12 and 14-18 (``P_k - P_{k-1}
  = -t_k d_{k-1}`` with t > 0): there even the product is reversed. Compare directions with a
  tracer up to sign, or use the positions. The importer checks this per segment and lists the
  reversed segments in the notes.
* Direction cosines and normals have unit norm to <= 7e-11 (10 printed decimals).
* Field and pupil are only given **normalized** (Hx, Hy, Px, Py): ``RayTable.field`` holds
  (Hx, Hy), not degrees or mm; multiply by the system's maximum field to get angles/heights.

Several rays in one file (several "Real Ray Trace Data" tables, each after its own Hx/Hy/Px/Py
and wavelength lines) are read into one table; :func:`read_zemax_raytrace` also merges several
files. Rays listing different surfaces are aligned on the union of surface numbers, the missing
rows NaN and invalid.

Validity: a row is ``valid=False`` where OpticStudio marks it ``Vignetted``, or where a ray
error is printed. None of the samples has an error, so the error form is not known exactly; the
reader accepts (a) a row whose numbers are replaced by text containing "miss", "TIR", "total
internal", "error", "cannot" or "reversed" (that row is invalid) and (b) a message line with
those words inside the table (the rows from the surface it names onward - all rows if it names
none - are invalid; the message goes into the notes). Surface comments are never searched for
these words (they are the user's text). Rows after a vignetted row stay valid because
OpticStudio's numbers there are real (unclipped) trace data; use
:attr:`ZemaxRayTrace.first_vignetted` for clip-at-first semantics.

Coordinate-break rows: in the CBP exports the printed normal and "Angle in" of coordinate-break
surfaces (5, 7, 9, 11) do not belong together (arccos|d_in . normal| differs from "Angle in" by
~20°); on all other rows of all files they agree to 4e-6°.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from surfvar.errors import InputError, UnsupportedFeatureError
from surfvar.importing import Ignored, Imported, Importer, read_lines

from .zemax_analysis import length_factor, parse_number

__all__ = ["ZemaxRayTrace", "read_zemax_raytrace", "sniff", "load", "IMPORTER"]

_COLUMNS = {
    "x-coordinate": "x", "y-coordinate": "y", "z-coordinate": "z",
    "x-cosine": "l", "y-cosine": "m", "z-cosine": "n",
    "x-normal": "nx", "y-normal": "ny", "z-normal": "nz",
    "angle in": "angle", "path length": "path", "comment": "comment",
}
_REQUIRED = ("x", "y", "z", "l", "m", "n", "nx", "ny", "nz", "angle", "path")
_ERROR_WORDS = re.compile(r"\b(miss(?:ed|es)?|tir|total internal|error|cannot|reversed)\b", re.I)
_VIGNETTED = re.compile(r"(?:^|\s)Vignetted\s*$")
_HEADER_KEYS = {
    "normalized x field coord (hx)": "hx", "normalized y field coord (hy)": "hy",
    "normalized x pupil coord (px)": "px", "normalized y pupil coord (py)": "py",
}


@dataclass
class ZemaxRayTrace:
    """Everything read from one or more Ray Trace Data exports.

    Attributes
    ----------
    table : RayTable
        R rays x S surfaces; positions/directions/normals in mm / unit vectors in the export's
        frame (``table.frame``), ``opl`` NaN (not in the export), ``field`` = (Hx, Hy)
        normalized, ``pupil`` = (Px, Py) normalized, ``wavelength_um``.
    path_length : ndarray, shape (R, S)
        The "Path length" column: signed geometric length (mm) of the segment from the previous
        listed surface to this one; NaN on the OBJ row and on missing rows.
    angle_in : ndarray, shape (R, S)
        Angle of incidence (degrees); NaN where printed ``-``.
    vignetted : ndarray of bool, shape (R, S)
        Rows OpticStudio marked ``Vignetted``.
    errors : ndarray of bool, shape (R, S)
        Rows with a printed ray error (missed surface, TIR, ...).
    comments : list of list of str
        The surface comment of each row (``Vignetted`` marker removed).
    paraxial_positions, paraxial_directions : ndarray, shape (R, S, 3), or None
        The "Paraxial Ray Trace Data" table when present (mm, direction cosines); NaN where a ray
        has no paraxial row.
    reference_surface : int or None
        For global coordinates, the surface whose vertex frame they refer to.
    units : str
        Lens units as printed (values are converted to mm).
    lens_files, titles, dates, configurations : list of str
        Header facts of each source file (one entry per file).
    reversed_segments : list of list of int
        Per ray, surfaces k where ``P_k - P_{k-1} = -t_k d_{k-1}`` (global frame only).
    notes : list of str
    ignored : list of Ignored
    """

    table: object
    path_length: np.ndarray
    angle_in: np.ndarray
    vignetted: np.ndarray
    errors: np.ndarray
    comments: list
    paraxial_positions: np.ndarray | None
    paraxial_directions: np.ndarray | None
    reference_surface: int | None
    units: str
    lens_files: list = field(default_factory=list)
    titles: list = field(default_factory=list)
    dates: list = field(default_factory=list)
    configurations: list = field(default_factory=list)
    reversed_segments: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    ignored: list = field(default_factory=list)

    @property
    def first_vignetted(self) -> list:
        """Per ray, the first surface number marked vignetted or in error (None if none)."""
        bad = self.vignetted | self.errors
        surfs = self.table.surfaces
        return [int(surfs[np.argmax(b)]) if b.any() else None for b in bad]


# --------------------------------------------------------------------------------------------
# parsing one file
# --------------------------------------------------------------------------------------------

@dataclass
class _Ray:
    hx: float
    hy: float
    px: float
    py: float
    wavelength_um: float
    surfaces: list = field(default_factory=list)
    values: list = field(default_factory=list)        # per row: 11 floats
    comments: list = field(default_factory=list)
    vignetted: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    paraxial: dict = field(default_factory=dict)      # surface -> 6 floats
    line: int = 0


@dataclass
class _FileResult:
    rays: list
    frame: str
    reference_surface: int | None
    units: str
    factor: float
    lens_file: str = ""
    title: str = ""
    date: str = ""
    configuration: str = ""
    notes: list = field(default_factory=list)
    ignored: list = field(default_factory=list)


def _row_tokens(line: str, n_numeric: int) -> tuple[str, list[str], str]:
    """Split a table row into (surface cell, ``n_numeric`` value tokens, comment).

    Cells are tab separated, but OpticStudio prints the OBJ row's trailing ``-`` placeholders and
    the comment space-separated inside one cell, so cells holding several tokens are split until
    ``n_numeric`` values are collected; whatever follows is the comment. A row without tabs is
    split on whitespace the same way. Fewer than ``n_numeric`` tokens -> a short list.
    """
    s = line.strip()
    if "\t" in s:
        cells = s.split("\t")
        surf, body = cells[0].strip(), cells[1:]
    else:
        parts = s.split(None, 1)
        surf, body = parts[0], parts[1:]
    values: list[str] = []
    rest: list[str] = []
    for cell in body:
        if len(values) >= n_numeric:
            rest.append(cell.strip())
            continue
        toks = cell.split()
        while toks and len(values) < n_numeric:
            values.append(toks.pop(0))
        if toks:
            rest.append(" ".join(toks))
    return surf, values, " ".join(c for c in rest if c).strip()


def _surface_label(cell: str, previous: int | None, where: str) -> tuple[int, str]:
    c = cell.strip()
    up = c.upper()
    if up == "OBJ":
        return 0, "OBJ"
    if up in ("IMA", "STO"):
        if previous is None:
            raise InputError(f"{where}: surface label {c!r} before any numbered surface")
        return previous + 1, up
    if c.isdigit():
        return int(c), ""
    raise InputError(f"{where}: expected a surface number, OBJ, STO or IMA, got {c!r}")


def _header_columns(cells: list[str], where: str) -> dict[str, int]:
    names = [" ".join(c.lower().split()) for c in cells]
    if not names or names[0] != "surf":
        raise InputError(f"{where}: expected the column header line starting with 'Surf', got {cells[:3]}")
    if any(n in ("x-tangent", "y-tangent") for n in names):
        raise UnsupportedFeatureError(
            f"{where}: this export uses the 'Tangent Angle' ray trace type (X/Y-tangent columns); "
            "re-run Single Ray Trace with Type = Direction Cosines")
    if any("marginal" in n or "chief" in n for n in names):
        raise UnsupportedFeatureError(
            f"{where}: this export is a paraxial Ym/Um/Yc/Uc trace; re-run Single Ray Trace with "
            "Type = Direction Cosines")
    cols: dict[str, int] = {}
    for k, n in enumerate(names):
        if n in _COLUMNS:
            key = _COLUMNS[n]
            if key in cols:
                raise InputError(f"{where}: column {cells[k]!r} appears twice")
            cols[key] = k
    return cols


def _parse_table(lines: list[str], start: int, wf: str, paraxial: bool):
    """Parse a ray table beginning at the column-header line ``lines[start]``.

    Returns (rows, messages, end): rows are (line_no, surface, label, values or None, comment,
    vignetted, error); messages are (line_no, text) of ray-error lines; ``end`` is the index of
    the first line after the table (blank line or EOF).
    """
    where = f"{wf}:{start + 1}"
    header = re.split(r"\t|\s{2,}", lines[start].strip())   # names like 'Angle in' hold one space
    cols = _header_columns([c.strip() for c in header if c.strip()], where)
    if paraxial:
        order = ["x", "y", "z", "l", "m", "n"]        # paraxial rows print only these six
    else:
        missing = [k for k in _REQUIRED if k not in cols]
        if missing:
            inv = {v: k for k, v in _COLUMNS.items()}
            raise InputError(f"{where}: ray table lacks column(s) {', '.join(inv[m] for m in missing)}")
        order = sorted(_REQUIRED, key=lambda k: cols[k])
    rows, messages = [], []
    previous: int | None = None
    i = start + 1
    while i < len(lines):
        s = lines[i].strip()
        if not s:
            break
        ln = i + 1
        here = f"{wf}:{ln}"
        first = s.split(None, 1)[0]
        if not (first.isdigit() or first.upper() in ("OBJ", "IMA", "STO")):
            if _ERROR_WORDS.search(s):
                messages.append((ln, s))
                i += 1
                continue
            raise InputError(f"{here}: unexpected line in the ray table: {s[:60]!r}")
        surf_cell, toks, comment = _row_tokens(s, len(order))
        surf, label = _surface_label(surf_cell, previous, here)
        if previous is not None and surf <= previous:
            raise InputError(f"{here}: surface {surf} listed after surface {previous}; expected "
                             "increasing surface numbers")
        previous = surf
        try:
            if len(toks) < len(order):
                raise InputError(f"{here}: surface {surf}: row has {len(toks)} values, expected "
                                 f"{len(order)} ({', '.join(order)})")
            got = {k: parse_number(t, f"{here}: surface {surf}, column {k}", dash_is_nan=True)
                   for k, t in zip(order, toks)}
        except InputError:
            if _ERROR_WORDS.search(s):          # e.g. a row carrying an error text instead of numbers
                rows.append((ln, surf, label, None, s, False, True))
                i += 1
                continue
            raise
        vals = [got[k] for k in (order if paraxial else _REQUIRED)]
        vign = bool(_VIGNETTED.search(comment))
        if vign:
            comment = _VIGNETTED.sub("", comment).strip()
        if surf > 0 and not all(math.isfinite(v) for v in vals[: (6 if paraxial else 9)]):
            raise InputError(f"{here}: surface {surf}: coordinates, cosines and normals must be "
                             "finite numbers")
        rows.append((ln, surf, label, vals, comment, vign, False))
        i += 1
    return rows, messages, i


def _parse_file(path: Path) -> _FileResult:
    lines, enc, first = read_lines(path, "an OpticStudio 'Ray Trace Data' export")
    wf = str(path)
    if lines[first].strip().lower() != "ray trace data":
        raise InputError(f"{wf}:{first + 1}: expected the title 'Ray Trace Data', got "
                         f"{lines[first].strip()[:60]!r}")
    res = _FileResult(rays=[], frame="", reference_surface=None, units="", factor=1.0)
    state: dict[str, float] = {}
    i = first + 1
    pending_paraxial_for: _Ray | None = None
    while i < len(lines):
        s = lines[i].strip()
        where = f"{wf}:{i + 1}"
        low = s.lower()
        if not s:
            i += 1
            continue
        if low == "ray trace data":                         # a second export appended
            i += 1
            continue
        if low.startswith("real ray trace data") or low.startswith("paraxial ray trace data"):
            paraxial = low.startswith("paraxial")
            j = i + 1
            while j < len(lines) and not lines[j].strip():
                j += 1
            if j >= len(lines):
                raise InputError(f"{wf}:{i + 1}: '{s}' is not followed by a table (truncated file?)")
            rows, messages, end = _parse_table(lines, j, wf, paraxial)
            if paraxial:
                if pending_paraxial_for is None:
                    res.ignored.append(Ignored(i + 1, "Paraxial Ray Trace Data",
                                               "paraxial table without a real-ray table before it"))
                else:
                    for (ln, surf, label, vals, comment, vign, err) in rows:
                        if vals is not None:
                            pending_paraxial_for.paraxial[surf] = [v * (res.factor if k < 3 else 1.0)
                                                                   for k, v in enumerate(vals)]
                    pending_paraxial_for = None
                i = end
                continue
            missing = [k for k in ("hx", "hy", "px", "py", "wavelength") if k not in state]
            if missing:
                raise InputError(f"{where}: ray table before the header gives "
                                 f"{', '.join(missing)} (expected 'Normalized X Field Coord (Hx)' etc.)")
            if not res.frame:
                raise InputError(f"{where}: ray table before the 'Coordinates :' line")
            if not rows or all(r[3] is None for r in rows):
                raise InputError(f"{where}: the real-ray table has no data rows (truncated file?)")
            ray = _Ray(hx=state["hx"], hy=state["hy"], px=state["px"], py=state["py"],
                       wavelength_um=state["wavelength"], line=i + 1)
            for (ln, surf, label, vals, comment, vign, err) in rows:
                if label == "STO":
                    res.notes.append(f"{wf}:{ln}: surface {surf} is labelled STO (stop)")
                if vals is None:
                    vals = [math.nan] * len(_REQUIRED)
                    res.notes.append(f"{wf}:{ln}: surface {surf}: {comment}")
                f = res.factor
                ray.surfaces.append(surf)
                ray.values.append([v * f for v in vals[:3]] + vals[3:10] + [vals[10] * f])
                ray.comments.append("" if err else comment)
                ray.vignetted.append(vign)
                ray.errors.append(err)
            for ln, msg in messages:
                res.notes.append(f"{wf}:{ln}: OpticStudio reports: {msg}")
                m = re.search(r"surface\s+(\d+)", msg, re.I)
                failed_at = int(m.group(1)) if m else None
                for k, sv in enumerate(ray.surfaces):
                    if failed_at is None or sv >= failed_at:
                        ray.errors[k] = True
            res.rays.append(ray)
            pending_paraxial_for = ray
            i = end
            continue
        kv = None
        if ":" in s:
            key, _, value = s.partition(":")
            kv = (" ".join(key.split()).lower(), value.strip())
        if kv is None:
            if low.startswith("configuration"):
                res.configuration = s
            elif low.startswith("direction cosines are after") or low.startswith("angles are in degrees"):
                pass                                   # fixed explanatory sentences
            else:
                res.ignored.append(Ignored(i + 1, s[:40], "unrecognised header line"))
            i += 1
            continue
        key, value = kv
        if key == "file":
            res.lens_file = value
        elif key == "title":
            res.title = value
        elif key == "date":
            res.date = value
        elif key == "units":
            unit = value.split()[0] if value.split() else ""
            factor = length_factor(unit, where)
            if res.units and unit != res.units:
                raise InputError(f"{where}: units change from {res.units} to {unit} within one file")
            res.units, res.factor = unit, factor
        elif key == "wavelength":
            tok = value.split()
            if not tok:
                raise InputError(f"{where}: 'Wavelength' has no value")
            wl = parse_number(tok[0], f"{where}: wavelength")
            unit = tok[1].lower() if len(tok) > 1 else "µm"
            if unit == "nm":
                wl /= 1000.0
            if not (wl > 0 and math.isfinite(wl)):
                raise InputError(f"{where}: wavelength must be > 0, got {tok[0]!r}")
            state["wavelength"] = wl
        elif key == "coordinates":
            vlow = value.lower()
            if "global" in vlow:
                frame = "global"
                m = re.search(r"surface\s+(\d+)", vlow)
                ref = int(m.group(1)) if m else None
                if ref is None:
                    raise InputError(f"{where}: global coordinates without a reference surface: {value!r}")
            elif "local" in vlow:
                frame, ref = "local", None
            else:
                raise InputError(f"{where}: 'Coordinates' must say global or local, got {value!r}")
            if res.frame and (frame, ref) != (res.frame, res.reference_surface):
                raise InputError(f"{where}: coordinates change from {res.frame} "
                                 f"(surface {res.reference_surface}) to {frame} within one file")
            res.frame, res.reference_surface = frame, ref
        elif key in _HEADER_KEYS:
            tok = value.split()
            if not tok:
                raise InputError(f"{where}: '{s.partition(':')[0].strip()}' has no value")
            v = parse_number(tok[0], f"{where}: {_HEADER_KEYS[key]}")
            if not math.isfinite(v):
                raise InputError(f"{where}: {_HEADER_KEYS[key]} must be finite, got {tok[0]!r}")
            state[_HEADER_KEYS[key]] = v
        else:
            res.ignored.append(Ignored(i + 1, s.partition(":")[0].strip()[:40], "unrecognised header item"))
        i += 1
    if not res.rays:
        raise InputError(f"{wf}: no 'Real Ray Trace Data' table found (truncated file, or not a "
                         "Single Ray Trace export?)")
    if not res.units:
        res.units, res.factor = "Millimeters", 1.0
        res.notes.append(f"{wf}: no 'Units' line; lens units taken as mm")
    return res


# --------------------------------------------------------------------------------------------
# assembling a RayTable
# --------------------------------------------------------------------------------------------

def _check_segments(pos: np.ndarray, dirs: np.ndarray, path: np.ndarray, present: np.ndarray):
    """Classify each segment (k-1 -> k) of each ray by ``P_k - P_{k-1}`` vs ``t_k d_{k-1}``.

    Parameters
    ----------
    pos, dirs : ndarray, shape (R, S, 3)
    path : ndarray, shape (R, S)
    present : ndarray of bool, shape (R, S)

    Returns
    -------
    reversed_, inconsistent : ndarray of bool, shape (R, S)
        ``reversed_[r, k]``: the displacement equals ``-t_k d_{k-1}`` (not ``+``);
        ``inconsistent[r, k]``: neither sign fits. Column 0 is always False. Tolerance
        1e-6 mm + 2e-10 x the magnitudes involved (printing precision of 11 digits).
    """
    R, S = path.shape
    rev = np.zeros((R, S), dtype=bool)
    bad = np.zeros((R, S), dtype=bool)
    if S < 2:
        return rev, bad
    p0, p1, d0, t = pos[:, :-1], pos[:, 1:], dirs[:, :-1], path[:, 1:]
    ok = (present[:, :-1] & present[:, 1:] & np.all(np.isfinite(p0), -1) & np.all(np.isfinite(p1), -1)
          & np.all(np.isfinite(d0), -1) & np.isfinite(t))
    with np.errstate(invalid="ignore"):
        dp = p1 - p0
        tol = 1e-6 + 2e-10 * (np.abs(p0).max(-1) + np.abs(p1).max(-1) + np.abs(t))
        plus = np.abs(dp - t[..., None] * d0).max(-1) <= tol
        minus = np.abs(dp + t[..., None] * d0).max(-1) <= tol
    rev[:, 1:] = ok & ~plus & minus
    bad[:, 1:] = ok & ~plus & ~minus
    return rev, bad


def read_zemax_raytrace(paths: Path | str | Sequence[Path | str]) -> ZemaxRayTrace:
    """Read one or several OpticStudio Ray Trace Data exports into one ray table.

    Parameters
    ----------
    paths : path-like or sequence of path-like
        One export (with one or more rays) or several; all must share the coordinate frame
        (and reference surface) and lens units.

    Returns
    -------
    ZemaxRayTrace
        ``.table`` is the RayTable (R rays x S surfaces, S = union of listed surface numbers).

    Raises
    ------
    InputError
        Malformed or truncated export (``file:line``), or files that cannot be combined.
    UnsupportedFeatureError
        A Tangent-Angle or Ym/Um/Yc/Uc export.
    """
    from surfvar.model import RayTable   # imported here so the text parser has no model dependency

    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    if not paths:
        raise InputError("read_zemax_raytrace: no files given")
    files = [_parse_file(p) for p in paths]
    f0 = files[0]
    for p, f in zip(paths[1:], files[1:]):
        if (f.frame, f.reference_surface) != (f0.frame, f0.reference_surface):
            raise InputError(f"{p}: coordinates are {f.frame} (reference surface "
                             f"{f.reference_surface}) but {paths[0]} has {f0.frame} (reference "
                             f"surface {f0.reference_surface}); export all rays the same way")
    lens_names = {f.lens_file.replace("\\", "/").rsplit("/", 1)[-1].lower() for f in files if f.lens_file}
    rays = [r for f in files for r in f.rays]
    surfaces = np.array(sorted({s for r in rays for s in r.surfaces}), dtype=int)
    col = {int(s): k for k, s in enumerate(surfaces)}
    R, S = len(rays), len(surfaces)
    vals = np.full((R, S, len(_REQUIRED)), np.nan)
    present = np.zeros((R, S), dtype=bool)
    vign = np.zeros((R, S), dtype=bool)
    errs = np.zeros((R, S), dtype=bool)
    comments = [[""] * S for _ in range(R)]
    par = np.full((R, S, 6), np.nan)
    any_par = False
    for r, ray in enumerate(rays):
        idx = [col[s] for s in ray.surfaces]
        vals[r, idx] = np.array(ray.values, dtype=float)
        present[r, idx] = True
        vign[r, idx] = ray.vignetted
        errs[r, idx] = ray.errors
        for s, c in zip(ray.surfaces, ray.comments):
            comments[r][col[s]] = c
        for s, v in ray.paraxial.items():
            if s in col:
                par[r, col[s]] = v
                any_par = True
    positions = vals[..., 0:3].copy()
    directions = vals[..., 3:6].copy()
    normals = vals[..., 6:9].copy()
    angle = vals[..., 9].copy()
    path = vals[..., 10].copy()
    valid = present & ~vign & ~errs & np.all(np.isfinite(directions), axis=-1)
    table = RayTable(
        surfaces=surfaces, positions=positions, directions=directions, normals=normals,
        opl=np.full((R, S), np.nan), valid=valid,
        field=np.array([[r.hx, r.hy] for r in rays], dtype=float),
        pupil=np.array([[r.px, r.py] for r in rays], dtype=float),
        wavelength_um=np.array([r.wavelength_um for r in rays], dtype=float),
        frame=f0.frame, source=", ".join(str(p) for p in paths),
    )
    notes: list[str] = []
    ignored: list[Ignored] = []
    for p, f in zip(paths, files):
        where = f"reference surface {f.reference_surface}" if f.frame == "global" else "each surface's local frame"
        notes.append(f"{p}: OpticStudio Ray Trace Data, {len(f.rays)} ray(s), {f.frame} coordinates "
                     f"({where}), lens units {f.units}" + (f", converted to mm (x{f.factor:g})" if f.factor != 1 else "")
                     + (f"; lens file {f.lens_file}" if f.lens_file else "")
                     + (f"; title {f.title!r}" if f.title else "")
                     + (f"; {f.configuration}" if f.configuration else "")
                     + (f"; date {f.date}" if f.date else ""))
        notes.extend(f.notes)
        ignored.extend(f.ignored)
    notes.append("field and pupil are normalized (Hx, Hy, Px, Py): RayTable.field holds (Hx, Hy), not "
                 "degrees or mm")
    notes.append("'Path length' is the signed geometric length of the segment from the previous "
                 "surface (mm), not a cumulative OPL: RayTable.opl is NaN; see ZemaxRayTrace.path_length")
    if len(lens_names) > 1:
        notes.append(f"the files name different lens files ({', '.join(sorted(lens_names))}): "
                     "check that they describe the same system")
    if R > 1 and not present.all():
        notes.append("rays list different surfaces; missing rows are NaN and invalid")
    for r in range(R):
        bad = np.flatnonzero(vign[r] | errs[r])
        if bad.size:
            notes.append(f"ray {r} (Hx={rays[r].hx:g}, Hy={rays[r].hy:g}, Px={rays[r].px:g}, "
                         f"Py={rays[r].py:g}): vignetted/error at surface(s) "
                         f"{', '.join(str(int(surfaces[k])) for k in bad)} (valid=False on those rows)")
    reversed_ = np.zeros((R, S), dtype=bool)
    if f0.frame == "global":
        reversed_, inconsistent = _check_segments(positions, directions, path, present)
        for r in range(R):
            if reversed_[r].any():
                notes.append(f"ray {r}: at surface(s) {', '.join(str(int(s)) for s in surfaces[reversed_[r]])} "
                             "the displacement from the previous surface is -path_length x the previous "
                             "direction cosines (printed directions reversed there): compare directions up to sign")
            if inconsistent[r].any():
                notes.append(f"ray {r}: at surface(s) {', '.join(str(int(s)) for s in surfaces[inconsistent[r]])} "
                             "the displacement from the previous surface does not match path length x "
                             "direction (surfaces missing from the listing?)")
    return ZemaxRayTrace(
        table=table, path_length=path, angle_in=angle, vignetted=vign, errors=errs,
        comments=comments,
        paraxial_positions=par[..., 0:3].copy() if any_par else None,
        paraxial_directions=par[..., 3:6].copy() if any_par else None,
        reference_surface=f0.reference_surface, units=f0.units,
        lens_files=[f.lens_file for f in files], titles=[f.title for f in files],
        dates=[f.date for f in files], configurations=[f.configuration for f in files],
        reversed_segments=[[int(s) for s in surfaces[rv]] for rv in reversed_],
        notes=notes, ignored=ignored,
    )


# --------------------------------------------------------------------------------------------
# importer protocol
# --------------------------------------------------------------------------------------------

def _head_text(path: Path, n: int = 4096) -> str:
    """The first ``n`` bytes of ``path`` decoded like read_text would (for sniffing)."""
    with open(path, "rb") as fh:
        raw = fh.read(n)
    if raw.startswith(b"\xff\xfe"):
        body, enc = raw[2:], "utf-16-le"
    elif raw.startswith(b"\xfe\xff"):
        body, enc = raw[2:], "utf-16-be"
    elif raw.startswith(b"\xef\xbb\xbf"):
        body, enc = raw[3:], "utf-8"
    elif len(raw) >= 4 and raw[:400].count(b"\x00") > len(raw[:400]) // 4:
        enc = "utf-16-le" if raw[1:2] == b"\x00" else "utf-16-be"
        body = raw
    else:
        body, enc = raw, "latin-1"
    if enc.startswith("utf-16"):
        body = body[: len(body) // 2 * 2]
    return body.decode(enc, errors="replace")


def sniff(path: Path) -> bool:
    """True for an OpticStudio Single Ray Trace text export (title 'Ray Trace Data' and a
    'Real Ray Trace Data' table or the Hx/Px header lines)."""
    p = Path(path)
    try:
        head = _head_text(p)
    except OSError:
        return False
    lines = [s.strip() for s in head.lstrip("\ufeff").splitlines() if s.strip()]
    if not lines or lines[0].lower() != "ray trace data":
        return False
    low = head.lower()
    return "real ray trace data" in low or "normalized x field coord" in low or "coordinates" in low


def load(path: Path | str, **options) -> Imported:
    """Import a Ray Trace Data export: ``Imported.rays`` is the RayTable, header facts in notes.

    Options: none (accepted and reported if given, so a caller's typo is visible).
    """
    res = read_zemax_raytrace(path)
    notes = list(res.notes)
    for k in options:
        notes.append(f"option {k!r} is not used by the zemax-raytrace importer")
    return Imported(rays=res.table, ignored=list(res.ignored), notes=notes,
                    format="zemax-raytrace", source=str(path))


IMPORTER = Importer(name="zemax-raytrace", extensions=(".txt",), sniff=sniff, load=load, kind="rays",
                    description="OpticStudio Single Ray Trace text export (Ray Trace Data)")
