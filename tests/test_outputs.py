"""What a user gets back from the commands: regressions of broken outputs, tracebacks, and results
that must say when they are not to be trusted.

Truths: the beam footprint of a mirror at its stop is the stop disk (every grid point inside
the pupil polygon's inscribed circle is on it); an off-axis union of ellipses has a closed-form
membership test; the wavefront a recovered surface produces is re-derived by a fresh trace of
the coefficients ``invert.yaml`` records; a band surface whose PV is above W is re-traced the
normal way, independently of the analysis, and found above W. The command-line checks mostly
run ``python -m surfvar.cli`` in a subprocess: one line on stderr, no traceback, the exit status
the README documents.
"""
from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from surfvar.model import Field, OpticalSystem, Surface, SystemAperture, Wavelength
from surfvar.shapes import shape_from_dict

CLI = [sys.executable, "-m", "surfvar.cli"]


def run_cli(args, cwd=None, timeout=300):
    env = dict(os.environ, COLUMNS="200")
    return subprocess.run(CLI + [str(a) for a in args], capture_output=True, text=True, cwd=cwd, timeout=timeout,
                          env=env)


def one_line_error(r, *words, code=None):
    assert r.returncode != 0, (r.stdout, r.stderr)
    if code is not None:
        assert r.returncode == code, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, r.stderr
    assert "Warning" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def stop_mirror(fields=((0.0, 0.0), (0.0, 0.5), (0.5, 0.0))) -> OpticalSystem:
    """A spherical mirror (R = 400 mm) that is its own stop, 20 mm semi-diameter, object at infinity."""
    m = Surface(shape=shape_from_dict({"kind": "sphere", "curvature": -1 / 400.0}), thickness=-200.0, mirror=True,
                semi_diameter=20.0, label="M")
    return OpticalSystem(surfaces=(Surface(thickness=math.inf), m, Surface(label="IMG")), stop=1,
                         aperture=SystemAperture("float"), fields=tuple(Field(x, y) for x, y in fields),
                         wavelengths=(Wavelength(0.5),), name="stop-mirror")


# ---------------------------------------------------------------------------------------------
# 1. the footprint mask of the maps
# ---------------------------------------------------------------------------------------------

def test_maps_of_a_mirror_at_its_stop_have_no_holes(tmp_path):
    # regression: the mask was "within 1.5 median ray spacings of a hit"; on a polar pupil at the
    # stop the median spacing is the radial one and 2660 of 7841 points inside the aperture were
    # dropped between the spokes. The beam footprint of every field is the stop disk here.
    from surfvar.analysis.engine import prepare
    from surfvar.analysis.tolerance import analyze, footprint_grid

    sysm = stop_mirror()
    setup = prepare(sysm, 1, "system", "polar:45x45")
    X, Y, mask = footprint_grid(setup)
    fp = setup.footprint
    assert fp.radius == pytest.approx(20.0, rel=1e-9)
    r = np.hypot(X - fp.cx, Y - fp.cy)
    # the outline through the 45 rim hits, interpolated in pupil angle, is the stop circle; as a
    # polygon of 180 vertices on it, it holds every point inside its inscribed circle
    inscribed = fp.radius * math.cos(math.pi / 180)
    assert not np.any((r <= inscribed) & ~mask)
    assert not np.any((r > fp.radius * (1 + 1e-9)) & mask)
    # the map file the user reads has a value at every such point
    res = analyze(sysm, 1, 3.0, ["0:2"], envelope="paper", terms=15, fields="system", pupil="polar:45x45", run_dir=tmp_path / "run",
                  forward_check=False)
    rows = np.loadtxt(tmp_path / "run" / "maps" / f"{res.bands[0]['band']['kind']}_0_2.csv", delimiter=",",
                      skiprows=1)
    rr = np.hypot(rows[:, 0] - fp.cx, rows[:, 1] - fp.cy)
    inside = rr <= inscribed
    assert inside.sum() > 7000
    assert np.isfinite(rows[inside, 2:]).all()


def _ellipse_hits(centres, a, b, rot, n_ang=32, n_rad=6):
    """Hits of a polar pupil mapped affinely onto ellipses (one per field): x = c + A p."""
    from surfvar.sampling import polar_grid

    pg = polar_grid(n_ang, n_rad)
    c, s = math.cos(rot), math.sin(rot)
    A = np.array([[c, -s], [s, c]]) @ np.diag([a, b])
    P = np.stack([pg.px, pg.py])
    xs, ys, fo = [], [], []
    for i, (cx, cy) in enumerate(centres):
        q = A @ P
        xs.append(cx + q[0])
        ys.append(cy + q[1])
        fo.append(np.full(pg.px.size, i))
    F = len(centres)
    return (np.concatenate(xs), np.concatenate(ys), np.concatenate(fo), np.tile(pg.rim, F),
            np.tile(np.arctan2(pg.py, pg.px), F), A)


def _in_union(X, Y, centres, A, scale=1.0):
    Ai = np.linalg.inv(A)
    out = np.zeros(X.shape, bool)
    for cx, cy in centres:
        u = Ai[0, 0] * (X - cx) + Ai[0, 1] * (Y - cy)
        v = Ai[1, 0] * (X - cx) + Ai[1, 1] * (Y - cy)
        out |= u * u + v * v <= scale * scale
    return out


def test_beam_footprint_mask_matches_an_analytic_union_of_ellipses():
    from surfvar.footprint import beam_footprint_mask

    centres = [(0.0, 0.0), (6.0, 1.0), (12.0, -1.5), (3.0, 9.0)]      # off-axis, overlapping, non-convex union
    x, y, fo, rim, ang, A = _ellipse_hits(centres, 5.0, 3.0, 0.4)
    g = np.linspace(-8, 20, 281)
    X, Y = np.meshgrid(g, np.linspace(-8, 16, 241))
    from surfvar.footprint import field_outline

    outer = _in_union(X, Y, centres, A, 1.0 + 1e-9)
    # with the pupil angles the rim curve is interpolated: its vertices lie on the ellipse (an
    # affine image of the pupil circle is reproduced exactly); without them, the 32 rim hits
    # joined by chords. Each inscribed polygon holds the ellipse scaled by cos(pi / vertices).
    sel = fo == 0
    V = field_outline(x[sel], y[sel], rim[sel], ang[sel])
    Ai = np.linalg.inv(A)
    q = (V - centres[0]) @ Ai.T
    np.testing.assert_allclose(np.hypot(q[:, 0], q[:, 1]), 1.0, atol=1e-12)
    for kw, n_vert in ((dict(rim=rim, pupil_angle=ang), len(V)), (dict(rim=rim), 32)):
        m = beam_footprint_mask(x, y, fo, X, Y, **kw)
        assert m.shape == X.shape
        assert not np.any(m & ~outer)
        assert not np.any(_in_union(X, Y, centres, A, math.cos(math.pi / n_vert)) & ~m)
    # a point in the notch between two fields' ellipses is outside the union although inside
    # the convex hull of all hits (a hull of everything would cover it)
    px, py = 3.0, 4.6
    assert not _in_union(np.array(px), np.array(py), centres, A, 1.0)
    assert not beam_footprint_mask(x, y, fo, np.array([px]), np.array([py]), rim=rim)[0]
    # without rim rays each field's convex hull: inside the ellipses, and nearly all of them
    m = beam_footprint_mask(x, y, fo, X, Y)
    assert not np.any(m & ~outer)
    assert m.sum() >= 0.97 * outer.sum()


def test_beam_footprint_mask_rejects_mismatched_inputs():
    from surfvar.errors import AnalysisError
    from surfvar.footprint import beam_footprint_mask

    with pytest.raises(AnalysisError, match="differ in size"):
        beam_footprint_mask(np.zeros(3), np.zeros(3), np.zeros(2), np.zeros(1), np.zeros(1))
    with pytest.raises(AnalysisError, match="rim has 2 entries for 3 rays"):
        beam_footprint_mask(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(1), np.zeros(1), rim=[True, False])


# ---------------------------------------------------------------------------------------------
# 2. invert: the CSV, the figure and --json
# ---------------------------------------------------------------------------------------------

def test_invert_outputs_hold_the_recovered_wavefronts(tmp_path, monkeypatch):
    # regression: a shallow copy in the command dropped the recovered data before the CSV was
    # written (realray_waves / normal_waves NaN in every row, empty recovered and residual
    # panels), and --json printed an "invert_maps: <path>" line before the JSON
    from typer.testing import CliRunner

    from surfvar.cli import app
    from surfvar.plots import invert as inv_mod

    seen = []
    orig = inv_mod.pupil_axes

    def spy(ax, Z, *a, **k):           # what each panel of invert_maps.png is drawn from
        seen.append(np.isfinite(Z).mean())
        return orig(ax, Z, *a, **k)

    monkeypatch.setattr(inv_mod, "pupil_axes", spy)
    r = CliRunner().invoke(app, ["invert", "single-freeform", "--surface", "2", "--disturbance-rms", "0.5",
                                 "--terms", "15", "--max-term", "8", "--pupil", "polar:8x4", "-o",
                                 str(tmp_path / "inv"), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)                     # the whole of stdout is one JSON document
    assert Path(doc["figures"]["invert_maps"]).is_file()
    assert len(seen) == 5 and min(seen) > 0.7      # every panel, recovered and residual too, has data
    table = np.genfromtxt(tmp_path / "inv" / "invert_maps.csv", delimiter=",", names=True)
    assert np.isfinite(table["realray_waves"]).all() and np.isfinite(table["normal_waves"]).all()
    # independent truth: re-trace the recovered surface from the coefficients invert.yaml keeps
    import surfvar
    from surfvar.analysis.bands import make_error_surface
    from surfvar.analysis.engine import evaluate, prepare

    inv = yaml.safe_load((tmp_path / "inv" / "invert.yaml").read_text(encoding="utf-8"))
    sysm = surfvar.load("single-freeform")
    setup = prepare(sysm, 2, inv["fields"], inv["pupil"])
    err0 = make_error_surface("zernike", 15, setup.footprint, setup.x0, setup.y0, True)
    for method, col in (("real-ray", "realray_waves"), ("normal-projection", "normal_waves")):
        ev = evaluate(setup, err0.with_coefficients(inv["methods"][method]["coefficients_mm"]))
        change = (setup.T0 - ev.T)[:setup.R] / setup.wavelength_mm
        np.testing.assert_allclose(table[col], change, rtol=0, atol=1e-9)
    # the recovered surface maps the figure's third row shows: the sag of those coefficients
    surf = np.genfromtxt(tmp_path / "inv" / "invert_surface.csv", delimiter=",", names=True)
    on = np.isfinite(surf["realray_um"])
    assert on.mean() > 0.5 and np.array_equal(on, np.isfinite(surf["normal_um"]))
    for method, col in (("real-ray", "realray_um"), ("normal-projection", "normal_um")):
        e = err0.with_coefficients(inv["methods"][method]["coefficients_mm"])
        np.testing.assert_allclose(surf[col][on], e.sag(surf["x_mm"][on], surf["y_mm"][on]) * 1e3, rtol=0, atol=1e-9)
    assert inv["system"] == sysm.name


# ---------------------------------------------------------------------------------------------
# 3. one clear line instead of a traceback
# ---------------------------------------------------------------------------------------------

@pytest.mark.skipif(not Path("/proc/self").exists(), reason="needs Linux /proc (a folder that takes no new files)")
def test_import_output_into_proc_is_one_line(tmp_path):
    one_line_error(run_cli(["import", "two-mirror", "-o", "/proc/nope.yaml"], cwd=tmp_path), "/proc/nope.yaml",
                   "cannot write")


def test_bad_output_paths_are_one_line(tmp_path):
    one_line_error(run_cli(["import", "two-mirror", "-o", tmp_path], cwd=tmp_path), "is a directory", code=2)
    one_line_error(run_cli(["import", "two-mirror", "-o", tmp_path / "no" / "such" / "x.yaml"], cwd=tmp_path),
                   "does not exist", code=2)
    f = tmp_path / "afile"
    f.write_text("x")
    one_line_error(run_cli(["analyze", "--envelope", "paper", "two-mirror", "--surface", "M2", "--threshold", "0.6", "--band", "0:0.5",
                            "-o", f], cwd=tmp_path), "afile", "not a directory", code=2)
    one_line_error(run_cli(["invert", "two-mirror", "--surface", "M2", "--disturbance-rms", "0.1", "-o", f],
                           cwd=tmp_path), "not a directory", code=2)
    assert f.read_text() == "x"


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf"])
def test_wavelength_must_be_positive(tmp_path, value):
    # regression: -1 was traced (a negative-wavelength table), 0 leaked numpy warnings and then
    # blamed the prescription
    one_line_error(run_cli(["trace", "two-mirror", "--wavelength", value], cwd=tmp_path), "--wavelength",
                   "positive", code=2)


def test_import_accepts_bundled_sample_names(tmp_path):
    # regression: every command took a sample name except `surfvar import`
    r = run_cli(["import", "two-mirror", "--json", "-o", tmp_path / "tm.yaml"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["system"]["name"] == "two-mirror" and doc["format"] == "native"
    import surfvar
    from surfvar.native import dumps

    assert dumps(surfvar.load(tmp_path / "tm.yaml")) == dumps(surfvar.load("two-mirror"))   # round trip


def _docstring_example() -> str:
    import surfvar

    m = re.search(r"::\n\n(.*?)\n\n", surfvar.__doc__, re.S)
    assert m, "surfvar.__doc__ has no indented example block"
    return "\n".join(line[4:] for line in m.group(1).splitlines())


def test_api_example_of_the_package_docstring_runs(tmp_path, monkeypatch, capsys):
    # regression: surfvar.montecarlo after surfvar.analyze(system_object, ...) failed ("inputs.source
    # is empty"). The example runs as written except that the Monte Carlo is shortened here
    # (20 trials in this process; the slow test below runs it verbatim).
    import surfvar

    code = _docstring_example()
    assert "surfvar.analyze(system" in code and "surfvar.montecarlo(" in code
    real = surfvar.montecarlo
    monkeypatch.setattr(surfvar, "montecarlo", lambda run, **kw: real(run, **{**kw, "trials": 20, "jobs": 1}))
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "surfvar.__doc__", "exec"), {})
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1] == "[1.0, 1.0]"                      # yields of the two bands: every trial passes
    doc = yaml.safe_load((tmp_path / "runs" / "tm" / "summary.yaml").read_text(encoding="utf-8"))
    assert doc["inputs"]["source"] == "system.yaml" and (tmp_path / "runs" / "tm" / "system.yaml").is_file()


@pytest.mark.slow
def test_api_example_runs_verbatim(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(compile(_docstring_example(), "surfvar.__doc__", "exec"), {})


# ---------------------------------------------------------------------------------------------
# 4. results that say when they are not to be trusted
# ---------------------------------------------------------------------------------------------

SMALL = ["--fields", "grid:3x3", "--pupil", "polar:16x6", "--terms", "28"]


def test_a_band_whose_surfaces_fail_W_is_flagged_and_exits_3(tmp_path):
    # regression: a band whose own surfaces exceed W (a steep 50–60 µrad band on two-mirror M2)
    # was reported "converged" with exit status 0
    run = tmp_path / "run"
    r = run_cli(["analyze", "--envelope", "paper", "two-mirror", "--surface", "M2", "--threshold", "0.6", "--band", "0:0.5", "--band",
                 "50:60", *SMALL, "--no-figures", "-o", run], cwd=tmp_path)
    assert r.returncode == 3, (r.returncode, r.stderr[-2000:])
    text = " ".join(r.stdout.split())
    assert re.search(r"warning: band 50:60 is not to be trusted: envelope: .*; upper: forward max PV \d\.\d{4} λ "
                     r"exceeds W = 0\.6", text), r.stdout
    assert "exit status 3" in r.stdout
    doc = yaml.safe_load((run / "summary.yaml").read_text(encoding="utf-8"))
    ok, bad = doc["bands"]
    # both paper envelopes can reach a PV above W (first order): flagged, but the gentle band's
    # own surfaces keep their bounds
    env = [w for w in ok["warnings"] if w.startswith("envelope: ")]
    assert ok["stats"]["envelope_worst_pv_waves"] > 0.6 and len(env) == 1 == len(ok["warnings"])
    assert f"can reach {ok['stats']['envelope_worst_pv_waves']:.4f} λ PV" in env[0]
    assert ok["sides"]["upper"]["converged"] and ok["sides"]["lower"]["converged"]
    assert bad["stats"]["trusted"] is False and len(bad["warnings"]) == 3
    for side in ("upper", "lower"):
        d = bad["sides"][side]
        assert d["forward_max_pv_waves"] > 0.6
        assert d["converged"] is False and "not trusted" in d["stop_reason"]
    # independent of the analysis: the upper band surface re-traced the normal way exceeds W
    import surfvar
    from surfvar.api import ErrorSurface
    from surfvar.shapes import SumShape

    bd = yaml.safe_load((run / "bands" / "slope_50_60.yaml").read_text(encoding="utf-8"))
    sysm = surfvar.load("two-mirror")
    err = ErrorSurface.from_dict(bd["error_surface"]["upper"])
    pert = sysm.with_surface(3, shape=SumShape(sysm.surfaces[3].shape, (err,)))
    res = surfvar.trace(pert, fields="grid:3x3", pupil="polar:16x6")
    assert max(f.pv for f in res.results) > 0.6
    # --json: the same exit status and nothing but JSON on stdout
    r = run_cli(["analyze", "--envelope", "paper", "two-mirror", "--surface", "M2", "--threshold", "0.6", "--band", "0:0.5", "--band",
                 "50:60", *SMALL, "--no-figures", "-o", run, "--json"], cwd=tmp_path)
    assert r.returncode == 3
    assert json.loads(r.stdout)["bands"][1]["stats"]["trusted"] is False
    assert "resumed 2 band(s)" in r.stderr


def test_a_side_that_ends_outside_its_slope_band_is_not_converged(monkeypatch):
    # a solver that ignores the slope band (unconstrained least squares) ends far outside a
    # 0–0.5 µrad band; the analysis used to call that "converged"
    import dataclasses

    import surfvar
    from surfvar import registry
    from surfvar.analysis.tolerance import analyze

    real = registry.get_solver

    class NoBand:
        def __init__(self, inner):
            self.inner, self.supports = inner, getattr(inner, "supports", {"least_squares"})

        def solve(self, prob):
            return self.inner.solve(dataclasses.replace(prob, s_low=0.0, s_high=math.inf))

    monkeypatch.setattr(registry, "get_solver", lambda name: NoBand(real(name)))
    res = analyze(surfvar.load("two-mirror"), "M2", 0.6, ["0:0.5"], envelope="paper", terms=28, fields="grid:3x3",
                  pupil="polar:16x6")
    bd = res.bands[0]
    slopes = [bd["sides"][s]["slope_rms_eq8_urad"] for s in ("upper", "lower")]
    assert min(slopes) > 0.5 * 1.01
    assert bd["stats"]["trusted"] is False
    assert any(re.match(r"upper: SlopeRMS \(Eq\. 8\) [\d.]+ µrad ended above the band 0–0\.5 µrad", w)
               for w in bd["warnings"]), bd["warnings"]
    assert not bd["sides"]["upper"]["converged"] and bd["sides"]["upper"]["solver_converged"]


def test_an_undetermined_problem_is_refused_up_front(tmp_path):
    # regression: 97 rays for 70 terms failed deep in the solver ("damping must be finite")
    line = one_line_error(run_cli(["analyze", "--envelope", "paper", "two-mirror", "--surface", "M2", "--threshold", "0.6", "--band",
                                   "0:0.5", "--fields", "0,0", "--pupil", "polar:12x8", "-o", tmp_path / "r"],
                                  cwd=tmp_path), code=1)
    assert "F × R = 1 field(s) × 97 rays = 97 ray equations for n = 70 zernike terms" in line
    assert "condition number" in line and "12 spokes" in line and "damping" not in line
    line = one_line_error(run_cli(["analyze", "--envelope", "paper", "two-mirror", "--surface", "M2", "--threshold", "0.6", "--band",
                                   "0:0.5", "--fields", "0,0", "--pupil", "polar:4x3", "--terms", "20",
                                   "-o", tmp_path / "r"], cwd=tmp_path), code=1)
    assert "underdetermined" in line and "13 ray equations for n = 20" in line and "F × R ≥ n" in line


# ---------------------------------------------------------------------------------------------
# 5. long work: lines off a terminal, Ctrl-C, resume
# ---------------------------------------------------------------------------------------------

def test_ctrl_c_keeps_finished_bands_and_a_rerun_resumes_them(tmp_path):
    run = tmp_path / "run"
    # the guaranteed envelope (the default): its bands take seconds here, so the interrupt lands
    # inside the second one (the paper's take 0.1 s and could all finish before it arrives); the
    # bands are done steepest first (a gentler band starts from its container), so 3:4 is first
    args = ["analyze", "two-mirror", "--surface", "M2", "--threshold", "0.6", "--band", "0:0.5", "--band", "1:2",
            "--band", "3:4", *SMALL, "--no-figures", "-o", run]
    proc = subprocess.Popen(CLI + [str(a) for a in args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=tmp_path, env=dict(os.environ, COLUMNS="200"))
    first = []
    t0 = time.monotonic()
    try:
        # off a terminal every finished band is one line on stderr
        for line in proc.stderr:
            first.append(line)
            if line.startswith("band 3:4 done"):
                break
            assert time.monotonic() - t0 < 240, first
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, (proc.returncode, err)
    m = re.search(r"interrupted: (\d) of 3 band\(s\) finished and kept in .*bands/ \(3:4", err)
    assert m, err
    kept = sorted(p.name for p in (run / "bands").glob("*.yaml"))
    assert len(kept) == int(m.group(1)) < 3 and "slope_3_4.yaml" in kept
    assert not (run / "summary.yaml").exists() and "Traceback" not in err
    r = run_cli(args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert f"resumed {len(kept)} band(s)" in r.stderr
    assert "band 3:4: resumed" in r.stderr
    done = [ln for ln in r.stderr.splitlines() if re.match(r"band \S+ done in ", ln)]
    assert len(done) == 3 - len(kept)


def test_fermat_progress_estimates_the_time_left(monkeypatch):
    import io

    from surfvar.cli.analyze import _Progress
    from surfvar.cli.common import ProgressBars, ProgressLines

    monkeypatch.setattr(sys, "stderr", io.StringIO())
    clock = iter([0.0, 100.0, 200.0])
    monkeypatch.setattr(time, "perf_counter", lambda: next(clock))
    p = _Progress(ProgressBars(True), ProgressLines(True), n_bands=2, slow=True, max_outer=30)
    p.iteration("0-0.5 urad upper", 0, float("nan"))
    p.iteration("0-0.5 urad upper", 1, 0.05)
    p.iteration("0-0.5 urad upper", 2, 0.04)
    lines = sys.stderr.getvalue().splitlines()
    assert len(lines) == 2
    # 100 s per outer iteration: this side at most 28 more (47 min), 3 sides after it ≈ 30 × 100 s each
    assert lines[1] == ("band 0-0.5 urad upper: outer iteration 2, f1 0.04 λ; 100 s per iteration; this side at most "
                        "47 min more (cap 30), 3 side(s) after it ≈ 2.5 h")
