"""The anny body model (PyPI ``anny``: Apache-2.0 code, CC0 data in the wheel): the embedded default.

Built with ``topology="makehuman-tris"``: the 19,158-vertex MakeHuman hm08 mesh, helper shells
included, triangulated, to which MakeHuman garments are registered. Vertices below
:data:`HM08_SKIN_VERTEX_COUNT` are the skin; the helpers above it (tights, skirt, hair, joint cubes)
are kept for asset binding and never rendered as the body.

Frame: anny is Z-up facing -Y; vertices, joints and transforms are converted to the world frame
(:data:`bagdata.conventions.ANNY_TO_WORLD`) right after each forward pass.

Pose: the zero pose is anny's bind pose, an A-pose with the upper arms about 48 degrees below
horizontal. The T-to-A family rotates the ``upperarm01.L/R`` subtrees rigidly about their heads in
the arm's vertical plane so that the shoulder->elbow direction lies ``lambda * 45`` degrees below
horizontal, measured on each body's own skeleton (exact for every shape).

Shape: the six phenotypes ``gender, age, muscle, weight, height, proportions`` in [0, 1]; the mean
shape is 0.5 for each.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import torch

from bagdata import conventions as C
from bagdata.body.base import BodyModel, NativeOutput
from bagdata.geometry import arm_swing_rotation, rotation_about_point

logger = logging.getLogger(__name__)

#: hm08 vertices [0, 13380) are the skin; the helper shells follow.
HM08_SKIN_VERTEX_COUNT = 13380
ANNY_TOPOLOGY = "makehuman-tris"


class AnnyBody(BodyModel):
    """anny with the MakeHuman topology in the world frame.

    cache_dir: where anny keeps its built model data (~0.9 GB; the first build takes 1-2 minutes,
        later loads well under a second). Passed explicitly: the toolkit never reads ``ANNY_CACHE_DIR``.
    """

    name = "anny"

    def __init__(self, cache_dir: str | Path) -> None:
        super().__init__()
        import anny
        import anny.paths

        cache_dir = Path(cache_dir).expanduser()
        cache_dir.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        previous = anny.paths.get_anny_cache_path()  # anny keeps the cache folder process-wide:
        anny.paths.set_anny_cache_path(cache_dir)  # set it for this build only
        try:
            self.model = anny.Anny(topology=ANNY_TOPOLOGY)
        finally:
            anny.paths.set_anny_cache_path(previous)
        logger.info("anny model ready in %.1f s (cache %s)", time.perf_counter() - t0, cache_dir)
        self.dtype = self.model.dtype
        self.shape_labels = tuple(self.model.phenotype_labels)
        self.joint_names = tuple(self.model.bone_labels)
        self.faces = self.model.faces.to(torch.int64)
        n = int(self.model.template_vertices.shape[0])
        self.skin_vertex_mask = torch.arange(n) < HM08_SKIN_VERTEX_COUNT
        weights = torch.zeros(n, len(self.joint_names), dtype=self.dtype)
        weights.scatter_add_(1, self.model.vertex_bone_indices.long(), self.model.vertex_bone_weights.to(self.dtype))
        self.skinning_weights = weights / weights.sum(1, keepdim=True)
        self.root_joint = 0
        self.arm_joints = tuple(
            (self.joint_names.index(f"upperarm01.{s}"), self.joint_names.index(f"lowerarm01.{s}")) for s in "LR"
        )
        parents = [int(p) for p in self.model.bone_parents]
        self.joint_parents = tuple(parents)
        self._arm_subtrees = [self._subtree(parents, shoulder) for shoulder, _ in self.arm_joints]
        self._to_world = torch.as_tensor(C.ANNY_TO_WORLD, dtype=self.dtype)
        self._up_native = torch.tensor([0.0, 0.0, 1.0], dtype=self.dtype)

    @staticmethod
    def _subtree(parents: list[int], root: int) -> torch.Tensor:
        keep = [root]
        for j in range(len(parents)):  # parents precede children in anny's bone order
            if parents[j] in keep:
                keep.append(j)
        return torch.tensor(sorted(set(keep)))

    def default_shape(self) -> torch.Tensor:
        return torch.full((self.num_shape,), 0.5, dtype=self.dtype)

    def _native_forward(self, shape: torch.Tensor, arm_lambda: torch.Tensor | None) -> NativeOutput:
        pheno = {label: shape[:, i] for i, label in enumerate(self.shape_labels)}
        coeffs = self.model._get_phenotype_blendshape_coefficients(
            *self.model.get_tensor_inputs(None, pheno, None, None)[1:]
        )
        rest = self.model.get_rest_model(coeffs)
        rest_poses = rest["rest_bone_poses"]  # (B, J, 4, 4), native frame
        poses = rest_poses.clone()
        if arm_lambda is not None:
            heads = rest_poses[..., :3, 3]
            for (shoulder, elbow), subtree in zip(self.arm_joints, self._arm_subtrees):
                rot = arm_swing_rotation(heads[:, elbow] - heads[:, shoulder], arm_lambda * C.A_POSE_DEGREES,
                                         self._up_native)
                about = rotation_about_point(rot, heads[:, shoulder])  # (B, 4, 4)
                poses[:, subtree] = about[:, None] @ rest_poses[:, subtree]
        transforms, bone_poses = self.model.get_bone_transforms(poses, rest_poses, pose_parameterization="world")
        rest_vertices = rest["rest_vertices"].expand(shape.shape[0], -1, -1)
        vertices = self.model.get_skinned_vertices(rest_vertices, transforms)
        w = self._to_world
        frame = torch.eye(4, dtype=self.dtype)
        frame[:3, :3] = w
        return NativeOutput(
            vertices=vertices @ w.T,
            rest_vertices=rest_vertices @ w.T,
            joints=bone_poses[..., :3, 3] @ w.T,
            joint_transforms=frame @ transforms @ frame.T,
        )
