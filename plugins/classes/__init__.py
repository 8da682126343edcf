"""Built-in admissible error classes of the guaranteed envelope (entry-point group
``surfvar.classes``; docs/classes.md).

Files
-----
common       what the three share: the alignment's terms, the least-squares fit of a map, words
slope_rms    ``slope-rms``: SlopeRMS over the footprint ≤ S (the paper's band; the default)
slope_max    ``slope-max``: |slope| ≤ S at every point (gradient, or difference quotient over L)
height_rms   ``height-rms``: RMS height of the terms of a frequency band ≤ σ (a PSD band)
"""
