"""The band-sampler experiment of one band (:func:`run_band_sampler`): N errors of the band's class
drawn and checked against the envelope (:mod:`.band`), traced over all fields; acceptance and
escape rates, process yield, quantiles, the trial CSV and resume.
"""
from __future__ import annotations

import hashlib
import json
import time
import zlib

import numpy as np

from ..rundir import RunDir
from .band import BAND_SAMPLER_VERSION, class_setup
from .constants import BLOCK, REFERENCES
from .context import RayContext
from .executor import report_progress, spec_key
from .stats import by_reference, quantiles, wilson_interval, worst_field
from .store import TrialFile, band_trial_header, band_trial_rows, read_band_trials


def run_band_sampler(runner, ctx: RayContext, entry: dict, trials: int, seed: int, threshold: float, run,
                     resume: bool, progress, config_base: dict, analysis_setup=None) -> tuple[dict, dict]:
    """The band-sampler experiment of one band: ``(montecarlo.yaml entry, arrays)``; the arrays'
    ``worst`` and ``pv`` hold the accepted trials only."""
    b = entry["band"]
    tag = zlib.crc32((b.key + "/band").encode()) & 0x7FFFFFFF
    cs = class_setup(ctx, entry, threshold, analysis_setup)
    es = entry["error_surface"]
    surfaces = hashlib.sha256(json.dumps(es, sort_keys=True).encode()).hexdigest()
    spec = {"kind": "band", "key": f"band:{b.key}@{surfaces[:16]}", "error_surface": es, "class_setup": cs,
            "tag": tag}
    config = dict(config_base, band=b.key, tag=tag, surfaces=surfaces, sampler=BAND_SAMPLER_VERSION,
                  error_class=cs["class"], law=cs["law"], threshold=float(threshold),
                  space=hashlib.sha256(json.dumps(cs["space"], sort_keys=True).encode()).hexdigest())
    chash = spec_key(config)
    tf = TrialFile(run, b.key, chash, config, resume, read_band_trials, band_trial_header(ctx.F), band_trial_rows,
                   ctx.F, trials)
    done, todo = tf.done, tf.todo
    stats = {"model_sag_error": 0.0, "model_slope_error": 0.0, "lps": 0}
    unit = 1.0                                                  # the CSV's drawn scale: in the class's unit
    label = f"band {b.lo:g}:{b.hi:g}"
    t_start = time.perf_counter()

    def on_result(r):
        for i in range(BLOCK):
            t = r["block"] * BLOCK + i
            done[t] = {"pv": r["pv"][i], "accepted": bool(r["accepted"][i]), "scale": r["scale"][i] * unit,
                       "sag_rms_um": r["sag_rms_um"][i], "slope_urad": r["slope_urad"][i], "lost": r["lost"][i],
                       "exact": bool(r["exact"][i]), "worst_by": {name: r["worst_by"][name][i] for name in REFERENCES}}
        stats["model_sag_error"] = max(stats["model_sag_error"], float(np.max(r["model_sag_error"])))
        stats["model_slope_error"] = max(stats["model_slope_error"], float(np.max(r["model_slope_error"])))
        stats["lps"] += int(r["exact_tilt_lps"])
        report_progress(progress, label, sum(1 for t in done if t < trials), trials)

    report_progress(progress, label, tf.finished(), trials)
    tf.run(runner, spec, {"seed": seed, "threshold": float(threshold)}, on_result, label)
    seconds = time.perf_counter() - t_start
    PV = np.stack([done[t]["pv"] for t in range(trials)])
    acc = np.array([done[t]["accepted"] for t in range(trials)], bool)
    worst = worst_field(PV)
    passed = np.isfinite(worst) & (worst <= threshold)
    n_acc = int(acc.sum())
    k_esc = int(np.sum(acc & ~passed))
    k_all = int(passed.sum())
    PVa = PV[acc]
    k_pairs = int(np.sum(np.isfinite(PVa) & (PVa <= threshold)))
    scale = np.array([done[t]["scale"] for t in range(trials)])
    sag = np.array([done[t]["sag_rms_um"] for t in range(trials)])
    slope_ = np.array([done[t]["slope_urad"] for t in range(trials)])
    lost = np.array([done[t]["lost"] for t in range(trials)])
    law = cs["law"]
    cls = cs["class"]
    esc = (k_esc / n_acc) if n_acc else None
    bsum = entry["summary"]
    st = bsum.get("stats", {})
    d = {
        "band": b.to_dict(), "key": b.key, "trials": trials, "seed": seed, "stream_tag": tag,
        "threshold_waves": threshold,
        "sampler": "band",
        "acceptance_rate": n_acc / trials, "acceptance_rate_interval": list(wilson_interval(n_acc, trials)),
        "accepted_trials": n_acc,
        "escape_rate": esc, "escape_rate_interval": list(wilson_interval(k_esc, n_acc)) if n_acc else None,
        "escaped_trials": k_esc,
        # the paper's yield among the trials the specification accepts: 1 - escape
        "yield_trials": (1.0 - esc) if esc is not None else None,
        "yield_trials_interval": ([1.0 - wilson_interval(k_esc, n_acc)[1], 1.0 - wilson_interval(k_esc, n_acc)[0]]
                                  if n_acc else None),
        "yield_pairs": (k_pairs / PVa.size) if PVa.size else None,
        "yield_pairs_interval": list(wilson_interval(k_pairs, PVa.size)) if PVa.size else None,
        "passing_pairs": k_pairs, "pairs": int(PVa.size),
        # every drawn error, without the specification
        "process_yield": k_all / trials, "process_yield_interval": list(wilson_interval(k_all, trials)),
        "reference": cls["reference"],
        "pv_definition": ("per field: max - min OPL to the field's nominal reference sphere (waves)"
                          if cls["reference"] == "fixed" else
                          "per field: min over a wavefront tilt of the PV of the OPL to the nominal reference sphere "
                          "(waves): the exact minimum (exchange algorithm, certified; linear programme where the "
                          "certificate fails) where the least-squares-tilt PV (an upper "
                          "bound) is above W and, for accepted trials, in the fields that decide the worst-field PV "
                          "(exact); the bound in the other fields"),
        "worst_pv_waves": quantiles(worst[acc]) if n_acc else {},
        "pair_pv_waves": quantiles(PVa.ravel()) if n_acc else {},
        "worst_pv_waves_all_drawn": quantiles(worst),
        "by_reference": by_reference({name: np.array([done[t]["worst_by"][name] for t in range(trials)])[acc]
                                       for name in REFERENCES}, threshold) if n_acc else {},
        "trials_with_lost_rays": int(np.sum(lost > 0)),
        "sag_rms_um": quantiles(sag[acc]) if n_acc else {}, "slope_urad": quantiles(slope_[acc]) if n_acc else {},
        "variation_rms_um": st.get("variation_rms_um"),
        "envelope": st.get("envelope"), "unbounded": bool(cs["unbounded"]),
        "envelope_worst_pv_waves": st.get("worst_pv_waves"),
        "band_sampler": {
            "method": BAND_SAMPLER_VERSION, "block_trials": BLOCK,
            "distribution": (law["rule"]
                             + ("; piston uniform on the chord that keeps the error inside the envelope"
                                if cls.get("piston_is_error") and not cs["unbounded"] else "")),
            **law,
            "drawn_scale": quantiles(scale),
            "drawn_scale_unit": law.get("unit"),
            "error_class": cls,
            "check_points": {"ray_hits": int(ctx.N), "map_grid": int(ctx.grid_x.size)},
            "accepted_when": ("always (unbounded band: any error of the class passes)" if cs["unbounded"] else
                              "lower <= error <= upper at every check point"),
        },
        "trace": {"fields": ctx.F, "rays_per_field": ctx.R, "model_max_sag_error_mm": stats["model_sag_error"],
                  "model_max_slope_error_rad": stats["model_slope_error"],
                  "exact_retraces": int(sum(bool(done[t]["exact"]) for t in range(trials))),
                  "exact_tilt_lps": stats["lps"], "traced": "every drawn trial",
                  "computed_trials": len(todo) * BLOCK, "seconds": seconds,
                  "trials_per_second": (len(todo) * BLOCK / seconds) if seconds > 0 and todo else None},
        "csv": RunDir(run).relative(tf.csv_path) if run is not None else None,
        "status": "complete",
    }
    return d, {"worst": worst[acc], "pv": PVa}
