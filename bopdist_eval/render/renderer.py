"""Headless rendering of posed object models: depth, ids, object coordinates, normals, RGB.

One :class:`Renderer` holds the models and one OpenGL context; a backend is picked by name from
:data:`BACKENDS` ("moderngl", the default, or the optional "pyrender")::

    renderer = Renderer(720, 540)
    renderer.add_model(obj_id, vertices, faces)           # (V, 3) mm, (F, 3) int
    out = renderer.render(K, [(obj_id, R, t), ...])       # K (3, 3), R (3, 3), t (3,) mm
    out.depth, out.instance, out.mask_visib(0), out.mask_full(0)
    renderer.release()                                    # or: with Renderer(...) as renderer:

Fork safety: no GL context exists until the first render (never at import, nor in the
constructor). A context does not survive ``fork``: create renderers in the worker processes, or
fork before the first render. Using a renderer in a process other than the one that created its
context raises :class:`RendererError`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable, Sequence

import numpy as np

from bopdist_eval.render.camera import PixelWindow
# The types the backends share with the renderer live below both (no import circle).
from bopdist_eval.render.types import RendererError, RendererUnavailable, RenderInstance, ShadingParams

#: Every output :meth:`Renderer.render` can produce; ask for fewer to render faster.
ALL_OUTPUTS = ("rgb", "depth", "xyz", "normal", "instance", "triangle")


@dataclass(frozen=True, eq=False)
class RenderOutput:
    """The images of one render; outputs not asked for are None. Background: 0, or -1 for ids.

    depth: (H, W) float32, z along the optical axis in mm (as BOP depth images);
    instance: (H, W) int16 index into the rendered instance list; triangle: (H, W) int32 index
    of the visible triangle in its model's faces; xyz: (H, W, 3) float32 model-frame coordinates
    of the visible surface; normal: (H, W, 3) float32 unit camera-frame normal of the visible
    triangle, facing the camera; rgb: (H, W, 3) uint8 Phong-shaded.
    """

    depth: np.ndarray | None = None
    instance: np.ndarray | None = None
    triangle: np.ndarray | None = None
    xyz: np.ndarray | None = None
    normal: np.ndarray | None = None
    rgb: np.ndarray | None = None
    instances_count: int = 0
    full_depths_fn: Callable[[], np.ndarray] | None = field(default=None, repr=False)
    _cache: dict = field(default_factory=dict, repr=False)

    def mask_visib(self, index: int) -> np.ndarray:
        """(H, W) bool: pixels where instance ``index`` is the visible surface."""
        if self.instance is None:
            raise RendererError("mask_visib needs the 'instance' output: render with outputs including 'instance'")
        self._check_index(index)
        return self.instance == index

    def full_depths(self) -> np.ndarray:
        """(N, H, W) float32: the depth of each instance rendered alone (0 = background).

        Rendered on first use (one extra pass for up to 32 instances) and kept.
        """
        if "full_depths" not in self._cache:
            if self.full_depths_fn is None:
                raise RendererError("this output has no renderer attached for full masks")
            self._cache["full_depths"] = self.full_depths_fn()
        return self._cache["full_depths"]

    def mask_full(self, index: int) -> np.ndarray:
        """(H, W) bool: the silhouette of instance ``index`` as if rendered alone (occluders ignored)."""
        self._check_index(index)
        return self.full_depths()[index] > 0

    def _check_index(self, index: int) -> None:
        if not 0 <= index < self.instances_count:
            raise IndexError(f"instance {index} out of range: {self.instances_count} instances were rendered")


def closed_outward_mesh(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Whether back faces can be culled: watertight, consistently wound, outward (volume > 0)."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False, validate=False)
    return bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)


def _as_instances(instances: Iterable) -> list[RenderInstance]:
    converted = []
    for index, item in enumerate(instances):
        if not isinstance(item, RenderInstance):
            if len(item) not in (3, 4):
                raise RendererError(f"instance {index}: expected (obj_id, R, t) or (obj_id, R, t, tint)")
            item = RenderInstance(int(item[0]), item[1], item[2], *(tuple(item[3:4]) or ()))
        R = np.asarray(item.R, dtype=np.float64)
        t = np.asarray(item.t, dtype=np.float64)
        if R.size != 9 or t.size != 3:
            raise RendererError(f"instance {index} (obj {item.obj_id}): R must have 9 values and t 3")
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise RendererError(f"instance {index} (obj {item.obj_id}): pose has non-finite values")
        converted.append(RenderInstance(int(item.obj_id), R.reshape(3, 3), t.reshape(3),
                                        tuple(float(c) for c in item.tint)))
    return converted


class Renderer:
    """Models + an offscreen framebuffer of ``width`` x ``height`` pixels; see the module docstring.

    backend: a name in :data:`BACKENDS`. The GL context is created on the first render.
    """

    def __init__(self, width: int, height: int, backend: str = "moderngl"):
        if int(width) <= 0 or int(height) <= 0:
            raise RendererError(f"image size must be positive, got {width}x{height}")
        if backend not in BACKENDS:
            raise RendererError(f"unknown render backend {backend!r}: known backends are {', '.join(sorted(BACKENDS))}")
        self.width, self.height = int(width), int(height)
        self.backend_name = backend
        self._backend = BACKENDS[backend]()(self.width, self.height)
        self.model_ids: set[int] = set()

    # Models --------------------------------------------------------------------------------
    def add_model(self, obj_id: int, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None = None,
                  cull_back_faces: bool | None = None) -> None:
        """vertices (V, 3) mm, faces (F, 3) vertex indices, colors (V, 3) in [0, 1] or uint8.

        cull_back_faces: skip faces seen from behind (faster). None decides from the mesh: only a
        closed (watertight), consistently wound mesh with outward normals (positive volume) is
        culled, since then a back face is never the visible surface; any other mesh is drawn
        two-sided. True forces culling (wrong depths for inward or mixed winding).
        """
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise RendererError(f"model {obj_id}: vertices must be (V, 3), got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise RendererError(f"model {obj_id}: faces must be (F, 3) with F > 0, got {faces.shape}")
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise RendererError(f"model {obj_id}: face indices must lie in [0, {len(vertices) - 1}]")
        if colors is not None:
            colors = np.asarray(colors)
            if colors.shape[0] != len(vertices) or colors.ndim != 2 or colors.shape[1] < 3:
                raise RendererError(f"model {obj_id}: colors must be (V, 3), got {colors.shape}")
            colors = colors[:, :3].astype(np.float64) / (255.0 if colors.dtype == np.uint8 else 1.0)
        if cull_back_faces is None:
            cull_back_faces = closed_outward_mesh(vertices, faces)
        self._backend.add_model(int(obj_id), vertices, faces.astype(np.int64), colors, bool(cull_back_faces))
        self.model_ids.add(int(obj_id))

    def add_mesh(self, obj_id: int, mesh) -> None:
        """A trimesh.Trimesh (e.g. from :func:`bopdist_eval.data.models.load_mesh`), vertex colours kept."""
        colors = None
        visual = getattr(mesh, "visual", None)
        if visual is not None and getattr(visual, "kind", None) == "vertex":
            colors = np.asarray(visual.vertex_colors)[:, :3]
        self.add_model(obj_id, mesh.vertices, mesh.faces, colors)

    # Rendering -----------------------------------------------------------------------------
    def _prepare(self, K, instances) -> tuple[np.ndarray, list[RenderInstance]]:
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise RendererError(f"K must be (3, 3), got {K.shape}")
        prepared = _as_instances(instances)
        missing = sorted({item.obj_id for item in prepared} - self.model_ids)
        if missing:
            raise RendererError(f"no model added for obj_id {', '.join(map(str, missing))}")
        if len(prepared) > np.iinfo(np.int16).max:
            raise RendererError(f"{len(prepared)} instances: at most {np.iinfo(np.int16).max} per render")
        return K, prepared

    def render(self, K: np.ndarray, instances: Sequence, near: float = 10.0, far: float = 10000.0,
               shading: ShadingParams | None = None, outputs: Sequence[str] = ALL_OUTPUTS) -> RenderOutput:
        """All instances in one pass, mutually occluding.

        K: (3, 3); instances: [(obj_id, R (3, 3), t (3,) mm[, tint]), ...] or RenderInstance;
        near, far: clipping depths (mm); shading: RGB shading (default ShadingParams());
        outputs: a subset of :data:`ALL_OUTPUTS`. Returns a :class:`RenderOutput`; its
        ``mask_full(i)`` renders the instances alone on first use.
        """
        unknown = sorted(set(outputs) - set(ALL_OUTPUTS))
        if unknown:
            raise RendererError(f"unknown outputs {unknown}: choose from {', '.join(ALL_OUTPUTS)}")
        K, prepared = self._prepare(K, instances)
        images = self._backend.render(K, prepared, float(near), float(far), shading or ShadingParams(),
                                      tuple(name for name in ALL_OUTPUTS if name in outputs))
        return RenderOutput(**images, instances_count=len(prepared),
                            full_depths_fn=lambda: self._backend.render_full_depths(
                                K, prepared, float(near), float(far), PixelWindow(0, 0, self.width, self.height)))

    def render_full_depths(self, K: np.ndarray, instances: Sequence, near: float = 10.0, far: float = 10000.0,
                           window: PixelWindow | None = None) -> np.ndarray:
        """Each instance rendered alone: (N, h, w) float32 depth in mm, 0 = background.

        window: the pixels to render (default the image); a window larger than the image gives
        the silhouette parts of truncated objects (BOP counts px_count_all that way).
        """
        K, prepared = self._prepare(K, instances)
        window = window or PixelWindow(0, 0, self.width, self.height)
        if not prepared:
            return np.zeros((0, window.height, window.width), dtype=np.float32)
        return self._backend.render_full_depths(K, prepared, float(near), float(far), window)

    def render_masks(self, K: np.ndarray, instances: Sequence, near: float = 10.0, far: float = 10000.0,
                     window: PixelWindow | None = None) -> np.ndarray:
        """(N, h, w) bool: each instance's full silhouette (rendered alone)."""
        return self.render_full_depths(K, instances, near, far, window) > 0

    # Lifetime ------------------------------------------------------------------------------
    def release(self) -> None:
        """Free the GL context and its buffers; the renderer can be used again (a new context)."""
        self._backend.release()

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _moderngl_backend():
    from bopdist_eval.render.moderngl_backend import ModernglBackend

    return ModernglBackend


def _pyrender_backend():
    from bopdist_eval.render.pyrender_backend import PyrenderBackend

    return PyrenderBackend


#: Backend name -> a function returning the backend class (imported only when chosen).
BACKENDS: dict[str, Callable[[], type]] = {"moderngl": _moderngl_backend, "pyrender": _pyrender_backend}


def egl_unavailable_reason(backend: str = "moderngl") -> str | None:
    """None when ``backend`` can create a context here, else why not (for skipping tests).

    Creates and releases a tiny context in this process: call it before forking, or not at all.
    """
    try:
        with Renderer(4, 4, backend) as renderer:
            renderer.add_model(0, np.eye(3), np.array([[0, 1, 2]]))
            renderer.render(np.diag([4.0, 4.0, 1.0]), [(0, np.eye(3), np.array([0.0, 0.0, 100.0]))],
                            outputs=("depth",))
    except RendererUnavailable as error:
        return str(error)
    return None
