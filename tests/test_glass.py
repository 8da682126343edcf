"""Glass dispersion: catalog data against the data sheets, formulas, model and fictitious glasses,
catalog look-up (incl. CODE V names), AGF reading/writing, errors."""
from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from surfvar import glass
from surfvar.errors import InputError
from surfvar.model import Medium

LD, LF, LC = 0.5875618, 0.4861327, 0.6562725
LENSES = Path(__file__).resolve().parents[2] / "shared" / "lenses"


def fm(formula, coefs, name="t"):
    return Medium(kind="formula", name=name, formula=formula, coefficients=tuple(coefs))


# --------------------------------------------------------------------------------------------
# catalog data against the vendors' data sheets
# --------------------------------------------------------------------------------------------

@pytest.mark.truth("published data: SCHOTT N-BK7 data sheet")
def test_nbk7_data_sheet_lines():
    # SCHOTT N-BK7 data sheet: nd 1.51680, nF 1.52238, nC 1.51432, ng 1.52668, vd 64.17
    m = glass.lookup("N-BK7")
    assert m.kind == "formula" and m.catalog == "SCHOTT"
    n = glass.index_of(m, np.array([LD, LF, LC, 0.4358343]))
    assert n == pytest.approx([1.51680, 1.52238, 1.51432, 1.52668], abs=1e-5)
    nd, vd = glass.nd_vd(m)
    assert vd == pytest.approx(64.17, abs=0.01)
    # Medium.index_at goes through glass.index_of
    assert m.index_at(LD) == pytest.approx(1.5168, abs=5e-6)


@pytest.mark.truth("published data: vendors' catalog nd/vd")
def test_every_builtin_matches_its_catalog_nd_vd():
    entries = glass.builtin_entries()
    assert 500 < len(entries) < 700          # the makers' current catalogs and the supplement
    strict = 0
    for e in entries:
        nd, vd = glass.nd_vd(e.medium())
        assert abs(nd - e.nd) <= 2e-5, (e.catalog, e.name, nd, e.nd)
        if e.vd == 0.0:                 # a dispersion-free medium (MISC N15): nF = nC exactly
            assert vd == 0.0, (e.catalog, e.name, vd)
            strict += 1
            continue
        # vd to 0.01; where a catalog's 5-decimal indices cannot support that (very high vd or
        # rounded vd columns), the principal dispersion nF - nC must still agree to 1e-5.
        disp_err = abs((nd - 1) / vd - (e.nd - 1) / e.vd)
        assert abs(vd - e.vd) <= 0.01 or disp_err <= 1e-5, (e.catalog, e.name, vd, e.vd)
        if e.catalog in ("SCHOTT", "HOYA"):
            assert abs(vd - e.vd) <= 0.01, (e.catalog, e.name, vd, e.vd)
        strict += abs(vd - e.vd) <= 0.01
    assert strict >= 0.85 * len(entries)


@pytest.mark.truth("published data: vendors' tabulated indices")
def test_every_builtin_reproduces_tabulated_indices():
    n_checked = 0
    for e in glass.builtin_entries():
        for wl, n_tab in e.checks:
            assert abs(glass.index_of(e.medium(), wl) - n_tab) <= 2e-5, (e.catalog, e.name, wl)
            n_checked += 1
        assert e.wl_min < LF < LC < e.wl_max, (e.name, e.wl_min, e.wl_max)
    assert n_checked > 800


@pytest.mark.truth("published data: SCHOTT's LITHOSIL-Q and LITHOTEC-CAF2 nd/vd")
def test_misc_materials_against_schott_equivalents():
    # SCHOTT data (AGF 2017-01-20b, via refractiveindex.info): LITHOSIL-Q nd 1.45844 vd 67.83,
    # LITHOTEC-CAF2 nd 1.43385 vd 95.23. Different melts/references: nd agrees to a few 1e-5;
    # CaF2's vd spreads by 0.25 between references (Malitson 1963 at 24 °C: 95.00, Daimon &
    # Masumura 2002 at 20 °C: 95.19), i.e. nF - nC by 1.2e-5.
    nd, vd = glass.nd_vd(glass.lookup("F_SILICA"))
    assert nd == pytest.approx(1.45844, abs=5e-5) and vd == pytest.approx(67.83, abs=0.05)
    nd, vd = glass.nd_vd(glass.lookup("CAF2"))
    assert nd == pytest.approx(1.43385, abs=5e-5) and vd == pytest.approx(95.23, abs=0.3)
    nd, vd = glass.nd_vd(glass.lookup("CAF2_DAIMON-20"))
    assert nd == pytest.approx(1.43385, abs=5e-5) and vd == pytest.approx(95.23, abs=0.1)


#: Malitson, Appl. Opt. 2, 1103 (1963): n² - 1 = Σ B_i λ² / (λ² - λ_i²), λ in µm, 24 °C.
MALITSON_CAF2 = ((0.5675888, 0.050263605), (0.4710914, 0.1003909), (3.8484723, 34.649040))


@pytest.mark.truth("published data: Malitson 1963 CaF2 Sellmeier and OpticStudio's MISC CAF2 nd/vd")
def test_caf2_is_malitson_as_in_the_misc_catalog():
    """A Zemax file's ``CAF2`` (GCAT MISC) is OpticStudio's MISC CaF2, Malitson's 1963 fit; its
    catalog line gives nd 1.433849, vd 94.995854. Daimon & Masumura's 2002 fit stays available as
    ``CAF2_DAIMON-20`` (the name CODE V files written from refractiveindex.info data use)."""
    m = glass.lookup("CAF2", ["MISC", "SCHOTT"])
    assert (m.name, m.catalog) == ("CAF2", "MISC")
    wl = np.array([0.2537, 0.4861327, 0.5875618, 0.6562725, 1.0, 3.0, 8.0])
    n_pub = np.sqrt(1 + sum(b * wl ** 2 / (wl ** 2 - c ** 2) for b, c in MALITSON_CAF2))
    assert np.max(np.abs(glass.index_of(m, wl) - n_pub)) < 1e-12
    nd, vd = glass.nd_vd(m)
    assert nd == pytest.approx(1.433849, abs=1e-6) and vd == pytest.approx(94.995854, abs=5e-4)
    # with no catalog named (a CODE V "CAF2"), MISC is searched before the DAIMON-20 reference
    assert glass.lookup("caf2").catalog == "MISC"
    d = glass.lookup("CAF2_DAIMON-20")
    assert (d.name, d.catalog) == ("CAF2", "DAIMON-20")
    assert glass.nd_vd(d)[0] == pytest.approx(1.433877, abs=1e-6)
    # the two fits differ by ~3e-5 in the visible
    assert abs(glass.index_of(d, 0.5875618) - nd) == pytest.approx(2.8e-5, abs=0.5e-5)
    assert glass.lookup("fused_silica").name == "F_SILICA"
    assert glass.lookup("SIO2").name == "F_SILICA"


@pytest.mark.truth("published data: melt-equivalent glasses of four vendors")
def test_cross_vendor_bk7_equivalents_agree():
    # N-BK7 (SCHOTT, Sellmeier), H-K9L (CDGM, Schott formula), J-BK7A (HIKARI, 9-term series),
    # BSC7 (HOYA) are melt-equivalent 517/642 glasses: three formula families, one index.
    wl = np.linspace(0.4, 1.0, 13)
    ref = glass.index_of(glass.lookup("N-BK7"), wl)
    for name in ("H-K9L", "J-BK7A", "BSC7"):
        n = glass.index_of(glass.lookup(name), wl)
        assert np.max(np.abs(n - ref)) < 2e-4, name


# --------------------------------------------------------------------------------------------
# formulas
# --------------------------------------------------------------------------------------------

WL = np.array([0.365, 0.4861327, 0.5875618, 0.6562725, 1.014, 1.97])
NBK7 = (1.03961212, 0.00600069867, 0.231792344, 0.0200179144, 1.01046945, 103.560653)  # K L pairs
SCH = (2.2718929, -0.010108077, 0.010592509, 0.00020816965, -7.6472538e-06, 4.9240991e-07)


def test_sellmeier_variants_are_consistent():
    ref = glass.index_of(fm("sellmeier1", NBK7), WL)
    k, l = NBK7[0::2], NBK7[1::2]
    assert glass.index_of(fm("sellmeier", k + l), WL) == pytest.approx(ref, abs=1e-14)
    assert glass.index_of(fm("sellmeier3", NBK7 + (0.0, 1.0)), WL) == pytest.approx(ref, abs=1e-14)
    assert glass.index_of(fm("sellmeier5", NBK7 + (0.0, 1.0, 0.0, 2.0)), WL) == pytest.approx(ref, abs=1e-14)
    # Sellmeier 4: n² = A + B l²/(l²-C) + D l²/(l²-E); with A = 1 + K3 l²/(l²-L3) dropped (L3 large
    # term kept as 2 terms only) compare with a 2-term Sellmeier
    two = fm("sellmeier", (NBK7[0], NBK7[2], NBK7[1], NBK7[3]))
    s4 = fm("sellmeier4", (1.0, NBK7[0], NBK7[1], NBK7[2], NBK7[3]))
    assert glass.index_of(s4, WL) == pytest.approx(glass.index_of(two, WL), abs=1e-14)
    # Sellmeier 2: 1 + A + B1 l²/(l²-λ1²) + B2/(l²-λ2²): with B2 = 0 a 1-term Sellmeier (L = λ1²)
    s2 = fm("sellmeier2", (0.0, 1.2, math.sqrt(0.01), 0.0, 0.3))
    assert glass.index_of(s2, WL) == pytest.approx(glass.index_of(fm("sellmeier", (1.2, 0.01)), WL), abs=1e-14)
    # its B2 term has no l² in the numerator: n² - 1 = B2/(l² - λ2²) alone
    s2b = fm("sellmeier2", (0.0, 0.0, 0.0, 0.02, 0.1))
    assert glass.index_of(s2b, 0.5) == pytest.approx(math.sqrt(1 + 0.02 / (0.25 - 0.01)), abs=1e-15)
    # Handbook 2 with A = 1, D = 0 is a 1-term Sellmeier
    hb2 = fm("handbook2", (1.0, 1.2, 0.01, 0.0))
    assert glass.index_of(hb2, WL) == pytest.approx(glass.index_of(fm("sellmeier", (1.2, 0.01)), WL), abs=1e-14)


def test_power_series_variants_are_consistent():
    ref = glass.index_of(fm("schott", SCH), WL)
    assert glass.index_of(fm("sumita", SCH), WL) == pytest.approx(ref, abs=1e-14)
    assert glass.index_of(fm("extended", SCH + (0.0, 0.0)), WL) == pytest.approx(ref, abs=1e-14)
    assert glass.index_of(fm("extended2", SCH + (0.0, 0.0)), WL) == pytest.approx(ref, abs=1e-14)
    a = SCH
    ext3 = (a[0], a[1], 0.0, a[2], a[3], a[4], a[5], 0.0, 0.0)
    assert glass.index_of(fm("extended3", ext3), WL) == pytest.approx(ref, abs=1e-14)
    # the extra terms: extended a6 l^-10, a7 l^-12; extended2 a6 l^4, a7 l^6; extended3 a2 l^4
    l = 0.8
    base = glass.index_of(fm("schott", SCH), l) ** 2
    assert glass.index_of(fm("extended", SCH + (1e-6, 2e-7)), l) ** 2 == pytest.approx(
        base + 1e-6 * l ** -10 + 2e-7 * l ** -12, abs=1e-14)
    assert glass.index_of(fm("extended2", SCH + (1e-4, 2e-5)), l) ** 2 == pytest.approx(
        base + 1e-4 * l ** 4 + 2e-5 * l ** 6, abs=1e-14)
    e3 = list(ext3)
    e3[2], e3[7], e3[8] = 3e-4, 1e-7, 1e-8
    assert glass.index_of(fm("extended3", e3), l) ** 2 == pytest.approx(
        base + 3e-4 * l ** 4 + 1e-7 * l ** -10 + 1e-8 * l ** -12, abs=1e-14)


@pytest.mark.truth("published data: handbook values of the formulas")
def test_herzberger_conrady_handbook1_values():
    l = 0.5
    L = 1 / (0.25 - 0.028)
    h = fm("herzberger", (1.5, 0.004, 2e-5, -0.003, 1e-5, -1e-7))
    assert glass.index_of(h, l) == pytest.approx(
        1.5 + 0.004 * L + 2e-5 * L * L - 0.003 * 0.25 + 1e-5 * 0.0625 - 1e-7 * 0.015625, abs=1e-15)
    c = fm("conrady", (1.5, 0.01, 0.001))
    assert glass.index_of(c, l) == pytest.approx(1.5 + 0.02 + 0.001 * 2 ** 3.5, abs=1e-15)
    hb1 = fm("handbook1", (2.2, 0.01, 0.02, 0.01))
    assert glass.index_of(hb1, l) == pytest.approx(math.sqrt(2.2 + 0.01 / 0.23 - 0.0025), abs=1e-15)


def test_table_and_constant_formulas():
    t = fm("table", (0.4, 0.6, 1.0, 1.53, 1.52, 1.50))
    assert glass.index_of(t, 0.5) == pytest.approx(1.525, abs=1e-15)
    assert glass.index_of(t, np.array([0.4, 0.8, 1.0])) == pytest.approx([1.53, 1.51, 1.50], abs=1e-15)
    with pytest.raises(InputError, match="outside the table's range"):
        glass.index_of(t, 1.2)
    with pytest.raises(InputError, match="strictly increasing"):
        glass.index_of(fm("table", (0.6, 0.4, 1.5, 1.6)), 0.5)
    assert glass.index_of(fm("constant", (1.7,)), np.array([0.4, 2.0])) == pytest.approx([1.7, 1.7])


def test_index_of_shapes_and_errors():
    m = glass.lookup("N-SF6")
    assert isinstance(glass.index_of(m, 0.55), float)
    out = glass.index_of(m, np.full((2, 3), 0.55))
    assert out.shape == (2, 3) and np.all(out == glass.index_of(m, 0.55))
    with pytest.raises(InputError, match="takes 6 coefficients"):
        glass.index_of(fm("sellmeier1", (1.0, 0.01)), 0.5)
    with pytest.raises(InputError, match="unknown"):
        glass.index_of(fm("nosuch", (1.0,)), 0.5)
    with pytest.raises(InputError, match="wavelength"):
        glass.index_of(m, -0.5)
    with pytest.raises(InputError, match="n² <= 0"):
        glass.index_of(fm("sellmeier", (-2.0, 0.01)), 0.5)
    assert glass.index_of(Medium(), 0.5) == 1.0
    assert glass.index_of(Medium(kind="constant", index=1.33), 0.5) == 1.33


# --------------------------------------------------------------------------------------------
# model and fictitious glasses
# --------------------------------------------------------------------------------------------

@pytest.mark.truth("closed form: the model glass reproduces its nd/vd")
def test_model_glass_hits_nd_and_vd_exactly():
    m = glass.model_glass(1.6, 40.0, name="M")
    assert m.kind == "model" and m.name == "M"
    nd, nf, nc = glass.index_of(m, np.array([LD, LF, LC]))
    assert nd == pytest.approx(1.6, abs=1e-14)
    assert nf - nc == pytest.approx(0.6 / 40.0, abs=1e-14)
    # two-term Cauchy: n - nd proportional to 1/l² - 1/ld²
    wl = np.array([0.4, 0.7, 1.2])
    d = glass.index_of(m, wl) - 1.6
    b = 0.6 / 40.0 / (LF ** -2 - LC ** -2)
    assert d == pytest.approx(b * (wl ** -2 - LD ** -2), abs=1e-14)
    flat = glass.model_glass(1.5, 0.0)
    assert glass.index_of(flat, np.array([0.4, 2.0])) == pytest.approx([1.5, 1.5], abs=0)
    with pytest.raises(InputError, match="nd"):
        glass.model_glass(0.9, 50)
    with pytest.raises(InputError, match="vd"):
        glass.model_glass(1.5, -3)


def test_fictitious_tokens():
    m = glass.fictitious("517000.520000")
    assert (m.kind, m.nd, m.vd) == ("model", pytest.approx(1.517), pytest.approx(52.0))
    m = glass.fictitious("500.700")
    assert (m.nd, m.vd) == (pytest.approx(1.5), pytest.approx(70.0))
    m = glass.fictitious("785000.257000")
    assert (m.nd, m.vd) == (pytest.approx(1.785), pytest.approx(25.7))
    m = glass.fictitious("1.5168:64.17")
    assert (m.nd, m.vd) == (pytest.approx(1.5168), pytest.approx(64.17))
    assert glass.lookup("517642.641700").kind == "model"
    for bad in ("abc.def", "517642", "51.7.3", ""):
        with pytest.raises(InputError, match="fictitious glass"):
            glass.fictitious(bad)


# --------------------------------------------------------------------------------------------
# look-up
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("token, name, catalog", [
    ("NBK7_SCHOTT", "N-BK7", "SCHOTT"), ("nbk7", "N-BK7", "SCHOTT"), ("N-BK7", "N-BK7", "SCHOTT"),
    ("F2_SCHOTT", "F2", "SCHOTT"), ("N-SK16_SCHOTT", "N-SK16", "SCHOTT"), ("NSK16", "N-SK16", "SCHOTT"),
    ("SF2", "SF2", "SCHOTT"), ("SLAH64_OHARA", "S-LAH64", "OHARA"), ("'S-LAL18'", "S-LAL18", "OHARA"),
    ("CAF2_DAIMON-20", "CAF2", "DAIMON-20"), ("CAF2_MISC", "CAF2", "MISC"), ("n-psk3", "N-PSK3", "SCHOTT"), ("HK9L_CDGM", "H-K9L", "CDGM"),
])
def test_lookup_names(token, name, catalog):
    m = glass.lookup(token)
    assert (m.kind, m.name, m.catalog) == ("formula", name, catalog)
    assert m.coefficients == glass.catalog_entry(name, catalog).coefficients


def test_lookup_air_and_extra_first():
    assert glass.lookup("AIR").kind == "air" and glass.lookup("").kind == "air"
    mine = Medium(kind="formula", name="N-BK7", formula="constant", coefficients=(1.6,), catalog="MYCAT")
    assert glass.lookup("nbk7", ["SCHOTT"], extra={"N-BK7": mine}) is mine
    assert glass.lookup("NBK7_MYCAT", extra={"N-BK7": mine}) is mine
    assert glass.lookup("N-SF6", extra={"N-BK7": mine}).catalog == "SCHOTT"


def test_lookup_outside_requested_catalogs_warns():
    with pytest.warns(glass.GlassWarning, match="OHARA"):
        m = glass.lookup("L-BAL35", ["SCHOTT"])
    assert m.catalog == "OHARA"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert glass.lookup("L-BAL35", ["SCHOTT", "OHARA"]).catalog == "OHARA"
        assert glass.lookup("L-BAL35").catalog == "OHARA"


def test_lookup_unknown_glass_errors():
    with pytest.raises(InputError) as ei:
        glass.lookup("NOSUCH9", ["SCHOTT", "HOYA"])
    msg = str(ei.value)
    assert "NOSUCH9" in msg and "SCHOTT, HOYA" in msg and "--glass-catalog" in msg and ".agf" in msg
    with pytest.raises(InputError, match="N-LASF9"):
        glass.lookup("LASF9", ["SCHOTT"])     # obsolete, in no source: successor named, never substituted
    assert glass.successors("LAKN22") == ["N-LAK22"]
    assert glass.successors("N-BK7") == []


def test_builtin_names_cover_the_usual_glasses():
    names = set(glass.builtin_names())
    for n in ("N-BK7", "N-SF5", "SF2", "SF5", "F2", "N-SK16", "N-LAK9", "N-SF11", "N-BAK1",
              "N-SF6", "N-LAF2", "N-LAK22", "N-K5", "F_SILICA", "CAF2"):
        assert n in names, n
    assert glass.builtin_catalogs()[0] == "SCHOTT"


def _lens_glass_lines():
    from surfvar.importing import read_text

    out = []
    for p in sorted(LENSES.rglob("*")):
        if p.suffix.lower() != ".zmx":
            continue
        text, _ = read_text(p)
        gcat = []
        for line in text.splitlines():
            s = line.split()
            if s[:1] == ["GCAT"]:
                gcat = s[1:]
            if s[:1] == ["GLAS"] and len(s) >= 2:
                out.append((p.name, s[1], int(float(s[2])) if len(s) > 2 else 0, gcat))
    for p in sorted(LENSES.rglob("*.seq")):
        text, _ = read_text(p)
        for line in text.splitlines():
            m = re.match(r"^\s*S\s+\S+\s+\S+\s+(\S+)", line.split("!")[0])
            if m and m.group(1).upper() != "REFL":
                out.append((p.name, m.group(1), 0, []))
    return out


def test_glasses_of_the_real_lens_files_resolve_or_are_refused_clearly():
    """Every catalog glass the shared files name is found in the catalogs they list (before the
    supplement: BAF4, BAK5, BK7, K5, KF9, LAF2, LAFN21, LAK33, LASFN31, N-FK56, N-PSK58, PSK3, SK16,
    SK4 were refused; before SCHOTT's 2025 catalog and MISC N15 also N-LASF55, SF3, N15 and
    REALVIEW_1.9_LIGHTWEIGHT)."""
    if not LENSES.is_dir():
        pytest.skip(f"real prescriptions not found at {LENSES}")
    rows = _lens_glass_lines()
    assert len(rows) > 50
    refused = set()
    for fname, name, solve, gcat in rows:
        if name.upper() in ("MIRROR", "___BLANK") or solve == 1:
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", glass.GlassWarning)
            try:
                m = glass.lookup(name, gcat, strict=bool(gcat))
            except InputError as exc:
                assert name in str(exc) and "--glass-catalog" in str(exc)
                refused.add(name.upper())
                continue
        assert 1.4 < m.index_at(0.5875618) < 2.1, (fname, name)
    assert refused == set()


# --------------------------------------------------------------------------------------------
# AGF
# --------------------------------------------------------------------------------------------

HAND_AGF = """CC Test catalog written by hand in the Zemax AGF layout
NM N-BK7 2 517642 1.5168 64.17 0 1 0
GC a comment
ED 7.1 8.3 2.51 0.0 0
CD 1.03961212 0.00600069867 0.231792344 0.0200179144 1.01046945 103.560653 0 0 0 0
TD 1.86E-06 1.31E-08 -1.37E-11 4.34E-07 6.27E-10 0.17 20
OD 1 0 2.3 0 1 2.3
LD 0.3 2.5
IT 0.3 0.05 25
NM CONRADY_T 5 500000 1.5 50 0 1 0
CD 1.5 0.01 0.001 0 0 0 0 0 0 0
LD 0.4 1.0
NM HERZ_T 3 500000 1.5 50 0 1 0
CD 1.5 0.004 2e-5 -0.003 1e-5 -1e-7 0 0 0 0
LD 0.4 1.0
NM HB1_T 7 500000 1.5 50 0 1 0
CD 2.2 0.01 0.02 0.01 0 0 0 0 0 0
LD 0.4 1.0
"""


def test_read_hand_written_agf_utf16(tmp_path):
    p = tmp_path / "MYCAT.agf"
    p.write_bytes(b"\xff\xfe" + HAND_AGF.replace("\n", "\r\n").encode("utf-16-le"))
    cat = glass.read_agf(p)
    assert list(cat) == ["N-BK7", "CONRADY_T", "HERZ_T", "HB1_T"]
    bk7 = cat["N-BK7"]
    assert (bk7.formula, bk7.catalog) == ("sellmeier1", "MYCAT")
    assert glass.index_of(bk7, np.array([LD, LF, LC])) == pytest.approx([1.51680, 1.52238, 1.51432], abs=1e-5)
    assert glass.index_of(cat["CONRADY_T"], 0.5) == pytest.approx(1.5 + 0.02 + 0.001 * 2 ** 3.5, abs=1e-15)
    L = 1 / (0.25 - 0.028)
    assert glass.index_of(cat["HERZ_T"], 0.5) == pytest.approx(
        1.5 + 0.004 * L + 2e-5 * L * L - 0.003 * 0.25 + 1e-5 * 0.0625 - 1e-7 * 0.015625, abs=1e-15)
    assert glass.index_of(cat["HB1_T"], 0.5) == pytest.approx(math.sqrt(2.2 + 0.01 / 0.23 - 0.0025), abs=1e-15)
    # user catalogs are searched first by lookup
    assert glass.lookup("CONRADY_T", extra=cat) is cat["CONRADY_T"]


@pytest.mark.truth("round trip: built-in glasses through an AGF file")
def test_agf_round_trip_of_builtins(tmp_path):
    picks = [glass.lookup(n) for n in ("N-BK7", "LAF2", "J-BK7A", "CAF2_DAIMON-20", "S-LAH64", "H-K9L", "K-BK7")]
    formulas = {m.formula for m in picks}
    assert {"sellmeier1", "schott", "extended3", "sellmeier3"} <= formulas
    extra = [fm("sellmeier", (1.0, 0.2, 0.9, 0.006, 0.02, 100.0), name="BATOID_S"),
             fm("sellmeier5", NBK7 + (0.01, 0.5, 0.001, 3.0), name="S5"),
             fm("sellmeier2", (0.1, 1.1, 0.08, 0.002, 0.3), name="S2"),
             fm("sellmeier4", (1.2, 1.0, 0.006, 0.9, 100.0), name="S4"),
             fm("extended2", SCH + (1e-5, 2e-7), name="E2"),
             fm("extended", SCH + (1e-7, 2e-9), name="E1"),
             fm("handbook2", (1.1, 1.2, 0.01, 0.002), name="HB2")]
    for enc in ("utf-16", "utf-8"):
        p = tmp_path / f"RT_{enc}.agf"
        glass.write_agf(p, picks + extra, encoding=enc)
        back = glass.read_agf(p)
        assert len(back) == len(picks) + len(extra)
        wl = np.linspace(0.4, 1.6, 25)
        for m in picks + extra:
            b = back[m.name]
            assert b.catalog == f"RT_{enc}".upper()
            assert glass.index_of(b, wl) == pytest.approx(glass.index_of(m, wl), abs=1e-13), m.name
    text = (tmp_path / "RT_utf-8.agf").read_text()
    assert "NM N-BK7 2 517642 1.516800 64.1" in text
    with pytest.raises(InputError, match="has no AGF number"):
        glass.write_agf(tmp_path / "x.agf", [fm("table", (0.4, 0.6, 1.5, 1.4))])


@pytest.mark.parametrize("body, match", [
    ("NM G1 x 517642 1.5 60\nCD 1 1 1 1 1 1\n", r"BAD\.agf:1: bad NM line"),
    ("NM G1 2 517642 1.5 60\nCD 1 0.01 zz 1 1 1\n", r"BAD\.agf:2: bad CD line"),
    ("CC hello\nCD 1 0.01 1 1 1 1\n", r"BAD\.agf:2: bad CD line.*before any NM"),
    ("NM G1 14 517642 1.5 60\nCD 1 0.01 1 1 1 1\n", r"BAD\.agf:1: glass 'G1' uses dispersion formula 14"),
    ("NM G1 2 517642 1.5 60\nLD 0.3 2.5\nNM G2 2 517642 1.5 60\nCD 1 0 0 0 0 0\n", r"BAD\.agf:1: glass 'G1' has no CD"),
    ("CC only a comment\n", r"no glasses"),
    ("NM G1 2 517642\n", r"BAD\.agf:1: bad NM line"),
])
def test_agf_errors_name_file_and_line(tmp_path, body, match):
    p = tmp_path / "BAD.agf"
    p.write_text(body)
    with pytest.raises(InputError, match=match):
        glass.read_agf(p)
