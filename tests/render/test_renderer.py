"""The moderngl renderer against an independent ray caster, and its conventions."""

import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from bopdist_eval.render import RendererError, ShadingParams
from bopdist_eval.render.camera import PixelWindow, pixel_rays
from tests.render.raycast import cast_scene, posed_triangles

WIDTH, HEIGHT = 320, 240
K = np.array([[600.0, 0.0, 159.3], [0.0, 605.0, 121.7], [0.0, 0.0, 1.0]])


def scene_meshes():
    torus = trimesh.creation.torus(major_radius=30.0, minor_radius=10.0, major_sections=24, minor_sections=16)
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=25.0)
    box = trimesh.creation.box((50.0, 30.0, 20.0))
    return {1: (torus.vertices, torus.faces), 2: (sphere.vertices, sphere.faces), 3: (box.vertices, box.faces)}


def random_instances(rng, count=4):
    """Posed objects crowded in front of the camera, so that they occlude each other."""
    instances = []
    for index in range(count):
        R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
        t = np.array([rng.uniform(-50, 50), rng.uniform(-35, 35), rng.uniform(350, 550)])
        instances.append((1 + index % 3, R, t))
    return instances


@pytest.fixture
def scene_renderer(make_renderer):
    renderer = make_renderer(WIDTH, HEIGHT)
    for obj_id, (vertices, faces) in scene_meshes().items():
        renderer.add_model(obj_id, vertices, faces)
    return renderer


def boundary_pixels(instance: np.ndarray, depth: np.ndarray, jump_mm: float = 10.0) -> np.ndarray:
    """(H, W) bool: pixels next to a silhouette (another instance or a depth jump, 3x3 neighbourhood)."""
    padded_ids = np.pad(instance, 1, mode="edge")
    padded_depth = np.pad(depth, 1, mode="edge")
    near = np.zeros(instance.shape, dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            ids = padded_ids[1 + dy:1 + dy + instance.shape[0], 1 + dx:1 + dx + instance.shape[1]]
            depths = padded_depth[1 + dy:1 + dy + depth.shape[0], 1 + dx:1 + dx + depth.shape[1]]
            near |= (ids != instance) | (np.abs(depths - depth) > jump_mm)
    return near


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_depth_and_ids_match_ray_casting(scene_renderer, seed):
    rng = np.random.default_rng(seed)
    instances = random_instances(rng)
    out = scene_renderer.render(K, instances)
    covered = np.argwhere(out.instance >= 0)
    background = np.argwhere(out.instance < 0)
    assert len(covered) > 2000, "the random view should show the objects"
    pixels = np.vstack([covered[rng.choice(len(covered), 300, replace=False)],
                        background[rng.choice(len(background), 60, replace=False)]])
    rays = pixel_rays(K, PixelWindow(0, 0, WIDTH, HEIGHT))[pixels[:, 0], pixels[:, 1]]
    ray_depth, ray_instance, ray_triangle = cast_scene(rays, scene_meshes(), instances)

    gl_depth = out.depth[pixels[:, 0], pixels[:, 1]]
    gl_instance = out.instance[pixels[:, 0], pixels[:, 1]]
    gl_triangle = out.triangle[pixels[:, 0], pixels[:, 1]]
    inner = ~boundary_pixels(out.instance, out.depth)[pixels[:, 0], pixels[:, 1]]
    assert inner.sum() > 250
    # Away from silhouettes: same instance, same triangle (bar ties on shared edges), depth <= 0.5 mm off.
    assert np.array_equal(gl_instance[inner], ray_instance[inner])
    hit = inner & (ray_instance >= 0)
    assert np.max(np.abs(gl_depth[hit] - ray_depth[hit])) <= 0.5
    assert np.mean(gl_triangle[hit] == ray_triangle[hit]) >= 0.98
    assert np.all(gl_depth[inner & (ray_instance < 0)] == 0) and np.all(gl_triangle[ray_instance < 0] == -1)
    # Everywhere, silhouettes included: the pixel-centre rays agree nearly always.
    assert np.mean(gl_instance == ray_instance) >= 0.98


def test_xyz_normal_and_triangle_are_the_visible_surface(scene_renderer):
    instances = random_instances(np.random.default_rng(7))
    out = scene_renderer.render(K, instances)
    meshes = scene_meshes()
    rays = pixel_rays(K, PixelWindow(0, 0, WIDTH, HEIGHT))
    for index, (obj_id, R, t) in enumerate(instances):
        visible = out.mask_visib(index)
        camera_point = out.depth[visible][:, None] * rays[visible]
        # xyz maps back to the camera point through the pose.
        assert out.xyz[visible] @ R.T + t == pytest.approx(camera_point, abs=2e-3)
        # The point lies on the reported triangle, whose normal (towards the camera) is reported.
        vertices, faces = meshes[obj_id]
        corners = posed_triangles(vertices, faces, R, t)[out.triangle[visible]]
        normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        assert np.abs(np.einsum("nk,nk->n", camera_point - corners[:, 0], normals)).max() < 1e-2
        facing = np.sign(np.einsum("nk,nk->n", normals, rays[visible]))
        assert out.normal[visible] == pytest.approx(-facing[:, None] * normals, abs=1e-4)
        assert np.all(np.einsum("nk,nk->n", out.normal[visible], rays[visible]) <= 0)
    assert np.all(out.xyz[out.instance < 0] == 0) and np.all(out.normal[out.instance < 0] == 0)


def test_masks_are_consistent_with_depth(scene_renderer):
    instances = random_instances(np.random.default_rng(3), count=5)
    out = scene_renderer.render(K, instances, outputs=("depth", "instance"))
    assert out.rgb is None and out.xyz is None
    visible = np.stack([out.mask_visib(i) for i in range(len(instances))])
    assert np.array_equal(visible.sum(axis=0) > 0, out.depth > 0) and visible.sum(axis=0).max() == 1
    full_depths = out.full_depths()
    for index in range(len(instances)):
        alone = scene_renderer.render(K, [instances[index]], outputs=("depth",)).depth
        assert np.array_equal(out.mask_full(index), alone > 0)
        assert full_depths[index] == pytest.approx(alone, abs=1e-3)
        assert not np.any(visible[index] & ~out.mask_full(index))
        # Where an instance is visible, the scene depth is its own depth; elsewhere it is nearer.
        assert out.depth[visible[index]] == pytest.approx(full_depths[index][visible[index]], abs=1e-3)
        hidden = out.mask_full(index) & ~visible[index]
        assert np.all(out.depth[hidden] <= full_depths[index][hidden] + 1e-3)
    assert any((out.mask_full(i) & ~visible[i]).any() for i in range(len(instances))), "the view has occlusions"


def test_full_masks_of_many_instances_and_windows(make_renderer):
    renderer = make_renderer(160, 120)
    box = trimesh.creation.box((6.0, 6.0, 6.0))
    renderer.add_model(1, box.vertices, box.faces)
    camera = np.array([[300.0, 0.0, 79.6], [0.0, 300.0, 59.4], [0.0, 0.0, 1.0]])
    grid = [(1, Rotation.from_euler("xyz", [0.3 * i, 0.2, 0.1]).as_matrix(),
             np.array([-70.0 + 20.0 * (i % 8), -45.0 + 20.0 * (i // 8), 400.0 + i])) for i in range(40)]
    full = renderer.render_full_depths(camera, grid)  # 40 instances: two passes of 32 and 8
    assert full.shape == (40, 120, 160)
    for index in (0, 31, 32, 39):
        alone = renderer.render(camera, [grid[index]], outputs=("depth",)).depth
        assert full[index] == pytest.approx(alone, abs=1e-3) and (alone > 0).sum() > 10
    # A window larger than the image holds the image where they overlap, and more.
    window = PixelWindow(-160, -120, 480, 360)
    large = renderer.render_masks(camera, grid[:3], window=window)
    assert np.array_equal(large[:, 120:240, 160:320], full[:3] > 0)
    shifted = renderer.render_masks(camera, grid[:3], window=PixelWindow(10, 5, 40, 30))
    assert np.array_equal(shifted, full[:3, 5:35, 10:50] > 0)


def square_around(u: float, v: float, depth: float, half: float) -> np.ndarray:
    corners = np.array([[u - half, v - half], [u + half, v - half], [u + half, v + half], [u - half, v + half]])
    return np.c_[(corners[:, 0] - K[0, 2]) * depth / K[0, 0], (corners[:, 1] - K[1, 2]) * depth / K[1, 1],
                 np.full(4, depth)]


def test_pixel_centre_convention(make_renderer):
    """A point that K projects to (u, v) lands in pixel (round(u), round(v)), y down."""
    renderer = make_renderer(WIDTH, HEIGHT)
    rng = np.random.default_rng(5)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    for _ in range(20):
        u, v = rng.uniform(5, WIDTH - 5), rng.uniform(5, HEIGHT - 5)
        u, v = np.round(u) + rng.uniform(-0.4, 0.4), np.round(v) + rng.uniform(-0.4, 0.4)
        # A square 0.98 px wide around (u, v) covers exactly the one pixel centre nearest to it.
        renderer.add_model(1, square_around(u, v, 500.0, 0.49), faces)
        covered = np.argwhere(renderer.render(K, [(1, np.eye(3), np.zeros(3))], outputs=("instance",)).instance >= 0)
        assert covered.tolist() == [[int(np.round(v)), int(np.round(u))]]
    # A vertical edge at u = e: the first covered column is ceil(e), whichever side of .5 e falls.
    for edge in (100.3, 100.7, 57.45, 57.55):
        renderer.add_model(2, rectangle_from_column(edge), faces)
        instance = renderer.render(K, [(2, np.eye(3), np.zeros(3))], outputs=("instance",)).instance
        assert np.flatnonzero(instance[100] >= 0)[0] == int(np.ceil(edge))


def rectangle_from_column(edge: float) -> np.ndarray:
    """A rectangle at 500 mm from image column ``edge`` to 300, rows 20 to 200."""
    pixels = np.array([[edge, 20.0], [300.0, 20.0], [300.0, 200.0], [edge, 200.0]])
    return np.c_[(pixels[:, 0] - K[0, 2]) * 500.0 / K[0, 0], (pixels[:, 1] - K[1, 2]) * 500.0 / K[1, 1],
                 np.full(4, 500.0)]


def test_phong_shading_values(make_renderer):
    renderer = make_renderer(64, 48)
    camera = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])
    plane = np.array([[-100.0, -100.0, 0.0], [100.0, -100.0, 0.0], [100.0, 100.0, 0.0], [-100.0, 100.0, 0.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    renderer.add_model(1, plane, faces)
    renderer.add_model(2, plane, faces, colors=np.tile([0, 255, 0], (4, 1)).astype(np.uint8))
    matte = ShadingParams(specular=0.0)
    facing = (np.eye(3), np.array([0.0, 0.0, 500.0]))
    tilted = (Rotation.from_euler("x", 60, degrees=True).as_matrix(), np.array([0.0, 0.0, 500.0]))
    rgb = renderer.render(camera, [(1, *facing)], shading=matte, outputs=("rgb",)).rgb
    assert np.abs(rgb[24, 32].astype(int) - round(0.75 * 255)).max() <= 1  # color * (ambient + diffuse)
    rgb = renderer.render(camera, [(1, *tilted)], shading=matte, outputs=("rgb",)).rgb
    assert np.abs(rgb[24, 32].astype(int) - round(0.75 * (0.3 + 0.7 * 0.5) * 255)).max() <= 1  # cos 60 = 0.5
    rgb = renderer.render(camera, [(1, *facing, (1.0, 0.0, 0.0))], shading=matte, outputs=("rgb",)).rgb
    assert np.abs(rgb[24, 32].astype(int) - [191, 0, 0]).max() <= 1  # tinted
    rgb = renderer.render(camera, [(2, *facing)], shading=matte, outputs=("rgb",)).rgb
    assert np.abs(rgb[24, 32].astype(int) - [0, 255, 0]).max() <= 1  # vertex colours
    shiny = renderer.render(camera, [(1, *facing)], outputs=("rgb",)).rgb
    assert shiny[24, 32, 0] > round(0.75 * 255) + 10  # the default specular term adds a highlight
    small = renderer.render(camera, [(1, np.eye(3), np.array([0.0, 0.0, 5000.0]))], outputs=("rgb",)).rgb
    assert np.all(small[0, 0] == 0) and np.all(small[24, 32] > 0)  # black background


def test_back_face_culling_only_for_closed_outward_meshes(make_renderer):
    renderer = make_renderer(64, 48)
    camera = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])
    box = trimesh.creation.box((40.0, 40.0, 40.0))
    renderer.add_model(1, box.vertices, box.faces)                 # outward: culled, same result
    renderer.add_model(2, box.vertices, box.faces[:, ::-1])        # inward: drawn two-sided
    renderer.add_model(3, box.vertices, box.faces[:, ::-1], cull_back_faces=True)  # forced: wrong
    pose = (np.eye(3), np.array([0.0, 0.0, 300.0]))
    depths = [renderer.render(camera, [(obj_id, *pose)], outputs=("depth",)).depth[24, 32] for obj_id in (1, 2, 3)]
    assert depths[0] == pytest.approx(280.0, abs=1e-3) and depths[1] == pytest.approx(280.0, abs=1e-3)
    assert depths[2] == pytest.approx(320.0, abs=1e-3)


def test_errors_name_the_problem(make_renderer):
    renderer = make_renderer(32, 24)
    renderer.add_model(1, np.eye(3), np.array([[0, 1, 2]]))
    pose = (np.eye(3), np.array([0.0, 0.0, 100.0]))
    with pytest.raises(RendererError, match="no model added for obj_id 7"):
        renderer.render(K, [(7, *pose)])
    with pytest.raises(RendererError, match=r"K must be \(3, 3\)"):
        renderer.render(np.eye(4), [(1, *pose)])
    with pytest.raises(RendererError, match="unknown outputs"):
        renderer.render(K, [(1, *pose)], outputs=("depth", "albedo"))
    with pytest.raises(RendererError, match="face indices"):
        renderer.add_model(2, np.eye(3), np.array([[0, 1, 3]]))
    with pytest.raises(RendererError, match="unknown render backend"):
        type(renderer)(8, 8, backend="vulkan")
    out = renderer.render(K, [(1, *pose)], outputs=("depth",))
    with pytest.raises(RendererError, match="'instance' output"):
        out.mask_visib(0)
    with pytest.raises(IndexError, match="1 instances"):
        out.mask_full(1)


def test_no_gl_context_before_the_first_render():
    """Importing and constructing are fork-safe: moderngl is not even imported until a render."""
    code = ("import sys, numpy as np\n"
            "from bopdist_eval.render import Renderer\n"
            "from bopdist_eval.render.gt_info import write_gt_info\n"
            "renderer = Renderer(8, 8)\n"
            "renderer.add_model(1, np.eye(3), np.array([[0, 1, 2]]))\n"
            "print('moderngl' in sys.modules)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "False"


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_a_context_is_refused_after_fork(make_renderer):
    renderer = make_renderer(16, 16)
    renderer.add_model(1, np.eye(3), np.array([[0, 1, 2]]))
    pose = (np.eye(3), np.array([0.0, 0.0, 100.0]))
    renderer.render(K, [(1, *pose)], outputs=("depth",))
    pid = os.fork()
    if pid == 0:  # the child must not touch the parent's GL context
        try:
            renderer.render(K, [(1, *pose)], outputs=("depth",))
            code = 1
        except RendererError as error:
            code = 0 if "fork" in str(error) else 2
        except BaseException:
            code = 3
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0


def test_renderers_side_by_side_keep_their_own_contexts(make_renderer):
    box = trimesh.creation.box((40.0, 40.0, 40.0))
    camera = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])
    first, second = make_renderer(64, 48), make_renderer(48, 64)
    for renderer in (first, second):
        renderer.add_model(1, box.vertices, box.faces)
    pose = (1, np.eye(3), np.array([0.0, 0.0, 300.0]))
    before = first.render(camera, [pose]).depth
    second.render(camera, [pose])  # creates and uses another context
    assert np.array_equal(first.render(camera, [pose]).depth, before)
    second.release()
    assert np.array_equal(first.render(camera, [pose]).depth, before)
    first.release()  # and a released renderer starts a new context when used again
    assert np.array_equal(first.render(camera, [pose]).depth, before)


def test_backends_import_the_shared_types_not_the_renderer():
    # The renderer loads its backends lazily by name; the backends take the shared types from
    # render/types.py, so no import circle runs through renderer.py.
    import ast
    from pathlib import Path

    import bopdist_eval.render as render

    folder = Path(render.__file__).parent
    for name in ("moderngl_backend.py", "pyrender_backend.py", "types.py"):
        tree = ast.parse((folder / name).read_text())
        imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
        assert "bopdist_eval.render.renderer" not in imported, name
