"""CODE V sequence files (``.seq``): reader and writer.

Reader
------
:data:`IMPORTER` (entry point ``codev``) reads a CODE V lens-entry sequence into an
:class:`~surfvar.model.OpticalSystem`; :func:`read_seq_text` does the same for a string and
:func:`write_seq` goes the other way. Syntax (FORMATS.md §5): ``;`` separates commands, ``!``
starts a comment, a line ending in ``&`` continues on the next line, strings are quoted with
``'`` or ``"``, keywords are case-insensitive and matched on their first three letters
(``TITLE`` = ``TIT``). Commands are interpreted in file order, the way CODE V executes them:
``S`` inserts a surface in front of the image, ``SO``/``SI`` edit the object/image surface, and a
surface command without a surface qualifier applies to the surface entered last. Qualifiers
``Sk``, ``SO``/``S0``, ``SI``, ranges ``Sj..k`` (``Sj..I``) pick other surfaces.

Units. ``DIM M|C|I`` (mm, cm, inch) scales every length to mm wherever ``DIM`` appears in the
file: radii, thicknesses, decentres, apertures, EPD, object heights, normalization radii,
polynomial coefficients (lens units, normalized coordinates), and the ``ASP`` coefficient of
r^(2i) by ``s^(1-2i)``. ``WL`` is in nm (converted to µm through an exact decimal shift).

Decisions the reader makes, each reported in ``Imported.notes``:

* ``RDM`` missing -> radius mode, as CODE V does (ray-optics assumes curvature mode).
* an object distance of magnitude >= 1e9 lens units is taken as infinite (as Zemax's own
  CODE V converter does).
* the ``SI`` thickness is a defocus: it is added to the gap in front of the image.
* ``K``/``A``..``J`` without a profile command imply ``CON``/``ASP``.
* no ``STO`` -> the stop is surface 1 (CODE V's default).

Surface profiles map onto surfvar shapes (built only through :func:`surfvar.shapes.shape_from_dict`):

* ``SPH`` -> sphere (plane when the curvature is 0 and no profile command was given),
  ``CON`` + ``K`` -> conic, ``ASP`` + ``K A B C D E F G H J`` -> even asphere with
  ``coefficients = [0, A, B, ...]`` (CODE V has no r^2 term, A is r^4).
* ``YTO`` -> toroidal: the y profile (``RDY``/``CUY``, ``K``, ``A``.. on y^4..) swept about an axis
  parallel to y at the radius ``RDX`` (0 or missing = infinite). This is how Zemax's converter maps
  CODE V Y-toroids onto TOROIDAL; ``XTO`` and ``CYL`` are refused.
* ``SPS XYP`` -> xy_polynomial: ``SCO Cj`` is Zemax term ``t = j - 1`` (both orders are
  ``t = d(d+1)/2 + n`` for x^m y^n), ``C1``/``SCO K`` is the conic, ``SCO NRADIUS`` the
  normalization radius (default 1 lens unit).
* ``SPS ZFR`` -> zernike_sag, ordering ``fringe``: ``C1`` = K, ``C3`` = normalization radius (or
  ``SCO NRADIUS``), ``C4..C40`` = fringe Z1..Z37 (FORMATS.md §7, Zemax's converter and a public
  CODE V COM script use the same offset). ``SPS ZRN`` -> ordering ``standard`` (Noll,
  RMS-normalized) **with the same layout** (``C1`` = K, ``C3`` = radius, ``C(j+3)`` = Zj). That ZRN
  layout is an assumption: no public ZRN sample was found. A nonzero ``C2`` is refused (its meaning
  is not known). CODE V evaluates the polynomial everywhere, so ``extrapolate=True``.
* every other ``SPS`` type (``ODD``, ``QBF``, ``QCN``, user surfaces...), diffractive and
  holographic surfaces (``DIF``, ``HOE``, ``HCO``...), gratings, interferogram deformations,
  zoom with more than one position, and anamorphic ``RDX`` on non-toroidal surfaces raise
  :class:`~surfvar.errors.UnsupportedFeatureError` naming file, line and surface.

Decentres (FORMATS.md §6). ``XDE YDE ZDE`` (lens units) and ``ADE BDE CDE`` (degrees) become a
:class:`~surfvar.model.Transform` with ``order=0`` (translate, then tilt about x, new y, new z)
and ``tilt_x = -ADE``, ``tilt_y = -BDE``, ``tilt_z = +CDE``: CODE V's alpha and beta are
left-handed, gamma right-handed. Types: basic (default) -> ``Surface.decenter``, ``after="none"``;
``DAR`` -> ``after="reverse"``; ``BEN`` -> ``after="bend"``; ``REV`` -> the surface is not moved
(``decenter=None``) and the inverse transform is applied after it (``after=T.inverse()``);
``RET Sk`` -> ``Surface.return_to = k``.

**Tilt sign, and why.** No CODE V manual text stating the handedness was found in the public
sources searched. The evidence for the negation: (1) the vendor's own "Macro to convert Code V
sequence files to ZEMAX" (v2.06.4) writes Zemax coordinate-break tilts ``-ADE, -BDE, +CDE``;
(2) ray-optics' ``euler2opt`` ("alpha and beta are left-handed") negates exactly those two;
(3) decisively, a real CODE V design: the F/4 three-mirror example ``threemir.seq`` in ray-optics'
test data (designer initials ORA, the CODE V vendor; DAR decentres ``YDE 48.7; ADE 8.44`` etc.
and decentred rectangular mirror apertures). Read with ``tilt_x = -ADE`` and traced with
surfvar's tracer, every field's beam falls inside all three of the designer's mirror apertures
(primary footprint y = 23..176 mm in an aperture spanning 21..178 mm) and focuses at the tilted
``SI`` to spots of 3-9 µm; with the opposite sign the beam misses the primary's aperture
completely and lands 298 mm from the image centre, 11.5 mm wide. (The same design confirms that
the ``SI`` thickness is a defocus: ignored, the spots grow to 4.1 mm.) Consequence, checked in
``tests/test_codev.py``: a fold mirror ``ADE +45`` + ``BEN`` sends a beam travelling along +z
to **-y**, while the Zemax coordinate break ``tilt x = +45`` (OL ``one_mirror_up_45deg.zmx``,
FORMATS.md §4) sends it to **+y**; ``ADE -45`` is the CODE V spelling of that Zemax "fold up".
ray-optics' ZMX reader, which copies CB tilts into its CODE V-style angles without negating
them, therefore mirrors tilted Zemax systems.

Apertures: ``CIR r`` (clear) -> ``Aperture("circular", r_max=r)`` and ``semi_diameter = r``;
``REX/REY`` -> rectangular, ``ELX/ELY`` -> elliptical, ``ADX/ADY`` -> the aperture's decentre,
``OBS`` -> obscuration; ``CIR EDG r`` (edge/mechanical aperture, not clipping) sets only
``semi_diameter`` and only when the surface has no clear circular aperture; ``HOL`` (a hole rays
pass through without meeting the surface) and rotated rectangles/ellipses are refused.

Glasses: ``REFL`` (mirror, the incident medium continues), ``AIR``, private catalogs
(``PRV; PWL λ..; 'NAME' n..; END``) as ``Medium(kind="formula", formula="table",
coefficients=[λ_µm..., n...])`` sorted by wavelength (one ``PWL`` wavelength -> a constant
index), fictitious glasses ``nnn...vvv`` (e.g. ``517000.520000`` -> nd 1.517000, vd 52.0; decoded
with exact decimal arithmetic), the ``nd:vd`` form some exporters write, and catalog names through
:func:`surfvar.glass.lookup` (``NBK7_SCHOTT`` style, hyphens dropped).

Optimization and bookkeeping commands (variable codes ``CCY THC GLC SCC ...``, pickups, solves,
``DER``, vignetting factors, temperature, initials ...) are skipped and recorded with the reason
in ``Imported.ignored``; unrecognised commands are recorded there too.

Writer
------
:func:`write_seq` writes curvature mode (``RDM N``: radii would lose the last bit through 1/c),
``DIM M`` and every float with ``repr``, so that ``read(write(system)) == system`` for every
system this reader produces (and for systems with every shape kind it can express). Foreign
constructs are expressed through equivalent CODE V ones: coordinate breaks and order-1
transforms become dummy planes with basic decentres, catalog-free dispersion formulas become a
private catalog sampled at the system wavelengths, model glasses become fictitious codes. What
CODE V cannot express (explicit frames, r^2 asphere terms, Zernike decentres or clipping,
odd aspheres, sums, float-by-stop apertures, ray aiming off — OpticStudio's RAIM 0, which this
reader cannot express because a CODE V file aims rays at the stop) raises UnsupportedFeatureError.
"""
from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from decimal import Decimal
from fractions import Fraction
from pathlib import Path
from typing import Iterable, Mapping

from surfvar.errors import InputError, SurfvarError, UnsupportedFeatureError
from surfvar.importing import Ignored, Imported, Importer, read_text
from surfvar.model import AIR, Aperture, Field, Medium, OpticalSystem, Surface, SystemAperture, Transform, Wavelength
from surfvar.shapes import shape_from_dict

__all__ = ["IMPORTER", "read_seq_text", "load", "sniff", "write_seq", "save_seq", "fictitious_code",
           "decode_fictitious", "tokenize", "Command", "Token", "OBJECT_INFINITY"]

#: Object distances of at least this magnitude (lens units) are treated as infinite.
OBJECT_INFINITY = 1e9

_LENGTH_SCALE = {"M": 1.0, "C": 10.0, "I": 25.4}
_ASP_LETTERS = "ABCDEFGHJ"          # r^4 .. r^20 (there is no I)


# ============================================================================================
# lexer
# ============================================================================================

@dataclass(frozen=True)
class Token:
    """One word of a command: its text (without quotes) and whether it was quoted."""

    text: str
    quoted: bool = False

    @property
    def upper(self) -> str:
        return self.text.upper()


@dataclass
class Command:
    """A command: ``name`` (upper case, cut to 3 letters), its argument tokens, 1-based line."""

    name: str
    args: list[Token]
    line: int
    word: str = ""      # the command word as written
    head_quoted: bool = False

    def __str__(self) -> str:
        parts = [self.word or self.name] + [repr(t.text) if t.quoted else t.text for t in self.args]
        return " ".join(parts)


def _split_line(text: str, lineno: int, source: str):
    """Split one physical line into tokens and command separators.

    Returns ``(items, continued)``: items are Token or None (a ``;``), ``continued`` is True when
    the line ends in ``&`` outside quotes.
    """
    items: list[Token | None] = []
    buf: list[str] = []
    i, n = 0, len(text)

    def flush():
        if buf:
            items.append(Token("".join(buf)))
            buf.clear()

    while i < n:
        ch = text[i]
        if ch in "'\"" and buf:
            # a quote inside a word (label qualifier L'A'): keep it and the quoted part in the word
            q = ch
            j = text.find(q, i + 1)
            if j < 0:
                raise InputError(f"{source}:{lineno}: unterminated string (missing closing {q})")
            buf.append(text[i:j + 1])
            i = j + 1
            continue
        if ch in "'\"":
            flush()
            q = ch
            j = i + 1
            out = []
            while True:
                if j >= n:
                    raise InputError(f"{source}:{lineno}: unterminated string (missing closing {q})")
                if text[j] == q:
                    if j + 1 < n and text[j + 1] == q:     # doubled quote = literal quote
                        out.append(q)
                        j += 2
                        continue
                    break
                out.append(text[j])
                j += 1
            items.append(Token("".join(out), quoted=True))
            i = j + 1
            continue
        if ch == "!":
            break
        if ch == ";":
            flush()
            items.append(None)
        elif ch.isspace() or ch == ",":
            flush()
        else:
            buf.append(ch)
        i += 1
    flush()
    continued = False
    if items and isinstance(items[-1], Token) and not items[-1].quoted and items[-1].text.endswith("&"):
        last = items.pop()
        if last.text[:-1]:
            items.append(Token(last.text[:-1]))
        continued = True
    return items, continued


def tokenize(text: str, source: str = "<string>") -> list[Command]:
    """Split CODE V sequence text into commands.

    Comments (``!``) are dropped, ``&`` continuations joined, ``;`` separates commands, quoted
    strings become single tokens (``''`` inside a ``'`` string is a quote). Command words are
    upper-cased and cut to their first three letters when longer (``TITLE`` -> ``TIT``).
    """
    commands: list[Command] = []
    cur: list[Token] = []
    start = 0

    def emit():
        nonlocal cur
        if cur:
            head = cur[0]
            if head.quoted:
                name = head.text            # private-catalog glass lines start with a quoted name
            else:
                name = head.upper
                if len(name) > 3 and name.isalpha():
                    name = name[:3]
            commands.append(Command(name, cur[1:], start, head.text, head.quoted))
        cur = []

    for lineno, line in enumerate(text.splitlines(), start=1):
        items, continued = _split_line(line, lineno, source)
        for it in items:
            if it is None:
                emit()
            else:
                if not cur:
                    start = lineno
                cur.append(it)
        if not continued:
            emit()
    emit()
    return commands


# ============================================================================================
# numbers and glass codes
# ============================================================================================

def _number(tok: Token | str, what: str, where: str) -> float:
    s = tok.text if isinstance(tok, Token) else tok
    t = s.strip()
    try:
        v = float(t)
    except ValueError:
        try:
            v = float(t.upper().replace("D", "E"))   # Fortran exponents 1.0D-05
        except ValueError:
            raise InputError(f"{where}: {what}: expected a number, got {s!r}") from None
    if math.isnan(v):
        raise InputError(f"{where}: {what}: expected a number, got {s!r}")
    return v


def _is_number(tok: Token) -> bool:
    if tok.quoted:
        return False
    try:
        _number(tok, "", "")
        return True
    except InputError:
        return False


def _nm_to_um(tok: Token, where: str) -> float:
    """Wavelength token in nm -> µm, by an exact decimal shift (so writing back is exact)."""
    _number(tok, "wavelength (nm)", where)          # validates
    try:
        d = Decimal(tok.text.upper().replace("D", "E"))
    except Exception:
        raise InputError(f"{where}: wavelength (nm): expected a number, got {tok.text!r}") from None
    if not d.is_finite() or d <= 0:
        raise InputError(f"{where}: wavelength must be a positive number of nm, got {tok.text!r}")
    return float(d.scaleb(-3))


def _um_to_nm_text(um: float) -> str:
    """Inverse of :func:`_nm_to_um`: the decimal text in nm that reads back to exactly ``um``."""
    d = Decimal(repr(float(um))).scaleb(3)
    s = format(d.normalize(), "f")
    return s if "." in s else s + ".0"


_FICT_RE = re.compile(r"^(\d+)\.(\d+)$")
_SIXDIGIT_RE = re.compile(r"^\d{6}$")
_NDVD_RE = re.compile(r"^((?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?):((?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)$")


def decode_fictitious(code: str) -> tuple[float, float]:
    """(nd, vd) of a CODE V fictitious-glass code ``IIII.FFFF``.

    ``nd = 1 + I / 10**len(I)`` and ``vd = 100 * 0.FFFF`` (``517000.520000`` -> 1.517, 52.0;
    ``500.700`` -> 1.5, 70.0). Computed with exact rationals and rounded once, so the code written
    by :func:`fictitious_code` reads back to the very same floats.
    """
    m = _FICT_RE.match(code.strip())
    if not m:
        raise InputError(f"{code!r} is not a fictitious glass code (expected digits.digits, e.g. 517000.520000)")
    ipart, fpart = m.groups()
    nd = 1 + Fraction(int(ipart), 10 ** len(ipart))
    vd = Fraction(int(fpart), 10 ** len(fpart)) * 100
    return float(nd), float(vd)


def fictitious_code(nd: float, vd: float) -> str:
    """A CODE V fictitious-glass code (at least 6+6 digits, e.g. ``516800.641700``) that
    :func:`decode_fictitious` maps to exactly (nd, vd).

    Needs ``1 <= nd < 2`` and ``0 <= vd < 100`` (the code cannot express other values).
    """
    nd, vd = float(nd), float(vd)
    if not (1.0 <= nd < 2.0) or not (0.0 <= vd < 100.0):
        raise UnsupportedFeatureError(
            f"model glass nd={nd!r}, vd={vd!r} cannot be written as a CODE V fictitious glass "
            "(needs 1 <= nd < 2 and 0 <= vd < 100)")
    ip = Decimal(repr(nd)) - 1
    fp = Decimal(repr(vd)).scaleb(-2)

    def digits(d: Decimal) -> str:
        s = format(d.normalize(), "f")
        if "." not in s:
            return "0"
        return s.split(".", 1)[1] or "0"

    code = f"{digits(ip).ljust(6, '0')}.{digits(fp).ljust(6, '0')}"   # CODE V's 6+6 digit style
    if decode_fictitious(code) != (nd, vd):  # pragma: no cover - guarded by exact arithmetic
        raise UnsupportedFeatureError(f"cannot encode nd={nd!r}, vd={vd!r} exactly as a fictitious glass")
    return code


# ============================================================================================
# command tables
# ============================================================================================

#: Commands skipped on purpose, with the reason recorded in Imported.ignored.
_IGNORED = {
    **{c: "optimization variable code (the value in the file is used)" for c in
       ("CCY", "CCX", "THC", "GLC", "SCC", "CCF", "DCC", "XDC", "YDC", "ZDC", "ADC", "BDC", "CDC",
        "KC", "AC", "BC", "CC", "DC", "EC", "FC", "GC", "HC", "JC", "RDC", "HCC")},
    **{c: "pickup or solve definition (the value in the file is used)" for c in
       ("PIK", "PIM", "PUX", "PUY", "PUI", "SOL", "UMC", "UMY", "UCY", "IMC")},
    "CUM": "mirror substrate back curvature (drawing only)",
    "THM": "mirror substrate thickness (drawing only)",
    "CLS": "wavelength colour labels",
    "DER": "derivative/optimization control",
    "INI": "designer initials",
    "TEM": "temperature: indices are taken at the glass catalog's reference conditions",
    "PRE": "pressure: indices are relative to air at the catalog's reference conditions",
    "CWL": "coating reference wavelength (coatings are not modelled)",
    "POL": "polarization ray tracing switch (not modelled)",
    "COA": "coating (not modelled)",
    "CA": "clear-aperture computation switch",
    "WID": "wide-angle ray aiming switch (surfvar aims every ray at the stop)",
    "NAM": "lens name",
    "DES": "designer",
    "VUX": "vignetting factor (surfvar samples the full pupil and clips at the apertures)",
    "VLX": "vignetting factor (surfvar samples the full pupil and clips at the apertures)",
    "VUY": "vignetting factor (surfvar samples the full pupil and clips at the apertures)",
    "VLY": "vignetting factor (surfvar samples the full pupil and clips at the apertures)",
    "VAN": "vignetting angle (not modelled)",
}

#: Commands refused: the optics depend on them and surfvar cannot model them.
_REFUSED = {
    "DIF": "diffractive surfaces (DIF) are not supported",
    "HOE": "holographic optical elements (HOE) are not supported",
    "HOR": "diffraction order of a diffractive/holographic surface (not supported)",
    "HWL": "construction wavelength of a diffractive/holographic surface (not supported)",
    "HCT": "diffractive phase type (not supported)",
    "HCO": "diffractive phase coefficients (not supported)",
    "HV1": "hologram construction point (not supported)",
    "HV2": "hologram construction point (not supported)",
    "GRT": "gratings are not supported",
    "GRO": "gratings are not supported",
    "GRS": "gratings are not supported",
    "GRX": "gratings are not supported",
    "GRY": "gratings are not supported",
    "INT": "interferogram surface deformations are not supported",
    "NPS": "non-sequential surfaces are not supported",
    "NSS": "non-sequential surfaces are not supported",
    "ARR": "lens arrays are not supported",
    "UDS": "user-defined surfaces are not supported",
    "USD": "user-defined surfaces are not supported",
    "GRN": "gradient-index media are not supported",
    "CYL": "CODE V cylinders (CYL) are not mapped onto a surfvar shape",
    "XTO": "X toroids (XTO) are not mapped onto a surfvar shape (only YTO is)",
    "DEL": "editing commands (DEL) are not supported in a sequence file",
    "INS": "editing commands (INS) are not supported in a sequence file",
}

_SURFACE_DATA = {"RDY", "RDX", "CUY", "CUX", "THI", "GLA", "RMD", "STO", "SLB", "SPH", "CON",
                 "ASP", "YTO", "K", *_ASP_LETTERS, "XDE", "YDE", "ZDE", "ADE", "BDE", "CDE",
                 "DAR", "BEN", "REV", "RET", "SPS", "SCO", "CIR", "REX", "REY", "ELX", "ELY",
                 "ADX", "ADY", "ARO"}
_SYSTEM_DATA = {"RDM", "LEN", "TIT", "DIM", "WL", "REF", "WTW", "EPD", "FNO", "NA", "NAO",
                "XAN", "YAN", "XOB", "YOB", "XIM", "YIM", "XRI", "YRI", "WTF", "ZOO", "PRV",
                "PWL", "END", "GO"}

_APERTURE_WORDS = {"CLR", "EDG", "OBS", "HOL"}
_SURF_QUAL_RE = re.compile(r"^S(\d+|O|I)(?:\.\.(\d+|I))?$")
_ZOOM_QUAL_RE = re.compile(r"^Z(\d+|A)$")
_FIELD_QUAL_RE = re.compile(r"^F(\d+)$")
_WL_QUAL_RE = re.compile(r"^W(\d+)$")


# ============================================================================================
# parser state
# ============================================================================================

@dataclass
class _Ap:
    role: str               # "clear" | "obs"
    family: str             # "C" | "R" | "E"
    line: int
    r: float | None = None
    hx: float | None = None
    hy: float | None = None
    dx: float = 0.0
    dy: float = 0.0


@dataclass
class _Surf:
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
    apertures: list = field(default_factory=list)   # _Ap
    edge: float | None = None
    dec: dict = field(default_factory=dict)         # XDE.. -> value
    dec_line: int = 0
    dec_type: str = "basic"
    ret: "_Surf | None" = None
    ret_line: int = 0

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


class _Parser:
    def __init__(self, source: str, glass_catalogs=(), glass_fallback: str = "none"):
        self.source = source
        self.glass_catalogs = tuple(glass_catalogs)
        self.glass_fallback = glass_fallback
        self.ignored: list[Ignored] = []
        self.notes: list[str] = []
        self.rdm: bool | None = None        # True radius mode, False curvature mode, None unset
        self.dim = "M"
        self.dim_seen = False
        self.wl: list[float] | None = None
        self.wl_line = 0
        self.wtw: list[float] | None = None
        self.ref: int | None = None
        self.ref_line = 0
        self.aperture: tuple[str, float, int] | None = None
        self.fields: dict[str, list[float]] = {}
        self.field_kind: str | None = None
        self.field_line = 0
        self.title = ""
        self.surfs: list[_Surf] = [_Surf("object", 0), _Surf("image", 0)]
        self.cur = 0
        self.stop: tuple[_Surf, int] | None = None
        self.private: dict[str, tuple[list[float], list[float], int, str]] = {}
        self.in_prv = False
        self.prv_line = 0
        self.pwl: list[float] | None = None
        self.zoom = 1
        self.done = False
        self.n_added = 0
        self._catalog_opts = None
        self.field_qualified = False

    # -- helpers ------------------------------------------------------------------------------
    def where(self, line: int, surf: _Surf | None = None) -> str:
        s = f"{self.source}:{line}"
        if surf is not None:
            s += f": surface {self.index(surf)}"
        return s

    def index(self, surf: _Surf) -> int:
        for i, s in enumerate(self.surfs):
            if s is surf:
                return i
        return -1

    def ignore(self, cmd: Command, reason: str):
        self.ignored.append(Ignored(cmd.line, str(cmd), reason))

    def refuse(self, cmd: Command, reason: str, surf: _Surf | None = None):
        raise UnsupportedFeatureError(f"{self.where(cmd.line, surf)}: {cmd.word or cmd.name}: {reason}")

    def bad(self, cmd: Command, what: str, surf: _Surf | None = None):
        raise InputError(f"{self.where(cmd.line, surf)}: {cmd.word or cmd.name}: {what}")

    def num(self, cmd: Command, tok: Token, what: str) -> float:
        return _number(tok, what, f"{self.where(cmd.line)}: {cmd.word or cmd.name}")

    def resolve_surface(self, cmd: Command, tok: Token) -> list[_Surf]:
        m = _SURF_QUAL_RE.match(tok.upper)
        last = len(self.surfs) - 1

        def idx(s: str) -> int:
            if s == "O":
                return 0
            if s == "I":
                return last
            k = int(s)
            if not 0 <= k <= last:
                self.bad(cmd, f"surface qualifier {tok.text} out of range S0..S{last} "
                              f"(surfaces are numbered as entered so far)")
            return k

        a = idx(m.group(1))
        b = idx(m.group(2)) if m.group(2) else a
        if b < a:
            self.bad(cmd, f"surface range {tok.text} runs backwards")
        return self.surfs[a:b + 1]

    def qualifiers(self, cmd: Command, words: Iterable[str] = ()):
        """Leading qualifiers of ``cmd``: (surfaces, qualifier words, remaining tokens)."""
        words = set(words)
        surfs: list[_Surf] = []
        quals: list[str] = []
        rest = list(cmd.args)
        while rest and not rest[0].quoted:
            u = rest[0].upper
            if _SURF_QUAL_RE.match(u):
                surfs.extend(self.resolve_surface(cmd, rest[0]))
            elif _ZOOM_QUAL_RE.match(u):
                if self.zoom > 1 or u != "Z1":
                    self.refuse(cmd, "zoom-position qualifiers are not supported (one configuration only)")
            elif u in words:
                quals.append(u)
            elif re.match(r"^L(['\"]).*\1$", rest[0].text):
                pass            # aperture/label qualifier L'name': names an item, no optical meaning
            else:
                break
            rest.pop(0)
        return surfs, quals, rest

    def targets(self, cmd: Command, surfs: list[_Surf]) -> list[_Surf]:
        return surfs if surfs else [self.surfs[self.cur]]

    # -- main loop ----------------------------------------------------------------------------
    def run(self, commands: list[Command]):
        for k, cmd in enumerate(commands):
            if self.done:
                rest = commands[k:]
                self.ignored.append(Ignored(cmd.line, f"{len(rest)} command(s) after GO",
                                            "after GO: not part of the lens entry"))
                break
            if self.in_prv:
                self.private_line(cmd)
                continue
            self.dispatch(cmd)
        if self.in_prv:
            raise InputError(f"{self.source}:{self.prv_line}: PRV private catalog has no END")

    def dispatch(self, cmd: Command):
        name = cmd.name
        if name in ("S", "SO", "SI") or re.match(r"^S\d+$", name):
            return self.surface_line(cmd)
        if name in _REFUSED:
            return self.refuse(cmd, _REFUSED[name], self.surfs[self.cur] if self.cur else None)
        if name in _IGNORED:
            return self.ignore(cmd, _IGNORED[name])
        if name == "CUF":
            surfs, _, rest = self.qualifiers(cmd)
            if len(rest) == 1 and _is_number(rest[0]) and self.num(cmd, rest[0], "CUF") == 0.0:
                return self.ignore(cmd, "CUF 0: zero, no effect")
            return self.refuse(cmd, "a nonzero CUF is not interpreted by surfvar", self.surfs[self.cur])
        if name in _SURFACE_DATA:
            return self.surface_data(cmd)
        if name in _SYSTEM_DATA:
            return getattr(self, "sys_" + name)(cmd)
        self.ignore(cmd, "unrecognised command: not interpreted by surfvar (check that it does not change the optics)")

    # -- system data --------------------------------------------------------------------------
    def sys_RDM(self, cmd):
        if not cmd.args:
            self.rdm = True
        else:
            u = cmd.args[0].upper
            if u[:1] not in ("Y", "N"):
                self.bad(cmd, f"expected RDM, RDM Y or RDM N, got {cmd.args[0].text!r}")
            self.rdm = u[:1] == "Y"

    def sys_LEN(self, cmd):
        if self.n_added or self.surfs[0].line or self.surfs[-1].line:
            self.refuse(cmd, "a second LEN (several lenses in one file) is not supported")

    def sys_TIT(self, cmd):
        self.title = " ".join(t.text for t in cmd.args).strip()

    def sys_DIM(self, cmd):
        if not cmd.args or cmd.args[0].upper[:1] not in _LENGTH_SCALE:
            self.bad(cmd, "expected DIM M, DIM C or DIM I (mm, cm, inch)")
        self.dim = cmd.args[0].upper[:1]
        self.dim_seen = True

    def _indexed_list(self, cmd, current: list | None, conv, qual_re, fill=None) -> list:
        args = list(cmd.args)
        if args and qual_re.match(args[0].upper):
            if qual_re is _FIELD_QUAL_RE:
                self.field_qualified = True
            k = int(qual_re.match(args[0].upper).group(1))
            if k < 1 or len(args) != 2:
                self.bad(cmd, f"expected {cmd.name} {args[0].text} value")
            out = list(current or [])
            while len(out) < k:
                out.append(fill)
            out[k - 1] = conv(args[1])
            return out
        if not args:
            self.bad(cmd, "expected at least one value")
        return [conv(t) for t in args]

    def sys_WL(self, cmd):
        self.wl = self._indexed_list(cmd, self.wl, lambda t: _nm_to_um(t, self.where(cmd.line) + ": WL"),
                                     _WL_QUAL_RE)
        self.wl_line = cmd.line

    def sys_WTW(self, cmd):
        self.wtw = self._indexed_list(cmd, self.wtw, lambda t: self.num(cmd, t, "weight"), _WL_QUAL_RE, 1.0)

    def sys_REF(self, cmd):
        if len(cmd.args) != 1:
            self.bad(cmd, "expected REF k (1-based reference wavelength)")
        v = self.num(cmd, cmd.args[0], "reference wavelength")
        if not math.isfinite(v) or v != int(v):
            self.bad(cmd, f"reference wavelength must be an integer, got {cmd.args[0].text}")
        self.ref, self.ref_line = int(v), cmd.line

    def _aperture(self, cmd, kind):
        if len(cmd.args) != 1:
            self.bad(cmd, "expected one value")
        v = self.num(cmd, cmd.args[0], cmd.name)
        if not v > 0:
            self.bad(cmd, f"must be > 0, got {cmd.args[0].text}")
        self.aperture = (kind, v, cmd.line)

    def sys_EPD(self, cmd):
        self._aperture(cmd, "epd")

    def sys_FNO(self, cmd):
        self._aperture(cmd, "fnum")

    def sys_NAO(self, cmd):
        self._aperture(cmd, "object_na")

    def sys_NA(self, cmd):
        self.refuse(cmd, "an image-space NA system aperture is not supported (use EPD, FNO or NAO)")

    def _field(self, cmd, kind):
        if self.field_kind is not None and self.field_kind != kind:
            self.bad(cmd, "field angles (XAN/YAN) and object heights (XOB/YOB) are mixed")
        self.field_kind = kind
        self.field_line = self.field_line or cmd.line
        self.fields[cmd.name[0]] = self._indexed_list(cmd, self.fields.get(cmd.name[0]),
                                                      lambda t: self.num(cmd, t, "field"), _FIELD_QUAL_RE, 0.0)

    def sys_XAN(self, cmd):
        self._field(cmd, "angle")

    sys_YAN = sys_XAN

    def sys_XOB(self, cmd):
        self._field(cmd, "object_height")

    sys_YOB = sys_XOB

    def sys_XIM(self, cmd):
        self.refuse(cmd, "fields given as paraxial image heights (XIM/YIM) are not supported; "
                         "use XAN/YAN or XOB/YOB")

    sys_YIM = sys_XIM

    def sys_XRI(self, cmd):
        self.refuse(cmd, "fields given as real image heights (XRI/YRI) are not supported; "
                         "use XAN/YAN or XOB/YOB")

    sys_YRI = sys_XRI

    def sys_WTF(self, cmd):
        self.fields["W"] = self._indexed_list(cmd, self.fields.get("W"),
                                              lambda t: self.num(cmd, t, "field weight"), _FIELD_QUAL_RE, 1.0)

    def sys_ZOO(self, cmd):
        if len(cmd.args) != 1:
            self.bad(cmd, "expected ZOO n")
        n = self.num(cmd, cmd.args[0], "zoom positions")
        if n != 1:
            self.refuse(cmd, f"{cmd.args[0].text} zoom positions: only single-configuration lenses are supported")

    def sys_PRV(self, cmd):
        self.in_prv = True
        self.prv_line = cmd.line
        self.pwl = None

    def sys_PWL(self, cmd):
        self.bad(cmd, "PWL outside a PRV ... END private catalog")

    def sys_END(self, cmd):
        self.bad(cmd, "END without PRV")

    def sys_GO(self, cmd):
        self.done = True

    def private_line(self, cmd: Command):
        if not cmd.head_quoted and cmd.word.upper() in ("SO", "S", "SI", "GO", "LEN", "PRV"):
            raise InputError(f"{self.source}:{self.prv_line}: PRV private catalog has no END "
                             f"(line {cmd.line} is {cmd.word})")
        if cmd.name == "END" and not cmd.args and cmd.word.upper() == "END":
            self.in_prv = False
            return
        if cmd.name == "PWL" and cmd.word.upper() == "PWL":
            if not cmd.args:
                self.bad(cmd, "PWL needs at least one wavelength (nm)")
            self.pwl = [_nm_to_um(t, self.where(cmd.line) + ": PWL") for t in cmd.args]
            return
        name = cmd.word
        if self.pwl is None:
            self.bad(cmd, f"private glass {name!r} before any PWL wavelength list")
        if any(not _is_number(t) for t in cmd.args):
            reason = (f"{self.source}:{cmd.line}: private glass {name!r} is given by a formula "
                      f"({' '.join(t.text for t in cmd.args[:2])} ...); only index tables are supported")
            self.private[name.upper()] = (None, reason, cmd.line, name)
            self.ignored.append(Ignored(cmd.line, str(cmd), "private glass given by a formula: refused "
                                        "only if a surface uses it"))
            return
        idx = [self.num(cmd, t, "refractive index") for t in cmd.args]
        if len(idx) != len(self.pwl):
            self.bad(cmd, f"private glass {name!r}: {len(idx)} indices for {len(self.pwl)} PWL wavelengths")
        if any(not n > 0 for n in idx):
            self.bad(cmd, f"private glass {name!r}: indices must be > 0")
        self.private[name.upper()] = (list(self.pwl), idx, cmd.line, name)

    # -- surfaces -----------------------------------------------------------------------------
    def surface_line(self, cmd: Command):
        name = cmd.name
        if name == "SO":
            s = self.surfs[0]
        elif name == "SI":
            s = self.surfs[-1]
        else:
            if name != "S":
                k = int(name[1:])
                if k != len(self.surfs) - 1:
                    self.refuse(cmd, f"surface command {cmd.word} (insert/replace at a position) is not "
                                     f"supported; the next new surface would be S{len(self.surfs) - 1}")
            s = _Surf("surface", cmd.line)
            self.surfs.insert(len(self.surfs) - 1, s)
            self.n_added += 1
        s.line = cmd.line
        args = list(cmd.args)
        nums = []
        while args and len(nums) < 2 and _is_number(args[0]):
            nums.append(args.pop(0))
        if len(nums) < 2:
            self.bad(cmd, f"expected '{name} radius thickness [glass]', got {str(cmd)!r}")
        if self.rdm is None:
            radius_mode = True
        else:
            radius_mode = self.rdm
        s.value = self.num(cmd, nums[0], "radius" if radius_mode else "curvature")
        s.value_is_radius = radius_mode
        s.thickness = self.num(cmd, nums[1], "thickness")
        if math.isinf(s.thickness) and name != "SO":
            self.bad(cmd, "only the object distance may be infinite", s)
        s.glass = None
        s.mirror = False
        for t in args:
            if not t.quoted and t.upper == "REFL":
                s.mirror = True
            elif not t.quoted and t.upper in ("RFR", "REFR"):
                continue
            elif s.glass is None:
                s.glass, s.glass_line = t, cmd.line
            else:
                self.bad(cmd, f"more than one glass on the surface line ({s.glass.text!r}, {t.text!r})", s)
        if s.mirror and s.glass is not None:
            self.ignored.append(Ignored(cmd.line, str(cmd), f"glass {s.glass.text!r} on a reflecting surface: "
                                        "the incident medium continues after a mirror"))
            s.glass = None
        if s.mirror and name == "SO":
            self.bad(cmd, "the object surface cannot be a mirror")
        self.cur = self.index(s)

    def surface_data(self, cmd: Command):
        name = cmd.name
        words = _APERTURE_WORDS if name in ("CIR", "REX", "REY", "ELX", "ELY", "ADX", "ADY", "ARO") else ()
        if name == "RET":
            surfs, _, rest = self.qualifiers(cmd)
            if len(surfs) == 1 and not rest:
                owner, target = self.surfs[self.cur], surfs[0]
            elif len(surfs) == 2 and not rest:
                owner, target = surfs
            else:
                self.bad(cmd, "expected RET Sk (return to the coordinate system of surface k)")
            if self.index(target) >= self.index(owner):
                self.bad(cmd, f"RET S{self.index(target)}: can only return to an earlier surface", owner)
            owner.ret, owner.ret_line = target, cmd.line
            return
        if name == "STO":
            surfs, _, rest = self.qualifiers(cmd)
            if rest or len(surfs) > 1:
                self.bad(cmd, "expected STO or STO Sk")
            s = surfs[0] if surfs else self.surfs[self.cur]
            self.stop = (s, cmd.line)
            return
        surfs, quals, rest = self.qualifiers(cmd, words)
        for s in self.targets(cmd, surfs):
            getattr(self, "sd_" + name, self.sd_generic)(cmd, s, quals, rest)

    def _one_value(self, cmd, s, rest, what):
        if len(rest) != 1 or not _is_number(rest[0]):
            if rest and not rest[0].quoted and not _is_number(rest[0]):
                return None      # a solve definition (e.g. "CUY S3 UMC 0")
            self.bad(cmd, f"expected one {what} value", s)
        return self.num(cmd, rest[0], what)

    def _solve(self, cmd, rest) -> bool:
        if rest and not rest[0].quoted and not _is_number(rest[0]):
            self.ignore(cmd, "solve definition (the value in the file is used)")
            return True
        return False

    def sd_RDY(self, cmd, s, quals, rest):
        if self._solve(cmd, rest):
            return
        v = self._one_value(cmd, s, rest, "radius")
        s.value, s.value_is_radius = v, True

    def sd_CUY(self, cmd, s, quals, rest):
        if self._solve(cmd, rest):
            return
        v = self._one_value(cmd, s, rest, "curvature")
        s.value, s.value_is_radius = v, False

    def sd_RDX(self, cmd, s, quals, rest):
        if self._solve(cmd, rest):
            return
        s.x_value, s.x_is_radius = self._one_value(cmd, s, rest, "x radius"), True
        s.curv_x_line = cmd.line

    def sd_CUX(self, cmd, s, quals, rest):
        if self._solve(cmd, rest):
            return
        s.x_value, s.x_is_radius = self._one_value(cmd, s, rest, "x curvature"), False
        s.curv_x_line = cmd.line

    def sd_THI(self, cmd, s, quals, rest):
        if self._solve(cmd, rest):
            return
        s.thickness = self._one_value(cmd, s, rest, "thickness")

    def sd_GLA(self, cmd, s, quals, rest):
        if len(rest) != 1:
            self.bad(cmd, "expected GLA [Sk] glass", s)
        t = rest[0]
        if not t.quoted and t.upper == "REFL":
            s.mirror, s.glass = True, None
        else:
            s.glass, s.glass_line = t, cmd.line

    def sd_RMD(self, cmd, s, quals, rest):
        if len(rest) != 1:
            self.bad(cmd, "expected RMD [Sk] REFL|REFR", s)
        u = rest[0].upper
        if u == "REFL":
            s.mirror = True
            s.glass = None
        elif u in ("REFR", "RFR"):
            s.mirror = False
        else:
            self.refuse(cmd, f"ray mode {rest[0].text} is not supported (only REFL and REFR)", s)

    def sd_SLB(self, cmd, s, quals, rest):
        s.label = " ".join(t.text for t in rest)

    def _profile(self, cmd, s, p, rest):
        if rest:
            self.bad(cmd, f"{cmd.name} takes no value", s)
        s.profile, s.profile_line = p, cmd.line

    def sd_SPH(self, cmd, s, quals, rest):
        self._profile(cmd, s, "SPH", rest)

    def sd_CON(self, cmd, s, quals, rest):
        self._profile(cmd, s, "CON", rest)

    def sd_ASP(self, cmd, s, quals, rest):
        self._profile(cmd, s, "ASP", rest)

    def sd_YTO(self, cmd, s, quals, rest):
        self._profile(cmd, s, "YTO", rest)

    def sd_K(self, cmd, s, quals, rest):
        v = self._one_value(cmd, s, rest, "conic constant")
        if v is None:
            return self.ignore(cmd, "solve definition (the value in the file is used)")
        s.conic = v

    def sd_generic(self, cmd, s, quals, rest):
        name = cmd.name
        if name in _ASP_LETTERS:
            v = self._one_value(cmd, s, rest, f"aspheric coefficient {name}")
            if v is None:
                return self.ignore(cmd, "solve definition (the value in the file is used)")
            s.asp[name] = v
            s.asp_line = s.asp_line or cmd.line
            return
        raise AssertionError(name)  # pragma: no cover

    def _dec(self, cmd, s, quals, rest):
        v = self._one_value(cmd, s, rest, cmd.name)
        if v is None:
            return self.ignore(cmd, "solve definition (the value in the file is used)")
        s.dec[cmd.name] = v
        s.dec_line = s.dec_line or cmd.line

    sd_XDE = sd_YDE = sd_ZDE = sd_ADE = sd_BDE = sd_CDE = _dec

    def _dectype(self, cmd, s, quals, rest):
        if rest:
            self.bad(cmd, f"{cmd.name} takes no value", s)
        s.dec_type = cmd.name
        s.dec_line = s.dec_line or cmd.line

    sd_DAR = sd_BEN = sd_REV = _dectype

    def sd_SPS(self, cmd, s, quals, rest):
        if not rest:
            self.bad(cmd, "expected SPS type (XYP, ZFR, ZRN)", s)
        typ = rest[0].upper
        if typ not in ("XYP", "ZFR", "ZRN"):
            self.refuse(cmd, f"special surface type {rest[0].text} is not supported "
                             "(supported: XYP, ZFR, ZRN)", s)
        s.sps, s.sps_line = typ, cmd.line
        if len(rest) > 1:
            if len(rest) > 2 or not _is_number(rest[1]):
                self.bad(cmd, f"expected SPS {typ} [value], got {str(cmd)!r}", s)
            s.sps_number = rest[1]

    def sd_SCO(self, cmd, s, quals, rest):
        if not rest or len(rest) % 2:
            self.bad(cmd, "expected SCO [Sk] name value [name value ...] (name Cj, K or NRADIUS)", s)
        for k in range(0, len(rest), 2):
            key, val = rest[k].upper, rest[k + 1]
            if re.match(r"^C\d+$", key) and int(key[1:]) >= 1:
                key = f"C{int(key[1:])}"
            elif key == "K":
                pass
            elif key.startswith("NRA"):
                key = "NRADIUS"
            else:
                self.bad(cmd, f"unknown special-surface coefficient {rest[k].text!r} "
                              "(expected Cj, K or NRADIUS)", s)
            s.sco[key] = (self.num(cmd, val, key), cmd.line)

    # apertures
    def _ap_role(self, cmd, s, quals) -> str | None:
        if "HOL" in quals:
            self.refuse(cmd, "aperture holes (HOL: rays pass without meeting the surface) are not supported", s)
        if "EDG" in quals:
            return "edge"
        return "obs" if "OBS" in quals else "clear"

    def _ap_for(self, s, role, family, line) -> _Ap:
        for ap in reversed(s.apertures):
            if ap.role == role:
                if ap.family == family:
                    return ap
                break
        ap = _Ap(role, family, line)
        s.apertures.append(ap)
        return ap

    def _ap_value(self, cmd, s, rest, what) -> float:
        if len(rest) != 1 or not _is_number(rest[0]):
            self.bad(cmd, f"expected one {what} value", s)
        v = self.num(cmd, rest[0], what)
        return v

    def sd_CIR(self, cmd, s, quals, rest):
        role = self._ap_role(cmd, s, quals)
        v = self._ap_value(cmd, s, rest, "aperture radius")
        if not v >= 0:
            self.bad(cmd, f"aperture radius must be >= 0, got {v}", s)
        if role == "edge":
            s.edge = v
            return
        self._ap_for(s, role, "C", cmd.line).r = v

    def _half(self, cmd, s, quals, rest, family, attr):
        role = self._ap_role(cmd, s, quals)
        if role == "edge":
            return self.ignore(cmd, "edge (mechanical) aperture: does not clip rays")
        v = self._ap_value(cmd, s, rest, "aperture half-width")
        if not v >= 0:
            self.bad(cmd, f"aperture half-width must be >= 0, got {v}", s)
        setattr(self._ap_for(s, role, family, cmd.line), attr, v)

    def sd_REX(self, cmd, s, quals, rest):
        self._half(cmd, s, quals, rest, "R", "hx")

    def sd_REY(self, cmd, s, quals, rest):
        self._half(cmd, s, quals, rest, "R", "hy")

    def sd_ELX(self, cmd, s, quals, rest):
        self._half(cmd, s, quals, rest, "E", "hx")

    def sd_ELY(self, cmd, s, quals, rest):
        self._half(cmd, s, quals, rest, "E", "hy")

    def _ap_dec(self, cmd, s, quals, rest, attr):
        role = self._ap_role(cmd, s, quals)
        v = self._ap_value(cmd, s, rest, "aperture decentre")
        if role == "edge":
            return self.ignore(cmd, "edge (mechanical) aperture decentre: does not clip rays")
        aps = [a for a in s.apertures if a.role == role]
        if not aps:
            self.bad(cmd, f"{cmd.name} before any {'obscuration' if role == 'obs' else 'clear aperture'} "
                          "on this surface", s)
        setattr(aps[-1], attr, v)

    def sd_ADX(self, cmd, s, quals, rest):
        self._ap_dec(cmd, s, quals, rest, "dx")

    def sd_ADY(self, cmd, s, quals, rest):
        self._ap_dec(cmd, s, quals, rest, "dy")

    def sd_ARO(self, cmd, s, quals, rest):
        role = self._ap_role(cmd, s, quals)
        v = self._ap_value(cmd, s, rest, "aperture rotation")
        if role == "edge":
            return self.ignore(cmd, "edge (mechanical) aperture rotation: does not clip rays")
        aps = [a for a in s.apertures if a.role == role]
        if v == 0 or (aps and aps[-1].family == "C"):
            return self.ignore(cmd, "aperture rotation without effect (zero, or a circular aperture)")
        self.refuse(cmd, "rotated rectangular/elliptical apertures are not supported", s)

    # ========================================================================================
    # build the model
    # ========================================================================================
    def build(self) -> OpticalSystem:
        src = self.source
        if self.n_added == 0:
            raise InputError(f"{src}: no surfaces (expected SO, S ... and SI lines): is this a CODE V sequence file?")
        if not self.surfs[-1].line:
            # CODE V writes SI after the last S; without it a file cut short would read as a shorter lens
            raise InputError(f"{src}: no SI (image surface) line after the last S line: the file looks truncated "
                             "(if it is complete, end the lens with 'SI 0 0')")
        if self.rdm is None:
            self.notes.append("RDM missing: the first value on S lines read as a radius (CODE V's default)")
        scale = _LENGTH_SCALE[self.dim]
        if self.dim != "M":
            self.notes.append(f"DIM {self.dim}: lengths scaled by {scale} to mm")

        # wavelengths
        if not self.wl:
            raise InputError(f"{src}: no wavelengths (WL) given")
        if any(w is None for w in self.wl):
            raise InputError(f"{src}:{self.wl_line}: WL: wavelength slots missing ({self.wl})")
        wtw = self.wtw if self.wtw is not None else [1.0] * len(self.wl)
        if len(wtw) != len(self.wl) or any(w is None for w in wtw):
            raise InputError(f"{src}: WTW gives {len(wtw)} weights for {len(self.wl)} wavelengths")
        if self.ref is None:
            ref = 1
            if len(self.wl) > 1:
                self.notes.append("REF missing: the first wavelength is the reference")
        else:
            ref = self.ref
        if not 1 <= ref <= len(self.wl):
            raise InputError(f"{src}:{self.ref_line}: REF {ref} out of range 1..{len(self.wl)}")
        wavelengths = tuple(Wavelength(w, float(x)) for w, x in zip(self.wl, wtw))

        # fields
        fkind = self.field_kind or "angle"
        fx = self.fields.get("X")
        fy = self.fields.get("Y")
        fw = self.fields.get("W")
        n = max(len(v) for v in (fx, fy, [0.0]) if v is not None)
        if fx is None and fy is None:
            self.notes.append("no fields given: one on-axis field")
            fx = fy = [0.0]
        fx = fx if fx is not None else [0.0] * len(fy)
        fy = fy if fy is not None else [0.0] * len(fx)
        fw = fw if fw is not None else [1.0] * n
        if self.field_qualified:   # "YAN F3 10" style: pad the shorter lists with defaults
            n = max(len(fx), len(fy), len(fw))
            fx, fy, fw = fx + [0.0] * (n - len(fx)), fy + [0.0] * (n - len(fy)), fw + [1.0] * (n - len(fw))
        if not (len(fx) == len(fy) == len(fw)) or any(v is None for v in (*fx, *fy, *fw)):
            raise InputError(f"{src}:{self.field_line}: field lists differ in length or have gaps "
                             f"(x: {len(fx)}, y: {len(fy)}, weights: {len(fw)})")
        fs = scale if fkind == "object_height" else 1.0
        fields = tuple(Field(x * fs, y * fs, float(w)) for x, y, w in zip(fx, fy, fw))

        # system aperture
        if self.aperture is None:
            raise InputError(f"{src}: no system aperture (EPD, FNO or NAO) given")
        akind, aval, aline = self.aperture
        aperture = SystemAperture(akind, aval * scale if akind == "epd" else aval)

        # stop
        if self.stop is None:
            stop = 1
            self.notes.append("no STO: the stop is surface 1 (CODE V's default)")
        else:
            stop = self.index(self.stop[0])
            if not 0 < stop < len(self.surfs) - 1:
                raise InputError(f"{src}:{self.stop[1]}: STO on surface {stop}: the stop must be an "
                                 f"interior surface (1..{len(self.surfs) - 2})")

        # media, resolved in order (mirrors keep the incident medium)
        media = self._media()

        surfaces = []
        last = len(self.surfs) - 1
        for i, s in enumerate(self.surfs):
            surfaces.append(self._surface(i, s, scale, media[i], last, media[i - 1] if i else media[0]))
        # image defocus
        img = self.surfs[-1]
        if img.thickness != 0.0:
            prev = surfaces[-2]
            surfaces[-2] = Surface(**{**_surface_kwargs(prev), "thickness": prev.thickness + img.thickness * scale})
            self.notes.append(f"SI thickness {img.thickness} (defocus) added to the gap in front of the image")
        try:
            return OpticalSystem(surfaces=tuple(surfaces), stop=stop, aperture=aperture, fields=fields,
                                 field_type=fkind, wavelengths=wavelengths, primary=ref - 1, name=self.title)
        except InputError as e:
            raise InputError(f"{src}: {e}") from None

    def _media(self) -> list[Medium]:
        cache: dict[str, Medium] = {}
        out: list[Medium] = []
        current = AIR
        for i, s in enumerate(self.surfs):
            if s.mirror:
                out.append(current)
                continue
            if s.glass is None:
                m = AIR
            else:
                key = ("Q" if s.glass.quoted else "U") + s.glass.upper
                if key not in cache:
                    cache[key] = self._glass(s.glass, s.glass_line, i)
                m = cache[key]
            out.append(m)
            current = m
        return out

    def _glass(self, tok: Token, line: int, i: int) -> Medium:
        where = f"{self.source}:{line}: surface {i}"
        text = tok.text.strip()
        u = text.upper()
        if u == "AIR":
            return AIR
        if u in self.private:
            wls, idx, pline, name = self.private[u]
            if wls is None:
                raise UnsupportedFeatureError(f"{where}: {idx}")
            if len(wls) == 1:
                return Medium(kind="constant", name=name, index=idx[0])
            pairs = sorted(zip(wls, idx))
            if any(a[0] == b[0] for a, b in zip(pairs, pairs[1:])):
                raise InputError(f"{self.source}:{pline}: private glass {name!r}: repeated PWL wavelength")
            return Medium(kind="formula", name=name, formula="table",
                          coefficients=tuple([p[0] for p in pairs] + [p[1] for p in pairs]))
        if tok.quoted:
            raise InputError(f"{where}: glass {text!r} is quoted (a private-catalog glass) but no PRV "
                             f"entry defines it (private glasses: {', '.join(v[3] for v in self.private.values()) or 'none'})")
        m = _FICT_RE.match(text)
        if m:
            nd, vd = decode_fictitious(text)
            return _model_glass(nd, vd, text, where)
        m = _NDVD_RE.match(text)
        if _SIXDIGIT_RE.match(text) or m:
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
            self.notes.append(f"surface {i}: glass {text!r} is {what}: model glass nd={nd}, vd={vd}, "
                              f"named {name!r}")
            return _model_glass(nd, vd, name, where)
        from surfvar import glass

        catalogs, extra = self.catalog_options()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", glass.GlassWarning)
            try:
                med = glass.lookup(text, catalogs=catalogs, extra=extra)
            except SurfvarError as e:
                msg = str(e) if text in str(e) else f"glass {text!r}: {e}"
                if self.glass_fallback == "model":
                    msg = (msg.rstrip() + ("" if msg.rstrip().endswith(".") else ".")
                           + " glass_fallback='model' cannot replace it: a CODE V sequence names catalog "
                             "glasses without nd/vd, so there are no values to build a model glass from "
                             "(write the glass as a fictitious code nnn.vvv, or give its catalog).")
                raise type(e)(f"{where}: {msg}") from None
        for w in caught:
            if issubclass(w.category, glass.GlassWarning):
                self.notes.append(f"surface {i}: {w.message}")
            else:  # pragma: no cover
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        if "_" in text and med.kind == "formula" and med.catalog:
            want = text.rsplit("_", 1)[1].upper()
            if want and med.catalog.upper() != want:
                self.notes.append(f"surface {i}: glass {text!r} resolved to {med.name} from the "
                                  f"{med.catalog} catalog ({want} is not available)")
        return med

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

    def _surface(self, i: int, s: _Surf, scale: float, medium: Medium, last: int,
                 medium_before: Medium = AIR) -> Surface:
        src = self.source
        where = f"{src}:{s.line or 1}: surface {i}"
        shape = self._shape(i, s, scale, where)
        thickness = s.thickness * scale
        if i == 0 and abs(s.thickness) >= OBJECT_INFINITY and not math.isinf(s.thickness):
            self.notes.append(f"object distance {s.thickness:g} taken as infinite")
            thickness = math.inf
        if i == last:
            thickness = 0.0
        # apertures
        aps = []
        sd = None
        for ap in s.apertures:
            aw = f"{src}:{ap.line}: surface {i}"
            obs = ap.role == "obs"
            if ap.family == "C":
                if ap.r is None:
                    raise InputError(f"{aw}: aperture decentre without a radius")
                aps.append(Aperture("circular", r_max=ap.r * scale, dx=ap.dx * scale, dy=ap.dy * scale,
                                    obscuration=obs))
                if not obs and sd is None:
                    sd = ap.r * scale
            else:
                kind = "rectangular" if ap.family == "R" else "elliptical"
                cmds = ("REX", "REY") if ap.family == "R" else ("ELX", "ELY")
                if ap.hx is None or ap.hy is None:
                    raise InputError(f"{aw}: {kind} aperture needs both {cmds[0]} and {cmds[1]}")
                aps.append(Aperture(kind, half_x=ap.hx * scale, half_y=ap.hy * scale,
                                    dx=ap.dx * scale, dy=ap.dy * scale, obscuration=obs))
        if sd is None and s.edge is not None:
            sd = s.edge * scale
        # decentres
        dec, after, ret = None, "none", None
        if s.dec or s.dec_type != "basic":
            d = s.dec
            t = Transform(dx=d.get("XDE", 0.0) * scale, dy=d.get("YDE", 0.0) * scale,
                          dz=d.get("ZDE", 0.0) * scale, tilt_x=-d.get("ADE", 0.0),
                          tilt_y=-d.get("BDE", 0.0), tilt_z=d.get("CDE", 0.0))
            # normalise -0.0 (from negating 0) so models compare equal
            t = Transform(*(v + 0.0 for v in (t.dx, t.dy, t.dz, t.tilt_x, t.tilt_y, t.tilt_z)))
            if i == 0 and not t.is_identity:
                raise UnsupportedFeatureError(f"{src}:{s.dec_line}: surface 0: decentred object surfaces are not supported")
            if s.dec_type == "basic":
                dec = t
            elif s.dec_type == "DAR":
                dec, after = t, "reverse"
            elif s.dec_type == "BEN":
                dec, after = t, "bend"
            else:  # REV
                dec, after = None, t.inverse()
        if s.ret is not None:
            ret = self.index(s.ret)
            if s.dec or s.dec_type != "basic":
                raise UnsupportedFeatureError(
                    f"{src}:{s.ret_line}: surface {i}: RET combined with a decentre on the same surface "
                    "is not supported")
            dummy = (shape.kind == "plane" and not s.mirror and not s.apertures and medium == medium_before
                     and (self.stop is None or self.stop[0] is not s))
            if not dummy:
                raise UnsupportedFeatureError(
                    f"{src}:{s.ret_line}: surface {i}: RET on a surface with optical effect, an aperture "
                    "or the stop is not supported (only on dummy planes, where CODE V and surfvar agree)")
            self.notes.append(f"surface {i}: RET S{ret}: the frame of surface {ret} is restored after "
                              f"surface {i}")
        return Surface(shape=shape, thickness=thickness, medium=medium, mirror=s.mirror,
                       semi_diameter=sd, apertures=tuple(aps), decenter=dec, after=after,
                       return_to=ret, label=s.label)

    def _shape(self, i: int, s: _Surf, scale: float, where: str):
        c = s.curvature / scale
        k = s.conic
        if s.curv_x is not None and s.profile != "YTO" and s.curv_x != s.curvature:
            raise UnsupportedFeatureError(
                f"{self.source}:{s.curv_x_line}: surface {i}: a different x curvature (RDX/CUX) on a "
                "non-toroidal surface (anamorphic) is not supported")
        if s.sps is not None:
            return self._sps_shape(i, s, scale, c, where)
        if s.sco:
            line = min(v[1] for v in s.sco.values())
            raise InputError(f"{self.source}:{line}: surface {i}: SCO coefficients without SPS")
        asp = s.asp
        prof = s.profile
        if prof is None:
            if asp:
                prof = "ASP"
                self.notes.append(f"surface {i}: aspheric coefficients without ASP: read as ASP")
            elif k is not None:
                prof = "CON"
                self.notes.append(f"surface {i}: K without CON: read as a conic")
        if prof in (None, "SPH") and (asp or k is not None):
            raise InputError(f"{self.source}:{s.profile_line}: surface {i}: SPH with conic/aspheric data")
        if prof == "CON" and asp:
            raise InputError(f"{self.source}:{s.asp_line}: surface {i}: aspheric coefficients on a CON surface "
                             "(use ASP)")
        kk = 0.0 if k is None else k

        def coefs():
            n = max((_ASP_LETTERS.index(L) for L in asp), default=-1) + 1
            return [0.0] + [asp.get(_ASP_LETTERS[j], 0.0) * scale ** (1 - 2 * (j + 2)) for j in range(n)] \
                if n else []

        if prof is None:
            d = {"kind": "plane"} if c == 0.0 else {"kind": "sphere", "curvature": c}
        elif prof == "SPH":
            d = {"kind": "sphere", "curvature": c}
        elif prof == "CON":
            d = {"kind": "conic", "curvature": c, "conic": kk}
        elif prof == "ASP":
            d = {"kind": "even_asphere", "curvature": c, "conic": kk, "coefficients": coefs()}
        else:  # YTO
            rr = s.radius_x * scale
            d = {"kind": "toroidal", "curvature": c, "conic": kk, "radius_of_rotation": rr,
                 "coefficients": coefs()}
        return shape_from_dict(d, where)

    def _sps_shape(self, i: int, s: _Surf, scale: float, c: float, where: str):
        src = self.source
        if s.asp or s.profile not in (None, "SPH", "CON"):
            raise UnsupportedFeatureError(f"{src}:{s.sps_line}: surface {i}: SPS {s.sps} combined with "
                                          f"{s.profile or 'ASP'} profile data is not supported")
        sco = dict(s.sco)
        kvals = []
        if s.conic is not None:
            kvals.append(s.conic)
        if "K" in sco:
            kvals.append(sco.pop("K")[0])
        if "C1" in sco:
            kvals.append(sco.pop("C1")[0])
        if len(set(kvals)) > 1:
            raise InputError(f"{src}:{s.sps_line}: surface {i}: conflicting conic constants {kvals} (K, SCO K, C1)")
        k = kvals[0] if kvals else 0.0
        rn = None
        if "NRADIUS" in sco:
            rn = sco.pop("NRADIUS")
        if s.sps_number is not None:
            if rn is None:
                raise UnsupportedFeatureError(
                    f"{src}:{s.sps_line}: surface {i}: SPS {s.sps} {s.sps_number.text}: the value after the "
                    "type has no documented meaning surfvar knows; give SCO NRADIUS instead")
            self.ignored.append(Ignored(s.sps_line, f"SPS {s.sps} {s.sps_number.text}",
                                        "value after the special-surface type not interpreted "
                                        "(the normalization radius is SCO NRADIUS)"))
        cj = {int(key[1:]): v for key, v in sco.items()}
        if s.sps == "XYP":
            rnv = rn[0] if rn is not None else 1.0
            if rn is None:
                self.notes.append(f"surface {i}: XYP without NRADIUS: normalization radius 1 lens unit")
            n = max(cj, default=1)
            coeffs = [cj.get(j, (0.0, 0))[0] * scale for j in range(2, n + 1)]
            d = {"kind": "xy_polynomial", "curvature": c, "conic": k, "norm_radius": rnv * scale,
                 "coefficients": coeffs}
        else:
            if 2 in cj and cj[2][0] != 0.0:
                raise UnsupportedFeatureError(f"{src}:{cj[2][1]}: surface {i}: SPS {s.sps} coefficient C2 = "
                                              f"{cj[2][0]}: its meaning is not known to surfvar")
            cj.pop(2, None)
            if 3 in cj:
                c3 = cj.pop(3)
                if rn is not None and rn[0] != c3[0]:
                    raise InputError(f"{src}:{c3[1]}: surface {i}: C3 ({c3[0]}) and NRADIUS ({rn[0]}) disagree")
                rn = c3
            if rn is None:
                raise InputError(f"{src}:{s.sps_line}: surface {i}: SPS {s.sps} needs a normalization radius "
                                 "(SCO C3 or SCO NRADIUS)")
            if not rn[0] > 0:
                raise InputError(f"{src}:{rn[1]}: surface {i}: normalization radius must be > 0, got {rn[0]}")
            n = max(cj, default=3)
            if s.sps == "ZFR" and n > 40:
                raise UnsupportedFeatureError(f"{src}:{cj[n][1]}: surface {i}: SPS ZFR C{n}: fringe Zernike "
                                              "terms beyond Z37 (C40) are not defined")
            coeffs = [cj.get(j, (0.0, 0))[0] * scale for j in range(4, n + 1)]
            d = {"kind": "zernike_sag", "curvature": c, "conic": k, "norm_radius": rn[0] * scale,
                 "coefficients": coeffs, "ordering": "fringe" if s.sps == "ZFR" else "standard",
                 "extrapolate": True}
            if s.sps == "ZRN":
                self.notes.append(f"surface {i}: SPS ZRN read as standard (Noll, RMS-normalized) Zernike "
                                  "terms with C1 = K, C3 = radius, C(j+3) = Zj (layout assumed, as for ZFR)")
        return shape_from_dict(d, where)


def _surface_kwargs(s: Surface) -> dict:
    return {f: getattr(s, f) for f in ("shape", "thickness", "medium", "mirror", "semi_diameter",
                                        "apertures", "coordinate_break", "decenter", "after",
                                        "return_to", "frame", "label")}


def _model_glass(nd: float, vd: float, name: str, where: str) -> Medium:
    try:
        from surfvar import glass
        return glass.model_glass(nd, vd, name)
    except ImportError:  # pragma: no cover
        return Medium(kind="model", name=name, nd=nd, vd=vd)
    except SurfvarError as e:
        raise type(e)(f"{where}: glass {name!r}: {e}") from None


# ============================================================================================
# public reading API
# ============================================================================================

def _check_glass_fallback(value) -> str:
    v = "none" if value is None else str(value).strip().lower()
    if v not in ("none", "model"):
        raise InputError(f"glass_fallback must be one of none, model, got {value!r}")
    return v


def read_seq_text(text: str, source: str = "<string>", glass_catalogs=(), glass_fallback: str | None = None) -> Imported:
    """Parse CODE V sequence ``text`` into an :class:`~surfvar.importing.Imported`.

    Parameters
    ----------
    text : str
        The file contents.
    source : str
        Name used in error messages (``source:line: surface k: ...``).
    glass_catalogs : sequence
        Extra glass catalogs (AGF paths or names) passed to :func:`surfvar.glass.lookup`.
    glass_fallback : {None, "none", "model"}
        Accepted for symmetry with the Zemax reader. CODE V names catalog glasses without nd/vd,
        so ``"model"`` has nothing to substitute: an unknown catalog glass is refused either way
        (with ``"model"`` the message says why the fallback cannot apply). Glass codes
        (``517642.641700``, six-digit codes, ``nd:vd``) are model glasses in any case.

    Raises
    ------
    InputError
        Malformed input (message names file and line).
    UnsupportedFeatureError
        A construct surfvar cannot model (message names file, line and surface).
    """
    p = _Parser(source, glass_catalogs, _check_glass_fallback(glass_fallback))
    p.run(tokenize(text, source))
    system = p.build()
    return Imported(system=system, ignored=p.ignored, notes=p.notes, format="codev", source=source)


def load(path, glass_catalogs=(), glass_fallback: str | None = None, **_options) -> Imported:
    """Read the CODE V ``.seq`` file at ``path`` (see :func:`read_seq_text`)."""
    text, _enc = read_text(path)
    return read_seq_text(text, str(path), glass_catalogs=glass_catalogs, glass_fallback=glass_fallback)


_SNIFF_RE = re.compile(r"^\s*(RDM\b|LEN\b|SO\s+[-+.\d]|GO\s*$|S\s+[-+.\d]|SI\s+[-+.\d])", re.I)


def sniff(path) -> bool:
    """True if ``path`` looks like a CODE V sequence (by content: RDM/LEN/SO/S/SI/GO lines)."""
    try:
        text, _ = read_text(path)
    except SurfvarError:
        return False
    score = 0
    for line in text[:65536].splitlines():
        s = line.split("!", 1)[0]
        st = s.strip().upper()
        if st.startswith(("SURF ", "VERS ", "MODE ", "UNIT ")):
            return False      # Zemax .zmx
        for part in s.split(";"):
            if _SNIFF_RE.match(part):
                u = part.strip().upper()
                score += 2 if u.startswith(("SO", "RDM", "LEN")) else 1
    return score >= 3


def save_seq(system: OpticalSystem, path) -> None:
    """Write ``system`` to ``path`` as a CODE V sequence file (see :func:`write_seq`)."""
    text = write_seq(system)
    try:
        Path(path).write_text(text, encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot write file ({exc.strerror or exc})") from None


IMPORTER = Importer(name="codev", extensions=(".seq",), sniff=sniff, load=load, kind="system",
                    description="CODE V sequence file (.seq)")


# ============================================================================================
# writer
# ============================================================================================

def _f(v: float) -> str:
    v = float(v)
    if v == 0.0:
        return "0.0" if math.copysign(1.0, v) > 0 else "-0.0"
    return repr(v)


def _q(text: str) -> str:
    if "'" not in text:
        return f"'{text}'"
    if '"' not in text:
        return f'"{text}"'
    return "'" + text.replace("'", "''") + "'"


def _as_basic(t: Transform) -> list[Transform]:
    """Order-0 transforms whose successive application equals ``t``."""
    if t.order == 0:
        return [t]
    out = [Transform(tilt_z=t.tilt_z), Transform(tilt_y=t.tilt_y), Transform(tilt_x=t.tilt_x),
           Transform(dx=t.dx, dy=t.dy, dz=t.dz)]
    return [x for x in out if not x.is_identity] or [Transform()]


@dataclass
class _WSurf:
    """A CODE V surface to write."""

    surface: Surface | None         # None for a dummy
    thickness: float
    medium: Medium
    dec: Transform | None = None
    dec_type: str = "basic"         # basic DAR BEN REV
    ret: int | None = None          # original index to return to
    origin: int = -1                # index of the original surface this realizes (for STO/RET)
    is_main: bool = False


def write_seq(system: OpticalSystem, title: str | None = None) -> str:
    """Write ``system`` as a CODE V sequence file (text).

    The output uses curvature mode (``RDM N``), ``DIM M``, wavelengths in nm, and ``repr`` floats;
    :func:`read_seq_text` reads it back to a system equal to ``system`` whenever the system uses
    only what this reader produces. See the module docstring for the constructs that are
    converted (coordinate breaks, order-1 transforms, catalog-free formula glasses) and those
    refused.

    Parameters
    ----------
    system : OpticalSystem
    title : str, optional
        Overrides ``system.name`` for the ``TIT`` line.

    Raises
    ------
    UnsupportedFeatureError
        The system uses something a CODE V sequence cannot express.
    """
    if not system.ray_aiming:
        # the reader aims every ray at the stop (CODE V's own behaviour), so writing this system
        # would silently change where its rays go through the pupil
        raise UnsupportedFeatureError(
            "ray aiming is off (OpticStudio RAIM 0: rays fill the paraxial entrance pupil); a CODE V sequence "
            "file aims rays at the stop, so the written system would trace differently. Write "
            "system.with_changes(ray_aiming=True) if that is what you want (its traces will differ where the "
            "pupil is aberrated), or keep the .zmx / surfvar YAML")
    lines: list[str] = []
    name = system.name if title is None else title
    lines.append('RDM N;LEN "surfvar"')
    if name:
        lines.append(f"TIT {_q(name)}")
    lines.append("DIM M")
    lines.append("WL " + " ".join(_um_to_nm_text(w.um) for w in system.wavelengths))
    lines.append("WTW " + " ".join(_f(w.weight) for w in system.wavelengths))
    lines.append(f"REF {system.primary + 1}")
    ap = system.aperture
    if ap.kind == "epd":
        lines.append(f"EPD {_f(ap.value)}")
    elif ap.kind == "fnum":
        lines.append(f"FNO {_f(ap.value)}")
    elif ap.kind == "object_na":
        lines.append(f"NAO {_f(ap.value)}")
    else:
        raise UnsupportedFeatureError("system aperture 'float by stop size' has no CODE V equivalent "
                                      "(write the system with an EPD, F-number or object NA)")
    xs = " ".join(_f(f.x) for f in system.fields)
    ys = " ".join(_f(f.y) for f in system.fields)
    if system.field_type == "angle":
        lines += [f"XAN {xs}", f"YAN {ys}"]
    else:
        lines += [f"XOB {xs}", f"YOB {ys}"]
    lines.append("WTF " + " ".join(_f(f.weight) for f in system.fields))
    for n in system.notes.splitlines():
        lines.append(f"! {n}")

    wsurfs = _plan_surfaces(system)
    # glass tokens (private catalog entries are collected on the way and written first)
    tokens: dict[Medium, str] = {}
    private: list[tuple[str, list[float], list[float]]] = []
    used: set[str] = set()
    for k, ws in enumerate(wsurfs):
        s = ws.surface
        if s is not None and s.mirror:
            continue
        if ws.medium not in tokens:
            tokens[ws.medium] = _glass_token(ws.medium, system, private, used, ws.origin)
    if private:
        lines.append("PRV")
        for nm, wls, idx in private:
            lines.append("  PWL " + " ".join(_um_to_nm_text(w) for w in wls))
            lines.append(f"  {_q(nm)} " + " ".join(_f(n) for n in idx))
        lines.append("END")

    new_index = {ws.origin: k for k, ws in enumerate(wsurfs) if ws.is_main}
    last = len(wsurfs) - 1
    for k, ws in enumerate(wsurfs):
        s = ws.surface
        cmd = "SO" if k == 0 else ("SI" if k == last else "S")
        t = ws.thickness
        if k == 0 and math.isinf(t):
            ttxt = "1e+13"
        elif math.isinf(t):
            raise UnsupportedFeatureError(f"surface {ws.origin}: infinite thickness")
        else:
            ttxt = _f(t)
        c = 0.0 if s is None else s.shape.to_dict().get("curvature", 0.0)
        head = f"{cmd} {_f(c)} {ttxt}"
        if s is not None and s.mirror:
            head += " REFL"
        elif tokens[ws.medium]:
            head += f" {tokens[ws.medium]}"
        lines.append(head)
        if s is not None:
            i = ws.origin
            if i == system.stop:
                lines.append("  STO")
            if s.label:
                lines.append(f"  SLB {_q(s.label)}")
            lines += ["  " + x for x in _shape_lines(s.shape, i)]
            lines += ["  " + x for x in _aperture_lines(s, i)]
        if ws.dec is not None:
            lines += ["  " + x for x in _decenter_lines(ws.dec, ws.dec_type)]
        if ws.ret is not None:
            if ws.ret not in new_index:  # pragma: no cover - model validation forbids it
                raise UnsupportedFeatureError(f"RET to surface {ws.ret}, which is not written")
            lines.append(f"  RET S{new_index[ws.ret]}")
    lines.append("GO")
    return "\n".join(lines) + "\n"


def _plan_surfaces(system: OpticalSystem) -> list[_WSurf]:
    """The CODE V surfaces realizing ``system``: its surfaces plus dummy planes that carry
    coordinate breaks, order-1 transforms and returns."""
    out: list[_WSurf] = []
    media = system.media
    n = len(system.surfaces)
    for i, s in enumerate(system.surfaces):
        if s.frame is not None:
            raise UnsupportedFeatureError(f"surface {i}: an explicit global frame has no CODE V equivalent")
        medium_before = media[i - 1] if i > 0 else s.medium
        if s.is_dummy:
            if i == 0 or i == n - 1:
                raise UnsupportedFeatureError(f"surface {i}: coordinate break as object/image surface")
            pieces = _as_basic(s.coordinate_break)
            for j, t in enumerate(pieces):
                out.append(_WSurf(None, s.thickness if j == len(pieces) - 1 else 0.0, medium_before,
                                  dec=t, origin=i, is_main=(j == len(pieces) - 1)))
        else:
            dec, after = s.decenter, s.after
            if i == 0 and (dec is not None or isinstance(after, Transform)):
                raise UnsupportedFeatureError("surface 0: a decentred object surface cannot be written")
            pre: list[Transform] = []
            post: list[Transform] = []
            main_dec, main_type = None, "basic"
            if dec is not None and dec.order == 0:
                main_dec = dec
                if after == "reverse":
                    main_type = "DAR"
                elif after == "bend":
                    main_type = "BEN"
                elif isinstance(after, Transform):
                    post = _as_basic(after)
            elif dec is not None:
                pre = _as_basic(dec)
                if after == "reverse":
                    post = _as_basic(dec.inverse())
                elif after == "bend":
                    post = _as_basic(dec.tilts_only())
                elif isinstance(after, Transform):
                    post = _as_basic(after)
            elif isinstance(after, Transform):
                inv = after.inverse()
                if inv.order == 0:
                    main_dec, main_type = inv, "REV"
                else:
                    post = _as_basic(after)
            if post and i == n - 1:
                raise UnsupportedFeatureError(f"surface {i}: a transform after the image surface")
            for t in pre:
                out.append(_WSurf(None, 0.0, medium_before, dec=t, origin=i))
            out.append(_WSurf(s, 0.0 if post else s.thickness, media[i], dec=main_dec, dec_type=main_type,
                              origin=i, is_main=True))
            for j, t in enumerate(post):
                out.append(_WSurf(None, s.thickness if j == len(post) - 1 else 0.0, media[i], dec=t, origin=i))
        if s.return_to is not None:
            tail = out[-1]
            ts = tail.surface
            plain = ts is None or (ts.shape.kind == "plane" and not ts.mirror and not ts.apertures
                                   and i != system.stop and media[i] == medium_before)
            if not plain or tail.dec is not None:
                # RET is read only on a plain dummy: move the gap onto a new one that carries it
                out.append(_WSurf(None, tail.thickness, tail.medium, origin=i))
                tail.thickness = 0.0
            out[-1].ret = s.return_to
    return out


def _glass_token(m: Medium, system: OpticalSystem, private: list, used: set, i: int) -> str:
    if m.kind == "air":
        return ""
    if m.kind == "model":
        if m.name and _FICT_RE.match(m.name):
            try:
                if decode_fictitious(m.name) == (float(m.nd), float(m.vd)):
                    return m.name
            except InputError:  # pragma: no cover
                pass
        try:
            return fictitious_code(m.nd, m.vd)
        except UnsupportedFeatureError as e:
            raise UnsupportedFeatureError(f"surface {i}: {e}") from None
    if m.kind == "formula" and m.catalog and m.formula != "table":
        return f"{m.name.replace('-', '').replace(' ', '')}_{m.catalog.replace(' ', '')}"
    # private catalog entry
    for nm, wls, idx in private:
        if nm.upper() == (m.name or "").upper():
            return _q(nm)
    if m.kind == "constant":
        wls, idx = [system.wavelength], [float(m.index)]
    elif m.kind == "formula" and m.formula == "table":
        c = list(m.coefficients)
        h = len(c) // 2
        wls, idx = c[:h], c[h:]
    else:
        wls = sorted({w.um for w in system.wavelengths})
        idx = [float(m.index_at(w)) for w in wls]
    nm = m.name or f"G{i}"
    base, k = nm, 1
    while nm.upper() in used:
        k += 1
        nm = f"{base}_{k}"
    used.add(nm.upper())
    private.append((nm, wls, idx))
    return _q(nm)


def _sparse(values) -> list[tuple[int, float]]:
    """(0-based index, value) of the nonzero values and of the last one (it fixes the length)."""
    values = list(values)
    return [(j, v) for j, v in enumerate(values) if v != 0.0 or j == len(values) - 1]


def _shape_lines(shape, i: int) -> list[str]:
    d = shape.to_dict()
    kind = d["kind"]
    c = d.get("curvature", 0.0)
    if kind == "plane":
        return []
    if kind == "sphere":
        return ["SPH"] if c == 0.0 else []
    if kind == "conic":
        return ["CON", f"K {_f(d['conic'])}"]
    if kind in ("even_asphere", "toroidal"):
        co = list(d["coefficients"])
        if co and co[0] != 0.0:
            raise UnsupportedFeatureError(f"surface {i}: {kind} r^2 (y^2) coefficient {co[0]!r} has no "
                                          "CODE V ASP/YTO term (A is the 4th-order coefficient)")
        if len(co) - 1 > len(_ASP_LETTERS):
            raise UnsupportedFeatureError(f"surface {i}: {kind} with terms beyond r^20 (CODE V ASP ends at J)")
        out = ["ASP" if kind == "even_asphere" else "YTO", f"K {_f(d['conic'])}"]
        if kind == "toroidal":
            out.append(f"RDX {_f(d['radius_of_rotation'])}")
        out += [f"{_ASP_LETTERS[j]} {_f(v)}" for j, v in _sparse(co[1:])]
        return out
    if kind == "xy_polynomial":
        out = ["SPS XYP", f"SCO K {_f(d['conic'])}", f"SCO NRADIUS {_f(d['norm_radius'])}"]
        out += [f"SCO C{t + 2} {_f(v)}" for t, v in _sparse(d["coefficients"])]
        return out
    if kind == "zernike_sag":
        if any(v != 0.0 for v in d["asphere"]):
            raise UnsupportedFeatureError(f"surface {i}: Zernike sag with even-asphere terms cannot be written "
                                          "as CODE V ZFR/ZRN")
        if any(v != 0.0 for v in d["decenter"]):
            raise UnsupportedFeatureError(f"surface {i}: decentred Zernike terms cannot be written as CODE V ZFR/ZRN")
        if not d["extrapolate"]:
            raise UnsupportedFeatureError(f"surface {i}: Zernike terms dropped outside the normalization radius "
                                          "(extrapolate off) cannot be written as CODE V ZFR/ZRN")
        fringe = d["ordering"] == "fringe"
        if fringe and len(d["coefficients"]) > 37:
            raise UnsupportedFeatureError(f"surface {i}: fringe Zernike terms beyond Z37")
        out = [f"SPS {'ZFR' if fringe else 'ZRN'}", f"SCO C1 {_f(d['conic'])}", f"SCO C3 {_f(d['norm_radius'])}"]
        out += [f"SCO C{j + 4} {_f(v)}" for j, v in _sparse(d["coefficients"])]
        return out
    raise UnsupportedFeatureError(f"surface {i}: shape kind {kind!r} has no CODE V equivalent surfvar writes")


def _aperture_lines(s: Surface, i: int) -> list[str]:
    out = []
    sd_done = False
    for ap in s.apertures:
        q = " OBS" if ap.obscuration else ""
        if ap.kind == "circular":
            if ap.r_min > 0:
                if ap.obscuration:
                    raise UnsupportedFeatureError(f"surface {i}: annular obscuration cannot be written")
                out.append(f"CIR {_f(ap.r_max)}")
                dec = [f"ADX {_f(ap.dx)}"] if ap.dx else []
                dec += [f"ADY {_f(ap.dy)}"] if ap.dy else []
                out += dec
                out.append(f"CIR OBS {_f(ap.r_min)}")
                out += [x.replace(" ", " OBS ", 1) for x in dec]
                continue
            if math.isinf(ap.r_max):
                raise UnsupportedFeatureError(f"surface {i}: circular aperture of infinite radius")
            out.append(f"CIR{q} {_f(ap.r_max)}")
            if not ap.obscuration and s.semi_diameter == ap.r_max:
                sd_done = True
        else:
            a, b = ("REX", "REY") if ap.kind == "rectangular" else ("ELX", "ELY")
            out += [f"{a}{q} {_f(ap.half_x)}", f"{b}{q} {_f(ap.half_y)}"]
        if ap.dx:
            out.append(f"ADX{q} {_f(ap.dx)}")
        if ap.dy:
            out.append(f"ADY{q} {_f(ap.dy)}")
    if s.semi_diameter is not None and not sd_done:
        first_clear = next((a for a in s.apertures if a.kind == "circular" and not a.obscuration), None)
        if first_clear is None:
            out.append(f"CIR EDG {_f(s.semi_diameter)}")
        else:
            out.append(f"! semi-diameter {_f(s.semi_diameter)} differs from the clear aperture; "
                       "CODE V has no separate non-clipping semi-diameter")
    return out


def _decenter_lines(t: Transform, typ: str) -> list[str]:
    out = []
    for name, v in (("XDE", t.dx), ("YDE", t.dy), ("ZDE", t.dz), ("ADE", -t.tilt_x + 0.0),
                    ("BDE", -t.tilt_y + 0.0), ("CDE", t.tilt_z)):
        if v != 0.0:
            out.append(f"{name} {_f(v)}")
    if typ != "basic":
        out.append(typ)
    return out
