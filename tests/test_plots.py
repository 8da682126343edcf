"""Figures (surfvar.plots): every function writes a valid PNG atomically; the numbers the figures
show (ray paths, profile ranges, grid handling, yields, pupil weights) are checked against
closed forms and independent computations."""
from __future__ import annotations

import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from surfvar import plots
from surfvar.errors import InputError
from surfvar.model import Field, OpticalSystem, Surface, SystemAperture, Transform, Wavelength
from surfvar.plots import common, invert, layout, maps, montecarlo, wavefront
from surfvar.sampling import polar_grid
from surfvar.shapes import shape_from_dict
from surfvar.wavefront import trace

INF = math.inf
R_MIRROR = -400.0      # paraboloid, focal length 200 mm
D_STOP = 150.0         # stop -> mirror vertex plane
STOP_DY = 60.0         # stop decentre (the off-axis section)
STOP_R = 20.0


def off_axis_parabola() -> OpticalSystem:
    """An off-axis section of a paraboloid: a stop decentred by 60 mm in y, 150 mm in front of
    the mirror; the image plane at the focus (perfect on axis)."""
    par = shape_from_dict({"kind": "conic", "curvature": 1.0 / R_MIRROR, "conic": -1.0})
    return OpticalSystem(
        surfaces=(Surface(thickness=INF),
                  Surface(thickness=D_STOP, decenter=Transform(dy=STOP_DY), after="reverse",
                          semi_diameter=STOP_R, label="stop"),
                  Surface(shape=par, thickness=R_MIRROR / 2.0, mirror=True, semi_diameter=100.0, label="OAP"),
                  Surface(label="image")),
        stop=1, aperture=SystemAperture("float", 0.0),
        fields=(Field(0.0, 0.0), Field(0.0, 0.5), Field(0.0, -0.5), Field(0.5, 0.0)),
        wavelengths=(Wavelength(0.5),), name="test OAP")


@pytest.fixture(scope="module")
def oap():
    return off_axis_parabola()


@pytest.fixture(scope="module")
def oap_trace(oap):
    return trace(oap, fields="half:3x3", pupil="polar:16x6")


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR after checking the signature."""
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    w, h = struct.unpack(">II", data[16:24])
    assert data[-8:-4] == b"IEND"
    return w, h


def check_png(path, expected_size=None, min_bytes=15_000) -> None:
    path = Path(path)
    assert path.is_file()
    assert path.stat().st_size >= min_bytes, f"{path} suspiciously small ({path.stat().st_size} B)"
    w, h = png_size(path)
    if expected_size is not None:
        assert (w, h) == expected_size
    # not blank: a drawn figure has many distinct colours
    from matplotlib.image import imread

    img = imread(path)
    rgb = (img[..., :3] * 255).astype(np.uint32)
    colours = np.unique((rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2])
    assert colours.size > 50
    leftovers = [p.name for p in path.parent.iterdir() if p.name.endswith(".tmp")]
    assert not leftovers, f"temporary files left: {leftovers}"


# ---------------------------------------------------------------------------------------------
# import hygiene and atomic writes
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("module", ["surfvar", "surfvar.plots"])
def test_import_does_not_load_matplotlib(module):
    out = subprocess.run([sys.executable, "-c", f"import {module}, sys; print('matplotlib' in sys.modules)"],
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_package_map_names_every_module_and_exports_resolve():
    # the package docstring is the map of its files: every module is listed, and every name
    # in __all__ is a public function or constant defined in one of the family modules
    folder = Path(plots.__file__).parent
    modules = sorted(p.stem for p in folder.glob("*.py") if p.stem != "__init__")
    assert "common" in modules and "layout" in modules
    for m in modules:
        assert f"``{m}``" in plots.__doc__, f"surfvar.plots docstring does not list {m}.py"
    for name in plots.__all__:
        obj = getattr(plots, name)
        if callable(obj):
            assert obj.__module__.startswith("surfvar.plots.") and f"``{name}``" in plots.__doc__


def test_figure_save_keeps_old_file_and_cleans_up_on_failure(tmp_path):
    target = tmp_path / "fig.png"
    target.write_bytes(b"old")
    fig = common.new_figure(2.0, 1.5)
    fig.add_subplot(1, 1, 1).plot([0.0, 1.0], [0.0, 1.0])
    real_savefig = fig.savefig

    def broken(fh, **kwargs):
        fh.write(b"partial")
        raise RuntimeError("disk full")

    fig.savefig = broken
    with pytest.raises(RuntimeError):
        common.save_png(fig, target)
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig.png"]
    fig.savefig = real_savefig
    assert common.save_png(fig, target) == target
    assert png_size(target) == (300, 225)              # 2 x 1.5 in at 150 dpi
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig.png"]


# ---------------------------------------------------------------------------------------------
# 1. layout
# ---------------------------------------------------------------------------------------------

def _hit_y(y0: float, theta_deg: float) -> float:
    """Closed form: y where the ray from the stop point (0, y0, 0) at field angle theta meets the
    paraboloid z = D + c y^2 / 2 (c = 1/R): tan(theta) (D + c y^2/2) - y + y0 = 0, root near y0."""
    t, c = math.tan(math.radians(theta_deg)), 1.0 / R_MIRROR
    if t == 0.0:
        return y0
    a, b, cc = t * c / 2.0, -1.0, y0 + t * D_STOP
    disc = math.sqrt(b * b - 4 * a * cc)
    return (-b - disc) / (2 * a)


def test_layout_geometry_matches_closed_form(oap):
    geo = plots.layout_geometry(oap, fields=[(0.0, 0.0), (0.0, 0.5), (0.0, -0.5)], n_rays=5)
    # the mirror is drawn over the hits it really gets (an off-axis section), plus 6 % margins
    lo = min(_hit_y(STOP_DY - STOP_R, th) for th in (0.0, 0.5, -0.5))
    hi = max(_hit_y(STOP_DY + STOP_R, th) for th in (0.0, 0.5, -0.5))
    m = 0.06 * (hi - lo)
    ylo, yhi = geo["ranges"][2]
    assert ylo == pytest.approx(lo - m, abs=1e-9)
    assert yhi == pytest.approx(hi + m, abs=1e-9)
    # the profile lies on the paraboloid in global coordinates (vertex at z = D, axis along z)
    P = geo["profiles"][2]
    assert np.max(np.abs(P[:, 2] - (D_STOP + P[:, 1] ** 2 / (2 * R_MIRROR)))) < 1e-9
    assert np.allclose(P[:, 0], 0.0)
    # the stop is drawn over its own aperture (vertex-centred semi-diameter, decentred frame)
    assert geo["ranges"][1] == pytest.approx((-STOP_R, STOP_R))
    assert geo["profiles"][1][:, 1].min() == pytest.approx(STOP_DY - STOP_R)
    # on axis the paraboloid is perfect: every drawn ray of field 0 ends at the focus
    on_axis = geo["rays"][0]
    assert on_axis["field"] == (0.0, 0.0)
    ends = np.array([p[-1] for p in on_axis["paths"]])
    assert len(on_axis["paths"]) == 5
    assert np.max(np.abs(ends[:, 1])) < 1e-9
    assert np.allclose(ends[:, 2], D_STOP + R_MIRROR / 2.0, atol=1e-9)
    # each path starts a lead of 12 % of the drawing's extent before the first surface
    starts = np.array([p[0] for p in on_axis["paths"]])
    assert np.allclose(starts[:, 2], -0.12 * geo["extent"], atol=1e-9)
    assert np.allclose(starts[:, 1], STOP_DY + STOP_R * np.linspace(-1, 1, 5), atol=1e-9)


def test_layout_default_fields_skip_x_only_duplicates(oap):
    # (0.5, 0) overlaps (0, 0) in the YZ section and is left out by default
    pts = layout._layout_fields(oap, None)
    assert pts == [(0.0, 0.0), (0.0, 0.5), (0.0, -0.5)]
    assert layout._layout_fields(oap, "0,0;0.5,0") == [(0.0, 0.0), (0.5, 0.0)]
    with pytest.raises(InputError, match="not an \\(x, y\\) pair"):
        layout._layout_fields(oap, [1.0])


def test_layout_yz_writes_png(oap, tmp_path):
    out = plots.layout_yz(oap, tmp_path / "sub" / "layout.png")
    assert out == tmp_path / "sub" / "layout.png"
    check_png(out)
    w, h = png_size(out)
    assert w == 1500                      # 10 in at 150 dpi
    assert 3.2 * 150 <= h <= 8.5 * 150


def test_profile_range_rules():
    s = Surface(semi_diameter=10.0)
    # rays straddling the vertex: the semi-diameter
    assert layout._profile_range(s, np.array([-3.0, 4.0]), None) == (-10.0, 10.0)
    # an off-axis section far from the vertex: the hits plus 6 %
    assert layout._profile_range(Surface(semi_diameter=100.0), np.array([40.0, 80.0]), None) == \
        pytest.approx((37.6, 82.4))
    # hits beyond the semi-diameter: drawn over the hits (plus 6 %)
    assert layout._profile_range(s, np.array([-12.0, 4.0]), None) == pytest.approx((-12.96, 4.96))
    # a hard aperture wins (here decentred, as on an off-axis part)
    from surfvar.model import Aperture
    sa = Surface(semi_diameter=100.0, apertures=(Aperture("circular", r_max=25.0, dy=60.0),))
    assert layout._profile_range(sa, np.array([40.0, 80.0]), None) == (35.0, 85.0)


# ---------------------------------------------------------------------------------------------
# 2. / 3. wavefront and field maps
# ---------------------------------------------------------------------------------------------

def test_pupil_image_is_exact_for_linear_data_and_blanks_invalid_rays():
    g = polar_grid(16, 6)
    v = 0.3 + g.px - 2.0 * g.py
    Z, inside = common.pupil_image(g.px, g.py, v, n=101)
    u = np.linspace(-1, 1, 101)
    X, Y = np.meshgrid(u, u)
    # inside the outer ring's polygon linear interpolation of a linear function is exact
    core = X * X + Y * Y < 0.9 ** 2
    assert np.max(np.abs(Z[core] - (0.3 + X[core] - 2.0 * Y[core]))) < 1e-12
    assert np.all(np.isfinite(Z))          # outside the disk: filled for the clipped rim
    assert inside.sum() == np.sum(X * X + Y * Y <= 1.0)
    bad = v.copy()
    bad[g.px > 0.5] = np.nan
    Zb, _ = common.pupil_image(g.px, g.py, bad, n=101)
    assert np.all(np.isnan(Zb[(X > 0.75) & (X * X + Y * Y <= 1.0)]))
    assert np.all(np.isfinite(Zb[(X < 0.3) & core]))


def test_wavefront_map(oap_trace, tmp_path):
    # the 0.5 deg field of the off-axis paraboloid has a few waves of aberration
    i = int(np.argmax([r.rms for r in oap_trace.results]))
    assert oap_trace.results[i].rms > 0.1
    out = plots.wavefront_map(oap_trace, tmp_path / "wf.png", field_index=i)
    check_png(out, expected_size=(960, 870))        # 6.4 x 5.8 in at 150 dpi
    with pytest.raises(InputError, match="field_index"):
        plots.wavefront_map(oap_trace, tmp_path / "bad.png", field_index=99)
    assert not (tmp_path / "bad.png").exists()


def test_half_field_mirroring_and_grid_detection():
    x = np.repeat([0.0, 0.25, 0.5], 3)
    y = np.tile([-0.5, 0.0, 0.5], 3)
    v = 1.0 + x + 10 * y
    X, Y, V, mirrored = wavefront._mirror_half_field(x, y, v)
    assert mirrored and X.size == 15
    # the mirrored points carry the values of their x > 0 twins
    for xi, yi, vi in zip(X, Y, V):
        assert vi == pytest.approx(1.0 + abs(xi) + 10 * yi)
    ux, uy, index = wavefront._regular_axes(X, Y)
    assert np.allclose(ux, [-0.5, -0.25, 0.0, 0.25, 0.5]) and np.allclose(uy, [-0.5, 0.0, 0.5])
    assert np.allclose(X[index], ux[:, None]) and np.allclose(Y[index], uy[None, :])
    # a full grid is not mirrored, a scattered set is not a grid
    assert wavefront._mirror_half_field(X, Y, V)[3] is False
    assert wavefront._regular_axes(np.array([0.0, 1.0, 0.3]), np.array([0.0, 0.0, 1.0])) is None


def test_field_rms_map_grid_and_scatter(oap, oap_trace, tmp_path):
    check_png(plots.field_rms_map(oap_trace, tmp_path / "rms.png"))
    tr = trace(oap, fields="system", pupil="polar:12x4")
    check_png(plots.field_rms_map(tr, tmp_path / "rms_scatter.png", which="centroid", mirror=False))
    with pytest.raises(InputError, match="which"):
        plots.field_rms_map(tr, tmp_path / "x.png", which="best")


# ---------------------------------------------------------------------------------------------
# 4. variation maps
# ---------------------------------------------------------------------------------------------

def variation_table(n=41, y_fastest=False):
    u = np.linspace(-1, 1, n)
    xs, ys = 20.0 * u, 60.0 + 20.0 * u
    if y_fastest:
        X, Y = np.meshgrid(xs, ys, indexing="ij")      # rows = x, y varies fastest
    else:
        Y, X = np.meshgrid(ys, xs, indexing="ij")      # rows = y, x varies fastest
    inside = (X / 20.0) ** 2 + ((Y - 60.0) / 20.0) ** 2 <= 1.0
    upper = 0.25 - ((X - 4.0) ** 2 + (Y - 62.0) ** 2) / 2000.0
    lower = -0.05 + 0.2 * (X / 20.0) ** 2
    upper, lower = np.where(inside, upper, np.nan), np.where(inside, lower, np.nan)
    return pd.DataFrame(dict(x_mm=X.ravel(), y_mm=Y.ravel(), upper_um=upper.ravel(),
                             lower_um=lower.ravel(), variation_um=(upper - lower).ravel()))


def test_read_map_grid_orders_and_extremes(tmp_path):
    a, b = tmp_path / "xfast.csv", tmp_path / "yfast.csv"
    variation_table().to_csv(a, index=False)
    variation_table(y_fastest=True).to_csv(b, index=False)
    ga, gb = plots.read_map_grid(a), plots.read_map_grid(b)
    for c in plots.VARIATION_COLUMNS:
        assert np.array_equal(np.isnan(ga[c]), np.isnan(gb[c]))
        assert np.allclose(ga[c], gb[c], equal_nan=True)
    # rows along y, columns along x
    assert np.allclose(ga["x_mm"][0], np.linspace(-20, 20, 41))
    assert np.allclose(ga["y_mm"][:, 0], np.linspace(40, 80, 41))
    # loosest point: the variation 0.3 - r^2/2000 - 0.2 (x/20)^2 peaks at the grid point nearest
    # x = 4 / (1 + 2000 * 0.2 / 400) = 2, y = 62
    val, x, y = maps._extreme(ga["x_mm"], ga["y_mm"], ga["variation_um"], np.nanargmax)
    assert (x, y) == pytest.approx((2.0, 62.0))
    assert val == pytest.approx(0.30 - (4.0 + 0.0) / 2000.0 - 0.2 * 0.01, abs=1e-12)


def test_variation_maps_png_and_errors(tmp_path):
    csv = tmp_path / "map.csv"
    variation_table().to_csv(csv, index=False)
    assert np.nanmin(variation_table()["variation_um"]) < 0 < np.nanmax(variation_table()["variation_um"])
    check_png(plots.variation_maps(csv, tmp_path / "var.png", title="test band"), expected_size=(1950, 720))
    # the report's form: three rows of two maps, 9 × 11.5 in, so that printed page-wide its labels
    # stay >= 8 pt (10 pt drawn at 9 in, printed at ~7 in)
    sense = {"positive_sag": "less material (x)", "negative_sag": "more material (y)", "upper": "material removed",
             "lower": "material added", "light_arrives_from": "-z side", "mirror": True}
    seen = {}
    import surfvar.plots.maps as mp

    real = mp.save_png

    def grab(fig, path):
        seen["titles"] = [a.get_title() for a in fig.axes]
        seen["labels"] = [a.get_ylabel() for a in fig.axes]
        seen["fonts"] = [a.title.get_fontsize() for a in fig.axes if a.get_title()]
        seen["suptitle"] = fig._suptitle.get_text()
        return real(fig, path)

    mp.save_png = grab
    try:
        check_png(plots.variation_maps(csv, tmp_path / "var2.png", title="t", piston_removed=True, sense=sense),
                  expected_size=(1350, 1725))
    finally:
        mp.save_png = real
    assert any(t.startswith("upper permissible surface (material removed)") for t in seen["titles"])
    assert any(t.startswith("lower permissible surface (material added)") for t in seen["titles"])
    assert sum("+ less material / − more material" in lab for lab in seen["labels"]) == 2     # both colour bars
    assert "+ less material, − more material" in seen["suptitle"] and min(seen["fonts"]) >= 10
    variation_table().iloc[:-1].to_csv(tmp_path / "short.csv", index=False)
    with pytest.raises(InputError, match="short.csv.*square grid"):
        plots.variation_maps(tmp_path / "short.csv", tmp_path / "v.png")
    variation_table().drop(columns=["lower_um"]).to_csv(tmp_path / "nocol.csv", index=False)
    with pytest.raises(InputError, match="nocol.csv.*lower_um"):
        plots.variation_maps(tmp_path / "nocol.csv", tmp_path / "v.png")
    with pytest.raises(InputError, match="no such file"):
        plots.variation_maps(tmp_path / "absent.csv", tmp_path / "v.png")
    assert not (tmp_path / "v.png").exists()


# ---------------------------------------------------------------------------------------------
# 5. sweep
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["slope", "frequency"])
def test_sweep_curve(tmp_path, kind):
    lo = np.array([0.0, 1.0, 2.0, 4.0, 6.0])
    hi = lo + np.array([0.5, 0.5, 1.0, 2.0, 2.0])
    rms = 0.4 / (1 + 0.5 * (lo + hi) / 2)
    pd.DataFrame(dict(band_lo=lo, band_hi=hi, slope_upper_urad=(lo + hi) / 2 + 0.1,
                      slope_lower_urad=(lo + hi) / 2 - 0.1, variation_rms_um=rms, variation_pv_um=2 * rms,
                      loosest_um=1.5 * rms, tightest_um=0.2 * rms, kind=kind)).to_csv(tmp_path / "sweep.csv",
                                                                                      index=False)
    check_png(plots.sweep_curve(tmp_path / "sweep.csv", tmp_path / "sweep.png"), expected_size=(1200, 780))


def test_sweep_curve_of_a_guaranteed_run_marks_the_unbounded_bands(tmp_path, monkeypatch):
    # a guaranteed run's sweep: x is the band's cap (no achieved slope), unbounded bands have no
    # numbers and are drawn as a shaded span over their interval — no marker at some height (it
    # would read as a width), neither dropped nor NaN points
    import surfvar.plots.sweep as sw

    lo, hi = np.array([0.0, 1.0, 6.0]), np.array([0.5, 1.5, 8.0])
    rms = np.array([np.nan, 0.29, 0.27])
    pd.DataFrame(dict(band_lo=lo, band_hi=hi, slope_upper_urad=hi, slope_lower_urad=hi, variation_rms_um=rms,
                      variation_pv_um=rms / 3, loosest_um=rms * 1.2, tightest_um=rms * 0.8, kind="slope",
                      envelope="guaranteed", unbounded=[True, False, False])).to_csv(tmp_path / "sweep.csv",
                                                                                     index=False)
    seen = {}
    real = sw.save_png

    def grab(fig, path):
        ax = fig.axes[0]
        seen["lines"] = {ln.get_label(): (list(ln.get_xdata()), list(ln.get_ydata())) for ln in ax.lines}
        seen["spans"] = [(p.get_x(), p.get_x() + p.get_width()) for p in ax.patches]
        seen["texts"] = [t.get_text() for t in ax.texts]
        return real(fig, path)

    monkeypatch.setattr(sw, "save_png", grab)
    check_png(plots.sweep_curve(tmp_path / "sweep.csv", tmp_path / "sweep.png"), expected_size=(1200, 780))
    width = seen["lines"]["width RMS (upper − lower)"]
    assert width[0] == [1.5, 8.0] and np.allclose(width[1], [0.29, 0.27])
    # every line is a band's value: none at the unbounded band's x
    assert all(0.5 not in xs for xs, _ in seen["lines"].values())
    assert len(seen["spans"]) == 1 and np.allclose(seen["spans"][0], [0.0, 0.5])
    assert any("unbounded" in t for t in seen["texts"])


# ---------------------------------------------------------------------------------------------
# 6. inversion
# ---------------------------------------------------------------------------------------------

def test_pupil_area_weights_reproduce_pupil_means():
    for na, nr, tol in ((24, 12, 3e-3), (45, 45, 3e-3), (12, 8, 1.5e-2)):
        g = polar_grid(na, nr)
        w = plots.pupil_area_weights(g.px, g.py)
        assert w.sum() == pytest.approx(1.0)
        assert np.sum(w * g.px ** 2) == pytest.approx(0.25, rel=tol)          # exact disk mean
        assert np.sum(w * (g.px ** 2 + g.py ** 2) ** 2) == pytest.approx(1 / 3, rel=2 * tol)


def test_invert_maps(tmp_path):
    g = polar_grid(16, 6)
    pres = 0.5 * (2 * (g.px ** 2 + g.py ** 2) - 1) + 0.3 * g.px * g.py
    df = pd.DataFrame(dict(px=g.px, py=g.py, prescribed_waves=pres, realray_waves=pres + 0.001 * g.px,
                           normal_waves=0.8 * pres))
    df.assign(weights=g.weights).to_csv(tmp_path / "inv.csv", index=False)
    check_png(plots.invert_maps(tmp_path / "inv.csv", tmp_path / "inv.png", title="test"),
              expected_size=(2250, 1440))
    # the weighted statistics shown in the titles: the RMS of 0.5 (2 r^2 - 1) over the disk is
    # 0.5 / sqrt(3); the polar rule's O(h^2) error (h = 1/40) is 0.12 %
    gf = polar_grid(16, 40)
    rms, pv = invert._weighted_stats(0.5 * (2 * (gf.px ** 2 + gf.py ** 2) - 1), gf.weights)
    assert rms == pytest.approx(0.5 * math.sqrt(1 / 3), rel=2e-3)
    assert pv == pytest.approx(1.0)
    df.assign(px=df.px * 2).to_csv(tmp_path / "bad.csv", index=False)
    with pytest.raises(InputError, match="unit pupil disk"):
        plots.invert_maps(tmp_path / "bad.csv", tmp_path / "x.png")


# ---------------------------------------------------------------------------------------------
# 7. Monte Carlo
# ---------------------------------------------------------------------------------------------

def test_yield_counts_nan_as_failure():
    share, k, n = montecarlo._yield(np.array([0.5, 0.6, 0.7, np.nan]), 0.6)
    assert (share, k, n) == (0.5, 2, 4)


def mc_table(rng, T=400, F=5, scale=1.0):
    per = scale * (0.4 + 0.1 * rng.standard_gamma(2.0, size=(T, F)))
    d = dict(trial=np.arange(T), worst_pv_waves=per.max(axis=1))
    d.update({f"pv_f{i}": per[:, i] for i in range(F)})
    return pd.DataFrame(d)


def test_pv_histograms_and_compare(tmp_path):
    rng = np.random.default_rng(3)
    band = mc_table(rng)
    band.loc[7, "worst_pv_waves"] = np.nan
    band.to_csv(tmp_path / "band.csv", index=False)
    mc_table(rng, scale=0.8)[["trial", "worst_pv_waves"]].to_csv(tmp_path / "trad.csv", index=False)
    worst, per = montecarlo._read_pv(tmp_path / "band.csv")
    assert per.shape == (400, 5) and np.isnan(worst[7])
    check_png(plots.pv_histograms(tmp_path / "band.csv", tmp_path / "mc.png", 0.6, title="band 0-0.5"),
              expected_size=(1800, 720))
    check_png(plots.pv_histograms(tmp_path / "trad.csv", tmp_path / "mc_trad.png", 0.6))
    check_png(plots.pv_compare(tmp_path / "band.csv", tmp_path / "trad.csv", tmp_path / "cmp.png", 0.6),
              expected_size=(1800, 720))
    with pytest.raises(InputError, match="threshold"):
        plots.pv_histograms(tmp_path / "band.csv", tmp_path / "x.png", -1)
    pd.DataFrame(dict(trial=[0, 1], worst=[0.1, 0.2])).to_csv(tmp_path / "wrong.csv", index=False)
    with pytest.raises(InputError, match="worst_pv_waves"):
        plots.pv_histograms(tmp_path / "wrong.csv", tmp_path / "x.png", 0.6)


# ---------------------------------------------------------------------------------------------
# 8. HTML
# ---------------------------------------------------------------------------------------------

def test_html_report(tmp_path, oap):
    run = tmp_path / "run"
    fig = plots.layout_yz(oap, run / "figures" / "layout.png")
    summary = {"system": "test <OAP>", "threshold_waves": 0.6,
               "bands": [{"lo": 0.0, "hi": 0.5, "variation_rms_um": 0.1234567}], "converged": True,
               "history": list(range(50))}
    out = plots.html_report(run, [("Layout & rays", fig), ("Missing", run / "nope.png")], summary)
    assert out == run / "report.html"
    text = out.read_text(encoding="utf-8")
    assert '<img src="figures/layout.png"' in text                   # relative link
    assert (out.parent / "figures" / "layout.png").is_file()
    assert "test &lt;OAP&gt;" in text and "Layout &amp; rays" in text  # escaped
    assert "<td>bands[0].variation_rms_um</td><td class=\"v\">0.123457</td>" in text
    assert "<td>threshold_waves</td><td class=\"v\">0.6</td>" in text
    assert "[50 values]" in text and "figure not found: nope.png" in text
    assert "http" not in text and "<script" not in text              # self-contained
    assert not [p for p in run.iterdir() if p.name.endswith(".tmp")]
