"""The plugin registry: built-ins, unknown names, broken and duplicate plugins, the example package."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

from surfvar import registry
from surfvar.api import Basis, PluginError, Solver
from surfvar.registry import PluginWarning

REPO = Path(__file__).resolve().parents[1]

BUILTIN_BASES = {"zernike", "zernike-fringe", "xy-polynomial", "gaussian-rbf"}
BUILTIN_SOLVERS = {"gauss-newton", "slsqp", "trust-constr"}


@pytest.fixture
def fresh_registry():
    registry.refresh()
    yield registry
    registry.refresh()


def _quiet_describe():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PluginWarning)
        return registry.describe()


def test_builtins_are_listed_with_distribution_surfvar(fresh_registry):
    infos = _quiet_describe()
    by = {(p.group, p.name): p for p in infos}
    for name in BUILTIN_BASES:
        p = by[("surfvar.bases", name)]
        assert p.distribution == "surfvar" and p.status == "ok", p
        assert p.target.startswith("surfvar.plugins.bases.")
        assert p.version not in ("", "?")
    for name in BUILTIN_SOLVERS:
        p = by[("surfvar.solvers", name)]
        assert p.distribution == "surfvar" and p.status == "ok", p
    for name in ("native", "zemax", "codev", "zemax-raytrace", "raytable"):
        assert by[("surfvar.importers", name)].distribution == "surfvar"
    assert BUILTIN_BASES <= set(registry.names("surfvar.bases"))
    assert BUILTIN_SOLVERS <= set(registry.names("surfvar.solvers"))


def test_get_returns_working_plugins(fresh_registry):
    basis = registry.get_basis("zernike")(10)
    assert isinstance(basis, Basis) and basis.name == "zernike"
    B, _, _ = basis.evaluate(np.array([0.5]), np.array([0.0]))
    assert B[0, 3] == pytest.approx(np.sqrt(3) * (2 * 0.25 - 1))     # Z4 at rho = 0.5
    for name in BUILTIN_SOLVERS:
        s = registry.get_solver(name)
        assert isinstance(s, Solver) and s.name == name
        assert registry.get_solver(name) is s                          # one cached instance
    for name, factory in registry.bases().items():
        assert factory(5).name == name                                 # registered name == basis.name


def test_unknown_name_lists_registered_names(fresh_registry):
    with pytest.raises(PluginError) as exc:
        registry.get_basis("zernikee")
    msg = str(exc.value)
    assert "unknown basis 'zernikee'" in msg
    for name in BUILTIN_BASES:
        assert name in msg
    with pytest.raises(PluginError, match="gauss-newton"):
        registry.get_solver("newton")
    with pytest.raises(PluginError, match="unknown plugin group"):
        registry.names("surfvar.nonsense")


def _fake_dist(root: Path, dist: str, version: str, entry_points: str, modules: dict[str, str]):
    info = root / f"{dist}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
    for mod, src in modules.items():
        (root / f"{mod}.py").write_text(textwrap.dedent(src))


@pytest.fixture
def fake_plugins(tmp_path, monkeypatch, fresh_registry):
    """Two fake installed distributions on sys.path: one broken basis, one clashing name, a good solver."""
    _fake_dist(tmp_path, "fakebroken", "1.0", """
        [surfvar.bases]
        broken-basis = svtest_broken_mod:Basis
        """, {"svtest_broken_mod": "raise ImportError('needs libfoo, which is not installed')\n"})
    _fake_dist(tmp_path, "fakedup", "2.0", """
        [surfvar.bases]
        zernike = svtest_dup_mod:make_basis
        [surfvar.solvers]
        good-solver = svtest_dup_mod:GoodSolver
        no-solve = svtest_dup_mod:NOT_A_SOLVER
        """, {"svtest_dup_mod": """
            def make_basis(n_terms, **params):
                raise AssertionError("a duplicate must never be called")

            class GoodSolver:
                name = "good-solver"
                supports = {"least_squares"}
                def solve(self, problem, **options):
                    return None

            NOT_A_SOLVER = object()
            """})
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.refresh()
    yield tmp_path
    for mod in ("svtest_broken_mod", "svtest_dup_mod"):
        sys.modules.pop(mod, None)


def test_broken_and_duplicate_plugins_are_reported_and_skipped(fake_plugins):
    with pytest.warns(PluginWarning) as record:
        infos = registry.describe()
    texts = [str(w.message) for w in record]
    by = {}
    for p in infos:
        by.setdefault((p.group, p.name), []).append(p)

    (broken,) = by[("surfvar.bases", "broken-basis")]
    assert broken.status == "broken" and broken.distribution == "fakebroken" and broken.version == "1.0"
    assert "ImportError: needs libfoo" in broken.error
    assert any("broken-basis" in t and "libfoo" in t for t in texts)

    dups = by[("surfvar.bases", "zernike")]
    assert {p.distribution for p in dups} == {"surfvar", "fakedup"}
    assert all(p.status == "duplicate" for p in dups)
    assert all("surfvar" in p.error and "fakedup" in p.error for p in dups)
    assert any("zernike" in t and "more than once" in t for t in texts)

    (nosolve,) = by[("surfvar.solvers", "no-solve")]
    assert nosolve.status == "broken" and "lacks the attribute" in nosolve.error
    (good,) = by[("surfvar.solvers", "good-solver")]
    assert good.status == "ok" and good.distribution == "fakedup"

    # the duplicate name is refused, naming both distributions -- never silently shadowed
    with pytest.raises(PluginError) as exc:
        registry.get_basis("zernike")
    assert "surfvar" in str(exc.value) and "fakedup" in str(exc.value)
    with pytest.raises(PluginError, match="broken.*libfoo"):
        registry.get_basis("broken-basis")
    # everything else keeps working
    assert registry.get_basis("xy-polynomial")(degree=2).n_terms == 6
    assert registry.get_solver("good-solver").name == "good-solver"
    names = registry.names("surfvar.bases")
    assert "zernike" not in names and "broken-basis" not in names and "xy-polynomial" in names
    assert "no-solve" not in registry.names("surfvar.solvers")
    # each problem is warned about once per scan
    with warnings.catch_warnings():
        warnings.simplefilter("error", PluginWarning)
        registry.describe()
        registry.names("surfvar.bases")


def test_refresh_forgets_removed_plugins(fake_plugins):
    _quiet_describe()
    assert "good-solver" in registry.names("surfvar.solvers")
    sys.path.remove(str(fake_plugins))
    registry.refresh()
    assert "good-solver" not in registry.names("surfvar.solvers")
    assert "zernike" in registry.names("surfvar.bases")   # no clash any more


def test_scan_is_monkeypatchable(monkeypatch, fresh_registry):
    """A simulated entry-point list (what tests of other modules can use)."""
    import importlib.metadata as md

    eps = [md.EntryPoint("sim", "surfvar.plugins.bases.xy:XYPolynomialBasis", "surfvar.bases"),
           md.EntryPoint("sim", "surfvar.plugins.bases.rbf:GaussianRBFBasis", "surfvar.bases")]
    monkeypatch.setattr(registry, "_entry_points", lambda group: eps if group == "surfvar.bases" else [])
    registry.refresh()
    with pytest.warns(PluginWarning, match="more than once"):
        infos = registry.describe()
    assert [p.status for p in infos] == ["duplicate", "duplicate"]
    assert all(p.distribution == "?" for p in infos)
    with pytest.raises(PluginError, match="XYPolynomialBasis.*GaussianRBFBasis"):
        registry.get_basis("sim")


def test_example_package_installs_and_registers(tmp_path):
    """pip-install the example third-party package into a target dir and find it via the registry,
    ``surfvar plugins`` and an analysis that uses it by name."""
    src = tmp_path / "src"
    shutil.copytree(REPO / "examples" / "surfvar-chebyshev", src,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    target = tmp_path / "site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q",
                           "--target", str(target), str(src)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"pip could not build the example package (offline?): {proc.stderr[-500:]}")
    code = textwrap.dedent("""
        import warnings, numpy as np
        warnings.simplefilter("ignore")
        from surfvar import registry
        (p,) = [p for p in registry.describe() if p.name == "chebyshev"]
        print(p.group, p.distribution, p.version, p.status)
        b = registry.get_basis("chebyshev")(6)
        B, Bu, Bv = b.evaluate(np.array([0.5]), np.array([-0.25]))
        print(repr(float(B[0, 3])), repr(float(Bu[0, 3])))
    """)
    env = dict(os.environ, PYTHONPATH=str(target))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    first, second = out.stdout.strip().splitlines()
    assert first == "surfvar.bases surfvar-chebyshev 0.1.0 ok"
    b, bu = map(float, second.split())
    assert b == pytest.approx(2 * 0.5 ** 2 - 1)      # term 3 = T2(u) T0(v)
    assert bu == pytest.approx(4 * 0.5)
    cli = [sys.executable, "-c", "from surfvar.cli import main; main()"]
    out = subprocess.run(cli + ["plugins", "--json"], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    rows = {(r["group"], r["name"]): r for r in __import__("json").loads(out.stdout)}
    assert rows[("surfvar.bases", "chebyshev")]["distribution"] == "surfvar-chebyshev"
    assert rows[("surfvar.bases", "zernike")]["distribution"] == "surfvar"
    out = subprocess.run(cli + ["analyze", "--envelope", "paper", "--envelope", "paper", "off-axis-parabola", "--surface", "2", "--threshold", "1.0",
                                "--band", "0:inf", "--basis", "chebyshev", "--terms", "9", "--fields", "system",
                                "--pupil", "polar:8x4", "-o", str(tmp_path / "run"), "--no-figures", "--json"],
                         capture_output=True, text=True, env=env, cwd=tmp_path)
    assert out.returncode in (0, 3), out.stderr       # 3: the paper envelope can exceed W (flagged, written)
    summary = __import__("json").loads(out.stdout)
    assert summary["inputs"]["basis"] == "chebyshev"
    assert summary["provenance"]["plugins"]["basis"]["distribution"] == "surfvar-chebyshev"
    assert summary["bands"][0]["sides"]["upper"]["converged"]
    # a broken plugin next to it does not break `surfvar plugins`
    broken = target / "broken_plugin-0.1.dist-info"
    broken.mkdir()
    (broken / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 0.1\n")
    (broken / "entry_points.txt").write_text("[surfvar.bases]\nbroken = no_such_module_xyz:Basis\n")
    out = subprocess.run(cli + ["plugins", "--json"], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    rows = {(r["group"], r["name"]): r for r in __import__("json").loads(out.stdout)}
    assert rows[("surfvar.bases", "broken")]["status"] == "broken"
    assert rows[("surfvar.bases", "chebyshev")]["status"] == "ok"


def test_example_class_package_installs_and_an_analysis_uses_it(tmp_path):
    """pip-install the example third-party class into a target dir: ``surfvar plugins --json``
    lists it beside the bundled classes, and a guaranteed analysis reads its bands in it."""
    src = tmp_path / "src"
    shutil.copytree(REPO / "examples" / "surfvar-sagrms", src,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    target = tmp_path / "site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q",
                           "--target", str(target), str(src)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"pip could not build the example package (offline?): {proc.stderr[-500:]}")
    env = dict(os.environ, PYTHONPATH=str(target))
    cli = [sys.executable, "-c", "from surfvar.cli import main; main()"]
    out = subprocess.run(cli + ["plugins", "--json"], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    rows = {(r["group"], r["name"]): r for r in __import__("json").loads(out.stdout)}
    assert rows[("surfvar.classes", "sag-rms")]["distribution"] == "surfvar-sagrms"
    for name in ("slope-rms", "slope-max", "height-rms"):
        assert rows[("surfvar.classes", name)]["distribution"] == "surfvar"
    out = subprocess.run(cli + ["analyze", "off-axis-parabola", "--surface", "2", "--threshold", "1.0",
                                "--class", "sag-rms", "--band", "0:5", "--terms", "15", "--fields", "system",
                                "--pupil", "polar:8x6", "--coverage", "analysis", "-o", str(tmp_path / "run"),
                                "--no-figures", "--json"], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    summary = __import__("json").loads(out.stdout)
    bd = summary["bands"][0]
    assert bd["error_class"]["name"] == "sag-rms" and bd["stats"]["class"] == "sag-rms"
    # the class alone at 5 nm RMS: its certified worst case is at most W, or an envelope was found
    st = bd["stats"]
    assert st["unbounded"] or st["worst_pv_certified_waves"] <= 1.0
