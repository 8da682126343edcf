"""``surfvar export``: a run's maps and worst admissible errors as shop files, and the
prescription with the worst error attached, checked by re-importing it.

Per band of the run (and its analyzed surface): the ``upper`` and ``lower`` maps and each
field's worst admissible error ``worst_f<i>`` (guaranteed runs), each in one file of the chosen
format (Grid Sag ``.DAT``, CODE V INT, CSV), their headers stating system, surface, band, W,
class, alignment, units, frame and sign. For ``grid-sag`` and ``codev-int`` also the system
with one map attached to the surface (``attach``; default the worst error of the field that
decides the band's worst PV), as ``.zmx`` + Grid Sag ``.DAT`` or ``.seq`` + INT file,
re-imported and traced against surfvar's own evaluation of that error; the difference is in
``export.yaml``.

The grid: square, centred on the footprint, two cells beyond its enclosing circle, its
spacing the coarsest of 65, 129, 257, 513 nodes per side at which the format's interpolant
(bicubic with the file's exact derivatives for Grid Sag; with finite-difference derivatives for
INT and CSV) reproduces every exported sag within :data:`OPL_TARGET_WAVES` of optical path on
the footprint: sag error x (n_in + n_out) <= 2e-5 waves, a fifth of the 1e-4 wave round-trip
tolerance (a PV moves by at most twice the largest path error). The INT integers' quantization
does not shrink with the spacing and is reported beside it. Maps hold no data beyond the beam
footprint plus that margin. docs/formats-shop.md describes the files.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import InputError
from .grid import SurfaceMap, sample_shape
from .run_maps import FRAME, SIGN, RunBand, RunInfo, footprint_mask, load_run_info, map_meta, run_bands, square_grid

__all__ = ["FORMATS", "OPL_TARGET_WAVES", "GRID_SIZES", "export_run", "choose_grid", "fixed_reference_pv",
           "header_items"]

FORMATS = ("grid-sag", "codev-int", "csv")
#: the largest optical-path error (waves) the grid's interpolation may add on the footprint
OPL_TARGET_WAVES = 2e-5
#: nodes per side tried, coarsest first
GRID_SIZES = (65, 129, 257, 513)
MARGIN_CELLS = 2
_EXT = {"grid-sag": "DAT", "codev-int": "int", "csv": "csv"}


def _test_points(footprint, n: int = 4000, seed: int = 20261225) -> tuple[np.ndarray, np.ndarray]:
    cx, cy, r = footprint
    rng = np.random.default_rng(seed)
    rr = r * np.sqrt(rng.uniform(0.0, 1.0, n))
    t = rng.uniform(-math.pi, math.pi, n)
    return cx + rr * np.cos(t), cy + rr * np.sin(t)


def _as_format(m: SurfaceMap, fmt: str) -> SurfaceMap:
    """What a reader of ``fmt`` gets back of ``m``: Grid Sag keeps the derivatives; INT keeps the
    integers (quantized as :func:`surfvar.shop.codev_int.write_int` does) without derivatives;
    CSV keeps the values without derivatives."""
    if fmt == "grid-sag":
        return m
    if fmt == "codev-int":
        from .codev_int import MAX_COUNT

        ok = np.isfinite(m.z)
        peak = float(np.max(np.abs(m.z[ok]))) if ok.any() else 0.0
        if peak > 0:
            q = peak / MAX_COUNT
            return SurfaceMap(m.x, m.y, np.rint(m.z / q) * q, meta=m.meta)
    return m.without_derivatives()


def format_error(functions, x, y, footprint, fmt: str) -> float:
    """The largest |sag read back from format ``fmt`` - exact sag| (mm) of ``functions`` on the
    grid ``x``, ``y``, at 4000 points on the footprint (inf if a point has no value)."""
    px, py = _test_points(footprint)
    worst = 0.0
    for f in functions:
        m = _as_format(sample_shape(f, x, y), fmt)
        err = np.abs(m.evaluate(px, py) - f.sag(px, py))
        worst = max(worst, float(np.max(err)) if np.all(np.isfinite(err)) else math.inf)
    return worst


def choose_grid(functions, footprint, tol_mm: float, fmt: str, sizes=GRID_SIZES, margin_cells: int = MARGIN_CELLS):
    """The coarsest square grid of ``sizes`` nodes per side over ``footprint`` on which every
    sag function of ``functions`` (objects with ``sag`` / ``sag_gradient``) is interpolated
    within ``tol_mm`` at 4000 points on the footprint: with exact derivatives for ``grid-sag``,
    with finite-difference ones for ``codev-int`` and ``csv`` (the INT integers' quantization is
    left out here: it does not shrink with the spacing; :func:`format_error` includes it).

    Returns ``(x, y, max_error_mm, met)``; when no size meets the tolerance, the finest grid and
    ``met`` False.
    """
    interp = "grid-sag" if fmt == "grid-sag" else "csv"
    best = None
    for n in sizes:
        x, y = square_grid(footprint, n, margin_cells)
        worst = format_error(functions, x, y, footprint, interp)
        best = (x, y, worst, worst <= tol_mm)
        if worst <= tol_mm:
            break
    return best


def header_items(meta: dict, extra=()) -> list[tuple[str, object]]:
    """The ``key: value`` lines every exported file carries."""
    items = [("system", meta.get("system")), ("surface", f"{meta.get('surface')} ({meta.get('surface_label')})"),
             ("band", f"{meta.get('band')} (key {meta.get('band_key')})"),
             ("W", f"{meta.get('threshold_waves'):g} waves PV at {meta.get('wavelength_um'):g} um"),
             ("envelope", meta.get("envelope")), ("class", meta.get("class")),
             ("alignment", meta.get("alignment")), ("map", meta.get("map"))]
    if "field" in meta:
        fx, fy = meta["field_xy"]
        pv = meta.get("pv_waves")
        items.append(("worst error of field", f"{meta['field']} at ({fx:g}, {fy:g})"
                      + (f", real-ray PV {pv:.6g} waves in the analysis" if pv is not None else "")))
    items += [("units", "x, y in mm; z as the format states (Grid Sag: mm; INT: integers * WVL / SSZ um; "
                        "CSV: um)"),
              ("frame", meta.get("frame", FRAME)), ("sign", meta.get("sign", SIGN)), *extra]
    return items


def _comments(meta: dict, extra=()) -> list[str]:
    return [f"surfvar export of run {meta.get('run')}"] + [f"{k}: {v}" for k, v in header_items(meta, extra)]


def fixed_reference_pv(setup, system) -> tuple[np.ndarray, int]:
    """``(pv, lost)``: (F,) PV (waves) of ``system`` traced over ``setup``'s fields and pupil to
    the nominal's fixed reference spheres (the analysis' own measure: the range of each field's
    path lengths), and the number of rays lost."""
    from ..tracer import launch_rays, propagate
    from ..wavefront import opl_at_reference

    F, R = setup.F, setup.R
    fx, fy = np.repeat(setup.fields.x, R), np.repeat(setup.fields.y, R)
    px, py = np.tile(setup.pupil.px, F), np.tile(setup.pupil.py, F)
    ind = system.indices(setup.wavelength_um)
    st = launch_rays(system, fx, fy, px, py, indices=ind, radius=setup.radius)
    propagate(system, st, len(system.surfaces) - 1, indices=ind)
    T = opl_at_reference(setup.centre, setup.sphere_r, setup.sphere_d, setup.n_image, st.positions(),
                         st.directions(), st.opl)
    T = np.where(st.valid, T, np.nan).reshape(F, R)
    return (np.nanmax(T, axis=1) - np.nanmin(T, axis=1)) / setup.wavelength_mm, int((~st.valid).sum())


def _own_pv(setup, error) -> np.ndarray:
    from ..analysis.engine import evaluate

    ev = evaluate(setup, error)
    T = np.where(ev.valid, ev.T, np.nan).reshape(setup.F, setup.R)
    return (np.nanmax(T, axis=1) - np.nanmin(T, axis=1)) / setup.wavelength_mm


def _g_sum(info: RunInfo) -> float:
    ind = info.system.indices(info.wavelength_um)
    k = info.surface
    n_in = abs(float(ind[k - 1]))
    n_out = n_in if info.system.surfaces[k].mirror else abs(float(ind[k]))
    return n_in + n_out


def export_run(run_dir, out_dir, fmt: str, band: str | None = None, surface=None, check: bool = True,
               attach: str = "worst", progress=None) -> dict:
    """Write the shop files of a run (see the module docstring) into ``out_dir``.

    Parameters
    ----------
    run_dir, out_dir : path
    fmt : {"grid-sag", "codev-int", "csv"}
    band : str, optional
        ``"LO:HI"``: one band (default all).
    surface : int or str, optional
        The analyzed surface's index or label; refused when it is not the run's.
    check : bool
        Re-import the exported prescription and trace it (grid-sag, codev-int).
    attach : str
        The map attached to the exported prescription (grid-sag, codev-int): ``worst`` (the
        worst error of the field that decides the band's worst PV; none when the band has no
        worst errors, e.g. a paper run), a map name (``upper``, ``lower``, ``worst_f<i>``), or
        ``none``.
    progress : callable(str), optional
        Told what is being written.

    Returns
    -------
    dict
        The manifest, also written as ``out_dir/export.yaml``.
    """
    import yaml

    from ..analysis.rundir import safe_name
    from ..native import atomic_write_text

    if fmt not in FORMATS:
        raise InputError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    info = load_run_info(run_dir)
    if surface is not None and str(surface) not in (str(info.surface), info.surface_label):
        raise InputError(f"{info.root}: the run analyzed surface {info.surface} ({info.surface_label}), not "
                         f"{surface!r}")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the output folder ({exc.strerror or exc})") from None
    bands = run_bands(info.root, band, info)
    targets = {rb.key: _attach_target(rb, attach) for rb in bands}      # refuse a bad --attach before writing
    stem0 = f"{safe_name(info.system_name)}_s{info.surface}"
    lam_mm = info.wavelength_um * 1e-3
    tol_mm = OPL_TARGET_WAVES * lam_mm / _g_sum(info)
    setup = None
    manifest = {"surfvar_export": 1, "run": str(info.root), "format": fmt, "system": info.system_name,
                "surface": info.surface, "surface_label": info.surface_label, "sign": SIGN, "frame": FRAME,
                "threshold_waves": info.threshold_waves, "wavelength_um": info.wavelength_um,
                "interpolation_target_opl_waves": OPL_TARGET_WAVES, "bands": []}
    for rb in bands:
        entry = {"band": rb.label, "key": rb.key, "envelope": rb.envelope, "class": rb.class_text(),
                 "alignment": rb.alignment, "files": []}
        names = rb.names()
        if not names:
            entry["note"] = "no maps: the band has no envelope and no worst errors"
            manifest["bands"].append(entry)
            continue
        if progress:
            progress(f"band {rb.label}: choosing the grid")
        funcs = [rb.error(n) for n in names]
        x, y, err_mm, met = choose_grid(funcs, info.footprint, tol_mm, fmt)
        keep = footprint_mask(rb, info, x, y, MARGIN_CELLS)
        core = footprint_mask(rb, info, x, y, 0)
        entry["grid"] = {"nx": int(x.size), "ny": int(y.size), "dx_mm": float(x[1] - x[0]),
                         "dy_mm": float(y[1] - y[0]), "x_mm": [float(x[0]), float(x[-1])],
                         "y_mm": [float(y[0]), float(y[-1])], "margin_cells": MARGIN_CELLS,
                         "max_interpolation_error_mm": err_mm,
                         "max_interpolation_error_opl_waves": err_mm * _g_sum(info) / lam_mm,
                         "target_met": bool(met)}
        if fmt == "codev-int":
            q = format_error(funcs, x, y, info.footprint, fmt)
            entry["grid"]["max_error_with_quantization_mm"] = q
            entry["grid"]["max_error_with_quantization_opl_waves"] = q * _g_sum(info) / lam_mm
        for name in names:
            m = sample_shape(rb.error(name), x, y).masked(keep).with_meta(**map_meta(info, rb, name))
            path = out / f"{stem0}_{rb.key}_{name}.{_EXT[fmt]}"
            rec = {"map": name, "path": path.name}
            if progress:
                progress(f"band {rb.label}: {path.name}")
            if fmt == "grid-sag":
                from .gridsag import write_grid_sag

                write_grid_sag(path, m, "mm", _comments(m.meta, [("grid", "z in mm, derivatives exact; no data "
                                                                  "beyond the beam footprint plus 2 cells")]))
            elif fmt == "codev-int":
                from .codev_int import write_int

                info_int = write_int(path, m, info.wavelength_um, title=f"{info.system_name} S{info.surface} "
                                     f"{rb.key} {name}", comments=_comments(m.meta))
                rec["ssz"] = info_int["ssz"]
                rec["resolution_um"] = info_int["resolution_um"]
            else:
                from .csvgrid import write_csv_grid

                write_csv_grid(path, m, header_items(m.meta, [("columns", "x_mm, y_mm (node), z_um (nan: no "
                                                               "data), in_footprint (1 on the beam footprint)")]),
                               in_footprint=core, title=f"surfvar export: {name} map of band {rb.label}")
            ok = np.isfinite(m.z)
            rec["pv_um"] = float(np.ptp(m.z[ok & core]) * 1e3) if (ok & core).any() else None
            entry["files"].append(rec)
        target = targets[rb.key]
        if fmt in ("grid-sag", "codev-int") and target is not None:
            if setup is None and check:
                from ..analysis.engine import prepare

                if progress:
                    progress("tracing the nominal system (fixed reference spheres)")
                setup = prepare(info.system, info.surface, info.fields_spec or None, info.pupil_spec or None)
            entry["prescription"] = _prescription(info, rb, target, fmt, out, stem0, tol_mm,
                                                  setup if check else None, progress)
        manifest["bands"].append(entry)
    atomic_write_text(out / "export.yaml", yaml.safe_dump(manifest, sort_keys=False))
    return manifest


def _attach_target(rb: RunBand, attach: str) -> str | None:
    """The map name ``attach`` selects in band ``rb`` (None: no prescription)."""
    if attach == "worst":
        return None if rb.worst_field is None else f"worst_f{rb.worst_field + 1}"
    if attach == "none":
        return None
    if attach not in rb.names():
        raise InputError(f"--attach {attach!r}: band {rb.label} has the maps {', '.join(rb.names()) or 'none'} "
                         "(or give worst / none)")
    return attach


def _prescription(info: RunInfo, rb: RunBand, name: str, fmt: str, out: Path, stem0: str, tol_mm: float, setup,
                  progress):
    """Write the system with the map ``name`` on the analyzed surface; re-import and trace."""
    from ..importing import load_system
    from ..shapes import GridSagShape
    from .gridsag import fold_for_grid_sag

    error = rb.error(name)
    k = info.surface
    nominal = info.system.surfaces[k].shape
    stem = f"{stem0}_{rb.key}_{name}"
    meta = map_meta(info, rb, name)
    if fmt == "grid-sag":
        from ..importers.zemax.writer import write_zmx      # noqa: the writer lives with its reader

        dep = _Departure(nominal, error)
        x, y, err_mm, met = choose_grid([dep], info.footprint, tol_mm, fmt)
        shape = fold_for_grid_sag(nominal, error, x, y, meta=meta)
        system = info.system.with_surface(k, shape=shape)
        path = out / f"{stem}.zmx"
        if progress:
            progress(f"band {rb.label}: {path.name} (+ its Grid Sag file)")
        write_zmx(system, path, grid_comments=_comments(meta, [("grid", "the whole departure from the base "
                                                                 "conic plus the error, mm, exact derivatives")]))
        grid_file = f"{path.stem}_S{k}.DAT"
    else:
        from ..importers.codev.writer import save_seq       # noqa: the writer lives with its reader

        x, y, err_mm, met = choose_grid([error], info.footprint, tol_mm, fmt)
        shape = GridSagShape(nominal, sample_shape(error, x, y, meta=meta))
        system = info.system.with_surface(k, shape=shape)
        path = out / f"{stem}.seq"
        if progress:
            progress(f"band {rb.label}: {path.name} (+ its INT file)")
        save_seq(system, path, int_comments=_comments(meta))
        grid_file = f"{path.stem}_S{k}.int"
    rec = {"path": path.name, "grid_file": grid_file, "map": name,
           "grid": {"nx": int(x.size), "ny": int(y.size), "dx_mm": float(x[1] - x[0]),
                    "max_interpolation_error_mm": err_mm,
                    "max_interpolation_error_opl_waves": err_mm * _g_sum(info) / (info.wavelength_um * 1e-3),
                    "target_met": bool(met)}}
    if setup is not None:
        if progress:
            progress(f"band {rb.label}: re-importing {path.name} and tracing it")
        back = load_system(path)
        pv_back, lost = fixed_reference_pv(setup, back)
        pv_own = _own_pv(setup, error)
        rec["check"] = {"what": "PV per analysis field to the nominal's fixed reference spheres: surfvar's own "
                                "evaluation of the error vs the re-imported prescription",
                        "pv_own_waves": [float(v) for v in pv_own],
                        "pv_reimported_waves": [float(v) for v in pv_back],
                        "max_abs_difference_waves": float(np.nanmax(np.abs(pv_back - pv_own))),
                        "lost_rays": lost}
    if "field" in meta:
        rec["field"], rec["field_xy"] = meta["field"], meta["field_xy"]
    return rec


class _Departure:
    """``shape - its Grid Sag base + error``: what a Zemax Grid Sag grid must hold (for choosing
    the grid)."""

    def __init__(self, shape, error):
        from .gridsag import fold_for_grid_sag

        probe = fold_for_grid_sag(shape, None, np.array([-1.0, 0.0, 1.0, 2.0, 3.0]), np.array([-1.0, 0.0, 1.0,
                                                                                               2.0, 3.0]))
        self.base = probe.base
        self.shape = shape
        self.error = error

    def sag_gradient(self, x, y):
        z, zx, zy = self.shape.sag_gradient(x, y)
        b, bx, by = self.base.sag_gradient(x, y)
        e, ex, ey = self.error.sag_gradient(x, y)
        return z - b + e, zx - bx + ex, zy - by + ey

    def sag(self, x, y):
        return self.sag_gradient(x, y)[0]
