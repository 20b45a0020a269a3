"""The world model (paper §III-C, Eq. 17-20): 4D occupancy forecasting and ego planning on
the tokenizer's codes.

Reading order:

    tokens_io.py          the token folders the tokenizer writes (rwref tokens export)
    windows.py            training windows: scene tokens + ego displacements per scene
    embedding.py          the inputs (Eq. 17): scene tokens from the frozen codebooks, the ego input
    scales.py             the multi-scale token pyramid: aggregation down, U-Net merging up
    temporal_attention.py masked temporal attention, the NumPy reference (Eq. 18);
                          its Numba kernel is fast/temporal_attention_numba.py
    temporal_mha.py       the multi-head block around it (qkv, heads, out projection)
    block.py, subworld.py one block (Eq. 18); the sub-world model w_i of one scale
    ego.py, trajectory.py the ego branch (its causal attention, d_ego); waypoints from steps
    model.py              WorldModel: forward and the hand-written backward
    losses.py             Eq. 20: token cross-entropy + lambda2 ego L2
    rollout.py            autoregressive forecasting; decoding.py decodes tokens to occupancy
    train.py, run_files.py, evaluate.py, cli.py   training, the run folder, Tables 2-3
    synthetic.py, layout.py                       a synthetic task; the feature memory layouts
"""
