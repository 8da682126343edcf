"""Tests for surfvar.shapes: closed forms, finite-difference gradients, serialization, errors."""
from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
import yaml

from surfvar.errors import InputError
from surfvar.shapes import (
    SHAPE_KINDS, Conic, EvenAsphere, GridSagShape, OddAsphere, ParaxialLens, Plane, Shape, Sphere, SumShape,
    Toroidal, XYPolynomial, ZernikeSag, shape_from_dict, xy_exponents, xy_index,
)
from surfvar.shop.grid import sample_shape

RNG = np.random.default_rng(20240601)


def _xy_coeffs(n, scale=1e-3, seed=5):
    rng = np.random.default_rng(seed)
    out = []
    for t in range(1, n + 1):
        d = sum(xy_exponents(t))
        out.append(float(rng.normal() * scale / (d * d)))
    return tuple(out)


# name -> (shape, radius of the test disk in mm)
SHAPES = {
    "plane": (Plane(), 30.0),
    "sphere+": (Sphere(curvature=1 / 50), 35.0),
    "sphere-": (Sphere(curvature=-1 / 80), 50.0),
    "prolate": (Conic(curvature=1 / 60, conic=-0.7), 40.0),
    "hyperboloid": (Conic(curvature=-1 / 40, conic=-2.5), 60.0),
    "oblate": (Conic(curvature=1 / 70, conic=1.5), 30.0),
    "even_asphere": (EvenAsphere(curvature=1 / 100, conic=-1.2,
                                 coefficients=(1e-4, -2e-6, 3e-9, -1e-12)), 30.0),
    "odd_asphere": (OddAsphere(curvature=-1 / 90, conic=0.3,
                               coefficients=(1e-3, 2e-4, -3e-6, 1e-7, -2e-9)), 30.0),
    "xy_polynomial": (XYPolynomial(curvature=-1 / 200, conic=-1.0, norm_radius=20.0,
                                   coefficients=_xy_coeffs(65)), 30.0),
    "xy_high_degree": (XYPolynomial(curvature=0.0, norm_radius=15.0,
                                    coefficients=_xy_coeffs(230, 2e-2)), 16.0),
    "zernike_standard": (ZernikeSag(curvature=1 / 150, conic=-0.5, asphere=(1e-5, -1e-8),
                                    norm_radius=25.0,
                                    coefficients=tuple(RNG.normal(size=45) * 1e-3),
                                    decenter=(1.5, -2.0)), 30.0),
    "zernike_fringe": (ZernikeSag(curvature=-1 / 120, norm_radius=22.0, ordering="fringe",
                                  coefficients=tuple(RNG.normal(size=37) * 1e-3)), 30.0),
    "toroidal_R0": (Toroidal(curvature=1 / 80, conic=-0.3, coefficients=(1e-5, -1e-8)), 30.0),
    "toroidal_R+": (Toroidal(curvature=1 / 80, conic=-0.3, radius_of_rotation=120.0,
                             coefficients=(1e-5, -1e-8)), 30.0),
    "toroidal_R-": (Toroidal(curvature=-1 / 60, radius_of_rotation=-45.0,
                             coefficients=(-2e-6,)), 30.0),
    "sum": (SumShape(base=Conic(curvature=1 / 90, conic=-1.0),
                     parts=(ZernikeSag(curvature=0.0, norm_radius=30.0,
                                       coefficients=tuple(RNG.normal(size=21) * 1e-4)),
                            XYPolynomial(curvature=0.0, norm_radius=30.0,
                                         coefficients=_xy_coeffs(20, 1e-4)))), 30.0),
    "paraxial": (ParaxialLens(focal_length=75.0, opd_mode=2), 30.0),
    # a smooth departure sampled with its derivatives on a grid wider than the test disk
    "grid_sag": (GridSagShape(base=EvenAsphere(curvature=1 / 120, conic=-0.4, coefficients=(0.0, 2e-7)),
                              grid=sample_shape(ZernikeSag(curvature=0.0, norm_radius=30.0,
                                                           coefficients=tuple(RNG.normal(size=15) * 1e-4)),
                                                np.linspace(-31.0, 31.0, 63), np.linspace(-32.0, 32.0, 65))),
                 30.0),
}


def _disk_points(radius, n=300, seed=11, include_origin=True):
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.uniform(0, 1, n))
    p = rng.uniform(-np.pi, np.pi, n)
    x, y = r * np.cos(p), r * np.sin(p)
    if include_origin:
        x[0] = y[0] = 0.0
    x[1], y[1] = 0.0, 0.7 * radius          # on the y axis, off-axis
    x[2], y[2] = 0.9 * radius, 0.0
    return x, y


def _fd_gradient(shape, x, y, h):
    """Fourth-order central differences."""
    def d(fp2, fp1, fm1, fm2):
        return (-fp2 + 8 * fp1 - 8 * fm1 + fm2) / (12 * h)
    gx = d(shape.sag(x + 2 * h, y), shape.sag(x + h, y), shape.sag(x - h, y), shape.sag(x - 2 * h, y))
    gy = d(shape.sag(x, y + 2 * h), shape.sag(x, y + h), shape.sag(x, y - h), shape.sag(x, y - 2 * h))
    return gx, gy


@pytest.mark.parametrize("name", sorted(SHAPES))
@pytest.mark.truth("law: finite differences of the sag")
def test_gradient_vs_finite_differences(name):
    shape, radius = SHAPES[name]
    x, y = _disk_points(radius, include_origin=(name != "odd_asphere"))
    z, zx, zy = shape.sag_gradient(x, y)
    assert np.all(np.isfinite(z)) and np.all(np.isfinite(zx)) and np.all(np.isfinite(zy))
    fx, fy = _fd_gradient(shape, x, y, h=1e-3 * radius / 30)
    gmax = max(np.abs(zx).max(), np.abs(zy).max())
    for g, f in ((zx, fx), (zy, fy)):
        # relative 1e-7 pointwise; near zero slope relative to 1e-3 of the largest slope
        err = np.abs(g - f)
        assert np.all(err <= 1e-7 * np.maximum(np.abs(g), 1e-3 * gmax) + 1e-15), (name, err.max())
    # fused and separate evaluations agree exactly
    assert np.array_equal(shape.sag(x, y), z)
    gx, gy = shape.gradient(x, y)
    assert np.array_equal(gx, zx) and np.array_equal(gy, zy)


def test_shapes_of_results_and_broadcasting():
    for name, (shape, radius) in SHAPES.items():
        x = np.linspace(-radius / 2, radius / 2, 5)[:, None]
        y = np.linspace(-radius / 3, radius / 3, 3)[None, :]
        z, zx, zy = shape.sag_gradient(x, y)
        assert z.shape == zx.shape == zy.shape == (5, 3), name
        X, Y = np.broadcast_arrays(x, y)
        np.testing.assert_allclose(z, shape.sag(X.copy(), Y.copy()), rtol=1e-15, atol=1e-15)
        z0 = shape.sag(0.1 * radius, -0.2 * radius)
        assert np.ndim(z0) == 0 and math.isfinite(float(z0)), name


# ----------------------------------------------------------------------------------------------
# closed forms
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("R", [50.0, -80.0, 1e4, -3.0])
@pytest.mark.truth("closed form: sphere sag and normal")
def test_sphere_closed_form(R):
    x, y = _disk_points(0.95 * abs(R))
    r2 = x * x + y * y
    z, zx, zy = Sphere(curvature=1 / R).sag_gradient(x, y)
    np.testing.assert_allclose(z, R - math.copysign(1.0, R) * np.sqrt(R * R - r2), rtol=1e-12, atol=1e-14 * abs(R))
    # gradient: dz/dx = x / sqrt(R^2 - r^2) * sgn(R)
    np.testing.assert_allclose(zx, math.copysign(1.0, R) * x / np.sqrt(R * R - r2), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(zy, math.copysign(1.0, R) * y / np.sqrt(R * R - r2), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("R,k", [(60.0, -0.7), (-40.0, -2.5), (70.0, 1.5), (-90.0, 0.4)])
@pytest.mark.truth("closed form: conic sag")
def test_conic_closed_form(R, k):
    # (R - sgn(R) sqrt(R^2 - (1+k) r^2)) / (1 + k): the other branch of the conic equation
    # r^2 - 2 R z + (1+k) z^2 = 0
    x, y = _disk_points(30.0)
    r2 = x * x + y * y
    z = Conic(curvature=1 / R, conic=k).sag(x, y)
    expected = (R - math.copysign(1.0, R) * np.sqrt(R * R - (1 + k) * r2)) / (1 + k)
    np.testing.assert_allclose(z, expected, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(r2 - 2 * R * z + (1 + k) * z * z, 0.0, atol=1e-10)


@pytest.mark.parametrize("R", [100.0, -250.0])
@pytest.mark.truth("closed form: paraboloid sag r²/2R")
def test_paraboloid(R):
    x, y = _disk_points(200.0)
    z, zx, zy = Conic(curvature=1 / R, conic=-1.0).sag_gradient(x, y)
    np.testing.assert_allclose(z, (x * x + y * y) / (2 * R), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(zx, x / R, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(zy, y / R, rtol=1e-14, atol=1e-16)


@pytest.mark.truth("closed form: asphere polynomial terms")
def test_even_and_odd_asphere_terms():
    x, y = _disk_points(20.0)
    r = np.hypot(x, y)
    ea = EvenAsphere(curvature=0.0, coefficients=(1e-3, 2e-5, -3e-8))
    np.testing.assert_allclose(ea.sag(x, y), 1e-3 * r**2 + 2e-5 * r**4 - 3e-8 * r**6, rtol=1e-13, atol=1e-16)
    oa = OddAsphere(curvature=0.0, coefficients=(1e-3, 0.0, 2e-5, -1e-6))
    np.testing.assert_allclose(oa.sag(x, y), 1e-3 * r + 2e-5 * r**3 - 1e-6 * r**4, rtol=1e-13, atol=1e-16)
    # the cone term's gradient at the apex is the symmetric limit 0, finite
    gx, gy = oa.gradient(0.0, 0.0)
    assert gx == 0.0 and gy == 0.0
    # even asphere = conic + polynomial, conic part is the same as Conic's
    base = Conic(curvature=1 / 70, conic=-0.5)
    ea2 = EvenAsphere(curvature=1 / 70, conic=-0.5, coefficients=(0.0, 1e-6))
    np.testing.assert_allclose(ea2.sag(x, y), base.sag(x, y) + 1e-6 * r**4, rtol=1e-14, atol=1e-15)


def test_xy_index_helpers():
    assert [xy_index(*mn) for mn in [(1, 0), (0, 1), (2, 0), (1, 1), (0, 2), (3, 0)]] == [1, 2, 3, 4, 5, 6]
    assert xy_index(2, 2) == 12 and xy_index(1, 3) == 13 and xy_index(0, 20) == 230
    assert xy_exponents(12) == (2, 2) and xy_exponents(13) == (1, 3) and xy_exponents(0) == (0, 0)
    for t in range(0, 600):
        assert xy_index(*xy_exponents(t)) == t
    with pytest.raises(InputError):
        xy_exponents(-1)


def test_xy_polynomial_ordering_and_norm_radius():
    x, y = _disk_points(10.0)
    Rn = 7.0
    u, v = x / Rn, y / Rn
    c12 = [0.0] * 12
    c12[11] = 0.25
    s = XYPolynomial(curvature=0.0, norm_radius=Rn, coefficients=c12)
    np.testing.assert_allclose(s.sag(x, y), 0.25 * u**2 * v**2, rtol=1e-14, atol=1e-17)
    c13 = [0.0] * 13
    c13[12] = -0.5
    s = XYPolynomial(curvature=0.0, norm_radius=Rn, coefficients=c13)
    z, zx, zy = s.sag_gradient(x, y)
    np.testing.assert_allclose(z, -0.5 * u * v**3, rtol=1e-14, atol=1e-17)
    np.testing.assert_allclose(zx, -0.5 * v**3 / Rn, rtol=1e-14, atol=1e-17)
    np.testing.assert_allclose(zy, -1.5 * u * v**2 / Rn, rtol=1e-14, atol=1e-17)
    # first terms: x, y, x^2, xy, y^2
    s = XYPolynomial(curvature=0.0, norm_radius=Rn, coefficients=(1.0, 2.0, 3.0, 4.0, 5.0))
    np.testing.assert_allclose(s.sag(x, y), u + 2 * v + 3 * u * u + 4 * u * v + 5 * v * v, rtol=1e-13, atol=1e-15)
    # norm radius scaling: A_t at Rn equals A_t / Rn^d at Rn = 1
    A = _xy_coeffs(44)
    scaled = [a / Rn ** sum(xy_exponents(t)) for t, a in enumerate(A, start=1)]
    s1 = XYPolynomial(curvature=1 / 300, conic=-1, norm_radius=Rn, coefficients=A)
    s2 = XYPolynomial(curvature=1 / 300, conic=-1, norm_radius=1.0, coefficients=scaled)
    z1, x1, y1 = s1.sag_gradient(x, y)
    z2, x2, y2 = s2.sag_gradient(x, y)
    np.testing.assert_allclose(z1, z2, rtol=1e-11, atol=1e-15)
    np.testing.assert_allclose(x1, x2, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(y1, y2, rtol=1e-10, atol=1e-15)


def test_xy_polynomial_many_points_chunks():
    # more points than one evaluation block; compare with direct monomial sums
    x, y = _disk_points(20.0, n=40001)
    A = _xy_coeffs(28)
    s = XYPolynomial(curvature=0.0, norm_radius=20.0, coefficients=A)
    u, v = x / 20, y / 20
    direct = sum(a * u ** xy_exponents(t)[0] * v ** xy_exponents(t)[1] for t, a in enumerate(A, 1))
    np.testing.assert_allclose(s.sag(x, y), direct, rtol=1e-12, atol=1e-17)


@pytest.mark.truth("closed form: toroid limits (sphere, cylinder)")
def test_toroidal_limits():
    x, y = _disk_points(25.0)
    c, k, al = 1 / 80, -0.3, (1e-5, -1e-8)
    t0 = Toroidal(curvature=c, conic=k, coefficients=al)
    prof = c * y**2 / (1 + np.sqrt(1 - (1 + k) * c * c * y**2)) + al[0] * y**2 + al[1] * y**4
    z, zx, zy = t0.sag_gradient(x, y)
    np.testing.assert_allclose(z, prof, rtol=1e-13, atol=1e-16)
    assert np.all(zx == 0.0)
    # same profile as a 1-D even asphere evaluated at (0, y)
    np.testing.assert_allclose(z, EvenAsphere(curvature=c, conic=k, coefficients=al).sag(0 * y, y), rtol=1e-14)
    for R in (80.0, -55.0):
        tor = Toroidal(curvature=1 / R, radius_of_rotation=R)
        sph = Sphere(curvature=1 / R)
        xs, ys = _disk_points(0.9 * abs(R))
        a, b = tor.sag_gradient(xs, ys), sph.sag_gradient(xs, ys)
        for p, q in zip(a, b):
            np.testing.assert_allclose(p, q, rtol=1e-11, atol=1e-13)
        assert tor.is_base_conic_exact
    assert not Toroidal(curvature=1 / 80, radius_of_rotation=81.0).is_base_conic_exact
    # a cylinder about y (c = 0, R != 0): z = R - sqrt(R^2 - x^2)
    cyl = Toroidal(curvature=0.0, radius_of_rotation=40.0)
    np.testing.assert_allclose(cyl.sag(x, y), 40 - np.sqrt(1600 - x * x), rtol=1e-13, atol=1e-15)


@pytest.mark.truth("closed form: Zernike sag terms")
def test_zernike_sag_closed_forms():
    x, y = _disk_points(30.0)
    Rn, A = 25.0, 2e-3
    rho2 = (x * x + y * y) / Rn**2
    s = ZernikeSag(curvature=0.0, norm_radius=Rn, coefficients=(0, 0, 0, A))
    z, zx, zy = s.sag_gradient(x, y)
    np.testing.assert_allclose(z, A * math.sqrt(3) * (2 * rho2 - 1), rtol=1e-14, atol=1e-17)
    np.testing.assert_allclose(zx, A * math.sqrt(3) * 4 * x / Rn**2, rtol=1e-14, atol=1e-18)
    np.testing.assert_allclose(zy, A * math.sqrt(3) * 4 * y / Rn**2, rtol=1e-14, atol=1e-18)
    # fringe Z4 = 2 rho^2 - 1, with a base conic, an asphere term and a decenter
    dx, dy = 3.0, -1.0
    base = Conic(curvature=1 / 90, conic=-0.4)
    s = ZernikeSag(curvature=1 / 90, conic=-0.4, asphere=(0.0, 1e-7), norm_radius=Rn,
                   coefficients=(0, 0, 0, A), ordering="fringe", decenter=(dx, dy))
    rho2d = ((x - dx) ** 2 + (y - dy) ** 2) / Rn**2
    expected = base.sag(x, y) + 1e-7 * (x * x + y * y) ** 2 + A * (2 * rho2d - 1)
    np.testing.assert_allclose(s.sag(x, y), expected, rtol=1e-13, atol=1e-16)
    # standard Z5 = sqrt6 rho^2 sin 2phi vs Z6 = sqrt6 rho^2 cos 2phi (phi from +x)
    s5 = ZernikeSag(curvature=0.0, norm_radius=Rn, coefficients=(0, 0, 0, 0, A))
    s6 = ZernikeSag(curvature=0.0, norm_radius=Rn, coefficients=(0, 0, 0, 0, 0, A))
    phi = np.arctan2(y, x)
    np.testing.assert_allclose(s5.sag(x, y), A * math.sqrt(6) * rho2 * np.sin(2 * phi), atol=1e-16)
    np.testing.assert_allclose(s6.sag(x, y), A * math.sqrt(6) * rho2 * np.cos(2 * phi), atol=1e-16)


def test_zernike_sag_extrapolate_flag():
    Rn = 10.0
    coeffs = (1e-3, 2e-3, -1e-3, 5e-4)
    on = ZernikeSag(curvature=1 / 50, norm_radius=Rn, coefficients=coeffs, decenter=(1.0, 0.0))
    off = ZernikeSag(curvature=1 / 50, norm_radius=Rn, coefficients=coeffs, decenter=(1.0, 0.0),
                     extrapolate=False)
    x = np.array([1.0, 6.0, 11.0, 11.5, 1.0, 1.0])
    y = np.array([0.0, 3.0, 0.0, 2.0, 10.0, -10.5])
    inside = (x - 1.0) ** 2 + y**2 <= Rn**2
    assert inside.tolist() == [True, True, True, False, True, False]
    zon, zxon, zyon = on.sag_gradient(x, y)
    zoff, zxoff, zyoff = off.sag_gradient(x, y)
    sph = Sphere(curvature=1 / 50)
    zs, zxs, zys = sph.sag_gradient(x, y)
    assert np.array_equal(zon[inside], zoff[inside])
    np.testing.assert_allclose(zoff[~inside], zs[~inside], rtol=1e-15)
    np.testing.assert_allclose(zxoff[~inside], zxs[~inside], rtol=1e-15)
    np.testing.assert_allclose(zyoff[~inside], zys[~inside], rtol=1e-15)
    assert np.all(np.abs(zon[~inside] - zs[~inside]) > 1e-4)


def test_sum_shape_adds_parts():
    shape, _ = SHAPES["sum"]
    x, y = _disk_points(30.0)
    parts = [shape.base] + list(shape.parts)
    total = [sum(p.sag_gradient(x, y)[i] for p in parts) for i in range(3)]
    for got, exp in zip(shape.sag_gradient(x, y), total):
        np.testing.assert_allclose(got, exp, rtol=1e-14, atol=1e-16)
    assert shape.base_curvature == 1 / 90 and shape.base_conic == -1.0
    assert not shape.is_base_conic_exact
    assert SumShape(base=Sphere(curvature=0.01), parts=(Plane(),)).is_base_conic_exact
    assert SumShape(base=Sphere(curvature=0.01)).is_base_conic_exact


def test_base_conic_properties():
    assert Plane().base_curvature == 0.0 and Plane().is_base_conic_exact
    s = Sphere(curvature=0.02)
    assert (s.base_curvature, s.base_conic, s.is_base_conic_exact) == (0.02, 0.0, True)
    c = Conic(curvature=-0.01, conic=-1.0)
    assert (c.base_curvature, c.base_conic, c.is_base_conic_exact) == (-0.01, -1.0, True)
    assert EvenAsphere(curvature=0.01, coefficients=(0.0, 0.0)).is_base_conic_exact
    assert not EvenAsphere(curvature=0.01, coefficients=(0.0, 1e-9)).is_base_conic_exact
    assert not OddAsphere(curvature=0.01, coefficients=(1e-9,)).is_base_conic_exact
    xy = XYPolynomial(curvature=0.01, conic=-0.5, coefficients=(0.0,) * 10)
    assert xy.is_base_conic_exact and xy.base_conic == -0.5
    assert not XYPolynomial(curvature=0.01, coefficients=(0.0, 1e-3)).is_base_conic_exact
    zs = ZernikeSag(curvature=0.01, norm_radius=5.0, coefficients=(0.0,) * 4)
    assert zs.is_base_conic_exact
    assert not ZernikeSag(curvature=0.01, norm_radius=5.0, coefficients=(1e-6,)).is_base_conic_exact
    t = Toroidal(curvature=0.02, conic=-0.2)
    assert t.base_curvature == 0.02 and t.base_conic == -0.2 and not t.is_base_conic_exact


def test_nan_outside_conic_domain_without_warnings():
    x = np.array([0.0, 5.0, 9.99, 10.5, 30.0])
    y = np.zeros(5)
    shapes = [Sphere(curvature=0.1), Conic(curvature=-0.1, conic=0.0),
              EvenAsphere(curvature=0.1, coefficients=(1e-3,)),
              XYPolynomial(curvature=0.1, coefficients=(1e-3, 1e-3, 1e-3)),
              ZernikeSag(curvature=0.1, norm_radius=10.0, coefficients=(0, 1e-3)),
              SumShape(base=Sphere(curvature=0.1), parts=(XYPolynomial(curvature=0.0, coefficients=(1e-3,)),))]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(all="raise"):
            for s in shapes:
                z, zx, zy = s.sag_gradient(x, y)
                assert np.all(np.isfinite(z[:3])) and np.all(np.isfinite(zx[:3])), s.kind
                assert np.all(np.isnan(z[3:])) and np.all(np.isnan(zx[3:])) and np.all(np.isnan(zy[3:])), s.kind
                assert np.all(np.isnan(s.sag(x, y)[3:]))
            # oblate ellipsoid: domain r < 1/(c sqrt(1+k))
            s = Conic(curvature=0.1, conic=3.0)
            assert np.isnan(s.sag(5.5, 0.0)) and np.isfinite(s.sag(4.9, 0.0))
            # toroidal: y profile outside its domain, and rotation where (R - zy)^2 < x^2
            t = Toroidal(curvature=0.1, radius_of_rotation=20.0)
            z = t.sag(np.array([0.0, 0.0, 21.0]), np.array([5.0, 10.5, 0.0]))
            assert np.isfinite(z[0]) and np.isnan(z[1]) and np.isnan(z[2])
            # hyperboloid is defined everywhere
            assert np.all(np.isfinite(Conic(curvature=0.1, conic=-3.0).sag(x, y)))


# ----------------------------------------------------------------------------------------------
# serialization
# ----------------------------------------------------------------------------------------------

def _plain(obj):
    if isinstance(obj, dict):
        return all(type(k) is str and _plain(v) for k, v in obj.items())
    if isinstance(obj, list):
        return all(_plain(v) for v in obj)
    return type(obj) in (float, int, bool, str)


@pytest.mark.parametrize("name", sorted(SHAPES))
@pytest.mark.truth("round trip: shape -> dict -> shape")
def test_to_dict_round_trip(name):
    shape, _ = SHAPES[name]
    d = shape.to_dict()
    assert d["kind"] == shape.kind and _plain(d)
    back = shape_from_dict(d)
    assert back == shape and type(back) is type(shape) and hash(back) == hash(shape)
    # through YAML and JSON text: floats exact
    assert shape_from_dict(yaml.safe_load(yaml.safe_dump(d))) == shape
    assert shape_from_dict(json.loads(json.dumps(d))) == shape
    x, y = _disk_points(10.0, n=20)
    assert np.array_equal(back.sag(x, y), shape.sag(x, y))


@pytest.mark.truth("round trip: every shape kind through its dict")
def test_every_kind_is_registered_and_round_trips():
    assert set(SHAPE_KINDS) == {"plane", "sphere", "conic", "even_asphere", "odd_asphere",
                                "xy_polynomial", "zernike_sag", "toroidal", "sum", "paraxial", "grid_sag"}
    covered = {s.kind for s, _ in SHAPES.values()}
    assert covered == set(SHAPE_KINDS)
    for kind, cls in SHAPE_KINDS.items():
        assert issubclass(cls, Shape) and cls.kind == kind


def test_from_dict_defaults_and_coercion():
    s = shape_from_dict({"kind": "zernike_sag", "curvature": 0, "norm_radius": 12})
    assert s == ZernikeSag(curvature=0.0, norm_radius=12.0)
    assert s.ordering == "standard" and s.decenter == (0.0, 0.0) and s.extrapolate is True
    assert isinstance(s.curvature, float)
    # PyYAML reads 1e-3 (no dot) as a string: accepted as a number
    d = yaml.safe_load("kind: even_asphere\ncurvature: 1e-3\ncoefficients: [0, 2e-6]\n")
    assert isinstance(d["curvature"], str)
    assert shape_from_dict(d) == EvenAsphere(curvature=1e-3, coefficients=(0.0, 2e-6))
    assert shape_from_dict({"kind": "xy_polynomial", "curvature": 0.0}).norm_radius == 1.0
    assert shape_from_dict({"kind": "toroidal", "curvature": 0.01}).radius_of_rotation == 0.0
    assert shape_from_dict({"kind": "plane"}) == Plane()
    # constructors coerce lists to tuples (hashable)
    hash(XYPolynomial(curvature=0.0, coefficients=[1.0, 2.0]))


BAD = [
    ({"kind": "spherical", "curvature": 0.1}, "unknown shape kind"),
    ({"curvature": 0.1}, "no 'kind'"),
    ("sphere", "mapping"),
    ({"kind": "sphere"}, "missing required key 'curvature'"),
    ({"kind": "sphere", "curvature": 0.1, "conic": 0.0}, "unknown key"),
    ({"kind": "conic", "curvature": 0.1, "konic": -1}, "'konic'"),
    ({"kind": "conic", "curvature": float("nan")}, "finite"),
    ({"kind": "conic", "curvature": "inf"}, "finite"),
    ({"kind": "conic", "curvature": "abc"}, "number"),
    ({"kind": "conic", "curvature": True}, "number"),
    ({"kind": "conic", "curvature": [0.1]}, "number"),
    ({"kind": "even_asphere", "curvature": 0.1, "coefficients": 3.0}, "list"),
    ({"kind": "even_asphere", "curvature": 0.1, "coefficients": [1.0, float("inf")]}, "coefficients[1]"),
    ({"kind": "xy_polynomial", "curvature": 0.1, "norm_radius": 0.0}, "norm_radius"),
    ({"kind": "xy_polynomial", "curvature": 0.1, "norm_radius": -5}, "> 0"),
    ({"kind": "zernike_sag", "curvature": 0.1}, "norm_radius"),
    ({"kind": "zernike_sag", "curvature": 0.1, "norm_radius": 5, "ordering": "ansi"}, "ordering"),
    ({"kind": "zernike_sag", "curvature": 0.1, "norm_radius": 5, "decenter": [1, 2, 3]}, "decenter"),
    ({"kind": "zernike_sag", "curvature": 0.1, "norm_radius": 5, "extrapolate": "yes"}, "extrapolate"),
    ({"kind": "toroidal", "curvature": 0.1, "radius_of_rotation": None}, "radius_of_rotation"),
    ({"kind": "sum"}, "missing required key 'base'"),
    ({"kind": "sum", "base": {"kind": "sphere", "curvature": 0.1}, "parts": {"kind": "plane"}}, "list"),
    ({"kind": "sum", "base": {"kind": "sphere", "curvature": 0.1},
      "parts": [{"kind": "plane"}, {"kind": "xy_polynomial", "curvature": 0.0, "coefs": [1]}]},
     "parts[1]"),
    ({"kind": "sum", "base": {"kind": "cone"}}, "base"),
]


@pytest.mark.parametrize("bad,fragment", BAD)
def test_bad_dicts_raise_input_error_naming_where(bad, fragment):
    where = "system.yaml: surface 3"
    with pytest.raises(InputError) as ei:
        shape_from_dict(bad, where)
    msg = str(ei.value)
    assert msg.startswith(where), msg
    assert fragment in msg, msg


def test_bad_constructor_values():
    with pytest.raises(InputError):
        Sphere(curvature=float("nan"))
    with pytest.raises(InputError):
        ZernikeSag(curvature=0.0, norm_radius=-1.0)
    with pytest.raises(InputError):
        SumShape(base={"kind": "plane"})


