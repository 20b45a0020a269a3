"""The differentiable building blocks, each a forward/backward pair with an explicit cache.

    linear.py, conv2d.py, conv3d.py, conv_transpose2d.py, im2col.py, upsample.py, bilinear.py
    activations.py, layer_norm.py, group_norm.py, softmax.py, embedding.py, attention.py
    cross_entropy.py, lovasz.py, pearson.py, vq_losses.py, regression.py   the losses
    module.py, optim.py, training.py   parameters, AdamW, the resumable training loop
    gradcheck.py                       the one finite-difference check every op passes
    backend.py                         the NUMPY / NUMBA op sets; fast/ holds the Numba twins
                                       and the SIMD row helpers they share

Input checks, atomic files and ``.npz`` checkpoints are infrastructure, not maths:
they live in ``rwref.core``.
"""
