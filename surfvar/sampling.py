"""Pupil and field sampling grids.

Pupil coordinates ``(px, py)`` are normalized on the unit disk; the tracer maps them onto the stop
surface (its local x, y over its semi-diameter, DESIGN.md §2). Every pupil grid carries area
weights that sum to 1, so ``sum(w * f)`` is the pupil mean of ``f`` (the RMS over a polar grid
needs them: its points crowd towards the centre).

Grids
-----
``polar:NAxNR`` (:func:`polar_grid`)
    The paper's radial sampling: the centre ray first (index 0, the chief ray), then ``NR`` rings
    at ``r_i = i / NR`` (i = 1..NR, so the rim r = 1 *is* sampled and PV sees the edge), ``NA``
    points per ring at angles ``2π j / NA`` starting on +x. Points are ordered ring by ring,
    angle fastest. Weights are the areas of the rings' cells: ring i owns the annulus
    ``[r_i − h/2, r_i + h/2]`` (h = 1/NR; the rim ring owns ``[1 − h/2, 1]``, the centre the disk
    ``r < h/2``), split equally among its points. For the interior rings this is the trapezoid
    rule in r with the Jacobian r (weight ∝ r_i h); the cells tile the disk, so the weights sum
    to 1 exactly. The rule integrates any polynomial in x, y of degree < NA exactly in angle; in
    radius its error is O(h²): the pupil mean of r² comes out as 1/2 + h²/4 (exactly), i.e.
    2.5e-4 relative for ``polar:45x45``; mean x² 1/4 + 6.2e-5, mean r⁴ 1/3 + 2.9e-4 (see
    tests/test_sampling.py).
``square:N`` (:func:`square_grid`)
    N × N points on [-1, 1]² (edges included), those with r <= 1 kept, equal weights. N odd
    includes the centre (then it is put first, at index 0). The staircase edge makes disk means
    less accurate than the polar rule (``square:65``: mean r² = 1/2 − 1.2e-3).
``hex:N`` (:func:`hexapolar_grid`)
    Zemax's hexapolar grid: the centre plus rings i = 1..N at r = i/N with 6 i points each
    (starting on +x), weights by ring cell area as for the polar grid.

Fields (:class:`FieldGrid`) are in the system's field units (degrees or mm, ``kind`` says which).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = [
    "PupilGrid", "polar_grid", "square_grid", "hexapolar_grid", "parse_pupil", "PUPIL_FORMS",
    "FieldGrid", "field_grid", "parse_fields", "FIELD_FORMS", "pupil_map",
]

PUPIL_FORMS = "'polar:NAxNR' (angles x radii, e.g. polar:45x45), 'square:N' (e.g. square:65), 'hex:N' (rings, e.g. hex:6)"
FIELD_FORMS = ("'system' (the system's own fields), 'grid:NXxNY' (full rectangular grid over the "
               "system's field extent, e.g. grid:7x7), 'half:NXxNY' (its x >= 0 half, for systems "
               "symmetric about YOZ), or an explicit list 'x,y;x,y;...' in the system's field units")


# --------------------------------------------------------------------------------------------
# pupil grids
# --------------------------------------------------------------------------------------------

def _freeze_arrays(obj, names: tuple[str, ...], what: str) -> None:
    """Store the attributes ``names`` of a frozen dataclass as read-only 1-D float arrays of one
    length."""
    for name in names:
        a = np.asarray(getattr(obj, name), dtype=float).reshape(-1)
        a.setflags(write=False)
        object.__setattr__(obj, name, a)
    if len({getattr(obj, name).shape for name in names}) != 1:
        raise InputError(f"{what}: {', '.join(names[:-1])} and {names[-1]} must have the same length")


@dataclass(frozen=True, eq=False)
class PupilGrid:
    """Sample points on the unit pupil disk.

    Attributes
    ----------
    px, py : ndarray, shape (R,)
        Normalized pupil coordinates, ``px**2 + py**2 <= 1``.
    weights : ndarray, shape (R,)
        Area weights, summing to 1.
    kind : str
        ``polar``, ``square`` or ``hex``.
    spec : str
        The spec that rebuilds this grid with :func:`parse_pupil` (e.g. ``polar:45x45``).
    """

    px: np.ndarray
    py: np.ndarray
    weights: np.ndarray
    kind: str
    spec: str

    def __post_init__(self):
        _freeze_arrays(self, ("px", "py", "weights"), "pupil grid")

    def __len__(self) -> int:
        return int(self.px.size)

    @property
    def n_rays(self) -> int:
        return int(self.px.size)

    @property
    def r(self) -> np.ndarray:
        """Normalized radius of each point, shape (R,)."""
        return np.hypot(self.px, self.py)

    @property
    def rim(self) -> np.ndarray:
        """Boolean mask (R,) of points on the rim (r = 1 to 1e-12)."""
        return np.abs(self.r - 1.0) <= 1e-12

    def mean(self, values) -> float:
        """Area-weighted pupil mean of per-ray ``values`` (R,), ignoring NaN (weights renormalized)."""
        v = np.asarray(values, dtype=float)
        ok = np.isfinite(v)
        w = self.weights[ok]
        return float(np.sum(w * v[ok]) / np.sum(w))


def _ring_cell_areas(n_rings: int) -> tuple[float, np.ndarray]:
    """Area fractions of the centre cell and of ring cells i = 1..n (rings at r_i = i/n)."""
    h = 1.0 / n_rings
    r = np.arange(1, n_rings + 1) * h
    outer = np.minimum(r + h / 2, 1.0)
    inner = r - h / 2
    return (h / 2) ** 2, outer ** 2 - inner ** 2   # (π cancels: fractions of the unit disk)


def polar_grid(n_angles: int, n_radii: int) -> PupilGrid:
    """The centre plus ``n_radii`` rings of ``n_angles`` points (see the module docstring).

    Parameters
    ----------
    n_angles : int
        Points per ring (>= 3).
    n_radii : int
        Number of rings (>= 1); ring i sits at r = i / n_radii, the last on the rim.

    Returns
    -------
    PupilGrid
        ``1 + n_angles * n_radii`` points; index 0 is the centre (chief ray).
    """
    n_angles, n_radii = int(n_angles), int(n_radii)
    if n_angles < 3 or n_radii < 1:
        raise InputError(f"polar pupil grid needs >= 3 angles and >= 1 radius, got {n_angles}x{n_radii}")
    centre, rings = _ring_cell_areas(n_radii)
    r = np.arange(1, n_radii + 1) / n_radii
    t = 2.0 * math.pi * np.arange(n_angles) / n_angles
    rr, tt = np.meshgrid(r, t, indexing="ij")          # (NR, NA): angle fastest
    px = np.concatenate([[0.0], (rr * np.cos(tt)).ravel()])
    py = np.concatenate([[0.0], (rr * np.sin(tt)).ravel()])
    w = np.concatenate([[centre], np.repeat(rings / n_angles, n_angles)])
    return PupilGrid(px, py, w / w.sum(), "polar", f"polar:{n_angles}x{n_radii}")


def square_grid(n: int) -> PupilGrid:
    """``n x n`` points over [-1, 1]² (edges included), those inside the unit disk, equal weights.

    The centre is included when ``n`` is odd and is then point 0.
    """
    n = int(n)
    if n < 3:
        raise InputError(f"square pupil grid needs n >= 3, got {n}")
    u = np.linspace(-1.0, 1.0, n)
    if n % 2:
        u[n // 2] = 0.0
    x, y = np.meshgrid(u, u, indexing="xy")
    x, y = x.ravel(), y.ravel()
    keep = x * x + y * y <= 1.0 + 1e-12
    x, y = x[keep], y[keep]
    if n % 2:
        c = np.flatnonzero((x == 0.0) & (y == 0.0))[0]
        order = np.concatenate([[c], np.delete(np.arange(x.size), c)])
        x, y = x[order], y[order]
    w = np.full(x.size, 1.0 / x.size)
    return PupilGrid(x, y, w, "square", f"square:{n}")


def hexapolar_grid(n_rings: int) -> PupilGrid:
    """Zemax-style hexapolar grid: centre + ring i (i = 1..n_rings, r = i/n_rings) of 6 i points.

    Weights: ring-cell areas (as :func:`polar_grid`) split equally over the ring's points.
    """
    n_rings = int(n_rings)
    if n_rings < 1:
        raise InputError(f"hexapolar pupil grid needs >= 1 ring, got {n_rings}")
    centre, rings = _ring_cell_areas(n_rings)
    px, py, w = [np.zeros(1)], [np.zeros(1)], [np.array([centre])]
    for i in range(1, n_rings + 1):
        m = 6 * i
        t = 2.0 * math.pi * np.arange(m) / m
        r = i / n_rings
        px.append(r * np.cos(t))
        py.append(r * np.sin(t))
        w.append(np.full(m, rings[i - 1] / m))
    w_all = np.concatenate(w)
    return PupilGrid(np.concatenate(px), np.concatenate(py), w_all / w_all.sum(), "hex",
                     f"hex:{n_rings}")


_POLAR = re.compile(r"^(?:polar|radial):\s*(\d+)\s*[x×*]\s*(\d+)$")
_SQUARE = re.compile(r"^(?:square|grid|rect):\s*(\d+)(?:\s*[x×*]\s*(\d+))?$")
_HEX = re.compile(r"^(?:hex|hexapolar):\s*(\d+)$")


def parse_pupil(spec: str | PupilGrid) -> PupilGrid:
    """Build a pupil grid from a spec: ``polar:45x45``, ``square:65`` or ``hex:6``.

    Raises
    ------
    InputError
        If the spec is not one of the accepted forms (the message lists them).
    """
    if isinstance(spec, PupilGrid):
        return spec
    s = str(spec).strip().lower()
    m = _POLAR.match(s)
    if m:
        return polar_grid(int(m.group(1)), int(m.group(2)))
    m = _SQUARE.match(s)
    if m:
        if m.group(2) is not None and m.group(2) != m.group(1):
            raise InputError(f"pupil sampling {spec!r}: a square grid is N x N; write square:{m.group(1)}")
        return square_grid(int(m.group(1)))
    m = _HEX.match(s)
    if m:
        return hexapolar_grid(int(m.group(1)))
    raise InputError(f"pupil sampling {spec!r} not understood; expected {PUPIL_FORMS}")


# --------------------------------------------------------------------------------------------
# field grids
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class FieldGrid:
    """Field points in the system's field units.

    Attributes
    ----------
    x, y : ndarray, shape (F,)
        Field coordinates: degrees (``kind == "angle"``) or mm (``object_height``).
    weights : ndarray, shape (F,)
        Weights summing to 1. For a half grid (x >= 0 only) a point off the symmetry plane
        stands for itself and its mirror image, so it weighs twice a point on x = 0: weighted
        means over a half grid equal those over the full grid of a YOZ-symmetric system.
    kind : str
        ``angle`` or ``object_height``.
    spec : str
        The spec that produced the grid.
    """

    x: np.ndarray
    y: np.ndarray
    weights: np.ndarray
    kind: str
    spec: str

    def __post_init__(self):
        _freeze_arrays(self, ("x", "y", "weights"), "field grid")
        if self.kind not in ("angle", "object_height"):
            raise InputError(f"field grid kind must be 'angle' or 'object_height', got {self.kind!r}")

    def __len__(self) -> int:
        return int(self.x.size)

    @property
    def n_fields(self) -> int:
        return int(self.x.size)

    def points(self) -> np.ndarray:
        """Field points as an (F, 2) array."""
        return np.column_stack([self.x, self.y])


def _axis(half: float, n: int) -> np.ndarray:
    if n == 1 or half == 0.0:
        return np.zeros(1)
    u = np.linspace(-half, half, n)
    if n % 2:
        u[n // 2] = 0.0
    return u


def field_grid(half_x: float, half_y: float, nx: int, ny: int, half: bool = False,
               kind: str = "angle") -> FieldGrid:
    """A rectangular field grid over ``[-half_x, half_x] x [-half_y, half_y]``.

    Parameters
    ----------
    half_x, half_y : float
        Half-extent of the field (degrees or mm), >= 0. A zero extent gives a single column/row.
    nx, ny : int
        Points along x and y (>= 1); odd counts include 0. One point along an axis sits at 0.
    half : bool
        Keep only the points with x >= 0 of the full grid (systems symmetric about YOZ). The
        x = 0 column is included when nx is odd; weights as described in :class:`FieldGrid`.
    kind : {"angle", "object_height"}

    Returns
    -------
    FieldGrid
        Points ordered y fastest within each x column, x ascending.
    """
    nx, ny = int(nx), int(ny)
    if nx < 1 or ny < 1:
        raise InputError(f"field grid needs nx, ny >= 1, got {nx}x{ny}")
    if not (half_x >= 0 and half_y >= 0) or not (math.isfinite(half_x) and math.isfinite(half_y)):
        raise InputError(f"field grid half-extents must be finite and >= 0, got {half_x}, {half_y}")
    xs, ys = _axis(float(half_x), nx), _axis(float(half_y), ny)
    if half:
        xs = xs[xs >= 0.0]
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    x, y = X.ravel(), Y.ravel()
    w = np.where(x > 0.0, 2.0, 1.0) if half else np.ones_like(x)
    label = "half" if half else "grid"
    return FieldGrid(x, y, w / w.sum(), kind, f"{label}:{nx}x{ny}")


_GRID = re.compile(r"^(grid|half):\s*(\d+)\s*[x×*]\s*(\d+)$")
_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_PAIR = re.compile(rf"^\s*({_NUM})\s*,\s*({_NUM})\s*$")


def parse_fields(spec: str | FieldGrid | None, system) -> FieldGrid:
    """Field points for ``system`` from a spec.

    Parameters
    ----------
    spec : str, FieldGrid or None
        ``None`` / ``"system"``: the system's own fields (``system.fields``, weights from the
        fields' weights, equal if they are all 0). ``"grid:NXxNY"`` / ``"half:NXxNY"``: a grid
        (:func:`field_grid`) over the system's field extent (max |x|, max |y| of its fields; an
        extent of 0 along an axis gives one point there). ``"x,y;x,y;..."``: explicit points in
        the system's field units, equal weights.
    system : OpticalSystem

    Raises
    ------
    InputError
        If the spec is not one of the accepted forms (the message lists them).
    """
    if isinstance(spec, FieldGrid):
        return spec
    kind = system.field_type
    s = "system" if spec is None else str(spec).strip()
    if s.lower() == "system":
        x = np.array([f.x for f in system.fields], dtype=float)
        y = np.array([f.y for f in system.fields], dtype=float)
        w = np.array([f.weight for f in system.fields], dtype=float)
        if not np.all(w >= 0) or w.sum() <= 0:
            w = np.ones_like(x)
        return FieldGrid(x, y, w / w.sum(), kind, "system")
    m = _GRID.match(s.lower())
    if m:
        hx = max(abs(f.x) for f in system.fields)
        hy = max(abs(f.y) for f in system.fields)
        g = field_grid(hx, hy, int(m.group(2)), int(m.group(3)), half=m.group(1) == "half", kind=kind)
        return g
    if "," in s:
        pts = []
        for k, item in enumerate(p for p in s.split(";") if p.strip()):
            mm = _PAIR.match(item)
            if not mm:
                raise InputError(f"field list {spec!r}: entry {k + 1} {item.strip()!r} is not 'x,y'; "
                                 f"expected {FIELD_FORMS}")
            pts.append((float(mm.group(1)), float(mm.group(2))))
        if pts:
            a = np.array(pts)
            return FieldGrid(a[:, 0], a[:, 1], np.full(len(a), 1.0 / len(a)), kind, s)
    raise InputError(f"field sampling {spec!r} not understood; expected {FIELD_FORMS}")


# --------------------------------------------------------------------------------------------
# maps
# --------------------------------------------------------------------------------------------

def pupil_map(grid: PupilGrid, values, n: int = 129):
    """Resample per-ray values onto a regular n x n grid over [-1, 1]² for plotting.

    Linear interpolation (``scipy.interpolate.griddata``) over the rays with finite values; the
    slivers between the outermost ring's chords and the unit circle (outside the rays' convex
    hull) take the nearest ray's value. Points outside the unit disk are NaN.

    Parameters
    ----------
    grid : PupilGrid
    values : array_like, shape (R,)
        One value per pupil point (NaN for invalid rays).
    n : int
        Map size.

    Returns
    -------
    X, Y, Z : ndarray, shape (n, n)
        ``X[i, j] = u[j]``, ``Y[i, j] = u[i]`` (u = linspace(-1, 1, n)), so ``Z`` plots with
        ``imshow(Z, origin="lower", extent=(-1, 1, -1, 1))``.
    """
    from scipy.interpolate import griddata

    v = np.asarray(values, dtype=float).reshape(-1)
    if v.size != len(grid):
        raise InputError(f"pupil_map: {v.size} values for a {len(grid)}-point pupil grid")
    n = int(n)
    if n < 2:
        raise InputError(f"pupil_map: n must be >= 2, got {n}")
    u = np.linspace(-1.0, 1.0, n)
    X, Y = np.meshgrid(u, u, indexing="xy")
    ok = np.isfinite(v)
    inside = X * X + Y * Y <= 1.0
    Z = np.full(X.shape, np.nan)
    if ok.sum() >= 3:
        pts = np.column_stack([grid.px[ok], grid.py[ok]])
        q = np.column_stack([X[inside], Y[inside]])
        zl = griddata(pts, v[ok], q, method="linear")
        miss = ~np.isfinite(zl)
        if np.any(miss):
            zl[miss] = griddata(pts, v[ok], q[miss], method="nearest")
        Z[inside] = zl
    elif ok.sum() > 0:
        Z[inside] = np.mean(v[ok])
    return X, Y, Z
