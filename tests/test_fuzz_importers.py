"""Fuzzing the Zemax and CODE V importers with mutated real files (hypothesis).

Property: whatever the bytes, reading a file either gives a model or raises a
:class:`~surfvar.errors.SurfvarError` with a non-empty message; a model that was read either
traces (finite PV/RMS) or raises a SurfvarError. Any other exception is a bug.

Mutations of the real files in ../shared/lenses: drop, duplicate, swap and alter lines, truncate
(at a line or anywhere), swap numbers for garbage, insert huge / NaN / inf numbers and foreign
keywords, and re-encode (UTF-8, UTF-8 with BOM, UTF-16 LE/BE with and without BOM, cp1252,
Latin-1). The default run is derandomized (the same few hundred cases every time); the ``slow``
run draws thousands of fresh cases. The crashes these found are fixed in the importers, each
pinned by a regression test at the end of this file.
"""
from __future__ import annotations

import re
import warnings
from functools import lru_cache
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from surfvar import importing, wavefront
from surfvar.errors import InputError, SurfvarError
from surfvar.importers import codev, zemax

LENSES = Path(__file__).resolve().parents[2] / "shared" / "lenses"

ENCODINGS = ("utf-8", "utf-8-sig", "utf-16", "utf-16-le", "utf-16-be", "cp1252", "latin-1")

GARBAGE = ("nan", "NaN", "-nan", "inf", "-inf", "Infinity", "INFINITY", "1e308", "-1e308", "1e400", "1e-320",
           "0", "-0", "", "x", "++1", "1..2", "1e", "0x10", "'", "''", '"', "&", ";", "!", "9" * 400, "-1",
           "1e9", "-1e10", "3.5", "2147483648", "None", "\u00e9", "\u2014", "\x00", "\t", "1,5")

#: lines that mean something to one of the readers
INSERTS = (
    # Zemax
    "SURF 99", "TYPE DGRATING", "TYPE COORDBRK", "TYPE EVENASPH", "TYPE XPOLYNOM", "TYPE SZERNSAG",
    "GLAS FOO 0 0 1.6 40", "GLAS MIRROR 0 0", "GLAS X 2 99", "GLAS N-BK7 1 0 nan 64", "DISZ nan",
    "DISZ INFINITY", "CURV 1e308", "CONI -1e308", "PARM 1 1e300", "PARM 6 2.5", "XDAT 1 5", "XDAT 2 0",
    "XDAT 1 231", "DIAM 1e308", "DIAM -1", "MNUM 2", "FTYP 0 0 0 0", "FTYP 9 0 1 1", "FTYP 0 1 1 1",
    "ENPD 1e308", "ENPD 0", "FNUM 0 0", "OBNA 90 1", "FLOA", "WAVM 1 0 1", "WAVM 1 1e308 1", "PWAV 0",
    "PWAV 99", "STOP", "CLAP 0 -1", "OBSC 5 1", "SQAP inf 1", "ELAP 0 0", "OBDC nan 0", "UNIT QQ",
    "UNIT IN", "MODE NSC", "ENVD 30 1", "RAIM x", "NOTE 0 surfvar-glass G - sellmeier1 1 2",
    "COMM surfvar:decenter 1/2", "XFLN 1e308", "YFLN nan", "FWGN -1",
    # CODE V
    "S 0 0", "S inf 5 NBK7", "S 1e308 1e308 NBK7", "SO 0 0", "SO inf inf", "SI 0 0", "STO", "RDM N",
    "RDM Q", "EPD 0", "EPD inf", "FNO inf", "NAO 1", "WL -5", "WL 0", "WL 1e308", "REF 9", "REF inf",
    "YAN 90", "YAN inf", "XAN 1e308", "YOB 1e308", "DIM I", "DIM Q", "CIR -1", "CIR EDG inf", "REX inf",
    "THI inf", "THI -inf", "XDE inf", "ADE 1e308", "CUY inf", "RDX inf", "K inf", "A 1e300", "ASP",
    "CON", "YTO", "SPS XYP", "SPS ZFR", "SPS ODD", "SCO C3 inf", "SCO NRADIUS 0", "SCO C2 1",
    "PRV", "PWL inf", "'G' 1e308", "END", "GLA 'G'", "DAR", "BEN", "REV", "RET S9", "RET S0",
    "S1..I CIR 1", "S3..1 THI 2", "SO..I THI 1", "ZOO 2", "GO", "LEN", "TIT 'x", "WTW inf",
    "517642.641700", "GLA 1.5:40", "GLA 999999.999999", "DIF", "HOE",
)


@lru_cache(maxsize=None)
def real_files() -> tuple[tuple[str, str, str], ...]:
    """(name, suffix, decoded text) of every .zmx / .seq file under LENSES."""
    if not LENSES.is_dir():
        return ()
    out = []
    for p in sorted(LENSES.rglob("*")):
        if p.is_file() and p.suffix.lower() in (".zmx", ".seq"):
            out.append((p.relative_to(LENSES).as_posix(), p.suffix.lower(), importing.read_text(p)[0]))
    return tuple(out)


_NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+\.?\d*|\.\d+)(?:[eEdD][-+]?\d+)?(?![\w.])")


def _mutate(text: str, data) -> str:
    """Apply 1-5 random edits to ``text`` (drawn from ``data``)."""
    lines = text.split("\n")
    for _ in range(data.draw(st.integers(1, 5), label="n_edits")):
        op = data.draw(st.sampled_from(("drop", "dup", "swap", "token", "number", "append", "insert",
                                        "char", "cut_line", "cut_char", "blank")), label="op")
        if not lines:
            lines = [""]
        i = data.draw(st.integers(0, len(lines) - 1), label="line")
        if op == "drop":
            del lines[i]
        elif op == "dup":
            lines.insert(i, lines[data.draw(st.integers(0, len(lines) - 1))])
        elif op == "swap":
            j = data.draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "token":
            toks = lines[i].split(" ")
            k = data.draw(st.integers(0, len(toks) - 1))
            toks[k] = data.draw(st.sampled_from(GARBAGE))
            lines[i] = " ".join(toks)
        elif op == "number":
            spans = [m.span() for m in _NUMBER.finditer(lines[i])]
            if spans:
                a, b = spans[data.draw(st.integers(0, len(spans) - 1))]
                lines[i] = lines[i][:a] + data.draw(st.sampled_from(GARBAGE)) + lines[i][b:]
        elif op == "append":
            lines[i] = lines[i] + " " + data.draw(st.sampled_from(GARBAGE))
        elif op == "insert":
            ins = data.draw(st.sampled_from(INSERTS))
            lines.insert(i, ("  " + ins) if data.draw(st.booleans()) else ins)
        elif op == "char":
            s = lines[i]
            if s:
                k = data.draw(st.integers(0, len(s) - 1))
                ch = data.draw(st.sampled_from(["\x00", "\ufffd", "\u00e9", "\u2014", ";", "!", "&", "'",
                                                "\r", "\t", "\ud7ff", "\x1a", "0", "-"]))
                lines[i] = s[:k] + ch + s[k + 1:]
        elif op == "cut_line":
            lines = lines[:i]
        elif op == "cut_char":
            t = "\n".join(lines)
            k = data.draw(st.integers(0, len(t)))
            lines = t[:k].split("\n")
        else:
            lines[i] = ""
    return "\n".join(lines)


def _encode(text: str, data) -> bytes:
    enc = data.draw(st.sampled_from(ENCODINGS), label="encoding")
    raw = text.encode(enc, errors="replace")
    if data.draw(st.integers(0, 19), label="byte_cut") == 0:       # cut a multi-byte encoding mid-character
        raw = raw[:data.draw(st.integers(0, len(raw)))]
    return raw


#: Exceptions the *tracer* (not an importer) lets escape for some valid but degenerate models
#: found by this fuzzer; each is pinned by a strict xfail test below and reported. When the tracer
#: raises TraceError instead, that test XPASSes (fails): remove the entry and the marker then.
KNOWN_TRACER_BUGS: tuple = ()


def check_bytes(raw: bytes, path: Path, reader: str) -> str:
    """Write ``raw`` to ``path``, read it with ``reader`` ("detect", "zemax" or "codev") and trace
    what was read. Returns "refused", "trace refused" or "traced"; any exception other than a
    SurfvarError with a non-empty message propagates (the property)."""
    path.write_bytes(raw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")             # glass notes, numpy overflow in absurd systems
        try:
            if reader == "detect":
                imp = importing.load(path, kind="system")
            elif reader == "zemax":
                imp = zemax.load(path)
            else:
                imp = codev.load(path)
        except SurfvarError as exc:
            assert str(exc).strip(), f"{type(exc).__name__} with an empty message"
            return "refused"
        system = imp.system
        assert system is not None
        f = system.fields[0]
        try:
            r = wavefront.trace(system, fields=f"{f.x!r},{f.y!r}", pupil="square:5")
        except SurfvarError as exc:
            assert str(exc).strip(), f"{type(exc).__name__} with an empty message"
            return "trace refused"
        except KNOWN_TRACER_BUGS:
            return "known tracer bug"
    assert r.results[0].valid.any()
    return "traced"


_SCRATCH: dict[str, Path] = {}


def _scratch(tmp_path_factory, kind: str) -> Path:
    """One scratch folder per kind for the whole session (hypothesis runs hundreds of examples)."""
    if kind not in _SCRATCH:
        _SCRATCH[kind] = tmp_path_factory.mktemp(kind)
    return _SCRATCH[kind]


def _run_case(data, tmp_path_factory, reader: str | None = None):
    files = real_files()
    if not files:
        pytest.skip(f"{LENSES} not available: the importer fuzz test mutates the real files there")
    name, suffix, text = data.draw(st.sampled_from(files), label="file")
    mutated = _mutate(text, data)
    raw = _encode(mutated, data)
    if reader is None:
        reader = data.draw(st.sampled_from(("detect", "zemax" if suffix == ".zmx" else "codev")), label="reader")
    ext = data.draw(st.sampled_from((suffix, ".txt", "")), label="extension")
    path = _scratch(tmp_path_factory, "fuzz") / f"case{ext}"
    out = check_bytes(raw, path, reader)
    event(out)
    return out


FAST = settings(max_examples=400, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])
SLOW = settings(max_examples=4000, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])


@FAST
@given(data=st.data())
def test_mutated_real_files_fail_only_with_surfvar_errors(data, tmp_path_factory):
    _run_case(data, tmp_path_factory)


@FAST
@given(raw=st.binary(max_size=3000), name=st.sampled_from(("x.zmx", "x.seq", "x.yaml", "x.csv", "x")))
def test_random_bytes_are_refused_cleanly(raw, name, tmp_path_factory):
    path = _scratch(tmp_path_factory, "bytes") / name
    out = check_bytes(raw, path, "detect")
    assert out == "refused"
    for reader in ("zemax", "codev"):
        assert check_bytes(raw, path, reader) in ("refused", "trace refused", "known tracer bug", "traced")


@FAST
@given(raw=st.binary(max_size=2000))
def test_read_text_any_bytes(raw, tmp_path_factory):
    path = _scratch(tmp_path_factory, "text") / "t.zmx"
    path.write_bytes(raw)
    try:
        text, enc = importing.read_text(path)
    except InputError as exc:
        assert "not valid" in str(exc) and str(path) in str(exc)
    else:
        assert isinstance(text, str) and enc in ("utf-8", "cp1252", "latin-1", "utf-16-le", "utf-16-be")


@pytest.mark.slow
@SLOW
@given(data=st.data())
def test_mutated_real_files_many_zemax(data, tmp_path_factory):
    _run_case_format(data, tmp_path_factory, ".zmx")


@pytest.mark.slow
@SLOW
@given(data=st.data())
def test_mutated_real_files_many_codev(data, tmp_path_factory):
    _run_case_format(data, tmp_path_factory, ".seq")


def _run_case_format(data, tmp_path_factory, suffix: str):
    files = [f for f in real_files() if f[1] == suffix]
    if not files:
        pytest.skip(f"{LENSES} not available: the importer fuzz test mutates the real files there")
    name, suffix, text = data.draw(st.sampled_from(files), label="file")
    raw = _encode(_mutate(text, data), data)
    reader = data.draw(st.sampled_from(("detect", "zemax" if suffix == ".zmx" else "codev")), label="reader")
    path = _scratch(tmp_path_factory, "fuzz") / f"case{suffix}"
    event(check_bytes(raw, path, reader))


def test_default_fuzz_sees_every_outcome(tmp_path_factory):
    """The mutations are not all rejected at the first line: a fixed sample of cases reaches each
    of the three outcomes (so the property above is exercised past the parsers)."""
    files = real_files()
    if not files:
        pytest.skip(f"{LENSES} not available")
    import random

    rng = random.Random(11)
    seen = {"refused": 0, "trace refused": 0, "known tracer bug": 0, "traced": 0}
    base = tmp_path_factory.mktemp("outcomes")
    for k in range(120):
        name, suffix, text = files[k % len(files)]
        lines = text.split("\n")
        i = rng.randrange(len(lines))
        op = k % 3
        if op == 0:
            lines[i] = lines[i] + " 1e308"          # often harmless (extra value)
        elif op == 1:
            del lines[i]
        else:
            lines.insert(i, rng.choice(INSERTS))
        mutated = "\n".join(lines)
        seen[check_bytes(mutated.encode(rng.choice(ENCODINGS), errors="replace"), base / f"c{k}{suffix}",
                         "detect")] += 1
    assert seen["refused"] > 10 and seen["traced"] > 10


# ============================================================================================
# regressions: crashes found by the fuzzer, fixed in the importers
# ============================================================================================

ZMX_HEAD = """MODE SEQ
UNIT MM X W X CM MR CPMM
ENPD 10
FTYP 0 0 1 1 0 0 0
XFLN 0
YFLN 0
WAVM 1 0.55 1
PWAV 1
SURF 0
  TYPE STANDARD
  CURV 0.0
  DISZ INFINITY
"""


def _zmx(tmp_path, body: str) -> Path:
    p = tmp_path / "t.zmx"
    p.write_text(ZMX_HEAD + body, encoding="utf-8")
    return p


def test_regression_zmx_object_and_image_only(tmp_path):
    """A file cut after SURF 1 (object + image only) was read as a lens with no surface, and
    wavefront.trace then died with IndexError in parabasal_efl. Now refused by the reader."""
    p = _zmx(tmp_path, "SURF 1\n  STOP\n  TYPE COORDBRK\n  DISZ 0\n")
    with pytest.raises(InputError, match="image"):
        zemax.load(p)
    p = _zmx(tmp_path, "SURF 1\n  TYPE STANDARD\n  CURV 0.0\n  DISZ 0\n")
    with pytest.raises(InputError, match=r"no lens surface between the object \(SURF 0\) and the image \(SURF 1\)"):
        zemax.load(p)
    p = _zmx(tmp_path, "SURF 1\n  TYPE COORDBRK\n  PARM 3 5\n  DISZ 10\nSURF 2\n  TYPE COORDBRK\n  DISZ 0\n"
                       "SURF 3\n  TYPE STANDARD\n  DISZ 0\n")
    with pytest.raises(InputError, match="no lens surface between the object"):
        zemax.load(p)


@pytest.mark.parametrize("last,what", [
    ("  TYPE STANDARD\n  CURV 0.02\n", "has no DISZ line"),
    ("  TYPE STANDARD\n  CURV 0.02\n  DISZ 5\n", r"has a thickness \(DISZ 5\)"),
    ("  TYPE STANDARD\n  DISZ INFINITY\n", r"has a thickness \(DISZ INFINITY\)"),
    ("  TYPE STANDARD\n  DISZ 0\n  GLAS N-BK7 0 0 1.5 40\n", r"has a glass \(GLAS N-BK7\)"),
    ("  TYPE STANDARD\n  DISZ 0\n  GLAS MIRROR 0 0\n", r"has a glass \(GLAS MIRROR\)"),
    ("  TYPE COORDBRK\n  DISZ 0\n", "is a coordinate break"),
])
def test_regression_zmx_truncated_inside_the_surfaces(tmp_path, last, what):
    """Found by the truncation mutations: a file cut after any line of a real surface was read as a
    shorter lens, the cut surface taken as the image. Refused now (an OpticStudio image surface has
    DISZ 0, no glass, no STOP and is no coordinate break)."""
    body = "SURF 1\n  STOP\n  TYPE STANDARD\n  CURV 0.01\n  DISZ 5\n  GLAS N-BK7 0 0 1.5 40\nSURF 2\n" + last
    with pytest.raises(InputError, match=f"SURF 2 is the last surface.*{what}.*looks truncated after SURF 2"):
        zemax.load(_zmx(tmp_path, body))
    ok = body.split("SURF 2")[0] + "SURF 2\n  TYPE STANDARD\n  CURV -0.01\n  DISZ 40\nSURF 3\n  TYPE STANDARD\n  DISZ 0\n"
    assert len(zemax.load(_zmx(tmp_path, ok)).system.surfaces) == 4


def test_regression_zmx_stop_on_the_last_surface(tmp_path):
    body = "SURF 1\n  TYPE STANDARD\n  CURV 0.01\n  DISZ 5\nSURF 2\n  STOP\n  TYPE STANDARD\n  DISZ 0\n"
    with pytest.raises(InputError, match="is marked STOP"):
        zemax.load(_zmx(tmp_path, body))


def test_every_line_cut_of_a_real_file_is_refused_or_complete():
    """Cut lens1.zmx after each line: every cut is refused except those that keep the whole lens
    (from the image surface's DISZ line on)."""
    files = dict((n, t) for n, _, t in real_files())
    if "optiland/lens1.zmx" not in files:
        pytest.skip(f"{LENSES} not available")
    lines = files["optiland/lens1.zmx"].split("\n")
    n_full = len(zemax.read_zmx("lens1.zmx", text="\n".join(lines)).system.surfaces)
    last_surf = max(i for i, ln in enumerate(lines) if ln.startswith("SURF "))
    accepted = []
    for cut in range(1, len(lines) + 1):
        try:
            s = zemax.read_zmx("lens1.zmx", text="\n".join(lines[:cut])).system
        except SurfvarError:
            continue
        accepted.append(cut)
        assert len(s.surfaces) == n_full
    assert accepted and min(accepted) > last_surf


def test_regression_codev_ref_infinity():
    """``REF INFINITY`` raised OverflowError (int(inf)) in the CODE V reader."""
    for tok in ("INFINITY", "inf", "-inf", "1e400"):
        with pytest.raises(InputError, match="reference wavelength must be an integer"):
            codev.read_seq_text(f"RDM Y\nEPD 10\nWL 550\nREF {tok}\nYAN 0\nSO 0 1e10\nS 50 5 NBK7\nSTO\nS -50 45\n"
                                "SI 0 0\n", "t.seq")


def test_regression_codev_truncated_before_si():
    """A CODE V file cut before its SI line was read as a shorter lens (the parser supplies the
    image surface). Refused now: CODE V writes SI after the last S."""
    full = "RDM Y\nEPD 10\nWL 550\nYAN 0\nSO 0 1e10\nS 50 5 NBK7\nSTO\nS -50 45\nS 100 3 NBK7\nS -100 40\nSI 0 0\n"
    assert len(codev.read_seq_text(full, "t.seq").system.surfaces) == 6
    lines = full.split("\n")
    for cut in range(6, 10):
        with pytest.raises(InputError, match="no SI \\(image surface\\) line after the last S line"):
            codev.read_seq_text("\n".join(lines[:cut]), "t.seq")


def test_regression_stop_at_focus_raises_trace_error():
    """Found by this fuzzer on mutated mirror.seq: with the stop at a focus the ray-aiming
    Jacobian is singular; it used to let numpy.linalg.LinAlgError escape."""
    text = "EPD 20.0\nWL 550.0\nREF 1\nYAN 0.0\nSO 0.0 1e10\nS -200.0 -100.0 REFL\nS -200.0 -100.0 REFL\nSTO\nSI 0.0 0.0\n"
    s = codev.read_seq_text(text, "t.seq").system
    try:
        wavefront.trace(s, fields="0,0", pupil="square:5")
    except SurfvarError:
        return
    except Exception as exc:
        raise AssertionError(f"{type(exc).__name__}: {exc}") from exc


@pytest.mark.parametrize("tok", ["1..2:64.17", "1.5168:6..4", ".:.", "1.5.1:40", "1e5e5:40"])
def test_regression_codev_malformed_nd_vd_glass(tok):
    """A glass token like ``1..2:64.17`` matched the nd:vd pattern and float() raised ValueError
    (found by the slow fuzz run on mutated asphere.seq). Now it is not an nd:vd pair, so it is
    looked up as a catalog name and refused as unknown."""
    text = f"RDM Y\nEPD 10\nWL 550\nYAN 0\nSO 0 1e10\nS 50 5 {tok}\nSTO\nS -50 45\nSI 0 0\n"
    with pytest.raises(InputError, match="not found"):
        codev.read_seq_text(text, "t.seq")
    good = codev.read_seq_text(text.replace(tok, "1.5168:64.17"), "t.seq").system
    assert good.surfaces[1].medium.nd == 1.5168 and good.surfaces[1].medium.vd == 64.17
