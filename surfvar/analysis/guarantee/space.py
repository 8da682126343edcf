"""The space a guaranteed band lives in, per analysed surface: the map grid over the beam footprint
and the error basis orthonormal over it with uniform area weight (:class:`surfvar.api.ClassSpace`).

* **Footprint.** The map grid is a square grid over the footprint's enclosing circle (the
  normalization circle of the basis), masked to the union over the check fields of each field's
  beam outline on the surface — from the check set's own rim rays (twice as many per field as the
  analysis pupil's, and the mid fields) — and then dilated by one grid cell. That region, published
  with the maps, is where an error must lie between them; it holds every check ray's hit and the
  beam edge between rim rays (checked: :func:`footprint_space` raises if a check hit falls outside).
* **Uniform basis.** The basis's columns are orthonormal over the grid points (uniform area
  weight): piston and tilt are then removed as an optician's software removes them from a measured
  map — a least-squares fit uniform over the aperture — and the RMS height of an error is the norm
  of its coefficients.
"""
from __future__ import annotations

import numpy as np

from ...api import ClassSpace, ErrorSurface, Footprint, orthonormalize
from ...errors import AnalysisError, InputError

__all__ = ["ALIGNMENTS", "footprint_space", "grid_space", "free_columns", "band_space", "GRID_N"]

ALIGNMENTS = ("none", "piston", "piston-tilt")
GRID_N = 101          # map grid points per side over the footprint's enclosing circle


def free_columns(alignment: str) -> tuple:
    if alignment not in ALIGNMENTS:
        raise InputError(f"alignment {alignment!r} unknown; choose one of {', '.join(ALIGNMENTS)}")
    return {"none": (), "piston": (0,), "piston-tilt": (0, 1, 2)}[alignment]


def _check_alignment_columns(err: ErrorSurface, free: tuple) -> None:
    """The columns the alignment removes must be piston, x tilt and y tilt."""
    t = np.linspace(0, 2 * np.pi, 13)[:-1]
    r = np.array([0.2, 0.5, 0.8])
    R, Tt = np.meshgrid(r, t)
    u, v = (R * np.cos(Tt)).ravel(), (R * np.sin(Tt)).ravel()
    x, y = err.footprint.denormalize(u, v)
    B = err.design(x, y, derivatives=False)[0]
    lin = np.stack([np.ones_like(u), u, v], axis=-1)
    for j in free:
        col = B[:, j]
        fit = lin[:, : j + 1] @ np.linalg.lstsq(lin[:, : j + 1], col, rcond=None)[0]
        if not np.linalg.norm(col) > 0 or np.linalg.norm(col - fit) > 1e-6 * np.linalg.norm(col):
            raise AnalysisError(f"basis {getattr(err.basis, 'name', '?')!r}: its term {j + 1} is not "
                                f"{['piston', 'x tilt', 'y tilt'][j]}, so the guaranteed envelope cannot treat it "
                                "as alignment; use a basis that starts with piston and tilt (zernike, xy-polynomial)")


def grid_space(err: ErrorSurface, X, Y, mask, alignment: str, options=None) -> ClassSpace:
    """The :class:`ClassSpace` of an error surface already orthonormal over the grid ``(X, Y,
    mask)`` (a band file's ``error_surface`` and ``space``): designs, alignment columns, hull."""
    xg, yg = X[mask], Y[mask]
    free = free_columns(alignment)
    _check_alignment_columns(err, free)
    B, Bx, By = err.design(xg, yg)
    return ClassSpace(err, xg, yg, B, Bx, By, free, float(X[0, 1] - X[0, 0]), _hull(err, X, Y, mask),
                      2.0 * err.footprint.radius, dict(options or {}))


def _hull(err, X, Y, mask):
    """Designs at the grid points of the footprint's convex hull, or None when the footprint is
    convex to 1 % of its points."""
    try:
        from matplotlib.path import Path
        from scipy.spatial import ConvexHull

        pts = np.column_stack([X[mask], Y[mask]])
        hv = ConvexHull(pts).vertices
        poly = Path(pts[hv])
        inside = poly.contains_points(np.column_stack([X.ravel(), Y.ravel()]), radius=1e-9).reshape(X.shape)
        extra = inside & ~mask
        if extra.sum() > 0.01 * mask.sum():
            hmask = mask | inside
            hb, hbx, hby = err.design(X[hmask], Y[hmask])
            return (X[hmask], Y[hmask], hb, hbx, hby)
    except Exception:            # a degenerate footprint (a line): no hull, the footprint itself
        return None
    return None


def footprint_space(basis, footprint: Footprint, cr, si: int, alignment: str, options=None,
                    n: int = GRID_N) -> ClassSpace:
    """The :class:`ClassSpace` of analysed surface ``si`` (index into ``cr.surfaces``) of the
    check rays ``cr``: map grid, uniform basis, alignment columns, convex hull."""
    from scipy.ndimage import binary_dilation

    from ...footprint import beam_footprint_mask

    sr = cr.surfaces[si]
    fp = footprint
    g = np.linspace(-1.0, 1.0, int(n))
    U, V = np.meshgrid(g, g)
    X = fp.cx + fp.radius * U
    Y = fp.cy + fp.radius * V
    r = np.hypot(cr.px, cr.py)
    rim = np.abs(r - 1.0) <= 1e-12
    angle = np.arctan2(cr.py, cr.px)
    mask = beam_footprint_mask(sr.x, sr.y, cr.field, X, Y, rim=rim, pupil_angle=angle)
    mask = binary_dilation(mask, structure=np.ones((3, 3), bool))
    spacing = float(X[0, 1] - X[0, 0])
    # every check hit must be inside the (dilated) footprint: its grid cell is masked
    iu = np.clip(np.round((sr.x - X[0, 0]) / spacing).astype(int), 0, n - 1)
    iv = np.clip(np.round((sr.y - Y[0, 0]) / spacing).astype(int), 0, n - 1)
    outside = ~mask[iv, iu]
    if outside.any():
        raise AnalysisError(f"surface {sr.k}: {int(outside.sum())} check-ray hits fall outside the footprint mask "
                            "(the map grid is too coarse for the beam; report this)")
    T = orthonormalize(basis, fp, X[mask], Y[mask], drop=True)
    err = ErrorSurface(basis, fp, T)
    return grid_space(err, X, Y, mask, alignment, options), (X, Y, mask)


def band_space(band_file: dict, options=None):
    """``(ClassSpace, (X, Y, mask))`` of a guaranteed band file (its ``error_surface`` and
    ``space``): the space the band's class was bound in, rebuilt bit for bit."""
    es = band_file["error_surface"]
    err = ErrorSurface.from_dict(es["upper"] if "upper" in es else es["basis"])
    err = err.with_coefficients(np.zeros(err.n_coefficients))
    sp = band_file["space"]
    n = int(sp["grid_n"])
    fp = err.footprint
    g = np.linspace(-1.0, 1.0, n)
    U, V = np.meshgrid(g, g)
    X, Y = fp.cx + fp.radius * U, fp.cy + fp.radius * V
    mask = unpack_mask(sp["mask"], n)
    return grid_space(err, X, Y, mask, sp["alignment"], options), (X, Y, mask)


def pack_mask(mask: np.ndarray) -> str:
    """A boolean grid mask as base64 of its packed bits (row-major)."""
    import base64

    return base64.b64encode(np.packbits(np.asarray(mask, bool).ravel()).tobytes()).decode("ascii")


def unpack_mask(text: str, n: int) -> np.ndarray:
    """Inverse of :func:`pack_mask` for an n×n grid."""
    import base64

    bits = np.unpackbits(np.frombuffer(base64.b64decode(text), dtype=np.uint8))[: n * n]
    return bits.astype(bool).reshape(n, n)


def bound_class(class_dict: dict, band_file: dict):
    """A guaranteed band's admissible class rebound on its own space from its band file
    (``error_class`` and ``space``): the same bits in every process, and what ``surfvar check``
    measures a map with."""
    from ... import registry

    opts = dict(class_dict.get("options") or {})
    space, _ = band_space(band_file, opts)
    return registry.get_class(class_dict["name"]).bind(space, float(class_dict["lo"]), float(class_dict["hi"]), opts)
