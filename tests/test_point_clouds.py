"""Point clouds: depth back-projection against exact renders, stereo depth against ground truth
(Middlebury aloe and a synthetic random-dot plane), and the cleaning chain."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import armo
from armo import _native
from armo.point_clouds import (
    StereoOptions,
    clean_cloud,
    crop_box,
    disparity_px,
    knn,
    points_from_depth,
    points_in_camera_from_depth,
    statistical_outlier_inliers,
    stereo_depth,
    voxel_downsample,
)

cv2 = pytest.importorskip("cv2")

FX, WIDTH, HEIGHT = 400.0, 640, 480
MATRIX = np.array([[FX, 0.0, 319.5], [0.0, FX, 239.5], [0.0, 0.0, 1.0]])


def _rotation(rotvec) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rotvec, dtype=np.float64))[0]


def _camera(name: str, rotation: np.ndarray, center_m: np.ndarray) -> armo.Camera:
    rotvec = cv2.Rodrigues(rotation)[0].reshape(3)
    return armo.Camera(name, (WIDTH, HEIGHT), MATRIX, np.zeros(5), rotvec, -rotation @ center_m)


# ---------------------------------------------------------------- Middlebury aloe (real stereo)


def _bad_pixel_rates(disparity: np.ndarray, truth: np.ndarray, first_column: int) -> dict[str, float]:
    """Shares of GT-known pixels right of ``first_column`` with |d − d_gt| > 1 or 2 px; a pixel
    without a disparity counts as bad."""
    region = truth > 0
    region[:, :first_column] = False
    error = np.abs(np.nan_to_num(disparity, nan=-1e3) - truth)
    return {"bad1": float((error > 1)[region].mean()), "bad2": float((error > 2)[region].mean()),
            "density": float(np.isfinite(disparity)[region].mean())}


def test_sgbm_on_middlebury_aloe_has_few_bad_pixels_and_wls_does_not_make_it_worse(shared_data: Path) -> None:
    folder = shared_data / "stereo"
    left = cv2.imread(str(folder / "aloeL.jpg"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(folder / "aloeR.jpg"), cv2.IMREAD_GRAYSCALE)
    truth = cv2.imread(str(folder / "aloeGT.png"), cv2.IMREAD_UNCHANGED).astype(np.float32)
    # the GT is at the images' resolution (1282×1110), disparities 43–211 px: no rescaling
    assert truth.shape == left.shape == right.shape == (1110, 1282)
    options = StereoOptions(min_disparity=16, num_disparities=208)
    # left of min + num disparities no match can be searched: scored from there on
    first_column = options.min_disparity + options.num_disparities
    sgbm = _bad_pixel_rates(disparity_px(left, right, options), truth, first_column)
    wls = _bad_pixel_rates(disparity_px(left, right, StereoOptions(min_disparity=16, num_disparities=208, wls=True)),
                           truth, first_column)
    print(f"aloe SGBM {sgbm}  SGBM+WLS {wls}")
    assert sgbm["bad2"] < 0.25
    assert sgbm["density"] > 0.8
    assert wls["bad2"] <= sgbm["bad2"]
    assert wls["density"] >= sgbm["density"]


# ---------------------------------------------------------------- synthetic random-dot plane


def _render_textured_plane(camera: armo.Camera, plane_point: np.ndarray, plane_normal: np.ndarray,
                           texture: np.ndarray, cell_m: float, supersample: int = 3) -> np.ndarray:
    """IR image of an infinite plane with value-noise texture (bilinear on a grid of ``cell_m``)."""
    e1 = np.cross(plane_normal, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(plane_normal, e1)
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)
    rotation = camera.rotation_camera_from_world
    center = camera.position_m
    image = np.zeros((HEIGHT, WIDTH))
    for du in offsets:
        for dv in offsets:
            rays_camera = np.stack([(u + du - MATRIX[0, 2]) / FX, (v + dv - MATRIX[1, 2]) / FX, np.ones_like(u)], -1)
            rays = rays_camera @ rotation  # Rᵀ d per row
            s = ((plane_point - center) @ plane_normal) / (rays @ plane_normal)
            hit = center + s[..., None] * rays - plane_point
            a, b = hit @ e1 / cell_m + texture.shape[1] / 2, hit @ e2 / cell_m + texture.shape[0] / 2
            i0, j0 = np.floor(b).astype(int), np.floor(a).astype(int)
            fb, fa = b - i0, a - j0
            n, m = texture.shape
            i1, j1 = (i0 + 1) % n, (j0 + 1) % m
            i0, j0 = i0 % n, j0 % m  # the texture tiles the plane
            t = texture
            image += ((1 - fb) * (1 - fa) * t[i0, j0] + (1 - fb) * fa * t[i0, j1]
                      + fb * (1 - fa) * t[i1, j0] + fb * fa * t[i1, j1])
    return np.clip(image / supersample**2 * 255, 0, 255).astype(np.uint8)


def test_sgbm_depth_of_a_random_dot_plane_at_30_cm_is_within_a_few_mm(rng: np.random.Generator) -> None:
    left_rotation = _rotation([0.1, -0.2, 0.05])
    left_center = np.array([0.01, 0.02, 0.03])
    left = _camera("left", left_rotation, left_center)
    # 50 mm along the left sensor's x, slightly toed in: rectification has work to do
    right = _camera("right", _rotation([0.0, -0.01, 0.0]) @ left_rotation, left_center + 0.05 * left_rotation[0])
    normal_camera = _rotation([0.25, -0.2, 0.0]) @ np.array([0.0, 0.0, -1.0])
    plane_point = left.world_from_camera[:3, :3] @ np.array([0.0, 0.0, 0.30]) + left_center
    plane_normal = left_rotation.T @ normal_camera
    texture = rng.random((600, 600))
    images = [_render_textured_plane(cam, plane_point, plane_normal, texture, cell_m=0.0015) for cam in (left, right)]
    depth = stereo_depth(images[0], images[1], left, right)
    points = depth.points_in_world()
    assert len(points) > 0.5 * WIDTH * HEIGHT
    error_m = np.abs((points - plane_point) @ plane_normal)
    print(f"plane at 0.30 m: median |error| {np.median(error_m) * 1e3:.3f} mm, 95% {np.percentile(error_m, 95) * 1e3:.2f} mm")
    assert np.median(error_m) < 0.002
    assert np.percentile(error_m, 90) < 0.005
    # the mask is in the original left image: keep the left half only
    mask = np.zeros((HEIGHT, WIDTH), bool)
    mask[:, : WIDTH // 2] = True
    in_left = depth.points_in_left_camera(mask)
    assert 0 < len(in_left) < len(points)
    assert np.percentile(in_left[:, 0] / in_left[:, 2] * FX + MATRIX[0, 2], 99) < WIDTH // 2 + 2


def test_stereo_refuses_a_right_sensor_on_the_left() -> None:
    left = _camera("left", np.eye(3), np.zeros(3))
    right = _camera("right", np.eye(3), np.array([-0.05, 0.0, 0.0]))
    with pytest.raises(armo.InvalidValueError, match="swap"):
        stereo_depth(np.zeros((HEIGHT, WIDTH), np.uint8), np.zeros((HEIGHT, WIDTH), np.uint8), left, right)


# ---------------------------------------------------------------- depth back-projection


def test_back_projected_render_lies_on_the_rendered_triangles() -> None:
    from armo.synth.rig import uv_sphere_mesh

    vertices, faces = uv_sphere_mesh(0.05, center_m=(0.01, -0.02, 0.3))
    depth, triangle, _ = _native.rasterize(vertices, faces, np.zeros(len(faces), np.int64), FX, FX,
                                           MATRIX[0, 2], MATRIX[1, 2], WIDTH, HEIGHT)
    mask = triangle >= 0
    points = points_in_camera_from_depth(depth, MATRIX, mask)
    assert len(points) == mask.sum() > 1000
    tri = faces[triangle[mask]]
    a, b, c = vertices[tri[:, 0]], vertices[tri[:, 1]], vertices[tri[:, 2]]
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    off_plane = np.abs(np.einsum("pi,pi->p", points - a, normal))
    assert off_plane.max() < 1e-6  # 1 µm: exact up to rounding
    # and on the sphere within its faceting
    assert np.abs(np.linalg.norm(points - [0.01, -0.02, 0.3], axis=1) - 0.05).max() < 0.5e-3


@pytest.fixture(scope="module")
def session():
    from armo import synth

    return synth.make_session(n_frames=2, seed=0)


def test_two_cameras_back_project_into_one_world_frame(session) -> None:
    from armo.synth import SPHERE, MOUSE

    radius = session.scene.sphere_radius_m
    inputs, cameras = [], []
    for view in session.depth_views[:2]:
        depth, _, objects = session.render(0, view)
        camera = session.cameras[view]
        on_sphere = points_from_depth(depth, camera, mask=objects == SPHERE)
        # the treadmill is centred at the world origin
        assert np.abs(np.linalg.norm(on_sphere, axis=1) - radius).max() < 1e-3
        inputs.append((depth, objects == MOUSE))
        cameras.append(camera)
    cloud = clean_cloud(inputs, cameras, voxel_m=0.001, max_points=3000)
    assert 100 < len(cloud.points) <= 3000
    truth = session.truth_vertices(0)
    _, distance_m = knn(truth, cloud.points, 1)
    assert np.median(distance_m) < 0.002
    assert np.percentile(distance_m, 95) < 0.005


# ---------------------------------------------------------------- cleaning


def _patch_with_outliers(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A dense 10 cm patch of a plane 0.3 m in front of a camera (camera frame), with 25 stray points."""
    patch = np.column_stack([rng.uniform(-0.05, 0.05, 8000), rng.uniform(-0.05, 0.05, 8000), np.full(8000, 0.3)])
    patch[:, 2] += rng.normal(0, 0.0005, len(patch))
    strays = rng.uniform([-0.1, -0.1, 0.2], [0.1, 0.1, 0.28], (25, 3))
    return patch, strays


def test_clean_cloud_removes_planted_outliers_crops_and_bounds_the_size(rng: np.random.Generator) -> None:
    patch, strays = _patch_with_outliers(rng)
    camera = _camera("c", _rotation([0.3, 0.1, -0.2]), np.array([0.1, -0.2, 0.25]))
    to_world = camera.world_from_camera
    patch_world = patch @ to_world[:3, :3].T + to_world[:3, 3]
    strays_world = strays @ to_world[:3, :3].T + to_world[:3, 3]
    # outlier removal alone: every stray goes, the patch stays
    cloud = np.concatenate([patch, strays])
    kept = statistical_outlier_inliers(cloud)
    assert not np.isin(np.arange(len(patch), len(cloud)), kept).any()
    assert len(kept) > 0.95 * len(patch)
    # the whole chain, crop box around the patch's left half (world frame)
    lo, hi = patch_world.min(axis=0) - 0.05, patch_world.max(axis=0) + 0.05
    result = clean_cloud([np.concatenate([patch, strays])], [camera], crop_box_m=(lo, hi), voxel_m=1e-4, max_points=None)
    assert result.n_merged == len(cloud)
    _, to_patch = knn(patch_world, result.points, 1)
    assert to_patch.max() < 0.002  # no stray survived: each is ≥ 2 cm off the plane
    assert result.counts.sum() == result.n_inliers
    # crop: only points inside the box survive
    half_hi = hi.copy()
    half_hi[0] = np.median(patch_world[:, 0])
    cropped = clean_cloud([patch], [camera], crop_box_m=(lo, half_hi), voxel_m=1e-4, max_points=None)
    assert 0.4 * len(patch) < cropped.n_cropped < 0.6 * len(patch)
    assert (cropped.points[:, 0] <= half_hi[0]).all()
    # bounded size: the voxel grows
    bounded = clean_cloud([patch], [camera], voxel_m=0.0005, max_points=500)
    assert len(bounded.points) <= 500 and bounded.voxel_m > 0.0005
    assert bounded.counts.sum() == bounded.n_inliers


def test_core_steps_do_not_depend_on_the_thread_count(rng: np.random.Generator) -> None:
    patch, strays = _patch_with_outliers(rng)
    cloud = np.concatenate([patch, strays, patch[:100]])  # with duplicates
    one = (knn(cloud, patch[:500], 8, n_threads=1), statistical_outlier_inliers(cloud, n_threads=1),
           voxel_downsample(cloud, 0.001, max_points=800, n_threads=1))
    two = (knn(cloud, patch[:500], 8, n_threads=2), statistical_outlier_inliers(cloud, n_threads=2),
           voxel_downsample(cloud, 0.001, max_points=800, n_threads=2))
    for a, b in zip([*one[0], one[1], *one[2][:2]], [*two[0], two[1], *two[2][:2]]):
        np.testing.assert_array_equal(a, b)
    assert one[2][2] == two[2][2]


def test_knn_matches_brute_force_from_python(rng: np.random.Generator) -> None:
    points = rng.normal(size=(300, 3))
    queries = rng.normal(size=(40, 3))
    indices, distances = knn(points, queries, 5)
    brute = np.linalg.norm(queries[:, None] - points[None], axis=2)
    np.testing.assert_array_equal(indices, np.argsort(brute, axis=1, kind="stable")[:, :5])
    np.testing.assert_allclose(distances, np.sort(brute, axis=1)[:, :5], rtol=1e-12)


def test_bad_input_raises_armo_errors() -> None:
    with pytest.raises(armo.ShapeError):
        knn(np.zeros((4, 2)), np.zeros((1, 3)), 1)
    with pytest.raises(armo.InvalidValueError):
        statistical_outlier_inliers(np.array([[0.0, np.nan, 0.0], [0.0, 0.0, 0.0]]))
    with pytest.raises(armo.InvalidValueError):
        crop_box(np.zeros((3, 3)), [1, 1, 1], [0, 0, 0])
    with pytest.raises(armo.InvalidValueError):
        voxel_downsample(np.zeros((3, 3)), -1.0)
    with pytest.raises(armo.ShapeError):
        points_in_camera_from_depth(np.ones((4, 4)), MATRIX, np.ones((4, 5), bool))
    with pytest.raises(armo.ShapeError):
        clean_cloud([np.zeros((3, 3))], [])
