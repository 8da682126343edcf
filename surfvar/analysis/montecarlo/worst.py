"""``--sampler worst``: the analysis's own worst errors of each band (``worst_errors_mm`` in
``bands/<key>.yaml``), re-traced on an independent, denser ray set with the exact best-tilt PV in
every field; any error whose worst field exceeds W is flagged (docs/montecarlo.md, "The worst
errors on other rays").

Nothing is drawn: this checks the analysis's answer where it is tightest, on rays it did not use.
The results go to ``montecarlo/worst_errors.yaml`` and ``montecarlo/<band key>_worst.csv`` (one row
per stored error, its PV per field); montecarlo.yaml (the random trials) is left as it is.
"""
from __future__ import annotations

import hashlib
import json
import math
import time

import numpy as np

from ...errors import InputError
from ..rundir import RunDir
from .band import class_setup
from .constants import BLOCK, REFERENCES
from .context import RayContext
from .executor import Runner, report_progress
from .stats import worst_field

#: Recorded in worst_errors.yaml.
WORST_SAMPLER_VERSION = "worst/1"
#: The errors over W by less than this share of W are listed as within rounding of the bound.
NEAR = 0.01


def worst_errors(entry: dict) -> tuple[list[int], np.ndarray, int]:
    """The stored worst errors of a band: ``(indices, A, listed)`` with A (n, p) the coefficient
    rows (mm) of the entries that are not null, their positions in the band file's list, and the
    list's length. InputError if the band file has none or they do not fit its error surface."""
    bfile = entry.get("file") or {}
    lst = bfile.get("worst_errors_mm")
    label = entry["band"].label
    if not isinstance(lst, list):
        raise InputError(f"band {label}: its band file records no worst_errors_mm; --sampler worst needs a run of "
                         "`surfvar analyze --envelope guaranteed` that stores the worst errors of each band")
    es = entry["error_surface"]
    p = len((es.get("upper") or es.get("basis"))["coefficients"])
    idx, rows = [], []
    for i, a in enumerate(lst):
        if a is None:
            continue
        if not isinstance(a, list) or len(a) != p:
            raise InputError(f"band {label}: worst_errors_mm[{i}] has {len(a) if isinstance(a, list) else 'no'} "
                             f"coefficients, the band's error surface {p}")
        idx.append(i)
        rows.append([float(v) for v in a])
    A = np.array(rows, float).reshape(len(rows), p)
    if not np.all(np.isfinite(A)):
        bad = idx[int(np.flatnonzero(~np.all(np.isfinite(A), axis=1))[0])]
        raise InputError(f"band {label}: worst_errors_mm[{bad}] has a non-finite coefficient")
    return idx, A, len(lst)


def run_worst_band(runner: Runner, ctx: RayContext, entry: dict, threshold: float, run, progress,
                   analysis_setup=None) -> tuple[dict, dict]:
    """Re-trace one band's stored worst errors: ``(worst_errors.yaml entry, arrays)``; the arrays
    are ``pv`` (n, F) and ``worst`` (n,) in waves."""
    from ...native import atomic_write_text
    from .store import csv_text

    b = entry["band"]
    idx, A, listed = worst_errors(entry)
    cs = class_setup(ctx, entry, threshold, analysis_setup)
    es = entry["error_surface"]
    surfaces = hashlib.sha256(json.dumps(es, sort_keys=True).encode()).hexdigest()
    spec = {"kind": "band", "key": f"band:{b.key}@{surfaces[:16]}", "error_surface": es, "class_setup": cs,
            "tag": 0, "errors": A.tolist()}
    n, F = A.shape[0], ctx.F
    res: dict = {}
    label = f"band {b.lo:g}:{b.hi:g} worst errors"
    t0 = time.perf_counter()

    def on_result(r):
        res[r["block"]] = r
        report_progress(progress, label, min(n, BLOCK * len(res)), n)

    report_progress(progress, label, 0, n)
    runner.run(spec, list(range(-(-n // BLOCK))), {"threshold": float(threshold)}, on_result)
    seconds = time.perf_counter() - t0
    blocks = [res[k] for k in sorted(res)]
    cat = np.concatenate
    PV = np.vstack([r["pv"] for r in blocks]) if blocks else np.zeros((0, F))
    inside = cat([r["accepted"] for r in blocks]) if blocks else np.zeros(0, bool)
    lost = cat([r["lost"] for r in blocks]) if blocks else np.zeros(0, np.intp)
    retr = cat([r["exact"] for r in blocks]) if blocks else np.zeros(0, bool)
    by = {name: (cat([r["worst_by"][name] for r in blocks]) if blocks else np.zeros(0)) for name in REFERENCES}
    worst = worst_field(PV)
    fld = np.where(np.all(np.isfinite(PV), axis=1), np.argmax(np.where(np.isfinite(PV), PV, -np.inf), axis=1), -1) \
        if n else np.zeros(0, np.intp)
    fx, fy = np.asarray(ctx.setup.fields.x, float), np.asarray(ctx.setup.fields.y, float)
    fails = ~np.isfinite(worst) | (worst > threshold)
    rd = RunDir(run) if run is not None else None
    csv_path = rd.worst_csv(b.key) if rd is not None else None
    if csv_path is not None:
        header = (["error", "inside_envelope", "worst_pv_waves", "worst_field", "lost_rays", "exact_retrace"]
                  + [f"pv_f{i}" for i in range(F)] + [f"worst_pv_{r}" for r in REFERENCES])
        rows = [[idx[i], int(inside[i]), float(worst[i]), int(fld[i]), int(lost[i]), int(retr[i]),
                 *[float(v) for v in PV[i]], *[float(by[r][i]) for r in REFERENCES]] for i in range(n)]
        csv_path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(csv_path, csv_text(header, rows))
    top = int(np.nanargmax(np.where(np.isfinite(worst), worst, np.inf))) if n else None
    over = [int(idx[i]) for i in np.flatnonzero(fails)]
    st = entry["summary"].get("stats", {})
    d = {
        "band": b.to_dict(), "key": b.key, "sampler": "worst", "method": WORST_SAMPLER_VERSION,
        "threshold_waves": float(threshold),
        "errors_listed": listed, "errors_traced": n, "errors_null": listed - n,
        "reference": cs["class"]["reference"],
        "pv_definition": ("per field: max - min OPL to the field's nominal reference sphere (waves)"
                          if cs["class"]["reference"] == "fixed" else
                          "per field: the exact minimum over a wavefront tilt of the PV of the OPL to the nominal "
                          "reference sphere (waves), in every field"),
        "worst_pv_waves": (float(worst[top]) if top is not None and math.isfinite(worst[top]) else None),
        "worst_error": (int(idx[top]) if top is not None else None),
        "worst_field": ([float(fx[fld[top]]), float(fy[fld[top]])] if top is not None and fld[top] >= 0 else None),
        "worst_over_threshold": (float(worst[top] / threshold) if top is not None and math.isfinite(worst[top])
                                 else None),
        "above_threshold": len(over), "above_threshold_errors": over,
        "above_threshold_by_more_than_1pct": int(np.sum(~np.isfinite(worst) | (worst > (1 + NEAR) * threshold))),
        "inside_envelope": int(inside.sum()),
        "analysis_worst_pv_waves": st.get("worst_pv_waves"),
        "errors": [{"index": int(idx[i]), "worst_pv_waves": (float(worst[i]) if math.isfinite(worst[i]) else None),
                    "worst_field": ([float(fx[fld[i]]), float(fy[fld[i]])] if fld[i] >= 0 else None),
                    "above_threshold": bool(fails[i]), "inside_envelope": bool(inside[i]), "lost_rays": int(lost[i])}
                   for i in range(n)],
        "trace": {"fields": F, "rays_per_field": ctx.R, "exact_retraces": int(retr.sum()),
                  "model_max_sag_error_mm": float(max([float(np.max(r["model_sag_error"])) for r in blocks] or [0.0])),
                  "exact_tilt_minimizations": int(sum(r["exact_tilt_lps"] for r in blocks)), "seconds": seconds},
        "csv": rd.relative(csv_path) if rd is not None else None,
    }
    return d, {"pv": PV, "worst": worst}


def run_worst(run, summary: dict, entries: list, ctx: RayContext, analysis_setup, threshold: float,
              jobs: int | None, scheduler: str | None, progress, ray_set: dict):
    """``montecarlo(..., sampler="worst")``: every band of ``entries``; writes
    ``montecarlo/worst_errors.yaml`` and returns ``(its content, {key: worst PV (n,)},
    {key: PV (n, F)})``."""
    import yaml

    from ...native import atomic_write_text
    from ...version import __version__

    inputs = summary["inputs"]
    doc = {"kind": "worst-errors", "surfvar_version": __version__, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
           "system": inputs.get("system"), "system_sha256": inputs["system_sha256"], "surface": ctx.k,
           # the analysis these results belong to (a re-analysis with other inputs drops them)
           "analysis_inputs_hash": (summary.get("provenance") or {}).get("inputs_hash"),
           "threshold_waves": float(threshold), "analysis_threshold_waves": float(inputs["threshold_waves"]),
           "fields": ctx.F, "rays_per_field": ctx.R, "wavelength_um": ctx.wavelength_um, "ray_set": ray_set,
           "settings": {"sampler": "worst", "jobs": None, "scheduler": scheduler}, "bands": []}
    worst_pv, pv = {}, {}
    t0 = time.perf_counter()
    with Runner(ctx, jobs, scheduler) as runner:
        doc["settings"]["jobs"] = runner.workers
        doc["settings"]["executor"] = runner.describe()
        for entry in entries:
            bd, arr = run_worst_band(runner, ctx, entry, threshold, run, progress, analysis_setup)
            doc["bands"].append(bd)
            worst_pv[bd["key"]] = arr["worst"]
            pv[bd["key"]] = arr["pv"]
    doc["seconds"] = time.perf_counter() - t0
    if run is not None:
        path = RunDir(run).worst_errors_yaml
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, yaml.safe_dump(doc, sort_keys=False))
    return doc, worst_pv, pv
