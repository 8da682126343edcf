"""Outputs stay where they belong and stay readable: safe folder names from prescription names,
standard JSON from every ``--json``, plugin isolation and importer precedence, atomic writes that
respect the umask and reach the disk."""
from __future__ import annotations

import json
import os
import stat
import sys
import textwrap
import warnings
from pathlib import Path

import pytest

from surfvar import native, registry
from surfvar.analysis.rundir import RunDir, default_run_dir, safe_name
from surfvar.errors import InputError
from surfvar.registry import PluginWarning

from _systems import off_axis_mirror

LENSES = Path(__file__).resolve().parents[2] / "shared" / "lenses"

HOSTILE = ["../../x", "/tmp/surfvar-abs-name", "f/5", "..", ".", "", "   ", "a\\b\\..\\c", "CON", "-rf",
           ".hidden", "name\nwith\nlines", "nul\x00byte", "x" * 400, "Objectif ø 4 mm", "C:\\Windows\\evil",
           "semi;colon|pipe*?<>\"'"]


def _cli(argv, capsys):
    from surfvar.cli import main

    code = 0
    try:
        main(argv)
    except SystemExit as exc:
        code = exc.code or 0
    out = capsys.readouterr()
    return code, out.out, out.err


def _strict(text: str):
    """``json.loads`` that refuses NaN and ±Infinity, as strict parsers (RFC 8259) do."""
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def _files_under(root: Path) -> set[Path]:
    return {p for p in root.rglob("*")}


# ---------------------------------------------------------------------------------------------
# folder names from prescription names
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", HOSTILE)
def test_safe_name_is_one_plain_path_component(name):
    s = safe_name(name)
    assert s and len(s) <= 80
    assert set(s) <= set("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789._-")
    assert s not in (".", "..") and ".." not in s and not s.startswith((".", "-"))
    assert Path(s).name == s and not Path(s).is_absolute()
    assert s.split(".")[0].upper() not in ("CON", "PRN", "AUX", "NUL")
    assert safe_name(s) == s                       # stable


def test_safe_name_examples():
    assert safe_name("f/5") == "f_5"
    assert safe_name("../../x") == "x"
    assert safe_name("/etc/passwd") == "etc_passwd"
    assert safe_name("4MM APOCHROMATIC OBJECTIVE") == "4MM_APOCHROMATIC_OBJECTIVE"
    assert safe_name("two-mirror") == "two-mirror"
    assert safe_name("Lentille é") == "Lentille_e"
    assert safe_name("", fallback="stem") == "stem" and safe_name("..") == "system"


def test_default_run_dir_stays_under_runs():
    for name in HOSTILE:
        d = default_run_dir(off_axis_mirror(name=name), "file.zmx", 2)
        assert d.parent == Path("runs") and len(d.parts) == 2 and d.name.endswith("-s2")
    assert default_run_dir(off_axis_mirror(name=""), "dir/My Lens.zmx", 3) == Path("runs/My_Lens-s3")


def test_run_dir_refuses_keys_that_are_not_plain_names(tmp_path):
    rd = RunDir(tmp_path)
    assert rd.band("slope_0_inf").parent == tmp_path / "bands"
    for bad in ("../x", "a/b", "..", "", ".hidden", "/abs"):
        for method in (rd.band, rd.map_csv, rd.forward_csv, rd.trials_csv, rd.figure):
            with pytest.raises(InputError, match="not a plain file name"):
                method(bad)


@pytest.mark.parametrize("name", ["../../escaped", "/tmp/surfvar-i15-abs/escaped", "f/5 lens"])
def test_analyze_writes_only_under_the_working_folder(tmp_path, monkeypatch, capsys, name):
    """`surfvar analyze` without -o on systems named hostilely: one run folder under ./runs, and
    nothing anywhere else (not beside the working folder, not at the absolute path)."""
    work = tmp_path / "a" / "b" / "work"
    work.mkdir(parents=True)
    src = tmp_path / "lens.yaml"
    native.save(off_axis_mirror(fields=((0.0, 0.0),), name=name), src)
    before = _files_under(tmp_path)
    monkeypatch.chdir(work)
    code, out, err = _cli(["analyze", "--envelope", "paper", str(src), "--surface", "M1", "--threshold", "2", "--band", "0:inf",
                           "--fields", "system", "--pupil", "polar:6x3", "--terms", "6", "--no-figures"], capsys)
    # exit 3: the paper envelope can reach a PV above W (flagged, every result written)
    assert code == 3 and "envelope: a surface lying between" in out + err, err
    new = _files_under(tmp_path) - before
    assert new and all(p.is_relative_to(work / "runs") for p in new), sorted(map(str, new))[:5]
    (run,) = (work / "runs").iterdir()
    assert run.name == f"{safe_name(name)}-s2" and (run / "summary.yaml").is_file()
    assert not Path("/tmp/surfvar-i15-abs").exists()


def test_report_figures_of_a_hostilely_named_system_stay_in_figures(tmp_path, monkeypatch, capsys):
    src = tmp_path / "lens.yaml"
    native.save(off_axis_mirror(fields=((0.0, 0.0),), name="../../../fig/out"), src)
    work = tmp_path / "w"
    work.mkdir()
    before = _files_under(tmp_path)
    monkeypatch.chdir(work)
    code, out, err = _cli(["report", str(src), "--pupil", "polar:6x3"], capsys)
    assert code == 0, err
    new = _files_under(tmp_path) - before
    assert new and all(p.is_relative_to(work / "figures") for p in new), sorted(map(str, new))
    assert all(p.parent == work / "figures" / "fig_out" for p in new if p.is_file())
    assert {p.name for p in new if p.is_file()} >= {"fig_out_layout.png", "fig_out_wavefront.png"}


# ---------------------------------------------------------------------------------------------
# standard JSON from every command
# ---------------------------------------------------------------------------------------------

def test_json_text_writes_standard_json():
    import math

    import numpy as np

    from surfvar.cli.common import json_text

    doc = {"hi": math.inf, "lo": -math.inf, "nan": float("nan"), "a": np.float64(1.5), "n": np.int64(3),
           "arr": np.array([1.0, np.inf]), "t": (1, 2), "p": Path("x/y"), math.inf: 1, 2: "two"}
    back = _strict(json_text(doc))
    assert back == {"hi": None, "lo": None, "nan": None, "a": 1.5, "n": 3, "arr": [1.0, None], "t": [1, 2],
                    "p": "x/y", "inf": 1, "2": "two"}


def test_no_command_calls_json_dumps_itself():
    """Every ``--json`` goes through the one serializer (surfvar.cli.common.json_text)."""
    cli = Path(__file__).resolve().parents[1] / "surfvar" / "cli"
    offenders = [p.name for p in cli.glob("*.py") if p.name != "common.py" and "json.dumps" in p.read_text()]
    assert offenders == []


@pytest.fixture(scope="module")
def analysis_run(tmp_path_factory):
    from surfvar.analysis.tolerance import analyze

    root = tmp_path_factory.mktemp("json")
    src = root / "oap.yaml"
    system = off_axis_mirror(fields=((0.0, 0.0), (0.0, 0.03)))
    native.save(system, src)
    analyze(system, "M1", 1.0, ["0:2", "0:inf"], envelope="paper", fields="system", pupil="polar:6x3", terms=6,
            run_dir=root / "run", source=str(src), forward_check=False)
    return src, root / "run"


def test_every_command_prints_standard_json(analysis_run, tmp_path, capsys, monkeypatch):
    src, run = analysis_run
    monkeypatch.chdir(tmp_path)
    commands = {
        "trace": ["trace", str(src), "--pupil", "polar:6x3", "--json"],
        "import": ["import", str(src), "--json"],
        # a band 0:inf: its upper edge is infinite (YAML .inf), null in JSON
        "analyze": ["analyze", "--envelope", "paper", str(src), "--surface", "M1", "--threshold", "1", "--band", "0:inf", "--fields", "system",
                    "--pupil", "polar:6x3", "--terms", "6", "-o", str(tmp_path / "run2"), "--no-figures", "--json"],
        "invert": ["invert", str(src), "--surface", "M1", "--disturbance-rms", "0.1", "--terms", "10",
                   "--max-term", "8", "--pupil", "polar:6x3", "--json"],
        "montecarlo": ["montecarlo", str(run), "--trials", "16", "--jobs", "1", "--no-figures", "--json"],
        "plugins": ["plugins", "--json"],
    }
    docs = {}
    for name, argv in commands.items():
        code, out, err = _cli(argv, capsys)
        # the paper envelope can reach a PV above W: flagged with exit 3, the JSON written all the same
        assert code == (3 if name == "analyze" else 0), (name, err)
        docs[name] = _strict(out)
    band = docs["analyze"]["bands"][0]["band"]
    assert band["lo"] == 0.0 and band["hi"] is None
    mc_bands = {b["key"]: b for b in docs["montecarlo"]["bands"]}
    assert mc_bands["slope_0_inf"]["band"]["hi"] is None
    assert docs["trace"]["fields"][0]["pv_waves"] >= 0


def test_compare_prints_standard_json(capsys):
    exports = LENSES / "batoid-zemax-exports"
    if not exports.is_dir():
        pytest.skip(f"OpticStudio exports not found at {exports} (../shared/lenses is absent)")
    batoid = pytest.importorskip("batoid", reason="the LSST prescription is read from batoid's package data")
    lsst = Path(batoid.datadir) / "LSST" / "LSST_g_500.yaml"
    code, out, err = _cli(["compare", str(lsst), str(exports / "LSST_trace_2.txt"),
                           str(exports / "LSST_wf_0.0_1.75.txt"), "--json"], capsys)
    assert code == 0, err
    doc = _strict(out)
    assert [r["kind"] for r in doc["results"]] == ["raytrace", "wavefront"]


# ---------------------------------------------------------------------------------------------
# plugins: isolation and importer precedence
# ---------------------------------------------------------------------------------------------

def _fake_dist(root: Path, dist: str, entry_points: str, modules: dict[str, str]):
    info = root / f"{dist}-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
    for mod, src in modules.items():
        (root / f"{mod}.py").write_text(textwrap.dedent(src))


MODS = ("svt15_exit", "svt15_base", "svt15_kbd", "svt15_zmx")


@pytest.fixture
def hostile_plugins(tmp_path, monkeypatch):
    _fake_dist(tmp_path, "exits-on-import", """
        [surfvar.bases]
        exits = svt15_exit:Basis
        custom-base = svt15_base:Basis
        """, {"svt15_exit": "import sys\nsys.exit('plugin called sys.exit at import')\n",
              "svt15_base": "class Odd(BaseException):\n    pass\nraise Odd('a BaseException that is not an Exception')\n"})
    _fake_dist(tmp_path, "aaa-zemax-reader", """
        [surfvar.importers]
        aaa-zemax = svt15_zmx:IMPORTER
        """, {"svt15_zmx": """
            from surfvar.importing import Imported, Importer
            def _load(path, **options):
                return Imported(system=None, notes=["third-party reader"], format="aaa-zemax")
            IMPORTER = Importer(name="aaa-zemax", extensions=(".zmx",), sniff=lambda p: True, load=_load)
            """})
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.refresh()
    yield tmp_path
    registry.refresh()
    for mod in MODS:
        sys.modules.pop(mod, None)


def _quiet(fn, *a, **k):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PluginWarning)
        return fn(*a, **k)


def test_a_plugin_that_exits_at_import_is_broken_not_fatal(hostile_plugins, capsys):
    infos = {(p.group, p.name): p for p in _quiet(registry.describe)}
    ex = infos[("surfvar.bases", "exits")]
    assert ex.status == "broken" and "SystemExit" in ex.error and "sys.exit at import" in ex.error
    odd = infos[("surfvar.bases", "custom-base")]
    assert odd.status == "broken" and "Odd" in odd.error
    assert "zernike" in registry.names("surfvar.bases")
    code, out, err = _quiet(_cli, ["plugins", "--json"], capsys)
    assert code == 0, err
    rows = {(r["group"], r["name"]): r for r in _strict(out)}
    assert rows[("surfvar.bases", "exits")]["status"] == "broken"


def test_keyboard_interrupt_during_plugin_import_is_not_swallowed(tmp_path, monkeypatch):
    _fake_dist(tmp_path, "kbd", "[surfvar.bases]\nkbd = svt15_kbd:Basis\n",
               {"svt15_kbd": "raise KeyboardInterrupt\n"})
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.refresh()
    try:
        with pytest.raises(KeyboardInterrupt):
            _quiet(registry.describe)
    finally:
        registry.refresh()
        sys.modules.pop("svt15_kbd", None)


def test_builtin_importer_keeps_precedence_over_a_third_party_one(hostile_plugins, tmp_path, capsys):
    from surfvar import importing

    zmx = tmp_path / "lens.zmx"
    native.save(off_axis_mirror(), tmp_path / "lens.yaml")
    from surfvar.importers.zemax import write_zmx

    write_zmx(importing.load_system(tmp_path / "lens.yaml"), zmx)
    names = _quiet(lambda: list(registry.importers()))
    assert names.index("zemax") < names.index("aaa-zemax")          # built-ins first, whatever the names
    assert _quiet(importing.detect, zmx).name == "zemax"
    assert _quiet(importing.load, zmx).format == "zemax"
    picked = _quiet(importing.load, zmx, importer="aaa-zemax")      # chosen by name: the user's reader
    assert picked.format == "aaa-zemax" and picked.notes == ["third-party reader"]
    infos = {(p.group, p.name): p for p in _quiet(registry.describe)}
    third = infos[("surfvar.importers", "aaa-zemax")]
    assert third.status == "conflict" and "'zemax'" in third.error and ".zmx" in third.error
    assert infos[("surfvar.importers", "zemax")].status == "ok"
    code, out, err = _quiet(_cli, ["plugins"], capsys)
    assert code == 0 and "conflict" in out and "aaa-zemax" in out


# ---------------------------------------------------------------------------------------------
# atomic writes
# ---------------------------------------------------------------------------------------------

@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    yield 0o027
    os.umask(old)


def _writers(tmp_path):
    import surfvar
    from surfvar.importers.codev import save_seq
    from surfvar.importers.zemax import write_zmx

    s = surfvar.load("cooke-triplet")
    return {
        "native.save": (tmp_path / "a.yaml", lambda p: native.save(s, p)),
        "atomic_write_text": (tmp_path / "b.txt", lambda p: native.atomic_write_text(p, "text\n")),
        "write_zmx": (tmp_path / "c.zmx", lambda p: write_zmx(s, p)),
        "save_seq": (tmp_path / "d.seq", lambda p: save_seq(s, p)),
    }


def test_atomic_writes_respect_the_umask_and_keep_an_existing_mode(tmp_path, umask_027):
    for name, (path, write) in _writers(tmp_path).items():
        write(path)
        assert stat.S_IMODE(path.stat().st_mode) == 0o640, name       # 0666 & ~027, as open() gives
        os.chmod(path, 0o600)
        write(path)
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, name       # an existing file keeps its mode
        assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == [], name


def test_atomic_writes_are_synced_before_the_rename_and_the_folder_after(tmp_path, monkeypatch):
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", stat.S_ISDIR(os.fstat(fd).st_mode)))
        return real_fsync(fd)

    def replace(a, b):
        events.append(("replace", None))
        return real_replace(a, b)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    for name, (path, write) in _writers(tmp_path).items():
        events.clear()
        write(path)
        assert events == [("fsync", False), ("replace", None), ("fsync", True)], name


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    for name, (path, write) in _writers(tmp_path).items():
        path.write_text("old\n")

        def boom(a, b):
            raise OSError(28, "No space left on device")

        monkeypatch.setattr(os, "replace", boom)
        with pytest.raises((OSError, InputError)):
            write(path)
        monkeypatch.undo()
        assert path.read_text() == "old\n", name
        assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == [], name
