"""OpticalSystem -> sequential Zemax ``.zmx`` text (:func:`write_zmx`).

The text reads back through :mod:`surfvar.importers.zemax` to the same model (floats are written
with ``repr``, which round-trips exactly) and OpticStudio reads it as the same optical system.
What has no ``.zmx`` keyword is spelt with equivalent constructs: formula glasses carry their
dispersion data in ``surfvar-glass`` notes, surface decenters and frame changes become the
coordinate-break groups of :mod:`.markers`; what cannot be spelt is refused. The mapping is in
docs/formats-zemax.md.
"""
from __future__ import annotations

import math

from surfvar.errors import InputError, UnsupportedFeatureError

from . import markers
from .tables import (COORDBRK_PARMS, EVENASPH_TERMS, EXTRAPOLATE_PARM, GLASS_NOTE, GRIDSAG_BASE_KINDS,
                     GRIDSAG_TYPE, ODDASPHE_TERMS, PARAXIAL_PARMS, RADIAL_PARM,
                     ROTATION_RADIUS_PARM, SHAPE_TYPE, TOROIDAL_TERMS, XDAT_FIRST_TERM, XDAT_NORM_RADIUS,
                     XDAT_TERMS, XPOLYNOM_TERMS, ZERNIKE_ASPHERE_TERMS, ZERNIKE_DECENTER_PARMS, ZERNIKE_TERMS,
                     ZERNIKE_TYPE)

__all__ = ["write_zmx", "render", "grid_file_names"]

_NOTE_CHUNK = 200


def _f(v) -> str:
    v = float(v)
    if math.isnan(v) or math.isinf(v):
        raise InputError(f"write_zmx: cannot write the non-finite number {v!r}")
    return repr(v)


def _text(s: str, what: str) -> str:
    if "\n" in s or "\r" in s:
        raise InputError(f"write_zmx: {what} {s!r} contains a line break; a .zmx line cannot hold it")
    return s


def _relative(cur, target):
    """The order-0 Transform taking frame ``cur`` to frame ``target`` (exact to rounding)."""
    from surfvar.model import Transform

    R = cur.rotation.T @ target.rotation
    d = cur.rotation.T @ (target.origin - cur.origin)
    # R = Rx(a) Ry(b) Rz(c): R02 = sin b, R12 = -sin a cos b, R22 = cos a cos b,
    # R01 = -cos b sin c, R00 = cos b cos c
    b = math.atan2(R[0, 2], math.hypot(R[1, 2], R[2, 2]))
    if math.hypot(R[1, 2], R[2, 2]) > 1e-12:
        a = math.atan2(-R[1, 2], R[2, 2])
        c = math.atan2(-R[0, 1], R[0, 0])
    else:                       # gimbal lock: tilt about y = +-90 degrees; put all x/z tilt in a
        a = math.atan2(R[2, 1], R[1, 1])
        c = 0.0
    return Transform(float(d[0]), float(d[1]), float(d[2]), math.degrees(a), math.degrees(b), math.degrees(c), 0)


def _placements(system):
    """Per surface: (frame before it, its vertex frame, frame after its ``after`` change), and the
    vertex frames, as :attr:`OpticalSystem.placements` computes them."""
    return list(system.placements), list(system.frames)


# --------------------------------------------------------------------------------------------
# shapes
# --------------------------------------------------------------------------------------------

def _flatten(shape, where: str):
    """A non-sum shape equal to ``shape`` (a ``sum`` collapsed exactly), or refuse."""
    from surfvar.shapes import shape_from_dict

    if shape.kind != "sum":
        return shape
    base = _flatten(shape.base, where).to_dict()
    parts = [_flatten(p, where).to_dict() for p in shape.parts]
    parts = [p for p in parts if p["kind"] != "plane"]
    if not parts:
        return shape_from_dict(base)

    def fail(why):
        raise UnsupportedFeatureError(f"write_zmx: {where}: a 'sum' shape (nominal + overlay) cannot be "
                                      f"written as one Zemax surface: {why}")

    kinds = {p["kind"] for p in parts}
    if len(kinds) != 1 or kinds.pop() not in ("zernike_sag", "xy_polynomial"):
        fail("only Zernike-sag or XY-polynomial parts of one kind can be merged")
    kind = parts[0]["kind"]
    for p in parts:
        if p["curvature"] != 0.0 or p["conic"] != 0.0:
            fail("a part has its own base conic (curvature or conic not 0)")
    keys = ("norm_radius", "ordering", "decenter", "extrapolate") if kind == "zernike_sag" else ("norm_radius",)
    for p in parts[1:]:
        if any(p[k] != parts[0][k] for k in keys):
            fail(f"the parts differ in {', '.join(keys)}")

    def add(a, b):
        n = max(len(a), len(b))
        return [(a[i] if i < len(a) else 0.0) + (b[i] if i < len(b) else 0.0) for i in range(n)]

    out = dict(parts[0])
    out["coefficients"] = []
    if kind == "zernike_sag":
        out["asphere"] = []
    for p in parts:
        out["coefficients"] = add(out["coefficients"], p["coefficients"])
        if kind == "zernike_sag":
            out["asphere"] = add(out["asphere"], p["asphere"])
    bk = base["kind"]
    if bk in ("plane", "sphere", "conic"):
        out["curvature"] = base.get("curvature", 0.0)
        out["conic"] = base.get("conic", 0.0)
    elif kind == "zernike_sag" and bk == "even_asphere":
        out["curvature"], out["conic"] = base["curvature"], base["conic"]
        out["asphere"] = add(out["asphere"], base["coefficients"])
    elif bk == kind and all(base[k] == out[k] for k in keys):
        out["curvature"], out["conic"] = base["curvature"], base["conic"]
        out["coefficients"] = add(out["coefficients"], base["coefficients"])
        if kind == "zernike_sag":
            out["asphere"] = add(out["asphere"], base["asphere"])
    else:
        fail(f"the base shape {bk!r} and the {kind} parts have no common Zemax surface type")
    return shape_from_dict(out)


def _limit(vals, n: int, what: str, where: str) -> list[float]:
    vals = list(vals)
    while len(vals) > n and vals[-1] == 0.0:
        vals.pop()
    if len(vals) > n:
        raise UnsupportedFeatureError(f"write_zmx: {where}: {len(vals)} {what} coefficients; the Zemax surface "
                                      f"type holds at most {n}")
    return vals


def _gridsag_lines(shape, where: str, file_name: str | None) -> list[str]:
    """TYPE GRID_SAG: the base even asphere on CURV / CONI / PARM 1..8 and the .DAT name on FIMP."""
    b = shape.base.to_dict()
    if b["kind"] not in GRIDSAG_BASE_KINDS:
        raise UnsupportedFeatureError(
            f"write_zmx: {where}: a Grid Sag surface on a {b['kind']!r} base: OpticStudio's Grid Sag base is a "
            "plane, sphere, conic or even asphere; sample the whole departure from the base conic into the grid "
            "(surfvar.shop.run_maps.fold_into_grid does) and write that")
    if not file_name or any(ch in file_name for ch in '"\r\n'):
        raise InputError(f"write_zmx: {where}: Grid Sag file name {file_name!r} cannot be written on a FIMP line")
    c = _limit(b.get("coefficients", []), EVENASPH_TERMS, "asphere", where)
    L = [f"  TYPE {GRIDSAG_TYPE}", f"  FIMP {file_name}", f"  CURV {_f(b.get('curvature', 0.0))}",
         f"  CONI {_f(b.get('conic', 0.0))}"]
    first = RADIAL_PARM[GRIDSAG_TYPE]
    for i in range(EVENASPH_TERMS):
        L.append(f"  PARM {first + i} {_f(c[i] if i < len(c) else 0.0)}")
    return L


def _shape_lines(shape, where: str, grid_file: str | None = None) -> list[str]:
    if shape.kind == "grid_sag":
        return _gridsag_lines(shape, where, grid_file)
    d = _flatten(shape, where).to_dict()
    k = d["kind"]
    L: list[str] = []

    def parm(i, v):
        L.append(f"  PARM {i} {_f(v)}")

    def xdat(i, v):
        L.append(f"  XDAT {i} {_f(v)} 0 0 1 0 0 \"\"")

    def radial(typ, coefs, count):
        # all ``count`` radial slots of the type, zeros past the given coefficients
        first = RADIAL_PARM[typ]
        for i in range(count):
            parm(first + i, coefs[i] if i < len(coefs) else 0.0)

    def terms(coefs, norm_radius):
        xdat(XDAT_TERMS, float(len(coefs)))
        xdat(XDAT_NORM_RADIUS, norm_radius)
        for t, v in enumerate(coefs):
            xdat(XDAT_FIRST_TERM + t, v)

    if k == "plane":
        return ["  TYPE STANDARD", "  CURV 0.0"]
    if k == "paraxial":
        return ["  TYPE PARAXIAL", "  CURV 0.0", f"  PARM {PARAXIAL_PARMS['focal_length']} {_f(d['focal_length'])}",
                f"  PARM {PARAXIAL_PARMS['opd_mode']} {int(d['opd_mode'])}"]
    if k in ("sphere", "conic"):
        L = ["  TYPE STANDARD", f"  CURV {_f(d['curvature'])}"]
        if d.get("conic", 0.0) != 0.0:
            L.append(f"  CONI {_f(d['conic'])}")
        return L
    if k in ("even_asphere", "odd_asphere"):
        n = EVENASPH_TERMS if k == "even_asphere" else ODDASPHE_TERMS
        c = _limit(d["coefficients"], n, "asphere", where)
        L = [f"  TYPE {SHAPE_TYPE[k]}", f"  CURV {_f(d['curvature'])}", f"  CONI {_f(d['conic'])}"]
        radial(SHAPE_TYPE[k], c, n)
        return L
    if k == "toroidal":
        c = _limit(d["coefficients"], TOROIDAL_TERMS, "toroidal", where)
        L = [f"  TYPE {SHAPE_TYPE[k]}", f"  CURV {_f(d['curvature'])}", f"  CONI {_f(d['conic'])}"]
        parm(EXTRAPOLATE_PARM, 0.0)
        parm(ROTATION_RADIUS_PARM, d["radius_of_rotation"])
        radial(SHAPE_TYPE[k], c, TOROIDAL_TERMS)
        xdat(XDAT_TERMS, 0.0)
        xdat(XDAT_NORM_RADIUS, 1.0)
        return L
    if k == "xy_polynomial":
        c = list(d["coefficients"])
        if len(c) > XPOLYNOM_TERMS:
            c = _limit(c, XPOLYNOM_TERMS, "XY-polynomial", where)
        L = [f"  TYPE {SHAPE_TYPE[k]}", f"  CURV {_f(d['curvature'])}", f"  CONI {_f(d['conic'])}"]
        terms(c, d["norm_radius"])
        return L
    if k == "zernike_sag":
        nmax = ZERNIKE_TERMS[d["ordering"]]
        c = list(d["coefficients"])
        if len(c) > nmax:
            c = _limit(c, nmax, f"Zernike ({d['ordering']})", where)
        a = _limit(d["asphere"], ZERNIKE_ASPHERE_TERMS, "Zernike-surface asphere", where)
        ztype = ZERNIKE_TYPE[d["ordering"]]
        L = [f"  TYPE {ztype}", f"  CURV {_f(d['curvature'])}", f"  CONI {_f(d['conic'])}"]
        parm(EXTRAPOLATE_PARM, 1.0 if d["extrapolate"] else 0.0)
        radial(ztype, a, ZERNIKE_ASPHERE_TERMS)
        for i, v in zip(ZERNIKE_DECENTER_PARMS, d["decenter"]):
            parm(i, v)
        terms(c, d["norm_radius"])
        return L
    raise UnsupportedFeatureError(f"write_zmx: {where}: shape kind {k!r} has no Zemax surface type")


# --------------------------------------------------------------------------------------------
# media and apertures
# --------------------------------------------------------------------------------------------

def _glass_name(name: str, where: str) -> str:
    if not name or any(ch.isspace() for ch in name) or name.upper() in ("MIRROR", "___BLANK"):
        raise InputError(f"write_zmx: {where}: glass name {name!r} cannot be written on a GLAS line "
                         "(it must be one word, not MIRROR / ___BLANK)")
    return name


def _glas_line(med, where: str) -> str | None:
    if med.kind == "air":
        return None
    if med.kind == "formula":
        return f"  GLAS {_glass_name(med.name, where)} 0 0 0 0 0 0 0 0 0 0"
    if med.kind == "model":
        nm = _glass_name(med.name, where) if med.name else "___BLANK"
        return f"  GLAS {nm} 1 0 {_f(med.nd)} {_f(med.vd)} 0 0 0 0 0 0"
    if med.kind == "constant":
        nm = _glass_name(med.name, where) if med.name else "___BLANK"
        return f"  GLAS {nm} 1 0 {_f(med.index)} 0.0 0 0 0 0 0 0"
    raise InputError(f"write_zmx: {where}: medium kind {med.kind!r} cannot be written")


def _aperture_lines(apertures, where: str) -> list[str]:
    if not apertures:
        return []
    if len(apertures) > 1:
        raise UnsupportedFeatureError(f"write_zmx: {where}: {len(apertures)} apertures; a Zemax surface holds one")
    a = apertures[0]
    if a.kind == "circular":
        if math.isinf(a.r_max):
            raise InputError(f"write_zmx: {where}: circular aperture with infinite outer radius")
        line = f"  {'OBSC' if a.obscuration else 'CLAP'} {_f(a.r_min)} {_f(a.r_max)} 0"
    else:
        if a.obscuration:
            raise UnsupportedFeatureError(f"write_zmx: {where}: {a.kind} obscuration: no verified .zmx keyword")
        if math.isinf(a.half_x) or math.isinf(a.half_y):
            raise InputError(f"write_zmx: {where}: {a.kind} aperture with an infinite half width")
        line = f"  {'SQAP' if a.kind == 'rectangular' else 'ELAP'} {_f(a.half_x)} {_f(a.half_y)} 0"
    out = [line]
    if a.dx or a.dy:
        out.append(f"  OBDC {_f(a.dx)} {_f(a.dy)}")
    return out


# --------------------------------------------------------------------------------------------
# the writer
# --------------------------------------------------------------------------------------------

def _notes_lines(paragraphs: list[str]) -> list[str]:
    out = []
    for i, p in enumerate(paragraphs):
        if i:
            out.append("NOTE 4")
        if not p:
            out.append("NOTE 0 ")
        for j in range(0, len(p), _NOTE_CHUNK):
            out.append("NOTE 0 " + p[j:j + _NOTE_CHUNK])
    return out


def grid_file_names(system, stem: str = "surface") -> dict[int, str]:
    """Surface index -> the ``.DAT`` name :func:`write_zmx` gives each Grid Sag surface
    (``<stem>_S<index>.DAT``)."""
    return {i: f"{stem}_S{i}.DAT" for i, s in enumerate(system.surfaces)
            if s.coordinate_break is None and s.shape.kind == "grid_sag"}


def render(system, grid_files: dict[int, str] | None = None) -> list[str]:
    """The lines (without line ends) of the ``.zmx`` text for ``system``; ``grid_files`` names the
    ``.DAT`` file of each Grid Sag surface (default :func:`grid_file_names`)."""
    grid_files = grid_file_names(system) if grid_files is None else grid_files
    from surfvar.model import Transform

    surfs = system.surfaces
    nsurf = len(surfs)
    placements, frames = _placements(system)

    # glasses: exact dispersion data in NOTE paragraphs, catalogs on GCAT
    glasses: dict[str, object] = {}
    for i, s in enumerate(surfs):
        if s.is_dummy or (s.mirror and i > 0):
            continue
        m = s.medium
        if m.kind == "formula":
            where = f"surface {i}"
            key = _glass_name(m.name, where).upper()
            if key in glasses and glasses[key] != m:
                raise InputError(f"write_zmx: {where}: two different glasses are named {m.name!r}")
            glasses[key] = m
    catalogs: list[str] = []
    for m in glasses.values():
        if m.catalog and m.catalog.upper() not in catalogs:
            catalogs.append(m.catalog.upper())
    paragraphs = system.notes.split("\n") if system.notes else []
    for m in glasses.values():
        if any(ch.isspace() for ch in m.catalog) or any(ch.isspace() for ch in m.formula):
            raise InputError(f"write_zmx: glass {m.name!r}: catalog/formula names must be one word")
        paragraphs.append(" ".join([GLASS_NOTE, m.name, m.catalog or "-", m.formula]
                                   + [_f(c) for c in m.coefficients]))

    L = ["MODE SEQ", f"NAME {_text(system.name, 'system name')}"]
    L += _notes_lines([_text(p, "note") for p in paragraphs])
    L.append("UNIT MM X W X CM MR CPMM")
    L.append(f"RAIM 0 {2 if system.ray_aiming else 0} 1 1 0 0 0 0 0")      # field 2: the aiming mode
    ap = system.aperture
    if ap.kind == "epd":
        L.append(f"ENPD {_f(ap.value)}")
    elif ap.kind == "fnum":
        L.append(f"FNUM {_f(ap.value)} 0")
    elif ap.kind == "object_na":
        L.append(f"OBNA {_f(ap.value)} 0")
    else:
        L.append("FLOA")
    L.append("ENVD 20 1 0")
    if catalogs:
        L.append("GCAT " + " ".join(catalogs))
    nf, nw = len(system.fields), len(system.wavelengths)
    L.append(f"FTYP {0 if system.field_type == 'angle' else 1} {1 if system.object_telecentric else 0} {nf} {nw} 0 0 0")
    L.append("XFLN " + " ".join(_f(f.x) for f in system.fields))
    L.append("YFLN " + " ".join(_f(f.y) for f in system.fields))
    L.append("FWGN " + " ".join(_f(f.weight) for f in system.fields))
    for i, w in enumerate(system.wavelengths, start=1):
        L.append(f"WAVM {i} {_f(w.um)} {_f(w.weight)}")
    L.append(f"PWAV {system.primary + 1}")

    nfile = 0

    def cb_block(cb, label: str, semi=None):
        nonlocal nfile
        dx, dy, tx, ty, tz, order, disz = cb
        L.append(f"SURF {nfile}")
        if label:
            L.append(f"  COMM {_text(label, 'surface label')}")
        P = COORDBRK_PARMS
        L.extend(["  TYPE COORDBRK", "  CURV 0.0", f"  PARM {P['dx']} {_f(dx)}", f"  PARM {P['dy']} {_f(dy)}",
                  f"  PARM {P['tilt_x']} {_f(tx)}", f"  PARM {P['tilt_y']} {_f(ty)}",
                  f"  PARM {P['tilt_z']} {_f(tz)}", f"  PARM {P['order']} {int(order)}", f"  DISZ {_f(disz)}"])
        if semi is not None:
            L.append(f"  DIAM {_f(semi)} 1 0 0 1 \"\"")
        nfile += 1

    def group(role: str, T, advance: float, label: str = "", semi=None):
        cbs = markers.breaks(T, advance)
        n = len(cbs)
        for q, cb in enumerate(cbs, start=1):
            cb_block(cb, markers.comment(role, q, n, label), semi if q == 1 else None)

    def disz(v: float) -> str:
        if math.isinf(v):
            if v < 0:
                raise InputError("write_zmx: thickness -inf")
            return "INFINITY"
        return _f(v)

    for i, s in enumerate(surfs):
        where = f"surface {i}"
        last = i == nsurf - 1
        before, at, post = placements[i]
        if i == 0 and (s.decenter is not None or s.frame is not None or s.coordinate_break is not None
                       or s.return_to is not None or isinstance(s.after, Transform)):
            raise UnsupportedFeatureError(f"write_zmx: {where}: the object surface cannot be tilted, decentred or "
                                          "moved in a .zmx file")
        ret = s.return_to is not None and not last
        if s.frame is not None:
            for cb in markers.breaks(_relative(before, s.frame), 0.0):
                cb_block(cb, "")
        if s.coordinate_break is not None:
            T = s.coordinate_break
            adv = 0.0 if ret else s.thickness
            if T.dz == 0.0:
                cb_block(markers.breaks(T, adv)[0], s.label, s.semi_diameter)
            else:
                group("cb", T, adv, s.label, s.semi_diameter)
        else:
            D = s.decenter if s.frame is None else None
            if D is not None:
                group("decenter", D, 0.0)
            A = None
            role = ""
            if s.frame is None and not last:
                if isinstance(s.after, Transform):
                    A, role = s.after, "after-transform"
                elif s.after == "reverse" and D is not None:
                    A, role = D.inverse(), "after-reverse"
                elif s.after == "bend" and D is not None:
                    A, role = D.tilts_only(), "after-bend"
            # the image surface's thickness has no optical meaning (nothing follows it): 0, as
            # OpticStudio writes it and as the reader expects of a complete file
            own = 0.0 if (A is not None or ret or last) else s.thickness
            L.append(f"SURF {nfile}")
            if s.label:
                L.append(f"  COMM {_text(s.label, 'surface label')}")
            if i == system.stop:
                L.append("  STOP")
            L += _shape_lines(s.shape, where, grid_files.get(i))
            L.append(f"  DISZ {disz(own)}")
            if s.mirror and i > 0:
                L.append("  GLAS MIRROR 0 0 1.5 40 0 0 0 0 0 0")
            else:
                g = _glas_line(s.medium, where)
                if g:
                    L.append(g)
            if s.semi_diameter is not None:
                L.append(f"  DIAM {_f(s.semi_diameter)} 1 0 0 1 \"\"")
            L += _aperture_lines(s.apertures, where)
            nfile += 1
            if A is not None:
                group(role, A, 0.0 if ret else s.thickness)
        if ret:
            target = frames[s.return_to] if s.return_to != i else at
            group(f"return-{s.return_to}", _relative(post, target), s.thickness)
    return L


def write_zmx(system, path=None, grid_comments=()) -> str:
    """Write ``system`` as a sequential Zemax ``.zmx`` prescription.

    A Grid Sag surface (shape ``grid_sag`` on a plane, sphere, conic or even-asphere base) is
    written as ``TYPE GRID_SAG`` with its grid in a ``.DAT`` file beside the ``.zmx``
    (``<stem>_S<index>.DAT``, :func:`grid_file_names`; mm, with the grid's derivatives), named on
    the surface's ``FIMP`` line; the reader finds it there.

    Parameters
    ----------
    system : OpticalSystem
    path : str or Path, optional
        Where to write the file (ASCII when the text is ASCII, else UTF-16LE with a BOM), and the
        Grid Sag files beside it. Without a path only the text is made (its FIMP lines name
        ``surface_S<index>.DAT``).
    grid_comments : iterable of str
        ``!`` comment lines for the ``.DAT`` files.

    Returns
    -------
    str
        The file text (CRLF line ends).

    Raises
    ------
    UnsupportedFeatureError
        Something with no ``.zmx`` representation (e.g. two apertures on a surface, more asphere
        terms than the Zemax type holds, a decentred object surface); the message names it.
    InputError
        Unwritable text (a line break in a label, a glass name with spaces, ...).
    """
    from pathlib import Path

    names = grid_file_names(system, Path(path).stem if path is not None else "surface")
    text = "\r\n".join(render(system, names)) + "\r\n"
    if path is not None:
        from surfvar.native import atomic_write
        from surfvar.shop.gridsag import write_grid_sag

        for i, name in names.items():
            write_grid_sag(Path(path).parent / name, system.surfaces[i].shape.grid, "mm",
                           [f"surface {i} {system.surfaces[i].label}".rstrip() + f" of {system.name}",
                            *grid_comments])

        data = text.encode("ascii") if text.isascii() else b"\xff\xfe" + text.encode("utf-16-le")
        try:
            atomic_write(path, lambda fh: fh.write(data))
        except OSError as exc:
            raise InputError(f"{path}: cannot write file ({exc.strerror or exc})") from None
    return text
