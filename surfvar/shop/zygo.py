"""Zygo interferometer maps as :class:`~surfvar.shop.grid.SurfaceMap`: MetroPro ``.dat`` through
SurfaceTopography, Mx ``.datx`` (HDF5) through h5py. Both are the optional extra ``surfvar[shop]``.

Layouts (docs/checking.md, FORMATS §9):

* **MetroPro .dat** (binary, big-endian): header (834 bytes for header formats 1 and 2, 4096 for 3),
  intensity (``ac_n_buckets × ac_height × ac_width`` uint16), then phase as int32
  ``cn_height × cn_width``, row-major; values ≥ 2147483640 are no data; height in metres =
  integer · S · O · W / R (S the interferometric scale factor, O the obliquity factor, W the
  wavelength in metres, R = 4096 / 32768 / 131072 for phase resolution 0 / 1 / 2), negated when
  the header's ``sign`` is set; ``lateral_res`` (m per pixel, 0 = unknown). SurfaceTopography's
  ``MetroProReader`` decodes all of this; this module only places the result.
* **Mx .datx** (HDF5): the height dataset under ``/Data/Surface/<key>`` (or the path the
  ``/MetaData`` table gives for Measurement → Surface), row-major, with attributes ``Unit``
  (``NanoMeters``, ``MicroMeters``, ``MilliMeters``, ``Meters``, ``Fringes``, ``Waves``, or the
  short forms ``nm``, ``um``/``µm``, ``mm``, ``m``), ``No Data``, ``Wavelength`` (m),
  ``Interferometric Scale Factor``, ``Obliquity Factor``, and ``X Converter`` / ``Y Converter``
  whose parameter list holds the metres per pixel at index 1. Fringes convert as
  value · S · O · W (as MetroPro's phase), Waves as value · W.

Orientation: the first stored row is the top of the map as the instrument displays it (+y), the
first column its left (−x); the :class:`SurfaceMap` returned has increasing x and y, centred on
the grid centre (its ``meta["located"]`` is False: where it sits on the surface is the user's
``--centre``, ``--rotate``, ``--flip-x``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .grid import SurfaceMap

__all__ = ["read_metropro", "read_datx", "is_metropro", "is_datx", "MISSING_EXTRA"]

MISSING_EXTRA = "pip install 'surfvar[shop]'"
METROPRO_MAGIC = (b"\x88\x1b\x03\x6f", b"\x88\x1b\x03\x70", b"\x88\x1b\x03\x71")
HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"

#: metres -> mm per unit name (SurfaceTopography's and Mx's spellings)
_LENGTH_MM = {"m": 1e3, "meters": 1e3, "mm": 1.0, "millimeters": 1.0, "µm": 1e-3, "um": 1e-3, "μm": 1e-3,
              "micrometers": 1e-3, "microns": 1e-3, "nm": 1e-6, "nanometers": 1e-6, "å": 1e-7, "angstroms": 1e-7}


def is_metropro(path) -> bool:
    with open(path, "rb") as fh:
        return fh.read(4) in METROPRO_MAGIC


def is_datx(path) -> bool:
    with open(path, "rb") as fh:
        return fh.read(8) == HDF5_MAGIC


def _grid(nx: int, ny: int, px_mm: float, py_mm: float):
    x = (np.arange(nx) - (nx - 1) / 2.0) * px_mm
    y = (np.arange(ny) - (ny - 1) / 2.0) * py_mm
    return x, y


def _pixel(path, what: str, file_pixel_mm, pixel_mm) -> float:
    if pixel_mm is not None:
        return float(pixel_mm)
    if file_pixel_mm is None or not np.isfinite(file_pixel_mm) or file_pixel_mm <= 0:
        raise InputError(f"{path}: the {what} states no lateral scale (pixel size 0); give it with --pixel MM")
    return float(file_pixel_mm)


def read_metropro(path, pixel_mm: float | None = None) -> SurfaceMap:
    """A Zygo MetroPro ``.dat`` file's phase map as heights (mm); ``pixel_mm`` overrides (or
    supplies, when the file's ``lateral_res`` is 0) the pixel size."""
    try:
        from SurfaceTopography import open_topography
    except ImportError:
        raise InputError(f"{path}: reading Zygo MetroPro .dat files needs SurfaceTopography ({MISSING_EXTRA})") from None
    p = Path(path)
    try:
        reader = open_topography(str(p), format="metropro")
        ch = reader.channels[0]
        kw = {}
        if ch.physical_sizes is None:
            pix = _pixel(p, "MetroPro header", None, pixel_mm)
            kw["physical_sizes"] = (ch.nb_grid_pts[0] * pix * 1e-3, ch.nb_grid_pts[1] * pix * 1e-3)
        topo = reader.topography(**kw)
    except InputError:
        raise
    except Exception as exc:     # the library's own format errors: one line, no traceback
        raise InputError(f"{p}: not a readable Zygo MetroPro .dat file ({type(exc).__name__}: {exc})") from None
    unit = str(topo.unit or "m")
    scale = _LENGTH_MM.get(unit.lower())
    if scale is None:
        raise InputError(f"{p}: SurfaceTopography reports heights in {unit!r}, not a length unit")
    h = topo.heights()
    z_file = np.ma.filled(np.ma.asarray(h, dtype=float), np.nan).T * scale   # (rows, cols), row 0 = top
    ny, nx = z_file.shape
    sx, sy = topo.physical_sizes
    px, py = sx * scale / nx, sy * scale / ny
    if pixel_mm is not None:
        px = py = float(pixel_mm)
    x, y = _grid(nx, ny, px, py)
    raw = ch.info.get("raw_metadata", {}) if isinstance(ch.info, dict) else {}
    wl = raw.get("wavelength_in")
    meta = {"format": "metropro", "source": str(p), "located": False, "pixel_mm": [px, py],
            "wavelength_um": float(wl) * 1e6 if wl else None, "unit_in_file": unit}
    return SurfaceMap(x, y, z_file[::-1].copy(), meta=meta)


def _attr(attrs, name, default=None):
    if name not in attrs:
        return default
    v = attrs[name]
    if isinstance(v, np.ndarray) and v.dtype.names is None:
        v = v.ravel()[0] if v.size else default
    elif isinstance(v, np.ndarray):
        v = v.ravel()[0]
    if isinstance(v, bytes):
        v = v.decode("utf-8", "replace")
    return v


def _converter_pixel_m(attrs, name):
    """Metres per pixel from an ``X Converter`` / ``Y Converter`` attribute (its parameter list,
    index 1), or None."""
    if name not in attrs:
        return None
    c = np.asarray(attrs[name]).ravel()
    if c.size == 0:
        return None
    rec = c[0]
    try:
        params = rec["Parameters"] if rec.dtype.names and "Parameters" in rec.dtype.names else rec[-1]
        params = np.asarray(params, float).ravel()
        return float(params[1]) if params.size > 1 else None
    except (TypeError, ValueError, IndexError, KeyError):
        return None


def _surface_dataset(h5, path):
    import h5py

    meta = h5.get("MetaData")
    if meta is not None and isinstance(meta, h5py.Dataset):
        table = {}
        for row in meta[()]:
            a, b, c = (v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v) for v in tuple(row)[:3])
            table.setdefault(a, {})[b] = c
        node = table.get("Root", {}).get("Measurement")
        node = table.get(node, {}).get("Surface") if node else None
        sp = table.get(node, {}).get("Path") if node else None
        if sp and sp in h5:
            return h5[sp]
    grp = h5.get("Data/Surface")
    if grp is not None and isinstance(grp, h5py.Group):
        keys = [k for k in grp if isinstance(grp[k], h5py.Dataset)]
        if keys:
            return grp[sorted(keys)[0]]
    raise InputError(f"{path}: an HDF5 file without a surface (no /Data/Surface/<key> dataset): not a Zygo .datx map")


def read_datx(path, pixel_mm: float | None = None) -> SurfaceMap:
    """A Zygo Mx ``.datx`` file's surface as heights (mm)."""
    try:
        import h5py
    except ImportError:
        raise InputError(f"{path}: reading Zygo .datx files needs h5py ({MISSING_EXTRA})") from None
    p = Path(path)
    try:
        h5 = h5py.File(p, "r")
    except OSError as exc:
        raise InputError(f"{p}: not a readable HDF5 (.datx) file ({exc})") from None
    with h5:
        ds = _surface_dataset(h5, p)
        a = ds.attrs
        raw = np.array(ds[()], dtype=float)
        if raw.ndim != 2 or min(raw.shape) < 2:
            raise InputError(f"{p}: surface dataset {ds.name} has shape {raw.shape}, expected a 2-D map")
        unit = str(_attr(a, "Unit", "") or "").strip()
        nodata = _attr(a, "No Data")
        wl_m = _attr(a, "Wavelength")
        S = _attr(a, "Interferometric Scale Factor", 1.0)
        O = _attr(a, "Obliquity Factor", 1.0)
        pxm, pym = _converter_pixel_m(a, "X Converter"), _converter_pixel_m(a, "Y Converter")
    bad = ~np.isfinite(raw)
    if nodata is not None and np.isfinite(float(nodata)):
        bad |= raw == float(nodata)
    ul = unit.lower()
    if ul in _LENGTH_MM:
        scale = _LENGTH_MM[ul]
    elif ul in ("fringes", "waves"):
        if wl_m is None or not float(wl_m) > 0:
            raise InputError(f"{p}: heights in {unit} but no Wavelength attribute")
        scale = float(wl_m) * 1e3 * (float(S) * float(O) if ul == "fringes" else 1.0)
    else:
        raise InputError(f"{p}: surface Unit {unit!r} not understood (expected NanoMeters, MicroMeters, "
                         "MilliMeters, Meters, Fringes or Waves)")
    z_file = np.where(bad, np.nan, raw * scale)
    ny, nx = z_file.shape
    px = _pixel(p, "X Converter", None if pxm is None else pxm * 1e3, pixel_mm)
    py = _pixel(p, "Y Converter", None if pym is None else pym * 1e3, pixel_mm) if pixel_mm is None else px
    x, y = _grid(nx, ny, px, py)
    meta = {"format": "datx", "source": str(p), "located": False, "pixel_mm": [px, py],
            "wavelength_um": float(wl_m) * 1e6 if wl_m else None, "unit_in_file": unit}
    return SurfaceMap(x, y, z_file[::-1].copy(), meta=meta)
