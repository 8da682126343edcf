"""Conformance of the importers and exporters over every file in ../shared/lenses.

Truth used
----------
* The expected outcome of every file is written down here (``EXPECTED``): "ok" (imports and
  traces its on-axis field to a finite PV/RMS) or a substring of the refusal message (the
  unsupported feature / missing glass). A file that starts to import, or stops importing, or is
  refused for another reason, fails. Non-prescription files (ray dumps, licences, the peers'
  table) must be refused as "format not recognised".
* Two independent programs, rayoptics 0.9.8 and optiland 0.6.3 (``PEER_FIGURES.md``): where both
  agree, surfvar's EFL and on-axis RMS/PV (65 x 65 square grid, OPD to the chief ray, piston
  removed from RMS) must agree within 1 %. Exceptions are explained and asserted both ways
  (surfvar differs from the peers for the stated reason, and agrees once that reason is removed).
* Focal lengths / F-numbers the files themselves state (vendor NAME lines, file names), to the
  stated precision; the stated text is checked to be in the file.
* Round trips ``.zmx -> model -> .zmx -> model`` and ``.seq -> model -> .seq -> model``: equal
  models and equal traces (image positions and OPD to 1e-12 mm).
* The CLI on bad input: one line on stderr, exit code 2, no traceback.
"""
from __future__ import annotations

import math
import re
import subprocess
import sys
import warnings
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from surfvar import glass, importing, wavefront
from surfvar.errors import InputError, SurfvarError, TraceError, UnsupportedFeatureError
from surfvar.importers import codev, zemax
from surfvar.importers.zemax import write_zmx

LENSES = Path(__file__).resolve().parents[2] / "shared" / "lenses"
SURFVAR = Path(sys.executable).with_name("surfvar")

OK = "ok"
#: an outcome "trace: MESSAGE": the file imports, and tracing its on-axis field fails with MESSAGE
TRACE = "trace: "
NOT_PRESCRIPTION = "format not recognised"

#: file -> (outcome without options, outcome with glass_fallback="model"); None = the same.
EXPECTED: dict[str, tuple[str, str | None]] = {
    "deeplens/ef35mm_f2.0.zmx": ("FLOA (float by stop size) needs the stop's semi-diameter", None),
    "deeplens/zemax_double_gaussian.zmx": (OK, None),
    "kbg0603-optical-design/ColorCorrected.zmx": (OK, None),
    "kbg0603-optical-design/ColorCorrected_LandScape_F5.zmx": (OK, None),
    "kbg0603-optical-design/CookeTriplet.zmx": (OK, None),
    "kbg0603-optical-design/DoubleGauss.zmx": (OK, None),
    "kbg0603-optical-design/LandScape_Lens_F5.zmx": (OK, None),
    "kbg0603-optical-design/LandScape_Lens_F5_drivatives.zmx": (OK, None),
    "kbg0603-optical-design/LandScape_Lens_F5_drivatives3_petzvel.zmx": (OK, None),
    "kbg0603-optical-design/MicroscopeObjective_tolerence_ready.zmx": (OK, None),
    "kbg0603-optical-design/RC_Lens.zmx": ("trace: chief ray lost for field(s) (0, 0) (clipped at surface 2)", None),
    "kbg0603-optical-design/Relay.zmx": (OK, None),
    "kbg0603-optical-design/Relay_exit_pupilMatched.zmx": (OK, None),
    "kbg0603-optical-design/Relay_exit_pupilMatched_real_Lens.zmx": (OK, None),
    "kbg0603-optical-design/Space_Application4.ZMX": (OK, None),
    "optiland/asphere.seq": (OK, None),
    "optiland/circular_aperture_example_with_aperture.zmx": (OK, None),
    "optiland/circular_aperture_example_without_aperture.zmx": (OK, None),
    "optiland/complicated_fold_mirrors_setup_v2.zmx": (OK, None),
    "optiland/cooke_triplet.seq": (OK, None),
    "optiland/curved_reflective_grating.zmx": ("TYPE DGRATING", None),
    "optiland/curved_transmission_grating.zmx": ("TYPE DGRATING", None),
    "optiland/flat_transmission_grating.zmx": ("TYPE DGRATING", None),
    "optiland/fno_fields.seq": (OK, None),
    "optiland/lens1.zmx": (OK, None),
    "optiland/lens2.zmx": (OK, None),
    "optiland/lens_floa.zmx": (OK, None),
    "optiland/lens_thorlabs_iso_8859_1.zmx": (OK, None),
    "optiland/mirror.seq": (OK, None),
    "optiland/one_mirror_up_45deg.zmx": (OK, None),
    "optiland/simple_fold_mirror_up.zmx": (OK, None),
    "optiland/telescope_objective.seq": (OK, None),
    "optiland/thorlabs_lj1598l1.zmx": (OK, None),
    "pyzdde/ConcentricSpheres.zmx": (OK, None),
    "pyzdde/Cooke_40_degree_field.zmx": (OK, None),
    "pyzdde/Double_Gauss_5_degree field.ZMX": (OK, None),
    "pyzdde/Doublet.ZMX": (OK, None),
    "pyzdde/Fiber_Coupling.ZMX": (OK, None),
    "pyzdde/LENS.ZMX": ("ENPD 0: the entrance pupil diameter must be > 0", None),
    "pyzdde/Tessar_lens_using_vignetting_factors.ZMX": (OK, None),
    "skzemax/e01_new_file_and_quickfocus.zmx": (OK, None),
    "skzemax/e02_SimpleRayTrace.zmx": ("MODE NSC", None),
    "skzemax/e03_open_file_and_optimize.zmx": (OK, None),
    "skzemax/e07_TiltDecenterAndMFOperand.zmx": (OK, None),
}

#: the files refused for a catalog glass before the supplementary glass table (SCHOTT's obsolete
#: and discontinued glasses, OpticStudio's SCHOTT.AGF of 2008) -> the glasses they use from it.
#: Each imports by default now, every such glass named in a note with its source.
LEGACY_GLASS_FILES = {
    "kbg0603-optical-design/LandScape_Lens_F5_drivatives3_petzvel.zmx": {"N-PSK58", "LASFN31"},
    "kbg0603-optical-design/RC_Lens.zmx": {"N-FK56"},
    "kbg0603-optical-design/Space_Application4.ZMX": {"K5", "LAK33", "BAK5", "LAFN21"},
    "optiland/complicated_fold_mirrors_setup_v2.zmx": {"BK7"},
    "pyzdde/Cooke_40_degree_field.zmx": {"SK16"},
    "pyzdde/Double_Gauss_5_degree field.ZMX": {"LAF2", "PSK3"},
    "pyzdde/Doublet.ZMX": {"BK7"},
    "pyzdde/Tessar_lens_using_vignetting_factors.ZMX": {"SK4", "BAF4", "KF9"},
    "skzemax/e07_TiltDecenterAndMFOperand.zmx": {"SK16"},
}

#: refusals that are UnsupportedFeatureError (a feature surfvar cannot trace); the others are InputError
UNSUPPORTED = ("TYPE DGRATING", "MODE NSC")

#: files that are not prescriptions (matched by glob on the path relative to LENSES)
NON_PRESCRIPTIONS = ("PEER_FIGURES.md", "*/LICENSE", "batoid-zemax-exports/*.txt")

GLASS_ONLY = [rel for rel, (a, _) in EXPECTED.items() if "not found" in a]


def lens(rel: str) -> Path:
    p = LENSES / rel
    if not p.exists():
        pytest.skip(f"shared lens file {rel} not available under {LENSES} (../shared/lenses missing?)")
    return p


def _load(rel: str, **opts):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", glass.GlassWarning)
        return importing.load(lens(rel), kind="system", **opts)


def _field(system) -> str:
    """The on-axis field, or the first field when (0, 0) is not one of the file's fields."""
    for f in system.fields:
        if f.x == 0.0 and f.y == 0.0:
            return "0,0"
    f = system.fields[0]
    return f"{f.x!r},{f.y!r}"


@lru_cache(maxsize=None)
def _traced(rel: str, pupil: str):
    s = _load(rel).system
    return s, wavefront.trace(s, fields=_field(s), pupil=pupil)


# ============================================================================================
# 1. every file: imported and traced, or refused with the reason
# ============================================================================================

def test_every_file_has_an_expected_outcome():
    if not LENSES.is_dir():
        pytest.skip(f"{LENSES} not available: the conformance test needs ../shared/lenses")
    files = {p.relative_to(LENSES).as_posix() for p in LENSES.rglob("*") if p.is_file()}
    other = {f for f in files if any(Path(f).match(g) for g in NON_PRESCRIPTIONS)}
    assert sorted(files - other - set(EXPECTED)) == [], "new files: add them to EXPECTED"
    assert sorted(set(EXPECTED) - files) == [], "files listed in EXPECTED are gone"
    assert len(EXPECTED) == 44 and len(other) == 28
    # no file is refused for a catalog glass (9 of the 39 .zmx files were before SCHOTT's obsolete
    # glasses were built in, 11 before SCHOTT's 2025 catalog and MISC N15); 38 of the 44 import
    # (29 before the obsolete glasses, 23 before the 2025 catalog), 37 of them trace on axis
    # (RC_Lens.zmx: the chief ray meets the central hole of its annular stop)
    assert len([f for f in EXPECTED if f.lower().endswith(".zmx")]) == 39 and GLASS_ONLY == []
    assert len([f for f, (a, _) in EXPECTED.items() if a == OK]) == 37
    assert [f for f, (a, _) in EXPECTED.items() if a.startswith(TRACE)] == ["kbg0603-optical-design/RC_Lens.zmx"]
    assert all(EXPECTED[f][0] == OK or EXPECTED[f][0].startswith(TRACE) for f in LEGACY_GLASS_FILES)


def _check_outcome(rel: str, expected: str, **opts):
    p = lens(rel)
    if expected.startswith(TRACE):
        # imports (nothing dropped), but the on-axis trace is refused with a one-line reason
        imp = _load(rel, **opts)
        s = imp.system
        with pytest.raises(TraceError) as ei:
            wavefront.trace(s, fields=_field(s), pupil="square:33")
        assert expected[len(TRACE):] in str(ei.value) and "\n" not in str(ei.value)
        return imp
    if expected == OK:
        imp = _load(rel, **opts)
        s = imp.system
        r = wavefront.trace(s, fields=_field(s), pupil="square:33")
        f = r.results[0]
        assert math.isfinite(f.pv) and math.isfinite(f.rms) and f.pv >= f.rms > 0.0
        assert f.valid.sum() > 0        # lens_floa.zmx loses 76 % of the rays (as both peers do)
        # nothing dropped silently: every keyword the reader skipped is a known one, with a reason
        unknown = [i for i in imp.ignored if "unknown" in i.reason or "unrecognised" in i.reason]
        assert unknown == []
        return imp
    with pytest.raises(SurfvarError) as ei:
        _load(rel, **opts)
    msg = str(ei.value)
    assert expected in msg
    assert "\n" not in msg and str(p) in msg                      # one line naming the file
    want = UnsupportedFeatureError if any(u in expected for u in UNSUPPORTED) else InputError
    assert isinstance(ei.value, want)
    return msg


@pytest.mark.parametrize("rel", sorted(EXPECTED))
def test_file_outcome(rel):
    _check_outcome(rel, EXPECTED[rel][0])


@pytest.mark.parametrize("rel", sorted(EXPECTED))
def test_file_outcome_with_glass_fallback(rel):
    default, with_fallback = EXPECTED[rel]
    out = _check_outcome(rel, with_fallback or default, glass_fallback="model")
    if rel in GLASS_ONLY:
        # still refused, for the glass: the message names both the glass and why the GLAS line
        # values cannot stand in for it
        assert default in out and "--glass-fallback model cannot replace it" in out


@pytest.mark.parametrize("rel", sorted(LEGACY_GLASS_FILES))
def test_files_with_legacy_glasses_import_with_a_note_naming_the_source(rel):
    """The files once refused for an obsolete SCHOTT glass import without options: each such glass is
    SCHOTT's (the file's GCAT), named once in the notes with its status and source, nothing is
    substituted, and --glass-substitute successor changes nothing (it is for what no source has)."""
    imp = _check_outcome(rel, EXPECTED[rel][0])
    used = {m.name: m for m in (x.medium for x in imp.system.surfaces) if m.kind == "formula"}
    assert LEGACY_GLASS_FILES[rel] <= set(used)
    for name in LEGACY_GLASS_FILES[rel]:
        assert used[name] == glass.catalog_entry(name, "SCHOTT").medium()
        notes = [n for n in imp.notes if f"glass '{name}': SCHOTT {name} (nd " in n]
        assert len(notes) == 1 and "is an obsolete SCHOTT glass" in notes[0]
        assert "SCHOTT.AGF of 2008-02-26" in notes[0]
    assert not any(n.startswith(("GLASS SUBSTITUTION", "GLASS FALLBACK")) for n in imp.notes)
    assert _load(rel, glass_substitute="successor").system == imp.system


def test_non_prescriptions_are_refused_as_unrecognised():
    if not LENSES.is_dir():
        pytest.skip(f"{LENSES} not available")
    files = [p for p in sorted(LENSES.rglob("*")) if p.is_file()
             and any(p.relative_to(LENSES).match(g) for g in NON_PRESCRIPTIONS)]
    assert len(files) == 28
    for p in files:
        with pytest.raises(InputError, match=NOT_PRESCRIPTION):
            importing.load(p, kind="system")


# ============================================================================================
# 2. the peers' figures
# ============================================================================================

_CELL = re.compile(r"(EFL|RMS|PV) (\S+?)(?:,|$)")


def _num(tok: str):
    return None if tok in ("–", "-") else float(tok)


@lru_cache(maxsize=None)
def peer_rows() -> dict:
    """PEER_FIGURES.md as {file: {"agree": str, "rayoptics"/"optiland": (status, {EFL, RMS, PV})}}."""
    p = lens("PEER_FIGURES.md")
    rows = {}
    for line in p.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 4 or not re.search(r"\.(zmx|seq)$", cells[0], re.I):
            continue
        row = {"agree": cells[3]}
        for prog, cell in zip(("rayoptics", "optiland"), cells[1:3]):
            status = cell.split(":")[0].strip()
            row[prog] = (status, {k: _num(v) for k, v in _CELL.findall(cell)})
        rows[cells[0]] = row
    return rows


#: the PEER_FIGURES.md rows whose peers agree, and what is compared:
#: "yes" rows -> EFL, RMS, PV; "EFL only" rows -> EFL. Each must be in the peers' table with
#: that verdict (checked), so this list cannot silently miss a row.
PEER_AGREE = {
    "kbg0603-optical-design/ColorCorrected.zmx": "yes",
    "kbg0603-optical-design/ColorCorrected_LandScape_F5.zmx": "yes",
    "kbg0603-optical-design/DoubleGauss.zmx": "yes",
    "kbg0603-optical-design/LandScape_Lens_F5.zmx": "yes",
    "kbg0603-optical-design/LandScape_Lens_F5_drivatives.zmx": "yes",
    "kbg0603-optical-design/Relay_exit_pupilMatched_real_Lens.zmx": "yes",
    "optiland/circular_aperture_example_with_aperture.zmx": "yes",
    "optiland/circular_aperture_example_without_aperture.zmx": "yes",
    "optiland/lens1.zmx": "yes",
    "optiland/lens2.zmx": "yes",
    "optiland/lens_thorlabs_iso_8859_1.zmx": "yes",
    "optiland/thorlabs_lj1598l1.zmx": "yes",
    "pyzdde/ConcentricSpheres.zmx": "yes",
    "skzemax/e01_new_file_and_quickfocus.zmx": "yes",
    "skzemax/e03_open_file_and_optimize.zmx": "yes",
    "deeplens/zemax_double_gaussian.zmx": "EFL only",
    "kbg0603-optical-design/Relay.zmx": "EFL only",
    "kbg0603-optical-design/Relay_exit_pupilMatched.zmx": "EFL only",
    "optiland/lens_floa.zmx": "EFL only",
}

#: rows where the peers do not agree, but only because one of them did not load the file or
#: misread it in a way PEER_FIGURES.md names (CODE V files without RDM read as curvatures,
#: no EFL for an afocal fold): compared with the program named, for the quantities named.
PEER_ONE = {
    "optiland/cooke_triplet.seq": ("optiland", ("EFL", "RMS", "PV")),     # rayoptics: RDM misread
    "optiland/mirror.seq": ("optiland", ("EFL", "RMS", "PV")),            # rayoptics: RDM misread
    "optiland/simple_fold_mirror_up.zmx": ("optiland", ("RMS", "PV")),    # rayoptics: not loaded
    "optiland/one_mirror_up_45deg.zmx": ("optiland", ("RMS", "PV")),      # both ok, no EFL (fold only)
    "optiland/telescope_objective.seq": ("optiland", ("EFL",)),           # rayoptics: not loaded
    # rayoptics approximated a glass; with GCAT MISC, CAF2 is the MISC catalog's Malitson CaF2
    # (RMS / PV: test_microscope_objective_caf2_explains_the_difference, without ray aiming)
    "kbg0603-optical-design/MicroscopeObjective_tolerence_ready.zmx": ("optiland", ("EFL",)),
}

#: where surfvar deliberately differs from agreeing peers, and why (each asserted below)
PEER_EXCEPTIONS = {
    "optiland/lens1.zmx": "its GLAS lines have solve type 1 (model glass: N-SK16 nd 1.62070 vd 60.28, N-SF2, "
                          "N-LAK9); both peers used the catalog glasses of those names. RMS differs by 2.1 %, "
                          "PV by 1.1 %; with the catalog glasses substituted surfvar reproduces the peers",
    "optiland/telescope_objective.seq": "CODE V aims real rays at the stop (ray_aiming=True); optiland fills the "
                                        "paraxial entrance pupil. RMS differs by 2.7 %; with ray_aiming=False "
                                        "surfvar reproduces optiland",
    "kbg0603-optical-design/DoubleGauss.zmx": "RAIM 0 1: OpticStudio aimed the rays (the file's automatic "
                                              "semi-diameters prove it, tests/test_zemax_raim.py); both peers fill "
                                              "the paraxial entrance pupil. RMS differs by 2.9 %, PV by 2.8 %; with "
                                              "ray_aiming=False surfvar reproduces the peers",
    "optiland/circular_aperture_example_with_aperture.zmx": "RAIM 0 1, as DoubleGauss.zmx: RMS differs by 2.0 %; "
                                                            "with ray_aiming=False surfvar reproduces the peers",
    "optiland/circular_aperture_example_without_aperture.zmx": "RAIM 0 1, as DoubleGauss.zmx: RMS differs by "
                                                               "2.0 %; with ray_aiming=False surfvar reproduces "
                                                               "the peers",
}

#: the exceptions that are ray aiming alone: asserted to agree with the peers once aiming is off
AIMING_EXCEPTIONS = ("kbg0603-optical-design/DoubleGauss.zmx", "optiland/circular_aperture_example_with_aperture.zmx",
                     "optiland/circular_aperture_example_without_aperture.zmx")


def test_peer_table_rows_are_all_covered():
    rows = peer_rows()
    assert len(rows) == 44
    agree = {f: r["agree"] for f, r in rows.items() if r["agree"] in ("yes", "EFL only")}
    assert agree == PEER_AGREE
    assert set(rows) == set(EXPECTED)


def _peer_values(rel: str, progs, quantities):
    row = peer_rows()[rel]
    out = []
    for prog in progs:
        status, vals = row[prog]
        out.append((prog, status, {q: vals.get(q) for q in quantities}))
    return out


def _compare(rel: str, system, result, progs, quantities, rtol=0.01):
    """surfvar vs the peers: (-1)^mirrors * EFL (the peers flip the EFL sign per mirror), RMS, PV."""
    n_mirrors = sum(1 for s in system.surfaces if s.mirror)
    mine = {"EFL": result.efl * (-1) ** n_mirrors, "RMS": result.results[0].rms, "PV": result.results[0].pv}
    bad = []
    for prog, status, vals in _peer_values(rel, progs, quantities):
        for q, v in vals.items():
            if v is None:
                continue
            if not abs(mine[q] - v) <= rtol * abs(v):
                bad.append(f"{q}: surfvar {mine[q]:.9g} vs {prog} {v:.9g} ({status})")
    return bad


def _ok_programs(rel: str):
    row = peer_rows()[rel]
    return [p for p in ("rayoptics", "optiland") if row[p][0] == "ok"]


@pytest.mark.parametrize("rel", sorted(PEER_AGREE))
@pytest.mark.truth("peer programs: rayoptics and optiland (PEER_FIGURES.md)")
def test_agrees_with_the_peers(rel):
    if rel in PEER_EXCEPTIONS and PEER_EXCEPTIONS[rel].startswith("refused"):
        assert EXPECTED[rel][0] != OK
        _check_outcome(rel, EXPECTED[rel][0])
        return
    s, r = _traced(rel, "square:65")
    quantities = ("EFL", "RMS", "PV") if PEER_AGREE[rel] == "yes" else ("EFL",)
    # compare with the programs that say "ok" (lens2: rayoptics says it approximated something);
    # the PARAXIAL files: both peers say they approximated the ideal lens and agree with each other
    progs = _ok_programs(rel) or [p for p in ("rayoptics", "optiland")
                                  if peer_rows()[rel][p][0].startswith("approximate")]
    assert progs
    bad = _compare(rel, s, r, progs, quantities)
    if rel in PEER_EXCEPTIONS:
        assert bad, f"{rel}: listed as an exception but agrees with the peers: {PEER_EXCEPTIONS[rel]}"
        assert all(b.startswith(("RMS", "PV")) for b in bad)
    else:
        assert bad == []


@pytest.mark.parametrize("rel", sorted(PEER_ONE))
@pytest.mark.truth("peer programs: optiland (PEER_FIGURES.md)")
def test_agrees_with_the_peer_that_read_the_file(rel):
    prog, quantities = PEER_ONE[rel]
    assert peer_rows()[rel][prog][0] == "ok"
    s, r = _traced(rel, "square:65")
    assert _compare(rel, s, r, [prog], quantities) == []


@pytest.mark.truth("peer programs: both peers' figures with catalog glasses")
def test_lens1_model_glasses_explain_the_difference():
    """lens1.zmx writes GLAS N-SK16 1 0 1.62070465 60.279...: solve type 1 is a model glass. With
    the catalog glasses of those names substituted, surfvar matches both peers."""
    rel = "optiland/lens1.zmx"
    s, r = _traced(rel, "square:65")
    media = [x.medium for x in s.surfaces if x.medium.kind != "air"]
    assert [(m.kind, m.name) for m in media] == [("model", "N-SK16"), ("model", "N-SF2"), ("model", "N-LAK9")]
    assert media[0].nd == pytest.approx(1.6207046508789062, abs=1e-15)
    cat = replace(s, surfaces=tuple(replace(x, medium=glass.lookup(x.medium.name)) if x.medium.kind == "model"
                                    else x for x in s.surfaces))
    rc = wavefront.trace(cat, fields="0,0", pupil="square:65")
    assert _compare(rel, cat, rc, ["rayoptics", "optiland"], ("EFL", "RMS", "PV"), rtol=1e-3) == []
    assert rc.efl == pytest.approx(24.9906705, abs=1e-6)          # the peers' EFL to all its digits
    assert r.efl == pytest.approx(24.999997, abs=1e-5)             # the file's own design EFL (25)


@pytest.mark.truth("peer programs: optiland's EFL/RMS/PV of the microscope objective, with the cause of the old gap")
def test_microscope_objective_caf2_explains_the_difference():
    """MicroscopeObjective_tolerence_ready.zmx (GCAT MISC SCHOTT) has two CaF2 elements. OpticStudio's
    MISC catalog CAF2 is Malitson's 1963 fit, which surfvar uses: traced as optiland traces (rays
    filling the paraxial entrance pupil, no ray aiming) EFL, RMS and PV agree with optiland's
    (3.673861 / 0.2944 / 1.165) to 1e-6, 1 % and 1 %. With Daimon & Masumura's fit (surfvar's
    CAF2 before, nd 2.8e-5 higher) the RMS was 0.2608, 11 % apart: the whole gap the conformance
    table showed. The RMS still differs by ~0.7 %: 292 of the 3209 square-grid rays are clipped
    by the file's semi-diameters, and each program weights that edge its own way."""
    rel = "kbg0603-optical-design/MicroscopeObjective_tolerence_ready.zmx"
    s = replace(_load(rel).system, ray_aiming=False)
    r = wavefront.trace(s, fields=_field(s), pupil="square:65")
    caf2 = [x.medium for x in s.surfaces if x.medium.name == "CAF2"]
    assert len(caf2) == 2 and all(m.catalog == "MISC" for m in caf2)
    assert glass.nd_vd(caf2[0])[0] == pytest.approx(1.433849, abs=1e-6)
    assert _compare(rel, s, r, ["optiland"], ("EFL",), rtol=1e-6) == []
    assert _compare(rel, s, r, ["optiland"], ("RMS", "PV"), rtol=0.01) == []
    assert r.results[0].n_invalid == 292
    daimon = glass.lookup("CAF2_DAIMON-20")
    old = replace(s, surfaces=tuple(replace(x, medium=daimon) if x.medium.name == "CAF2" else x for x in s.surfaces))
    ro = wavefront.trace(old, fields=_field(old), pupil="square:65")
    bad = _compare(rel, old, ro, ["optiland"], ("RMS",), rtol=0.10)
    assert bad and bad[0].startswith("RMS")
    assert ro.results[0].rms == pytest.approx(0.2608, abs=5e-4)          # the old table's figure


@pytest.mark.parametrize("rel", AIMING_EXCEPTIONS)
@pytest.mark.truth("peer programs: rayoptics and optiland without ray aiming")
def test_zemax_ray_aiming_explains_the_difference(rel):
    s, r = _traced(rel, "square:65")
    assert s.ray_aiming is True
    assert _compare(rel, s, r, _ok_programs(rel), ("RMS", "PV"))        # differs with aiming on
    s2 = replace(s, ray_aiming=False)
    r2 = wavefront.trace(s2, fields=_field(s2), pupil="square:65")
    assert _compare(rel, s2, r2, _ok_programs(rel), ("EFL", "RMS", "PV"), rtol=2e-3) == []


@pytest.mark.truth("closed form: ideal lenses image every field perfectly; EFL = PARM 1")
def test_paraxial_relays_are_perfect():
    """Relay.zmx (one ideal lens, f 45.918 mm, OBNA 0.1) and Relay_exit_pupilMatched.zmx (two, the
    first at the virtual object): every field images perfectly; EFL as both peers."""
    for rel, efl in (("kbg0603-optical-design/Relay.zmx", 45.9183673),
                     ("kbg0603-optical-design/Relay_exit_pupilMatched.zmx", -38.5530346)):
        s = _load(rel).system
        r = wavefront.trace(s, fields="system", pupil="square:33")
        assert r.efl == pytest.approx(efl, abs=1e-6)
        for f in r.results:
            assert f.valid.all() and f.rms < 1e-8 and f.pv < 1e-8


def test_telescope_objective_ray_aiming_explains_the_difference():
    rel = "optiland/telescope_objective.seq"
    s, r = _traced(rel, "square:65")
    assert s.ray_aiming is True
    assert _compare(rel, s, r, ["optiland"], ("RMS", "PV"))       # differs with real-ray aiming
    s2 = replace(s, ray_aiming=False)
    r2 = wavefront.trace(s2, fields="0,0", pupil="square:65")
    assert _compare(rel, s2, r2, ["optiland"], ("EFL", "RMS", "PV"), rtol=2e-3) == []


# ============================================================================================
# 3. focal lengths and F-numbers the files state
# ============================================================================================

#: (file, quantity, stated value, tolerance = half the last stated digit, text that states it)
STATED = [
    ("optiland/lens_thorlabs_iso_8859_1.zmx", "efl", 15.0, 0.5, "f=15 mm"),
    ("optiland/lens2.zmx", "efl", 22.50, 0.005, "DBDT 0 47728 2.250E+01"),   # vendor catalog record
    ("optiland/lens2.zmx", "fnum", 1.5, 0.05, "NAME 47728 Asphere F/1.5"),
    ("kbg0603-optical-design/LandScape_Lens_F5.zmx", "fnum", 5.0, 0.5, "NAME Template for f/5 landscape lens"),
    ("kbg0603-optical-design/LandScape_Lens_F5.zmx", "fnum", 5.0, 0.5, "file name: _F5"),
    ("kbg0603-optical-design/ColorCorrected_LandScape_F5.zmx", "fnum", 5.0, 0.5, "file name: _F5"),
    ("kbg0603-optical-design/LandScape_Lens_F5_drivatives.zmx", "fnum", 5.0, 0.5, "file name: _F5"),
    ("kbg0603-optical-design/MicroscopeObjective_tolerence_ready.zmx", "efl", 4.0, 0.5,
     "NAME 4MM APOCHROMATIC OBJECTIVE"),
]


@pytest.mark.parametrize("rel,quantity,value,tol,source", STATED)
@pytest.mark.truth("source file: focal length / F-number the file states")
def test_stated_focal_length(rel, quantity, value, tol, source):
    p = lens(rel)
    if source.startswith("file name: "):
        assert source[len("file name: "):] in p.name
    else:
        text, _ = importing.read_text(p)
        assert source in text
    s, r = _traced(rel, "square:33")
    got = r.efl if quantity == "efl" else r.f_number
    assert abs(got - value) <= tol, f"{rel}: {quantity} {got:.6g}, stated {value:g} ± {tol:g}"


# ============================================================================================
# 4. round trips: identical models and identical traces
# ============================================================================================

IMPORTED = sorted(rel for rel, (a, _) in EXPECTED.items() if a == OK)


def _trace_or_error(system, spec):
    try:
        return wavefront.trace(system, fields=spec, pupil="square:9")
    except SurfvarError as exc:           # e.g. the chief ray of a wide field clipped (vignetting)
        return str(exc)


def _same_trace(a, b):
    """Every field of ``a`` traced in ``a`` and ``b``: the same error, or image positions, chief
    image points and OPD (in mm) equal to 1e-12 mm."""
    traced = 0
    for f in a.fields:
        spec = f"{f.x!r},{f.y!r}"
        ta, tb = _trace_or_error(a, spec), _trace_or_error(b, spec)
        if isinstance(ta, str):
            assert tb == ta
            continue
        traced += 1
        pa, pb = ta.image_positions, tb.image_positions
        va, vb = np.isfinite(pa), np.isfinite(pb)
        assert pa.shape == pb.shape and np.array_equal(va, vb) and va.any()
        assert np.max(np.abs(pa[va] - pb[vb])) <= 1e-12
        wa, wb = ta.opd * ta.wavelength_um * 1e-3, tb.opd * tb.wavelength_um * 1e-3          # mm
        fa, fb = np.isfinite(wa), np.isfinite(wb)
        assert np.array_equal(fa, fb) and fa.any()
        assert np.max(np.abs(wa[fa] - wb[fb])) <= 1e-12
        assert np.max(np.abs(ta.results[0].chief_image - tb.results[0].chief_image)) <= 1e-12
    assert traced >= 1


@pytest.mark.parametrize("rel", [r for r in IMPORTED if r.lower().endswith(".zmx")])
@pytest.mark.truth("round trip: real files through the .zmx writer")
def test_zmx_round_trip_model_and_trace(rel, tmp_path):
    a = _load(rel).system
    out = tmp_path / "rt.zmx"
    write_zmx(a, out)
    b = zemax.load(out).system
    assert b == a
    _same_trace(a, b)
    write_zmx(b, tmp_path / "rt2.zmx")
    assert (tmp_path / "rt2.zmx").read_bytes() == out.read_bytes()


@pytest.mark.parametrize("rel", [r for r in IMPORTED if r.lower().endswith(".seq")])
@pytest.mark.truth("round trip: real files through the .seq writer")
def test_seq_round_trip_model_and_trace(rel, tmp_path):
    a = _load(rel).system
    out = tmp_path / "rt.seq"
    codev.save_seq(a, out)
    b = importing.load(out, kind="system").system            # by content, through the registry
    assert b == a
    _same_trace(a, b)
    assert codev.write_seq(b) == codev.write_seq(a)


# ============================================================================================
# 5. glass_fallback="model"
# ============================================================================================

DOUBLET = "pyzdde/Doublet.ZMX"


def _doublet_with_bk7_data(tmp_path, line="GLAS MYBK7 0 0 1.5168 64.17"):
    """Doublet.ZMX with its BK7 line replaced by ``line``: a glass no catalog has (MYBK7, an
    in-house name), with the values the fallback rule is to judge."""
    text, _ = importing.read_text(lens(DOUBLET))
    assert len(re.findall(r"GLAS BK7 0 0 0 0 [0 ]*\n", text)) == 1
    p = tmp_path / "doublet.zmx"
    p.write_text(re.sub(r"GLAS BK7 0 0 0 0 [0 ]*\n", line + "\n", text), encoding="utf-8")
    return p


@pytest.mark.truth("peer programs: optiland's figures with model glasses")
def test_fallback_reproduces_optiland_doublet(tmp_path):
    """Doublet.ZMX with its BK7 renamed MYBK7 (a glass no catalog has) and the catalog nd/vd of BK7
    (1.5168 / 64.17) written on its GLAS line: the model glass is refused by default (the message
    names the option), accepted with the option (loud note and warning), and the lens then
    matches optiland, which has BK7 in its catalog."""
    p = _doublet_with_bk7_data(tmp_path)
    with pytest.raises(InputError, match=r"Or pass --glass-fallback model .* nd 1\.5168 / vd 64\.17") as ei:
        zemax.load(p)
    assert "--glass-catalog FILE.agf" in str(ei.value)
    with pytest.warns(glass.GlassWarning, match="GLASS FALLBACK.*MYBK7"):
        imp = zemax.load(p, glass_fallback="model")
    assert imp.notes[0].startswith("GLASS FALLBACK: 1 catalog glass(es)") and "MYBK7" in imp.notes[0]
    assert "glass fallback: MYBK7 (nd 1.5168, vd 64.17, GLAS line 77) on surface(s) 1" in imp.notes
    s = imp.system
    assert s.surfaces[1].medium == glass.model_glass(1.5168, 64.17, "MYBK7")
    assert s.surfaces[2].medium.kind == "formula" and s.surfaces[2].medium.name == "F2"
    r = wavefront.trace(s, fields="0,0", pupil="square:65")
    row = peer_rows()[DOUBLET]
    assert row["optiland"][0] == "ok"
    assert _compare(DOUBLET, s, r, ["optiland"], ("EFL", "RMS", "PV"), rtol=5e-3) == []
    # the substituted model round-trips through .zmx as a model glass
    write_zmx(s, tmp_path / "rt.zmx")
    assert zemax.load(tmp_path / "rt.zmx").system == s


@pytest.mark.parametrize("line,reason", [
    ("GLAS MYBK7 0 0 1.5 40", "placeholder values"),
    ("GLAS MYBK7 0 0 1.5 4.0E+1 0 0 0", "placeholder values"),
    ("GLAS MYBK7 0 0 0 0 0 0", "nd 0 / vd 0 on its GLAS line are not glass data"),
    ("GLAS MYBK7 0 0 0.9 64", "are not glass data"),
    ("GLAS MYBK7 0 0 3.5 64", "are not glass data"),
    ("GLAS MYBK7 0 0 1.5168 0", "are not glass data"),
    ("GLAS MYBK7 0 0 1.5168 200", "are not glass data"),
    ("GLAS MYBK7 0 0 1.5168 nan", "gives no numeric nd/vd"),
    ("GLAS MYBK7 0 0", "gives no numeric nd/vd"),
    ("GLAS MYBK7", "gives no numeric nd/vd"),
    ("GLAS MYBK7 3 0 1.5168 64.17", "solve type 3 (substitute)"),
    ("GLAS MYBK7 0 0 1.62005 36.43", "written for F2 in this file"),
])
def test_fallback_rule_refuses_unusable_line_values(tmp_path, line, reason):
    p = _doublet_with_bk7_data(tmp_path, line)
    if "F2" in reason:       # give the F2 line the same pair, as the kbg files do
        text = p.read_text(encoding="utf-8").replace("GLAS F2 0 0 0 0", "GLAS F2 0 0 1.62005 36.43")
        p.write_text(text, encoding="utf-8")
    with pytest.raises(InputError) as ei:
        zemax.load(p, glass_fallback="model")
    msg = str(ei.value)
    assert "glass 'MYBK7' not found" in msg and "--glass-fallback model cannot replace it" in msg and reason in msg
    with pytest.raises(InputError) as e2:               # without the option: says it would not help
        zemax.load(p)
    assert "--glass-fallback model would not help" in str(e2.value) and reason in str(e2.value)


def test_fallback_does_not_touch_glasses_that_are_found(tmp_path):
    a = _load("optiland/lens2.zmx").system
    b = _load("optiland/lens2.zmx", glass_fallback="model").system
    assert a == b
    imp = _load("optiland/lens2.zmx", glass_fallback="model")
    assert not any("FALLBACK" in n.upper() for n in imp.notes)


def test_fallback_option_is_validated(tmp_path):
    p = _doublet_with_bk7_data(tmp_path)
    for bad in ("yes", "Model glass", 1):
        with pytest.raises(InputError, match="glass_fallback must be one of"):
            zemax.load(p, glass_fallback=bad)
        with pytest.raises(InputError, match="glass_fallback must be one of"):
            codev.load(lens("optiland/cooke_triplet.seq"), glass_fallback=bad)
    assert zemax.check_glass_fallback(None) == "none" and zemax.check_glass_fallback(" MODEL ") == "model"


def test_codev_fallback_accepted_but_has_nothing_to_substitute():
    text = "RDM Y\nEPD 10\nWL 550\nYAN 0\nSO 0 1e10\nS 50 5 NOSUCHGLASS_SCHOTT\nSTO\nS -50 45\nSI 0 0\n"
    with pytest.raises(InputError) as ei:
        codev.read_seq_text(text, "t.seq")
    assert "NOSUCHGLASS" in str(ei.value) and "glass_fallback" not in str(ei.value)
    with pytest.raises(InputError, match="CODE V sequence names catalog glasses without nd/vd"):
        codev.read_seq_text(text, "t.seq", glass_fallback="model")
    a = codev.read_seq_text(text.replace("NOSUCHGLASS_SCHOTT", "NBK7_SCHOTT"), "t.seq").system
    b = codev.read_seq_text(text.replace("NOSUCHGLASS_SCHOTT", "NBK7_SCHOTT"), "t.seq", glass_fallback="model").system
    assert a == b


# ============================================================================================
# 6. the CLI on bad input
# ============================================================================================

def _cli(*args, cwd=None):
    exe = [str(SURFVAR)] if SURFVAR.exists() else [sys.executable, "-m", "surfvar.cli"]
    return subprocess.run(exe + list(map(str, args)), capture_output=True, text=True, timeout=120, cwd=cwd)


def _assert_one_line_error(res, *words):
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    assert "Traceback" not in res.stderr and "Traceback" not in res.stdout
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: ")
    for w in words:
        assert w in lines[0]


def test_cli_bad_inputs_one_line_exit_2(tmp_path):
    src = lens("optiland/lens1.zmx")
    text, _ = importing.read_text(src)
    cut = text[:text.index("SURF 6")]                          # cut after SURF 5's DISZ line
    (tmp_path / "truncated.zmx").write_text(cut, encoding="utf-8")
    rng = np.random.default_rng(3)
    (tmp_path / "binary.zmx").write_bytes(bytes(rng.integers(0, 256, 4096, dtype=np.uint8)))
    (tmp_path / "adir.zmx").mkdir()
    grating = lens("optiland/curved_reflective_grating.zmx")
    cases = [
        ("truncated.zmx", ["truncated.zmx", "looks truncated after SURF 5"]),
        ("binary.zmx", ["binary.zmx", "format not recognised"]),
        ("missing.zmx", ["missing.zmx", "no such file"]),
        ("adir.zmx", ["adir.zmx", "is a directory"]),
        (str(grating), ["curved_reflective_grating.zmx:77", "TYPE DGRATING"]),
    ]
    exe = [str(SURFVAR)] if SURFVAR.exists() else [sys.executable, "-m", "surfvar.cli"]
    procs = [(subprocess.Popen(exe + ["import", name], cwd=tmp_path, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True), words) for name, words in cases]
    for proc, words in procs:
        out, err = proc.communicate(timeout=120)
        _assert_one_line_error(subprocess.CompletedProcess(proc.args, proc.returncode, out, err), *words)


def test_cli_glass_fallback(tmp_path):
    p = _doublet_with_bk7_data(tmp_path)
    res = _cli("import", p)
    _assert_one_line_error(res, "glass 'MYBK7' not found", "--glass-fallback model")
    res = _cli("import", p, "--glass-fallback", "model")
    assert res.returncode == 0, res.stderr
    assert "note: GLASS FALLBACK: 1 catalog glass(es)" in res.stdout and "Warning" not in res.stderr
    res = _cli("import", p, "--glass-fallback", "maybe")
    _assert_one_line_error(res, "--glass-fallback: expected none or model")


def test_concentric_spheres_efl_is_taken_about_the_decentred_beam():
    """ConcentricSpheres.zmx: EFL 166.32 vs the peers' 166.605397 (0.17 %, inside the tolerance).
    A coordinate break decentres the mirrors by -75 mm; surfvar measures the EFL about the chief
    ray of that decentred beam, the peers on the undecentred axis: without the decentre surfvar
    gives the peers' number to all its digits."""
    rel = "pyzdde/ConcentricSpheres.zmx"
    s, r = _traced(rel, "square:65")
    k = [i for i, x in enumerate(s.surfaces) if x.coordinate_break is not None]
    assert len(k) == 1 and s.surfaces[k[0]].coordinate_break.dx == -75.0
    assert r.efl == pytest.approx(166.321235, abs=1e-5)
    centred = s.with_surface(k[0], coordinate_break=replace(s.surfaces[k[0]].coordinate_break, dx=0.0))
    rc = wavefront.trace(centred, fields="0,0", pupil="square:9")
    assert rc.efl == pytest.approx(peer_rows()[rel]["optiland"][1]["EFL"], rel=1e-8)


def test_fallback_note_names_pickup_surfaces(tmp_path):
    text = """MODE SEQ
UNIT MM X W X CM MR CPMM
ENPD 10
FTYP 0 0 1 1 0 0 0
XFLN 0
YFLN 0
WAVM 1 0.5875618 1
PWAV 1
SURF 0
  DISZ INFINITY
SURF 1
  STOP
  CURV 0.02
  DISZ 4
  GLAS OLDGLASS 0 0 1.6 50 0 0 0 0 0 0
SURF 2
  CURV -0.02
  DISZ 2
SURF 3
  CURV 0.01
  DISZ 4
  GLAS OLDGLASS 2 1 1.6 50
SURF 4
  CURV -0.01
  DISZ 40
SURF 5
  DISZ 0
"""
    p = tmp_path / "pick.zmx"
    p.write_text(text, encoding="utf-8")
    with pytest.warns(glass.GlassWarning):
        imp = zemax.load(p, glass_fallback="model")
    assert "glass fallback: OLDGLASS (nd 1.6, vd 50, GLAS line 15) on surface(s) 1, 3" in imp.notes
    s = imp.system
    assert s.surfaces[1].medium == s.surfaces[3].medium == glass.model_glass(1.6, 50.0, "OLDGLASS")
    # the model glass is exact at d: nd at 587.5618 nm
    assert float(glass.index_of(s.surfaces[1].medium, np.array([0.5875618]))[0]) == pytest.approx(1.6, abs=1e-12)


@pytest.mark.slow
def test_conformance_doc_is_up_to_date():
    """docs/conformance.md is what tools/conformance_table.py writes for these files (~20 s)."""
    if not LENSES.is_dir():
        pytest.skip(f"{LENSES} not available")
    tool = Path(__file__).resolve().parents[1] / "tools" / "conformance_table.py"
    res = subprocess.run([sys.executable, str(tool), "--check", "--lenses", str(LENSES)], capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr
