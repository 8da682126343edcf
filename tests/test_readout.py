"""What the report and the command line say, worded in one place (surfvar/analysis/readout.py).

Truths:

* the sign as material against Fermat's principle, which the engine applies independently (its
  Jacobian factor g = (n_in d_in − n_out d_out)·ẑ: a ray's optical path changes by δz·g): a
  mirror face recessed into its substrate lengthens the reflected path, and less of a glass
  (more air) in the beam shortens it. So "+ sag = less material" must go with g > 0 at a mirror
  and g < 0 at an air/glass surface — checked on both mirrors of two-mirror (light arriving from
  either side of the local frame) and on both faces of the Cooke triplet's first lens;
* Wilson's score interval written out, for the rates;
* identical maps found from the coefficients, and not found when one coefficient differs.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from surfvar.analysis import readout


@pytest.mark.truth("law: Fermat's principle — a mirror face recessed into its substrate lengthens the path, less "
                   "glass shortens it (the engine's Jacobian factor g)")
@pytest.mark.parametrize("sample, k", [("two-mirror", 2), ("two-mirror", 3), ("cooke-triplet", 1),
                                       ("cooke-triplet", 2)])
def test_the_sign_as_material_agrees_with_fermat(sample, k):
    import surfvar
    from surfvar.analysis.engine import prepare

    setup = prepare(surfvar.load(sample), k, "0,0", "polar:6x3")
    sense = readout.surface_sense(setup)
    g = setup.ev0.g
    assert np.all(np.sign(g) == np.sign(g[0]))           # one sense over the whole beam
    less = sense["positive_sag"].startswith("less")
    if sense["mirror"]:
        assert less == (g[0] > 0), (sense, g[0])
        assert sense["upper"] == ("material removed" if less else "material added")
    else:
        assert less == (g[0] < 0), (sense, g[0])
        glass = setup.system.surfaces[1].medium.name           # N-SK16: the first lens
        assert glass in sense["positive_sag"] and glass in (sense["medium_plus_z"], sense["medium_minus_z"])
    assert sense["lower"] != sense["upper"]
    assert "+ = " in sense["sentence"] and "− = " in sense["sentence"]


def test_the_two_mirrors_see_light_from_opposite_sides():
    """M1 receives the beam travelling along its local +z, M2 (after the reflection) along −z: the
    same + sag is less material on one and more on the other."""
    import surfvar
    from surfvar.analysis.engine import prepare

    s = surfvar.load("two-mirror")
    m1 = readout.surface_sense(prepare(s, 2, "0,0", "polar:6x3"))
    m2 = readout.surface_sense(prepare(s, 3, "0,0", "polar:6x3"))
    assert {m1["light_travels"], m2["light_travels"]} == {"+z", "-z"}
    assert m1["positive_sag"].split(" (")[0] != m2["positive_sag"].split(" (")[0]


@pytest.mark.truth("closed form: Wilson's score interval")
@pytest.mark.parametrize("k, n", [(0, 3), (3, 64), (197, 200), (200, 200)])
def test_rates_come_with_their_count_and_wilson_interval(k, n):
    z = 1.959963984540054
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    lo, hi = (0.0 if k == 0 else c - h), (1.0 if k == n else c + h)
    text = readout.rate_text(k, n)
    assert text == f"{100 * p:.1f} % ({k} of {n}; 95 % CI {100 * lo:.1f}–{100 * hi:.1f} %)"
    assert readout.rate_text(0, 0) == "– (0 of 0)"


def _band(lo, hi, up, low, **stats):
    return {"band": {"lo": lo, "hi": hi, "kind": "slope"}, "stats": stats,
            "error_surface": {"upper": {"coefficients": list(up)}, "lower": {"coefficients": list(low)}}}


def test_identical_maps_are_said_once():
    a = np.array([1e-4, -2e-5, 3e-6])
    bands = [_band(0, 0.5, a, -a, unbounded=True), _band(1, 1.5, a, -a), _band(6, 8, a * (1 + 1e-14), -a)]
    assert readout.identical_map_groups(bands) == [[1, 2]]
    (line,) = readout.map_group_sentences(bands)
    assert line.startswith("one map holds for every band from 1–1.5 µrad up (1–1.5 µrad, 6–8 µrad)")
    other = [_band(1, 1.5, a, -a), _band(2, 3, a * 1.001, -a), _band(6, 8, a, -a)]
    assert readout.identical_map_groups(other) == [[0, 2]]
    assert readout.map_group_sentences(other)[0].startswith("bands 1–1.5 µrad, 6–8 µrad share one map")
    assert readout.identical_map_groups([_band(1, 2, a, -a), _band(3, 4, a + 1e-9, -a)]) == []


def test_conditions_render_a_later_versions_own_entries():
    summary = {"inputs": {"threshold_waves": 0.6, "basis": "zernike", "terms": 70, "n_fields": 1, "fields": "0,0",
                          "rays_per_field": 97, "pupil": "polar:12x8", "wavelength_um": 1.0},
               "footprint": {"cx": 0.0, "cy": 1.0, "radius": 20.0}}
    bd = {"band": {"lo": 1.0, "hi": 1.5, "kind": "slope"},
          "stats": {"envelope": "guaranteed", "reference": "best-tilt", "alignment": "piston-tilt",
                    "margin_waves": 0.02, "threshold_prime_waves": 0.58,
                    "conditions": {"second_order_bound_waves": 0.013, "ray_set": ["a", "b"], "exact": True}},
          "error_class": {"cap": "slope", "cap_value": 1.5e-6, "terms": list(range(3, 70)), "band_kind": "slope"}}
    rows = dict(readout.conditions(summary, bd))
    assert "W = 0.6 λ on the best-tilt reference" in rows["claim"]
    assert "W′ = 0.58 λ" in rows["order"] and "margin of 0.02 λ" in rows["order"]
    assert "67 basis terms" in rows["class"] and "at most 1.5 µrad" in rows["class"]
    assert "radius 20 mm" in rows["basis"] and "1 field (0,0) × 97 rays" in rows["ray set"]
    assert rows["second_order_bound_waves"] == "0.013" and rows["exact"] == "yes" and rows["ray_set"] == "a, b"
