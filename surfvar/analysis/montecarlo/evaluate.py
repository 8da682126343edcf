"""Evaluating errors of a band's class: given coefficient vectors, whether each lies inside the
band's envelope and its PV per field on the class's reference, traced with real rays by the block
tracer (docs/montecarlo.md, "Evaluating a list of errors").

This is the interface between drawing coefficients and judging them: the band sampler draws
(:func:`.band.sample_band`) and calls :func:`evaluate_errors` on every block; ``--sampler worst``
calls it on the analysis's stored worst errors; a caller with its own law of errors (a class
plugin) calls it on its own list. Nothing here draws a random number.

    model = band_evaluation_model(ctx, entry, W)          # once per band and ray set
    ev = evaluate_errors(ctx, model, A, W)               # A: (n, p) coefficient rows, mm
    ev.pv, ev.accepted, ev.worst                         # (n, F) waves, (n,), (n,)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import AnalysisError
from .blas import OneBlasThread
from .blocktrace import trace_trials
from .constants import BLOCK, REFERENCES
from .context import RayContext
from .kernels import quad, slope
from .overlay import OverlayModel
from .stats import worst_field


@dataclass
class ErrorEvaluation:
    """Per error (row of the coefficient matrix given to :func:`evaluate_errors`).

    Attributes
    ----------
    pv : ndarray (n, F)
        PV (waves) per field on the class's reference (:func:`.band.class_pv`: exact best-tilt
        minimum where it decides pass/fail or the worst field, or everywhere with
        ``exact_fields="all"``); NaN where a ray was lost.
    accepted : ndarray of bool (n,)
        Inside the envelope at every check point (as given, or :func:`inside_envelope`).
    worst_by : dict of ndarray (n,)
        Worst-field PV under each of :data:`REFERENCES` (fixed, centroid, chief).
    lost : ndarray of int (n,)
        Lost rays.
    sag_rms_um, slope_urad : ndarray (n,)
        Area RMS over the footprint grid (µm) and Eq. 8 SlopeRMS at the nominal hits (µrad).
    exact_retrace : ndarray of bool (n,)
        Errors whose fast trace failed its spot check and were traced with Newton on the exact
        surface.
    model_sag_error, model_slope_error : ndarray (n,)
        The fast trace's spot-check differences (mm, rad).
    exact_tilt : int
        Exact best-tilt minimizations done.
    """

    pv: np.ndarray
    accepted: np.ndarray
    worst_by: dict
    lost: np.ndarray
    sag_rms_um: np.ndarray
    slope_urad: np.ndarray
    exact_retrace: np.ndarray
    model_sag_error: np.ndarray
    model_slope_error: np.ndarray
    exact_tilt: int

    @property
    def worst(self) -> np.ndarray:
        """(n,) worst-field PV (waves); NaN if a field lost a ray."""
        return worst_field(self.pv)

    @property
    def worst_field(self) -> np.ndarray:
        """(n,) index of the worst field (-1 where a field lost a ray)."""
        ok = np.all(np.isfinite(self.pv), axis=1)
        return np.where(ok, np.argmax(np.where(np.isfinite(self.pv), self.pv, -np.inf), axis=1), -1)


def band_evaluation_model(ctx: RayContext, entry: dict, threshold: float, analysis_setup=None) -> OverlayModel:
    """The overlay model of a band (an entry of :func:`.store.band_entries`) on the rays of
    ``ctx``: its class, envelope check points and best-tilt fit. ``analysis_setup``: the
    analysis's own rays when ``ctx`` is another ray set (the class's SlopeRMS is measured there)."""
    from .band import band_model, class_setup

    cs = class_setup(ctx, entry, threshold, analysis_setup)
    with OneBlasThread():
        return band_model(ctx, {"key": f"band:{entry['band'].key}", "error_surface": entry["error_surface"],
                                "class_setup": cs})


def inside_envelope(model: OverlayModel, A) -> np.ndarray:
    """(n,) whether each coefficient row lies between the envelope's lower and upper maps at every
    check point (the analysis rays' nominal hits and the map grid); all true for an unbounded
    band."""
    d = model.envelope
    A = np.atleast_2d(np.asarray(A, float))
    if not d["bounded"]:
        return np.ones(A.shape[0], bool)
    Z = A @ d["Bc"].T
    return np.all((Z >= d["lo"][None, :]) & (Z <= d["hi"][None, :]), axis=1)


def evaluate_block(ctx: RayContext, model: OverlayModel, A: np.ndarray, threshold: float, accepted=None,
                   exact_fields: str = "deciding", solver: str = "exchange") -> ErrorEvaluation:
    """:func:`evaluate_errors` of at most :data:`BLOCK` rows traced together (the unit the band
    sampler's reproducibility is defined on)."""
    from .band import class_pv

    A = np.atleast_2d(np.asarray(A, float))
    acc = inside_envelope(model, A) if accepted is None else np.asarray(accepted, bool)
    tr = trace_trials(ctx, model, A)
    pv, n_exact = class_pv(ctx, model, tr, threshold, acc, fields=exact_fields, solver=solver)
    return ErrorEvaluation(
        pv=pv, accepted=acc, worst_by={name: worst_field(tr.pv[name]) for name in REFERENCES}, lost=tr.lost,
        sag_rms_um=np.sqrt(np.maximum(quad(A, model.Q), 0.0)) * 1e3, slope_urad=slope(model.G, A) * 1e6,
        exact_retrace=tr.exact, model_sag_error=tr.model_sag_error, model_slope_error=tr.model_slope_error,
        exact_tilt=int(n_exact))


def evaluate_errors(ctx: RayContext, model: OverlayModel, A, threshold: float, accepted=None,
                    exact_fields: str = "deciding", solver: str = "exchange") -> ErrorEvaluation:
    """Trace a list of errors of a band's class and take their PV per field.

    Parameters
    ----------
    ctx : RayContext
        The ray set (:func:`.context.build_context`).
    model : OverlayModel
        The band on that ray set (:func:`band_evaluation_model`).
    A : array_like (n, p) or a list of n coefficient vectors
        Coefficients in the band's error-surface space (``ErrorSurface.coefficients``, mm).
    threshold : float
        W (waves): the best-tilt PV is exact wherever the bound is above it.
    accepted : array_like of bool (n,), optional
        The envelope check if the caller made it (the band sampler, whose piston is drawn on the
        feasible chord); default :func:`inside_envelope`. Accepted errors get an exact worst field.
    exact_fields : {"deciding", "all"}
        ``"all"``: the exact best-tilt PV in every field of every error.
    solver : {"exchange", "lp"}
        The exact best-tilt minimization (:func:`.band.class_pv`).

    Rows are traced in consecutive groups of :data:`BLOCK`, so a row's result depends only on the
    rows of its group (the same list gives the same bits in any process).
    """
    A = np.atleast_2d(np.asarray(A, float))
    if A.ndim != 2 or A.shape[1] != model.p:
        raise AnalysisError(f"evaluate_errors: coefficient vectors must have {model.p} entries, got shape {A.shape}")
    acc = None if accepted is None else np.asarray(accepted, bool)
    parts = []
    with OneBlasThread():
        for i in range(0, A.shape[0], BLOCK):
            parts.append(evaluate_block(ctx, model, A[i:i + BLOCK], threshold,
                                        None if acc is None else acc[i:i + BLOCK], exact_fields, solver))
    if not parts:
        F = ctx.F
        z = np.zeros(0)
        return ErrorEvaluation(np.zeros((0, F)), np.zeros(0, bool), {name: z for name in REFERENCES},
                               np.zeros(0, np.intp), z, z, np.zeros(0, bool), z, z, 0)
    cat = np.concatenate
    return ErrorEvaluation(
        pv=np.vstack([p.pv for p in parts]), accepted=cat([p.accepted for p in parts]),
        worst_by={name: cat([p.worst_by[name] for p in parts]) for name in REFERENCES},
        lost=cat([p.lost for p in parts]), sag_rms_um=cat([p.sag_rms_um for p in parts]),
        slope_urad=cat([p.slope_urad for p in parts]), exact_retrace=cat([p.exact_retrace for p in parts]),
        model_sag_error=cat([p.model_sag_error for p in parts]),
        model_slope_error=cat([p.model_slope_error for p in parts]), exact_tilt=sum(p.exact_tilt for p in parts))
