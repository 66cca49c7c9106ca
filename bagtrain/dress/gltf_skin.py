"""A rigged glTF scene of the body's skeleton and skinned meshes (the body, the dressed layers).

The skeleton
------------
One node per body joint (anny's bone names; SMPL-X's joint names), parented as in the model,
under a ``skeleton`` node. A joint's bind matrix is a translation to its head on the rest (bind)
body, so its inverse bind matrix is ``translate(-head)``; the joint's world matrix in a pose is
``G_j @ translate(head_j)`` with ``G_j`` the model's rest->posed LBS transform
(:attr:`bagdata.body.BodyOutput.joint_transforms`), and glTF's joint matrix
``world_j @ inverseBind_j`` is then ``G_j`` itself. The meshes hold their **rest** vertices; the
joint nodes hold the input pose, so a glTF viewer shows the body as it was dressed, and a pose
from the toolkit's family (any arm angle) gives exactly the toolkit's own LBS.

Influences
----------
glTF skins carry four joints a vertex (``JOINTS_0``/``WEIGHTS_0``). :func:`reduce_influences`
keeps four per vertex without changing the toolkit's poses: joints that move together in every
pose of the family (:func:`joint_groups`: the same transform in each) form a group; each vertex
keeps the strongest joint of each of its groups (the strongest groups first), fills the free slots
with its strongest other joints, and the group's total weight is spread over the joints it kept.
LBS over the family is unchanged wherever a vertex touches at most four groups (every vertex of
anny under the arm family: its T-to-A poses move the two arm subtrees rigidly). An animator who
bends one joint of a group sees the other joints' share follow it.

The clip
--------
``animation`` (optional): the joints' local translation and rotation at key poses (the input pose
to the A-pose by default), linear keys; only the joints that move get channels.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bagdata.geometry import as_float64, vertex_normals
from bagdata.io import write_atomic
from bagtrain.dress.gltf_writer import GlbBuilder


@dataclass(frozen=True, eq=False)
class Skeleton:
    """names, parents (-1 the root; parents precede children) and rest joint heads ``(J, 3)``,
    metres, world frame."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    rest_heads: np.ndarray

    def __post_init__(self):
        j = len(self.names)
        if len(self.parents) != j or np.shape(self.rest_heads) != (j, 3):
            raise ValueError(f"skeleton: {j} names, {len(self.parents)} parents, heads {np.shape(self.rest_heads)}")
        if any(not -1 <= p < i for i, p in enumerate(self.parents)):
            raise ValueError("skeleton: every parent must precede its joint (-1 for a root)")

    def inverse_bind(self) -> np.ndarray:
        """``(J, 4, 4)`` world -> joint at the bind pose: ``translate(-head)``."""
        m = np.tile(np.eye(4), (len(self.names), 1, 1))
        m[:, :3, 3] = -np.asarray(self.rest_heads)
        return m

    def world(self, transforms: np.ndarray) -> np.ndarray:
        """Joint world matrices ``(J, 4, 4)`` of a pose: ``transforms (J, 4, 4)`` rest -> posed, rigid."""
        bind = np.linalg.inv(self.inverse_bind())
        return np.asarray(transforms, np.float64) @ bind

    def local_trs(self, transforms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each joint's local translation ``(J, 3)`` and rotation quaternion ``(J, 4)`` (x, y, z, w)
        relative to its parent, for a pose ``transforms (J, 4, 4)``."""
        world = self.world(transforms)
        parent = np.stack([world[p] if p >= 0 else np.eye(4) for p in self.parents])
        local = np.linalg.inv(parent) @ world
        return local[:, :3, 3], matrix_quaternion(local[:, :3, :3])


def skeleton_from_body(body_model, out, index: int = 0) -> Skeleton:
    """The skeleton of body ``index`` of a :class:`~bagdata.body.BodyOutput`: rest heads are the
    posed heads taken back through each joint's own transform."""
    g = as_float64(out.joint_transforms[index])
    heads = as_float64(out.joints[index])
    hh = np.concatenate([heads, np.ones((len(heads), 1))], 1)
    rest = np.linalg.solve(g, hh[..., None])[:, :3, 0]
    return Skeleton(names=tuple(body_model.joint_names), parents=tuple(int(p) for p in body_model.joint_parents),
                    rest_heads=rest)


def matrix_quaternion(rot: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(N, 4)`` (x, y, z, w, w >= 0) of rotation matrices ``(N, 3, 3)``."""
    r = np.asarray(rot, np.float64).reshape(-1, 3, 3)
    q = np.zeros((len(r), 4))
    tr = np.trace(r, axis1=1, axis2=2)
    for n, (m, t) in enumerate(zip(r, tr)):
        if t > 0:
            s = 2.0 * np.sqrt(1.0 + t)
            q[n] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        else:
            i = int(np.argmax(np.diag(m)))
            j, k = (i + 1) % 3, (i + 2) % 3
            s = 2.0 * np.sqrt(max(1.0 + m[i, i] - m[j, j] - m[k, k], 1e-300))
            q[n, i] = 0.25 * s
            q[n, j] = (m[j, i] + m[i, j]) / s
            q[n, k] = (m[k, i] + m[i, k]) / s
            q[n, 3] = (m[k, j] - m[j, k]) / s
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.where(q[:, 3:] < 0, -1.0, 1.0)


def joint_groups(transforms: np.ndarray, tolerance: float = 1e-9) -> np.ndarray:
    """Group labels ``(J,)``: joints whose transforms agree (within ``tolerance``) in every pose of
    ``transforms (P, J, 4, 4)`` share a label."""
    t = np.asarray(transforms, np.float64)
    if t.ndim != 4 or t.shape[2:] != (4, 4):
        raise ValueError(f"transforms must be (P, J, 4, 4), got {t.shape}")
    labels = np.full(t.shape[1], -1)
    for j in range(t.shape[1]):
        if labels[j] >= 0:
            continue
        same = np.abs(t - t[:, j:j + 1]).max(axis=(0, 2, 3)) <= tolerance
        labels[same & (labels < 0)] = j
    return labels


def reduce_influences(weights: np.ndarray, groups: np.ndarray, max_influences: int) -> np.ndarray:
    """Weights ``(N, J)`` with at most ``max_influences`` non-zero per row, rows summing to 1, each
    group's (``groups (J,)``) total kept where a row touches at most ``max_influences`` groups
    (see the module docstring)."""
    w = np.clip(np.asarray(weights, np.float64), 0, None)
    groups = np.asarray(groups)
    if w.ndim != 2 or groups.shape != (w.shape[1],) or max_influences < 1:
        raise ValueError(f"weights (N, J) with groups (J,) and max_influences >= 1 expected, got {w.shape}, "
                         f"{groups.shape}, {max_influences}")
    k = min(int(max_influences), w.shape[1])
    out = np.zeros_like(w)
    labels, inverse = np.unique(groups, return_inverse=True)
    totals = np.zeros((len(w), len(labels)))
    np.add.at(totals.T, inverse, w.T)
    for n in np.flatnonzero((w > 0).sum(1) > k):
        row = w[n]
        order = np.argsort(-row)
        keep: list[int] = []
        for g in np.argsort(-totals[n]):  # the strongest joint of each group, strongest groups first
            if totals[n, g] <= 0 or len(keep) == k:
                break
            members = order[inverse[order] == g]
            keep.append(int(members[0]))
        for j in order:
            if len(keep) == k or row[j] <= 0:
                break
            if j not in keep:
                keep.append(int(j))
        keep_a = np.asarray(keep)
        kept_sum = np.zeros(len(labels))
        np.add.at(kept_sum, inverse[keep_a], row[keep_a])
        g = inverse[keep_a]
        out[n, keep_a] = row[keep_a] * totals[n, g] / np.maximum(kept_sum[g], 1e-300)
    small = (w > 0).sum(1) <= k
    out[small] = w[small]
    s = out.sum(1, keepdims=True)
    if np.any(s <= 0):
        raise ValueError(f"weights: {int((s <= 0).sum())} rows have no positive weight")
    return out / s


def top_influences(weights: np.ndarray, count: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """The ``count`` strongest joints ``(N, count)`` and their weights ``(N, count)`` (renormalised;
    unused slots: joint 0, weight 0)."""
    w = np.asarray(weights, np.float64)
    if w.shape[1] < count:
        w = np.concatenate([w, np.zeros((len(w), count - w.shape[1]))], 1)
    idx = np.argsort(-w, axis=1, kind="stable")[:, :count]
    val = np.take_along_axis(w, idx, 1)
    if np.any((w > 0).sum(1) > count):
        raise ValueError(f"weights: some rows have more than {count} influences; reduce_influences first")
    val = val / val.sum(1, keepdims=True)
    idx = np.where(val > 0, idx, 0)
    return idx.astype(np.uint16), val.astype(np.float32)


@dataclass(frozen=True, eq=False)
class SkinnedMesh:
    """One skinned mesh: rest vertices ``(V, 3)`` metres, faces ``(F, 3)``, weights ``(V, J)`` (at
    most 4 non-zero), vertex colours ``(V, 3)`` in 0..1 or None, a base colour ``(3,)``, and
    optionally UVs ``(V, 2)`` with a PNG base-colour texture (the vertex colours then go to the
    application attribute ``_COLOR_0``: glTF's COLOR_0 would multiply the texture); ``morph_targets``
    ``(M, V, 3)`` bind-space position deltas (pose correctives, :mod:`bagtrain.dress.pose_correctives`)
    named ``target_names``, driven by the clip's ``morph_weights``."""

    name: str
    rest_vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    colors: np.ndarray | None = None
    base_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    uv: np.ndarray | None = None
    texture_png: bytes | None = None
    morph_targets: np.ndarray | None = None
    target_names: tuple[str, ...] | None = None



def rigged_glb(skeleton: Skeleton, meshes: list[SkinnedMesh], pose: np.ndarray,
               clip: tuple[np.ndarray, np.ndarray] | None = None, clip_name: str = "to_a_pose",
               generator: str = "BAG toolkit bag-dress", morph_weights: np.ndarray | None = None) -> bytes:
    """GLB bytes: the skeleton posed by ``pose (J, 4, 4)`` (rest -> posed), the meshes skinned to it,
    and optionally ``clip = (times (K,), transforms (K, J, 4, 4))`` as an animation, with
    ``morph_weights (K, M)`` driving the M morph targets of every mesh that has them."""
    b = GlbBuilder(generator)
    t, q = skeleton.local_trs(pose)
    first = len(b.gltf["nodes"])
    children = [[] for _ in skeleton.names]
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            children[p].append(first + j + 1)
    root = b.node("skeleton", children=[first + j + 1 for j, p in enumerate(skeleton.parents) if p < 0], root=True)
    joints = [b.node(name, children=children[j], translation=t[j], rotation=q[j])
              for j, name in enumerate(skeleton.names)]
    skin = b.skin("body_skin", joints, skeleton.inverse_bind(), root)
    morphed = []  # (node, number of targets)
    for m in meshes:
        ji, jw = top_influences(m.weights, 4)
        n = vertex_normals(m.rest_vertices, m.faces)
        n[np.linalg.norm(n, axis=1) == 0] = (0.0, 1.0, 0.0)
        tex = b.texture(m.texture_png, f"{m.name}_base_color") if m.texture_png is not None else None
        mat = b.material(m.name, (*m.base_color, 1.0), texture=tex)
        names = None if m.target_names is None else list(m.target_names)
        mesh = b.mesh(m.name, m.rest_vertices, m.faces, material=mat, normals=n, colors=m.colors, uv=m.uv,
                      joints=ji, weights=jw, color_attribute="COLOR_0" if tex is None else "_COLOR_0",
                      targets=m.morph_targets, target_names=names)
        node = b.node(m.name, mesh=mesh, skin=skin, root=True)
        if m.morph_targets is not None:
            morphed.append((node, len(m.morph_targets)))
    if morphed and (clip is None or morph_weights is None):
        raise ValueError("meshes with morph targets need a clip and its morph_weights")
    if clip is not None:
        times, transforms = clip
        keys = [skeleton.local_trs(g) for g in transforms]
        kt = np.stack([k[0] for k in keys], 1)  # (J, K, 3)
        kq = np.stack([k[1] for k in keys], 1)  # (J, K, 4)
        for j in range(1, kq.shape[1]):  # the shorter way round between keys
            flip = (kq[:, j] * kq[:, j - 1]).sum(-1) < 0
            kq[flip, j] *= -1
        channels = []
        for j in range(len(skeleton.names)):
            if np.abs(kt[j] - kt[j, :1]).max() > 1e-9:
                channels.append((joints[j], "translation", times, kt[j]))
            if np.abs(kq[j] - kq[j, :1]).max() > 1e-9:
                channels.append((joints[j], "rotation", times, kq[j]))
        for node, count in morphed:
            mw = np.asarray(morph_weights, np.float64)
            if mw.shape != (len(times), count):
                raise ValueError(f"morph_weights must be ({len(times)}, {count}) for the clip's keys, got {mw.shape}")
            channels.append((node, "weights", times, mw))
        if channels:
            b.animation(clip_name, channels)
    return b.to_bytes()


def write_rigged_glb(path: str | Path, skeleton: Skeleton, meshes: list[SkinnedMesh], pose: np.ndarray,
                     clip: tuple[np.ndarray, np.ndarray] | None = None, morph_weights: np.ndarray | None = None) -> Path:
    """:func:`rigged_glb` written atomically to ``path``."""
    return write_atomic(path, rigged_glb(skeleton, meshes, pose, clip, morph_weights=morph_weights))
