"""From the tolerance maps to the part on the bench (issue 23): shop formats, measured maps, and
``surfvar check``.

Files:

- ``grid``      ``SurfaceMap``: a sag map on a regular grid in a surface's local frame (mm)
- ``zygo``      Zygo MetroPro ``.dat`` (through SurfaceTopography) and Mx ``.datx`` (h5py) readers
- ``csvmap``    measured maps in CSV (points with a header, or a matrix)
- ``measured``  ``read_measured`` (any supported format) and ``Placement`` in the local frame
- ``check``     ``check``: a measured map against a run's envelope, real rays and class;
                ``class_value``
- ``spec``      the specification sheet's content (``spec_content``)
"""
