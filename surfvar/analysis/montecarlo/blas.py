"""One BLAS thread inside every Monte Carlo computation: OpenBLAS rounds a product
differently for different thread counts, so results are bit for bit the same whatever the
executor only when every process uses one thread (the processes are the parallelism).
"""
from __future__ import annotations

import os

import numpy as np


_BLAS_CTL = None


def blas_controls() -> list:
    """``[(get, set), ...]``: the thread-count controls of every OpenBLAS loaded in this process.

    OpenBLAS splits a matrix-vector product differently for different thread counts, which
    changes its last bits; Dask workers start with one BLAS thread, a forked pool worker with the
    parent's count. Every Monte Carlo computation therefore runs with one BLAS thread (the
    processes are the parallelism). numpy's and scipy's wheels each bundle their own OpenBLAS
    (``scipy_openblas_set_num_threads64_`` / ``scipy_openblas_set_num_threads``); a system
    OpenBLAS exports ``openblas_set_num_threads``. All found among the loaded libraries are
    controlled; with another BLAS nothing is, and bit-for-bit equality across executors then
    rests on that BLAS (the products whose last bits matter most are done in numpy, see
    :func:`dmm`).
    """
    global _BLAS_CTL
    if _BLAS_CTL is not None:
        return _BLAS_CTL
    import ctypes
    import glob

    import scipy.linalg  # noqa: F401  (load scipy's OpenBLAS now, so that it is found too)

    paths: list[str] = []
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            paths += [ln.split()[-1] for ln in f if "openblas" in ln.lower() and "/" in ln]
    except OSError:
        pass
    for mod in (np, scipy.linalg):
        base = os.path.dirname(os.path.dirname(mod.__file__)) if mod is not np else os.path.dirname(np.__file__)
        for pat in ("../numpy.libs/*openblas*", ".dylibs/*openblas*", "../scipy.libs/*openblas*",
                    "../../scipy.libs/*openblas*"):
            paths += glob.glob(os.path.join(base, pat))
    names = [(f"{p}_get_num_threads{s}", f"{p}_set_num_threads{s}")
             for p in ("scipy_openblas", "openblas") for s in ("64_", "_64_", "")]
    found = []
    seen = set()
    for path in dict.fromkeys(os.path.realpath(p) for p in paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for gname, sname in names:
            g, st = getattr(lib, gname, None), getattr(lib, sname, None)
            if g is not None and st is not None:
                key = ctypes.cast(st, ctypes.c_void_p).value
                if key not in seen:
                    seen.add(key)
                    g.restype, g.argtypes = ctypes.c_int, []
                    st.restype, st.argtypes = None, [ctypes.c_int]
                    found.append((g, st))
                break
    _BLAS_CTL = found
    return _BLAS_CTL


#: Set to ``default`` (environment) to leave the BLAS thread count alone: only for timing what
#: pinning gains (benchmarks/montecarlo_band_time.py). Results may then differ in the last bits
#: between executors.
BLAS_ENV = "SURFVAR_MC_BLAS"


class OneBlasThread:
    """Context manager: every loaded OpenBLAS runs one thread inside it (restored on exit)."""

    def __enter__(self):
        self.saved = []
        if os.environ.get(BLAS_ENV, "").strip().lower() == "default":
            return self
        for g, st in blas_controls():
            n = int(g())
            if n != 1:
                st(1)
                self.saved.append((st, n))
        return self

    def __exit__(self, *exc):
        for st, n in self.saved:
            st(n)
        return False
