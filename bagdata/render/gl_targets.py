"""pyrender's render targets as :class:`~bagdata.render.renderer.RigRenderer` needs them (workarounds 1,
4, 5, 7 and 8 of :mod:`bagdata.render.renderer`): the import on a chosen PyOpenGL platform, a
single-sample float target for the exact XYZ pass, renderers drawing each view into a tile of
one frame that is cleared once and read back once, and llvmpipe's rasteriser threads."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

import numpy as np

from bagdata import conventions as C


def import_pyrender(platform: str):
    """Import pyrender on ``platform`` (``egl`` or ``osmesa``), with the numpy-2 shim."""
    current = os.environ.get("PYOPENGL_PLATFORM")
    if "OpenGL" in sys.modules and current not in (None, platform):
        raise ValueError(f"PyOpenGL is already loaded for platform {current!r}; cannot switch to {platform!r}")
    os.environ["PYOPENGL_PLATFORM"] = platform  # PyOpenGL reads it at import (workaround 5)
    if not hasattr(np, "infty"):  # workaround 1: numpy 2 removed np.infty, pyrender's bounds use it
        np.infty = np.inf
    import pyrender

    return pyrender


@contextlib.contextmanager
def rasteriser_threads(threads: int | None) -> Iterator[None]:
    """Within the block, GL contexts opened by this process get ``threads`` rasteriser threads of llvmpipe
    (Mesa's CPU GL; ``LP_NUM_THREADS``, read when the process's first context opens the EGL display:
    open the renderer inside the block). threads: 0 rasterises in the calling thread itself; None
    leaves llvmpipe's default (one thread per core) or the caller's own setting. The environment is
    restored after the block. GPU drivers ignore it; the pixels do not depend on it."""
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 0):
        raise ValueError(f"gl_threads must be an integer >= 0 or null, got {threads!r}")
    if threads is None:
        yield
        return
    before = os.environ.get("LP_NUM_THREADS")
    os.environ["LP_NUM_THREADS"] = str(threads)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("LP_NUM_THREADS", None)
        else:
            os.environ["LP_NUM_THREADS"] = before


def float_target_renderer_class(pyrender):
    """A pyrender ``Renderer`` drawing into one single-sample RGBA32F target (workaround 4)."""
    from OpenGL import GL

    class _FloatTargetRenderer(pyrender.Renderer):
        def _configure_main_framebuffer(self):
            if self._main_fb is not None and self._main_fb_dims != (self.viewport_width, self.viewport_height):
                self._delete_main_framebuffer()
            if self._main_fb is None:
                self._main_cb, self._main_db = GL.glGenRenderbuffers(2)
                GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, self._main_cb)
                GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_RGBA32F, self.viewport_width, self.viewport_height)
                GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, self._main_db)
                GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH_COMPONENT24, self.viewport_width,
                                         self.viewport_height)
                self._main_fb = GL.glGenFramebuffers(1)
                GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, self._main_fb)
                GL.glFramebufferRenderbuffer(GL.GL_DRAW_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER,
                                             self._main_cb)
                GL.glFramebufferRenderbuffer(GL.GL_DRAW_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER,
                                             self._main_db)
                status = GL.glCheckFramebufferStatus(GL.GL_DRAW_FRAMEBUFFER)
                if status != GL.GL_FRAMEBUFFER_COMPLETE:
                    raise RuntimeError(f"float framebuffer incomplete (status {status:#x})")
                # pyrender draws into _main_fb_ms: point it at the single-sample float target.
                self._main_fb_ms, self._main_cb_ms, self._main_db_ms = self._main_fb, self._main_cb, self._main_db
                self._main_fb_dims = (self.viewport_width, self.viewport_height)

        def _delete_main_framebuffer(self):
            if self._main_fb is not None:
                GL.glDeleteFramebuffers(1, [self._main_fb])
                GL.glDeleteRenderbuffers(2, [self._main_cb, self._main_db])
            self._main_fb = self._main_cb = self._main_db = None
            self._main_fb_ms = self._main_cb_ms = self._main_db_ms = None
            self._main_fb_dims = (None, None)

        def _read_main_framebuffer(self, scene, flags):
            w, h = self._main_fb_dims
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self._main_fb)
            color = np.frombuffer(GL.glReadPixels(0, 0, w, h, GL.GL_RGBA, GL.GL_FLOAT), dtype=np.float32)
            return np.flip(color.reshape(h, w, 4), axis=0).copy(), None  # no depth read back: ids need none

    return _FloatTargetRenderer


def tiled(pyrender, base):
    """``base`` (a pyrender ``Renderer``) drawing each view into a tile of one frame (workaround 7).

    Set :attr:`tile` ``(x0, y0, size)`` (GL pixels, origin bottom left) before each ``render``: the
    viewport and the scissor box are set to it; set :attr:`clear_frame` for the first tile of a frame
    (the whole frame is cleared then, once). Nothing is flushed or read back per view; :meth:`read`
    reads a region of the frame once all its tiles are drawn.
    """
    from OpenGL import GL
    from pyrender.constants import ProgramFlags, RenderFlags

    class _Tiled(base):
        tile = (0, 0, 1)
        clear_frame = True

        def _configure_forward_pass_viewport(self, flags):
            super()._configure_forward_pass_viewport(flags)
            x0, y0, size = self.tile
            GL.glViewport(x0, y0, size, size)
            GL.glScissor(x0, y0, size, size)
            GL.glEnable(GL.GL_SCISSOR_TEST)

        def _forward_pass(self, scene, flags, seg_node_map=None):
            """pyrender's forward pass for one tile, less its per-view clear and flush: the whole frame is
            cleared once, before its first tile (``clear_frame``; a scissored clear costs llvmpipe a
            full-tile draw), and nothing is flushed before :meth:`read`. Same draws, same pixels."""
            if flags & RenderFlags.SEG:
                raise ValueError("tiled renderers draw no segmentation passes")
            self._configure_forward_pass_viewport(flags)
            if self.clear_frame:
                GL.glDisable(GL.GL_SCISSOR_TEST)
                GL.glClearColor(*scene.bg_color)
                GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
                GL.glEnable(GL.GL_SCISSOR_TEST)
            GL.glEnable(GL.GL_MULTISAMPLE)
            V, P = self._get_camera_matrices(scene)
            cam_pos = scene.get_pose(scene.main_camera_node)[:3, 3]
            lit = not flags & (RenderFlags.DEPTH_ONLY | RenderFlags.FLAT)
            program = None
            for node in self._sorted_mesh_nodes(scene):
                if not node.mesh.is_visible:
                    continue
                pose = scene.get_pose(node)
                for primitive in node.mesh.primitives:
                    program = self._get_primitive_program(primitive, flags, ProgramFlags.USE_MATERIAL)
                    program._bind()
                    program.set_uniform("V", V)
                    program.set_uniform("P", P)
                    program.set_uniform("cam_pos", cam_pos)
                    if lit:
                        self._bind_lighting(scene, program, node, flags)
                    self._bind_and_draw_primitive(primitive=primitive, pose=pose, program=program, flags=flags)
                    self._reset_active_textures()
            if program is not None:
                program._unbind()

        def _read_main_framebuffer(self, scene, flags):
            return None

        def read(self, width: int, height: int, depth: bool):
            """The frame's bottom-left ``width x height`` region, top row first: colour (H, W, 4)
            (uint8, or float32 for the float target) and, if ``depth``, pyrender's depth (H, W) float32."""
            GL.glDisable(GL.GL_SCISSOR_TEST)
            floating = self._main_fb_ms == self._main_fb  # the float target has no multisample buffer
            if not floating:  # resolve the multisample frame
                GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self._main_fb_ms)
                GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, self._main_fb)
                bits = GL.GL_COLOR_BUFFER_BIT
                GL.glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, bits, GL.GL_LINEAR)
                if depth:
                    GL.glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, GL.GL_DEPTH_BUFFER_BIT,
                                         GL.GL_NEAREST)
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self._main_fb)
            kind, dtype = (GL.GL_FLOAT, np.float32) if floating else (GL.GL_UNSIGNED_BYTE, np.uint8)
            color = np.frombuffer(GL.glReadPixels(0, 0, width, height, GL.GL_RGBA, kind), dtype=dtype)
            color = color.reshape(height, width, 4)[::-1]
            if not depth:
                return color, None
            d = np.frombuffer(GL.glReadPixels(0, 0, width, height, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT),
                              dtype=np.float32).reshape(height, width)[::-1]
            # pyrender's conversion (perspective formula, 0 where nothing was drawn): see workaround 2
            n, f = C.RIG_ZNEAR, C.RIG_ZFAR
            out = np.zeros_like(d)
            hit = d != 1.0
            out[hit] = (2.0 * n * f) / (f + n - (2.0 * d[hit] - 1.0) * (f - n))
            return color, out

    _Tiled.__name__ = f"_Tiled{base.__name__}"
    return _Tiled


class NoopRenderer:
    """Stands in for a deleted renderer so pyrender's ``OffscreenRenderer.delete`` has nothing left to free."""

    def delete(self) -> None:
        pass
