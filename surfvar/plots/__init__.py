"""Figures a lens designer expects from surfvar, written as PNG files, one family per module.

Every figure function takes data (a system, a trace result, or a CSV table a run directory
holds) and an output path, draws one figure, writes it atomically and returns the path as a
:class:`pathlib.Path`. matplotlib is imported inside the functions, never at import, so
``import surfvar`` and ``import surfvar.plots`` stay fast and never touch a GUI backend.

Files
-----
``common``       figure factory, atomic PNG save, colour limits and maps, number format, CSV
                 readers with located errors, pupil images; the conventions every figure follows
``layout``       ``layout_yz``: YZ section with surface profiles and meridional ray fans (paper
                 Figs. 9a, 13a); ``layout_geometry``: the same geometry as numbers
``wavefront``    ``wavefront_map``: OPD over the normalized pupil for one field (Fig. 9b);
                 ``field_rms_map``: RMS wavefront over the field of view (Fig. 13b)
``maps``         ``variation_maps``: upper / lower / variation maps over the footprint (Fig. 15);
                 ``read_map_grid``: a map CSV as 2-D arrays
``sweep``        ``sweep_curve``: variation RMS versus SlopeRMS over a band sweep (Fig. 14)
``invert``       ``invert_maps``: prescribed vs recovered wavefronts, real-ray and normal
                 projection (Figs. 10-12); ``pupil_area_weights`` for tables without weights
``montecarlo``   ``pv_histograms``: worst-field PV histogram and CDF with the threshold
                 (Figs. 16-17); ``pv_compare``: band method and traditional tolerance overlaid;
                 ``montecarlo_figures``: all of a run directory's Monte Carlo figures
``footprint``    ``beam_footprints``: every field's beam outline on a surface with its clear aperture
``forward``      ``forward_pv``: PV per field of the band surfaces or worst errors (forward check) against W
``sense``        ``surface_sense_sketch``: the analyzed surface's local frame, light and material side
``zernike``      ``zernike_bars``: Noll coefficients of the upper and lower surfaces, fitted to a map
``check``        ``check_residual``: a measured map's residual and its margin to a band's envelope
                 (``surfvar check``)
``spec``         ``spec_sheet``: the specification sheet of a run (spec.html, spec.md, its figure)
``html``         ``run_report``: the report page of an analysis run (figures embedded);
                 ``html_report``: a generic page listing figures and key numbers

A new figure family goes in its own module built on ``common`` (``new_figure`` … ``save_png``)
and is re-exported here.
"""
from __future__ import annotations

# the column tuples and style constants stay importable from here, outside __all__ as before
from .check import check_residual
from .common import DIVERGING, DPI, PUPIL_PIXELS, SEQUENTIAL  # noqa: F401
from .footprint import beam_footprints, surface_clear_aperture  # noqa: F401
from .forward import forward_pv
from .html import html_report, run_report
from .invert import INVERT_COLUMNS, invert_maps, pupil_area_weights  # noqa: F401
from .layout import FIELD_COLOURS, MAX_LAYOUT_FIELDS, layout_geometry, layout_yz  # noqa: F401
from .maps import VARIATION_COLUMNS, read_map_grid, variation_maps  # noqa: F401
from .montecarlo import montecarlo_figures, pv_compare, pv_histograms
from .sense import surface_sense_sketch
from .spec import spec_sheet
from .sweep import SWEEP_COLUMNS, sweep_curve  # noqa: F401
from .wavefront import field_rms_map, wavefront_map
from .zernike import fit_zernike, zernike_bars  # noqa: F401

__all__ = [
    "layout_yz", "layout_geometry", "wavefront_map", "field_rms_map", "variation_maps", "read_map_grid",
    "sweep_curve", "invert_maps", "pupil_area_weights", "pv_histograms", "pv_compare", "montecarlo_figures",
    "html_report", "run_report", "beam_footprints", "forward_pv", "zernike_bars", "surface_sense_sketch", "check_residual", "spec_sheet",
    "DPI",
]
