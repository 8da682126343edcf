"""A measured surface map: read it whatever its format, and place it in the surface's local frame.

:func:`read_measured` picks the reader from the file's content (MetroPro magic, HDF5 signature,
a Zemax Grid Sag header, a CODE V INT ``GRD`` line) or its suffix (``.csv``); :class:`Placement`
says where the map sits on the surface. A map's own coordinates (u, v) go to the local frame by

    (x, y) = centre + R(rotate) · F · ((u, v) − map centre),      F = diag(−1, 1) with flip_x

i.e. mirror the map about its vertical axis first (``--flip-x``), then turn it counter-clockwise
by ``rotate`` degrees about local +z, then put its centre (the middle of its grid) at ``centre``.
``centre`` defaults to where the file puts it (a Grid Sag file's xdec/ydec, a points CSV's
coordinates, a matrix CSV's ``centre_mm``) and, for a file that does not say (Zygo maps, INT, a
matrix without ``centre_mm``), to the centre of the beam footprint. The height is sag along local
+z; ``negate`` turns a map measured along −z around.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .grid import SurfaceMap

__all__ = ["Placement", "read_measured", "sample", "resample_local", "fill_nearest", "placed_extent", "FORMATS"]

FORMATS = ("metropro", "datx", "grid-sag", "codev-int", "csv")


@dataclass(frozen=True)
class Placement:
    centre_mm: tuple | None = None     # where the map's grid centre sits (local mm); None: see module doc
    rotate_deg: float = 0.0
    flip_x: bool = False
    negate: bool = False

    def describe(self) -> str:
        c = "file/footprint centre" if self.centre_mm is None else f"centre ({self.centre_mm[0]:g}, {self.centre_mm[1]:g}) mm"
        return (f"{c}, rotated {self.rotate_deg:g}°" + (", mirrored in x" if self.flip_x else "")
                + (", sign reversed" if self.negate else ""))


def _sniff(p: Path) -> str:
    try:
        with open(p, "rb") as fh:
            head = fh.read(4096)
    except OSError as exc:
        raise InputError(f"{p}: cannot read the measured map ({exc.strerror or exc})") from None
    from .zygo import HDF5_MAGIC, METROPRO_MAGIC

    if head[:4] in METROPRO_MAGIC:
        return "metropro"
    if head[:8] == HDF5_MAGIC:
        return "datx"
    suffix = p.suffix.lower()
    if suffix == ".csv":
        return "csv"
    text = head.decode("latin-1")
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("!"):
            continue
        if s.upper().startswith(("GRD", "ZFR")):
            return "codev-int"
        toks = s.split()
        if len(toks) == 7:
            try:
                [float(t) for t in toks]
                return "grid-sag"
            except ValueError:
                pass
    if suffix == ".int":
        return "codev-int"
    if suffix == ".dat":
        return "grid-sag"
    raise InputError(f"{p}: not a measured map surfvar reads (Zygo MetroPro .dat, Zygo .datx, Zemax Grid Sag .DAT, "
                     "CODE V .INT, CSV)")


def read_measured(path, units: str | None = None, pixel_mm: float | None = None,
                  wavelength_um: float | None = None) -> SurfaceMap:
    """The map in ``path`` as a SurfaceMap in mm (its own frame; ``meta["located"]`` tells whether
    its coordinates are already the surface's local frame). ``units`` applies to formats that do
    not state their height unit (CSV); a file that states it is read in its own unit."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    kind = _sniff(p)
    if kind == "csv":
        return read_csv(p, units, wavelength_um, pixel_mm)
    if units is not None:
        raise InputError(f"{p}: a {kind} file states its own height unit; --units is for CSV maps")
    if kind == "metropro":
        from .zygo import read_metropro

        return read_metropro(p, pixel_mm)
    if kind == "datx":
        from .zygo import read_datx

        return read_datx(p, pixel_mm)
    if kind == "grid-sag":
        return _read_grid_sag(p)
    return _read_int(p, pixel_mm)


def read_csv(p, units, wavelength_um, pixel_mm):
    from .csvmap import read_csv_map

    return read_csv_map(p, units=units, wavelength_um=wavelength_um, pixel_mm=pixel_mm)


def _read_grid_sag(p: Path) -> SurfaceMap:
    from .gridsag import read_grid_sag

    m = read_grid_sag(p)
    return SurfaceMap(m.x, m.y, m.z, m.zx, m.zy, m.zxy, meta={**m.meta, "located": True})


def _read_int(p: Path, pixel_mm) -> SurfaceMap:
    """A CODE V INT grid: placed by its ``! surfvar extent_mm:`` comment when it has one (and no
    ``--pixel`` is given), else a grid of step ``pixel_mm`` centred on the map centre."""
    from .codev_int import read_int

    if pixel_mm is None:
        try:
            m = read_int(p)
        except InputError as exc:
            if "extent" not in str(exc):
                raise
            raise InputError(f"{p}: a CODE V INT file has no lateral scale; give the grid step with --pixel MM") from None
        return SurfaceMap(m.x, m.y, m.z, meta={**m.meta, "located": True})
    m = read_int(p, extent=(-1.0, 1.0, -1.0, 1.0))
    x = (np.arange(m.nx) - (m.nx - 1) / 2.0) * float(pixel_mm)
    y = (np.arange(m.ny) - (m.ny - 1) / 2.0) * float(pixel_mm)
    return SurfaceMap(x, y, m.z, meta={**m.meta, "located": False, "pixel_mm": [float(pixel_mm)] * 2})


def _matrix(pl: Placement) -> np.ndarray:
    t = math.radians(pl.rotate_deg)
    R = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    F = np.diag([-1.0, 1.0]) if pl.flip_x else np.eye(2)
    return R @ F


def _centres(m: SurfaceMap, pl: Placement, default_centre):
    own = np.array([0.5 * (m.x[0] + m.x[-1]), 0.5 * (m.y[0] + m.y[-1])])
    if pl.centre_mm is not None:
        c = np.asarray(pl.centre_mm, float)
    elif m.meta.get("located"):
        c = own
    else:
        c = np.asarray(default_centre, float)
    return own, c


def _to_map(m: SurfaceMap, pl: Placement, default_centre, x, y):
    """Map coordinates (u, v) of local points (x, y)."""
    own, c = _centres(m, pl, default_centre)
    M = _matrix(pl)                     # local = c + M (uv - own)  ->  uv = own + M^T (local - c)
    dx, dy = np.asarray(x, float) - c[0], np.asarray(y, float) - c[1]
    u = own[0] + M[0, 0] * dx + M[1, 0] * dy
    v = own[1] + M[0, 1] * dx + M[1, 1] * dy
    return u, v


def sample(m: SurfaceMap, pl: Placement, default_centre, x, y, order: int = 3) -> np.ndarray:
    """The placed map's sag (mm, along local +z) at local points (x, y): cubic-spline interpolation
    (exact at the map's nodes) where every neighbour the interpolation leans on has data, NaN
    elsewhere (off the map, or next to a point without data)."""
    from scipy.ndimage import map_coordinates

    u, v = _to_map(m, pl, default_centre, x, y)
    ci = (u - m.x[0]) / (m.x[1] - m.x[0])
    cj = (v - m.y[0]) / (m.y[1] - m.y[0])
    coords = np.stack([np.ravel(cj), np.ravel(ci)])
    bad = ~np.isfinite(m.z)
    filled = fill_nearest(m.z) if bad.any() else m.z
    val = map_coordinates(filled, coords, order=order, mode="nearest", prefilter=True)
    nb = map_coordinates(bad.astype(float), coords, order=1, mode="constant", cval=1.0, prefilter=False)
    eps = 1e-9
    outside = (ci < -eps) | (ci > m.x.size - 1 + eps) | (cj < -eps) | (cj > m.y.size - 1 + eps)
    val = np.where((nb.reshape(np.shape(u)) > 1e-9) | outside.reshape(np.shape(u)), np.nan, val.reshape(np.shape(u)))
    return -val if pl.negate else val


def fill_nearest(z: np.ndarray) -> np.ndarray:
    from scipy.ndimage import distance_transform_edt

    bad = ~np.isfinite(z)
    if bad.all():
        return np.zeros_like(z)
    idx = distance_transform_edt(bad, return_distances=False, return_indices=True)
    return z[tuple(idx)]


def resample_local(m: SurfaceMap, pl: Placement, default_centre, bounds, step: float | None = None) -> SurfaceMap:
    """The placed map on an axis-aligned local grid covering ``bounds`` = (x0, x1, y0, y1) mm at the
    map's own step (or ``step``), NaN where it has no data. A rotation by a multiple of 90° with
    the same step lands on the map's own nodes, so the values are the file's."""
    s = float(step or min(abs(m.x[1] - m.x[0]), abs(m.y[1] - m.y[0])))
    x0, x1, y0, y1 = bounds
    own, c = _centres(m, pl, default_centre)
    # anchor the local grid on the map's first node (so a 90° placement reproduces the nodes)
    a = c + _matrix(pl) @ (np.array([m.x[0], m.y[0]]) - own)
    gx0 = a[0] + s * math.floor((x0 - a[0]) / s - 1)
    gy0 = a[1] + s * math.floor((y0 - a[1]) / s - 1)
    nx = int(math.ceil((x1 - gx0) / s)) + 2
    ny = int(math.ceil((y1 - gy0) / s)) + 2
    if nx * ny > 25_000_000:
        raise InputError(f"the measured map at {s:g} mm steps would need a {nx}×{ny} grid over the footprint")
    gx = gx0 + s * np.arange(nx)
    gy = gy0 + s * np.arange(ny)
    X, Y = np.meshgrid(gx, gy)
    Z = sample(m, pl, default_centre, X, Y)
    return SurfaceMap(gx, gy, Z, meta={**m.meta, "placement": pl.describe(), "located": True})


def placed_extent(m: SurfaceMap, pl: Placement, default_centre):
    """(xmin, xmax, ymin, ymax) of the placed map's corners in the local frame (mm)."""
    own, c = _centres(m, pl, default_centre)
    cs = np.array([[m.x[0], m.y[0]], [m.x[-1], m.y[0]], [m.x[0], m.y[-1]], [m.x[-1], m.y[-1]]]) - own
    P = c + cs @ _matrix(pl).T
    return float(P[:, 0].min()), float(P[:, 0].max()), float(P[:, 1].min()), float(P[:, 1].max())
