"""Shop formats: sag maps on grids, the files OpticStudio, CODE V and a shop's metrology read, and
the run directory's maps and worst errors on such grids; measured maps and ``surfvar check``.

Files:

- ``grid``      :class:`~surfvar.shop.grid.SurfaceMap` (a sag map on a regular grid in a surface's
                local frame) and its bicubic Hermite interpolant, as OpticStudio's Grid Sag
- ``gridsag``   Zemax Grid Sag ``.DAT``: ``read_grid_sag``, ``write_grid_sag``
- ``codev_int`` CODE V INT interferogram/deformation grids: ``read_int``, ``write_int``
- ``csvgrid``   the CSV grid ``surfvar export`` writes (a header of ``#`` lines, then x_mm, y_mm, z_um)
- ``run_maps``  a run directory's maps and worst admissible errors as SurfaceMaps (``band_maps``):
                the one module that reads band dictionaries for export (analysis layer)
- ``zygo``      measured maps from Zygo interferometers: MetroPro ``.dat`` (through
                SurfaceTopography) and Mx ``.datx`` (h5py); the optional extra ``surfvar[shop]``
- ``csvmap``    measured maps in CSV (points with a header, or a matrix)
- ``measured``  ``read_measured`` (any of the formats above) and ``Placement`` in the local frame
- ``check``     ``check``: a measured map against a run's envelope, real rays and class;
                ``class_value`` (analysis layer)

The readers and writers are model-layer I/O (no tracing); the formats are described in
docs/formats-shop.md and docs/checking.md. Nothing is imported here, so that ``surfvar.shapes``
can use ``surfvar.shop.grid`` without loading the rest.
"""
