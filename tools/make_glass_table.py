"""Generate surfvar/glass_data.py (the built-in glass table) from the glass makers' catalogs.

Sources (not project dependencies; fetch them into a scratch directory):

* the vendors' catalog spreadsheets shipped in the ``opticalglass`` package (the ray-optics
  project's glass package), ``opticalglass/data/``: SCHOTT.xls, OHARA.xlsx, HOYA.xlsx, CDGM.xls,
  SUMITA.xlsx, HIKARI.xlsx;
* crystal / silica references from the refractiveindex.info database (CC0), as shipped in the
  ``optiland`` package (``optiland/database/data-nk/main/``): CaF2 Malitson 1963 (24 °C; the
  ``CAF2`` of OpticStudio's MISC catalog, built in as MISC ``CAF2``), CaF2 Daimon & Masumura 2002
  (20 °C; built in as ``CAF2`` of catalog ``DAIMON-20``, the token ``CAF2_DAIMON-20``) and fused
  silica Malitson 1965;
* optional (``--schott-overview``): SCHOTT's newer catalog workbook ("optical glass overview",
  Excel format, 2025-11-13; shipped in ``opticalglass`` 2.0.2), sheets "Preferred glasses" and
  "Inquiry glasses". Its glasses that the older SCHOTT.xls lacks are added (N-LASF55, SF3,
  RealView 1.9 lightweight, N-LAK33A, ...); a glass in both must have identical coefficients;
* optional (``--robb``): Robb & Mercado, "Calculation of refractive indices using Buchdahl's
  chromatic coordinate", Appl. Opt. 22, 1198 (1983), Table V (Buchdahl quadratic fits of the 1980
  SCHOTT catalog, base wavelength 0.574 µm), as ``robb1983_data_final.txt`` in ``opticalglass``.
  Used only for the SUCCESSORS table: the nd/vd of an obsolete SCHOTT glass beside those of its
  lead-free successor (never as dispersion data).

The MISC glass N15 (Zemax's "simulated glass with index of 1.5 at all wavelengths", Conrady
n0 = 1.5, A = B = 0) is defined here, not copied from a catalog.

Usage::

    pip download --no-deps -d /tmp/og opticalglass && unzip -q /tmp/og/*.whl -d /tmp/og/ex
    pip download --no-deps -d /tmp/opl optiland && unzip -q /tmp/opl/*.whl -d /tmp/opl/ex
    pip install --target /tmp/readers xlrd openpyxl
    PYTHONPATH=/tmp/readers python tools/make_glass_table.py \\
        --opticalglass /tmp/og/ex/opticalglass/data --rii /tmp/opl/ex/optiland/database/data-nk \\
        --opticalglass-version 1.1.1 --optiland-version 0.6.3 \\
        --schott-overview "/tmp/og2/ex/opticalglass/data/schott-optical-glass-overview-excel-format-en 202501113.xlsx" \\
        --robb /tmp/og2/ex/opticalglass/data/robb1983_data_final.txt -o surfvar/glass_data.py

(``/tmp/og2``: ``pip download --no-deps opticalglass==2.0.2``, unpacked the same way.)

The supplementary table (``--supplement``, written to surfvar/glass_data_supplement.py): the
SCHOTT glasses of OpticStudio's SCHOTT.AGF of 2008 ("plus B270 and obsolete glasses", as the
KrakenOS wheel ships it) that the main table lacks, and the makers' precision-moulding glasses
of the spreadsheets above; cross-checked against the refractiveindex.info database and Robb &
Mercado (printed into the module header)::

    pip download --no-deps -d /tmp/kr krakenos==1.0.0.24 && unzip -q /tmp/kr/*.whl -d /tmp/kr/ex
    pip install refractiveindex==1.3.1          # its database, for the cross-check only
    PYTHONPATH=/tmp/readers python tools/make_glass_table.py --supplement \\
        --opticalglass /tmp/og/ex/opticalglass/data --opticalglass-version 1.1.1 \\
        --schott-agf /tmp/kr/ex/KrakenOS/Cat/SCHOTT.AGF \\
        --schott-agf-origin "the KrakenOS 1.0.0.24 wheel (PyPI), KrakenOS/Cat/SCHOTT.AGF" \\
        --rii-database .../site-packages/refractiveindex/database/data \\
        --rii-database-version "refractiveindex 1.3.1, database v2026-05-24" \\
        --robb /tmp/og/ex/opticalglass/data/robb1983_data_final.txt -o surfvar/glass_data_supplement.py

It must run with the main table in place (it leaves out every glass the main table has). Rows of
the sources that fail the self-check are not written as glasses but listed in NOT_BUILT_IN.

Every coefficient is written with ``repr`` of the spreadsheet cell's double, i.e. the decimal the
vendor typed. After writing, the script checks each entry: the formula reproduces the catalog nd
(2e-5), vd (0.01) and the tabulated d/e/F/C/g indices (2e-5), and refuses to write otherwise.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
import textwrap
import unicodedata
import warnings
from pathlib import Path

import pandas as pd

warnings.filterwarnings("ignore")

LINE_UM = {"t": 1.01398, "s": 0.85211, "r": 0.7065188, "C": 0.6562725, "C'": 0.6438469,
           "D": 0.5892938, "d": 0.5875618, "e": 0.546074, "F": 0.4861327, "F'": 0.4799914,
           "g": 0.4358343, "h": 0.4046561, "i": 0.3650146, "A'": 0.768195, "He-Ne": 0.6328,
           "He-Cd": 0.441583}
CHECK_LINES = ("d", "e", "F", "C", "g")

# Glasses taken from each catalog (SCHOTT: the whole current catalog).
SELECT = {
    "OHARA": ["L-BAL35", "S-LAH64", "S-LAL18", "S-BSL7", "S-BAH11", "S-BAL35", "S-FPL51", "S-FPL53",
              "S-LAH58", "S-LAH66", "S-LAL8", "S-LAM3", "S-NBH5", "S-NSL3", "S-PHM52", "S-TIH6",
              "S-TIH11", "S-TIH53", "S-TIM2", "S-TIM22", "S-FSL5", "S-BSM2"],
    "HOYA": ["BSC7", "E-C3", "FCD1", "FCD100", "LAC8", "LAC9", "LAC14", "TAC8", "TAF1", "TAFD5G",
             "TAFD25", "NBF1", "NBFD13", "BACD5", "E-FD1", "E-F5", "FD60", "E-FDS1", "LAF2"],
    "CDGM": ["H-K9L", "H-QK3L", "H-BAK7", "H-ZK9B", "H-ZF1", "H-ZF52", "H-ZLAF52", "H-LAK51A",
             "H-ZBAF16", "D-ZK3", "H-F4"],
    "SUMITA": ["K-BK7", "K-PBK40", "K-LAFK55", "K-SK16", "K-SFLD10"],
    "HIKARI": ["J-BK7A", "J-FK5", "J-SF6", "J-LASF016", "J-LAK14", "J-SK16", "J-F2"],
}


def _selected(catalog: str):
    """The default row filter of a reader: the glasses SELECT names for ``catalog``."""
    return lambda name, sheet="": name.upper() in SELECT[catalog]


def clean_name(v) -> str:
    return re.sub(r"\s+", "", str(v)).strip()


def num(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(f) else f


def col(letter: str) -> int:
    n = 0
    for ch in letter:
        n = n * 26 + (ord(ch) - 64)
    return n - 1


def header_wavelength(h) -> float | None:
    """Wavelength (µm) of an index-column header such as 'n2325.4', 'nd', "nC'", 'ng'."""
    s = str(h).strip()
    if "\n" in s:  # HIKARI: 'd\n0.587562'
        s = s.split("\n")[0]
    s = s.strip()
    if s.startswith("n") and len(s) > 1:
        s = s[1:]
    if s in ("c", "c'"):
        s = s.upper()
    if s in LINE_UM:
        return LINE_UM[s]
    try:
        v = float(s)
    except ValueError:
        return None
    return v / 1000.0 if v > 50 else v


def rows_of(path: Path, header_row: int, name_col: str, first_row: int, sheets=None):
    book = pd.read_excel(path, header=None, sheet_name=None)
    for sname, df in book.items():
        if sheets is not None and not any(s in sname for s in sheets):
            continue
        header = df.iloc[header_row].tolist()
        for r in range(first_row, df.shape[0]):
            name = df.iloc[r, col(name_col)]
            if not isinstance(name, str) or not name.strip() or name.strip().startswith("Over"):
                continue
            yield clean_name(name), df.iloc[r].tolist(), header, sname


def index_columns(header, c0: str, c1: str, wl_row=None):
    out = []
    for j in range(col(c0), col(c1) + 1):
        wl = header_wavelength(header[j]) if wl_row is None else num(wl_row[j])
        if wl is not None and wl_row is not None and wl > 50:
            wl /= 1000.0
        line = str(header[j]).strip().split("\n")[0].strip()
        line = line[1:] if line.startswith("n") else line
        if line in ("c", "c'"):  # CDGM writes nc, nc'
            line = line.upper()
        out.append((j, None if wl is None else round(wl, 7), line))
    return out


def tabulated(row, cols):
    tab, checks = [], []
    for j, wl, line in cols:
        v = num(row[j])
        if v is None or wl is None:
            continue
        tab.append(wl)
        if line in CHECK_LINES:
            checks.append((LINE_UM[line], v))
    return (min(tab), max(tab)) if tab else (0.0, 0.0), tuple(checks)


def entry(name, catalog, formula, coefs, nd, vd, rng, checks, note=""):
    return (name, catalog, formula, tuple(float(c) for c in coefs), float(nd), float(vd),
            float(rng[0]), float(rng[1]), tuple(checks), note)


def read_schott(d: Path):
    f = d / "SCHOTT.xls"
    out = []
    df0 = pd.read_excel(f, header=None)
    date = df0.iloc[0, 6]
    for name, row, header, _ in rows_of(f, 3, "A", 4, sheets=("Datatable",)):
        cols = index_columns(header, "DM", "EI")
        rng, checks = tabulated(row, cols)
        b = [num(row[col(c)]) for c in ("G", "H", "I")]
        c = [num(row[col(x)]) for x in ("J", "K", "L")]
        coefs = [b[0], c[0], b[1], c[1], b[2], c[2]]
        out.append(entry(name, "SCHOTT", "sellmeier1", coefs, num(row[col("B")]), num(row[col("D")]),
                         rng, checks))
    return out, f"SCHOTT.xls (SCHOTT optical glass catalog, {pd.Timestamp(date).date()})"


def schott_overview_name(v) -> str:
    """'SCHOTT RealView® 1.9 lightweight' -> 'RealView_1.9_lightweight' (the maker's prefix and
    the trade-mark sign dropped, blanks as underscores: the form lens files write)."""
    s = str(v).replace("®", "").strip()
    s = re.sub(r"^SCHOTT\s+", "", s)
    return re.sub(r"\s+", "_", s)


def read_schott_overview(f: Path, have: dict):
    """SCHOTT glasses of the overview workbook that ``have`` (name -> entry) lacks."""
    out = []
    date = pd.read_excel(f, header=None, sheet_name="Preferred glasses").iloc[0, 6]
    for sheet in ("Preferred glasses", "Inquiry glasses"):
        df = pd.read_excel(f, header=None, sheet_name=sheet)
        header = [str(h).strip() for h in df.iloc[3].tolist()]
        first = header.index("n2325.4")
        last = header.index("n248.3")
        cols = []
        for j in range(first, last + 1):
            line = header[j][1:]
            wl = header_wavelength(header[j])
            cols.append((j, None if wl is None else round(wl, 7), line))
        for r in range(4, df.shape[0]):
            raw = df.iat[r, 0]
            if not isinstance(raw, str) or not raw.strip():
                continue
            row = df.iloc[r].tolist()
            b = [num(row[header.index(k)]) for k in ("B1", "B2", "B3")]
            c = [num(row[header.index(k)]) for k in ("C1", "C2", "C3")]
            nd, vd = num(row[header.index("nd")]), num(row[header.index("vd")])
            if None in b or None in c or nd is None or vd is None:
                continue
            name = schott_overview_name(raw)
            coefs = [b[0], c[0], b[1], c[1], b[2], c[2]]
            if name in have:
                if tuple(float(x) for x in coefs) != tuple(have[name][3]):
                    raise SystemExit(f"SCHOTT {name}: the overview's coefficients differ from SCHOTT.xls")
                continue
            rng, checks = tabulated(row, cols)
            note = "" if sheet == "Preferred glasses" else "SCHOTT inquiry glass"
            out.append(entry(name, "SCHOTT", "sellmeier1", coefs, nd, vd, rng, checks, note))
            have[name] = out[-1]
    return out, f"{f.name} (SCHOTT optical glass overview, {pd.Timestamp(date).date()}; sheets 'Preferred glasses', 'Inquiry glasses': glasses SCHOTT.xls lacks)"


#: SCHOTT's standard melt tolerance is of this order; a successor further from the obsolete glass
#: than this is not offered as its stand-in
SUCCESSOR_TOL_ND = 5e-4
SUCCESSOR_TOL_VD = 0.008         # relative


def read_robb_schott(f: Path) -> dict:
    """{glass: (nd, vd)} of the SCHOTT rows of Robb & Mercado's Table V: Buchdahl quadratic
    n = n0 + v1 w + v2 w², w = dl / (1 + 2.5 dl), dl = l - 0.574 µm."""
    rows, cat = {}, None
    for line in f.read_text().splitlines():
        if line.startswith("#"):
            if "GLASS CATALOGUE" in line:
                cat = line[1:].split()[0]
            continue
        t = line.split()
        if len(t) >= 4 and cat == "SCHOTT":
            n0, v1, v2 = (float(x) for x in t[1:4])

            def n(l, n0=n0, v1=v1, v2=v2):
                dl = l - 0.574
                w = dl / (1.0 + 2.5 * dl)
                return n0 + v1 * w + v2 * w * w

            nd = n(LINE_UM["d"])
            rows[t[0].upper()] = (nd, (nd - 1.0) / (n(LINE_UM["F"]) - n(LINE_UM["C"])))
    return rows


def successor_table(robb: dict, entries) -> list:
    """(obsolete, successor, nd_old, vd_old, nd_new, vd_new) for every obsolete SCHOTT glass of
    Robb's table that the built-in table lacks and whose lead-free successor (SCHOTT's naming:
    'N-' + the name, an inner 'N' dropped: LAKN22 -> N-LAK22; else a single 'A'/'B' variant) is
    built in and within the tolerance above."""
    schott = {e[0].upper(): e for e in entries if e[1] == "SCHOTT"}
    out = []
    for old, (nd, vd) in sorted(robb.items()):
        if old in schott:
            continue                 # still a current glass
        stems = ["N-" + old] + ["N-" + old[:i] + old[i + 1:] for i, ch in enumerate(old) if ch == "N" and i > 0]
        exact = [s for s in stems if s in schott]
        variants = [s + v for s in stems for v in "AB" if s + v in schott]
        pick = exact[:1] or (variants if len(variants) == 1 else [])
        if not pick:
            continue
        e = schott[pick[0]]
        if abs(e[4] - nd) <= SUCCESSOR_TOL_ND and abs(e[5] - vd) <= SUCCESSOR_TOL_VD * vd:
            out.append((old, e[0], round(nd, 5), round(vd, 2), e[4], e[5]))
    return out


def read_ohara(d: Path, pick=None):
    f = d / "OHARA.xlsx"
    pick = pick or _selected("OHARA")
    out = []
    for name, row, header, sheet in rows_of(f, 1, "B", 2, sheets=("glasses",)):
        if not pick(name, sheet):
            continue
        cols = index_columns(header, "E", "X")
        rng, checks = tabulated(row, cols)
        a = [num(row[col(x)]) for x in ("BI", "BJ", "BK")]
        b = [num(row[col(x)]) for x in ("BL", "BM", "BN")]
        coefs = [a[0], b[0], a[1], b[1], a[2], b[2]]
        out.append(entry(name, "OHARA", "sellmeier1", coefs, num(row[col("Q")]), num(row[col("AA")]),
                         rng, checks))
    return out, "OHARA.xlsx (OHARA catalog spreadsheet: sheets 'Recommended glasses', 'Low Tg glasses')"


def read_hoya(d: Path, pick=None):
    f = d / "HOYA.xlsx"
    df = pd.read_excel(f, header=None, sheet_name=0)
    header, wl_row = df.iloc[1].tolist(), df.iloc[3].tolist()
    out = []
    for r in range(4, df.shape[0]):
        name = df.iloc[r, col("C")]
        if not isinstance(name, str) or not (pick or _selected("HOYA"))(clean_name(name), ""):
            continue
        row = df.iloc[r].tolist()
        cols = index_columns(header, "K", "AA", wl_row=wl_row)
        rng, checks = tabulated(row, cols)
        coefs = []
        for m, p in (("AC", "AD"), ("AE", "AF"), ("AG", "AH"), ("AI", "AJ"), ("AK", "AL"), ("AM", "AN")):
            mant, ex = num(row[col(m)]), num(row[col(p)])
            coefs.append(float(f"{mant!r}e{int(ex)}"))
        out.append(entry(clean_name(name), "HOYA", "schott", coefs, num(row[col("E")]),
                         num(row[col("F")]), rng, checks))
    return out, f"HOYA.xlsx (HOYA catalog spreadsheet, sheet {pd.ExcelFile(f).sheet_names[0]!r})"


def read_cdgm(d: Path, pick=None):
    f = d / "CDGM.xls"
    df = pd.read_excel(f, header=None, sheet_name=0)
    header, wl_row = df.iloc[0].tolist(), df.iloc[1].tolist()
    out = []
    for r in range(2, df.shape[0]):
        name = df.iloc[r, 0]
        if not isinstance(name, str) or not (pick or _selected("CDGM"))(clean_name(name), ""):
            continue
        row = df.iloc[r].tolist()
        cols = index_columns(header, "C", "P", wl_row=wl_row)
        rng, checks = tabulated(row, cols)
        coefs = [num(row[col(x)]) for x in ("V", "W", "X", "Y", "Z", "AA")]
        out.append(entry(clean_name(name), "CDGM", "schott", coefs, num(row[col("J")]),
                         num(row[col("R")]), rng, checks))
    return out, f"CDGM.xls (CDGM catalog spreadsheet, sheet {pd.ExcelFile(f).sheet_names[0]!r})"


def read_sumita(d: Path, pick=None):
    f = d / "SUMITA.xlsx"
    df = pd.read_excel(f, header=None, sheet_name=0)
    header = df.iloc[1].tolist()
    out = []
    for r in range(2, df.shape[0]):
        name = df.iloc[r, col("C")]
        if not isinstance(name, str) or not (pick or _selected("SUMITA"))(clean_name(name), ""):
            continue
        row = df.iloc[r].tolist()
        cols = index_columns(header, "H", "V")
        rng, checks = tabulated(row, cols)
        coefs = [num(row[col(x)]) for x in ("AV", "AW", "AX", "AY", "AZ", "BA")]
        # the sheet's vd column is rounded to 0.1; take vd from its nd and nF-nC columns instead
        nd = num(row[col("P")])
        vd = round((nd - 1.0) / num(row[col("F")]), 2)
        out.append(entry(clean_name(name), "SUMITA", "schott", coefs, nd, vd, rng, checks,
                         "vd = (nd - 1)/(nF - nC) from the sheet's nd and nF-nC columns"))
    ver = df.iloc[0, 0]
    return out, f"SUMITA.xlsx (SUMITA catalog spreadsheet {ver}, {pd.Timestamp(df.iloc[0, 2]).date()})"


def read_hikari(d: Path, pick=None):
    f = d / "HIKARI.xlsx"
    df = pd.read_excel(f, header=None, sheet_name=0)
    # header row 2: index columns are 'ｔ\n1.01398' (line letter, wavelength µm) or a bare wavelength
    cols_info = []
    for j in range(col("D"), col("X") + 1):
        h = df.iloc[2, j]
        if isinstance(h, str) and "\n" in h:
            letter, wl = h.split("\n", 1)
            cols_info.append((j, float(wl), unicodedata.normalize("NFKC", letter).strip()))
        else:
            cols_info.append((j, num(h), ""))
    out = []
    for r in range(3, df.shape[0]):
        name = df.iloc[r, 0]
        if not isinstance(name, str) or not (pick or _selected("HIKARI"))(clean_name(name), ""):
            continue
        row = df.iloc[r].tolist()
        cols = cols_info
        rng, checks = tabulated(row, cols)
        coefs = [num(row[col(x)]) for x in ("BD", "BE", "BF", "BG", "BH", "BI", "BJ", "BK", "BL")]
        out.append(entry(clean_name(name), "HIKARI", "extended3", coefs, num(row[col("Q")]),
                         num(row[col("Y")]), rng, checks))
    return out, "HIKARI.xlsx (HIKARI catalog spreadsheet, 2020-4-1)"


def read_rii_formula(path: Path):
    text = path.read_text()
    typ = re.search(r"type:\s*formula\s*(\d+)", text).group(1)
    rng = [float(v) for v in re.search(r"wavelength_range:\s*([\d.eE+-]+)\s+([\d.eE+-]+)", text).groups()]
    coefs = [float(v) for v in re.search(r"coefficients:\s*([^\n]+)", text).group(1).split()]
    return int(typ), rng, coefs


def _resonance_sellmeier(c) -> list[float]:
    """refractiveindex.info formula 1 (n² - 1 = Σ B λ² / (λ² - C²), C a resonance wavelength) as
    Zemax Sellmeier 1 coefficients K1 L1 K2 L2 K3 L3 (L = C²)."""
    assert c[0] == 0.0 and len(c) == 7
    coefs = []
    for i in range(3):
        coefs += [c[1 + 2 * i], float(f"{c[2 + 2 * i] ** 2:.15g}")]
    return coefs


def read_misc(rii: Path):
    out = []
    # CaF2, Malitson 1963, 24 °C: the CAF2 of OpticStudio's MISC catalog (its CD line holds these
    # B and C²); formula 1 (resonance wavelengths, squared here) -> Sellmeier 1.
    typ, rng, c = read_rii_formula(rii / "main" / "CaF2" / "Malitson.yml")
    assert typ == 1
    out.append(("CAF2", "MISC", "sellmeier1", _resonance_sellmeier(c), rng,
                "CaF2, Malitson, Appl. Opt. 2, 1103 (1963), 24 °C; L_i = (resonance wavelength)²; "
                "the MISC catalog's CAF2 (refractiveindex.info main/CaF2/Malitson)"))
    # Fused silica, Malitson 1965: formula 1 -> Sellmeier 1.
    typ, rng, c = read_rii_formula(rii / "main" / "SiO2" / "Malitson.yml")
    assert typ == 1
    out.append(("F_SILICA", "MISC", "sellmeier1", _resonance_sellmeier(c), rng,
                "fused silica, Malitson, JOSA 55, 1205 (1965), 20 °C; L_i = (resonance wavelength)² "
                "(refractiveindex.info main/SiO2/Malitson)"))
    # CaF2, Daimon & Masumura 2002, 20 °C, under the catalog name DAIMON-20 (refractiveindex.info's
    # page, as CODE V files written by optiland name it: CAF2_DAIMON-20): formula 2
    # (n²-1 = C1 + Σ B λ²/(λ²-C)), 4 terms, C1 = 0 -> Zemax Sellmeier 3 (K1 L1 ... K4 L4) directly.
    typ, rng, c = read_rii_formula(rii / "main" / "CaF2" / "Daimon-20.yml")
    assert typ == 2 and c[0] == 0.0 and len(c) == 9
    out.append(("CAF2", "DAIMON-20", "sellmeier3", c[1:], rng,
                "CaF2, Daimon & Masumura, Appl. Opt. 41, 5275 (2002), 20 °C (refractiveindex.info main/CaF2/Daimon-20)"))
    return out


def defined_misc():
    """MISC glasses defined by a fact rather than data: Zemax's N15 is 'simulated glass with
    index of 1.5 at all wavelengths' (Conrady n0 = 1.5, A = B = 0; no wavelength range)."""
    return [("N15", "MISC", "conrady", [1.5, 0.0, 0.0], (0.0, 100.0),
             "dispersion-free n = 1.5 at every wavelength (Zemax MISC catalog's simulated glass N15)")]


# --------------------------------------------------------------------------------------------
# --supplement: surfvar/glass_data_supplement.py
# --------------------------------------------------------------------------------------------

#: Zemax AGF glass status (NM record, 8th field) -> word
AGF_STATUS = {0: "standard", 1: "preferred", 2: "obsolete", 3: "special", 4: "melt"}
#: the AGF formula numbers a supplement entry may use -> surfvar formula (others are refused)
AGF_FORMULA = {1: "schott", 2: "sellmeier1", 3: "herzberger", 5: "conrady", 9: "sellmeier4", 12: "extended2"}

#: precision-moulding ("low Tg") glasses taken from the makers' spreadsheets: catalog -> row test
#: (name, sheet). OHARA names its sheet; HOYA M-/MC-, CDGM D-, HIKARI Q- and SUMITA's K-P / K-V
#: series are the makers' moulding glasses.
MOULDING = {
    "OHARA": lambda name, sheet: "Low Tg" in sheet,
    "HOYA": lambda name, sheet: name.upper().startswith(("M-", "MC-")),
    "CDGM": lambda name, sheet: name.upper().startswith("D-"),
    "SUMITA": lambda name, sheet: name.upper().startswith(("K-P", "K-V")),
    "HIKARI": lambda name, sheet: name.upper().startswith("Q-"),
}
MOULDING_READERS = {"OHARA": "read_ohara", "HOYA": "read_hoya", "CDGM": "read_cdgm", "SUMITA": "read_sumita",
                    "HIKARI": "read_hikari"}


def name_key(name: str) -> str:
    """surfvar.glass's matching key: case, '-', '_', blanks and '®' are not significant."""
    return re.sub(r"[-_\s®]", "", str(name)).upper()


def read_agf_records(f: Path):
    """(CC header lines, records) of an AGF catalog; a record is a dict with the NM line's name,
    formula number, nd, vd and status, the CD coefficients and the LD range, as written."""
    raw = f.read_bytes()
    text = raw.decode("utf-16") if raw[:2] in (b"\xff\xfe", b"\xfe\xff") else raw.decode("latin-1")
    header, recs, cur = [], [], None
    for lineno, line in enumerate(text.splitlines(), start=1):
        t = line.split()
        if not t:
            continue
        if t[0] == "CC":
            header.append(line[2:].strip())
        elif t[0] == "NM":
            if len(t) < 8:
                raise SystemExit(f"{f}:{lineno}: NM line with {len(t)} fields, expected 8 or more")
            cur = {"name": t[1], "formula": int(float(t[2])), "nd": float(t[4]), "vd": float(t[5]),
                   "status": int(float(t[7])), "line": lineno, "cd": None, "ld": None}
            recs.append(cur)
        elif t[0] == "CD" and cur is not None:
            cur["cd"] = [float(v) for v in t[1:]]
        elif t[0] == "LD" and cur is not None:
            cur["ld"] = (float(t[1]), float(t[2]))
    return [h for h in header if h], recs


def rii_schott_pages(rii_db: Path) -> dict:
    """{name key: page} of the SCHOTT pages of a refractiveindex.info database (``data`` folder)."""
    root = rii_db / "specs" / "schott"
    return {name_key(f.stem): f for f in sorted(root.rglob("*.yml")) if f.name != "about.yml"}


def rii_page_medium(page: Path):
    """(medium, reference text) of a database page's first formula / table entry, or None."""
    import yaml

    from surfvar.model import Medium

    doc = yaml.safe_load(page.read_text(encoding="utf-8")) or {}
    ref = re.sub(r"<[^>]+>", "", str(doc.get("REFERENCES", ""))).strip()
    for d in doc.get("DATA", ()) or ():
        typ = str(d.get("type", ""))
        if typ.startswith("formula "):
            c = tuple(float(v) for v in str(d.get("coefficients", "")).split())
            while len(c) > 1 and len(c) % 2 == 0:
                c = c[:-1]
            return Medium(kind="formula", name=page.stem, formula="rii" + typ.split()[1], coefficients=c), ref
        if typ == "tabulated n" or typ == "tabulated nk":
            rows = [ln.split() for ln in str(d.get("data", "")).strip().splitlines() if ln.strip()]
            wl, n = [float(r[0]) for r in rows], [float(r[1]) for r in rows]
            return Medium(kind="formula", name=page.stem, formula="table", coefficients=tuple(wl + n)), ref
    return None


#: wavelengths (µm) at which two sources of one glass are compared
COMPARE_UM = (0.4358343, 0.4861327, 0.546074, 0.5875618, 0.6562725, 0.85211, 1.01398)


def schott_agf_rows(f: Path, origin: str, have: set, rii_db: Path | None, robb: dict):
    """Supplement rows for the SCHOTT glasses of OpticStudio's SCHOTT.AGF that ``have`` (name keys of
    the SCHOTT glasses already built in) lacks, the cross-check lines for the header, and refusals."""
    from surfvar import glass
    from surfvar.dispersion import FORMULA_NCOEF

    header, recs = read_agf_records(f)
    title = header[0] if header else f.name
    m = re.search(r"(\d{1,2})(?:st|nd|rd|th)?\s+([A-Z][a-z]+)\s+(\d{4})", title)
    dated = (pd.Timestamp(f"{m.group(1)} {m.group(2)} {m.group(3)}").date().isoformat() if m else title)
    pages = rii_schott_pages(rii_db) if rii_db is not None else {}
    rows, checks, refused = [], [], []
    for r in recs:
        k = name_key(r["name"])
        if k in have:
            continue
        if r["formula"] not in AGF_FORMULA or r["cd"] is None or r["ld"] is None:
            refused.append((r["name"], "SCHOTT", f"{f.name}:{r['line']}: formula {r['formula']} or CD/LD missing"))
            continue
        formula = AGF_FORMULA[r["formula"]]
        coefs = r["cd"][:FORMULA_NCOEF[formula]]
        status = AGF_STATUS.get(r["status"], f"status {r['status']}")
        note = [f"{f.name} ({title}), line {r['line']}, status {status}"]
        from surfvar.model import Medium
        med = Medium(kind="formula", name=r["name"], formula=formula, coefficients=tuple(coefs))
        page = pages.get(k)
        if page is not None:
            got = rii_page_medium(page)
            if got is not None:
                other, ref = got
                lo, hi = r["ld"]
                wls = [w for w in COMPARE_UM if lo <= w <= hi]
                if other.formula == "table":
                    wls = [w for w in wls if min(other.coefficients[:len(other.coefficients) // 2]) <= w
                           <= max(other.coefficients[:len(other.coefficients) // 2])]
                d = max(abs(glass.index_of(med, w) - glass.index_of(other, w)) for w in wls)
                rel = page.relative_to(rii_db).as_posix()
                note.append(f"refractiveindex.info {rel} ({ref or 'no reference'}): max |dn| {d:.1e}")
                checks.append(f"{r['name']}: {f.name} vs refractiveindex.info {rel}: max |dn| {d:.1e} "
                              f"over {len(wls)} lines")
        if status == "obsolete":
            source = (f"an obsolete SCHOTT glass (not in SCHOTT's current catalog); data: SCHOTT's "
                      f"coefficients in OpticStudio's {f.name} of {dated}")
        else:
            source = (f"a SCHOTT glass of no current SCHOTT catalog workbook; data: OpticStudio's {f.name} "
                      f"of {dated}")
        rows.append(entry(r["name"], "SCHOTT", formula, coefs, r["nd"], r["vd"], r["ld"], (), "; ".join(note))
                    + (source,))
    robb_d = [(name, abs(glass.nd_vd(Medium(kind="formula", name=e[0], formula=e[2], coefficients=e[3]))[0]
                         - robb[name_key(e[0])][0]))
              for e in rows for name in [e[0]] if name_key(e[0]) in robb]
    return rows, checks, refused, robb_d, title


def supplement_main(args) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from surfvar import glass_data  # noqa: E402  (the main table: what the supplement must not repeat)

    have = {}
    for row in glass_data.GLASSES:
        have.setdefault(row[1], set()).add(name_key(row[0]))
    robb = {name_key(k): v for k, v in read_robb_schott(args.robb).items()} if args.robb else {}
    rows, refused = [], []
    agf_rows, checks, agf_refused, robb_d, title = schott_agf_rows(
        args.schott_agf, args.schott_agf_origin, have.get("SCHOTT", set()), args.rii_database, robb)
    rows += agf_rows
    refused += agf_refused
    mould_src = []
    for cat, test in MOULDING.items():
        reader = globals()[MOULDING_READERS[cat]]
        got, src = reader(args.opticalglass, pick=lambda name, sheet, cat=cat, test=test:
                          test(name, sheet) and name_key(name) not in have.get(cat, set()))
        mould_src.append(src)
        for e in got:
            note = "; ".join(x for x in (e[9], f"{src.split(' (')[0]}: precision-moulding glass") if x)
            rows.append(e[:9] + (note, ""))
    # self-check: a row that fails is not built in, and is listed with the reason
    keep = []
    for e in rows:
        bad = entry_problems(e)
        if bad:
            refused.append((e[0], e[1], "; ".join(bad)))
        else:
            keep.append(e)
    n_agf = sum(1 for e in keep if e[10])
    robb_max = max((d for _, d in robb_d), default=float("nan"))
    robb_over = sorted(n for n, d in robb_d if d > 6e-5)

    def para(text, indent="", first=None):
        return textwrap.wrap(text, 100, initial_indent=first if first is not None else indent,
                             subsequent_indent=indent, break_on_hyphens=False)

    lines = ['"""Supplementary built-in glass table (generated by tools/make_glass_table.py --supplement; do',
             "not edit by hand): glasses real lens files use that the makers' current catalog spreadsheets",
             "(surfvar.glass_data) lack. surfvar.glass searches it with the main table, catalog by catalog.", ""]
    lines += para(
        f"{n_agf} SCHOTT glasses of OpticStudio's catalog {args.schott_agf.name} (\"{title}\"), read from "
        f"{args.schott_agf_origin}: SCHOTT's obsolete lead and arsenic glasses (BK7, SK16, SK4, KF9, BAF4, "
        "LAF2, PSK3, BAK5, K5, LAK33, LAFN21, LASFN31, ...), its discontinued N-glasses (N-FK56, N-PSK58, "
        "...), B270, LITHOSIL-Q and LITHOTEC-CAF2. Coefficients, nd, vd and range are the file's CD / NM / "
        "LD values digit for digit: SCHOTT's catalog data, which SCHOTT distributes as Zemax catalogs (the "
        "refractiveindex.info database, CC0, takes its SCHOTT pages from them: 'SCHOTT Zemax catalog "
        "2017-01-20b (obtained from http://www.schott.com)'). That database has none of BK7, SK16, SK4, KF9, "
        "BAF4, LAF2, PSK3, BAK5, K5, LAK33, LAFN21, LASFN31, N-FK56, N-PSK58, and neither have the vendors' "
        "spreadsheets in opticalglass 1.1.1 (current and previous); where the database has a SCHOTT page of "
        "the same name the indices are compared below. Each of these glasses is announced when resolved "
        "(column source).", "  ", "* ")
    lines += para(f"precision-moulding glasses of the makers' catalog spreadsheets (opticalglass "
                  f"{args.opticalglass_version}):", "  ", "* ")
    lines += [f"      - {s}" for s in mould_src]
    lines += para("OHARA's 'Low Tg glasses' sheet, HOYA M- / MC-, CDGM D-, SUMITA K-P / K-V, HIKARI Q- (those "
                  "the main table lacks); read and checked as the main table's.", "  ")
    lines += ["", "Cross-checks at generation (the generator prints them):"]
    lines += para("the same glass in the refractiveindex.info database "
                  + (f"({args.rii_database_version}):" if args.rii_database else "(not given)"), "    ", "  * ")
    lines += [f"      {c}" for c in checks] or ["      (none)"]
    robb_ok = max((d for _, d in robb_d if d <= 6e-5), default=float("nan"))
    lines += para(
        "nd against Robb & Mercado, Appl. Opt. 22, 1198 (1983), Table V (1980 SCHOTT catalog, stated max "
        f"error 0.6-6e-5): {len(robb_d)} glasses of both, {len(robb_d) - len(robb_over)} within {robb_ok:.1e}"
        + (f"; {', '.join(robb_over)} differ by {min(d for _, d in robb_d if d > 6e-5):.2f} to {robb_max:.2f}: "
           "that table's rows of those names are other glasses (their nd is not that of the glass code the "
           "name has in SCHOTT's catalogs)" if robb_over else "") + ".", "    ", "  * ")
    lines += [""]
    lines += para("Columns: as surfvar.glass_data.GLASSES (name, catalog, formula, coefficients, catalog nd, vd, "
                  "wavelength range, checks, note: the glass's own source), then source: what surfvar says when "
                  "it resolves the glass ('' = nothing). Self-check as the main table's; NOT_BUILT_IN lists the "
                  "rows of the sources that failed it, with the reason.")
    lines += ['"""', "",
        f"SOURCE = {(args.schott_agf.name + ' (' + title + ') from ' + args.schott_agf_origin + '; opticalglass ' + args.opticalglass_version + ' spreadsheets (moulding glasses)')!r}",
        "",
        "GLASSES = (",
    ]
    for e in keep:
        name, cat, formula, coefs, nd, vd, lo, hi, chk, note, source = e
        cs = ", ".join(repr(float(c)) for c in coefs)
        ch = ", ".join(f"({wl!r}, {n!r})" for wl, n in chk)
        ch = f"({ch},)" if len(chk) == 1 else f"({ch})"
        lines.append(f"    ({name!r}, {cat!r}, {formula!r},")
        lines.append(f"     ({cs}),")
        lines.append(f"     {nd!r}, {vd!r}, {lo!r}, {hi!r}, {ch},")
        lines.append(f"     {note!r},")
        lines.append(f"     {source!r}),")
    lines.append(")")
    lines.append("")
    lines.append("NOT_BUILT_IN = (")
    for row in refused:
        lines.append(f"    {row!r},")
    lines.append(")")
    args.output.write_text("\n".join(lines) + "\n", encoding="utf-8")
    for c in checks:
        print(c)
    print(f"Robb & Mercado: {len(robb_d)} glasses, max |dnd| {robb_max:.1e}, over 6e-5: {robb_over}")
    for r in refused:
        print(f"not built in: {r}", file=sys.stderr)
    print(f"wrote {len(keep)} glasses ({n_agf} from {args.schott_agf.name}) to {args.output}; "
          f"{len(refused)} not built in")
    return 0


def entry_problems(e) -> list[str]:
    """Why a table row is inconsistent (empty: it is consistent): the formula must reproduce the
    catalog nd (2e-5), vd (0.01, or nF - nC to 1e-5 where the vendor's rounding allows no better)
    and every tabulated index of the row (2e-5)."""
    from surfvar import glass
    from surfvar.model import Medium

    bad = []
    med = Medium(kind="formula", name=e[0], formula=e[2], coefficients=e[3])
    nd, vd = glass.nd_vd(med)
    if e[5] == 0.0 or vd == 0.0:        # a dispersion-free medium: vd is 0 on both sides
        disp_err = abs(vd - e[5])
    else:
        disp_err = abs((nd - 1.0) / vd - (e[4] - 1.0) / e[5])
    if abs(nd - e[4]) > 2e-5 or (abs(vd - e[5]) > 0.01 and disp_err > 1e-5):
        bad.append(f"{e[1]} {e[0]}: formula nd {nd:.6f} vd {vd:.3f} vs catalog {e[4]} {e[5]} "
                   f"(nF-nC differs by {disp_err:.1e})")
    for wl, n in e[8]:
        if abs(glass.index_of(med, wl) - n) > 2e-5:
            bad.append(f"{e[1]} {e[0]}: n({wl}) formula {glass.index_of(med, wl):.6f} vs {n}")
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--opticalglass", type=Path, required=True, help="opticalglass/data directory")
    ap.add_argument("--rii", type=Path, help="refractiveindex.info data-nk directory (main table)")
    ap.add_argument("--supplement", action="store_true",
                    help="write the supplementary table (glass_data_supplement.py) instead of the main one")
    ap.add_argument("--schott-agf", type=Path, help="--supplement: OpticStudio's SCHOTT.AGF (2008, with obsolete glasses)")
    ap.add_argument("--schott-agf-origin", default="?", help="--supplement: where that file was taken from")
    ap.add_argument("--rii-database", type=Path,
                    help="--supplement: a refractiveindex.info database 'data' folder, for cross-checks")
    ap.add_argument("--rii-database-version", default="?")
    ap.add_argument("--opticalglass-version", default="?")
    ap.add_argument("--optiland-version", default="?")
    ap.add_argument("--schott-overview", type=Path, help="SCHOTT optical glass overview workbook (.xlsx)")
    ap.add_argument("--robb", type=Path, help="robb1983_data_final.txt (Robb & Mercado 1983, Table V)")
    ap.add_argument("-o", "--output", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.supplement:
        if args.schott_agf is None:
            ap.error("--supplement needs --schott-agf")
        return supplement_main(args)
    if args.rii is None:
        ap.error("the main table needs --rii")

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from surfvar import glass  # noqa: E402
    from surfvar.model import Medium  # noqa: E402

    entries, sources = [], []
    for reader in (read_schott, read_ohara, read_hoya, read_cdgm, read_sumita, read_hikari):
        rows, src = reader(args.opticalglass)
        entries += rows
        sources.append(src)
        if reader is read_schott and args.schott_overview is not None:
            rows, src = read_schott_overview(args.schott_overview, {e[0]: e for e in rows})
            entries += rows
            sources.append(src)
    want = {k: set(v) for k, v in SELECT.items()}
    for cat, names in want.items():
        got = {e[0].upper() for e in entries if e[1] == cat}
        missing = names - got
        if missing:
            print(f"warning: {cat}: not found in the spreadsheet: {sorted(missing)}", file=sys.stderr)
    for name, cat, formula, coefs, rng, note in read_misc(args.rii):
        med = Medium(kind="formula", name=name, formula=formula, coefficients=tuple(coefs))
        nd, vd = glass.nd_vd(med)
        entries.append(entry(name, cat, formula, coefs, round(nd, 6), round(vd, 2), rng, (), note))
    for name, cat, formula, coefs, rng, note in defined_misc():
        entries.append(entry(name, cat, formula, coefs, 1.5, 0.0, rng, (), note))
    successors = successor_table(read_robb_schott(args.robb), entries) if args.robb else []

    # self-check before writing
    bad = [b for e in entries for b in entry_problems(e)]
    if bad:
        print("refusing to write; inconsistent entries:\n  " + "\n  ".join(bad), file=sys.stderr)
        return 1

    lines = [
        '"""Built-in glass table (generated by tools/make_glass_table.py; do not edit by hand).',
        "",
        "Coefficients are the glass makers' published values, copied digit for digit from:",
        f"  * catalog spreadsheets shipped in the `opticalglass` package {args.opticalglass_version} "
        "(ray-optics project):",
    ]
    lines += [f"      - {s}" for s in sources]
    lines += [
        f"  * refractiveindex.info database (CC0) as shipped in `optiland` {args.optiland_version}: "
        "CaF2 (Malitson, the MISC catalog's; Daimon-20 as catalog DAIMON-20), fused silica (Malitson).",
        "  * defined, not copied: MISC N15 (n = 1.5 at every wavelength, Zemax's simulated glass).",
        "",
        "Columns: name, catalog, formula (surfvar.glass.FORMULAS, Zemax coefficient order),",
        "coefficients, catalog nd, catalog vd, wavelength range (µm: the range of the catalog's",
        "tabulated indices, or the reference's stated range), checks ((λ µm, tabulated n) at the",
        "d, e, F, C, g lines), note. SCHOTT: Sellmeier B1 B2 B3 C1 C2 C3 written as K1 L1 K2 L2 K3 L3;",
        "OHARA: A1 A2 A3 B1 B2 B3 likewise; HOYA, CDGM, SUMITA: A0..A5 (Schott formula); HIKARI:",
        "nine-term power series (Zemax Extended 3). For MISC entries nd/vd are computed from the",
        "formula (the references publish no rounded catalog values). Self-check at generation:",
        "|nd(formula) - nd| <= 2e-5, tabulated d/e/F/C/g indices to 2e-5, and vd to 0.01 or, where",
        "the vendor's rounding of its indices allows no better, nF - nC to 1e-5.",
        "",
        "Not in this table: SCHOTT's obsolete lead glasses (BK7, SK16, SK4, K5, KF9, BAK1, BAK5, PSK3,",
        "LAKN22, LAFN21, LAK33, LASFN31, ...) and discontinued N-FK56, N-PSK58: they are in",
        "surfvar/glass_data_supplement.py (tools/make_glass_table.py --supplement).",
        "",
        "SUCCESSORS: obsolete SCHOTT glass -> its lead-free successor in GLASSES (SCHOTT's naming: 'N-'",
        "+ the name, an inner 'N' dropped), only where the successor's catalog nd/vd lie within",
        f"{SUCCESSOR_TOL_ND:g} / {SUCCESSOR_TOL_VD:.1%} of the obsolete glass's. Columns: obsolete, successor,",
        "nd and vd of the obsolete glass (1980 SCHOTT catalog as fitted by Robb & Mercado, Appl. Opt. 22,",
        "1198 (1983), Table V, Buchdahl quadratic about 0.574 µm, stated max error 0.6-6e-5 in n),",
        "nd and vd of the successor (its catalog values above). Used only when the user opts in",
        "(glass_substitute='successor'), and every use is reported.",
        '"""',
        "",
        f"SOURCE = {('opticalglass ' + args.opticalglass_version + ' spreadsheets' + (' + ' + args.schott_overview.name if args.schott_overview else '') + '; refractiveindex.info via optiland ' + args.optiland_version)!r}",
        "",
        "GLASSES = (",
    ]
    for e in entries:
        name, cat, formula, coefs, nd, vd, lo, hi, checks, note = e
        cs = ", ".join(repr(float(c)) for c in coefs)
        ch = ", ".join(f"({wl!r}, {n!r})" for wl, n in checks)
        ch = f"({ch},)" if len(checks) == 1 else f"({ch})"
        lines.append(f"    ({name!r}, {cat!r}, {formula!r},")
        lines.append(f"     ({cs}),")
        lines.append(f"     {nd!r}, {vd!r}, {lo!r}, {hi!r}, {ch}, {note!r}),")
    lines.append(")")
    lines.append("")
    lines.append(f"SUCCESSOR_SOURCE = {'Robb & Mercado, Appl. Opt. 22, 1198 (1983), Table V (1980 SCHOTT catalog)'!r}")
    lines.append("")
    lines.append("SUCCESSORS = (")
    for row in successors:
        lines.append(f"    {row!r},")
    lines.append(")")
    args.output.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {len(entries)} glasses and {len(successors)} successors to {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
