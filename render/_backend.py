"""crawlies' thin layer over pyrender 0.1.45 (imported only through :func:`crawlies.render.context.load_backend`).

pyrender behaviours changed here, each for a measured reason (``benchmarks/render.md``):

- **Shaders.** pyrender's ``mesh.vert`` / ``mesh.frag`` are replaced by :mod:`crawlies.render.shaders`
  (a cheaper lighting model and shadow filter): 2–3× less CPU per frame on llvmpipe.
- **Vertex data is re-uploaded in place.** pyrender uploads a primitive's buffers once
  (``GL_STATIC_DRAW``) and ignores later changes to its arrays (instance ``poses`` included).
  :class:`DynamicPrimitive` re-fills its vertex buffer (one ``glBufferData``) the next time it is
  bound after new data was set, which happens inside pyrender's draw with the right context
  current. The whole creature is one such primitive, with per-vertex colours: as fast as one
  instanced mesh per part type, and each muscle gets its own colour (pyrender has no per-instance
  colour).
- **The directional shadow map covers the creature, not the scene.** pyrender fits the shadow
  camera to the whole scene's bounding box (a 200 m ground: ~14 cm per texel of a 2048² map) and
  sets the shadow viewport to 2048² whatever the texture's size; :class:`Renderer` fits it to a
  sphere round the creature (:attr:`Renderer.shadow_focus`) and honours the texture's size, and
  :func:`shadow_texture` clamps lookups outside the map instead of repeating it.
- **Only the colour buffer is read back**; pyrender always reads and linearises depth too.

And one bug is worked around: pyrender's EGL platform calls ``eglTerminate`` on the process-wide
default display when any renderer is deleted, which breaks every other live renderer (a grid video
has one per cell). :func:`_egl_platform`'s platform destroys only its own context.
"""

from __future__ import annotations

import os
import re

import numpy as np
import pyrender
from OpenGL import GL
from pyrender.constants import RenderFlags
from pyrender.shader_program import ShaderProgram, ShaderProgramCache

from crawlies.render.shaders import SOURCES

__all__ = ["DynamicPrimitive", "Offscreen", "RenderFlags", "Renderer", "pyrender", "shadow_texture"]

_GL_CLAMP_TO_BORDER = 0x812D


def shadow_texture(size: int) -> pyrender.Texture:
    """A ``size`` × ``size`` depth texture for a directional light's shadow map.

    pyrender's own samples with ``GL_REPEAT``, which tiles the creature's shadow over the ground once
    the map covers less than the whole scene; clamping to the (far-depth) border leaves it unshadowed.
    """
    sampler = pyrender.Sampler(
        magFilter=GL.GL_NEAREST, minFilter=GL.GL_NEAREST, wrapS=_GL_CLAMP_TO_BORDER, wrapT=_GL_CLAMP_TO_BORDER
    )
    return pyrender.Texture(width=size, height=size, source_channels="D", data_format=GL.GL_FLOAT, sampler=sampler)


class DynamicPrimitive(pyrender.Primitive):
    """A pyrender primitive whose vertex data can change every frame without rebuilding it.

    Built with positions, normals and ``color_0`` only (that fixes pyrender's interleaved layout).
    """

    _vertices_dirty = False

    def set_vertex_data(self, positions: np.ndarray, normals: np.ndarray, colors: np.ndarray) -> None:
        """Replace positions (v, 3), normals (v, 3) and linear RGBA colours (v, 4); uploaded at the next draw."""
        self.positions = np.asarray(positions, dtype=np.float32)
        self.normals = np.asarray(normals, dtype=np.float32)
        self.color_0 = np.asarray(colors, dtype=np.float32)
        self._bounds = None
        self._vertices_dirty = True

    def _add_to_context(self) -> None:
        super()._add_to_context()
        self._vertices_dirty = False

    def _bind(self) -> None:
        super()._bind()
        if self._vertices_dirty:
            # _add_to_context interleaves (position, normal, colour) into its first buffer.
            data = np.ascontiguousarray(np.hstack([self.positions, self.normals, self.color_0]), dtype=np.float32)
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self._buffers[0])
            GL.glBufferData(GL.GL_ARRAY_BUFFER, data.nbytes, data, GL.GL_DYNAMIC_DRAW)
            self._vertices_dirty = False


_IFDEF = re.compile(r"#ifdef\s+([A-Za-z_]\w*)\s*$", re.MULTILINE)
_IFNDEF = re.compile(r"#ifndef\s+([A-Za-z_]\w*)\s*$", re.MULTILINE)


class _SourceProgram(ShaderProgram):
    """A shader program whose stages named in :data:`SOURCES` come from crawlies, the rest from pyrender."""

    def _load(self, shader_filename: str) -> str:
        name = os.path.basename(shader_filename)
        if name not in SOURCES:
            return super()._load(shader_filename)
        # The same preprocessing as pyrender's: resolve #ifdef/#ifndef, then substitute define values.
        text = _IFDEF.sub(lambda m: "#if 1" if m.group(1) in self.defines else "#if 0", SOURCES[name])
        text = _IFNDEF.sub(lambda m: "#if 0" if m.group(1) in self.defines else "#if 1", text)
        for define, value in self.defines.items():
            text = re.sub(rf"\b{define}\b", str(value), text)
        return text


class _ShaderCache(ShaderProgramCache):
    """pyrender's program cache, building :class:`_SourceProgram` programs."""

    def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
        defines = dict(defines or {})
        stages = (vertex_shader, fragment_shader, geometry_shader)
        key = (*sorted((os.path.basename(n), 1) for n in stages if n), *sorted(defines.items()))
        if key not in self._program_cache:
            paths = [os.path.join(self.shader_dir, n) if n else None for n in stages]
            self._program_cache[key] = _SourceProgram(*paths, defines=defines)
        return self._program_cache[key]


class Renderer(pyrender.Renderer):
    """pyrender's renderer with crawlies' shaders, a creature-fitted shadow camera and a colour-only read-back."""

    def __init__(self, viewport_width: int, viewport_height: int, point_size: float = 1.0) -> None:
        super().__init__(viewport_width, viewport_height, point_size)
        self._program_cache = _ShaderCache()
        #: Centre [m] (3,) and radius [m] of the sphere the directional shadow map must cover.
        self.shadow_focus: tuple[np.ndarray, float] = (np.zeros(3), 2.0)

    def _get_light_cam_matrices(self, scene, light_node, flags):
        light = light_node.light
        if not isinstance(light, pyrender.DirectionalLight):
            return super()._get_light_cam_matrices(scene, light_node, flags)
        centre, radius = self.shadow_focus
        pose = scene.get_pose(light_node).copy()
        direction = -pose[:3, 2]
        pose[:3, 3] = np.asarray(centre, dtype=np.float64) - direction * (3.0 * radius)
        camera = pyrender.OrthographicCamera(xmag=radius, ymag=radius, znear=0.5 * radius, zfar=6.0 * radius)
        return np.linalg.inv(pose), camera.get_projection_matrix()

    def _configure_shadow_mapping_viewport(self, light, flags):
        # pyrender sets the viewport to its 2048 constant whatever the texture's size.
        super()._configure_shadow_mapping_viewport(light, flags)
        size = light.shadow_texture.width
        GL.glViewport(0, 0, size, size)

    def _read_main_framebuffer(self, scene, flags):
        width, height = self._main_fb_dims
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self._main_fb_ms)
        GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, self._main_fb)
        GL.glBlitFramebuffer(0, 0, width, height, 0, 0, width, height, GL.GL_COLOR_BUFFER_BIT, GL.GL_LINEAR)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self._main_fb)
        buf = GL.glReadPixels(0, 0, width, height, GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
        color = np.frombuffer(buf, dtype=np.uint8).reshape(height, width, 3)
        return np.flipud(color).copy(), None


def _egl_platform(width: int, height: int):
    """pyrender's EGL platform, except that ``delete_context`` leaves the shared display initialised.

    ``pyrender.platforms.egl`` is imported here, not at the top: importing it installs PyOpenGL's EGL
    plugin, which must not happen when the user chose another platform.
    """
    from pyrender.platforms import egl

    class SharedDisplayEGLPlatform(egl.EGLPlatform):
        # Set by egl.EGLPlatform.init_context (PyOpenGL EGL handles; pyrender has no type hints).
        _egl_display: object | None
        _egl_context: object | None

        def delete_context(self) -> None:
            from OpenGL.EGL import eglDestroyContext

            if self._egl_display is not None and self._egl_context is not None:
                eglDestroyContext(self._egl_display, self._egl_context)
            self._egl_context = None
            self._egl_display = None

    device = egl.get_device_by_index(int(os.environ.get("EGL_DEVICE_ID", "0")))
    return SharedDisplayEGLPlatform(width, height, device=device)


class Offscreen(pyrender.OffscreenRenderer):
    """An offscreen renderer using :class:`Renderer` and, on EGL, a display-sharing platform."""

    def _create(self) -> None:
        if os.environ.get("PYOPENGL_PLATFORM") == "egl":
            self._platform = _egl_platform(self.viewport_width, self.viewport_height)
            self._platform.init_context()
            self._platform.make_current()
        else:
            super()._create()
        self._renderer = Renderer(self.viewport_width, self.viewport_height)

    def gl_device(self) -> str:
        """GL_RENDERER and GL_VERSION of this renderer's context."""
        self._platform.make_current()
        strings = (GL.glGetString(GL.GL_RENDERER), GL.glGetString(GL.GL_VERSION))
        return ", ".join(v.decode(errors="replace") if v else "?" for v in strings)

    @property
    def shadow_focus(self) -> tuple[np.ndarray, float]:
        """Centre [m] and radius [m] of the region the directional shadow map covers."""
        return self._renderer.shadow_focus

    @shadow_focus.setter
    def shadow_focus(self, value: tuple[np.ndarray, float]) -> None:
        self._renderer.shadow_focus = value
