"""A synthetic photo made by the toolkit itself (route (a)'s oracle): the synthetic SMPL-X body
(tests/synthetic_smplx.py) wearing a "shirt" - its torso tubes pushed 1.5 cm out along the normals,
red - seen by a pinhole camera with known intrinsics, and the same shirt on the rig's re-posed body.
Both pictures are ray cast (trimesh), independent of the route's resampling."""

from __future__ import annotations

import numpy as np
import trimesh

from bagdata.geometry import vertex_normals

#: joints whose tubes the shirt covers (pelvis, the spine, the collars, the hips' upper ends)
SHIRT_JOINTS = (0, 3, 6, 9)
SHIRT_RGB, BODY_RGB = (0.8, 0.1, 0.1), (0.75, 0.75, 0.75)


def shirt_faces(model) -> np.ndarray:
    """Faces of the body whose three vertices are skinned to :data:`SHIRT_JOINTS`."""
    owner = model.skinning_weights.numpy().argmax(1)
    faces = model.skin_faces.numpy()
    return faces[np.isin(owner[faces], SHIRT_JOINTS).all(1)]


def dressed(vertices: np.ndarray, faces: np.ndarray, shirt: np.ndarray, offset: float = 0.015):
    """(vertices, faces, shirt_face_mask) of the body plus the shirt pushed ``offset`` m out along the normals."""
    n = vertex_normals(vertices, faces)
    used = np.unique(shirt)
    remap = -np.ones(len(vertices), np.int64)
    remap[used] = np.arange(len(used)) + len(vertices)
    v = np.concatenate([vertices, vertices[used] + offset * n[used]])
    f = np.concatenate([faces, remap[shirt]])
    return v, f, np.r_[np.zeros(len(faces), bool), np.ones(len(shirt), bool)]


def pinhole_photo(vertices: np.ndarray, faces: np.ndarray, shirt_mask: np.ndarray, K: np.ndarray,
                  size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Ray cast a camera-frame scene (OpenCV: x right, y down, z forward) through every pixel centre
    (integer coordinates) -> (photo (H, W, 3) float on white, shirt mask (H, W) bool)."""
    w, h = size
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    d = np.stack([cols.ravel(), rows.ravel(), np.ones(w * h)], -1) @ np.linalg.inv(K).T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    tri, ray = mesh.ray.intersects_id(np.zeros_like(d), d, multiple_hits=False)
    photo = np.ones((w * h, 3))
    shade = np.abs((mesh.face_normals[tri] * d[ray]).sum(1))[:, None]
    color = np.where(shirt_mask[tri][:, None], SHIRT_RGB, BODY_RGB)
    photo[ray] = color * (0.4 + 0.6 * shade)
    mask = np.zeros(w * h, bool)
    mask[ray] = shirt_mask[tri]
    return photo.reshape(h, w, 3), mask.reshape(h, w)
