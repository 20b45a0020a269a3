"""Img2Occ (paper §III-A, Eq. 1-7): six camera images -> 3D semantic occupancy, trained with
2D labels only through Gaussian splatting, and 3D label generation.

    geometry.py   voxel centres, projections, frusta, network input
    blocks.py     conv -> GroupNorm -> SiLU, the building block of the 2D and 3D networks
    encoder.py    the image CNN (context features + depth logits at stride 4)
    lifting.py    2D -> 3D: depth-weighted bilinear lifting, averaged over cameras
    voxel_head.py 3D convolutions -> density, semantics, per-anchor scales
    anchors.py    anchors -> per-camera Gaussians (opacity, class probabilities, scale)
    model.py      the whole forward/backward, rendering through rwref.splat
    losses.py     Eq. 6-7: the semantic NLL on the rendered probabilities, 1 - Pearson depth
    auxiliary_losses.py rwref's auxiliary terms on the same 2D labels (L_dn, L_md, L_term,
                  L_fs; the 2D semantic term L_s2d)
    multiframe.py Eq. 6-7 on the neighbouring keyframes' cameras (multi-frame 2D labels)
    objective.py  the training loss: Eq. 7 and the auxiliary terms as a list of named,
                  weighted terms, forward and backward
    stereo_cost.py the temporal stereo matching cost (BEVStereo4D's idea; its Numba twin is
                  fast/stereo_cost_numba.py)
    stereo_head.py the opt-in stereo depth head: l_mono + a zero-initialised 1x1 conv of that
                  cost against the previous keyframe's features (ModelSpec.stereo, --stereo)
    inputs.py     sample -> inputs and 2D targets (with checks)
    previous_frame.py the previous keyframe of a stereo model's inputs, and its pose
    pretrain.py   the 2D warm-up of the image encoder before the end-to-end training
    train.py      training with validation and exact resume (rwref.nn.training.TrainLoop);
                  the default objective and multi-frame K (the preset's) are chosen there
    run_files.py  the run folder: file names, the checkpoint loader, the calibration readers
    calibrate.py  the occupancy threshold from 2D labels
    surface_layers.py where a thin flat class lies inside a coarse voxel, from 2D labels
    predict.py    occupancy from a checkpoint;  labels.py  Occ3D labels.npz writer
    evaluate.py   Occ3D-style mIoU (Table 1)
    toy.py        a tiny scene for gradchecks, reference outputs and demos
    cli.py        rwref train img2occ / labels generate / eval occ
    studies/      diagnostics: carving (carve.py), the label ceiling (label_ceiling.py),
                  the learning curve (learning_curve.py), the NeRF-style ray marcher of
                  Table 5 (raymarch.py)
"""
