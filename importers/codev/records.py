"""The record of one CODE V lens entry between the parser and the converter.

:class:`LensEntry` holds what the commands said, before any optics: the system data and one
:class:`SurfaceRecord` per surface (object .. image) in lens units, with the line of each value,
so that the converter's errors can still name the line.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from surfvar.importing import Ignored

from .lexer import Token


@dataclass
class ApertureRecord:
    """A clear aperture or obscuration of a surface, as its commands give it (lens units)."""

    role: str               # "clear" | "obs" | "hole"
    family: str             # "C" | "R" | "E"
    line: int
    r: float | None = None
    hx: float | None = None
    hy: float | None = None
    dx: float = 0.0
    dy: float = 0.0


@dataclass
class SurfaceRecord:
    """What the commands say about one surface, in lens units, with the line of each value."""

    role: str                       # "object" | "surface" | "image"
    line: int
    value: float = 0.0              # first value of the S line (radius or curvature), lens units
    value_is_radius: bool = True
    x_value: float | None = None    # RDX (radius) or CUX (curvature), lens units
    x_is_radius: bool = True
    curv_x_line: int = 0
    thickness: float = 0.0
    glass: Token | None = None
    glass_line: int = 0
    mirror: bool = False
    profile: str | None = None      # SPH CON ASP YTO
    profile_line: int = 0
    conic: float | None = None
    asp: dict = field(default_factory=dict)         # letter -> value
    asp_line: int = 0
    sps: str | None = None
    sps_line: int = 0
    sps_number: Token | None = None
    sco: dict = field(default_factory=dict)         # "C12"/"K"/"NRADIUS" -> (value, line)
    label: str = ""
    apertures: list = field(default_factory=list)   # ApertureRecord
    edge: float | None = None
    dec: dict = field(default_factory=dict)         # XDE.. -> value
    dec_line: int = 0
    dec_type: str = "basic"
    ret: "SurfaceRecord | None" = None
    ret_line: int = 0
    int_file: tuple | None = None   # (file name, line) of an INT deformation

    @property
    def curvature(self) -> float:
        if self.value_is_radius:
            return 0.0 if self.value == 0.0 else 1.0 / self.value
        return self.value

    @property
    def curv_x(self) -> float | None:
        if self.x_value is None:
            return None
        if self.x_is_radius:
            return 0.0 if self.x_value == 0.0 else 1.0 / self.x_value
        return self.x_value

    @property
    def radius_x(self) -> float:
        """Radius from RDX/CUX (lens units); 0 = infinite."""
        if self.x_value is None or self.x_value == 0.0:
            return 0.0
        return self.x_value if self.x_is_radius else 1.0 / self.x_value

@dataclass
class LensEntry:
    """One lens entry as written: its surfaces (object .. image) and the system data, in lens
    units, with the lines errors must name; ``ignored`` / ``notes`` collect what the reader
    reports."""

    source: str
    surfs: list[SurfaceRecord]
    rdm: bool | None                # True radius mode, False curvature mode, None unset
    dim: str
    wl: list[float] | None
    wl_line: int
    wtw: list[float] | None
    ref: int | None
    ref_line: int
    aperture: tuple[str, float, int] | None
    fields: dict[str, list[float]]
    field_kind: str | None
    field_line: int
    field_qualified: bool
    title: str
    stop: tuple[SurfaceRecord, int] | None
    private: dict[str, tuple]
    n_added: int
    ignored: list[Ignored]
    notes: list[str]
    default_radius: bool = True     # how S-line values were read without RDM (radii: CODE V's default)

    def index(self, surf: SurfaceRecord) -> int:
        for i, s in enumerate(self.surfs):
            if s is surf:
                return i
        return -1
