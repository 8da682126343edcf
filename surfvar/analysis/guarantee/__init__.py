"""The guaranteed envelope (placeholder map; see the modules)."""
from .tilt import best_tilt, best_tilt_pv, lsq_tilt
from .space import ALIGNMENTS
