"""The AM-VAE scene tokenizer (paper §III-B, Eq. 8-16), its ablations and the OccWorld VQ-VAE.

Reading order:

    air_mask.py          Eq. 11-13: split o into o'_Air / o'_N-Air, merge the two heads
    class_embedding.py   class embedding with height folded into channels; the tied output head
    resblock.py          GroupNorm + swish residual block
    resample.py          stride-2 conv down, nearest x2 + crop + conv up
    spatial_attention.py optional single-head attention at latent resolution
    stem3d.py            the 3D-convolution stem before the fold and after the unfold (--encoder 3d)
    encoder.py           the shared 2D ResNet encoder q_phi (Eq. 8)
    decoder.py           the shared 2D ResNet decoder p_theta (Eq. 10)
    quantizer.py         nearest code + straight-through (Eq. 9), usage stats, dead-code restart
    grouped_vq.py        G groups per latent cell, codebook + commitment terms (Eq. 15-16)
    losses.py            CE + lambda1 Lovász-softmax per head (Eq. 14, 19)
    variants.py          the four Table 6 variants, their latent layouts, one trunk or two
    tokenizer_config.py  sizes from a preset (+ the Table 4 overrides)
    model.py             SceneTokenizer: forward, the hand-written backward, inference,
                         parameter counts
    codebooks.py         usage statistics per codebook, data-dependent codebook init
    data.py, train.py, evaluate.py, tokens.py, studies.py, cli.py   training and tools
    run_files.py         the run folder: file names and the checkpoint loader
    toy.py               a hand-made scene (its bird's-eye pictures: rwref/viz/bev.py)

Derivations: docs/derivations/resblock.md (residual block, height folding, tied head,
straight-through surrogate).
"""
