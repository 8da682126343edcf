"""``surfvar check``: does a measured surface pass? (docs/checking.md)

Given a run directory (``surfvar analyze``) and a measured map of the analysed surface:

1. the map is read (:mod:`.measured`), placed in the surface's local frame and sampled on the
   run's footprint grid (the uniform grid over the footprint's enclosing circle, masked to the beam
   footprint, that the envelope and the class are defined on); a map that does not cover the
   footprint, or whose heights are implausible for a figure error, is refused (InputError, exit 2);
2. piston and tilt are removed as the band's class defines (``error_class.alignment``): a least-
   squares fit with uniform weight over the footprint area, as interferometry software fits;
3. **envelope**: the residual against the band's lower and upper maps at every grid point
   (``inside_envelope``, ``max_excess_um``);
4. **real rays**: the residual (the map less the same piston and tilt, over the whole placed
   map) is added to the nominal surface as a bicubic sag overlay and the run's fields and pupil
   are traced to the fixed nominal reference spheres; each field's PV is taken on the band's
   reference (best-tilt for piston-tilt alignment, the fixed spheres otherwise) and compared with
   W — the definitive verdict (``pass``);
5. **class**: :func:`class_value` (SlopeRMS over the footprint, max slope, RMS).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from .grid import SurfaceMap
from .measured import Placement, fill_nearest, placed_extent, read_measured, resample_local, sample

__all__ = ["CheckResult", "check", "class_value", "align", "COVERAGE_MIN", "PLAUSIBLE_PV_MAX_UM",
           "PLAUSIBLE_RMS_MIN_UM", "EXIT_FAIL"]

COVERAGE_MIN = 0.99            # share of the footprint grid the map must cover
PLAUSIBLE_PV_MAX_UM = 100.0    # a residual PV above this is no figure error of a finished surface
PLAUSIBLE_RMS_MIN_UM = 1e-6    # 1 pm RMS: far below any interferometer's noise floor
EXIT_FAIL = 4                  # the CLI's exit status for a part that fails


@dataclass
class CheckResult:
    """What :func:`check` found; :meth:`to_dict` is the ``--json`` document."""

    summary: dict
    grid: tuple                      # (X, Y, mask) footprint grid (mm)
    residual_mm: np.ndarray          # on the grid, NaN off the footprint
    upper_mm: np.ndarray
    lower_mm: np.ndarray
    doc: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return bool(self.doc["pass"])

    def to_dict(self) -> dict:
        return self.doc


def _select_band(run: Path, summary: dict, band: str | None) -> dict:
    from ..analysis.bands import Band, parse_band

    bands = summary.get("bands") or []
    if not bands:
        raise InputError(f"{run}: summary.yaml lists no bands")
    kind = summary["inputs"].get("band_kind", "slope")
    have = [(Band.from_dict({"kind": kind, **b["band"]}), b) for b in bands]
    names = ", ".join(f"{b.lo:g}:{b.hi:g}" for b, _ in have)
    if band is None:
        if len(have) > 1:
            raise InputError(f"{run}: the run has {len(have)} bands ({names}); choose one with --band LO:HI")
        return have[0][1]
    want = parse_band(band, kind)
    for b, bd in have:
        # by key, or by range (a band of another class than slope-rms has its class in its key)
        if b.key == want.key or (b.lo == want.lo and b.hi == want.hi):
            return bd
    raise InputError(f"{run}: band {band!r} is not in the run; bands analyzed: {names}")


def _band_file(run: Path, bd: dict) -> dict:
    import yaml

    from ..analysis.bands import Band
    from ..analysis.rundir import RunDir

    b = Band.from_dict(bd["band"])
    p = RunDir(run).band(b.key)
    if not p.is_file():
        raise InputError(f"{run}: band {b.label} has no {p.relative_to(run)} (the band's maps)")
    try:
        d = yaml.safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise InputError(f"{p}: not readable YAML ({exc})") from None
    if not isinstance(d, dict) or not isinstance(d.get("error_surface"), dict):
        raise InputError(f"{p}: no error_surface (the band's maps)")
    return d


def _envelope(es: dict, x, y):
    """Upper and lower maps (mm) at local points; ±inf for a band with no envelope (unbounded)."""
    from ..api import ErrorSurface

    if "upper" not in es or "lower" not in es:
        return np.full(np.shape(x), math.inf), np.full(np.shape(x), -math.inf)
    up = ErrorSurface.from_dict(es["upper"]).sag(x, y)
    lo = ErrorSurface.from_dict(es["lower"]).sag(x, y)
    return np.asarray(up, float), np.asarray(lo, float)


def align(x, y, z, alignment: str):
    """The least-squares piston (and tilt) of ``z`` at points (x, y), uniform weight, as a function
    of (x, y); ``alignment`` none gives zero. Returns ``(plane(x, y), coefficients [c, a, b])``."""
    ok = np.isfinite(z)
    if alignment == "none":
        return (lambda X, Y: np.zeros(np.shape(X))), np.zeros(3)
    if alignment not in ("piston", "piston-tilt"):
        raise InputError(f"alignment {alignment!r} unknown")
    xs, ys = x[ok], y[ok]
    x0, y0 = float(xs.mean()), float(ys.mean())
    s = max(float(np.ptp(xs)), float(np.ptp(ys)), 1e-12)
    cols = [np.ones_like(xs)]
    if alignment == "piston-tilt":
        cols += [(xs - x0) / s, (ys - y0) / s]
    c = np.linalg.lstsq(np.stack(cols, axis=-1), z[ok], rcond=None)[0]
    c = np.concatenate([c, np.zeros(3 - c.size)])

    def plane(X, Y):
        return c[0] + c[1] * (np.asarray(X) - x0) / s + c[2] * (np.asarray(Y) - y0) / s

    # coefficients in mm and mm/mm about the local origin
    return plane, np.array([c[0] - c[1] * x0 / s - c[2] * y0 / s, c[1] / s, c[2] / s])


def _gradient(z: np.ndarray, dx: float, dy: float):
    """Central differences where both neighbours have data, one-sided where one has, NaN else."""
    def d(a, h, axis):
        a = np.moveaxis(a, axis, -1)
        out = np.full(a.shape, np.nan)
        fwd = np.full(a.shape, np.nan)
        bwd = np.full(a.shape, np.nan)
        fwd[..., :-1] = (a[..., 1:] - a[..., :-1]) / h
        bwd[..., 1:] = (a[..., 1:] - a[..., :-1]) / h
        cen = 0.5 * (fwd + bwd)
        out = np.where(np.isfinite(cen), cen, np.where(np.isfinite(fwd), fwd, bwd))
        return np.moveaxis(out, -1, axis)

    return d(z, dx, 1), d(z, dy, 0)


def class_value(band_dict: dict, smap: SurfaceMap, band_file: dict | None = None) -> dict:
    """The measured residual's value in the band's admissible class (``band_dict["error_class"]``).

    ``smap``: the residual (piston and tilt removed as the class aligns them) on a regular grid,
    NaN off the footprint; every statistic is a uniform mean over its grid points (the footprint's
    area), slopes by finite differences at the grid step (``sampling_mm``). Returns the class kind,
    the value the class caps and the cap, ``member`` (value ≤ cap; None where the class has no
    scalar cap), and beside it ``slope_rms_urad``, ``max_slope_urad``, ``rms_um``, ``pv_um``.
    One function so that class plugins can take it over.
    """
    ec = band_dict.get("error_class") or {}
    z = np.asarray(smap.z, float)
    dx, dy = float(smap.x[1] - smap.x[0]), float(smap.y[1] - smap.y[0])
    gx, gy = _gradient(z, dx, dy)
    ok = np.isfinite(z)
    okg = ok & np.isfinite(gx) & np.isfinite(gy)
    s2 = gx[okg] ** 2 + gy[okg] ** 2
    slope_rms = float(np.sqrt(np.mean(s2))) if s2.size else math.nan
    zz = z[ok]
    out = {"slope_rms_urad": slope_rms * 1e6, "max_slope_urad": float(np.sqrt(s2.max())) * 1e6 if s2.size else math.nan,
           "rms_um": float(np.sqrt(np.mean((zz - zz.mean()) ** 2))) * 1e3 if zz.size else math.nan,
           "pv_um": float(np.ptp(zz)) * 1e3 if zz.size else math.nan, "sampling_mm": min(abs(dx), abs(dy)),
           "alignment": ec.get("alignment"), "over": "the beam footprint, uniform area weight"}
    cap = ec.get("cap")
    ecf = (band_file or {}).get("error_class") or {}
    if "name" in ecf and isinstance((band_file or {}).get("space"), dict):
        # a guaranteed band: the class plugin measures the map itself (its own definition: the
        # fit of the map to the band's basis over its grid, uniform weight)
        from ..analysis.guarantee.space import bound_class

        cls = bound_class(ecf, band_file)
        X, Y = np.meshgrid(np.asarray(smap.x, float), np.asarray(smap.y, float))
        val = float(cls.value(X[ok], Y[ok], z[ok], np.ones(int(ok.sum()))))
        words = cls.words()
        out.update(kind=cls.name, value=val, limit=float(cls.hi), unit=cls.unit,
                   member=bool(val <= float(cls.hi) * (1 + 1e-9)), statement=words.get("summary", cls.name))
    elif cap == "slope":
        lim = float(ec["cap_value"]) * 1e6
        out.update(kind="slope-rms", value=out["slope_rms_urad"], limit=lim, unit="urad",
                   member=bool(out["slope_rms_urad"] <= lim * (1 + 1e-9)),
                   statement=f"SlopeRMS ≤ {lim:.4g} µrad over the footprint, "
                             + _removed(ec.get("alignment")))
    elif ec:
        out.update(kind=ec.get("band_kind", "frequency"), value=None, limit=None, unit=None, member=None,
                   statement=f"errors made of the band's terms ({ec.get('band_kind')} {ec.get('lo'):g}–{ec.get('hi'):g}), "
                             + _removed(ec.get("alignment")))
    else:   # the paper's envelope: no admissible class is stated
        out.update(kind="none", value=None, limit=None, unit=None, member=None,
                   statement="no admissible class (the paper's envelope)")
    return out


def _removed(alignment) -> str:
    return {"piston-tilt": "piston and tilt removed", "piston": "piston removed",
            "none": "nothing removed (piston counts)"}.get(str(alignment), f"alignment {alignment}")


def _overlay(smap: SurfaceMap):
    """The measured residual as the error part of surface k: a Grid Sag overlay on a plane (the
    bicubic Hermite interpolant of OpticStudio's Grid Sag surface, analytic gradient)."""
    from ..shapes import GridSagShape, Plane

    return GridSagShape(Plane(), smap)


def check(run_dir, measured, band: str | None = None, surface=None, units: str | None = None,
          placement: Placement = Placement(), pixel_mm: float | None = None,
          wavelength_um: float | None = None) -> CheckResult:
    """Check the measured map ``measured`` against the run ``run_dir`` (see the module docstring)."""
    from ..analysis.engine import footprint_grid, prepare
    from ..analysis.guarantee import best_tilt_pv
    from ..analysis.montecarlo.store import load_run

    run = Path(run_dir)
    mpath = Path(measured)
    summary, system = load_run(run)
    inp = summary["inputs"]
    try:
        k = int(inp["surface"])
    except (TypeError, ValueError):
        raise InputError(f"{run}/summary.yaml: inputs.surface {inp.get('surface')!r}: check reads one-surface runs") from None
    label = inp.get("surface_label") or ""
    if surface is not None and str(surface) not in (str(k), label):
        raise InputError(f"{run}: the run analysed surface {k} ({label}), not {surface}")
    bd = _select_band(run, summary, band)
    bfile = _band_file(run, bd)
    ec = bd.get("error_class") or {}
    alignment = ec.get("alignment") or inp.get("alignment") or "none"
    reference = ec.get("reference") or ("best-tilt" if alignment == "piston-tilt" else "fixed")
    if inp.get("envelope", "guaranteed") == "paper":
        alignment, reference = "none", "fixed"
    W = float(inp["threshold_waves"])

    m = read_measured(mpath, units=units, pixel_mm=pixel_mm, wavelength_um=wavelength_um)
    setup = prepare(system, k, inp["fields"], inp["pupil"], inp.get("wavelength_um"))
    if isinstance(bfile.get("space"), dict) and isinstance(bfile.get("error_class"), dict) \
            and "name" in bfile["error_class"]:
        # a guaranteed band: its own map grid (the beam of every check field), the one its class
        # and its maps were defined on
        from ..analysis.guarantee.space import band_space

        _, (X, Y, mask) = band_space(bfile)
    else:
        X, Y, mask = footprint_grid(setup)
    fp = setup.footprint
    centre0 = (fp.cx, fp.cy)
    zg = np.full(X.shape, np.nan)
    zg[mask] = sample(m, placement, centre0, X[mask], Y[mask])
    covered = float(np.mean(np.isfinite(zg[mask])))
    where = f"{mpath}"
    if covered < COVERAGE_MIN:
        xs, ys = X[mask], Y[mask]
        corners = placed_extent(m, placement, centre0)
        raise InputError(
            f"{where}: the placed map covers {covered:.1%} of the beam footprint on surface {k} {label} (needs "
            f"{COVERAGE_MIN:.0%}): footprint x {xs.min():.4g}…{xs.max():.4g}, y {ys.min():.4g}…{ys.max():.4g} mm, map x "
            f"{corners[0]:.4g}…{corners[1]:.4g}, y {corners[2]:.4g}…{corners[3]:.4g} mm; check the map's lateral scale "
            "(--pixel), --centre and --rotate")
    plane, coef = align(X[mask], Y[mask], zg[mask], alignment)
    res = np.full(X.shape, np.nan)
    res[mask] = zg[mask] - plane(X[mask], Y[mask])
    r = res[mask]
    rv = r[np.isfinite(r)]
    pv_um = float(np.ptp(rv)) * 1e3
    rms_um = float(np.sqrt(np.mean((rv - rv.mean()) ** 2))) * 1e3
    unit = m.meta.get("unit") or m.meta.get("unit_in_file") or "?"
    if pv_um > PLAUSIBLE_PV_MAX_UM:
        raise InputError(f"{where}: {pv_um:.4g} µm PV of figure error once {_removed(alignment)} (read in {unit}): "
                         f"more than {PLAUSIBLE_PV_MAX_UM:g} µm is not a measured figure error; check the height unit "
                         "(--units) and the sign")
    if 0 < rms_um < PLAUSIBLE_RMS_MIN_UM:
        raise InputError(f"{where}: {rms_um * 1e6:.3g} pm RMS of figure error once {_removed(alignment)} (read in "
                         f"{unit}): below any interferometer's resolution; check the height unit (--units)")

    # 1. the envelope
    es = bfile["error_surface"]
    up = np.full(X.shape, np.nan)
    lo = np.full(X.shape, np.nan)
    up[mask], lo[mask] = _envelope(es, X[mask], Y[mask])
    ok = mask & np.isfinite(res)
    exc = np.full(X.shape, np.nan)
    exc[ok] = np.maximum(res[ok] - up[ok], lo[ok] - res[ok])
    worst_exc = float(np.nanmax(exc[ok]))
    inside = bool(worst_exc <= 1e-12)
    unbounded = "upper" not in es

    # 2. real rays: the residual over the whole placed map as a sag overlay of surface k
    R_ = fp.radius
    bounds = (fp.cx - 1.05 * R_, fp.cx + 1.05 * R_, fp.cy - 1.05 * R_, fp.cy + 1.05 * R_)
    loc = resample_local(m, placement, centre0, bounds)
    GX, GY = np.meshgrid(loc.x, loc.y)
    zl = loc.z - plane(GX, GY)
    holes = int(np.count_nonzero(~np.isfinite(zl)))
    overlay = _overlay(SurfaceMap(loc.x, loc.y, fill_nearest(zl), meta=loc.meta))
    from ..analysis.engine import evaluate

    ev = evaluate(setup, overlay)
    lam = setup.wavelength_mm
    Fn, Rn = setup.F, setup.R
    px, py = setup.pupil.px, setup.pupil.py
    fields = []
    T = ev.T
    for f in range(Fn):
        sl = slice(f * Rn, (f + 1) * Rn)
        v = ev.valid[sl]
        t0 = setup.T0[sl]
        if not v.all():
            pv = math.nan
        elif reference == "best-tilt":
            pv = best_tilt_pv(T[sl], px, py) / lam
        else:
            pv = float(T[sl].max() - T[sl].min()) / lam
        pv0 = best_tilt_pv(t0, px, py) / lam if reference == "best-tilt" else float(t0.max() - t0.min()) / lam
        fields.append({"field_x": float(setup.fields.x[f]), "field_y": float(setup.fields.y[f]),
                       "pv_waves": pv, "nominal_pv_waves": pv0, "lost_rays": int(np.count_nonzero(~v)),
                       "pass": bool(np.isfinite(pv) and pv <= W)})
    pvs = np.array([f["pv_waves"] for f in fields])
    worst = float(np.nanmax(pvs)) if np.isfinite(pvs).any() else math.nan
    passed = bool(np.all(np.isfinite(pvs)) and np.all(pvs <= W))
    # 3. the class
    gx = X[0]
    gy = Y[:, 0]
    cv = class_value(bd, SurfaceMap(gx, gy, res, meta={"what": "measured residual on the footprint grid"}), bfile)

    notes = []
    if unbounded:
        notes.append("the band is unbounded (no envelope): every error of its class passes; the class value decides")
    if covered < 1.0:
        notes.append(f"{1 - covered:.2%} of the footprint grid has no map data (left out of the envelope test; "
                     "filled from the nearest data for the trace)")
    if holes:
        notes.append(f"{holes} points of the traced overlay grid had no data and were filled from the nearest data")
    if not passed and not np.all(np.isfinite(pvs)):
        notes.append("some rays were lost with the measured surface (the fields show how many)")
    b = bd["band"]
    doc = {
        "run": str(run), "measured": str(mpath), "format": m.meta.get("format"),
        "surface": k, "surface_label": label, "band": {"lo": b["lo"], "hi": b["hi"], "kind": b.get("kind", "slope")},
        "threshold_waves": W, "alignment": alignment, "reference": reference,
        "inside_envelope": inside, "max_excess_um": max(worst_exc, 0.0) * 1e3 if not unbounded else 0.0,
        "min_margin_um": (-worst_exc * 1e3) if not unbounded else None,
        "excursion_points": int(np.count_nonzero(exc[ok] > 1e-12)), "grid_points": int(np.count_nonzero(ok)),
        "worst_pv_waves": worst, "pass": passed, "fields": fields, "class_value": cv,
        "map": {"pv_um": pv_um, "rms_um": rms_um, "coverage": covered, "unit": unit,
                "pixel_mm": m.meta.get("pixel_mm"), "placement": placement.describe(),
                "piston_um": float(coef[0]) * 1e3, "tilt_x_urad": float(coef[1]) * 1e6,
                "tilt_y_urad": float(coef[2]) * 1e6},
        "notes": notes,
    }
    return CheckResult(summary, (X, Y, mask), res, up, lo, doc)

