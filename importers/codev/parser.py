"""Commands -> :class:`.records.LensEntry`, the record of one lens entry before any optics.

Commands are interpreted in file order, the way CODE V executes them: ``S`` inserts a surface in
front of the image, ``SO`` / ``SI`` edit the object / image surface, and a surface command without
a surface qualifier applies to the surface entered last (``Sk``, ``SO``, ``SI`` and ranges
``Sj..k`` pick others). The parser checks syntax and qualifiers and stores what each command
says, in lens units and with its line, on a :class:`.records.SurfaceRecord` or the entry; the converter
turns that into the model. Optimization and bookkeeping commands are recorded as ignored with
the reason, commands whose optics surfvar cannot model are refused.

Adding a command: a method ``sd_NAME(cmd, surface, qualifiers, rest)`` (surface data) or
``sys_NAME(cmd)`` (system data) here, found by its name, and its use in :mod:`.converter`.
Commands skipped or refused on purpose go into ``_IGNORED`` / ``_REFUSED`` with the reason.
"""
from __future__ import annotations

import math
import re
from typing import Iterable

from surfvar.errors import InputError, UnsupportedFeatureError
from surfvar.importing import Ignored

from .codes import is_number, nm_to_um, number
from .lexer import Command, Token
from .records import ApertureRecord, LensEntry, SurfaceRecord
from .tables import ASP_LETTERS, LENGTH_SCALE, SPS_TYPES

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


_APERTURE_WORDS = {"CLR", "EDG", "OBS", "HOL"}
_SURF_QUAL_RE = re.compile(r"^S(\d+|O|I)(?:\.\.(\d+|I))?$")
_ZOOM_QUAL_RE = re.compile(r"^Z(\d+|A)$")
_FIELD_QUAL_RE = re.compile(r"^F(\d+)$")
_WL_QUAL_RE = re.compile(r"^W(\d+)$")


# ============================================================================================
# the parser
# ============================================================================================

class Parser:
    """Interprets the commands of one sequence text (``source`` names it in messages)."""

    def __init__(self, source: str, default_radius: bool = True):
        self.source = source
        self.default_radius = default_radius    # how S-line values read without RDM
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
        self.surfs: list[SurfaceRecord] = [SurfaceRecord("object", 0), SurfaceRecord("image", 0)]
        self.cur = 0
        self.stop: tuple[SurfaceRecord, int] | None = None
        self.private: dict[str, tuple[list[float], list[float], int, str]] = {}
        self.in_prv = False
        self.prv_line = 0
        self.pwl: list[float] | None = None
        self.zoom = 1
        self.done = False
        self.n_added = 0
        self.field_qualified = False

    def entry(self) -> LensEntry:
        """The lens entry read so far."""
        return LensEntry(self.source, self.surfs, self.rdm, self.dim, self.wl, self.wl_line, self.wtw, self.ref,
                         self.ref_line, self.aperture, self.fields, self.field_kind, self.field_line,
                         self.field_qualified, self.title, self.stop, self.private, self.n_added, self.ignored,
                         self.notes, self.default_radius)

    # -- helpers ------------------------------------------------------------------------------
    def where(self, line: int, surf: SurfaceRecord | None = None) -> str:
        s = f"{self.source}:{line}"
        if surf is not None:
            s += f": surface {self.index(surf)}"
        return s

    def index(self, surf: SurfaceRecord) -> int:
        for i, s in enumerate(self.surfs):
            if s is surf:
                return i
        return -1

    def ignore(self, cmd: Command, reason: str):
        self.ignored.append(Ignored(cmd.line, str(cmd), reason))

    def refuse(self, cmd: Command, reason: str, surf: SurfaceRecord | None = None):
        raise UnsupportedFeatureError(f"{self.where(cmd.line, surf)}: {cmd.word or cmd.name}: {reason}")

    def bad(self, cmd: Command, what: str, surf: SurfaceRecord | None = None):
        raise InputError(f"{self.where(cmd.line, surf)}: {cmd.word or cmd.name}: {what}")

    def num(self, cmd: Command, tok: Token, what: str) -> float:
        return number(tok, what, f"{self.where(cmd.line)}: {cmd.word or cmd.name}")

    def resolve_surface(self, cmd: Command, tok: Token) -> list[SurfaceRecord]:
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
        surfs: list[SurfaceRecord] = []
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

    def targets(self, cmd: Command, surfs: list[SurfaceRecord]) -> list[SurfaceRecord]:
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
            if len(rest) == 1 and is_number(rest[0]) and self.num(cmd, rest[0], "CUF") == 0.0:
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
        if not cmd.args or cmd.args[0].upper[:1] not in LENGTH_SCALE:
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
        self.wl = self._indexed_list(cmd, self.wl, lambda t: nm_to_um(t, self.where(cmd.line) + ": WL"),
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
            self.bad(cmd, "field kinds are mixed (angles XAN/YAN, object heights XOB/YOB, image heights "
                          "XIM/YIM or XRI/YRI)")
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
        self._field(cmd, "paraxial_image_height")

    sys_YIM = sys_XIM

    def sys_XRI(self, cmd):
        self._field(cmd, "real_image_height")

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
            self.pwl = [nm_to_um(t, self.where(cmd.line) + ": PWL") for t in cmd.args]
            return
        name = cmd.word
        if self.pwl is None:
            self.bad(cmd, f"private glass {name!r} before any PWL wavelength list")
        if any(not is_number(t) for t in cmd.args):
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
            s = SurfaceRecord("surface", cmd.line)
            self.surfs.insert(len(self.surfs) - 1, s)
            self.n_added += 1
        s.line = cmd.line
        args = list(cmd.args)
        nums = []
        while args and len(nums) < 2 and is_number(args[0]):
            nums.append(args.pop(0))
        if len(nums) < 2:
            self.bad(cmd, f"expected '{name} radius thickness [glass]', got {str(cmd)!r}")
        if self.rdm is None:
            radius_mode = self.default_radius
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
        if len(rest) != 1 or not is_number(rest[0]):
            if rest and not rest[0].quoted and not is_number(rest[0]):
                return None      # a solve definition (e.g. "CUY S3 UMC 0")
            self.bad(cmd, f"expected one {what} value", s)
        return self.num(cmd, rest[0], what)

    def _solve(self, cmd, rest) -> bool:
        if rest and not rest[0].quoted and not is_number(rest[0]):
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

    def sd_INT(self, cmd, s, quals, rest):
        """``INT [Sk] 'file'``: an INT grid file deforming the surface (read by the converter)."""
        if len(rest) != 1:
            self.bad(cmd, "expected INT [Sk] 'file' (the INT grid file deforming the surface)", s)
        s.int_file = (rest[0].text, cmd.line)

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
        if name in ASP_LETTERS:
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
        if typ not in SPS_TYPES:
            self.refuse(cmd, f"special surface type {rest[0].text} is not supported "
                             "(supported: XYP, ZFR, ZRN)", s)
        s.sps, s.sps_line = typ, cmd.line
        if len(rest) > 1:
            if len(rest) > 2 or not is_number(rest[1]):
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
            return "hole"
        if "EDG" in quals:
            return "edge"
        return "obs" if "OBS" in quals else "clear"

    def _ap_for(self, s, role, family, line) -> ApertureRecord:
        for ap in reversed(s.apertures):
            if ap.role == role:
                if ap.family == family:
                    return ap
                break
        ap = ApertureRecord(role, family, line)
        s.apertures.append(ap)
        return ap

    def _ap_value(self, cmd, s, rest, what) -> float:
        if len(rest) != 1 or not is_number(rest[0]):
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
            self.bad(cmd, f"{cmd.name} before any {dict(obs='obscuration', hole='hole').get(role, 'clear aperture')} "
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


#: commands read as surface data (an ``sd_`` method each, STO and RET read first) and as system data
_SURFACE_DATA = ({name[3:] for name in dir(Parser) if name.startswith("sd_") and name != "sd_generic"}
                 | {"STO", "RET"} | set(ASP_LETTERS))
_SYSTEM_DATA = {name[4:] for name in dir(Parser) if name.startswith("sys_")}
