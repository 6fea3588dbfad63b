"""Optional backend: pyrender (``Renderer(..., backend="pyrender")``), used only when importable.

Not installed with the project; ``pip install pyrender 'PyOpenGL>=3.1.5'`` adds it. What it takes
to get correct images out of pyrender 0.1.45, all done here on first use:

- PyOpenGL >= 3.1.5: pyrender pins 3.1.0, whose EGL/OSMesa platform support is broken.
- numpy 2 removed ``np.infty``, which pyrender still uses: ``np.infty = np.inf`` is set.
- pyrender always renders into a 4x multisampled framebuffer and resolves it; on EGL this
  averages depths across silhouettes (errors up to ~500 mm there). Its multisample renderbuffers
  are made single-sample (a patch of ``pyrender.renderer``, for the whole process).
- pyrender's IntrinsicsCamera puts OpenCV pixel centres on pixel corners: cx, cy are passed
  half a pixel larger, which restores the BOP convention of camera.py.

Outputs: depth (from pyrender's 24-bit depth buffer, linearised: quantised by about
z^2 / (near * 2^24), 0.002 mm at 500 mm with near = 10 mm), instance (segmentation colours), xyz
(depth back-projected and mapped through the instance's inverse pose) and rgb (pyrender's own
shading, a directional light from the camera; ShadingParams' colour only). normal and triangle
are not available: the moderngl backend has them.
"""

from __future__ import annotations

import os

import numpy as np

from bopdist_eval.render.camera import PixelWindow, pixel_rays
from bopdist_eval.render.types import RendererError, RendererUnavailable, RenderInstance, ShadingParams

SUPPORTED_OUTPUTS = ("rgb", "depth", "xyz", "instance")
# OpenCV camera (x right, y down, z forward) -> pyrender/OpenGL camera (y up, z backward).
_OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])


def _import_pyrender():
    """pyrender, made usable (see the module docstring), or RendererUnavailable saying why not."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    try:
        import OpenGL
    except ImportError:
        raise RendererUnavailable("the pyrender backend needs pyrender and PyOpenGL>=3.1.5: "
                                  "pip install pyrender 'PyOpenGL>=3.1.5'") from None
    version = tuple(int(part) for part in OpenGL.__version__.split(".")[:3] if part.isdigit())
    if version < (3, 1, 5):
        raise RendererUnavailable(f"the pyrender backend needs PyOpenGL>=3.1.5 (found {OpenGL.__version__}, "
                                  "as pyrender pins): pip install 'PyOpenGL>=3.1.5'")
    if not hasattr(np, "infty"):
        np.infty = np.inf  # removed in numpy 2, still used by pyrender
    try:
        import pyrender
        import pyrender.renderer as pyrender_renderer
    except Exception as error:  # ImportError, or a platform error raised while importing OpenGL
        raise RendererUnavailable(f"the pyrender backend cannot be imported ({error}): "
                                  "pip install pyrender 'PyOpenGL>=3.1.5'") from None
    original = getattr(pyrender_renderer, "_bopdist_original_storage", None)
    if original is None:
        original = pyrender_renderer.glRenderbufferStorageMultisample
        pyrender_renderer._bopdist_original_storage = original

        def single_sample_storage(target, samples, internal_format, width, height):
            return original(target, 0, internal_format, width, height)

        pyrender_renderer.glRenderbufferStorageMultisample = single_sample_storage
    return pyrender


def _encode_id(index: int) -> np.ndarray:
    """Instance index -> segmentation colour (index + 1 in base 256); 0 is the background."""
    code = index + 1
    return np.array([code & 255, (code >> 8) & 255, (code >> 16) & 255], dtype=np.uint8)


class PyrenderBackend:
    """See the module docstring."""

    name = "pyrender"

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height
        self._models: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray | None]] = {}
        self._meshes: dict = {}
        self._renderers: dict = {}
        self._pid = None
        self._pyrender = None

    def _module(self):
        if self._pyrender is None:
            self._pyrender = _import_pyrender()
        if self._pid is not None and self._pid != os.getpid():
            raise RendererError(f"this renderer's GL context was created in process {self._pid} and cannot be used "
                                f"after a fork (process {os.getpid()}): create the Renderer in the worker process")
        return self._pyrender

    def _offscreen(self, width: int, height: int):
        pyrender = self._module()
        if (width, height) not in self._renderers:
            try:
                self._renderers[(width, height)] = pyrender.OffscreenRenderer(width, height)
            except Exception as error:
                raise RendererUnavailable(f"pyrender could not create an offscreen context ({error})") from None
            self._pid = os.getpid()
        return self._renderers[(width, height)]

    def release(self) -> None:
        if self._pid == os.getpid():
            for renderer in self._renderers.values():
                renderer.delete()
        self._renderers.clear()
        self._meshes.clear()
        self._pid = None

    def add_model(self, obj_id: int, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None,
                  cull: bool = False) -> None:
        self._models[obj_id] = (vertices, faces, colors)  # pyrender draws two-sided here (no culling)
        self._meshes.pop(obj_id, None)

    def _mesh(self, obj_id: int, color: tuple[float, float, float]):
        key = (obj_id, tuple(color))
        if key not in self._meshes:
            import trimesh

            pyrender = self._module()
            vertices, faces, colors = self._models[obj_id]
            mesh = trimesh.Trimesh(vertices, faces, process=False, validate=False)
            if colors is not None:
                mesh.visual.vertex_colors = np.c_[np.round(colors * 255), np.full(len(colors), 255)].astype(np.uint8)
            material = pyrender.MetallicRoughnessMaterial(baseColorFactor=(*color, 1.0), metallicFactor=0.0,
                                                          roughnessFactor=0.8, doubleSided=True)
            self._meshes[key] = pyrender.Mesh.from_trimesh(mesh, material=None if colors is not None else material,
                                                           smooth=False)
        return self._meshes[key]

    def _scene(self, K, instances: list[RenderInstance], window: PixelWindow, near: float, far: float,
               shading: ShadingParams, light: bool):
        pyrender = self._module()
        if K[0, 1] != 0:
            raise RendererError("the pyrender backend does not support a skewed K (K[0, 1] != 0)")
        scene = pyrender.Scene(bg_color=(0.0, 0.0, 0.0, 0.0), ambient_light=(shading.ambient,) * 3)
        nodes = []
        for instance in instances:
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = instance.R, instance.t
            color = tuple(np.multiply(instance.tint, shading.color))
            nodes.append(scene.add(self._mesh(instance.obj_id, color), pose=pose))
        camera = pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2] - window.x0 + 0.5, K[1, 2] - window.y0 + 0.5,
                                           znear=near, zfar=far)
        scene.add(camera, pose=_OPENCV_TO_OPENGL)
        if light:
            scene.add(pyrender.DirectionalLight(intensity=3.0 * shading.diffuse), pose=_OPENCV_TO_OPENGL)
        return scene, nodes

    def render(self, K, instances: list[RenderInstance], near: float, far: float, shading: ShadingParams,
               outputs: tuple[str, ...]) -> dict:
        pyrender = self._module()
        unsupported = [name for name in outputs if name not in SUPPORTED_OUTPUTS]
        if unsupported:
            raise RendererError(f"the pyrender backend cannot render {', '.join(unsupported)}; "
                                "use the moderngl backend")
        window = PixelWindow(0, 0, self.width, self.height)
        renderer = self._offscreen(self.width, self.height)
        scene, nodes = self._scene(K, instances, window, near, far, shading, light="rgb" in outputs)
        images = {}
        seg_map = {node: _encode_id(index) for index, node in enumerate(nodes)}
        segmentation, depth = renderer.render(scene, flags=pyrender.RenderFlags.SEG, seg_node_map=seg_map)
        segmentation = segmentation.astype(np.int32)
        instance = (segmentation[..., 0] | (segmentation[..., 1] << 8) | (segmentation[..., 2] << 16)) - 1
        depth = np.where(instance >= 0, depth, 0.0).astype(np.float32)
        if "rgb" in outputs:
            color, _ = renderer.render(scene, flags=pyrender.RenderFlags.NONE)
            images["rgb"] = np.ascontiguousarray(color[..., :3], dtype=np.uint8)
        if "depth" in outputs:
            images["depth"] = depth
        if "instance" in outputs:
            images["instance"] = instance.astype(np.int16)
        if "xyz" in outputs:
            camera_points = depth[..., None] * pixel_rays(K, window)
            xyz = np.zeros_like(camera_points, dtype=np.float32)
            for index, item in enumerate(instances):
                where = instance == index
                xyz[where] = (camera_points[where] - item.t) @ item.R  # R^T (x_c - t), row-wise
            images["xyz"] = xyz
        return images

    def render_full_depths(self, K, instances: list[RenderInstance], near: float, far: float,
                           window: PixelWindow) -> np.ndarray:
        pyrender = self._module()
        renderer = self._offscreen(window.width, window.height)
        depths = np.zeros((len(instances), window.height, window.width), dtype=np.float32)
        for index, instance in enumerate(instances):  # one pass per instance
            scene, _ = self._scene(K, [instance], window, near, far, ShadingParams(), light=False)
            depths[index] = renderer.render(scene, flags=pyrender.RenderFlags.DEPTH_ONLY)
        return depths
