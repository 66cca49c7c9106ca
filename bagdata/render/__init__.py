"""Rendering with the rig of :mod:`bagdata.conventions`, grouped by operation (as ``trimesh/ray/``):

* :mod:`bagdata.render.renderer` - :class:`RigRenderer`, the pyrender (headless EGL) renderer of the
  2x2 RGB, canonical-XYZ and condition views; every pyrender workaround lives there and in
* :mod:`bagdata.render.gl_targets` - its pyrender render targets (float target, views tiled in one frame);
* :mod:`bagdata.render.types` - its inputs, settings and outputs (frozen dataclasses built from
  ``conf/render``) and the rig's light geometry;
* :mod:`bagdata.render.rasterize` - pure-numpy pixel helpers (exact first hits from triangle ids, alpha);
* :mod:`bagdata.render.raycast` - per-pixel ray casting with the rig (previews, and the XYZ oracle);
* :mod:`bagdata.render.sheets` - labelled preview sheets of bodies coloured by canonical XYZ.

The names users import from ``bagdata.render`` are re-exported here.
"""

from bagdata.render.raycast import RayHits, cast_view
from bagdata.render.renderer import RigRenderer, orthographic_depth
from bagdata.render.sheets import body_sheet, canonical_view
from bagdata.render.types import (ColorJitter, CondAugment, Lighting, RenderedSample, RenderMesh, RgbViews,
                                  lambert_shade, light_rotation)

__all__ = ["ColorJitter", "CondAugment", "Lighting", "RayHits", "RenderMesh", "RenderedSample", "RgbViews",
           "RigRenderer", "body_sheet", "canonical_view", "cast_view", "lambert_shade", "light_rotation",
           "orthographic_depth"]
