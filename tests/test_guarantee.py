"""The guaranteed envelope (surfvar.analysis.guarantee) keeps its promise, with real rays.

Truths used, none of them the code under test:

* the definition, searched by a different solver: the worst error of the class between the maps
  at every check point, for the first-order model plus the margins, found by scipy's SLSQP on the
  worst ray pairs of each field, never exceeds W;
* real rays: every error the analysis or an independent search finds inside the envelope, traced
  by the tracer, has a best-tilt PV ≤ W; the margins bound the real OPL change beyond first order
  for the class's steepest errors (the closed-form steepest error at each ray);
* exact small problems solved independently: the two-point and box-strip bounds against SLSQP /
  linprog, the best-tilt PV against linprog on every point, the class alone against brute force
  over every ray pair;
* consequences of the definition: a gentler band (a subset of a steeper one's class) is never
  narrower; below the nominal's own PV no envelope exists; the same inputs give the same bits under
  any BLAS thread count;
* the shared counterexample (../shared/cases): inside the envelope of commit 02f35c4 (pinned in
  tests/data) it exceeds W with real rays; against today's envelope it is outside or passes.
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog, minimize

from _systems import off_axis_mirror
from surfvar import registry
from surfvar.analysis.engine import evaluate_rays, prepare
from surfvar.analysis.guarantee import best_tilt, best_tilt_pv
from surfvar.analysis.guarantee.certify import _clusters, _field_class_max, whitened_rows, box_strip_bound, \
    class_alone, two_point_bound
from surfvar.analysis.guarantee.envelope import GuaranteeRun
from surfvar.analysis.guarantee.rays import trace_field

W = 2.0
HERE = Path(__file__).parent
SHARED = HERE.parent.parent / "shared"
CASE = SHARED / "cases" / "guarantee-counterexample-band6-8.txt"
OLD_MAPS = HERE / "data" / "guarantee_02f35c4_band6-8_maps.json"


def _run(system, k, fields, pupil, terms=21, dense=True, alignment="piston-tilt", setup=None):
    setup = setup or prepare(system, k, fields, pupil)
    return setup, GuaranteeRun(system, [k], setup.fields, setup.pupil, setup.wavelength_um,
                               registry.get_basis("zernike"), terms, [setup.footprint], alignment, dense=dense)


@pytest.fixture(scope="module")
def small():
    sysm = off_axis_mirror()
    setup, run = _run(sysm, 2, "system", "polar:12x6")
    cls = registry.get_class("slope-rms")
    bands = {}
    prev = None
    for hi in (100.0, 20.0, 10.0):             # steepest first: each gentler band starts from its container
        r = run.band(run.bind(cls, 0, hi), W, containing=prev)
        bands[hi] = r
        prev = (r.au, r.al)
    return sysm, setup, run, bands


def _width(r):
    return float(r.au[0][0] - r.al[0][0])


# -- the definition, by SLSQP -------------------------------------------------------------------

def _pair_worst(model, s, au, al, i, j):
    """max of ΔT0 + up_i + down_j + g_i e_i − g_j e_j over the class inside the envelope at every
    check point (the grid and every check ray), by SLSQP from a few starts (mm)."""
    cls = s.cls
    cols = s.error_columns()
    L, R = cls.ellipsoid()
    G = cls.G
    nt = cls.terms.size
    Ball = np.vstack([s.space.B, s.B])
    hi_e, lo_e = Ball @ au, Ball @ al
    # rows that no member of the class can reach (|b_terms L|·R below the room on both sides) can
    # never bind: leave them out (exact; uncapped columns keep every row)
    reach = np.linalg.norm(Ball[:, cls.terms] @ L, axis=1) * R
    need = (reach >= np.minimum(hi_e, -lo_e)) | bool(cls.uncapped.size)
    Bc, hi_e, lo_e = Ball[need][:, cols], hi_e[need], lo_e[need]
    c = s.g[i] * s.B[i, cols] - s.g[j] * s.B[j, cols]
    const = model.T0[i] - model.T0[j] + model.up[i] + model.down[j]
    scale = 1e-3                                   # coefficients in µm for the solver

    def f(z):
        return -(c @ z) * scale

    cons = [{"type": "ineq", "fun": lambda z: (R ** 2 - z[:nt] @ G @ z[:nt] * scale ** 2) / R ** 2,
             "jac": lambda z: np.concatenate([-2 * (G @ z[:nt]) * scale ** 2 / R ** 2, np.zeros(cols.size - nt)])},
            {"type": "ineq", "fun": lambda z: (hi_e - Bc @ z * scale) / scale, "jac": lambda z: -Bc},
            {"type": "ineq", "fun": lambda z: (Bc @ z * scale - lo_e) / scale, "jac": lambda z: Bc}]
    best = -math.inf
    rng = np.random.default_rng(i * 7919 + j)
    for start in range(2):
        z0 = np.zeros(cols.size) if start == 0 else rng.normal(size=cols.size) * 1e-3
        res = minimize(f, z0, jac=lambda z: -c * scale, constraints=cons, method="SLSQP",
                       options={"maxiter": 300, "ftol": 1e-14})
        z = res.x
        ok = (all(np.all(cc["fun"](z) >= -1e-7) for cc in cons))
        if ok:
            best = max(best, float(c @ z * scale))
    return const + best


@pytest.mark.truth("law: the envelope's definition, SLSQP (scipy) on each field's worst ray pairs, a solver independent of the "
                   "certificate's HiGHS / closed-form bounds")
@pytest.mark.parametrize("hi,top", [(20.0, 2), pytest.param(100.0, 6, marks=pytest.mark.slow),
                                    pytest.param(20.0, 6, marks=pytest.mark.slow)])
def test_no_error_of_the_class_inside_the_envelope_exceeds_W_by_an_independent_solver(small, hi, top):
    _, _, run, bands = small
    r = bands[hi]
    model = run.model(r.classes)
    s = model.surfaces[0]
    au, al = r.au[0], r.al[0]
    hi1, lo1 = model.pointwise([au], [al])
    worst = -math.inf
    for f in range(model.F):
        sl = model.rays_of(f)
        A = model.T0[sl] + model.up[sl] + hi1[sl]
        C = model.T0[sl] - model.down[sl] + lo1[sl]
        # the pairs with the largest pointwise bound, and the certificate's own
        order = np.argsort(-(A[:, None] - C[None, :]), axis=None)[:top]
        pairs = {(sl.start + int(q) // (sl.stop - sl.start), sl.start + int(q) % (sl.stop - sl.start)) for q in order}
        pairs |= {(i, j) for (_, i, j) in r.pairs[f][:max(1, top // 2)]}
        for i, j in sorted(pairs):
            v = _pair_worst(model, s, au, al, i, j) / model.lam
            worst = max(worst, v)
            assert v <= W * (1 + 1e-6), (f, i, j, v)
            assert v <= r.bound[f] + 1e-6, (f, i, j, v, r.bound[f])
    # the envelope is not trivially small: some pair comes close to W
    assert worst > W - 0.2, worst


# -- real rays ------------------------------------------------------------------------------------

def _real_pv(run, s, a, f):
    err = s.space.err.with_coefficients(a)
    T, valid = trace_field(run.cr, {s.k: err}, f)
    assert valid.all()
    sl = run.cr.rays_of(f)
    return best_tilt_pv(T, run.cr.px[sl], run.cr.py[sl]) / run.cr.wavelength_mm


@pytest.mark.truth("law: real rays (the tracer, not the first-order model): the tracer on the errors the certificate's inner problems found and on the "
                   "adversary's")
@pytest.mark.parametrize("hi", [100.0, 20.0, 10.0])
def test_the_worst_errors_found_inside_the_envelope_pass_with_real_rays(small, hi):
    _, _, run, bands = small
    r = bands[hi]
    model = run.model(r.classes)
    s = model.surfaces[0]
    assert r.worst, "the adversarial search ran on no field"
    # what the certificate proved: every field within W (a pair accepted above W, or a candidate
    # pair left with only its cheap bound, shows here)
    assert np.nanmax(r.bound) <= W * (1 + 1e-9)
    for w in r.worst:
        assert w.pv_waves <= W
        # the adversary's error is admissible: inside the maps at every check point, in the class
        a = np.asarray(w.coefficients[0])
        for Bq in (s.space.B, s.B):
            assert np.all(Bq @ a <= Bq @ r.au[0] + 1e-12) and np.all(Bq @ a >= Bq @ r.al[0] - 1e-12)
        assert s.cls.measure_coefficients(a[s.cls.terms]) <= hi * (1 + 1e-9)
        # re-traced independently: the value it reports
        assert _real_pv(run, s, a, w.field) == pytest.approx(w.pv_waves, abs=1e-9)
        # and it really searched: at least the first-order value of its own error less the margins
        assert w.pv_waves >= w.first_order_waves - r.margins_max
    for (i, j), (coefs, _) in list(r.primal.items())[:12]:
        f = int(run.cr.field[i])
        a = np.zeros(s.n)
        a[s.cls.terms] = coefs[0][0]
        if s.cls.uncapped.size:
            a[s.cls.uncapped] = coefs[0][1]
        assert _real_pv(run, s, a, f) <= W


@pytest.mark.truth("law: real rays (the tracer, not the first-order model): the class's steepest error at a ray (closed form) traced by the tracer, real OPL "
                   "minus its first-order value against the margins")
def test_the_margins_bound_what_real_rays_add_beyond_first_order(small):
    _, _, run, bands = small
    ratios = _margin_check(run, bands[100.0].classes, n_errors=100, seed=1)
    print(f"\nsmall mirror S=100 µrad: observed/margin max {ratios.max():.3f}, median {np.median(ratios):.3f}")
    assert ratios.max() <= 1.0
    assert ratios.max() > 0.3           # the margin is not vacuous


def _margin_check(run, classes, n_errors, seed, fields=None):
    """Observed |real − T0 − g·e| beyond first order over the margin (up or down), per error and
    field, for the class's steepest errors at n_errors rays."""
    model = run.model(classes)
    cr = run.cr
    s = model.surfaces[0]
    sr = cr.surfaces[0]
    L, R = s.cls.ellipsoid()
    rng = np.random.default_rng(seed)
    # rays with the largest slope bound first (the rim), then random ones
    order = np.argsort(-s.slope, kind="stable")
    pick = np.unique(np.concatenate([order[: n_errors // 2], rng.choice(cr.N, n_errors - n_errors // 2, False)]))
    ratios = []
    for r in pick:
        _, Bx, By = s.space.err.design(sr.x[r:r + 1], sr.y[r:r + 1])
        Gx, Gy = Bx[0, s.cls.terms] @ L, By[0, s.cls.terms] @ L
        th = rng.uniform(0, 2 * np.pi)
        v = math.cos(th) * Gx + math.sin(th) * Gy
        y = R * v / np.linalg.norm(v)
        a = np.zeros(s.n)
        a[s.cls.terms] = L @ y
        err = s.space.err.with_coefficients(a)
        for f in ([int(cr.field[r])] if fields is None else fields):
            T, valid = trace_field(cr, {s.k: err}, f)
            assert valid.all()
            sl = cr.rays_of(f)
            rho = T - cr.T0[sl] - s.g[sl] * (s.B[sl] @ a)
            up, down = model.up[sl], model.down[sl]
            with np.errstate(divide="ignore", invalid="ignore"):
                q = np.where(rho > 0, rho / up, -rho / down)
            ratios.append(float(np.nanmax(q)))
    return np.array(ratios)


# -- exact small problems -------------------------------------------------------------------------

@pytest.mark.truth("closed form: the exact optimum by an independent method, SLSQP on the ball with the two-point box (the bound is the exact maximum of the "
                   "projection)")
def test_the_two_point_bound_is_the_exact_maximum_over_the_ball_and_the_box():
    rng = np.random.default_rng(4)
    p = 5
    cases = 0
    for trial in range(60):
        pi, pj = rng.normal(size=(1, p)), rng.normal(size=(1, p))
        gi, gj = rng.normal(size=1), rng.normal(size=1)
        S = 1.0
        ri, rj = np.linalg.norm(pi) * S, np.linalg.norm(pj) * S
        li, ui = np.sort(rng.uniform(-ri, ri, 2)) * np.array([1.0, 1.0])
        lj, uj = np.sort(rng.uniform(-rj, rj, 2))
        if trial % 3 == 0:                         # a box that does not cut the ellipse
            li, ui, lj, uj = -2 * ri, 2 * ri, -2 * rj, 2 * rj
        li, ui = min(li, -0.05 * ri), max(ui, 0.05 * ri)      # y = 0 feasible
        lj, uj = min(lj, -0.05 * rj), max(uj, 0.05 * rj)
        b = float(two_point_bound(gi, gj, pi, pj, np.array([li]), np.array([ui]), np.array([lj]), np.array([uj]),
                                  S)[0])
        c = gi[0] * pi[0] - gj[0] * pj[0]
        cons = [{"type": "ineq", "fun": lambda y: S * S - y @ y},
                {"type": "ineq", "fun": lambda y: np.array([ui - pi[0] @ y, pi[0] @ y - li,
                                                            uj - pj[0] @ y, pj[0] @ y - lj])}]
        best = -math.inf
        for k in range(4):
            y0 = np.zeros(p) if k == 0 else rng.normal(size=p) * 0.1
            res = minimize(lambda y: -(c @ y), y0, jac=lambda y: -c, constraints=cons, method="SLSQP",
                           options={"ftol": 1e-13, "maxiter": 500})
            y = res.x
            if y @ y <= S * S + 1e-9 and li - 1e-9 <= pi[0] @ y <= ui + 1e-9 and lj - 1e-9 <= pj[0] @ y <= uj + 1e-9:
                best = max(best, float(c @ y))
        assert b >= best - 1e-7, (trial, b, best)
        assert b <= best + 1e-6 * (1 + abs(best)), (trial, b, best)
        cases += 1
    assert cases == 60


@pytest.mark.truth("closed form: the exact optimum by an independent method, linprog (HiGHS) on the box cut by the strip")
def test_the_box_strip_bound_is_the_linear_programme_optimum():
    rng = np.random.default_rng(5)
    for trial in range(80):
        gi, gj = rng.normal(size=2)
        li, ui = np.sort(rng.normal(size=2))
        lj, uj = np.sort(rng.normal(size=2))
        D = abs(rng.normal()) + 0.05
        A = np.array([[1.0, -1.0], [-1.0, 1.0]])
        res = linprog([-gi, gj], A_ub=A, b_ub=[D, D], bounds=[(li, ui), (lj, uj)], method="highs")
        b = float(box_strip_bound(np.array([gi]), np.array([gj]), np.array([li]), np.array([ui]), np.array([lj]),
                                  np.array([uj]), D)[0])
        if res.status == 2:
            assert b == -math.inf
            continue
        assert b == pytest.approx(-res.fun, abs=1e-9), trial


@pytest.mark.truth("closed form: the exact optimum by an independent method, linprog (HiGHS) with every pupil point as a constraint")
@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("working_set", [24, 1])
def test_best_tilt_pv_equals_the_full_linear_programme(seed, working_set, monkeypatch):
    from surfvar.analysis.guarantee import tilt

    monkeypatch.setattr(tilt, "TILT_LP_SEED", working_set)     # 1: nearly everything by constraint generation
    rng = np.random.default_rng(seed)
    n = 3000
    r, th = np.sqrt(rng.uniform(0, 1, n)), rng.uniform(0, 2 * np.pi, n)
    px, py = r * np.cos(th), r * np.sin(th)
    # a wavefront with a large tilt to remove and structure on both sides of the window
    T = 3.0 * px - 2.0 * py + 0.3 * (2 * r ** 2 - 1) + 0.1 * rng.normal(size=n) * (seed % 2) \
        + 0.2 * np.cos(3 * th) * r ** 3
    pv, a, b, top, bot = tilt.best_tilt(T, px, py)
    # variables c, tx, ty, t: minimize t with |T - c - tx px - ty py| <= t / 2
    M = np.stack([np.ones(n), px, py], axis=-1)
    A_ub = np.vstack([np.hstack([-M, -0.5 * np.ones((n, 1))]), np.hstack([M, -0.5 * np.ones((n, 1))])])
    b_ub = np.concatenate([-T, T])
    res = linprog([0, 0, 0, 1], A_ub=A_ub, b_ub=b_ub, bounds=[(None, None)] * 4, method="highs")
    assert pv == pytest.approx(res.fun, rel=1e-7)
    resid = T - a * px - b * py
    assert resid.max() - resid.min() == pytest.approx(pv, rel=1e-9)
    # the supports hold the window: top points at the maximum, bottom at the minimum
    assert np.allclose(resid[top[0]], resid.max(), atol=1e-7 * pv)
    assert np.allclose(resid[bot[0]], resid.min(), atol=1e-7 * pv)


@pytest.mark.truth("closed form: the exact optimum by an independent method, brute force over every ray pair of each field")
@pytest.mark.parametrize("hi", [10.0, 20.0])
def test_the_class_alone_is_the_largest_pair_value_over_every_pair(small, hi):
    _, _, run, bands = small
    model = run.model(bands[hi].classes)
    pv, pairs, upper = class_alone(model, W, exact=True)
    s = model.surfaces[0]
    R = s.cls.ellipsoid()[1]
    for f in range(model.F):
        sl = model.rays_of(f)
        rows = np.arange(sl.start, sl.stop)
        Pw, _ = whitened_rows(s, rows)
        C = R * (s.g[rows][:, None] * Pw)
        d = np.sqrt(np.maximum(np.sum((C[:, None, :] - C[None, :, :]) ** 2, axis=-1), 0.0))
        A = model.T0[rows] + model.up[rows]
        Cm = model.T0[rows] - model.down[rows]
        brute = float(np.max(A[:, None] - Cm[None, :] + d)) / model.lam
        # the class alone may also use the tilt-removed form when it is lower: never above brute force
        assert pv[f] <= brute + 1e-9
        assert upper[f] >= pv[f] - 1e-12
        if model.reference != "best-tilt":
            assert pv[f] == pytest.approx(brute, abs=1e-9)
    # the branch and bound against brute force on the same formula (no tilt variant)
    f = 0
    sl = model.rays_of(f)
    rows = np.arange(sl.start, sl.stop)
    Pw, _ = whitened_rows(s, rows)
    C = R * (s.g[rows][:, None] * Pw)
    A = model.T0[rows] + model.up[rows]
    Cm = model.T0[rows] - model.down[rows]
    d = np.sqrt(np.maximum(np.sum((C[:, None, :] - C[None, :, :]) ** 2, axis=-1), 0.0))
    v, i, j, up = _field_class_max(A, Cm, [C], _clusters(run.cr.px[rows], run.cr.py[rows]), None)
    assert v == pytest.approx(float(np.max(A[:, None] - Cm[None, :] + d)), rel=1e-12)
    assert up >= v - 1e-15


@pytest.mark.truth("law: real rays (the tracer, not the first-order model): the class alone's worst pair error (closed form) traced by the tracer")
def test_an_unbounded_band_really_passes_with_real_rays():
    sysm = off_axis_mirror()
    setup, run = _run(sysm, 2, "system", "polar:12x6")
    r = run.band(run.bind(registry.get_class("slope-rms"), 0, 5.0), W)
    assert r.unbounded and r.au is None
    assert np.nanmax(r.class_worst) <= W
    model = run.model(r.classes)
    s = model.surfaces[0]
    L, R = s.cls.ellipsoid()
    for f in range(model.F):
        (_, i, j), = r.pairs[f][:1]
        Pw, _ = whitened_rows(s, np.array([i, j]))
        v = s.g[i] * Pw[0] - s.g[j] * Pw[1]
        a = np.zeros(s.n)
        a[s.cls.terms] = L @ (R * v / np.linalg.norm(v))
        assert _real_pv(run, s, a, f) <= r.class_worst[f] + 1e-9


# -- consequences of the definition ---------------------------------------------------------------

def test_a_gentler_band_is_never_narrower(small):
    _, _, _, bands = small
    w = [_width(bands[h]) for h in (100.0, 20.0, 10.0)]
    assert w[0] <= w[1] <= w[2], w
    # containing band: pointwise no narrower at every grid point
    _, _, run, _ = small
    B = run.spaces[0].B
    for steep, gentle in ((100.0, 20.0), (20.0, 10.0)):
        du = B @ bands[gentle].au[0] - B @ bands[steep].au[0]
        dl = B @ bands[gentle].al[0] - B @ bands[steep].al[0]
        wider_everywhere = np.all(du >= -1e-12) and np.all(dl <= 1e-12)
        assert wider_everywhere or _width(bands[gentle]) > _width(bands[steep])


def test_a_band_is_unbounded_only_when_its_class_alone_is_within_W(small):
    """Across caps where the class alone crosses W: unbounded exactly when the exact class-alone
    search (every field finished) stays within W."""
    _, _, run, _ = small
    cls = registry.get_class("slope-rms")
    seen = set()
    for hi in np.arange(5.0, 8.01, 0.25):
        r = run.band(run.bind(cls, 0, float(hi)), W)
        pv, _, upper = class_alone(run.model(r.classes), W, exact=True)
        exact_max = float(np.max(pv))
        if r.unbounded:
            assert float(np.max(upper)) <= W and exact_max <= W, (hi, exact_max)
        else:
            assert float(np.max(upper)) > W, (hi, exact_max)
        seen.add(r.unbounded)
        if W < exact_max <= 1.05 * W:
            seen.add("just above")
    assert seen == {True, False, "just above"}, seen


def test_a_nested_band_takes_the_wider_of_its_own_and_its_containers_envelope(small):
    _, _, run, bands = small
    r20 = bands[20.0]
    own = run.band(run.bind(registry.get_class("slope-rms"), 0, 20.0), W)
    # a narrower container (as a steeper band's is here) leaves the band's own envelope
    narrow = ([a * 0.9 for a in own.au], [a * 0.9 for a in own.al])
    r = run.band(run.bind(registry.get_class("slope-rms"), 0, 20.0), W, containing=narrow)
    assert _width(r) == pytest.approx(_width(own), rel=1e-12) == pytest.approx(_width(r20), rel=1e-12)


def test_no_envelope_below_the_nominal_with_its_margins_and_that_is_a_result(small):
    _, _, run, _ = small
    cls = registry.get_class("slope-rms")
    r = run.band(run.bind(cls, 0, 200.0), W)          # steep: the margins alone exceed W
    assert not r.exists and r.au is None
    assert r.smallest_threshold > W
    model = run.model(r.classes)
    assert r.smallest_threshold == pytest.approx(float(model.pvm.max()))
    r2 = run.band(run.bind(cls, 0, 10.0), 0.9 * float(model.pv0.min()))
    assert not r2.exists


def test_the_same_inputs_give_the_same_bits_under_any_blas_thread_count(small):
    from surfvar.analysis.montecarlo.blas import OneBlasThread, blas_controls

    class TwoThreads:
        def __enter__(self):
            self.saved = [(st, int(g())) for g, st in blas_controls()]
            for st, _ in self.saved:
                st(2)

        def __exit__(self, *exc):
            for st, n in self.saved:
                st(n)

    sysm, setup, _, bands = small
    got = []
    for ctx in (OneBlasThread, TwoThreads):
        _, run = _run(sysm, 2, "system", "polar:12x6", setup=setup)
        with ctx():
            prev = None
            for hi in (100.0, 20.0):
                r = run.band(run.bind(registry.get_class("slope-rms"), 0, hi), W, containing=prev)
                prev = (r.au, r.al)
        got.append(r)
    for r in got:
        assert np.array_equal(r.au[0], bands[20.0].au[0]) and np.array_equal(r.al[0], bands[20.0].al[0])
        assert r.sigma == bands[20.0].sigma


def test_the_real_ray_loop_lowers_the_target_by_the_excess(monkeypatch):
    """When the real-ray search finds an excess over W, the band is found again with the
    certificate's target lowered by at least that excess. The excess is injected: the search
    reports 0.05 λ more than it traced while the target is still W."""
    from surfvar.analysis.guarantee import envelope

    sysm = off_axis_mirror()
    _, run = _run(sysm, 2, "system", "polar:12x6")
    cls = registry.get_class("slope-rms")
    seen = []
    orig_band, orig_search = run._band, envelope.search_field

    def spy(classes, threshold, target, containing, progress):
        seen.append(target)
        r = orig_band(classes, threshold, target, containing, progress)
        seen[-1] = (target, max(w.pv_waves for w in r.worst))
        return r

    def inflated(model, au, al, f, starts, **kw):
        w = orig_search(model, au, al, f, starts, **kw)
        if len(seen) == 1:
            w.pv_waves = max(w.pv_waves, W) + 0.05
        return w

    run._band = spy
    monkeypatch.setattr(envelope, "search_field", inflated)
    r = run.band(run.bind(cls, 0, 20.0), W)
    assert len(seen) == 2 and seen[0][1] > W
    (t1, real1), (t2, real2) = seen
    assert t1 == W and t2 <= t1 - (real1 - W)
    assert r.target == t2 and r.real_excess == 0.0 and real2 <= W
    assert np.max(r.bound) <= t2 + 1e-9          # certified against the lowered target


# -- two-mirror M2: the counterexample, the margins, the adversary --------------------------------

@pytest.fixture(scope="module")
def two_mirror():
    import surfvar

    sysm = surfvar.load("two-mirror")
    k = sysm.resolve_surface("M2")
    setup, run = _run(sysm, k, "grid:5x7", "polar:45x45", terms=70, dense=False)
    cls = registry.get_class("slope-rms")
    r8 = run.band(run.bind(cls, 6.0, 8.0), 0.6)
    r15 = run.band(run.bind(cls, 1.0, 1.5), 0.6, containing=(r8.au, r8.al))
    return sysm, k, setup, run, {8.0: r8, 1.5: r15}


@pytest.mark.slow       # two-mirror M2 at full size (~1 min); CI runs the slow tests
@pytest.mark.truth("law: real rays (the tracer, not the first-order model): the shared counterexample (../shared/cases) traced by the tracer inside the "
                   "envelope of commit 02f35c4 (pinned) and against today's")
def test_the_shared_counterexample_breaks_the_old_envelope_and_not_the_new(two_mirror):
    if not CASE.exists():
        pytest.skip(f"{CASE} not present (the shared cases folder sits beside the repository)")
    from surfvar.api import ErrorSurface, Footprint

    sysm, k, setup, run, bands = two_mirror
    txt = CASE.read_text()
    m = re.search(r"circle centre \(([-\d.e]+), ([-\d.e]+)\) mm radius ([-\d.e]+) mm", txt)
    cx, cy, rad = map(float, m.groups())
    coef = [float(line.split()[1]) for line in txt.splitlines() if re.match(r"^Z\d+ ", line)]
    e = ErrorSurface(registry.get_basis("zernike")(len(coef)), Footprint(cx, cy, rad), None, np.array(coef))
    old = json.loads(OLD_MAPS.read_text())
    oe = ErrorSurface.from_dict(old["error_surface"])
    up, lo = oe.with_coefficients(old["upper_coefficients_mm"]), oe.with_coefficients(old["lower_coefficients_mm"])
    x, y = setup.x0, setup.y0
    assert np.all(e.sag(x, y) < up.sag(x, y)) and np.all(e.sag(x, y) > lo.sag(x, y))
    pv = []
    for f in range(setup.F):
        T, v = evaluate_rays(setup, e, slice(f * setup.R, (f + 1) * setup.R))
        assert v.all()
        pv.append(best_tilt_pv(T, setup.pupil.px, setup.pupil.py) / setup.wavelength_mm)
    assert max(pv) > 0.6 + 0.005                    # the old envelope's promise broken with real rays
    # today's envelope of the same band
    r = bands[8.0]
    s = run.model(r.classes).surfaces[0]
    sr = run.cr.surfaces[0]
    X, Y, mask = run.grids[0]
    pts = (np.concatenate([sr.x, X[mask]]), np.concatenate([sr.y, Y[mask]]))
    E = e.sag(*pts)
    U = s.space.err.with_coefficients(r.au[0]).sag(*pts)
    Lo = s.space.err.with_coefficients(r.al[0]).sag(*pts)
    # read as a shop reads a map: its uniform least-squares piston and tilt over the footprint removed
    Bm = s.space.err.design(X[mask], Y[mask], derivatives=False)[0][:, :3]
    fitc = np.linalg.lstsq(Bm, e.sag(X[mask], Y[mask]), rcond=None)[0]
    E = E - s.space.err.design(*pts, derivatives=False)[0][:, :3] @ fitc
    inside = bool(np.all(E <= U) and np.all(E >= Lo))
    if inside:
        for f in range(run.cr.F):
            T, v = trace_field(run.cr, {k: e}, f)
            sl = run.cr.rays_of(f)
            assert best_tilt_pv(T, run.cr.px[sl], run.cr.py[sl]) / run.cr.wavelength_mm <= 0.6


@pytest.mark.slow       # two-mirror M2 at full size (~1 min); CI runs the slow tests
@pytest.mark.truth("law: real rays (the tracer, not the first-order model): the class's steepest errors at ≥ 100 rays of two-mirror M2 traced by the tracer")
@pytest.mark.parametrize("hi", [8.0, 1.5])
def test_the_margins_hold_on_two_mirror_for_100_steepest_errors(two_mirror, hi):
    _, _, _, run, bands = two_mirror
    ratios = _margin_check(run, bands[hi].classes, n_errors=100, seed=2)
    assert ratios.size >= 100
    print(f"\ntwo-mirror M2 band {hi}: observed/margin max {ratios.max():.3f}, median {np.median(ratios):.3f} "
          f"over {ratios.size} errors")
    assert ratios.max() <= 1.0


@pytest.mark.slow       # two-mirror M2 at full size (~1 min); CI runs the slow tests
@pytest.mark.truth("law: real rays (the tracer, not the first-order model): the analysis's adversary against the tracer and against random admissible errors")
@pytest.mark.parametrize("hi", [8.0, 1.5])
def test_the_adversary_on_two_mirror_stays_below_W_and_beats_random_errors(two_mirror, hi):
    _, _, _, run, bands = two_mirror
    r = bands[hi]
    assert r.worst and max(w.pv_waves for w in r.worst) <= 0.6
    model = run.model(r.classes)
    s = model.surfaces[0]
    from surfvar.analysis.guarantee.adversary import admissible

    rng = np.random.default_rng(3)
    w0 = max(r.worst, key=lambda w: w.pv_waves)
    xi = rng.normal(size=(40, s.cls.terms.size))
    draws = s.cls.draw(xi, np.ones(40))
    best_random = -math.inf
    for d in draws:
        a = np.zeros(s.n)
        a[s.cls.terms] = d
        a = admissible(model, [a], r.au, r.al)[0]
        best_random = max(best_random, _real_pv(run, s, a, w0.field))
    assert w0.pv_waves >= best_random
    print(f"\nband {hi}: adversary {w0.pv_waves:.4f} λ, best of 40 random admissible {best_random:.4f} λ, "
          f"certified {float(r.bound[w0.field]):.4f} λ")
