"""Gaussians in the Inria 3D Gaussian Splatting PLY layout (what 3DGS viewers open).

    write_gaussians_ply("scene.ply", means, quats_wxyz, log_scales, opacity_logits, rgb)
    g = read_gaussians_ply("scene.ply")       # {"means": (N, 3), ..., "rgb": (N, 3)}

The file is a binary little-endian PLY 1.0 with one ``vertex`` element of N
rows and 17 float32 properties, in the order the reference implementation of
3DGS (graphdeco-inria ``GaussianModel.save_ply``) writes them at SH degree 0:

    x y z            mean (metres, the frame of the caller; rwref writes the ego frame)
    nx ny nz         normals: unused by 3DGS, always 0
    f_dc_0..2        SH DC coefficient per colour channel (no f_rest_*: degree 0)
    opacity          logit of the opacity
    scale_0..2       log of the standard deviations along the Gaussian's own axes
    rot_0..3         rotation quaternion (w, x, y, z), not necessarily normalised

Values are stored *raw*, before the activations a viewer applies:

    opacity  o     = sigmoid(opacity) = 1 / (1 + exp(-opacity))
    scale    sigma = exp(scale_k)                  Sigma = R S S^T R^T, S = diag(sigma)
    rotation R     = R(q / |q|),  q = (rot_0, rot_1, rot_2, rot_3) = (w, x, y, z)
    colour   c     = 0.5 + C0 f_dc,  C0 = Y_0^0 = 1 / (2 sqrt(pi)) = 0.28209479177387814

so the body of a file is N * 17 * 4 bytes right after the header. The header
may carry ``comment`` lines (provenance, frame); readers that follow the PLY
grammar skip them.
"""

from __future__ import annotations

import os

import numpy as np

from ..core.atomic import atomic_path
from ..core.checks import check_finite, check_shape

__all__ = ["C0", "PLY_PROPERTIES", "OPACITY_EPS", "opacity_to_logit", "logit_to_opacity",
           "scale_to_log", "log_to_scale", "rgb_to_sh_dc", "sh_dc_to_rgb", "ply_header",
           "write_gaussians_ply", "read_ply_header", "read_gaussians_ply"]

C0 = 0.28209479177387814          # the degree-0 real spherical harmonic 1 / (2 sqrt(pi))
OPACITY_EPS = 1e-7                # opacity_to_logit clips o to [eps, 1 - eps]
PLY_PROPERTIES = ("x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
                  "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3")
_FLOAT_TYPES = ("float", "float32")   # the PLY spellings of a 4-byte IEEE float
_MAX_HEADER = 1 << 16                 # bytes; a 3DGS header is ~0.5 KiB even at degree 3


# ----------------------------------------------------------------------------- conversions

def opacity_to_logit(opacity, eps: float = OPACITY_EPS) -> np.ndarray:
    """Opacity in [0, 1] -> stored logit l = ln(o / (1 - o)), the inverse of sigmoid.

    o is first clipped to [eps, 1 - eps]: float32 rounds opacities above
    1 - 6e-8 to exactly 1 (and tiny ones to 0), whose logits are +-inf, which no
    viewer can read. The clip moves sigmoid(l) by at most eps. Computed in float64.
    """
    o = np.clip(np.asarray(opacity, np.float64), eps, 1.0 - eps)
    return np.log(o) - np.log1p(-o)


def logit_to_opacity(logit) -> np.ndarray:
    """Stored logit l -> opacity o = sigmoid(l) = 1 / (1 + exp(-l)) (what a viewer applies)."""
    from ..nn.activations import stable_sigmoid   # here: it imports scipy, slow for `rwref --help`
    return stable_sigmoid(np.asarray(logit, np.float64))


def scale_to_log(scale) -> np.ndarray:
    """Standard deviations sigma > 0 (metres) -> stored s = ln(sigma) (float64)."""
    s = np.asarray(scale, np.float64)
    if not np.all(s > 0):
        raise ValueError("scale: standard deviations must be > 0 to take their log")
    return np.log(s)


def log_to_scale(log_scale) -> np.ndarray:
    """Stored s -> standard deviation sigma = exp(s) (what a viewer applies)."""
    return np.exp(np.asarray(log_scale, np.float64))


def rgb_to_sh_dc(rgb) -> np.ndarray:
    """Colour c in [0, 1] -> SH DC coefficient f = (c - 0.5) / C0.

    3DGS evaluates the colour of direction d as 0.5 + sum_lm f_lm Y_lm(d); at
    degree 0 only Y_0^0 = C0 (a constant) is left, so c = 0.5 + C0 f for every
    view. c = 0.5 gives f = 0, c = 1 gives f = 0.5 / C0 = sqrt(pi).
    """
    return (np.asarray(rgb, np.float64) - 0.5) / C0


def sh_dc_to_rgb(f_dc) -> np.ndarray:
    """SH DC coefficient f -> colour c = 0.5 + C0 f (before the viewer's clamp to [0, 1])."""
    return 0.5 + C0 * np.asarray(f_dc, np.float64)


# ----------------------------------------------------------------------------- writing

def _as_real(name: str, arr) -> np.ndarray:
    """A real numeric array as float64, else ValueError naming it."""
    a = np.asarray(arr)
    if a.dtype.kind not in "biuf":
        raise ValueError(f"{name}: expected a real numeric array, got dtype {a.dtype}")
    return a.astype(np.float64)


def _check_comment(text: str) -> str:
    text = str(text)
    if "\n" in text or "\r" in text or not text.isascii():
        raise ValueError(f"comment {text!r}: PLY header comments must be one line of ASCII")
    return text


def ply_header(n: int, comments=()) -> bytes:
    """The header of a file of ``n`` Gaussians (ends with ``end_header\\n``)."""
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {_check_comment(c)}".rstrip() for c in comments]
    lines.append(f"element vertex {int(n)}")
    lines += [f"property float {p}" for p in PLY_PROPERTIES]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def write_gaussians_ply(path, means, quats_wxyz, log_scales, opacity_logits, rgb,
                        comments=()) -> int:
    """Write N Gaussians to ``path`` (atomically: temporary file + rename). Returns N.

    Shapes: means (N, 3), quats_wxyz (N, 4), log_scales (N, 3), opacity_logits (N,),
    rgb (N, 3). All are raw 3DGS values (module docstring) except ``rgb``, the
    view-independent colour in [0, 1] (float) or 0..255 (uint8), which is stored
    as f_dc = (rgb - 0.5) / C0. Every value must be finite and no quaternion may
    be zero (it has no rotation); a bad array raises ValueError naming it, and
    nothing is written then. ``comments``: header comment lines (one line of ASCII each).
    """
    dims: dict = {}
    arrays = {}
    for name, arr, spec in (("means", means, ("N", 3)), ("quats_wxyz", quats_wxyz, ("N", 4)),
                            ("log_scales", log_scales, ("N", 3)),
                            ("opacity_logits", opacity_logits, ("N",)), ("rgb", rgb, ("N", 3))):
        raw = np.asarray(arr)
        a = _as_real(name, raw)
        check_shape(name, a, spec, dims)
        check_finite(name, a)
        big = np.abs(a) > np.finfo(np.float32).max      # would be stored as inf
        if big.any():
            i = tuple(int(k) for k in np.argwhere(big)[0])
            raise ValueError(f"{name}: value {a[i]:g} at index {i} is beyond float32's range")
        if name == "rgb":
            if raw.dtype == np.uint8:
                a = a / 255.0
            elif a.size and (a.min() < 0.0 or a.max() > 1.0):
                raise ValueError(f"rgb: colours must lie in [0, 1] (or be uint8 0..255), "
                                 f"got values in [{a.min():g}, {a.max():g}]")
        arrays[name] = a
    if np.any(np.sum(arrays["quats_wxyz"] ** 2, axis=1) == 0):
        i = int(np.nonzero(np.sum(arrays["quats_wxyz"] ** 2, axis=1) == 0)[0][0])
        raise ValueError(f"quats_wxyz: quaternion {i} is zero (no rotation); use (1, 0, 0, 0)")
    n = int(dims["N"])
    f_dc = rgb_to_sh_dc(arrays["rgb"])
    body = np.concatenate([arrays["means"], np.zeros((n, 3)), f_dc,
                           arrays["opacity_logits"][:, None], arrays["log_scales"],
                           arrays["quats_wxyz"]], axis=1).astype("<f4")
    header = ply_header(n, comments)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(header)
            f.write(np.ascontiguousarray(body).tobytes())
    return n


# ----------------------------------------------------------------------------- reading

def read_ply_header(path):
    """Parse the header of a binary little-endian PLY with one float32 ``vertex`` element.

    Returns ``(count, properties (tuple of names), comments (list of str), header_size)``.
    Raises ValueError naming the file for a header that does not follow the PLY
    grammar, and for what is PLY but not supported here (ASCII or big-endian
    bodies, other elements, list or non-float32 properties).
    """
    path = os.fspath(path)
    with open(path, "rb") as f:
        head = f.read(_MAX_HEADER)
    if not head.startswith(b"ply\n") and not head.startswith(b"ply\r\n"):
        raise ValueError(f"{path}: not a PLY file (it does not start with 'ply')")
    # the header ends at the first line that is exactly "end_header" (a comment may
    # contain the word, so a plain substring search is not enough)
    lines, pos, stop = [], 0, None
    while True:
        nl = head.find(b"\n", pos)
        if nl < 0:
            break
        line = head[pos:nl].rstrip(b"\r")
        pos = nl + 1
        if line == b"end_header":
            stop = pos
            break
        lines.append(line)
    if stop is None:
        raise ValueError(f"{path}: malformed PLY header: no 'end_header' line in the first "
                         f"{_MAX_HEADER} bytes")
    try:
        lines = [ln.decode("ascii") for ln in lines[1:]]
    except UnicodeDecodeError:
        raise ValueError(f"{path}: malformed PLY header: it is not ASCII text") from None
    count, props, comments, fmt, element = None, [], [], None, None
    for k, line in enumerate(lines, start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            if words:
                comments.append(line.partition(" ")[2] if words[0] == "comment" else line)
            continue
        where = f"{path}: header line {k} {line!r}"
        if words[0] == "format":
            if len(words) != 3 or fmt is not None:
                raise ValueError(f"{where}: malformed format line")
            if words[1] != "binary_little_endian" or words[2] != "1.0":
                raise ValueError(f"{where}: unsupported format (only binary_little_endian 1.0)")
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise ValueError(f"{where}: malformed element line (expected "
                                 f"'element NAME COUNT')")
            if element is not None or words[1] != "vertex":
                raise ValueError(f"{where}: unsupported: the file must hold exactly one "
                                 f"element, 'vertex'")
            element, count = words[1], int(words[2])
        elif words[0] == "property":
            if element is None:
                raise ValueError(f"{where}: malformed: a property before any element")
            if len(words) >= 2 and words[1] == "list":
                raise ValueError(f"{where}: unsupported list property")
            if len(words) != 3:
                raise ValueError(f"{where}: malformed property line")
            if words[1] not in _FLOAT_TYPES:
                raise ValueError(f"{where}: unsupported property type {words[1]!r} "
                                 f"(3DGS files store float32)")
            if words[2] in props:
                raise ValueError(f"{where}: malformed: property {words[2]!r} appears twice")
            props.append(words[2])
        else:
            raise ValueError(f"{where}: malformed PLY header: unknown keyword {words[0]!r}")
    if fmt is None:
        raise ValueError(f"{path}: malformed PLY header: no format line")
    if element is None:
        raise ValueError(f"{path}: malformed PLY header: no 'element vertex N' line")
    return count, tuple(props), comments, stop


def read_gaussians_ply(path) -> dict:
    """Read a 3DGS PLY (ours or any tool's at SH degree >= 0) into arrays.

    Returns float32 raw values ``means`` (N, 3), ``normals`` (N, 3), ``f_dc`` (N, 3),
    ``f_rest`` (N, K) (K = 0 at degree 0; file order), ``opacity_logits`` (N,),
    ``log_scales`` (N, 3), ``quats_wxyz`` (N, 4), plus the activated views
    ``rgb`` = 0.5 + C0 f_dc, ``opacities`` = sigmoid(opacity_logits) and
    ``scales`` = exp(log_scales) (float64). Extra float properties are ignored.
    Raises ValueError naming the file for a bad header, a missing property or a
    body whose size is not N rows of the declared properties (truncated or trailing bytes).
    """
    path = os.fspath(path)
    count, props, _, start = read_ply_header(path)
    missing = [p for p in PLY_PROPERTIES if p not in props and p not in ("nx", "ny", "nz")]
    if missing:
        raise ValueError(f"{path}: not a 3DGS PLY: the vertex element lacks {missing}")
    row = 4 * len(props)
    size = os.path.getsize(path) - start
    if size < count * row:
        raise ValueError(f"{path}: truncated: the header declares {count} vertices of {row} "
                         f"bytes ({count * row} bytes), the body holds {size}")
    if size > count * row:
        raise ValueError(f"{path}: {size - count * row} bytes after the {count} vertices the "
                         f"header declares (not one 3DGS vertex element)")
    with open(path, "rb") as f:
        f.seek(start)
        body = np.frombuffer(f.read(count * row), dtype="<f4").reshape(count, len(props))
    col = {p: body[:, i] for i, p in enumerate(props)}
    stack = lambda names: np.stack([col[p] for p in names], axis=1).astype(np.float32)  # noqa: E731
    zeros = np.zeros(count, np.float32)
    rest = sorted((p for p in props if p.startswith("f_rest_") and p[7:].isdigit()),
                  key=lambda p: int(p[7:]))
    out = {"means": stack(("x", "y", "z")),
           "normals": np.stack([col.get(p, zeros) for p in ("nx", "ny", "nz")], axis=1),
           "f_dc": stack(("f_dc_0", "f_dc_1", "f_dc_2")),
           "f_rest": stack(rest) if rest else np.zeros((count, 0), np.float32),
           "opacity_logits": col["opacity"].astype(np.float32),
           "log_scales": stack(("scale_0", "scale_1", "scale_2")),
           "quats_wxyz": stack(("rot_0", "rot_1", "rot_2", "rot_3"))}
    out["rgb"] = sh_dc_to_rgb(out["f_dc"])
    out["opacities"] = logit_to_opacity(out["opacity_logits"])
    out["scales"] = log_to_scale(out["log_scales"])
    return out
