"""The default backend: moderngl on a standalone EGL context (Mesa llvmpipe on a CPU, any GPU driver).

Each output is one attachment of one framebuffer (multiple render targets), so RGB, depth,
object coordinates, normals and ids of mutually occluding instances come from one pass. No
multisampling: it would average depths and ids across silhouettes. Depth is the camera-space z
interpolated per fragment (perspective-correct), never read back from the nonlinear depth buffer,
which only decides visibility. Ids are stored plus one so that a cleared attachment (0) means
background; no integer clear value is needed. Normals are the visible faces' own, looked up from
the triangle ids after the pass and turned towards the camera.

Full masks (each instance alone) come from one more pass without depth test: instance k writes
its depth into channel k % 4 of attachment k // 4 with MIN blending, so up to 32 instances need
one pass and the result is each one's own z-buffer.
"""

from __future__ import annotations

import os

import numpy as np

from bopdist_eval.render.camera import PixelWindow, projection_matrix
from bopdist_eval.render.types import RendererError, RendererUnavailable, RenderInstance, ShadingParams

# Attachment per output: (components stored, components read, moderngl dtype, numpy dtype).
_ATTACHMENTS = {
    "rgb": (4, 3, "f1", np.uint8),
    "depth": (1, 1, "f4", np.float32),
    "xyz": (4, 3, "f4", np.float32),
    "instance": (1, 1, "i2", np.int16),
    "triangle": (1, 1, "i4", np.int32),
}

_GLSL_OUT_TYPES = {"rgb": "vec4", "depth": "float", "xyz": "vec4", "instance": "int", "triangle": "int"}

# Depths of instances rendered alone are min-blended into the channels of float attachments,
# cleared to this "nothing here" value: one pass renders 4 instances per attachment.
_NO_SURFACE = 1.0e30

# The scene program is assembled from the outputs asked for (#defines), so a render of depth and
# ids alone pays for nothing else. On llvmpipe a T-LESS CAD model has many triangles smaller than
# a pixel and the cost is per triangle: as much as possible is computed per vertex and passed flat.
_VERTEX_SHADER = """#version 330
uniform mat4 u_projection;
uniform mat3 u_rotation;
uniform vec3 u_translation;
in vec3 in_position;
out vec3 v_camera;
#ifdef SHADING
in vec3 in_normal;
uniform vec3 u_albedo;
uniform vec3 u_light_direction;
uniform float u_ambient;
uniform float u_diffuse;
uniform float u_specular;
uniform float u_shininess;
#ifdef VERTEX_COLORS
in vec3 in_color;
out vec3 v_rgb;
#else
flat out vec3 v_rgb;
#endif
#endif
#ifdef TRIANGLE_IDS
flat out int v_triangle;
#endif
void main() {
    v_camera = u_rotation * in_position + u_translation;
    gl_Position = u_projection * vec4(v_camera, 1.0);
#ifdef SHADING
    // n . x is the same at every point of a face's plane: all three vertices flip alike.
    vec3 normal = u_rotation * in_normal;
    if (dot(normal, v_camera) > 0.0) normal = -normal;
    vec3 light = normalize(u_light_direction);
    float lambert = max(dot(normal, light), 0.0);
    float highlight = lambert > 0.0
        ? pow(max(dot(reflect(-light, normal), normalize(-v_camera)), 0.0), u_shininess) : 0.0;
    vec3 albedo = u_albedo;
#ifdef VERTEX_COLORS
    albedo *= in_color;
#endif
    v_rgb = clamp(albedo * (u_ambient + u_diffuse * lambert) + vec3(u_specular * highlight), 0.0, 1.0);
#endif
#ifdef TRIANGLE_IDS
    v_triangle = gl_VertexID / 3;  // models are drawn as triangle soups: vertices 3i, 3i+1, 3i+2
#endif
}
"""

_FRAGMENT_WRITES = {
    "rgb": "o_rgb = vec4(v_rgb, 1.0);",
    "depth": "o_depth = v_camera.z;",
    # Model coordinates from the camera point, R^T (x_c - t) (a row vector times R is R^T x): one
    # interpolated vector instead of two.
    "xyz": "o_xyz = vec4((v_camera - u_translation) * u_rotation, 1.0);",
    "instance": "o_instance = u_instance + 1;",
    "triangle": "o_triangle = v_triangle + 1;",
}

_FRAGMENT_SHADER = """#version 330
uniform int u_instance;
uniform mat3 u_rotation;
uniform vec3 u_translation;
in vec3 v_camera;
#ifdef SHADING
#ifdef VERTEX_COLORS
in vec3 v_rgb;
#else
flat in vec3 v_rgb;
#endif
#endif
#ifdef TRIANGLE_IDS
flat in int v_triangle;
#endif
"""


def _scene_program_sources(outputs: tuple[str, ...], vertex_colors: bool) -> tuple[str, str]:
    """(vertex shader, fragment shader) writing ``outputs`` to attachments 0, 1, ... in that order."""
    shading = "rgb" in outputs
    defines = {"SHADING": shading,
               "VERTEX_COLORS": shading and vertex_colors, "TRIANGLE_IDS": "triangle" in outputs}
    header = "#version 330\n" + "".join(f"#define {name}\n" for name, on in defines.items() if on)
    declarations = "".join(f"layout(location = {location}) out {_GLSL_OUT_TYPES[name]} o_{name};\n"
                           for location, name in enumerate(outputs))
    body = "".join(f"    {_FRAGMENT_WRITES[name]}\n" for name in outputs)
    fragment = _FRAGMENT_SHADER.replace("#version 330\n", header, 1) + declarations + "void main() {\n" + body + "}\n"
    return _VERTEX_SHADER.replace("#version 330\n", header, 1), fragment


_DEPTH_VERTEX_SHADER = """#version 330
uniform mat4 u_projection;
uniform mat3 u_rotation;
uniform vec3 u_translation;
in vec3 in_position;
out float v_depth;
void main() {
    vec3 camera = u_rotation * in_position + u_translation;
    v_depth = camera.z;
    gl_Position = u_projection * vec4(camera, 1.0);
}
"""


def _depth_fragment_shader(attachments: int) -> str:
    declarations = "\n".join(f"layout(location = {k}) out vec4 o_{k};" for k in range(attachments))
    writes = "\n".join(f"    o_{k} = (u_slot / 4 == {k}) ? mine : nothing;" for k in range(attachments))
    return f"""#version 330
uniform int u_slot;
in float v_depth;
{declarations}
void main() {{
    vec4 nothing = vec4({_NO_SURFACE:.1e});
    vec4 mine = nothing;
    mine[u_slot % 4] = v_depth;
{writes}
}}
"""


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit normals of the faces, (F, 3) float64 (zero for degenerate faces; the sign is irrelevant)."""
    corners = vertices[faces]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)


class _GpuModel:
    """One model's buffers and its vertex arrays (one per program that draws it).

    The model is uploaded as a triangle soup (3 vertices per face, no index buffer): the face
    index is then gl_VertexID / 3, passed flat to the fragments, and each vertex carries its face's
    normal for shading. On llvmpipe this is faster than gl_PrimitiveID, which sends every
    primitive through a non-JIT assembly stage (26 -> 17 ms for four T-LESS CAD models at
    720x540), or than normals from screen-space derivatives.
    """

    def __init__(self, ctx, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None, cull: bool):
        self.positions = ctx.buffer(vertices[faces].astype("f4").tobytes())
        self.normals = ctx.buffer(np.repeat(face_normals(vertices, faces), 3, axis=0).astype("f4").tobytes())
        self.colors = ctx.buffer(colors[faces].astype("f4").tobytes()) if colors is not None else None
        self.cull = cull
        self.vertex_arrays: dict = {}

    def buffers(self):
        return [buffer for buffer in (self.positions, self.normals, self.colors) if buffer is not None]

    def vertex_array(self, ctx, key, program):
        if key not in self.vertex_arrays:
            content = [(self.positions, "3f", "in_position")]
            if "in_normal" in program:
                content.append((self.normals, "3f", "in_normal"))
            if self.colors is not None and "in_color" in program:
                content.append((self.colors, "3f", "in_color"))
            self.vertex_arrays[key] = ctx.vertex_array(program, content)
        return self.vertex_arrays[key]


class ModernglBackend:
    """See the module docstring. Models are kept on the CPU and uploaded with the context.

    cull: per model, whether back faces are skipped (about 40% faster on llvmpipe); decided by
    the front end, which allows it only for closed, consistently outward-wound meshes, where a
    back face is never the visible surface.
    """

    name = "moderngl"

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height
        self._models: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray | None, bool]] = {}
        self._ctx = None
        self._pid = None
        self._gpu_models: dict[int, _GpuModel] = {}
        self._programs: dict = {}
        self._framebuffers: dict = {}
        self._face_normal_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    # Context -------------------------------------------------------------------------------
    def _context(self):
        if self._ctx is not None:
            if os.getpid() != self._pid:
                raise RendererError(
                    f"this renderer's GL context was created in process {self._pid} and cannot be used after a fork "
                    f"(process {os.getpid()}): create the Renderer in the worker process")
            return self._ctx
        try:
            import moderngl
        except ImportError:
            raise RendererUnavailable("the moderngl backend needs the moderngl package: pip install moderngl") from None
        try:
            ctx = moderngl.create_standalone_context(backend="egl", require=330)
        except Exception as error:  # glcontext raises plain Exceptions for missing libraries or devices
            raise RendererUnavailable(
                f"could not create an EGL OpenGL context ({error}); on Debian/Ubuntu install "
                "libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri (make system-packages)") from None
        self._ctx, self._pid = ctx, os.getpid()
        self._max_attachments = max(1, min(8, int(ctx.info.get("GL_MAX_DRAW_BUFFERS", 8)),
                                           int(ctx.info.get("GL_MAX_COLOR_ATTACHMENTS", 8))))
        # Image row v is window row v (see camera.py), a mirror of OpenGL's y-up window: faces
        # that are counter-clockwise seen from outside arrive clockwise.
        ctx.front_face = "cw"
        ctx.cull_face = "back"
        return ctx

    def release(self) -> None:
        if self._ctx is not None and os.getpid() == self._pid:
            self._ctx.release()  # its buffers, programs and framebuffers go with it
        self._ctx, self._pid = None, None
        self._gpu_models.clear()
        self._programs.clear()
        self._framebuffers.clear()

    # Models --------------------------------------------------------------------------------
    def add_model(self, obj_id: int, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None,
                  cull: bool = False) -> None:
        self._models[obj_id] = (vertices, faces, colors, cull)
        self._face_normal_cache.pop(obj_id, None)
        stale = self._gpu_models.pop(obj_id, None)  # uploaded again on next use
        if stale is not None and self._ctx is not None and os.getpid() == self._pid:
            with self._ctx:
                for vertex_array in stale.vertex_arrays.values():
                    vertex_array.release()
                for buffer in stale.buffers():
                    buffer.release()

    def _gpu_model(self, obj_id: int) -> _GpuModel:
        if obj_id not in self._gpu_models:
            self._gpu_models[obj_id] = _GpuModel(self._ctx, *self._models[obj_id])
        return self._gpu_models[obj_id]

    # Resources -----------------------------------------------------------------------------
    def _program(self, key, vertex_shader: str, fragment_shader: str):
        """Compiled once per key (the output set, vertex colours or not)."""
        if key not in self._programs:
            self._programs[key] = self._ctx.program(vertex_shader=vertex_shader, fragment_shader=fragment_shader)
        return self._programs[key]

    def _framebuffer(self, key, size, attachments):
        """Cached by key: the image size, and the windows of truncated objects (dropped past 16)."""
        if key not in self._framebuffers:
            windows = [old for old in self._framebuffers if old[2] != (self.width, self.height)]
            if len(windows) > 16:
                for old in windows:
                    framebuffer = self._framebuffers.pop(old)
                    for attachment in (*framebuffer.color_attachments, framebuffer.depth_attachment):
                        attachment.release()
                    framebuffer.release()
            colors = [self._ctx.renderbuffer(size, components, dtype=dtype) for components, dtype in attachments]
            self._framebuffers[key] = self._ctx.framebuffer(colors, self._ctx.depth_renderbuffer(size))
        return self._framebuffers[key]

    @staticmethod
    def _set_pose(program, projection: np.ndarray, instance: RenderInstance) -> None:
        program["u_projection"].write(projection.T.astype("f4").tobytes())  # GLSL matrices are column-major
        program["u_rotation"].write(instance.R.T.astype("f4").tobytes())
        program["u_translation"].write(instance.t.astype("f4").tobytes())

    @staticmethod
    def _set_uniform(program, name: str, value) -> None:
        if name in program:  # the GLSL compiler drops unused uniforms
            program[name].value = value

    def _draw(self, ctx, model: _GpuModel, key, program) -> None:
        import moderngl

        if model.cull:
            ctx.enable(moderngl.CULL_FACE)
        else:
            ctx.disable(moderngl.CULL_FACE)
        model.vertex_array(ctx, key, program).render(moderngl.TRIANGLES)

    # Rendering -----------------------------------------------------------------------------
    def render(self, K, instances: list[RenderInstance], near: float, far: float, shading: ShadingParams,
               outputs: tuple[str, ...]) -> dict:
        ctx = self._context()
        with ctx:  # current for these calls only: other renderers (or libraries) have their own contexts
            return self._render(ctx, K, instances, near, far, shading, outputs)

    def _render(self, ctx, K, instances, near, far, shading, requested) -> dict:
        import moderngl

        # Normals come from the triangle ids after the pass (exact face normals): on llvmpipe one
        # more float target costs more (about 7 ms of 35 at 720x540) than the numpy lookup.
        extra = ("instance", "triangle") if "normal" in requested else ()
        outputs = tuple(name for name in _GLSL_OUT_TYPES if name in requested or name in extra)
        size = (self.width, self.height)
        framebuffer = self._framebuffer(("scene", outputs, size), size,
                                        [(_ATTACHMENTS[name][0], _ATTACHMENTS[name][2]) for name in outputs])
        projection = projection_matrix(K, PixelWindow(0, 0, self.width, self.height), near, far)
        framebuffer.use()
        ctx.disable(moderngl.BLEND)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"
        framebuffer.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        # Nearest first: the depth test then rejects hidden fragments before they are shaded.
        order = sorted(range(len(instances)), key=lambda index: instances[index].t[2])
        for index in order:
            instance = instances[index]
            model = self._gpu_model(instance.obj_id)
            colored = model.colors is not None and "rgb" in outputs
            key = ("scene", outputs, colored)
            program = self._program(key, *_scene_program_sources(outputs, colored))
            self._set_pose(program, projection, instance)
            albedo = np.multiply(instance.tint, (1.0, 1.0, 1.0) if colored else shading.color)
            for name, value in (("u_light_direction", tuple(shading.light_direction)),
                                ("u_ambient", shading.ambient), ("u_diffuse", shading.diffuse),
                                ("u_specular", shading.specular), ("u_shininess", shading.shininess),
                                ("u_instance", index), ("u_albedo", tuple(float(c) for c in albedo))):
                self._set_uniform(program, name, value)
            self._draw(ctx, model, key, program)
        images = {}
        for attachment, name in enumerate(outputs):
            _, read_components, dtype, np_dtype = _ATTACHMENTS[name]
            shape = (self.height, self.width) if read_components == 1 else (self.height, self.width, read_components)
            image = np.empty(shape, dtype=np_dtype)
            framebuffer.read_into(image, components=read_components, attachment=attachment, dtype=dtype)
            if name in ("instance", "triangle"):
                image -= 1
            images[name] = image
        if "normal" in requested:
            images["normal"] = self._normals(instances, images["instance"], images["triangle"])
        return {name: image for name, image in images.items() if name in requested}

    def _normals(self, instances, instance_image: np.ndarray, triangle_image: np.ndarray) -> np.ndarray:
        """(H, W, 3) float32 camera-frame unit normals of the visible faces, towards the camera.

        A face faces the camera when n . x < 0 for its points x (camera frame); n . x is the same
        for every point of the face's plane, so the test needs no pixel ray:
        n_c . (R v + t) = n_m . v + n_m . (R^T t) for a vertex v of the face.
        """
        normals = np.zeros((self.height * self.width, 3), dtype=np.float32)
        covered = np.flatnonzero(instance_image.ravel() >= 0)
        owners = instance_image.ravel()[covered]
        triangles = triangle_image.ravel()[covered]
        for index, instance in enumerate(instances):
            where = owners == index
            if not where.any():
                continue
            model_normals, plane_offsets = self._face_planes(instance.obj_id)
            faces = triangles[where]
            n_model = model_normals[faces]
            side = plane_offsets[faces] + n_model @ (instance.R.T @ instance.t)
            normals[covered[where]] = (n_model @ instance.R.T) * -np.sign(side)[:, None]
        return normals.reshape(self.height, self.width, 3)

    def _face_planes(self, obj_id: int) -> tuple[np.ndarray, np.ndarray]:
        """Unit face normals (F, 3) and n . v of a face vertex (F,), model frame."""
        if obj_id not in self._face_normal_cache:
            vertices, faces, _, _ = self._models[obj_id]
            normals = face_normals(vertices, faces)
            self._face_normal_cache[obj_id] = (normals, np.einsum("fk,fk->f", normals, vertices[faces[:, 0]]))
        return self._face_normal_cache[obj_id]

    def render_full_depths(self, K, instances: list[RenderInstance], near: float, far: float,
                           window: PixelWindow) -> np.ndarray:
        ctx = self._context()
        with ctx:
            return self._render_full_depths(ctx, K, instances, near, far, window)

    def _render_full_depths(self, ctx, K, instances, near, far, window) -> np.ndarray:
        import moderngl

        per_pass = 4 * self._max_attachments
        size = (window.width, window.height)
        projection = projection_matrix(K, window, near, far)
        depths = np.empty((len(instances), window.height, window.width), dtype=np.float32)
        ctx.disable(moderngl.DEPTH_TEST)
        ctx.enable(moderngl.BLEND)
        ctx.blend_equation = moderngl.MIN
        try:
            for start in range(0, len(instances), per_pass):
                group = instances[start:start + per_pass]
                attachments = (len(group) + 3) // 4
                key = ("full", attachments)
                program = self._program(key, _DEPTH_VERTEX_SHADER, _depth_fragment_shader(attachments))
                framebuffer = self._framebuffer(("full", attachments, size), size, [(4, "f4")] * attachments)
                framebuffer.use()
                framebuffer.clear(_NO_SURFACE, _NO_SURFACE, _NO_SURFACE, _NO_SURFACE, depth=1.0)
                for slot, instance in enumerate(group):
                    self._set_pose(program, projection, instance)
                    program["u_slot"].value = slot
                    self._draw(ctx, self._gpu_model(instance.obj_id), key, program)
                channels = np.empty((window.height, window.width, 4), dtype=np.float32)
                for attachment in range(attachments):
                    framebuffer.read_into(channels, components=4, attachment=attachment, dtype="f4")
                    for channel in range(min(4, len(group) - 4 * attachment)):
                        depths[start + 4 * attachment + channel] = channels[..., channel]
        finally:
            ctx.disable(moderngl.BLEND)
            ctx.blend_equation = moderngl.FUNC_ADD
        depths[depths >= _NO_SURFACE * 0.5] = 0.0
        return depths
