"""The medium after each surface: glass tokens -> :class:`surfvar.model.Medium`.

``REFL`` keeps the incident medium (a mirror); ``AIR`` or no token is air; quoted names are
private-catalog glasses (an index table, or one index for a single ``PWL`` wavelength);
fictitious codes ``nnn.vvv``, six-digit codes and the ``nd:vd`` form some exporters write are
model glasses; anything else is a catalog name (``NBK7_SCHOTT``) looked up through
:func:`surfvar.glass.lookup` with the user's catalogs. A sequence gives no nd/vd for a catalog
glass, so an unknown one is refused even with ``glass_fallback="model"``. SCHOTT's obsolete glasses
(``BK7_SCHOTT``, ``SK16``) are built in with SCHOTT's data, each noted with its source; with the
opt-in ``glass_substitute="successor"`` an obsolete SCHOTT glass no source has (``LASF9_SCHOTT``)
becomes SCHOTT's tabulated lead-free successor, and with ``"other-catalog"`` a glass of that name from any catalog
(the optional database included) is taken; both are reported in the first notes.
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Mapping

from surfvar.errors import InputError, SurfvarError, UnsupportedFeatureError
from surfvar.model import AIR, Medium

from .codes import FICT_RE, NDVD_RE, SIXDIGIT_RE, decode_fictitious, fictitious_code
from .lexer import Token
from .records import LensEntry


class Media:
    """Resolves the glass tokens of ``lens`` (``glass_catalogs``: AGF paths, catalog names or
    mappings of user glasses; ``glass_fallback``: a checked option)."""

    def __init__(self, lens: LensEntry, glass_catalogs=(), glass_fallback: str = "none",
                 glass_substitute: tuple[str, ...] = ()):
        self.lens = lens
        self.glass_catalogs = tuple(glass_catalogs)
        self.glass_fallback = glass_fallback
        self.glass_substitute = tuple(glass_substitute)
        self._catalog_opts = None
        self.replaced: list[tuple[str, Medium, int]] = []   # (description, medium, first surface)

    def resolve(self) -> list[Medium]:
        """The medium after every surface, in order (a mirror keeps the incident medium)."""
        cache: dict[str, Medium] = {}
        out: list[Medium] = []
        current = AIR
        for i, s in enumerate(self.lens.surfs):
            if s.mirror:
                out.append(current)
                continue
            if s.glass is None:
                m = AIR
            else:
                key = ("Q" if s.glass.quoted else "U") + s.glass.upper
                if key not in cache:
                    cache[key] = self.medium(s.glass, s.glass_line, i)
                m = cache[key]
            out.append(m)
            current = m
        self.resolved = out
        return out

    def medium(self, tok: Token, line: int, i: int) -> Medium:
        """The medium a glass token of surface ``i`` (on ``line``) names."""
        where = f"{self.lens.source}:{line}: surface {i}"
        text = tok.text.strip()
        u = text.upper()
        if u == "AIR":
            return AIR
        if u in self.lens.private:
            wls, idx, pline, name = self.lens.private[u]
            if wls is None:
                raise UnsupportedFeatureError(f"{where}: {idx}")
            if len(wls) == 1:
                return Medium(kind="constant", name=name, index=idx[0])
            pairs = sorted(zip(wls, idx))
            if any(a[0] == b[0] for a, b in zip(pairs, pairs[1:])):
                raise InputError(f"{self.lens.source}:{pline}: private glass {name!r}: repeated PWL wavelength")
            return Medium(kind="formula", name=name, formula="table",
                          coefficients=tuple([p[0] for p in pairs] + [p[1] for p in pairs]))
        if tok.quoted:
            raise InputError(f"{where}: glass {text!r} is quoted (a private-catalog glass) but no PRV "
                             "entry defines it (private glasses: "
                             f"{', '.join(v[3] for v in self.lens.private.values()) or 'none'})")
        m = FICT_RE.match(text)
        if m:
            nd, vd = decode_fictitious(text)
            return _model_glass(nd, vd, text, where)
        m = NDVD_RE.match(text)
        if SIXDIGIT_RE.match(text) or m:
            if m:
                nd, vd = float(m.group(1)), float(m.group(2))
                what = "the nd:vd form (written by some exporters, not by CODE V)"
            else:
                nd, vd = decode_fictitious(f"{text[:3]}.{text[3:]}")
                what = "a six-digit glass code"
            try:
                name = fictitious_code(nd, vd)
            except UnsupportedFeatureError:
                name = text
            self.lens.notes.append(f"surface {i}: glass {text!r} is {what}: model glass nd={nd}, vd={vd}, "
                                   f"named {name!r}")
            return _model_glass(nd, vd, name, where)
        from surfvar import glass

        catalogs, extra = self.catalog_options()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", glass.GlassWarning)
            try:
                med = glass.lookup(text, catalogs=catalogs, extra=extra)
            except SurfvarError as e:
                med = self.substituted(text, catalogs, extra, i)
                if med is not None:
                    return med
                msg = str(e) if text in str(e) else f"glass {text!r}: {e}"
                if self.glass_fallback == "model":
                    msg = (msg.rstrip() + ("" if msg.rstrip().endswith(".") else ".")
                           + " glass_fallback='model' cannot replace it: a CODE V sequence names catalog "
                             "glasses without nd/vd, so there are no values to build a model glass from "
                             "(write the glass as a fictitious code nnn.vvv, or give its catalog).")
                raise type(e)(f"{where}: {msg}") from None
        for w in caught:
            if issubclass(w.category, glass.GlassWarning):
                self.lens.notes.append(f"surface {i}: {w.message}")
            else:  # pragma: no cover
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        if "_" in text and med.kind == "formula" and med.catalog:
            want = text.rsplit("_", 1)[1].upper()
            if want and med.catalog.upper() != want:
                self.lens.notes.append(f"surface {i}: glass {text!r} resolved to {med.name} from the "
                                       f"{med.catalog} catalog ({want} is not available)")
        return med

    def substituted(self, text: str, catalogs, extra, i: int):
        """The opted-in replacement of a catalog glass found nowhere (None: no mode applies)."""
        from surfvar import glass

        if "successor" in self.glass_substitute:
            sub = glass.successor(text)
            if sub is not None:
                med = glass.lookup(sub.successor, ["SCHOTT"], database=False)
                self.replaced.append((f"successor: {sub.describe()}", med, i))
                return med
        if "other-catalog" in self.glass_substitute:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                try:
                    med = glass.lookup(text, catalogs=catalogs, extra=extra, anywhere=True)
                except SurfvarError:
                    return None
            where = str(caught[-1].message).split("; using ", 1)[-1].split(" (if the design")[0] if caught else ""
            self.replaced.append((f"other catalog: {text} -> {where}", med, i))
            return med
        return None

    def replacement_notes(self, media: list) -> list[str]:
        """The loud notes for the replacements (summary first, then one per glass with its surfaces)."""
        if not self.replaced:
            return []
        names = ", ".join(f"{d.split(': ', 1)[1].split(' ')[0]} -> {m.name}" for d, m, _ in self.replaced)
        head = (f"GLASS SUBSTITUTION: {len(self.replaced)} catalog glass(es) not found were REPLACED at the "
                f"user's request (glass_substitute {', '.join(self.glass_substitute)}): {names}; indices differ "
                "from the design's glass")
        out = [head]
        for d, m, _ in self.replaced:
            ks = [k for k, x in enumerate(media) if x == m and not self.lens.surfs[k].mirror]
            out.append(f"glass substitution: {d} on surface(s) {', '.join(map(str, ks)) or '-'}")
        return out

    def catalog_options(self):
        """(catalog names, user glasses) from ``glass_catalogs``: AGF paths are read, other
        strings are catalog names, mappings are user glasses."""
        if self._catalog_opts is None:
            from surfvar import glass

            names, extra = [], {}
            for item in self.glass_catalogs:
                if isinstance(item, Mapping):
                    extra.update(item)
                    continue
                p = Path(str(item))
                if p.suffix.lower() == ".agf" or p.is_file():
                    for k, v in glass.read_agf(p).items():
                        extra.setdefault(k, v)
                else:
                    names.append(str(item))
            self._catalog_opts = (tuple(names), extra or None)
        return self._catalog_opts


def _model_glass(nd: float, vd: float, name: str, where: str) -> Medium:
    try:
        from surfvar import glass
        return glass.model_glass(nd, vd, name)
    except ImportError:  # pragma: no cover
        return Medium(kind="model", name=name, nd=nd, vd=vd)
    except SurfvarError as e:
        raise type(e)(f"{where}: glass {name!r}: {e}") from None
