"""Reading prescriptions and ray dumps through the importer plugins.

An importer plugin (entry-point group ``surfvar.importers``) is an :class:`Importer`: a name, the
file extensions it usually reads, ``sniff(path) -> bool`` (decides by content, not only by
extension) and ``load(path, **options) -> Imported``. The core finds importers only through the
registry, so a third party can add a format.

``Imported`` carries the system (or the ray table), and the keywords the reader ignored with the
reason for each, so ``surfvar import`` can list them: nothing is dropped silently.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .errors import InputError, SurfvarError

__all__ = ["Importer", "Imported", "Ignored", "read_text", "head_text", "load", "load_system", "detect"]


@dataclass(frozen=True)
class Ignored:
    """A keyword a reader skipped: where (line number, 1-based, or 0), the keyword, and why."""

    line: int
    keyword: str
    reason: str


@dataclass
class Imported:
    """What an importer returns."""

    system: object | None = None          # OpticalSystem
    rays: object | None = None            # RayTable, or a list of them
    ignored: list[Ignored] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    format: str = ""
    source: str = ""


@dataclass(frozen=True)
class Importer:
    """An importer plugin. ``kind`` is ``system`` or ``rays`` (what ``load`` produces)."""

    name: str
    extensions: tuple[str, ...]
    sniff: Callable[[Path], bool]
    load: Callable[..., Imported]
    kind: str = "system"
    description: str = ""


def read_text(path: Path | str) -> tuple[str, str]:
    """Read a text file in whatever encoding lens-design programs write.

    Detection order: BOM ``FF FE`` → UTF-16LE, ``FE FF`` → UTF-16BE, ``EF BB BF`` →
    UTF-8-sig; a NUL-interleaved body without BOM → UTF-16 by the position of the NULs; otherwise
    strict UTF-8, then cp1252, then Latin-1. Returns ``(text, encoding)``.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{p}: cannot read file ({exc.strerror or exc})") from None
    if raw.startswith(b"\xff\xfe"):
        enc, body = "utf-16-le", raw[2:]
    elif raw.startswith(b"\xfe\xff"):
        enc, body = "utf-16-be", raw[2:]
    elif raw.startswith(b"\xef\xbb\xbf"):
        enc, body = "utf-8", raw[3:]
    else:
        head = raw[:400]
        if len(head) >= 4 and head.count(b"\x00") > len(head) // 4:
            enc = "utf-16-le" if head[1:2] == b"\x00" else "utf-16-be"
            body = raw
        else:
            for enc in ("utf-8", "cp1252", "latin-1"):
                try:
                    return raw.decode(enc), enc
                except UnicodeDecodeError:
                    continue
    try:
        return body.decode(enc), enc
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: not valid {enc} text (byte {exc.start})") from None


def read_lines(path: Path | str, expected: str) -> tuple[list[str], str, int]:
    """The lines of a text export (:func:`read_text`, BOM dropped, any newline convention), its
    encoding, and the index of its first non-blank line.

    Raises
    ------
    InputError
        ``"<path>: empty file, expected <expected>"`` when no line holds anything.
    """
    text, enc = read_text(path)
    lines = text.lstrip("\ufeff").replace("\r\n", "\n").replace("\r", "\n").split("\n")
    first = next((k for k, line in enumerate(lines) if line.strip()), None)
    if first is None:
        raise InputError(f"{path}: empty file, expected {expected}")
    return lines, enc, first


def head_text(path: Path | str, size: int = 4096) -> str | None:
    """The first ``size`` bytes of a file decoded as UTF-8 (for importers' ``sniff``), or None
    when the file cannot be read or is not UTF-8 there (a multi-byte character cut at the end
    is dropped)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(size)
    except OSError:
        return None
    try:
        return head.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start >= len(head) - 3:
            return head[:exc.start].decode("utf-8", errors="strict")
        return None


def detect(path: Path | str, kind: str | None = None):
    """The importer that recognises ``path`` by content; among several, the one claiming the
    file's extension, then the first in the registry's precedence (surfvar's own importers before
    third-party ones: :mod:`surfvar.registry`, "Precedence")."""
    from . import registry

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected a prescription file")
    candidates = []
    for rank, (name, imp) in enumerate(registry.importers().items()):
        if kind is not None and imp.kind != kind:
            continue
        try:
            ok = imp.sniff(p)
        except SurfvarError:
            ok = False
        except Exception:  # a broken third-party sniffer must not break detection
            ok = False
        if ok:
            candidates.append((rank, imp))
    if not candidates:
        names = ", ".join(sorted(registry.importers()))
        raise InputError(f"{p}: format not recognised (tried importers: {names})")
    suffix = p.suffix.lower()
    candidates.sort(key=lambda c: (suffix not in {str(e).lower() for e in c[1].extensions}, c[0]))
    return candidates[0][1]


def load(path: Path | str, kind: str | None = None, importer: str | None = None, **options) -> Imported:
    """Import ``path`` with the importer detected by content, or with the importer registered as
    ``importer`` (a name from ``surfvar plugins``)."""
    if importer is not None:
        from . import registry

        imp = registry.get_importer(importer)
        if not Path(path).is_file():
            raise InputError(f"{path}: no such file")
    else:
        imp = detect(path, kind=kind)
    result = imp.load(Path(path), **options)
    result.format = result.format or imp.name
    result.source = result.source or str(path)
    if result.system is not None and not (result.system.name or "").strip() and result.format in ("zemax", "codev"):
        # an untitled prescription (no Zemax NAME, no CODE V TITLE) is named after its file, as
        # lens-design programs show it, rather than left blank (and printed as "system")
        stem = Path(str(path)).stem
        result.system = result.system.with_changes(name=stem)
        result.notes = list(result.notes) + [f"untitled prescription: named {stem!r} after its file"]
    return result


def load_system(path: Path | str, **options):
    """Import ``path`` and return its OpticalSystem."""
    result = load(path, kind="system", **options)
    if result.system is None:
        raise InputError(f"{path}: holds no optical system")
    return result.system
