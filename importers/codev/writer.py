"""OpticalSystem -> CODE V sequence text (:func:`write_seq`, :func:`save_seq`).

The writer uses curvature mode (``RDM N``: radii would lose the last bit through 1/c), ``DIM M``
and ``repr`` floats, so that reading the text back gives the same model for every system the
reader produces. Constructs without a CODE V spelling are expressed through equivalent ones
(coordinate breaks and order-1 transforms as dummy planes with basic decentres, catalog-free
dispersion formulas as a private catalog at the system wavelengths, model glasses as fictitious
codes); what CODE V cannot express is refused with :class:`UnsupportedFeatureError`. The list is
in docs/formats-codev.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from surfvar.errors import InputError, UnsupportedFeatureError
from surfvar.model import Medium, OpticalSystem, Surface, Transform

from .codes import FICT_RE, decode_fictitious, fictitious_code, um_to_nm_text
from .tables import (ASP_LETTERS, DECENTRE, SPS_CONIC_C, XYP_FIRST_C, ZERNIKE_FIRST_C, ZERNIKE_ORDERING,
                     ZERNIKE_RADIUS_C, ZFR_LAST_C)

__all__ = ["write_seq", "save_seq", "int_file_names"]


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


def int_file_names(system: OpticalSystem, stem: str = "surface") -> dict[int, str]:
    """Surface index -> the INT file name :func:`save_seq` gives each grid-deformed surface
    (``<stem>_S<index>.int``)."""
    return {i: f"{stem}_S{i}.int" for i, s in enumerate(system.surfaces)
            if s.coordinate_break is None and s.shape.kind == "grid_sag"}


def write_seq(system: OpticalSystem, title: str | None = None, int_files: dict[int, str] | None = None) -> str:
    """Write ``system`` as a CODE V sequence file (text).

    The output uses curvature mode (``RDM N``), ``DIM M``, wavelengths in nm, and ``repr`` floats;
    :func:`read_seq_text` reads it back to a system equal to ``system`` whenever the system uses
    only what this reader produces. See the module docstring for the constructs that are
    converted (coordinate breaks, order-1 transforms, catalog-free formula glasses) and those
    refused.

    A grid-deformed surface (shape ``grid_sag``) is written as its base shape plus an
    ``INT 'file'`` line naming its CODE V INT grid (``int_files``, default
    :func:`int_file_names`); :func:`save_seq` writes those files beside the sequence.

    Parameters
    ----------
    system : OpticalSystem
    title : str, optional
        Overrides ``system.name`` for the ``TIT`` line.
    int_files : dict, optional
        Surface index -> INT file name of each grid_sag surface.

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
    if system.object_telecentric:
        raise UnsupportedFeatureError("telecentric object space: surfvar writes no CODE V command for it; keep "
                                      "the .zmx / surfvar YAML")
    lines: list[str] = []
    name = system.name if title is None else title
    lines.append('RDM N;LEN "surfvar"')
    if name:
        lines.append(f"TIT {_q(name)}")
    lines.append("DIM M")
    lines.append("WL " + " ".join(um_to_nm_text(w.um) for w in system.wavelengths))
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
            lines.append("  PWL " + " ".join(um_to_nm_text(w) for w in wls))
            lines.append(f"  {_q(nm)} " + " ".join(_f(n) for n in idx))
        lines.append("END")

    int_files = int_file_names(system) if int_files is None else int_files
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
        c = 0.0 if s is None else _plain_shape(s.shape).to_dict().get("curvature", 0.0)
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
            lines += ["  " + x for x in _shape_lines(_plain_shape(s.shape), i)]
            if s.shape.kind == "grid_sag":
                if i not in int_files:
                    raise InputError(f"surface {i}: no INT file name given for its grid deformation")
                lines.append(f"  INT {_q(int_files[i])}")
            lines += ["  " + x for x in _aperture_lines(s, i)]
        if ws.dec is not None:
            lines += ["  " + x for x in _decenter_lines(ws.dec, ws.dec_type)]
        if ws.ret is not None:
            if ws.ret not in new_index:  # pragma: no cover - model validation forbids it
                raise UnsupportedFeatureError(f"RET to surface {ws.ret}, which is not written")
            lines.append(f"  RET S{new_index[ws.ret]}")
    lines.append("GO")
    return "\n".join(lines) + "\n"



def _plain_shape(shape):
    """The shape CODE V's surface carries: a grid_sag shape's base (its grid is the INT file)."""
    return shape.base if shape.kind == "grid_sag" else shape


def save_seq(system: OpticalSystem, path, int_comments=()) -> None:
    """Write ``system`` to ``path`` as a CODE V sequence file (see :func:`write_seq`), and the
    INT grid of each grid_sag surface beside it (``<stem>_S<index>.int``, SUR at the primary
    wavelength, with the ``! surfvar extent_mm:`` comment that places it; ``int_comments`` are
    added as ``!`` lines)."""
    from pathlib import Path

    from surfvar.native import atomic_write_text
    from surfvar.shop.codev_int import write_int

    names = int_file_names(system, Path(path).stem)
    text = write_seq(system, int_files=names)
    for i, name in names.items():
        s = system.surfaces[i]
        write_int(Path(path).parent / name, s.shape.grid, system.wavelength,
                  title=f"{system.name} surface {i} {s.label}".strip(),
                  comments=[f"surface {i} {s.label}".rstrip() + f" of {system.name}", *int_comments])
    try:
        atomic_write_text(path, text)
    except OSError as exc:
        raise InputError(f"{path}: cannot write file ({exc.strerror or exc})") from None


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
        if m.name and FICT_RE.match(m.name):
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
        if len(co) - 1 > len(ASP_LETTERS):
            raise UnsupportedFeatureError(f"surface {i}: {kind} with terms beyond r^20 (CODE V ASP ends at J)")
        out = ["ASP" if kind == "even_asphere" else "YTO", f"K {_f(d['conic'])}"]
        if kind == "toroidal":
            out.append(f"RDX {_f(d['radius_of_rotation'])}")
        out += [f"{ASP_LETTERS[j]} {_f(v)}" for j, v in _sparse(co[1:])]
        return out
    if kind == "xy_polynomial":
        out = ["SPS XYP", f"SCO K {_f(d['conic'])}", f"SCO NRADIUS {_f(d['norm_radius'])}"]
        out += [f"SCO C{t + XYP_FIRST_C} {_f(v)}" for t, v in _sparse(d["coefficients"])]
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
        nfringe = ZFR_LAST_C - ZERNIKE_FIRST_C + 1
        if fringe and len(d["coefficients"]) > nfringe:
            raise UnsupportedFeatureError(f"surface {i}: fringe Zernike terms beyond Z{nfringe}")
        sps = {o: t for t, o in ZERNIKE_ORDERING.items()}[d["ordering"]]
        out = [f"SPS {sps}", f"SCO C{SPS_CONIC_C} {_f(d['conic'])}", f"SCO C{ZERNIKE_RADIUS_C} {_f(d['norm_radius'])}"]
        out += [f"SCO C{j + ZERNIKE_FIRST_C} {_f(v)}" for j, v in _sparse(d["coefficients"])]
        return out
    raise UnsupportedFeatureError(f"surface {i}: shape kind {kind!r} has no CODE V equivalent surfvar writes")


def _aperture_lines(s: Surface, i: int) -> list[str]:
    out = []
    sd_done = False
    for ap in s.apertures:
        q = " HOL" if ap.hole else " OBS" if ap.obscuration else ""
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
    for name, (f, sign, _) in DECENTRE.items():
        v = sign * getattr(t, f) + 0.0
        if v != 0.0:
            out.append(f"{name} {_f(v)}")
    if typ != "basic":
        out.append(typ)
    return out
