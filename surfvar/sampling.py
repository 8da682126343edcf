"""Pupil and field sampling grids.

Pupil coordinates ``(px, py)`` are normalized on the unit disk; the tracer maps them onto the stop
surface (its local x, y over its semi-diameter). Every pupil grid carries area weights that sum
to 1, so ``sum(w * f)`` is the pupil mean of ``f`` (the RMS over a polar grid needs them: its
points crowd towards the centre). A node may have weight 0: it is traced for the PV (and maps)
only. Area integrals (RMS, least-squares fits, any pupil mean) use ``weights``; the PV is taken
over every node (:attr:`PupilGrid.quadrature` / :attr:`PupilGrid.pv_only` tell them apart).

Grids
-----
``gauss:RINGSxARMS`` (:func:`gauss_grid`, the default of ``surfvar trace``)
    Forbes' Gaussian pupil quadrature (G. W. Forbes, JOSA A 5(11), 1988): ``RINGS`` rings at
    ``rho = sqrt(s_i)`` with ``s_i`` the Gauss-Legendre nodes of ``s = rho**2`` on (0, 1),
    ``ARMS`` equally spaced arms (the same angles on every ring, starting on +x), weight
    ``w_i / ARMS`` (``w_i`` the Gauss weights on (0, 1)). Since the area element is
    ``ds dtheta / 2``, the rule integrates ``rho**(2k)`` exactly for ``k <= 2 RINGS - 1`` and any
    term ``f(rho) e^{i m theta}`` with ``0 < |m| < ARMS``, so it converges exponentially on smooth
    wavefronts (benchmarks/README.md has the measurements). No Gauss node lies on the rim or the
    centre, so the grid adds PV-only nodes (weight 0): the chief ray (index 0) and a rim ring
    of ``4 ceil(ARMS / 2)`` points starting on +x (a multiple of 4: the four marginal rays
    px, py = ±1 are among them). Order: centre, the rings (angle fastest), the rim ring. The PV is
    max - min over all these nodes; like every sampled PV it is a lower bound of the wavefront's
    true peak-to-valley over the pupil (benchmarks/README.md gives measured differences).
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

Clipped beams
-------------
When apertures, misses or total internal reflection remove part of the beam, a grid's fixed cells
do not follow the surviving pupil region. :func:`clipped_rule` builds a quadrature on that region
itself from a function that traces rays: along each arm it finds the surviving intervals of ``s``
by bracketing every transition to ~1e-14 in ``rho``, puts Gauss-Legendre nodes in ``rho`` on each
interval, splits the angle where the boundary changes from one aperture (or aperture side) to
another or to the rim, and where an arm is tangent to a hole, integrates each piece with
Gauss-Legendre in angle (or the periodic trapezoid rule when the boundary has no break) and
doubles the nodes until the RMS and the area settle. Features narrower than the probe spacing
along an arm (1/32 of the pupil radius) or than the initial arm spacing in angle (2π/64: thin
spider vanes) are not resolved; neither is a loss that no node of the grid sees
(:func:`surfvar.wavefront.trace` calls the rule only for a field that lost a node).

Fields (:class:`FieldGrid`) are in the system's field units (degrees or mm, ``kind`` says which).
"""
from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = [
    "PupilGrid", "polar_grid", "square_grid", "hexapolar_grid", "gauss_grid", "parse_pupil", "PUPIL_FORMS",
    "DEFAULT_PUPIL", "ClippedRule", "clipped_rule",
    "FieldGrid", "field_grid", "parse_fields", "FIELD_FORMS", "pupil_map",
]

PUPIL_FORMS = ("'gauss:RINGSxARMS' (Gaussian quadrature, e.g. gauss:6x16), 'polar:NAxNR' (angles x radii, "
               "e.g. polar:45x45), 'square:N' (e.g. square:65), 'hex:N' (rings, e.g. hex:6)")
#: the pupil of ``surfvar trace`` and :func:`surfvar.wavefront.trace` (benchmarks/README.md: the
#: measurements behind the choice)
DEFAULT_PUPIL = "gauss:6x16"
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
        Area weights, summing to 1; 0 for a node traced for the PV only (see :attr:`pv_only`).
    kind : str
        ``gauss``, ``polar``, ``square`` or ``hex``.
    spec : str
        The spec that rebuilds this grid with :func:`parse_pupil` (e.g. ``polar:45x45``).
    rings, arms : int
        For a ``gauss`` grid its rings and arms (:func:`clipped_rule` starts from them); 0 otherwise.
    """

    px: np.ndarray
    py: np.ndarray
    weights: np.ndarray
    kind: str
    spec: str
    rings: int = 0
    arms: int = 0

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

    @property
    def quadrature(self) -> np.ndarray:
        """Boolean mask (R,) of the nodes that carry area weight (use them, i.e. ``weights``, for
        every area integral: RMS, fits, means)."""
        return self.weights > 0.0

    @property
    def pv_only(self) -> np.ndarray:
        """Boolean mask (R,) of the zero-weight nodes, traced so the PV sees the chief ray and the
        rim (every node counts for the PV)."""
        return ~(self.weights > 0.0)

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


def gauss_grid(n_rings: int, n_arms: int) -> PupilGrid:
    """Forbes' Gaussian pupil: ``n_rings`` Gauss rings x ``n_arms`` arms, plus the PV-only centre
    and rim ring (see the module docstring).

    Parameters
    ----------
    n_rings : int
        Gauss-Legendre rings in ``s = rho**2`` (1..64).
    n_arms : int
        Points per ring, equally spaced from +x (>= 3).

    Returns
    -------
    PupilGrid
        ``1 + n_rings * n_arms + 4 ceil(n_arms / 2)`` nodes; index 0 is the centre (chief ray),
        weight 0; the rim ring has weight 0; the ring weights sum to 1.
    """
    n_rings, n_arms = int(n_rings), int(n_arms)
    if not 1 <= n_rings <= 64 or n_arms < 3:
        raise InputError(f"gauss pupil grid needs 1..64 rings and >= 3 arms, got {n_rings}x{n_arms}")
    x, w = np.polynomial.legendre.leggauss(n_rings)
    rho = np.sqrt(0.5 * (x + 1.0))
    t = 2.0 * math.pi * np.arange(n_arms) / n_arms
    n_rim = 4 * ((n_arms + 1) // 2)
    t_rim = 2.0 * math.pi * np.arange(n_rim) / n_rim
    px = np.concatenate([[0.0], (rho[:, None] * np.cos(t)).ravel(), np.cos(t_rim)])
    py = np.concatenate([[0.0], (rho[:, None] * np.sin(t)).ravel(), np.sin(t_rim)])
    ring_w = np.repeat(0.5 * w / n_arms, n_arms)
    wts = np.concatenate([[0.0], ring_w / ring_w.sum(), np.zeros(n_rim)])
    return PupilGrid(px, py, wts, "gauss", f"gauss:{n_rings}x{n_arms}", n_rings, n_arms)


_GAUSS = re.compile(r"^(?:gauss|gaussian):\s*(\d+)\s*[x×*]\s*(\d+)$")
_POLAR = re.compile(r"^(?:polar|radial):\s*(\d+)\s*[x×*]\s*(\d+)$")
_SQUARE = re.compile(r"^(?:square|grid|rect):\s*(\d+)(?:\s*[x×*]\s*(\d+))?$")
_HEX = re.compile(r"^(?:hex|hexapolar):\s*(\d+)$")


def parse_pupil(spec: str | PupilGrid) -> PupilGrid:
    """Build a pupil grid from a spec: ``gauss:6x16``, ``polar:45x45``, ``square:65`` or ``hex:6``.

    Raises
    ------
    InputError
        If the spec is not one of the accepted forms (the message lists them).
    """
    if isinstance(spec, PupilGrid):
        return spec
    s = str(spec).strip().lower()
    m = _GAUSS.match(s)
    if m:
        return gauss_grid(int(m.group(1)), int(m.group(2)))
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
# quadrature on a clipped pupil
# --------------------------------------------------------------------------------------------

RIM, CENTRE = -2, -1        # interval-end labels that are not a loss code
_PROBES = 32                # probe points per arm, uniform in rho
_DENSE = 256                # ... near a tangency, where a vanishing interval is short
_SPLIT = 8                  # sub-brackets per refinement step of a transition
_STEPS = 14                 # 8**14 * 32: transitions located to ~7e-15 in rho
_EDGE = 1e-9                # a boundary within this of the rim is the rim (an aperture the beam fills)
_LABEL_STEPS = 4            # bracketing steps when only the arms' labels are wanted (to ~8e-6 in rho)
_ANGLE_SPLIT = 64           # sub-segments per refinement step of an angular break
_ANGLE_TOL = 1e-6           # angular breaks located to this (rad): the error is second order in it
_MAX_SEGMENTS = 512


@dataclass
class ClippedRule:
    """A quadrature over the part of the unit pupil where rays survive (:func:`clipped_rule`).

    Attributes
    ----------
    px, py : ndarray, shape (N,)
        Nodes (normalized pupil coordinates), every one a surviving ray.
    weights : ndarray, shape (N,)
        Area weights as fractions of the full unit disk: they sum to :attr:`area`.
    values : ndarray, shape (N,)
        The probe's values at the nodes.
    seen_px, seen_py, seen_values : ndarray
        Every surviving ray traced while building the rule (probes along the arms, rays
        bracketing the boundary to ~1e-14, the nodes): the set a PV is taken over.
    area : float
        Surviving area / full pupil area.
    n_rays : int
        Rays traced.
    n_breaks : int
        Angles where the boundary changes from one limit to another.
    levels : int
        Refinement levels used (each doubles the angular nodes and adds 8 radial ones).
    change : float
        Relative change of the RMS of ``values`` between the last two levels.
    converged : bool
        ``change`` (and the area's change) within the tolerance.
    losses : dict
        ``{code: count}`` of the loss codes met just outside the boundary (arms' ends).
    rim_limited : set
        Loss codes of boundaries within 1e-9 of the rim, read as the rim (an aperture the beam
        exactly fills, its rim rays lost to rounding).
    """

    px: np.ndarray
    py: np.ndarray
    weights: np.ndarray
    values: np.ndarray
    seen_px: np.ndarray
    seen_py: np.ndarray
    seen_values: np.ndarray
    area: float
    n_rays: int
    n_breaks: int
    levels: int
    change: float
    converged: bool
    losses: dict
    rim_limited: set

    def rms(self) -> float:
        """RMS of ``values`` about their weighted mean over the surviving pupil."""
        return _weighted_rms(self.weights, self.values)


def _weighted_rms(w, v) -> float:
    tot = float(np.sum(w))
    if not tot > 0:
        return math.nan
    m = float(w @ v) / tot
    return math.sqrt(max(float(w @ (v - m) ** 2) / tot, 0.0))


class _Prober:
    """Calls the user's probe, normalizes its codes and keeps every surviving ray."""

    def __init__(self, probe):
        self.probe = probe
        self.n = 0
        self.keep = []

    def __call__(self, px, py):
        shape = np.shape(px)
        px = np.ascontiguousarray(px, dtype=float).reshape(-1)
        py = np.ascontiguousarray(py, dtype=float).reshape(-1)
        if px.size == 0:
            return np.zeros(shape, dtype=np.int64), np.zeros(shape)
        code, val = self.probe(px, py)
        code = np.asarray(code, dtype=np.int64).reshape(-1)
        val = np.asarray(val, dtype=float).reshape(-1)
        if code.shape != px.shape or val.shape != px.shape:
            raise InputError(f"clipped_rule: the probe returned {code.size} codes and {val.size} values "
                             f"for {px.size} rays")
        ok = (code == 0) & np.isfinite(val)
        code = np.where(ok, 0, np.where(code > 0, code, 1))
        self.n += px.size
        self.keep.append((px[ok], py[ok], val[ok]))
        return code.reshape(shape), val.reshape(shape)

    def seen(self):
        if not self.keep:
            return np.zeros(0), np.zeros(0), np.zeros(0)
        return tuple(np.concatenate([k[i] for k in self.keep]) for i in range(3))


class _Arms:
    """The surviving intervals of s = rho**2 along arms at angles ``theta``."""

    def __init__(self, arm, s_lo, s_hi, lab_lo, lab_hi, n_arms):
        self.arm, self.s_lo, self.s_hi, self.lab_lo, self.lab_hi = arm, s_lo, s_hi, lab_lo, lab_hi
        self.n_arms = n_arms

    def signatures(self) -> list:
        sig = [[] for _ in range(self.n_arms)]
        for a, lo, hi in zip(self.arm.tolist(), self.lab_lo.tolist(), self.lab_hi.tolist()):
            sig[a].append((lo, hi))
        return [tuple(s) for s in sig]


def _arms(prober: _Prober, theta: np.ndarray, centre_code: int, losses: dict, rim_limited: set,
          steps: int = _STEPS, probes: int = _PROBES) -> _Arms:
    """Locate, along every arm, each transition between surviving and lost rays (``probes``
    probes, then ``steps`` bracketing steps) and return the surviving intervals in s with the
    labels of their ends (loss code, RIM or CENTRE)."""
    A = theta.size
    c, s = np.cos(theta), np.sin(theta)
    grid = np.arange(probes + 1) / probes
    code, _ = prober(np.outer(c, grid[1:]), np.outer(s, grid[1:]))
    codes = np.concatenate([np.full((A, 1), centre_code, dtype=np.int64), code], axis=1)
    ok = codes == 0
    ai, pi = np.nonzero(ok[:, :-1] != ok[:, 1:])
    T = ai.size
    lo, hi = grid[pi], grid[pi + 1]
    ok_lo = ok[ai, pi]
    c_lo, c_hi = codes[ai, pi], codes[ai, pi + 1]
    if T:
        k = np.arange(1, _SPLIT) / _SPLIT
        rows = np.arange(T)
        ca, sa = c[ai][:, None], s[ai][:, None]
        for _ in range(steps):
            r = lo[:, None] + (hi - lo)[:, None] * k
            cr, _ = prober(ca * r, sa * r)
            flip = (cr == 0) != ok_lo[:, None]
            j = np.where(flip.any(axis=1), np.argmax(flip, axis=1), _SPLIT - 1)
            rr = np.concatenate([lo[:, None], r, hi[:, None]], axis=1)
            cc = np.concatenate([c_lo[:, None], cr, c_hi[:, None]], axis=1)
            lo, hi = rr[rows, j], rr[rows, j + 1]
            c_lo, c_hi = cc[rows, j], cc[rows, j + 1]
    rb = 0.5 * (lo + hi)
    bad = np.where(ok_lo, c_hi, c_lo)
    start = ~ok_lo                                  # lost -> surviving going outwards
    lab = bad.copy()
    at_rim = ok_lo & (rb > 1.0 - _EDGE)
    if at_rim.any():
        rim_limited.update(int(b) for b in np.unique(bad[at_rim]))
        rb = np.where(at_rim, 1.0, rb)
        lab = np.where(at_rim, RIM, lab)
    for b, n in zip(*np.unique(bad[~at_rim], return_counts=True)):
        losses[int(b)] = losses.get(int(b), 0) + int(n)
    # events along each arm: optional start at the centre, the transitions, optional end at the rim
    c0 = np.flatnonzero(ok[:, 0])
    r1 = np.flatnonzero(ok[:, -1])
    ev_arm = np.concatenate([c0, ai, r1])
    ev_rho = np.concatenate([np.zeros(c0.size), rb, np.ones(r1.size)])
    ev_lab = np.concatenate([np.full(c0.size, CENTRE), lab, np.full(r1.size, RIM)])
    ev_start = np.concatenate([np.ones(c0.size, bool), start, np.zeros(r1.size, bool)])
    order = np.lexsort((~ev_start, ev_rho, ev_arm))   # at equal rho an end sorts after its start
    ev_arm, ev_rho, ev_lab, ev_start = ev_arm[order], ev_rho[order], ev_lab[order], ev_start[order]
    st, en = np.flatnonzero(ev_start), np.flatnonzero(~ev_start)
    if st.size != en.size or np.any(ev_arm[st] != ev_arm[en]):
        raise RuntimeError("clipped_rule: unpaired interval ends along an arm")   # cannot happen
    s_lo, s_hi = ev_rho[st] ** 2, ev_rho[en] ** 2
    keep = s_hi - s_lo > 1e-15
    return _Arms(ev_arm[st][keep], s_lo[keep], s_hi[keep], ev_lab[st][keep], ev_lab[en][keep], A)


def _subdivide(prober, segs, centre_code, rim_limited, probes):
    """Shrink angle segments ``(a, b, sig_a, sig_b)`` whose end signatures differ until they are
    shorter than _ANGLE_TOL (a segment holding several changes splits into several)."""
    k = np.arange(1, _ANGLE_SPLIT) / _ANGLE_SPLIT
    while segs and segs[0][1] - segs[0][0] > _ANGLE_TOL and len(segs) <= _MAX_SEGMENTS:
        ta = np.array([g[0] for g in segs])
        tb = np.array([g[1] for g in segs])
        sub = (ta[:, None] + (tb - ta)[:, None] * k).ravel()
        sub_sig = _arms(prober, sub, centre_code, {}, rim_limited, _LABEL_STEPS, probes).signatures()
        new = []
        for i, (a, b, sa, sb) in enumerate(segs):
            ts = [a] + sub[i * (_ANGLE_SPLIT - 1):(i + 1) * (_ANGLE_SPLIT - 1)].tolist() + [b]
            ss = [sa] + sub_sig[i * (_ANGLE_SPLIT - 1):(i + 1) * (_ANGLE_SPLIT - 1)] + [sb]
            new += [(ts[m], ts[m + 1], ss[m], ss[m + 1]) for m in range(_ANGLE_SPLIT) if ss[m] != ss[m + 1]]
        segs = new
    return segs


def _breaks(prober, theta, sig, centre_code, rim_limited) -> tuple[np.ndarray, np.ndarray]:
    """Angles (sorted, in [0, 2π)) where the arms' interval signature changes, to _ANGLE_TOL, and
    whether each is a tangency (an interval appears or vanishes there: the integrand in angle
    then has a square-root endpoint singularity, not just a kink).

    Near a tangency the vanishing interval gets shorter than the probe spacing before it ends,
    so a tangency found with the coarse probes is searched again with _DENSE probes over the
    neighbouring arm spacing (the interval's length goes as the root of the angle to the
    tangency: 8 times denser probes put it 64 times closer)."""
    A = theta.size
    segs = [(theta[j], theta[j + 1] if j + 1 < A else theta[0] + 2 * math.pi, sig[j], sig[(j + 1) % A])
            for j in range(A) if sig[j] != sig[(j + 1) % A]]
    segs = _subdivide(prober, segs, centre_code, rim_limited, _PROBES)
    found = [(0.5 * (a + b), False) for a, b, sa, sb in segs if len(sa) == len(sb)]
    coarse = [0.5 * (a + b) for a, b, sa, sb in segs if len(sa) != len(sb)]
    if coarse:
        step = 2 * math.pi / A
        ends = np.array([[t - step, t + step] for t in coarse]).ravel()
        es = _arms(prober, ends, centre_code, {}, rim_limited, _LABEL_STEPS, _DENSE).signatures()
        again = []
        for i, t in enumerate(coarse):
            if es[2 * i] != es[2 * i + 1]:
                again.append((ends[2 * i], ends[2 * i + 1], es[2 * i], es[2 * i + 1]))
            else:                        # no change seen with dense probes: keep the coarse angle
                found.append((t, True))
        for a, b, sa, sb in _subdivide(prober, again, centre_code, rim_limited, _DENSE):
            found.append((0.5 * (a + b), len(sa) != len(sb)))
    at = np.array([f[0] for f in found]) % (2 * math.pi)
    tangent = np.array([f[1] for f in found], dtype=bool)
    order = np.argsort(at)
    at, tangent = at[order], tangent[order]
    if at.size > 1:                       # the same break found from two sides
        dup = np.diff(np.concatenate([at, [at[0] + 2 * math.pi]])) < 2 * _ANGLE_TOL
        at, tangent = at[~dup], tangent[~dup]
    return at, tangent


@functools.lru_cache(maxsize=64)
def _leggauss(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


class _ArmCache:
    """Interval structure of arms already located, by angle (refinement levels share arms)."""

    def __init__(self, prober, centre_code, rim_limited):
        self.prober, self.centre_code, self.rim_limited = prober, centre_code, rim_limited
        self.known: dict = {}

    def get(self, theta: np.ndarray, losses: dict, dense: np.ndarray | None = None):
        """(arm, s_lo, s_hi) of every surviving interval of the arms ``theta``; arms flagged
        ``dense`` are probed with _DENSE points."""
        dense = np.zeros(theta.size, bool) if dense is None else dense
        for flag, probes in ((False, _PROBES), (True, _DENSE)):
            new = np.array([t for t in dict.fromkeys(theta[dense == flag].tolist()) if t not in self.known])
            if new.size:
                arms = _arms(self.prober, new, self.centre_code, losses, self.rim_limited, probes=probes)
                for t in new.tolist():
                    self.known[t] = []
                for a, lo, hi in zip(arms.arm.tolist(), arms.s_lo.tolist(), arms.s_hi.tolist()):
                    self.known[new[a]].append((lo, hi))
        arm, s_lo, s_hi = [], [], []
        for j, t in enumerate(theta.tolist()):
            for lo, hi in self.known[t]:
                arm.append(j)
                s_lo.append(lo)
                s_hi.append(hi)
        return np.array(arm, dtype=np.int64), np.array(s_lo), np.array(s_hi)


def _nodes(cache: _ArmCache, theta, w_theta, dense, n_r, losses):
    """Gauss-Legendre nodes in rho on every surviving interval of the arms ``theta`` (angular
    weights ``w_theta``, summing to 2π over the pupil), weighted by the area element.

    In rho, not s: on a clipped pupil the odd powers of rho (coma, tilt) no longer cancel between
    arms, and ``rho**(2k+1)`` is not a polynomial in s (Gauss in s would converge slowly)."""
    arm, s_lo, s_hi = cache.get(theta, losses, dense)
    x, w = _leggauss(n_r)
    r_lo, r_hi = np.sqrt(s_lo), np.sqrt(s_hi)
    half = 0.5 * (r_hi - r_lo)
    rho = (r_lo + half)[:, None] + half[:, None] * x                   # (I, n_r)
    wr = 2.0 * rho * (half[:, None] * w) * (w_theta[arm] / (2 * math.pi))[:, None]
    t = theta[arm][:, None]
    return (rho * np.cos(t)).ravel(), (rho * np.sin(t)).ravel(), wr.ravel()


def clipped_rule(probe, rings: int, arms: int, tol: float = 1e-8, atol: float = 1e-9,
                 max_levels: int = 6) -> ClippedRule:
    """A quadrature over the surviving part of the unit pupil (module docstring, "Clipped beams").

    Parameters
    ----------
    probe : callable
        ``probe(px, py) -> (code, value)`` for 1-D arrays of normalized pupil coordinates:
        ``code`` 0 for a surviving ray, a positive integer naming why a ray is lost (rays with
        the same cause share a code); ``value`` the quantity to integrate (e.g. OPD in waves).
    rings, arms : int
        The Gauss rule to start from (radial nodes per interval, arms per full turn).
    tol, atol : float
        Stop when the RMS of the values changes by at most ``tol * rms + atol`` (and the area
        by ``tol * area``) from one level to the next.
    max_levels : int
        Refinements at most.

    Returns
    -------
    ClippedRule
        With ``area == 0`` (and no nodes) when no ray survives.
    """
    prober = _Prober(probe)
    rings, arms = max(int(rings), 2), max(int(arms), 4)
    losses: dict = {}
    rim_limited: set = set()
    centre_code = int(prober(np.zeros(1), np.zeros(1))[0][0])
    m0 = max(4 * arms, 64)
    theta0 = 2 * math.pi * np.arange(m0) / m0
    sig = _arms(prober, theta0, centre_code, {}, rim_limited, _LABEL_STEPS).signatures()
    if all(not s for s in sig):
        e = np.zeros(0)
        return ClippedRule(e, e, e, e, *prober.seen(), 0.0, prober.n, 0, 0, math.nan, True, losses, rim_limited)
    brk, tangent = _breaks(prober, theta0, sig, centre_code, rim_limited)
    cache = _ArmCache(prober, centre_code, rim_limited)

    def angles(level):
        if brk.size == 0:
            m = arms * 2 ** level
            return 2 * math.pi * np.arange(m) / m, np.full(m, 2 * math.pi / m), np.zeros(m, bool)
        edges = np.concatenate([brk, [brk[0] + 2 * math.pi]])
        ends = np.concatenate([tangent, tangent[:1]])
        th, wt, dense = [], [], []
        for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
            n_t = (max(3, math.ceil(arms * (b - a) / (2 * math.pi))) + 2) * 2 ** level
            x, w = _leggauss(n_t)
            t = 0.5 * (x + 1.0)
            if ends[i] or ends[i + 1]:
                # theta = a + (b - a)(3t² - 2t³): d theta/dt vanishes at both ends, which turns a
                # sqrt(theta - a) endpoint behaviour into a smooth integrand in t
                th.append(a + (b - a) * t * t * (3.0 - 2.0 * t))
                wt.append((b - a) * 6.0 * t * (1.0 - t) * 0.5 * w)
            else:
                th.append(a + (b - a) * t)
                wt.append(0.5 * (b - a) * w)
            dense.append(np.full(n_t, bool(ends[i] or ends[i + 1])))
        return np.concatenate(th) % (2 * math.pi), np.concatenate(wt), np.concatenate(dense)

    def estimates(levels):
        # the arms of every level in one batch, then the nodes of every level in one batch
        # (radial nodes are cheap, one ray each, next to an arm with its probes and brackets: many)
        rules = [angles(lv) for lv in levels]
        cache.get(np.concatenate([r[0] for r in rules]), losses, np.concatenate([r[2] for r in rules]))
        nodes = [_nodes(cache, t, w, d, 2 * rings + 8 * (lv + 1), {}) for lv, (t, w, d) in zip(levels, rules)]
        code, val = prober(np.concatenate([n[0] for n in nodes]), np.concatenate([n[1] for n in nodes]))
        out, i = [], 0
        for x, y, w in nodes:
            c, v = code[i:i + x.size], val[i:i + x.size]
            i += x.size
            ok = c == 0                # a node in a gap the probes missed: dropped (its area with it)
            out.append((x[ok], y[ok], w[ok], v[ok]))
        return out

    def stats(rule):
        return float(np.sum(rule[2])), _weighted_rms(rule[2], rule[3])

    prev, cur = estimates([0, 1])
    level = 1
    while True:
        (a0, r0), (a1, r1) = stats(prev), stats(cur)
        change = abs(r1 - r0) / r1 if r1 > 0 else abs(r1 - r0)
        converged = abs(r1 - r0) <= tol * r1 + atol and abs(a1 - a0) <= tol * a1
        if converged or level >= max_levels:
            break
        level += 1
        prev = cur
        (cur,) = estimates([level])
    px, py, wts, val = cur
    return ClippedRule(px, py, wts, val, *prober.seen(), a1, prober.n, int(brk.size), level, change,
                       converged, losses, rim_limited)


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


GRID_SPEC = re.compile(r"^(grid|half):\s*(\d+)\s*[x×*]\s*(\d+)$")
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
    m = GRID_SPEC.match(s.lower())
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
