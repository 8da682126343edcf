"""Facts of the ``.zmx`` format that the reader and the writer both use.

Lens units, the surface-type names surfvar maps its shapes to, which ``PARM`` / ``XDAT`` slot of
each type holds what, the coefficient limits, and the tag of the glass notes the writer adds. Both
directions import this module and neither imports the other, so a slot layout is written down
once. The format facts themselves are described in docs/formats-zemax.md.
"""
from __future__ import annotations

from surfvar.shop.gridsag import GRID_SAG_BASE_KINDS

#: Lens-unit codes (first token of ``UNIT``) -> mm per unit.
LENGTH_UNITS = {"MM": 1.0, "CM": 10.0, "IN": 25.4, "INCH": 25.4, "INCHES": 25.4,
                "METER": 1000.0, "METERS": 1000.0, "M": 1000.0}

# Zemax limits of the coefficient slots (used by the writer and to validate term counts).
EVENASPH_TERMS = 8
ODDASPHE_TERMS = 8
TOROIDAL_TERMS = 7
XPOLYNOM_TERMS = 230
ZERNIKE_TERMS = {"standard": 231, "fringe": 37}
ZERNIKE_ASPHERE_TERMS = 8

#: Start of the dispersion-data ``NOTE`` paragraphs the writer adds (one per formula glass).
GLASS_NOTE = "surfvar-glass"

# --------------------------------------------------------------------------------------------
# surface types
# --------------------------------------------------------------------------------------------

#: surfvar shape kind -> Zemax TYPE (plane / sphere / conic are STANDARD)
SHAPE_TYPE = {"even_asphere": "EVENASPH", "odd_asphere": "ODDASPHE", "toroidal": "TOROIDAL",
              "xy_polynomial": "XPOLYNOM"}
#: Zernike ordering -> Zemax TYPE of the Zernike sag surface
ZERNIKE_TYPE = {"standard": "SZERNSAG", "fringe": "FZERNSAG"}
#: the Grid Sag surface: an even asphere (CURV, CONI, PARM 1..8) plus the grid of the .DAT file
#: named on the surface's FIMP line (docs/formats-shop.md)
GRIDSAG_TYPE = "GRID_SAG"
#: shape kinds a GRID_SAG surface's base can be (OpticStudio's Grid Sag base is an even asphere)
GRIDSAG_BASE_KINDS = GRID_SAG_BASE_KINDS

#: surface types refused, with what they are (the reader also keeps these words inside a block)
REFUSED_TYPES = {
    "PARAXIXY": "ideal thin lens with separate x and y focal lengths",
    "DGRATING": "diffraction grating (PARM 1 lines/µm, PARM 2 order); diffractive surfaces are not traced",
    "ELGRATE": "elliptical grating", "ELGRAT2": "elliptical grating", "TORGRAT": "toroidal grating",
    "VARGRATE": "variable line-space grating", "HOLOGRM1": "hologram", "HOLOGRM2": "hologram",
    "BINARY_1": "binary optic (diffractive phase)", "BINARY_2": "binary optic (diffractive phase)",
    "BINARY_3": "binary optic (diffractive phase)", "BINARY_4": "binary optic (diffractive phase)",
    "SZERNPHA": "Zernike standard phase (diffractive)", "FZERNPHA": "Zernike fringe phase (diffractive)",
    "GRIDPHAS": "grid phase", "QED_TYPE": "Q-type asphere",
    "BICONICX": "biconic Zernike", "BICONIC": "biconic", "XOSPHERE": "extended odd asphere",
    "XASPHERE": "extended asphere", "POLYNOMI": "polynomial surface", "IRREGULA": "irregular surface",
    "USERSURF": "user-defined (DLL) surface", "NONSEQCO": "non-sequential component",
    "CYLFRESN": "cylindrical Fresnel", "FRESNELS": "Fresnel", "EVENFRES": "even Fresnel",
    "ALTERNAT": "alternate even surface", "ALTERNAO": "alternate odd surface",
    "CHEBYSH": "Chebyshev polynomial", "PERIODIC": "periodic surface", "SUPERCON": "superconic",
    "ZPLSURF": "ZPL macro surface", "TILTDISP": "tilted surface (displacement form)",
    "FRESNELX": "Fresnel", "GRADIENT": "gradient-index surface", "GRADIEN1": "gradient-index surface",
    "GRADIEN2": "gradient-index surface", "GRADIEN3": "gradient-index surface",
    "GRADIEN4": "gradient-index surface", "GRADIEN5": "gradient-index surface",
    "GRADIEN6": "gradient-index surface", "GRADIEN7": "gradient-index surface",
    "GRADIEN9": "gradient-index surface", "OPTFABR": "optically fabricated hologram",
}

# --------------------------------------------------------------------------------------------
# PARM (0-based) and XDAT (1-based) slots
# --------------------------------------------------------------------------------------------

#: PARM of the first radial coefficient (EVENASPH / Zernike r^2, r^4, ...; ODDASPHE r, r^2, ...;
#: TOROIDAL y^2, y^4, ...)
RADIAL_PARM = {"EVENASPH": 1, "ODDASPHE": 1, "TOROIDAL": 2, "SZERNSAG": 1, "FZERNSAG": 1, "GRID_SAG": 1}
#: extrapolate flag of TOROIDAL and the Zernike sag surfaces
EXTRAPOLATE_PARM = 0
#: TOROIDAL radius of rotation (lens units, 0 = infinite)
ROTATION_RADIUS_PARM = 1
#: Zernike decenter x, y (lens units)
ZERNIKE_DECENTER_PARMS = (9, 10)
#: COORDBRK: decenter x, y (lens units), tilts about x, y, z (degrees), order flag
COORDBRK_PARMS = {"dx": 1, "dy": 2, "tilt_x": 3, "tilt_y": 4, "tilt_z": 5, "order": 6}
#: TILTSURF: tangents of the plane's slope along x and y
TILTSURF_PARMS = (1, 2)
#: PARAXIAL (ideal thin lens): focal length (lens units), OPD mode
PARAXIAL_PARMS = {"focal_length": 1, "opd_mode": 2}

#: XDAT holding the number of terms of XPOLYNOM / Zernike surfaces
XDAT_TERMS = 1
#: XDAT holding their normalization radius (lens units)
XDAT_NORM_RADIUS = 2
#: XDAT of term 1 (term t is in XDAT t + XDAT_FIRST_TERM - 1)
XDAT_FIRST_TERM = 3
