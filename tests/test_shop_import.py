"""Grid Sag surfaces in prescriptions: a ``.zmx`` GRID_SAG surface with its ``.DAT``, a CODE V
surface with an INT deformation, and the writers that write them.

Truths: prescription and grid files written by these tests from the published layouts
(docs/formats-shop.md, which also states surfvar's conventions for where the file is named),
traced by surfvar against the same system carrying the exact function the test wrote: the map
``z = a x + b x y² + c y³`` is cubic in x and y, so the bicubic interpolant with the file's
derivatives reproduces it exactly and the traced path lengths agree to rounding, while a
mirrored or transposed reading would differ by the map's own size (checked). The writers'
grid files are read by the test's own minimal parsers.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from surfvar import native
from surfvar.errors import InputError, UnsupportedFeatureError
from surfvar.importing import load
from surfvar.model import Aperture, OpticalSystem, Surface, SystemAperture
from surfvar.shapes import Conic, GridSagShape, Plane, SumShape, XYPolynomial
from surfvar.shop.grid import sample_shape
from surfvar.shop.gridsag import fold_for_grid_sag
from surfvar.tracer import launch_rays, propagate

from test_shop_grid import _parse_dat_independently, _parse_int_independently, _published_dat, _published_int

A, B, C = 2e-6, 3e-9, -5e-9              # a small asymmetric error (mm): slopes ~1e-5


def asym(X, Y):
    X = np.asarray(X, float)
    Y = np.asarray(Y, float)
    return A * X + B * X * Y ** 2 + C * Y ** 3, A + B * Y ** 2 + 0 * X, 2 * B * X * Y + 3 * C * Y ** 2


def asym_xy(X, Y):
    return 2 * B * np.asarray(Y, float) + 0 * np.asarray(X, float)


def dat(path, *args, **kw):
    """:func:`test_shop_grid._published_dat` with this module's map."""
    return _published_dat(path, *args, fxy=asym_xy, **kw)


class Exact:
    """The test's map as a shape part (sag and gradient), for SumShape."""

    def __init__(self, f=asym):
        self.f = f

    def sag(self, x, y):
        return self.f(x, y)[0]

    def sag_gradient(self, x, y):
        return self.f(x, y)


def mirror_system(shape, curvature=0.0):
    """A collimated 24 mm beam on a mirror 100 mm behind the stop, focus (or plane) behind it."""
    return OpticalSystem(
        surfaces=(Surface(thickness=math.inf),
                  Surface(thickness=100.0, semi_diameter=12.0, label="STOP"),
                  Surface(shape=shape, thickness=-100.0, mirror=True, semi_diameter=16.0, label="M"),
                  Surface()),
        stop=1, aperture=SystemAperture("epd", 24.0), name="flat-mirror")


def traced_opl(system):
    """(OPL at the image plane, hits on the mirror) of a pupil grid, on-axis field."""
    g = np.linspace(-0.95, 0.95, 15)
    px, py = (a.ravel() for a in np.meshgrid(g, g))
    keep = px ** 2 + py ** 2 <= 0.95 ** 2
    px, py = px[keep], py[keep]
    st = launch_rays(system, np.zeros_like(px), np.zeros_like(px), px, py)
    rec = {}
    propagate(system, st, 3, record=rec, record_surfaces=[2])
    assert st.valid.all()
    return st.opl.copy(), rec[2]["x"], rec[2]["y"]


# --------------------------------------------------------------------------------------------
# Zemax GRID_SAG
# --------------------------------------------------------------------------------------------

ZMX = """VERS 190513 80 123457 L123457
MODE SEQ
NAME grid sag test
UNIT MM X W X CM MR CPMM
ENPD 24
FTYP 0 0 1 1 0 0 0
XFLN 0
YFLN 0
FWGN 1
WAVM 1 0.55 1
PWAV 1
SURF 0
  TYPE STANDARD
  FIMP 
  CURV 0.0
  DISZ INFINITY
SURF 1
  STOP
  TYPE STANDARD
  FIMP 
  CURV 0.0
  DISZ 100
  DIAM 12 1 0 0 1 ""
SURF 2
  COMM M
  TYPE GRID_SAG
  FIMP {fimp}
  CURV {curv}
  CONI {coni}
{parms}  DISZ -100
  GLAS MIRROR 0 0 1.5 40 0 0 0 0 0 0
  DIAM 16 1 0 0 1 ""
SURF 3
  TYPE STANDARD
  CURV 0.0
  DISZ 0
"""


def _zmx(tmp_path, fimp="asym.DAT", curv=0.0, coni=0.0, parms="", name="gs.zmx"):
    p = tmp_path / name
    p.write_text(ZMX.format(fimp=fimp, curv=curv, coni=coni, parms=parms).replace("\n", "\r\n"))
    return p


@pytest.mark.truth("source file: a .zmx GRID_SAG surface and its .DAT written by the test from the published layout")
def test_zmx_grid_sag_surface_traces_the_file_s_map_with_its_orientation(tmp_path):
    # a 9 x 7 grid in cm, decentred: the first line is the -x, +y corner
    dat(tmp_path / "asym.DAT", 9, 7, 0.4, 0.5, 1, 0.05, -0.1, asym, 10.0)
    imp = load(_zmx(tmp_path, curv=-1 / 400, coni=-1.0, parms="  PARM 2 1e-9\n"))
    shape = imp.system.surfaces[2].shape
    assert isinstance(shape, GridSagShape)
    assert shape.base.kind == "even_asphere" and shape.base.curvature == -1 / 400
    assert shape.base.coefficients == (0.0, 1e-9)
    assert any("Grid Sag 9 x 7 grid from asym.DAT" in n for n in imp.notes)
    g = shape.grid
    assert np.allclose(g.extent, (-15.5, 16.5, -16.0, 14.0))
    # point by point: sag = base + the test's cubic, exactly
    rng = np.random.default_rng(1)
    px, py = rng.uniform(-15.5, 16.5, 500), rng.uniform(-16, 14, 500)
    base = shape.base.sag(px, py)
    assert np.max(np.abs(shape.sag(px, py) - base - asym(px, py)[0])) < 1e-15
    # in the traced path lengths: the same system carrying the exact function
    flat = _zmx(tmp_path, curv=0.0, name="flat.zmx")
    sys_grid = load(flat).system
    t_grid, hx, hy = traced_opl(sys_grid)
    exact = sys_grid.with_surface(2, shape=SumShape(Plane(), (Exact(),)))
    t_exact, _, _ = traced_opl(exact)
    assert np.max(np.abs(t_grid - t_exact)) < 1e-12
    # the first-order law (Fermat): a mirror moved by dz lengthens the double pass by 2 dz
    t_flat, _, _ = traced_opl(sys_grid.with_surface(2, shape=Plane()))
    dz = asym(hx, hy)[0]
    assert np.allclose(t_grid - t_flat, 2 * dz, atol=1e-4 * np.max(np.abs(dz)))
    # a reader that flipped y (first line at -y) or x would trace a different surface
    for flip in (lambda X, Y: asym(X, -Y), lambda X, Y: asym(-X, Y)):
        t_flip, _, _ = traced_opl(sys_grid.with_surface(2, shape=SumShape(Plane(), (Exact(flip),))))
        assert np.max(np.abs(t_flip - t_grid)) > 0.3 * np.max(np.abs(2 * dz))


@pytest.mark.parametrize("fimp, make, match", [
    ("", False, r"gs\.zmx:\d+: surface 2: TYPE GRID_SAG names no grid file"),
    ("missing.DAT", False, r"gs\.zmx:\d+: surface 2: Grid Sag file 'missing.DAT' not found"),
    ("bad.dat", True, r"gs\.zmx:\d+: surface 2: Grid Sag file: .*bad\.dat:2: Grid Sag header must be"),
])
def test_zmx_grid_sag_file_problems_are_one_line_errors(tmp_path, fimp, make, match):
    if make:
        (tmp_path / "bad.dat").write_text("! x\n5 5 1 1 0\n")
    with pytest.raises(InputError, match=match):
        load(_zmx(tmp_path, fimp=fimp))


def test_zmx_grid_sag_finds_a_windows_path_beside_the_file_and_refuses_unknown_parms(tmp_path):
    dat(tmp_path / "asym.DAT", 5, 5, 1.0, 1.0, 0, 0.0, 0.0, asym, 1.0)
    s = load(_zmx(tmp_path, fimp=r"C:\Users\me\Documents\Zemax\Objects\Grid Files\ASYM.dat")).system
    assert isinstance(s.surfaces[2].shape, GridSagShape)
    with pytest.raises(UnsupportedFeatureError, match=r"PARM 9 = 1.0 has no meaning surfvar knows for TYPE GRID_SAG"):
        load(_zmx(tmp_path, parms="  PARM 9 1\n"))


@pytest.mark.truth("round trip: write_zmx's Grid Sag surface and .DAT read by the test's parser and by the reader")
def test_write_zmx_writes_grid_sag_surfaces_that_read_back(tmp_path):
    x = np.linspace(-17.0, 17.0, 35)
    y = np.linspace(-16.0, 18.0, 18)
    shape = GridSagShape(Conic(curvature=-1 / 300, conic=-0.5), sample_shape(asym, x, y))
    system = mirror_system(shape)
    from surfvar.importers.zemax import write_zmx

    text = write_zmx(system, tmp_path / "w.zmx", grid_comments=["test"])
    assert "  TYPE GRID_SAG\r\n  FIMP w_S2.DAT\r\n" in text
    dat = (tmp_path / "w_S2.DAT").read_text()
    head, nodes = _parse_dat_independently(dat)
    assert head[:2] == (35, 18) and head[4] == 0 and np.isclose(head[5], 0.0) and np.isclose(head[6], 1.0)
    for (xv, yv), row in nodes.items():
        assert row[0] == pytest.approx(float(asym(xv, yv)[0]), abs=1e-18)
    back = load(tmp_path / "w.zmx").system
    bs = back.surfaces[2].shape
    assert isinstance(bs, GridSagShape) and bs.base == shape.base
    px, py = np.random.default_rng(2).uniform(-16, 16, 400), np.random.default_rng(3).uniform(-15, 17, 400)
    assert np.max(np.abs(bs.sag(px, py) - shape.sag(px, py))) < 1e-15
    t0, _, _ = traced_opl(system)
    t1, _, _ = traced_opl(back)
    assert np.max(np.abs(t0 - t1)) < 1e-12


def test_write_zmx_refuses_a_grid_sag_on_a_base_opticstudio_lacks_and_fold_makes_one(tmp_path):
    from surfvar.importers.zemax import write_zmx

    xy = XYPolynomial(curvature=-1 / 300, norm_radius=20.0, coefficients=(0, 0, 1e-3, 0, -2e-3, 0, 5e-4))
    x = np.linspace(-17.0, 17.0, 69)
    with pytest.raises(UnsupportedFeatureError, match=r"surface 2: a Grid Sag surface on a 'xy_polynomial' base"):
        write_zmx(mirror_system(GridSagShape(xy, sample_shape(asym, x, x))), tmp_path / "no.zmx")
    folded = fold_for_grid_sag(xy, Exact(), x, x)
    assert folded.base == Conic(curvature=-1 / 300)
    px, py = np.random.default_rng(4).uniform(-15, 15, 300), np.random.default_rng(5).uniform(-15, 15, 300)
    want = xy.sag(px, py) + asym(px, py)[0]
    assert np.max(np.abs(folded.sag(px, py) - want)) < 1e-9      # quartic departure: h^4 interpolation
    write_zmx(mirror_system(folded), tmp_path / "yes.zmx")
    back = load(tmp_path / "yes.zmx").system.surfaces[2].shape
    assert np.max(np.abs(back.sag(px, py) - folded.sag(px, py))) < 1e-15


# --------------------------------------------------------------------------------------------
# CODE V INT
# --------------------------------------------------------------------------------------------

SEQ = """RDM N;LEN "test"
TIT 'int test'
DIM M
WL 550
REF 1
EPD 24
YAN 0
SO 0 1e13
S 0 100
  STO
  CIR 12
S 0 -100 REFL
  SLB 'M'
  {cir}
  {int_line}
SI 0 0
GO
"""


def _int_counts(nx, ny, extent, wvl, ssz):
    xs = np.linspace(extent[0], extent[1], nx)
    ys_top_down = np.linspace(extent[3], extent[2], ny)
    return lambda c, r: int(round(asym(xs[c], ys_top_down[r])[0] * 1e3 * ssz / wvl))


@pytest.mark.truth("source file: a CODE V .seq with INT and its grid written by the test from the published layout")
def test_codev_int_deformation_traces_the_file_s_map_with_its_orientation(tmp_path):
    extent = (-14.0, 18.0, -16.0, 16.0)
    nx, ny, wvl, ssz = 65, 33, 0.55, 20000
    _published_int(tmp_path / "asym.int", nx, ny, wvl, ssz, 32767, _int_counts(nx, ny, extent, wvl, ssz),
                   extent_comment=extent)
    p = tmp_path / "m.seq"
    p.write_text(SEQ.format(cir="CIR 16", int_line="INT 'asym.int'"))
    imp = load(p)
    shape = imp.system.surfaces[2].shape
    assert isinstance(shape, GridSagShape) and shape.base == Plane()
    assert any("INT deformation asym.int, 65 x 33 grid" in n and "surfvar extent comment" in n for n in imp.notes)
    assert np.allclose(shape.grid.extent, extent)
    t_int, hx, hy = traced_opl(imp.system)
    t_exact, _, _ = traced_opl(imp.system.with_surface(2, shape=SumShape(Plane(), (Exact(),))))
    dz = asym(hx, hy)[0]
    # half a count of quantization and the finite-difference derivatives of a 0.5 mm grid
    q = 0.5 * wvl / ssz * 1e-3
    assert np.max(np.abs(t_int - t_exact)) < 2 * 2 * q
    for flip in (lambda X, Y: asym(X, -Y), lambda X, Y: asym(-X, Y)):
        t_flip, _, _ = traced_opl(imp.system.with_surface(2, shape=SumShape(Plane(), (Exact(flip),))))
        assert np.max(np.abs(t_flip - t_int)) > 0.3 * np.max(np.abs(2 * dz))


def test_codev_int_without_extent_spans_the_clear_aperture_and_says_so(tmp_path):
    # no extent comment: the grid is taken to span the clear aperture (CIR 16) -- an assumption
    extent = (-16.0, 16.0, -16.0, 16.0)
    nx = ny = 33
    _published_int(tmp_path / "a.int", nx, ny, 0.55, 20000, 32767, _int_counts(nx, ny, extent, 0.55, 20000))
    p = tmp_path / "m.seq"
    p.write_text(SEQ.format(cir="CIR 16", int_line="INT 'a.int'"))
    imp = load(p)
    assert np.allclose(imp.system.surfaces[2].shape.grid.extent, extent)
    assert any("ASSUMED to span the clear aperture (radius 16 mm" in n for n in imp.notes)
    p.write_text(SEQ.format(cir="", int_line="INT 'a.int'"))
    with pytest.raises(InputError, match=r"m\.seq:\d+: surface 2: INT file a\.int has no lateral scale and the "
                                         r"surface has no clear aperture"):
        load(p)
    p.write_text(SEQ.format(cir="CIR 16", int_line="INT 'nothere.int'"))
    with pytest.raises(InputError, match=r"surface 2: INT file 'nothere.int' not found"):
        load(p)


@pytest.mark.truth("round trip: save_seq's INT file read by the test's parser and the .seq read back")
def test_save_seq_writes_int_deformations_that_read_back(tmp_path):
    from surfvar.importers.codev import save_seq

    x = np.linspace(-17.0, 17.0, 69)
    y = np.linspace(-16.0, 18.0, 35)
    base = XYPolynomial(curvature=-1 / 300, norm_radius=20.0, coefficients=(0, 0, 1e-3, 0, -2e-3, 0, 5e-4))
    shape = GridSagShape(base, sample_shape(asym, x, y))
    system = mirror_system(shape)
    save_seq(system, tmp_path / "w.seq")
    text = (tmp_path / "w.seq").read_text()
    assert "  SPS XYP\n" in text and "  INT 'w_S2.int'\n" in text
    nx, ny, wvl, ssz, nda, ints = _parse_int_independently((tmp_path / "w_S2.int").read_text())
    assert (nx, ny, wvl) == (69, 35, system.wavelength)
    X, Y = np.meshgrid(x, y[::-1])                       # first row at +y
    assert np.max(np.abs(ints * wvl / ssz - asym(X, Y)[0] * 1e3)) <= 0.5 * wvl / ssz + 1e-12
    back = load(tmp_path / "w.seq").system.surfaces[2].shape
    assert isinstance(back, GridSagShape) and back.base == base
    px, py = np.random.default_rng(6).uniform(-16, 16, 400), np.random.default_rng(7).uniform(-15, 17, 400)
    assert np.max(np.abs(back.sag(px, py) - shape.sag(px, py))) < 2 * 0.5 * wvl / ssz * 1e-3


def test_native_yaml_of_an_imported_grid_sag_system_round_trips(tmp_path):
    dat(tmp_path / "asym.DAT", 7, 6, 5.0, 6.0, 0, 0.0, 0.0, asym, 1.0)
    s = load(_zmx(tmp_path)).system
    native.save(s, tmp_path / "s.yaml")
    assert native.load(tmp_path / "s.yaml") == s
