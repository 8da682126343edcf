"""The ``band`` sampler: random errors of a guaranteed band's own admissible class, the
specification check against the envelope, and the escape rate (docs/montecarlo.md, "The band
sampler").

A trial is one error drawn from a stated distribution over the class (the band's terms, with
piston and tilt as the run's alignment says): ξ ~ N(0, I) over the class's whitened
coordinates, scaled to a SlopeRMS s ~ U[S_lo, S_hi] (slope band) or to a fixed sag RMS (a band
without slope cap: the envelope's mean half-width). It is *accepted* when it lies between the
envelope's lower and upper maps at every check point (the analysis rays' nominal hits and the
map grid); with alignment ``none`` the piston is drawn uniformly on the chord of pistons that
keep it inside, and an empty chord rejects it. Every drawn trial is traced with real rays (the
block tracer of :mod:`.blocktrace`), its PV taken per field on the class's reference. The share
of accepted trials is the acceptance rate; the share of accepted trials with a PV above W is the
escape rate, ≈ 0 for a guaranteed envelope.
"""
from __future__ import annotations

import math

import numpy as np

from ...errors import AnalysisError, InputError
from .constants import BLOCK
from .context import RayContext
from .kernels import dmm
from .overlay import OverlayModel, overlay_model
from ..guarantee.space import bound_class
from .sampler import trial_rng

#: Recorded in montecarlo.yaml and in the resume hash of a band-sampler run.
BAND_SAMPLER_VERSION = "band/2"   # /2: the class plugins draw (uniform basis over the footprint)


def class_setup(ctx: RayContext, entry: dict, threshold: float, analysis_setup=None) -> dict:
    """The parts of a band's trial distribution computed once in the calling process and sent to
    every worker: the class description (each worker rebinds the class plugin on the band's
    space, :func:`surfvar.analysis.guarantee.space.bound_class`) and the law (the class's own ``draw``: a measure uniform in
    ``[LO, HI]``)."""
    bfile = entry.get("file") or {}
    cd = bfile.get("error_class")
    if not isinstance(cd, dict) or "name" not in cd or "space" not in bfile:
        raise InputError(f"band {entry['band'].label}: its band file records no admissible class of the guaranteed "
                         "envelope (a run of an earlier surfvar, or of --envelope paper): run `surfvar analyze` again "
                         "(or use --sampler stress for a paper run)")
    unbounded = bool(entry["summary"].get("stats", {}).get("unbounded", False))
    cls = bound_class(cd, bfile)
    law = {"scale": "class", "class": cd["name"], "measure": getattr(cls, "quantity", ""), "unit": cd.get("unit"),
           "range": [float(cd["lo"]), float(cd["hi"])],
           "rule": "xi ~ N(0, I) over the class's terms, whitened by its ellipsoid, scaled so that the class's own "
                   "measure is uniform in [LO, HI] (the class plugin's draw)"}
    return {"class": cd, "law": law, "unbounded": unbounded, "threshold": float(threshold),
            "space": bfile["space"], "q": int(cls.terms.size)}


def band_model(ctx: RayContext, spec: dict) -> OverlayModel:
    """The overlay model of a band-sampler spec, with the check-point data in ``envelope``."""
    from ...api import ErrorSurface

    es = spec["error_surface"]
    tmpl = ErrorSurface.from_dict(es["upper"] if "upper" in es else es["basis"])
    err = tmpl.with_coefficients(np.zeros(tmpl.n_coefficients))
    model = overlay_model(ctx, err, spec["key"])
    cs = spec["class_setup"]
    cd = cs["class"]
    cls = bound_class(cd, {"error_surface": es, "space": cs["space"]})
    Bg = err.design(ctx.grid_x, ctx.grid_y, derivatives=False)[0]
    Bc = np.ascontiguousarray(np.vstack([model.B0, Bg]))          # check points: ray hits, map grid
    data = {"sampler": "band", "Bc": Bc, "terms": np.asarray(cls.terms, np.intp), "cls": cls,
            "law": cs["law"], "piston": 0, "piston_is_error": bool(cd.get("piston_is_error")),
            "reference": cd["reference"], "bounded": not cs["unbounded"], "lo": None, "hi": None}
    if data["bounded"]:
        au = np.array(es["upper"]["coefficients"], float)
        al = np.array(es["lower"]["coefficients"], float)
        eu, el = Bc @ au, Bc @ al
        data["lo"], data["hi"] = np.minimum(eu, el), np.maximum(eu, el)
    if data["reference"] == "best-tilt":
        from ..guarantee import lsq_tilt

        data["tilt"] = lsq_tilt(ctx.setup.pupil)
        # the weighted least-squares piston + tilt of guarantee.lsq_tilt in coefficient form:
        # fitted plane = (T @ tilt_fit) @ tilt_basis for rows T (n, R)
        pg = ctx.setup.pupil
        P = np.stack([np.ones_like(pg.px), pg.px, pg.py], axis=-1)
        Pw = P * np.asarray(pg.weights, float)[:, None]
        data["tilt_fit"] = np.ascontiguousarray(np.linalg.solve(P.T @ Pw, Pw.T).T)     # (R, 3)
        data["tilt_basis"] = np.ascontiguousarray(P.T)                                 # (3, R)
    model.envelope = data
    return model


def sample_band(model: OverlayModel, seed: int, tag: int, block: int):
    """Trials ``block·BLOCK ..`` of a band: coefficient rows (BLOCK, p), accepted (BLOCK,) and the
    drawn scale (BLOCK,) (SlopeRMS in rad or sag RMS in mm).

    Per trial its stream draws, in order: q standard normals (ξ, q = the class's terms), one
    uniform (the scale) and one uniform (the piston on its chord; drawn always, used with
    alignment ``none`` only).
    """
    d = model.envelope
    terms = d["terms"]
    q = terms.size
    trials = np.arange(block * BLOCK, (block + 1) * BLOCK)
    Xi = np.empty((BLOCK, q))
    us = np.empty(BLOCK)
    up = np.empty(BLOCK)
    for i, t in enumerate(trials):
        rng = trial_rng(seed, t, tag)
        Xi[i] = rng.standard_normal(q)
        us[i] = rng.random()
        up[i] = rng.random()
    lo_, hi_ = d["law"]["range"]
    scale = lo_ + us * (hi_ - lo_)              # the class's measure drawn (its unit); the class draws the same
    At = d["cls"].draw(Xi, us)
    A = np.zeros((BLOCK, model.p))
    A[:, terms] = At
    if not d["bounded"]:
        return A, np.ones(BLOCK, bool), scale
    Z = A @ d["Bc"].T                                             # (BLOCK, M) sag at the check points
    lo, hi = d["lo"][None, :], d["hi"][None, :]
    if d["piston_is_error"]:
        c = d["Bc"][:, d["piston"]][None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = (lo - Z) / c, (hi - Z) / c
        p_lo = np.fmax.reduce(np.where(c > 0, a, b), axis=1)
        p_hi = np.fmin.reduce(np.where(c > 0, b, a), axis=1)
        acc = p_lo <= p_hi
        A[:, d["piston"]] += np.where(acc, p_lo + up * (p_hi - p_lo), 0.0)
    else:
        acc = np.all((Z >= lo) & (Z <= hi), axis=1)
    return A, acc, scale


def class_pv(ctx: RayContext, model: OverlayModel, tr, threshold: float, accepted=None, fields: str = "deciding",
             solver: str = "exchange") -> tuple[np.ndarray, int]:
    """PV (waves) per trial and field on the class's reference, and the number of exact best-tilt
    minimizations.

    ``fixed``: the PV to the nominal reference spheres. ``best-tilt``: each field's OPL less its
    weighted least-squares piston and tilt over the pupil (an upper bound of the best-tilt PV),
    replaced by the exact minimum over the tilt wherever the bound exceeds ``threshold`` — so
    pass/fail is exact — and, for the ``accepted`` trials, in as many fields as it takes to make
    the worst-field PV exact (fields in decreasing order of their bound until the next bound is
    below the worst exact value). The other fields keep the bound. ``fields="all"``: the exact
    minimum in every field. NaN: a ray was lost.

    ``solver``: ``"exchange"`` (:func:`.besttilt.best_tilt_pv_rows`, all rows of a step at once,
    certified, the LP where the certificate fails) or ``"lp"`` (one linear programme per field,
    :func:`surfvar.analysis.guarantee.best_tilt_pv`: the reference the exchange is tested
    against).
    """
    d = model.envelope
    if d["reference"] == "fixed":
        return tr.pv["fixed"].copy(), 0
    if solver not in ("exchange", "lp"):
        raise InputError(f"best-tilt solver {solver!r}: choose exchange or lp")
    if fields not in ("deciding", "all"):
        raise InputError(f"exact fields {fields!r}: choose deciding or all")
    F, R = ctx.F, ctx.R
    nb = tr.T_fixed.shape[0]
    T = tr.T_fixed.reshape(nb * F, R)
    ok = tr.valid.reshape(nb * F, R).all(axis=1)
    with np.errstate(invalid="ignore"):
        if solver == "lp":                   # the reference: as before the exchange algorithm
            Tt = T - d["tilt"](T.T).T
        else:
            # less each row's first value (exact: the paths are within a factor 2 of each other),
            # so that the fit does not carry the rounding of the ~1 m total path
            T1 = T - T[:, :1]
            Tt = T1 - (T1 @ d["tilt_fit"]) @ d["tilt_basis"]
        pv = (Tt.max(axis=1) - Tt.min(axis=1)) / ctx.wavelength_mm
    pv = np.where(ok & np.isfinite(pv), pv, np.nan)
    px, py = ctx.setup.pupil.px, ctx.setup.pupil.py
    lam = ctx.wavelength_mm
    exact = np.zeros(nb * F, bool)

    def solve(rows):
        rows = np.asarray(rows, np.intp)
        if rows.size == 0:
            return
        if solver == "lp":
            from ..guarantee import best_tilt_pv

            v = np.array([best_tilt_pv(T[i], px, py) for i in rows])
        else:
            from .besttilt import best_tilt_pv_rows

            v = best_tilt_pv_rows(T[rows], px, py, hint=Tt[rows]).pv
        pv[rows] = np.minimum(pv[rows], v / lam)
        exact[rows] = True

    finite = np.isfinite(pv)
    if fields == "all":
        solve(np.flatnonzero(finite))
        return pv.reshape(nb, F), int(exact.sum())
    solve(np.flatnonzero(finite & (pv > threshold)))
    n_lp = int(exact.sum())
    # the accepted trials' worst field, exact: in rounds, each trial's next field in decreasing
    # order of its value, until that value is at most the trial's worst exact one
    ts = [t for t in (np.flatnonzero(accepted) if accepted is not None else ())
          if np.all(np.isfinite(pv[t * F:(t + 1) * F]))]
    if not ts:
        return pv.reshape(nb, F), n_lp
    ts = np.array(ts, np.intp)
    order = np.argsort(-pv.reshape(nb, F)[ts], axis=1, kind="stable")
    best = np.full(ts.size, -math.inf)
    live = np.ones(ts.size, bool)
    for step in range(F):
        idx = np.flatnonzero(live)
        if idx.size == 0:
            break
        i = ts[idx] * F + order[idx, step]
        stop = pv[i] <= best[idx]
        live[idx[stop]] = False
        idx, i = idx[~stop], i[~stop]
        todo = i[~exact[i]]
        solve(todo)
        n_lp += int(todo.size)
        best[idx] = np.maximum(best[idx], pv[i])
    return pv.reshape(nb, F), n_lp
