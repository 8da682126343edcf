"""A run directory's maps and worst admissible errors, as exact sag functions and as SurfaceMaps.

This is the one module that reads a band's dictionary (``bands/<key>.yaml``) for export and
``surfvar check``: what a band stores is changing (the guaranteed envelope is being rewritten),
so every key it reads is read here.

* :func:`run_bands` -> one :class:`RunBand` per band: the band's description (W, class,
  alignment, envelope), its upper and lower surfaces and each field's worst admissible error as
  :class:`surfvar.api.ErrorSurface` objects (exact sags with analytic gradients, on the run's
  ``error_surface`` basis), and the beam-footprint mask of the run's map CSV.
* :func:`band_maps` -> those sags sampled on a regular grid over the footprint, with their exact
  derivatives (:class:`~surfvar.shop.grid.SurfaceMap`), nodata beyond the beam footprint plus a
  margin of cells (so the interpolant is defined everywhere on the footprint).

Sign convention of every map: the error's sag along the surface's local +z (mm), added to the
nominal sag; the frame is the analyzed surface's local frame (x, y as in the prescription).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .grid import SurfaceMap, sample_shape

__all__ = ["RunBand", "RunInfo", "load_run_info", "run_bands", "band_maps", "footprint_mask", "SIGN", "FRAME"]

#: the sign convention, as every exported file states it
SIGN = ("z = the surface error's sag along the surface's local +z axis, added to the nominal sag "
        "(positive: the surface moves toward local +z)")
#: the frame, as every exported file states it
FRAME = "the analyzed surface's local frame (vertex at the origin, x and y as in the prescription, z its axis)"


@dataclass
class RunInfo:
    """A run directory's summary and analyzed system."""

    root: Path
    summary: dict
    system: Any
    surface: int
    surface_label: str
    threshold_waves: float
    wavelength_um: float
    footprint: tuple[float, float, float]          # cx, cy, radius (mm)
    fields_spec: str
    pupil_spec: str

    @property
    def system_name(self) -> str:
        return str(self.system.name or self.summary["inputs"].get("system") or "system")


@dataclass
class RunBand:
    """One band of a run, read from ``summary.yaml`` and ``bands/<key>.yaml``.

    Attributes
    ----------
    key, label : str
        ``slope_1_1p5`` and ``1:1.5``.
    band : dict
        ``lo``, ``hi``, ``kind``, ``unit``.
    envelope : str
        ``guaranteed`` or ``paper``.
    alignment : str
        What the band's class removes (``piston-tilt``, ``none``, ...); ``none`` for paper runs.
    error_class : dict
        The band's ``error_class`` (empty for paper runs).
    stats : dict
        The band's ``stats``.
    surfaces : dict
        ``"upper"``, ``"lower"`` -> ErrorSurface (absent when the band has no envelope).
    worst : list of dict
        Per analysis field with a worst admissible error: ``{"field": i (0-based), "field_xy":
        (x, y), "pv_waves": real-ray PV with it, "error": ErrorSurface}``.
    worst_field : int or None
        The field whose worst error gives the band's worst PV.
    """

    key: str
    label: str
    band: dict
    envelope: str
    alignment: str
    error_class: dict
    stats: dict
    surfaces: dict = field(default_factory=dict)
    worst: list = field(default_factory=list)
    worst_field: int | None = None
    map_csv: Path | None = None
    _csv_mask: tuple | None = field(default=None, repr=False)

    def csv_mask(self):
        """``(x nodes, y nodes, mask (ny, nx))`` of the run's map CSV (nodes with values), or None."""
        if self._csv_mask is None and self.map_csv is not None:
            try:
                a = np.loadtxt(self.map_csv, delimiter=",", skiprows=1, usecols=(0, 1, 2), ndmin=2)
            except (OSError, ValueError):
                a = None
            if a is not None and a.size:
                xs, ys = np.unique(a[:, 0]), np.unique(a[:, 1])
                if xs.size >= 2 and ys.size >= 2 and xs.size * ys.size == a.shape[0]:
                    m = np.zeros((ys.size, xs.size), bool)
                    m[np.searchsorted(ys, a[:, 1]), np.searchsorted(xs, a[:, 0])] = np.isfinite(a[:, 2])
                    self._csv_mask = (xs, ys, m)
        return self._csv_mask

    def class_text(self) -> str:
        """The admissible class in words (for file headers)."""
        b = self.band
        unit = b.get("unit", "")
        if self.envelope != "guaranteed":
            return (f"paper envelope: least-squares upper/lower surfaces of the {b.get('kind')} band "
                    f"{b.get('lo'):g}..{b.get('hi'):g} {unit} (no admissible class)")
        c = self.error_class
        words = c.get("words") or {}
        if words.get("summary"):               # the class plugin's own statement (this version's bands)
            return (str(words["summary"]).replace("≤", "<=").replace("µ", "u").replace("–", "-")
                    .replace("∞", "inf"))      # file headers stay ASCII
        cap = c.get("cap")
        what = {"slope": "SlopeRMS (Eq. 8, over the footprint rays)", "slope-max": "largest local slope",
                "height-rms": "RMS height"}.get(str(cap), str(cap))
        val = c.get("cap_value")
        cu = c.get("cap_unit", "")
        if cu == "rad" and val is not None:
            val, cu = float(val) * 1e6, "urad"
        elif cu == "mm" and val is not None:
            val, cu = float(val) * 1e3, "um"
        txt = f"{what} <= {val:g} {cu}" if val is not None else f"{what}"
        if c.get("band_kind") == "frequency":
            txt += f", terms of spatial frequency {b.get('lo'):g}..{b.get('hi'):g} {unit}"
        return txt + f"; alignment {self.alignment} removed" if self.alignment not in ("none", "") else txt

    def names(self) -> list[str]:
        """The maps this band has: ``upper``, ``lower`` (when it has an envelope), ``worst_f<i>``
        (1-based analysis field index) for each worst admissible error."""
        out = [s for s in ("upper", "lower") if s in self.surfaces]
        out += [f"worst_f{w['field'] + 1}" for w in self.worst]
        return out

    def error(self, name: str):
        """The ErrorSurface of a map name (:meth:`names`)."""
        if name in self.surfaces:
            return self.surfaces[name]
        for w in self.worst:
            if name == f"worst_f{w['field'] + 1}":
                return w["error"]
        raise InputError(f"band {self.label}: no map {name!r} (maps: {', '.join(self.names()) or 'none'})")


def load_run_info(run_dir) -> RunInfo:
    """The run's summary and its system (reloaded from ``inputs.source`` and checked against the
    recorded hash)."""
    from ..analysis.montecarlo.store import load_run

    root = Path(run_dir)
    summary, system = load_run(root)
    inputs = summary["inputs"]
    k = inputs.get("surface")
    if isinstance(k, (list, tuple)):
        if len(k) != 1:
            raise InputError(f"{root}: a run of several surfaces ({k}); export reads one-surface runs")
        k = k[0]
    try:
        k = int(k)
    except (TypeError, ValueError):
        raise InputError(f"{root}/summary.yaml: inputs.surface {k!r} is not a surface index") from None
    fp = summary.get("footprint") or {}
    try:
        footprint = (float(fp["cx"]), float(fp["cy"]), float(fp["radius"]))
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{root}/summary.yaml: no footprint (cx, cy, radius)") from None
    return RunInfo(root, summary, system, k, str(inputs.get("surface_label") or system.surfaces[k].label),
                   float(inputs["threshold_waves"]), float(inputs.get("wavelength_um", system.wavelength)),
                   footprint, str(inputs.get("fields", "")), str(inputs.get("pupil", "")))


def _select(info: RunInfo, band: str | None):
    from ..analysis.bands import Band, parse_band

    kind = info.summary["inputs"].get("band_kind", "slope")
    entries = []
    for bd in info.summary.get("bands", []) or []:
        b = Band.from_dict(bd["band"])
        entries.append((b, bd))
    if not entries:
        raise InputError(f"{info.root}/summary.yaml lists no bands")
    if band is None:
        return entries
    want = parse_band(band, kind)
    hit = [e for e in entries if e[0].key == want.key]
    if not hit:
        avail = ", ".join(f"{b.lo:g}:{b.hi:g}" for b, _ in entries)
        raise InputError(f"{info.root}: band {band!r} ({kind}) is not in the run; bands analyzed: {avail}")
    return hit


def run_bands(run_dir, band: str | None = None, info: RunInfo | None = None) -> list[RunBand]:
    """The bands of a run (all, or the one ``band`` = ``"LO:HI"`` names) as :class:`RunBand`."""
    import yaml

    from ..analysis.rundir import RunDir
    from ..api import ErrorSurface

    info = info or load_run_info(run_dir)
    rd = RunDir(info.root)
    out = []
    for b, bd in _select(info, band):
        p = rd.band(b.key)
        if not p.is_file():
            raise InputError(f"{info.root}: band {b.label} has no {p.relative_to(info.root)}")
        try:
            # the C loader when PyYAML has it: a band file holds its map CSV as one long string
            d = yaml.load(p.read_text(encoding="utf-8"), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
        except (OSError, yaml.YAMLError) as exc:
            raise InputError(f"{p}: not readable YAML ({exc})") from None
        if not isinstance(d, dict):
            raise InputError(f"{p}: not a band file")
        stats = d.get("stats") or {}
        envelope = str(stats.get("envelope", "paper"))
        es = d.get("error_surface") or {}
        surfaces = {}
        for side in ("upper", "lower"):
            if isinstance(es.get(side), dict):
                surfaces[side] = ErrorSurface.from_dict(es[side])
        template = surfaces.get("upper") or (ErrorSurface.from_dict(es["basis"]) if isinstance(es.get("basis"), dict)
                                             else None)
        worst = []
        fields_xy = _analysis_fields(info, d)
        for f, alpha in enumerate(d.get("worst_errors_mm") or []):
            if alpha is None:
                continue
            if template is None:
                raise InputError(f"{p}: worst_errors_mm without an error_surface to evaluate them on")
            a = np.asarray(alpha, float)
            if a.size != template.n_coefficients:
                raise InputError(f"{p}: worst_errors_mm[{f}] has {a.size} coefficients, the error surface "
                                 f"{template.n_coefficients}")
            pv = None
            for r in d.get("forward_check") or []:
                if r.get("side") == "worst" and f < len(fields_xy) and \
                        np.allclose([r.get("field_x"), r.get("field_y")], fields_xy[f]):
                    pv = float(r.get("pv_waves"))
            worst.append({"field": f, "field_xy": tuple(fields_xy[f]) if f < len(fields_xy) else (math.nan,) * 2,
                          "pv_waves": pv, "error": template.with_coefficients(a)})
        wf = None
        if worst:
            pvs = [w["pv_waves"] if w["pv_waves"] is not None else -math.inf for w in worst]
            wf = worst[int(np.argmax(pvs))]["field"]
        out.append(RunBand(b.key, b.label, dict(d.get("band") or bd["band"]), envelope,
                           str(stats.get("alignment", "none")) if envelope == "guaranteed" else "none",
                           dict(d.get("error_class") or {}), dict(stats), surfaces, worst, wf,
                           rd.map_csv(b.key) if rd.map_csv(b.key).is_file() else None))
    return out


def _analysis_fields(info: RunInfo, d: dict) -> list[tuple[float, float]]:
    """The analysis' field points (in the order ``worst_errors_mm`` follows)."""
    from .. import sampling
    from ..errors import SurfvarError

    try:
        fg = sampling.parse_fields(info.fields_spec or None, info.system)
        return [(float(a), float(b)) for a, b in zip(fg.x, fg.y)]
    except SurfvarError:                   # fall back to the forward check's fields
        return [(float(r["field_x"]), float(r["field_y"])) for r in d.get("forward_check") or []]


def footprint_mask(rb: RunBand, info: RunInfo, x: np.ndarray, y: np.ndarray, margin_cells: int = 2) -> np.ndarray:
    """(ny, nx) bool: grid nodes on the beam footprint (the run's map CSV: its nodes with values,
    each export node taking its nearest CSV node), grown by ``margin_cells`` cells (and by one
    CSV cell, the CSV's resolution); without a map CSV, the footprint's enclosing circle grown
    the same way."""
    from scipy import ndimage

    X, Y = np.meshgrid(x, y)
    h = min(float(x[1] - x[0]), float(y[1] - y[0]))
    cx, cy, r = info.footprint
    grow = margin_cells
    inside = None
    csv = rb.csv_mask()
    if csv is not None and csv[2].any():
        cxs, cys, grid_ok = csv
        hx, hy = cxs[1] - cxs[0], cys[1] - cys[0]
        ix = np.clip(np.rint((X - cxs[0]) / hx), 0, cxs.size - 1).astype(int)
        iy = np.clip(np.rint((Y - cys[0]) / hy), 0, cys.size - 1).astype(int)
        within = (X >= cxs[0] - 0.5 * hx) & (X <= cxs[-1] + 0.5 * hx) & (Y >= cys[0] - 0.5 * hy) & \
                 (Y <= cys[-1] + 0.5 * hy)
        inside = grid_ok[iy, ix] & within
        grow += int(math.ceil(max(hx, hy) / h))
    if inside is None:
        inside = (X - cx) ** 2 + (Y - cy) ** 2 <= r * r
    return ndimage.binary_dilation(inside, iterations=grow) if grow > 0 else inside


def band_maps(run_dir, band: str | None = None, x=None, y=None, n: int = 129, margin_cells: int = 2,
              info: RunInfo | None = None, names=None) -> dict[str, SurfaceMap]:
    """The band's maps on a grid: ``upper``, ``lower``, ``worst_f<i>`` -> SurfaceMap (mm, exact
    derivatives), nodata off the beam footprint beyond ``margin_cells``.

    Parameters
    ----------
    run_dir : path
    band : str, optional
        ``"LO:HI"``; required when the run has several bands.
    x, y : array, optional
        The grid (local mm, evenly spaced); default ``n`` x ``n`` nodes over the footprint's
        enclosing square plus ``margin_cells``.
    names : iterable of str, optional
        Only these maps (default all, :meth:`RunBand.names`).

    Returns
    -------
    dict
        name -> SurfaceMap; each map's ``meta`` holds what the file headers state: ``system``,
        ``surface``, ``surface_label``, ``band``, ``band_key``, ``threshold_waves``,
        ``wavelength_um``, ``class``, ``alignment``, ``envelope``, ``sign``, ``frame``, ``map``,
        and for a worst error ``field`` / ``field_xy`` / ``pv_waves``; ``in_footprint`` is not
        stored (see :func:`footprint_mask`).
    """
    info = info or load_run_info(run_dir)
    bands = run_bands(run_dir, band, info)
    if len(bands) != 1:
        raise InputError(f"{info.root}: the run has {len(bands)} bands; name one (--band LO:HI)")
    rb = bands[0]
    if x is None or y is None:
        x, y = square_grid(info.footprint, n, margin_cells)
    keep = footprint_mask(rb, info, np.asarray(x, float), np.asarray(y, float), margin_cells)
    out = {}
    for name in (names or rb.names()):
        m = sample_shape(rb.error(name), x, y).masked(keep)
        out[name] = m.with_meta(**map_meta(info, rb, name))
    return out


def square_grid(footprint, n: int, margin_cells: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """``n`` x ``n`` nodes centred on the footprint, the enclosing circle plus ``margin_cells``
    cells inside the square."""
    cx, cy, r = footprint
    if n - 1 <= 2 * margin_cells:
        raise InputError(f"a grid of {n} nodes cannot hold a margin of {margin_cells} cells each side")
    half = r * (n - 1) / (n - 1 - 2 * margin_cells)
    g = np.linspace(-half, half, n)
    return cx + g, cy + g


def map_meta(info: RunInfo, rb: RunBand, name: str) -> dict:
    """What the exported files say about one map."""
    b = rb.band
    meta = {"system": info.system_name, "surface": info.surface, "surface_label": info.surface_label,
            "band": f"{b.get('kind')} {b.get('lo'):g}:{b.get('hi'):g} {b.get('unit', '')}".strip(),
            "band_key": rb.key, "threshold_waves": info.threshold_waves, "wavelength_um": info.wavelength_um,
            "class": rb.class_text(), "alignment": rb.alignment, "envelope": rb.envelope, "sign": SIGN,
            "frame": FRAME, "map": name, "run": str(info.root)}
    for w in rb.worst:
        if name == f"worst_f{w['field'] + 1}":
            meta.update({"field": w["field"] + 1, "field_xy": list(w["field_xy"]), "pv_waves": w["pv_waves"]})
    return meta
