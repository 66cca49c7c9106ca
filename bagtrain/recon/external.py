"""External back-end: a mesh file made by any other generator (OBJ, GLB, PLY, ... via trimesh)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from bagtrain.recon.base import ReconMesh, Reconstructor, as_views
from bagtrain.recon.cleanup import MeshCleanup


class ExternalMesh(Reconstructor):
    """Reads ``path`` instead of generating.

    path: the mesh file; aligned: whether it already sits in the rig's world frame (metres, after
    ``unit_scale``), else the Sim(3) fit places it; unit_scale: factor to metres (0.1 for dm);
    cleanup: a :class:`~bagtrain.recon.cleanup.MeshCleanup` (floaters out, decimated) or None.
    """

    def __init__(self, path: str | None = None, aligned: bool = False, unit_scale: float = 1.0,
                 cleanup: MeshCleanup | None = None):
        if not unit_scale > 0:
            raise ValueError(f"unit_scale must be positive, got {unit_scale!r}")
        self.path = None if path is None else Path(path).expanduser()
        self.aligned = bool(aligned)
        self.unit_scale = float(unit_scale)
        self.cleanup = cleanup

    def reconstruct(self, views: np.ndarray | None = None, body=None) -> ReconMesh:
        if views is not None:
            as_views(views)  # validate what the caller passes, though the file does not depend on it
        if self.path is None:
            raise ValueError("external: set path to the mesh file")
        if not self.path.is_file():
            raise FileNotFoundError(f"external: mesh file {self.path} not found")
        mesh = trimesh.load(self.path, force="mesh", process=False)
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f"external: {self.path} holds no triangle mesh")
        colors = None
        visual = getattr(mesh, "visual", None)
        if visual is not None and getattr(visual, "kind", None) == "vertex":
            colors = np.asarray(visual.vertex_colors[:, :3], dtype=np.float64) / 255.0
        v, f = np.asarray(mesh.vertices, dtype=np.float64) * self.unit_scale, np.asarray(mesh.faces, dtype=np.int64)
        report = None
        if self.cleanup is not None:
            v, f, colors, report = self.cleanup(v, f, colors)
        return ReconMesh(vertices=v, faces=f, colors=colors, aligned=self.aligned, cleanup=report)
