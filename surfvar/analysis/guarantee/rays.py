"""The rays the guarantee is checked on, and what each knows about its analysed surfaces.

The *check set* is the analysis's own rays and more: every analysis field with a pupil twice as
dense in rings and in angles (it contains the analysis pupil), and the fields half-way between
the analysis fields (``grid:NXxNY`` → the points of ``grid:(2NX−1)x(2NY−1)`` not already there)
with the analysis pupil. The guarantee's constraints hold at every ray of it; rays between them are covered by
test (the worst errors re-traced on an independent denser set), see docs/guaranteed-envelope.md,
"Every ray".

Per ray and analysed surface the nominal trace gives the hit (local x, y), the Fermat factor
``g = (n_in d_in − n_out d_out)·ẑ`` (the OPL changes by ``g·e`` for a sag change e at the hit, to
first order) and the response to a change of the *slope* of the surface at the hit: the ray is
re-traced from its nominal hit with the normal tilted by the slope change δ (the tracer's own
``interact`` with a perturbed sag gradient, then ``propagate`` to the image), for δ on two
circles of radius :data:`SLOPE_PROBES`, and a polynomial of degree 3 in δ is fitted per ray.
:meth:`SurfaceRays.slope_margins` turns it into bounds of the OPL change for |δ| ≤ s.

Units: mm for lengths and OPL, rad for slopes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ...errors import AnalysisError
from ...tracer import RayState, Status, frame_change, interact, launch_rays, propagate, stop_radius, to_frame
from ...wavefront import exit_pupil, opl_at_reference

__all__ = ["CheckRays", "SurfaceRays", "check_rays", "SLOPE_PROBES", "refine_pupil", "mid_fields"]

#: radii (rad) of the two circles of slope changes the per-ray response is traced on
SLOPE_PROBES = (2.0e-4, 6.0e-4)
#: directions per circle (equally spaced from +x)
SLOPE_DIRECTIONS = 8
#: safety factor on the fitted non-linear part of the slope response
SLOPE_SAFETY = 1.25
#: mm: the tracer's own rounding of an OPL (double precision over ~1 m of path, a few hundred
#: operations), added to every margin so a margin is never below what the trace can resolve
OPL_ROUNDING = 1e-11


@dataclass
class SurfaceRays:
    """One analysed surface seen by the check rays (arrays of shape (N,), N check rays)."""

    k: int
    label: str
    x: np.ndarray
    y: np.ndarray
    g: np.ndarray
    lin: np.ndarray          # (N, 2) first-order OPL change per unit slope change (mm/rad)
    quad: np.ndarray         # (N, 3) h11, h12, h22 of the quadratic form (mm/rad²)
    cubic: np.ndarray        # (N,) bound of the cubic form on the unit circle (mm/rad³)
    resid: np.ndarray        # (N,) largest residual of the fit at the probes (mm)
    probe_max: float         # rad: the largest probed slope change
    shift: dict = field(default_factory=dict)   # {k2: (N,) mm/rad}: lateral shift of the hit on a later analysed surface

    def slope_margins(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(up, down)`` (mm, ≥ 0): for every slope change with |δ| ≤ s (rad, per ray) the real
        OPL change beyond ``g·e`` lies in ``[−down, up]``."""
        s = np.asarray(s, float)
        a = np.hypot(self.lin[:, 0], self.lin[:, 1])
        h11, h12, h22 = self.quad.T
        mid, rad = 0.5 * (h11 + h22), np.sqrt(0.25 * (h11 - h22) ** 2 + h12 * h12)
        lmax, lmin = mid + rad, mid - rad
        nonlin = SLOPE_SAFETY * (self.cubic * s ** 3 + self.resid * np.minimum(1.0, (s / self.probe_max) ** 2))
        up = a * s + SLOPE_SAFETY * np.maximum(lmax, 0.0) * s * s + nonlin + OPL_ROUNDING
        down = a * s + SLOPE_SAFETY * np.maximum(-lmin, 0.0) * s * s + nonlin + OPL_ROUNDING
        return up, down


@dataclass
class CheckRays:
    """The check rays: fields × pupil points, traced once through the nominal system.

    ``fx, fy`` (F,) the check fields (the analysis fields first), ``analysis_field`` (F,) which of
    them the analysis samples; per ray (N,): ``field`` its field index, ``px, py`` pupil
    coordinates, ``w`` pupil area weight (each field's weights sum to 1), ``analysis`` whether it
    is one of the analysis's own rays, ``T0`` the nominal OPL to the field's fixed reference
    sphere (mm); ``start`` (F+1,) the offsets of each field's rays (rays are field-major).
    ``surfaces``: one :class:`SurfaceRays` per analysed surface.
    """

    system: object
    fx: np.ndarray
    fy: np.ndarray
    analysis_field: np.ndarray
    field: np.ndarray
    px: np.ndarray
    py: np.ndarray
    w: np.ndarray
    analysis: np.ndarray
    start: np.ndarray
    T0: np.ndarray
    surfaces: list
    wavelength_mm: float
    pupil_spec: str
    dense_pupil_spec: str
    before: RayState = field(repr=False, default=None)     # cached state in front of the first surface
    refs: dict = field(repr=False, default_factory=dict)   # per-ray reference sphere arrays
    indices: np.ndarray = field(repr=False, default=None)

    @property
    def N(self) -> int:
        return int(self.field.size)

    @property
    def F(self) -> int:
        return int(self.fx.size)

    def rays_of(self, f: int) -> slice:
        return slice(int(self.start[f]), int(self.start[f + 1]))

    def tilt_projector(self):
        """``T ↦ T − (its weighted least-squares piston + tilt per field)`` on (N,) or (N, n) arrays."""
        F = self.F
        A = np.stack([np.ones(self.N), self.px, self.py], axis=-1)
        mats = []
        for f in range(F):
            s = self.rays_of(f)
            Af, wf = A[s], self.w[s]
            mats.append(np.linalg.solve(Af.T @ (Af * wf[:, None]), (Af * wf[:, None]).T))
        start = self.start

        def remove(T):
            T = np.asarray(T, float)
            out = np.empty_like(T)
            for f in range(F):
                s = slice(int(start[f]), int(start[f + 1]))
                out[s] = T[s] - A[s] @ (mats[f] @ T[s])
            return out
        return remove


def refine_pupil(spec: str) -> str:
    """The check pupil of an analysis pupil: polar grids with twice the rings and angles (which
    contains the analysis points), square grids ``square:N`` → ``square:2N−1`` (likewise); other
    kinds are kept as they are."""
    s = str(spec).strip().lower()
    if s.startswith("polar:"):
        na, nr = (int(v) for v in s.split(":", 1)[1].split("x"))
        return f"polar:{2 * na}x{2 * nr}"
    if s.startswith("square:"):
        n = int(s.split(":", 1)[1])
        return f"square:{2 * n - 1}"
    return spec


def mid_fields(spec: str, fields) -> tuple[np.ndarray, np.ndarray]:
    """The fields half-way between the analysis fields of a ``grid:``/``half:`` spec (empty for
    other specs)."""
    from ... import sampling

    s = str(getattr(fields, "spec", spec)).strip().lower()
    m = sampling.GRID_SPEC.match(s)
    if m is None:
        return np.zeros(0), np.zeros(0)
    nx, ny = int(m.group(2)), int(m.group(3))
    hx, hy = float(np.max(np.abs(fields.x))), float(np.max(np.abs(fields.y)))
    fine = sampling.field_grid(hx, hy, 2 * nx - 1 if nx > 1 else 1, 2 * ny - 1 if ny > 1 else 1,
                               half=m.group(1) == "half", kind=fields.kind)
    old = np.column_stack([fields.x, fields.y])
    tol = 1e-9 * (1.0 + max(hx, hy))
    new = [i for i in range(fine.x.size)
           if not np.any(np.hypot(old[:, 0] - fine.x[i], old[:, 1] - fine.y[i]) <= tol)]
    return fine.x[new], fine.y[new]


def _lost(st, what):
    bad = np.flatnonzero(st.status != Status.OK)
    return f"{bad.size} {what} rays lost (first at surface {int(st.where[bad[0]])})" if bad.size else ""


def check_rays(system, surfaces, fields, pupil, wavelength_um: float, *, dense: bool = True,
               labels=None) -> CheckRays:
    """Trace the check set of an analysis of ``surfaces`` (indices, ascending) over ``fields`` and
    ``pupil`` (a FieldGrid and a PupilGrid, or their specs) and build its per-ray data.

    ``dense=False`` keeps the analysis rays only (the check set is then the analysis set)."""
    from ... import sampling

    ks = sorted(int(k) for k in surfaces)
    fg = fields if hasattr(fields, "x") else sampling.parse_fields(fields, system)
    pg = pupil if hasattr(pupil, "px") else sampling.parse_pupil(pupil)
    dspec = refine_pupil(pg.spec) if dense else pg.spec
    dg = sampling.parse_pupil(dspec) if dspec != pg.spec else pg
    # analysis pupil points inside the dense pupil
    idx = np.empty(pg.px.size, np.intp)
    for i in range(pg.px.size):
        d = np.hypot(dg.px - pg.px[i], dg.py - pg.py[i])
        j = int(np.argmin(d))
        if d[j] > 1e-9:
            raise AnalysisError(f"the check pupil {dspec} does not contain the analysis pupil {pg.spec}")
        idx[i] = j
    mx, my = mid_fields(pg.spec, fg) if dense else (np.zeros(0), np.zeros(0))
    F0, F1 = fg.x.size, mx.size
    fx = np.concatenate([fg.x, mx])
    fy = np.concatenate([fg.y, my])
    counts = np.concatenate([np.full(F0, dg.px.size), np.full(F1, pg.px.size)]).astype(np.intp)
    start = np.concatenate([[0], np.cumsum(counts)])
    field_of = np.repeat(np.arange(F0 + F1), counts)
    px = np.concatenate([np.tile(dg.px, F0), np.tile(pg.px, F1)])
    py = np.concatenate([np.tile(dg.py, F0), np.tile(pg.py, F1)])
    w = np.concatenate([np.tile(dg.weights, F0), np.tile(pg.weights, F1)])
    analysis = np.zeros(px.size, bool)
    for f in range(F0):
        analysis[start[f] + idx] = True
    ind = system.indices(wavelength_um)
    radius = stop_radius(system, ind)
    refs = exit_pupil(system, fx, fy, indices=ind, radius=radius)
    st = launch_rays(system, fx[field_of], fy[field_of], px, py, indices=ind, radius=radius)
    propagate(system, st, ks[0] - 1, indices=ind)
    if not st.valid.all():
        raise AnalysisError(_lost(st, "nominal check") + " before the analysed surface; the guarantee needs every "
                            "check ray (reduce the field or pupil grid)")
    before = st.copy()
    rec: dict = {}
    img = len(system.surfaces) - 1
    propagate(system, st, img, indices=ind, record=rec, record_surfaces=ks)
    if not st.valid.all():
        raise AnalysisError(_lost(st, "nominal check") + " at or after the analysed surface; the guarantee needs "
                            "every check ray (reduce the field or pupil grid)")
    centre = np.stack([r.centre for r in refs])[field_of]
    sphere_r = np.array([r.radius for r in refs])[field_of]
    sphere_d = np.stack([r.direction for r in refs])[field_of]
    n_image = float(refs[0].index)
    T0 = opl_at_reference(centre, sphere_r, sphere_d, n_image, st.positions(), st.directions(), st.opl)
    cr = CheckRays(system, fx, fy, np.arange(F0 + F1) < F0, field_of, px, py, w, analysis, start, T0, [],
                   wavelength_um * 1e-3, pg.spec, dspec, before,
                   {"centre": centre, "radius": sphere_r, "direction": sphere_d, "index": n_image}, ind)
    labels = labels or {}
    for k in ks:
        h = rec[k]
        g = h["index_in"] * h["n_in"] - h["index_out"] * h["n"]
        lin, quad, cubic, resid, shifts = _slope_response(cr, rec, k, ks)
        cr.surfaces.append(SurfaceRays(k, labels.get(k, str(k)), np.asarray(h["x"]), np.asarray(h["y"]),
                                       np.asarray(g), lin, quad, cubic, resid, max(SLOPE_PROBES), shifts))
    return cr


def _state_at(cr: CheckRays, k: int) -> RayState:
    """The check rays in front of surface k (frame of k−1), from the cache."""
    st = cr.before.copy()
    if st.surface < k - 1:
        propagate(cr.system, st, k - 1, indices=cr.indices)
    return st


def _slope_response(cr: CheckRays, rec: dict, k: int, ks: list):
    """Per ray: the OPL response to slope changes of surface k at the ray's nominal hit, fitted
    by a cubic polynomial in the slope change (see the module docstring), and the lateral shift of
    its hit on every later analysed surface per unit slope change."""
    system = cr.system
    surf = system.surfaces[k]
    h = rec[k]
    nz = np.asarray(h["nz"])
    zx, zy = -np.asarray(h["nx"]) / nz, -np.asarray(h["ny"]) / nz
    t = np.asarray(h["t"])
    frames = system.frames
    base = _state_at(cr, k)
    rot, shift, ident = frame_change(frames[k - 1], frames[k])
    to_frame(base, rot, shift, ident)
    base.surface = k
    img = len(system.surfaces) - 1
    later = [k2 for k2 in ks if k2 > k]
    ang = 2.0 * math.pi * np.arange(SLOPE_DIRECTIONS) / SLOPE_DIRECTIONS
    probes = [(r * math.cos(a), r * math.sin(a)) for r in SLOPE_PROBES for a in ang]
    N = cr.N
    resp = np.empty((len(probes), N))
    hits = {k2: np.empty((len(probes), N, 2)) for k2 in later}
    for p, (dx, dy) in enumerate(probes):
        st = base.copy()
        interact(surf, k, st.x, st.y, st.z, st.l, st.m, st.n, st.opl, st.status, st.where, t, zx + dx, zy + dy,
                 index_in=float(h["index_in"]), index_out=float(h["index_out"]))
        st.index = float(h["index_out"])
        r2: dict = {}
        propagate(system, st, img, indices=cr.indices, record=r2, record_surfaces=later)
        if not st.valid.all():
            raise AnalysisError(f"surface {k}: a slope change of {math.hypot(dx, dy) * 1e6:.0f} µrad at the ray hits "
                                f"loses {int(np.sum(~st.valid))} check rays; the second-order bound cannot be probed")
        T = opl_at_reference(cr.refs["centre"], cr.refs["radius"], cr.refs["direction"], cr.refs["index"],
                             st.positions(), st.directions(), st.opl)
        resp[p] = T - cr.T0
        for k2 in later:
            hits[k2][p, :, 0] = r2[k2]["x"] - rec[k2]["x"]
            hits[k2][p, :, 1] = r2[k2]["y"] - rec[k2]["y"]
    D = np.array(probes)
    c, s = D[:, 0], D[:, 1]
    design = np.column_stack([c, s, c * c, 2 * c * s, s * s, c ** 3, c * c * s, c * s * s, s ** 3])
    coef, *_ = np.linalg.lstsq(design, resp, rcond=None)          # (9, N)
    fit = design @ coef
    resid = np.max(np.abs(fit - resp), axis=0)
    lin = coef[:2].T
    quad = coef[2:5].T
    th = np.linspace(0.0, 2.0 * math.pi, 73)[:-1]
    ct, stt = np.cos(th), np.sin(th)
    cub = np.column_stack([ct ** 3, ct * ct * stt, ct * stt * stt, stt ** 3]) @ coef[5:9]    # (72, N)
    cubic = np.max(np.abs(cub), axis=0)
    shifts = {}
    for k2 in later:
        # largest lateral shift per unit slope change (linear fit through the probes)
        dxy = hits[k2]
        sh = np.sqrt(np.sum(dxy * dxy, axis=2)) / np.hypot(c, s)[:, None]
        shifts[k2] = SLOPE_SAFETY * np.max(sh, axis=0)
    return lin, quad, cubic, resid, shifts


def trace_field(cr: CheckRays, errors: dict, f: int):
    """Real-ray OPL (mm, to the field's fixed nominal reference sphere) of the check rays of field
    ``f`` with the error overlays ``errors`` ({surface index: ErrorSurface}) on the analysed
    surfaces, traced from the cache in front of the first analysed surface; and whether every ray
    stayed valid."""
    from ...shapes import SumShape

    system = cr.system
    for k, e in errors.items():
        s = system.surfaces[k]
        system = system.with_surface(k, shape=SumShape(s.shape, (e,)))
    sl = cr.rays_of(f)
    st = cr.before.take(np.arange(sl.start, sl.stop))      # copies: the cache stays untouched
    img = len(system.surfaces) - 1
    propagate(system, st, img, indices=cr.indices)
    T = opl_at_reference(cr.refs["centre"][sl], cr.refs["radius"][sl], cr.refs["direction"][sl], cr.refs["index"],
                         st.positions(), st.directions(), st.opl)
    return T, st.valid.copy()
