"""The exit pupil of an astigmatic off-axis field against a closed form (issue 24, item 16b).

A stop 50 mm in front of a cylindrical mirror (power in y only: a toroidal surface with an
infinite radius of rotation, focal length f = 200 mm in y), the image plane at its y focus. Seen
from image space the stop has two images (paraxial optics, exact here to O((y/R)²) ≈ 1e-5):

* in x the mirror is flat: the exit pupil is the stop's mirror image, d = 50 mm behind the mirror,
  i.e. z₁ = d + L from the image plane (L = 200 mm);
* in y the mirror images the stop at d·f/(d − f) in front of it (unfolded: the chief ray leaves
  with slope t·(1 − d/f)), i.e. z₂ = L + d/(1 − d/f) from the image plane.

surfvar's exit pupil (DESIGN §2: where image-space chief rays of neighbouring fields cross) is the
point on the chief ray closest to both neighbours' chief rays, each crossing weighted by the square
of its angular spread: (1 − d/f)² in y against 1 in x. The reference radius must be that
combination of both directions — 256 mm here; the x crossing alone gives 250 mm (2.3 % off), the
y crossing alone 266.7 mm. The chief ray's image height is f·tan θ (the stop's position does not
enter it in y).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from surfvar.model import Field, OpticalSystem, Surface, SystemAperture, Wavelength
from surfvar.shapes import shape_from_dict

D, F_Y, L = 50.0, 200.0, 200.0          # stop → mirror, the mirror's focal length in y, mirror → image (mm)
THETA = 1.0                               # the off-axis field (degrees, in y)


def cylinder_mirror_system() -> OpticalSystem:
    mirror = Surface(shape=shape_from_dict({"kind": "toroidal", "curvature": -1.0 / (2 * F_Y),
                                            "radius_of_rotation": 0.0}),
                     thickness=-L, mirror=True, label="M")
    return OpticalSystem(surfaces=(Surface(thickness=math.inf), Surface(thickness=D, semi_diameter=5.0, label="STOP"),
                                   mirror, Surface(label="IMG")),
                         stop=1, aperture=SystemAperture("float"), fields=(Field(0.0, 0.0), Field(0.0, THETA)),
                         wavelengths=(Wavelength(0.5),), name="cylinder-mirror")


@pytest.mark.truth("closed form: paraxial stop images in x (plane mirror) and y (cylinder, d·f/(d − f)) of an "
                   "astigmatic off-axis field")
def test_astigmatic_exit_pupil_combines_both_directions():
    from surfvar.wavefront import exit_pupil

    ref = exit_pupil(cylinder_mirror_system(), [0.0, 0.0], [0.0, THETA])
    m = 1.0 - D / F_Y                             # the chief ray's angular magnification in y
    z1 = D + L                                    # the x image of the stop, from the image plane
    z2 = L + D / m                                # the y image of the stop
    w1, w2 = 1.0, m * m
    z_e = (w1 * z1 + w2 * z2) / (w1 + w2)         # 256 mm
    assert abs(z_e - z1) / z_e > 0.02             # the premise: ignoring y would be 2.3 % off
    for r, theta in zip(ref, (0.0, THETA)):
        t = math.tan(math.radians(theta))
        # the chief ray's image point: f tan θ in y (sign: the mirror turns the beam)
        assert abs(abs(r.centre[1]) - F_Y * t) <= 1e-4 * F_Y * max(t, 1e-3) + 1e-9
        assert abs(r.centre[0]) < 1e-12
        # the exit pupil point: z_e from the image plane, on the chief ray
        along = abs(r.exit_pupil[2] - r.centre[2])
        assert along == pytest.approx(z_e, rel=2e-4), (theta, along, z1, z2)
        cos_b = abs(r.direction[2])
        assert abs(r.radius) == pytest.approx(z_e / cos_b, rel=2e-4)
        np.testing.assert_allclose(r.exit_pupil, r.centre + r.radius * r.direction, atol=1e-9)


@pytest.mark.truth("closed form: the on-axis field of a rotationally symmetric stop image, d·f/(d − f) in both "
                   "directions")
def test_a_spherical_mirror_has_one_exit_pupil():
    """The same mirror made spherical (power in x too): both directions image the stop at
    d·f/(d − f), so any weighting gives the same point."""
    from dataclasses import replace

    from surfvar.wavefront import exit_pupil

    s = cylinder_mirror_system()
    sph = s.with_surface(2, replace(s.surfaces[2], shape=shape_from_dict({"kind": "sphere",
                                                                           "curvature": -1.0 / (2 * F_Y)})))
    z = L + D / (1.0 - D / F_Y)
    for r in exit_pupil(sph, [0.0, 0.0], [0.0, THETA]):
        assert abs(r.exit_pupil[2] - r.centre[2]) == pytest.approx(z, rel=2e-4)
