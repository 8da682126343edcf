"""Glass sources beyond the original built-in table: the newer SCHOTT catalog, MISC N15, the
optional refractiveindex.info database, successor substitution of obsolete SCHOTT glasses, and
the Zemax GCAT precedence.

Truth used
----------
* The makers' published nd / vd and tabulated indices, typed here from SCHOTT's optical glass
  overview (2025-11-13): N-LASF55 nd 1.95380 vd 30.56, nF 1.97594, nC 1.94473, ng 1.99454; SF3
  nd 1.74000, nF 1.75866, nC 1.73242; RealView 1.9 lightweight nd 1.922002 vd 21.44.
* The six-digit glass codes of SCHOTT's obsolete glasses (BK7 517642, SK16 620603, SK4 613586,
  K5 522595, PSK3 552635): the successor table's old nd/vd must round to them.
* Robb & Mercado, Appl. Opt. 22, 1198 (1983), Table V (the 1980 SCHOTT catalog, stated max error
  6e-5): the nd of every obsolete glass of the successor table that is now built in with SCHOTT's
  data must agree with it.
* A second implementation of the same vendor data: the refractiveindex.info pages carry the
  vendors' coefficients in another formula layout (formula 2 / 3 instead of Sellmeier / Schott /
  9-term series); evaluated by surfvar's ``rii`` formulas they must give the built-in indices.
* Closed forms for hand-written database pages (formula 2, 3, 5, tables).
* The peers' figures (PEER_FIGURES.md, optiland, whose BK7 is SCHOTT's current data) for
  Doublet.ZMX with SCHOTT's BK7 (whose published Sellmeier coefficients are N-BK7's).
"""
from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from surfvar import glass, glass_data, wavefront
from surfvar.errors import InputError
from surfvar.importers import codev, zemax

LENSES = Path(__file__).resolve().parents[2] / "shared" / "lenses"
LD, LF, LC, LG = 0.5875618, 0.4861327, 0.6562725, 0.4358343
HAVE_DB = glass.database_info() is not None


def lens(rel: str) -> Path:
    p = LENSES / rel
    if not p.exists():
        pytest.skip(f"shared lens file {rel} not available under {LENSES}")
    return p


# --------------------------------------------------------------------------------------------
# the newer SCHOTT catalog and MISC N15
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("token,nd,vd,lines", [
    ("N-LASF55", 1.95380, 30.56, {LF: 1.97594, LC: 1.94473, LG: 1.99454}),
    ("SF3", 1.74000, None, {LF: 1.75866, LC: 1.73242}),
    ("REALVIEW_1.9_LIGHTWEIGHT", 1.922002, 21.44, {}),       # the spelling of the Zemax files
    ("RealView 1.9 lightweight", 1.922002, 21.44, {}),
])
def test_newer_schott_glasses_reproduce_the_makers_values(token, nd, vd, lines):
    m = glass.lookup(token, ["SCHOTT"], strict=True, database=False)
    assert m.catalog == "SCHOTT"
    got_nd, got_vd = glass.nd_vd(m)
    assert got_nd == pytest.approx(nd, abs=1e-5)
    if vd is not None:
        assert got_vd == pytest.approx(vd, abs=0.01)
    for wl, n in lines.items():
        assert glass.index_of(m, wl) == pytest.approx(n, abs=1e-5)


def test_the_older_schott_glasses_are_unchanged():
    """The 2025 workbook holds the 2018 table's SCHOTT glasses with identical coefficients: the
    regenerated table must not change any glass the lens files already used."""
    n_bk7 = glass.catalog_entry("N-BK7")
    assert n_bk7.coefficients == (1.03961212, 0.00600069867, 0.231792344, 0.0200179144, 1.01046945, 103.560653)
    assert glass.catalog_entry("SF1").coefficients[0] == 1.55912923
    assert glass_data.SOURCE.startswith("opticalglass 1.1.1 spreadsheets + schott-optical-glass-overview")


def test_misc_n15_is_dispersion_free():
    m = glass.lookup("N15", ["SCHOTT", "MISC"], strict=True, database=False)
    assert m.catalog == "MISC"
    n = glass.index_of(m, np.array([0.35, LF, LD, LC, 1.55, 10.0]))
    assert np.array_equal(n, np.full(6, 1.5))
    assert glass.nd_vd(m) == (1.5, 0.0)


def test_fiber_coupling_imports_with_n15():
    imp = zemax.load(lens("pyzdde/Fiber_Coupling.ZMX"))
    media = {s.medium.name for s in imp.system.surfaces if s.medium.kind != "air"}
    assert media == {"N15"}


# --------------------------------------------------------------------------------------------
# successor table
# --------------------------------------------------------------------------------------------

def test_successor_table_rows_are_consistent():
    rows = glass_data.SUCCESSORS
    assert len(rows) >= 40
    unused = 0
    for old, new, nd0, vd0, nd1, vd1 in rows:
        e = glass.catalog_entry(new, "SCHOTT")
        assert (e.nd, e.vd) == (nd1, vd1)
        assert abs(nd1 - nd0) <= 5e-4 and abs(vd1 - vd0) <= 0.008 * vd0
        assert new == "N-" + old or new.startswith("N-") and len(new) <= len(old) + 3
        # a glass built in with SCHOTT's own data is never replaced by its successor
        built_in = old in glass.builtin_names()
        assert (glass.successor(old) is None) == built_in
        unused += built_in
    assert unused == 45 and len(rows) - unused == 7


@pytest.mark.truth("published data: Robb & Mercado 1983 Table V (1980 SCHOTT catalog)")
def test_obsolete_glasses_now_built_in_agree_with_the_1980_catalog():
    """The successor table holds, for 52 obsolete SCHOTT glasses, nd and vd of the 1980 catalog as
    Robb & Mercado fitted them (stated max error 0.6-6e-5 in n). 45 of them are now built in with
    the data of OpticStudio's SCHOTT.AGF: their formula nd must agree with the 1980 nd."""
    n = 0
    for old, _new, nd0, _vd0, _nd1, _vd1 in glass_data.SUCCESSORS:
        if old not in glass.builtin_names():
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", glass.GlassWarning)
            m = glass.lookup(old, ["SCHOTT"], strict=True, database=False)
        assert glass.nd_vd(m)[0] == pytest.approx(nd0, abs=6e-5), old
        n += 1
    assert n == 45


@pytest.mark.parametrize("old,code,new", [
    ("BK7", "517642", "N-BK7"), ("SK16", "620603", "N-SK16"), ("SK4", "613586", "N-SK4"),
    ("K5", "522595", "N-K5"), ("PSK3", "552635", "N-PSK3"),
])
def test_successor_old_values_match_the_glass_codes(old, code, new):
    row = [r for r in glass_data.SUCCESSORS if r[0] == old]
    assert len(row) == 1 and row[0][1] == new
    nd0, vd0 = row[0][2], row[0][3]
    assert f"{round((nd0 - 1) * 1000):03d}" == code[:3]
    assert abs(vd0 - int(code[3:]) / 10) <= 0.2                 # a Buchdahl fit: vd to ~0.1
    # built in now with SCHOTT's own data: the catalog nd/vd have the code exactly
    e = glass.catalog_entry(old, "SCHOTT")
    assert glass.glass_code(e.nd, e.vd) == code
    assert glass.successor(old) is None and glass.successor(old + "_SCHOTT") is None


def test_successor_of_a_glass_no_source_has():
    s = glass.successor("LASF9")
    assert s is not None and s.successor == "N-LASF9" and "LASF9" not in glass.builtin_names()
    assert glass.successor("LASF9_SCHOTT") == s                  # CODE V spelling
    assert glass.successor("N-LASF9") is None


def test_no_successor_outside_the_tolerance():
    assert glass.successor("LASF31") is None        # N-LASF31A differs by 2.3e-3 in nd
    assert glass.successor("LAFN21") is None        # not in the 1980 catalog data
    assert glass.successor("BAK5") is None          # no successor


# --------------------------------------------------------------------------------------------
# Zemax: GCAT precedence and substitution reporting
# --------------------------------------------------------------------------------------------

ZMX = """MODE SEQ
UNIT MM X W X CM MR CPMM
ENPD 10
GCAT {gcat}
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
  GLAS {g1} 0 0 0 0 0 0
SURF 2
  CURV -0.02
  DISZ 2
SURF 3
  CURV 0.01
  DISZ 4
  GLAS {g2} 0 0 0 0 0 0
SURF 4
  CURV -0.01
  DISZ 40
SURF 5
  DISZ 0
"""


def _zmx(tmp_path, gcat="SCHOTT", g1="N-BK7", g2="F2"):
    p = tmp_path / "t.zmx"
    p.write_text(ZMX.format(gcat=gcat, g1=g1, g2=g2), encoding="utf-8")
    return p


def test_gcat_is_searched_strictly_in_order(tmp_path):
    """A glass outside the file's GCAT catalogs is not taken silently: HOYA's TAF1 in a SCHOTT file
    is refused (named in the message as another maker's glass), taken from HOYA when the file
    lists HOYA, and with other-catalog only on request, reported. LAF2 is in both SCHOTT (an
    obsolete glass) and HOYA: each file gets the maker it lists."""
    with pytest.raises(InputError) as ei:
        zemax.load(_zmx(tmp_path, g1="TAF1"))
    msg = str(ei.value)
    assert "glass 'TAF1' not found (requested catalogs: SCHOTT)" in msg and "built-in HOYA catalog" in msg
    assert "--glass-substitute other-catalog" in msg and "--glass-catalog" in msg and "t.zmx:16" in msg
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        imp = zemax.load(_zmx(tmp_path, gcat="SCHOTT HOYA", g1="TAF1"))
    assert imp.system.surfaces[1].medium.catalog == "HOYA"
    assert not any("SUBSTITUTION" in n for n in imp.notes)
    with pytest.warns(glass.GlassWarning, match="GLASS SUBSTITUTION"):
        imp = zemax.load(_zmx(tmp_path, g1="TAF1"), glass_substitute="other-catalog")
    assert imp.system.surfaces[1].medium.catalog == "HOYA"
    assert imp.notes[0].startswith("GLASS SUBSTITUTION: 1 catalog glass(es)") and "TAF1 -> TAF1" in imp.notes[0]
    assert any(n.startswith("glass substitution: other catalog: TAF1") and "HOYA" in n and "surface(s) 1" in n
               for n in imp.notes)
    # a file listing HOYA first still gets SCHOTT's N-BK7 (HOYA has none)
    imp = zemax.load(_zmx(tmp_path, gcat="HOYA SCHOTT"))
    assert imp.system.surfaces[1].medium.catalog == "SCHOTT"
    # LAF2: SCHOTT's obsolete glass for a SCHOTT file (announced), HOYA's for a HOYA file (not)
    imp = zemax.load(_zmx(tmp_path, g1="LAF2"))
    assert imp.system.surfaces[1].medium == glass.catalog_entry("LAF2", "SCHOTT").medium()
    assert any(n.startswith("surface 1: glass 'LAF2': SCHOTT LAF2 (nd 1.74400 vd 44.72) is an obsolete SCHOTT "
                            "glass") for n in imp.notes)
    imp = zemax.load(_zmx(tmp_path, gcat="HOYA SCHOTT", g1="LAF2"))
    assert imp.system.surfaces[1].medium.catalog == "HOYA" and not any("LAF2" in n for n in imp.notes)


def test_successor_is_opt_in_and_reported(tmp_path):
    """LASF9 and PK51: obsolete SCHOTT glasses no source has (OpticStudio's 2008 catalog lacks them
    too); the successor substitution replaces them only on request, reported."""
    p = _zmx(tmp_path, g1="LASF9", g2="PK51")
    with pytest.raises(InputError) as ei:
        zemax.load(p)
    msg = str(ei.value)
    assert "glass 'LASF9' not found" in msg and "--glass-substitute successor uses SCHOTT's successor N-LASF9" in msg
    assert "nd 1.85026 vd 32.28" in msg and "nd 1.85025 vd 32.17" in msg
    with pytest.warns(glass.GlassWarning, match="GLASS SUBSTITUTION"):
        imp = zemax.load(p, glass_substitute="successor")
    s = imp.system
    assert [s.surfaces[k].medium.name for k in (1, 3)] == ["N-LASF9", "N-PK51"]
    assert s.surfaces[1].medium == glass.lookup("N-LASF9", database=False)
    head = imp.notes[0]
    assert head.startswith("GLASS SUBSTITUTION: 2 catalog glass(es)") and "LASF9 -> N-LASF9" in head \
        and "PK51 -> N-PK51" in head and "--glass-substitute successor" in head
    lines = [n for n in imp.notes if n.startswith("glass substitution: successor:")]
    assert len(lines) == 2
    assert "LASF9 (obsolete SCHOTT, nd 1.85026 vd 32.28" in lines[0] and "N-LASF9 (nd 1.85025 vd 32.17)" in lines[0]
    assert lines[0].endswith("on surface(s) 1") and lines[1].endswith("on surface(s) 3")
    assert "Robb & Mercado" in lines[0]
    # not offered when the file does not list SCHOTT
    with pytest.raises(InputError, match="does not apply: the file's catalogs HOYA do not include SCHOTT"):
        zemax.load(_zmx(tmp_path, gcat="HOYA", g1="LASF9"), glass_substitute="successor")
    # the substituted model round-trips through .zmx (the successor is written as itself)
    zemax.write_zmx(s, tmp_path / "rt.zmx")
    assert zemax.load(tmp_path / "rt.zmx").system == s
    # a glass built in with SCHOTT's data is never replaced, even with the option; it is announced
    # in the notes (no Python warning: that is for substitutions)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        imp = zemax.load(_zmx(tmp_path, g1="BK7", g2="SK16"), glass_substitute="successor")
    assert [imp.system.surfaces[k].medium.name for k in (1, 3)] == ["BK7", "SK16"]
    assert not any("SUBSTITUTION" in n for n in imp.notes)
    assert [n.split(":")[0] for n in imp.notes if "obsolete SCHOTT glass" in n] == ["surface 1", "surface 3"]


def test_substitute_option_is_validated(tmp_path):
    for bad in ("yes", "successors", "model"):
        with pytest.raises(InputError, match="glass_substitute must be none or one or more of"):
            zemax.load(_zmx(tmp_path), glass_substitute=bad)
    assert glass.check_glass_substitute(None) == () == glass.check_glass_substitute(" none ")
    assert glass.check_glass_substitute("Successor, other-catalog") == ("successor", "other-catalog")


def test_codev_successor(tmp_path):
    text = "RDM Y\nEPD 10\nWL 587.56\nYAN 0\nSO 0 1e10\nS 50 5 LASF9_SCHOTT\nSTO\nS -50 45\nSI 0 0\n"
    with pytest.raises(InputError, match="--glass-substitute successor uses SCHOTT's successor N-LASF9"):
        codev.read_seq_text(text, "t.seq")
    with pytest.warns(glass.GlassWarning, match="GLASS SUBSTITUTION"):
        imp = codev.read_seq_text(text, "t.seq", glass_substitute="successor")
    assert imp.system.surfaces[1].medium.name == "N-LASF9"
    assert imp.notes[0].startswith("GLASS SUBSTITUTION: 1") and "on surface(s) 1" in imp.notes[1]
    # BK7_SCHOTT: SCHOTT's obsolete BK7 itself, with a note naming the source
    imp = codev.read_seq_text(text.replace("LASF9_SCHOTT", "BK7_SCHOTT"), "t.seq", glass_substitute="successor")
    assert imp.system.surfaces[1].medium == glass.catalog_entry("BK7", "SCHOTT").medium()
    assert any("glass 'BK7_SCHOTT': SCHOTT BK7 (nd 1.51680 vd 64.17) is an obsolete SCHOTT glass" in n
               and "SCHOTT.AGF of 2008-02-26" in n for n in imp.notes)


@pytest.mark.truth("peer programs: optiland's figures of Doublet.ZMX (PEER_FIGURES.md)")
def test_doublet_with_schott_bk7_matches_optiland():
    """Doublet.ZMX (BK7 + F2, GCAT SCHOTT) imports by default with SCHOTT's BK7, whose published
    Sellmeier coefficients are N-BK7's; optiland (whose BK7 is SCHOTT's current data) gives EFL
    99.9999268, RMS 0.09203, PV 0.2607 on axis (65 x 65)."""
    imp = zemax.load(lens("pyzdde/Doublet.ZMX"))
    m = imp.system.surfaces[1].medium
    assert (m.name, m.catalog) == ("BK7", "SCHOTT")
    assert m.coefficients == glass.catalog_entry("N-BK7", "SCHOTT").coefficients
    assert any("glass 'BK7'" in n and "obsolete SCHOTT glass" in n for n in imp.notes)
    r = wavefront.trace(imp.system, fields="0,0", pupil="square:65")
    assert r.efl == pytest.approx(99.9999268, rel=1e-6)
    assert r.results[0].rms == pytest.approx(0.09203, rel=5e-3)
    assert r.results[0].pv == pytest.approx(0.2607, rel=5e-3)


# --------------------------------------------------------------------------------------------
# the refractiveindex.info database reader (hand-written pages, then the optional package)
# --------------------------------------------------------------------------------------------

PAGE = """# test page
REFERENCES: hand-written
DATA:
  - type: {typ}
{body}
"""


def _page(root: Path, vendor: str, name: str, typ: str, body: str):
    d = root / "specs" / vendor / "optical"
    d.mkdir(parents=True, exist_ok=True)
    (d / f"{name}.yml").write_text(PAGE.format(typ=typ, body=body), encoding="utf-8")


def test_database_reader_formulas(tmp_path):
    _page(tmp_path, "acme", "AC-2", "formula 2", "    wavelength_range: 0.3 2.5\n"
          "    coefficients: 0.1 1.0 0.01 0.5 100")
    _page(tmp_path, "acme", "AC-3", "formula 3", "    coefficients: 2.3 -0.01 2 0.012 -2")
    _page(tmp_path, "acme", "AC-5", "formula 5", "    coefficients: 1.5 0.004 -2")
    _page(tmp_path, "other", "AC-2", "tabulated n", "    data: |\n        0.4 1.60\n        0.7 1.57")
    l = np.array([0.45, 0.6, 0.9])
    m, where = glass.database_lookup("ac2", ["ACME"], database=tmp_path)
    assert m.formula == "rii2" and m.catalog == "ACME" and "specs/acme/optical/AC-2.yml" in where
    l2 = l * l
    assert np.allclose(glass.index_of(m, l), np.sqrt(1.1 + l2 / (l2 - 0.01) + 0.5 * l2 / (l2 - 100)), rtol=0, atol=1e-15)
    m, _ = glass.database_lookup("AC-3", [], database=tmp_path)
    assert np.allclose(glass.index_of(m, l), np.sqrt(2.3 - 0.01 * l2 + 0.012 / l2), rtol=0, atol=1e-15)
    m, _ = glass.database_lookup("AC-5", [], database=tmp_path)
    assert np.allclose(glass.index_of(m, l), 1.5 + 0.004 / l2, rtol=0, atol=1e-15)
    m, _ = glass.database_lookup("AC-2", ["OTHER"], database=tmp_path)
    assert m.formula == "table" and glass.index_of(m, 0.55) == pytest.approx(1.585, abs=1e-15)
    assert glass.database_lookup("AC-9", [], database=tmp_path) is None
    assert glass.database_info(False) is None
    # lookup: the database after the built-in table, announced
    with pytest.warns(glass.GlassWarning, match="taken from the optional refractiveindex.info specs/acme"):
        m = glass.lookup("AC-3", database=tmp_path)
    assert m.formula == "rii3"
    with pytest.raises(InputError, match="glass 'AC-3' not found"):
        glass.lookup("AC-3", database=False)


def test_database_extinction_only_page_is_refused(tmp_path):
    _page(tmp_path, "acme", "KONLY", "tabulated k", "    data: |\n        0.4 1e-8\n        0.7 2e-8")
    with pytest.raises(InputError, match="no refractive-index data"):
        glass.database_lookup("KONLY", [], database=tmp_path)


needs_db = pytest.mark.skipif(not HAVE_DB, reason="optional extra surfvar[glass] (refractiveindex) not installed")


@needs_db
@pytest.mark.parametrize("name,catalog", [("N-BK7", "SCHOTT"), ("N-SF6", "SCHOTT"), ("S-LAH64", "OHARA"),
                                          ("E-C3", "HOYA"), ("J-BK7A", "HIKARI"), ("K-BK7", "SUMITA")])
def test_database_pages_reproduce_the_builtin_vendor_data(name, catalog):
    m, where = glass.database_lookup(name, [catalog])
    assert m.formula.startswith("rii") and "refractiveindex" in where
    b = glass.lookup(name, [catalog], strict=True, database=False)
    wl = np.array([0.40, LG, LF, LD, LC, 1.0])
    assert np.max(np.abs(glass.index_of(m, wl) - glass.index_of(b, wl))) <= 1e-12


@needs_db
def test_database_is_searched_only_for_the_requested_makers():
    """SF7 exists in the database only as HIKARI's glass (SCHOTT's obsolete SF7 is in no source): a
    SCHOTT request does not take it (neither strict nor lenient), a request without catalogs or
    with other-catalog does, noted."""
    with pytest.raises(InputError, match="A glass named SF7 exists in the optional refractiveindex.info"):
        glass.lookup("SF7", ["SCHOTT"])
    with pytest.warns(glass.GlassWarning, match="hikari/optical/SF7.yml"):
        m = glass.lookup("SF7")
    assert m.catalog == "HIKARI" and 1.63 < glass.nd_vd(m)[0] < 1.65
    with pytest.warns(glass.GlassWarning, match="not in catalog\\(s\\) SCHOTT"):
        assert glass.lookup("SF7", ["SCHOTT"], anywhere=True).catalog == "HIKARI"
    with pytest.warns(glass.GlassWarning, match="ohara/optical/L-LAH81.yml"):
        m = glass.lookup("L-LAH81", ["SCHOTT", "OHARA"], strict=True)
    assert m.catalog == "OHARA" and 1.80 < glass.nd_vd(m)[0] < 1.81


@needs_db
def test_database_version_is_the_pinned_one():
    from importlib.metadata import version

    assert version("refractiveindex") == "1.3.1"
    assert "v2026-05-24" in glass.database_info()[1]
    lic = Path(glass.database_info()[0]).parent.parent / "LICENSE"
    assert "CC0 1.0 Universal" in lic.read_text(encoding="utf-8")[:200]


def test_cli_glass_substitute(tmp_path):
    import subprocess
    import sys

    exe = Path(sys.executable).with_name("surfvar")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "surfvar.cli"]
    p = _zmx(tmp_path, g1="LASF9")
    res = subprocess.run(cmd + ["import", str(p)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    err = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "glass 'LASF9' not found" in err[0] and "--glass-substitute successor" in err[0]
    res = subprocess.run(cmd + ["import", str(p), "--glass-substitute", "successor"], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert "note: GLASS SUBSTITUTION: 1 catalog glass(es)" in res.stdout and "LASF9 -> N-LASF9" in res.stdout
    res = subprocess.run(cmd + ["trace", str(p), "--glass-substitute", "successor", "--fields", "0,0"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "GLASS SUBSTITUTION" in res.stderr                  # the other commands warn on stderr
    res = subprocess.run(cmd + ["import", str(p), "--glass-substitute", "maybe"], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2 and "glass_substitute must be none or one or more of" in res.stderr
    # SCHOTT's BK7 imports without options; the note names the glass's status and source
    (tmp_path / "bk7").mkdir()
    res = subprocess.run(cmd + ["import", str(_zmx(tmp_path / "bk7", g1="BK7"))], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    flat = " ".join(res.stdout.split())
    assert "glass 'BK7': SCHOTT BK7 (nd 1.51680 vd 64.17) is an obsolete SCHOTT glass" in flat
    assert "SCHOTT.AGF of 2008-02-26" in flat
