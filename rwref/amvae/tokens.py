"""Scene tokens for the world model: every sample's code indices, one .npz per scene.

    export_tokens(model, meta, occs, "tokens/", "run/checkpoint.npz")   # writes tokens/<scene>.npz + tokens/index.json

File layout (numeric and unicode arrays only, loads with ``allow_pickle=False``):

    indices        (T, G, h, w) int16   code index of group g at latent cell (i, j), frame t
    sample_tokens  (T,) <U..            the nuScenes sample token of each frame, time order
    codebooks      (G, K, D) float32    codebooks[g] is the codebook group g points into
                                        (a shared codebook is repeated), so the code vector
                                        of a cell is concat_g codebooks[g, indices[t, g, i, j]]
    variant        ()  <U..             "amvae", "vqvae", "airmask_only" or "separate_only"
    scene          ()  <U..             the scene name
    preset         ()  <U..             the preset the tokenizer was trained at

Group order: for the air-mask variants the first G/2 groups are the air pass
(C_Air), the rest the non-air pass (C_N-Air) (``variants.py``). ``index.json`` lists
the scenes and the shapes. The set is atomic: it is written into a hidden folder beside
``out_dir`` and renamed onto it when complete (an earlier set there is replaced then, as a
whole), so an interrupted export leaves the old set or nothing, never a mix.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile

import numpy as np

from ..data.writers import finalize_dir
from ..core.atomic import atomic_savez, atomic_write_json

from .data import OccupancySet
from .model import SceneTokenizer

__all__ = ["export_tokens", "load_tokens", "INDEX_NAME"]

INDEX_NAME = "index.json"


def export_tokens(model: SceneTokenizer, meta: dict, data: OccupancySet, out_dir,
                  checkpoint_path: str | None = None, overwrite: bool = False,
                  batch: int = 4) -> dict:
    """Write one token file per scene of ``data``; returns the index dict.

    An ``out_dir`` that already holds tokens of another checkpoint is refused unless
    ``overwrite`` (mixing two tokenizers' files would be a silent wrong answer).
    """
    out_dir = os.fspath(out_dir)
    checkpoint_path = None if checkpoint_path is None else os.path.abspath(checkpoint_path)
    index_path = os.path.join(out_dir, INDEX_NAME)
    if os.path.isfile(index_path) and not overwrite:
        with open(index_path) as f:
            old = json.load(f)
        if old.get("variant") != model.variant.name or old.get("checkpoint") != checkpoint_path:
            raise ValueError(f"{out_dir} already holds tokens of variant {old.get('variant')!r} "
                             f"from {old.get('checkpoint')!r}; pass --overwrite or another --out")
    if os.path.isdir(out_dir) and os.listdir(out_dir) and not os.path.isfile(index_path):
        raise ValueError(f"{out_dir} is a non-empty folder that holds no token set "
                         f"(no {INDEX_NAME}); refusing to replace it: pass another --out")
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ValueError(f"{out_dir} exists and is not a folder")
    final = os.path.abspath(out_dir)
    os.makedirs(os.path.dirname(final), exist_ok=True)
    out_dir = tempfile.mkdtemp(prefix="." + os.path.basename(final) + ".tmp-", dir=os.path.dirname(final))
    os.chmod(out_dir, 0o755)
    try:
        index = _write_token_set(model, meta, data, out_dir, checkpoint_path, batch)
        finalize_dir(out_dir, final)
    except BaseException:
        shutil.rmtree(out_dir, ignore_errors=True)
        raise
    return index


def _write_token_set(model, meta, data, out_dir, checkpoint_path, batch) -> dict:
    K, D, G = model.cfg.codebook_size, model.cfg.code_dim, len(model.assignment)
    if K > np.iinfo(np.int16).max:
        raise ValueError(f"codebook size K={K} does not fit the int16 token files")
    codebooks = model.group_codebooks().astype(np.float32)
    scenes = {}
    for scene, sl in data.scene_slices.items():
        indices = model.tokens_batched(data.occ[sl], batch).astype(np.int16)
        tokens = list(data.tokens[sl])
        atomic_savez(os.path.join(out_dir, f"{scene}.npz"), compressed=True,
                     indices=indices, sample_tokens=np.array(tokens, dtype=np.str_),
                     codebooks=codebooks, variant=np.array(model.variant.name),
                     scene=np.array(scene), preset=np.array(meta.get("preset", "")))
        scenes[scene] = {"file": f"{scene}.npz", "frames": int(indices.shape[0])}
    index = {"variant": model.variant.name, "preset": meta.get("preset"),
             "checkpoint": checkpoint_path, "groups": G, "codebook_size": K, "code_dim": D,
             "latent_hw": list(model.cfg.latent_hw), "group_codebooks": list(model.assignment),
             "scenes": scenes}
    atomic_write_json(os.path.join(out_dir, INDEX_NAME), index)
    return index


def load_tokens(path) -> dict:
    """Read one scene's token file into a dict of arrays (strings as Python str)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"token file {path}: no such file")
    with np.load(path, allow_pickle=False) as f:
        missing = {"indices", "sample_tokens", "codebooks", "variant"} - set(f.files)
        if missing:
            raise ValueError(f"token file {path}: missing arrays {sorted(missing)}")
        out = {k: f[k] for k in f.files}
    for k in ("variant", "scene", "preset"):
        if k in out:
            out[k] = str(out[k])
    T, G = out["indices"].shape[:2]
    if out["codebooks"].shape[0] != G or out["sample_tokens"].shape != (T,):
        raise ValueError(f"token file {path}: indices {out['indices'].shape}, codebooks "
                         f"{out['codebooks'].shape} and sample_tokens {out['sample_tokens'].shape} "
                         "disagree")
    return out
