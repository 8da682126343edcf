"""surfvar: freeform-optics surface tolerancing by real-ray nested iteration.

The Python API mirrors the command line::

    import surfvar
    system = surfvar.load("two-mirror")          # a file path or a bundled sample name
    result = surfvar.trace(system, fields="half:7x9", pupil="polar:24x12")
    print(result.efl, [f.rms for f in result.results])
    run = surfvar.analyze(system, "M2", 0.6, ["0:0.5", "1:1.5"], run_dir="runs/tm",
                          fields="grid:3x3", pupil="polar:24x8", terms=28)
    print([(b["stats"]["variation_rms_um"], b["stats"]["trusted"]) for b in run.bands])
    mc = surfvar.montecarlo("runs/tm", trials=200)
    print([b["yield_trials"] for b in mc.summary["bands"]])

Heavy modules (analysis, plotting) are imported on first use so ``import surfvar`` stays fast.
The layers and the data path from a file to a report: docs/architecture.md.

Files (bottom layer first)
--------------------------
model        ``errors`` (what a user can fix), ``version``, ``model`` (the frozen optical
             system), ``shapes`` (sags and gradients), ``zernike``, ``linalg``, ``footprint``,
             ``dispersion`` and ``glass`` (+ ``glass_data``: media and catalogs), ``native``
             (the native YAML format, atomic writes), ``importing`` (the importer front door),
             ``registry`` (plugins by entry point), ``samples`` (bundled systems by name)
api          ``api``: the protocol plugins are written against (bases, solvers, error surfaces)
tracer       ``tracer`` (real-ray tracing, the per-surface step), ``sampling`` (field and
             pupil grids)
wavefront    ``wavefront``: exit pupil, reference sphere, OPD, PV/RMS, Zernike fit, EFL
analysis     ``analysis/`` (bands, tolerance, inversion, Monte Carlo, the run directory),
             ``compare`` and ``zemax_conventions`` (OpticStudio exports re-traced),
             ``raycompare`` (ray dumps re-traced)
report       ``plots/``: figures by family and the HTML report
facade       this module: ``load``, ``trace``, ``analyze``, ``invert``, ``montecarlo``
cli          ``cli/``: the ``surfvar`` command, one file per command

Importers (``surfvar.importers``) and plugins (``surfvar.plugins``) ship with the package but
are found through entry points, like a third party's.
"""
from __future__ import annotations

from .errors import SurfvarError
from .version import __version__


def load(ref, **options):
    """Load a prescription from a path (any importable format) or a bundled sample name."""
    from .importing import load_system
    from .samples import resolve

    return load_system(resolve(ref), **options)


def trace(system, fields=None, pupil=None, wavelength=None):
    """Trace ``system`` over a field and pupil grid; see :func:`surfvar.wavefront.trace`."""
    from .wavefront import trace as _trace

    if not hasattr(system, "surfaces"):
        system = load(system)
    return _trace(system, fields=fields, pupil=pupil, wavelength=wavelength)


def analyze(system, surface, threshold, bands, **options):
    """Upper/lower surface-variation maps per band; see :func:`surfvar.analysis.tolerance.analyze`.

    ``system``: a path or sample name (recorded as the run's source), or an OpticalSystem; with
    a ``run_dir`` and no ``source`` the object is saved there as ``system.yaml`` and recorded as
    the source, so :func:`montecarlo` and ``surfvar report`` can reload it.
    """
    from .analysis.tolerance import analyze as _analyze

    if not hasattr(system, "surfaces"):
        options.setdefault("source", str(system))
        system = load(system)
    elif options.get("run_dir") is not None and not options.get("source"):
        from .analysis.rundir import RunDir
        from .native import save

        rd = RunDir(options["run_dir"])
        save(system, rd.system)
        options["source"] = rd.relative(rd.system)
    return _analyze(system, surface, threshold, bands, **options)


def invert(system, surface, **options):
    """Prescribed-wavefront inversion (paper §3); see :func:`surfvar.analysis.invert.invert`."""
    from .analysis.invert import invert as _invert

    if not hasattr(system, "surfaces"):
        system = load(system)
    return _invert(system, surface, **options)


def montecarlo(run_dir, figures: bool = True, **options):
    """Monte Carlo check of a run directory's bands; see :func:`surfvar.analysis.montecarlo.montecarlo`.

    ``figures``: then write the PV histograms (and each band against the traditional tolerance)
    into RUN_DIR/figures/ (:func:`surfvar.plots.montecarlo_figures`) and list them in
    montecarlo.yaml.
    """
    from .analysis.montecarlo import montecarlo as _montecarlo, record_figures

    result = _montecarlo(run_dir, **options)
    if figures and result.summary.get("kind") == "monte-carlo":      # (sampler "worst" draws no histograms)
        from .plots import montecarlo_figures

        record_figures(result, [path for _, path in montecarlo_figures(run_dir, result.summary)])
    return result


__all__ = ["SurfvarError", "load", "trace", "analyze", "invert", "montecarlo", "__version__"]
