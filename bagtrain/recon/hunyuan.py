"""Adapter to Hunyuan3D-2mv (PyPI ``hy3dgen``, optional extra ``bag-toolkit[hunyuan]``).

The rig's views map one to one onto the pipeline's ``front/left/back/right`` inputs (see
:mod:`bagdata.conventions`). Each goes in as an RGBA PIL image with its colour composited on white
(straight alpha kept), so the pipeline's own image processor can recentre it (crop to the alpha
box, pad, resize). The output mesh lives in the model's normalised cube (about [-1, 1]^3), so the
result is returned with ``aligned=False`` for :func:`bagtrain.recon.base.align_to_views` (the Sim(3)
silhouette fit) to bring back.

Weights load from a local folder only (``<weights_dir>/<subfolder>/config.yaml`` and
``model[.<variant>].safetensors``, the layout of the ``tencent/Hunyuan3D-2mv`` repository); nothing is
downloaded. A ready pipeline object with the same call signature can be passed instead.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch
import trimesh

from bagdata import conventions as C
from bagtrain.recon.base import ReconMesh, Reconstructor, as_views

log = logging.getLogger(__name__)

_INSTALL_HINT = (
    "the hunyuan3d_mv back-end needs the optional package hy3dgen (pip install 'bag-toolkit[hunyuan]'; "
    "it also needs torchvision at run time)"
)


def views_to_pil(views: np.ndarray) -> dict:
    """Four views ``(4, H, H, 4)`` float RGBA -> ``{view name: PIL RGBA image}`` with colour on white.

    The alpha channel is kept; colour is composited on the white background, as the pipeline's
    preprocessing expects.
    """
    from PIL import Image

    views = as_views(views)
    out = {}
    for name, view in zip(C.VIEW_NAMES, views):
        rgba = np.concatenate([C.composite_on_background(view), view[..., 3:4]], -1)
        out[name] = Image.fromarray(C.to_uint8(rgba), mode="RGBA")
    return out


class Hunyuan3DMV(Reconstructor):
    """Hunyuan3D-2mv shape generation from the four views (shape only; ``colors`` is None).

    weights_dir: local folder holding ``subfolder``; subfolder / variant / use_safetensors: the
    checkpoint's name parts; device, dtype: where and how to run; num_inference_steps,
    guidance_scale, octree_resolution, num_chunks: the pipeline's sampling and meshing settings;
    seed: generator seed; output_rotation: 3x3 rotation from the model's output axes to the world
    frame (Y up), applied before the fit; pipeline: an already built pipeline object (same call
    signature as ``hy3dgen.shapegen.Hunyuan3DDiTFlowMatchingPipeline``), used instead of loading;
    cleanup: a :class:`~bagtrain.recon.cleanup.MeshCleanup` (floaters out, decimated) or None.
    """

    def __init__(
        self,
        weights_dir: str | None = None,
        subfolder: str = "hunyuan3d-dit-v2-mv",
        variant: str | None = "fp16",
        use_safetensors: bool = True,
        device: str = "cuda",
        dtype: str = "float16",
        num_inference_steps: int = 50,
        guidance_scale: float = 5.0,
        octree_resolution: int = 380,
        num_chunks: int = 20000,
        seed: int = 0,
        output_rotation=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
        pipeline=None,
        cleanup=None,
    ):
        self.cleanup = cleanup
        rot = np.asarray(output_rotation, dtype=np.float64)
        if rot.shape != (3, 3) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6):
            raise ValueError(f"output_rotation must be a 3x3 rotation, got {output_rotation!r}")
        if not hasattr(torch, str(dtype)):
            raise ValueError(f"unknown torch dtype {dtype!r}")
        self.weights_dir = None if weights_dir is None else Path(weights_dir).expanduser()
        self.subfolder = subfolder
        self.variant = variant
        self.use_safetensors = bool(use_safetensors)
        self.device = device
        self.dtype = getattr(torch, str(dtype))
        self.num_inference_steps = int(num_inference_steps)
        self.guidance_scale = float(guidance_scale)
        self.octree_resolution = int(octree_resolution)
        self.num_chunks = int(num_chunks)
        self.seed = int(seed)
        self.output_rotation = rot
        self._pipeline = pipeline

    def checkpoint_paths(self) -> tuple[Path, Path]:
        """``(config.yaml, checkpoint)`` inside the weights folder; raises if either is missing."""
        if self.weights_dir is None:
            raise ValueError("hunyuan3d_mv: set weights_dir to a local copy of tencent/Hunyuan3D-2mv")
        folder = self.weights_dir / self.subfolder
        ext = "safetensors" if self.use_safetensors else "ckpt"
        ckpt = folder / (f"model.{self.variant}.{ext}" if self.variant else f"model.{ext}")
        config = folder / "config.yaml"
        for path in (folder, config, ckpt):
            if not path.exists():
                raise FileNotFoundError(f"hunyuan3d_mv: {path} not found (weights_dir={self.weights_dir})")
        return config, ckpt

    def pipeline(self):
        """The pipeline, loaded from the local folder on first use."""
        if self._pipeline is None:
            config, ckpt = self.checkpoint_paths()
            try:
                from hy3dgen.shapegen import Hunyuan3DDiTFlowMatchingPipeline
            except ImportError as err:
                raise ImportError(f"{_INSTALL_HINT}: {err}") from err
            log.info("loading Hunyuan3D-2mv from %s", ckpt)
            self._pipeline = Hunyuan3DDiTFlowMatchingPipeline.from_single_file(
                str(ckpt), str(config), device=self.device, dtype=self.dtype, use_safetensors=self.use_safetensors
            )
        return self._pipeline

    def reconstruct(self, views: np.ndarray, body=None) -> ReconMesh:
        images = views_to_pil(views)
        generator = torch.Generator().manual_seed(self.seed)
        outputs = self.pipeline()(
            image=images,
            num_inference_steps=self.num_inference_steps,
            guidance_scale=self.guidance_scale,
            generator=generator,
            octree_resolution=self.octree_resolution,
            num_chunks=self.num_chunks,
            output_type="trimesh",
        )
        mesh = outputs[0] if isinstance(outputs, (list, tuple)) else outputs
        if isinstance(mesh, (list, tuple)):
            mesh = mesh[0]
        if mesh is None or not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise RuntimeError(f"hunyuan3d_mv: the pipeline returned no mesh ({type(mesh).__name__})")
        vertices = np.asarray(mesh.vertices, dtype=np.float64) @ self.output_rotation.T
        faces, colors, report = np.asarray(mesh.faces, dtype=np.int64), None, None
        if self.cleanup is not None:
            vertices, faces, colors, report = self.cleanup(vertices, faces, None)
        return ReconMesh(vertices=vertices, faces=faces, colors=colors, aligned=False, cleanup=report)
