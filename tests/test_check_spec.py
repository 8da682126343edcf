"""The specification sheet (``surfvar spec RUN_DIR``) and the CSV map reader's layouts.

Truths: the sheet's class statement and ISO 10110-5 callout follow from the run's own
``error_class`` and ``constant_tolerance_t0_um`` by their definitions (A = B = t₀ in nm, fringes =
λ/2 of sag at the test wavelength); the sign as material is checked against the geometry of the
two-mirror system (the light reaches M2 from M1: its direction along M2's local z from the two
surfaces' frames, no tracing); the CSV layouts read back the function they were written from.
"""
from __future__ import annotations

import re

import numpy as np
import pytest
import yaml


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    import surfvar

    out = tmp_path_factory.mktemp("spec") / "run"
    surfvar.analyze("two-mirror", surface=3, threshold=0.6, bands=["1:1.5"], fields="grid:3x3", pupil="polar:16x12",
                    terms=21, run_dir=out)
    return out


@pytest.mark.truth("law: ISO 10110-5 values from the run's t0 by definition (A + B = 2 t0, fringes = λ/2 of sag); "
                   "the light's side from the system's frames")
def test_spec_sheet(run):
    from surfvar.cli import main
    from surfvar.analysis.montecarlo.store import load_run

    with pytest.raises(SystemExit) as ex:
        main(["spec", str(run)])
    assert ex.value.code in (0, None)
    s = yaml.safe_load((run / "summary.yaml").read_text())
    t0_nm = s["bands"][0]["stats"]["constant_tolerance_t0_um"] * 1e3
    html = (run / "spec.html").read_text(encoding="utf-8")
    md = (run / "spec.md").read_text(encoding="utf-8")
    assert (run / "figures" / "spec_frame.png").stat().st_size > 20_000
    assert "@page { size: A4" in html and "data:image/png;base64," in html
    for text in (html, md):
        assert "SlopeRMS ≤ 1.5 µrad over the footprint, piston and tilt removed" in text
        assert f"3/ {t0_nm:.3g}({t0_nm:.3g}); λ = 632.8 nm" in text
        fr = t0_nm / (632.8 / 2)
        assert f"3/ {fr:.2g}({fr:.2g})" in text
        assert "two-mirror_s3_slope_1_1p5_upper.DAT" in text and "two-mirror_s3_slope_1_1p5_lower.int" in text
        assert "surfvar check" in text
    # the light reaches M2 (surface 3) from M1 (surface 2): along M2's local z it travels with the sign of
    # (M2 vertex - M1 vertex) . z_M2, so it arrives from the opposite side; the mirror's substrate is behind it
    _, system = load_run(run)
    f2, f3 = system.frames[2], system.frames[3]
    dz = float((f3.origin - f2.origin) @ f3.rotation[:, 2])
    side = "−z" if dz > 0 else "+z"
    material = "+z" if side == "−z" else "−z"
    assert f"light arrives from the local {side} side" in md
    assert f"away from the light, on the {material} side" in md
    more = "upper" if material == "−z" else "lower"
    assert f"the {more} map says how far the surface may rise (more material)" in md


@pytest.mark.truth("round trip: a function written in both CSV layouts reads back at its grid points")
def test_csv_layouts(tmp_path):
    from surfvar.errors import InputError
    from surfvar.shop.csvmap import read_csv_map

    f = lambda x, y: 1e-3 * (0.5 * x - 0.25 * y + 0.01 * x * y)     # noqa: E731  µm
    xs, ys = np.arange(-3, 3.5, 0.5), np.arange(-2, 2.5, 0.5)
    pts = [(x, y, f(x, y)) for y in ys for x in xs if not (x == 0 and y == 0)]      # one point missing
    rng = np.random.default_rng(1)
    rng.shuffle(pts)
    p = tmp_path / "pts.csv"
    p.write_text("# comment\nx_mm,y_mm,z_um,quality\n" + "\n".join(f"{x},{y},{z},1" for x, y, z in pts) + "\n")
    m = read_csv_map(p)
    assert m.meta["located"] and m.meta["unit"] == "um"
    np.testing.assert_allclose(m.x, xs)
    np.testing.assert_allclose(m.y, ys)
    X, Y = np.meshgrid(xs, ys)
    want = f(X, Y) * 1e-3
    want[(X == 0) & (Y == 0)] = np.nan
    np.testing.assert_allclose(m.z, want, atol=1e-15)
    # matrix: first row the top (+y), first value the left (-x)
    q = tmp_path / "mat.csv"
    rows = [",".join("" if (x == 0 and y == 0) else f"{float(f(x, y))!r}" for x in xs) for y in ys[::-1]]
    q.write_text("# units: um\n# pixel_mm: 0.5\n# centre_mm: 10, -4\n" + "\n".join(rows) + "\n")
    m2 = read_csv_map(q)
    np.testing.assert_allclose(m2.x, xs + 10)
    np.testing.assert_allclose(m2.y, ys - 4)
    np.testing.assert_allclose(m2.z, want, atol=1e-15)
    with pytest.raises(InputError, match=r"mat.csv: the file states heights in um, --units says nm"):
        read_csv_map(q, units="nm")
    q.write_text("0,1\n2\n")
    with pytest.raises(InputError, match=r"mat.csv:2: rows of different lengths"):
        read_csv_map(q, units="nm", pixel_mm=1.0)
    q.write_text("# units: nm\n0,1\n2,x\n")
    with pytest.raises(InputError, match=re.escape("mat.csv:3: 'x' is not a number")):
        read_csv_map(q, pixel_mm=1.0)
