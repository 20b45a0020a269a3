"""The 3DGS PLY export: exact layout, round trip, raw values against a real model, the CLI."""

import json
import os

import numpy as np
import pytest

from rwref.config import get_preset
from rwref.data.classes import OCC3D_PALETTE
from rwref.cli import main
from rwref.export.gaussians_command import export_gaussians, load_sample_inputs
from rwref.export.gaussians_ply import (C0, PLY_PROPERTIES, log_to_scale, logit_to_opacity,
                                        opacity_to_logit, read_gaussians_ply, rgb_to_sh_dc,
                                        scale_to_log, sh_dc_to_rgb, write_gaussians_ply)
from rwref.img2occ.model import Img2Occ, ModelSpec
from rwref.img2occ.run_files import MODEL_TAG, load_img2occ
from rwref.nn.activations import stable_sigmoid
from rwref.core.checkpoint import save_checkpoint
from rwref.splat.composite import ALPHA_MIN

SMOKE = os.path.join(os.path.dirname(__file__), "..", "..", "tiny_data", "smoke")
needs_smoke = pytest.mark.skipif(not os.path.isdir(SMOKE), reason="tiny_data/smoke not present")

HEADER = ("ply\n"
          "format binary_little_endian 1.0\n"
          "element vertex 5\n"
          "property float x\nproperty float y\nproperty float z\n"
          "property float nx\nproperty float ny\nproperty float nz\n"
          "property float f_dc_0\nproperty float f_dc_1\nproperty float f_dc_2\n"
          "property float opacity\n"
          "property float scale_0\nproperty float scale_1\nproperty float scale_2\n"
          "property float rot_0\nproperty float rot_1\nproperty float rot_2\nproperty float rot_3\n"
          "end_header\n")


def random_gaussians(rng, n=5):
    return dict(means=rng.normal(0, 10, (n, 3)), quats_wxyz=rng.normal(size=(n, 4)),
                log_scales=rng.normal(-1, 0.5, (n, 3)), opacity_logits=rng.normal(0, 3, n),
                rgb=rng.uniform(0, 1, (n, 3)))


# ----------------------------------------------------------------------------- conversions

def test_conversions_known_values_and_inverses():
    assert C0 == pytest.approx(1 / (2 * np.sqrt(np.pi)), rel=1e-15)
    assert opacity_to_logit(0.5) == 0.0
    assert opacity_to_logit(0.75) == pytest.approx(np.log(3.0), rel=1e-14)
    assert logit_to_opacity(np.log(3.0)) == pytest.approx(0.75, rel=1e-14)
    # float32 holds opacity 1 and 0 exactly: the logit stays finite (clip at 1e-7)
    assert np.isfinite(opacity_to_logit(np.array([0.0, 1.0], np.float32))).all()
    assert logit_to_opacity(opacity_to_logit(1.0)) == pytest.approx(1.0, abs=1.1e-7)
    o = np.linspace(0.01, 0.99, 50)
    np.testing.assert_allclose(logit_to_opacity(opacity_to_logit(o)), o, rtol=1e-13)
    s = np.array([0.05, 0.4, 3.0])
    np.testing.assert_allclose(scale_to_log(s), np.log(s))
    np.testing.assert_allclose(log_to_scale(scale_to_log(s)), s, rtol=1e-15)
    with pytest.raises(ValueError, match="scale"):
        scale_to_log(np.array([0.1, 0.0]))
    # colour = 0.5 + C0 f_dc: grey is 0, white is sqrt(pi), black is -sqrt(pi)
    np.testing.assert_allclose(rgb_to_sh_dc([0.5, 1.0, 0.0]),
                               [0.0, np.sqrt(np.pi), -np.sqrt(np.pi)], rtol=1e-15, atol=0)
    c = np.random.default_rng(0).uniform(0, 1, (10, 3))
    np.testing.assert_allclose(sh_dc_to_rgb(rgb_to_sh_dc(c)), c, rtol=0, atol=1e-15)


# ----------------------------------------------------------------------------- layout

def test_exact_header_size_and_body(tmp_path, rng):
    g = random_gaussians(rng)
    path = tmp_path / "g.ply"
    assert write_gaussians_ply(path, **g) == 5
    data = path.read_bytes()
    assert data[:len(HEADER)].decode("ascii") == HEADER
    assert os.path.getsize(path) == len(HEADER) + 5 * 17 * 4
    assert len(PLY_PROPERTIES) == 17
    # decode the body independently of the reader: 17 little-endian float32 per row
    body = np.frombuffer(data[len(HEADER):], "<f4").reshape(5, 17)
    f32 = lambda a: np.asarray(a, np.float32)          # noqa: E731
    np.testing.assert_array_equal(body[:, 0:3], f32(g["means"]))
    np.testing.assert_array_equal(body[:, 3:6], 0.0)                       # normals
    np.testing.assert_array_equal(body[:, 6:9], f32((g["rgb"] - 0.5) / C0))
    np.testing.assert_array_equal(body[:, 9], f32(g["opacity_logits"]))
    np.testing.assert_array_equal(body[:, 10:13], f32(g["log_scales"]))
    np.testing.assert_array_equal(body[:, 13:17], f32(g["quats_wxyz"]))    # w, x, y, z raw


def test_header_comments(tmp_path, rng):
    path = tmp_path / "c.ply"
    write_gaussians_ply(path, **random_gaussians(rng), comments=["made by a test", "frame ego"])
    want = HEADER.replace("format binary_little_endian 1.0\n",
                          "format binary_little_endian 1.0\ncomment made by a test\n"
                          "comment frame ego\n")
    assert path.read_bytes()[:len(want)].decode("ascii") == want
    assert os.path.getsize(path) == len(want) + 5 * 17 * 4
    with pytest.raises(ValueError, match="comment"):
        write_gaussians_ply(tmp_path / "d.ply", **random_gaussians(rng), comments=["a\nb"])


def test_round_trip_float32(tmp_path, rng):
    g = random_gaussians(rng, 200)
    path = tmp_path / "r.ply"
    write_gaussians_ply(path, **g)
    r = read_gaussians_ply(path)
    for k in ("means", "quats_wxyz", "log_scales", "opacity_logits"):
        assert r[k].dtype == np.float32 and r[k].shape == np.shape(g[k])
        np.testing.assert_array_equal(r[k], np.asarray(g[k], np.float32))
    np.testing.assert_allclose(r["rgb"], g["rgb"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(r["opacities"], stable_sigmoid(g["opacity_logits"]), rtol=1e-6)
    np.testing.assert_allclose(r["scales"], np.exp(g["log_scales"]), rtol=1e-6)
    assert r["f_rest"].shape == (200, 0)
    np.testing.assert_array_equal(r["normals"], 0.0)


def test_uint8_rgb_and_zero_gaussians(tmp_path):
    path = tmp_path / "u.ply"
    write_gaussians_ply(path, np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)), np.zeros((2, 3)),
                        np.zeros(2), np.array([[255, 0, 128], [0, 0, 0]], np.uint8))
    np.testing.assert_allclose(read_gaussians_ply(path)["rgb"],
                               [[1, 0, 128 / 255], [0, 0, 0]], atol=1e-6)
    empty = tmp_path / "e.ply"
    write_gaussians_ply(empty, np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 3)), np.zeros(0),
                        np.zeros((0, 3)))
    assert os.path.getsize(empty) == len(HEADER.replace("vertex 5", "vertex 0"))
    assert read_gaussians_ply(empty)["means"].shape == (0, 3)


# ----------------------------------------------------------------------------- bad input

@pytest.mark.parametrize("key,value,match", [
    ("means", np.zeros((5, 2)), "means: axis 1 has size 2"),
    ("quats_wxyz", np.ones((5, 3)), "quats_wxyz"),
    ("log_scales", np.zeros((4, 3)), "log_scales: axis 0 .N. has size 4"),
    ("opacity_logits", np.zeros((5, 1)), "opacity_logits: expected 1 dims"),
    ("rgb", np.zeros(5), "rgb: expected 2 dims"),
    ("log_scales", np.array([[0, 0, np.nan]] * 5), "log_scales: non-finite value nan"),
    ("means", np.array([[0, np.inf, 0]] * 5), "means: non-finite value inf"),
    ("rgb", np.full((5, 3), 200.0), r"rgb: colours must lie in \[0, 1\]"),
    ("quats_wxyz", np.zeros((5, 4)), "quats_wxyz: quaternion 0 is zero"),
    ("opacity_logits", np.array(["a"] * 5), "opacity_logits: expected a real numeric array"),
    ("means", np.full((5, 3), 1e39), r"means: value 1e\+39 at index \(0, 0\) is beyond float32"),
])
def test_bad_arrays_are_named_and_nothing_is_written(tmp_path, rng, key, value, match):
    g = random_gaussians(rng)
    g[key] = value
    with pytest.raises(ValueError, match=match):
        write_gaussians_ply(tmp_path / "bad.ply", **g)
    assert os.listdir(tmp_path) == []                   # no file, no temporary left behind


def _good_file(tmp_path, rng):
    path = tmp_path / "good.ply"
    write_gaussians_ply(path, **random_gaussians(rng))
    return path, path.read_bytes()


def test_truncated_and_padded_bodies(tmp_path, rng):
    path, data = _good_file(tmp_path, rng)
    path.write_bytes(data[:-3])
    with pytest.raises(ValueError, match=r"good\.ply: truncated: the header declares 5 vertices "
                                         r"of 68 bytes \(340 bytes\), the body holds 337"):
        read_gaussians_ply(path)
    path.write_bytes(data + b"\0" * 4)
    with pytest.raises(ValueError, match="good.ply: 4 bytes after the 5 vertices"):
        read_gaussians_ply(path)


@pytest.mark.parametrize("old,new,match", [
    (b"ply\n", b"plx\n", "not a PLY file"),
    (b"end_header\n", b"end_headr\n", "no 'end_header' line"),
    (b"binary_little_endian", b"binary_big_endian", "unsupported format"),
    (b"format binary_little_endian 1.0", b"format ascii 1.0", "unsupported format"),
    (b"element vertex 5", b"element vertex five", "malformed element line"),
    (b"element vertex 5", b"element face 5", "exactly one element, 'vertex'"),
    (b"property float opacity", b"property double opacity", "unsupported property type 'double'"),
    (b"property float opacity", b"property list uchar int opacity", "unsupported list property"),
    (b"property float opacity", b"property float scale_0", "property 'scale_0' appears twice"),
    (b"property float opacity", b"property float alpha", r"lacks \['opacity'\]"),
    (b"property float x\n", b"propertee float x\n", "unknown keyword 'propertee'"),
])
def test_malformed_or_unsupported_headers(tmp_path, rng, old, new, match):
    path, data = _good_file(tmp_path, rng)
    assert data.count(old) == 1
    path.write_bytes(data.replace(old, new))
    with pytest.raises(ValueError, match=match) as exc:
        read_gaussians_ply(path)
    assert "good.ply" in str(exc.value)


def test_reader_takes_other_tools_files(tmp_path, rng):
    """A degree-1 file as 3DGS writes it (f_rest_0..8 between f_dc and opacity), with a
    comment containing 'end_header': the reader follows the header, not fixed offsets."""
    props = (list(PLY_PROPERTIES[:9]) + [f"f_rest_{i}" for i in range(9)]
             + list(PLY_PROPERTIES[9:]))
    header = ("ply\nformat binary_little_endian 1.0\ncomment not the end_header\n"
              "element vertex 3\n" + "".join(f"property float {p}\n" for p in props)
              + "end_header\n").encode()
    body = rng.normal(size=(3, len(props))).astype("<f4")
    path = tmp_path / "deg1.ply"
    path.write_bytes(header + body.tobytes())
    r = read_gaussians_ply(path)
    np.testing.assert_array_equal(r["f_rest"], body[:, 9:18])
    np.testing.assert_array_equal(r["opacity_logits"], body[:, 18])
    np.testing.assert_array_equal(r["quats_wxyz"], body[:, 22:26])


# ----------------------------------------------------------------------------- a real model

def _smoke_token(split="val_split"):
    with open(os.path.join(SMOKE, "annotations.json")) as f:
        ann = json.load(f)
    return next(iter(ann["scene_infos"][ann[split][0]]))


@pytest.fixture(scope="module")
def smoke_checkpoint(tmp_path_factory):
    """A smoke-preset Img2Occ, randomly initialised and then perturbed so that the anchor
    MLP and the per-anchor scales are not at their zero start, saved as training does."""
    rng = np.random.default_rng(7)
    spec = ModelSpec.from_preset(get_preset("smoke"))
    model = Img2Occ(rng, spec, np.float32)
    for name, p in model.params.items():
        if np.all(p == 0):
            p[...] = 0.5 * rng.standard_normal(p.shape)
        else:
            p *= 1 + 0.1 * rng.standard_normal(p.shape).astype(p.dtype)
    path = tmp_path_factory.mktemp("gs_run") / "checkpoint.npz"
    save_checkpoint(path, model.params, meta={"model": MODEL_TAG, "preset": "smoke",
                                              "spec": spec.to_meta(), "step": 0})
    return str(path)


@pytest.fixture(scope="module")
def smoke_model(smoke_checkpoint):
    model, meta = load_img2occ(smoke_checkpoint)
    inputs, _, _ = load_sample_inputs(model, meta, SMOKE, _smoke_token())
    vout, _ = model.volume_forward(inputs)
    return model, inputs, vout


@needs_smoke
def test_view_independent_export_matches_the_model(tmp_path, smoke_checkpoint, smoke_model):
    model, inputs, vout = smoke_model
    geom = inputs.geometry
    N = vout.density_logit.size
    dens = vout.density_logit.reshape(N)
    o = stable_sigmoid(dens)
    thr = float(np.median(o[geom.frustum.any(axis=0)]))    # prune about half
    out = tmp_path / "scene.ply"
    res = export_gaussians(smoke_checkpoint, SMOKE, _smoke_token(), out, min_opacity=thr)
    keep = np.nonzero(geom.frustum.any(axis=0) & (o >= thr))[0]
    assert 0 < keep.size < geom.frustum.any(axis=0).sum()
    assert res["written"] == keep.size
    g = read_gaussians_ply(out)
    assert os.path.getsize(out) == len(out.read_bytes().split(b"end_header\n")[0]) + 11 + \
        keep.size * 17 * 4
    np.testing.assert_array_equal(g["means"], geom.centres[keep].astype(np.float32))
    # the viewer's activations of the stored raw values give back the model's
    np.testing.assert_allclose(logit_to_opacity(g["opacity_logits"]), o[keep], rtol=1e-6)
    sigma = model.anchors.scales(model.spec.voxel_size, vout.scale_logits.reshape(3, N).T[keep])
    assert np.std(sigma, axis=0).min() > 0             # per-anchor scales, not the shared one
    np.testing.assert_allclose(np.exp(g["log_scales"]), sigma, rtol=1e-6)
    cls = np.argmax(vout.sem_logits.reshape(17, N).T[keep], axis=1)
    assert np.unique(cls).size > 1
    np.testing.assert_allclose(0.5 + C0 * g["f_dc"], OCC3D_PALETTE[cls] / 255.0, atol=1e-6)
    np.testing.assert_array_equal(g["quats_wxyz"], np.tile([1, 0, 0, 0], (keep.size, 1)))


@needs_smoke
def test_camera_export_is_what_the_renderer_gets(tmp_path, smoke_checkpoint, smoke_model):
    model, inputs, vout = smoke_model
    geom, v = inputs.geometry, 2
    N = vout.density_logit.size
    idx = np.nonzero(geom.frustum[v])[0]
    (o, col, sc), _ = model.anchors.forward(
        vout.density_logit.reshape(N)[idx], vout.sem_logits.reshape(17, N).T[idx],
        vout.scale_logits.reshape(3, N).T[idx], vout.features.reshape(-1, N).T[idx],
        (geom.centres[idx] - geom.cam_centres[v]).astype(np.float32), model.spec.voxel_size)
    live = o >= np.float32(ALPHA_MIN)
    (_, maps), _ = model.forward(inputs)
    assert maps.num_gaussians[v] == live.sum()        # the renderer's own pruning
    out = tmp_path / "cam.ply"
    res = export_gaussians(smoke_checkpoint, SMOKE, _smoke_token(), out, camera=v,
                           colour="blend")
    g = read_gaussians_ply(out)
    assert res["written"] == live.sum() == g["means"].shape[0]
    assert not np.allclose(o, stable_sigmoid(vout.density_logit.reshape(N)[idx]), atol=1e-3)
    np.testing.assert_array_equal(g["means"], geom.centres[idx[live]].astype(np.float32))
    np.testing.assert_allclose(logit_to_opacity(g["opacity_logits"]), o[live], rtol=1e-6)
    np.testing.assert_allclose(np.exp(g["log_scales"]), sc[live], rtol=1e-6)
    p = col[live, :17].astype(np.float64)
    blend = p @ (OCC3D_PALETTE[:17] / 255.0) / p.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(g["rgb"], blend, atol=1e-6)


# ----------------------------------------------------------------------------- the CLI

def run_cli(argv):
    return main(["export", "gaussians", *map(str, argv)])


@needs_smoke
def test_cli_end_to_end(tmp_path, smoke_checkpoint, capsys):
    out = tmp_path / "out" / "scene.ply"
    token = _smoke_token()
    assert run_cli([smoke_checkpoint, "--data", SMOKE, "--token", token, "--out", str(out),
                    "--camera", "CAM_FRONT", "--min-opacity", "0.2"]) == 0
    printed = capsys.readouterr().out
    g = read_gaussians_ply(out)
    n = g["means"].shape[0]
    assert f"wrote {n} of " in printed and token in printed
    assert n > 0 and g["opacities"].min() >= 0.2 - 1e-6
    header = out.read_bytes().split(b"end_header\n")[0].decode()
    assert f"Gaussians of sample {token}" in header and "camera 0" in header
    assert "comment frame ego at the LIDAR_TOP keyframe: x forward, y left, z up, metres" in header
    assert len([ln for ln in header.split("\n") if ln.startswith("comment ego_to_global ")]) == 1


@needs_smoke
@pytest.mark.parametrize("case,match", [
    ("missing", "no such file"),
    ("token", "--token 'nope': no such sample"),
    ("data", "not a data set folder"),
    ("inside", "lies inside the data set"),
    ("suffix", "name a .ply file"),
    ("camera", "--camera: expected a camera name"),
    ("opacity", "no Gaussian of sample"),
])
def test_cli_errors(tmp_path, smoke_checkpoint, capsys, case, match):
    argv = {"ckpt": smoke_checkpoint, "data": SMOKE, "token": _smoke_token(),
            "out": str(tmp_path / "x.ply"), "extra": []}
    if case == "missing":
        argv["ckpt"] = str(tmp_path / "none.npz")
    elif case == "token":
        argv["token"] = "nope"
    elif case == "data":
        argv["data"] = str(tmp_path)
    elif case == "inside":
        argv["out"] = os.path.join(SMOKE, "scene.ply")
    elif case == "suffix":
        argv["out"] = str(tmp_path / "scene.txt")
    elif case == "camera":
        argv["extra"] = ["--camera", "CAM_TOP"]
    elif case == "opacity":
        argv["extra"] = ["--min-opacity", "1"]
    rc = run_cli([argv["ckpt"], "--data", argv["data"], "--token", argv["token"],
                  "--out", argv["out"], *argv["extra"]])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("rwref export gaussians: error: ") and match in err
    assert "Traceback" not in err
    assert not os.path.exists(argv["out"])


def test_cli_rejects_bad_numbers(capsys):
    assert run_cli(["c.npz", "--data", "d", "--token", "t", "--out", "o.ply",
                    "--min-opacity", "-1"]) == 2
    assert "--min-opacity: must be a number in [0, 1]" in capsys.readouterr().err
