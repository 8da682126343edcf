"""Keyword lines -> :class:`.records.ZmxFile`, the record of one ``.zmx`` file before any optics.

The parser sorts the lines into the header (system keywords), the ``SURF`` blocks and the tail
(merit function, tolerances, configurations after the last surface), checks the block structure
(numbering, a complete image surface, a thickness on every surface) and reads each block's
keywords into a :class:`.records.SurfaceRecord` that keeps the source line of every value, so
that the converter's errors can still name the line. Header keywords are kept as lines: the
converter reads their values.

Adding a surface keyword: one method ``kw_NAME(record, line)`` here (store what it says on the
record; it is found by its name) and its use in :mod:`.converter`. A header keyword: add it to
``HEADER_USED`` and read it in the converter. Keywords skipped on purpose go into ``HEADER_SKIP``
/ ``SURF_SKIP`` with the reason the user is shown.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from .diagnostics import Log
from .lexer import Line, lines
from .records import Header, SurfaceRecord, ZmxFile
from .tables import GLASS_NOTE, LENGTH_UNITS, REFUSED_TYPES

# --------------------------------------------------------------------------------------------
# keyword tables
# --------------------------------------------------------------------------------------------

#: header keywords the reader uses
HEADER_USED = {
    "MODE", "NAME", "NOTE", "UNIT", "ENPD", "FNUM", "OBNA", "FLOA", "ENVD", "GCAT", "WAVM", "WAVL", "RAIM",
    "WWGT", "PWAV", "FTYP", "XFLN", "YFLN", "FWGN", "XFLD", "YFLD", "FWGT",
    "VDXN", "VDYN", "VCXN", "VCYN", "VANN", "ZVDX", "ZVDY", "ZVCX", "ZVCY", "ZVAN",
}

#: header keywords skipped on purpose, with the reason
HEADER_SKIP = {
    "VERS": "program version",
    "AUTH": "author",
    "PFIL": "program setting", "LANG": "program setting", "IWDP": "program setting",
    "STUD": "program setting", "LUID": "program setting", "HYPR": "program setting",
    "GFAC": "glass-substitution setting (optimization)",
    "GSTD": "glass-substitution template (optimization)",
    "GLRS": "glass-catalog setting",
    "PUSH": "ray-aiming pupil-shift setting: surfvar aims real rays at the stop itself",
    "SDMA": "automatic semi-diameter margin (the DIAM values stored are used)",
    "OMMA": "mechanical-aperture setting",
    "ROPD": "OPD-reference setting (surfvar references OPD to the exit-pupil sphere; docs/architecture.md, Conventions)",
    "PICB": "paraxial-calculation setting",
    "POLS": "polarization setting (surfvar traces geometric rays)",
    "NSCD": "non-sequential ray-trace settings (unused in sequential mode)",
    "COFN": "coating / scatter data file names",
    "EERA": "encircled-energy setting",
    "FCOM": "field comment",
    "DBDT": "lens-catalog database data",
    "TCMM": "tolerance comment",
    "WWGN": "wavelength-weight display setting",
}

#: surface keywords skipped on purpose, with the reason
SURF_SKIP = {
    "SLAB": "surface label number (display)",
    "SSID": "surface id (display)",
    "HIDE": "drawing flags",
    "MIRR": "mirror-substrate drawing setting (a mirror is GLAS MIRROR)",
    "POPS": "physical-optics settings",
    "MEMA": "mechanical semi-aperture (drawing)",
    "OEMA": "mechanical edge setting (drawing)",
    "MAZH": "mechanical aperture setting (drawing)",
    "COAT": "coating (changes transmission only)",
    "VDSZ": "thickness variable bounds (optimization)",
    "VCON": "variable flag (optimization)",
    "VPAR": "variable flag (optimization)",
    "VCRV": "variable flag (optimization)",
    "VXDT": "variable flag (optimization)",
    "VGLS": "variable flag (optimization)",
    "TOLE": "tolerance data",
    "PPAR": "parameter pickup: the PARM value stored in the file is already evaluated",
    "PZUP": "thickness pickup: the DISZ value stored in the file is already evaluated",
    "PXDT": "extra-data pickup: the XDAT value stored in the file is already evaluated",
    "CCON": "conic solve: the CONI value stored in the file is already evaluated",
    "PCON": "conic pickup: the CONI value stored in the file is already evaluated",
    "TCED": "tilt/decenter display setting",
    "NOID": "program setting",
}

#: aperture keywords surfvar cannot represent
SURF_REFUSE = {
    "UDAD": "user-defined aperture", "USAP": "user-defined aperture", "UDOB": "user-defined obscuration",
    "SPID": "spider aperture",
}


@dataclass
class _Block:
    """The lines of one SURF block, as split."""

    number: int
    line: int
    lines: list[Line] = field(default_factory=list)


# --------------------------------------------------------------------------------------------
# the parser
# --------------------------------------------------------------------------------------------


class Parser:
    """Reads the lines of one file into a :class:`ZmxFile`, reporting through ``log``."""

    def __init__(self, log: Log):
        self.log = log

    def parse(self, text: str) -> ZmxFile:
        log = self.log
        header, blocks, tail = self.split(text)
        hdr = self.read_header(header)
        self.read_tail(tail)
        if not blocks:
            log.fail(None, "no SURF lines: the file is truncated or is not a sequential Zemax prescription")
        if len(blocks) < 2:
            log.fail(blocks[0].line, "only the object surface (SURF 0) is present: missing image surface "
                                     "(truncated file?)")
        if not blocks[-1].lines:
            log.fail(blocks[-1].line, f"SURF {blocks[-1].number} has no data (truncated file?)")
        for b in blocks[:-1]:
            if not any(ln.kw == "DISZ" for ln in b.lines):
                log.fail(b.line, f"SURF {b.number} has no DISZ (thickness) line (truncated file?)")
        self.check_image_block(blocks[-1])
        return ZmxFile(hdr, [self.read_surface(b) for b in blocks])

    # -- structure -------------------------------------------------------------------------------
    def split(self, text: str):
        """(header lines, SURF blocks, tail lines)."""
        header: list[Line] = []
        blocks: list[_Block] = []
        tail: list[Line] = []
        state = "header"
        for ln in lines(text):
            if ln.kw == "SURF":
                if state == "tail":
                    self.log.fail(ln.no, "SURF after the end of the surface data (a SURF block must not follow "
                                         "merit-function or tolerance lines)")
                n = self.log.integer(ln, 0, "surface number")
                expected = len(blocks)
                if n != expected:
                    self.log.fail(ln.no, f"SURF {n}: expected SURF {expected} (surfaces must be numbered 0, 1, "
                                         "2, ...)")
                blocks.append(_Block(n, ln.no))
                state = "surf"
                continue
            if state == "header":
                header.append(ln)
            elif state == "surf":
                if ln.indented or ln.kw in _SURFACE_KEYWORDS:
                    blocks[-1].lines.append(ln)
                elif ln.kw in HEADER_USED:
                    header.append(ln)
                else:
                    state = "tail"
                    tail.append(ln)
            else:
                if ln.kw in HEADER_USED:
                    header.append(ln)
                else:
                    tail.append(ln)
        return header, blocks, tail

    def check_image_block(self, b: _Block):
        """The last SURF block is read as the image surface. OpticStudio writes the image with a
        DISZ of 0, no glass, no STOP, and it cannot be a coordinate break; a last block that breaks
        one of these is a real surface, i.e. the file was cut short after it. Refused, so that a
        truncated file is never read as a shorter lens. (A cut right after the DISZ 0 line of a
        plain plane cannot be told from a complete file.)"""
        n = b.number
        problem = None
        disz = [ln for ln in b.lines if ln.kw == "DISZ"]
        glas = [ln for ln in b.lines if ln.kw == "GLAS" and ln.args]
        typ = [ln for ln in b.lines if ln.kw == "TYPE" and ln.args]
        if not disz:
            problem, line = "has no DISZ line", b.line
        elif any(ln.kw == "STOP" for ln in b.lines):
            problem, line = "is marked STOP", [ln.no for ln in b.lines if ln.kw == "STOP"][0]
        elif glas:
            problem, line = f"has a glass (GLAS {glas[0].args[0]})", glas[0].no
        elif typ and typ[-1].args[0].upper() == "COORDBRK":
            problem, line = "is a coordinate break", typ[-1].no
        else:
            ln = disz[-1]
            tok = ln.args[0] if ln.args else ""
            try:
                v = float(tok)
            except ValueError:
                v = math.inf if tok.upper() == "INFINITY" else math.nan
            if v != 0.0:
                problem, line = f"has a thickness (DISZ {tok})", ln.no
        if problem is not None:
            self.log.fail(line, f"SURF {n} is the last surface, so it would be the image surface, but it {problem}, "
                                "which an image surface never has: the file looks truncated after SURF "
                                f"{n} (if the file is complete, give the image surface DISZ 0 and no glass/STOP)")

    # -- header ----------------------------------------------------------------------------------
    def read_header(self, header: list[Line]) -> Header:
        log = self.log
        h = Header()
        paragraphs: list[tuple[int, str]] = []
        for ln in header:
            kw = ln.kw
            if kw in HEADER_USED:
                if kw == "NOTE":
                    n = ln.args[0] if ln.args else "0"
                    text = ln.rest[len(n):]
                    if text[:1] == " ":
                        text = text[1:]
                    if n == "4" and not text:
                        paragraphs.append((ln.no, ""))
                    elif not paragraphs:
                        paragraphs.append((ln.no, text))
                    else:
                        paragraphs[-1] = (paragraphs[-1][0], paragraphs[-1][1] + text)
                    continue
                if kw in ("NAME",):
                    h.name = ln.rest.strip()
                    continue
                prev = h.lines.get(kw)
                if prev is not None and kw not in ("WAVM",):
                    log.skip(prev[-1].no, kw, f"superseded by the {kw} line at line {ln.no}", aggregate=False)
                if kw == "WAVM":
                    h.lines.setdefault(kw, []).append(ln)
                else:
                    h.lines[kw] = [ln]
            elif kw in HEADER_SKIP:
                log.skip(ln.no, kw, HEADER_SKIP[kw])
            else:
                log.skip(ln.no, kw, "unknown keyword", aggregate=False)

        # notes: NOTE 0 chunks are concatenated; NOTE 4 starts a new paragraph
        keep = []
        for no, text in paragraphs:
            if text.startswith(GLASS_NOTE + " "):
                self.glass_note(no, text, h.glass_notes)
            else:
                keep.append(text)
        h.notes = "\n".join(keep)

        mode = h.lines.get("MODE")
        if mode:
            m = mode[0].args[0].upper() if mode[0].args else ""
            if m != "SEQ":
                log.refuse(mode[0].no, f"MODE {m or '(empty)'}: only sequential (MODE SEQ) files can be read; "
                                       "non-sequential and mixed-mode systems cannot be traced by surfvar")
        unit = h.lines.get("UNIT")
        if unit:
            code = unit[0].args[0].upper() if unit[0].args else ""
            if code not in LENGTH_UNITS:
                log.fail(unit[0].no, f"UNIT {code!r}: unknown lens unit (expected one of MM, CM, IN, METER)")
            h.scale = LENGTH_UNITS[code]
            if h.scale != 1.0:
                log.notes.append(f"lens units {code}: lengths converted to mm (x {h.scale:g})")
        else:
            log.notes.append("no UNIT line: lens units taken as mm")
        gcat = h.lines.get("GCAT")
        h.gcat = tuple(a.upper() for a in gcat[0].args) if gcat else ()
        return h

    def glass_note(self, no: int, text: str, out: dict):
        """Read a ``surfvar-glass NAME CATALOG FORMULA c1 ...`` note into ``out[NAME]``."""
        parts = text.split()
        if len(parts) < 5:
            self.log.fail(no, f"malformed {GLASS_NOTE} note {text!r} (expected '{GLASS_NOTE} NAME CATALOG FORMULA "
                              "c1 ...')")
        _, name, catalog, formula = parts[:4]
        try:
            coefs = tuple(float(v) for v in parts[4:])
        except ValueError:
            self.log.fail(no, f"malformed {GLASS_NOTE} note {text!r}: coefficients must be numbers")
        from surfvar import glass
        from surfvar.model import Medium

        if formula not in glass.FORMULAS:
            self.log.fail(no, f"{GLASS_NOTE} note for {name!r}: unknown formula {formula!r}")
        out[name.upper()] = Medium(kind="formula", name=name, formula=formula, coefficients=coefs,
                                   catalog="" if catalog == "-" else catalog)

    def read_tail(self, tail: list[Line]):
        log = self.log
        for ln in tail:
            if ln.kw == "MNUM":
                n = log.integer(ln, 0, "number of configurations", default=1)
                if n > 1:
                    log.refuse(ln.no, f"MNUM {n}: the file has {n} configurations; surfvar reads "
                                      "single-configuration prescriptions (multi-configuration data changes "
                                      "the prescription). Save one configuration (OpticStudio: Make Single "
                                      "Config) and import that")
                log.skip(ln.no, ln.kw, "multi-configuration header (1 configuration)")
            else:
                log.skip(ln.no, ln.kw, "after the last surface: merit-function / tolerance / configuration "
                                       "data, not part of the prescription")

    # -- surfaces --------------------------------------------------------------------------------
    def read_surface(self, b: _Block) -> SurfaceRecord:
        p = SurfaceRecord(b.number, b.line, type_line=b.line)
        for ln in b.lines:
            kw = ln.kw
            reader = _SURFACE_READERS.get(kw)
            if reader is not None:
                reader(self, p, ln)
            elif kw in SURF_REFUSE:
                self.log.refuse(ln.no, f"surface {p.number}: {kw}: {SURF_REFUSE[kw]} is not supported")
            elif kw in SURF_SKIP:
                self.log.skip(ln.no, kw, SURF_SKIP[kw])
            else:
                self.log.skip(ln.no, kw, f"unknown keyword (surface {p.number})", aggregate=False)
        if p.disz is None:
            p.disz = 0.0
        return p

    def kw_TYPE(self, p: SurfaceRecord, ln: Line):
        p.type = ln.args[0].upper() if ln.args else "STANDARD"
        p.type_line = ln.no

    def kw_CURV(self, p: SurfaceRecord, ln: Line):
        p.curv = self.log.num(ln, 0, "curvature")

    def kw_CONI(self, p: SurfaceRecord, ln: Line):
        p.coni = self.log.num(ln, 0, "conic constant")

    def kw_DISZ(self, p: SurfaceRecord, ln: Line):
        if ln.args and ln.args[0].upper() == "INFINITY":
            p.disz = math.inf
        else:
            p.disz = self.log.num(ln, 0, "thickness")

    def kw_PARM(self, p: SurfaceRecord, ln: Line):
        kw = ln.kw
        slots = p.parm if kw == "PARM" else p.xdat
        i = self.log.integer(ln, 0, "parameter number" if kw == "PARM" else "extra-data number")
        if i in slots:
            self.log.skip(slots[i][1], kw, f"surface {p.number}: {kw} {i} given again at line {ln.no}; "
                                           "the later value is used", aggregate=False)
        slots[i] = (self.log.num(ln, 1, f"{kw} {i} value"), ln.no)

    kw_XDAT = kw_PARM

    def kw_GLAS(self, p: SurfaceRecord, ln: Line):
        p.glass = self.read_glas(ln, p.number)

    def kw_DIAM(self, p: SurfaceRecord, ln: Line):
        v = self.log.num(ln, 0, "semi-diameter")
        if v < 0:
            self.log.fail(ln.no, f"DIAM: semi-diameter must be >= 0, got {v}")
        p.diam = v

    def kw_STOP(self, p: SurfaceRecord, ln: Line):
        p.stop = True
        p.stop_line = ln.no

    def kw_COMM(self, p: SurfaceRecord, ln: Line):
        p.comment = ln.rest.strip()

    def kw_CLAP(self, p: SurfaceRecord, ln: Line):
        a, b = self.log.num(ln, 0, "inner radius", 0.0), self.log.num(ln, 1, "outer radius")
        p.apertures.append((ln.kw, a, b, ln.no))

    kw_OBSC = kw_FLAP = kw_CLAP

    def kw_SQAP(self, p: SurfaceRecord, ln: Line):
        a, b = self.log.num(ln, 0, "x half width"), self.log.num(ln, 1, "y half width")
        p.apertures.append((ln.kw, a, b, ln.no))

    kw_ELAP = kw_SQAP

    def kw_FIMP(self, p: SurfaceRecord, ln: Line):
        name = ln.rest.strip().strip('"').strip()
        if name:
            p.fimp = (name, ln.no)
        else:
            self.log.skip(ln.no, "FIMP", "surface import-file name, empty")

    def kw_OBDC(self, p: SurfaceRecord, ln: Line):
        p.obdc = (self.log.num(ln, 0, "aperture x decenter"), self.log.num(ln, 1, "aperture y decenter", 0.0), ln.no)

    def kw_SCBD(self, p: SurfaceRecord, ln: Line):
        kw = ln.kw
        vals = [self.log.num(ln, i, "value") for i in range(len(ln.args))
                if re.fullmatch(r"[-+0-9.eE]+", ln.args[i])]
        if any(v != 0.0 for v in vals[3:]):
            self.log.refuse(ln.no, f"surface {p.number}: {kw} {' '.join(ln.args)}: surface tilt/decenter data. Its "
                                   "field layout is not verified, so surfvar does not guess it; replace the "
                                   "surface tilt/decenter by coordinate breaks (OpticStudio: Tilt/Decenter "
                                   "Elements tool) and import again")
        self.log.skip(ln.no, kw, "surface tilt/decenter data, all zero")

    kw_SCAD = kw_SCBD

    def read_glas(self, ln: Line, n: int):
        """The ``glass`` tuple of a GLAS line (see :class:`SurfaceRecord`)."""
        log = self.log
        if not ln.args:
            return ("air",)
        name = ln.args[0]
        solve = log.integer(ln, 1, "glass solve type", default=0) if len(ln.args) > 1 else 0
        if name.upper() == "MIRROR" and solve != 2:
            return ("mirror",)
        if solve == 2:
            src = log.integer(ln, 2, "pickup surface")
            return ("pickup", src, ln.no)
        if solve == 1 or name.upper() == "___BLANK":
            nd = log.num(ln, 3, "model-glass nd")
            vd = log.num(ln, 4, "model-glass vd", 0.0)
            dpgf = log.num(ln, 5, "model-glass dPgF", 0.0)
            return ("model", "" if name.upper() == "___BLANK" else name, nd, vd, dpgf, ln.no)
        if solve in (0, 3):
            # the nd/vd written on a catalog GLAS line are not used, except by glass_fallback="model"
            return ("catalog", name, ln.no, solve, log.soft_num(ln, 3), log.soft_num(ln, 4))
        log.refuse(ln.no, f"surface {n}: GLAS {name} with solve type {solve}: only fixed / substitute "
                          "catalog glasses (0, 3), model glasses (1) and pickups (2) are supported")


#: surface keyword -> the Parser method that reads it (``kw_NAME``)
_SURFACE_READERS = {name[3:]: getattr(Parser, name) for name in dir(Parser) if name.startswith("kw_")}
#: every word that keeps a non-indented line inside a SURF block
_SURFACE_KEYWORDS = set(_SURFACE_READERS) | set(SURF_SKIP) | set(REFUSED_TYPES) | set(SURF_REFUSE)
