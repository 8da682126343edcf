""":class:`.records.ZmxFile` -> :class:`surfvar.model.OpticalSystem` (mm).

The converter gives every surface record its medium (:mod:`.media`), turns its TYPE and
PARM / XDAT slots into a surfvar shape (lengths to mm, coefficients by their dimension), its
apertures and coordinate break into model objects, folds the writer's ``surfvar:`` coordinate-break
groups back into the surface they came from (:mod:`.markers`), and reads the system aperture,
fields and wavelengths from the header lines. A value surfvar cannot represent is refused, never
dropped: a non-zero slot a type does not define is an error.

Adding a surface type: one function decorated with ``@_surface_type("NAME")`` that returns the
shape as a dict (and marks the slots it reads); its slot layout goes into :mod:`.tables` when the
writer needs it too.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable

from surfvar.errors import InputError

from . import markers
from .diagnostics import Log
from .media import Media
from .records import Header, SurfaceRecord, ZmxFile
from .tables import (COORDBRK_PARMS, EVENASPH_TERMS, EXTRAPOLATE_PARM, GRIDSAG_TYPE, ODDASPHE_TERMS, PARAXIAL_PARMS,
                     RADIAL_PARM,
                     REFUSED_TYPES, ROTATION_RADIUS_PARM, TILTSURF_PARMS, TOROIDAL_TERMS, XDAT_FIRST_TERM,
                     XDAT_NORM_RADIUS, XDAT_TERMS, XPOLYNOM_TERMS, ZERNIKE_ASPHERE_TERMS, ZERNIKE_DECENTER_PARMS,
                     ZERNIKE_TERMS, ZERNIKE_TYPE)


@dataclass
class RawSurface:
    """A surface as converted, before folding surfvar marker groups."""

    number: int            # file surface number
    line: int
    surface: Any           # model.Surface
    cb: Any = None         # model.Transform for coordinate breaks
    disz: float = 0.0
    comment: str = ""
    marker: tuple | None = None   # (role, k, i, n, label)


# --------------------------------------------------------------------------------------------
# surface types
# --------------------------------------------------------------------------------------------


class _Slots:
    """The PARM / XDAT values of one surface record, the slots its type reads, and the placement
    (coordinate break, decenter, frame change after it) the type implies."""

    def __init__(self, log: Log, p: SurfaceRecord, scale: float):
        self.log, self.p, self.s = log, p, scale
        self.n, self.type, self.tline = p.number, p.type, p.type_line
        self.parm = {i: v for i, (v, _) in p.parm.items()}
        self.xdat = {i: v for i, (v, _) in p.xdat.items()}
        self.c = p.curv / scale
        self.k = p.coni
        self.used_parm: set[int] = set()
        self.used_xdat: set[int] = set()
        self.cb = None
        self.decenter = None
        self.after = "none"

    def radial(self, count: int, power) -> list[float]:
        """``count`` radial coefficients from the type's first radial PARM, coefficient i (1-based)
        scaled by s**power(i); trailing zeros dropped."""
        first = RADIAL_PARM[self.type]
        vals = []
        for i in range(count):
            self.used_parm.add(first + i)
            vals.append(self.parm.get(first + i, 0.0) * self.s ** power(i + 1))
        while vals and vals[-1] == 0.0:
            vals.pop()
        return vals

    def terms(self, max_terms: int, what: str) -> tuple[int, list[float]]:
        """(number of terms, coefficients in mm) of an XDAT term list."""
        n, xdat = self.n, self.xdat
        self.used_xdat.update((XDAT_TERMS, XDAT_NORM_RADIUS))
        nt = xdat.get(XDAT_TERMS, 0.0)
        if not _is_whole(nt) or not 0 <= nt <= max_terms:
            self.log.fail(self.p.xdat.get(XDAT_TERMS, (0, self.tline))[1],
                          f"surface {n}: XDAT {XDAT_TERMS} = {nt!r}: the number of {what} terms must be an integer "
                          f"0..{max_terms}")
        nt = int(nt)
        coefs = []
        for j in range(1, nt + 1):
            self.used_xdat.add(j + XDAT_FIRST_TERM - 1)
            coefs.append(xdat.get(j + XDAT_FIRST_TERM - 1, 0.0) * self.s)
        for j, v in xdat.items():
            if j > nt + XDAT_FIRST_TERM - 1 and v != 0.0:
                self.used_xdat.add(j)
                self.log.skip(self.p.xdat[j][1], "XDAT", f"surface {n}: XDAT {j} = {v!r} lies beyond the "
                                                         f"{nt} terms in use (XDAT {XDAT_TERMS}) and is not used",
                              aggregate=False)
        return nt, coefs

    def norm_radius(self) -> float:
        """The normalization radius (mm) of an XDAT term list."""
        xdat = self.xdat
        if XDAT_NORM_RADIUS not in xdat and not xdat.get(XDAT_TERMS, 0.0):
            return 1.0          # no terms: the normalization radius is irrelevant
        rn = xdat.get(XDAT_NORM_RADIUS, 0.0)
        if not rn > 0:
            self.log.fail(self.p.xdat.get(XDAT_NORM_RADIUS, (0, self.tline))[1],
                          f"surface {self.n}: XDAT {XDAT_NORM_RADIUS} (normalization radius) must be > 0, got {rn!r}")
        return rn * self.s


#: TYPE name -> function(_Slots) -> shape dict (filled by @_surface_type)
_SHAPES: dict[str, Callable[[_Slots], dict]] = {}


def _surface_type(*names: str):
    def register(fn):
        for nm in names:
            _SHAPES[nm] = fn
        return fn
    return register


@_surface_type("STANDARD")
def _standard(b: _Slots) -> dict:
    if b.c == 0.0:
        return {"kind": "plane"}
    if b.k == 0.0:
        return {"kind": "sphere", "curvature": b.c}
    return {"kind": "conic", "curvature": b.c, "conic": b.k}


@_surface_type("EVENASPH")
def _evenasph(b: _Slots) -> dict:
    return {"kind": "even_asphere", "curvature": b.c, "conic": b.k,
            "coefficients": b.radial(EVENASPH_TERMS, lambda i: 1 - 2 * i)}


@_surface_type("ODDASPHE")
def _oddasphe(b: _Slots) -> dict:
    return {"kind": "odd_asphere", "curvature": b.c, "conic": b.k,
            "coefficients": b.radial(ODDASPHE_TERMS, lambda i: 1 - i)}


@_surface_type("TOROIDAL")
def _toroidal(b: _Slots) -> dict:
    b.used_parm.update((EXTRAPOLATE_PARM, ROTATION_RADIUS_PARM))
    rr = b.parm.get(ROTATION_RADIUS_PARM, 0.0) * b.s
    coefs = b.radial(TOROIDAL_TERMS, lambda i: 1 - 2 * i)
    nz = b.xdat.get(XDAT_TERMS, 0.0)
    b.used_xdat.update((XDAT_TERMS, XDAT_NORM_RADIUS))
    if nz:
        if not _is_whole(nz) or nz < 0:
            b.log.fail(b.p.xdat.get(XDAT_TERMS, (0, b.tline))[1], f"surface {b.n}: XDAT {XDAT_TERMS} = {nz!r}: the "
                       "number of Zernike terms must be a whole number")
        end = XDAT_FIRST_TERM + int(nz)
        zc = [(j, v) for j, v in b.xdat.items() if XDAT_FIRST_TERM <= j < end and v != 0.0]
        if zc:
            b.log.refuse(b.p.xdat[zc[0][0]][1], f"surface {b.n}: TOROIDAL with Zernike terms (XDAT {XDAT_TERMS} = "
                                                f"{nz:g}, XDAT {zc[0][0]} = {zc[0][1]!r}): a toroid plus "
                                                "Zernike sag has no surfvar shape")
        b.used_xdat.update(range(XDAT_FIRST_TERM, end))
    return {"kind": "toroidal", "curvature": b.c, "conic": b.k, "radius_of_rotation": rr, "coefficients": coefs}


@_surface_type("XPOLYNOM")
def _xpolynom(b: _Slots) -> dict:
    _, coefs = b.terms(XPOLYNOM_TERMS, "polynomial")
    return {"kind": "xy_polynomial", "curvature": b.c, "conic": b.k, "norm_radius": b.norm_radius(),
            "coefficients": coefs}


@_surface_type(*ZERNIKE_TYPE.values())
def _zernike(b: _Slots) -> dict:
    ordering = {t: o for o, t in ZERNIKE_TYPE.items()}[b.type]
    dx, dy = ZERNIKE_DECENTER_PARMS
    b.used_parm.update((EXTRAPOLATE_PARM, dx, dy))
    asph = b.radial(ZERNIKE_ASPHERE_TERMS, lambda i: 1 - 2 * i)
    _, coefs = b.terms(ZERNIKE_TERMS[ordering], "Zernike")
    return {"kind": "zernike_sag", "curvature": b.c, "conic": b.k, "asphere": asph,
            "norm_radius": b.norm_radius(), "coefficients": coefs, "ordering": ordering,
            "decenter": [b.parm.get(dx, 0.0) * b.s, b.parm.get(dy, 0.0) * b.s],
            "extrapolate": b.parm.get(EXTRAPOLATE_PARM, 0.0) != 0.0}


@_surface_type(GRIDSAG_TYPE)
def _gridsag(b: _Slots) -> dict:
    """OpticStudio's Grid Sag: an even asphere (CURV, CONI, PARM 1..8 on r^2..r^16) plus the
    bicubic interpolant of the grid in the ``.DAT`` file named on the FIMP line, looked up beside
    the ``.zmx`` (docs/formats-shop.md). Other PARMs (interpolation method, decentres) and XDAT
    slots are refused when non-zero, as for every type."""
    from pathlib import Path

    from surfvar.shop.gridsag import locate_file, read_grid_sag

    p = b.p
    if p.fimp is None:
        b.log.fail(b.tline, f"surface {b.n}: TYPE {GRIDSAG_TYPE} names no grid file (no FIMP line with the .DAT "
                            "name): surfvar reads the grid from that file, beside the .zmx")
    name, line = p.fimp
    folder = Path(str(b.log.path)).parent
    path = locate_file(name, folder)
    if path is None:
        b.log.fail(line, f"surface {b.n}: Grid Sag file {name!r} not found (looked in {folder})")
    try:
        grid = read_grid_sag(path)
    except InputError as exc:
        b.log.fail(line, f"surface {b.n}: Grid Sag file: {exc}")
    b.log.notes.append(f"surface {b.n}: Grid Sag {grid.nx} x {grid.ny} grid from {path.name} "
                       f"(x {grid.x[0]:g}..{grid.x[-1]:g} mm, y {grid.y[0]:g}..{grid.y[-1]:g} mm, derivatives "
                       f"{grid.meta.get('derivatives', '')}); bicubic interpolation")
    base = _evenasph(b)
    if not base["coefficients"]:
        base = _standard(b)
    return {"kind": "grid_sag", "base": base, "grid": grid}


@_surface_type("COORDBRK")
def _coordbrk(b: _Slots) -> dict:
    from surfvar import model

    P = COORDBRK_PARMS
    b.used_parm.update(P.values())
    order = b.parm.get(P["order"], 0.0)
    if not _is_whole(order):
        b.log.fail(b.p.parm[P["order"]][1], f"surface {b.n}: COORDBRK order flag PARM {P['order']} must be an "
                                            f"integer, got {order!r}")
    b.cb = model.Transform(dx=b.parm.get(P["dx"], 0.0) * b.s, dy=b.parm.get(P["dy"], 0.0) * b.s, dz=0.0,
                           tilt_x=b.parm.get(P["tilt_x"], 0.0), tilt_y=b.parm.get(P["tilt_y"], 0.0),
                           tilt_z=b.parm.get(P["tilt_z"], 0.0), order=int(order))
    return {"kind": "plane"}


@_surface_type("PARAXIAL")
def _paraxial(b: _Slots) -> dict:
    """An ideal thin lens: PARM 1 focal length (lens units), PARM 2 OPD mode (0 / 3: conjugates
    from a parabasal / paraxial ray, 1: per ray, 2: infinite conjugates)."""
    from surfvar.shapes import PARAXIAL_OPD_MODES

    P = PARAXIAL_PARMS
    b.used_parm.update(P.values())
    if b.c != 0.0:
        b.log.refuse(b.tline, f"surface {b.n}: PARAXIAL with curvature {b.p.curv!r}: an ideal lens is a plane")
    f = b.parm.get(P["focal_length"], 0.0)
    if f == 0.0:
        b.log.fail(b.p.parm.get(P["focal_length"], (0, b.tline))[1],
                   f"surface {b.n}: PARAXIAL needs a non-zero focal length (PARM {P['focal_length']})")
    mode = b.parm.get(P["opd_mode"], 0.0)
    if mode not in PARAXIAL_OPD_MODES:
        b.log.refuse(b.p.parm.get(P["opd_mode"], (0, b.tline))[1],
                     f"surface {b.n}: PARAXIAL OPD mode PARM {P['opd_mode']} = {mode!r} is not supported (surfvar "
                     "reproduces modes 0 and 3, design conjugates; 1, the traced conjugate; 2, infinite conjugates)")
    return {"kind": "paraxial", "focal_length": f * b.s, "opd_mode": mode}


@_surface_type("TILTSURF")
def _tiltsurf(b: _Slots) -> dict:
    """z = x tan_x + y tan_y: a plane whose decenter tilts it (local z = the plane normal), with
    ``after="reverse"`` so that the axis after it is unchanged."""
    from surfvar import model

    p = b.p
    if b.c != 0.0:
        b.log.refuse(b.tline, f"surface {b.n}: TILTSURF with curvature {p.curv!r}: a tilted surface is a plane")
    if p.apertures:
        b.log.refuse(p.apertures[0][3], f"surface {b.n}: aperture on a TILTSURF: OpticStudio tests it in "
                                        "the untilted x, y, which a tilted-frame aperture cannot reproduce")
    b.used_parm.update(TILTSURF_PARMS)
    ta, tb = (b.parm.get(i, 0.0) for i in TILTSURF_PARMS)
    if ta or tb:
        b.decenter = model.Transform(tilt_x=math.degrees(math.atan(tb)),
                                     tilt_y=-math.degrees(math.atan2(ta, math.hypot(1.0, tb))))
        b.after = "reverse"
    return {"kind": "plane"}


# --------------------------------------------------------------------------------------------
# the converter
# --------------------------------------------------------------------------------------------


class Converter:
    """Builds the OpticalSystem of one parsed file; media through ``media``, reports through ``log``."""

    def __init__(self, log: Log, media: Media):
        self.log = log
        self.media = media
        self.scale = 1.0
        self.telecentric = None          # the FTYP line when its field 2 (telecentric object space) is set
        self.field_line = 0             # the FTYP line (errors converting image-height fields name it)

    def convert(self, zf: ZmxFile):
        from surfvar import model

        log = self.log
        hdr, parsed = zf.header, zf.surfaces
        self.scale = hdr.scale
        media = self.media.resolve([p.glass for p in parsed])
        stops = [p.number for p in parsed if p.stop]
        if len(stops) > 1:
            log.fail(parsed[stops[1]].stop_line, f"STOP on surfaces {stops}: only one surface can be the stop")

        raws = []
        for p, (mirror, medium) in zip(parsed, media):
            raws.append(self.build_surface(p, mirror, medium))
        surfaces, fmap = self.fold(raws)
        if not any(not s.is_dummy for s in surfaces[1:-1]):
            log.fail(parsed[-1].line, f"no lens surface between the object (SURF 0) and the image (SURF "
                                      f"{parsed[-1].number}): nothing to trace (truncated file?)")

        if stops:
            stop = fmap.get(stops[0])
            if stop is None:
                log.fail(parsed[stops[0]].stop_line, f"STOP on surface {stops[0]}, which is part of a "
                                                     "surfvar decenter group")
        else:
            stop = 1
            log.notes.append("no surface is marked STOP; surface 1 is used as the stop (OpticStudio's default)")

        self.check_ideal_lenses(surfaces, parsed, fmap)
        self.check_environment(hdr, surfaces)
        aperture = self.system_aperture(hdr, surfaces, stop)
        fields, ftype = self.fields(hdr)
        wls, primary = self.wavelengths(hdr)
        telecentric = self.check_telecentric(surfaces, aperture, ftype)
        notes = hdr.notes
        heights = None
        if ftype.endswith("image_height"):      # converted below, once the optics exist
            heights, fields = fields, [model.Field()]
            real, ftype = ftype.startswith("real"), ("angle" if math.isinf(surfaces[0].thickness) else "object_height")
        try:
            system = model.OpticalSystem(
                surfaces=tuple(surfaces), stop=stop, aperture=aperture, fields=tuple(fields),
                field_type=ftype, wavelengths=tuple(wls), primary=primary, name=hdr.name, notes=notes,
                ray_aiming=self.ray_aiming(hdr), object_telecentric=telecentric)
        except InputError as exc:
            log.relocate(None, exc)
        if heights is not None:
            system = self.image_height_fields(system, heights, real)
        return system

    def image_height_fields(self, system, heights, real: bool):
        """FTYP 2 (paraxial) or 3 (real image height) fields -> the system's field angles or object
        heights (:func:`surfvar.wavefront.image_height_fields`)."""
        from surfvar import model
        from surfvar.errors import SurfvarError
        from surfvar.wavefront import image_height_fields

        what = f"FTYP {3 if real else 2}: fields given as {'real' if real else 'paraxial'} image heights"
        try:
            vals = image_height_fields(system, [(f.x, f.y) for f in heights], real=real)
        except SurfvarError as exc:
            self.log.fail(self.field_line, f"{what} cannot be converted to field "
                                           f"{'angles' if system.field_type == 'angle' else 'object heights'}: {exc}")
        unit = "deg" if system.field_type == "angle" else "mm"
        self.log.notes.append(f"{what} converted with the first-order data to "
                              f"{'field angles' if unit == 'deg' else 'object heights'}: "
                              + "; ".join(f"({f.x:g}, {f.y:g}) mm -> ({a:.9g}, {b:.9g}) {unit}"
                                          for f, (a, b) in zip(heights, vals)))
        return system.with_changes(fields=tuple(model.Field(float(a), float(b), f.weight)
                                                for f, (a, b) in zip(heights, vals)))

    # -- surfaces --------------------------------------------------------------------------------
    def build_surface(self, p: SurfaceRecord, mirror: bool, medium) -> RawSurface:
        from surfvar import model
        from surfvar.shapes import shape_from_dict

        log = self.log
        s = self.scale
        n, t = p.number, p.type
        tline = p.type_line
        if t in REFUSED_TYPES:
            log.refuse(tline, f"surface {n}: TYPE {t} ({REFUSED_TYPES[t]}) cannot be traced by surfvar")
        if t not in _SHAPES:
            log.refuse(tline, f"surface {n}: unknown surface TYPE {t!r}; surfvar reads "
                              f"{', '.join(sorted(_SHAPES))}")
        b = _Slots(log, p, s)
        shape = _SHAPES[t](b)
        if p.fimp is not None and t != GRIDSAG_TYPE:
            log.skip(p.fimp[1], "FIMP", f"surface {n}: import-file name {p.fimp[0]!r} on a TYPE {t} surface, which "
                                        "reads no file", aggregate=False)
        cb, decenter, after = b.cb, b.decenter, b.after

        for i, v in b.parm.items():
            if i not in b.used_parm and v != 0.0:
                log.refuse(p.parm[i][1], f"surface {n}: PARM {i} = {v!r} has no meaning surfvar knows for "
                                         f"TYPE {t}; refusing rather than ignoring it")
        for i, v in b.xdat.items():
            if i not in b.used_xdat and v != 0.0:
                log.refuse(p.xdat[i][1], f"surface {n}: XDAT {i} = {v!r} has no meaning surfvar knows for "
                                         f"TYPE {t}; refusing rather than ignoring it")

        try:
            shp = shape_from_dict(shape, where=f"surface {n}")
        except InputError as exc:
            log.fail(tline, str(exc))

        apertures = []
        dx = dy = 0.0
        if p.obdc is not None:
            dx, dy = p.obdc[0] * s, p.obdc[1] * s
        for kw, a, b2, line in p.apertures:
            try:
                if kw in ("CLAP", "FLAP"):
                    ap = model.Aperture("circular", r_min=a * s if kw == "CLAP" else 0.0, r_max=b2 * s, dx=dx, dy=dy)
                elif kw == "OBSC":
                    ap = model.Aperture("circular", r_min=a * s, r_max=b2 * s, dx=dx, dy=dy, obscuration=True)
                elif kw == "SQAP":
                    ap = model.Aperture("rectangular", half_x=a * s, half_y=b2 * s, dx=dx, dy=dy)
                else:
                    ap = model.Aperture("elliptical", half_x=a * s, half_y=b2 * s, dx=dx, dy=dy)
            except InputError as exc:
                log.fail(line, f"surface {n}: {kw}: {exc}")
            apertures.append(ap)
        if p.obdc is not None and not apertures and (dx or dy):
            log.skip(p.obdc[2], "OBDC", f"surface {n}: aperture decenter without an aperture", aggregate=False)

        disz = p.disz * s if not math.isinf(p.disz) else p.disz
        semi = None if p.diam is None else p.diam * s
        if cb is not None:
            if mirror or medium.kind != "air":
                log.skip(p.line, "GLAS", f"surface {n}: glass on a coordinate break (the medium continues)",
                         aggregate=False)
            if apertures:
                log.skip(p.apertures[0][3], p.apertures[0][0], f"surface {n}: aperture on a coordinate "
                                                               "break (no ray interaction)", aggregate=False)
            surf = model.Surface(shape=shp, thickness=disz, coordinate_break=cb, semi_diameter=semi,
                                 label=p.comment)
        else:
            try:
                surf = model.Surface(shape=shp, thickness=disz, medium=medium, mirror=mirror,
                                     semi_diameter=semi, apertures=tuple(apertures), decenter=decenter,
                                     after=after, label=p.comment)
            except InputError as exc:
                log.fail(p.line, f"surface {n}: {exc}")
        marker = markers.parse(p.comment) if cb is not None else None
        return RawSurface(n, p.line, surf, cb, disz, p.comment, marker)

    # -- surfvar marker groups -------------------------------------------------------------------
    def fold(self, raws: list[RawSurface]):
        """Fold surfvar marker groups back into model surfaces; returns (surfaces, file->model map)."""
        out: list = []
        fmap: dict[int, int] = {}
        i = 0
        N = len(raws)

        def group(j: int, roles: tuple[str, ...]):
            """The marker group starting at raws[j] with a role in ``roles``: (role, k, label,
            transform, advance, next index) or None."""
            if j >= N or raws[j].marker is None:
                return None
            role, k, idx, n, label = raws[j].marker
            if role not in roles or idx != 1 or j + n > N:
                return None
            members = raws[j:j + n]
            for q, r in enumerate(members, start=1):
                if r.marker is None or r.marker[0] != role or r.marker[2] != q or r.marker[3] != n or r.marker[1] != k:
                    return None
            T = markers.transform([r.cb for r in members], [r.disz for r in members])
            if T is None:
                return None
            return role, k, label, T[0], T[1], j + n

        def emit(surf, thickness: float, j: int, number: int | None) -> int:
            """Append ``surf`` (with a return group at ``j`` folded in); file surface ``number``
            maps to it. Returns the index after what was consumed."""
            surf, thickness, j = self._return(group, j, surf, thickness)
            out.append(replace(surf, thickness=thickness))
            if number is not None:
                fmap[number] = len(out) - 1
            return j

        while i < N:
            r = raws[i]
            if r.cb is not None:
                g = group(i, ("decenter",))
                if (g is not None and g[4] == 0.0 and g[5] < N and raws[g[5]].cb is None
                        and raws[g[5]].surface.decenter is None):
                    D = g[3]
                    S = raws[g[5]]
                    j = g[5] + 1
                    surf = replace(S.surface, decenter=D)
                    thickness = S.disz
                    a = group(j, ("after-reverse", "after-bend", "after-transform"))
                    if a is not None and S.disz == 0.0:
                        A = a[3]
                        ok = True
                        if a[0] == "after-reverse":
                            ok = A == D.inverse()
                            mode = "reverse"
                        elif a[0] == "after-bend":
                            ok = A == D.tilts_only()
                            mode = "bend"
                        else:
                            mode = A
                        if ok:
                            surf = replace(surf, after=mode)
                            thickness = a[4]
                            j = a[5]
                    i = emit(surf, thickness, j, S.number)
                    continue
                g = group(i, ("cb",))
                if g is not None:
                    from surfvar import model

                    surf = model.Surface(coordinate_break=g[3], thickness=g[4], label=g[2],
                                         semi_diameter=r.surface.semi_diameter)
                    i = emit(surf, g[4], g[5], None)
                    continue
                # plain coordinate break
                i = emit(r.surface, r.disz, i + 1, r.number)
                continue
            surf = r.surface
            thickness = r.disz
            j = i + 1
            a = group(j, ("after-transform",))
            if a is not None and r.disz == 0.0 and r.surface.decenter is None:
                surf = replace(surf, after=a[3])
                thickness = a[4]
                j = a[5]
            i = emit(surf, thickness, j, r.number)
        if len(out) != N:
            self.log.notes.append(f"{N - len(out)} coordinate-break surface(s) written by surfvar were folded back "
                                  "into the surface decenters / frame changes they implement")
        return out, fmap

    def _return(self, group, j: int, surf, thickness: float):
        g = group(j, ("return",))
        if g is None or thickness != 0.0 or g[1] is None:
            return surf, thickness, j
        return replace(surf, return_to=g[1]), g[4], g[5]

    def check_telecentric(self, surfaces, aperture, ftype) -> bool:
        """FTYP field 2 (telecentric object space): the entrance pupil at infinity, chief rays
        parallel to the object axis. Needs a finite object, object-height fields and an object NA
        (OBNA, or the object cone angle converted to it); refused otherwise, naming what is
        missing."""
        ln = self.telecentric
        if ln is None:
            return False
        t0 = surfaces[0].thickness
        why = None
        if math.isinf(t0) or t0 <= 0:
            why = "the object is at infinity or virtual (a telecentric object space needs a real object at a finite " \
                  "distance)"
        elif ftype != "object_height":
            given = {"angle": "angles", "paraxial_image_height": "paraxial image heights",
                     "real_image_height": "real image heights"}.get(ftype, ftype)
            why = f"the fields are {given} (FTYP type 1, object heights, is needed: parallel chief rays are defined " \
                  "by their object points)"
        elif aperture.kind != "object_na":
            why = (f"the system aperture is {aperture.kind} (OBNA, the object-space NA or cone angle, is needed: the "
                   "entrance pupil is at infinity)")
        if why is not None:
            self.log.refuse(ln.no, f"FTYP: telecentric object space (field 2) is set, but {why}")
        self.log.notes.append("telecentric object space (FTYP field 2): chief rays leave the object parallel to the "
                              "axis; pupil points are direction cosines scaled by the object NA; ray aiming does not "
                              "apply")
        return True

    def check_ideal_lenses(self, surfaces, parsed, fmap):
        """An ideal (PARAXIAL) lens bends rays between equal media; not a mirror."""
        back = {v: k for k, v in fmap.items()}
        prev = surfaces[0].medium
        for i, s in enumerate(surfaces):
            if s.is_dummy:
                continue
            if i and s.shape.kind == "paraxial" and i < len(surfaces) - 1:
                p = parsed[back[i]] if i in back else parsed[min(i, len(parsed) - 1)]
                if s.mirror or s.medium != prev:
                    self.log.refuse(p.type_line, f"surface {p.number}: a PARAXIAL surface "
                                                 f"{'that is a mirror' if s.mirror else 'between different media'} "
                                                 "is not supported (surfvar's ideal lens has the same medium on both "
                                                 "sides)")
                if sum(x.mirror for x in surfaces[:i]) % 2:
                    self.log.refuse(p.type_line, f"surface {p.number}: a PARAXIAL surface after an odd number of "
                                                 "mirrors is not supported")
            if not s.mirror:
                prev = s.medium

    # -- system data -----------------------------------------------------------------------------
    def check_environment(self, hdr: Header, surfaces):
        env = hdr.lines.get("ENVD")
        if not env:
            return
        ln = env[0]
        temp, pres = self.log.num(ln, 0, "temperature", 20.0), self.log.num(ln, 1, "pressure", 1.0)
        if temp == 20.0 and pres == 1.0:
            self.log.skip(ln.no, "ENVD", "environment 20 °C, 1 atm (the catalog conditions surfvar assumes)")
            return
        refractive = [i for i, s in enumerate(surfaces) if not s.is_dummy and not s.mirror and s.medium.kind != "air"]
        if refractive:
            self.log.refuse(ln.no, f"ENVD {temp:g} {pres:g}: the system is at {temp:g} °C and {pres:g} atm; surfvar "
                                   "computes glass indices at 20 °C relative to air at 1 atm, which would change "
                                   f"the refraction at the glass surfaces (first: surface {refractive[0]}). Set the "
                                   "environment to 20 °C, 1 atm before exporting")
        self.log.skip(ln.no, "ENVD", f"environment {temp:g} °C, {pres:g} atm: no effect on an all-reflective/air "
                                     "system")

    def system_aperture(self, hdr: Header, surfaces, stop: int):
        from surfvar import model

        lines = [hdr.lines[k][0] for k in ("ENPD", "FNUM", "OBNA", "FLOA") if k in hdr.lines]
        if not lines:
            self.log.fail(None, "no system aperture: expected one of ENPD, FNUM, OBNA, FLOA")
        lines.sort(key=lambda ln: ln.no)
        for ln in lines[:-1]:
            self.log.skip(ln.no, ln.kw, f"system aperture superseded by {lines[-1].kw} at line {lines[-1].no}",
                          aggregate=False)
        ln = lines[-1]
        try:
            if ln.kw == "ENPD":
                v = self.log.num(ln, 0, "entrance pupil diameter")
                if not v > 0:
                    self.log.fail(ln.no, f"ENPD {v:g}: the entrance pupil diameter must be > 0 (an empty or "
                                         "unfinished lens?)")
                return model.SystemAperture("epd", v * self.scale)
            if ln.kw == "FNUM":
                v = self.log.num(ln, 0, "F-number")
                flag = self.log.integer(ln, 1, "F-number type", default=0)
                if flag != 0:
                    self.log.refuse(ln.no, f"FNUM {v:g} {flag}: paraxial working F/# is not supported as system "
                                           "aperture (use image-space F/# or the entrance pupil diameter)")
                return model.SystemAperture("fnum", v)
            if ln.kw == "OBNA":
                v = self.log.num(ln, 0, "object-space NA")
                flag = self.log.integer(ln, 1, "NA type", default=0)
                if flag != 0:
                    if surfaces[0].medium.kind != "air":
                        self.log.refuse(ln.no, f"OBNA {v:g} {flag}: an object cone angle in a non-air object space "
                                               "is not supported (give the object-space NA)")
                    if not 0 < v < 90:
                        self.log.fail(ln.no, f"OBNA {v:g} {flag}: the object cone angle must be in (0, 90) degrees")
                    na = math.sin(math.radians(v))
                    self.log.notes.append(f"object cone angle {v:g} degrees converted to object-space NA {na:.12g}")
                    return model.SystemAperture("object_na", na)
                return model.SystemAperture("object_na", v)
            stop_sd = surfaces[stop].semi_diameter if 0 <= stop < len(surfaces) else None
            if not stop_sd:
                self.log.fail(ln.no, f"FLOA (float by stop size) needs the stop's semi-diameter, but surface {stop} "
                                     "has no DIAM > 0")
            return model.SystemAperture("float", 0.0)
        except InputError as exc:
            self.log.relocate(ln.no, exc)

    def _values(self, hdr: Header, names: tuple[str, ...]):
        for nm in names:
            if nm in hdr.lines:
                ln = hdr.lines[nm][0]
                return ln, [self.log.num(ln, i, f"value {i + 1}") for i in range(len(ln.args))]
        return None, None

    def fields(self, hdr: Header):
        from surfvar import model

        ftyp = hdr.lines.get("FTYP")
        ln = ftyp[0] if ftyp else None
        t, nf = 0, None
        if ln is not None:
            t = self.log.integer(ln, 0, "field type", default=0)
            if len(ln.args) > 1 and self.log.integer(ln, 1, "telecentric flag") != 0:
                self.telecentric = ln
            if len(ln.args) > 2:
                nf = self.log.integer(ln, 2, "number of fields")
            if len(ln.args) > 6 and self.log.integer(ln, 6, "afocal image space flag") != 0:
                self.log.refuse(ln.no, "FTYP: afocal image space is set; surfvar evaluates wavefronts at a focus "
                                       "and cannot analyse afocal systems")
            extra = [a for i, a in enumerate(ln.args) if i in (4, 5) and a not in ("0", "0.0")]
            if extra:
                self.log.skip(ln.no, "FTYP", f"field-definition flags 5-6 ({' '.join(ln.args[4:6])}): meaning "
                                             "unverified, no effect on the field values", aggregate=False)
        if t not in (0, 1, 2, 3):
            names = {4: "theodolite angle"}
            self.log.refuse(ln.no if ln else None, f"FTYP {t}: field type {t} ({names.get(t, 'unknown')}) is not "
                                                   "supported; use field angles (0), object heights (1) or paraxial "
                                                   "or real image heights (2, 3)")
        xl, xs = self._values(hdr, ("XFLN", "XFLD"))
        yl, ys = self._values(hdr, ("YFLN", "YFLD"))
        wl, ws = self._values(hdr, ("FWGN", "FWGT"))
        if nf is None:
            given = max(len(xs or []), len(ys or []), 1)
            if given >= 12:
                nonzero = [i for i in range(given) if (xs and i < len(xs) and xs[i]) or (ys and i < len(ys) and ys[i])]
                nf = (max(nonzero) + 1) if nonzero else 1
            else:
                nf = given
            self.log.notes.append(f"FTYP gives no active field count (legacy file): using {nf} field(s)")
        if nf < 1:
            self.log.fail(ln.no if ln else None, f"FTYP: number of fields must be >= 1, got {nf}")
        given = {len(v) for v in (xs, ys, ws) if v is not None}
        if given and max(given) < nf and len(given) == 1:
            m = given.pop()
            if m == 0:
                self.log.fail(ln.no if ln else None, f"FTYP declares {nf} fields but the field lines are empty")
            self.log.notes.append(f"FTYP declares {nf} active fields but the field lines give {m}; using {m}")
            nf = m
        for nm, l2, vals in (("x", xl, xs), ("y", yl, ys), ("weight", wl, ws)):
            if vals is not None and len(vals) < nf:
                self.log.fail(l2.no, f"{l2.kw}: {len(vals)} field {nm} value(s) for {nf} active fields (FTYP)")
        if xs is None and ys is None and nf > 1:
            self.log.fail(ln.no if ln else None, f"FTYP declares {nf} fields but there are no XFLN/YFLN lines")
        scale = self.scale if t in (1, 2, 3) else 1.0
        fields = []
        for i in range(nf):
            x = xs[i] * scale if xs is not None else 0.0
            y = ys[i] * scale if ys is not None else 0.0
            w = ws[i] if ws is not None else 1.0
            if w < 0:
                self.log.fail(wl.no, f"{wl.kw}: field weight {i + 1} must be >= 0, got {w}")
            fields.append(model.Field(x, y, w))
        self.vignetting(hdr, nf)
        self.field_line = ln.no if ln else 0
        return fields, ("angle", "object_height", "paraxial_image_height", "real_image_height")[t]

    def vignetting(self, hdr: Header, nf: int):
        for nm in ("VDXN", "VDYN", "VCXN", "VCYN", "VANN", "ZVDX", "ZVDY", "ZVCX", "ZVCY", "ZVAN"):
            if nm not in hdr.lines:
                continue
            ln = hdr.lines[nm][0]
            vals = [self.log.num(ln, i, f"value {i + 1}") for i in range(len(ln.args))]
            active = [i + 1 for i, v in enumerate(vals[:nf]) if v != 0.0]
            if active:
                self.log.skip(ln.no, nm, f"vignetting factors (non-zero for field(s) {active}) are not modelled: "
                                         "surfvar traces the full pupil, clipped only by the surface apertures",
                              aggregate=False)
                msg = ("the file defines vignetting factors; surfvar ignores them (full pupil, clipped by "
                       "apertures), so pupils of off-axis fields differ from OpticStudio's")
                if msg not in self.log.notes:
                    self.log.notes.append(msg)
            else:
                self.log.skip(ln.no, nm, "vignetting factors, zero for the active fields")

    def wavelengths(self, hdr: Header):
        from surfvar import model

        ftyp = hdr.lines.get("FTYP")
        nw = None
        if ftyp and len(ftyp[0].args) > 3:
            nw = self.log.integer(ftyp[0], 3, "number of wavelengths")
            if nw < 1:
                self.log.fail(ftyp[0].no, f"FTYP: number of wavelengths must be >= 1, got {nw}")
        wls: list[tuple[float, float, int]] = []
        if "WAVM" in hdr.lines:
            slots: dict[int, tuple[float, float, int]] = {}
            for ln in hdr.lines["WAVM"]:
                i = self.log.integer(ln, 0, "wavelength slot")
                slots[i] = (self.log.num(ln, 1, "wavelength (µm)"), self.log.num(ln, 2, "weight", 1.0), ln.no)
            if "WAVL" in hdr.lines:
                self.log.skip(hdr.lines["WAVL"][0].no, "WAVL", "older wavelength list; the WAVM slots are used",
                          aggregate=False)
            if nw is None:
                nw = len(slots)
                self.log.notes.append(f"FTYP gives no active wavelength count: using all {nw} WAVM slots")
            for i in range(1, nw + 1):
                if i not in slots:
                    self.log.fail(hdr.lines["WAVM"][0].no, f"WAVM: slot {i} is missing but FTYP declares {nw} "
                                                          "active wavelengths")
                wls.append(slots[i])
        elif "WAVL" in hdr.lines:
            ln = hdr.lines["WAVL"][0]
            vals = [self.log.num(ln, i, f"wavelength {i + 1}") for i in range(len(ln.args))]
            wts = [1.0] * len(vals)
            if "WWGT" in hdr.lines:
                l2 = hdr.lines["WWGT"][0]
                given = [self.log.num(l2, i, f"weight {i + 1}") for i in range(len(l2.args))]
                wts[:len(given)] = given[:len(vals)]
            if nw is None:
                nw = len(vals)
            if len(vals) < nw:
                self.log.fail(ln.no, f"WAVL: {len(vals)} wavelength(s) for {nw} active wavelengths (FTYP)")
            wls = [(vals[i], wts[i], ln.no) for i in range(nw)]
        else:
            self.log.fail(None, "no wavelengths (WAVM or WAVL lines)")
        out = []
        for um, w, no in wls:
            if not um > 0:
                self.log.fail(no, f"wavelength {um!r} µm must be > 0")
            if w < 0:
                self.log.fail(no, f"wavelength weight {w!r} must be >= 0")
            out.append(model.Wavelength(um, w))
        primary = 1
        pw = hdr.lines.get("PWAV")
        if pw:
            primary = self.log.integer(pw[0], 0, "primary wavelength")
            if not 1 <= primary <= len(out):
                self.log.fail(pw[0].no, f"PWAV {primary}: primary wavelength must be one of the {len(out)} active "
                                        "wavelength(s) (FTYP)")
        return out, primary - 1

    def ray_aiming(self, hdr) -> bool:
        """``RAIM f1 mode ...``: the aiming mode is the **second** field (0 off: rays fill the
        paraxial entrance pupil; 1 paraxial, 2 real: surfvar aims every real ray at its stop
        point). The first field is 0 in every file seen. Evidence (docs/formats-zemax.md): with
        the mode read from field 2, the automatic semi-diameters OpticStudio stored in the files
        are reproduced. No RAIM line: off, as OpticStudio's default."""
        lines = hdr.lines.get("RAIM")
        if not lines:
            return False
        ln = lines[0]
        try:
            first = _whole(ln.args[0]) if ln.args else 0
            mode = _whole(ln.args[1]) if len(ln.args) > 1 else 0
        except ValueError:
            self.log.fail(ln.no, f"RAIM {' '.join(ln.args[:2])}: expected numbers (the ray-aiming mode is field 2)")
        if first != 0:
            # OpticStudio writes 0 here; surfvar's writer before this reading wrote the mode here
            self.log.notes.append(f"RAIM {' '.join(ln.args[:2])}: field 1 is not 0 (a file written by an older "
                                  "surfvar, which put the aiming mode there); read as the aiming mode")
            mode = first
        if mode not in (0, 1, 2):
            self.log.fail(ln.no, f"RAIM: ray-aiming mode {mode} (field 2) must be 0 (off), 1 (paraxial) or 2 (real)")
        if mode == 1:
            self.log.notes.append("ray aiming: the file asks for paraxial aiming (RAIM mode 1); surfvar aims real "
                                  "rays at the stop")
        return mode != 0


def _whole(text: str) -> int:
    """An integer field written as a number (``2`` or ``2.0``); ValueError for anything else
    (``inf``, ``nan``, ``2.5``), so the caller can name the line."""
    v = float(text)
    if not _is_whole(v):
        raise ValueError(text)
    return int(v)


def _is_whole(v: float) -> bool:
    return math.isfinite(v) and v == int(v)
