"""Numba twins of Img2Occ ops that are hot at the tiny preset's sizes.

Each file here has the same functions and signatures as its NumPy reference in
``rwref.img2occ`` (the one a reader studies) and is tied to it by a parity test in
``tests/img2occ/fast/``: ``stereo_cost_numba.py`` is the twin of ``stereo_cost.py``,
the temporal stereo matching cost, whose D-fold bilinear gather and scatter-add are
many small fancy-index operations in NumPy and one pass per (camera, depth) here.
"""
