"""SMPL-X from user-supplied model files, posed with the ``smplx`` package's LBS.

The model files (``SMPLX_NEUTRAL.npz``, ``SMPLX_MALE.npz``, ``SMPLX_FEMALE.npz``) are licensed by
MPI and cannot ship here: download them from the SMPL-X site and point ``body.model_dir`` at their
folder. anny (``body=anny``) is the free default. Files are read with ``np.load(allow_pickle=False)``
- nothing is unpickled.

SMPL-X's frame is already the world frame (Y up, facing +Z, +X = left); its zero pose is the
T-pose. The T-to-A family rotates ``body_pose[15]`` (left shoulder) and ``body_pose[16]`` (right
shoulder) about +Z by -/+ ``lambda * 45`` degrees. Hands take the model's mean hand pose unless
``flat_hands``; jaw, eyes and expression are zero.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np
import torch

from bagdata.body.base import BodyModel, NativeOutput

#: Arrays a SMPL-X model file must hold, with their expected shapes (V = vertices, F = faces).
REQUIRED_KEYS = ("v_template", "f", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table",
                 "hands_componentsl", "hands_componentsr", "hands_meanl", "hands_meanr")
NUM_JOINTS = 55
L_SHOULDER, R_SHOULDER, L_ELBOW, R_ELBOW = 16, 17, 18, 19
GENDERS = ("neutral", "male", "female")
_FINGERS = tuple(f"{f}{k}" for f in ("index", "middle", "pinky", "ring", "thumb") for k in (1, 2, 3))
#: SMPL-X's 55 joint names in the model's joint order (body, jaw and eyes, then the left and right hands).
JOINT_NAMES = ("pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
               "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
               "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "jaw",
               "left_eye_smplhf", "right_eye_smplhf", *(f"left_{f}" for f in _FINGERS),
               *(f"right_{f}" for f in _FINGERS))


def load_smplx_arrays(path: Path) -> dict[str, np.ndarray]:
    """Read and check a SMPL-X ``.npz`` without unpickling anything."""
    if not path.is_file():
        raise FileNotFoundError(
            f"SMPL-X model file {path} not found. Download SMPLX_NEUTRAL/MALE/FEMALE.npz from the "
            f"SMPL-X website (registration required) into {path.parent}, or use the free default body=anny."
        )
    size = path.stat().st_size
    if size == 0:
        raise ValueError(f"SMPL-X model file {path} is empty (0 bytes): download it again from the SMPL-X website")
    with open(path, "rb") as fh:
        if fh.read(4) != b"PK\x03\x04":
            raise ValueError(f"SMPL-X model file {path} ({size} bytes) is not an .npz (no zip header): use the "
                             f".npz files of the SMPL-X download")
    try:
        with np.load(path, allow_pickle=False) as data:
            if not hasattr(data, "files"):
                raise ValueError(f"SMPL-X model file {path} holds one array, not the arrays of an .npz model")
            arrays = {k: data[k] for k in data.files}
    except ValueError as exc:
        if "pickle" in str(exc).lower():
            raise ValueError(f"{path}: holds pickled objects; re-save it with numeric arrays only ({exc})") from exc
        raise ValueError(f"SMPL-X model file {path} is not a readable .npz ({exc})") from exc
    except (OSError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"SMPL-X model file {path} ({size} bytes) is not a readable .npz "
                         f"({type(exc).__name__}: {exc}); download it again") from exc
    missing = [k for k in REQUIRED_KEYS if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing arrays {missing}")
    n_v = arrays["v_template"].shape[0]
    expect = {"v_template": (n_v, 3), "weights": (n_v, NUM_JOINTS), "J_regressor": (NUM_JOINTS, n_v),
              "kintree_table": (2, NUM_JOINTS)}
    for key, shape in expect.items():
        if arrays[key].shape != shape:
            raise ValueError(f"{path}: {key} has shape {arrays[key].shape}, expected {shape}")
    if arrays["shapedirs"].shape[:2] != (n_v, 3):
        raise ValueError(f"{path}: shapedirs has shape {arrays['shapedirs'].shape}, expected ({n_v}, 3, K)")
    if arrays["posedirs"].shape != (n_v, 3, (NUM_JOINTS - 1) * 9):
        raise ValueError(f"{path}: posedirs has shape {arrays['posedirs'].shape}, expected ({n_v}, 3, 486)")
    check_smplx_topology(arrays, path)
    return arrays


def check_smplx_topology(arrays: dict[str, np.ndarray], path: Path) -> None:
    """Raise a ValueError naming the file and the array when the kinematic tree, the faces or the
    numbers of a SMPL-X model (arrays of the shapes :func:`load_smplx_arrays` checked) are wrong:

    kintree_table: (2, 55) integer, row 0 the parents; every joint but the root has an earlier joint as
    its parent (the order skinning walks the tree in). f: (F, 3) integer vertex indices in [0, V), F > 0.
    v_template, shapedirs, posedirs, J_regressor, weights: finite numbers.
    """
    where = f"SMPL-X model file {path}"
    tree = arrays["kintree_table"]
    if not np.issubdtype(tree.dtype, np.integer):
        raise ValueError(f"{where}: kintree_table holds {tree.dtype} values, not the joints' integer indices")
    parents = tree[0].astype(np.int64)
    bad = [j for j in range(1, NUM_JOINTS) if not 0 <= parents[j] < j]
    if bad:
        j = bad[0]
        raise ValueError(f"{where}: kintree_table is not a kinematic tree: joint {j} ({JOINT_NAMES[j]}) has parent "
                         f"{int(parents[j])}, expected an earlier joint (0..{j - 1}); {len(bad)} joints are wrong")
    faces, n_v = arrays["f"], arrays["v_template"].shape[0]
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
        raise ValueError(f"{where}: f (the faces) has shape {faces.shape}, expected (F, 3) with F > 0")
    if not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"{where}: f (the faces) holds {faces.dtype} values, not integer vertex indices")
    if faces.min() < 0 or faces.max() >= n_v:
        out = int(np.count_nonzero((faces < 0) | (faces >= n_v)))
        raise ValueError(f"{where}: f (the faces) indexes vertices {int(faces.min())}..{int(faces.max())}; the "
                         f"model has {n_v} (0..{n_v - 1}): {out} indices are out of range")
    for key in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights"):
        a = arrays[key]
        if not np.issubdtype(a.dtype, np.number) or not np.isfinite(a).all():
            what = f"{a.dtype} values" if not np.issubdtype(a.dtype, np.number) else \
                f"{int(np.count_nonzero(~np.isfinite(a)))} non-finite values"
            raise ValueError(f"{where}: {key} holds {what}")


class SMPLXBody(BodyModel):
    """SMPL-X with ``num_betas`` shape coefficients (betas); mean shape = zeros."""

    name = "smplx"

    def __init__(self, model_dir: str | Path, gender: str = "neutral", num_betas: int = 10,
                 flat_hands: bool = False) -> None:
        super().__init__()
        if gender not in GENDERS:
            raise ValueError(f"gender must be one of {GENDERS}, got {gender!r}")
        path = Path(model_dir).expanduser() / f"SMPLX_{gender.upper()}.npz"
        arrays = load_smplx_arrays(path)
        if not 1 <= num_betas <= arrays["shapedirs"].shape[2]:
            raise ValueError(f"num_betas must be in 1..{arrays['shapedirs'].shape[2]}, got {num_betas}")
        self.dtype = torch.float64
        t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64))  # noqa: E731
        self.v_template = t(arrays["v_template"])
        self.shapedirs = t(arrays["shapedirs"][:, :, :num_betas])
        self.posedirs = t(arrays["posedirs"]).reshape(-1, arrays["posedirs"].shape[2]).T.contiguous()
        self.J_regressor = t(arrays["J_regressor"])
        self.parents = torch.as_tensor(arrays["kintree_table"][0].astype(np.int64))
        self.parents[0] = -1
        self.faces = torch.as_tensor(arrays["f"].astype(np.int64))
        self.skinning_weights = t(arrays["weights"])
        if flat_hands:
            self.hand_mean = torch.zeros(90, dtype=self.dtype)
        else:
            self.hand_mean = torch.cat([t(arrays["hands_meanl"]), t(arrays["hands_meanr"])])
        self.shape_labels = tuple(f"beta{i}" for i in range(num_betas))
        self.joint_names = JOINT_NAMES
        self.joint_parents = tuple(int(p) for p in self.parents.tolist())
        self.skin_vertex_mask = torch.ones(self.v_template.shape[0], dtype=torch.bool)
        self.root_joint = 0
        self.arm_joints = ((L_SHOULDER, L_ELBOW), (R_SHOULDER, R_ELBOW))

    def default_shape(self) -> torch.Tensor:
        return torch.zeros(self.num_shape, dtype=self.dtype)

    def full_pose(self, arm_lambda: torch.Tensor | None, batch: int) -> torch.Tensor:
        """Axis-angle pose ``(B, 55, 3)``: zero everywhere but the hands and the shoulders."""
        pose = torch.zeros(batch, NUM_JOINTS, 3, dtype=self.dtype)
        if arm_lambda is None:
            return pose
        pose[:, 25:55] = self.hand_mean.reshape(30, 3)
        angle = arm_lambda * math.radians(45.0)
        pose[:, L_SHOULDER, 2] = -angle
        pose[:, R_SHOULDER, 2] = angle
        return pose

    def _native_forward(self, shape: torch.Tensor, arm_lambda: torch.Tensor | None) -> NativeOutput:
        from smplx.lbs import lbs as smplx_lbs

        batch = shape.shape[0]
        pose = self.full_pose(arm_lambda, batch).reshape(batch, -1)
        verts, joints = smplx_lbs(shape, pose, self.v_template, self.shapedirs, self.posedirs,
                                  self.J_regressor, self.parents, self.skinning_weights, pose2rot=True)
        # Rest (zero-pose) vertices of the same shapes and the transforms from them to the posed.
        zero = torch.zeros_like(pose)
        rest, rest_joints = smplx_lbs(shape, zero, self.v_template, self.shapedirs, self.posedirs,
                                      self.J_regressor, self.parents, self.skinning_weights, pose2rot=True)
        transforms = self._joint_transforms(pose, rest_joints)
        return NativeOutput(vertices=verts, rest_vertices=rest, joints=joints, joint_transforms=transforms)

    def _joint_transforms(self, pose: torch.Tensor, rest_joints: torch.Tensor) -> torch.Tensor:
        from smplx.lbs import batch_rigid_transform, batch_rodrigues

        batch = pose.shape[0]
        rot = batch_rodrigues(pose.reshape(-1, 3)).reshape(batch, NUM_JOINTS, 3, 3)
        _, rel = batch_rigid_transform(rot, rest_joints, self.parents, dtype=self.dtype)
        return rel
