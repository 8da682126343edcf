"""Zemax .zmx reader and writer (surfvar.importers.zemax / zemax_write).

Numbers asserted on real files were read off the files by eye (/work/shared/lenses, the shared
read-only set); synthetic files are written in the tests. Geometry checks use the model's own
frame computation against closed forms (fold mirror, inverse coordinate break, tilted plane).
"""
from __future__ import annotations

import math
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest

from surfvar import glass, importing
from surfvar.errors import InputError, UnsupportedFeatureError
from surfvar.importers import zemax
from surfvar.importers.zemax import write_zmx
from surfvar.model import (Aperture, Field, Frame, Medium, OpticalSystem, Surface, SystemAperture,
                           Transform, Wavelength, rotation_x, rotation_y)
from surfvar.shapes import shape_from_dict

LENSES = Path(__file__).resolve().parents[2] / "shared" / "lenses"
IN = 25.4


def lens(rel: str) -> Path:
    p = LENSES / rel
    if not p.exists():
        pytest.skip(f"shared lens file {rel} not available under {LENSES}")
    return p


def zmx(tmp_path: Path, text: str, name: str = "t.zmx") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text).lstrip("\n"), encoding="utf-8")
    return p


@pytest.fixture
def old_glass_agf(tmp_path):
    """A user AGF with the obsolete SCHOTT names some sample files use (BK7, SK16). The
    coefficients are those of the built-in N-BK7 / N-SK16 (only the look-up mechanism is tested)."""
    nbk7, nsk16 = glass.lookup("N-BK7"), glass.lookup("N-SK16")
    meds = [Medium(kind="formula", name="BK7", formula=nbk7.formula, coefficients=nbk7.coefficients),
            Medium(kind="formula", name="SK16", formula=nsk16.formula, coefficients=nsk16.coefficients)]
    return glass.write_agf(tmp_path / "OLDSCHOTT.agf", meds)


MINI = """
MODE SEQ
UNIT MM X W X CM MR CPMM
ENPD 10
FTYP 0 0 1 1 0 0 0
XFLN 0
YFLN 0
WAVM 1 0.55 1
PWAV 1
SURF 0
  TYPE STANDARD
  CURV 0.0
  DISZ INFINITY
SURF 1
  STOP
{surf1}
SURF 2
  TYPE STANDARD
  CURV 0.0
  DISZ 0
"""


def mini(tmp_path, surf1: str, **fmt) -> Path:
    body = textwrap.indent(textwrap.dedent(surf1).strip("\n"), "  ")
    return zmx(tmp_path, MINI.format(surf1=body, **fmt))


# ------------------------------------------------------------------------------------------------
# real files: numbers read off the files
# ------------------------------------------------------------------------------------------------

@pytest.mark.truth("source file: numbers read off the .zmx")
def test_lens1_prescription_fields_wavelengths():
    r = zemax.load(lens("optiland/lens1.zmx"))
    s = r.system
    assert len(s.surfaces) == 9 and s.stop == 5
    assert s.aperture == SystemAperture("epd", 8.333333969116211)
    assert s.surfaces[1].shape.to_dict() == {"kind": "sphere", "curvature": 0.08038721978664398}
    assert s.surfaces[1].thickness == 5.514017105102539
    assert s.surfaces[7].thickness == 18.660079956054688
    assert s.surfaces[5].shape.kind == "plane"
    m = s.surfaces[1].medium                      # GLAS N-SK16 1 0 1.6207046508789062 60.27947998046875
    assert (m.kind, m.name, m.nd, m.vd) == ("model", "N-SK16", 1.6207046508789062, 60.27947998046875)
    assert s.surfaces[2].medium.kind == "air"
    assert s.field_type == "angle"
    assert [(f.x, f.y) for f in s.fields] == [(0.0, 0.0), (0.0, 8.485281610363037), (0.0, 12.000000333930423)]
    assert [w.um for w in s.wavelengths] == [0.48613269999999997, 0.58756180000000002, 0.65627250000000004]
    assert s.primary == 1
    assert s.object_at_infinity


@pytest.mark.truth("closed form: a fold sends the beam up")
def test_fold_mirror_sends_beam_up_and_keeps_signs():
    s = zemax.load(lens("optiland/one_mirror_up_45deg.zmx")).system
    cb3, m4, cb5 = s.surfaces[3], s.surfaces[4], s.surfaces[5]
    assert cb3.coordinate_break == Transform(tilt_x=45.0)
    assert m4.mirror and m4.label == "M1" and m4.semi_diameter == 14.142135623730955
    assert cb5.coordinate_break == Transform(tilt_x=45.0) and cb5.thickness == -20.0
    assert s.surfaces[1].label == "dummy"
    img = s.frames[6]
    # stop at z = 10, mirror at z = 40; after CB(45), mirror, CB(45) the axis is -y, so DISZ -20
    # moves to y = +20 (docs/formats-zemax.md §4)
    np.testing.assert_allclose(img.origin, [0.0, 20.0, 40.0], atol=1e-12)
    np.testing.assert_allclose(img.rotation[:, 2], [0.0, -1.0, 0.0], atol=1e-15)


@pytest.mark.truth("source file: numbers read off the .zmx")
def test_latin1_thorlabs_asphere():
    r = zemax.load(lens("optiland/lens_thorlabs_iso_8859_1.zmx"))
    s = r.system
    assert any("cp1252" in n or "latin" in n for n in r.notes)
    assert s.name.startswith("AL1815-C  Ø18 mm, f=15 mm")
    sh = s.surfaces[1].shape
    assert sh.kind == "even_asphere" and sh.conic == -1.1
    assert sh.coefficients == (0.0, 3.69067205091e-05, -1.285461192617e-08, -1.400167659754e-10,
                               -2.51311664812e-13, 5.01789877647e-16, 5.855871513042e-18, -1.127794407419e-20)
    assert s.surfaces[1].thickness == 6.2
    assert s.surfaces[1].medium.name == "S-LAH64" and s.surfaces[1].medium.catalog == "OHARA"
    assert s.surfaces[1].apertures == (Aperture("circular", r_max=9.0),)          # FLAP 0 9.0 0
    assert s.surfaces[2].apertures == (Aperture("circular", r_max=7.258157225112),)
    assert s.aperture == SystemAperture("epd", 16.5)                            # ENPD 1.65E+1
    assert s.notes.endswith("TECHSUPPORT@THORLABS.COM")                         # NOTE chunks joined


@pytest.mark.truth("source file: numbers read off the .zmx")
def test_utf16_even_asphere_clear_aperture():
    r = zemax.load(lens("optiland/lens2.zmx"))
    assert any("utf-16" in n for n in r.notes)
    s = r.system
    assert s.name == "47728 Asphere F/1.5" and s.notes == "Lens Asphere 15mm F/1.5 UNCTD"
    sh = s.surfaces[1].shape
    assert sh.to_dict() == {"kind": "even_asphere", "curvature": 0.07544322897019992, "conic": -2.364143,
                            "coefficients": [0.0, 9.556697e-05, -2.6095260000000003e-07, 1.1246210000000001e-09,
                                             -2.9989079999999998e-12]}
    assert s.surfaces[1].label == "47728" and s.surfaces[1].medium.name == "L-BAL35"
    assert s.surfaces[1].apertures == (Aperture("circular", r_max=6.75),)        # CLAP 0 6.75 0
    assert s.surfaces[2].thickness == 19.982263937046813


@pytest.mark.truth("source file: numbers read off the .zmx")
def test_toroidal_cylinder_and_active_wavelengths():
    s = zemax.load(lens("optiland/thorlabs_lj1598l1.zmx")).system
    t = s.surfaces[1].shape
    assert t.to_dict() == {"kind": "toroidal", "curvature": 0.4950495049504951, "conic": 0.0,
                           "radius_of_rotation": 0.0, "coefficients": []}
    assert s.surfaces[1].apertures == (Aperture("rectangular", half_x=3.0, half_y=2.0),)   # SQAP 3.0 2 0
    # FTYP 0 0 1 3: one field of twelve, three of 24 WAVM slots; PWAV 2
    assert len(s.fields) == 1
    assert [w.um for w in s.wavelengths] == [0.4861, 0.5876, 0.6563]
    assert s.primary == 1
    # a y-cylinder: sag depends on y only
    assert t.sag(1.5, 0.0) == 0.0 and t.sag(0.0, 1.0) > 0


@pytest.mark.truth("source file: numbers read off the .zmx")
def test_inch_file_scaled_to_mm():
    s = zemax.load(lens("optiland/circular_aperture_example_with_aperture.zmx")).system
    assert s.aperture.kind == "epd" and s.aperture.value == pytest.approx(0.36 * IN, rel=1e-15)
    assert s.surfaces[2].shape.curvature == pytest.approx(-1.082696350000000030e-01 / IN, rel=1e-15)
    assert s.surfaces[2].thickness == pytest.approx(0.249 * IN, rel=1e-15)
    assert s.surfaces[2].semi_diameter == pytest.approx(1.2841571105002343 * IN, rel=1e-15)
    assert s.surfaces[10].apertures[0].r_max == pytest.approx(0.45 * IN, rel=1e-15)
    assert [f.y for f in s.fields] == [0.0, 35.0, 50.0]           # field angles are not lengths
    assert [w.um for w in s.wavelengths] == [0.58699999999999997]  # FTYP ... 3 1: one of three slots
    # GLAS N-SK4 2 2 ...: pickup of surface 2's glass
    assert s.surfaces[5].medium == s.surfaces[2].medium and s.surfaces[2].medium.name == "N-SK4"
    s2 = zemax.load(lens("optiland/circular_aperture_example_without_aperture.zmx")).system
    assert s2.surfaces[10].apertures == ()


def test_tilt_decenter_sample_and_user_agf(old_glass_agf):
    path = lens("skzemax/e07_TiltDecenterAndMFOperand.zmx")
    # SK16 is an obsolete SCHOTT glass, built in with SCHOTT's data; a user catalog comes first
    assert zemax.load(path).system.surfaces[1].medium.catalog == "SCHOTT"
    r = zemax.load(path, glass_catalogs=[old_glass_agf])
    s = r.system
    assert s.surfaces[1].medium.name == "SK16" and s.surfaces[1].medium.catalog == "OLDSCHOTT"
    assert s.surfaces[4].medium.name == "F2"
    cb1, cb2 = s.surfaces[3].coordinate_break, s.surfaces[6].coordinate_break
    assert cb1 == Transform(-0.062814902461408195, -0.058001069043036001, 0.0, -0.027239972197479499,
                            -0.072380002207503805, -0.000698957981352194, 0)
    assert cb2 == cb1.inverse()                            # PPAR pickups (x -1) and order flag 1
    assert s.surfaces[5].thickness == -1.0 and s.surfaces[6].thickness == 1.0
    # the lens is decentred and tilted; CB2 undoes CB1 at the same point, so the dummy surface 7
    # is back on the axis: z = 3.26 + 6.01 + 1
    f7 = s.frames[7]
    np.testing.assert_allclose(f7.origin, [0.0, 0.0, 3.26 + 6.01 + 1.0], atol=1e-13)
    np.testing.assert_allclose(f7.rotation, np.eye(3), atol=1e-15)
    assert not np.allclose(s.frames[4].origin[:2], 0.0)
    assert any(ig.keyword == "PZUP" for ig in r.ignored) and any(ig.keyword == "PPAR" for ig in r.ignored)


# ------------------------------------------------------------------------------------------------
# refusals on real files
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("rel, surf", [("optiland/curved_reflective_grating.zmx", 1),
                                       ("optiland/curved_transmission_grating.zmx", 3),
                                       ("optiland/flat_transmission_grating.zmx", 3)])
def test_gratings_refused_with_surface(rel, surf):
    p = lens(rel)
    with pytest.raises(UnsupportedFeatureError) as ei:
        zemax.load(p)
    msg = str(ei.value)
    assert msg.startswith(str(p) + ":") and f"surface {surf}: TYPE DGRATING" in msg


def test_nsc_refused():
    with pytest.raises(UnsupportedFeatureError, match=r"e02_SimpleRayTrace.zmx:2: MODE NSC"):
        zemax.load(lens("skzemax/e02_SimpleRayTrace.zmx"))


def test_empty_lens_refused():
    with pytest.raises(InputError, match=r"LENS.ZMX:6: ENPD 0"):
        zemax.load(lens("pyzdde/LENS.ZMX"))


# ------------------------------------------------------------------------------------------------
# units: an inch file against the same lens in mm
# ------------------------------------------------------------------------------------------------

ALL_SHAPES = """
MODE SEQ
UNIT {unit} X W X CM MR CPMM
ENPD {epd!r}
FTYP 1 0 2 1 0 0 0
XFLN 0 {fx!r}
YFLN 0 {fy!r}
WAVM 1 0.55 1
PWAV 1
SURF 0
  TYPE STANDARD
  CURV 0.0
  DISZ {t0!r}
SURF 1
  STOP
  TYPE EVENASPH
  CURV {c1!r}
  CONI -0.5
  PARM 1 {e1!r}
  PARM 2 {e2!r}
  PARM 3 {e3!r}
  DISZ {t1!r}
  GLAS ___BLANK 1 0 1.5 60
  DIAM {sd1!r} 1 0 0 1 ""
  CLAP {r0!r} {r1!r} 0
  OBDC {ox!r} {oy!r}
SURF 2
  TYPE ODDASPHE
  CURV {c2!r}
  PARM 1 {o1!r}
  PARM 2 {o2!r}
  PARM 3 {o3!r}
  DISZ {t2!r}
SURF 3
  TYPE TOROIDAL
  CURV {c3!r}
  CONI 0.2
  PARM 1 {R3!r}
  PARM 2 {a1!r}
  PARM 3 {a2!r}
  DISZ {t3!r}
SURF 4
  TYPE XPOLYNOM
  CURV {c4!r}
  XDAT 1 5
  XDAT 2 {rn4!r}
  XDAT 3 {x1!r}
  XDAT 5 {x3!r}
  XDAT 7 {x5!r}
  DISZ {t4!r}
SURF 5
  TYPE COORDBRK
  PARM 1 {dx!r}
  PARM 2 {dy!r}
  PARM 3 2.5
  DISZ {t5!r}
SURF 6
  TYPE SZERNSAG
  CURV {c6!r}
  PARM 0 1
  PARM 1 {za1!r}
  PARM 2 {za2!r}
  PARM 9 {zdx!r}
  PARM 10 {zdy!r}
  XDAT 1 6
  XDAT 2 {rn6!r}
  XDAT 4 {z2!r}
  XDAT 7 {z5!r}
  XDAT 8 {z6!r}
  DISZ {t6!r}
  SQAP {hx!r} {hy!r} 0
SURF 7
  TYPE STANDARD
  CURV 0.0
  DISZ 0
"""

INCH_VALUES = dict(epd=0.8, fx=0.1, fy=0.3, t0=20.0, c1=0.05, e1=1e-3, e2=-2e-4, e3=3e-6, t1=0.2, sd1=0.6,
                   r0=0.05, r1=0.55, ox=0.01, oy=-0.02, c2=-0.04, o1=2e-3, o2=-1e-3, o3=4e-4, t2=0.5,
                   c3=0.3, R3=-2.5, a1=1e-2, a2=-5e-4, t3=0.4, c4=0.01, rn4=0.7, x1=1e-3, x3=2e-3, x5=-3e-3,
                   t4=0.6, dx=0.02, dy=-0.03, t5=0.1, c6=-0.02, za1=1e-3, za2=2e-4, zdx=0.05, zdy=-0.04,
                   rn6=0.75, z2=1e-4, z5=-2e-4, z6=3e-4, t6=1.5, hx=0.7, hy=0.5)

# dimension of each value, as a power of length (curvatures 1/L, alpha_i on r^2i L^(1-2i), ...)
DIMENSION = dict(epd=1, fx=1, fy=1, t0=1, c1=-1, e1=-1, e2=-3, e3=-5, t1=1, sd1=1, r0=1, r1=1, ox=1, oy=1,
                 c2=-1, o1=0, o2=-1, o3=-2, t2=1, c3=-1, R3=1, a1=-1, a2=-3, t3=1, c4=-1, rn4=1, x1=1, x3=1,
                 x5=1, t4=1, dx=1, dy=1, t5=1, c6=-1, za1=-1, za2=-3, zdx=1, zdy=1, rn6=1, z2=1, z5=1, z6=1,
                 t6=1, hx=1, hy=1)


def _close_dicts(a, b, rel=1e-13):
    if isinstance(a, dict):
        assert set(a) == set(b)
        for k in a:
            _close_dicts(a[k], b[k], rel)
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _close_dicts(x, y, rel)
    elif isinstance(a, float):
        assert b == pytest.approx(a, rel=rel, abs=0.0)
    else:
        assert a == b


@pytest.mark.truth("law: a lens in inches equals the same lens in mm")
def test_inch_file_equals_same_lens_in_mm(tmp_path):
    mm_values = {k: v * IN ** DIMENSION[k] for k, v in INCH_VALUES.items()}
    s_in = zemax.load(zmx(tmp_path, ALL_SHAPES.format(unit="IN", **INCH_VALUES), "in.zmx")).system
    s_mm = zemax.load(zmx(tmp_path, ALL_SHAPES.format(unit="MM", **mm_values), "mm.zmx")).system
    assert s_in.field_type == "object_height"
    for a, b in zip(s_in.surfaces, s_mm.surfaces):
        _close_dicts(a.shape.to_dict(), b.shape.to_dict())
        assert a.thickness == pytest.approx(b.thickness, rel=1e-14)
        assert (a.semi_diameter is None) == (b.semi_diameter is None)
        for pa, pb in zip(a.apertures, b.apertures):
            _close_dicts(pa.to_dict(), pb.to_dict())
        if a.coordinate_break is not None:
            _close_dicts(a.coordinate_break.to_dict(), b.coordinate_break.to_dict())
    _close_dicts([(f.x, f.y) for f in s_in.fields], [(f.x, f.y) for f in s_mm.fields])
    assert s_in.aperture.value == pytest.approx(s_mm.aperture.value, rel=1e-15)


@pytest.mark.truth("law: sag similarity under scaling")
def test_inch_scaling_obeys_sag_similarity(tmp_path):
    """A shape read in inches and converted must satisfy z_mm(25.4 x, 25.4 y) = 25.4 z_in(x, y),
    where z_in is the same shape built from the raw inch numbers (independent of the exponents)."""
    v = INCH_VALUES
    s_in = zemax.load(zmx(tmp_path, ALL_SHAPES.format(unit="IN", **v))).system
    raw = {
        1: {"kind": "even_asphere", "curvature": v["c1"], "conic": -0.5, "coefficients": [v["e1"], v["e2"], v["e3"]]},
        2: {"kind": "odd_asphere", "curvature": v["c2"], "coefficients": [v["o1"], v["o2"], v["o3"]]},
        3: {"kind": "toroidal", "curvature": v["c3"], "conic": 0.2, "radius_of_rotation": v["R3"],
            "coefficients": [v["a1"], v["a2"]]},
        4: {"kind": "xy_polynomial", "curvature": v["c4"], "norm_radius": v["rn4"],
            "coefficients": [v["x1"], 0.0, v["x3"], 0.0, v["x5"]]},
        6: {"kind": "zernike_sag", "curvature": v["c6"], "asphere": [v["za1"], v["za2"]], "norm_radius": v["rn6"],
            "coefficients": [0.0, v["z2"], 0.0, 0.0, v["z5"], v["z6"]], "decenter": [v["zdx"], v["zdy"]],
            "extrapolate": True},
    }
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.5, 0.5, 50)
    for k, d in raw.items():
        z_in = shape_from_dict(d).sag(x, y)
        z_mm = s_in.surfaces[k].shape.sag(IN * x, IN * y)
        assert np.all(np.isfinite(z_in))
        np.testing.assert_allclose(z_mm, IN * z_in, rtol=1e-12, atol=1e-14, err_msg=f"surface {k}")
    cb = s_in.surfaces[5].coordinate_break
    assert (cb.dx, cb.dy, cb.tilt_x) == (pytest.approx(v["dx"] * IN), pytest.approx(v["dy"] * IN), 2.5)
    ap = s_in.surfaces[1].apertures[0]
    assert (ap.r_min, ap.r_max, ap.dx, ap.dy) == tuple(pytest.approx(v[k] * IN) for k in ("r0", "r1", "ox", "oy"))
    zs = s_in.surfaces[6].shape
    assert zs.ordering == "standard" and zs.extrapolate is True


# ------------------------------------------------------------------------------------------------
# fields and wavelengths: the active-slot rule
# ------------------------------------------------------------------------------------------------

SLOTS = """
MODE SEQ
UNIT MM X W X CM MR CPMM
ENPD 40
FTYP 0 0 {nf} {nw} 0 0 0 {nf}
XFLN 0 3 5 0 0 0 0 0 0 0 0 0
YFLN 0 10 20 7 0 0 0 0 0 0 0 0
FWGN 1 2 0 1 1 1 1 1 1 1 1 1
WAVM 1 0.405 1
WAVM 2 0.527 {w2}
WAVM 3 0.532 1
{more}
PWAV {pw}
SURF 0
  DISZ INFINITY
SURF 1
  STOP
  CURV 0.05757052389176742
  CONI -0.6
  DISZ 29.85
  GLAS F_SILICA 0 0 1.5 40
  DIAM 25 1 0 0 1 ""
SURF 2
  DISZ 36.5
SURF 3
  DISZ 0
"""
MORE = "\n".join(f"WAVM {i} 0.55 1" for i in range(4, 25))


def test_active_slot_rule_asl5040_like(tmp_path):
    # one field and one wavelength are active although 12 field values and 24 slots are written,
    # with non-zero values and weights in the inactive ones
    s = zemax.load(zmx(tmp_path, SLOTS.format(nf=1, nw=1, w2=1, pw=1, more=MORE))).system
    assert s.wavelengths == (Wavelength(0.405, 1.0),) and s.primary == 0
    assert s.fields == (Field(0.0, 0.0, 1.0),)
    # no TYPE lines: STANDARD (Edmund-style files); conic surface
    assert s.surfaces[1].shape.to_dict() == {"kind": "conic", "curvature": 0.05757052389176742, "conic": -0.6}
    # three active wavelengths, the second with weight 0 (kept), primary 3; three fields
    s = zemax.load(zmx(tmp_path, SLOTS.format(nf=3, nw=3, w2=0, pw=3, more=MORE))).system
    assert s.wavelengths == (Wavelength(0.405, 1.0), Wavelength(0.527, 0.0), Wavelength(0.532, 1.0))
    assert s.primary == 2
    assert s.fields == (Field(0.0, 0.0, 1.0), Field(3.0, 10.0, 2.0), Field(5.0, 20.0, 0.0))
    with pytest.raises(InputError, match=r"t.zmx:\d+: PWAV 3: primary wavelength must be one of the 2"):
        zemax.load(zmx(tmp_path, SLOTS.format(nf=1, nw=2, w2=1, pw=3, more=MORE)))


def test_legacy_short_ftyp_and_wavl(tmp_path):
    p = zmx(tmp_path, """
        MODE SEQ
        UNIT MM
        ENPD 10
        FTYP 0
        XFLD 0 0 0 0 0 0 0 0 0 0 0 0
        YFLD 0 5 7 0 0 0 0 0 0 0 0 0
        FWGT 1 1 1 1 1 1 1 1 1 1 1 1
        WAVL 0.4861327 0.5875618 0.6562725
        WWGT 1 2 1
        PWAV 2
        SURF 0
          DISZ INFINITY
        SURF 1
          STOP
          DISZ 10
        SURF 2
          DISZ 0
        """)
    r = zemax.load(p)
    assert [(f.x, f.y) for f in r.system.fields] == [(0.0, 0.0), (0.0, 5.0), (0.0, 7.0)]
    assert r.system.wavelengths == (Wavelength(0.4861327, 1), Wavelength(0.5875618, 2), Wavelength(0.6562725, 1))
    assert r.system.primary == 1
    assert any("legacy" in n for n in r.notes)


@pytest.mark.parametrize("ftyp, what", [("FTYP 4 0 1 1 0 0 0", "FTYP 4: field type 4 (theodolite angle)"),
                                        ("FTYP 0 1 1 1 0 0 0", "telecentric"),
                                        ("FTYP 0 0 1 1 0 0 1", "afocal")])
def test_unsupported_field_types(tmp_path, ftyp, what):
    text = MINI.format(surf1="  DISZ 5").replace("FTYP 0 0 1 1 0 0 0", ftyp)
    with pytest.raises(UnsupportedFeatureError, match=re.escape(what)):
        zemax.load(zmx(tmp_path, text))


def test_system_aperture_kinds(tmp_path):
    base = MINI.format(surf1="  DISZ 5\n  DIAM 4 1 0 0 1 \"\"")
    for line, expected in (("FNUM 3.5 0", SystemAperture("fnum", 3.5)),
                           ("OBNA 0.25 0", SystemAperture("object_na", 0.25)),
                           ("OBNA 30 1", SystemAperture("object_na", math.sin(math.radians(30)))),
                           ("FLOA", SystemAperture("float", 0.0))):
        s = zemax.load(zmx(tmp_path, base.replace("ENPD 10", line))).system
        assert s.aperture.kind == expected.kind and s.aperture.value == pytest.approx(expected.value, rel=1e-15)
    with pytest.raises(UnsupportedFeatureError, match="paraxial working F/#"):
        zemax.load(zmx(tmp_path, base.replace("ENPD 10", "FNUM 3.5 1")))
    with pytest.raises(InputError, match="FLOA .* no DIAM"):
        zemax.load(zmx(tmp_path, MINI.format(surf1="  DISZ 5").replace("ENPD 10", "FLOA")))


# ------------------------------------------------------------------------------------------------
# surface features
# ------------------------------------------------------------------------------------------------

def test_tiltsurf_is_a_tilted_plane_and_axis_continues(tmp_path):
    a, b = 0.1, -0.2                      # z = a x + b y (PARM 1 = x tangent, PARM 2 = y tangent)
    p = zmx(tmp_path, MINI.format(surf1="  DISZ 5").replace("SURF 2\n", f"""SURF 2
  TYPE TILTSURF
  PARM 1 {a}
  PARM 2 {b}
  DISZ 7
SURF 3
"""))
    s = zemax.load(p).system
    t = s.surfaces[2]
    assert t.shape.kind == "plane" and t.after == "reverse"
    f = s.frames[2]
    n = np.array([-a, -b, 1.0]) / math.sqrt(1 + a * a + b * b)
    np.testing.assert_allclose(f.rotation[:, 2], n, atol=1e-15)
    np.testing.assert_allclose(f.origin, [0.0, 0.0, 5.0], atol=1e-15)
    # points of the plane z = a x + b y (parent frame) have local z = 0
    x, y = np.meshgrid(np.linspace(-3, 3, 5), np.linspace(-2, 2, 5))
    pts = np.stack([x.ravel(), y.ravel(), 5.0 + a * x.ravel() + b * y.ravel()], axis=1)
    np.testing.assert_allclose(f.to_local(pts)[:, 2], 0.0, atol=1e-14)
    # the following surface sits 7 along the unchanged axis
    np.testing.assert_allclose(s.frames[3].origin, [0.0, 0.0, 12.0], atol=1e-14)
    np.testing.assert_allclose(s.frames[3].rotation, np.eye(3), atol=1e-15)


def test_mirror_pickup_glass_and_negative_thickness(tmp_path):
    p = zmx(tmp_path, """
        MODE SEQ
        UNIT MM
        ENPD 10
        FTYP 0 0 1 1
        WAVM 1 0.55 1
        SURF 0
          DISZ INFINITY
        SURF 1
          CURV 0.01
          DISZ 5
          GLAS N-BK7 0 0 1.5 40
        SURF 2
          STOP
          CURV -0.005
          DISZ -5
          GLAS MIRROR 0 0
        SURF 3
          CURV 0.01
          DISZ -20
          GLAS N-BK7 2 1 0 0
        SURF 4
          DISZ 0
        """)
    s = zemax.load(p).system
    assert s.surfaces[2].mirror and s.surfaces[2].thickness == -5.0
    assert s.surfaces[3].medium == s.surfaces[1].medium == glass.lookup("N-BK7")
    assert s.surfaces[3].thickness == -20.0
    assert s.media[2] == s.surfaces[1].medium          # inside the glass after the (Mangin) mirror


def test_zernike_fringe_and_xpolynom_read(tmp_path):
    p = mini(tmp_path, """
        TYPE FZERNSAG
        CURV 0.01
        CONI -1
        PARM 0 0
        XDAT 1 9
        XDAT 2 12.5
        XDAT 6 0.001
        XDAT 11 -0.002
        XDAT 30 5
        DISZ 10
        """)
    r = zemax.load(p)
    sh = r.system.surfaces[1].shape
    assert sh.to_dict() == {"kind": "zernike_sag", "curvature": 0.01, "conic": -1.0, "asphere": [],
                            "norm_radius": 12.5, "coefficients": [0, 0, 0, 0.001, 0, 0, 0, 0, -0.002],
                            "ordering": "fringe", "decenter": [0.0, 0.0], "extrapolate": False}
    assert any(ig.keyword == "XDAT" and "beyond" in ig.reason for ig in r.ignored)   # XDAT 30 > 9 terms
    p = mini(tmp_path, """
        TYPE XPOLYNOM
        CURV 0
        XDAT 1 12
        XDAT 2 20
        XDAT 14 0.5
        DISZ 10
        """)
    sh = zemax.load(p).system.surfaces[1].shape
    # term 12 (XDAT 14) is x^2 y^2 (ANS): sag = 0.5 (x/20)^2 (y/20)^2
    assert sh.sag(4.0, 10.0) == pytest.approx(0.5 * 0.2 ** 2 * 0.5 ** 2, rel=1e-14)
    assert sh.sag(4.0, 0.0) == 0.0


@pytest.mark.parametrize("surf1, what", [
    ("TYPE XPOLYNOM\nCURV 0\nPARM 1 0.3\nXDAT 1 2\nXDAT 2 10\nDISZ 5", "surface 1: PARM 1 = 0.3 has no meaning"),
    ("TYPE FOOBAR\nDISZ 5", "surface 1: unknown surface TYPE 'FOOBAR'"),
    ("TYPE BINARY_2\nDISZ 5", "surface 1: TYPE BINARY_2"),
    ("TYPE QED_TYPE\nDISZ 5", "surface 1: TYPE QED_TYPE"),
    ("TYPE GRIDPHAS\nDISZ 5", "surface 1: TYPE GRIDPHAS"),
    ("TYPE BICONICX\nDISZ 5", "surface 1: TYPE BICONICX"),
    ("TYPE STANDARD\nXDAT 3 0.1\nDISZ 5", "surface 1: XDAT 3 = 0.1 has no meaning"),
    ("TYPE TOROIDAL\nCURV 0.1\nXDAT 1 3\nXDAT 2 10\nXDAT 4 0.01\nDISZ 5", "TOROIDAL with Zernike terms"),
    ("TYPE TILTSURF\nPARM 1 0.1\nCLAP 0 5 0\nDISZ 5", "aperture on a TILTSURF"),
    ("TYPE STANDARD\nSCBD 1 0 0 0 0.5 0 0 0\nDISZ 5", "surface 1: SCBD"),
    ("TYPE STANDARD\nGLAS N-BK7 4 0 1.5 40\nDISZ 5", "solve type 4"),
])
def test_untraceable_features_refused(tmp_path, surf1, what):
    with pytest.raises(UnsupportedFeatureError, match=re.escape(what)):
        zemax.load(mini(tmp_path, surf1))


def test_multiconfig_and_environment_refused(tmp_path):
    text = MINI.format(surf1="  DISZ 5\n  GLAS N-BK7 0 0")
    zemax.load(zmx(tmp_path, text + "MNUM 1 1\n"))
    with pytest.raises(UnsupportedFeatureError, match=r"MNUM 3: the file has 3 configurations"):
        zemax.load(zmx(tmp_path, text + "BLNK\nMNUM 3 1\nMOFF 0 1\n"))
    with pytest.raises(UnsupportedFeatureError, match=r"ENVD 25 0.*surface 1"):
        zemax.load(zmx(tmp_path, text.replace("ENPD 10", "ENPD 10\nENVD 25 0 0")))
    # an all-air system is not affected by the environment
    r = zemax.load(zmx(tmp_path, MINI.format(surf1="  DISZ 5").replace("ENPD 10", "ENPD 10\nENVD 25 0 0")))
    assert any(ig.keyword == "ENVD" for ig in r.ignored)


def test_ignored_keywords_are_listed(tmp_path):
    p = mini(tmp_path, """
        CURV 0.02
        DISZ 5
        COAT AR
        WXYZ 1 2 3
        HIDE 0 0 0
        """)
    text = p.read_text() + "BLNK\nTOL TOFF 0 0\nREAY 1 2 3\nMNUM 1 1\n"
    p.write_text("VERS 240823 1 2\nFOO bar\n" + text)
    r = zemax.load(p)
    by_kw = {ig.keyword: ig for ig in r.ignored}
    assert by_kw["WXYZ"].reason == "unknown keyword (surface 1)" and by_kw["WXYZ"].line == 20
    assert by_kw["FOO"].reason == "unknown keyword"
    assert "coating" in by_kw["COAT"].reason
    assert "after the last surface" in by_kw["REAY"].reason and "after the last surface" in by_kw["TOL"].reason
    assert by_kw["VERS"].line == 1


@pytest.mark.parametrize("text, what", [
    ("CURV 1.2.3\nDISZ 5", r"t.zmx:\d+: CURV: curvature must be a number, got '1.2.3'"),
    ("CURV 0.1\nDISZ abc", r"t.zmx:\d+: DISZ: thickness must be a number"),
    ("CURV 0.1\nDISZ 5\nPARM x 1", r"t.zmx:\d+: PARM: parameter number must be a number"),
    ("CURV 0.1\nDISZ 5\nGLAS NOSUCHGLASS 0 0", r"t.zmx:\d+: surface 1: glass 'NOSUCHGLASS' not found"),
])
def test_bad_input_names_file_and_line(tmp_path, text, what):
    with pytest.raises(InputError, match=what):
        zemax.load(mini(tmp_path, text))


def test_truncated_and_missing_surfaces(tmp_path):
    head = MINI.split("SURF 0")[0]
    with pytest.raises(InputError, match="no SURF lines"):
        zemax.load(zmx(tmp_path, head))
    with pytest.raises(InputError, match="missing image surface"):
        zemax.load(zmx(tmp_path, head + "SURF 0\n  DISZ INFINITY\n"))
    with pytest.raises(InputError, match=r"t.zmx:\d+: SURF 2 has no data"):
        zemax.load(zmx(tmp_path, head + "SURF 0\n  DISZ INFINITY\nSURF 1\n  DISZ 4\nSURF 2\n"))
    with pytest.raises(InputError, match=r"SURF 1 has no DISZ"):
        zemax.load(zmx(tmp_path, head + "SURF 0\n  DISZ INFINITY\nSURF 1\n  CURV 0.1\nSURF 2\n  DISZ 0\n"))
    with pytest.raises(InputError, match=r"SURF 3: expected SURF 2"):
        zemax.load(zmx(tmp_path, head + "SURF 0\n  DISZ INFINITY\nSURF 1\n  DISZ 4\nSURF 3\n  DISZ 0\n"))
    # a UTF-16 file cut in the middle of a character
    raw = ("\ufeff" + MINI.format(surf1="  DISZ 5")).encode("utf-16-le")
    (tmp_path / "cut.zmx").write_bytes(raw[:-1])
    with pytest.raises(InputError):
        zemax.load(tmp_path / "cut.zmx")


def test_sniff_by_content(tmp_path):
    assert zemax.sniff(lens("optiland/lens2.zmx"))                       # UTF-16
    assert zemax.sniff(lens("optiland/lens_thorlabs_iso_8859_1.zmx"))     # Latin-1
    assert zemax.sniff(lens("deeplens/ef35mm_f2.0.zmx"))                  # VERS first
    assert zemax.sniff(lens("skzemax/e02_SimpleRayTrace.zmx"))            # NSC: still a Zemax file
    assert not zemax.sniff(lens("optiland/cooke_triplet.seq"))
    other = tmp_path / "lens.txt"
    other.write_text(MINI.format(surf1="  DISZ 5"))
    assert zemax.sniff(other)
    assert importing.detect(other).name == "zemax"
    (tmp_path / "x.zmx").write_text("surfvar: 1\nsurfaces: []\n")
    assert not zemax.sniff(tmp_path / "x.zmx")
    assert not zemax.sniff(tmp_path / "missing.zmx")


def test_importer_registered():
    imp = importing.detect(lens("optiland/lens1.zmx"))
    assert imp is zemax.IMPORTER or imp.name == "zemax"
    res = importing.load(lens("optiland/lens1.zmx"))
    assert res.format == "zemax" and res.system is not None


# ------------------------------------------------------------------------------------------------
# writer: round trips
# ------------------------------------------------------------------------------------------------

def _roundtrip(system, tmp_path, name="rt.zmx"):
    p = tmp_path / name
    text = write_zmx(system, p)
    assert text == (p.read_bytes().decode("ascii") if text.isascii() else p.read_bytes()[2:].decode("utf-16-le"))
    return zemax.load(p).system, text


LOADABLE = ["optiland/lens1.zmx", "optiland/lens2.zmx", "optiland/lens_floa.zmx",
            "optiland/lens_thorlabs_iso_8859_1.zmx", "optiland/one_mirror_up_45deg.zmx",
            "optiland/simple_fold_mirror_up.zmx", "optiland/thorlabs_lj1598l1.zmx",
            "optiland/circular_aperture_example_with_aperture.zmx", "pyzdde/ConcentricSpheres.zmx",
            "kbg0603-optical-design/DoubleGauss.zmx", "kbg0603-optical-design/MicroscopeObjective_tolerence_ready.zmx",
            "skzemax/e01_new_file_and_quickfocus.zmx", "skzemax/e07_TiltDecenterAndMFOperand.zmx",
            "optiland/complicated_fold_mirrors_setup_v2.zmx"]


@pytest.mark.parametrize("rel", LOADABLE)
@pytest.mark.truth("round trip: real files through the .zmx writer")
def test_real_file_roundtrip_is_exact(rel, tmp_path, old_glass_agf):
    s = zemax.load(lens(rel), glass_catalogs=[old_glass_agf]).system
    s2, text = _roundtrip(s, tmp_path)
    assert s2 == s
    assert "\r\n" in text and "\n" not in text.replace("\r\n", "")


def _every_kind_system():
    bk7 = glass.lookup("N-BK7")
    private = Medium(kind="formula", name="MYGLASS", formula="sellmeier1",
                     coefficients=(1.1, 0.006, 0.2, 0.02, 1.0, 100.0), catalog="PRIVATE")
    sh = shape_from_dict
    surfs = [
        Surface(thickness=math.inf),
        Surface(sh({"kind": "sphere", "curvature": 0.01}), thickness=5.0, medium=bk7, semi_diameter=12.0,
                label="front", apertures=(Aperture("circular", r_min=1.0, r_max=11.0, dx=0.1, dy=-0.2),)),
        Surface(sh({"kind": "conic", "curvature": -0.02, "conic": -1.5}), thickness=2.0, medium=private,
                apertures=(Aperture("rectangular", half_x=10, half_y=8),)),
        Surface(sh({"kind": "even_asphere", "curvature": 0.003, "conic": 0.5, "coefficients": [0, 1e-5, -2e-8]}),
                thickness=3.0, medium=glass.model_glass(1.6, 40.5), after="reverse",
                decenter=Transform(dx=0.5, dy=-0.25, tilt_x=1.5, tilt_y=-0.5, tilt_z=2.0)),
        Surface(sh({"kind": "odd_asphere", "curvature": -0.004, "coefficients": [1e-3, 0, 3e-7]}), thickness=4.0,
                decenter=Transform(dx=0.1, dz=0.3, tilt_x=2.0, order=1),
                apertures=(Aperture("elliptical", half_x=9, half_y=7),)),
        Surface(sh({"kind": "xy_polynomial", "curvature": 0.001, "conic": -1, "norm_radius": 20.0,
                    "coefficients": [0, 0.01, 0.2, 0, -0.1, 0, 0, 0, 0, 0, 0, 1e-3]}),
                thickness=-30.0, mirror=True, decenter=Transform(tilt_x=10.0), after="bend", label="M1"),
        Surface(thickness=0.0, coordinate_break=Transform(dx=1.0, dz=2.5, tilt_y=3.0), label="cb with z"),
        Surface(sh({"kind": "zernike_sag", "curvature": -0.002, "conic": 0.1, "asphere": [0, 1e-7],
                    "norm_radius": 15.0, "coefficients": [0, 1e-3, 0, 2e-3, 0, 0, -1e-4], "ordering": "standard",
                    "decenter": [0.5, -0.5], "extrapolate": False}),
                thickness=20.0, mirror=True, after=Transform(dy=0.2, tilt_x=-1.0, tilt_z=0.5, order=1)),
        Surface(sh({"kind": "zernike_sag", "curvature": 0.0, "norm_radius": 10.0,
                    "coefficients": [0, 0, 0, 1e-3, 5e-4], "ordering": "fringe"}),
                thickness=5.0, return_to=6, apertures=(Aperture("circular", r_min=2.0, r_max=5.0, obscuration=True),)),
        Surface(sh({"kind": "toroidal", "curvature": 0.02, "conic": -0.3, "radius_of_rotation": -40.0,
                    "coefficients": [1e-4, 0, 2e-9]}), thickness=7.0, medium=Medium(kind="constant", index=1.5, name="OIL")),
        Surface(thickness=1.0, coordinate_break=Transform(dx=0.3, dy=0.1, tilt_x=4, tilt_y=5, tilt_z=6, order=1),
                return_to=2),
        Surface(sh({"kind": "sphere", "curvature": 0.05}), thickness=10.0,
                decenter=Transform(dy=1.0, dz=-0.5, tilt_x=3.0)),
        Surface(thickness=0.0, semi_diameter=3.0),
    ]
    return OpticalSystem(surfaces=tuple(surfs), stop=3, aperture=SystemAperture("fnum", 4.5),
                         fields=(Field(0, 0, 1.0), Field(0.5, -2.0, 0.5)), field_type="object_height",
                         wavelengths=(Wavelength(0.55, 1.0), Wavelength(0.6563, 0.25)), primary=1,
                         name="every kind Ø", notes="line one\n\nline three " + "x" * 450)


@pytest.mark.truth("round trip: every shape kind through the .zmx writer")
def test_synthetic_every_kind_roundtrip(tmp_path):
    s = _every_kind_system()
    s2, text = _roundtrip(s, tmp_path)
    assert s2 == s
    for fa, fb in zip(s.frames, s2.frames):
        assert fa == fb
    assert (tmp_path / "rt.zmx").read_bytes()[:2] == b"\xff\xfe"          # non-ASCII name: UTF-16
    for typ in ("EVENASPH", "ODDASPHE", "XPOLYNOM", "SZERNSAG", "FZERNSAG", "TOROIDAL", "COORDBRK",
                "GLAS MIRROR", "OBSC", "SQAP", "ELAP", "OBDC", "FNUM 4.5 0", "FTYP 1 0 2 2"):
        assert typ in text
    # the private glass is not in any catalog: only the file's note can give it back
    with pytest.raises(InputError):
        glass.lookup("MYGLASS")
    assert "surfvar-glass MYGLASS PRIVATE sellmeier1 1.1 0.006 0.2 0.02 1.0 100.0" in text


def test_written_geometry_without_markers_is_the_same(tmp_path):
    """OpticStudio ignores the surfvar markers: the plain coordinate breaks alone must give the same
    surface placement as the folded model."""
    s = _every_kind_system()
    text = write_zmx(s).replace("COMM surfvar:", "COMM plain:")
    p = tmp_path / "plain.zmx"
    p.write_bytes(text.encode("utf-16"))
    plain = zemax.load(p).system
    opt = [i for i in s.optical_surfaces()]
    opt_plain = [i for i in plain.optical_surfaces()]
    assert len(opt) == len(opt_plain) and len(plain.surfaces) > len(s.surfaces)
    for i, j in zip(opt, opt_plain):
        np.testing.assert_allclose(plain.frames[j].origin, s.frames[i].origin, atol=1e-12)
        np.testing.assert_allclose(plain.frames[j].rotation, s.frames[i].rotation, atol=1e-14)
        assert plain.surfaces[j].shape == s.surfaces[i].shape


def test_explicit_frame_written_as_coordinate_breaks(tmp_path):
    frame = Frame(np.array([3.0, -2.0, 40.0]), rotation_x(20.0) @ rotation_y(-7.0))
    s = OpticalSystem(surfaces=(Surface(thickness=math.inf), Surface(thickness=30.0),
                                Surface(shape_from_dict({"kind": "sphere", "curvature": -0.01}), mirror=True,
                                        frame=frame, thickness=-25.0),
                                Surface(thickness=0.0)), stop=1, aperture=SystemAperture("epd", 10.0))
    s2, _ = _roundtrip(s, tmp_path)
    k = [i for i, x in enumerate(s2.surfaces) if x.mirror][0]
    np.testing.assert_allclose(s2.frames[k].origin, frame.origin, atol=1e-12)
    np.testing.assert_allclose(s2.frames[k].rotation, frame.rotation, atol=1e-14)
    np.testing.assert_allclose(s2.frames[-1].origin, s.frames[-1].origin, atol=1e-12)


def test_sum_shape_written_as_one_zernike_surface(tmp_path):
    base = shape_from_dict({"kind": "conic", "curvature": 0.01, "conic": -1.0})
    part = {"kind": "zernike_sag", "curvature": 0.0, "norm_radius": 8.0, "coefficients": [0, 1e-4, 0, 3e-4]}
    overlay = shape_from_dict({"kind": "sum", "base": base.to_dict(),
                               "parts": [part, dict(part, coefficients=[0, 0, 0, 0, 0, 2e-4])]})
    s = OpticalSystem(surfaces=(Surface(thickness=math.inf), Surface(overlay, thickness=50.0, mirror=True),
                                Surface(thickness=0.0)), stop=1, aperture=SystemAperture("epd", 10.0))
    s2, text = _roundtrip(s, tmp_path)
    sh = s2.surfaces[1].shape
    assert sh.kind == "zernike_sag" and "SZERNSAG" in text
    x, y = np.meshgrid(np.linspace(-6, 6, 9), np.linspace(-6, 6, 9))
    np.testing.assert_allclose(sh.sag(x, y), overlay.sag(x, y), rtol=1e-14, atol=1e-17)


def test_writer_refuses_what_zmx_cannot_hold():
    sh = shape_from_dict
    base = [Surface(thickness=math.inf), None, Surface(thickness=0.0)]

    def system(s1):
        return OpticalSystem(surfaces=(base[0], s1, base[2]), stop=1, aperture=SystemAperture("epd", 5.0))

    with pytest.raises(UnsupportedFeatureError, match="surface 1: 2 apertures"):
        write_zmx(system(Surface(thickness=1.0, apertures=(Aperture(r_max=2.0), Aperture(r_max=3.0)))))
    with pytest.raises(UnsupportedFeatureError, match="surface 1: 9 asphere coefficients"):
        write_zmx(system(Surface(sh({"kind": "even_asphere", "curvature": 0.0, "coefficients": [1e-9] * 9}),
                                 thickness=1.0)))
    with pytest.raises(UnsupportedFeatureError, match="rectangular obscuration"):
        write_zmx(system(Surface(thickness=1.0, apertures=(Aperture("rectangular", half_x=1, half_y=1,
                                                                    obscuration=True),))))
    with pytest.raises(InputError, match="line break"):
        write_zmx(system(Surface(thickness=1.0, label="two\nlines")))
    with pytest.raises(UnsupportedFeatureError, match="sum"):
        write_zmx(system(Surface(sh({"kind": "sum", "base": {"kind": "sphere", "curvature": 0.01},
                                     "parts": [{"kind": "even_asphere", "curvature": 0.0, "coefficients": [1e-3]}]}),
                                 thickness=1.0)))


