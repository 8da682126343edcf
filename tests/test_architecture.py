"""Architecture of the installed package, read from its source with ``ast`` (nothing is imported
beyond the three package roots):

* no import cycle between modules;
* no private name (leading underscore, not a dunder) imported from, or read off, another module;
* every module sits in one layer of :data:`LAYER_OF` and imports only the layers
  :data:`MAY_IMPORT` lists for it.

Every import statement counts, wherever it is: at module level, inside a function (lazy imports),
under ``if TYPE_CHECKING``. Relative imports are resolved against the importing module's package.
Entry points (plugins found by :mod:`surfvar.registry`) are not imports and are not in the graph:
that indirection is how the core stays independent of importers and plugins.

A departure from a rule is an entry of :data:`ALLOWED`: the import (source module, imported
module), the rule it breaks and the reason. An entry that no longer matches an import fails the
test, so the list cannot go stale. The rules are for package code; tests may use private names of
the module they test.
"""
from __future__ import annotations

import ast
import importlib
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import pytest

#: The installed packages whose source is checked (the repository's surfvar/, importers/, plugins/).
ROOT_PACKAGES = ("surfvar", "surfvar.importers", "surfvar.plugins")

# --------------------------------------------------------------------------------------------
# the layers
# --------------------------------------------------------------------------------------------

#: Layers from the bottom up. ``model`` is the data and its I/O front door; ``api`` the contract
#: plugins are written against; ``report`` the figures and the HTML report; ``facade`` the
#: one-call Python API of ``import surfvar``. Importers and plugins are side layers: they are
#: found through entry points, never imported by the core.
LAYERS = ("model", "api", "tracer", "wavefront", "analysis", "report", "facade", "cli", "importers", "plugins")

#: Module -> layer. A key ending in ``.*`` covers a package and everything below it; any other key
#: is exactly one module (so a new top-level module must be placed here explicitly).
LAYER_OF = {
    # model: errors, the frozen optical model, surface shapes, media, the native format, the
    # importer front door and the plugin registry -- nothing here traces a ray
    "surfvar.errors": "model",
    "surfvar.version": "model",
    "surfvar.linalg": "model",
    "surfvar.zernike": "model",
    "surfvar.footprint": "model",
    "surfvar.shapes": "model",
    "surfvar.dispersion": "model",
    "surfvar.model": "model",
    "surfvar.glass": "model",
    "surfvar.glass_data": "model",
    "surfvar.glass_data_supplement": "model",
    "surfvar.native": "model",
    "surfvar.importing": "model",
    "surfvar.registry": "model",
    "surfvar.samples": "model",
    # shop formats: the grid model and the Grid Sag / CODE V INT / CSV readers and writers are
    # model-layer I/O (the shapes and the importers use them); reading a run directory's bands
    # needs the error surfaces of the analysis
    "surfvar.shop.*": "model",
    "surfvar.shop.run_maps": "analysis",
    "surfvar.shop.export": "analysis",
    # `surfvar check` traces the measured surface and reads the run's bands and classes
    "surfvar.shop.check": "analysis",
    "surfvar.sample_systems.*": "model",     # data only (inside a built wheel)
    # the plugin contract (bases, solvers, the error surface): documented as the only surfvar
    # module a plugin imports (docs/plugins.md)
    "surfvar.api": "api",
    # the real-ray tracer and the field / pupil grids it is launched over
    "surfvar.tracer": "tracer",
    "surfvar.sampling": "tracer",
    # exit pupil, reference sphere, OPD, Zernike fits
    "surfvar.wavefront": "wavefront",
    # tolerance analysis, inversion, Monte Carlo, run directories, comparisons with other programs
    "surfvar.analysis.*": "analysis",
    "surfvar.compare": "analysis",
    "surfvar.zemax_conventions": "analysis",
    "surfvar.raycompare": "analysis",
    "surfvar.plots.*": "report",
    "surfvar": "facade",
    "surfvar.cli.*": "cli",
    "surfvar.importers.*": "importers",
    "surfvar.plugins.*": "plugins",
}

#: Layer -> the other layers it may import (its own layer is always allowed; cycles are checked
#: separately).
MAY_IMPORT = {
    "model": set(),
    "api": {"model"},
    "tracer": {"model"},
    "wavefront": {"model", "tracer"},
    "analysis": {"model", "api", "tracer", "wavefront"},
    # figures read run directories (analysis.rundir) and trace rays for the layout drawing
    "report": {"model", "api", "tracer", "wavefront", "analysis"},
    "facade": {"model", "api", "tracer", "wavefront", "analysis", "report"},
    # the CLI renders; it reaches importers through surfvar.importing, like every other caller
    "cli": {"model", "api", "tracer", "wavefront", "analysis", "report", "facade"},
    # an importer turns a file into the model: the model layer is all it needs (errors, the
    # Importer protocol, model, shapes, glass, the native format's helpers)
    "importers": {"model"},
    # plugins see surfvar only through the documented contract
    "plugins": {"api"},
}

#: (importing module, imported module) -> (rule, reason). Rules: ``cycle`` (the import is left out
#: of the cycle search), ``layer``, ``private``.
ALLOWED = {
    ("surfvar.importers.codev.converter", "surfvar.wavefront"): (
        "layer", "fields given as image heights are converted to angles / object heights with the "
                 "system's first-order data, which needs a trace"),
    ("surfvar.importers.zemax.converter", "surfvar.wavefront"): (
        "layer", "FTYP 2/3 fields (image heights) are converted to angles / object heights with the "
                 "system's first-order data, which needs a trace"),
    ("surfvar.importers.codev.reader", "surfvar.wavefront"): (
        "layer", "a file without RDM is checked for a curvature misreading with first-order traces"),
    ("surfvar.compare", "surfvar.importers.zemax_analysis"): (
        "layer", "surfvar compare re-traces OpticStudio analysis exports (wavefront maps, Zernike "
                 "listings); their readers live with the Zemax importers, and the importer registry "
                 "has no kind for analysis listings (it yields systems and ray tables)"),
    ("surfvar.shop.export", "surfvar.importers.zemax.writer"): (
        "layer", "surfvar export writes the prescription with the worst error attached as a .zmx; the "
                 "writer lives with its reader in the Zemax importer and the registry has no writer kind"),
    ("surfvar.shop.export", "surfvar.importers.codev.writer"): (
        "layer", "surfvar export writes the prescription with the worst error attached as a CODE V .seq; "
                 "the writer lives with its reader in the CODE V importer and the registry has no writer kind"),
    ("surfvar.compare", "surfvar.importers.zemax_raytrace"): (
        "layer", "surfvar compare needs the whole Ray Trace Data export (lens file for the convention, "
                 "the path-length column), not just the RayTable the registered importer returns"),
}


# --------------------------------------------------------------------------------------------
# reading the source
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Import:
    source: str            # the importing module
    target: str            # the imported module
    name: str | None       # the name taken from it (``from target import name``), None for a module
    path: Path
    line: int
    lazy: bool             # inside a function

    def where(self) -> str:
        return f"{self.path}:{self.line}" + (" (lazy)" if self.lazy else "")


def package_dirs() -> dict[str, Path]:
    return {name: Path(next(iter(importlib.import_module(name).__path__))) for name in ROOT_PACKAGES}


def discover(roots: dict[str, Path]) -> dict[str, Path]:
    """Module name -> source file (relative to the directory holding its root package), for every
    module of a package under the roots."""
    modules: dict[str, Path] = {}
    for pkg, root in roots.items():
        for path in sorted(root.rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if any(not (root.joinpath(*parts[:i]) / "__init__.py").is_file() for i in range(1, len(parts))):
                continue        # not inside a package (scripts, data)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules.setdefault(".".join([pkg, *parts]), path)
    return modules


def _shown(path: Path) -> Path:
    """``path`` from its top package directory on (surfvar/model.py, importers/zemax/parser.py)."""
    top = path.parent
    while (top.parent / "__init__.py").is_file():
        top = top.parent
    return path.relative_to(top.parent)


def is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


class _Reader(ast.NodeVisitor):
    """Collects the imports of one module and its reads of private attributes of imported modules."""

    def __init__(self, module: str, path: Path, modules: dict[str, Path]):
        self.module, self.path, self.modules = module, path, modules
        self.package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        self.imports: list[Import] = []
        self.unresolved: list[str] = []
        self.attribute_reads: list[tuple[str, str, int]] = []     # (module, attribute, line)
        self.bound: dict[str, str] = {}                            # local name -> module
        self.depth = 0

    def _function(self, node):
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _function

    def _add(self, target: str, name: str | None, node: ast.stmt):
        self.imports.append(Import(self.module, target, name, _shown(self.path), node.lineno, self.depth > 0))

    def _ours(self, dotted: str) -> bool:
        return dotted == "surfvar" or dotted.startswith("surfvar.")

    def visit_Import(self, node: ast.Import):
        for alias in node.names:
            if not self._ours(alias.name):
                continue
            if alias.name not in self.modules:
                self.unresolved.append(f"{_shown(self.path)}:{node.lineno}: import {alias.name}")
                continue
            self._add(alias.name, None, node)
            if alias.asname:
                self.bound[alias.asname] = alias.name
            else:
                self.bound[alias.name.partition(".")[0]] = alias.name.partition(".")[0]

    def visit_ImportFrom(self, node: ast.ImportFrom):
        if node.level:
            parts = self.package.split(".")
            if node.level - 1 >= len(parts):
                self.unresolved.append(f"{_shown(self.path)}:{node.lineno}: relative import beyond the top package")
                return
            base = ".".join(parts[:len(parts) - (node.level - 1)])
            base = f"{base}.{node.module}" if node.module else base
        else:
            base = node.module or ""
        if not self._ours(base):
            return
        for alias in node.names:
            sub = f"{base}.{alias.name}"
            if sub in self.modules:
                self._add(sub, None, node)
                self.bound[alias.asname or alias.name] = sub
            elif base in self.modules:
                self._add(base, alias.name, node)
            else:
                self.unresolved.append(f"{_shown(self.path)}:{node.lineno}: from {base} import {alias.name}")

    def _module_of(self, node: ast.expr) -> str | None:
        if isinstance(node, ast.Name):
            return self.bound.get(node.id)
        if isinstance(node, ast.Attribute):
            outer = self._module_of(node.value)
            if outer is not None and f"{outer}.{node.attr}" in self.modules:
                return f"{outer}.{node.attr}"
        return None

    def visit_Attribute(self, node: ast.Attribute):
        owner = self._module_of(node.value)
        if owner is not None and f"{owner}.{node.attr}" not in self.modules and is_private(node.attr):
            self.attribute_reads.append((owner, node.attr, node.lineno))
        self.generic_visit(node)


@dataclass
class Source:
    modules: dict[str, Path]
    imports: list[Import]
    unresolved: list[str]
    private_reads: list[tuple[str, str, str, Path, int]]       # (reader, owner module, attribute, path, line)


def read_module(name: str, path: Path, modules: dict[str, Path]) -> _Reader:
    """The imports of one file (``modules``: every module of the package, to resolve them)."""
    reader = _Reader(name, path, modules)
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    reader.visit(tree)
    # an import anywhere in the file binds its name for the whole file: read attributes again
    reader.attribute_reads.clear()
    reader.imports.clear()
    reader.unresolved.clear()
    reader.visit(tree)
    return reader


def read_source(roots: dict[str, Path]) -> Source:
    modules = discover(roots)
    imports, unresolved, reads = [], [], []
    for name, path in modules.items():
        reader = read_module(name, path, modules)
        imports += reader.imports
        unresolved += reader.unresolved
        reads += [(name, owner, attr, _shown(path), line) for owner, attr, line in reader.attribute_reads]
    return Source(modules, imports, unresolved, reads)


# --------------------------------------------------------------------------------------------
# the rules
# --------------------------------------------------------------------------------------------

def layer_of(module: str) -> str | None:
    if module in LAYER_OF:
        return LAYER_OF[module]
    best = None
    for key, layer in LAYER_OF.items():
        if key.endswith(".*"):
            pkg = key[:-2]
            if (module == pkg or module.startswith(pkg + ".")) and (best is None or len(pkg) > len(best[0])):
                best = (pkg, layer)
    return best[1] if best else None


def private_imports(src: Source) -> list[tuple[tuple[str, str], str]]:
    """((source, target), description) for every private name taken from another module."""
    out = []
    for imp in src.imports:
        if imp.target == imp.source:
            continue
        if imp.name is not None and is_private(imp.name):
            out.append(((imp.source, imp.target), f"{imp.where()}: from {imp.target} import {imp.name}"))
        elif imp.name is None and is_private(imp.target.rpartition(".")[2]):
            parent = imp.target.rpartition(".")[0]
            if not (imp.source == parent or imp.source.startswith(parent + ".")):
                out.append(((imp.source, imp.target), f"{imp.where()}: import of the private module {imp.target}"))
    for reader, owner, attr, path, line in src.private_reads:
        if owner != reader:
            out.append(((reader, owner), f"{path}:{line}: reads {owner}.{attr}"))
    return out


def layer_violations(src: Source) -> list[tuple[tuple[str, str], str]]:
    out = []
    for imp in src.imports:
        a, b = layer_of(imp.source), layer_of(imp.target)
        if a is None or b is None or a == b or b in MAY_IMPORT[a]:
            continue
        out.append(((imp.source, imp.target),
                    f"{imp.where()}: {imp.source} ({a}) imports {imp.target} ({b}); {a} may import "
                    f"{', '.join(sorted(MAY_IMPORT[a])) or 'only its own layer'}"))
    return out


def import_graph(src: Source, skip: set[tuple[str, str]] = frozenset()) -> dict[str, dict[str, Import]]:
    """source -> {target: the first import of it}, without self-imports and the ``skip`` edges."""
    graph: dict[str, dict[str, Import]] = {m: {} for m in src.modules}
    for imp in src.imports:
        if imp.target != imp.source and (imp.source, imp.target) not in skip:
            graph[imp.source].setdefault(imp.target, imp)
    return graph


def strongly_connected(graph: dict[str, dict[str, Import]]) -> list[list[str]]:
    """Tarjan's algorithm (iterative); the components with more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    comp.append(m)
                    if m == node:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def shortest_cycle(graph: dict[str, dict[str, Import]], component: list[str]) -> list[Import]:
    """A shortest cycle through the first module of ``component``, as the imports that make it."""
    start, members = component[0], set(component)
    prev: dict[str, Import] = {}
    queue = deque([start])
    while queue:
        node = queue.popleft()
        for child, imp in sorted(graph[node].items()):
            if child not in members:
                continue
            if child == start:
                path = [imp]
                while path[0].source != start:
                    path.insert(0, prev[path[0].source])
                return path
            if child not in prev:
                prev[child] = imp
                queue.append(child)
    raise AssertionError("not a cycle")  # pragma: no cover


def cycles(src: Source, skip: set[tuple[str, str]] = frozenset()) -> list[str]:
    graph = import_graph(src, skip)
    out = []
    for comp in strongly_connected(graph):
        path = shortest_cycle(graph, comp)
        chain = " -> ".join([path[0].source] + [f"{imp.target} [{imp.where()}]" for imp in path])
        out.append(f"{len(comp)} modules import each other ({', '.join(comp)}), e.g. {chain}")
    return out


def allowed(rule: str) -> set[tuple[str, str]]:
    return {edge for edge, (r, _) in ALLOWED.items() if r == rule}


# --------------------------------------------------------------------------------------------
# tests
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def src() -> Source:
    return read_source(package_dirs())


def test_the_source_is_found_and_every_import_resolves(src):
    names = set(src.modules)
    for expected in ("surfvar", "surfvar.model", "surfvar.tracer", "surfvar.analysis.montecarlo.run",
                     "surfvar.cli.trace", "surfvar.plots.maps", "surfvar.importers.zemax.parser",
                     "surfvar.importers.codev.writer", "surfvar.plugins.bases.zernike"):
        assert expected in names, expected
    assert len(src.imports) > 300
    assert src.unresolved == [], "\n".join(src.unresolved)


def test_every_module_has_a_layer(src):
    assert set(MAY_IMPORT) == set(LAYERS)
    missing = sorted(m for m in src.modules if layer_of(m) is None)
    assert missing == [], f"place these modules in a layer (LAYER_OF): {', '.join(missing)}"


def test_no_import_cycles(src):
    found = cycles(src, skip=allowed("cycle"))
    assert found == [], "import cycles:\n" + "\n".join(found)


def test_no_private_names_across_modules(src):
    found = [text for edge, text in private_imports(src) if edge not in allowed("private")]
    assert found == [], "private names used from another module:\n" + "\n".join(found)


def test_layers(src):
    found = [text for edge, text in layer_violations(src) if edge not in allowed("layer")]
    assert found == [], "imports against the layer order:\n" + "\n".join(found)


def test_every_allow_list_entry_is_used_and_has_a_reason(src):
    live = {"layer": {e for e, _ in layer_violations(src)}, "private": {e for e, _ in private_imports(src)},
            "cycle": {(i.source, i.target) for i in src.imports}}
    for edge, (rule, reason) in ALLOWED.items():
        assert rule in live, (edge, rule)
        assert len(reason) > 30, (edge, "give the reason")
        assert edge in live[rule], f"ALLOWED entry {edge} ({rule}) matches no import any more: remove it"
    # an allowed cycle edge must still close a cycle, else it is not needed
    for edge in allowed("cycle"):
        assert cycles(src, skip=allowed("cycle") - {edge}), f"ALLOWED cycle edge {edge} closes no cycle: remove it"


def test_example_plugins_import_only_the_api(src):
    """The third-party plugin example in examples/ follows the plugin rule too."""
    examples = Path(__file__).resolve().parents[1] / "examples"
    files = sorted(examples.rglob("*.py"))
    assert files
    found = []
    for path in files:
        reader = read_module(f"example.{path.stem}", path, src.modules)
        found += [f"{path.relative_to(examples)}:{i.line}: {i.target}"
                  for i in reader.imports if i.target != "surfvar.api"]
        found += reader.unresolved
    assert found == [], "example plugins must import only surfvar.api:\n" + "\n".join(found)


# --------------------------------------------------------------------------------------------
# the checker itself, on a small made-up package
# --------------------------------------------------------------------------------------------

def _fake(tmp_path: Path, files: dict[str, str]) -> Source:
    root = tmp_path / "surfvar"
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return read_source({"surfvar": root})


def test_checker_finds_relative_lazy_cycles_private_names_and_layer_breaks(tmp_path):
    src = _fake(tmp_path, {
        "__init__.py": "",
        "model.py": "def f():\n    from . import glass\n",               # lazy, relative
        "glass.py": "from .model import f as _g\n",
        "tracer.py": "from .model import _hidden\n",
        "analysis/__init__.py": "",
        "analysis/tolerance.py": "from ...surfvar import x\n",            # beyond the top: unresolved
        "analysis/bands.py": "from .. import tracer\ntracer._step()\n",
        "compare.py": "def g():\n    from .importers.zemax_analysis import read\n",
        "importers/__init__.py": "",
        "importers/zemax_analysis.py": "from surfvar import tracer\n",
    })
    assert {(i.source, i.target, i.lazy) for i in src.imports} >= {
        ("surfvar.model", "surfvar.glass", True), ("surfvar.glass", "surfvar.model", False),
        ("surfvar.compare", "surfvar.importers.zemax_analysis", True)}
    assert len(src.unresolved) == 1 and "beyond the top package" in src.unresolved[0]
    (cyc,) = cycles(src)
    assert "surfvar.glass, surfvar.model" in cyc and "model.py:2 (lazy)" in cyc
    assert cycles(src, skip={("surfvar.model", "surfvar.glass")}) == []
    priv = sorted(edge for edge, _ in private_imports(src))
    assert priv == [("surfvar.analysis.bands", "surfvar.tracer"), ("surfvar.tracer", "surfvar.model")]
    layers = sorted(edge for edge, _ in layer_violations(src))
    assert layers == [("surfvar.compare", "surfvar.importers.zemax_analysis"),
                      ("surfvar.importers.zemax_analysis", "surfvar.tracer")]
