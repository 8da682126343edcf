"""Prescribed wavefront (paper §3): find the surface error that produces a given
wavefront change, by the real-ray method and by normal projection, and check both forward.

The disturbance ΔW is a random combination of Noll Zernike terms j = 4..``max_term`` (piston and
tilt excluded) over the normalized pupil coordinates, seeded, scaled to an area-weighted RMS of
``rms`` waves (or ``times`` × the nominal RMS, the mean over fields of the nominal RMS to chief).
The targets are ``τ = T0 − λ ΔW`` (the nominal reference spheres held fixed). The forward check
traces each solution the normal way and reports, per field, the RMS of
(forward wavefront − (nominal wavefront + ΔW)) after removing piston and tilt, in waves and as a
share of the disturbance RMS.

With a run directory, :func:`invert` also writes ``invert.yaml`` (:func:`summary`) and
``invert_maps.csv`` (:func:`write_run`); the command line only prints and draws them.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import yaml

from ..errors import InputError
from ..native import atomic_write_text
from .bands import make_error_surface
from .engine import evaluate, prepare, solve_side

__all__ = ["disturbance", "invert", "summary", "write_run"]

# the per-point arrays of a result, left out of its summary
_POINT_ARRAYS = ("px", "py", "prescribed", "weights", "surface_grid")
_METHOD_ARRAYS = ("recovered", "recovered_rereferenced", "surface_map_um")


def disturbance(px, py, weights, rms: float, seed: int = 0, max_term: int = 15) -> np.ndarray:
    """A seeded random Zernike wavefront (waves) over the pupil points, j = 4..max_term, scaled to
    area-weighted RMS ``rms`` about its mean."""
    from ..zernike import zernike_terms

    rng = np.random.default_rng(seed)
    Z, _, _ = zernike_terms(px, py, max_term, ordering="noll", derivatives=False)
    c = rng.standard_normal(max_term)
    c[:3] = 0.0
    w = Z @ c
    wt = weights / weights.sum()
    mean = float(wt @ w)
    cur = math.sqrt(float(wt @ (w - mean) ** 2))
    return (w - mean) * (rms / cur)


def _residual_rms(w, px, py, weights) -> float:
    ok = np.isfinite(w)
    A = np.stack([np.ones(ok.sum()), px[ok], py[ok]], axis=-1)
    sw = np.sqrt(weights[ok] / weights[ok].sum())
    coef, *_ = np.linalg.lstsq(A * sw[:, None], w[ok] * sw, rcond=None)
    res = w[ok] - A @ coef
    return math.sqrt(float((weights[ok] / weights[ok].sum()) @ res ** 2))


def invert(system, surface, rms: float | None = None, times: float | None = None, seed: int = 0,
           max_term: int = 15, basis: str = "zernike", terms: int = 66, fields=None, pupil=None,
           methods=("real-ray", "normal-projection"), solver: str = "gauss-newton", max_outer: int = 30,
           wavelength: float | None = None, run_dir=None) -> dict:
    """Solve the prescribed-wavefront problem for each method; return a plain dict of results
    (per method: coefficients, f1, forward residual RMS per field, the maps for figures).

    With ``run_dir``, the summary and the maps are also written there (:func:`write_run`).
    """
    from .. import registry
    from ..wavefront import trace

    if (rms is None) == (times is None):
        raise InputError("give exactly one of a disturbance RMS (waves) or a multiple of the nominal RMS")
    k = system.resolve_surface(surface)
    setup = prepare(system, k, fields or "system", pupil or "polar:24x12", wavelength)
    lam = setup.wavelength_mm
    nom = trace(system, fields=setup.fields, pupil=setup.pupil, wavelength=setup.wavelength_um)
    nominal_rms = float(np.mean([r.rms for r in nom.results]))
    target_rms = float(rms) if rms is not None else float(times) * nominal_rms
    if not (target_rms > 0):
        raise InputError(f"disturbance RMS must be > 0 waves, got {target_rms}")
    pg = setup.pupil
    dW = disturbance(pg.px, pg.py, pg.weights, target_rms, seed, max_term)
    dW_all = np.tile(dW, setup.F)
    tau = setup.T0 - lam * dW_all
    solver_obj = registry.get_solver(solver)
    err0 = make_error_surface(basis, terms, setup.footprint, setup.x0, setup.y0, True)
    from .engine import footprint_grid

    X, Y, mask = footprint_grid(setup)
    out = {"system": system.name, "surface_label": system.surfaces[k].label, "surface": k,
           "surface_grid": {"x": X, "y": Y, "mask": mask}, "nominal_rms_waves": nominal_rms, "disturbance_rms_waves": target_rms, "seed": seed,
           "max_term": max_term, "basis": basis, "terms": terms, "fields": setup.fields.spec,
           "pupil": setup.pupil.spec, "methods": {}, "px": pg.px, "py": pg.py, "weights": pg.weights,
           "prescribed": dW}
    for method in methods:
        form = "normal-projection" if method == "normal-projection" else "gauss-newton"
        t0 = time.perf_counter()
        side = solve_side(setup, err0, tau, 0.0, math.inf, solver=solver_obj, formulation=form, max_outer=max_outer)
        err = err0.with_coefficients(side.alpha)
        # forward check 1: the perturbed system traced against the fixed nominal reference spheres
        ev = evaluate(setup, err)
        fixed_change = ((setup.T0 - ev.T) / lam).reshape(setup.F, setup.R)
        fixed = [_residual_rms(fixed_change[i] - dW, pg.px, pg.py, pg.weights) for i in range(setup.F)]
        # forward check 2: traced the normal way (its own exit pupil and chief image point)
        fwd = trace(setup.perturbed(err), fields=setup.fields, pupil=setup.pupil, wavelength=setup.wavelength_um)
        per_field = []
        maps = []
        for rf, rn in zip(fwd.results, nom.results):
            change = rf.opd - rn.opd
            # wavefront change the surface produced vs the prescribed one, piston/tilt removed
            resid = _residual_rms(change - dW, pg.px, pg.py, pg.weights)
            per_field.append(resid)
            maps.append(change)
        out["methods"][method] = {
            "coefficients_mm": [float(v) for v in side.alpha], "f1_waves": side.f1 / lam,
            "converged": side.converged, "iterations": side.iterations, "stop_reason": side.message,
            "residual_rms_waves": float(max(fixed)), "residual_share": float(max(fixed) / target_rms),
            "residual_rms_rereferenced_waves": float(max(per_field)),
            "residual_share_rereferenced": float(max(per_field) / target_rms),
            "seconds": time.perf_counter() - t0,
            # the wavefront change of the first field against the fixed nominal reference sphere
            # (what the method targets); the re-referenced change is in "recovered_rereferenced"
            "recovered": fixed_change[0], "recovered_rereferenced": maps[0],
            "surface_error_rms_um": float(np.sqrt(np.mean(err.sag(setup.x0, setup.y0) ** 2)) * 1e3),
            # the recovered surface error on a grid over the footprint (µm, NaN off it)
            "surface_map_um": np.where(mask, err.sag(X, Y) * 1e3, np.nan),
        }
    if run_dir is not None:
        write_run(out, run_dir)
    return out


def summary(res: dict) -> dict:
    """An :func:`invert` result without its per-point arrays: what ``invert.yaml`` holds. The
    result itself is not modified."""
    out = {k: v for k, v in res.items() if k not in _POINT_ARRAYS}
    out["methods"] = {name: {k: v for k, v in m.items() if k not in _METHOD_ARRAYS}
                      for name, m in res["methods"].items()}
    return out


def write_run(res: dict, run_dir) -> tuple[Path, Path]:
    """Write ``invert.yaml`` (:func:`summary`) and ``invert_maps.csv`` into ``run_dir``, each
    atomically; returns their paths.

    The CSV has one row per pupil point: ``px, py`` (normalized pupil), the quadrature weight, the
    prescribed wavefront and, per method, the wavefront change its surface produces in the first
    field against the fixed nominal reference sphere (waves; NaN for a method not run). Beside it
    ``invert_surface.csv``: the surface error each method recovered, on a grid over the footprint
    (``x_mm, y_mm, realray_um, normal_um``; sag along the surface's local +z, NaN off the footprint).
    """
    run = Path(run_dir)
    yaml_path = atomic_write_text(run / "invert.yaml", yaml.safe_dump(summary(res), sort_keys=False))
    missing = np.full(res["px"].size, math.nan)
    recovered = [res["methods"].get(m, {}).get("recovered") for m in ("real-ray", "normal-projection")]
    table = np.column_stack([res["px"], res["py"], res["weights"], res["prescribed"],
                             *(missing if r is None else r for r in recovered)])
    rows = ["px,py,weights,prescribed_waves,realray_waves,normal_waves"]
    rows += [",".join(map(repr, row)) for row in table.tolist()]
    csv_path = atomic_write_text(run / "invert_maps.csv", "\n".join(rows) + "\n")
    g = res.get("surface_grid")
    if g is not None:
        maps = [res["methods"].get(m, {}).get("surface_map_um") for m in ("real-ray", "normal-projection")]
        cols = [g["x"].ravel(), g["y"].ravel()] + [np.full(g["x"].size, math.nan) if m is None else m.ravel()
                                                     for m in maps]
        rows = ["x_mm,y_mm,realray_um,normal_um"] + [",".join(map(repr, r)) for r in np.column_stack(cols).tolist()]
        atomic_write_text(run / "invert_surface.csv", "\n".join(rows) + "\n")
    return yaml_path, csv_path
