"""The medium after each surface: GLAS records -> :class:`surfvar.model.Medium` (and mirrors).

Catalog glasses are looked up in the user's AGF catalogs, then in the built-in table and the
optional glass database, restricted to the file's ``GCAT`` catalogs in their order (as OpticStudio
searches them; no ``GCAT``: every catalog), or taken from the file's ``surfvar-glass`` notes;
model glasses are built from nd/vd; pickups follow their source surface. A catalog glass found in
none of the file's catalogs is refused, naming the glass and the options, unless the caller opted
in to a substitution:

* ``glass_substitute="successor"``: an obsolete SCHOTT glass that no source has (most are built
  in with SCHOTT's data, each noted with its source) becomes SCHOTT's lead-free successor from
  :func:`surfvar.glass.successor` (only if the file lists SCHOTT or no catalog);
* ``glass_substitute="other-catalog"``: a glass of that name from a catalog the file does not
  list (another maker's glass: its indices may differ);
* ``glass_fallback="model"``: the nd/vd on its GLAS line, if they pass the rule of
  :meth:`Media.fallback_problem` (docs/conformance.md), as a model glass.

Every substitution is announced in the first notes of the import (one line per glass, with both
nd/vd pairs and the surfaces that use it).
"""
from __future__ import annotations

import warnings
from typing import Any

from surfvar.errors import InputError

from .diagnostics import Log
from .tables import GLASS_NOTE

#: ``glass_fallback`` values: ``none`` (refuse unknown catalog glasses) or ``model``.
GLASS_FALLBACKS = ("none", "model")
_PLACEHOLDER_NDVD = (1.5, 40.0)
_FALLBACK_ND = (1.0, 3.0)          # 1 < nd <= 3
_FALLBACK_VD = (10.0, 120.0)       # 10 <= vd <= 120


def check_glass_fallback(value) -> str:
    """Validate a ``glass_fallback`` option (None = ``"none"``); returns ``"none"`` or ``"model"``."""
    v = "none" if value is None else str(value).strip().lower()
    if v not in GLASS_FALLBACKS:
        raise InputError(f"glass_fallback must be one of {', '.join(GLASS_FALLBACKS)}, got {value!r}")
    return v


class Media:
    """Resolves the glass records of one file (``gcat``: its GCAT list, ``glass_notes``: its
    surfvar glass notes, ``extra``: user AGF glasses, ``fallback``: a checked glass_fallback)."""

    def __init__(self, log: Log, gcat: tuple[str, ...] = (), glass_notes: dict | None = None,
                 extra: dict | None = None, fallback: str = "none", substitute: tuple[str, ...] = ()):
        self.log = log
        self.gcat = gcat
        self.glass_notes = glass_notes or {}
        self.extra = extra or {}
        self.fallback = fallback
        self.substitute = tuple(substitute)
        #: (NAME, "") -> (description, medium) of glasses replaced at the user's request
        self._replaced: dict[tuple[str, str], tuple[str, Any]] = {}
        self._glass_cache: dict[tuple[str, str], Any] = {}
        self._ndvd_names: dict[tuple[float, float], set[str]] = {}
        self._substituted: dict[tuple[str, str], tuple[str, Any]] = {}

    def resolve(self, glasses: list[tuple]) -> list[tuple[bool, Any]]:
        """(mirror?, medium after the surface) for the glass record of every surface."""
        from surfvar import glass
        from surfvar.model import AIR, Medium

        log = self.log
        done: dict[int, tuple[bool, Any]] = {}
        # which catalog-glass names carry each (nd, vd) pair (for the glass_fallback rule)
        self._ndvd_names = {}
        for g in glasses:
            if g[0] == "catalog" and g[4] is not None and g[5] is not None:
                self._ndvd_names.setdefault((g[4], g[5]), set()).add(g[1].upper())

        def resolve(k: int, chain: tuple[int, ...]):
            if k in done:
                return done[k]
            g = glasses[k]
            kind = g[0]
            if kind == "air":
                res = (False, AIR)
            elif kind == "mirror":
                res = (True, AIR)
            elif kind == "pickup":
                src, line = g[1], g[2]
                if not 0 <= src < len(glasses):
                    log.fail(line, f"surface {k}: glass pickup from surface {src}, which does not exist")
                if src in chain or src == k:
                    log.fail(line, f"surface {k}: glass pickups form a cycle through surfaces {chain + (k,)}")
                res = resolve(src, chain + (k,))
            elif kind == "model":
                _, name, nd, vd, dpgf, line = g
                try:
                    if vd == 0.0:       # no dispersion: a constant index (what write_zmx writes for one)
                        if not nd > 0:
                            raise InputError(f"index must be > 0, got {nd}")
                        med = Medium(kind="constant", name=name, index=nd)
                    else:
                        med = glass.model_glass(nd, vd, name)
                except InputError as exc:
                    log.fail(line, f"surface {k}: {exc}")
                if dpgf != 0.0:
                    log.skip(line, "GLAS", f"surface {k}: model-glass partial dispersion dPgF = {dpgf!r} is not "
                                           "modelled (surfvar's model glass is exact at d, F, C only)", aggregate=False)
                res = (False, med)
            else:  # catalog
                _, name, line, solve, nd, vd = g
                res = (False, self.catalog_glass(name, line, k, solve, nd, vd))
            done[k] = res
            return res

        return [resolve(k, ()) for k in range(len(glasses))]

    def catalog_glass(self, name: str, line: int, k: int, solve: int = 0, nd: float | None = None,
                      vd: float | None = None):
        from surfvar import glass

        key = (name.upper(), "")
        if key in self._glass_cache:
            return self._glass_cache[key]
        if name.upper() in self.glass_notes:
            med = self.glass_notes[name.upper()]
            self.log.notes.append(f"glass {name}: dispersion data from the file's {GLASS_NOTE} note")
        else:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                try:
                    med = glass.lookup(name, catalogs=self.gcat, extra=self.extra, strict=bool(self.gcat))
                except InputError as exc:
                    med = self.substituted(name)
                    if med is None:
                        med = self.glass_fallback(name, line, k, solve, nd, vd, str(exc))
            for w in caught:
                self.log.notes.append(f"surface {k}: {w.message}")
        self._glass_cache[key] = med
        return med

    def substituted(self, name: str):
        """The medium the opted-in ``glass_substitute`` modes give for a catalog glass the file's
        catalogs lack (None: no mode applies), recorded for :meth:`substitution_notes`."""
        from surfvar import glass

        if "successor" in self.substitute and (not self.gcat or "SCHOTT" in self.gcat):
            sub = glass.successor(name)
            if sub is not None:
                med = glass.lookup(sub.successor, ["SCHOTT"], database=False)
                self._replaced[(name.upper(), "")] = (f"successor: {sub.describe()}", med)
                return med
        if "other-catalog" in self.substitute:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                try:
                    med = glass.lookup(name, catalogs=self.gcat, extra=self.extra, anywhere=True)
                except InputError:
                    return None
            where = str(caught[-1].message).split("; using ", 1)[-1].split(" (if the design")[0] if caught else ""
            self._replaced[(name.upper(), "")] = (f"other catalog: {name} (not in the file's catalogs "
                                                  f"{', '.join(self.gcat) or '-'}) -> {where}", med)
            return med
        return None

    def fallback_problem(self, name: str, solve: int, nd: float | None, vd: float | None) -> str | None:
        """Why the nd/vd on a catalog glass's GLAS line cannot stand in for the glass (None: they can).

        The rule (docs/conformance.md): solve type 0 (fixed glass); nd and vd given, finite, with
        ``1 < nd <= 3`` and ``10 <= vd <= 120`` (the range of optical glasses and crystals); not
        OpticStudio's placeholder pair 1.5 / 40; and not written for a differently named glass in
        the same file too (then the values are a copy, not data of this glass).
        """
        if solve == 3:
            return ("its GLAS line has solve type 3 (substitute): the nd/vd stored there are left over "
                    f"from before the substitution, not data of {name}")
        if nd is None or vd is None:
            return "its GLAS line gives no numeric nd/vd"
        if (nd, vd) == _PLACEHOLDER_NDVD:
            return "the nd 1.5 / vd 40 on its GLAS line are OpticStudio's placeholder values, not glass data"
        if not (_FALLBACK_ND[0] < nd <= _FALLBACK_ND[1] and _FALLBACK_VD[0] <= vd <= _FALLBACK_VD[1]):
            return (f"the nd {nd:g} / vd {vd:g} on its GLAS line are not glass data (a real glass has "
                    f"{_FALLBACK_ND[0]:g} < nd <= {_FALLBACK_ND[1]:g}, {_FALLBACK_VD[0]:g} <= vd <= "
                    f"{_FALLBACK_VD[1]:g})")
        others = sorted(self._ndvd_names.get((nd, vd), set()) - {name.upper()})
        if others:
            return (f"the same nd {nd:.10g} / vd {vd:.10g} are written for {', '.join(others)} in this file, "
                    f"so they are not data of {name}")
        return None

    def glass_fallback(self, name: str, line: int, k: int, solve: int, nd, vd, msg: str):
        """A catalog glass that is not found: refuse (default) or, with ``glass_fallback="model"``
        and usable nd/vd on the GLAS line, a model glass from them (with a loud note)."""
        from surfvar import glass

        log = self.log
        problem = self.fallback_problem(name, solve, nd, vd)
        msg = msg.rstrip() + ("" if msg.rstrip().endswith(".") else ".")
        if self.fallback != "model":
            if problem is None:
                hint = (f" Or pass --glass-fallback model (Python: glass_fallback='model') to use the nd "
                        f"{nd:.6g} / vd {vd:.6g} written on the GLAS line as a model glass (an approximation).")
            else:
                hint = f" --glass-fallback model would not help: {problem}."
            if "successor" in self.substitute and glass.successor(name) is not None and self.gcat \
                    and "SCHOTT" not in self.gcat:
                hint += (f" (--glass-substitute successor does not apply: the file's catalogs "
                         f"{', '.join(self.gcat)} do not include SCHOTT.)")
            log.fail(line, f"surface {k}: {msg}{hint}")
        if problem is not None:
            log.fail(line, f"surface {k}: {msg} --glass-fallback model cannot replace it: {problem}.")
        try:
            med = glass.model_glass(nd, vd, name)
        except InputError as exc:        # pragma: no cover - the range rule above is stricter
            log.fail(line, f"surface {k}: glass {name}: {exc}")
        self._substituted[(name.upper(), "")] = (f"{name} (nd {nd:.10g}, vd {vd:.10g}, GLAS line {line})", med)
        return med

    def substitution_notes(self, system) -> list[str]:
        """The loud notes for glasses replaced at the user's request: ``glass_substitute`` first
        (a summary line, then one line per glass with both nd/vd pairs and its surfaces), then
        ``glass_fallback="model"`` (likewise). Pickups are included in the surface lists."""
        return self._replacement_notes(system) + self._fallback_notes(system)

    def _surfaces_of(self, system, med) -> str:
        ks = [i for i, s in enumerate(system.surfaces) if not s.is_dummy and not s.mirror and s.medium == med]
        return ", ".join(map(str, ks)) or "-"

    def _replacement_notes(self, system) -> list[str]:
        if not self._replaced:
            return []
        modes = ", ".join(self.substitute)
        names = ", ".join(f"{k[0]} -> {med.name}" for k, (_, med) in self._replaced.items())
        head = (f"GLASS SUBSTITUTION: {len(self._replaced)} catalog glass(es) the file's catalogs lack were "
                f"REPLACED at the user's request (--glass-substitute {modes}): {names}; indices differ from the "
                "design's glass")
        return [head] + [f"glass substitution: {what} on surface(s) {self._surfaces_of(system, med)}"
                         for what, med in self._replaced.values()]

    def _fallback_notes(self, system) -> list[str]:
        if not self._substituted:
            return []
        items = []
        for what, med in self._substituted.values():
            ks = [i for i, s in enumerate(system.surfaces) if not s.is_dummy and not s.mirror and s.medium == med]
            items.append(f"{what} on surface(s) {', '.join(map(str, ks)) or '-'}")
        names = ", ".join(w.split(" (")[0] for w, _ in self._substituted.values())
        head = (f"GLASS FALLBACK: {len(items)} catalog glass(es) not found were REPLACED by model glasses "
                f"built from the nd/vd written on their GLAS lines ({names}); the dispersion is an "
                "approximation (nd, vd only), not the vendor's formula")
        return [head] + [f"glass fallback: {it}" for it in items]
