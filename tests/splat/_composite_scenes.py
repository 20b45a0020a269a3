"""Test helpers for the compositor: 2D scenes, a brute-force oracle, discontinuity margins.

The oracle is deliberately naive: plain Python loops, one pixel at a time, its
own tile test and its own sort, so that it shares no code with the
implementations it checks.
"""

from __future__ import annotations

import math

import numpy as np

ALPHA_MAX, ALPHA_MIN, T_MIN, TS = 0.999, 1.0 / 255.0, 1e-4, 16


def conics_and_radii(cov: np.ndarray):
    """cov (N, 2, 2) SPD -> conics (N, 3) [a, b, c] of cov^-1 and radii ceil(3.33 sqrt(diag))."""
    inv = np.linalg.inv(cov)
    conics = np.stack([inv[:, 0, 0], inv[:, 0, 1], inv[:, 1, 1]], axis=1)
    radii = np.ceil(3.33 * np.sqrt(np.stack([cov[:, 0, 0], cov[:, 1, 1]], axis=1)))
    return conics, radii.astype(np.int32)


def random_covariances(rng, n, std_lo, std_hi):
    std = rng.uniform(std_lo, std_hi, (n, 2))
    theta = rng.uniform(0, np.pi, n)
    c, s = np.cos(theta), np.sin(theta)
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], 1)
    return R @ (std[:, :, None] ** 2 * np.eye(2)) @ np.swapaxes(R, 1, 2)


def make_scene(means2d, cov, opacities, colors, depths, width, height, background,
               dtype=np.float64):
    conics, radii = conics_and_radii(np.asarray(cov, np.float64))
    cast = lambda a: np.ascontiguousarray(a, dtype=dtype)   # noqa: E731
    return dict(means2d=cast(means2d), conics=cast(conics), opacities=cast(opacities),
                colors=cast(colors), depths=cast(depths), radii=radii, width=width,
                height=height, background=cast(background))


def random_scene(rng, n, width, height, channels=3, dtype=np.float64, std=(1.0, 6.0),
                 opacity=(0.05, 0.98), pad=8.0, depth_step=None):
    """Random Gaussians over (and past the edges of) a width x height image.

    ``depth_step`` rounds depths to a grid, which creates many equal depths.
    """
    means = np.stack([rng.uniform(-pad, width + pad, n), rng.uniform(-pad, height + pad, n)], 1)
    depths = rng.uniform(1.0, 20.0, n)
    if depth_step is not None:
        depths = np.round(depths / depth_step) * depth_step
    return make_scene(means, random_covariances(rng, n, *std), rng.uniform(*opacity, n),
                      rng.uniform(-1, 1, (n, channels)), depths, width, height,
                      rng.uniform(0, 1, channels), dtype)


def tile_box(u, v, rx, ry, tiles_x, tiles_y):
    """Half-open tile box of one Gaussian (gsplat's formula), written out scalar-wise."""
    clip = lambda x, hi: min(max(x, 0), hi)   # noqa: E731
    return (clip(math.floor(u / TS - rx / TS), tiles_x),
            clip(math.ceil(u / TS + rx / TS), tiles_x),
            clip(math.floor(v / TS - ry / TS), tiles_y),
            clip(math.ceil(v / TS + ry / TS), tiles_y))


def brute_force(scene):
    """Per-pixel Python loop (float64) -> dict of outputs, T_final, last_count and pair records.

    records: one tuple (kind, value) per evaluated Gaussian-pixel pair, used by
    :func:`margins`: ("oG", o*G) for every evaluated pair and ("next_T", T(1-alpha))
    for every pair that passed the alpha test.
    """
    m, q, o = scene["means2d"].astype(float), scene["conics"].astype(float), scene["opacities"]
    col, dep, r = scene["colors"].astype(float), scene["depths"].astype(float), scene["radii"]
    W, H, bg = scene["width"], scene["height"], scene["background"].astype(float)
    n, C = col.shape
    tiles_x, tiles_y = -(-W // TS), -(-H // TS)
    order = sorted(range(n), key=lambda i: (float(dep[i]), i))
    boxes = [tile_box(m[i, 0], m[i, 1], r[i, 0], r[i, 1], tiles_x, tiles_y) for i in range(n)]
    image = np.zeros((H, W, C))
    depth = np.zeros((H, W))
    T_final = np.ones((H, W))
    last_count = np.zeros((H, W), np.int64)
    records = []
    for y in range(H):
        for x in range(W):
            tx, ty = x // TS, y // TS
            lst = [i for i in order if r[i, 0] > 0 and r[i, 1] > 0 and float(o[i]) >= ALPHA_MIN
                   and boxes[i][0] <= tx < boxes[i][1] and boxes[i][2] <= ty < boxes[i][3]]
            T, S, D, last = 1.0, np.zeros(C), 0.0, 0
            for pos, i in enumerate(lst):
                dx, dy = x + 0.5 - m[i, 0], y + 0.5 - m[i, 1]
                sigma = 0.5 * (q[i, 0] * dx * dx + q[i, 2] * dy * dy) + q[i, 1] * dx * dy
                if sigma < 0:
                    continue
                raw = float(o[i]) * math.exp(-sigma)
                records.append(("oG", raw))
                alpha = min(ALPHA_MAX, raw)
                if alpha < ALPHA_MIN:
                    continue
                records.append(("next_T", T * (1 - alpha)))
                if T * (1 - alpha) <= T_MIN:
                    break
                S += col[i] * alpha * T
                D += dep[i] * alpha * T
                T *= 1 - alpha
                last = pos + 1
            image[y, x] = S + T * bg
            depth[y, x] = D
            T_final[y, x] = T
            last_count[y, x] = last
    return dict(image=image, depth=depth, alpha=1 - T_final, T_final=T_final,
                last_count=last_count, records=records)


def margins(scene, oracle=None):
    """Relative distances of the scene from every discontinuity of the compositor.

    clamp: min |oG/0.999 - 1|; skip: min |255 oG - 1|; stop: min |T(1-alpha)/1e-4 - 1|
    (over evaluated pairs); tile: min px distance of u +- r_x, v +- r_y to a tile
    border; depth: min gap between two depths. Also counts how often each branch
    is taken (n_clamped, n_skipped, n_stopped) so a test can insist that the
    scene exercises it.
    """
    oracle = oracle or brute_force(scene)
    og = np.array([v for k, v in oracle["records"] if k == "oG"])
    nt = np.array([v for k, v in oracle["records"] if k == "next_T"])
    m, r = scene["means2d"].astype(float), scene["radii"]
    live = (r[:, 0] > 0) & (r[:, 1] > 0)
    edges = np.concatenate([m[live, 0] - r[live, 0], m[live, 0] + r[live, 0],
                            m[live, 1] - r[live, 1], m[live, 1] + r[live, 1]])
    tile = np.abs(edges - TS * np.round(edges / TS))
    d = np.sort(scene["depths"].astype(float))
    return dict(
        clamp=float(np.min(np.abs(og / ALPHA_MAX - 1))) if og.size else np.inf,
        skip=float(np.min(np.abs(og / ALPHA_MIN - 1))) if og.size else np.inf,
        stop=float(np.min(np.abs(nt / T_MIN - 1))) if nt.size else np.inf,
        tile=float(tile.min()) if tile.size else np.inf,
        depth=float(np.diff(d).min()) if d.size > 1 else np.inf,
        n_clamped=int((og > ALPHA_MAX).sum()), n_skipped=int((og < ALPHA_MIN).sum()),
        n_stopped=int((nt <= T_MIN).sum()))


def gradcheck_scene(seed: int = 0, n: int = 12, width: int = 20, height: int = 18,
                    min_margin: float = 1e-3):
    """A small float64 scene (two tiles across and down) safe for finite differences.

    Built to take every branch: a stack of four wide, opaque Gaussians in the
    middle makes the early stop happen; a Gaussian with o = 0.9995 sitting
    0.02 px from a pixel centre is clamped there; others straddle the tile
    border (x = 16, y = 16) and the image edge, and most pairs far from a mean
    are skipped (alpha < 1/255). Rejection-sampled until every margin of
    :func:`margins` is >= ``min_margin`` (1e-4 for the clamp: the clamped
    Gaussian's o G sits 5e-4 above 0.999 by construction; 1e-2 px for the tile
    cut). A finite-difference step of 1e-5 moves o G by ~1e-5 relative, so
    these margins are 10-100x the step.
    """
    rng = np.random.default_rng(seed)
    for _ in range(500):
        k = n - 5
        means = np.concatenate([
            np.stack([rng.uniform(-3, width + 3, k), rng.uniform(-3, height + 3, k)], 1),
            rng.uniform([8, 7], [12, 11], (4, 2)),                   # the opaque stack
            [[5 + 0.5 + 0.02, 4 + 0.5]]])                            # the clamped one
        cov = np.concatenate([random_covariances(rng, k, 1.0, 4.0),
                              random_covariances(rng, 4, 4.0, 6.0),
                              random_covariances(rng, 1, 1.0, 1.5)])
        opac = np.concatenate([rng.uniform(0.2, 0.9, k), rng.uniform(0.93, 0.97, 4), [0.9995]])
        depths = rng.uniform(1.0, 20.0, n)
        scene = make_scene(means, cov, opac, rng.uniform(-1, 1, (n, 3)), depths, width, height,
                           rng.uniform(0, 1, 3))
        mg = margins(scene)
        if (min(mg["skip"], mg["stop"], mg["depth"]) >= min_margin and mg["clamp"] >= 1e-4
                and mg["tile"] >= 1e-2 and mg["n_clamped"] and mg["n_stopped"]
                and mg["n_skipped"]):
            return scene
    raise RuntimeError("gradcheck_scene: no safe scene found")
