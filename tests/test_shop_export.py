"""``surfvar export``: a run's maps as Grid Sag / CODE V INT / CSV files, and the prescription with
an error attached, re-imported and traced.

Truths: round trips against surfvar's own evaluation of the same error surface (the run's own
coefficients; its own forward check, read from the run, not pinned): the exported prescription
re-imported and traced gives the same PV within 1e-4 waves -- to the fixed nominal reference
spheres the analysis uses, and (Grid Sag) also traced the normal way against the run's recorded
forward-check PV; the exported values against the exact sag of the run's error surfaces; the
asymmetric map ``z = a x + b x y² + c y³`` attached to the two-mirror M2 through the export path
(fold into a Grid Sag / INT deformation) traced point by point against the exact function,
while a mirrored reading would not match. Runs use the two-mirror sample at small settings
(paper envelope: fixed numbers; guaranteed: nothing of its envelope is pinned).
"""
from __future__ import annotations

import json
import math
import subprocess

import numpy as np
import pytest
import yaml

import surfvar
from surfvar.api import ErrorSurface
from surfvar.errors import InputError
from surfvar.importing import load_system
from surfvar.shapes import GridSagShape, SumShape
from surfvar.shop.export import export_run
from surfvar.shop.grid import sample_shape
from surfvar.shop.gridsag import fold_for_grid_sag, read_grid_sag
from surfvar.shop.run_maps import band_maps, run_bands

from test_shop_grid import _parse_dat_independently

SMALL = dict(fields="grid:3x3", pupil="polar:16x12", terms=21)
TOL_WAVES = 1e-4


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("paper_run")
    surfvar.analyze("two-mirror", 3, 0.6, ["1:1.5"], envelope="paper", run_dir=run, **SMALL)
    return run


@pytest.fixture(scope="module")
def worst_run(tmp_path_factory):
    """A guaranteed run small enough for the default suite (its band may be unbounded: worst
    errors, perhaps no envelope)."""
    run = tmp_path_factory.mktemp("worst_run")
    surfvar.analyze("two-mirror", 3, 0.6, ["1:1.5"], run_dir=run, fields="grid:3x3", pupil="polar:8x6", terms=10)
    return run


def _band_file(run):
    return yaml.safe_load(next((run / "bands").glob("*.yaml")).read_text())


def _fixed_reference_pv(run, system, coefficients=None):
    """The analysis' measure, computed here: each field's range of path lengths to the nominal's
    fixed reference spheres (waves), of ``system`` traced from scratch -- or, with
    ``coefficients``, of the nominal carrying the run's error surface (surfvar's own evaluation)."""
    from surfvar.analysis.engine import evaluate, prepare
    from surfvar.tracer import launch_rays, propagate
    from surfvar.wavefront import opl_at_reference

    nominal = surfvar.load("two-mirror")
    inputs = yaml.safe_load((run / "summary.yaml").read_text())["inputs"]
    setup = prepare(nominal, 3, inputs["fields"], inputs["pupil"])
    if coefficients is not None:
        es = _band_file(run)["error_surface"]
        err = ErrorSurface.from_dict(es.get("upper") or es["basis"]).with_coefficients(np.asarray(coefficients))
        T = evaluate(setup, err).T
    else:
        F, R = setup.F, setup.R
        st = launch_rays(system, np.repeat(setup.fields.x, R), np.repeat(setup.fields.y, R),
                         np.tile(setup.pupil.px, F), np.tile(setup.pupil.py, F), indices=setup.indices,
                         radius=setup.radius)
        propagate(system, st, len(system.surfaces) - 1, indices=setup.indices)
        assert st.valid.all()
        T = opl_at_reference(setup.centre, setup.sphere_r, setup.sphere_d, setup.n_image, st.positions(),
                             st.directions(), st.opl)
    T = T.reshape(setup.F, setup.R)
    return (T.max(axis=1) - T.min(axis=1)) / setup.wavelength_mm


# --------------------------------------------------------------------------------------------
# Must show: export -> re-import -> trace, Grid Sag and INT
# --------------------------------------------------------------------------------------------

@pytest.mark.truth("round trip: the exported .zmx + Grid Sag traced against surfvar's own evaluation and forward check")
def test_grid_sag_prescription_round_trip_matches_surfvars_own_pv(paper_run, tmp_path):
    man = export_run(paper_run, tmp_path, "grid-sag", attach="upper")
    b = man["bands"][0]
    p = b["prescription"]
    assert p["path"].endswith("_upper.zmx") and (tmp_path / p["grid_file"]).is_file()
    system = load_system(tmp_path / p["path"])
    shape = system.surfaces[3].shape
    assert isinstance(shape, GridSagShape) and shape.base.kind == "sphere"     # XY terms folded into the grid
    assert shape.base.curvature == surfvar.load("two-mirror").surfaces[3].shape.curvature
    bd = _band_file(paper_run)
    own = _fixed_reference_pv(paper_run, None, bd["sides"]["upper"]["coefficients_mm"])
    back = _fixed_reference_pv(paper_run, system)
    assert np.max(np.abs(back - own)) < TOL_WAVES
    assert p["check"]["max_abs_difference_waves"] == pytest.approx(float(np.max(np.abs(back - own))), abs=1e-9)
    # traced the normal way (own exit pupil, PV to chief) against the run's forward check
    r = surfvar.trace(system, fields=SMALL["fields"], pupil=SMALL["pupil"])
    assert max(f.pv for f in r.results) == pytest.approx(bd["sides"]["upper"]["forward_max_pv_waves"], abs=TOL_WAVES)


@pytest.mark.truth("round trip: the exported .seq + INT traced against surfvar's own evaluation of the error")
def test_codev_int_prescription_round_trip_matches_surfvars_own_pv(paper_run, tmp_path):
    man = export_run(paper_run, tmp_path, "codev-int", attach="lower")
    p = man["bands"][0]["prescription"]
    assert p["path"].endswith("_lower.seq")
    text = (tmp_path / p["path"]).read_text()
    assert f"  INT '{p['grid_file']}'" in text and "SPS XYP" in text           # the base stays the XY polynomial
    system = load_system(tmp_path / p["path"])
    bd = _band_file(paper_run)
    own = _fixed_reference_pv(paper_run, None, bd["sides"]["lower"]["coefficients_mm"])
    back = _fixed_reference_pv(paper_run, system)
    assert np.max(np.abs(back - own)) < TOL_WAVES


@pytest.mark.truth("round trip: the worst admissible error's prescription against surfvar's own evaluation")
def test_worst_error_prescription_round_trip(worst_run, tmp_path):
    man = export_run(worst_run, tmp_path, "grid-sag")
    b = man["bands"][0]
    bd = _band_file(worst_run)
    worst = [i for i, a in enumerate(bd["worst_errors_mm"]) if a is not None]
    assert [f["map"] for f in b["files"] if f["map"].startswith("worst")] == [f"worst_f{i + 1}" for i in worst]
    p = b["prescription"]
    # the attached error is the field deciding the band's worst PV (the run's forward check)
    fc = {(r["field_x"], r["field_y"]): r["pv_waves"] for r in bd["forward_check"] if r["side"] == "worst"}
    assert fc[tuple(p["field_xy"])] == max(fc.values())
    system = load_system(tmp_path / p["path"])
    own = _fixed_reference_pv(worst_run, None, bd["worst_errors_mm"][p["field"] - 1])
    back = _fixed_reference_pv(worst_run, system)
    assert np.max(np.abs(back - own)) < TOL_WAVES


# --------------------------------------------------------------------------------------------
# orientation: an asymmetric map through the export path on the two-mirror M2
# --------------------------------------------------------------------------------------------

A, B, C = 3e-6, 2e-9, -1.5e-9


class _Asym:
    def __init__(self, sx=1.0, sy=1.0):
        self.sx, self.sy = sx, sy

    def sag_gradient(self, x, y):
        x = self.sx * np.asarray(x, float)
        y = self.sy * np.asarray(y, float)
        return (A * x + B * x * y ** 2 + C * y ** 3, self.sx * (A + B * y ** 2 + 0 * x),
                self.sy * (2 * B * x * y + 3 * C * y ** 2))

    def sag(self, x, y):
        return self.sag_gradient(x, y)[0]


_SETUP = {}


def _m2_hits_and_opl(system):
    """Path lengths to the nominal two-mirror's fixed reference spheres (first-order insensitive
    to where a ray lands, as in the analysis) and the hits on M2, grid:3x3 x polar:8x6."""
    from surfvar.analysis.engine import prepare
    from surfvar.tracer import launch_rays, propagate
    from surfvar.wavefront import opl_at_reference

    if not _SETUP:
        _SETUP["s"] = prepare(surfvar.load("two-mirror"), 3, "grid:3x3", "polar:8x6")
    setup = _SETUP["s"]
    F, R = setup.F, setup.R
    st = launch_rays(system, np.repeat(setup.fields.x, R), np.repeat(setup.fields.y, R),
                     np.tile(setup.pupil.px, F), np.tile(setup.pupil.py, F), indices=setup.indices,
                     radius=setup.radius)
    rec = {}
    propagate(system, st, len(system.surfaces) - 1, indices=setup.indices, record=rec, record_surfaces=[3])
    assert st.valid.all()
    T = opl_at_reference(setup.centre, setup.sphere_r, setup.sphere_d, setup.n_image, st.positions(),
                         st.directions(), st.opl)
    return T, rec[3]["x"], rec[3]["y"]


@pytest.mark.truth("closed form: an asymmetric cubic attached to M2 via Grid Sag and INT, traced against the exact map")
@pytest.mark.parametrize("fmt", ["grid-sag", "codev-int"])
def test_asymmetric_error_on_m2_keeps_its_orientation_through_export(tmp_path, fmt):
    from surfvar.importers.codev import save_seq
    from surfvar.importers.zemax import write_zmx

    nominal = surfvar.load("two-mirror")
    m2 = nominal.surfaces[3].shape
    g = np.linspace(-58.0, 58.0, 117)
    gy = np.linspace(-55.0, 62.0, 118)
    if fmt == "grid-sag":
        write_zmx(nominal.with_surface(3, shape=fold_for_grid_sag(m2, _Asym(), g, gy)), tmp_path / "a.zmx")
        back = load_system(tmp_path / "a.zmx")
    else:
        save_seq(nominal.with_surface(3, shape=GridSagShape(m2, sample_shape(_Asym(), g, gy))), tmp_path / "a.seq")
        back = load_system(tmp_path / "a.seq")
    t_back, hx, hy = _m2_hits_and_opl(back)
    t_exact, _, _ = _m2_hits_and_opl(nominal.with_surface(3, shape=SumShape(m2, (_Asym(),))))
    t_nom, _, _ = _m2_hits_and_opl(nominal)
    size = np.max(np.abs(t_exact - t_nom))
    assert 2e-4 < size < 2e-3                             # the map changes the paths by ~0.5 µm (2 dz)...
    assert np.max(np.abs(t_back - t_exact)) < 1e-3 * size  # ...and the exported one follows it point by point
    for sx, sy in ((-1, 1), (1, -1)):
        t_flip, _, _ = _m2_hits_and_opl(nominal.with_surface(3, shape=SumShape(m2, (_Asym(sx, sy),))))
        assert np.max(np.abs(t_back - t_flip)) > 0.2 * size


# --------------------------------------------------------------------------------------------
# the files: values, headers, grid
# --------------------------------------------------------------------------------------------

@pytest.mark.truth("round trip: exported Grid Sag maps read back against the run's exact error surfaces")
def test_grid_sag_maps_hold_the_run_s_surfaces_within_the_stated_interpolation_error(paper_run, tmp_path):
    man = export_run(paper_run, tmp_path, "grid-sag", attach="none")
    b = man["bands"][0]
    assert "prescription" not in b and [f["map"] for f in b["files"]] == ["upper", "lower"]
    g = b["grid"]
    assert g["target_met"] and g["max_interpolation_error_opl_waves"] <= man["interpolation_target_opl_waves"]
    bd = _band_file(paper_run)
    fp = yaml.safe_load((paper_run / "summary.yaml").read_text())["footprint"]
    rng = np.random.default_rng(3)
    r = fp["radius"] * np.sqrt(rng.uniform(0, 1, 3000))
    t = rng.uniform(-math.pi, math.pi, 3000)
    px, py = fp["cx"] + r * np.cos(t), fp["cy"] + r * np.sin(t)
    # points on the beam footprint: where the run's own map CSV has values (nearest node)
    maps = np.genfromtxt(next((paper_run / "maps").glob("*.csv")), delimiter=",", names=True)
    xs, ys = np.unique(maps["x_mm"]), np.unique(maps["y_mm"])
    on = np.isfinite(maps["upper_um"].reshape(ys.size, xs.size))
    ix = np.rint((px - xs[0]) / (xs[1] - xs[0])).astype(int)
    iy = np.rint((py - ys[0]) / (ys[1] - ys[0])).astype(int)
    sel = on[iy, ix]
    for f in b["files"]:
        text = (tmp_path / f["path"]).read_text()
        for key in ("system: two-mirror", "surface: 3 (M2)", "band: slope 1:1.5 urad", "W: 0.6 waves PV at 1 um",
                    "envelope: paper", "sign: z = the surface error's sag along the surface's local +z", "frame:"):
            assert f"! {key}" in text, key
        head, nodes = _parse_dat_independently(text)
        m = read_grid_sag(tmp_path / f["path"])
        err = ErrorSurface.from_dict(bd["error_surface"][f["map"]])
        v = m.evaluate(px[sel], py[sel])
        assert np.all(np.isfinite(v))
        assert np.max(np.abs(v - err.sag(px[sel], py[sel]))) <= g["max_interpolation_error_mm"] * 1.5 + 1e-15
        # nodes off the footprint's margin carry nodata (0 0 0 0 1), on it the exact sag
        flagged = [row for row in nodes.values() if row[4] == 1]
        assert flagged and all(list(row[:4]) == [0, 0, 0, 0] for row in flagged)
        for (xv, yv), row in list(nodes.items())[::97]:
            if row[4] == 0:
                assert row[0] == pytest.approx(float(err.sag(np.array([xv]), np.array([yv]))[0]), abs=1e-15)


@pytest.mark.truth("source file: the CSV export's header and values against the run's summary and error surfaces")
def test_csv_export_states_w_band_class_alignment_units_frame_and_sign(worst_run, tmp_path):
    man = export_run(worst_run, tmp_path, "csv")
    b = man["bands"][0]
    summary = yaml.safe_load((worst_run / "summary.yaml").read_text())
    bd = _band_file(worst_run)
    f = b["files"][0]
    lines = (tmp_path / f["path"]).read_text().splitlines()
    head = dict(ln[2:].split(": ", 1) for ln in lines if ln.startswith("# ") and ": " in ln)
    assert head["W"] == f"{summary['inputs']['threshold_waves']:g} waves PV at 1 um"
    assert head["band"].startswith("slope 1:1.5 urad")
    assert head["alignment"] == bd["stats"]["alignment"]
    assert "SlopeRMS" in head["class"] and "1.5 urad" in head["class"]
    assert "local +z" in head["sign"] and "local frame" in head["frame"] and "CSV: um" in head["units"]
    cols = [ln for ln in lines if not ln.startswith("#")]
    assert cols[0] == "x_mm,y_mm,z_um,in_footprint"
    rows = np.array([[float(v) for v in ln.split(",")] for ln in cols[1:]])
    es = bd["error_surface"]
    template = ErrorSurface.from_dict(es.get("upper") or es["basis"])
    fi = int(f["map"].removeprefix("worst_f")) - 1 if f["map"].startswith("worst") else None
    err = template.with_coefficients(np.asarray(bd["worst_errors_mm"][fi])) if fi is not None else \
        ErrorSurface.from_dict(es[f["map"]])
    ok = np.isfinite(rows[:, 2])
    assert np.allclose(rows[ok, 2], err.sag(rows[ok, 0], rows[ok, 1]) * 1e3, atol=1e-12, rtol=0)
    assert set(np.unique(rows[:, 3])) <= {0.0, 1.0} and rows[ok, 3].sum() < ok.sum()   # margin nodes: 0
    assert np.all(rows[~ok, 3] == 0)


def test_band_maps_interface_for_check(paper_run):
    maps = band_maps(paper_run, "1:1.5", n=65)
    assert set(maps) == {"upper", "lower"}
    m = maps["upper"]
    assert m.nx == m.ny == 65 and m.has_derivatives
    assert m.meta["threshold_waves"] == 0.6 and m.meta["surface"] == 3 and m.meta["envelope"] == "paper"
    (rb,) = run_bands(paper_run)
    assert rb.names() == ["upper", "lower"] and rb.worst_field is None


# --------------------------------------------------------------------------------------------
# the command
# --------------------------------------------------------------------------------------------

def _cli(capsys, *args):
    """``surfvar ARGS`` in this process (main(): the exit code and the one-line errors)."""
    from surfvar.cli import main

    capsys.readouterr()
    try:
        main(list(args))
        code = 0
    except SystemExit as e:
        code = e.code or 0
    out = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out.out, out.err)


def test_cli_export_json_and_one_line_errors(paper_run, tmp_path, capsys):
    r = _cli(capsys, "export", str(paper_run), "--format", "csv", "-o", str(tmp_path / "out"), "--json")
    assert r.returncode == 0, r.stderr
    man = json.loads(r.stdout)
    assert man["format"] == "csv" and (tmp_path / "out" / "export.yaml").is_file()
    assert [f["path"] for f in man["bands"][0]["files"]] == ["two-mirror_s3_slope_1_1p5_upper.csv",
                                                             "two-mirror_s3_slope_1_1p5_lower.csv"]
    for args, msg in [
        (["--format", "stl"], "--format 'stl': expected one of grid-sag, codev-int, csv"),
        (["--format", "csv", "--band", "2:3"], "band '2:3' (slope) is not in the run; bands analyzed: 1:1.5"),
        (["--format", "csv", "--surface", "M1"], "the run analyzed surface 3 (M2), not 'M1'"),
        (["--format", "grid-sag", "--attach", "worst_f1"], "--attach 'worst_f1': band 1-1.5 urad has the maps upper, "
                                                           "lower (or give worst / none)"),
    ]:
        r = _cli(capsys, "export", str(paper_run), *args, "-o", str(tmp_path / "x"))
        assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1
    r = _cli(capsys, "export", str(tmp_path / "nothere"), "--format", "csv", "-o", str(tmp_path / "y"))
    assert r.returncode == 2 and "no such run directory" in r.stderr
    (tmp_path / "afile").write_text("x")
    r = _cli(capsys, "export", str(paper_run), "--format", "csv", "-o", str(tmp_path / "afile"))
    assert r.returncode == 2 and "exists and is not a folder" in r.stderr


def test_export_refuses_a_folder_that_is_not_a_run(tmp_path):
    with pytest.raises(InputError, match="no summary.yaml"):
        export_run(tmp_path, tmp_path / "o", "csv")


# --------------------------------------------------------------------------------------------
# the brief's run (guaranteed envelope, 21 terms): slow
# --------------------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.truth("round trip: guaranteed run's worst error exported as Grid Sag and INT, re-imported and traced")
def test_guaranteed_run_worst_error_round_trips_in_both_formats(tmp_path):
    run = tmp_path / "run"
    surfvar.analyze("two-mirror", 3, 0.6, ["1:1.5"], run_dir=run, **SMALL)
    for fmt in ("grid-sag", "codev-int"):
        man = export_run(run, tmp_path / fmt, fmt)
        b = man["bands"][0]
        names = [f["map"] for f in b["files"]]
        if yaml.safe_load((run / "summary.yaml").read_text())["bands"][0]["stats"].get("unbounded") is False:
            assert names[:2] == ["upper", "lower"]
        # one file per stored worst error: the analysis searches the fields nearest W and keeps each
        # in its analysis field's slot (None elsewhere)
        bfile = yaml.safe_load((run / "bands" / "slope_1_1p5.yaml").read_text())
        stored = [i for i, a in enumerate(bfile["worst_errors_mm"]) if a is not None]
        assert len(bfile["worst_errors_mm"]) == 9 and stored
        assert sorted(n for n in names if n.startswith("worst_f")) == sorted(f"worst_f{i + 1}" for i in stored)
        assert b["prescription"]["check"]["max_abs_difference_waves"] < TOL_WAVES
