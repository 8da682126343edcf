"""The record of one ``.zmx`` file between the parser and the converter.

:class:`ZmxFile` holds what the file says, before any optics: the header lines by keyword and one
:class:`SurfaceRecord` per ``SURF`` block in lens units, each value with the line it came from,
so that the converter's errors can still name the line.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .lexer import Line


@dataclass
class Header:
    """The system part of the file: the used header lines by keyword (all ``WAVM`` lines, the last
    line of every other keyword), the title, the notes text, the surfvar glass notes, the ``GCAT``
    catalogs and the lens-unit scale (mm per unit)."""

    lines: dict[str, list[Line]] = field(default_factory=dict)
    notes: str = ""
    name: str = ""
    glass_notes: dict[str, Any] = field(default_factory=dict)
    gcat: tuple[str, ...] = ()
    scale: float = 1.0


@dataclass
class SurfaceRecord:
    """One ``SURF`` block as written (lens units), with the line of each value.

    ``parm`` / ``xdat``: slot -> (value, line). ``glass``: ``("air",)``, ``("mirror",)``,
    ``("pickup", source, line)``, ``("model", name, nd, vd, dPgF, line)`` or
    ``("catalog", name, line, solve, nd or None, vd or None)``. ``apertures``: (keyword, a, b,
    line); ``obdc``: (dx, dy, line) or None; ``fimp``: (the import file's name, line) of a non-empty
    ``FIMP`` line (a Grid Sag surface's ``.DAT``) or None.
    """

    number: int
    line: int
    type: str = "STANDARD"
    type_line: int = 0
    curv: float = 0.0
    coni: float = 0.0
    disz: float | None = None
    parm: dict[int, tuple[float, int]] = field(default_factory=dict)
    xdat: dict[int, tuple[float, int]] = field(default_factory=dict)
    glass: tuple = ("air",)
    diam: float | None = None
    stop: bool = False
    stop_line: int | None = None
    comment: str = ""
    apertures: list[tuple] = field(default_factory=list)
    obdc: tuple | None = None
    fimp: tuple | None = None       # (file name, line) of a non-empty FIMP line


@dataclass
class ZmxFile:
    """A parsed ``.zmx`` file: the header and the surface blocks (``SURF 0`` .. image)."""

    header: Header
    surfaces: list[SurfaceRecord]
