"""Tolerance bands (paper §4): upper and lower surfaces per band, the surface-variation map, the
forward check, and the run directory they are written to (its layout: :mod:`.rundir`; written
atomically, and an interrupted sweep resumes from its finished bands).
"""
from __future__ import annotations

import hashlib
import io
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import yaml

from ..errors import AnalysisError, InputError
from ..native import atomic_write_text
from ..version import __version__
from .bands import Band, make_error_surface, parse_band
from .engine import FORMULATIONS, Setup, SideResult, evaluate, footprint_grid, nominal_field_pv, prepare, solve_side
from .montecarlo.blas import OneBlasThread
from .rundir import RunDir, system_hash

__all__ = ["ENVELOPES", "analyze", "BandResult", "AnalysisResult", "footprint_grid", "grid_slope_rms",
           "envelope_bound", "check_determined", "band_warnings", "apply_trust"]

GUARANTEE_RTOL = 1e-9   # a guaranteed band is flagged when its real-ray worst case exceeds W (by more than rounding)
GUARANTEE_VERSION = "guarantee/2"   # the real-ray guarantee (margins, check rays, uniform basis, classes)
ENVELOPES = ("guaranteed", "paper")


# ---------------------------------------------------------------------------------------------
# grids over the footprint (footprint_grid itself lives in .engine, beside the Setup it reads)
# ---------------------------------------------------------------------------------------------

def grid_slope_rms(err, X, Y, mask) -> float:
    """Eq. 6 SlopeRMS (rad): forward differences at the grid period over the footprint."""
    Z = err.sag(X, Y)
    dx = X[0, 1] - X[0, 0]
    dy = Y[1, 0] - Y[0, 0]
    gx = (Z[:, 1:] - Z[:, :-1]) / dx
    gy = (Z[1:, :] - Z[:-1, :]) / dy
    m = mask[:-1, :-1] & mask[:-1, 1:] & mask[1:, :-1]
    s = gx[:-1, :][m] ** 2 + gy[:, :-1][m] ** 2
    return float(math.sqrt(np.mean(s))) if s.size else math.nan


# ---------------------------------------------------------------------------------------------
# checks: is the problem determined, and does a band's result keep its own bounds
# ---------------------------------------------------------------------------------------------

CONDITION_LIMIT = 1e8      # basis condition number over the hits above which the rays do not fix the terms
SLOPE_RTOL = 1e-3          # a side's Eq. 8 SlopeRMS may miss its band edge by this share of the edge ...
SLOPE_ATOL_URAD = 1e-3     # ... plus this (µrad) before the band result is flagged


def check_determined(setup: Setup, err, basis: str, terms: int) -> float:
    """Refuse, before any solve, a problem the rays do not determine; returns the condition
    number of the basis over the nominal hits. ``err``: the error surface of all the terms
    (no band selection), orthonormalized over the nominal hits.

    Two tests: the count F × R of ray equations against the n basis terms asked for, and the
    condition number of the raw terms over the hits (the orthonormalizing factor T inverts it:
    cond(B_raw) = cond(T)). A term combination that is nearly zero at every hit (e.g. an
    azimuthal order aliased by too few pupil spokes) is free between the rays and breaks the
    inner solver; it is reported here with the counts and what to change.
    """
    F, R = setup.F, setup.R
    n = int(getattr(err.basis, "n_terms", err.n_coefficients))   # the terms asked for
    N = F * R
    counts = f"F × R = {F} field(s) × {R} rays = {N} ray equations for n = {n} {basis} terms"
    if N < n:
        raise AnalysisError(f"the problem is underdetermined: {counts} (need F × R ≥ n); use more fields "
                            "(--fields), more pupil rays (--pupil) or fewer --terms")
    T = np.asarray(err.T, float) if err.T is not None else np.eye(n)
    kept = np.any(T != 0.0, axis=1)
    if np.count_nonzero(kept) < n:
        cond = math.inf       # terms dependent over the hits were dropped by the orthonormalization
    else:
        sv = np.linalg.svd(T, compute_uv=False)
        cond = float(sv[0] / sv[-1]) if sv.size and sv[-1] > 0 else math.inf
    if not cond <= CONDITION_LIMIT:
        spec = getattr(setup.pupil, "spec", "")
        hint = ""
        if str(spec).startswith("polar:"):
            n_ang = spec.split(":")[1].split("x")[0]
            hint = f" (a {spec} pupil puts each field's hits on {n_ang} spokes)"
        raise AnalysisError(f"the rays do not determine the basis terms: {counts}, but some combinations of "
                            f"terms nearly vanish at every hit{hint}: the basis over the hits has condition number "
                            f"{cond:.2g} > {CONDITION_LIMIT:.0e}" + (f" ({n - int(kept.sum())} of the {n} terms are dependent there)"
                            if not kept.all() else "") + "; use more pupil angles or rays (--pupil), more "
                            f"fields (--fields) or fewer --terms (of {terms})")
    return cond


def band_warnings(band: dict, sides: dict, threshold: float, stats: dict | None = None) -> list[str]:
    """Why a band's result is not to be trusted (empty when it keeps its own bounds).

    ``band``: the band dict (lo, hi, kind); ``sides``: per side ``slope_rms_eq8_urad`` and
    ``forward_max_pv_waves`` (when the forward check ran). A side whose Eq. 8 SlopeRMS ends
    outside a slope band (beyond SLOPE_RTOL of the edge plus SLOPE_ATOL_URAD), or whose band
    surface, traced the normal way, has a field PV above W, breaks the bounds it was solved for.
    A paper envelope whose first-order worst case (``stats.envelope_worst_pv_waves``: a surface
    between the two maps) exceeds W promises nothing about the surfaces inside it. A guaranteed
    envelope (``stats.envelope == "guaranteed"``) breaks its promise when the worst error found,
    traced with real rays, exceeds W by more than GUARANTEE_RTOL; a band for which no envelope
    exists (``envelope_exists: false``: the nominal alone is above W) allows nothing.
    """
    out = []
    if stats is not None and stats.get("envelope") == "guaranteed":
        pv = stats.get("worst_pv_waves")
        if stats.get("envelope_exists") is False:
            w_min = stats.get("smallest_threshold_waves")
            out.append(f"no envelope: the nominal system with its margins for the band's steepest slopes reaches "
                       f"{_fmt4(w_min)} λ PV on the "
                       f"{stats.get('reference', 'fixed')} reference, above W = {threshold:g} λ, so no error of the band "
                       f"can be allowed; the smallest W for which an envelope exists is {_fmt4(w_min)} λ")
            return out
        if pv is None or not math.isfinite(pv):
            out.append("worst case: rays are lost for the worst error found (the envelope cannot be checked)")
        elif pv > threshold * (1 + GUARANTEE_RTOL):
            out.append(f"worst case: the worst error found reaches {pv:.4f} λ with real rays, above W = {threshold:g} λ")
        return out
    lo, hi, kind = float(band["lo"]), float(band["hi"]), band.get("kind", "slope")
    env_pv = (stats or {}).get("envelope_worst_pv_waves")
    if env_pv is not None and math.isfinite(env_pv) and env_pv > threshold:
        out.append(f"envelope: a surface lying between the upper and lower maps can reach {env_pv:.4f} λ PV (first "
                   f"order, fixed reference spheres), above W = {threshold:g} λ: the paper's least-squares envelope "
                   "is not a guarantee (--envelope guaranteed gives one)")
    for side in ("upper", "lower"):
        d = sides.get(side) or {}
        s = d.get("slope_rms_eq8_urad")
        if kind == "slope" and s is not None and math.isfinite(s):
            if s > hi + SLOPE_RTOL * hi + SLOPE_ATOL_URAD:
                out.append(f"{side}: SlopeRMS (Eq. 8) {s:.4g} µrad ended above the band {lo:g}–{hi:g} µrad")
            elif s < lo - SLOPE_RTOL * lo - SLOPE_ATOL_URAD:
                out.append(f"{side}: SlopeRMS (Eq. 8) {s:.4g} µrad ended below the band {lo:g}–{hi:g} µrad")
        pv = d.get("forward_max_pv_waves")
        if pv is not None and math.isfinite(pv) and pv > threshold:
            out.append(f"{side}: forward max PV {pv:.4f} λ exceeds W = {threshold:g} λ (the band surface itself "
                       "fails the specification)")
        elif pv is not None and not math.isfinite(pv):
            out.append(f"{side}: forward max PV is not finite (rays lost in the forward check)")
    return out


def _fmt4(v) -> str:
    return "?" if v is None or not math.isfinite(v) else f"{v:.4f}"


def apply_trust(bd: dict, threshold: float) -> dict:
    """Set ``stats.trusted`` and ``warnings`` of a band dict from :func:`band_warnings`; a side
    named in a warning is not ``converged`` (the solver's own verdict stays in
    ``solver_converged``) and its ``stop_reason`` says why. Returns ``bd``."""
    sides = bd.get("sides", {})
    warns = band_warnings(bd["band"], sides, threshold, bd.get("stats"))
    for side, d in sides.items():
        if "solver_converged" not in d:
            d["solver_converged"] = bool(d.get("converged"))
        mine = [w for w in warns if w.startswith(side + ":")]
        if mine:
            d["converged"] = False
            reason = "; ".join(w.split(": ", 1)[1] for w in mine)
            if reason not in str(d.get("stop_reason", "")):
                d["stop_reason"] = f"{d.get('stop_reason', '')}; not trusted: {reason}".lstrip("; ")
    bd.setdefault("stats", {})["trusted"] = not warns
    bd["warnings"] = warns
    return bd


# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------

@dataclass
class BandResult:
    band: Band
    upper: SideResult
    lower: SideResult
    upper_alpha: np.ndarray
    lower_alpha: np.ndarray
    swapped: bool
    stats: dict
    sides: dict               # per side: numbers for summary.yaml
    forward: list             # rows: field_x, field_y, side, pv, rms
    map_csv: str = ""
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return {"band": self.band.to_dict(), "stats": self.stats, "sides": self.sides,
                "labels_swapped": self.swapped, "seconds": self.seconds,
                "forward_check": [dict(zip(("field_x", "field_y", "side", "pv_waves", "rms_waves"), r))
                                  for r in self.forward]}


@dataclass
class AnalysisResult:
    summary: dict
    bands: list
    run_dir: Path | None = None
    removed: list = None       # files of an earlier, other run that this one replaced (RunDir.stale_files)


def _side_dict(side: SideResult, err, setup: Setup, X, Y, mask) -> dict:
    lam = setup.wavelength_mm
    return {
        "coefficients_mm": [float(v) for v in side.alpha],
        "f1_mm": side.f1, "f1_waves": side.f1 / lam,
        "C1": side.C1, "C2_mm": side.C2,
        "slope_rms_eq8_urad": side.slope_rms * 1e6,
        "slope_rms_eq6_urad": grid_slope_rms(err, X, Y, mask) * 1e6,
        "converged": bool(side.converged), "iterations": int(side.iterations), "traces": int(side.traces),
        "stop_reason": side.message, "seconds": side.seconds,
        "history": [{k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in h.items()}
                    for h in side.history],
    }


def _variation_stats(X, Y, mask, up, lo) -> dict:
    var = (up - lo)[mask] * 1e3  # µm
    xs, ys = X[mask], Y[mask]
    i_max, i_min = int(np.argmax(var)), int(np.argmin(var))
    neg = var < 0
    from .readout import width_keys

    return width_keys({
        "variation_rms_um": float(np.sqrt(np.mean(var ** 2))),
        "variation_mean_um": float(np.mean(var)),
        "variation_pv_um": float(var.max() - var.min()),
        "loosest_um": float(var[i_max]), "loosest_at_mm": [float(xs[i_max]), float(ys[i_max])],
        "tightest_um": float(var[i_min]), "tightest_at_mm": [float(xs[i_min]), float(ys[i_min])],
        "negative_fraction": float(np.mean(neg)),
        "upper_rms_um": float(np.sqrt(np.mean((up[mask] * 1e3) ** 2))),
        "lower_rms_um": float(np.sqrt(np.mean((lo[mask] * 1e3) ** 2))),
        "grid_points": int(mask.sum()),
    })


def envelope_bound(setup: Setup, T_a: np.ndarray, T_b: np.ndarray) -> np.ndarray:
    """Worst-case PV (waves) per field of a surface inside the envelope of two band surfaces.

    ``T_a``, ``T_b`` (N,): the real-ray OPLs (mm) to the fixed reference spheres of the system
    carrying each band surface. To first order in the sag change (Fermat: δT = δz · g at the
    ray's hit, g of one sign per ray), a surface whose sag lies between the two at every
    footprint point gives every ray an OPL between ``T_a`` and ``T_b``; its field PV is then at
    most ``max_j max(T_a, T_b) − min_j min(T_a, T_b)``, which this returns, shape (F,). The bound
    is reached by a surface that follows one band surface at some rays and the other at the
    rest; the slope band may forbid that (so it is a bound, not the maximum over the band).
    """
    Ta = np.asarray(T_a, float).reshape(setup.F, setup.R)
    Tb = np.asarray(T_b, float).reshape(setup.F, setup.R)
    return (np.maximum(Ta, Tb).max(axis=1) - np.minimum(Ta, Tb).min(axis=1)) / setup.wavelength_mm


def _forward_check(setup: Setup, errs: dict) -> list:
    """Wavefront PV/RMS per field for nominal, upper and lower surfaces, traced the normal way
    (each system with its own reference spheres)."""
    from ..wavefront import trace

    rows = []
    for side, err in errs.items():
        res = trace(setup.perturbed(err), fields=setup.fields, pupil=setup.pupil, wavelength=setup.wavelength_um)
        for r in res.results:
            rows.append([float(r.x), float(r.y), side, float(r.pv), float(r.rms)])
    return rows


def _csv(rows: Sequence[Sequence], header: Sequence[str]) -> str:
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    for r in rows:
        buf.write(",".join(repr(float(v)) if isinstance(v, (float, np.floating, int)) and not isinstance(v, bool)
                           else str(v) for v in r) + "\n")
    return buf.getvalue()


def nominal_pv_check(setup: Setup, threshold: float) -> np.ndarray:
    """Nominal PV per field (waves, to the fixed reference); raises if any exceeds ``threshold``."""
    pv = nominal_field_pv(setup)
    bad = np.flatnonzero(pv > threshold)
    if bad.size:
        fg = setup.fields
        items = ", ".join(f"({fg.x[i]:g}, {fg.y[i]:g}): PV {pv[i]:.4f} λ (+{pv[i] - threshold:.4f})" for i in bad[:8])
        more = f" and {bad.size - 8} more" if bad.size > 8 else ""
        raise AnalysisError(f"the nominal system already exceeds the threshold {threshold:g} λ PV at "
                            f"{bad.size} of {setup.F} fields: {items}{more}")
    return pv


def _inputs_hash(d: dict) -> str:
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def analyze(system, surface, threshold: float, bands: Sequence[str | Band], band_kind: str = "slope",
            basis: str = "zernike", terms: int = 70, solver: str | None = None,
            formulation: str = "gauss-newton", method: str = "real-ray", fields=None, pupil=None,
            orthonormalize: bool = True, wavelength: float | None = None, run_dir=None, resume: bool = True,
            max_outer: int = 30, forward_check: bool = True, source: str = "",
            progress: Callable[[str, int, float], None] | None = None,
            on_band: Callable[[dict, bool], None] | None = None, envelope: str = "guaranteed",
            alignment: str | None = None, error_class: str = "slope-rms", class_options: dict | None = None,
            envelope_terms: int | None = None, coverage: str = "dense") -> AnalysisResult:
    """Upper/lower surface-variation maps of surface ``surface`` for each band.

    ``threshold``: W_exp, the wavefront PV limit in waves. ``bands``: "LO:HI" strings or Bands.
    ``envelope``: ``guaranteed`` (default; :mod:`.guarantee`: every admissible error of the band
    between the two maps keeps every field's PV ≤ W) or ``paper`` (the least-squares upper and
    lower surfaces of the method paper, Eqs. 3–5). ``alignment`` (guaranteed only): ``none``,
    ``piston`` or ``piston-tilt`` (default) — the terms an assembly removes, taken out of the
    admissible class and of the PV (tilt-removed reference for ``piston-tilt``). ``error_class``
    (guaranteed only): the admissible class a band is read in (a ``surfvar.classes`` plugin:
    ``slope-rms`` (default, the paper's band in µrad), ``slope-max`` (µrad), ``height-rms`` (nm));
    ``class_options`` its options (``sampling_length_mm``, ``frequency``); ``envelope_terms`` the
    number of basis columns the envelope maps use (default 45); ``coverage``: ``dense`` (the check
    rays: a pupil twice as dense and the mid fields, default) or ``analysis`` (the analysis rays).
    ``formulation``, ``solver``, ``method`` (``real-ray`` or ``normal-projection``) choose how the
    paper's problems are solved. Returns an :class:`AnalysisResult`; with ``run_dir`` the results
    are written there.

    ``progress(label, iteration, value)``: paper envelope — iteration 0 when a side starts (value
    NaN), then f1 in waves after every accepted outer iteration; guaranteed — 0 when the band
    starts, then k = 1, 2, … and the certified first-order worst PV of the k-th threshold W′
    tried (inf: not certified); -1 and NaN for a band taken from the run
    directory. ``on_band(band_dict, resumed)``: once per band, when it is finished (and saved) or
    resumed. Each band dict carries ``stats.trusted`` and ``warnings`` (:func:`apply_trust`).
    """
    from .. import registry
    from ..model import OpticalSystem

    if not isinstance(system, OpticalSystem):
        raise InputError("analyze needs an OpticalSystem (load it with surfvar.load)")
    if not (threshold > 0) or not math.isfinite(threshold):
        raise InputError(f"threshold must be a positive number of waves, got {threshold}")
    from .guarantee import ALIGNMENTS

    if envelope not in ENVELOPES:
        raise InputError(f"envelope {envelope!r} unknown; choose one of {', '.join(ENVELOPES)}")
    if envelope == "paper":
        if alignment not in (None, "none"):
            raise InputError(f"--alignment {alignment} applies to --envelope guaranteed; the paper's envelope "
                             "keeps piston and tilt in the error (alignment none)")
        alignment = "none"
    else:
        alignment = "piston-tilt" if alignment is None else alignment
        if alignment not in ALIGNMENTS:
            raise InputError(f"alignment {alignment!r} unknown; choose one of {', '.join(ALIGNMENTS)}")
    if method not in ("real-ray", "normal-projection"):
        raise InputError(f"method {method!r} unknown; choose real-ray or normal-projection")
    form = "normal-projection" if method == "normal-projection" else formulation
    if form not in FORMULATIONS:
        raise InputError(f"formulation {formulation!r} unknown; choose one of {', '.join(FORMULATIONS[:2])}")
    if solver is None:
        solver = "slsqp" if form == "fermat" else "gauss-newton"
    solver_obj = registry.get_solver(solver)
    kind_needed = "general" if form == "fermat" else "least_squares"
    if kind_needed not in getattr(solver_obj, "supports", {kind_needed}):
        raise InputError(f"solver {solver!r} cannot solve the {form} formulation's problems "
                         f"(it supports {', '.join(sorted(solver_obj.supports))})")
    registry.get_basis(basis)  # unknown basis → error listing the registered ones, before any work
    cls_plugin = None
    if envelope == "guaranteed":
        if band_kind == "frequency" and error_class == "slope-rms":
            # the frequency band of the guaranteed envelope is the height-rms class over the band's
            # terms without a cap (only the envelope bounds it)
            raise InputError("--band-kind frequency is read by the paper envelope only; for the guaranteed envelope use "
                             "--class height-rms --frequency LO:HI --band 0:SIGMA_NM (a band-limited RMS height cap)")
        cls_plugin = registry.get_class(error_class)
    if coverage not in ("dense", "analysis"):
        raise InputError(f"coverage {coverage!r} unknown; choose dense or analysis")
    unit = getattr(cls_plugin, "unit", "") if cls_plugin is not None else ""
    band_objs = [b if isinstance(b, Band) else parse_band(b, band_kind, error_class if cls_plugin else "slope-rms", unit)
                 for b in bands]
    if not band_objs:
        raise InputError("give at least one --band LO:HI")
    k = system.resolve_surface(surface)
    fields = fields or "grid:5x7"
    pupil = pupil or "polar:45x45"
    setup = prepare(system, k, fields, pupil, wavelength)
    # the guaranteed envelope with piston-tilt judges PV with the tilt free, so it checks the
    # nominal itself on that reference (guarantee.constant_tolerance); the others on the fixed one
    nominal_pv = nominal_pv_check(setup, threshold) if alignment != "piston-tilt" else nominal_field_pv(setup)
    X, Y, mask = footprint_grid(setup)
    inputs = {
        "system": system.name, "system_sha256": system_hash(system), "source": str(source),
        "surface": k, "surface_label": system.surfaces[k].label, "threshold_waves": threshold,
        "wavelength_um": setup.wavelength_um, "band_kind": band_kind, "basis": basis, "terms": int(terms),
        "orthonormalize": bool(orthonormalize), "solver": solver, "formulation": form, "method": method,
        "fields": getattr(setup.fields, "spec", str(fields)), "pupil": getattr(setup.pupil, "spec", str(pupil)),
        "n_fields": setup.F, "rays_per_field": setup.R, "max_outer": max_outer,
        "envelope": envelope, "alignment": alignment,
    }
    if envelope == "guaranteed":
        inputs.update({"class": error_class, "class_options": dict(class_options or {}),
                       "envelope_terms": int(envelope_terms or 0) or None, "coverage": coverage,
                       "guarantee_version": GUARANTEE_VERSION})
    ihash = _inputs_hash(inputs)
    # before any band: do the rays determine the basis terms at all?
    check_determined(setup, make_error_surface(basis, terms, setup.footprint, setup.x0, setup.y0, orthonormalize),
                     basis, terms)
    run = Path(run_dir) if run_dir is not None else None
    results: list[BandResult] = []
    band_dicts = [None] * len(band_objs)
    grun = None
    order = list(range(len(band_objs)))
    if envelope == "guaranteed":
        # steeper bands first: a band whose class is contained in a steeper one's starts from it
        order.sort(key=lambda q: -band_objs[q].hi)
    contained_by: dict = {}
    for q in order:
        b = band_objs[q]
        cached = _load_band(run, b, ihash) if (run is not None and resume) else None
        if cached is not None:
            apply_trust(cached, threshold)   # the checks of this version (a band saved by an earlier one)
            band_dicts[q] = cached
            if progress:
                progress(f"{b.label} (resumed)", -1, float("nan"))
            if on_band:
                on_band(cached, True)
            continue
        # one BLAS thread: the band's products are small, and on a shared 2-core machine a thread
        # pool per process makes them several times slower (benchmarks/guarantee_time.py)
        with OneBlasThread():
            if envelope == "paper":
                br, bd = _paper_band(setup, b, threshold, basis, terms, orthonormalize, solver_obj, form, max_outer,
                                     forward_check, progress, X, Y, mask)
            else:
                if grun is None:
                    from .guarantee.envelope import GuaranteeRun

                    grun = GuaranteeRun(system, [k], setup.fields, setup.pupil, setup.wavelength_um,
                                        registry.get_basis(basis), terms, [setup.footprint], alignment,
                                        labels={k: system.surfaces[k].label or str(k)}, dense=coverage == "dense",
                                        options=class_options, envelope_terms=envelope_terms)
                br, bd, env = _guaranteed_band(grun, setup, b, threshold, cls_plugin, class_options, forward_check,
                                               progress, contained_by.get("last"))
                if env is not None:
                    contained_by["last"] = env
        bd["inputs_hash"] = ihash
        if run is not None:
            _save_band(run, b, bd)
        results.append(br)
        band_dicts[q] = bd
        if on_band:
            on_band(bd, False)
    summary = {
        "surfvar_version": __version__,
        "kind": "tolerance-bands",
        "inputs": inputs,
        "provenance": {
            "surfvar": __version__,
            "plugins": {"basis": _plugin_info("surfvar.bases", basis), "solver": _plugin_info("surfvar.solvers", solver)},
            "inputs_hash": ihash, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        },
        "footprint": setup.footprint.to_dict(),
        "nominal_pv_waves": {"max": float(nominal_pv.max()), "mean": float(nominal_pv.mean())},
        **_nominal_by_reference(setup, nominal_pv, envelope, alignment),
        "bands": [{k2: v for k2, v in bd.items() if not k2.startswith("_")} for bd in band_dicts],
    }
    from .readout import surface_sense

    # what a + or − sag change means as material on this surface (readout.surface_sense)
    summary["surface_sense"] = surface_sense(setup)
    summary["field_type"] = system.field_type          # angle (degrees) or object height (mm)
    removed = _write_run(run, summary, band_dicts) if run is not None else []
    return AnalysisResult(summary, band_dicts, run, removed)


def _nominal_by_reference(setup: Setup, nominal_pv: np.ndarray, envelope: str, alignment: str) -> dict:
    """The nominal PV per field on every reference a band of this run states its PV on:
    ``{"nominal_pv_by_reference": {"fixed": {...}, "best-tilt": {...}}}`` with ``max``, ``mean``,
    ``per_field`` and the field of the max (``worst_field``). ``fixed`` is the OPL to the nominal
    reference spheres (for the nominal itself the PV to chief); ``best-tilt`` (guaranteed
    envelope with alignment piston-tilt) the same with each field's tilt free, the exact minimum
    over the tilt (:func:`.guarantee.best_tilt_pv`)."""
    def entry(pv):
        pv = np.asarray(pv, float)
        i = int(np.argmax(pv))
        return {"max": float(pv[i]), "mean": float(pv.mean()), "worst_field": [float(setup.fields.x[i]),
                                                                              float(setup.fields.y[i])],
                "per_field": [float(v) for v in pv]}

    out = {"fixed": entry(nominal_pv)}
    if envelope == "guaranteed" and alignment == "piston-tilt":
        from .guarantee import best_tilt_pv

        T = setup.T0.reshape(setup.F, setup.R)
        px, py = setup.pupil.px, setup.pupil.py
        out["best-tilt"] = entry([best_tilt_pv(T[f], px, py) / setup.wavelength_mm for f in range(setup.F)])
    return {"nominal_pv_by_reference": out}


def _paper_band(setup: Setup, b: Band, threshold: float, basis: str, terms: int, orthonormalize: bool,
                solver_obj, form: str, max_outer: int, forward_check: bool, progress, X, Y, mask):
    """One band by the method paper: least-squares upper and lower surfaces (Eqs. 3–5)."""
    lam = setup.wavelength_mm
    t0 = time.perf_counter()
    err0 = make_error_surface(basis, terms, setup.footprint, setup.x0, setup.y0, orthonormalize, b)
    s_lo, s_hi = b.slope_bounds_rad
    tau_c = setup.T0_chief[setup.field_of_ray]
    sides = {}
    cache: dict = {}  # the Gauss-Newton model built at the nominal hits serves both sides
    for side, sign in (("upper", -1.0), ("lower", +1.0)):
        tau = tau_c + sign * lam * threshold / 2.0
        cb = (lambda it, f1, _s=side, _b=b: progress(f"{_b.label} {_s}", it, f1 / lam)) if progress else None
        if progress:
            progress(f"{b.label} {side}", 0, float("nan"))
        sides[side] = solve_side(setup, err0, tau, s_lo, s_hi, solver=solver_obj, formulation=form,
                                 max_outer=max_outer, progress=cb, cache=cache)
    e_up = err0.with_coefficients(sides["upper"].alpha)
    e_lo = err0.with_coefficients(sides["lower"].alpha)
    T_sides = [r.evaluation.T if r.evaluation is not None else evaluate(setup, e).T
               for r, e in ((sides["upper"], e_up), (sides["lower"], e_lo))]
    bound = envelope_bound(setup, *T_sides)
    Zu, Zl = e_up.sag(X, Y), e_lo.sag(X, Y)
    swapped = bool(np.mean((Zu - Zl)[mask]) < 0)
    if swapped:
        sides = {"upper": sides["lower"], "lower": sides["upper"]}
        e_up, e_lo, Zu, Zl = e_lo, e_up, Zl, Zu
    stats = {"envelope": "paper", **_variation_stats(X, Y, mask, Zu, Zl)}
    # what the envelope promises: a surface inside it may reach this PV (first order)
    stats["envelope_worst_pv_waves"] = float(bound.max())
    stats["envelope_worst_pv_mean_waves"] = float(bound.mean())
    side_d = {"upper": _side_dict(sides["upper"], e_up, setup, X, Y, mask),
              "lower": _side_dict(sides["lower"], e_lo, setup, X, Y, mask)}
    side_d["upper"]["target"] = "T0_chief + λW/2" if swapped else "T0_chief - λW/2"
    side_d["lower"]["target"] = "T0_chief - λW/2" if swapped else "T0_chief + λW/2"
    fwd = _forward_check(setup, {"upper": e_up, "lower": e_lo}) if forward_check else []
    for side in ("upper", "lower"):
        pvs = [r[3] for r in fwd if r[2] == side]
        if pvs:
            side_d[side]["forward_max_pv_waves"] = float(max(pvs))
    br = BandResult(b, sides["upper"], sides["lower"], e_up.coefficients, e_lo.coefficients, swapped, stats,
                    side_d, fwd, seconds=time.perf_counter() - t0)
    bd = br.to_dict()
    apply_trust(bd, threshold)
    bd["error_surface"] = {"upper": e_up.to_dict(), "lower": e_lo.to_dict()}
    map_rows = np.stack([X.ravel(), Y.ravel(), np.where(mask, Zu, np.nan).ravel() * 1e3,
                         np.where(mask, Zl, np.nan).ravel() * 1e3,
                         np.where(mask, Zu - Zl, np.nan).ravel() * 1e3], axis=-1)
    bd["_map_csv"] = _csv(map_rows, ("x_mm", "y_mm", "upper_um", "lower_um", "variation_um"))
    bd["_forward_csv"] = _csv(fwd, ("field_x", "field_y", "side", "pv_waves", "rms_waves"))
    return br, bd


def _guaranteed_band(grun, setup: Setup, b: Band, threshold: float, cls_plugin, class_options, forward_check: bool,
                     progress, containing):
    """One band's guaranteed envelope (:mod:`.guarantee`): maps, numbers and the worst errors.
    Returns (BandResult, band dict, (au, al) or None)."""
    from .guarantee.space import pack_mask

    t0 = time.perf_counter()
    if progress:
        progress(b.label, 0, float("nan"))
        tried = iter(range(1, 10 ** 6))
        cb = lambda sigma, ok, _b=b: progress(_b.label, next(tried), sigma if ok else float("inf"))   # noqa: E731
    else:
        cb = None
    classes = grun.bind(cls_plugin, b.lo, b.hi, class_options)
    g = grun.band(classes, threshold, containing=containing, progress=cb)
    cr = grun.cr
    sp = grun.spaces[0]
    X, Y, mask = grun.grids[0]
    cls = classes[0]
    worst = sorted(g.worst, key=lambda w: -w.pv_waves)
    ana = cr.analysis_field
    bound = np.asarray(g.bound, float)
    fin = np.isfinite(bound)
    i_b = int(np.nanargmax(np.where(fin, bound, -np.inf))) if fin.any() else 0
    w_real = worst[0].pv_waves if worst else (float(np.nanmax(bound)) if fin.any() else math.nan)
    w_field = worst[0].field if worst else i_b
    ref = "best-tilt" if grun.alignment == "piston-tilt" else "fixed"
    words = cls.words()
    conditions = {
        "first_order": "every ray's OPL changes by g·e(x) at its hit to first order (Fermat); beyond it the margins "
                       "bound the slope response (traced per ray) for the class's largest local slope",
        "margin_max_waves": g.margins_max,
        "basis": sp.err.basis.name, "terms": int(sp.n), "envelope_terms": int(grun.envelope_terms[0]),
        "normalization_circle_mm": sp.err.footprint.to_dict(),
        "orthonormal_over": "the footprint grid, uniform area weight",
        "class": words.get("summary"), "class_definition": words.get("definition"),
        "alignment": grun.alignment, "reference": ref,
        "check_rays": {"fields": int(cr.F), "analysis_fields": int(ana.sum()), "mid_fields": int((~ana).sum()),
                       "pupil": cr.dense_pupil_spec, "analysis_pupil": cr.pupil_spec, "rays": int(cr.N)},
        "footprint": "the union of the check fields' beam outlines on the surface, dilated by one grid cell "
                     f"({sp.spacing:.3g} mm)",
    }
    stats = {
        "envelope": "guaranteed", "alignment": grun.alignment, "reference": ref, "class": cls.name,
        "unbounded": bool(g.unbounded),
        "worst_pv_waves": float(w_real),
        "worst_pv_certified_waves": float(np.nanmax(bound)) if fin.any() else None,
        "worst_pv_first_order_waves": (float(max(w.first_order_waves for w in worst)) if worst else None),
        "worst_pv_field": [float(cr.fx[w_field]), float(cr.fy[w_field])],
        "worst_pv_field_is_analysis_field": bool(ana[w_field]),
        "worst_pv_over": "the class of the band (no envelope needed)" if g.unbounded else "the envelope",
        "class_worst_pv_waves": float(np.nanmax(g.class_worst)) if np.any(np.isfinite(g.class_worst)) else None,
        "class_worst_pv_upper_waves": (float(np.nanmax(g.class_upper)) if g.class_upper is not None
                                       and np.any(np.isfinite(g.class_upper)) else None),
        "constant_tolerance_t0_um": (g.t0 * 1e3 if math.isfinite(g.t0) else None),
        "scale_sigma": g.sigma,
        "threshold_prime_waves": g.target,
        "real_excess_waves": float(g.real_excess),
        "worst_pv_is_real_rays": bool(worst),
        "margin_waves": 0.0,
        "margin_max_waves": g.margins_max,
        "slope_star_urad": None,
        "seconds_guarantee": float(sum(g.seconds.values())),
        "seconds_parts": {k: float(v) for k, v in g.seconds.items()},
        "worst_bound_exact": True,
        "envelope_exists": bool(g.exists),
        "smallest_threshold_waves": g.smallest_threshold,
        "conditions": conditions,
    }
    if not g.exists:
        stats["worst_pv_over"] = "the nominal system with its margins (no envelope exists)"
    sides = {}
    error_surface = {}
    env = None
    if g.unbounded or not g.exists:
        stats.update({"variation_rms_um": None, "variation_mean_um": None, "variation_pv_um": None,
                      "loosest_um": None, "loosest_at_mm": None, "tightest_um": None, "tightest_at_mm": None,
                      "negative_fraction": 0.0, "upper_rms_um": None, "lower_rms_um": None,
                      "grid_points": int(mask.sum())})
        stats.update({k: None for k in ("width_mean_um", "width_rms_um", "width_range_um", "width_max_um",
                                        "width_min_um")})
        map_csv = ""
    else:
        e_up, e_lo = sp.err.with_coefficients(g.au[0]), sp.err.with_coefficients(g.al[0])
        Zu, Zl = e_up.sag(X, Y), e_lo.sag(X, Y)
        stats.update(_variation_stats(X, Y, mask, Zu, Zl))
        for side, e in (("upper", e_up), ("lower", e_lo)):
            sides[side] = {"coefficients_mm": [float(v) for v in e.coefficients], "rms_um": stats[f"{side}_rms_um"]}
        error_surface = {"upper": e_up.to_dict(), "lower": e_lo.to_dict()}
        map_rows = np.stack([X.ravel(), Y.ravel(), np.where(mask, Zu, np.nan).ravel() * 1e3,
                             np.where(mask, Zl, np.nan).ravel() * 1e3,
                             np.where(mask, Zu - Zl, np.nan).ravel() * 1e3], axis=-1)
        map_csv = _csv(map_rows, ("x_mm", "y_mm", "upper_um", "lower_um", "variation_um"))
        env = (g.au, g.al)
    fwd = []
    if forward_check:
        for w in worst:
            fwd.append([float(cr.fx[w.field]), float(cr.fy[w.field]), "worst", float(w.pv_waves), float("nan")])
    ecd = {**cls.to_dict(), "alignment": grun.alignment, "reference": ref, "words": words,
           "band_kind": b.kind, "piston_is_error": grun.alignment == "none"}
    bd = {"band": b.to_dict(), "stats": stats, "sides": sides, "labels_swapped": False,
          "seconds": time.perf_counter() - t0, "error_class": ecd,
          "forward_check": [dict(zip(("field_x", "field_y", "side", "pv_waves", "rms_waves"), r)) for r in fwd],
          "worst_errors_mm": _worst_by_analysis_field(cr, worst),
          "worst_errors": [{"field": [float(cr.fx[w.field]), float(cr.fy[w.field])], "pv_waves": float(w.pv_waves),
                            "first_order_waves": float(w.first_order_waves),
                            "certified_waves": float(bound[w.field]), "steps": int(w.steps)} for w in worst],
          "search": g.history, "error_surface": error_surface or {"basis": sp.err.to_dict()},
          "space": {"grid_n": int(X.shape[0]), "mask": pack_mask(mask), "spacing_mm": float(sp.spacing),
                    "alignment": grun.alignment}}
    apply_trust(bd, threshold)
    bd["_map_csv"] = map_csv
    bd["_forward_csv"] = _csv(fwd, ("field_x", "field_y", "side", "pv_waves", "rms_waves"))
    br = BandResult(b, None, None, None if env is None else g.au[0], None if env is None else g.al[0], False, stats,
                    sides, fwd, map_csv, time.perf_counter() - t0)
    return br, bd, env


def _worst_by_analysis_field(cr, worst: list) -> list:
    """``worst_errors_mm`` as the run-directory schema has it: one entry per analysis field (None
    where that field was not searched), the coefficients on the band's basis. An error found on a
    mid field (not an analysis field) takes the slot of the nearest analysis field when that slot
    holds nothing worse; ``worst_errors`` keeps every error with its own field."""
    na = int(np.sum(cr.analysis_field))
    slots: list = [None] * na
    pv = [-math.inf] * na
    for w in worst:
        f = int(w.field)
        if not cr.analysis_field[f]:
            f = int(np.argmin(np.hypot(cr.fx[:na] - cr.fx[w.field], cr.fy[:na] - cr.fy[w.field])))
        if w.pv_waves > pv[f]:
            slots[f], pv[f] = [float(v) for v in w.coefficients[0]], float(w.pv_waves)
    return slots


def _plugin_info(group: str, name: str) -> dict:
    from .. import registry

    for info in registry.describe():
        if info.group == group and info.name == name:
            return {"name": name, "distribution": info.distribution, "version": info.version}
    return {"name": name}


def _save_band(run: Path, b: Band, bd: dict) -> None:
    atomic_write_text(RunDir(run).band(b.key), yaml.safe_dump(bd, sort_keys=False))


def _load_band(run: Path | None, b: Band, ihash: str) -> dict | None:
    if run is None:
        return None
    p = RunDir(run).band(b.key)
    if not p.is_file():
        return None
    try:
        bd = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError):
        return None
    if not isinstance(bd, dict) or bd.get("inputs_hash") != ihash:
        return None
    return bd


def _write_run(run: Path, summary: dict, band_dicts: list) -> list:
    """Write summary.yaml, the maps, forward checks and sweep.csv of a finished analysis, then
    remove what another run left in the folder (:meth:`.rundir.RunDir.stale_files`): one run per
    folder."""
    rd = RunDir(run)
    previous = None
    try:
        previous = rd.read_summary() if rd.summary.is_file() else None
    except InputError:
        previous = {}
    prev_hash = ((previous or {}).get("provenance") or {}).get("inputs_hash") if isinstance(previous, dict) else None
    prev_keys = sorted(Band.from_dict(b["band"]).key
                       for b in ((previous or {}).get("bands") or []) if isinstance(b, dict) and "band" in b) \
        if isinstance(previous, dict) else []
    sweep = []
    for bd in band_dicts:
        key = Band.from_dict(bd["band"]).key
        if "_map_csv" in bd:
            if bd["_map_csv"]:
                atomic_write_text(rd.map_csv(key), bd["_map_csv"])
            elif rd.map_csv(key).is_file():
                rd.map_csv(key).unlink()        # an unbounded band has no map; drop one left by an earlier run
            atomic_write_text(rd.forward_csv(key), bd["_forward_csv"])
        s = bd["stats"]
        guaranteed = s.get("envelope") == "guaranteed"
        if guaranteed:
            su = sl = bd["band"]["hi"] if bd["band"]["kind"] == "slope" else float("nan")
        else:
            su, sl = bd["sides"]["upper"]["slope_rms_eq8_urad"], bd["sides"]["lower"]["slope_rms_eq8_urad"]
        nan = float("nan")
        sweep.append([bd["band"]["lo"], bd["band"]["hi"], su, sl,
                      *(nan if s[k] is None else s[k] for k in ("variation_rms_um", "variation_pv_um", "loosest_um",
                                                                "tightest_um")),
                      bd["band"]["kind"], s.get("envelope", "paper"), bool(s.get("unbounded", False))])
    atomic_write_text(rd.sweep, _csv(sweep, ("band_lo", "band_hi", "slope_upper_urad", "slope_lower_urad",
                                             "variation_rms_um", "variation_pv_um", "loosest_um",
                                             "tightest_um", "kind", "envelope", "unbounded")))
    atomic_write_text(rd.summary, yaml.safe_dump(summary, sort_keys=False))
    keys = [Band.from_dict(bd["band"]).key for bd in band_dicts]
    ihash = summary["provenance"]["inputs_hash"]
    stale = rd.stale_files(keys, ihash, prev_hash if previous is not None else None)
    if previous is not None and (prev_hash != ihash or prev_keys != sorted(keys)) and rd.report.is_file():
        stale.append(rd.report)          # the page of the other run; the CLI writes this run's
    for p in stale:
        try:
            p.unlink()
        except FileNotFoundError:
            pass
    return stale
