"""Multiview -> 3D reconstruction back-ends (chosen in ``conf/recon``).

* :class:`VisualHull` (``visual_hull``, the default): voxel carving with the four silhouettes.
* :class:`Hunyuan3DMV` (``hunyuan3d_mv``): Hunyuan3D-2mv from local weights (optional ``hy3dgen``).
* :class:`ExternalMesh` (``external``): a mesh file from any other generator.

Meshes not yet in the world frame are placed by :func:`align_to_views` (the Sim(3) silhouette fit
of :mod:`bagtrain.fit`).
"""

from bagtrain.recon.base import ReconMesh, Reconstructor, align_to_views, as_views, view_masks
from bagtrain.recon.external import ExternalMesh
from bagtrain.recon.hunyuan import Hunyuan3DMV
from bagtrain.recon.visual_hull import VisualHull

__all__ = [
    "ExternalMesh",
    "Hunyuan3DMV",
    "ReconMesh",
    "Reconstructor",
    "VisualHull",
    "align_to_views",
    "as_views",
    "view_masks",
]
