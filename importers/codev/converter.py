""":class:`.records.LensEntry` -> :class:`surfvar.model.OpticalSystem` (mm).

The converter scales lens units to mm, resolves the media (:mod:`.media`), turns each surface's
profile (``SPH`` / ``CON`` / ``ASP`` / ``YTO``) or special surface (``SPS XYP`` / ``ZFR`` / ``ZRN``)
into a surfvar shape, its apertures and decentres into model objects (CODE V's tilt signs from
:mod:`.tables`), and reads the system aperture, fields and wavelengths. Each default it applies
(radius mode without ``RDM``, an object distance >= 1e9 as infinite, the ``SI`` thickness as a
defocus, ``K`` / ``A`` .. without a profile command, the stop on surface 1) is reported in the
notes. Fields given as paraxial or real image heights (``XIM``/``YIM``, ``XRI``/``YRI``) become
field angles (object at infinity) or object heights through the first-order data
(:func:`surfvar.wavefront.image_height_fields`), listed in a note.
"""
from __future__ import annotations

import math

from surfvar.errors import InputError, SurfvarError, UnsupportedFeatureError
from surfvar.importing import Ignored
from surfvar.model import (AIR, Aperture, Field, Medium, OpticalSystem, Surface, SystemAperture, Transform,
                           Wavelength)
from surfvar.shapes import shape_from_dict

from .media import Media
from .records import LensEntry, SurfaceRecord
from .tables import (ASP_LETTERS, DECENTRE, LENGTH_SCALE, OBJECT_INFINITY, SPS_CONIC_C, XYP_FIRST_C, ZERNIKE_FIRST_C,
                     ZERNIKE_ORDERING, ZERNIKE_RADIUS_C, ZERNIKE_UNKNOWN_C, ZFR_LAST_C)


class Converter:
    """Builds the OpticalSystem of ``lens``, media through ``media``."""

    def __init__(self, lens: LensEntry, media: Media):
        self.lens = lens
        self.media = media

    def build(self) -> OpticalSystem:
        """The OpticalSystem (mm) of the lens entry."""
        src = self.lens.source
        if self.lens.n_added == 0:
            raise InputError(f"{src}: no surfaces (expected SO, S ... and SI lines): is this a CODE V sequence file?")
        if not self.lens.surfs[-1].line:
            # CODE V writes SI after the last S; without it a file cut short would read as a shorter lens
            raise InputError(f"{src}: no SI (image surface) line after the last S line: the file looks truncated "
                             "(if it is complete, end the lens with 'SI 0 0')")
        if self.lens.rdm is None and self.lens.default_radius:
            self.lens.notes.append("RDM missing: the first value on S lines read as a radius (CODE V's default)")
        scale = LENGTH_SCALE[self.lens.dim]
        if self.lens.dim != "M":
            self.lens.notes.append(f"DIM {self.lens.dim}: lengths scaled by {scale} to mm")

        # wavelengths
        if not self.lens.wl:
            raise InputError(f"{src}: no wavelengths (WL) given")
        if any(w is None for w in self.lens.wl):
            raise InputError(f"{src}:{self.lens.wl_line}: WL: wavelength slots missing ({self.lens.wl})")
        wtw = self.lens.wtw if self.lens.wtw is not None else [1.0] * len(self.lens.wl)
        if len(wtw) != len(self.lens.wl) or any(w is None for w in wtw):
            raise InputError(f"{src}: WTW gives {len(wtw)} weights for {len(self.lens.wl)} wavelengths")
        if self.lens.ref is None:
            ref = 1
            if len(self.lens.wl) > 1:
                self.lens.notes.append("REF missing: the first wavelength is the reference")
        else:
            ref = self.lens.ref
        if not 1 <= ref <= len(self.lens.wl):
            raise InputError(f"{src}:{self.lens.ref_line}: REF {ref} out of range 1..{len(self.lens.wl)}")
        wavelengths = tuple(Wavelength(w, float(x)) for w, x in zip(self.lens.wl, wtw))

        # fields
        fkind = self.lens.field_kind or "angle"
        fx = self.lens.fields.get("X")
        fy = self.lens.fields.get("Y")
        fw = self.lens.fields.get("W")
        n = max(len(v) for v in (fx, fy, [0.0]) if v is not None)
        if fx is None and fy is None:
            self.lens.notes.append("no fields given: one on-axis field")
            fx = fy = [0.0]
        fx = fx if fx is not None else [0.0] * len(fy)
        fy = fy if fy is not None else [0.0] * len(fx)
        fw = fw if fw is not None else [1.0] * n
        if self.lens.field_qualified:   # "YAN F3 10" style: pad the shorter lists with defaults
            n = max(len(fx), len(fy), len(fw))
            fx, fy, fw = fx + [0.0] * (n - len(fx)), fy + [0.0] * (n - len(fy)), fw + [1.0] * (n - len(fw))
        if not (len(fx) == len(fy) == len(fw)) or any(v is None for v in (*fx, *fy, *fw)):
            raise InputError(f"{src}:{self.lens.field_line}: field lists differ in length or have gaps "
                             f"(x: {len(fx)}, y: {len(fy)}, weights: {len(fw)})")
        fs = 1.0 if fkind == "angle" else scale
        fields = tuple(Field(x * fs, y * fs, float(w)) for x, y, w in zip(fx, fy, fw))

        # system aperture
        if self.lens.aperture is None:
            raise InputError(f"{src}: no system aperture (EPD, FNO or NAO) given")
        akind, aval, aline = self.lens.aperture
        aperture = SystemAperture(akind, aval * scale if akind == "epd" else aval)

        # stop
        if self.lens.stop is None:
            stop = 1
            self.lens.notes.append("no STO: the stop is surface 1 (CODE V's default)")
        else:
            stop = self.lens.index(self.lens.stop[0])
            if not 0 < stop < len(self.lens.surfs) - 1:
                raise InputError(f"{src}:{self.lens.stop[1]}: STO on surface {stop}: the stop must be an "
                                 f"interior surface (1..{len(self.lens.surfs) - 2})")

        # media, resolved in order (mirrors keep the incident medium)
        media = self.media.resolve()

        surfaces = []
        last = len(self.lens.surfs) - 1
        for i, s in enumerate(self.lens.surfs):
            surfaces.append(self._surface(i, s, scale, media[i], last, media[i - 1] if i else media[0]))
        # image defocus
        img = self.lens.surfs[-1]
        if img.thickness != 0.0:
            prev = surfaces[-2]
            surfaces[-2] = Surface(**{**_surface_kwargs(prev), "thickness": prev.thickness + img.thickness * scale})
            self.lens.notes.append(f"SI thickness {img.thickness} (defocus) added to the gap in front of the image")
        image_heights = fkind.endswith("image_height")
        if image_heights:        # converted below, once the optics exist
            heights, fields = fields, (Field(),)
            fkind = "angle" if math.isinf(surfaces[0].thickness) else "object_height"
        try:
            system = OpticalSystem(surfaces=tuple(surfaces), stop=stop, aperture=aperture, fields=fields,
                                   field_type=fkind, wavelengths=wavelengths, primary=ref - 1, name=self.lens.title)
        except InputError as e:
            raise InputError(f"{src}: {e}") from None
        return self._image_height_fields(system, heights) if image_heights else system

    def _image_height_fields(self, system: OpticalSystem, heights) -> OpticalSystem:
        """XIM/YIM (paraxial) or XRI/YRI (real) image heights -> the system's field angles or object
        heights, through :func:`surfvar.wavefront.image_height_fields`."""
        from surfvar.wavefront import image_height_fields

        real = self.lens.field_kind == "real_image_height"
        what = "real image heights (XRI/YRI)" if real else "paraxial image heights (XIM/YIM)"
        try:
            vals = image_height_fields(system, [(f.x, f.y) for f in heights], real=real)
        except SurfvarError as e:
            to = "angles" if system.field_type == "angle" else "object heights"
            raise InputError(f"{self.lens.source}:{self.lens.field_line}: fields given as {what} cannot be converted "
                             f"to field {to}: {e}") from None
        unit = "deg" if system.field_type == "angle" else "mm"
        self.lens.notes.append(f"fields given as {what} converted with the first-order data to "
                               f"{'field angles' if unit == 'deg' else 'object heights'}: "
                               + "; ".join(f"({f.x:g}, {f.y:g}) mm -> ({a:.9g}, {b:.9g}) {unit}"
                                           for f, (a, b) in zip(heights, vals)))
        return system.with_changes(fields=tuple(Field(float(a), float(b), f.weight)
                                                for f, (a, b) in zip(heights, vals)))

    def _surface(self, i: int, s: SurfaceRecord, scale: float, medium: Medium, last: int,
                 medium_before: Medium = AIR) -> Surface:
        src = self.lens.source
        where = f"{src}:{s.line or 1}: surface {i}"
        shape = self._shape(i, s, scale, where)
        thickness = s.thickness * scale
        if i == 0 and abs(s.thickness) >= OBJECT_INFINITY and not math.isinf(s.thickness):
            self.lens.notes.append(f"object distance {s.thickness:g} taken as infinite")
            thickness = math.inf
        if i == last:
            thickness = 0.0
        # apertures
        aps = []
        sd = None
        for ap in s.apertures:
            aw = f"{src}:{ap.line}: surface {i}"
            obs = ap.role in ("obs", "hole")
            hole = ap.role == "hole"
            if hole:
                self.lens.notes.append(f"surface {i}: aperture hole (HOL, line {ap.line}): rays inside it pass the "
                                       "surface without meeting it and leave the sequence there (counted as clipped "
                                       "at this surface)")
            if ap.family == "C":
                if ap.r is None:
                    raise InputError(f"{aw}: aperture decentre without a radius")
                aps.append(Aperture("circular", r_max=ap.r * scale, dx=ap.dx * scale, dy=ap.dy * scale,
                                    obscuration=obs, hole=hole))
                if not obs and sd is None:
                    sd = ap.r * scale
            else:
                kind = "rectangular" if ap.family == "R" else "elliptical"
                cmds = ("REX", "REY") if ap.family == "R" else ("ELX", "ELY")
                if ap.hx is None or ap.hy is None:
                    raise InputError(f"{aw}: {kind} aperture needs both {cmds[0]} and {cmds[1]}")
                aps.append(Aperture(kind, half_x=ap.hx * scale, half_y=ap.hy * scale,
                                    dx=ap.dx * scale, dy=ap.dy * scale, obscuration=obs, hole=hole))
        if sd is None and s.edge is not None:
            sd = s.edge * scale
        if s.int_file is not None:
            shape = self._int_deformation(i, s, shape, sd, aps)
        # decentres
        dec, after, ret = None, "none", None
        if s.dec or s.dec_type != "basic":
            d = s.dec
            t = Transform(**{f: sign * d.get(word, 0.0) * (scale if length else 1.0)
                             for word, (f, sign, length) in DECENTRE.items()})
            # normalise -0.0 (from negating 0) so models compare equal
            t = Transform(*(v + 0.0 for v in (t.dx, t.dy, t.dz, t.tilt_x, t.tilt_y, t.tilt_z)))
            if i == 0 and not t.is_identity:
                raise UnsupportedFeatureError(f"{src}:{s.dec_line}: surface 0: decentred object surfaces are not "
                                              "supported")
            if s.dec_type == "basic":
                dec = t
            elif s.dec_type == "DAR":
                dec, after = t, "reverse"
            elif s.dec_type == "BEN":
                dec, after = t, "bend"
            else:  # REV
                dec, after = None, t.inverse()
        if s.ret is not None:
            ret = self.lens.index(s.ret)
            if s.dec or s.dec_type != "basic":
                raise UnsupportedFeatureError(
                    f"{src}:{s.ret_line}: surface {i}: RET combined with a decentre on the same surface "
                    "is not supported")
            dummy = (shape.kind == "plane" and not s.mirror and not s.apertures and medium == medium_before
                     and (self.lens.stop is None or self.lens.stop[0] is not s))
            if not dummy:
                raise UnsupportedFeatureError(
                    f"{src}:{s.ret_line}: surface {i}: RET on a surface with optical effect, an aperture "
                    "or the stop is not supported (only on dummy planes, where CODE V and surfvar agree)")
            self.lens.notes.append(f"surface {i}: RET S{ret}: the frame of surface {ret} is restored after "
                                   f"surface {i}")
        return Surface(shape=shape, thickness=thickness, medium=medium, mirror=s.mirror,
                       semi_diameter=sd, apertures=tuple(aps), decenter=dec, after=after,
                       return_to=ret, label=s.label)

    def _int_deformation(self, i: int, s: SurfaceRecord, shape, semi, apertures):
        """The surface's shape plus the INT grid of ``s.int_file`` (a grid_sag shape).

        The INT file has no lateral scale: its ``! surfvar extent_mm:`` comment places it when
        present (surfvar's writer adds it); otherwise the grid is assumed to span the square
        circumscribing the clear aperture (the first circular clear aperture, with its decentre,
        else the semi-diameter about the vertex), the larger grid side over the aperture diameter
        with equal spacing in x and y -- an assumption, reported in the notes.
        """
        from pathlib import Path

        from surfvar.shapes import GridSagShape
        from surfvar.shop.codev_int import read_int
        from surfvar.shop.gridsag import locate_file

        src = self.lens.source
        name, line = s.int_file
        folder = Path(src).parent
        path = locate_file(name, folder)
        if path is None:
            raise InputError(f"{src}:{line}: surface {i}: INT file {name!r} not found (looked in {folder})")
        try:
            grid = read_int(path)
            how = "placed by its surfvar extent comment"
        except InputError as exc:
            if "no lateral scale" not in str(exc):
                raise InputError(f"{src}:{line}: surface {i}: INT file: {exc}") from None
            clear = [a for a in apertures if a.kind == "circular" and not a.obscuration and math.isfinite(a.r_max)]
            if clear:
                r, cx, cy = clear[0].r_max, clear[0].dx, clear[0].dy
            elif semi:
                r, cx, cy = semi, 0.0, 0.0
            else:
                raise InputError(f"{src}:{line}: surface {i}: INT file {path.name} has no lateral scale and the "
                                 "surface has no clear aperture (CIR) to scale it to") from None
            probe = read_int(path, extent=(-1.0, 1.0, -1.0, 1.0))
            h = 2.0 * r / (max(probe.nx, probe.ny) - 1)
            ex = 0.5 * h * (probe.nx - 1)
            ey = 0.5 * h * (probe.ny - 1)
            grid = read_int(path, extent=(cx - ex, cx + ex, cy - ey, cy + ey))
            how = (f"ASSUMED to span the clear aperture (radius {r:g} mm about ({cx:g}, {cy:g}) mm; the INT file "
                   "has no lateral scale)")
        if grid.meta.get("interpolation_flag"):
            self.lens.notes.append(f"surface {i}: INT {grid.meta['interpolation_flag']}")
        self.lens.notes.append(f"surface {i}: INT deformation {path.name}, {grid.nx} x {grid.ny} grid, x "
                               f"{grid.x[0]:g}..{grid.x[-1]:g} mm, y {grid.y[0]:g}..{grid.y[-1]:g} mm, {how}; bicubic "
                               "interpolation with estimated derivatives")
        return GridSagShape(shape, grid)

    def _shape(self, i: int, s: SurfaceRecord, scale: float, where: str):
        c = s.curvature / scale
        k = s.conic
        if s.curv_x is not None and s.profile != "YTO" and s.curv_x != s.curvature:
            raise UnsupportedFeatureError(
                f"{self.lens.source}:{s.curv_x_line}: surface {i}: a different x curvature (RDX/CUX) on a "
                "non-toroidal surface (anamorphic) is not supported")
        if s.sps is not None:
            return self._sps_shape(i, s, scale, c, where)
        if s.sco:
            line = min(v[1] for v in s.sco.values())
            raise InputError(f"{self.lens.source}:{line}: surface {i}: SCO coefficients without SPS")
        asp = s.asp
        prof = s.profile
        if prof is None:
            if asp:
                prof = "ASP"
                self.lens.notes.append(f"surface {i}: aspheric coefficients without ASP: read as ASP")
            elif k is not None:
                prof = "CON"
                self.lens.notes.append(f"surface {i}: K without CON: read as a conic")
        if prof in (None, "SPH") and (asp or k is not None):
            raise InputError(f"{self.lens.source}:{s.profile_line}: surface {i}: SPH with conic/aspheric data")
        if prof == "CON" and asp:
            raise InputError(f"{self.lens.source}:{s.asp_line}: surface {i}: aspheric coefficients on a CON surface "
                             "(use ASP)")
        kk = 0.0 if k is None else k

        def coefs():
            n = max((ASP_LETTERS.index(L) for L in asp), default=-1) + 1
            return [0.0] + [asp.get(ASP_LETTERS[j], 0.0) * scale ** (1 - 2 * (j + 2)) for j in range(n)] \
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

    def _sps_shape(self, i: int, s: SurfaceRecord, scale: float, c: float, where: str):
        src = self.lens.source
        if s.asp or s.profile not in (None, "SPH", "CON"):
            raise UnsupportedFeatureError(f"{src}:{s.sps_line}: surface {i}: SPS {s.sps} combined with "
                                          f"{s.profile or 'ASP'} profile data is not supported")
        sco = dict(s.sco)
        kvals = []
        if s.conic is not None:
            kvals.append(s.conic)
        if "K" in sco:
            kvals.append(sco.pop("K")[0])
        if f"C{SPS_CONIC_C}" in sco:
            kvals.append(sco.pop(f"C{SPS_CONIC_C}")[0])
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
            self.lens.ignored.append(Ignored(s.sps_line, f"SPS {s.sps} {s.sps_number.text}",
                                             "value after the special-surface type not interpreted "
                                             "(the normalization radius is SCO NRADIUS)"))
        cj = {int(key[1:]): v for key, v in sco.items()}
        if s.sps == "XYP":
            rnv = rn[0] if rn is not None else 1.0
            if rn is None:
                self.lens.notes.append(f"surface {i}: XYP without NRADIUS: normalization radius 1 lens unit")
            n = max(cj, default=XYP_FIRST_C - 1)
            coeffs = [cj.get(j, (0.0, 0))[0] * scale for j in range(XYP_FIRST_C, n + 1)]
            d = {"kind": "xy_polynomial", "curvature": c, "conic": k, "norm_radius": rnv * scale,
                 "coefficients": coeffs}
        else:
            c2 = ZERNIKE_UNKNOWN_C
            if c2 in cj and cj[c2][0] != 0.0:
                raise UnsupportedFeatureError(f"{src}:{cj[c2][1]}: surface {i}: SPS {s.sps} coefficient C{c2} = "
                                              f"{cj[c2][0]}: its meaning is not known to surfvar")
            cj.pop(c2, None)
            if ZERNIKE_RADIUS_C in cj:
                c3 = cj.pop(ZERNIKE_RADIUS_C)
                if rn is not None and rn[0] != c3[0]:
                    raise InputError(f"{src}:{c3[1]}: surface {i}: C3 ({c3[0]}) and NRADIUS ({rn[0]}) disagree")
                rn = c3
            if rn is None:
                raise InputError(f"{src}:{s.sps_line}: surface {i}: SPS {s.sps} needs a normalization radius "
                                 "(SCO C3 or SCO NRADIUS)")
            if not rn[0] > 0:
                raise InputError(f"{src}:{rn[1]}: surface {i}: normalization radius must be > 0, got {rn[0]}")
            n = max(cj, default=ZERNIKE_RADIUS_C)
            if s.sps == "ZFR" and n > ZFR_LAST_C:
                raise UnsupportedFeatureError(f"{src}:{cj[n][1]}: surface {i}: SPS ZFR C{n}: fringe Zernike "
                                              "terms beyond Z37 (C40) are not defined")
            coeffs = [cj.get(j, (0.0, 0))[0] * scale for j in range(ZERNIKE_FIRST_C, n + 1)]
            d = {"kind": "zernike_sag", "curvature": c, "conic": k, "norm_radius": rn[0] * scale,
                 "coefficients": coeffs, "ordering": ZERNIKE_ORDERING[s.sps],
                 "extrapolate": True}
            if s.sps == "ZRN":
                self.lens.notes.append(f"surface {i}: SPS ZRN read as standard (Noll, RMS-normalized) Zernike "
                                       "terms with C1 = K, C3 = radius, C(j+3) = Zj (layout assumed, as for ZFR)")
        return shape_from_dict(d, where)


def _surface_kwargs(s: Surface) -> dict:
    """The constructor arguments that rebuild ``s``."""
    return {f: getattr(s, f) for f in ("shape", "thickness", "medium", "mirror", "semi_diameter",
                                        "apertures", "coordinate_break", "decenter", "after",
                                        "return_to", "frame", "label")}
