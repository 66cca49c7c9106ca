"""A synthetic SMPL-X model file with the exact layout of the real ones, built by the test suite.

Geometry: a capsule-free stick figure in the SMPL-X frame (Y up, facing +Z, +X left) whose 55 joints
sit at human-like places, with a closed tube (rings of vertices, capped ends, outward faces) around
every bone (rigidly skinned to the bone's parent joint), so signed distances to it are defined. V = 10,475 like the real model (``smplx`` hard-codes vertex ids up to 9,929).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
           20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
           21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53]
NUM_VERTS = 10475


def joint_positions() -> np.ndarray:
    """(55, 3) T-pose joint positions, metres, pelvis near the origin."""
    j = np.zeros((55, 3))
    base = {0: (0, 0, 0), 1: (0.09, -0.08, 0), 2: (-0.09, -0.08, 0), 3: (0, 0.1, -0.01),
            4: (0.1, -0.48, 0.01), 5: (-0.1, -0.48, 0.01), 6: (0, 0.23, 0), 7: (0.1, -0.88, -0.03),
            8: (-0.1, -0.88, -0.03), 9: (0, 0.29, 0.01), 10: (0.11, -0.94, 0.1), 11: (-0.11, -0.94, 0.1),
            12: (0, 0.5, -0.01), 13: (0.07, 0.42, 0), 14: (-0.07, 0.42, 0), 15: (0, 0.58, 0.03),
            16: (0.18, 0.45, -0.01), 17: (-0.18, 0.45, -0.01), 18: (0.44, 0.45, -0.02),
            19: (-0.44, 0.45, -0.02), 20: (0.69, 0.45, -0.01), 21: (-0.69, 0.45, -0.01),
            22: (0, 0.56, 0.05), 23: (0.03, 0.64, 0.09), 24: (-0.03, 0.64, 0.09)}
    for k, v in base.items():
        j[k] = v
    for side, wrist, first in ((1, 20, 25), (-1, 21, 40)):
        for finger in range(5):
            for seg in range(3):
                idx = first + finger * 3 + seg
                j[idx] = j[wrist] + (side * (0.04 + 0.025 * seg), 0.0, 0.03 - 0.015 * finger)
    return j


def make_synthetic_smplx(folder: Path, gender: str = "NEUTRAL", seed: int = 0) -> Path:
    """Write ``SMPLX_<gender>.npz`` into ``folder`` and return its path."""
    rng = np.random.default_rng(seed)
    joints = joint_positions()
    bones = [(PARENTS[c], c) for c in range(1, 55)]
    per_bone = (NUM_VERTS - 55) // len(bones)
    ring, rows = 8, per_bone // 8
    verts, faces, owner = [], [], []
    for b, (p, c) in enumerate(bones):
        a, e = joints[p], joints[c]
        axis = e - a
        length = np.linalg.norm(axis) + 1e-9
        u = axis / length
        ref = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        v1 = np.cross(u, ref); v1 /= np.linalg.norm(v1)
        v2 = np.cross(u, v1)
        radius = 0.02 + 0.03 * (c < 22)
        start = len(verts)
        for r in range(rows):
            t = (r + 0.5) / rows
            for k in range(ring):
                ang = 2 * np.pi * k / ring
                verts.append(a + t * axis + radius * (np.cos(ang) * v1 + np.sin(ang) * v2))
                owner.append(p)
        for r in range(rows - 1):
            for k in range(ring):
                i0 = start + r * ring + k
                i1 = start + r * ring + (k + 1) % ring
                faces += [(i0, i1, i0 + ring), (i1, i1 + ring, i0 + ring)]
        end = start + (rows - 1) * ring  # caps (fans over the end rings): each tube is a closed, outward surface
        faces += [(start, start + k + 1, start + k) for k in range(1, ring - 1)]
        faces += [(end, end + k, end + k + 1) for k in range(1, ring - 1)]
    # One vertex exactly at each joint, skinned to the joint's parent, regressed one-hot.
    joint_vertex = []
    for jn in range(55):
        joint_vertex.append(len(verts))
        verts.append(joints[jn])
        owner.append(max(PARENTS[jn], 0))
    while len(verts) < NUM_VERTS:  # pad with points at the pelvis
        verts.append(joints[0] + rng.normal(0, 0.01, 3))
        owner.append(0)
    v = np.asarray(verts)
    weights = np.zeros((NUM_VERTS, 55))
    weights[np.arange(NUM_VERTS), owner] = 1.0
    reg = np.zeros((55, NUM_VERTS))
    reg[np.arange(55), joint_vertex] = 1.0
    shapedirs = np.zeros((NUM_VERTS, 3, 20))
    shapedirs[:, :, 0] = 0.05 * (v - v.mean(0))  # beta0 scales the figure
    shapedirs[:, 1, 1] = 0.03 * v[:, 1]  # beta1 stretches it vertically
    shapedirs[:, :, 2:] = rng.normal(0, 1e-3, (NUM_VERTS, 3, 18))
    posedirs = rng.normal(0, 1e-4, (NUM_VERTS, 3, 486))
    kintree = np.stack([np.array([2**32 - 1] + PARENTS[1:], dtype=np.int64), np.arange(55)]).astype(np.int64)
    path = Path(folder) / f"SMPLX_{gender.upper()}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, v_template=v, f=np.asarray(faces, dtype=np.int64), shapedirs=shapedirs, posedirs=posedirs,
             J_regressor=reg, weights=weights, kintree_table=kintree,
             hands_componentsl=np.eye(45), hands_componentsr=np.eye(45),
             hands_meanl=rng.normal(0, 0.1, 45), hands_meanr=rng.normal(0, 0.1, 45),
             lmk_faces_idx=np.arange(51, dtype=np.int64), lmk_bary_coords=np.full((51, 3), 1 / 3))
    return path
