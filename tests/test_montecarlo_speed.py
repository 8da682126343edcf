"""The Monte Carlo's fast paths against the straightforward ones, and ``--sampler worst``.

Truths used, none of them the code under test:

* scipy's ``linprog`` (HiGHS) on the whole best-tilt linear programme (every pupil point, written
  here): the exchange algorithm of :mod:`surfvar.analysis.montecarlo.besttilt` gives the same
  minimum to 1e-12 of the data's range on random wavefronts, on several pupils, and never less
  than its own certified lower bound;
* the straightforward path of the band sampler, kept beside the fast one: the trace in one pass
  over all rays and one linear programme per field (:func:`surfvar.analysis.guarantee.best_tilt_pv`,
  ``solver="lp"``). Trial by trial the same acceptance, the same pass/fail and the same PV per
  field, to the rounding of the optical paths (a few units in the last place of a ~1 m path);
* the exact tracer (:func:`surfvar.analysis.engine.evaluate_rays`, Newton on the true surface) and
  an own tilt LP for the worst errors re-traced by ``--sampler worst``;
* reproducibility: jobs=2 and a Dask LocalCluster give the band sampler's trial CSV bit for bit.
"""
from __future__ import annotations

import shutil
import zlib

import numpy as np
import pytest
import yaml

from _systems import off_axis_mirror
from surfvar import native
from surfvar.analysis import montecarlo as mc
from surfvar.analysis.engine import evaluate_rays, prepare
from surfvar.analysis.montecarlo import band as mband
from surfvar.analysis.montecarlo.besttilt import best_tilt_pv_rows
from surfvar.analysis.montecarlo.evaluate import band_evaluation_model, evaluate_block, evaluate_errors, inside_envelope
from surfvar.analysis.montecarlo.run import evaluation_rays
from surfvar.analysis.montecarlo.stats import worst_field
from surfvar.analysis.rundir import RunDir
from surfvar.analysis.tolerance import analyze
from surfvar.api import ErrorSurface
from surfvar.errors import InputError
from surfvar.sampling import parse_pupil

W = 2.0
PUPIL = "polar:12x6"
BOUNDED = "0:8"


def _linprog_best_tilt(T, px, py):
    """min over (c, a, b) of max |T − c − a px − b py|, doubled: the whole programme over every
    point, by linprog, in units of T's range (HiGHS's tolerances are absolute)."""
    from scipy.optimize import linprog

    one = np.ones_like(T)
    lo, span = T.min(), T.max() - T.min()
    Tn = (T - lo) / span
    A = np.vstack([np.stack([-one, -px, -py, -one], axis=1), np.stack([one, px, py, -one], axis=1)])
    r = linprog([0, 0, 0, 2], A_ub=A, b_ub=np.concatenate([-Tn, Tn]), bounds=[(None, None)] * 4, method="highs",
                options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10})
    assert r.status == 0
    D = Tn - r.x[1] * px - r.x[2] * py
    return (D.max() - D.min()) * span


def _wavefronts(rng, px, py, n):
    """Random wavefronts of several kinds: noise, smooth low order, smooth plus noise, a plane."""
    out = []
    for i in range(n):
        kind = i % 4
        c = rng.standard_normal(8)
        smooth = (c[0] * (px ** 2 + py ** 2) + c[1] * (px ** 2 - py ** 2) + c[2] * px * py + c[3] * px ** 3
                  + c[4] * py * (px ** 2 + py ** 2) + c[5] * np.cos(5 * px) * np.sin(3 * py))
        if kind == 0:
            T = rng.standard_normal(px.size)
        elif kind == 1:
            T = smooth
        elif kind == 2:
            T = smooth + 0.05 * rng.standard_normal(px.size)
        else:
            T = 3.0 + c[6] * px + c[7] * py + 1e-3 * rng.standard_normal(px.size)
        out.append(T)
    return np.array(out)


@pytest.mark.truth("peer programs: scipy.optimize.linprog (HiGHS) on the whole best-tilt programme")
@pytest.mark.parametrize("pupil", ["polar:12x6", "polar:51x51", "square:15", "hex:6"])
def test_exchange_best_tilt_equals_the_linear_programme_on_random_wavefronts(pupil):
    pg = parse_pupil(pupil)
    px, py = np.asarray(pg.px, float), np.asarray(pg.py, float)
    rng = np.random.default_rng(zlib.crc32(pupil.encode()))
    T = _wavefronts(rng, px, py, 24)
    res = best_tilt_pv_rows(T, px, py)
    ref = np.array([_linprog_best_tilt(t, px, py) for t in T])
    span = T.max(axis=1) - T.min(axis=1)
    np.testing.assert_allclose(res.pv, ref, rtol=0, atol=1e-12 * span.max())
    assert np.all(np.abs(res.pv - ref) <= 1e-12 * span)
    # the certificate: the levelled lower bound 2E is never above the value, and within 1e-12
    cert = res.certified
    assert cert.sum() >= 22                         # the LP fallback is for the odd row only
    assert np.all(res.lower[cert] <= res.pv[cert] * (1 + 1e-15) + 1e-15)
    assert np.all(res.pv[cert] - res.lower[cert] <= 1e-12 * span[cert] + 1e-14)
    # the tilt found gives that PV on the data
    D = T[cert] - res.a[cert, None] * px - res.b[cert, None] * py
    np.testing.assert_allclose(D.max(axis=1) - D.min(axis=1), res.pv[cert], rtol=0, atol=1e-13 * span.max())


@pytest.mark.truth("closed form: a plane has no PV once its tilt is free; a large offset changes nothing")
def test_exchange_best_tilt_of_planes_and_offsets():
    pg = parse_pupil("polar:21x21")
    px, py = np.asarray(pg.px, float), np.asarray(pg.py, float)
    T = np.stack([2.0 * px - 0.5 * py + 7.0, np.zeros_like(px), 1e3 + 1e-4 * (px ** 2 + py ** 2)])
    res = best_tilt_pv_rows(T, px, py)
    assert res.pv[0] <= 1e-14 and res.pv[1] == 0.0
    # 1e-4 (r² on the unit disk): its best plane is flat, PV 1e-4, whatever the 1e3 offset
    assert res.pv[2] == pytest.approx(1e-4, rel=1e-9)
    assert best_tilt_pv_rows(np.zeros((0, px.size)), px, py).pv.shape == (0,)


@pytest.fixture(scope="module")
def base_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("mcspeed")
    system = off_axis_mirror()
    src = root / "oap.yaml"
    native.save(system, src)
    run = root / "run"
    analyze(system, 2, W, [BOUNDED], fields="system", pupil=PUPIL, terms=21, run_dir=run, source=str(src),
            forward_check=False)
    return run


@pytest.fixture()
def run(base_run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(base_run, dst)
    return dst


def _band(run):
    summary, system = mc.load_run(run)
    inp = summary["inputs"]
    entry = mc.band_entries(run, summary, [BOUNDED])[0]
    fields, pupil = evaluation_rays(inp["fields"], inp["pupil"])
    ctx = mc.build_context(system, int(inp["surface"]), fields, pupil, float(inp["wavelength_um"]))
    aset = prepare(system, ctx.k, inp["fields"], inp["pupil"], float(inp["wavelength_um"]))
    return summary, system, entry, ctx, aset


@pytest.mark.truth("peer programs: the straightforward path (one-pass trace, one HiGHS LP per field) the fast "
                   "path replaces")
def test_fast_path_equals_the_straightforward_path_trial_by_trial(run):
    from surfvar.analysis.montecarlo.band import class_pv

    _, _, entry, ctx, aset = _band(run)
    model = band_evaluation_model(ctx, entry, W, aset)
    assert model.envelope["reference"] == "best-tilt"
    n_exact = 0
    for block in range(3):
        A, acc, _ = mband.sample_band(model, 5, 123, block)
        # the threshold at the trials' typical PV, so that many fields need the exact minimum
        ref_tr = mc.trace_trials(ctx, model, A, chunk=None)
        w = float(np.nanmedian(ref_tr.pv["fixed"])) * 0.8
        fast = evaluate_block(ctx, model, A, w, acc)
        ref_pv, n_ref = class_pv(ctx, model, ref_tr, w, acc, solver="lp")
        # the fast trace works a field at a time here (the chunk is smaller than a block's field)
        fast_tr = mc.trace_trials(ctx, model, A, chunk=ctx.R)
        tol = 8 * np.spacing(np.nanmax(np.abs(ref_tr.T_fixed))) / ctx.wavelength_mm      # ulps of the path, waves
        np.testing.assert_allclose(fast_tr.T_fixed, ref_tr.T_fixed, rtol=0, atol=8 * np.spacing(np.nanmax(ref_tr.T_fixed)))
        for name in mc.REFERENCES:
            np.testing.assert_allclose(fast_tr.pv[name], ref_tr.pv[name], rtol=0, atol=tol)
        assert fast.exact_tilt == n_ref > 0
        n_exact += n_ref
        np.testing.assert_allclose(fast.pv, ref_pv, rtol=0, atol=tol)
        assert np.array_equal(fast.accepted, acc)
        worst_f, worst_r = fast.worst, worst_field(ref_pv)
        np.testing.assert_allclose(worst_f, worst_r, rtol=0, atol=tol)
        assert np.array_equal(worst_f > w, worst_r > w)
    assert n_exact >= 48


@pytest.mark.truth("round trip: jobs=2 and a Dask LocalCluster give the band sampler's CSV of jobs=1 bit for bit")
def test_band_sampler_on_processes_and_dask_equals_one_process(run, tmp_path):
    r1 = mc.montecarlo(run, bands=[BOUNDED], trials=32, seed=11, jobs=1)
    csv = RunDir(run).trials_csv("slope_0_8")
    text1 = csv.read_text(encoding="utf-8")
    assert r1.summary["bands"][0]["trace"]["exact_tilt_lps"] > 0
    r2 = mc.montecarlo(run, bands=[BOUNDED], trials=32, seed=11, jobs=2)
    assert r2.summary["settings"]["executor"] == "2 local processes"
    assert csv.read_text(encoding="utf-8") == text1
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        pytest.skip("dask[distributed] is not installed (pip install surfvar[distributed]); Dask case not run")
    r3 = mc.montecarlo(run, bands=[BOUNDED], trials=32, seed=11, jobs=2, scheduler="local")
    assert r3.summary["settings"]["executor"].startswith("dask")
    assert csv.read_text(encoding="utf-8") == text1


@pytest.mark.truth("round trip: evaluate_errors on a list of coefficient vectors gives the band sampler's own rows")
def test_evaluate_errors_on_a_list_equals_the_band_samplers_rows(run):
    res = mc.montecarlo(run, bands=[BOUNDED], trials=32, seed=2, jobs=1)
    bd = res.summary["bands"][0]
    _, _, entry, ctx, aset = _band(run)
    model = band_evaluation_model(ctx, entry, W, aset)
    A = np.vstack([mband.sample_band(model, 2, bd["stream_tag"], b)[0] for b in (0, 1)])
    acc = np.concatenate([mband.sample_band(model, 2, bd["stream_tag"], b)[1] for b in (0, 1)])
    ev = evaluate_errors(ctx, model, list(A), W, accepted=acc)          # a plain list of vectors works
    lines = RunDir(run).trials_csv("slope_0_8").read_text(encoding="utf-8").splitlines()
    head = lines[0].split(",")
    rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    col = {h: rows[:, i] for i, h in enumerate(head)}
    assert np.array_equal(col["accepted"].astype(bool), acc)
    pv = np.stack([col[f"pv_f{f}"] for f in range(ctx.F)], axis=1)
    assert np.array_equal(pv, ev.pv)
    # without the sampler's flags the envelope check is made here: the same for these trials
    assert np.array_equal(evaluate_errors(ctx, model, A[:5], W).accepted, inside_envelope(model, A[:5]))
    with pytest.raises(Exception, match="entries"):
        evaluate_errors(ctx, model, A[:, :-1], W)


@pytest.mark.truth("peer programs: the exact tracer (Newton on the true surface) and scipy's linprog")
def test_sampler_worst_retraces_the_stored_worst_errors(run, capsys, monkeypatch):
    p = RunDir(run).band("slope_0_8")
    bf = yaml.safe_load(p.read_text(encoding="utf-8"))
    stored = bf["worst_errors_mm"]
    assert isinstance(stored, list) and any(a is not None for a in stored)
    # any number of errors: the stored ones, a null and repeats, more than one block of 16
    real = [a for a in stored if a is not None]
    lst = (real * (1 + 20 // len(real)))[:20] + [None]
    bf["worst_errors_mm"] = lst
    p.write_text(yaml.safe_dump(bf, sort_keys=False), encoding="utf-8")
    before = RunDir(run).montecarlo_yaml.read_text(encoding="utf-8") if RunDir(run).montecarlo_yaml.is_file() else None
    res = mc.montecarlo(run, sampler="worst", jobs=1, fields="grid:2x2", pupil="polar:14x8")
    doc = res.summary
    assert doc["kind"] == "worst-errors" and doc["ray_set"]["pupil"] == "polar:14x8"
    bd = doc["bands"][0]
    assert bd["errors_listed"] == 21 and bd["errors_traced"] == 20 and bd["errors_null"] == 1
    assert (RunDir(run).montecarlo_yaml.read_text(encoding="utf-8") if before is not None else None) == before
    saved = yaml.safe_load(RunDir(run).worst_errors_yaml.read_text(encoding="utf-8"))
    assert saved["bands"][0]["worst_pv_waves"] == bd["worst_pv_waves"]
    # the analysis it checked, as montecarlo.yaml names it (a re-analysis with other inputs drops both)
    assert saved["analysis_inputs_hash"] == RunDir(run).recorded_inputs_hash() is not None
    # an independent re-trace: the exact tracer on the same rays, the tilt LP written above
    system = off_axis_mirror()
    ev = prepare(system, 2, "grid:2x2", "polar:14x8")
    err = ErrorSurface.from_dict(bf["error_surface"]["upper"])
    R = ev.R
    pv = res.pv["slope_0_8"]
    assert pv.shape == (20, ev.F)
    worst = []
    for i in (0, 1, 17):
        vals = []
        for f in range(ev.F):
            T, valid = evaluate_rays(ev, err.with_coefficients(np.array(lst[i])), slice(f * R, (f + 1) * R))
            assert valid.all()
            vals.append(_linprog_best_tilt(T, ev.pupil.px, ev.pupil.py) / ev.wavelength_mm)
        np.testing.assert_allclose(pv[i], vals, rtol=0, atol=1e-8)
        worst.append(max(vals))
    np.testing.assert_allclose(res.worst_pv["slope_0_8"][[0, 1, 17]], worst, rtol=0, atol=1e-8)
    assert bd["above_threshold"] == int(np.sum(res.worst_pv["slope_0_8"] > W))
    assert bd["worst_pv_waves"] == pytest.approx(float(np.max(res.worst_pv["slope_0_8"])), abs=0)
    # the CLI: a table, and the same numbers
    from surfvar.cli import main

    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit) as exc:
        main(["montecarlo", str(run), "--sampler", "worst", "--jobs", "1", "--fields", "grid:2x2", "--pupil",
              "polar:14x8"])
    out = capsys.readouterr()
    assert exc.value.code in (0, None), out.err
    assert "worst PV (λ)" in out.out and f"{bd['worst_pv_waves']:.4f}" in out.out


def test_sampler_worst_needs_stored_worst_errors(run, capsys):
    p = RunDir(run).band("slope_0_8")
    bf = yaml.safe_load(p.read_text(encoding="utf-8"))
    del bf["worst_errors_mm"]
    p.write_text(yaml.safe_dump(bf, sort_keys=False), encoding="utf-8")
    with pytest.raises(InputError, match="worst_errors_mm"):
        mc.montecarlo(run, sampler="worst", jobs=1)
    from surfvar.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["montecarlo", str(run), "--sampler", "worst", "--jobs", "1"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "worst_errors_mm" in err and "Traceback" not in err
