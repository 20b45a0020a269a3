"""Write (and read back) per-class occupancy meshes as binary glTF 2.0 (.glb) and PLY.

GLB layout (glTF 2.0 spec, "Binary glTF Layout"; all little endian):

    header  uint32 magic 0x46546C67 ("glTF"), uint32 version 2, uint32 total length
    chunk 0 uint32 length, uint32 type 0x4E4F534A ("JSON"), JSON padded with spaces (0x20)
    chunk 1 uint32 length, uint32 type 0x004E4942 ("BIN\\0"), data padded with zeros

Each chunk length counts the padded data, so it is a multiple of 4. The one buffer has
no ``uri`` (it is the BIN chunk). Per class: a mesh and a node named by the class name,
one primitive (mode 4 = TRIANGLES) with POSITION (float32 VEC3, with min/max as the spec
requires), NORMAL (float32 VEC3) and uint32 indices, and a material whose
``pbrMetallicRoughness.baseColorFactor`` is the palette colour. The spec defines that
factor as *linear*, while the palette is sRGB (what a screen shows), so it is converted:

    c = s / 255;  linear = c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4

metallicFactor is 0 (the spec's default is 1, a metal, which renders near-black without
an environment map) and roughness 1. Vertex data stay in the ego frame (x forward,
y left, z up, metres). glTF scenes are +Y up with +Z forward and +X left, so the class
nodes are children of one root node "ego" whose rotation maps ego (x, y, z) to glTF
(z, x, y): the quaternion (x, y, z, w) = (-1/2, -1/2, -1/2, 1/2), a proper rotation
(det +1), which keeps the counter-clockwise front faces front faces.

PLY: ``binary_little_endian 1.0``; vertex ``x y z`` float32 + ``red green blue`` uchar
(sRGB palette); face ``list uchar int vertex_indices`` (always 3) + ``uchar class``;
``comment class <id> <name>`` lines name the classes present.
"""

from __future__ import annotations

import json
import os
import struct
from typing import NamedTuple

import numpy as np

from ..export.mesh import ClassMesh, check_meshes
from ..core.atomic import atomic_path

__all__ = ["srgb_to_linear", "linear_to_srgb", "EGO_TO_GLTF_ROTATION", "write_glb", "read_glb",
           "GlbFile", "write_mesh_ply", "read_mesh_ply", "PlyMeshFile"]

GLB_MAGIC, GLB_VERSION = 0x46546C67, 2
CHUNK_JSON, CHUNK_BIN = 0x4E4F534A, 0x004E4942
FLOAT, UNSIGNED_INT = 5126, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
TRIANGLES = 4
# Rotation taking ego (x fwd, y left, z up) to glTF (+Z fwd, +X left, +Y up), as (x, y, z, w).
EGO_TO_GLTF_ROTATION = (-0.5, -0.5, -0.5, 0.5)
_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
_DTYPES = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}


def srgb_to_linear(rgb) -> np.ndarray:
    """sRGB 0..255 -> linear 0..1 (the IEC 61966-2-1 transfer curve)."""
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(lin) -> np.ndarray:
    """Linear 0..1 -> sRGB 0..255 uint8 (inverse of ``srgb_to_linear``, rounded)."""
    lin = np.clip(np.asarray(lin, dtype=np.float64), 0.0, 1.0)
    c = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    return np.round(c * 255.0).astype(np.uint8)


def _pad4(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


def glb_bytes(meshes, y_up: bool = True, generator: str = "rwref export mesh") -> bytes:
    """The .glb file content for ``meshes`` (list of ClassMesh); see the module doc."""
    meshes = [m for m in check_meshes(meshes) if len(m.triangles)]
    bin_parts, views, accessors = [], [], []
    offset = 0

    def add(arr: np.ndarray, target: int, component: int, kind: str, bounds: bool = False):
        nonlocal offset
        data = np.ascontiguousarray(arr).astype(arr.dtype.newbyteorder("<"), copy=False).tobytes()
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(data), "target": target})
        acc = {"bufferView": len(views) - 1, "componentType": component,
               "count": int(arr.shape[0]), "type": kind}
        if bounds:
            # float32 values printed as doubles: exact, so a validator's check passes.
            acc["min"] = [float(x) for x in arr.min(axis=0)]
            acc["max"] = [float(x) for x in arr.max(axis=0)]
        accessors.append(acc)
        bin_parts.append(data)
        offset += len(data)          # every component is 4 bytes: views stay 4-aligned
        return len(accessors) - 1

    gl_meshes, materials, nodes = [], [], []
    for m in meshes:
        pos = add(m.vertices, ARRAY_BUFFER, FLOAT, "VEC3", bounds=True)
        nrm = add(m.normals, ARRAY_BUFFER, FLOAT, "VEC3")
        idx = add(m.triangles.reshape(-1), ELEMENT_ARRAY_BUFFER, UNSIGNED_INT, "SCALAR")
        rgb = srgb_to_linear(m.color)
        materials.append({"name": m.name, "pbrMetallicRoughness": {
            "baseColorFactor": [round(float(c), 6) for c in rgb] + [1.0],
            "metallicFactor": 0.0, "roughnessFactor": 1.0}})
        gl_meshes.append({"name": m.name, "primitives": [{
            "attributes": {"POSITION": pos, "NORMAL": nrm}, "indices": idx,
            "material": len(materials) - 1, "mode": TRIANGLES}]})
        nodes.append({"name": m.name, "mesh": len(gl_meshes) - 1,
                      "extras": {"occ3d_class": int(m.cls)}})
    doc = {"asset": {"version": "2.0", "generator": generator,
                     "extras": {"frame": "ego (x forward, y left, z up), metres",
                                "root_rotation_to_y_up": bool(y_up)}},
           "scene": 0}
    if y_up:
        root = {"name": "ego", "rotation": list(EGO_TO_GLTF_ROTATION)}
        if nodes:
            root["children"] = list(range(len(nodes)))
        nodes.append(root)
        doc["scenes"] = [{"name": "occupancy", "nodes": [len(nodes) - 1]}]
    else:
        doc["scenes"] = [{"name": "occupancy", "nodes": list(range(len(nodes)))}]
    doc["nodes"] = nodes
    # The spec forbids empty top-level arrays, so an empty scene leaves them out.
    if gl_meshes:
        doc.update(meshes=gl_meshes, materials=materials, accessors=accessors,
                   bufferViews=views, buffers=[{"byteLength": offset}])
    json_chunk = _pad4(json.dumps(doc, separators=(",", ":")).encode("utf-8"), b" ")
    bin_chunk = _pad4(b"".join(bin_parts), b"\0")
    out = [struct.pack("<II", len(json_chunk), CHUNK_JSON), json_chunk]
    if bin_chunk:
        out += [struct.pack("<II", len(bin_chunk), CHUNK_BIN), bin_chunk]
    body = b"".join(out)
    return struct.pack("<III", GLB_MAGIC, GLB_VERSION, 12 + len(body)) + body


def write_glb(path, meshes, y_up: bool = True) -> int:
    """Write ``meshes`` to ``path`` as .glb, atomically; returns the file size in bytes."""
    data = glb_bytes(meshes, y_up=y_up)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return len(data)


class GlbFile(NamedTuple):
    version: int
    length: int
    chunks: list             # [(type, length)] as stored
    json: dict
    bin: bytes
    meshes: list             # ClassMesh per mesh node, colours converted back to sRGB


def _accessor(doc: dict, binary: bytes, i: int) -> np.ndarray:
    acc = doc["accessors"][i]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = np.dtype(_DTYPES[acc["componentType"]])
    k = _COMPONENTS[acc["type"]]
    if view.get("byteStride", k * dtype.itemsize) != k * dtype.itemsize:
        raise ValueError("interleaved buffer views are not supported by this reader")
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    arr = np.frombuffer(binary, dtype=dtype, count=acc["count"] * k, offset=start)
    return arr.reshape(acc["count"], k) if k > 1 else arr


def read_glb(path) -> GlbFile:
    """Parse a .glb written by ``write_glb`` (tightly packed accessors; enough for tests)."""
    path = os.fspath(path)
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < 20:
        raise ValueError(f"{path}: too short for a GLB file ({len(data)} bytes)")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != GLB_MAGIC:
        raise ValueError(f"{path}: not a GLB file (magic {data[:4]!r})")
    if length != len(data):
        raise ValueError(f"{path}: header length {length} != file size {len(data)}")
    chunks, pos, doc, binary = [], 12, None, b""
    while pos < len(data):
        n, kind = struct.unpack_from("<II", data, pos)
        payload = data[pos + 8:pos + 8 + n]
        if len(payload) != n:
            raise ValueError(f"{path}: chunk at byte {pos} is truncated")
        chunks.append((kind, n))
        if kind == CHUNK_JSON:
            doc = json.loads(payload.decode("utf-8"))
        elif kind == CHUNK_BIN:
            binary = payload
        pos += 8 + n
    if doc is None or chunks[0][0] != CHUNK_JSON:
        raise ValueError(f"{path}: the first chunk is not JSON")
    meshes = []
    for node in doc.get("nodes", []):
        if "mesh" not in node:
            continue
        prim = doc["meshes"][node["mesh"]]["primitives"][0]
        mat = doc["materials"][prim["material"]]
        color = linear_to_srgb(mat["pbrMetallicRoughness"]["baseColorFactor"][:3])
        cls = int(node.get("extras", {}).get("occ3d_class", -1))
        tris = _accessor(doc, binary, prim["indices"]).reshape(-1, 3).astype(np.uint32)
        meshes.append(ClassMesh(cls, node["name"], color,
                                _accessor(doc, binary, prim["attributes"]["POSITION"]).copy(),
                                tris, _accessor(doc, binary, prim["attributes"]["NORMAL"]).copy()))
    return GlbFile(version, length, chunks, doc, binary, meshes)


_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                    ("red", "u1"), ("green", "u1"), ("blue", "u1")])
_FACE = np.dtype([("n", "u1"), ("v", "<i4", (3,)), ("cls", "u1")])


def mesh_ply_bytes(meshes) -> bytes:
    """One PLY holding every class mesh (vertex indices offset per class); module doc."""
    meshes = [m for m in check_meshes(meshes) if len(m.triangles)]
    nv = sum(len(m.vertices) for m in meshes)
    nf = sum(len(m.triangles) for m in meshes)
    verts = np.empty(nv, dtype=_VERTEX)
    faces = np.empty(nf, dtype=_FACE)
    v0 = f0 = 0
    for m in meshes:
        v1, f1 = v0 + len(m.vertices), f0 + len(m.triangles)
        for k, axis in enumerate("xyz"):
            verts[axis][v0:v1] = m.vertices[:, k]
        for k, ch in enumerate(("red", "green", "blue")):
            verts[ch][v0:v1] = m.color[k]
        faces["n"][f0:f1] = 3
        faces["v"][f0:f1] = m.triangles.astype(np.int64) + v0
        faces["cls"][f0:f1] = m.cls
        v0, f0 = v1, f1
    if nv > np.iinfo(np.int32).max:
        raise ValueError(f"{nv} vertices do not fit PLY's int vertex indices")
    header = ["ply", "format binary_little_endian 1.0",
              "comment rwref export mesh: Occ3D occupancy, ego frame (x forward, y left, z up), metres"]
    header += [f"comment class {m.cls} {m.name}" for m in meshes]
    header += [f"element vertex {nv}", "property float x", "property float y", "property float z",
               "property uchar red", "property uchar green", "property uchar blue",
               f"element face {nf}", "property list uchar int vertex_indices",
               "property uchar class", "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + verts.tobytes() + faces.tobytes()


def write_mesh_ply(path, meshes) -> int:
    """Write ``meshes`` to ``path`` as one binary PLY, atomically; returns the size in bytes."""
    data = mesh_ply_bytes(meshes)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return len(data)


class PlyMeshFile(NamedTuple):
    vertices: np.ndarray     # (V, 3) float32
    colors: np.ndarray       # (V, 3) uint8
    triangles: np.ndarray    # (F, 3) int32, global vertex indices
    face_class: np.ndarray   # (F,) uint8
    class_names: dict        # {class id: name} from the comments


def read_mesh_ply(path) -> PlyMeshFile:
    """Read a PLY in exactly the layout ``write_mesh_ply`` writes (a round-trip reader)."""
    path = os.fspath(path)
    with open(path, "rb") as f:
        data = f.read()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    lines = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise ValueError(f"{path}: only binary_little_endian PLY is read")
    counts, names = {}, {}
    for line in lines:
        parts = line.split()
        if parts[:1] == ["element"]:
            counts[parts[1]] = int(parts[2])
        elif parts[:2] == ["comment", "class"]:
            names[int(parts[2])] = parts[3]
    props = [ln for ln in lines if ln.startswith("property")]
    want = ["property float x", "property float y", "property float z", "property uchar red",
            "property uchar green", "property uchar blue", "property list uchar int vertex_indices",
            "property uchar class"]
    if props != want:
        raise ValueError(f"{path}: unexpected PLY properties {props}")
    body = end + len(b"end_header\n")
    nv, nf = counts.get("vertex", 0), counts.get("face", 0)
    verts = np.frombuffer(data, dtype=_VERTEX, count=nv, offset=body)
    faces = np.frombuffer(data, dtype=_FACE, count=nf, offset=body + nv * _VERTEX.itemsize)
    if nf and not (faces["n"] == 3).all():
        raise ValueError(f"{path}: only triangle faces are read")
    xyz = np.stack([verts["x"], verts["y"], verts["z"]], axis=1)
    rgb = np.stack([verts["red"], verts["green"], verts["blue"]], axis=1)
    return PlyMeshFile(xyz, rgb, faces["v"].copy(), faces["cls"].copy(),
                       dict(sorted(names.items())))
