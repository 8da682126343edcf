"""Monte Carlo verification of tolerance bands and the traditional irregularity tolerance
(DESIGN.md §5.7; paper §4, Figs. 16–17).

Two experiments on the analyzed surface k of a run directory written by ``surfvar analyze``:

* **Envelope test** (per band): N random error surfaces that lie inside the band's
  [lower, upper] envelope at every footprint point and whose SlopeRMS (Eq. 8) lies inside the
  band are put on surface k and traced over all fields. Yields: the share of trials whose
  worst-field PV ≤ W_exp and the share of (trial, field) pairs with PV ≤ W_exp.
* **Traditional tolerance**: random Zernike irregularity of a given RMS σ (the usual
  irregularity tolerance operands); σ_90, at which 90 % of the trials pass, by bracketed root
  finding on σ, compared with the band method's variation RMS.

Sampling inside the envelope (exactly what :func:`sample_envelope` does)
-------------------------------------------------------------------------
Notation: U, L are the coefficient vectors of the band's upper and lower surfaces (the same
:class:`~surfvar.api.ErrorSurface` basis, footprint and mixing matrix T as the band's solution;
a trial is a coefficient vector α of that ErrorSurface). The *footprint points* are the nominal
ray hits (x0, y0) on surface k, all F·R of them, and ``B0`` the design matrix there, so the
trial's sag at the points is ``e = B0 α``. The envelope at point p is
``[lo_p, hi_p] = [min(U_p, L_p), max(U_p, L_p)]`` (where the variation map upper − lower is
negative the two swap roles: min/max). The slope band is Eq. 8 at the nominal hits,
``S(α)² = αᵀGα``, ``G = (BxᵀBx + ByᵀBy)/(F·R − 1)`` (:func:`~surfvar.analysis.engine.slope_gram`).

1. *Slope band used.* ``[S_lo, S_hi]`` is the band's interval (µrad; a frequency band has no
   slope bound: ``[0, ∞)``), widened just enough to contain S(U) and S(L) as evaluated at the
   nominal hits (the solver enforced Eq. 8 at its final, perturbed hits, which differ by
   rounding-level amounts). The interval used is written to montecarlo.yaml.
2. *Start.* ``α = L + λ (U − L)``: every such point lies inside the envelope (a convex
   combination of the two surfaces lies between them at every point) and, S being a norm,
   satisfies ``S ≤ S_hi``. λ is drawn uniformly from the part of [0, 1] where also ``S ≥ S_lo``
   (the set [0, 1] minus at most one open interval, in closed form; λ = 0 and 1 are always in it).
   This is where the "slope lower bound cannot be met" case is settled: the mid-surface
   (U + L)/2 may have too little slope (when U ≈ −L), so the start is not forced to the middle;
   because U and L themselves meet the bound the set is never empty.
3. *Slope-free move.* U and L touch the envelope at every point (each *is* one of its bounds
   wherever the variation map has one sign), so a random direction from a start near them has a
   chord of length ~0. The start is first moved along a random combination of the slope-free
   terms (those whose row of G is zero: piston for the Zernike bases, raw or orthonormalized),
   uniformly over its chord inside the envelope. S does not change, so the slope band still
   holds, and the trial leaves the corner. (Skipped when no term is slope-free.)
4. *Walk.* ``steps`` (default 4) hit-and-run moves: a direction ``d = W g`` with g standard
   normal and W the whitening of the terms' Gram matrix M over the footprint points (W = I for
   the analysis' orthonormalized terms, else L⁻ᵀ with M = L Lᵀ; so d is a uniformly random
   direction in the footprint-RMS metric; its scale does not matter), then ``α ← α + s d`` with s uniform over the whole feasible chord: the
   interval where ``lo_p ≤ e_p + s (B0 d)_p ≤ hi_p`` at every point, intersected with the
   interval where ``S(α + s d) ≤ S_hi`` and with the complement of the open interval where
   ``S(α + s d) < S_lo`` (both quadratics in s, solved in closed form). The chord is shrunk by a
   relative 1e-9 toward the current point so rounding cannot step outside. Every move keeps the
   trial inside the envelope and the slope band exactly (no after-the-fact clipping, which could
   push a surface out of the envelope). Where the variation map crosses zero the envelope pinches
   to zero width at points, and every surface inside must pass through the pinch: chords along
   directions that change the sag there are short, and the trials stay close to the segment
   between L and U. That is the geometry of the envelope, not a sampling defect; the spread of
   the trials is reported (sag RMS and slope per trial in the CSV, ``distinct_trials``).

The result is a random walk of 1 + 1 + ``steps`` moves from a random point of the segment, not an
exactly uniform draw from the feasible set (hit-and-run needs many more moves to forget its
start); every trial is nevertheless feasible, independent of the others, and reproducible.

PV per field
------------
Each trial's rays are continued along their image-space lines to a reference sphere and
PV = (max − min) of the OPL over the field's rays, in waves at the analysis wavelength (a field
with a lost ray has PV = NaN and fails). Three references are computed for every trial; the
``reference`` argument (``--reference``) says which one decides pass/fail, and the yields under
all three are reported (``by_reference`` in montecarlo.yaml, ``worst_pv_<reference>`` columns in
the CSV):

* ``fixed`` (default): the field's nominal reference sphere, held fixed — exactly the OPL the
  analysis constrained (DESIGN.md §5.1, Eqs. 3–4: the band's claim is "every ray's OPL to the
  fixed sphere lies within λ·W_exp/2 of the nominal chief ray's"). A trial that shifts the image
  point is charged for it as wavefront tilt. This is the like-for-like check of the envelope.
* ``centroid``: the sphere of the nominal radius centred on the trial's own chief-ray image point,
  less the area-weighted least-squares piston and tilt over the pupil (the fit of
  :func:`surfvar.wavefront.wavefront_stats`, ``surfvar trace``'s "PV centroid"): what an
  interferometer reports after removing tilt. (OpticStudio's "reference to centroid" removes the
  tilt of the spot centroid instead, the area-mean wavefront gradient; the two differ for coma.)
* ``chief``: the same re-centred sphere without the tilt fit (OpticStudio's wavefront-map default,
  :func:`surfvar.wavefront.trace` ``pv``). The pupil-centre ray must be at index 0 (every pupil
  grid with a centre puts it there; a grid without one is refused); a telecentric field keeps the
  plane normal to the trial's chief ray.

Why ``fixed`` and not ``chief`` is the default: re-centring on one ray removes the wavefront's
*local* tilt at the pupil centre (set by the error's slope where the chief ray meets the surface,
which deflects that ray alone) instead of its average tilt; the difference is a tilt the PV then
carries. Errors with slope at the chief-ray hit — steep bands, and odd orders such as coma even
when smooth — are charged for it. On the bundled two-mirror sample (M2, W_exp 0.6 λ, 31 fields ×
21×21 rays, 70 Zernike terms, seed 0, 2000 trials) band 6–8 µrad yields 96.2 % (fixed), 95.7 %
(centroid) and 85.0 % (chief), and the excess PV chief − centroid correlates with the error's
slope at the chief-ray hit (r = 0.72 over (trial, field) pairs). For the traditional
irregularity (Z5..Z37, 300 trials per σ) σ_90 is 0.0212 µm (fixed), 0.0234 µm (centroid) and
0.0077 µm (chief). For the gentle bands (0–0.5, 1–1.5 µrad) all three
yields are 100 %.

What the yield measures
-----------------------
The band surfaces are least-squares fits to their targets (paper Eqs. 3–5), so a surface inside
their envelope is *not* bound to meet W_exp: to first order it can reach the envelope's worst case
``stats.envelope_worst_pv_waves`` of the analysis (:func:`surfvar.analysis.tolerance.envelope_bound`;
0.84–1.0 λ per band on the two-mirror sample for W_exp = 0.6 λ), by following the upper surface
at some rays and the lower one at others. The slope band limits how far a surface can swing that
way, and the sampler how far its trials do: the yield is a property of the envelope *and* the
trial distribution. Measured on two-mirror band 6–8 µrad (benchmarks/montecarlo_sampler.py, fixed
reference, 320 trials, seed 0): with the paper's 31 fields × polar 21×21, 100 / 99.1 / 96.2 /
84.4 % for 0 / 1 / 4 / 16 walk steps; with the default grid:5x7 (its corner fields, nominal PV
0.506 λ, included) × polar 45×45, 100 / 85.9 / 62.5 / 40.3 %. The gentle bands stay at 100 %
(their slope limit leaves no room to swing). The default of 4 steps is a choice, not a
consequence of the method; more steps approach a uniform draw from the envelope ∩ slope band.
(Solving the band's surfaces at its upper slope bound instead, 8 µrad, does not help: their
envelope's worst case is 1.40 λ and almost no trial passes.)

The traditional tolerance
-------------------------
Standard (Noll, RMS-normalized, OpticStudio "Zernike Standard") terms Z5..Z37 on the
footprint circle of the analysis (the same normalization as the band's basis): piston (Z1),
tilts (Z2, Z3) and power (Z4) are excluded as in OpticStudio's irregularity operands (TEZI with
terms 5..37; TIRR is the fringe astigmatism/spherical special case), since a shop removes them by
alignment and focus. A trial's unit shape has i.i.d. standard normal coefficients scaled so that
the sag RMS over the footprint is exactly 1; at σ the trial is σ times it (common random shapes
at every σ). "RMS over the footprint" is the area RMS over the masked grid of
:func:`~surfvar.analysis.tolerance.footprint_grid`, the same grid on which the band's variation
RMS is computed, so the two numbers printed side by side are comparable.

With n trials, ``PV_(k)(σ)`` is the k-th smallest worst-field PV at σ (NaN counts as +∞); it
is continuous in σ, and at least k trials pass exactly where ``PV_(k)(σ) <= W_exp``. σ_90 is
found as the root of ``PV_(k90)(σ) = W_exp`` with ``k90 = ceil(0.9 n)`` by bisection-safe
bracketing: the bracket ``[a, b]`` (at least k90 trials pass at a, fewer at b) starts from
σ = 0 (the nominal, which passes) and a first guess doubled until it fails, and is shrunk by the
Illinois variant of regula falsi (each new σ inside the bracket, at least 2 % of its width from
either end) until ``b − a <= 2e-3 b``. The reported σ_90 is the bracket's passing end a (share
≥ 0.9 there by construction); the bracket is reported too. Stated confidence: (a) the Wilson
95 % interval of the pass share at σ_90 for the n trials used; (b) a distribution-free 95 %
interval for σ_90 itself: each trial has a critical σ*_t (it passes for σ < σ*_t), σ_90 is
the 10 % quantile of σ*, and the order statistics ``σ*_(i) <= σ_90 <= σ*_(j)`` with ranks i, j
from Binomial(n, 0.1) (:func:`quantile_ranks`, exact coverage reported) bound it; ``σ*_(r)`` is
the root of ``PV_(n − r + 1)(σ) = W_exp``, bracketed the same way (the interval takes the outer
bracket ends). Every evaluated σ with its pass share and Wilson interval is listed.

Execution and reproducibility
-----------------------------
Trials come in fixed blocks of :data:`BLOCK` (16) consecutive trial indices; a block is the unit
of sampling, tracing, scheduling and resuming, and is always computed whole (a run of N trials
computes ``ceil(N / 16)`` blocks and keeps the first N trials). Trial t draws from its own
stream ``numpy.random.default_rng(SeedSequence([seed, t, tag]))`` with ``tag`` a CRC-32 of the
band key (``crc32("traditional")`` for the traditional shapes). The arithmetic of a block
depends only on its trials, and every Monte Carlo computation runs with one BLAS thread
(OpenBLAS splits a matrix-vector product differently for different thread counts, which
changes its last bits; see :func:`_blas_controls`), so results are bit-for-bit identical
however the blocks are spread: in this process (``jobs=1``), over local processes
(``jobs>1``, :class:`concurrent.futures.ProcessPoolExecutor`, fork context on Linux, the
platform default elsewhere; tasks of consecutive blocks), or over Dask workers
(``scheduler="local"`` starts a :class:`dask.distributed.LocalCluster`, any other value is the
address of a running scheduler whose workers have surfvar installed; Dask is the optional extra
``pip install surfvar[distributed]``; it spawns its workers, so a script that starts a
LocalCluster needs the ``if __name__ == "__main__":`` guard). Finished blocks are written on
Ctrl-C; ``resume=True`` recomputes only the missing blocks (checked against a hash of
everything the trials depend on; the trial count is not part of it, so a resumed run may also
ask for more trials). "Bit for bit" holds on one machine and software stack; Dask workers on
other hardware may differ in the last bits (BLAS kernels), not more.

Tracing (why it is fast)
------------------------
Only the rays cached in front of surface k (``Setup.before``) are re-traced, and the trials of
a block are traced together: the rays of 16 trials are stacked into one ray set. At surface k
the intersection uses the overlay's values and first/second derivatives at the nominal hit of
each ray, computed for all trials of a block by ONE matrix product of the block's coefficient
rows with the stacked basis matrices ``[B, Bx, By, H_B·(l, m)]`` at the nominal hits (evaluated
once per run; H_B, the directional second derivative along the ray's lateral direction, by a
central difference of the analytic basis gradients). Along a ray the surface ``nominal + error``
is expanded to second order about the nominal hit (the nominal shape's value, slope and
curvature along the ray there, also precomputed), and the hit solves that quadratic in closed
form; the sag gradient at the hit is the expansion's. The hits move by ≲ 1e-3 mm for
micrometre errors, so the neglected third-order term is ~1e-15 mm. It is checked on every trial
rather than assumed: at the 8 rays of each trial that moved farthest, the exact surface
(nominal shape plus the basis evaluated at the actual hit) is compared with the expansion, and a
trial whose sag differs by more than :data:`MODEL_SAG_TOL` (1e-11 mm) or whose slope by more
than :data:`MODEL_SLOPE_TOL` (1e-11 rad) is re-traced exactly (Newton iteration with the exact
overlay, :class:`BatchedOverlay`). The largest differences found and the number of exact
re-traces are reported. Surfaces after k are traced by :func:`surfvar.trace.propagate` on the
stacked rays. Both paths give the optical paths of tracing each trial separately with
:func:`surfvar.analysis.engine.evaluate` to rounding of the total path (~1e-14 relative:
≤ 1e-12 mm on the 0.1 m paths of the test mirror, 7e-12 mm measured on the two-mirror's ~1 m
paths; tests/test_montecarlo.py, benchmarks/montecarlo_time.py); the fast path is 10-20 times
faster on the two-mirror sample.

Why the overlay is not simply handed to ``propagate``: the tracer's Newton loop evaluates the
shape on subsets of the rays (it compacts its working set to the rays still moving), which a
per-ray-coefficient overlay cannot map back to trials by itself. :class:`BatchedOverlay`
therefore carries the selection explicitly (``active_rows``), and the exact path calls the
tracer's own intersection (:func:`surfvar.trace._intersect`) with a ``select`` hook that sets it
whenever the working set changes; the surfaces after k are then traced by ``propagate``.

Outputs (:func:`montecarlo` with a run directory): ``montecarlo.yaml`` and, per band,
``montecarlo/<band key>_trials.csv`` (``trial, worst_pv_waves, pv_f0, ..., sag_rms_um,
slope_urad, lost_rays, exact_retrace``), ``montecarlo/traditional_trials.csv`` (the trials at
σ_90) and ``montecarlo/traditional_evaluations.csv`` (every evaluated σ; reused on resume),
written atomically; figures in ``figures/`` when :mod:`surfvar.plots` provides them.
"""
from __future__ import annotations

import hashlib
import io
import json
import math
import os
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..errors import AnalysisError, InputError

__all__ = [
    "BLOCK", "WALK_STEPS", "REFERENCES", "TRADITIONAL_TERMS", "RayContext", "OverlayModel", "BatchedOverlay",
    "BlockTrace", "build_context", "envelope_model", "traditional_model", "sample_envelope",
    "traditional_shapes", "trace_trials", "wilson_interval", "quantile_ranks", "montecarlo",
    "MonteCarloResult", "load_run", "MonteCarloInterrupted",
]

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
#: Relative step of the central difference giving the directional second derivatives
#: (times the footprint radius).
FD_STEP = 1e-3
#: Relative shrink of every hit-and-run chord toward the current point.
CHORD_SHRINK = 1e-9
SAMPLER_VERSION = "hit-and-run/1"
#: PV references (module docstring, "PV per field"); the first is the default.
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


# ---------------------------------------------------------------------------------------------
# the ray context: what every trial shares
# ---------------------------------------------------------------------------------------------

@dataclass
class RayContext:
    """The rays in front of surface k and the nominal surface data along them (picklable).

    All per-ray arrays have shape (N,) with N = F·R (field-major, as in
    :class:`~surfvar.analysis.engine.Setup`). Positions and directions are in the local frame
    of surface k; lengths in mm.
    """

    key: str
    system: object
    k: int
    indices: np.ndarray
    wavelength_um: float
    F: int
    R: int
    field_x: np.ndarray
    field_y: np.ndarray
    # incoming rays (position where they left the previous surface, direction, OPL so far)
    xb: np.ndarray
    yb: np.ndarray
    zb: np.ndarray
    l: np.ndarray
    m: np.ndarray
    n: np.ndarray
    opl_b: np.ndarray
    index_in: float
    # nominal hit on k
    t0: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    # nominal shape along each ray about its hit: residual, dg/dt, curvature term, slope, H·(l, m)
    r0: np.ndarray
    c1: np.ndarray
    s2: np.ndarray
    sx0: np.ndarray
    sy0: np.ndarray
    hsx: np.ndarray
    hsy: np.ndarray
    # lateral direction of each ray: (l, m) = lat · (ux, uy)
    lat: np.ndarray
    ux: np.ndarray
    uy: np.ndarray
    fd_step: float
    # fixed nominal reference spheres (image frame), per field
    ref_centre: np.ndarray
    ref_radius: np.ndarray
    ref_direction: np.ndarray
    n_image: float
    footprint: object
    grid_x: np.ndarray          # footprint grid points (area RMS)
    grid_y: np.ndarray
    fermat_factor: np.ndarray   # (N,) (n_in d_in - n_out d_out)·z at the nominal hits
    nominal_pv: np.ndarray      # (F,) waves, to the fixed nominal reference spheres
    # piston + tilt over the pupil (the "to centroid" fit of surfvar.wavefront.wavefront_stats):
    # sqrt of the pupil area weights (R,) and an orthonormal basis (R, 3) of sw·[1, px, py]
    tilt_sw: np.ndarray = None
    tilt_q: np.ndarray = None

    @property
    def N(self) -> int:
        return self.F * self.R

    @property
    def wavelength_mm(self) -> float:
        return self.wavelength_um * 1e-3


def build_context(system, surface, fields, pupil, wavelength: float | None = None, setup=None) -> RayContext:
    """Trace the nominal system once (:func:`~surfvar.analysis.engine.prepare`) and collect what
    the trials share.

    Parameters
    ----------
    system : OpticalSystem
    surface : int or str
        The analyzed surface k.
    fields, pupil
        Field and pupil grids or their specs (as given to ``surfvar analyze``).
    wavelength : float, optional
        µm (default: the primary).
    setup : engine.Setup, optional
        An already prepared setup of the same inputs (saves the nominal trace).

    Raises
    ------
    AnalysisError
        If the pupil grid has no centre ray at index 0 (the chief ray the PV is referenced to).
    """
    from ..trace import _relative, _to_frame
    from .engine import prepare
    from .tolerance import _system_hash, footprint_grid

    k = system.resolve_surface(surface)
    if setup is None:
        setup = prepare(system, k, fields, pupil, wavelength)
    pg = setup.pupil
    if not (pg.px[0] == 0.0 and pg.py[0] == 0.0):
        raise AnalysisError(f"pupil grid {pg.spec!r} has no centre ray at index 0; the Monte Carlo PV is "
                            "referenced to each field's chief (pupil-centre) ray: use polar:, hex: or an odd square: grid")
    st = setup.before.copy()
    frames = system.frames
    rot, shift, ident = _relative(frames[st.surface], frames[k])
    _to_frame(st, rot, shift, ident)
    t0 = np.asarray(setup.t0, float)
    x0 = st.x + t0 * st.l
    y0 = st.y + t0 * st.m
    if not (np.array_equal(x0, setup.x0) and np.array_equal(y0, setup.y0)):
        # the same arithmetic as the tracer; anything else means the cache is not what we think
        d = max(float(np.max(np.abs(x0 - setup.x0))), float(np.max(np.abs(y0 - setup.y0))))
        if d > 1e-12:
            raise AnalysisError(f"internal: re-derived nominal hits differ from the traced ones by {d:.3g} mm")
    shape = system.surfaces[k].shape
    s0, sx0, sy0 = shape.sag_gradient(x0, y0)
    lat = np.hypot(st.l, st.m)
    with np.errstate(invalid="ignore", divide="ignore"):
        ux = np.where(lat > 0, st.l / lat, 1.0)
        uy = np.where(lat > 0, st.m / lat, 0.0)
    h = FD_STEP * setup.footprint.radius
    _, pxp, pyp = shape.sag_gradient(x0 + h * ux, y0 + h * uy)
    _, pxm, pym = shape.sag_gradient(x0 - h * ux, y0 - h * uy)
    hsx = (pxp - pxm) / (2 * h) * lat
    hsy = (pyp - pym) / (2 * h) * lat
    r0 = (st.z + t0 * st.n) - s0
    c1 = st.n - (sx0 * st.l + sy0 * st.m)
    s2 = 0.5 * (st.l * hsx + st.m * hsy)
    X, Y, mask = footprint_grid(setup)
    refs = setup.refs
    W = (setup.T0_chief[setup.field_of_ray] - setup.T0) / setup.wavelength_mm
    W = W.reshape(setup.F, setup.R)
    sw = np.sqrt(np.asarray(pg.weights, float))
    q, _ = np.linalg.qr(sw[:, None] * np.stack([np.ones_like(sw), pg.px, pg.py], axis=1))
    key_src = json.dumps({"system": _system_hash(system), "k": k, "fields": [setup.fields.x.tolist(), setup.fields.y.tolist()],
                          "pupil": [pg.px.tolist(), pg.py.tolist()], "wavelength": setup.wavelength_um})
    ctx = RayContext(
        key=hashlib.sha256(key_src.encode()).hexdigest()[:20], system=system, k=k,
        indices=np.asarray(setup.indices, float), wavelength_um=float(setup.wavelength_um), F=setup.F, R=setup.R,
        field_x=np.asarray(setup.fields.x, float).copy(), field_y=np.asarray(setup.fields.y, float).copy(),
        xb=st.x, yb=st.y, zb=st.z, l=st.l, m=st.m, n=st.n, opl_b=st.opl, index_in=float(st.index),
        t0=t0.copy(), x0=x0, y0=y0, r0=r0, c1=c1, s2=s2, sx0=sx0, sy0=sy0, hsx=hsx, hsy=hsy,
        lat=lat, ux=ux, uy=uy, fd_step=h,
        ref_centre=np.stack([r.centre for r in refs]), ref_radius=np.array([r.radius for r in refs], float),
        ref_direction=np.stack([r.direction for r in refs]), n_image=float(setup.n_image),
        footprint=setup.footprint, grid_x=X[mask].copy(), grid_y=Y[mask].copy(),
        fermat_factor=np.asarray(_nominal_fermat(setup), float),
        nominal_pv=W.max(axis=1) - W.min(axis=1), tilt_sw=sw, tilt_q=np.ascontiguousarray(q))
    return ctx


def _nominal_fermat(setup) -> np.ndarray:
    from .engine import evaluate

    return evaluate(setup, None).g


# ---------------------------------------------------------------------------------------------
# overlay models: the basis at the nominal hits
# ---------------------------------------------------------------------------------------------

@dataclass
class OverlayModel:
    """An ErrorSurface basis evaluated once at the nominal hits, for fast block traces.

    Attributes
    ----------
    err : ErrorSurface
        The template (basis, footprint, T; zero coefficients). A trial is a coefficient row α.
    stack : ndarray, shape (p, 5 N)
        Transposed ``[B0 | Bx0 | By0 | HBx | HBy]``: values (mm per mm of coefficient), slopes
        (1/mm... i.e. rad per mm of coefficient) and ``H_B·(l, m)`` along each ray at the nominal hits.
    B0 : ndarray, shape (N, p)
        Values at the footprint points (the nominal hits).
    G : ndarray, shape (p, p)
        Eq. 8 slope Gram matrix at the nominal hits (rad² per mm²).
    Q : ndarray, shape (p, p)
        Area mean of ``e²`` over the footprint grid: ``rms(α)² = αᵀ Q α`` (mm²).
    envelope : dict or None
        For an envelope model: ``U, L`` (p,), ``lo, hi`` (N,) at the footprint points, slope
        band ``s_lo, s_hi`` (rad) used, the whitening ``Wd`` (p, q) and diagnostics.
    """

    key: str
    err: object
    p: int
    stack: np.ndarray
    B0: np.ndarray
    G: np.ndarray
    Q: np.ndarray
    envelope: dict | None = None

    @property
    def N(self) -> int:
        return self.B0.shape[0]


def _overlay_model(ctx: RayContext, err, key: str) -> OverlayModel:
    B, Bx, By = err.design(ctx.x0, ctx.y0)
    h = ctx.fd_step
    _, Bxp, Byp = err.design(ctx.x0 + h * ctx.ux, ctx.y0 + h * ctx.uy)
    _, Bxm, Bym = err.design(ctx.x0 - h * ctx.ux, ctx.y0 - h * ctx.uy)
    lat = ctx.lat[:, None] / (2 * h)
    HBx = (Bxp - Bxm) * lat
    HBy = (Byp - Bym) * lat
    stack = np.ascontiguousarray(np.concatenate([B, Bx, By, HBx, HBy], axis=0).T)
    N = ctx.N
    G = (Bx.T @ Bx + By.T @ By) / max(N - 1, 1)
    Bg = err.design(ctx.grid_x, ctx.grid_y, derivatives=False)[0]
    Q = (Bg.T @ Bg) / max(Bg.shape[0], 1)
    return OverlayModel(key, err, B.shape[1], stack, np.ascontiguousarray(B), 0.5 * (G + G.T), 0.5 * (Q + Q.T))


# Small products whose last bits must not depend on the process: BLAS matrix-vector and small
# matrix-matrix kernels work on the caller's memory, and their SIMD loops round differently with
# its alignment (measured: B0 @ U differed in the last bit between this process and a Dask
# worker). Large products (BLAS packs their operands into its own aligned buffers) stay BLAS.

def _dmm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for small matrices, (m, k) @ (k, n), summed in index order (deterministic)."""
    return np.add.reduce(a[:, :, None] * b[None, :, :], axis=1)


def _dmv(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a @ v`` (m, k) @ (k,), summed in index order (deterministic)."""
    return np.add.reduce(a * v[None, :], axis=1)


def _quad(a: np.ndarray, G: np.ndarray) -> np.ndarray:
    """``diag(a G aᵀ)`` for the rows of ``a`` (deterministic)."""
    a = np.atleast_2d(a)
    return np.add.reduce(_dmm(a, G) * a, axis=1)


def _slope(G, a) -> np.ndarray:
    """S(α) = sqrt(αᵀGα) for rows of ``a`` (rad)."""
    return np.sqrt(np.maximum(_quad(a, G), 0.0))


def _cholesky(M: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor of a symmetric positive definite M, column by column in numpy
    (deterministic); raises AnalysisError if M is not positive definite."""
    n = M.shape[0]
    L = np.zeros_like(M)
    for j in range(n):
        d = M[j, j] - np.add.reduce(L[j, :j] * L[j, :j])
        if not d > 0:
            raise AnalysisError("the band's terms are linearly dependent over the footprint points")
        L[j, j] = math.sqrt(d)
        L[j + 1:, j] = (M[j + 1:, j] - np.add.reduce(L[j + 1:, :j] * L[j, :j][None, :], axis=1)) / L[j, j]
    return L


def _inverse_transpose_lower(L: np.ndarray) -> np.ndarray:
    """``L⁻ᵀ`` (upper triangular) by back substitution in numpy (deterministic)."""
    n = L.shape[0]
    U = L.T
    X = np.zeros_like(L)
    for i in range(n - 1, -1, -1):
        e = np.zeros(n)
        e[i] = 1.0
        # rows of X: solve U X = I from the bottom
        X[i] = (e - np.add.reduce(U[i, i + 1:, None] * X[i + 1:], axis=0)) / U[i, i]
    return X


def envelope_model(ctx: RayContext, upper: dict, lower: dict, band, key: str | None = None) -> OverlayModel:
    """The overlay model and sampler data of one band.

    Parameters
    ----------
    ctx : RayContext
    upper, lower : dict
        ``ErrorSurface.to_dict()`` of the band's sides (``bands/<key>.yaml: error_surface``).
    band : Band
        Its ``slope_bounds_rad`` give the Eq. 8 band (a frequency band has none).
    """
    from ..api import ErrorSurface

    eu = ErrorSurface.from_dict(upper)
    el = ErrorSurface.from_dict(lower)
    if eu.n_coefficients != el.n_coefficients or (eu.T is None) != (el.T is None) or \
            (eu.T is not None and not np.array_equal(eu.T, el.T)) or eu.basis.name != el.basis.name:
        raise AnalysisError(f"band {band.label}: the upper and lower surfaces use different bases; "
                            "the run directory is inconsistent (re-run the analysis)")
    err = eu.with_coefficients(np.zeros(eu.n_coefficients))
    model = _overlay_model(ctx, err, key or band.key)
    U = np.array(eu.coefficients, float)
    L = np.array(el.coefficients, float)
    eU, eL = _dmv(model.B0, U), _dmv(model.B0, L)
    lo, hi = np.minimum(eU, eL), np.maximum(eU, eL)
    sU, sL = _slope(model.G, np.stack([U, L]))
    b_lo, b_hi = band.slope_bounds_rad
    s_lo = min(b_lo, float(sU), float(sL))
    s_hi = max(b_hi, float(sU), float(sL))
    # whitening of the terms over the footprint points, RMS(B0 W g) = |g|: the identity for the
    # analysis' orthonormalized terms, else W = L⁻ᵀ with M = L Lᵀ
    M = (model.B0.T @ model.B0) / model.N
    M = 0.5 * (M + M.T)
    if float(np.max(np.abs(M - np.eye(model.p)))) <= 1e-9:
        Wd = np.eye(model.p)
    else:
        Wd = _inverse_transpose_lower(_cholesky(M))
    # slope-free terms (a zero row of G: piston, for the Zernike bases), unit RMS over the points;
    # moves along them keep S. A slope-free combination of several terms is not looked for.
    gd = np.diag(model.G)
    null = np.flatnonzero(gd <= 1e-24 * max(float(gd.max()), 1e-300))
    Vnull = np.zeros((model.p, null.size))
    Vnull[null, np.arange(null.size)] = 1.0 / np.sqrt(np.maximum(np.diag(M)[null], 1e-300))
    half = 0.5 * (hi - lo)
    model.envelope = {
        "U": U, "L": L, "lo": lo, "hi": hi, "s_lo": s_lo, "s_hi": s_hi, "Wd": np.ascontiguousarray(Wd),
        "Vnull": np.ascontiguousarray(Vnull),
        "band_slope_rad": (b_lo, b_hi), "slope_upper_rad": float(sU), "slope_lower_rad": float(sL),
        "widened": bool(s_lo < b_lo or s_hi > b_hi),
        "half_width_um": {"min": float(half.min() * 1e3), "median": float(np.median(half) * 1e3),
                          "max": float(half.max() * 1e3)},
        "crossing_share": float(np.mean(eU < eL)),
    }
    return model


def traditional_model(ctx: RayContext, terms: tuple[int, int] = TRADITIONAL_TERMS) -> OverlayModel:
    """Standard (Noll) Zernike terms ``terms[0]..terms[1]`` on the analysis footprint, raw (T = None)."""
    from .. import registry
    from ..api import ErrorSurface

    j0, j1 = int(terms[0]), int(terms[1])
    if not 1 <= j0 <= j1:
        raise InputError(f"traditional terms {terms}: need 1 <= first <= last Noll index")
    basis = registry.get_basis("zernike")(j1 - j0 + 1, start=j0)
    err = ErrorSurface(basis, ctx.footprint, None)
    return _overlay_model(ctx, err, f"traditional_Z{j0}-Z{j1}")


# ---------------------------------------------------------------------------------------------
# sampling
# ---------------------------------------------------------------------------------------------

def _trial_rng(seed: int, trial: int, tag: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(trial), int(tag)]))


def _quad_roots(a, b, c):
    """Real roots (r1 <= r2) of a s² + b s + c = 0 per element; NaN where none (a > 0 assumed
    or a == 0 handled as linear)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        disc = b * b - 4.0 * a * c
        sq = np.sqrt(disc)
        q = -0.5 * (b + np.copysign(sq, b))
        r1 = q / a
        r2 = c / q
        lin = a == 0
        rl = -c / b
        r1 = np.where(lin, rl, r1)
        r2 = np.where(lin, rl, r2)
    lo = np.minimum(r1, r2)
    hi = np.maximum(r1, r2)
    none = ~(disc >= 0) & ~lin
    return np.where(none, np.nan, lo), np.where(none, np.nan, hi)


def _draw_on_pieces(A, B, X0, X1, u):
    """Uniform draw on ``[A, B] \\ (X0, X1)`` (vectors); a NaN exclusion is empty. Returns
    the draw and the total length."""
    ex = np.isfinite(X0) & np.isfinite(X1)
    X0 = np.where(ex, X0, B)
    X1 = np.where(ex, X1, B)
    l1 = np.maximum(np.minimum(B, X0) - A, 0.0)
    s2a = np.maximum(A, X1)
    l2 = np.maximum(B - s2a, 0.0)
    tot = l1 + l2
    r = u * tot
    s = np.where(r <= l1, A + r, s2a + (r - l1))
    s = np.where(tot > 0, s, 0.0)
    return s, tot


def _slope_interval(G, alpha, D, s_lo, s_hi):
    """Along α + s d (rows/columns per trial): the interval where S ≤ s_hi and the open
    interval where S < s_lo (NaN if empty)."""
    Gd = _dmm(G, D)                                  # (p, nb)
    a = np.add.reduce(D * Gd, axis=0)
    b = 2.0 * np.add.reduce(alpha.T * Gd, axis=0)
    c = _quad(alpha, G)
    if math.isfinite(s_hi):
        u0, u1 = _quad_roots(a, b, c - s_hi * s_hi)
        flat = a <= 0
        u0 = np.where(flat, -np.inf, u0)
        u1 = np.where(flat, np.inf, u1)
    else:
        u0 = np.full(a.shape, -np.inf)
        u1 = np.full(a.shape, np.inf)
    if s_lo > 0:
        x0, x1 = _quad_roots(a, b, c - s_lo * s_lo)
        flat = a <= 0
        x0 = np.where(flat, np.nan, x0)
        x1 = np.where(flat, np.nan, x1)
    else:
        x0 = x1 = np.full(a.shape, np.nan)
    return u0, u1, x0, x1


def _chord_move(model: OverlayModel, alpha, E, D, u, s_lo: float, s_hi: float):
    """One hit-and-run move of every trial of a block along its direction (a column of ``D``).

    ``alpha`` (nb, p) coefficients and ``E`` (nb, N) their sag at the footprint points (updated
    in place and returned); ``u`` (nb,) uniforms. The move is uniform over the feasible chord:
    inside the envelope at every point, ``S <= s_hi``, and outside the open interval where
    ``S < s_lo``; shrunk by :data:`CHORD_SHRINK` toward the current point.
    """
    env = model.envelope
    Qd = D.T @ model.B0.T                                      # (nb, N) sag change per unit s
    up = Qd > 0
    a_hi = env["hi"][None, :] - E
    a_lo = env["lo"][None, :] - E
    with np.errstate(divide="ignore", invalid="ignore"):
        # q > 0: s <= (hi - e)/q, s >= (lo - e)/q; q < 0 the other way round; q = 0 gives ±inf or
        # NaN, which fmin/fmax ignore
        smax = np.fmin.reduce(np.where(up, a_hi, a_lo) / Qd, axis=1)
        smin = np.fmax.reduce(np.where(up, a_lo, a_hi) / Qd, axis=1)
    smin = np.minimum(np.where(np.isnan(smin), -np.inf, smin), 0.0)
    smax = np.maximum(np.where(np.isnan(smax), np.inf, smax), 0.0)
    u0, u1, x0, x1 = _slope_interval(model.G, alpha, D, s_lo, s_hi)
    A = np.maximum(smin, np.minimum(u0, 0.0))
    B = np.minimum(smax, np.maximum(u1, 0.0))
    A = np.where(np.isfinite(A), A, 0.0) * (1.0 - CHORD_SHRINK)
    B = np.where(np.isfinite(B), B, 0.0) * (1.0 - CHORD_SHRINK)
    w = (x1 - x0) * CHORD_SHRINK                               # the S < s_lo interval, grown alike
    s, _ = _draw_on_pieces(A, B, x0 - w, x1 + w, u)
    alpha += s[:, None] * D.T
    E += s[:, None] * Qd
    return alpha, E


def sample_envelope(model: OverlayModel, seed: int, tag: int, block: int, steps: int = WALK_STEPS) -> np.ndarray:
    """Coefficient rows (BLOCK, p) of the trials ``block·BLOCK .. block·BLOCK + BLOCK - 1``.

    See the module docstring ("Sampling inside the envelope") for the exact procedure. Per
    trial its stream draws, in order: one uniform (λ); q0 standard normals and one uniform (the
    slope-free move; q0 = dimension of the slope-free subspace, 0 skips it); ``steps`` × q
    standard normals (walk directions) and ``steps`` uniforms (positions on the chords).
    """
    env = model.envelope
    if env is None:
        raise AnalysisError("sample_envelope needs an envelope model (envelope_model)")
    U, L, G, Wd, Vn = env["U"], env["L"], model.G, env["Wd"], env["Vnull"]
    s_lo, s_hi = env["s_lo"], env["s_hi"]
    q, q0 = Wd.shape[1], Vn.shape[1]
    trials = np.arange(block * BLOCK, (block + 1) * BLOCK)
    lam_u = np.empty(BLOCK)
    null_n = np.empty((q0, BLOCK))
    null_u = np.empty(BLOCK)
    normals = np.empty((steps, q, BLOCK))
    unif = np.empty((steps, BLOCK))
    for i, t in enumerate(trials):
        rng = _trial_rng(seed, t, tag)
        lam_u[i] = rng.random()
        if q0:
            null_n[:, i] = rng.standard_normal(q0)
            null_u[i] = rng.random()
        normals[:, :, i] = rng.standard_normal((steps, q))
        unif[:, i] = rng.random(steps)
    # 1. start on the segment L + λ (U - L), where S >= s_lo
    Dul = U - L
    GD = _dmv(G, Dul)
    a = float(np.add.reduce(Dul * GD))
    b = float(2.0 * np.add.reduce(L * GD))
    c = float(np.add.reduce(L * _dmv(G, L)))
    if s_lo > 0 and a > 0:
        x0, x1 = _quad_roots(np.array([a]), np.array([b]), np.array([c - s_lo * s_lo]))
    else:
        x0 = x1 = np.array([np.nan])
    lam, _ = _draw_on_pieces(np.zeros(BLOCK), np.ones(BLOCK), np.full(BLOCK, x0[0]), np.full(BLOCK, x1[0]), lam_u)
    alpha = L[None, :] + lam[:, None] * Dul[None, :]          # (BLOCK, p)
    E = alpha @ model.B0.T                                     # (BLOCK, N) sag at the footprint points
    # 2. a slope-free move (S unchanged): off the corner where U and L sit on the envelope
    if q0:
        alpha, E = _chord_move(model, alpha, E, _dmm(Vn, null_n), null_u, s_lo, s_hi)
    # 3. the hit-and-run walk
    for j in range(steps):
        alpha, E = _chord_move(model, alpha, E, _dmm(Wd, normals[j]), unif[j], s_lo, s_hi)
    return alpha


def traditional_shapes(model: OverlayModel, seed: int, block: int) -> np.ndarray:
    """Unit-RMS (over the footprint grid) irregularity shapes (BLOCK, p) of one block of trials."""
    trials = np.arange(block * BLOCK, (block + 1) * BLOCK)
    C = np.empty((BLOCK, model.p))
    for i, t in enumerate(trials):
        C[i] = _trial_rng(seed, t, TRAD_TAG).standard_normal(model.p)
    rms = np.sqrt(_quad(C, model.Q))
    return C / rms[:, None]


# ---------------------------------------------------------------------------------------------
# the batched overlay (exact path)
# ---------------------------------------------------------------------------------------------

class BatchedOverlay:
    """An error overlay with one coefficient row per trial: ``e(x, y) = Σ_i b_i(x, y) A[trial, i]``.

    It has the shape-part interface of :class:`~surfvar.api.ErrorSurface` (``sag``, ``gradient``,
    ``sag_gradient``, ``base_curvature = 0``, ``base_conic = 0``, ``is_base_conic_exact = False``)
    and is added to a nominal shape with ``SumShape(base, (overlay,))``. Each call evaluates the
    basis once for all points and takes a row-wise product with the points' coefficient rows.

    Parameters
    ----------
    template : ErrorSurface
        Basis, footprint and mixing matrix T (its coefficients are ignored).
    coefficients : ndarray, shape (B, p)
        One coefficient row per trial (mm), in the template's coefficient space.
    rows : ndarray of int, shape (M,)
        The trial of every ray of the stacked ray set.

    Notes
    -----
    A call with M points uses ``rows``; a call with fewer points (a Newton loop that iterates
    only its unconverged rays) needs ``active_rows`` set to the rows of those points first;
    anything else raises :class:`AnalysisError` rather than mixing up trials.
    """

    base_curvature = 0.0
    base_conic = 0.0
    is_base_conic_exact = False

    def __init__(self, template, coefficients, rows):
        self.basis = template.basis
        self.footprint = template.footprint
        A = np.atleast_2d(np.asarray(coefficients, float))
        self.raw = A if template.T is None else _dmm(A, np.ascontiguousarray(template.T.T))
        self.rows = np.asarray(rows, np.intp)
        self.active_rows: np.ndarray | None = None

    def _rows_for(self, n: int) -> np.ndarray:
        if self.active_rows is not None:
            if self.active_rows.size != n:
                raise AnalysisError(f"BatchedOverlay: {n} points but {self.active_rows.size} active rows")
            return self.active_rows
        if n != self.rows.size:
            raise AnalysisError(f"BatchedOverlay: called with {n} points, expected {self.rows.size} "
                                "(set active_rows for a subset)")
        return self.rows

    def sag_gradient(self, x, y):
        """``(e, de/dx, de/dy)`` (mm, rad, rad) at the points, each of their shape."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        shape = x.shape
        u, v = self.footprint.normalize(x.ravel(), y.ravel())
        C = self.raw[self._rows_for(u.size)]
        Bv, Bu, Bw = self.basis.evaluate(u, v, derivatives=True)
        s = 1.0 / self.footprint.radius
        z = np.add.reduce(np.asarray(Bv) * C, axis=1)
        zu = np.add.reduce(np.asarray(Bu) * C, axis=1) * s
        zv = np.add.reduce(np.asarray(Bw) * C, axis=1) * s
        return z.reshape(shape), zu.reshape(shape), zv.reshape(shape)

    def sag(self, x, y):
        """``e`` (mm) at the points."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        u, v = self.footprint.normalize(x.ravel(), y.ravel())
        C = self.raw[self._rows_for(u.size)]
        Bv = self.basis.evaluate(u, v, derivatives=False)[0]
        return np.add.reduce(np.asarray(Bv) * C, axis=1).reshape(x.shape)

    def gradient(self, x, y):
        _, ex, ey = self.sag_gradient(x, y)
        return ex, ey


def _intersect_rows(shape, overlay: BatchedOverlay, xb, yb, zb, l, m, n, t_start, rows):
    """The tracer's Newton intersection (:func:`surfvar.trace._intersect`), with the overlay told
    which rows (trials) the points it evaluates belong to. ``bad`` is always an array."""
    from ..trace import _intersect

    def select(positions):
        overlay.active_rows = rows if positions is None else rows[positions]

    try:
        t, zx, zy, bad = _intersect(shape, xb, yb, zb, l, m, n, np.array(t_start, float), select=select)
    finally:
        overlay.active_rows = None
    return t, zx, zy, (np.zeros(t.shape, bool) if bad is None else bad)


# ---------------------------------------------------------------------------------------------
# tracing a block of trials
# ---------------------------------------------------------------------------------------------

@dataclass
class BlockTrace:
    """The traced trials of one batch.

    Attributes
    ----------
    pv : dict of ndarray, shape (nb, F)
        PV (waves) per trial and field under each reference of :data:`REFERENCES` (``"fixed"``,
        ``"centroid"``, ``"chief"``; module docstring); NaN if a ray was lost.
    lost : ndarray of int, shape (nb,)
        Lost rays per trial.
    T_fixed : ndarray, shape (nb, N)
        OPL (mm) to the fixed nominal reference spheres (what engine.evaluate returns as T).
    valid : ndarray of bool, shape (nb, N)
    model_sag_error, model_slope_error : ndarray, shape (nb,)
        Largest differences between the second-order model and the exact surface at the
        spot-checked rays (mm, rad); 0 for the exact path.
    exact : ndarray of bool, shape (nb,)
        Trials traced with the exact overlay.
    """

    pv: dict
    lost: np.ndarray
    T_fixed: np.ndarray
    valid: np.ndarray
    model_sag_error: np.ndarray
    model_slope_error: np.ndarray
    exact: np.ndarray


def _local_hits(ctx: RayContext, model: OverlayModel, A: np.ndarray):
    """Second-order surface model along every ray: hit parameter and sag gradient, (nb, N)."""
    N = ctx.N
    P = A @ model.stack                                   # (nb, 5N): one product for the block
    E0, EX, EY, HX, HY = (P[:, i * N:(i + 1) * N] for i in range(5))
    l, m = ctx.l, ctx.m
    c0 = ctx.r0 - E0
    c1 = ctx.c1 - (l * EX + m * EY)
    c2 = -(ctx.s2 + 0.5 * (l * HX + m * HY))
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(c1 * c1 - 4.0 * c2 * c0)
        delta = -2.0 * c0 / (c1 + np.copysign(root, c1))
    t = ctx.t0 + delta
    zx = ctx.sx0 + EX + delta * (ctx.hsx + HX)
    zy = ctx.sy0 + EY + delta * (ctx.hsy + HY)
    return t, zx, zy, delta


def _spot_check(ctx: RayContext, model: OverlayModel, A, t, zx, zy, delta):
    """Exact surface vs the model at the CHECK_RAYS rays per trial that moved farthest."""
    nb, N = t.shape
    K = min(CHECK_RAYS, N)
    mv = np.abs(delta) * ctx.lat
    mv = np.where(np.isfinite(mv), mv, np.inf)
    idx = np.argpartition(-mv, K - 1, axis=1)[:, :K] if K < N else np.tile(np.arange(N), (nb, 1))
    rows = np.repeat(np.arange(nb), K)
    j = idx.ravel()
    tt = t[rows, j]
    xh = ctx.xb[j] + tt * ctx.l[j]
    yh = ctx.yb[j] + tt * ctx.m[j]
    zh = ctx.zb[j] + tt * ctx.n[j]
    ov = BatchedOverlay(model.err, A, rows)
    s, sx, sy = ctx.system.surfaces[ctx.k].shape.sag_gradient(xh, yh)
    e, ex, ey = ov.sag_gradient(xh, yh)
    dz = np.abs(zh - (s + e)).reshape(nb, K)
    ds = np.maximum(np.abs(sx + ex - zx[rows, j]), np.abs(sy + ey - zy[rows, j])).reshape(nb, K)
    dz = np.where(np.isfinite(dz), dz, 0.0).max(axis=1)
    ds = np.where(np.isfinite(ds), ds, 0.0).max(axis=1)
    return dz, ds


def _after_k(ctx: RayContext, t, zx, zy, bad=None):
    """Rays leaving surface k (flattened, trial-major), traced on to the image by the tracer.
    ``t, zx, zy``: (nb, N) hit parameters and sag gradients on k (the same steps as
    :func:`surfvar.trace.propagate` at surface k)."""
    from ..trace import RayState, Status, propagate

    system = ctx.system
    k = ctx.k
    nb, N = t.shape
    M = t.size
    l0 = np.broadcast_to(ctx.l, (nb, N))
    m0 = np.broadcast_to(ctx.m, (nb, N))
    n0 = np.broadcast_to(ctx.n, (nb, N))
    with np.errstate(invalid="ignore"):
        x = (ctx.xb + t * l0).ravel()
        y = (ctx.yb + t * m0).ravel()
        z = (ctx.zb + t * n0).ravel()
        opl = (ctx.opl_b + ctx.index_in * t).ravel()
    st = RayState(x, y, z, None, None, None, opl, np.zeros(M, np.int8), np.full(M, -1, np.int32), k, ctx.index_in)
    st.fail(~np.isfinite(t.ravel()), Status.MISSED, k)
    if bad is not None:
        st.fail(bad.ravel(), Status.NOT_CONVERGED, k)
    s = system.surfaces[k]
    for ap in s.apertures:
        st.fail(~ap.passes(st.x, st.y) & np.isfinite(st.x), Status.CLIPPED, k)
    with np.errstate(invalid="ignore"):
        inv = 1.0 / np.sqrt(1.0 + zx * zx + zy * zy)
    nx, ny, nz = -zx * inv, -zy * inv, inv
    cosi = l0 * nx + m0 * ny + n0 * nz
    n_in = ctx.index_in
    if s.mirror:
        n_out = n_in
        cosi *= 2.0
        lo, mo, no = l0 - cosi * nx, m0 - cosi * ny, n0 - cosi * nz
    else:
        n_out = float(ctx.indices[k])
        if n_out != n_in:
            mu = n_in / n_out
            sgn = np.sign(cosi)
            c1 = np.abs(cosi)
            rad = 1.0 - mu * mu * (1.0 - c1 * c1)
            st.fail((rad < 0).ravel(), Status.TIR, k)
            with np.errstate(invalid="ignore"):
                g = (np.sqrt(rad) - mu * c1) * sgn
            lo, mo, no = mu * l0 + g * nx, mu * m0 + g * ny, mu * n0 + g * nz
        else:
            lo, mo, no = l0.copy(), m0.copy(), n0.copy()
    st.l, st.m, st.n = lo.ravel(), mo.ravel(), no.ravel()
    st.index = n_out
    propagate(system, st, len(system.surfaces) - 1, indices=ctx.indices)
    return st


def _sphere_opl(cx, cy, cz, r, dx, dy, dz, n_img, x, y, z, l, m, n, opl):
    """OPL (mm) of rays continued along their lines to a sphere of centre c and signed radius r
    (a plane through c normal to (dx, dy, dz) where r is infinite): the formula of
    :func:`surfvar.wavefront.opl_at_reference`, written in components (all arguments broadcast)."""
    qx, qy, qz = x - cx, y - cy, z - cz
    b = qx * l + qy * m + qz * n
    finite = np.isfinite(r)
    rr = np.where(finite, r, 0.0)
    c = qx * qx + qy * qy + qz * qz - rr * rr
    with np.errstate(invalid="ignore", divide="ignore"):
        s = -b + np.copysign(1.0, rr) * np.sqrt(b * b - c)
        if not np.all(finite):
            s_plane = -(qx * dx + qy * dy + qz * dz) / (l * dx + m * dy + n * dz)
            s = np.where(finite, s, s_plane)
    return opl + n_img * s


def _pv_and_T(ctx: RayContext, st, nb: int):
    """PV per trial and field under every reference of :data:`REFERENCES`, the OPL to the fixed
    spheres, lost rays and the valid mask (module docstring, "PV per field")."""
    from ..wavefront import opl_at_reference

    F, R = ctx.F, ctx.R
    sh = (nb, F, R)
    x, y, z = st.x.reshape(sh), st.y.reshape(sh), st.z.reshape(sh)
    l, m, n = st.l.reshape(sh), st.m.reshape(sh), st.n.reshape(sh)
    T = st.opl.reshape(sh)
    V = st.valid.reshape(sh)
    # chief: a sphere of the nominal radius centred on the trial's own chief-ray image point
    r = ctx.ref_radius[None, :, None]
    Tc = _sphere_opl(x[:, :, :1], y[:, :, :1], z[:, :, :1], r, l[:, :, :1], m[:, :, :1], n[:, :, :1], ctx.n_image,
                     x, y, z, l, m, n, T)
    # fixed: the nominal reference spheres the analysis holds fixed (engine.evaluate's T)
    Tf = opl_at_reference(ctx.ref_centre[None, :, None, :], ctx.ref_radius[None, :, None],
                          ctx.ref_direction[None, :, None, :], ctx.n_image,
                          np.stack([x, y, z], axis=-1), np.stack([l, m, n], axis=-1), T)
    # centroid: the chief-referenced OPL less its area-weighted least-squares piston and tilt
    sw = ctx.tilt_sw
    with np.errstate(invalid="ignore"):
        Y = Tc * sw
        Tt = Tc - ((Y @ ctx.tilt_q) @ ctx.tilt_q.T) / sw
    ok = V.all(axis=2)
    pv = {}
    for name, O in (("fixed", Tf), ("centroid", Tt), ("chief", Tc)):
        with np.errstate(invalid="ignore"):
            p = (O.max(axis=2) - O.min(axis=2)) / ctx.wavelength_mm
        pv[name] = np.where(ok & np.isfinite(p), p, np.nan)
    lost = (~V).reshape(nb, -1).sum(axis=1)
    return pv, lost, Tf.reshape(nb, -1), V.reshape(nb, -1)


def nominal_pv(ctx: RayContext) -> dict:
    """PV (waves) per field of the nominal system under every reference: ``{name: (F,)}``."""
    with _OneBlasThread():
        st = _after_k(ctx, ctx.t0[None, :], ctx.sx0[None, :], ctx.sy0[None, :])
        pv, *_ = _pv_and_T(ctx, st, 1)
    return {name: v[0] for name, v in pv.items()}


def _trace_exact(ctx: RayContext, model: OverlayModel, A: np.ndarray):
    from ..shapes import SumShape

    nb = A.shape[0]
    N = ctx.N
    rows = np.repeat(np.arange(nb), N)
    ov = BatchedOverlay(model.err, A, rows)
    shape = SumShape(ctx.system.surfaces[ctx.k].shape, (ov,))
    t, zx, zy, bad = _intersect_rows(shape, ov, np.tile(ctx.xb, nb), np.tile(ctx.yb, nb), np.tile(ctx.zb, nb),
                                     np.tile(ctx.l, nb), np.tile(ctx.m, nb), np.tile(ctx.n, nb),
                                     np.tile(ctx.t0, nb), rows)
    st = _after_k(ctx, t.reshape(nb, N), zx.reshape(nb, N), zy.reshape(nb, N), bad.reshape(nb, N))
    return _pv_and_T(ctx, st, nb)


def trace_trials(ctx: RayContext, model: OverlayModel, A, method: str = "local") -> BlockTrace:
    """Trace trials (coefficient rows ``A``, shape (nb, p), mm) from the rays in front of k.

    ``method="local"``: the second-order surface model along each ray with the spot check and
    exact re-trace of any trial that fails it (module docstring); ``"exact"``: the exact overlay
    for every trial (Newton iteration, :class:`BatchedOverlay`).
    """
    A = np.atleast_2d(np.asarray(A, float))
    nb = A.shape[0]
    if A.shape[1] != model.p:
        raise AnalysisError(f"trace_trials: coefficient rows have {A.shape[1]} entries, the model {model.p}")
    if method == "exact":
        pv, lost, T, V = _trace_exact(ctx, model, A)
        z = np.zeros(nb)
        return BlockTrace(pv, lost, T, V, z, z.copy(), np.ones(nb, bool))
    if method != "local":
        raise InputError(f"trace method {method!r}: choose local or exact")
    t, zx, zy, delta = _local_hits(ctx, model, A)
    dz, ds = _spot_check(ctx, model, A, t, zx, zy, delta)
    st = _after_k(ctx, t, zx, zy)
    pv, lost, T, V = _pv_and_T(ctx, st, nb)
    redo = np.flatnonzero((dz > MODEL_SAG_TOL) | (ds > MODEL_SLOPE_TOL))
    exact = np.zeros(nb, bool)
    for i in redo:
        pv_i, lost_i, T_i, V_i = _trace_exact(ctx, model, A[i:i + 1])
        for name in pv:
            pv[name][i] = pv_i[name][0]
        lost[i], V[i], T[i] = lost_i[0], V_i[0], T_i[0]
        exact[i] = True
    return BlockTrace(pv, lost, T, V, dz, ds, exact)


# ---------------------------------------------------------------------------------------------
# one BLAS thread (bit-for-bit results whatever the executor)
# ---------------------------------------------------------------------------------------------

_BLAS_CTL = None


def _blas_controls() -> list:
    """``[(get, set), ...]``: the thread-count controls of every OpenBLAS loaded in this process.

    OpenBLAS splits a matrix-vector product differently for different thread counts, which
    changes its last bits; Dask workers start with one BLAS thread, a forked pool worker with the
    parent's count. Every Monte Carlo computation therefore runs with one BLAS thread (the
    processes are the parallelism). numpy's and scipy's wheels each bundle their own OpenBLAS
    (``scipy_openblas_set_num_threads64_`` / ``scipy_openblas_set_num_threads``); a system
    OpenBLAS exports ``openblas_set_num_threads``. All found among the loaded libraries are
    controlled; with another BLAS nothing is, and bit-for-bit equality across executors then
    rests on that BLAS (the products whose last bits matter most are done in numpy, see
    :func:`_dmm`).
    """
    global _BLAS_CTL
    if _BLAS_CTL is not None:
        return _BLAS_CTL
    import ctypes
    import glob

    import scipy.linalg  # noqa: F401  (load scipy's OpenBLAS now, so that it is found too)

    paths: list[str] = []
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            paths += [ln.split()[-1] for ln in f if "openblas" in ln.lower() and "/" in ln]
    except OSError:
        pass
    for mod in (np, scipy.linalg):
        base = os.path.dirname(os.path.dirname(mod.__file__)) if mod is not np else os.path.dirname(np.__file__)
        for pat in ("../numpy.libs/*openblas*", ".dylibs/*openblas*", "../scipy.libs/*openblas*",
                    "../../scipy.libs/*openblas*"):
            paths += glob.glob(os.path.join(base, pat))
    names = [(f"{p}_get_num_threads{s}", f"{p}_set_num_threads{s}")
             for p in ("scipy_openblas", "openblas") for s in ("64_", "_64_", "")]
    found = []
    seen = set()
    for path in dict.fromkeys(os.path.realpath(p) for p in paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for gname, sname in names:
            g, st = getattr(lib, gname, None), getattr(lib, sname, None)
            if g is not None and st is not None:
                key = ctypes.cast(st, ctypes.c_void_p).value
                if key not in seen:
                    seen.add(key)
                    g.restype, g.argtypes = ctypes.c_int, []
                    st.restype, st.argtypes = None, [ctypes.c_int]
                    found.append((g, st))
                break
    _BLAS_CTL = found
    return _BLAS_CTL


class _OneBlasThread:
    """Context manager: every loaded OpenBLAS runs one thread inside it (restored on exit)."""

    def __enter__(self):
        self.saved = []
        for g, st in _blas_controls():
            n = int(g())
            if n != 1:
                st(1)
                self.saved.append((st, n))
        return self

    def __exit__(self, *exc):
        for st, n in self.saved:
            st(n)
        return False


# ---------------------------------------------------------------------------------------------
# tasks (run in this process, in pool workers or on Dask workers)
# ---------------------------------------------------------------------------------------------

_MODELS: dict = {}
_WORKER_CTX: RayContext | None = None


def _spec_key(spec: dict) -> str:
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:20]


def _model_for(ctx: RayContext, spec: dict) -> OverlayModel:
    key = (ctx.key, spec["key"])
    model = _MODELS.get(key)
    if model is None:
        if len(_MODELS) >= 8:
            _MODELS.clear()
        with _OneBlasThread():
            if spec["kind"] == "envelope":
                from .bands import Band

                b = spec["band"]
                model = envelope_model(ctx, spec["upper"], spec["lower"], Band(b["lo"], b["hi"], b["kind"]),
                                       spec["key"])
            else:
                model = traditional_model(ctx, tuple(spec["terms"]))
        _MODELS[key] = model
    return model


def _run_blocks(ctx: RayContext, spec: dict, blocks: Sequence[int], params: dict) -> list[dict]:
    with _OneBlasThread():
        return _run_blocks_1(ctx, spec, blocks, params)


def _run_blocks_1(ctx: RayContext, spec: dict, blocks: Sequence[int], params: dict) -> list[dict]:
    model = _model_for(ctx, spec)
    out = []
    for b in blocks:
        if spec["kind"] == "envelope":
            A = sample_envelope(model, params["seed"], spec["tag"], int(b), params["steps"])
        else:
            A = traditional_shapes(model, params["seed"], int(b)) * params["sigma_mm"]
        tr = trace_trials(ctx, model, A)
        out.append({
            "block": int(b), "pv": tr.pv[params["reference"]], "lost": tr.lost,
            "worst_by": {name: _worst(tr.pv[name]) for name in REFERENCES},
            "sag_rms_um": np.sqrt(np.maximum(_quad(A, model.Q), 0.0)) * 1e3,
            "slope_urad": _slope(model.G, A) * 1e6,
            "model_sag_error": tr.model_sag_error, "model_slope_error": tr.model_slope_error,
            "exact": tr.exact,
        })
    return out


def _pool_init(ctx: RayContext) -> None:
    import signal

    global _WORKER_CTX
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent handles Ctrl-C and ends the workers
    _WORKER_CTX = ctx


def _pool_task(spec: dict, blocks: Sequence[int], params: dict) -> list[dict]:
    return _run_blocks(_WORKER_CTX, spec, blocks, params)


def _dask_task(ctx: RayContext, spec: dict, blocks: Sequence[int], params: dict) -> list[dict]:
    return _run_blocks(ctx, spec, blocks, params)


class _Runner:
    """Runs lists of blocks: in this process, on a local process pool, or on Dask."""

    def __init__(self, ctx: RayContext, jobs: int | None = None, scheduler: str | None = None):
        self.ctx = ctx
        self.jobs = max(1, int(jobs if jobs is not None else (os.cpu_count() or 1)))
        self.scheduler = scheduler
        self.pool = None
        self.client = None
        self.cluster = None
        self.ctx_future = None
        if scheduler:
            self._start_dask(scheduler)
            self.kind = "dask"
        elif self.jobs > 1:
            self.kind = "processes"
        else:
            self.kind = "serial"

    def describe(self) -> str:
        if self.kind == "dask":
            return f"dask ({'LocalCluster' if self.scheduler == 'local' else self.scheduler}, {self.workers} workers)"
        if self.kind == "processes":
            return f"{self.jobs} local processes"
        return "this process"

    @property
    def workers(self) -> int:
        if self.kind == "dask":
            try:
                return max(1, len(self.client.scheduler_info().get("workers", {})))
            except Exception:  # pragma: no cover - informational only
                return self.jobs
        return self.jobs if self.kind == "processes" else 1

    def _start_dask(self, scheduler: str) -> None:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise InputError("--scheduler needs Dask: install the optional extra with "
                             "`pip install surfvar[distributed]` (or `pip install \"dask[distributed]\"`)") from None
        if scheduler == "local":
            try:
                self.cluster = LocalCluster(n_workers=self.jobs, threads_per_worker=1, processes=True,
                                            dashboard_address=None)
            except RuntimeError as exc:
                raise InputError(f"could not start a Dask LocalCluster ({exc}); Dask starts its workers by "
                                 "spawning, so a script must call montecarlo under `if __name__ == '__main__':`") from None
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(scheduler, timeout=30)
            except (OSError, TimeoutError) as exc:
                raise InputError(f"cannot reach the Dask scheduler at {scheduler!r}: {exc}") from None
        self.ctx_future = self.client.scatter(self.ctx, broadcast=True)

    def _ensure_pool(self):
        if self.pool is None:
            import multiprocessing
            import sys
            from concurrent.futures import ProcessPoolExecutor

            # Linux: fork (fast, and works from a script without a __main__ guard, which the spawn
            # and forkserver methods would re-import); elsewhere the platform's default (spawn)
            method = "fork" if sys.platform.startswith("linux") else None
            saved = {v: os.environ.get(v) for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
            for v in saved:      # spawned workers: one BLAS thread each (the workers are the parallelism)
                os.environ[v] = "1"
            try:
                self.pool = ProcessPoolExecutor(max_workers=self.jobs, mp_context=multiprocessing.get_context(method),
                                                initializer=_pool_init, initargs=(self.ctx,))
                list(self.pool.map(_noop, range(self.jobs)))   # start the workers now
            finally:
                for v, old in saved.items():
                    if old is None:
                        os.environ.pop(v, None)
                    else:
                        os.environ[v] = old
        return self.pool

    def _chunks(self, blocks: list[int]) -> list[list[int]]:
        n = len(blocks)
        if self.kind == "serial":
            size = 1
        else:
            size = max(1, min(4, n // (self.workers * 6)))
        return [blocks[i:i + size] for i in range(0, n, size)]

    def run(self, spec: dict, blocks: Sequence[int], params: dict, on_result: Callable[[dict], None]) -> None:
        """Compute ``blocks``; ``on_result`` is called with each finished block's result (in the
        calling thread). On Ctrl-C the pending work is cancelled and KeyboardInterrupt re-raised
        after every finished result was delivered."""
        blocks = [int(b) for b in blocks]
        if not blocks:
            return
        chunks = self._chunks(blocks)
        if self.kind == "serial":
            for ch in chunks:
                for r in _run_blocks(self.ctx, spec, ch, params):
                    on_result(r)
            return
        if self.kind == "processes":
            from concurrent.futures import FIRST_COMPLETED, wait

            pool = self._ensure_pool()
            futs = {pool.submit(_pool_task, spec, ch, params) for ch in chunks}
            try:
                while futs:
                    done, futs = wait(futs, return_when=FIRST_COMPLETED)
                    for f in done:
                        for r in f.result():
                            on_result(r)
            except KeyboardInterrupt:
                self._harvest(futs, on_result)
                self._kill_pool()
                raise
            return
        from dask.distributed import as_completed

        futs = [self.client.submit(_dask_task, self.ctx_future, spec, ch, params, pure=False) for ch in chunks]
        delivered = set()
        try:
            for f in as_completed(futs):
                res = f.result()
                delivered.add(f.key)
                for r in res:
                    on_result(r)
        except KeyboardInterrupt:
            for f in futs:
                if f.key not in delivered and f.status == "finished":
                    delivered.add(f.key)
                    for r in f.result():
                        on_result(r)
            self.client.cancel([f for f in futs if f.key not in delivered])
            raise

    @staticmethod
    def _harvest(futs, on_result) -> None:
        for f in list(futs):
            if f.done() and not f.cancelled() and f.exception() is None:
                for r in f.result():
                    on_result(r)
            else:
                f.cancel()

    def _kill_pool(self) -> None:
        pool, self.pool = self.pool, None
        if pool is None:
            return
        procs = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:          # the workers this runner started, by their handles
            if p.is_alive():
                p.terminate()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None
        if self.client is not None:
            try:
                self.client.close()
            finally:
                self.client = None
        if self.cluster is not None:
            try:
                self.cluster.close()
            finally:
                self.cluster = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _noop(_):
    return None


# ---------------------------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------------------------

def wilson_interval(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval for a binomial share ``k / n`` at ``confidence`` (two-sided)."""
    from scipy.stats import norm

    if n <= 0:
        return (math.nan, math.nan)
    z = float(norm.ppf(0.5 + confidence / 2))
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # exact at the ends (rounding would put k = n just below 1)
    return (0.0 if k == 0 else max(0.0, min(p, centre - half)), 1.0 if k == n else min(1.0, max(p, centre + half)))


def quantile_ranks(n: int, q: float, confidence: float = CONFIDENCE) -> tuple[int, int, float]:
    """1-based ranks (i, j) with ``P(x_(i) <= ξ_q <= x_(j)) >= confidence`` for the q-quantile
    ξ_q of a continuous distribution from n samples, and the exact coverage
    ``P(i <= Binom(n, q) < j)``."""
    from scipy.stats import binom

    a = (1 - confidence) / 2
    i = int(binom.ppf(a, n, q))
    j = int(binom.ppf(1 - a, n, q)) + 1
    i = max(i, 1)
    j = min(j, n)
    cov = float(binom.cdf(j - 1, n, q) - binom.cdf(i - 1, n, q))
    return i, j, cov


def _quantiles(v: np.ndarray) -> dict:
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {}
    qs = (0.0, 0.05, 0.25, 0.5, 0.75, 0.9, 0.95, 1.0)
    names = ("min", "p05", "p25", "median", "p75", "p90", "p95", "max")
    vals = np.quantile(v, qs)
    d = {n: float(x) for n, x in zip(names, vals)}
    d["mean"] = float(v.mean())
    return d


def _worst(PV: np.ndarray) -> np.ndarray:
    """Worst-field PV per trial (rows of ``PV``); NaN where any field is NaN (a lost ray)."""
    return np.where(np.all(np.isfinite(PV), axis=-1), np.max(np.where(np.isfinite(PV), PV, -np.inf), axis=-1), np.nan)


def _sorted_worst(worst: np.ndarray) -> np.ndarray:
    return np.sort(np.where(np.isfinite(worst), worst, np.inf))


# ---------------------------------------------------------------------------------------------
# the run directory
# ---------------------------------------------------------------------------------------------

def load_run(run_dir) -> tuple[dict, object]:
    """``(summary, system)`` of a run directory; the system is loaded from ``inputs.source``
    and must hash to ``inputs.system_sha256``."""
    import yaml

    from .. import load
    from .tolerance import _system_hash

    run = Path(run_dir)
    sp = run / "summary.yaml"
    if not sp.is_file():
        raise InputError(f"{run}: no summary.yaml (not a surfvar analysis run directory)")
    try:
        summary = yaml.safe_load(sp.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise InputError(f"{sp}: not readable YAML ({exc})") from None
    if not isinstance(summary, dict) or summary.get("kind") != "tolerance-bands" or "inputs" not in summary:
        raise InputError(f"{sp}: not a tolerance-band run (kind {summary.get('kind') if isinstance(summary, dict) else None!r})")
    inputs = summary["inputs"]
    source = str(inputs.get("source") or "")
    if not source:
        raise InputError(f"{sp}: inputs.source is empty, so the system cannot be reloaded; re-run "
                         "`surfvar analyze` (it records the source path or sample name)")
    candidates = [source]
    if not Path(source).is_absolute():
        candidates += [str(run / source), str(run.parent / source)]
    system = None
    errors = []
    for c in candidates:
        try:
            system = load(c)
            break
        except InputError as exc:
            errors.append(str(exc))
    if system is None:
        raise InputError(f"{sp}: cannot load the analyzed system from inputs.source {source!r}: {errors[0]}")
    h = _system_hash(system)
    if h != inputs.get("system_sha256"):
        raise InputError(f"{sp}: the system at {source!r} has changed since the analysis (sha256 {h[:12]}… "
                         f"!= recorded {str(inputs.get('system_sha256'))[:12]}…); re-run the analysis")
    return summary, system


def _band_entries(run: Path, summary: dict, selection: Sequence[str] | None) -> list[dict]:
    import yaml

    from .bands import Band, parse_band

    kind = summary["inputs"].get("band_kind", "slope")
    entries = []
    for bd in summary.get("bands", []):
        b = Band(float(bd["band"]["lo"]), float(bd["band"]["hi"]), bd["band"]["kind"])
        entries.append((b, bd))
    if selection:
        want = []
        for text in selection:
            b = parse_band(text, kind)
            hit = [e for e in entries if e[0].key == b.key]
            if not hit:
                avail = ", ".join(f"{e[0].lo:g}:{e[0].hi:g}" for e in entries) or "none"
                raise InputError(f"{run}: band {text!r} ({kind}) is not in the run; bands analyzed: {avail}")
            want.append(hit[0])
        entries = want
    if not entries:
        raise InputError(f"{run}: summary.yaml lists no bands")
    out = []
    for b, bd in entries:
        p = run / "bands" / f"{b.key}.yaml"
        if not p.is_file():
            raise InputError(f"{run}: band {b.label} has no {p.relative_to(run)} (the band's surfaces)")
        d = yaml.safe_load(p.read_text(encoding="utf-8"))
        es = d.get("error_surface") if isinstance(d, dict) else None
        if not isinstance(es, dict) or "upper" not in es or "lower" not in es:
            raise InputError(f"{p}: no error_surface with upper and lower")
        out.append({"band": b, "summary": bd, "upper": es["upper"], "lower": es["lower"]})
    return out


def _csv_text(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    for r in rows:
        buf.write(",".join(repr(float(v)) if isinstance(v, (float, np.floating)) else str(int(v)) for v in r) + "\n")
    return buf.getvalue()


def _trial_header(F: int) -> list[str]:
    return (["trial", "worst_pv_waves"] + [f"pv_f{i}" for i in range(F)]
            + ["sag_rms_um", "slope_urad", "lost_rays", "exact_retrace"] + [f"worst_pv_{r}" for r in REFERENCES])


def _trial_rows(trials: dict, F: int, n: int) -> list[list]:
    rows = []
    for t in sorted(tr for tr in trials if tr < n):
        r = trials[t]
        pv = r["pv"]
        worst = float(np.max(pv)) if np.all(np.isfinite(pv)) else math.nan
        rows.append([t, worst, *[float(v) for v in pv], float(r["sag_rms_um"]), float(r["slope_urad"]),
                     int(r["lost"]), int(r["exact"]), *[float(r["worst_by"][name]) for name in REFERENCES]])
    return rows


def _read_trials(path: Path, F: int) -> dict:
    """Trials of a CSV written by this module: {trial: {pv, sag_rms_um, slope_urad, lost, exact, worst_by}}."""
    out = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError:
        return out
    if not lines or lines[0].split(",") != _trial_header(F):
        return out
    for line in lines[1:]:
        try:
            r = _read_trials_line(line.split(","), F)
        except ValueError:
            continue
        if r is not None:
            out[r[0]] = r[1]
    return out


# ---------------------------------------------------------------------------------------------
# the experiments
# ---------------------------------------------------------------------------------------------

@dataclass
class MonteCarloResult:
    """What :func:`montecarlo` returns: the montecarlo.yaml content and the per-trial arrays."""

    summary: dict
    worst_pv: dict = field(default_factory=dict)      # band key (or "traditional") -> (n,) waves
    pv: dict = field(default_factory=dict)            # band key -> (n, F) waves
    run_dir: Path | None = None


def _progress(progress, label: str, done: int, total: int) -> None:
    if progress is not None:
        progress(label, done, total)


def _resumable(data_path: Path | None, state_path: Path | None, chash: str) -> bool:
    """Whether an earlier run left ``data_path`` with a state file recording the same inputs."""
    import yaml

    if data_path is None or state_path is None or not data_path.is_file() or not state_path.is_file():
        return False
    try:
        st = yaml.safe_load(state_path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(st, dict) and st.get("config_hash") == chash


def _envelope_band(runner: _Runner, ctx: RayContext, entry: dict, trials: int, seed: int, steps: int,
                   threshold: float, run: Path | None, resume: bool, progress, config_base: dict) -> tuple[dict, dict]:
    import yaml

    from ..native import atomic_write_text

    b = entry["band"]
    tag = zlib.crc32(b.key.encode()) & 0x7FFFFFFF
    surfaces = hashlib.sha256(json.dumps([entry["upper"], entry["lower"]], sort_keys=True).encode()).hexdigest()
    # the model cache of every process is keyed by this: the band AND its surfaces (a re-analysis
    # of the same band in a long-lived process must not find the old model)
    spec = {"kind": "envelope", "key": f"{b.key}@{surfaces[:16]}", "band": b.to_dict(), "upper": entry["upper"],
            "lower": entry["lower"], "tag": tag}
    config = dict(config_base, band=b.key, tag=tag, steps=steps, surfaces=surfaces)
    chash = _spec_key(config)
    csv_path = run / "montecarlo" / f"{b.key}_trials.csv" if run is not None else None
    state_path = run / "montecarlo" / f"{b.key}_state.yaml" if run is not None else None
    done: dict = {}
    if resume and _resumable(csv_path, state_path, chash):
        done = _read_trials(csv_path, ctx.F)
    n_blocks = -(-trials // BLOCK)
    todo = [bl for bl in range(n_blocks)
            if any(t not in done for t in range(bl * BLOCK, min((bl + 1) * BLOCK, trials)))]
    model = _model_for(ctx, spec)
    stats = {"model_sag_error": 0.0, "model_slope_error": 0.0, "exact": 0}
    t_start = time.perf_counter()
    label = f"band {b.lo:g}:{b.hi:g}"

    def on_result(r):
        for i in range(BLOCK):
            t = r["block"] * BLOCK + i
            done[t] = {"pv": r["pv"][i], "sag_rms_um": r["sag_rms_um"][i], "slope_urad": r["slope_urad"][i],
                       "lost": r["lost"][i], "exact": bool(r["exact"][i]),
                       "worst_by": {name: r["worst_by"][name][i] for name in REFERENCES}}
        stats["model_sag_error"] = max(stats["model_sag_error"], float(np.max(r["model_sag_error"])))
        stats["model_slope_error"] = max(stats["model_slope_error"], float(np.max(r["model_slope_error"])))
        _progress(progress, label, sum(1 for t in done if t < trials), trials)

    _progress(progress, label, sum(1 for t in done if t < trials), trials)

    def save(complete: bool):
        if csv_path is None:
            return
        atomic_write_text(csv_path, _csv_text(_trial_header(ctx.F), _trial_rows(done, ctx.F, trials if complete else 1 << 62)))
        atomic_write_text(state_path, yaml.safe_dump({"config_hash": chash, "config": config,
                                                      "trials_written": sum(1 for t in done),
                                                      "complete": complete}, sort_keys=False))

    try:
        runner.run(spec, todo, {"seed": seed, "steps": steps, "reference": config_base["reference"]}, on_result)
    except KeyboardInterrupt:
        save(False)
        raise MonteCarloInterrupted(f"{label}: {sum(1 for t in done if t < trials)} of {trials} trials finished "
                                    "and written; continue with --resume") from None
    seconds = time.perf_counter() - t_start
    save(True)
    PV = np.stack([done[t]["pv"] for t in range(trials)])
    worst = _worst(PV)
    sag = np.array([done[t]["sag_rms_um"] for t in range(trials)])
    slope = np.array([done[t]["slope_urad"] for t in range(trials)])
    lost = np.array([done[t]["lost"] for t in range(trials)])
    stats["exact"] = int(sum(bool(done[t]["exact"]) for t in range(trials)))
    k_w = int(np.sum(np.isfinite(worst) & (worst <= threshold)))
    k_p = int(np.sum(np.isfinite(PV) & (PV <= threshold)))
    n_p = PV.size
    env = model.envelope
    # trials that differ (PV to 1e-9 λ, sag RMS to 1e-9 µm): 1 or 2 means the feasible set is
    # (numerically) only the band's own upper/lower surfaces
    distinct = int(np.unique(np.round(np.column_stack([np.nan_to_num(PV, nan=-1.0), sag]), 9), axis=0).shape[0])
    bsum = entry["summary"]
    d = {
        "band": b.to_dict(), "key": b.key, "trials": trials, "seed": seed, "stream_tag": tag,
        "threshold_waves": threshold,
        "yield_trials": k_w / trials, "yield_trials_interval": list(wilson_interval(k_w, trials)),
        "yield_pairs": k_p / n_p, "yield_pairs_interval": list(wilson_interval(k_p, n_p)),
        "passing_trials": k_w, "passing_pairs": k_p, "pairs": n_p,
        "reference": config_base["reference"],
        "worst_pv_waves": _quantiles(worst), "pair_pv_waves": _quantiles(PV.ravel()),
        "by_reference": _by_reference({name: np.array([done[t]["worst_by"][name] for t in range(trials)])
                                       for name in REFERENCES}, threshold),
        "trials_with_lost_rays": int(np.sum(lost > 0)),
        "distinct_trials": distinct,
        "sag_rms_um": _quantiles(sag), "slope_urad": _quantiles(slope),
        "variation_rms_um": float(bsum.get("stats", {}).get("variation_rms_um", math.nan)),
        # the analysis' first-order worst case for a surface inside the envelope (absent in runs
        # written before it was reported)
        "envelope_worst_pv_waves": bsum.get("stats", {}).get("envelope_worst_pv_waves"),
        "sampler": {
            "method": SAMPLER_VERSION, "walk_steps": steps, "block_trials": BLOCK,
            "slope_band_urad": [env["band_slope_rad"][0] * 1e6, env["band_slope_rad"][1] * 1e6],
            "slope_band_used_urad": [env["s_lo"] * 1e6, env["s_hi"] * 1e6], "slope_band_widened": env["widened"],
            "slope_upper_urad": env["slope_upper_rad"] * 1e6, "slope_lower_urad": env["slope_lower_rad"] * 1e6,
            "envelope_half_width_um": env["half_width_um"], "envelope_crossing_share": env["crossing_share"],
            "footprint_points": int(ctx.N),
        },
        "trace": {"fields": ctx.F, "rays_per_field": ctx.R, "model_max_sag_error_mm": stats["model_sag_error"],
                  "model_max_slope_error_rad": stats["model_slope_error"], "exact_retraces": stats["exact"],
                  "computed_trials": len(todo) * BLOCK, "seconds": seconds,
                  "trials_per_second": (len(todo) * BLOCK / seconds) if seconds > 0 and todo else None},
        "csv": str(csv_path.relative_to(run)) if csv_path is not None else None,
        "status": "complete",
    }
    return d, {"worst": worst, "pv": PV}


def _by_reference(worst_by: dict, threshold: float) -> dict:
    """Trial yield and worst-field PV quantiles under every PV reference."""
    out = {}
    for name, w in worst_by.items():
        k = int(np.sum(np.isfinite(w) & (w <= threshold)))
        out[name] = {"yield_trials": k / w.size, "yield_trials_interval": list(wilson_interval(k, w.size)),
                     "worst_pv_waves": _quantiles(w)}
    return out


def _bracket_root(g, a: float, ga: float, b: float, gb: float, rtol: float, maxiter: int = 60):
    """Shrink a bracket ``g(a) <= 0 < g(b)`` (a < b) to ``b - a <= rtol * b`` by the Illinois
    variant of regula falsi (bisection-safe: every new point lies inside the bracket, at least
    2 % of its width from either end). Returns the final ``(a, b)``."""
    side = 0
    for _ in range(maxiter):
        w = b - a
        if w <= rtol * b:
            break
        c = (a * gb - b * ga) / (gb - ga) if gb != ga else 0.5 * (a + b)
        if not math.isfinite(c):
            c = 0.5 * (a + b)
        c = min(max(c, a + 0.02 * w), b - 0.02 * w)
        gc = g(c)
        if gc <= 0:
            a, ga = c, gc
            if side == -1:
                gb *= 0.5
            side = -1
        else:
            b, gb = c, gc
            if side == +1:
                ga *= 0.5
            side = +1
    return a, b


def _traditional(runner: _Runner, ctx: RayContext, n: int, seed: int, threshold: float, run: Path | None,
                 resume: bool, progress, config_base: dict, nominal_worst: float,
                 terms=TRADITIONAL_TERMS) -> tuple[dict, dict]:
    import yaml

    from ..native import atomic_write_text

    spec = {"kind": "traditional", "key": f"traditional_Z{terms[0]}-Z{terms[1]}", "terms": list(terms)}
    config = dict(config_base, traditional_terms=list(terms), tag=TRAD_TAG, trials=n)
    chash = _spec_key(config)
    mc_dir = run / "montecarlo" if run is not None else None
    cache_path = mc_dir / "traditional_evaluations.csv" if run is not None else None
    state_path = mc_dir / "traditional_state.yaml" if run is not None else None
    F = ctx.F
    # σ (mm) -> {"pv": (n, F), "sag", "slope", "lost", "exact"}; the cache file keeps all of it
    evals: dict[float, dict] = {}
    if resume and _resumable(cache_path, state_path, chash):
        rows: dict[float, dict] = {}
        for line in cache_path.read_text(encoding="utf-8").splitlines()[1:]:
            parts = line.split(",")
            try:
                sig = float(parts[0])
                r = _read_trials_line(parts[1:], F)
            except (ValueError, IndexError):
                continue
            if r is not None:
                rows.setdefault(sig, {})[r[0]] = r[1]
        for sig, tr in rows.items():
            if all(t in tr for t in range(n)):
                evals[sig] = _stack_trials(tr, n)
    n_blocks = -(-n // BLOCK)
    t_start = time.perf_counter()
    counter = {"computed": 0}

    def save_cache():
        if cache_path is None:
            return
        rows = [[sig, *row] for sig in sorted(evals) for row in _trial_rows(_unstack_trials(evals[sig], n), F, n)]
        atomic_write_text(cache_path, _csv_text(["sigma_mm", *_trial_header(F)], rows))
        atomic_write_text(state_path, yaml.safe_dump({"config_hash": chash, "config": config,
                                                      "evaluations": len(evals)}, sort_keys=False))

    def evaluate(sig: float) -> dict:
        sig = float(sig)
        if sig in evals:
            return evals[sig]
        got: dict = {}
        label = "traditional σ search"

        def on_result(r):
            got[r["block"]] = r
            _progress(progress, label, min(n, len(got) * BLOCK), n)

        _progress(progress, label, 0, n)
        try:
            runner.run(spec, list(range(n_blocks)), {"seed": seed, "sigma_mm": sig, "reference": config_base["reference"]},
                       on_result)
        except KeyboardInterrupt:
            save_cache()
            raise MonteCarloInterrupted(f"traditional tolerance: {len(evals)} σ evaluations finished and written; "
                                        "continue with --resume") from None
        cat = lambda name: np.concatenate([got[bl][name] for bl in range(n_blocks)])[:n]  # noqa: E731
        evals[sig] = {"pv": cat("pv"), "sag": cat("sag_rms_um"), "slope": cat("slope_urad"), "lost": cat("lost"),
                      "exact": cat("exact"),
                      "worst_by": {name: np.concatenate([got[bl]["worst_by"][name] for bl in range(n_blocks)])[:n]
                                   for name in REFERENCES}}
        counter["computed"] += 1
        save_cache()
        return evals[sig]

    def worst_of(e: dict) -> np.ndarray:
        return _worst(e["pv"])


    def order_stat(sig: float, rank: int) -> float:
        if sig == 0.0:
            return nominal_worst           # every trial is the nominal system
        return float(_sorted_worst(worst_of(evaluate(sig)))[rank - 1])

    # a first guess from the mean Fermat factor: wavefront RMS ≈ |g| σ / λ, PV ≈ 5 RMS
    gbar = float(np.mean(np.abs(ctx.fermat_factor)))
    margin = max(threshold - nominal_worst, 0.1 * threshold)
    guess = max(margin * ctx.wavelength_mm / (5.0 * max(gbar, 1e-3)), 1e-9)

    def bracket(rank: int) -> tuple[float, float]:
        """Final bracket (a, b) (mm): at a, ``rank`` trials pass (g <= 0); at b fewer (g > 0)."""
        g = lambda s: order_stat(s, rank) - threshold  # noqa: E731
        if g(0.0) > 0:
            return 0.0, 0.0
        known = sorted(evals)
        a = max([s for s in known if g(s) <= 0], default=0.0)
        above = [s for s in known if s > a and g(s) > 0]
        if above:
            b = min(above)
        else:
            b = 2.0 * a if a > 0 else guess
            for _ in range(60):
                if g(b) > 0:
                    break
                a, b = b, 2.0 * b
            else:
                raise AnalysisError("traditional tolerance: no σ up to "
                                    f"{b * 1e3:.3g} µm makes the PV of enough trials exceed the threshold")
        return _bracket_root(g, a, g(a), b, g(b), SIGMA_RTOL)

    k90 = int(math.ceil(0.9 * n - 1e-9))
    a90, b90 = bracket(k90)
    i, j, cov = quantile_ranks(n, 0.1)
    # σ*_(r), the r-th smallest critical σ, is where PV_(n - r + 1) reaches W_exp
    ci_lo = bracket(n - i + 1)[0]
    ci_hi = bracket(n - j + 1)[1]
    sigma90 = a90
    final = evals[sigma90] if sigma90 > 0 else evaluate(0.0)
    fworst = worst_of(final)
    k_pass = int(np.sum(np.isfinite(fworst) & (fworst <= threshold)))
    seconds = time.perf_counter() - t_start
    if run is not None:
        atomic_write_text(mc_dir / "traditional_trials.csv",
                          _csv_text(_trial_header(F), _trial_rows(_unstack_trials(final, n), F, n)))
    evaluations = []
    for sig in sorted(evals):
        w = worst_of(evals[sig])
        kk = int(np.sum(np.isfinite(w) & (w <= threshold)))
        evaluations.append({"sigma_um": sig * 1e3, "pass_share": kk / n, "pass_interval": list(wilson_interval(kk, n)),
                            "pv90_waves": float(_sorted_worst(w)[k90 - 1])})
    wb = worst_of(evals[b90]) if b90 in evals else None
    kb = int(np.sum(np.isfinite(wb) & (wb <= threshold))) if wb is not None else None
    d = {
        "terms": f"Noll (standard, RMS-normalized) Z{terms[0]}..Z{terms[1]}",
        "noll_first": int(terms[0]), "noll_last": int(terms[1]),
        "footprint": ctx.footprint.to_dict(), "rms_over": "footprint grid (area RMS, as the band variation RMS)",
        "trials": n, "seed": seed, "stream_tag": TRAD_TAG, "threshold_waves": threshold,
        "sigma_90_um": sigma90 * 1e3,
        "sigma_90_bracket_um": [a90 * 1e3, b90 * 1e3],
        "pass_share_at_sigma_90": k_pass / n, "pass_share_interval": list(wilson_interval(k_pass, n)),
        "pass_share_above_bracket": (kb / n) if kb is not None else None,
        "sigma_90_interval_um": [ci_lo * 1e3, ci_hi * 1e3],
        "sigma_90_interval_ranks": [i, j], "sigma_90_interval_coverage": cov,
        "root_rtol": SIGMA_RTOL,
        "method": "bracketed root (Illinois regula falsi, bisection-safe) of the ceil(0.9 n)-th smallest worst-field "
                  "PV = W_exp over common random shapes; sigma_90 is the bracket's passing end",
        "reference": config_base["reference"],
        "worst_pv_waves_at_sigma_90": _quantiles(fworst),
        "by_reference_at_sigma_90": _by_reference(final["worst_by"], threshold),
        "evaluations": evaluations, "computed_evaluations": counter["computed"], "seconds": seconds,
        "csv": "montecarlo/traditional_trials.csv" if run is not None else None,
    }
    return d, {"worst": fworst, "pv": final["pv"]}


def _read_trials_line(parts: list[str], F: int):
    """(trial, record) from the fields of a trial CSV row (without any leading column)."""
    nr = len(REFERENCES)
    if len(parts) != F + 6 + nr:
        return None
    t = int(parts[0])
    pv = np.array([float(v) for v in parts[2:2 + F]])
    return t, {"pv": pv, "sag_rms_um": float(parts[2 + F]), "slope_urad": float(parts[3 + F]),
               "lost": int(parts[4 + F]), "exact": bool(int(parts[5 + F])),
               "worst_by": {name: float(v) for name, v in zip(REFERENCES, parts[6 + F:])}}


def _stack_trials(tr: dict, n: int) -> dict:
    return {"pv": np.stack([tr[t]["pv"] for t in range(n)]), "sag": np.array([tr[t]["sag_rms_um"] for t in range(n)]),
            "slope": np.array([tr[t]["slope_urad"] for t in range(n)]), "lost": np.array([tr[t]["lost"] for t in range(n)]),
            "exact": np.array([tr[t]["exact"] for t in range(n)]),
            "worst_by": {name: np.array([tr[t]["worst_by"][name] for t in range(n)]) for name in REFERENCES}}


def _unstack_trials(e: dict, n: int) -> dict:
    """The inverse of :func:`_stack_trials` (per-trial records for the CSV writers)."""
    return {t: {"pv": e["pv"][t], "sag_rms_um": e["sag"][t], "slope_urad": e["slope"][t], "lost": e["lost"][t],
                "exact": bool(e["exact"][t]), "worst_by": {name: e["worst_by"][name][t] for name in REFERENCES}}
            for t in range(n)}


def montecarlo(run_dir, bands: Sequence[str] | None = None, trials: int = 2000, seed: int = 0,
               jobs: int | None = None, scheduler: str | None = None, traditional: bool = False,
               traditional_trials: int | None = None, threshold: float | None = None, resume: bool = False,
               walk_steps: int = WALK_STEPS, reference: str = REFERENCES[0], figures: bool = True,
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
        The PV that decides pass/fail (module docstring, "PV per field"). ``"fixed"`` (default)
        is the PV the analysis constrained; the yields under all three are reported anyway.
    figures : bool
        Write figures with surfvar.plots (if it provides pv_histograms / pv_compare).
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

    from .. import __version__
    from ..native import atomic_write_text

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
    summary, system = load_run(run)
    inputs = summary["inputs"]
    W = float(inputs["threshold_waves"]) if threshold is None else float(threshold)
    if not (W > 0 and math.isfinite(W)):
        raise InputError(f"threshold must be a positive number of waves, got {threshold}")
    entries = _band_entries(run, summary, bands)
    ctx = build_context(system, int(inputs["surface"]), inputs["fields"], inputs["pupil"],
                        float(inputs["wavelength_um"]))
    n_trad = int(traditional_trials) if traditional_trials is not None else min(trials, 500)
    if traditional and n_trad < 20:
        raise InputError(f"the traditional tolerance needs at least 20 trials per σ, got {n_trad}")
    config_base = {"system_sha256": inputs["system_sha256"], "surface": ctx.k, "fields": inputs["fields"],
                   "pupil": inputs["pupil"], "wavelength_um": float(inputs["wavelength_um"]), "seed": int(seed),
                   "block": BLOCK, "sampler": SAMPLER_VERSION, "ctx": ctx.key, "reference": reference}
    nom = nominal_pv(ctx)
    mc_path = run / "montecarlo.yaml"
    previous = _previous_doc(mc_path, inputs["system_sha256"], ctx.k)
    doc = {
        "kind": "monte-carlo", "surfvar_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "system": inputs.get("system"), "system_sha256": inputs["system_sha256"], "surface": ctx.k,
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
            bd["variation_rms_over_sigma_90"] = bd["variation_rms_um"] / s90 if s90 > 0 else None

    with _Runner(ctx, jobs, scheduler) as runner:
        doc["settings"]["jobs"] = runner.workers
        doc["settings"]["executor"] = runner.describe()
        for entry in entries:
            bd, arr = _envelope_band(runner, ctx, entry, trials, int(seed), int(walk_steps), W, run, resume,
                                     progress, config_base)
            bd["computed"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
            doc["bands"].append(bd)
            result.worst_pv[bd["key"]] = arr["worst"]
            result.pv[bd["key"]] = arr["pv"]
            atomic_write_text(mc_path, yaml.safe_dump(merged(), sort_keys=False))
        if traditional:
            td, arr = _traditional(runner, ctx, n_trad, int(seed), W, run, resume, progress, config_base,
                                     float(np.max(nom[reference])))
            doc["traditional"] = td
            result.worst_pv["traditional"] = arr["worst"]
            result.pv["traditional"] = arr["pv"]
            annotate(doc["bands"], td)
        elif "traditional" in previous and previous["traditional"].get("threshold_waves") == W \
                and previous["traditional"].get("reference", "chief") == reference:
            annotate(doc["bands"], previous["traditional"])
    doc["seconds"] = time.perf_counter() - t_all
    if figures:
        doc["figures"] = _figures(run, merged(), W)
    result.summary = merged()
    atomic_write_text(mc_path, yaml.safe_dump(result.summary, sort_keys=False))
    return result


def _previous_doc(path: Path, system_sha256: str, k: int) -> dict:
    """An existing montecarlo.yaml of the same system and surface, else {}."""
    import yaml

    if not path.is_file():
        return {}
    try:
        d = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError):
        return {}
    if not isinstance(d, dict) or d.get("kind") != "monte-carlo" or d.get("system_sha256") != system_sha256 \
            or d.get("surface") != k:
        return {}
    d["bands"] = [bd for bd in d.get("bands", []) if isinstance(bd, dict) and "key" in bd]
    return d


def _figures(run: Path, doc: dict, threshold: float) -> list[str]:
    try:
        from .. import plots
    except ImportError:
        return []
    out = []
    fig_dir = run / "figures"
    mc = run / "montecarlo"
    trad = mc / "traditional_trials.csv"
    name = doc.get("system") or "system"
    if hasattr(plots, "pv_histograms"):
        for bd in doc["bands"]:
            csv = mc / f"{bd['key']}_trials.csv"
            b = bd["band"]
            out.append(str(plots.pv_histograms(csv, fig_dir / f"{csv.stem}.png", threshold,
                                               f"{name} surface {doc['surface']}: envelope Monte Carlo, band "
                                               f"{b['lo']:g}:{b['hi']:g} {b['unit'].replace('urad', 'µrad')} (PV to the "
                                               f"{bd.get('reference', 'chief')} reference)")))
        if trad.is_file() and "traditional" in doc:
            out.append(str(plots.pv_histograms(trad, fig_dir / f"{trad.stem}.png", threshold,
                                               f"{name} surface {doc['surface']}: traditional irregularity at "
                                               f"σ_90 = {doc['traditional']['sigma_90_um']:.4g} µm RMS (PV to the "
                                               f"{doc['traditional'].get('reference', 'chief')} reference)")))
    if hasattr(plots, "pv_compare") and trad.is_file() and "traditional" in doc:
        for bd in doc["bands"]:
            csv = mc / f"{bd['key']}_trials.csv"
            out.append(str(plots.pv_compare(csv, trad, fig_dir / f"{bd['key']}_vs_traditional.png", threshold)))
    return [str(Path(p).relative_to(run)) if Path(p).is_relative_to(run) else p for p in out]
