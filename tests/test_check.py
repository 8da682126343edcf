"""``surfvar check`` of a measured surface (issue 23, part B) on two-mirror M2, band 1:1.5, a small
analysis (3×3 fields, polar 16×12 pupil, 21 Zernike terms).

Truths:

* the measured maps are written by the tests from the formats' published layouts — a Zemax Grid
  Sag ``.DAT`` (header ``nx ny delx dely unitflag xdec ydec``, rows ``z dz/dx dz/dy d2z/dxdy
  nodata`` from the −x/+y corner, left to right, then down), a Zygo MetroPro ``.dat`` (the
  MetroPro Reference Guide's header offsets, big-endian, int32 phase with R = 32768), a Zygo
  ``.datx`` (HDF5: ``/Data/Surface/<key>`` with ``Unit``, ``No Data``, ``X Converter``), never by
  surfvar's own writers;
* expectations come from the run's own outputs and from physics, never from the guaranteed
  envelope's numbers: a smooth error of 0.3 t₀ (the run's constant tolerance) lies inside any
  envelope (every guaranteed map is floored at ±t₀) and keeps every field's PV ≤ W; a 1 µm
  astigmatism on a mirror makes ≈ 2 µm of wavefront (4 waves PV at λ = 1 µm), far above W; the
  envelope excess is recomputed from the run's map table (``maps/<key>.csv``) by an independent
  uniform least-squares tilt fit; the real-ray PV change of a small error is the Fermat first-order
  change ``g·e`` at every ray (law);
* the three Zygo/CSV encodings of one asymmetric map give the same numbers (round trip through
  the independent readers).
"""
from __future__ import annotations

import json
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

BAND = "1:1.5"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    import surfvar

    out = tmp_path_factory.mktemp("check") / "run"
    surfvar.analyze("two-mirror", surface=3, threshold=0.6, bands=[BAND], fields="grid:3x3", pupil="polar:16x12",
                    terms=21, run_dir=out)
    s = yaml.safe_load((out / "summary.yaml").read_text())
    bd = s["bands"][0]
    fp = s["footprint"]
    return {"dir": out, "summary": s, "t0_mm": bd["stats"]["constant_tolerance_t0_um"] * 1e-3,
            "W": s["inputs"]["threshold_waves"], "cx": fp["cx"], "cy": fp["cy"], "R": fp["radius"]}


# ---------------------------------------------------------------------------------------------
# maps and the files written from the published layouts
# ---------------------------------------------------------------------------------------------

def smooth(run, amp_mm):
    """A smooth error of amplitude ``amp_mm`` (|e| ≤ amp) and its analytic gradient."""
    cx, cy, R = run["cx"], run["cy"], run["R"]
    k = math.pi / (2.2 * R)

    def f(x, y):
        c, s = np.cos(k * (x - cx)), np.cos(k * (y - cy))
        return (amp_mm * c * s, -amp_mm * k * np.sin(k * (x - cx)) * s, -amp_mm * k * c * np.sin(k * (y - cy)),
                amp_mm * k * k * np.sin(k * (x - cx)) * np.sin(k * (y - cy)))
    return f


def astig(run, amp_mm):
    """``amp · (u² − v²)`` over the footprint's enclosing circle (u, v normalized): ±amp at its rim."""
    cx, cy, R = run["cx"], run["cy"], run["R"]

    def f(x, y):
        u, v = (x - cx) / R, (y - cy) / R
        return amp_mm * (u * u - v * v), 2 * amp_mm * u / R, -2 * amp_mm * v / R, np.zeros_like(u)
    return f


def asym(run, amp_mm):
    """A map without symmetry (x and y odd and even parts), for orientation."""
    cx, cy, R = run["cx"], run["cy"], run["R"]

    def f(x, y):
        u, v = (x - cx) / R, (y - cy) / R
        z = amp_mm * (0.6 * u * u * u + 0.8 * u * v - 0.5 * v * v * v + 0.3 * u * v * v)
        return z, None, None, None
    return f


def write_grid_sag(path, f, centre, n=121, step=1.0, unitflag=0, unit_mm=1.0):
    """Zemax Grid Sag .DAT from the manual's layout: header ``nx ny delx dely unitflag xdec
    ydec``; then nx·ny rows ``z dz/dx dz/dy d2z/dxdy nodata``, the first at the −x, +y corner, left
    to right, then the next row down; z, delx, xdec in the unit of ``unitflag``."""
    xs = centre[0] + (np.arange(n) - (n - 1) / 2) * step
    ys = centre[1] + (np.arange(n) - (n - 1) / 2) * step
    g = lambda v: f"{float(v):.17g}"    # noqa: E731
    lines = ["! surfvar test map", f"{n} {n} {g(step / unit_mm)} {g(step / unit_mm)} {unitflag} "
             f"{g(centre[0] / unit_mm)} {g(centre[1] / unit_mm)}"]
    for y in ys[::-1]:
        z, zx, zy, zxy = f(xs, np.full_like(xs, y))
        for i in range(n):
            lines.append(f"{g(z[i] / unit_mm)} {g(zx[i])} {g(zy[i])} {g(zxy[i] * unit_mm)} 0")
    Path(path).write_text("\r\n".join(lines) + "\r\n", encoding="ascii")
    return path


def top_down(run, f, n, step):
    """The map as an instrument stores it: row 0 at the top (+y), column 0 at the left (−x),
    centred on the footprint centre (where ``surfvar check`` places an unlocated map)."""
    xs = run["cx"] + (np.arange(n) - (n - 1) / 2) * step
    ys = run["cy"] + (np.arange(n) - (n - 1) / 2) * step
    X, Y = np.meshgrid(xs, ys[::-1])
    return f(X, Y)[0]


MP_R = 32768       # phase resolution 1
MP_S, MP_W, MP_O = 0.5, 632.8e-9, 1.0


def write_metropro(path, z_mm, pixel_mm, nodata=None):
    """A MetroPro .dat (header format 1, 834 bytes) from the MetroPro Reference Guide's layout:
    magic 0x881B036F at 0, header_format (int16) at 4, header_size (int32) at 6, ac_org_x/y,
    ac_width, ac_height, ac_n_buckets at 48-56 (no intensity here), cn_org_x/y at 64/66, cn_width
    at 68, cn_height at 70, cn_n_bytes at 72, intf_scale_factor at 164, wavelength_in (m) at 168,
    obliq_factor at 176, lateral_res (m) at 184, phase_res at 218, sign at 232; all big-endian.
    Then the phase, int32 row-major from the top row; 2147483647 = no data."""
    ny, nx = z_mm.shape
    h = bytearray(834)
    h[0:4] = b"\x88\x1b\x03\x6f"
    struct.pack_into(">h", h, 4, 1)
    struct.pack_into(">i", h, 6, 834)
    struct.pack_into(">hhHH", h, 64, 0, 0, nx, ny)
    struct.pack_into(">i", h, 72, 4 * nx * ny)
    struct.pack_into(">f", h, 164, MP_S)
    struct.pack_into(">f", h, 168, MP_W)
    struct.pack_into(">f", h, 176, MP_O)
    struct.pack_into(">f", h, 184, pixel_mm * 1e-3)
    struct.pack_into(">h", h, 218, 1)
    struct.pack_into(">h", h, 232, 0)
    q = MP_S * MP_O * np.float32(MP_W) / MP_R          # metres per count (as the header's float32 says)
    counts = np.rint(z_mm * 1e-3 / q)
    counts = np.where(np.isnan(z_mm), 2147483647, counts).astype(">i4")
    if nodata is not None:
        counts[nodata] = 2147483647
    Path(path).write_bytes(bytes(h) + counts.tobytes())
    return q * 1e3                                       # mm per count


def write_datx(path, z_mm, pixel_mm):
    """A Zygo Mx .datx: HDF5 with the map under /Data/Surface/<key> (row 0 at the top), attributes
    Unit 'NanoMeters', No Data (a huge float), Wavelength (m), X/Y Converter (category
    'LateralCat', base unit 'Pixels', parameters [0, metres per pixel, ...])."""
    import h5py

    conv = np.dtype([("Category", "S16"), ("BaseUnit", "S16"), ("HDFUnit", "S16"), ("Parameters", "<f8", (4,))])
    nod = 1.7976931348623157e308
    with h5py.File(path, "w") as h5:
        ds = h5.create_dataset("Data/Surface/{0A1B2C3D}", data=np.where(np.isnan(z_mm), nod, z_mm * 1e6))
        ds.attrs["Unit"] = np.array([b"NanoMeters"])
        ds.attrs["No Data"] = np.array([nod])
        ds.attrs["Wavelength"] = np.array([632.8e-9])
        ds.attrs["Interferometric Scale Factor"] = np.array([0.5])
        for name in ("X Converter", "Y Converter"):
            ds.attrs[name] = np.array([(b"LateralCat", b"Pixels", b"Meters", [0.0, pixel_mm * 1e-3, 0.0, 0.0])],
                                      dtype=conv)
    return path


def write_csv_matrix(path, z_mm, pixel_mm, unit="nm"):
    scale = {"nm": 1e6, "um": 1e3, "mm": 1.0}[unit]
    rows = [",".join("nan" if not np.isfinite(v) else repr(float(v * scale)) for v in r) for r in z_mm]
    Path(path).write_text(f"# a measured map\n# units: {unit}\n# pixel_mm: {pixel_mm!r}\n" + "\n".join(rows) + "\n")
    return path


def cli(*args):
    r = subprocess.run([sys.executable, "-m", "surfvar.cli", "check", *map(str, args)], capture_output=True,
                       text=True, env=dict(os.environ, COLUMNS="200"))
    return r


# ---------------------------------------------------------------------------------------------
# the verdicts the issue asks for
# ---------------------------------------------------------------------------------------------

@pytest.mark.truth("law: an error within the constant tolerance t0 (every guaranteed map's floor) passes; "
                   "Grid Sag written from the OpticStudio manual's layout")
def test_smooth_error_of_0p3_t0_passes(run, tmp_path):
    dat = write_grid_sag(tmp_path / "smooth.DAT", smooth(run, 0.3 * run["t0_mm"]), (run["cx"], run["cy"]))
    r = cli(run["dir"], dat, "--band", BAND, "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["inside_envelope"] is True and d["pass"] is True
    assert d["max_excess_um"] == 0.0
    # |e| ≤ 0.3 t0, so after a piston and tilt fit the residual stays well inside ±t0
    assert d["min_margin_um"] > 0.3 * run["t0_mm"] * 1e3
    assert d["worst_pv_waves"] <= d["threshold_waves"]
    assert len(d["fields"]) == 9 and all(f["pass"] for f in d["fields"])
    assert set(d) >= {"inside_envelope", "max_excess_um", "worst_pv_waves", "pass", "fields", "class_value"}
    assert Path(d["figure"]).is_file()


@pytest.mark.truth("closed form: a 1 µm astigmatism on a mirror is ~2 µm of wavefront (>> W); the excess is "
                   "recomputed from the run's maps/<key>.csv with an independent uniform tilt fit")
def test_one_micron_astigmatism_fails(run, tmp_path):
    f = astig(run, 1e-3)
    dat = write_grid_sag(tmp_path / "astig.DAT", f, (run["cx"], run["cy"]))
    r = cli(run["dir"], dat, "--json")
    assert r.returncode == 4, r.stderr
    d = json.loads(r.stdout)
    assert d["inside_envelope"] is False and d["pass"] is False
    # reflection doubles the sag: PV of 2·(u²−v²)·1 µm over the footprint is ≳ 2 µm = 2 λ here
    assert d["worst_pv_waves"] > 2.0 > 3 * d["threshold_waves"]
    # the excess, from the run's own map table
    m = np.genfromtxt(run["dir"] / "maps" / "slope_1_1p5.csv", delimiter=",", names=True)
    ok = np.isfinite(m["upper_um"])
    x, y = m["x_mm"][ok], m["y_mm"][ok]
    z = f(x, y)[0] * 1e3
    A = np.column_stack([np.ones_like(x), x, y])
    res = z - A @ np.linalg.lstsq(A, z, rcond=None)[0]
    expect = np.max(np.maximum(res - m["upper_um"][ok], m["lower_um"][ok] - res))
    assert d["max_excess_um"] == pytest.approx(expect, rel=2e-3, abs=2e-4)
    assert d["class_value"]["member"] is False       # its SlopeRMS is far above 1.5 µrad


@pytest.mark.truth("law: a map 10x too small cannot cover the footprint; unit errors of 1e6 give impossible "
                   "figure errors")
def test_misregistered_or_wrong_units_refused(run, tmp_path):
    c = (run["cx"], run["cy"])
    f = smooth(run, 0.3 * run["t0_mm"])
    small = write_grid_sag(tmp_path / "small.DAT", f, c, step=0.1)            # 12 mm wide instead of 120
    r = cli(run["dir"], small)
    assert r.returncode == 2
    msg = r.stderr.strip()
    assert "covers" in msg and "footprint" in msg and "Traceback" not in r.stderr and len(msg.splitlines()) == 1
    from surfvar.errors import InputError
    from surfvar.shop.check import check

    # heights in nm written as if in mm (unitflag 0): 12 mm of "figure error"
    big = write_grid_sag(tmp_path / "nm_as_mm.DAT", lambda x, y: tuple(v if v is None else v * 1e6 for v in f(x, y)), c)
    with pytest.raises(InputError, match="height unit") as exc:
        check(run["dir"], big)
    assert exc.value.exit_code == 2
    # a CSV in mm read as nm: picometres
    X, Y = np.meshgrid(np.arange(-60, 60.5, 1.0) + c[0], np.arange(-60, 60.5, 1.0) + c[1])
    z = f(X, Y)[0]
    csv = tmp_path / "mm.csv"
    csv.write_text("x_mm,y_mm,z\n" + "\n".join(f"{float(a)!r},{float(b)!r},{float(v)!r}" for a, b, v in
                                                zip(X.ravel(), Y.ravel(), z.ravel())))
    with pytest.raises(InputError, match="height unit"):
        check(run["dir"], csv, units="nm")
    with pytest.raises(InputError, match="unit is not stated"):
        check(run["dir"], csv)
    # and with the right unit the same file passes
    assert check(run["dir"], csv, units="mm").passed


@pytest.mark.truth("law: Fermat's principle, a small sag error e changes each ray's path by g·e to first order")
def test_real_ray_pv_is_the_first_order_change(run, tmp_path):
    from surfvar.analysis.engine import prepare
    from surfvar.analysis.guarantee import best_tilt_pv
    from surfvar.analysis.montecarlo.store import load_run
    from surfvar.shop.check import check

    f = smooth(run, 0.3 * run["t0_mm"])
    dat = write_grid_sag(tmp_path / "smooth.DAT", f, (run["cx"], run["cy"]))
    d = check(run["dir"], dat).to_dict()
    summary, system = load_run(run["dir"])
    inp = summary["inputs"]
    setup = prepare(system, 3, inp["fields"], inp["pupil"], inp["wavelength_um"])
    e = f(setup.x0, setup.y0)[0]
    # the residual the check traces: e less its uniform least-squares piston and tilt over the footprint
    from surfvar.analysis.engine import footprint_grid

    X, Y, mask = footprint_grid(setup)
    A = np.column_stack([np.ones(mask.sum()), X[mask], Y[mask]])
    c = np.linalg.lstsq(A, f(X[mask], Y[mask])[0], rcond=None)[0]
    e = e - (c[0] + c[1] * setup.x0 + c[2] * setup.y0)
    T = setup.T0 + setup.ev0.g * e
    R = setup.R
    for i, fd in enumerate(d["fields"]):
        pv = best_tilt_pv(T[i * R:(i + 1) * R], setup.pupil.px, setup.pupil.py) / setup.wavelength_mm
        assert fd["pv_waves"] == pytest.approx(pv, abs=2e-4)


# ---------------------------------------------------------------------------------------------
# Zygo files against the same map in CSV
# ---------------------------------------------------------------------------------------------

def _numbers(d):
    return (d["inside_envelope"], d["pass"], d["max_excess_um"], d["worst_pv_waves"],
            [f["pv_waves"] for f in d["fields"]], d["class_value"]["slope_rms_urad"])


@pytest.mark.truth("round trip: MetroPro and .datx written from their published layouts read back as the same "
                   "map in CSV (SurfaceTopography, h5py, surfvar's CSV reader)")
def test_metropro_datx_and_csv_give_one_verdict(run, tmp_path):
    pytest.importorskip("SurfaceTopography")
    pytest.importorskip("h5py")
    from surfvar.shop.check import check

    n, step = 111, 1.05
    for amp in (0.3 * run["t0_mm"], 1.5e-3):            # passes (small) and fails (1.5 µm): both verdicts
        z = top_down(run, asym(run, amp), n, step)
        z[0, :3] = np.nan                                # a corner without data, off the footprint
        q = write_metropro(tmp_path / "m.dat", z, step)
        write_datx(tmp_path / "m.datx", z, step)
        write_csv_matrix(tmp_path / "m.csv", z, step)
        docs = {k: check(run["dir"], tmp_path / f"m.{k}").to_dict() for k in ("csv", "dat", "datx")}
        ref = _numbers(docs["csv"])
        lam_mm = 1e-3 * run["summary"]["inputs"]["wavelength_um"]
        for k in ("dat", "datx"):
            got = _numbers(docs[k])
            assert got[:2] == ref[:2], k
            # MetroPro stores integers of q mm: a path moves by up to 2q, a PV by 4q, a slope by 2q/step
            qk = q if k == "dat" else 0.0
            np.testing.assert_allclose(got[2], ref[2], rtol=1e-9, atol=1e-9 + 2 * qk * 1e3, err_msg=k)
            np.testing.assert_allclose([got[3], *got[4]], [ref[3], *ref[4]], rtol=1e-9, atol=1e-9 + 4 * qk / lam_mm,
                                       err_msg=k)
            np.testing.assert_allclose(got[5], ref[5], rtol=1e-9, atol=1e-9 + 2e6 * qk / step, err_msg=k)
        assert docs["csv"]["pass"] is (amp < 1e-4) is docs["csv"]["inside_envelope"]


@pytest.mark.truth("law: the map read as the instrument stores it (top row = +y) is the function written; "
                   "flips and turns move it as stated")
def test_orientation_and_placement(tmp_path):
    pytest.importorskip("SurfaceTopography")
    from surfvar.shop.measured import Placement, read_measured, sample

    n, step = 41, 0.5
    xs = (np.arange(n) - (n - 1) / 2) * step
    X, Y = np.meshgrid(xs, xs[::-1])
    fz = lambda x, y: 1e-4 * (x + 2 * y + 0.1 * x * y)       # noqa: E731  asymmetric, cubic-exact
    z = fz(X, Y)
    write_metropro(tmp_path / "o.dat", z, step)
    write_datx(tmp_path / "o.datx", z, step)
    write_csv_matrix(tmp_path / "o.csv", z, step, unit="mm")
    px = np.array([3.0, -4.5, 7.0])
    py = np.array([-2.0, 6.0, 1.5])
    c = (10.0, -20.0)
    for name in ("o.dat", "o.datx", "o.csv"):
        m = read_measured(tmp_path / name)
        got = sample(m, Placement(), c, px + c[0], py + c[1])
        np.testing.assert_allclose(got, fz(px, py), atol=2e-9 if name != "o.dat" else 1e-8, err_msg=name)
        # turned +90°: the map's +x goes to local +y, so local (x, y) shows the map's (y, −x)
        got = sample(m, Placement(rotate_deg=90.0), c, px + c[0], py + c[1])
        np.testing.assert_allclose(got, fz(py, -px), atol=1e-8, err_msg=name)
        got = sample(m, Placement(flip_x=True, negate=True), c, px + c[0], py + c[1])
        np.testing.assert_allclose(got, -fz(-px, py), atol=1e-8, err_msg=name)


@pytest.mark.slow
@pytest.mark.truth("law: within t0 passes; closed form: a 1 µm astigmatism is ~2 µm of wavefront (the full-size "
                   "analysis of the README, 35 fields x 45x45 rays)")
def test_full_size_two_mirror(tmp_path):
    import surfvar
    from surfvar.shop.check import check

    out = tmp_path / "run"
    surfvar.analyze("two-mirror", surface=3, threshold=0.6, bands=[BAND], run_dir=out)
    s = yaml.safe_load((out / "summary.yaml").read_text())
    fp = s["footprint"]
    r = {"dir": out, "t0_mm": s["bands"][0]["stats"]["constant_tolerance_t0_um"] * 1e-3, "cx": fp["cx"],
         "cy": fp["cy"], "R": fp["radius"]}
    ok = check(out, write_grid_sag(tmp_path / "s.DAT", smooth(r, 0.3 * r["t0_mm"]), (r["cx"], r["cy"]))).to_dict()
    assert ok["inside_envelope"] and ok["pass"] and len(ok["fields"]) == 35
    assert ok["min_margin_um"] > 0.3 * r["t0_mm"] * 1e3
    bad = check(out, write_grid_sag(tmp_path / "a.DAT", astig(r, 1e-3), (r["cx"], r["cy"]))).to_dict()
    assert not bad["inside_envelope"] and not bad["pass"] and bad["worst_pv_waves"] > 2.0


@pytest.mark.truth("round trip: surfvar export's worst admissible error of field 1, checked as a measured map, traces "
                   "to the PV the analysis recorded for it")
def test_exported_worst_error_checks_back(run, tmp_path):
    from surfvar.shop.check import check
    from surfvar.shop.export import export_run

    from surfvar.shop.run_maps import run_bands

    export_run(run["dir"], tmp_path / "shop", "grid-sag", check=False)
    # the band's worst error (the analysis searches the fields nearest W; each is stored in its
    # analysis field's slot), exported as worst_f<i>
    (rb,) = run_bands(run["dir"])
    i = rb.worst_field
    f1 = next((tmp_path / "shop").glob(f"*_worst_f{i + 1}.DAT"))
    d = check(run["dir"], f1).to_dict()
    # the same error traced directly (its exact sag as an overlay) on the check's own rays: the
    # analysis pupil (the analysis recorded its PV on the denser check set)
    import surfvar
    from surfvar.analysis.engine import evaluate, prepare
    from surfvar.analysis.guarantee import best_tilt_pv

    s = run["summary"]
    setup = prepare(surfvar.load("two-mirror"), int(s["inputs"]["surface"]), s["inputs"]["fields"],
                    s["inputs"]["pupil"])
    ev = evaluate(setup, next(w["error"] for w in rb.worst if w["field"] == i))
    sl = slice(i * setup.R, (i + 1) * setup.R)
    direct = best_tilt_pv(ev.T[sl], setup.pupil.px, setup.pupil.py) / setup.wavelength_mm
    assert d["fields"][i]["pv_waves"] == pytest.approx(direct, abs=1e-4)
    assert d["pass"]
    # the worst error touches the envelope; the check's uniform-area piston/tilt fit differs from the
    # analysis' (orthogonal over the ray hits) by a fraction of a nanometre, so it may cross by that much
    assert d["max_excess_um"] < 0.02 * run["t0_mm"] * 1e3
