"""The band sampler of the Monte Carlo (``--sampler band``): errors of a guaranteed band's own
class, checked against its envelope; acceptance and escape rates.

Truths used, none of them the code under test:

* the guarantee itself: with the band's cap small enough every error of the class passes
  (``unbounded``), so every drawn error is accepted and none may escape — and trials are
  re-traced here with the exact tracer (:func:`surfvar.analysis.engine.evaluate_rays`, Newton on
  the true surface), their PV taken with a least-squares tilt and minimized over the tilt by an
  own linear programme;
* the trial distribution written down: the SlopeRMS of every drawn error, computed here from the
  basis derivatives over the map grid, is the drawn scale, and the scales are uniform on the band;
* an independent estimate of the acceptance rate: the same distribution drawn here with numpy
  (its own random numbers, its own whitening from the slope Gram matrix) and checked against
  the envelope at the same check points, compared within binomial error;
* reproducibility: jobs=2 and resume give the same CSV bit for bit as jobs=1.
"""
from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
import yaml

from _systems import off_axis_mirror
from surfvar import native
from surfvar.analysis import montecarlo as mc
from surfvar.analysis.engine import evaluate_rays, prepare
from surfvar.analysis.rundir import RunDir
from surfvar.analysis.tolerance import analyze, footprint_grid
from surfvar.api import ErrorSurface
from surfvar.errors import InputError

W = 2.0
PUPIL = "polar:12x6"
UNBOUNDED = "2:4"     # with piston and tilt aligned out, the class alone stays within W
BOUNDED = "0:8"


@pytest.fixture(scope="module")
def base_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("mcband")
    system = off_axis_mirror()
    src = root / "oap.yaml"
    native.save(system, src)
    run = root / "run"
    analyze(system, 2, W, [BOUNDED, UNBOUNDED], fields="system", pupil=PUPIL, terms=21, run_dir=run,
            source=str(src), forward_check=False)
    summary = yaml.safe_load((run / "summary.yaml").read_text())
    un = {f"{b['band']['lo']:g}:{b['band']['hi']:g}": b["stats"]["unbounded"] for b in summary["bands"]}
    assert un == {BOUNDED: False, UNBOUNDED: True}, un        # the premise of the tests below
    return run


@pytest.fixture()
def run(base_run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(base_run, dst)
    return dst


@pytest.fixture(scope="module")
def setup():
    return prepare(off_axis_mirror(), 2, "system", PUPIL)


def _band_file(run, key):
    p = RunDir(run).band(key)
    return p, yaml.safe_load(p.read_text(encoding="utf-8"))


def _csv(run, key):
    text = RunDir(run).trials_csv(key).read_text(encoding="utf-8")
    lines = text.splitlines()
    head = lines[0].split(",")
    rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    return text, {h: rows[:, i] for i, h in enumerate(head)}, rows


def _best_tilt_pv(T, px, py):
    """min over (a, b, c) of PV(T − a − b px − c py), by linprog on (a, b, c, t): minimize 2t with
    |T − a − b px − c py| ≤ t (the half-PV about the best plane)."""
    from scipy.optimize import linprog

    one = np.ones_like(T)
    span = T.max() - T.min()          # in units of T's range (HiGHS tolerances are absolute)
    Tn = (T - T.min()) / span
    A = np.vstack([np.stack([-one, -px, -py, -one], axis=1), np.stack([one, px, py, -one], axis=1)])
    r = linprog([0, 0, 0, 2], A_ub=A, b_ub=np.concatenate([-Tn, Tn]), bounds=[(None, None)] * 4, method="highs")
    assert r.status == 0
    D = T - span * (r.x[1] * px + r.x[2] * py)
    return D.max() - D.min()


def test_the_guarantee_is_checked_on_the_dense_check_set_by_default(run):
    """--coverage dense (the default): the check set is the analysis fields with the pupil twice
    as dense (polar:12x6 -> polar:24x12), as the band file's conditions record."""
    _, bf = _band_file(run, "slope_0_8")
    cr = bf["stats"]["conditions"]["check_rays"]
    assert cr["analysis_pupil"] == PUPIL and cr["pupil"] == "polar:24x12"
    assert cr["rays"] >= 4 * cr["analysis_fields"] * 12 * 6


def test_unbounded_band_accepts_every_error_and_none_escapes(run, setup):
    res = mc.montecarlo(run, bands=[UNBOUNDED], trials=256, seed=1, jobs=1)
    # traced on an independent, denser ray set than the analysis's; the re-trace below uses it
    rs = res.summary["ray_set"]
    assert rs["independent"] and rs["pupil"] != rs["analysis_pupil"]
    ev = prepare(off_axis_mirror(), 2, rs["fields"], rs["pupil"])
    assert res.summary["rays_per_field"] == ev.R > setup.R
    bd = res.summary["bands"][0]
    assert bd["sampler"] == "band" and res.summary["settings"]["sampler"] == "band"
    assert bd["unbounded"] is True and bd["reference"] == "best-tilt"
    assert bd["acceptance_rate"] == 1.0 and bd["accepted_trials"] == 256
    assert bd["escape_rate"] == 0.0 and bd["escaped_trials"] == 0
    lo, hi = bd["escape_rate_interval"]
    z2 = 1.959963984540054 ** 2
    assert lo == 0.0 and hi == pytest.approx(z2 / (256 + z2), rel=1e-12)     # Wilson's closed form at k = 0
    # the drawn SlopeRMS is uniform on the band (mean 3, sd 2/√12 ≈ 0.577 µrad)
    _, col, _ = _csv(run, "slope_2_4")
    s = col["drawn_scale"]
    assert np.all((s >= 2.0) & (s <= 4.0))
    assert abs(s.mean() - 3.0) < 4 * 0.577 / math.sqrt(s.size)
    assert np.all(col["accepted"] == 1)
    # an independent re-trace of a few trials: exact tracer, own tilt LP
    _, bf = _band_file(run, "slope_2_4")
    model = mc.executor.model_for(mc.build_context(off_axis_mirror(), 2, "system", PUPIL),
                                  _spec_for(run, UNBOUNDED))
    A, acc, scale = mc.sample_band(model, 1, bd["stream_tag"], 0)
    err = ErrorSurface.from_dict(bf["error_surface"]["basis"])
    # the class's SlopeRMS: uniform over the band's own map grid (stored in the band file), of the
    # error after its uniform least-squares piston and tilt fit — recomputed here from the grid
    X, Y, mask = _band_grid(bf, err)
    B, gx, gy = err.design(X[mask], Y[mask])
    sag = B @ A.T
    fit = np.linalg.lstsq(np.stack([np.ones(mask.sum()), X[mask], Y[mask]], axis=-1), sag, rcond=None)[0]
    assert np.max(np.abs(fit)) < 1e-9 * np.max(np.abs(sag))          # drawn without piston or tilt
    gxa, gya = gx @ A.T - fit[1], gy @ A.T - fit[2]
    slope = np.sqrt(np.mean(gxa ** 2 + gya ** 2, axis=0)) * 1e6            # µrad
    np.testing.assert_allclose(slope, scale, rtol=1e-9)
    np.testing.assert_allclose(scale, s[:16], rtol=0, atol=0)
    px, py = ev.pupil.px, ev.pupil.py
    R = ev.R
    for i in (0, 7, 15):
        best = np.zeros(ev.F)
        for f in range(ev.F):
            T, valid = evaluate_rays(ev, err.with_coefficients(A[i]), slice(f * R, (f + 1) * R))
            assert valid.all()
            best[f] = _best_tilt_pv(T, px, py) / ev.wavelength_mm
            # the weighted least-squares tilt removed: an upper bound of the best-tilt PV
            sw = np.sqrt(ev.pupil.weights)
            M = np.stack([np.ones_like(px), px, py], axis=1)
            c = np.linalg.lstsq(M * sw[:, None], T * sw, rcond=None)[0]
            r = T - M @ c
            lsq = (r.max() - r.min()) / ev.wavelength_mm
            assert best[f] <= lsq + 1e-9 and lsq <= W
            # each field: the exact value or that bound
            got = col[f"pv_f{f}"][i]
            assert got == pytest.approx(best[f], abs=1e-6) or got == pytest.approx(lsq, abs=1e-6)
        # the worst field is exact
        assert col["worst_pv_waves"][i] == pytest.approx(best.max(), abs=1e-6)


def _widen(run, key, delta_mm):
    """Widen (``delta_mm`` > 0) or narrow (< 0) the band's envelope by a constant on both sides
    (piston column), for acceptance tests at a chosen acceptance. Narrowed so that it stays
    inside the original, it is still a guaranteed envelope."""
    p, bf = _band_file(run, key)
    for side, sgn in (("upper", 1.0), ("lower", -1.0)):
        e = ErrorSurface.from_dict(bf["error_surface"][side])
        X = np.array([[e.footprint.cx, e.footprint.cy]])
        c0 = float(e.design(X[:, 0], X[:, 1], derivatives=False)[0][0, 0])   # the piston column's value
        bf["error_surface"][side]["coefficients"][0] += sgn * delta_mm / c0
    p.write_text(yaml.safe_dump(bf, sort_keys=False), encoding="utf-8")
    return bf


def _independent_acceptance(setup, bf, n, seed):
    """The acceptance rate of the band's trial distribution, drawn here with numpy."""
    cls = bf["error_class"]
    terms = cls["terms"]
    eu = ErrorSurface.from_dict(bf["error_surface"]["upper"])
    el = ErrorSurface.from_dict(bf["error_surface"]["lower"])
    X, Y, mask = footprint_grid(setup)
    xc = np.concatenate([setup.x0, X[mask]])
    yc = np.concatenate([setup.y0, Y[mask]])
    B = eu.design(xc, yc, derivatives=False)[0]
    _, gx, gy = eu.design(X[mask], Y[mask])
    G = (gx[:, terms].T @ gx[:, terms] + gy[:, terms].T @ gy[:, terms]) / mask.sum()
    C = np.linalg.cholesky(G)                                 # y = Cᵀα has |y| = SlopeRMS
    rng = np.random.default_rng(seed)
    xi = rng.standard_normal((n, len(terms)))
    s = rng.uniform(cls["lo"], cls["hi"], n) * 1e-6
    y = xi * (s / np.linalg.norm(xi, axis=1))[:, None]
    alpha = np.linalg.solve(C.T, y.T).T
    Z = alpha @ B[:, terms].T
    u, l = B @ np.array(eu.coefficients), B @ np.array(el.coefficients)
    lo, hi = np.minimum(u, l), np.maximum(u, l)
    return float(np.mean(np.all((Z >= lo) & (Z <= hi), axis=1)))


def _narrowed_to_half_acceptance(run, setup, key):
    """Narrow the band's envelope by the first constant that brings the independent acceptance
    estimate between 10 % and 90 %; returns (band file, its estimate, whether it still lies inside
    the original envelope at every check point)."""
    _, bf0 = _band_file(run, key)
    p0 = bf0
    for delta in (0.0, 0.005e-3, 0.01e-3, 0.02e-3, 0.04e-3, 0.08e-3):
        bf = _widen(run, key, -delta) if delta else bf0
        p = _independent_acceptance(setup, bf, 2000, 99)
        if 0.1 < p < 0.9:
            break
        _band_file(run, key)[0].write_text(yaml.safe_dump(p0, sort_keys=False), encoding="utf-8")
    else:
        pytest.fail("no narrowing of the envelope gives an acceptance between 10 % and 90 %")
    eu = ErrorSurface.from_dict(bf["error_surface"]["upper"])
    el = ErrorSurface.from_dict(bf["error_surface"]["lower"])
    X, Y, mask = footprint_grid(setup)
    xc, yc = np.concatenate([setup.x0, X[mask]]), np.concatenate([setup.y0, Y[mask]])
    inside = bool(np.all(eu.sag(xc, yc) >= el.sag(xc, yc)))
    return bf, _independent_acceptance(setup, bf, 20000, 98), inside


def test_acceptance_rate_matches_an_independent_draw(run, setup):
    bf, p_ind, inside = _narrowed_to_half_acceptance(run, setup, "slope_0_8")
    res = mc.montecarlo(run, bands=[BOUNDED], trials=400, seed=2, jobs=1)
    bd = res.summary["bands"][0]
    sd = math.sqrt(p_ind * (1 - p_ind) / 400 + p_ind * (1 - p_ind) / 20000)
    assert abs(bd["acceptance_rate"] - p_ind) < 4 * sd
    assert bd["accepted_trials"] == round(bd["acceptance_rate"] * 400)
    _, col, _ = _csv(run, "slope_0_8")
    assert int(col["accepted"].sum()) == bd["accepted_trials"]
    # escapes are counted among the accepted trials only, on the class's reference
    acc = col["accepted"] == 1
    worst = col["worst_pv_waves"]
    esc = int(np.sum(acc & ~(np.isfinite(worst) & (worst <= W))))
    assert bd["escaped_trials"] == esc
    assert bd["escape_rate"] == pytest.approx(esc / acc.sum())
    assert bd["process_yield"] == pytest.approx(np.mean(np.isfinite(worst) & (worst <= W)))
    if inside:                       # a narrower envelope inside a guaranteed one: still guaranteed
        assert esc == 0


def test_the_guaranteed_envelope_accepts_like_an_independent_draw_and_nothing_escapes(run, setup):
    _, bf = _band_file(run, "slope_0_8")
    res = mc.montecarlo(run, bands=[BOUNDED], trials=160, seed=4, jobs=1)
    bd = res.summary["bands"][0]
    p_ind = _independent_acceptance(setup, bf, 20000, 5)
    assert abs(bd["acceptance_rate"] - p_ind) < 4 * math.sqrt(max(p_ind * (1 - p_ind), 1 / 160) / 160)
    assert bd["accepted_trials"] >= 20          # enough for the escape count to say something
    assert bd["escaped_trials"] == 0 and bd["escape_rate"] == 0.0


def test_jobs_and_resume_give_the_same_trials_bit_for_bit(run, tmp_path):
    _widen(run, "slope_0_8", 0.03e-3)
    other = tmp_path / "other"
    shutil.copytree(run, other)
    r1 = mc.montecarlo(run, bands=[BOUNDED, UNBOUNDED], trials=64, seed=3, jobs=1)
    r2 = mc.montecarlo(other, bands=[BOUNDED, UNBOUNDED], trials=64, seed=3, jobs=2)
    for key in ("slope_0_8", "slope_2_4"):
        assert _csv(run, key)[0] == _csv(other, key)[0]
    for a, b in zip(r1.summary["bands"], r2.summary["bands"]):
        assert a["acceptance_rate"] == b["acceptance_rate"] and a["worst_pv_waves"] == b["worst_pv_waves"]
    # drop the last two blocks and resume: the same file, and only those blocks computed
    full, _, _ = _csv(run, "slope_0_8")
    lines = full.splitlines(keepends=True)
    RunDir(run).trials_csv("slope_0_8").write_text("".join(lines[:1 + 32]), encoding="utf-8")
    r3 = mc.montecarlo(run, bands=[BOUNDED], trials=64, seed=3, jobs=1, resume=True)
    assert _csv(run, "slope_0_8")[0] == full
    assert r3.summary["bands"][0]["trace"]["computed_trials"] == 32


def test_paper_runs_keep_the_stress_sampler(tmp_path, run):
    system = off_axis_mirror()
    src = tmp_path / "oap.yaml"
    native.save(system, src)
    paper = tmp_path / "paper"
    analyze(system, 2, W, [BOUNDED], envelope="paper", fields="system", pupil=PUPIL, terms=15, run_dir=paper,
            source=str(src), forward_check=False)
    res = mc.montecarlo(paper, trials=16, jobs=1)
    bd = res.summary["bands"][0]
    assert bd["sampler"]["method"] == mc.SAMPLER_VERSION and "sampler" not in res.summary["settings"]
    with pytest.raises(InputError, match="--sampler band needs"):
        mc.montecarlo(paper, trials=16, jobs=1, sampler="band")
    with pytest.raises(InputError, match="unbounded"):
        mc.montecarlo(run, bands=[UNBOUNDED], trials=16, jobs=1, sampler="stress")
    with pytest.raises(InputError, match="--sampler"):
        mc.montecarlo(run, trials=16, jobs=1, sampler="walk")


def test_cli_prints_acceptance_and_escape(run, capsys, monkeypatch):
    from surfvar.cli import main

    monkeypatch.setenv("COLUMNS", "250")
    with pytest.raises(SystemExit) as exc:
        main(["montecarlo", str(run), "--band", UNBOUNDED, "--trials", "32", "--jobs", "1", "--no-figures"])
    out = capsys.readouterr()
    assert exc.value.code in (0, None), out.err
    # acceptance, escape and process yield side by side, each with its count and Wilson interval
    assert "accepted" in out.out and "escape (of accepted)" in out.out and "process yield" in out.out
    from surfvar.analysis.montecarlo.stats import wilson_interval

    hi = 100 * wilson_interval(0, 32)[1]
    assert "100.0 % 32/32" in out.out and f"0.0 % 0/32 [0.0–{hi:.1f}]" in out.out


def _analyze(tmp_path, bands, **kw):
    system = off_axis_mirror()
    src = tmp_path / "oap.yaml"
    native.save(system, src)
    run = tmp_path / "g"
    analyze(system, 2, W, bands, fields="system", pupil=PUPIL, terms=21, run_dir=run, source=str(src),
            forward_check=False, **kw)
    return run


def test_alignment_none_draws_the_piston_on_the_feasible_chord(tmp_path, setup):
    """With the piston part of the error, a drawn shape is accepted iff some piston puts it inside
    the envelope (the chord max(l − z) ≤ min(u − z) in sag, the piston term being a constant);
    the piston is then uniform on that chord."""
    run = _analyze(tmp_path, [BOUNDED], alignment="none")
    _, bf = _band_file(run, "slope_0_8")
    assert bf["error_class"]["piston_is_error"] is True
    res = mc.montecarlo(run, trials=320, seed=6, jobs=1)
    bd = res.summary["bands"][0]
    # independent: numpy draw of the shape, chord test in sag
    cls = bf["error_class"]
    terms = cls["terms"]
    eu = ErrorSurface.from_dict(bf["error_surface"]["upper"])
    el = ErrorSurface.from_dict(bf["error_surface"]["lower"])
    X, Y, mask = footprint_grid(setup)
    xc, yc = np.concatenate([setup.x0, X[mask]]), np.concatenate([setup.y0, Y[mask]])
    B = eu.design(xc, yc, derivatives=False)[0]
    _, gx, gy = eu.design(X[mask], Y[mask])
    G = (gx[:, terms].T @ gx[:, terms] + gy[:, terms].T @ gy[:, terms]) / mask.sum()
    C = np.linalg.cholesky(G)
    rng = np.random.default_rng(7)
    n = 20000
    xi = rng.standard_normal((n, len(terms)))
    y = xi * (rng.uniform(cls["lo"], cls["hi"], n) * 1e-6 / np.linalg.norm(xi, axis=1))[:, None]
    Z = np.linalg.solve(C.T, y.T).T @ B[:, terms].T
    u, l = B @ np.array(eu.coefficients), B @ np.array(el.coefficients)
    lo, hi = np.minimum(u, l), np.maximum(u, l)
    p_ind = float(np.mean(np.max(lo - Z, axis=1) <= np.min(hi - Z, axis=1)))
    assert 0.02 < p_ind < 0.995
    sd = math.sqrt(p_ind * (1 - p_ind) * (1 / 320 + 1 / n))
    assert abs(bd["acceptance_rate"] - p_ind) < 4 * sd
    assert bd["escaped_trials"] == 0                       # the guaranteed envelope itself
    # the accepted trials of a block lie inside the envelope at every check point, with a piston
    spec = _spec_for(run, "0:8")
    model = mc.executor.model_for(mc.build_context(off_axis_mirror(), 2, "system", PUPIL), spec)
    A, acc, _ = mc.sample_band(model, 6, bd["stream_tag"], 0)
    assert acc.any()
    Za = A[acc] @ B.T
    tol = 1e-12 * np.max(np.abs(hi))
    assert np.all(Za >= lo - tol) and np.all(Za <= hi + tol)
    assert np.all(A[acc, 0] != 0.0) and np.all(A[~acc, 0] == 0.0)


def _spec_for(run, band):
    from surfvar.analysis.montecarlo.band import class_setup

    summary, system = mc.load_run(run)
    entry = mc.band_entries(run, summary, [band])[0]
    ctx = mc.build_context(system, 2, "system", PUPIL)
    cs = class_setup(ctx, entry, W)
    return {"kind": "band", "key": f"test:{run}:{entry['band'].key}", "error_surface": entry["error_surface"],
            "class_setup": cs, "tag": 0}


def _band_grid(bf, err):
    """The band's map grid and mask as stored in its band file (``space``)."""
    from surfvar.analysis.guarantee.space import unpack_mask

    sp = bf["space"]
    n = int(sp["grid_n"])
    g = np.linspace(-1.0, 1.0, n)
    U, V = np.meshgrid(g, g)
    fp = err.footprint
    return fp.cx + fp.radius * U, fp.cy + fp.radius * V, unpack_mask(sp["mask"], n)


def test_a_height_rms_band_draws_the_rms_and_only_its_frequencies(tmp_path, setup):
    """``--class height-rms --frequency 2:4``: each drawn error's RMS height over the band's map
    grid (uniform) is its drawn scale, uniform on the band, and only the terms of the frequency
    band are drawn."""
    run = _analyze(tmp_path, ["0.5:2"], error_class="height-rms", class_options={"frequency": [2.0, 4.0]})
    res = mc.montecarlo(run, trials=32, seed=8, jobs=1)
    bd = res.summary["bands"][0]
    _, bf = _band_file(run, bd["key"])
    model = mc.executor.model_for(mc.build_context(off_axis_mirror(), 2, "system", PUPIL), _spec_for(run, "0.5:2"))
    A, _, scale = mc.sample_band(model, 8, bd["stream_tag"], 0)
    assert np.all((scale >= 0.5) & (scale <= 2.0))
    err = ErrorSurface.from_dict(bf["error_surface"]["basis"])
    X, Y, mask = _band_grid(bf, err)
    B = err.design(X[mask], Y[mask], derivatives=False)[0]
    rms_nm = np.sqrt(np.mean((B @ A.T) ** 2, axis=0)) * 1e6
    np.testing.assert_allclose(rms_nm, scale, rtol=1e-9)
    f = err.frequencies()
    assert np.all(A[:, (f < 2 - 1e-12) | (f > 4 + 1e-12)] == 0.0)
    assert np.any(A[:, (f >= 2) & (f <= 4)] != 0.0)


STEEP = "0:30"      # a class that often exceeds W on its own: many drawn errors fail, some inside the envelope


@pytest.mark.truth("round trip: acceptance, escape and process yield recounted from the trial CSV; a rejected "
                   "trial that fails W re-traced with the exact tracer and an own tilt LP")
def test_escapes_count_only_accepted_trials_when_rejected_ones_fail(tmp_path):
    """Rejected trials that fail W must not count as escapes: the escape rate is over the accepted
    trials (the specification's), the process yield over every drawn one. The premise — some
    rejected trials fail W — is checked from the CSV and one of them re-traced independently, so a
    count over all trials cannot pass."""
    from surfvar.analysis.montecarlo.constants import BLOCK

    run = _analyze(tmp_path, [STEEP])
    res = mc.montecarlo(run, trials=64, seed=5, jobs=1)
    bd = res.summary["bands"][0]
    _, col, _ = _csv(run, "slope_0_30")
    acc = col["accepted"] == 1
    worst = col["worst_pv_waves"]
    fail = ~(np.isfinite(worst) & (worst <= W))
    n, n_acc = acc.size, int(acc.sum())
    assert n == 64 and 8 <= n_acc < n
    rejected_failing = np.flatnonzero(~acc & fail)
    assert rejected_failing.size >= 3, "premise: some rejected trials fail W"
    k_esc = int(np.sum(acc & fail))
    assert bd["accepted_trials"] == n_acc and bd["acceptance_rate"] == pytest.approx(n_acc / n, abs=0)
    assert bd["escaped_trials"] == k_esc
    assert bd["escape_rate"] == pytest.approx(k_esc / n_acc, abs=0)
    assert bd["process_yield"] == pytest.approx(float(np.mean(~fail)), abs=0)
    # Wilson's score interval, written out here, for the escape count among the accepted trials
    z = 1.959963984540054
    p = k_esc / n_acc
    c = (p + z * z / (2 * n_acc)) / (1 + z * z / n_acc)
    h = z * math.sqrt(p * (1 - p) / n_acc + z * z / (4 * n_acc ** 2)) / (1 + z * z / n_acc)
    lo, hi = bd["escape_rate_interval"]
    assert hi == pytest.approx(min(1.0, c + h), rel=1e-12) and lo == pytest.approx(max(0.0, c - h), abs=1e-12)
    # the report's cell says the same count
    from surfvar.analysis.readout import rate_text

    assert rate_text(k_esc, n_acc).startswith(f"{100 * p:.1f} % ({k_esc} of {n_acc}; 95 % CI")
    # one rejected trial that fails W, re-traced independently on the Monte Carlo's ray set
    t = int(rejected_failing[0])
    rs = res.summary["ray_set"]
    ev = prepare(off_axis_mirror(), 2, rs["fields"], rs["pupil"])
    model = mc.executor.model_for(mc.build_context(off_axis_mirror(), 2, "system", PUPIL), _spec_for(run, STEEP))
    A, _, _ = mc.sample_band(model, 5, bd["stream_tag"], t // BLOCK)
    _, bf = _band_file(run, "slope_0_30")
    err = ErrorSurface.from_dict(bf["error_surface"]["upper"]).with_coefficients(A[t % BLOCK])
    R = ev.R
    pv = []
    for f in range(ev.F):
        T, valid = evaluate_rays(ev, err, slice(f * R, (f + 1) * R))
        pv.append(_best_tilt_pv(T, ev.pupil.px, ev.pupil.py) / ev.wavelength_mm if valid.all() else math.inf)
    assert max(pv) > W
    assert max(pv) == pytest.approx(worst[t], abs=1e-6)
