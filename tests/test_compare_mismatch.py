"""`surfvar compare` against the wrong system says so and exits non-zero (issue 24, item 11).

Truth: the OpticStudio exports in ../shared/lenses/batoid-zemax-exports were made from the LSST
g-band design (LSST_g_500.yaml: they agree with it to ~1e-6 mm and ~1e-6 waves,
tests/test_zemax_agreement.py). The r-band file has another filter and detector position, so the
same exports describe another system: its chief ray lands ~1 mm from OpticStudio's image point
and the wavefronts differ by more than a wave. The g-band file against the same exports must not
be flagged.
"""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

EXPORTS = Path(__file__).resolve().parents[2] / "shared" / "lenses" / "batoid-zemax-exports"
_spec = importlib.util.find_spec("batoid")
BATOID_DATA = Path(_spec.submodule_search_locations[0]) / "data" if _spec and _spec.submodule_search_locations else None

pytestmark = [
    pytest.mark.skipif(not EXPORTS.is_dir(), reason=f"OpticStudio exports not found at {EXPORTS}"),
    pytest.mark.skipif(BATOID_DATA is None or not BATOID_DATA.is_dir(),
                       reason="the batoid package (which ships the prescriptions as YAML) is not installed"),
]

WF = "LSST_wf_0.0_1.75.txt"
TRACE = "LSST_trace_0.txt"


def _load(name: str):
    from surfvar.importers.batoid_yaml import load_batoid

    return load_batoid(BATOID_DATA / "LSST" / name, obscurations="drop-unsupported").system


@pytest.mark.truth("OpticStudio export: LSST g-band Ray Trace Data and Wavefront Map against the r-band file")
def test_the_r_band_file_is_not_the_system_of_the_g_band_exports():
    from surfvar import compare

    res = compare.compare_files(_load("LSST_r.yaml"), [EXPORTS / WF, EXPORTS / TRACE], check_wavelength=False)
    wf, tr = res
    assert any(m.startswith("wavefront:") for m in wf.mismatch), wf.mismatch
    assert wf.pointwise_rms > 100 * compare.MISMATCH_WAVES_RMS          # more than a wave: not an inaccuracy
    chief = [m for m in tr.mismatch if m.startswith("image point:") and "(the chief ray)" in m]
    assert chief, tr.mismatch
    # the same exports against the file they were made from: nothing flagged
    ok = compare.compare_files(_load("LSST_g_500.yaml"), [EXPORTS / WF, EXPORTS / TRACE], check_wavelength=False)
    assert [r.mismatch for r in ok] == [[], []]
    assert ok[0].pointwise_rms < 1e-3 * compare.MISMATCH_WAVES_RMS and ok[1].max_position_error < 1e-4


@pytest.mark.truth("OpticStudio export: the LSST wavefront map's stated wavelength (0.5 µm) and field (1.75°)")
def test_wavelength_and_field_outside_the_system_are_flagged():
    from surfvar import compare
    from surfvar.model import Field, Wavelength

    g = _load("LSST_g_500.yaml")
    other_wl = g.with_changes(wavelengths=(Wavelength(0.62),), primary=0)
    r = compare.compare_files(other_wl, [EXPORTS / WF])[0]
    assert any(m.startswith("wavelength: the export is at 0.5 µm") for m in r.mismatch), r.mismatch
    # the same file with its wavelength unchecked (batoid files state none): no wavelength line
    r = compare.compare_files(other_wl, [EXPORTS / WF], check_wavelength=False)[0]
    assert not any(m.startswith("wavelength") for m in r.mismatch)
    small_field = g.with_changes(fields=(Field(0.0, 0.0), Field(0.0, 0.5)))
    r = compare.compare_files(small_field, [EXPORTS / WF])[0]
    assert any(m.startswith("field: the export's field (0°, 1.75°)") for m in r.mismatch), r.mismatch


def test_cli_exits_3_with_one_line_per_reason():
    from typer.testing import CliRunner

    from surfvar.cli import app

    runner = CliRunner()
    res = runner.invoke(app, ["compare", str(BATOID_DATA / "LSST" / "LSST_r.yaml"), str(EXPORTS / WF),
                              str(EXPORTS / TRACE)])
    assert res.exit_code == 3, res.output
    lines = [ln for ln in res.output.splitlines() if ln.startswith("mismatch: ")]
    assert len(lines) >= 2 and any(WF in ln for ln in lines) and any(TRACE in ln for ln in lines)
    assert "describe another system" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["compare", str(BATOID_DATA / "LSST" / "LSST_r.yaml"), str(EXPORTS / WF), "--json"])
    assert res.exit_code == 3
    doc = json.loads(res.stdout)
    assert doc["mismatch"] is True and doc["results"][0]["mismatch"]
    ok = runner.invoke(app, ["compare", str(BATOID_DATA / "LSST" / "LSST_g_500.yaml"), str(EXPORTS / WF)])
    assert ok.exit_code == 0 and "mismatch" not in ok.output
