"""Img2Occ diagnostics: studies of where the 3D score comes from, and the renderer the
paper's efficiency claim is measured against. Nothing here is read by training or by the
label rule; the 3D ground truth is used only to score.

    carve.py          back-projecting 2D depths and classes into the grid ("carving"); the
                      source study: Img2Occ's 3D error split into depth and classes
                      (``rwref eval occ-sources``; docs/results.md, Table 1)
    label_ceiling.py  what perfectly carved 2D labels of 1 or 2k+1 frames would score, on the
                      run's grid and at 0.4 m (``rwref eval label-ceiling``)
    raymarch.py       a NeRF-style ray marcher over the same voxels, the baseline of Table 5
                      (``rwref bench img2occ``)
    learning_curve.py label-rule mIoU of one training run stopped at several step counts
                      (``rwref eval learning-curve``; docs/results.md, Table 1)

The occupancy threshold chosen from 2D labels (``calibrate.py``) is part of training and
label generation, so it stays in ``rwref.img2occ``.
"""
