"""Rendering with the rig of :mod:`bagdata.conventions` on pyrender (offscreen, EGL).

Three products per sample, all in the rig's view order ``front, left, back, right``:

* ``rgb`` views of the asset(s) alone: lit by a key, a fill and an ambient light that move with
  each camera, anti-aliased (4x MSAA), straight alpha = coverage, white background when composited.
* ``xyz`` views of the body: each pixel the canonical coordinate of the surface point seen through
  its centre. The rasteriser draws colour-coded triangle ids into a single-sample **float32**
  target (no MSAA, no blending, no lighting); the barycentrics are then solved in float64 from
  the orthographic (affine) projection, and pixels whose rasterised triangle misses the centre by
  sub-pixel vertex snapping are resolved exactly (:func:`resolve_face_ids`). The result equals a
  ray cast (:mod:`bagdata.render.raycast`) to float precision; a coverage channel comes with it.
* ``cond``: the front view again, optionally at a lower resolution and under jittered light.

Every pyrender workaround of this stack lives in this module and in its GL helpers
(:mod:`bagdata.render.gl_targets`), nowhere else:

1. numpy 2 removed ``np.infty`` (pyrender's mesh bounds use it): aliased to ``np.inf`` on import.
2. pyrender converts orthographic depth with the perspective formula: :func:`orthographic_depth`
   inverts it.
3. pyrender divides integer colour factors by 255: every colour passed here is cast to float.
4. pyrender's offscreen target is 8-bit RGBA with 4x MSAA:
   :func:`~bagdata.render.gl_targets.float_target_renderer_class`
   replaces it by a single-sample RGBA32F target for the exact XYZ pass.
5. PyOpenGL picks its platform from ``PYOPENGL_PLATFORM`` at first import: the renderer's
   ``platform`` argument sets it before importing pyrender and refuses a conflicting one.
6. pyrender's EGL ``delete_context`` terminates the display every context of the process shares:
   :meth:`RigRenderer.close` destroys its own context only.
7. pyrender draws one view per frame and reads colour and depth back after each:
   :func:`~bagdata.render.gl_targets.tiled`
   draws the views of one call into the tiles of one frame (viewport and scissor per view, the
   rig's 2x2 order), clears the frame once (a scissored clear per view costs llvmpipe a full-tile
   draw), flushes nothing per view and reads the frame back once, depth only where asked for.
8. llvmpipe starts one rasteriser thread per core in every GL context: ``bag-build`` opens its
   workers' renderers under :func:`~bagdata.render.gl_targets.rasteriser_threads` (``gl_threads``).

Speed (issue #26): the views of a call share one frame and one read back; the lit views are
turned straight in 8 bits (:func:`~bagdata.render.rasterize.straight_uint8`, bit for bit what the
float path gives) without a float copy of the frame; a sample's XYZ depends on its body only, so
:meth:`RigRenderer.render_assets` renders the assets alone and a caller with several samples per
body renders :meth:`RigRenderer.render_xyz` once for them (``bag-build``'s worker does).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from bagdata import conventions as C
from bagdata.render.types import (ColorJitter, CondAugment, Lighting, RenderedSample, RenderMesh, RgbViews,
                                  lambert_shade, light_rotation)
from bagdata.geometry import vertex_normals
from bagdata.render.gl_targets import NoopRenderer, float_target_renderer_class, import_pyrender, tiled
from bagdata.render.rasterize import (resize_rgba, resolve_face_ids, straight_uint8, unpremultiply,
                                      vertex_face_incidence)


def orthographic_depth(pyrender_depth: np.ndarray, znear: float, zfar: float) -> np.ndarray:
    """Undo pyrender's perspective depth conversion for an orthographic camera.

    pyrender_depth: (H, W) what pyrender returns, ``2nf / (f + n - z_ndc (f - n))``, 0 = background.
    Returns (H, W) float32, metres from the camera plane (``-z_cam``), 0 where uncovered.
    """
    d = np.asarray(pyrender_depth, dtype=np.float64)
    out = np.zeros_like(d)
    hit = d > 0
    z_ndc = (zfar + znear - 2.0 * znear * zfar / d[hit]) / (zfar - znear)
    out[hit] = 0.5 * (z_ndc * (zfar - znear) + (zfar + znear))
    return out.astype(np.float32)


#: RGB shading: pyrender's metallic-roughness shader, or per-vertex Lambert through its flat shader.
SHADINGS = ("pbr", "lambert")
#: Face ids are coded as two base-4096 digits in the R and G channels (exact in float32).
_ID_BASE = 4096


class RigRenderer:
    """Renders the four views of the rig for RGB assets, exact body XYZ and the ``cond`` image.

    resolution: pixels per view (square); cond_resolution: pixels of ``cond`` (None: ``resolution``);
    lighting: :class:`Lighting`; cond_augment: :class:`CondAugment`; color_jitter: :class:`ColorJitter`
    applied to each asset's colour in :meth:`render_sample`; roughness: material roughness;
    shading: ``"pbr"`` (pyrender's shader) or ``"lambert"`` (per-vertex diffuse, faster on CPU);
    platform: PyOpenGL platform (``egl`` everywhere here; ``osmesa`` where EGL is missing).
    One instance owns one GL context: create it inside the process that renders (not before a fork).
    """

    def __init__(self, resolution: int, cond_resolution: int | None = None, lighting: Lighting | None = None,
                 cond_augment: CondAugment | None = None, color_jitter: ColorJitter | None = None,
                 roughness: float = 0.8, shading: str = "pbr", platform: str = "egl") -> None:
        C._check_resolution(resolution)
        if cond_resolution is not None:
            C._check_resolution(cond_resolution)
        if shading not in SHADINGS:
            raise ValueError(f"shading must be one of {SHADINGS}, got {shading!r}")
        self.shading = shading
        if platform not in ("egl", "osmesa"):
            raise ValueError(f"platform must be 'egl' or 'osmesa', got {platform!r}")
        self.resolution = int(resolution)
        self.cond_resolution = int(cond_resolution or resolution)
        self.lighting = lighting or Lighting()
        self.cond_augment = cond_augment or CondAugment()
        self.color_jitter = color_jitter or ColorJitter(0.0, 0.0, 0.0)
        self.roughness = float(roughness)
        self._pr = import_pyrender(platform)
        frame = 2 * max(self.resolution, self.cond_resolution)  # four views in one frame (workaround 7)
        self._offscreen = self._pr.OffscreenRenderer(frame, frame)  # the GL context
        self._lit = tiled(self._pr, self._pr.Renderer)(frame, frame)
        self._float = tiled(self._pr, float_target_renderer_class(self._pr))(frame, frame)
        self._incidence: tuple = (None, None)
        self._background = C.to_uint8(np.asarray(C.BACKGROUND_RGB))

    # -- public -----------------------------------------------------------------------------
    def render_sample(self, assets: Sequence[RenderMesh], body_vertices: np.ndarray, body_faces: np.ndarray,
                      body_attributes: np.ndarray, rng: np.random.Generator) -> RenderedSample:
        """Everything one sample needs: jittered asset colours, the RGB and XYZ tiles and ``cond``.

        assets: the retargeted asset(s) (world frame); body_*: the posed body (skin faces) and its
        per-vertex canonical XYZ on [0, 1]; rng: the sample's generator (colours, augmentation).
        The same as :meth:`render_assets` with the XYZ tile of :meth:`render_xyz`.
        """
        return self.render_assets(assets, C.tile(self.render_xyz(body_vertices, body_faces, body_attributes)), rng)

    def render_assets(self, assets: Sequence[RenderMesh], xyz: np.ndarray, rng: np.random.Generator) -> RenderedSample:
        """A sample whose body XYZ tile is already rendered (it depends on the body only: samples of
        one body share it): jittered asset colours, the RGB tile and ``cond``.

        assets: the retargeted asset(s) (world frame); xyz: (2R, 2R, 4) float32, ``C.tile`` of
        :meth:`render_xyz`; rng: the sample's generator (colours, augmentation).
        """
        xyz = np.asarray(xyz)
        if xyz.shape != (2 * self.resolution, 2 * self.resolution, 4):
            raise ValueError(f"xyz must be the (2R, 2R, 4) tile of render_xyz for R={self.resolution}, got {xyz.shape}")
        colors = tuple(self.color_jitter(m.color, rng) if not m.textured else tuple(m.color) for m in assets)
        meshes = [RenderMesh(m.vertices, m.faces, c, m.vertex_colors, m.uvs, m.texture) for m, c in zip(assets, colors)]
        if not meshes:
            raise ValueError("render_assets needs at least one mesh")
        color, _ = self._lit_views(meshes, self.lighting, self.resolution, (0, 1, 2, 3), depth=False)
        rgb = straight_uint8(color, self._background)  # bit for bit C.to_uint8 of render_rgb's views
        if self.cond_augment.probability == 0 and self.cond_resolution == self.resolution:
            cond = rgb[0]  # the front view as is
        else:
            cond = C.to_uint8(self.render_cond(meshes, rng))
        return RenderedSample(rgb=C.tile(rgb), xyz=xyz, cond=cond, colors=colors)

    def render_rgb(self, meshes: Sequence[RenderMesh], lighting: Lighting | None = None,
                   resolution: int | None = None, views: Sequence[int] = (0, 1, 2, 3)) -> RgbViews:
        """Lit views of ``meshes`` (the asset(s) alone) -> :class:`RgbViews` ``(len(views), R, R, ...)``."""
        if not meshes:
            raise ValueError("render_rgb needs at least one mesh")
        res = int(resolution or self.resolution)
        color, d = self._lit_views(meshes, lighting or self.lighting, res, views, depth=True)
        straight = unpremultiply(color.astype(np.float32) / 255.0)
        straight[straight[..., 3] == 0, :3] = C.BACKGROUND_RGB  # readers that drop alpha see white
        return RgbViews(rgba=straight, depth=np.stack([orthographic_depth(x, C.RIG_ZNEAR, C.RIG_ZFAR) for x in d]))

    def _lit_views(self, meshes: Sequence[RenderMesh], lighting: Lighting, res: int, views: Sequence[int],
                   depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The lit views as the multisample target resolves them: (n, res, res, 4) uint8 premultiplied
        RGBA and, if ``depth``, pyrender's depth (n, res, res) float32 (else None)."""
        if self.shading == "lambert":
            return self._lit_views_lambert(meshes, lighting, res, views, depth)
        scene = self._pr.Scene(bg_color=np.zeros(4), ambient_light=np.full(3, float(lighting.ambient)))
        for m in meshes:
            scene.add(self._lit_mesh(m))
        cam, lights = self._add_rig(scene, lighting)
        flags = self._pr.RenderFlags.RGBA
        return self._draw(self._lit, [(scene, cam, lights)] * len(views), views, flags, res, depth)

    def _lit_views_lambert(self, meshes: Sequence[RenderMesh], lighting: Lighting, res: int, views: Sequence[int],
                           depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """``shading="lambert"``: lighting per vertex on the CPU (:func:`lambert_shade`), drawn with
        pyrender's unlit flat shader (4x MSAA); several times cheaper than its PBR shader on llvmpipe."""
        geo = []
        for m in meshes:
            v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
            albedo = np.asarray(m.color, dtype=np.float64)
            if m.vertex_colors is not None:
                albedo = albedo * np.asarray(m.vertex_colors, dtype=np.float64)
            geo.append((v.astype(np.float32), f.astype(np.uint32), vertex_normals(v, f), albedo, m))
        flags = self._pr.RenderFlags.RGBA | self._pr.RenderFlags.FLAT
        scenes = []
        for view in views:
            scene = self._pr.Scene(bg_color=np.zeros(4), ambient_light=np.zeros(3))
            for v, f, n, albedo, m in geo:
                # a texture multiplies the shading in display space: (texel * radiance)^(1/2.2) as the PBR path
                shade = lambert_shade(n, albedo, view, lighting)
                colors = np.concatenate([shade, np.ones((len(v), 1))], axis=1).astype(np.float32)
                scene.add(self._pr.Mesh([self._pr.Primitive(
                    positions=v, indices=f, color_0=colors, texcoord_0=self._texcoords(m),
                    material=self._pr.MetallicRoughnessMaterial(
                        baseColorFactor=np.ones(4, dtype=np.float32), baseColorTexture=self._texture(m),
                        doubleSided=True, alphaMode="OPAQUE"))]))
            cam, _ = self._add_rig(scene, None)
            scenes.append((scene, cam, []))
        return self._draw(self._lit, scenes, views, flags, res, depth)

    def render_xyz(self, vertices: np.ndarray, faces: np.ndarray, attributes: np.ndarray,
                   views: Sequence[int] = (0, 1, 2, 3)) -> np.ndarray:
        """Exact per-pixel interpolation of per-vertex ``attributes`` over a mesh.

        vertices: (V, 3) float, metres, world frame; faces: (F, 3) int; attributes: (V, K) float in
        [0, 1] (the body's canonical XYZ, K = 3). Returns (len(views), R, R, K + 1) float32: the
        attribute of the first surface point through each pixel centre, and coverage {0, 1}; 0 where
        uncovered. The rasteriser only says which triangle each pixel centre sees
        (:meth:`render_face_ids`); the barycentrics are solved in float64 from the projection.
        """
        vertices = np.asarray(vertices, dtype=np.float64)
        attributes = np.asarray(attributes, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        if attributes.ndim != 2 or len(attributes) != len(vertices):
            raise ValueError(f"attributes must be (V={len(vertices)}, K), got {attributes.shape}")
        if attributes.min() < 0 or attributes.max() > 1:
            raise ValueError(f"attributes must lie in [0, 1], got {attributes.min()}..{attributes.max()}")
        ids = self.render_face_ids(vertices, faces, views)
        out = np.zeros(ids.shape + (attributes.shape[1] + 1,), dtype=np.float32)
        key = (len(vertices), faces.shape, hash(faces.tobytes()))
        if self._incidence[0] != key:  # the body's topology is the same for every sample: keep it
            self._incidence = (key, vertex_face_incidence(faces, len(vertices)))
        for i, v in enumerate(views):
            rows, cols, face, bary = resolve_face_ids(ids[i], vertices, faces, v, self.resolution, self._incidence[1])
            out[i, rows, cols, :-1] = np.einsum("nk,nkc->nc", bary, attributes[faces[face]])
            out[i, rows, cols, -1] = 1.0
        return out

    def render_face_ids(self, vertices: np.ndarray, faces: np.ndarray,
                        views: Sequence[int] = (0, 1, 2, 3)) -> np.ndarray:
        """Index of the first triangle through each pixel centre, (len(views), R, R) int64, -1 = none.

        Flat colour-coded ids (two base-4096 digits, exact in float32) drawn double-sided into the
        single-sample float target: no MSAA, no blending, no lighting.
        """
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        RenderMesh(vertices, faces)  # validates
        if len(faces) >= _ID_BASE**2:
            raise ValueError(f"at most {_ID_BASE**2 - 1} faces can be id-coded, got {len(faces)}")
        fid = np.arange(len(faces))
        code = np.stack([(fid % _ID_BASE) / _ID_BASE, (fid // _ID_BASE) / _ID_BASE, np.zeros(len(fid)),
                         np.ones(len(fid))], axis=1)
        prim = self._pr.Primitive(positions=vertices[faces].reshape(-1, 3).astype(np.float32),
                                  indices=np.arange(3 * len(faces), dtype=np.uint32).reshape(-1, 3),
                                  color_0=np.repeat(code, 3, axis=0).astype(np.float32),
                                  material=self._pr.MetallicRoughnessMaterial(
                                      baseColorFactor=np.ones(4, dtype=np.float32), doubleSided=True,
                                      alphaMode="OPAQUE"))
        scene = self._pr.Scene(bg_color=np.zeros(4), ambient_light=np.zeros(3))
        scene.add(self._pr.Mesh([prim]))
        cam, lights = self._add_rig(scene, None)
        flags = self._pr.RenderFlags.FLAT | self._pr.RenderFlags.RGBA
        color, _ = self._draw(self._float, [(scene, cam, lights)] * len(views), views, flags, self.resolution, False)
        ids = np.rint(color[..., 0] * _ID_BASE).astype(np.int64) + _ID_BASE * np.rint(
            color[..., 1] * _ID_BASE).astype(np.int64)
        return np.where(color[..., 3] > 0.5, ids, -1)

    def render_cond(self, meshes: Sequence[RenderMesh], rng: np.random.Generator) -> np.ndarray:
        """The ``cond`` image: the front view, augmented per :attr:`cond_augment`. (Rc, Rc, 4) float32 on [0, 1]."""
        aug = self.cond_augment
        lighting, res = self.lighting, self.cond_resolution
        if aug.probability > 0 and rng.random() < aug.probability:
            lighting = self.lighting.jittered(rng, aug.light_jitter)
            res = max(8, int(round(self.cond_resolution * rng.uniform(aug.min_scale, 1.0))))
        img = self.render_rgb(meshes, lighting=lighting, resolution=res, views=(0,)).rgba[0]
        if res != self.cond_resolution:
            img = resize_rgba(img, self.cond_resolution)
            img[img[..., 3] == 0, :3] = C.BACKGROUND_RGB
        return img

    def gl_renderer(self) -> str:
        """The ``GL_RENDERER`` string of this renderer's context (``llvmpipe ...`` on CPU, the GPU's name
        under EGL on a CUDA machine)."""
        from OpenGL import GL

        platform = self._offscreen._platform
        platform.make_current()
        try:
            return GL.glGetString(GL.GL_RENDERER).decode()
        finally:
            platform.make_uncurrent()

    def close(self) -> None:
        """Free the GL resources and the context (workaround 6: never terminate the shared EGL display)."""
        if self._offscreen is None:
            return
        off, self._offscreen = self._offscreen, None
        platform = off._platform
        platform.make_current()
        self._float.delete()
        self._lit.delete()
        off._renderer.delete()
        if hasattr(platform, "_egl_display"):
            # pyrender's delete_context() calls eglTerminate on the display, which every EGL
            # context of the process shares: it would kill the other renderers. Destroy ours only.
            from OpenGL import EGL

            EGL.eglMakeCurrent(platform._egl_display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)
            EGL.eglDestroyContext(platform._egl_display, platform._egl_context)
            platform._egl_context = platform._egl_display = None
            off._renderer = off._platform = None
        else:
            off._renderer = NoopRenderer()
            off.delete()

    def __enter__(self) -> "RigRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals --------------------------------------------------------------------------
    def _lit_mesh(self, m: RenderMesh):
        color = np.asarray([float(c) for c in m.color] + [1.0], dtype=np.float32)  # workaround 3: floats only
        material = self._pr.MetallicRoughnessMaterial(baseColorFactor=color, metallicFactor=0.0,
                                                      roughnessFactor=self.roughness, doubleSided=True,
                                                      alphaMode="OPAQUE", baseColorTexture=self._texture(m))
        vc = None
        if m.vertex_colors is not None:
            vc = np.concatenate([np.asarray(m.vertex_colors, dtype=np.float32),
                                 np.ones((len(m.vertices), 1), dtype=np.float32)], axis=1)
        v = np.asarray(m.vertices, dtype=np.float64)
        f = np.asarray(m.faces, dtype=np.int64)
        normals = vertex_normals(v, f)
        prim = self._pr.Primitive(positions=v.astype(np.float32), normals=normals.astype(np.float32),
                                  indices=f.astype(np.uint32), color_0=vc, texcoord_0=self._texcoords(m),
                                  material=material)
        return self._pr.Mesh([prim])

    def _texture(self, m: RenderMesh):
        """pyrender texture of a textured mesh (RGB only: alpha stays coverage), else None. pyrender
        uploads row 0 at v = 1, as OBJ texture coordinates expect; repeat wrapping, mipmapped."""
        if not m.textured:
            return None
        rgb = np.ascontiguousarray(np.asarray(m.texture)[..., :3])
        sampler = self._pr.Sampler(magFilter=0x2601, minFilter=0x2703)  # GL_LINEAR, GL_LINEAR_MIPMAP_LINEAR
        return self._pr.Texture(source=rgb, source_channels="RGB", sampler=sampler)

    @staticmethod
    def _texcoords(m: RenderMesh):
        return None if not m.textured else np.asarray(m.uvs, dtype=np.float32)

    def _add_rig(self, scene, lighting: Lighting | None):
        cam = scene.add(self._pr.OrthographicCamera(xmag=C.RIG_HALF_EXTENT, ymag=C.RIG_HALF_EXTENT,
                                                    znear=C.RIG_ZNEAR, zfar=C.RIG_ZFAR))
        lights = []
        if lighting is not None:
            for intensity, az, el in lighting.directional():
                node = scene.add(self._pr.DirectionalLight(color=np.ones(3), intensity=float(intensity)))
                lights.append((node, light_rotation(az, el)))
        return cam, lights

    def _place(self, scene, cam, lights, view: int) -> None:
        pose = C.camera_pose(view)
        scene.set_pose(cam, pose)
        for node, rot in lights:
            lp = np.eye(4)
            lp[:3, :3] = pose[:3, :3] @ rot
            scene.set_pose(node, lp)

    def _draw(self, renderer, scenes, views: Sequence[int], flags, res: int, depth: bool):
        """Draw view ``views[k]`` of ``scenes[k]`` (``(scene, camera node, lights)``) into tile ``k``
        of one frame (the rig's 2x2 order; one view: the frame's corner) and read the frame back once.

        Returns colour (n, res, res, 4) (uint8 or float32, the renderer's target) and depth
        (n, res, res) float32 (pyrender's, see :func:`orthographic_depth`) or None.
        """
        n = len(views)
        if not 1 <= n <= 4:
            raise ValueError(f"1 to 4 views per call, got {n}")
        side = res if n == 1 else 2 * res
        platform = self._offscreen._platform
        platform.make_current()
        try:
            for k, ((scene, cam, lights), v) in enumerate(zip(scenes, views)):
                row, col = divmod(k, 2)
                renderer.tile = (col * res, side - (row + 1) * res, res)
                renderer.clear_frame = k == 0
                self._place(scene, cam, lights, v)
                renderer.render(scene, flags | self._pr.RenderFlags.OFFSCREEN)
            color, d = renderer.read(side, side, depth)
        finally:
            platform.make_uncurrent()
        tiles = [(slice(k // 2 * res, (k // 2 + 1) * res), slice(k % 2 * res, (k % 2 + 1) * res)) for k in range(n)]
        return (np.stack([color[t] for t in tiles]), None if d is None else np.stack([d[t] for t in tiles]))
