"""The Monte Carlo's fixed numbers and names: block size, walk length, the fast trace's
tolerances, the PV references and their definitions, and the interrupt exception.

Several of them are part of the reproducibility contract (changing :data:`BLOCK`,
:data:`FD_STEP`, :data:`CHORD_SHRINK` or the stream tags changes the last bits of every result);
see docs/montecarlo.md.
"""
from __future__ import annotations

import zlib

#: Trials per block: the unit of sampling, tracing, scheduling and resume (part of the
#: reproducibility contract: changing it changes the last bits of the results).
BLOCK = 16
#: Hit-and-run moves per envelope trial.
WALK_STEPS = 4
#: Noll indices (first, last) of the traditional irregularity terms.
TRADITIONAL_TERMS = (5, 37)
#: A trial whose second-order surface model differs from the exact surface by more than this
#: (mm of sag, at the spot-checked rays) is re-traced exactly.
MODEL_SAG_TOL = 1e-11
#: ... or by more than this in slope (rad). A slope error δ tilts a ray by 2δ; its optical path
#: to the reference sphere changes by ~2δ × distance × (the ray's angle to the sphere normal),
#: 1e-14 mm for micrometre errors but ~1e-10 mm at 1e-10 rad when the trial is aberrated by
#: thousands of waves.
MODEL_SLOPE_TOL = 1e-11
#: Rays per trial spot-checked against the exact surface.
CHECK_RAYS = 8
#: Ray-trials per pass of the block tracer after the hits (whole fields, at least one): small
#: enough for the pass's temporaries to stay in the CPU cache. Each ray's arithmetic does not
#: depend on it.
CHUNK = 1 << 16
#: Relative step of the central difference giving the directional second derivatives
#: (times the footprint radius).
FD_STEP = 1e-3
#: Relative shrink of every hit-and-run chord toward the current point.
CHORD_SHRINK = 1e-9
#: Recorded in montecarlo.yaml and in the resume hash: bumped whenever the trials' last bits change
#: (2: the Eq. 8 slope matrix is the analysis' own, engine.slope_gram).
SAMPLER_VERSION = "hit-and-run/2"
#: Trial distributions of the envelope experiment: ``band`` (errors of the band's own class,
#: checked against the envelope) and ``stress`` (the hit-and-run walk between lower and upper);
#: ``worst`` draws nothing: it re-traces the analysis's stored worst errors of each band.
SAMPLERS = ("band", "stress", "worst")
#: PV references (docs/montecarlo.md, "PV per field"); the first is the default.
REFERENCES = ("fixed", "centroid", "chief")
PV_DEFINITIONS = {
    "fixed": "per field: max - min OPL to the field's nominal reference sphere, held fixed as in the analysis "
             "(Eqs. 3-4; waves); NaN (fail) if a ray is lost",
    "centroid": "per field: max - min of the OPL to a sphere centred on the trial's chief-ray image point, less its "
                "area-weighted least-squares piston and tilt over the pupil (surfvar trace's 'PV centroid'; waves)",
    "chief": "per field: max - min OPL to a sphere centred on the trial's chief-ray image point with the nominal "
             "exit-pupil radius (OpticStudio 'to chief'; waves)",
}
TRAD_TAG = zlib.crc32(b"traditional") & 0x7FFFFFFF
SIGMA_RTOL = 2e-3
CONFIDENCE = 0.95


class MonteCarloInterrupted(KeyboardInterrupt):
    """Raised (a KeyboardInterrupt) after the finished trials of an interrupted run were written."""
