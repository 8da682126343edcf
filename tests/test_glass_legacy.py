"""Legacy, discontinued and moulding glasses that real lens files name (the supplementary table,
surfvar/glass_data_supplement.py): resolved by default, in the catalogs a file lists, with a note
naming the source.

Truth used
----------
* The makers' printed catalog nd (5 decimals), typed here: the coefficients come from the table's
  sources (OpticStudio's SCHOTT.AGF of 2008; the makers' spreadsheets), the check values from the
  printed catalogs, so a wrong or mis-copied coefficient set fails.

  - SCHOTT, "Optical Glass" catalogs and glass data sheets of the glasses' time (obsolete lead
    and arsenic glasses, discontinued N-glasses): BK7 1.51680, SK16 1.62041, SK4 1.61272,
    KF9 1.52341, BAF4 1.60562, LAF2 1.74400, PSK3 1.55232, BAK5 1.55671, K5 1.52249,
    LAK33 1.75398, LAFN21 1.78831, LASFN31 1.88067, BAK1 1.57250, BAK4 1.56883, SF8 1.68893,
    SSKN5 1.65844, LAKN22 1.65113, ZKN7 1.50847, N-FK56 1.43425, N-PSK58 1.56907.
  - Moulding glasses: SCHOTT P-SK57 1.58700 and P-LASF47 1.80610 (SCHOTT data sheets), OHARA
    L-BAL42 1.58313 and L-BSL7 1.51633 (OHARA catalog), HOYA M-BACD5N 1.58913 (HOYA catalog).
  - SCHOTT's B 270 data sheet (August 1993; the refractiveindex.info page specs/schott/misc/B270.yml
    holds its table, 4 decimals): nd 1.5230, ne 1.5251, nF 1.5292, nC 1.5203, ng 1.5341.
* The peers' figures (PEER_FIGURES.md): optiland's figures for files that import only now.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from surfvar import glass, glass_data_supplement, wavefront
from surfvar.errors import InputError
from surfvar.importers import codev, zemax

LENSES = Path(__file__).resolve().parents[2] / "shared" / "lenses"
LD, LE, LF, LC, LG = 0.5875618, 0.546074, 0.4861327, 0.6562725, 0.4358343


def lens(rel: str) -> Path:
    p = LENSES / rel
    if not p.exists():
        pytest.skip(f"shared lens file {rel} not available under {LENSES}")
    return p


def _quiet_lookup(name, catalogs, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", glass.GlassWarning)
        return glass.lookup(name, catalogs, database=False, **kw)


#: (glass, catalog, nd as printed in the maker's catalog)
PRINTED_ND = [
    ("BK7", "SCHOTT", 1.51680), ("SK16", "SCHOTT", 1.62041), ("SK4", "SCHOTT", 1.61272),
    ("KF9", "SCHOTT", 1.52341), ("BAF4", "SCHOTT", 1.60562), ("LAF2", "SCHOTT", 1.74400),
    ("PSK3", "SCHOTT", 1.55232), ("BAK5", "SCHOTT", 1.55671), ("K5", "SCHOTT", 1.52249),
    ("LAK33", "SCHOTT", 1.75398), ("LAFN21", "SCHOTT", 1.78831), ("LASFN31", "SCHOTT", 1.88067),
    ("BAK1", "SCHOTT", 1.57250), ("BAK4", "SCHOTT", 1.56883), ("SF8", "SCHOTT", 1.68893),
    ("SSKN5", "SCHOTT", 1.65844), ("LAKN22", "SCHOTT", 1.65113), ("ZKN7", "SCHOTT", 1.50847),
    ("N-FK56", "SCHOTT", 1.43425), ("N-PSK58", "SCHOTT", 1.56907),
    ("P-SK57", "SCHOTT", 1.58700), ("P-LASF47", "SCHOTT", 1.80610),
    ("L-BAL42", "OHARA", 1.58313), ("L-BSL7", "OHARA", 1.51633), ("M-BACD5N", "HOYA", 1.58913),
]


@pytest.mark.parametrize("name,catalog,nd", PRINTED_ND)
@pytest.mark.truth("published data: the makers' printed catalog nd")
def test_legacy_and_moulding_glasses_reproduce_the_printed_nd(name, catalog, nd):
    m = _quiet_lookup(name, [catalog], strict=True)
    assert (m.name, m.catalog) == (name, catalog)
    assert glass.index_of(m, LD) == pytest.approx(nd, abs=1e-5)


@pytest.mark.truth("published data: SCHOTT B 270 data sheet, August 1993")
def test_b270_against_its_data_sheet():
    """B270 is OpticStudio's (the file's designers traced with it): its formula lies 8e-5 above
    SCHOTT's 1993 data sheet at d and within 1.1e-4 at every tabulated line (the sheet gives 4
    decimals, so this is no 1e-5 check); the note of the table records the difference."""
    m = _quiet_lookup("B270", ["SCHOTT"], strict=True)
    sheet = {LD: 1.5230, LE: 1.5251, LF: 1.5292, LC: 1.5203, LG: 1.5341}
    d = {wl: glass.index_of(m, wl) - n for wl, n in sheet.items()}
    assert d[LD] == pytest.approx(8.0e-5, abs=1e-5)
    assert all(0.0 < v <= 1.1e-4 for v in d.values()), d
    e = glass.catalog_entry("B270", "SCHOTT")
    assert "B 270 datasheet, August 1993" in e.note and "1.1e-04" in e.note


def test_the_supplement_names_its_sources_and_repeats_no_main_glass():
    rows = glass_data_supplement.GLASSES
    assert len(rows) == 342
    agf = [r for r in rows if r[10]]
    assert len(agf) == 206 and all(r[1] == "SCHOTT" and r[9].startswith("SCHOTT.AGF (") for r in agf)
    assert sum("status obsolete" in r[9] for r in agf) == 202
    moulding = [r for r in rows if not r[10]]
    assert {r[1] for r in moulding} == {"OHARA", "HOYA", "CDGM", "SUMITA", "HIKARI"}
    assert all("precision-moulding glass" in r[9] for r in moulding)
    from surfvar import glass_data

    main = {(r[1], glass._key(r[0])) for r in glass_data.GLASSES}
    assert not [r[0] for r in rows if (r[1], glass._key(r[0])) in main]
    # rows of the sources that failed the self-check are listed, not dropped silently
    assert len(glass_data_supplement.NOT_BUILT_IN) == 8
    assert all(len(r) == 3 and r[2] for r in glass_data_supplement.NOT_BUILT_IN)


def test_obsolete_glass_is_announced_with_its_source():
    with pytest.warns(glass.GlassWarning) as rec:
        m = glass.lookup("BK7", ["SCHOTT"], strict=True, database=False)
    msg = str(rec[0].message)
    assert msg == ("glass 'BK7': SCHOTT BK7 (nd 1.51680 vd 64.17) is an obsolete SCHOTT glass (not in SCHOTT's "
                   "current catalog); data: SCHOTT's coefficients in OpticStudio's SCHOTT.AGF of 2008-02-26; "
                   "SCHOTT's lead-free successor N-BK7 is another glass")
    assert m.catalog == "SCHOTT"
    # a current glass and a moulding glass of a maker's spreadsheet: no note
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        glass.lookup("N-BK7", ["SCHOTT"], strict=True, database=False)
        glass.lookup("L-BAL42", ["OHARA"], strict=True, database=False)


def test_a_legacy_schott_glass_is_a_schott_glass():
    """GCAT semantics: SCHOTT's obsolete glasses are in catalog SCHOTT only."""
    with pytest.raises(InputError) as ei:
        glass.lookup("N-FK56", ["HOYA", "OHARA"], strict=True, database=False)
    msg = str(ei.value)
    assert "glass 'N-FK56' not found (requested catalogs: HOYA, OHARA)" in msg and "built-in SCHOTT catalog" in msg
    # CODE V: NAME_SCHOTT
    assert _quiet_lookup("LAK33_SCHOTT", []).name == "LAK33"
    # a file listing no catalog: SCHOTT first
    assert _quiet_lookup("LAF2", []).catalog == "SCHOTT"
    assert _quiet_lookup("LAF2", ["HOYA"], strict=True).catalog == "HOYA"


def test_rc_lens_imports_with_the_legacy_glasses():
    """RC_Lens.zmx (GCAT SCHOTT; K10, N-FK56) was refused for N-FK56; it now imports, with one
    note for N-FK56 naming the source, and no substitution."""
    imp = zemax.load(lens("kbg0603-optical-design/RC_Lens.zmx"))
    names = [s.medium.name for s in imp.system.surfaces if s.medium.kind == "formula"]
    assert "N-FK56" in names and "K10" in names
    notes = [n for n in imp.notes if "N-FK56" in n]
    assert len(notes) == 1 and "obsolete SCHOTT glass" in notes[0] and "SCHOTT.AGF of 2008-02-26" in notes[0]
    assert not any("SUBSTITUTION" in n or "FALLBACK" in n for n in imp.notes)


@pytest.mark.truth("peer programs: optiland's figures (PEER_FIGURES.md), whose SK16 is SCHOTT's")
def test_cooke_40_with_schott_sk16_is_near_optiland():
    """Cooke_40_degree_field.zmx (SK16, F2; GCAT SCHOTT): optiland gives EFL 50.0004119, RMS 0.1841,
    PV 0.6464 on axis (65 x 65). With SCHOTT's obsolete SK16 surfvar gives EFL 8e-6 (relative),
    RMS 0.6 % and PV 0.5 % lower: optiland's only SK16 is HIKARI's (the refractiveindex.info page
    glass/hikari/SK16.yml it ships), the same nd to 1e-6 but another glass."""
    imp = zemax.load(lens("pyzdde/Cooke_40_degree_field.zmx"))
    assert {s.medium.name for s in imp.system.surfaces if s.medium.kind == "formula"} == {"SK16", "F2"}
    r = wavefront.trace(imp.system, fields="0,0", pupil="square:65")
    assert r.efl == pytest.approx(50.0004119, rel=1e-5)
    assert r.results[0].rms == pytest.approx(0.1841, rel=0.01)
    assert r.results[0].pv == pytest.approx(0.6464, rel=0.01)


def test_codev_sequence_with_a_legacy_glass():
    text = "RDM Y\nEPD 10\nWL 587.56\nYAN 0\nSO 0 1e10\nS 50 5 SK16_SCHOTT\nSTO\nS -50 45\nSI 0 0\n"
    imp = codev.read_seq_text(text, "t.seq")
    assert imp.system.surfaces[1].medium == glass.catalog_entry("SK16", "SCHOTT").medium()
    assert any("glass 'SK16_SCHOTT': SCHOTT SK16" in n and "obsolete SCHOTT glass" in n for n in imp.notes)


@pytest.mark.skipif(glass.database_info() is None,
                    reason="optional extra surfvar[glass] (refractiveindex) not installed")
def test_supplement_glasses_also_in_the_database_agree_with_it():
    """Where the refractiveindex.info database (CC0) has a SCHOTT page of the same name, it gives
    the same indices as the supplement's OpticStudio data (B270 excepted: the database holds the
    1993 data sheet's table, 1.1e-4 below)."""
    wl = np.array([LG, LF, LE, LD, LC])
    n = 0
    for row in glass_data_supplement.GLASSES:
        if not row[10] or "refractiveindex.info" not in row[9] or row[0] == "B270":
            continue
        m, _ = glass.database_lookup(row[0], ["SCHOTT"])
        b = glass.catalog_entry(row[0], "SCHOTT").medium()
        assert np.max(np.abs(glass.index_of(m, wl) - glass.index_of(b, wl))) <= 1e-12, row[0]
        n += 1
    assert n == 13
