"""The plugin registry: importers, error bases and solvers found through entry points.

surfvar never imports a plugin module by name; everything goes through here, built-ins included
(they are registered in surfvar's own ``pyproject.toml`` exactly as a third party would register
its plugins). Groups:

==================== =========================================== ===========================
group                object behind the entry point               returned by
==================== =========================================== ===========================
``surfvar.importers`` an importer (``sniff``, ``load``)          :func:`get_importer`
``surfvar.bases``     a basis factory ``f(n_terms, **params)``   :func:`get_basis`
``surfvar.solvers``   a solver instance, or a class making one   :func:`get_solver`
``surfvar.classes``   an admissible error class (``bind``)       :func:`get_class`
==================== =========================================== ===========================

Rules
-----
* A plugin that fails to import (or does not look like its kind) is **broken**: it is reported by
  :func:`describe` and ``surfvar plugins``, a :class:`PluginWarning` is issued once, and it is
  skipped; the others keep working. "Fails" means any exception its import raises, ``SystemExit``
  and other ``BaseException`` subclasses included (a plugin calling ``sys.exit()`` at import
  does not end the program); only ``KeyboardInterrupt`` goes through.
* Two entry points with the same name in one group are both reported as **duplicate**, and the
  name is refused by ``get_*`` with a :class:`PluginError` naming both distributions — never
  silently shadowed.
* **Precedence.** :func:`importers` (and so format detection, :func:`surfvar.importing.detect`)
  lists surfvar's own importers first, then third-party ones, each part in name order. A file
  two importers recognise goes to the one whose extensions include the file's, and among those
  to the first in that order: a third-party importer for ``.zmx`` never replaces the built-in
  ``zemax`` reader by its name. To use it, pick it by name
  (``surfvar.importing.load(path, importer="name")``). A third-party importer claiming an
  extension that an earlier importer also claims is reported with status **conflict** (it still
  works when picked by name or when the earlier ones do not recognise the file).
* The scan is cached; :func:`refresh` forgets it (after installing a plugin, or in tests).
"""
from __future__ import annotations

import functools
import importlib.metadata as _md
import threading
import warnings
from dataclasses import dataclass

from surfvar.errors import PluginError

__all__ = [
    "GROUPS", "PluginInfo", "PluginWarning", "get_basis", "get_solver", "get_importer", "get_class", "importers",
    "bases", "solvers", "classes", "names", "describe", "refresh",
]

IMPORTERS = "surfvar.importers"
BASES = "surfvar.bases"
SOLVERS = "surfvar.solvers"
CLASSES = "surfvar.classes"
GROUPS = (IMPORTERS, BASES, SOLVERS, CLASSES)
_KIND = {IMPORTERS: "importer", BASES: "basis", SOLVERS: "solver", CLASSES: "class"}


class PluginWarning(UserWarning):
    """Issued (once per scan) for each broken or duplicate plugin."""


@dataclass(frozen=True)
class PluginInfo:
    """One registered entry point, as :func:`describe` reports it.

    Attributes
    ----------
    group : str
        Entry-point group, e.g. ``"surfvar.bases"``.
    name : str
        Entry-point name, e.g. ``"zernike"``.
    distribution : str
        Name of the installed distribution declaring it (``"surfvar"`` for built-ins), or ``"?"``.
    version : str
        That distribution's version, or ``"?"``.
    target : str
        ``"module:attr"``.
    status : str
        ``"ok"``, ``"broken"``, ``"duplicate"`` or ``"conflict"`` (an importer claiming an
        extension an importer of higher precedence also claims; usable, see "Precedence").
    error : str
        Why it is broken / which distributions clash / which importer it yields to; empty when ok.
    """

    group: str
    name: str
    distribution: str
    version: str
    target: str
    status: str
    error: str = ""


def _entry_points(group: str):
    """All entry points of ``group`` (the single place that asks importlib.metadata)."""
    return list(_md.entry_points(group=group))


def _dist_of(ep) -> tuple[str, str]:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return "?", "?"
    try:
        name = dist.metadata["Name"] or getattr(dist, "name", None) or "?"
    except Exception:  # pragma: no cover - a malformed METADATA
        name = getattr(dist, "name", None) or "?"
    try:
        version = dist.version or "?"
    except Exception:  # pragma: no cover
        version = "?"
    return str(name), str(version)


_SELF = "surfvar"   # the distribution whose entry points are the built-ins


class _Entry:
    """An entry point plus its lazily loaded object or load error."""

    __slots__ = ("group", "ep", "name", "target", "distribution", "version", "status", "error",
                 "_obj", "_loaded", "_lock")

    def __init__(self, group: str, ep):
        self.group = group
        self.ep = ep
        self.name = ep.name
        self.target = ep.value
        self.distribution, self.version = _dist_of(ep)
        self.status = "ok"
        self.error = ""
        self._obj = None
        self._loaded = False
        self._lock = threading.Lock()

    def load(self):
        """Import the target once; on failure mark broken and warn (once)."""
        with self._lock:
            if self._loaded:
                return self._obj
            self._loaded = True
            try:
                obj = self.ep.load()
                obj = _validate(self.group, self.name, obj)
            except KeyboardInterrupt:
                raise
            except BaseException as exc:  # any failure of third-party code (sys.exit too) marks it broken
                self.status = "broken"
                self.error = f"{type(exc).__name__}: {exc}"
                warnings.warn(
                    f"surfvar: {_KIND[self.group]} plugin {self.name!r} ({self.target}, from "
                    f"{self.distribution} {self.version}) is broken and was skipped: {self.error}",
                    PluginWarning, stacklevel=4)
                return None
            self._obj = obj
            return obj


def _validate(group: str, name: str, obj):
    """Check the loaded object looks like its kind; return what ``get_*`` hands out."""
    if group == BASES:
        if not callable(obj):
            raise TypeError(f"basis entry point {name!r} must name a factory callable, got {type(obj).__name__}")
        return obj
    if group == SOLVERS:
        inst = obj() if isinstance(obj, type) else obj
        for attr in ("name", "supports", "solve"):
            if not hasattr(inst, attr):
                raise TypeError(f"solver {name!r} lacks the attribute {attr!r} (see surfvar.api.Solver)")
        if not callable(inst.solve):
            raise TypeError(f"solver {name!r}: solve is not callable")
        return inst
    if group == CLASSES:
        inst = obj() if isinstance(obj, type) else obj
        for attr in ("name", "unit", "quantity", "bind"):
            if not hasattr(inst, attr):
                raise TypeError(f"class {name!r} lacks the attribute {attr!r} (see surfvar.api.AdmissibleClass)")
        if not callable(inst.bind):
            raise TypeError(f"class {name!r}: bind is not callable")
        return inst
    if group == IMPORTERS:
        for attr in ("sniff", "load"):
            if not callable(getattr(obj, attr, None)):
                raise TypeError(f"importer {name!r} lacks a callable {attr!r}")
        return obj
    return obj  # pragma: no cover


@functools.cache
def _scan() -> dict[str, dict[str, list[_Entry]]]:
    """``{group: {name: [entries]}}``; more than one entry per name is a duplicate."""
    out: dict[str, dict[str, list[_Entry]]] = {}
    for group in GROUPS:
        byname: dict[str, list[_Entry]] = {}
        seen: set[tuple[str, str, str]] = set()
        for ep in _entry_points(group):
            e = _Entry(group, ep)
            key = (e.name, e.target, e.distribution)
            if key in seen:  # the same distribution seen twice on sys.path: not a clash
                continue
            seen.add(key)
            byname.setdefault(e.name, []).append(e)
        for name, entries in byname.items():
            if len(entries) > 1:
                who = " and ".join(f"{x.distribution} {x.version} ({x.target})" for x in entries)
                for x in entries:
                    x.status = "duplicate"
                    x.error = f"{_KIND[group]} name {name!r} is registered by {who}"
                warnings.warn(
                    f"surfvar: {_KIND[group]} name {name!r} is registered more than once, by {who}; "
                    "it is refused until one of them is uninstalled", PluginWarning, stacklevel=3)
        out[group] = byname
    return out


def refresh() -> None:
    """Forget the cached scan (the next call re-reads the entry points and re-imports plugins)."""
    _scan.cache_clear()


def _check_group(group: str) -> None:
    if group not in GROUPS:
        raise PluginError(f"unknown plugin group {group!r}; expected one of {', '.join(GROUPS)}")


def names(group: str) -> list[str]:
    """Sorted names of the usable (loadable, non-duplicate) plugins of ``group``."""
    _check_group(group)
    out = []
    for name, entries in _scan()[group].items():
        if len(entries) == 1 and entries[0].load() is not None:
            out.append(name)
    return sorted(out)


def _get(group: str, name: str):
    _check_group(group)
    entries = _scan()[group].get(name)
    kind = _KIND[group]
    if not entries:
        avail = names(group)
        raise PluginError(
            f"unknown {kind} {name!r}; registered {kind} names: {', '.join(avail) if avail else '(none)'}")
    if len(entries) > 1:
        raise PluginError(entries[0].error + "; uninstall one of them")
    e = entries[0]
    obj = e.load()
    if obj is None:
        raise PluginError(
            f"{kind} plugin {name!r} ({e.target}, from {e.distribution} {e.version}) is broken: {e.error}")
    return obj


def get_basis(name: str):
    """The basis factory registered as ``name``: call it as ``factory(n_terms, **params)``.

    Raises
    ------
    PluginError
        Unknown name (the message lists the registered ones), broken plugin, or duplicate name.
    """
    return _get(BASES, name)


def get_solver(name: str):
    """The solver instance registered as ``name`` (see :class:`surfvar.api.Solver`)."""
    return _get(SOLVERS, name)


def get_class(name: str):
    """The admissible error class registered as ``name`` (see :class:`surfvar.api.AdmissibleClass`)."""
    return _get(CLASSES, name)


def get_importer(name: str):
    """The importer registered as ``name`` (an object with ``sniff`` and ``load``)."""
    return _get(IMPORTERS, name)


def _usable(group: str) -> dict:
    return {name: _get(group, name) for name in names(group)}


def _precedence(group: str, name: str) -> tuple[bool, str]:
    """Sort key of a plugin name: surfvar's own first, then by name."""
    entries = _scan()[group].get(name, [])
    builtin = bool(entries) and all(e.distribution.lower() == _SELF for e in entries)
    return (not builtin, name)


def importers() -> dict:
    """``{name: importer}`` of all usable importers in precedence order: surfvar's own first,
    then third-party ones, each in name order (see "Precedence" above)."""
    usable = _usable(IMPORTERS)
    return {name: usable[name] for name in sorted(usable, key=lambda n: _precedence(IMPORTERS, n))}


def _importer_conflicts() -> dict[str, str]:
    """``{name: why}`` for usable third-party importers that claim an extension (for the same
    kind of data) an importer of higher precedence also claims."""
    out: dict[str, str] = {}
    earlier: list[tuple[str, object]] = []
    for name, imp in importers().items():
        exts = {str(e).lower() for e in getattr(imp, "extensions", ()) or ()}
        kind = getattr(imp, "kind", None)
        clash = [(other, sorted(exts & {str(e).lower() for e in getattr(o, "extensions", ()) or ()}))
                 for other, o in earlier if getattr(o, "kind", None) == kind]
        clash = [(other, common) for other, common in clash if common]
        if clash and _precedence(IMPORTERS, name)[0]:      # surfvar's own readers share .yaml by design
            out[name] = "; ".join(f"claims {', '.join(common)} like {other!r}, which is tried first (pick {name!r} "
                                  "by name to use it)" for other, common in clash)
        earlier.append((name, imp))
    return out


def bases() -> dict:
    """``{name: factory}`` of all usable bases."""
    return _usable(BASES)


def solvers() -> dict:
    """``{name: solver}`` of all usable solvers."""
    return _usable(SOLVERS)


def classes() -> dict:
    """``{name: class}`` of all usable admissible error classes."""
    return _usable(CLASSES)


def describe() -> list[PluginInfo]:
    """Every entry point of every group with its distribution, target and status.

    Loads every plugin (that is how a broken one is found); sorted by group, then name.
    """
    out = []
    scan = _scan()
    for group in GROUPS:
        for name in sorted(scan[group]):
            for e in scan[group][name]:
                if e.status == "ok":
                    e.load()
    conflicts = _importer_conflicts()
    for group in GROUPS:
        for name in sorted(scan[group]):
            for e in scan[group][name]:
                status, error = e.status, e.error
                if group == IMPORTERS and status == "ok" and name in conflicts:
                    status, error = "conflict", conflicts[name]
                out.append(PluginInfo(group, name, e.distribution, e.version, e.target, status, error))
    return out
