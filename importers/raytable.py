"""The surfvar CSV ray table (``raytable`` importer) and its writer.

A plain text format any program can write: one row per ray per surface. The full specification,
and how to produce it from OpticStudio and CODE V, is in ``docs/raytable.md``. In short::

    # surfvar raytable v1 frame=global units=mm
    ray,field_x,field_y,px,py,wavelength_um,surface,x,y,z,l,m,n,nx,ny,nz,opl,valid
    0,0.0,0.5,0.0,1.0,0.75,0,0.0,0.0,0.0,0.0,0.0,1.0,nan,nan,nan,0.0,1
    ...

* line 1: ``# surfvar raytable v1`` then ``key=value`` words: ``frame`` (``local`` or
  ``global``, required), ``units`` (``mm`` default; ``cm``, ``m``, ``in`` are converted to mm
  for positions and OPL), optional ``field`` (``angle`` = degrees, ``height`` = mm,
  ``normalized`` = Hx/Hy). Unknown keys are reported, not fatal.
* further lines starting with ``#`` are comments (kept in the notes); blank lines are skipped.
* the column line: the 18 names above in any order; extra columns are reported and ignored.
* rows: ``ray`` and ``surface`` integers; the rest floats (``nan``, ``inf`` allowed, Python/C
  syntax, ``.`` as decimal point); ``valid`` is ``1``/``0`` (``true``/``false`` accepted).
  Rows may come in any order, but every ray must list the same set of surfaces exactly once,
  and field_x, field_y, px, py, wavelength_um must be the same on all rows of a ray.

The writer prints floats with ``repr`` (shortest round-trip form), so ``read(write(t)) == t``
bit for bit (NaN compares equal to NaN). Rays are numbered 0..R-1 in table order; the reader
orders rays by first appearance and surfaces by number.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from surfvar.native import atomic_write_text
from surfvar.errors import InputError
from surfvar.importing import Ignored, Imported, Importer, read_lines

__all__ = ["COLUMNS", "MAGIC", "write_raytable", "read_raytable", "sniff", "load", "IMPORTER"]

MAGIC = "# surfvar raytable v1"
COLUMNS = ("ray", "field_x", "field_y", "px", "py", "wavelength_um", "surface",
           "x", "y", "z", "l", "m", "n", "nx", "ny", "nz", "opl", "valid")
_FLOAT_COLUMNS = tuple(c for c in COLUMNS if c not in ("ray", "surface", "valid"))
_UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}
_FIELD_KINDS = ("angle", "height", "normalized")
_FRAMES = ("local", "global")
_FLOAT_RE = re.compile(r"^[-+]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?|inf|infinity|nan)$",
                       re.IGNORECASE)
_INT_RE = re.compile(r"^[-+]?[0-9]+$")


def _check_table(table) -> tuple[int, int]:
    R = int(np.asarray(table.positions).shape[0])
    S = int(np.asarray(table.surfaces).shape[0])
    shapes = {"positions": (R, S, 3), "directions": (R, S, 3), "normals": (R, S, 3), "opl": (R, S),
              "valid": (R, S), "field": (R, 2), "pupil": (R, 2), "wavelength_um": (R,)}
    for name, shape in shapes.items():
        got = np.shape(getattr(table, name))
        if got != shape:
            raise InputError(f"write_raytable: table.{name} has shape {got}, expected {shape} "
                             f"for {R} rays x {S} surfaces")
    if table.frame not in _FRAMES:
        raise InputError(f"write_raytable: table.frame must be 'local' or 'global', got {table.frame!r}")
    return R, S


def write_raytable(table, path: Path | str, *, field_kind: str | None = None,
                   comments: list[str] | tuple[str, ...] = ()) -> Path:
    """Write ``table`` (a :class:`surfvar.model.RayTable`) as a surfvar CSV ray table.

    Parameters
    ----------
    table : RayTable
        R rays x S surfaces; lengths in mm.
    path : path-like
        Output file; written atomically (temporary file + rename).
    field_kind : {"angle", "height", "normalized"}, optional
        What ``table.field`` holds; written as ``field=...`` in the header line when given.
    comments : sequence of str
        Extra ``#`` comment lines after the header (e.g. the source of the data).

    Returns
    -------
    Path
        The written path.
    """
    R, S = _check_table(table)
    if field_kind is not None and field_kind not in _FIELD_KINDS:
        raise InputError(f"write_raytable: field_kind must be one of {_FIELD_KINDS}, got {field_kind!r}")
    p = Path(path)
    head = f"{MAGIC} frame={table.frame} units=mm" + (f" field={field_kind}" if field_kind else "")
    out = [head]
    for c in comments:
        for line in str(c).splitlines() or [""]:
            out.append("# " + line)
    src = getattr(table, "source", "")
    if src and not comments:
        out.append("# source: " + " ".join(str(src).split()))
    out.append(",".join(COLUMNS))

    surfaces = np.asarray(table.surfaces).astype(int)
    ray_idx = np.repeat(np.arange(R), S)
    surf = np.tile(surfaces, R)
    per_ray = np.column_stack([np.asarray(table.field, float), np.asarray(table.pupil, float),
                               np.asarray(table.wavelength_um, float)[:, None]])
    per_ray = np.repeat(per_ray, S, axis=0)
    per_row = np.column_stack([np.asarray(table.positions, float).reshape(R * S, 3),
                               np.asarray(table.directions, float).reshape(R * S, 3),
                               np.asarray(table.normals, float).reshape(R * S, 3),
                               np.asarray(table.opl, float).reshape(R * S, 1)])
    valid = np.asarray(table.valid, bool).reshape(R * S)
    pr = [list(map(repr, row)) for row in per_ray.tolist()]
    rr = [list(map(repr, row)) for row in per_row.tolist()]
    for k in range(R * S):
        out.append(",".join([str(int(ray_idx[k])), *pr[k], str(int(surf[k])), *rr[k],
                             "1" if valid[k] else "0"]))
    data = "\n".join(out) + "\n"
    atomic_write_text(p, data)
    return p


def _parse_header(line: str, where: str) -> tuple[dict[str, str], list[str]]:
    words = line.split()
    if words[:3] != ["#", "surfvar", "raytable"]:
        raise InputError(f"{where}: expected the header line '{MAGIC} frame=local|global units=mm', "
                         f"got {line[:60]!r}")
    if len(words) < 4 or words[3] != "v1":
        raise InputError(f"{where}: unsupported raytable version {(words[3] if len(words) > 3 else '')!r}; "
                         "this reader knows v1")
    rest = " ".join(words[4:])
    keys: dict[str, str] = {}
    unknown: list[str] = []
    for word in rest.split():
        if "=" not in word:
            raise InputError(f"{where}: header word {word!r} is not key=value")
        k, v = word.split("=", 1)
        k = k.strip().lower()
        if k in keys:
            raise InputError(f"{where}: header key {k!r} given twice")
        keys[k] = v.strip()
        if k not in ("frame", "units", "field"):
            unknown.append(k)
    if "frame" not in keys:
        raise InputError(f"{where}: header lacks frame=local or frame=global")
    if keys["frame"] not in _FRAMES:
        raise InputError(f"{where}: frame must be local or global, got {keys['frame']!r}")
    if keys.setdefault("units", "mm") not in _UNITS:
        raise InputError(f"{where}: units must be one of {', '.join(_UNITS)}, got {keys['units']!r}")
    if "field" in keys and keys["field"] not in _FIELD_KINDS:
        raise InputError(f"{where}: field must be one of {', '.join(_FIELD_KINDS)}, got {keys['field']!r}")
    return keys, unknown


def read_raytable(path: Path | str):
    """Read a surfvar CSV ray table.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    table : RayTable
    info : dict
        ``frame``, ``units`` (as written), ``field`` (kind or None), ``comments`` (list of str),
        ``ignored`` (list of Ignored: unknown header keys, extra columns).

    Raises
    ------
    InputError
        Any malformed line (``file:line``), inconsistent per-ray values, duplicate or missing
        (ray, surface) rows.
    """
    from surfvar.model import RayTable

    p = Path(path)
    lines, _, k = read_lines(p, "a surfvar raytable")
    wf = str(p)
    keys, unknown = _parse_header(lines[k].strip(), f"{wf}:{k + 1}")
    ignored = [Ignored(k + 1, u, "unknown raytable header key") for u in unknown]
    comments: list[str] = []
    k += 1
    while k < len(lines) and (not lines[k].strip() or lines[k].lstrip().startswith("#")):
        if lines[k].strip():
            comments.append(lines[k].strip().lstrip("#").strip())
        k += 1
    if k == len(lines):
        raise InputError(f"{wf}: no column line after the header (expected {','.join(COLUMNS)})")
    names = [c.strip().lower() for c in lines[k].split(",")]
    col_line = k + 1
    seen: dict[str, int] = {}
    for j, n in enumerate(names):
        if n in seen:
            raise InputError(f"{wf}:{col_line}: column {n!r} appears twice")
        seen[n] = j
    missing = [c for c in COLUMNS if c not in seen]
    if missing:
        raise InputError(f"{wf}:{col_line}: missing column(s) {', '.join(missing)}; expected "
                         f"{','.join(COLUMNS)}")
    for n in names:
        if n not in COLUMNS:
            ignored.append(Ignored(col_line, n, "extra column not used by surfvar"))
    ncol = len(names)

    cells: list[list[str]] = []
    line_no: list[int] = []
    for i in range(k + 1, len(lines)):
        s = lines[i].strip()
        if not s or s.startswith("#"):
            continue
        row = [c.strip() for c in s.split(",")]
        if len(row) != ncol:
            raise InputError(f"{wf}:{i + 1}: {len(row)} values, expected {ncol} (one per column)")
        cells.append(row)
        line_no.append(i + 1)
    if not cells:
        raise InputError(f"{wf}: no data rows after the column line (truncated file?)")
    lines_arr = np.array(line_no)
    cols = list(zip(*cells))

    def ints(name: str) -> np.ndarray:
        vals = cols[seen[name]]
        bad = [j for j, v in enumerate(vals) if not _INT_RE.match(v)]
        if bad:
            j = bad[0]
            raise InputError(f"{wf}:{line_no[j]}: column {name}: expected an integer, got {vals[j][:30]!r}")
        return np.array([int(v) for v in vals], dtype=np.int64)

    def floats(name: str) -> np.ndarray:
        vals = cols[seen[name]]
        bad = [j for j, v in enumerate(vals) if not _FLOAT_RE.match(v)]
        if bad:
            j = bad[0]
            raise InputError(f"{wf}:{line_no[j]}: column {name}: expected a number, got {vals[j][:30]!r}")
        return np.array([float(v) for v in vals], dtype=float)

    ray = ints("ray")
    surf = ints("surface")
    if (surf < 0).any():
        j = int(np.argmax(surf < 0))
        raise InputError(f"{wf}:{line_no[j]}: surface must be >= 0, got {surf[j]}")
    f = {c: floats(c) for c in _FLOAT_COLUMNS}
    vraw = [v.lower() for v in cols[seen["valid"]]]
    vmap = {"1": True, "0": False, "true": True, "false": False}
    bad = [j for j, v in enumerate(vraw) if v not in vmap]
    if bad:
        j = bad[0]
        raise InputError(f"{wf}:{line_no[j]}: column valid: expected 1 or 0, got {cols[seen['valid']][j][:30]!r}")
    valid_rows = np.array([vmap[v] for v in vraw], dtype=bool)

    ray_ids, first_idx, ray_of_row = np.unique(ray, return_index=True, return_inverse=True)
    order = np.argsort(first_idx, kind="stable")          # rays by first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    r_of_row = rank[ray_of_row.reshape(-1)]
    surfaces, s_of_row = np.unique(surf, return_inverse=True)
    s_of_row = s_of_row.reshape(-1)
    R, S = order.size, surfaces.size

    count = np.zeros((R, S), dtype=np.int64)
    np.add.at(count, (r_of_row, s_of_row), 1)
    if (count > 1).any():
        r, s = np.argwhere(count > 1)[0]
        rows_here = np.flatnonzero((r_of_row == r) & (s_of_row == s))
        raise InputError(f"{wf}:{lines_arr[rows_here[1]]}: ray {ray_ids[order[r]]} lists surface "
                         f"{surfaces[s]} twice (first at line {lines_arr[rows_here[0]]})")
    if (count == 0).any():
        r, s = np.argwhere(count == 0)[0]
        first_line = lines_arr[np.flatnonzero(r_of_row == r)[0]]
        raise InputError(f"{wf}:{first_line}: ray {ray_ids[order[r]]} has no row for surface "
                         f"{surfaces[s]}; every ray must list the same surfaces")

    # per-ray attributes must agree on all rows of the ray
    _, first_row = np.unique(r_of_row, return_index=True)     # first row of each ray (rank order)
    per_ray = {}
    for c in ("field_x", "field_y", "px", "py", "wavelength_um"):
        v = f[c]
        ref = v[first_row][r_of_row]
        same = (v == ref) | (np.isnan(v) & np.isnan(ref))
        if not same.all():
            j = int(np.argmin(same))
            raise InputError(f"{wf}:{line_no[j]}: {c} = {cols[seen[c]][j]} differs from "
                             f"{cols[seen[c]][first_row[r_of_row[j]]]} on line "
                             f"{line_no[first_row[r_of_row[j]]]} for the same ray "
                             f"{ray_ids[order[r_of_row[j]]]}")
        per_ray[c] = v[first_row]

    scale = _UNITS[keys["units"]]

    def grid(names: tuple[str, ...]) -> np.ndarray:
        out = np.full((R, S, len(names)), np.nan)
        for q, n in enumerate(names):
            out[r_of_row, s_of_row, q] = f[n]
        return out

    positions = grid(("x", "y", "z"))
    opl = grid(("opl",))[..., 0]
    if scale != 1.0:
        positions = positions * scale
        opl = opl * scale
    valid = np.zeros((R, S), dtype=bool)
    valid[r_of_row, s_of_row] = valid_rows
    table = RayTable(
        surfaces=surfaces.astype(int), positions=positions, directions=grid(("l", "m", "n")),
        normals=grid(("nx", "ny", "nz")), opl=opl, valid=valid,
        field=np.column_stack([per_ray["field_x"], per_ray["field_y"]]),
        pupil=np.column_stack([per_ray["px"], per_ray["py"]]),
        wavelength_um=per_ray["wavelength_um"], frame=keys["frame"], source=str(p),
    )
    info = {"frame": keys["frame"], "units": keys["units"], "field": keys.get("field"),
            "comments": comments, "ignored": ignored, "ray_ids": ray_ids[order].tolist()}
    return table, info


def sniff(path: Path) -> bool:
    """True if the first non-blank line is the raytable header ``# surfvar raytable``."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(512)
    except OSError:
        return False
    if head.startswith(b"\xef\xbb\xbf"):
        head = head[3:]
    try:
        first = head.decode("utf-8", errors="replace").lstrip().splitlines()[0]
    except IndexError:
        return False
    return first.split()[:3] == ["#", "surfvar", "raytable"]


def load(path: Path | str, **options) -> Imported:
    """Import a surfvar CSV ray table: ``Imported.rays`` is the RayTable."""
    table, info = read_raytable(path)
    notes = [f"{path}: surfvar raytable v1, {table.n_rays} ray(s) x {table.n_surfaces} surface(s), "
             f"frame={info['frame']}, units={info['units']}"
             + (" (converted to mm)" if info["units"] != "mm" else "")]
    if info["field"]:
        notes.append(f"field_x/field_y are {info['field']}"
                     + {"angle": " (degrees)", "height": " (mm)", "normalized": " (Hx, Hy)"}[info["field"]])
    else:
        notes.append("field kind not stated in the header (field=angle|height|normalized): "
                     "field_x/field_y are taken as the system's field type")
    notes.extend("comment: " + c for c in info["comments"])
    for k in options:
        notes.append(f"option {k!r} is not used by the raytable importer")
    return Imported(rays=table, ignored=list(info["ignored"]), notes=notes, format="raytable",
                    source=str(path))


IMPORTER = Importer(name="raytable", extensions=(".csv",), sniff=sniff, load=load, kind="rays",
                    description="surfvar CSV ray table (docs/raytable.md)")
