"""surfvar.shop: the grid model and its bicubic interpolant, the Grid Sag and CODE V INT files.

Truths: closed forms (a bicubic Hermite patch reproduces any function cubic in x and in y exactly,
and finite-difference derivatives are exact for quadratics, so such maps come back to rounding;
the h⁴ convergence of Hermite interpolation), files written by these tests from the published
layouts (docs/formats-shop.md) and read by surfvar's readers, and surfvar's writers' output read back by
the minimal, independent parsers below. Orientation is checked with the asymmetric map
``z = a x + b x y² + c y³`` on a non-square, decentred grid: a swapped or mirrored axis changes it.
"""
from __future__ import annotations

import numpy as np
import pytest

from surfvar import native
from surfvar.errors import InputError
from surfvar.model import OpticalSystem, Surface
from surfvar.shapes import Conic, GridSagShape, Plane, shape_from_dict
from surfvar.shop.codev_int import read_int, write_int
from surfvar.shop.grid import SurfaceMap, sample_shape
from surfvar.shop.gridsag import read_grid_sag, write_grid_sag

A, B, C = 2e-4, 3e-7, -5e-7          # z = A x + B x y^2 + C y^3 (mm), different in x and y


def asym(X, Y):
    """The asymmetric test map and its exact derivatives."""
    X = np.asarray(X, float)
    Y = np.asarray(Y, float)
    z = A * X + B * X * Y ** 2 + C * Y ** 3
    return z, A + B * Y ** 2 + 0 * X, 2 * B * X * Y + 3 * C * Y ** 2


def asym_xy(X, Y):
    return 2 * B * np.asarray(Y, float) + 0 * np.asarray(X, float)


# --------------------------------------------------------------------------------------------
# the interpolant
# --------------------------------------------------------------------------------------------

@pytest.mark.truth("closed form: a bicubic Hermite patch with exact node derivatives is exact for z cubic in x and y")
def test_bicubic_reproduces_a_cubic_exactly_with_its_gradient():
    x = np.linspace(-7.0, 11.0, 10)
    y = np.linspace(-4.0, 9.0, 14)
    m = sample_shape(asym, x, y)
    rng = np.random.default_rng(1)
    px, py = rng.uniform(-7, 11, 2000), rng.uniform(-4, 9, 2000)
    z, zx, zy = m.evaluate(px, py, gradient=True)
    tz, tx, ty = asym(px, py)
    assert np.max(np.abs(z - tz)) < 1e-16 + 1e-13 * np.max(np.abs(tz))
    assert np.max(np.abs(zx - tx)) < 1e-14
    assert np.max(np.abs(zy - ty)) < 1e-14
    # the cross derivative sampled by central differences of the analytic gradient
    X, Y = m.meshgrid()
    assert np.max(np.abs(m.zxy - asym_xy(X, Y))) < 1e-12


@pytest.mark.truth("closed form: central / second-order one-sided differences are exact for quadratics")
def test_estimated_derivatives_are_exact_for_a_quadratic():
    x = np.linspace(-3.0, 5.0, 9)
    y = np.linspace(-2.0, 2.0, 6)
    X, Y = np.meshgrid(x, y)
    q = lambda X, Y: 1e-3 * X ** 2 - 4e-4 * X * Y + 2e-3 * Y ** 2 + 1e-2 * Y     # noqa: E731
    m = SurfaceMap(x, y, q(X, Y))
    zx, zy, zxy = m.derivatives()
    assert np.allclose(zx, 2e-3 * X - 4e-4 * Y, atol=1e-15, rtol=0)
    assert np.allclose(zy, -4e-4 * X + 4e-3 * Y + 1e-2, atol=1e-15, rtol=0)
    assert np.allclose(zxy, -4e-4, atol=1e-15, rtol=0)
    px, py = np.random.default_rng(2).uniform(-3, 5, 500), np.random.default_rng(3).uniform(-2, 2, 500)
    assert np.max(np.abs(m.evaluate(px, py) - q(px, py))) < 1e-15


@pytest.mark.truth("law: Hermite bicubic interpolation error falls as h^4")
def test_interpolation_error_falls_as_h4():
    f = lambda X, Y: (np.sin(X) * np.cos(0.7 * Y), np.cos(X) * np.cos(0.7 * Y),      # noqa: E731
                      -0.7 * np.sin(X) * np.sin(0.7 * Y))
    rng = np.random.default_rng(4)
    px, py = rng.uniform(-2, 2, 4000), rng.uniform(-2, 2, 4000)
    errs = []
    for n in (11, 21, 41):
        g = np.linspace(-2, 2, n)
        m = sample_shape(f, g, g)
        errs.append(np.max(np.abs(m.evaluate(px, py) - f(px, py)[0])))
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    assert all(12 < r < 20 for r in ratios), (errs, ratios)


def test_outside_the_grid_and_cells_without_data_are_nan():
    x = np.linspace(0.0, 4.0, 5)
    y = np.linspace(0.0, 3.0, 4)
    X, Y = np.meshgrid(x, y)
    z = 1e-3 * X + 2e-3 * Y
    z[1, 2] = np.nan                       # node (x=2, y=1)
    m = SurfaceMap(x, y, z)
    v = m.evaluate(np.array([-0.1, 4.1, 2.0, 0.5, 1.5, 2.5, 3.5]), np.array([1.0, 1.0, 3.2, 0.5, 0.5, 1.5, 2.5]))
    assert np.isnan(v[:3]).all()           # outside
    assert np.isnan(v[4]) and np.isnan(v[5])   # cells touching (2, 1)
    assert np.isfinite(v[3]) and np.isfinite(v[6])
    # the nodes themselves, edges included, are inside (on a map with data everywhere)
    full = SurfaceMap(x, y, 1e-3 * X + 2e-3 * Y)
    assert np.allclose(full.evaluate(X, Y), full.z, atol=1e-18, rtol=0)


def test_surface_map_checks_its_input():
    with pytest.raises(InputError, match="evenly spaced"):
        SurfaceMap([0, 1, 3], [0, 1], np.zeros((2, 3)))
    with pytest.raises(InputError, match="increase"):
        SurfaceMap([0, -1, -2], [0, 1], np.zeros((2, 3)))
    with pytest.raises(InputError, match=r"shape \(ny, nx\)"):
        SurfaceMap([0, 1, 2], [0, 1], np.zeros((3, 2)))
    with pytest.raises(InputError, match="all three"):
        SurfaceMap([0, 1], [0, 1], np.zeros((2, 2)), zx=np.zeros((2, 2)))


@pytest.mark.truth("round trip: a grid_sag system through native YAML, equal and tracing the same sag")
def test_grid_sag_shape_round_trips_through_native_yaml(tmp_path):
    x = np.linspace(-12.0, 12.0, 13)
    y = np.linspace(-10.0, 14.0, 25)
    grid = sample_shape(asym, x, y)
    z = grid.z.copy()
    z[0, 0] = np.nan
    grid = SurfaceMap(grid.x, grid.y, z, grid.zx, grid.zy, grid.zxy)
    shape = GridSagShape(Conic(curvature=-1 / 300, conic=-1.0), grid)
    sys_ = OpticalSystem(surfaces=(Surface(thickness=float("inf")), Surface(shape=Plane(), thickness=100.0),
                                   Surface(shape=shape, thickness=-100.0, mirror=True), Surface()), stop=1)
    p = tmp_path / "grid.yaml"
    native.save(sys_, p)
    back = native.load(p)
    assert back == sys_
    bs = back.surfaces[2].shape
    assert isinstance(bs, GridSagShape) and np.isnan(bs.grid.z[0, 0])
    px, py = np.random.default_rng(5).uniform(-9, 9, 300), np.random.default_rng(6).uniform(-7, 12, 300)
    assert np.array_equal(bs.sag(px, py), shape.sag(px, py))
    with pytest.raises(InputError, match="grid_sag shape: unknown key"):
        shape_from_dict({"kind": "grid_sag", "base": {"kind": "plane"}, "grid": grid.to_dict(), "decenter": [0, 0]})


# --------------------------------------------------------------------------------------------
# Zemax Grid Sag .DAT
# --------------------------------------------------------------------------------------------

def _published_dat(path, nx, ny, delx, dely, unitflag, xdec, ydec, f, unit_mm, derivatives=True, nodata=(),
                   fxy=asym_xy):
    """A Grid Sag file made here from the published layout (docs/formats-shop.md §2), not by surfvar's
    writer: header, then rows from the +y edge down, each from -x to +x; z in the unit, d2z/dxdy
    per unit (``f`` gives z, dz/dx, dz/dy and ``fxy`` d2z/dxdy, mm); nodata points ``0 0 0 0 1``.
    Returns the node coordinates (mm) row by row."""
    lines = ["! written by the test from the published Grid Sag layout", f"{nx} {ny} {delx} {dely} {unitflag} "
             f"{xdec} {ydec}"]
    nodes = []
    for r in range(ny):
        yv = (ydec + ((ny - 1) / 2 - r) * dely) * unit_mm
        for c in range(nx):
            xv = (xdec + (c - (nx - 1) / 2) * delx) * unit_mm
            nodes.append((xv, yv))
            if (c, r) in nodata:
                lines.append("0 0 0 0 1")
                continue
            z, zx, zy = (float(v) for v in f(xv, yv))
            zxy = float(fxy(xv, yv))
            vals = (z / unit_mm, zx, zy, zxy * unit_mm) if derivatives else (z / unit_mm, 0, 0, 0)
            lines.append(" ".join(f"{v:.17g}" for v in vals) + (" 0" if nodata else ""))
    path.write_text("\n".join(lines) + "\n")
    return nodes


@pytest.mark.truth("source file: a Grid Sag .DAT written by the test from the published layout")
def test_read_grid_sag_places_every_node_of_a_published_layout_file(tmp_path):
    p = tmp_path / "asym.dat"
    nx, ny = 7, 5
    nodes = _published_dat(p, nx, ny, 0.5, 0.75, 1, 0.3, -0.2, asym, 10.0, nodata={(6, 0)})     # cm
    m = read_grid_sag(p)
    assert (m.nx, m.ny) == (nx, ny) and m.meta["unit"] == "cm"
    assert np.isclose(m.dx, 5.0) and np.isclose(m.dy, 7.5)
    assert np.allclose(m.centre, (3.0, -2.0))
    # every node: its file position -> the reader's (x, y) and value
    k = 0
    for r in range(ny):
        for c in range(nx):
            xv, yv = nodes[k]
            k += 1
            i = int(np.argmin(np.abs(m.x - xv)))
            j = int(np.argmin(np.abs(m.y - yv)))
            assert np.isclose(m.x[i], xv) and np.isclose(m.y[j], yv)
            if (c, r) == (6, 0):
                assert np.isnan(m.z[j, i]) and i == nx - 1 and j == ny - 1      # +x, +y corner
                continue
            tz, tx, ty = asym(xv, yv)
            assert m.z[j, i] == pytest.approx(float(tz), abs=1e-15)
            assert m.zx[j, i] == pytest.approx(float(tx), abs=1e-15)
            assert m.zy[j, i] == pytest.approx(float(ty), abs=1e-15)
            assert m.zxy[j, i] == pytest.approx(float(asym_xy(xv, yv)), abs=1e-15)
    # and between the nodes: the map is cubic in x and y, so the interpolant is exact
    px, py = np.random.default_rng(7).uniform(-12, 18, 400), np.random.default_rng(8).uniform(-17, 13, 400)
    keep = ~((px > 18.0 - 5.0) & (py > 13.0 - 7.5))          # the cell at the nodata corner
    v = m.evaluate(px[keep], py[keep])
    assert np.max(np.abs(v - asym(px[keep], py[keep])[0])) < 1e-15


def test_read_grid_sag_without_derivatives_estimates_them(tmp_path):
    p = tmp_path / "noderiv.dat"
    q = lambda x, y: (1e-3 * x * x - 2e-3 * x * y + 3e-4 * y, 0, 0)     # noqa: E731  (quadratic)
    _published_dat(p, 6, 8, 1.0, 0.5, 0, -1.0, 2.0, q, 1.0, derivatives=False)
    m = read_grid_sag(p)
    assert not m.has_derivatives and "estimated" in m.meta["derivatives"]
    px = np.random.default_rng(9).uniform(m.x[0], m.x[-1], 300)
    py = np.random.default_rng(10).uniform(m.y[0], m.y[-1], 300)
    assert np.max(np.abs(m.evaluate(px, py) - q(px, py)[0])) < 1e-15


def _parse_dat_independently(text):
    """Minimal Grid Sag parser of the test: header and rows, first row at +y."""
    rows = [ln.split() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("!")]
    nx, ny = int(rows[0][0]), int(rows[0][1])
    delx, dely, flag, xdec, ydec = (float(v) for v in rows[0][2:])
    data = np.array([[float(v) for v in r] for r in rows[1:]])
    assert data.shape[0] == nx * ny
    out = {}
    for k, row in enumerate(data):
        r, c = divmod(k, nx)
        out[(xdec + (c - (nx - 1) / 2) * delx, ydec + ((ny - 1) / 2 - r) * dely)] = row
    return (nx, ny, delx, dely, int(flag), xdec, ydec), out


@pytest.mark.truth("round trip: surfvar's Grid Sag writer read by the test's own minimal parser")
def test_write_grid_sag_output_follows_the_published_layout(tmp_path):
    x = np.linspace(-4.0, 8.0, 7)
    y = np.linspace(1.0, 9.0, 9)
    m = sample_shape(asym, x, y)
    z = m.z.copy()
    z[0, 0] = np.nan                        # -x, -y corner: the first entry of the last file row
    m = SurfaceMap(x, y, z, m.zx, m.zy, m.zxy)
    p = write_grid_sag(tmp_path / "out.DAT", m, unit="in", comments=["system two-mirror", "surface 3 M2 µm"])
    text = p.read_bytes().decode("ascii")
    assert text.startswith("! system two-mirror\r\n! surface 3 M2 um\r\n")
    head, nodes = _parse_dat_independently(text)
    assert head[:2] == (7, 9) and head[4] == 2
    assert np.isclose(head[2] * 25.4, 2.0) and np.isclose(head[3] * 25.4, 1.0)
    assert np.isclose(head[5] * 25.4, 2.0) and np.isclose(head[6] * 25.4, 5.0)
    first = list(nodes)[0]
    assert np.allclose(np.array(first) * 25.4, (-4.0, 9.0))          # -x, +y corner first
    for (xu, yu), row in nodes.items():
        xv, yv = xu * 25.4, yu * 25.4
        if np.isclose(xv, -4.0) and np.isclose(yv, 1.0):
            assert list(row) == [0, 0, 0, 0, 1]
            continue
        tz, tx, ty = asym(xv, yv)
        assert row[4] == 0
        assert row[0] * 25.4 == pytest.approx(float(tz), abs=1e-15)
        assert row[1] == pytest.approx(float(tx), abs=1e-15) and row[2] == pytest.approx(float(ty), abs=1e-15)
        assert row[3] / 25.4 == pytest.approx(float(asym_xy(xv, yv)), abs=1e-14)
    back = read_grid_sag(p)
    assert np.allclose(back.x, x) and np.allclose(back.y, y)
    assert np.allclose(back.z, m.z, atol=1e-18, equal_nan=True)


@pytest.mark.parametrize("text, match", [
    ("", r"bad\.dat: no Grid Sag header"),
    ("5 5 1 1 0 0\n", r"bad\.dat:1: Grid Sag header must be"),
    ("5 5 1 1 7 0 0\n", r"bad\.dat:1: .*unitflag 7 unknown"),
    ("5 5 -1 1 0 0 0\n", r"bad\.dat:1: .*delx, dely must be > 0"),
    ("2 2 1 1 0 0 0\n0 0 0 0\n0 0 0 x\n", r"bad\.dat:3: data: 'x' is not a number"),
    ("2 2 1 1 0 0 0\n0 0 0 0\n0 0 0\n", r"bad\.dat:3: Grid Sag data line must be"),
    ("2 2 1 1 0 0 0\n0 0 0 0\n0 0 0 0 2\n", r"bad\.dat:3: Grid Sag nodata flag"),
    ("2 2 1 1 0 0 0\n0 0 0 0\n0 0 0 0\n", r"bad\.dat: the header \(line 1\) announces 2 x 2 = 4 data lines, the "
                                         r"file has 2 \(truncated\?\)"),
    ("1 1 1 1 0 0 0\n0 0 0 0\n0 0 0 0\n", r"bad\.dat:1: .*nx = 1 must be an integer >= 2"),
])
def test_read_grid_sag_errors_name_file_and_line(tmp_path, text, match):
    p = tmp_path / "bad.dat"
    p.write_text(text)
    with pytest.raises(InputError, match=match):
        read_grid_sag(p)


def test_write_grid_sag_refuses_what_opticstudio_cannot_read(tmp_path):
    m = SurfaceMap(np.arange(4.0), np.arange(6.0), np.zeros((6, 4)))
    with pytest.raises(InputError, match="at least 5 x 5"):
        write_grid_sag(tmp_path / "x.dat", m)
    with pytest.raises(InputError, match="unit 'um' unknown"):
        write_grid_sag(tmp_path / "x.dat", SurfaceMap(np.arange(5.0), np.arange(5.0), np.zeros((5, 5))), unit="um")


# --------------------------------------------------------------------------------------------
# CODE V INT
# --------------------------------------------------------------------------------------------

def _published_int(path, nx, ny, wvl, ssz, nda, counts_of, extent_comment=None):
    """An INT file made here from the published layout (docs/formats-shop.md §3) with surfvar's choices:
    ``GRD nx ny`` columns first, the first row of integers at +y, left to right."""
    lines = ["! written by the test"]
    if extent_comment:
        lines.append("! surfvar extent_mm: " + " ".join(repr(float(v)) for v in extent_comment))
    lines += ["ASYMMETRIC TEST MAP", f"GRD {nx} {ny} SUR WVL {wvl} SSZ {ssz} NDA {nda}"]
    vals = [counts_of(c, r) for r in range(ny) for c in range(nx)]
    for k in range(0, len(vals), 7):                    # 7 per line: rows do not align with lines
        lines.append(" ".join(str(v) for v in vals[k:k + 7]))
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.truth("source file: a CODE V INT grid written by the test from the published layout")
def test_read_int_orientation_and_scale_of_a_published_layout_file(tmp_path):
    nx, ny = 9, 6
    extent = (-8.0, 8.0, -2.0, 8.0)                     # nodes' hull, mm
    xs = np.linspace(*extent[:2], nx)
    ys_top_down = np.linspace(extent[3], extent[2], ny)
    wvl, ssz = 0.6328, 2000
    def counts(c, r):
        return 32767 if (c, r) == (0, 0) else int(round(asym(xs[c], ys_top_down[r])[0] * 1e3 * ssz / wvl))
    p = tmp_path / "asym.int"
    _published_int(p, nx, ny, wvl, ssz, 32767, counts)
    m = read_int(p, extent=extent)
    assert (m.nx, m.ny) == (nx, ny)
    assert m.meta["title"] == "ASYMMETRIC TEST MAP" and m.meta["wavelength_um"] == wvl
    for r in range(ny):
        for c in range(nx):
            j = ny - 1 - r
            assert np.isclose(m.x[c], xs[c]) and np.isclose(m.y[j], ys_top_down[r])
            if (c, r) == (0, 0):
                assert np.isnan(m.z[j, c])            # the -x, +y corner
                continue
            assert m.z[j, c] == pytest.approx(counts(c, r) * wvl / ssz * 1e-3, abs=1e-18)
    # the quantized map is the asymmetric one to half a count
    X, Y = m.meshgrid()
    ok = np.isfinite(m.z)
    assert np.max(np.abs(m.z[ok] - asym(X, Y)[0][ok])) <= 0.5 * wvl / ssz * 1e-3 + 1e-18
    # a swapped GRD order would not even fit: the reader would read 6 columns of 9 rows
    assert m.z.shape == (6, 9)


def test_read_int_needs_a_lateral_scale_and_reads_surfvars_comment(tmp_path):
    p = tmp_path / "a.int"
    _published_int(p, 3, 2, 1.0, 100, 32767, lambda c, r: c + 10 * r)
    with pytest.raises(InputError, match="no lateral scale"):
        read_int(p)
    _published_int(p, 3, 2, 1.0, 100, 32767, lambda c, r: c + 10 * r, extent_comment=(-1, 1, 0, 2))
    m = read_int(p)
    assert np.allclose(m.x, [-1, 0, 1]) and np.allclose(m.y, [0, 2])
    assert np.allclose(m.z * 1e3 * 100, [[10, 11, 12], [0, 1, 2]])


def _parse_int_independently(text):
    """Minimal INT parser of the test: GRD nx ny (columns first), integers from the +y row."""
    body = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("!")]
    grd = body[1].split()
    assert grd[0] == "GRD" and grd[3] == "SUR"
    kv = dict(zip(grd[4::2], grd[5::2]))
    nx, ny = int(grd[1]), int(grd[2])
    ints = [int(v) for ln in body[2:] for v in ln.split()]
    assert len(ints) == nx * ny
    return nx, ny, float(kv["WVL"]), int(kv["SSZ"]), int(kv["NDA"]), np.array(ints).reshape(ny, nx)


@pytest.mark.truth("round trip: surfvar's INT writer read by the test's own minimal parser")
def test_write_int_output_follows_the_chosen_layout(tmp_path):
    x = np.linspace(-6.0, 6.0, 13)
    y = np.linspace(-3.0, 9.0, 7)
    X, Y = np.meshgrid(x, y)
    z = asym(X, Y)[0] * 1e3                       # a deformation of up to ~0.3 mm: counts use the full range
    z[-1, 0] = np.nan                             # -x, +y corner: the first integer of the file
    m = SurfaceMap(x, y, z)
    info = write_int(tmp_path / "out.int", m, wavelength_um=0.55, title="t", comments=["surface 3 M2"])
    text = (tmp_path / "out.int").read_text()
    nx, ny, wvl, ssz, nda, ints = _parse_int_independently(text)
    assert (nx, ny, wvl, ssz) == (13, 7, 0.55, info["ssz"])
    assert ints[0, 0] == nda and np.max(np.abs(ints[ints != nda])) <= 32766
    for r in range(ny):
        for c in range(nx):
            if (r, c) == (0, 0):
                continue
            want = z[ny - 1 - r, c] * 1e3          # µm
            assert abs(ints[r, c] * wvl / ssz - want) <= 0.5 * wvl / ssz + 1e-12
    back = read_int(tmp_path / "out.int")
    assert np.allclose(back.x, x) and np.allclose(back.y, y)
    assert np.nanmax(np.abs(back.z - z)) <= 0.5 * info["resolution_um"] * 1e-3 + 1e-15


@pytest.mark.parametrize("text, match", [
    ("! only comments\n", r"bad\.int: no GRD line"),
    ("t\nGRD 2 2 SUR WVL 1 NDA 9\n1 2 3 4\n", r"bad\.int:2: GRD line has no SSZ"),
    ("t\nGRD 2 2 WFR WVL 1 SSZ 1 NDA 9\n1 2 3 4\n", r"bad\.int:2: a WFR grid \(wavefront\)"),
    ("t\nGRD 2 2 SUR WVL 1 SSZ 1 FOO 9\n1 2 3 4\n", r"bad\.int:2: GRD: unknown word 'FOO'"),
    ("t\nGRD 2 2 SUR WVL 1 SSZ 1 NDA 9\n1 2 3\n", r"bad\.int: GRD \(line 2\) announces 2 x 2 = 4 values"),
    ("t\nGRD 2 2 SUR WVL 1 SSZ 1 NDA 9\n1 2\n3 4.5\n", r"bad\.int:4: INT values must be integers"),
    ("t\nZFR 37 SUR WVL 1 SSZ 1\n", r"bad\.int:2: a ZFR"),
])
def test_read_int_errors_name_file_and_line(tmp_path, text, match):
    p = tmp_path / "bad.int"
    p.write_text(text)
    with pytest.raises(InputError, match=match):
        read_int(p, extent=(0, 1, 0, 1))
