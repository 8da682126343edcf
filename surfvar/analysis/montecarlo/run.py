"""The Monte Carlo of a run directory (:func:`montecarlo`): load the analysis, build the ray
context, run the envelope experiment per band and optionally the traditional tolerance, and write
montecarlo.yaml (merged with the earlier results it did not recompute).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ...errors import InputError
from ..rundir import RunDir
from .blocktrace import nominal_pv
from .constants import BLOCK, PV_DEFINITIONS, REFERENCES, SAMPLER_VERSION, SAMPLERS, WALK_STEPS
from .context import build_context
from .bandrun import run_band_sampler
from .envelope import run_band
from .executor import Runner
from .store import band_entries, load_run, previous_doc
from .traditional import run_traditional


@dataclass
class MonteCarloResult:
    """What :func:`montecarlo` returns: the montecarlo.yaml content and the per-trial arrays."""

    summary: dict
    worst_pv: dict = field(default_factory=dict)      # band key (or "traditional") -> (n,) waves
    pv: dict = field(default_factory=dict)            # band key -> (n, F) waves
    run_dir: Path | None = None


def evaluation_rays(fields: str, pupil: str) -> tuple[str, str]:
    """An independent, denser ray set than the analysis's ``fields``/``pupil`` specs: a field grid
    ``grid:NXxNY`` (or ``half:``) becomes one more field per side (only the corners coincide), a
    pupil ``polar:RxA`` gets 6 more rings and arms, ``hex:N`` 2 more rings, an odd ``square:N``
    2 more points per side. Specs of other forms are kept (the set is then not independent, and
    montecarlo.yaml's ``ray_set.independent`` says so)."""
    import re

    f, p = str(fields), str(pupil)
    m = re.fullmatch(r"(grid|half):(\d+)x(\d+)", f.strip())
    if m:
        f = f"{m.group(1)}:{int(m.group(2)) + 1}x{int(m.group(3)) + 1}"
    m = re.fullmatch(r"polar:(\d+)x(\d+)", p.strip())
    if m:
        p = f"polar:{int(m.group(1)) + 6}x{int(m.group(2)) + 6}"
    m = re.fullmatch(r"hex:(\d+)", p.strip())
    if m:
        p = f"hex:{int(m.group(1)) + 2}"
    m = re.fullmatch(r"square:(\d+)", p.strip())
    if m:
        p = f"square:{int(m.group(1)) + 2}"
    return f, p


def montecarlo(run_dir, bands: Sequence[str] | None = None, trials: int = 2000, seed: int = 0,
               jobs: int | None = None, scheduler: str | None = None, traditional: bool = False,
               traditional_trials: int | None = None, threshold: float | None = None, resume: bool = False,
               walk_steps: int = WALK_STEPS, reference: str = REFERENCES[0], sampler: str | None = None,
               fields: str | None = None, pupil: str | None = None,
               progress: Callable[[str, int, int], None] | None = None) -> MonteCarloResult:
    """Envelope Monte Carlo of a run directory's bands, and optionally the traditional tolerance.

    Parameters
    ----------
    run_dir : path
        A directory written by :func:`surfvar.analysis.tolerance.analyze` (summary.yaml, bands/).
    bands : list of "LO:HI", optional
        Bands to test (default: every band of the run), in the run's band kind.
    trials : int
        Envelope trials per band (N).
    seed : int
        Base seed; trial t uses ``SeedSequence([seed, t, tag])``.
    jobs : int, optional
        Local worker processes (default: the CPU count; 1 runs in this process) or, with a
        scheduler, the LocalCluster size.
    scheduler : str, optional
        ``"local"`` (a dask.distributed LocalCluster) or a Dask scheduler address.
    traditional : bool
        Also find the traditional irregularity tolerance σ_90.
    traditional_trials : int, optional
        Trials per σ for the traditional tolerance (default: min(trials, 500)).
    threshold : float, optional
        W_exp in waves (default: the analysis threshold).
    resume : bool
        Reuse finished trials of an interrupted run with the same inputs.
    walk_steps : int
        Hit-and-run moves per envelope trial.
    reference : {"fixed", "centroid", "chief"}
        The PV that decides pass/fail (docs/montecarlo.md, "PV per field"). ``"fixed"`` (default)
        is the PV the analysis constrained; the yields under all three are reported anyway.
    sampler : {"band", "stress"}, optional
        The trial distribution. ``"band"`` (default for a run of ``--envelope guaranteed``):
        errors of the band's own admissible class, checked against the envelope (acceptance and
        escape rates; :mod:`.band`); it decides pass/fail on the class's reference, so
        ``reference`` only names which of the other PVs are listed. ``"stress"`` (default for a
        paper run): the hit-and-run walk between the band's lower and upper surfaces.
        ``"worst"``: no random trials: the analysis's stored worst errors of each band
        (``worst_errors_mm``) re-traced with the exact best-tilt PV in every field
        (:mod:`.worst`); written to ``montecarlo/worst_errors.yaml``, montecarlo.yaml untouched.
    fields, pupil : str, optional
        The ray set the trials are traced on. Default for the band sampler: an independent,
        denser set than the analysis used (:func:`evaluation_rays`: a grid of one more field
        per side, so that only the corners coincide, and a polar pupil of 6 more rings and arms),
        so an envelope is tested between its own rays; for the stress sampler the analysis's own.
    progress : callable, optional
        ``progress(label, done_trials, total_trials)``.

    Returns
    -------
    MonteCarloResult
        ``summary`` is what montecarlo.yaml holds.

    Raises
    ------
    MonteCarloInterrupted
        On Ctrl-C, after writing the finished trials (a KeyboardInterrupt subclass).
    """
    import yaml

    from ...version import __version__
    from ...native import atomic_write_text

    run = Path(run_dir)
    trials = int(trials)
    if trials < 1:
        raise InputError(f"--trials must be >= 1, got {trials}")
    if int(walk_steps) < 0:
        raise InputError(f"walk_steps must be >= 0, got {walk_steps}")
    if jobs is not None and int(jobs) < 1:
        raise InputError(f"--jobs must be >= 1, got {jobs}")
    if reference not in REFERENCES:
        raise InputError(f"--reference {reference!r}: choose one of {', '.join(REFERENCES)}")
    if sampler is not None and sampler not in SAMPLERS:
        raise InputError(f"--sampler {sampler!r}: choose one of {', '.join(SAMPLERS)}")
    summary, system = load_run(run)
    inputs = summary["inputs"]
    guaranteed = inputs.get("envelope", "paper") == "guaranteed"
    if sampler is None:
        sampler = "band" if guaranteed else "stress"
    if sampler in ("band", "worst") and not guaranteed:
        raise InputError(f"{run}: --sampler {sampler} needs a run of `surfvar analyze --envelope guaranteed` (its bands "
                         f"record their admissible class); this run used --envelope {inputs.get('envelope', 'paper')}: "
                         "use --sampler stress")
    W = float(inputs["threshold_waves"]) if threshold is None else float(threshold)
    if not (W > 0 and math.isfinite(W)):
        raise InputError(f"threshold must be a positive number of waves, got {threshold}")
    entries = band_entries(run, summary, bands)
    if sampler == "worst":
        from .worst import worst_errors

        for e in entries:
            worst_errors(e)          # InputError now, before any tracing, if a band stores none
    if sampler == "stress":
        for e in entries:
            if e["upper"] is None:
                raise InputError(f"{run}: band {e['band'].label} is unbounded (any error of its class passes), so it has "
                                 "no envelope for the stress sampler to walk in; use --sampler band")
    ev_fields, ev_pupil = (evaluation_rays(inputs["fields"], inputs["pupil"]) if sampler in ("band", "worst")
                           else (inputs["fields"], inputs["pupil"]))
    ev_fields, ev_pupil = fields or ev_fields, pupil or ev_pupil
    ctx = build_context(system, int(inputs["surface"]), ev_fields, ev_pupil, float(inputs["wavelength_um"]))
    analysis_setup = None
    if sampler in ("band", "worst") and (ev_fields, ev_pupil) != (inputs["fields"], inputs["pupil"]):
        from ..engine import prepare

        # the band's class (its SlopeRMS metric) is the analysis's, on the analysis's own rays
        analysis_setup = prepare(system, ctx.k, inputs["fields"], inputs["pupil"], float(inputs["wavelength_um"]))
    if sampler == "worst":
        from .worst import run_worst

        wdoc, wpv, pvs = run_worst(run, summary, entries, ctx, analysis_setup, W, jobs, scheduler, progress,
                                   {"fields": ev_fields, "pupil": ev_pupil, "analysis_fields": inputs["fields"],
                                    "analysis_pupil": inputs["pupil"],
                                    "independent": (ev_fields, ev_pupil) != (inputs["fields"], inputs["pupil"])})
        return MonteCarloResult(wdoc, wpv, pvs, run_dir=run)
    n_trad = int(traditional_trials) if traditional_trials is not None else min(trials, 500)
    if traditional and n_trad < 20:
        raise InputError(f"the traditional tolerance needs at least 20 trials per σ, got {n_trad}")
    config_base = {"system_sha256": inputs["system_sha256"], "surface": ctx.k, "fields": ev_fields,
                   "pupil": ev_pupil, "wavelength_um": float(inputs["wavelength_um"]), "seed": int(seed),
                   "block": BLOCK, "sampler": SAMPLER_VERSION, "ctx": ctx.key, "reference": reference}
    nom = nominal_pv(ctx)
    mc_path = RunDir(run).montecarlo_yaml
    previous = previous_doc(mc_path, inputs["system_sha256"], ctx.k)
    doc = {
        "kind": "monte-carlo", "surfvar_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "system": inputs.get("system"), "system_sha256": inputs["system_sha256"], "surface": ctx.k,
        # the analysis these results belong to (a re-analysis with other inputs drops them)
        "analysis_inputs_hash": (summary.get("provenance") or {}).get("inputs_hash"),
        "threshold_waves": W,
        "analysis_threshold_waves": float(inputs["threshold_waves"]),
        "fields": ctx.F, "rays_per_field": ctx.R, "wavelength_um": ctx.wavelength_um,
        "nominal_pv_waves": {"max": float(np.max(nom[reference])), "mean": float(np.mean(nom[reference]))},
        "nominal_pv_by_reference": {name: {"max": float(np.max(v)), "mean": float(np.mean(v))} for name, v in nom.items()},
        "settings": {"trials": trials, "seed": int(seed), "block_trials": BLOCK, "walk_steps": int(walk_steps),
                     "jobs": None, "scheduler": scheduler, "reference": reference},
        "reference": reference,
        "pv_definition": PV_DEFINITIONS[reference],
        "pv_definitions": dict(PV_DEFINITIONS),
        "bands": [],
    }
    if guaranteed or sampler != "stress":
        # (absent from a paper run's stress Monte Carlo, whose montecarlo.yaml is pinned as before)
        doc["settings"]["sampler"] = sampler
        doc["ray_set"] = {"fields": ev_fields, "pupil": ev_pupil, "analysis_fields": inputs["fields"],
                          "analysis_pupil": inputs["pupil"],
                          "independent": (ev_fields, ev_pupil) != (inputs["fields"], inputs["pupil"])}
    result = MonteCarloResult(doc, run_dir=run)
    t_all = time.perf_counter()

    def merged() -> dict:
        """This run's results plus the earlier bands (and traditional tolerance) of montecarlo.yaml
        that this run did not recompute, marked ``earlier: true``."""
        out = dict(doc)
        now = {bd["key"] for bd in doc["bands"]} | {e["band"].key for e in entries}
        # an entry written before the reference was recorded was decided on the chief-ray PV
        out["bands"] = doc["bands"] + [{"reference": "chief", **bd, "earlier": True} for bd in previous.get("bands", [])
                                       if bd.get("key") not in now]
        if "traditional" not in doc and "traditional" in previous:
            out["traditional"] = {"reference": "chief", **previous["traditional"], "earlier": True}
        return out

    def annotate(bands: list, td: dict) -> None:
        s90 = td["sigma_90_um"]
        for bd in bands:
            bd["traditional_sigma_90_um"] = s90
            bd["traditional_sigma_90_interval_um"] = td["sigma_90_interval_um"]
            v = bd.get("variation_rms_um")
            bd["variation_rms_over_sigma_90"] = v / s90 if (s90 > 0 and v is not None) else None

    with Runner(ctx, jobs, scheduler) as runner:
        doc["settings"]["jobs"] = runner.workers
        doc["settings"]["executor"] = runner.describe()
        for entry in entries:
            if sampler == "band":
                bd, arr = run_band_sampler(runner, ctx, entry, trials, int(seed), W, run, resume, progress,
                                           config_base, analysis_setup)
            else:
                bd, arr = run_band(runner, ctx, entry, trials, int(seed), int(walk_steps), W, run, resume,
                                   progress, config_base)
            bd["computed"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
            doc["bands"].append(bd)
            result.worst_pv[bd["key"]] = arr["worst"]
            result.pv[bd["key"]] = arr["pv"]
            atomic_write_text(mc_path, yaml.safe_dump(merged(), sort_keys=False))
        if traditional:
            td, arr = run_traditional(runner, ctx, n_trad, int(seed), W, run, resume, progress, config_base,
                                     float(np.max(nom[reference])))
            doc["traditional"] = td
            result.worst_pv["traditional"] = arr["worst"]
            result.pv["traditional"] = arr["pv"]
            annotate(doc["bands"], td)
        elif "traditional" in previous and previous["traditional"].get("threshold_waves") == W \
                and previous["traditional"].get("reference", "chief") == reference:
            annotate(doc["bands"], previous["traditional"])
    if sampler == "band":
        _record_band_reference(doc, system, ctx, ev_fields, ev_pupil)
    doc["seconds"] = time.perf_counter() - t_all
    result.summary = merged()
    atomic_write_text(mc_path, yaml.safe_dump(result.summary, sort_keys=False))
    return result


def _record_band_reference(doc: dict, system, ctx, fields: str, pupil: str) -> None:
    """The band sampler decides pass/fail on each band's class reference (``best-tilt`` or
    ``fixed``), not on ``--reference``: record that as the run's ``reference`` (``per band`` when
    the bands differ), keep the option as ``settings.reference_listed``, and state the nominal PV
    on it, over the Monte Carlo's own ray set (``nominal_pv_by_reference`` gains ``best-tilt``:
    the exact minimum over each field's tilt, :func:`surfvar.analysis.guarantee.best_tilt_pv`)."""
    refs = sorted({str(bd.get("reference")) for bd in doc["bands"] if bd.get("reference")})
    if not refs:
        return
    doc["settings"]["reference_listed"] = doc["settings"].get("reference")
    doc["settings"]["reference"] = refs[0] if len(refs) == 1 else "per band"
    doc["reference"] = doc["settings"]["reference"]
    if "best-tilt" in refs:
        from ..engine import prepare
        from ..guarantee import best_tilt_pv

        setup = prepare(system, ctx.k, fields, pupil, ctx.wavelength_um)
        T = setup.T0.reshape(setup.F, setup.R)
        bt = np.array([best_tilt_pv(T[f], setup.pupil.px, setup.pupil.py) for f in range(setup.F)]) / setup.wavelength_mm
        doc["nominal_pv_by_reference"]["best-tilt"] = {"max": float(bt.max()), "mean": float(bt.mean())}
    if len(refs) == 1:
        doc["nominal_pv_waves"] = dict(doc["nominal_pv_by_reference"][refs[0]])
        doc["pv_definition"] = doc["bands"][0].get("pv_definition", doc.get("pv_definition"))


def record_figures(result: MonteCarloResult, paths: Sequence) -> None:
    """List figures a caller wrote for ``result`` in its montecarlo.yaml (and ``result.summary``).

    The library draws no figures; :func:`surfvar.montecarlo` and the CLI write them after it
    returned (:func:`surfvar.plots.montecarlo_figures`) and record them here: ``figures`` holds
    their paths relative to the run directory, placed after ``seconds``. Rewritten atomically.
    """
    import yaml

    from ...native import atomic_write_text

    if result.summary.get("kind") != "monte-carlo":     # worst errors: no montecarlo.yaml to list them in
        return
    rd = RunDir(result.run_dir)
    rel = [rd.relative(p) for p in paths]
    out: dict = {}
    for key, value in result.summary.items():
        if key != "figures":
            out[key] = value
        if key == "seconds":
            out["figures"] = rel
    out.setdefault("figures", rel)
    result.summary = out
    atomic_write_text(rd.montecarlo_yaml, yaml.safe_dump(out, sort_keys=False))
