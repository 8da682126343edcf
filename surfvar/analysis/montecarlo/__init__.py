"""Monte Carlo verification of tolerance bands and the traditional irregularity tolerance
(paper §4, Figs. 16–17).

Two experiments on the analyzed surface k of a run directory written by ``surfvar analyze``: the
*envelope test* puts random error surfaces that lie inside a band's envelope and slope band on
surface k and traces them over all fields (the share of trials, and of (trial, field) pairs,
whose PV stays within W_exp); the *traditional tolerance* finds σ_90, the RMS of random Zernike
irregularity at which 90 % of the trials pass, to set beside the band's variation RMS. Trials come
in fixed blocks with one random stream per trial, so results are reproducible bit for bit however
the blocks are spread over processes or Dask workers, and an interrupted run resumes. The method,
its choices and its limits are described in docs/montecarlo.md.

Files
-----
constants     block size, walk length, fast-trace tolerances, PV references, the interrupt exception
context       RayContext: the rays in front of surface k and the nominal surface along them
kernels       deterministic small matrix products and factorizations (process-independent bits)
overlay       the error basis at the nominal hits, a band's envelope data, BatchedOverlay
sampler       hit-and-run trials inside the envelope; traditional irregularity shapes
blocktrace    tracing a block of trials (fast second-order hit, exact fallback) and their PV
blas          one BLAS thread inside every Monte Carlo computation
executor      running blocks in this process, on a process pool or on Dask; the worker task
stats         Wilson intervals, quantile ranks, quantile summaries, yields per reference
store         the run directory's inputs, the trial CSV and state files (resume), montecarlo.yaml
envelope      the envelope experiment of one band (the stress sampler)
band          the band sampler: errors of a guaranteed band's class, the envelope check, their PV
besttilt      the exact best-tilt PV of many fields at once (exchange algorithm, certified; LP fallback)
evaluate      a list of coefficient vectors -> inside the envelope, PV per field (drawing apart)
bandrun       the band-sampler experiment of one band: acceptance and escape rates
worst         --sampler worst: the analysis's stored worst errors re-traced on another ray set
traditional   the traditional tolerance σ_90 by bracketed root finding
run           montecarlo(): the orchestration of a run directory; record_figures()

The figures are not drawn here (the analysis layer does not plot): :func:`surfvar.montecarlo`
and ``surfvar montecarlo`` write them with :func:`surfvar.plots.montecarlo_figures` afterwards.
"""
from __future__ import annotations

from .blas import OneBlasThread, blas_controls
from .blocktrace import BlockTrace, nominal_pv, trace_trials
from .constants import (BLOCK, CHECK_RAYS, CHORD_SHRINK, CONFIDENCE, FD_STEP, MODEL_SAG_TOL, MODEL_SLOPE_TOL,
                        PV_DEFINITIONS, REFERENCES, SAMPLER_VERSION, SAMPLERS, SIGMA_RTOL, TRAD_TAG, TRADITIONAL_TERMS,
                        WALK_STEPS, MonteCarloInterrupted)
from .band import BAND_SAMPLER_VERSION, sample_band
from .besttilt import best_tilt_pv_rows
from .evaluate import ErrorEvaluation, band_evaluation_model, evaluate_errors, inside_envelope
from .context import RayContext, build_context
from .overlay import BatchedOverlay, OverlayModel, envelope_model, traditional_model
from .run import MonteCarloResult, montecarlo, record_figures
from .sampler import sample_envelope, traditional_shapes
from .stats import quantile_ranks, wilson_interval
from .store import band_entries, load_run

__all__ = [
    "BLOCK", "WALK_STEPS", "REFERENCES", "TRADITIONAL_TERMS", "RayContext", "OverlayModel", "BatchedOverlay",
    "BlockTrace", "build_context", "envelope_model", "traditional_model", "sample_envelope",
    "traditional_shapes", "trace_trials", "wilson_interval", "quantile_ranks", "montecarlo",
    "MonteCarloResult", "load_run", "MonteCarloInterrupted",
    "nominal_pv", "band_entries", "OneBlasThread", "blas_controls", "record_figures",
    "MODEL_SAG_TOL", "MODEL_SLOPE_TOL", "CHECK_RAYS", "FD_STEP", "CHORD_SHRINK", "SAMPLER_VERSION",
    "PV_DEFINITIONS", "TRAD_TAG", "SIGMA_RTOL", "CONFIDENCE", "SAMPLERS", "BAND_SAMPLER_VERSION", "sample_band",
    "best_tilt_pv_rows", "ErrorEvaluation", "band_evaluation_model", "evaluate_errors", "inside_envelope",
]
