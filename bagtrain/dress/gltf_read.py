"""Read a GLB and pose its skinned meshes the way the glTF 2.0 specification says a viewer does.

Independent of the writer (:mod:`bagtrain.dress.gltf_writer`): it parses the file's chunks and
accessors, composes node transforms (``matrix`` or ``T * R * S``) down the hierarchy, samples
animation channels (LINEAR: lerp for translation and scale, slerp for rotation; STEP) and skins
each vertex with ``sum_i w_i * jointMatrix[j_i] @ position``, where ``jointMatrix = world(joint) @
inverseBindMatrix``; the skinned mesh node's own transform is ignored, as the specification asks.
Used by the tests and the figures scripts to check what a viewer would show.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


@dataclass(frozen=True, eq=False)
class Glb:
    """A parsed GLB: its JSON document and its binary chunk."""

    gltf: dict
    binary: bytes

    def accessor(self, index: int) -> np.ndarray:
        """Accessor ``index`` as ``(count, components)`` (MAT4: ``(count, 4, 4)`` row-major); normalised
        integer accessors come back as floats in 0..1."""
        acc = self.gltf["accessors"][index]
        view = self.gltf["bufferViews"][acc["bufferView"]]
        dtype = np.dtype(_DTYPES[acc["componentType"]]).newbyteorder("<")
        k = _SIZES[acc["type"]]
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        stride = view.get("byteStride", k * dtype.itemsize)
        raw = np.frombuffer(self.binary, np.uint8, count=stride * (acc["count"] - 1) + k * dtype.itemsize,
                            offset=start)
        rows = np.lib.stride_tricks.as_strided(raw, (acc["count"], k * dtype.itemsize), (stride, 1))
        a = np.ascontiguousarray(rows).view(dtype).reshape(acc["count"], k)
        if acc.get("normalized"):
            a = a.astype(np.float64) / np.iinfo(dtype).max
        if acc["type"] == "MAT4":
            a = np.swapaxes(a.reshape(-1, 4, 4), 1, 2)  # stored column-major
        return a

    def node_index(self, name: str) -> int:
        names = [n.get("name") for n in self.gltf["nodes"]]
        if name not in names:
            raise ValueError(f"no node named {name!r} in the GLB (nodes: {names[:8]}...)")
        return names.index(name)


def read_glb(source: str | Path | bytes) -> Glb:
    """Parse a GLB file (path or bytes); raises ValueError naming what is wrong."""
    data = source if isinstance(source, bytes) else Path(source).read_bytes()
    if len(data) < 20:
        raise ValueError("not a GLB: shorter than its header")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != 0x46546C67 or version != 2 or length != len(data):
        raise ValueError(f"not a glTF 2.0 GLB (magic {magic:#x}, version {version}, length {length} of {len(data)})")
    n, kind = struct.unpack_from("<II", data, 12)
    if kind != 0x4E4F534A:
        raise ValueError("GLB: the first chunk is not JSON")
    gltf = json.loads(data[20:20 + n])
    binary = b""
    at = 20 + n
    if at < len(data):
        m, kind = struct.unpack_from("<II", data, at)
        if kind == 0x004E4942:
            binary = data[at + 8:at + 8 + m]
    return Glb(gltf=gltf, binary=binary)


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation ``(3, 3)`` of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + t * (b - a)
        return q / np.linalg.norm(q)
    th = np.arccos(d)
    return (np.sin((1 - t) * th) * a + np.sin(t * th) * b) / np.sin(th)


def node_trs(node: dict) -> dict:
    """A node's ``translation``, ``rotation``, ``scale`` (defaults where absent)."""
    return {"translation": np.asarray(node.get("translation", [0, 0, 0]), np.float64),
            "rotation": np.asarray(node.get("rotation", [0, 0, 0, 1]), np.float64),
            "scale": np.asarray(node.get("scale", [1, 1, 1]), np.float64)}


def animated_trs(glb: Glb, animation: int, time: float) -> dict[int, dict]:
    """``{node: {path: value}}`` of an animation's channels sampled at ``time`` seconds."""
    anim = glb.gltf["animations"][animation]
    out: dict[int, dict] = {}
    for ch in anim["channels"]:
        s = anim["samplers"][ch["sampler"]]
        t = glb.accessor(s["input"])[:, 0].astype(np.float64)
        v = glb.accessor(s["output"]).astype(np.float64)
        path = ch["target"]["path"]
        if s.get("interpolation", "LINEAR") not in ("LINEAR", "STEP"):
            raise ValueError(f"animation {animation}: interpolation {s['interpolation']} not read here")
        if path == "weights":  # K x M scalars, key-major
            v = v.reshape(len(t), -1)
        k = int(np.clip(np.searchsorted(t, time, side="right") - 1, 0, len(t) - 1))
        if time <= t[0] or k == len(t) - 1 or s.get("interpolation") == "STEP":
            value = v[0] if time <= t[0] else v[k]
        else:
            u = (time - t[k]) / (t[k + 1] - t[k])
            value = _slerp(v[k], v[k + 1], u) if path == "rotation" else (1 - u) * v[k] + u * v[k + 1]
        out.setdefault(ch["target"]["node"], {})[path] = value
    return out


def world_matrices(glb: Glb, animation: int | None = None, time: float = 0.0) -> np.ndarray:
    """Every node's world matrix ``(N, 4, 4)`` (the scene's roots down), at ``time`` of ``animation``."""
    nodes = glb.gltf["nodes"]
    moved = animated_trs(glb, animation, time) if animation is not None else {}
    local = np.zeros((len(nodes), 4, 4))
    for i, n in enumerate(nodes):
        if "matrix" in n:
            local[i] = np.asarray(n["matrix"], np.float64).reshape(4, 4).T
            continue
        trs = node_trs(n)
        trs.update({k: v for k, v in moved.get(i, {}).items() if k != "weights"})
        m = np.eye(4)
        m[:3, :3] = quaternion_matrix(trs["rotation"]) * trs["scale"][None]
        m[:3, 3] = trs["translation"]
        local[i] = m
    world = np.full_like(local, np.nan)

    def visit(i: int, parent: np.ndarray) -> None:
        world[i] = parent @ local[i]
        for c in nodes[i].get("children", []):
            visit(c, world[i])

    for r in glb.gltf["scenes"][glb.gltf.get("scene", 0)]["nodes"]:
        visit(r, np.eye(4))
    return world


def morph_weights(glb: Glb, node: int, animation: int | None = None, time: float = 0.0) -> np.ndarray:
    """(M,) morph weights of node ``node``'s mesh at ``time``: the animation's ``weights`` channel, else the
    node's ``weights``, else the mesh's, else zeros (the specification's order)."""
    n = glb.gltf["nodes"][node]
    mesh = glb.gltf["meshes"][n["mesh"]]
    count = len(mesh["primitives"][0].get("targets", []))
    w = np.asarray(n.get("weights", mesh.get("weights", [0.0] * count)), np.float64)
    if animation is not None:
        w = animated_trs(glb, animation, time).get(node, {}).get("weights", w)
    if len(w) != count:
        raise ValueError(f"node {n.get('name', node)!r}: {len(w)} morph weights for {count} targets")
    return np.asarray(w, np.float64)


def skinned_positions(glb: Glb, mesh_node: str, animation: int | None = None, time: float = 0.0
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The named mesh node's vertices ``(V, 3)`` as a viewer shows them (morph targets blended by
    :func:`morph_weights`, then skinned when the node has a skin, else its world transform applied) and
    its faces ``(F, 3)``."""
    i = glb.node_index(mesh_node)
    node = glb.gltf["nodes"][i]
    prim = glb.gltf["meshes"][node["mesh"]]["primitives"][0]
    pos = glb.accessor(prim["attributes"]["POSITION"]).astype(np.float64)
    for w, target in zip(morph_weights(glb, i, animation, time), prim.get("targets", [])):
        if "POSITION" in target and w != 0.0:
            pos = pos + w * glb.accessor(target["POSITION"]).astype(np.float64)
    faces = glb.accessor(prim["indices"]).reshape(-1, 3).astype(np.int64)
    world = world_matrices(glb, animation, time)
    if "skin" not in node:
        return pos @ world[i, :3, :3].T + world[i, :3, 3], faces
    skin = glb.gltf["skins"][node["skin"]]
    ibm = glb.accessor(skin["inverseBindMatrices"]).astype(np.float64)
    joint_mats = world[np.asarray(skin["joints"])] @ ibm  # (J, 4, 4)
    j = glb.accessor(prim["attributes"]["JOINTS_0"]).astype(np.int64)
    w = glb.accessor(prim["attributes"]["WEIGHTS_0"]).astype(np.float64)
    blended = np.einsum("vk,vkab->vab", w, joint_mats[j])
    return np.einsum("vab,vb->va", blended[:, :3, :3], pos) + blended[:, :3, 3], faces
