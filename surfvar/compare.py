"""Compare surfvar's trace with OpticStudio's own exports of the same system.

Three kinds of export are understood (see :mod:`surfvar.importers.zemax_raytrace` and
:mod:`surfvar.importers.zemax_analysis` for their structure):

* **Ray Trace Data** (single rays): per matched surface, the intercept (x, y, z, mm), the direction
  cosines after the surface and the path length from the previous matched surface;
* **Listing of Wavefront Map Data**: per Noll Zernike term (fitted to both maps over Zemax's own
  pupil mask), PV and RMS, and the pointwise difference;
* **Listing of Zernike Standard Coefficient Data**: per term, and PV/RMS to chief and to centroid.

How an export is re-created (the mapping, per export family a :class:`Convention`)
--------------------------------------------------------------------------------
An export states only normalized coordinates and its own frame, so a convention says what is
needed to launch the same ray in surfvar and to read the result in Zemax's frame. Conventions are
data (:mod:`surfvar.zemax_conventions`): the built-in telescopes in
``surfvar/data/zemax-conventions.yaml``, a user's own in a file of the same format.

* ``axes``, ``offset``: Zemax coordinates of a surfvar global point, ``p_zmx = axes * p + offset``
  (mm; ``axes`` is a vector of ±1). Directions map by ``axes`` and Zemax's printed sign (below).
* field: surfvar field angles (degrees) ``(axes_x Hx, axes_y Hy) * max_field``; Zemax angle fields
  are tangent-based like surfvar's: direction ∝ (tan θx, tan θy, 1) in object space.
* pupil: the ray passes the stop surface ``stop`` (a surfvar label; default the system's stop) at
  local ``(axes_x Px, axes_y Py) * stop_radius`` (OpticStudio with real ray aiming; on an object-space
  stop identical to paraxial aiming). ``launch="first-surface"`` instead starts the ray at the
  export's own intercept on its first surface with the printed object-space direction (for exports
  whose pupil normalization cannot be known from the file, e.g. vignetting factors).
* ``surfaces``: Zemax surface number -> surfvar surface label, for the surfaces both models have
  (Zemax's dummy and coordinate-break surfaces have no counterpart).

Directions: OpticStudio prints direction cosines with a sign of its own bookkeeping (e.g. negated
after an odd number of mirrors in the LSST file, flipped on some DECam segments), so directions are
compared up to one sign per row; the sign used is reported (``sign`` = +1 when the printed cosines
are the physical direction). Path lengths are compared in magnitude: OpticStudio's path length is
the signed geometric length of a segment; surfvar's is the signed ray parameter, and the two
bookkeepings differ across virtual (dummy) segments.

Wavefront grids: an n x n OpticStudio map samples the normalized pupil at ``(k - n/2) * 2/(n - 2)``,
k = 0..n-1 (the edge ±1 at k = 1 and k = n - 1; measured: this reproduces the LSST maps to 1e-6
waves, while ``2/n`` leaves a 0.1-wave defocus-like residual), with the first printed row at +y.
The wavefront is the chief-ray-referenced OPD (``OPD referenced to chief ray``); a map that says
``Tilt Removed`` is compared after removing the least-squares tilt from both (the "to centroid"
map). All comparisons trace with the system's apertures removed (OpticStudio's single ray trace
keeps tracing vignetted rays and the maps come with their own mask), except that a Zernike listing
without a map of the same field is fitted over the rays that pass the system's apertures.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import AnalysisError, InputError
from .model import OpticalSystem
from .zemax_conventions import CONVENTIONS, Convention, find_convention, load_conventions, resolve_conventions

__all__ = ["Convention", "CONVENTIONS", "find_convention", "load_conventions", "export_kind",
           "zemax_pupil_coordinates", "RayRow", "RayTraceComparison", "WavefrontComparison", "ZernikeComparison",
           "compare_raytrace", "compare_wavefront_map", "compare_zernike_listing", "compare_files",
           "without_apertures", "surfvar_wavefront", "check_match", "MISMATCH_IMAGE_MM", "MISMATCH_WAVES_RMS",
           "MISMATCH_ZERNIKE_WAVES"]


def _num(v: float):
    return float(v) if math.isfinite(v) else None


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------

def export_kind(path: Path | str) -> str:
    """``raytrace``, ``wavefront`` or ``zernike`` from the export's first line."""
    from .importing import read_text

    text, _ = read_text(path)
    first = next((s.strip().lstrip("\ufeff") for s in text.splitlines() if s.strip().lstrip("\ufeff")), "")
    low = first.lower()
    if low.startswith("ray trace data"):
        return "raytrace"
    if "wavefront map" in low:
        return "wavefront"
    if "zernike" in low and "coefficient" in low:
        return "zernike"
    raise InputError(f"{path}: not an OpticStudio Ray Trace Data, Wavefront Map or Zernike coefficient "
                     f"listing (first line {first[:60]!r})")


def zemax_pupil_coordinates(n: int) -> np.ndarray:
    """Normalized pupil coordinate of each of the ``n`` columns (and flipped rows) of an OpticStudio
    wavefront map: ``(k - n//2) * 2 / (n - 2)`` (module docstring)."""
    if n < 4:
        raise InputError(f"a wavefront map of {n} x {n} points is too small")
    return (np.arange(n) - n // 2) * (2.0 / (n - 2))


def without_apertures(system: OpticalSystem) -> OpticalSystem:
    """A copy of ``system`` with every surface's apertures removed."""
    return system.with_changes(surfaces=tuple(replace(s, apertures=()) for s in system.surfaces))


def _with_stop(system: OpticalSystem, conv: Convention) -> OpticalSystem:
    if conv.stop is None and conv.stop_radius_mm is None:
        return system
    k = system.stop if conv.stop is None else system.resolve_surface(conv.stop)
    surf = system.surfaces[k]
    if conv.stop_radius_mm is not None:
        surf = replace(surf, semi_diameter=float(conv.stop_radius_mm))
    sysm = system.with_surface(k, surf).with_changes(stop=k)
    from .model import SystemAperture

    return sysm.with_changes(aperture=SystemAperture("float", 0.0))


# --------------------------------------------------------------------------------------------
# ray traces
# --------------------------------------------------------------------------------------------

@dataclass
class RayRow:
    """One ray at one matched surface: Zemax value, surfvar value (both in Zemax's frame)."""

    ray: int
    zemax_surface: int
    label: str
    zemax_position: np.ndarray
    surfvar_position: np.ndarray
    zemax_direction: np.ndarray
    surfvar_direction: np.ndarray
    sign: float
    zemax_path: float
    surfvar_path: float

    @property
    def d_position(self) -> np.ndarray:
        return self.surfvar_position - self.zemax_position

    @property
    def d_direction(self) -> np.ndarray:
        return self.surfvar_direction - self.sign * self.zemax_direction

    @property
    def d_path(self) -> float:
        """|surfvar path| - |Zemax path| (mm); NaN on the first matched surface of a ray."""
        return abs(self.surfvar_path) - abs(self.zemax_path)

    def to_json(self) -> dict:
        f = lambda a: [float(v) for v in a]  # noqa: E731
        return {"ray": self.ray, "zemax_surface": self.zemax_surface, "label": self.label,
                "zemax_xyz_mm": f(self.zemax_position), "surfvar_xyz_mm": f(self.surfvar_position),
                "d_xyz_mm": f(self.d_position), "zemax_cosines": f(self.zemax_direction),
                "surfvar_cosines": f(self.surfvar_direction), "sign": self.sign,
                "d_cosines": f(self.d_direction), "zemax_path_mm": _num(self.zemax_path),
                "surfvar_path_mm": _num(self.surfvar_path), "d_path_mm": _num(self.d_path)}


@dataclass
class RayTraceComparison:
    source: str
    convention: Convention
    rays: list                 # per ray: dict(hx, hy, px, py, wavelength_um, field_deg, pupil)
    rows: list[RayRow]
    unmatched: list[int]       # Zemax surfaces without a surfvar counterpart (listed, not compared)
    mismatch: list = field(default_factory=list)   # why the export describes another system (check_match)

    @property
    def max_position_error(self) -> float:
        return max(float(np.abs(r.d_position).max()) for r in self.rows)

    @property
    def max_direction_error(self) -> float:
        return max(float(np.abs(r.d_direction).max()) for r in self.rows)

    @property
    def max_path_error(self) -> float:
        return max((abs(r.d_path) for r in self.rows if math.isfinite(r.d_path)), default=math.nan)

    def to_json(self) -> dict:
        return {"kind": "raytrace", "source": self.source, "convention": self.convention.to_json(),
                "mismatch": list(self.mismatch),
                "rays": self.rays, "max_d_xyz_mm": self.max_position_error,
                "max_d_cosines": self.max_direction_error, "max_d_path_mm": self.max_path_error,
                "unmatched_zemax_surfaces": self.unmatched, "rows": [r.to_json() for r in self.rows]}


def compare_raytrace(system: OpticalSystem, export, convention: Convention | None = None,
                     source: str = "") -> RayTraceComparison:
    """Trace every ray of a Ray Trace Data export (``ZemaxRayTrace``) through ``system``.

    Returns per (ray, matched surface) the Zemax and surfvar intercepts and directions in Zemax's
    frame, and the path lengths between consecutive matched surfaces.
    """
    from .tracer import RayState, launch_rays, propagate

    t = export.table
    conv = convention or find_convention(export.lens_files[0] if export.lens_files else "")
    if t.frame != "global":
        raise AnalysisError(f"{source}: only exports in global coordinates can be compared")
    sysm = _with_stop(without_apertures(system), conv)
    labels = {s.label: k for k, s in enumerate(sysm.surfaces)}
    missing = [lab for _, lab in conv.surfaces if lab not in labels]
    if missing:
        raise AnalysisError(f"{source}: convention {conv.name!r} names surfaces the system does not have: "
                            f"{', '.join(missing)}")
    zsurf = [int(v) for v in t.surfaces]
    pairs = [(z, lab) for z, lab in conv.surfaces if z in zsurf]
    unmatched = [z for z in zsurf if z not in dict(conv.surfaces) and z != 0]
    ax = np.array(conv.axes)
    rows: list[RayRow] = []
    rays = []
    img = len(sysm.surfaces) - 1
    for i in range(t.n_rays):
        hx, hy = (float(v) for v in t.field[i])
        px, py = (float(v) for v in t.pupil[i])
        wl = float(t.wavelength_um[i])
        indices = sysm.indices(wl)
        fx, fy = ax[0] * hx * conv.max_field_deg, ax[1] * hy * conv.max_field_deg
        rec: dict = {}
        if conv.launch == "first-surface":
            j1 = next(j for j, z in enumerate(zsurf) if z != 0)
            p0 = conv.from_zemax(t.positions[i, j1])
            # the printed object-space cosines; in surfvar object space light travels toward +z
            # (from the field angles, which the file prints only to 10 decimals as cosines)
            if conv.max_field_deg:
                d_obj = np.array([math.tan(math.radians(fx)), math.tan(math.radians(fy)), 1.0])
            else:
                l0, m0, n0 = t.directions[i, 0]
                d_obj = np.array([ax[0] * l0, ax[1] * m0, abs(n0)])
            d_obj = d_obj / np.linalg.norm(d_obj)
            st = RayState(*(np.array([v]) for v in (*p0, *d_obj)), np.array([float(p0 @ d_obj)]),
                          np.zeros(1, np.int8), np.full(1, -1, np.int32), 0, float(indices[0]))
            launch = {"start_mm": [float(v) for v in p0], "direction": [float(v) for v in d_obj]}
        else:
            st = launch_rays(sysm, np.array([fx]), np.array([fy]), np.array([ax[0] * px]), np.array([ax[1] * py]),
                             indices=indices)
            launch = {"field_deg": [fx, fy], "pupil": [float(ax[0] * px), float(ax[1] * py)],
                      "stop": sysm.surfaces[sysm.stop].label}
        propagate(sysm, st, img, indices=indices, record=rec)
        if st.status[0] != 0:
            raise AnalysisError(f"{source}: ray {i + 1} (Hx {hx:g}, Hy {hy:g}, Px {px:g}, Py {py:g}) was lost at "
                                f"surface {int(st.where[0])} ({sysm.surfaces[int(st.where[0])].label})")
        rays.append({"hx": hx, "hy": hy, "px": px, "py": py, "wavelength_um": wl, **launch})
        prev_k = 0
        prev_j = 0
        for z, lab in pairs:
            k = labels[lab]
            j = zsurf.index(z)
            fr = sysm.frames[k]
            r = rec[k]
            p = conv.to_zemax(fr.to_global(np.array([r["x"][0], r["y"][0], r["z"][0]])))
            d = fr.vectors_to_global(np.array([r["l"][0], r["m"][0], r["n"][0]])) * ax
            dz = t.directions[i, j]
            sign = 1.0 if float(d @ dz) >= 0 else -1.0
            if prev_k:
                sv_path = float(sum(rec[q]["t"][0] for q in range(prev_k + 1, k + 1) if q in rec))
                zx_path = float(np.nansum(export.path_length[i, prev_j + 1:j + 1]))
            else:             # the first matched surface: the two launches start at different points
                sv_path = zx_path = math.nan
            rows.append(RayRow(i, z, lab, t.positions[i, j].copy(), p, dz.copy(), d, sign, zx_path, sv_path))
            prev_k, prev_j = k, j
    return RayTraceComparison(source, conv, rays, rows, unmatched)


# --------------------------------------------------------------------------------------------
# wavefronts
# --------------------------------------------------------------------------------------------

def surfvar_wavefront(system: OpticalSystem, field_deg: tuple[float, float], wavelength_um: float,
                      px: np.ndarray, py: np.ndarray, apertures: bool = False):
    """Chief-referenced OPD (waves) of rays at normalized stop points (px, py) for one field.

    Returns ``(w, valid)``; with ``apertures=False`` the system's apertures are removed first.
    """
    from .tracer import launch_rays, propagate, stop_radius
    from .wavefront import exit_pupil, opd_to_reference

    sysm = system if apertures else without_apertures(system)
    indices = sysm.indices(wavelength_um)
    radius = stop_radius(sysm, indices)
    fx, fy = float(field_deg[0]), float(field_deg[1])
    ref = exit_pupil(without_apertures(sysm), [fx], [fy], indices=indices, radius=radius)[0]
    n = px.size
    st = launch_rays(sysm, np.full(n, fx), np.full(n, fy), px, py, indices=indices, radius=radius)
    propagate(sysm, st, len(sysm.surfaces) - 1, indices=indices)
    w = opd_to_reference(ref, st.positions(), st.directions(), st.opl, wavelength_um)
    valid = st.valid & np.isfinite(w)
    return np.where(valid, w, np.nan), valid, ref


def _stats(w: np.ndarray, px: np.ndarray, py: np.ndarray) -> dict:
    """Equal-weight PV/RMS (piston removed) to chief and after removing the least-squares tilt."""
    A = np.stack([np.ones_like(w), px, py], axis=-1)
    coef, *_ = np.linalg.lstsq(A, w, rcond=None)
    res = w - A @ coef
    return {"pv_to_chief": float(w.max() - w.min()), "rms_to_chief": float(w.std()),
            "pv_to_centroid": float(res.max() - res.min()), "rms_to_centroid": float(res.std()),
            "tilt_x": float(coef[1]), "tilt_y": float(coef[2])}


def _listing_field(values: tuple[float, ...], conv: Convention) -> tuple[float, float]:
    fx, fy = (0.0, values[0]) if len(values) == 1 else (values[0], values[1])
    return conv.axes[0] * fx, conv.axes[1] * fy


@dataclass
class WavefrontComparison:
    source: str
    convention: Convention
    field_deg: tuple[float, float]
    wavelength_um: float
    n_points: int
    stride: int
    tilt_removed: bool
    zemax_coefficients: np.ndarray
    surfvar_coefficients: np.ndarray
    zemax_stats: dict            # the header's PV/RMS
    surfvar_stats: dict          # the same quantity from surfvar over the same points
    pointwise_rms: float
    pointwise_max: float
    exit_pupil_distance_mm: float
    exit_pupil_diameter_mm: float | None
    mismatch: list = field(default_factory=list)

    @property
    def max_coefficient_error(self) -> float:
        """max |Δ| over j >= 4."""
        return float(np.abs(self.surfvar_coefficients[3:] - self.zemax_coefficients[3:]).max())

    def to_json(self) -> dict:
        return {"kind": "wavefront", "source": self.source, "convention": self.convention.name,
                "mismatch": list(self.mismatch),
                "field_deg": list(self.field_deg), "wavelength_um": self.wavelength_um,
                "n_points": self.n_points, "stride": self.stride, "tilt_removed": self.tilt_removed,
                "zernike": [{"j": j + 1, "zemax": float(a), "surfvar": float(b), "diff": float(b - a)}
                            for j, (a, b) in enumerate(zip(self.zemax_coefficients, self.surfvar_coefficients))],
                "max_d_zernike_j4": self.max_coefficient_error,
                "zemax": self.zemax_stats, "surfvar": self.surfvar_stats,
                "pointwise_rms_waves": self.pointwise_rms, "pointwise_max_waves": self.pointwise_max,
                "surfvar_exit_pupil_distance_mm": self.exit_pupil_distance_mm,
                "zemax_exit_pupil_diameter_mm": self.exit_pupil_diameter_mm}


def _map_points(listing, stride: int):
    n_rows, n_cols = listing.grid.shape
    if n_rows != n_cols:
        raise AnalysisError(f"{listing.source}: only square wavefront maps are supported ({n_cols} x {n_rows})")
    x = zemax_pupil_coordinates(n_cols)
    X, Y = np.meshgrid(x, x)
    sel = listing.mask.copy()
    if stride > 1:
        sub = np.zeros_like(sel)
        sub[::stride, ::stride] = True
        sel &= sub
    return X[sel], Y[sel], listing.grid[sel]


def compare_wavefront_map(system: OpticalSystem, listing, convention: Convention, n_terms: int = 37,
                          stride: int = 1) -> WavefrontComparison:
    """Compare a Wavefront Map listing (``WavefrontMapListing``) with surfvar's wavefront at the
    same field and wavelength over Zemax's own mask (every ``stride``-th row and column)."""
    from .wavefront import fit_zernike

    fld = _listing_field(listing.field, convention)
    sysm = _with_stop(system, convention)
    px, py, g = _map_points(listing, stride)
    w, valid, ref = surfvar_wavefront(sysm, fld, listing.wavelength_um, px, py)
    if not valid.all():
        raise AnalysisError(f"{listing.source}: {int((~valid).sum())} of {valid.size} rays inside Zemax's mask "
                            "were lost by surfvar")
    tilt = listing.tilt_removed is not None
    zs, ss = _stats(g, px, py), _stats(w, px, py)
    key = "to_centroid" if tilt else "to_chief"
    zh = {f"pv_{key}": listing.pv, f"rms_{key}": listing.rms}
    sh = {f"pv_{key}": ss[f"pv_{key}"], f"rms_{key}": ss[f"rms_{key}"]}
    cz = fit_zernike(px, py, g, n_terms)
    cs = fit_zernike(px, py, w, n_terms)
    dw = w - g
    if tilt:
        A = np.stack([np.ones_like(w), px, py], axis=-1)
        dw = dw - A @ np.linalg.lstsq(A, dw, rcond=None)[0]
    else:
        dw = dw - dw.mean()
    return WavefrontComparison(listing.source, convention, fld, listing.wavelength_um, int(px.size), stride, tilt,
                               cz, cs, {**zh, "grid": zs}, {**sh, "all": ss}, float(dw.std()),
                               float(np.abs(dw).max()), float(ref.radius), listing.exit_pupil_diameter_mm)


@dataclass
class ZernikeComparison:
    source: str
    convention: Convention
    field_deg: tuple[float, float]
    wavelength_um: float
    domain: str
    n_points: int
    zemax_coefficients: np.ndarray
    surfvar_coefficients: np.ndarray
    zemax_stats: dict
    surfvar_stats: dict
    mismatch: list = field(default_factory=list)

    def max_coefficient_error(self, j_min: int = 4) -> float:
        return float(np.abs(self.surfvar_coefficients[j_min - 1:] - self.zemax_coefficients[j_min - 1:]).max())

    def to_json(self) -> dict:
        return {"kind": "zernike", "source": self.source, "convention": self.convention.name,
                "mismatch": list(self.mismatch),
                "field_deg": list(self.field_deg), "wavelength_um": self.wavelength_um, "domain": self.domain,
                "n_points": self.n_points,
                "zernike": [{"j": j + 1, "zemax": float(a), "surfvar": float(b), "diff": float(b - a)}
                            for j, (a, b) in enumerate(zip(self.zemax_coefficients, self.surfvar_coefficients))],
                "max_d_zernike_j4": self.max_coefficient_error(4),
                "max_d_zernike_j11": self.max_coefficient_error(11),
                "zemax": self.zemax_stats, "surfvar": self.surfvar_stats}


def compare_zernike_listing(system: OpticalSystem, listing, convention: Convention, mask_from=None,
                            grid: int = 256) -> ZernikeComparison:
    """Compare a Zernike Standard listing (``ZernikeListing``) with surfvar's chief-referenced
    wavefront fitted with the same number of Noll terms.

    The pupil points are those of ``mask_from`` (a ``WavefrontMapListing`` of the same field and
    wavelength: OpticStudio integrates the listing's rays over the same grid) when given, else a
    ``grid`` x ``grid`` square grid over the stop with the rays the system's apertures pass.
    """
    from .wavefront import fit_zernike

    if listing.kind and listing.kind != "standard":
        raise AnalysisError(f"{listing.source}: only Zernike Standard (Noll) listings can be compared, "
                            f"this one is {listing.kind}")
    fld = _listing_field(listing.field, convention)
    sysm = _with_stop(system, convention)
    if mask_from is not None:
        px, py, _ = _map_points(mask_from, 1)
        w, valid, _ = surfvar_wavefront(sysm, fld, listing.wavelength_um, px, py)
        domain = f"mask of {Path(mask_from.source).name}"
    else:
        x = zemax_pupil_coordinates(grid)
        X, Y = np.meshgrid(x, x)
        inside = X ** 2 + Y ** 2 <= 1.0
        px, py = X[inside], Y[inside]
        w, valid, _ = surfvar_wavefront(sysm, fld, listing.wavelength_um, px, py, apertures=True)
        domain = f"{grid} x {grid} grid, rays passing the system's apertures"
    px, py, w = px[valid], py[valid], w[valid]
    cs = fit_zernike(px, py, w, listing.n_terms)
    ss = _stats(w, px, py)
    zs = {"pv_to_chief": listing.pv_to_chief, "pv_to_centroid": listing.pv_to_centroid,
          "rms_to_chief": listing.rms_rays.get("to_chief"), "rms_to_centroid": listing.rms_rays.get("to_centroid")}
    return ZernikeComparison(listing.source, convention, fld, listing.wavelength_um, domain, int(px.size),
                             np.asarray(listing.coefficients, float), cs, zs, ss)


# --------------------------------------------------------------------------------------------
# is it the same system at all?
# --------------------------------------------------------------------------------------------

#: A ray landing farther than this from OpticStudio's point on the last matched surface (mm) says
#: the export was made from another system (the same system agrees to ~1e-6 mm,
#: tests/test_zemax_agreement.py).
MISMATCH_IMAGE_MM = 0.01
#: The same for a wavefront map: the pointwise difference RMS (waves; the same system: ~1e-6).
MISMATCH_WAVES_RMS = 0.01
#: And for a Zernike listing: the largest coefficient difference, j >= 4 (waves; the same system:
#: ≤ 3e-3 on a 256 x 256 grid without the map's mask).
MISMATCH_ZERNIKE_WAVES = 0.05


def _field_extent(system: OpticalSystem) -> float:
    """The largest |field| of the system's own fields (degrees; 0 when the file gives none but the axis)."""
    if getattr(system, "field_type", "angle") != "angle":
        return math.nan
    return max((math.hypot(f.x, f.y) for f in system.fields), default=0.0)


def check_match(system: OpticalSystem, result, check_wavelength: bool = True) -> list[str]:
    """Why ``result`` (a comparison of ``system`` with an export) says the export was made from
    another system; empty when nothing does. A difference this size is not an inaccuracy of either
    program: the same system agrees to ~1e-6 mm and ~1e-6 waves.

    * wavelength: the export's is none of the system's (``check_wavelength``; a batoid file states
      none, so its assumed wavelength is no evidence);
    * field: the export's field lies beyond the system's own fields (by more than 5 %; systems
      whose file gives only the axis are not checked);
    * surface count: a ray-trace export ends before the last surface the convention maps;
    * image point: a ray lands farther than :data:`MISMATCH_IMAGE_MM` from OpticStudio's point on
      the last matched surface (the chief ray's image point when the export traces it);
    * wavefront: the pointwise difference RMS of a map above :data:`MISMATCH_WAVES_RMS`, or a
      Zernike coefficient (j >= 4) off by more than :data:`MISMATCH_ZERNIKE_WAVES`.
    """
    out: list[str] = []
    wls = [float(w.um) for w in getattr(system, "wavelengths", ())]
    ext = _field_extent(system)

    def wavelength(um: float, what: str) -> None:
        if check_wavelength and wls and not any(math.isclose(um, w, rel_tol=1e-6, abs_tol=1e-7) for w in wls):
            out.append(f"wavelength: the export is at {um:g} µm, none of the system's ({', '.join(f'{w:g}' for w in wls)} "
                       f"µm){what}")

    def field_check(fx: float, fy: float) -> None:
        r = math.hypot(fx, fy)
        if math.isfinite(ext) and ext > 0 and r > 1.05 * ext + 1e-9:
            out.append(f"field: the export's field ({fx:.4g}°, {fy:.4g}°) lies beyond the system's own fields "
                       f"(largest {ext:.4g}°)")

    if isinstance(result, RayTraceComparison):
        for um in sorted({float(r["wavelength_um"]) for r in result.rays}):
            wavelength(um, "")
        for r in result.rays:
            if "field_deg" in r:
                field_check(*r["field_deg"])
        conv_last = max((z for z, _ in result.convention.surfaces), default=0)
        zmax = max([row.zemax_surface for row in result.rows] + list(result.unmatched) + [0])
        if result.rows and conv_last > zmax and conv_last not in {row.zemax_surface for row in result.rows}:
            out.append(f"surface count: the export lists surfaces up to {zmax}, the convention "
                       f"{result.convention.name!r} maps surface {conv_last}")
        if result.rows:
            last = max(row.zemax_surface for row in result.rows)
            for row in result.rows:
                if row.zemax_surface != last:
                    continue
                d = float(np.linalg.norm(row.d_position))
                if d > MISMATCH_IMAGE_MM:
                    ray = result.rays[row.ray]
                    chief = ray.get("px") == 0 and ray.get("py") == 0
                    out.append(f"image point: ray {row.ray + 1}{' (the chief ray)' if chief else ''} lands {d:.4g} mm "
                               f"from OpticStudio's point on surface {last} ({row.label}); the same system agrees to "
                               "~1e-6 mm")
    elif isinstance(result, WavefrontComparison):
        wavelength(result.wavelength_um, "")
        field_check(*result.field_deg)
        if result.pointwise_rms > MISMATCH_WAVES_RMS:
            out.append(f"wavefront: the maps differ by {result.pointwise_rms:.3g} λ RMS pointwise (Zemax RMS "
                       f"{result.zemax_stats.get('rms_to_centroid', result.zemax_stats.get('rms_to_chief', math.nan)):.4g} "
                       "λ); the same system agrees to ~1e-6 λ")
    elif isinstance(result, ZernikeComparison):
        wavelength(result.wavelength_um, "")
        field_check(*result.field_deg)
        d = result.max_coefficient_error(4)
        if d > MISMATCH_ZERNIKE_WAVES:
            out.append(f"wavefront: a Zernike coefficient (j >= 4) differs by {d:.3g} λ; the same system agrees to "
                       "~1e-3 λ")
    return out


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------

def compare_files(system: OpticalSystem, paths: Sequence[Path | str],
                  convention: str | Path | Convention | None = None, stride: int = 1,
                  check_wavelength: bool = True) -> list:
    """Compare ``system`` with every export in ``paths``; a Zernike listing uses the mask of a
    wavefront map of the same field and wavelength among ``paths`` when there is one.

    ``convention``: None (the built-in conventions, chosen by each export's lens file), a
    built-in short name (that one for every export), a :class:`Convention`, or the path of a
    convention file (its conventions, chosen by each export's lens file). Each result's
    ``mismatch`` lists why the export seems made from another system (:func:`check_match`;
    ``check_wavelength=False`` for a system file that states no wavelength of its own).
    """
    forced, table, origin = resolve_conventions(convention)
    from .importers.zemax_analysis import read_wavefront_map, read_zernike_listing
    from .importers.zemax_raytrace import read_zemax_raytrace

    loaded = []
    for p in paths:
        kind = export_kind(p)
        if kind == "raytrace":
            obj = read_zemax_raytrace(p)
            lens = obj.lens_files[0] if obj.lens_files else ""
        elif kind == "wavefront":
            obj = read_wavefront_map(p)
            lens = obj.lens_file
        else:
            obj = read_zernike_listing(p)
            lens = obj.lens_file
        loaded.append((kind, Path(p), obj, forced or find_convention(lens, conventions=table, origin=origin)))
    out = []
    for kind, p, obj, conv in loaded:
        if kind == "raytrace":
            out.append(compare_raytrace(system, obj, conv, source=str(p)))
        elif kind == "wavefront":
            out.append(compare_wavefront_map(system, obj, conv, stride=stride))
        else:
            mask = next((o for k, _, o, _ in loaded if k == "wavefront" and tuple(o.field) == tuple(obj.field)
                         and math.isclose(o.wavelength_um, obj.wavelength_um)), None)
            out.append(compare_zernike_listing(system, obj, conv, mask_from=mask))
    for r in out:
        r.mismatch = check_match(system, r, check_wavelength=check_wavelength)
    return out
