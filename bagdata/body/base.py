"""The body-model interface: shape parameters + a T-to-A arm pose -> a posed mesh in the world frame.

Frames, units and the canonical body are defined in :mod:`bagdata.conventions`. Each implementation
converts its native frame to the world frame once, on load, and only has to provide
:meth:`BodyModel._native_forward`; placement on the ground, canonical coordinates and the output
dataclass are shared here.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import torch

from bagdata import conventions as C
from bagdata.geometry import transform_points


@dataclass(frozen=True)
class BodyParams:
    """One body: which model, its shape parameters and its arm pose (0 = T-pose, 1 = A-pose)."""

    model: str
    shape: tuple[float, ...]
    arm_lambda: float

    def to_dict(self) -> dict:
        return {"model": self.model, "shape": list(self.shape), "arm_lambda": self.arm_lambda}

    @staticmethod
    def from_dict(d: dict) -> "BodyParams":
        return BodyParams(model=str(d["model"]), shape=tuple(float(x) for x in d["shape"]),
                          arm_lambda=float(d["arm_lambda"]))


@dataclass(frozen=True, eq=False)
class BodyOutput:
    """A batch of posed bodies, metres, world frame (see :mod:`bagdata.conventions`).

    vertices: (B, V, 3) posed mesh.
    rest_vertices: (B, V, 3) the same shapes in the model's own zero (bind) pose, placed with the same
        translation as ``vertices``; ``vertices = LBS(rest_vertices, joint_transforms, weights)``
        (SMPL-X adds its pose correctives before skinning, so there it holds up to those).
    joints: (B, J, 3) posed joint (bone head) positions.
    joint_transforms: (B, J, 4, 4) per-joint rigid transforms taking rest to posed (for LBS).
    faces: (F, 3) int64, all faces; ``skin_faces`` the subset to render as the body (no helpers).
    skinning_weights: (V, J) float, rows sum to 1.
    """

    vertices: torch.Tensor
    rest_vertices: torch.Tensor
    joints: torch.Tensor
    joint_transforms: torch.Tensor
    faces: torch.Tensor
    skin_faces: torch.Tensor
    skinning_weights: torch.Tensor = field(repr=False)


@dataclass(frozen=True, eq=False)
class NativeOutput:
    """What an implementation returns before placement (world axes, model origin)."""

    vertices: torch.Tensor  # (B, V, 3)
    rest_vertices: torch.Tensor  # (B, V, 3)
    joints: torch.Tensor  # (B, J, 3)
    joint_transforms: torch.Tensor  # (B, J, 4, 4)


class BodyModel(abc.ABC):
    """Common part of every body model.

    Subclasses set ``name``, ``shape_labels``, ``joint_names``, ``joint_parents`` (each joint's parent
    index, -1 for the root; parents precede children), ``faces``, ``skin_vertex_mask``,
    ``skinning_weights``, ``arm_joints`` (left and right shoulder->elbow joint index pairs) and
    implement :meth:`_native_forward` and :meth:`default_shape`.
    """

    name: str
    shape_labels: tuple[str, ...]
    joint_names: tuple[str, ...]
    joint_parents: tuple[int, ...]
    faces: torch.Tensor  # (F, 3) int64
    skin_vertex_mask: torch.Tensor  # (V,) bool: vertices of the visible skin
    skinning_weights: torch.Tensor  # (V, J)
    root_joint: int = 0
    arm_joints: tuple[tuple[int, int], tuple[int, int]]  # ((L shoulder, L elbow), (R shoulder, R elbow))
    dtype: torch.dtype = torch.float64

    def __init__(self) -> None:
        self._canonical_xyz: torch.Tensor | None = None

    # -- to implement -----------------------------------------------------------------------
    @abc.abstractmethod
    def default_shape(self) -> torch.Tensor:
        """The mean shape, ``(S,)``."""

    @abc.abstractmethod
    def _native_forward(self, shape: torch.Tensor, arm_lambda: torch.Tensor | None) -> NativeOutput:
        """Pose in world axes without placement. ``arm_lambda=None`` means the model's zero pose."""

    # -- shared -----------------------------------------------------------------------------
    @property
    def num_shape(self) -> int:
        return len(self.shape_labels)

    @property
    def num_vertices(self) -> int:
        return int(self.skinning_weights.shape[0])

    @property
    def skin_faces(self) -> torch.Tensor:
        keep = self.skin_vertex_mask[self.faces].all(dim=1)
        return self.faces[keep]

    def forward(self, shape: torch.Tensor | None = None, arm_lambda: torch.Tensor | float | None = None,
                place: bool = True) -> BodyOutput:
        """Pose a batch of bodies.

        shape: (B, S) shape parameters (``None``: the mean shape, B = 1).
        arm_lambda: (B,) in [0, 1]: 0 = T-pose, 1 = A-pose (:data:`~bagdata.conventions.A_POSE_DEGREES`);
            ``None``: the model's own zero pose.
        place: translate so the lowest skin vertex is on y = 0 and the root joint on x = z = 0.
        """
        shape = self._check_shape(shape)
        if arm_lambda is not None:
            arm_lambda = torch.as_tensor(arm_lambda, dtype=self.dtype).reshape(-1)
            if arm_lambda.numel() == 1 and shape.shape[0] > 1:
                arm_lambda = arm_lambda.expand(shape.shape[0])
            if arm_lambda.shape[0] != shape.shape[0]:
                raise ValueError(f"arm_lambda has {arm_lambda.shape[0]} entries for {shape.shape[0]} shapes")
            if not bool(((arm_lambda >= 0) & (arm_lambda <= 1)).all()):
                raise ValueError(f"arm_lambda must lie in [0, 1], got {arm_lambda.tolist()}")
        out = self._native_forward(shape, arm_lambda)
        if place:
            offset = self._placement(out)
        else:
            offset = torch.zeros(shape.shape[0], 3, dtype=self.dtype)
        shift = torch.eye(4, dtype=self.dtype).repeat(shape.shape[0], 1, 1)
        shift[:, :3, 3] = offset
        unshift = shift.clone()
        unshift[:, :3, 3] = -offset
        transforms = shift[:, None] @ out.joint_transforms @ unshift[:, None]
        return BodyOutput(
            vertices=out.vertices + offset[:, None],
            rest_vertices=out.rest_vertices + offset[:, None],
            joints=out.joints + offset[:, None],
            joint_transforms=transforms,
            faces=self.faces,
            skin_faces=self.skin_faces,
            skinning_weights=self.skinning_weights,
        )

    __call__ = forward

    def forward_params(self, params: list[BodyParams]) -> BodyOutput:
        """Pose a list of :class:`BodyParams` of this model as one batch."""
        for p in params:
            if p.model != self.name:
                raise ValueError(f"body params for model {p.model!r} given to the {self.name!r} model")
        shape = torch.tensor([p.shape for p in params], dtype=self.dtype)
        lam = torch.tensor([p.arm_lambda for p in params], dtype=self.dtype)
        return self.forward(shape, lam)

    def canonical_xyz(self) -> torch.Tensor:
        """Per-vertex canonical coordinates ``(V, 3)`` in [0, 1]: the vertex on the canonical body
        (mean shape, A-pose, placed), normalised by :data:`~bagdata.conventions.CANONICAL_BOX`."""
        if self._canonical_xyz is None:
            out = self.forward(self.default_shape()[None], torch.tensor([C.CANONICAL_POSE_LAMBDA]))
            uvw = C.CANONICAL_BOX.normalize(out.vertices[0])
            skin = uvw[self.skin_vertex_mask]
            if bool((skin < 0).any() or (skin > 1).any()):
                raise ValueError(f"the canonical {self.name} body leaves CANONICAL_BOX: range "
                                 f"{skin.min(0).values.tolist()}..{skin.max(0).values.tolist()}")
            self._canonical_xyz = uvw
        return self._canonical_xyz

    def arm_directions(self, out: BodyOutput | NativeOutput) -> torch.Tensor:
        """Shoulder->elbow unit directions ``(B, 2, 3)`` (left, right) of a posed batch."""
        dirs = [out.joints[:, e] - out.joints[:, s] for s, e in self.arm_joints]
        d = torch.stack(dirs, 1)
        return d / d.norm(dim=-1, keepdim=True)

    def _placement(self, out: NativeOutput) -> torch.Tensor:
        lowest = out.vertices[:, self.skin_vertex_mask, 1].min(dim=1).values
        root = out.joints[:, self.root_joint]
        return torch.stack([-root[:, 0], -lowest, -root[:, 2]], dim=-1)

    def _check_shape(self, shape: torch.Tensor | None) -> torch.Tensor:
        if shape is None:
            return self.default_shape()[None].to(self.dtype)
        shape = torch.as_tensor(shape, dtype=self.dtype)
        if shape.ndim == 1:
            shape = shape[None]
        if shape.ndim != 2 or shape.shape[1] != self.num_shape:
            raise ValueError(f"{self.name} shape must be (B, {self.num_shape}) "
                             f"({', '.join(self.shape_labels)}), got {tuple(shape.shape)}")
        if not bool(torch.isfinite(shape).all()):
            raise ValueError(f"{self.name} shape parameters must be finite, got {shape.tolist()}")
        return shape


def lbs(rest_vertices: torch.Tensor, weights: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    """Linear blend skinning.

    rest_vertices: (B, N, 3); weights: (N, J) or (B, N, J); transforms: (B, J, 4, 4).
    Returns (B, N, 3).
    """
    blended = torch.einsum("...nj,bjkl->bnkl", weights, transforms)
    return transform_points(blended, rest_vertices[..., None, :])[..., 0, :]

