"""What a run directory says, worded once for the command line and the report page: the names of
the envelope's numbers, the sense of a sag change as material, the conditions a guaranteed band
holds under, bands that share one map, and rates that never come without their count and
interval.

Names (``summary.yaml`` keeps the old keys for scripts, and adds the new ones beside them):

=========================  ==========================  ============================================
shown as                   key (new)                   key (kept)
=========================  ==========================  ============================================
mean width                 ``width_mean_um``           ``variation_mean_um``
width RMS                  ``width_rms_um``            ``variation_rms_um``
width range (max − min)    ``width_range_um``          ``variation_pv_um``
loosest / tightest         ``width_max_um`` / ``_min`` ``loosest_um`` / ``tightest_um``
=========================  ==========================  ============================================

The *width* is upper − lower at a point of the footprint: the room a fabricated surface has
there. Its RMS and PV are statistics of that room over the footprint, not a surface-error
allowance (an optician would read "variation RMS 0.27 µm" as one).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["WIDTH_KEYS", "width_keys", "surface_sense", "sense_sentence", "identical_map_groups",
           "map_group_sentences", "rate", "rate_text", "REFERENCE_TEXT", "reference_text", "conditions",
           "band_label", "field_text"]

#: new key -> the key it repeats (kept for scripts written against earlier versions)
WIDTH_KEYS = {"width_mean_um": "variation_mean_um", "width_rms_um": "variation_rms_um",
              "width_range_um": "variation_pv_um", "width_max_um": "loosest_um", "width_min_um": "tightest_um"}

#: how each PV reference reads in a sentence
REFERENCE_TEXT = {
    "fixed": "fixed reference (the nominal system's reference spheres, held fixed; for the nominal itself: to chief)",
    "best-tilt": "best-tilt reference (the nominal reference spheres with each field's tilt free, the least PV "
                 "over the tilt)",
    "centroid": "centroid reference (each trial's chief-ray sphere less the least-squares piston and tilt)",
    "chief": "chief reference (a sphere centred on each trial's chief-ray image point)",
}


def reference_text(ref, short: bool = False) -> str:
    """``best-tilt`` → the sentence of :data:`REFERENCE_TEXT` (``short``: just "best-tilt reference")."""
    r = str(ref or "fixed")
    if short:
        return f"{r} reference"
    return REFERENCE_TEXT.get(r, f"{r} reference")


def width_keys(stats: dict) -> dict:
    """``stats`` with the width keys of :data:`WIDTH_KEYS` added (their values copied)."""
    out = dict(stats)
    for new, old in WIDTH_KEYS.items():
        if old in stats and new not in stats:
            out[new] = stats[old]
    return out


def band_label(b: dict) -> str:
    unit = "µrad" if b.get("kind", "slope") == "slope" else "cycles/D"
    return f"{float(b['lo']):g}–{float(b['hi']):g} {unit}"


def field_text(xy, kind: str = "angle") -> str:
    if xy is None or len(xy) != 2:
        return "–"
    u = "°" if kind == "angle" else " mm"
    return f"({float(xy[0]):.4g}{u}, {float(xy[1]):.4g}{u})"


# ---------------------------------------------------------------------------------------------
# the sign as material
# ---------------------------------------------------------------------------------------------

def _medium_before(system, k: int):
    """The medium light travels in when it arrives at surface ``k`` (a mirror keeps the incident
    medium; a coordinate break is no interface)."""
    j = k - 1
    while j > 0 and (system.surfaces[j].mirror or system.surfaces[j].is_dummy):
        j -= 1
    return system.surfaces[j].medium if j >= 0 else None


def _medium_name(medium, index: float) -> str:
    if medium is None or getattr(medium, "kind", "air") == "air" or abs(index - 1.0) < 1e-12:
        return "air"
    return medium.name or f"n = {index:.5g}"


def surface_sense(setup) -> dict:
    """Where a positive sag change (along the surface's local +z) puts more or less material.

    From the analyzed surface's local frame and the direction the light arrives in (the nominal
    rays in front of it, turned into the surface's frame): light travelling along +z arrives from
    the −z side. A mirror's substrate lies behind its face, on the side away from the light: a
    +z sag change moves the face into the substrate (less material) when the light arrives from
    −z, out of it (more material) when it arrives from +z. At a refracting surface the medium after
    it lies on the side the light travels to: a +z change turns a layer of the medium on the +z
    side into the medium on the −z side. "Material" there is the glass (the side that is not air),
    both names when neither is.

    Returns a dict for summary.yaml: ``light_travels`` (``+z`` or ``-z``), ``incident_z_cosine``
    (mean of the incident direction's local z component over the rays, and its ``_range``),
    ``mirror``, ``medium_plus_z`` / ``medium_minus_z`` (names), ``positive_sag`` and
    ``negative_sag`` (what they mean as material), ``upper`` / ``lower`` (the same for the maps)
    and ``sentence``.
    """
    system, k = setup.system, setup.k
    fr_in, fr_k = system.frames[k - 1], system.frames[k]
    d = fr_k.vectors_to_local(fr_in.vectors_to_global(setup.before.directions()))
    dz = np.asarray(d, float)[:, 2]
    mean = float(np.mean(dz))
    forward = mean > 0                   # light travels toward +z: it comes from the -z side
    surf = system.surfaces[k]
    idx = setup.indices
    n_before, n_after = float(idx[k - 1]), float(idx[k])
    if surf.mirror:
        before = _medium_name(_medium_before(system, k), n_before)
        substrate = "substrate"
        plus, minus = (substrate, before) if forward else (before, substrate)
        pos = "less material (the face moves into the substrate)" if forward else \
            "more material (the face moves out of the substrate, toward the light)"
        neg = "more material (the face moves out of the substrate, toward the light)" if forward else \
            "less material (the face moves into the substrate)"
        upper, lower = ("material removed", "material added") if forward else ("material added", "material removed")
    else:
        before = _medium_name(_medium_before(system, k), n_before)
        after = _medium_name(surf.medium, n_after)
        plus, minus = (after, before) if forward else (before, after)
        # a +z change turns a layer of the +z medium into the -z medium
        if plus == "air":
            pos, neg = f"more {minus} (material added)", f"less {minus} (material removed)"
            upper, lower = "material added", "material removed"
        elif minus == "air":
            pos, neg = f"less {plus} (material removed)", f"more {plus} (material added)"
            upper, lower = "material removed", "material added"
        else:
            pos, neg = f"more {minus}, less {plus}", f"more {plus}, less {minus}"
            upper, lower = f"more {minus}, less {plus}", f"more {plus}, less {minus}"
    out = {
        "light_travels": "+z" if forward else "-z",
        "light_arrives_from": "-z side" if forward else "+z side",
        "incident_z_cosine": mean,
        "incident_z_cosine_range": [float(dz.min()), float(dz.max())],
        "mirror": bool(surf.mirror),
        "medium_plus_z": plus, "medium_minus_z": minus,
        "positive_sag": pos, "negative_sag": neg,
        "upper": upper, "lower": lower,
    }
    out["sentence"] = sense_sentence(out)
    return out


def sense_sentence(s: dict | None) -> str:
    """One sentence for a map's caption: what + and − sag mean as material on this surface."""
    if not s:
        return "sag change along the surface's local +z (the sense as material was not recorded)"
    kind = "mirror" if s.get("mirror") else "refracting surface"
    return (f"sag along local +z; light arrives from the {s['light_arrives_from']} ({kind}): "
            f"+ = {s['positive_sag']}, − = {s['negative_sag']}")


# ---------------------------------------------------------------------------------------------
# bands that share one map
# ---------------------------------------------------------------------------------------------

def _coefficients(bd: dict):
    es = bd.get("error_surface") or {}
    try:
        return (np.asarray(es["upper"]["coefficients"], float), np.asarray(es["lower"]["coefficients"], float))
    except (KeyError, TypeError):
        return None


def identical_map_groups(bands: list, rtol: float = 1e-12) -> list[list[int]]:
    """Groups (indices into ``bands``, two or more each) of bands whose upper and lower maps are
    the same surfaces: equal coefficients of one basis, to ``rtol`` of their largest magnitude.
    Bands without a map (unbounded, no envelope) are in no group."""
    keyed = []
    for i, bd in enumerate(bands):
        st = bd.get("stats") or {}
        c = _coefficients(bd)
        if c is None or st.get("unbounded") or st.get("envelope_exists") is False:
            continue
        keyed.append((i, c))
    groups: list[list[int]] = []
    used: set = set()
    for a, (i, ci) in enumerate(keyed):
        if i in used:
            continue
        g = [i]
        scale = max(float(np.max(np.abs(ci[0]))), float(np.max(np.abs(ci[1]))), 1e-300)
        for j, cj in keyed[a + 1:]:
            if j in used or cj[0].shape != ci[0].shape:
                continue
            if max(float(np.max(np.abs(cj[0] - ci[0]))), float(np.max(np.abs(cj[1] - ci[1])))) <= rtol * scale:
                g.append(j)
        if len(g) > 1:
            used.update(g)
            groups.append(g)
    return groups


def map_group_sentences(bands: list) -> list[str]:
    """"one map holds for every band from 1–1.5 µrad up (1–1.5, 6–8 µrad)" per group of
    :func:`identical_map_groups` (or "bands … share one map" when the group is not every
    bounded band from its lowest up)."""
    out = []
    bounded = [i for i, bd in enumerate(bands) if _coefficients(bd) is not None
               and not (bd.get("stats") or {}).get("unbounded")
               and (bd.get("stats") or {}).get("envelope_exists") is not False]
    order = sorted(bounded, key=lambda i: (float(bands[i]["band"]["lo"]), float(bands[i]["band"]["hi"])))
    for g in identical_map_groups(bands):
        gs = sorted(g, key=order.index)
        labels = ", ".join(band_label(bands[i]["band"]) for i in gs)
        tail = order[order.index(gs[0]):]
        if gs == tail and len(tail) == len(gs):
            out.append(f"one map holds for every band from {band_label(bands[gs[0]]['band'])} up ({labels}): "
                       "their envelopes are the same surfaces (coefficients equal to 1e-12)")
        else:
            out.append(f"bands {labels} share one map: their envelopes are the same surfaces (coefficients equal "
                       "to 1e-12)")
    return out


# ---------------------------------------------------------------------------------------------
# rates
# ---------------------------------------------------------------------------------------------

def rate(k, n, interval=None) -> dict:
    """A share with its count and interval: ``{"k", "n", "share", "interval"}`` (the Wilson
    interval at 95 % when ``interval`` is not given; None share for n = 0)."""
    from .montecarlo.stats import wilson_interval

    k, n = int(k), int(n)
    if n <= 0:
        return {"k": k, "n": n, "share": None, "interval": None}
    iv = list(interval) if interval is not None else list(wilson_interval(k, n))
    return {"k": k, "n": n, "share": k / n, "interval": iv}


def rate_text(k, n, interval=None, digits: int = 1, of: str = "") -> str:
    """"98.5 % (197 of 200; 95 % CI 96.1–99.6 %)"; "– (0 of 0)" when nothing was counted."""
    r = rate(k, n, interval)
    of = f" {of}" if of else ""
    if r["share"] is None:
        return f"– (0 of 0{of})"
    lo, hi = r["interval"]
    return (f"{100 * r['share']:.{digits}f} % ({r['k']} of {r['n']}{of}; 95 % CI "
            f"{100 * lo:.{digits}f}–{100 * hi:.{digits}f} %)")


# ---------------------------------------------------------------------------------------------
# the conditions of a guaranteed band
# ---------------------------------------------------------------------------------------------

def _num(v, spec: str = ".4g") -> str:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return "–" if v is None else str(v)
    return format(f, spec) if math.isfinite(f) else ("∞" if f > 0 else "–")


def _generic(v) -> str:
    if isinstance(v, dict):
        return "; ".join(f"{k}: {_generic(x)}" for k, x in v.items())
    if isinstance(v, (list, tuple)):
        if len(v) > 8:
            return f"[{len(v)} values]"
        return ", ".join(_generic(x) for x in v)
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return _num(v)
    return "–" if v is None else str(v)


def conditions(summary: dict, bd: dict) -> list[tuple[str, str]]:
    """(condition, statement) rows: what a band's result was established under, read from its
    band dict (``error_class``, ``stats``) and the run's inputs and footprint. A ``conditions``
    dict in the band's stats (a later version's own list) is rendered row by row, key and value
    as they are, after these."""
    inp = summary.get("inputs") or {}
    fp = summary.get("footprint") or {}
    st = bd.get("stats") or {}
    cls = bd.get("error_class") or {}
    rows: list[tuple[str, str]] = []
    W = inp.get("threshold_waves")
    ref = st.get("reference") or ("fixed" if st.get("envelope") != "guaranteed" else None)
    if st.get("envelope") == "guaranteed":
        rows.append(("claim", f"every error of the class below that lies between the lower and upper maps at every "
                              f"footprint point keeps every field's PV ≤ W = {_num(W)} λ on the {reference_text(ref)}"))
        margin = st.get("margin_waves")
        wp = st.get("threshold_prime_waves")
        rows.append(("order", "first order in the sag change (Fermat: each ray's path changes by δz·g at its hit), "
                              f"certified against W′ = {_num(wp)} λ, a margin of {_num(margin)} λ below W reserved for "
                              "what first order leaves out; then the worst error found is traced with real rays "
                              f"({_num(st.get('worst_pv_waves'))} λ; first order {_num(st.get('worst_pv_first_order_waves'))} λ)"))
    else:
        rows.append(("claim", "none: the paper's least-squares upper and lower surfaces (Eqs. 3–5); a surface between "
                              f"them can reach {_num(st.get('envelope_worst_pv_waves'))} λ PV (first order, fixed "
                              f"reference) against W = {_num(W)} λ"))
    basis = inp.get("basis")
    circle = (f"centre ({_num(fp.get('cx'), '.4g')}, {_num(fp.get('cy'), '.4g')}) mm, radius {_num(fp.get('radius'), '.5g')} mm"
              if fp else "–")
    rows.append(("basis", f"{basis}, {inp.get('terms')} terms, normalized on the circle {circle} (the smallest circle "
                          "enclosing the nominal ray hits on the surface)"
                          + (", orthonormalized over those hits" if inp.get("orthonormalize", True) else "")))
    kind = cls.get("band_kind") or (bd.get("band") or {}).get("kind", "slope")
    lo, hi = (bd.get("band") or {}).get("lo"), (bd.get("band") or {}).get("hi")
    if cls:
        n_terms = len(cls.get("terms") or [])
        if cls.get("cap") == "slope":
            cap = cls.get("cap_value")
            defin = (f"the combinations of {n_terms} basis terms (alignment terms left out) whose SlopeRMS — the RMS "
                     f"of the error's slope over the F × R ray hits, Eq. 8 — is at most "
                     f"{_num(cap * 1e6 if cap is not None else None)} µrad (the band {_num(lo)}–{_num(hi)} µrad: its upper "
                     "edge caps the class; a gentler error is admissible too)")
        else:
            defin = (f"every combination of the {n_terms} basis terms whose frequency lies in {_num(lo)}–{_num(hi)} "
                     "cycles per footprint diameter (no slope cap)")
        rows.append(("class", defin))
    elif kind == "slope":
        rows.append(("band", f"upper and lower surfaces with SlopeRMS (Eq. 8) in {_num(lo)}–{_num(hi)} µrad"))
    else:
        rows.append(("band", f"basis terms of frequency {_num(lo)}–{_num(hi)} cycles per footprint diameter"))
    al = st.get("alignment") or cls.get("alignment") or inp.get("alignment") or "none"
    al_text = {"piston-tilt": "piston and tilt are what the assembly sets: they are left out of the class, the measured "
                              "surface is compared with the maps after removing its least-squares piston and tilt, and "
                              "each field's PV is taken with its wavefront tilt free",
               "piston": "piston is what the assembly sets: left out of the class and removed from the measured surface; "
                         "PV to the fixed reference spheres",
               "none": "nothing removed: the error including its piston and tilt, PV to the fixed reference spheres"}
    rows.append(("alignment", f"{al}: {al_text.get(al, al)}"))
    nf, nr = inp.get("n_fields"), inp.get("rays_per_field")
    rows.append(("ray set", f"{nf} field{'s' if nf != 1 else ''} ({inp.get('fields')}) × {nr} rays per field "
                            f"({inp.get('pupil')}) at λ = {_num(inp.get('wavelength_um'))} µm; the envelope holds at these "
                            "rays' hits and on the map grid (the Monte Carlo checks it on a denser, independent set)"))
    extra = st.get("conditions")
    if isinstance(extra, dict):
        for k, v in extra.items():
            rows.append((str(k), _generic(v)))
    elif extra is not None:
        rows.append(("conditions", _generic(extra)))
    return rows
