"""armo.Camera / armo.CameraGroup projection against OpenCV and a direct NumPy formula."""

from __future__ import annotations

import numpy as np
import pytest

import armo
from armo.cameras import Camera, CameraGroup

cv2 = pytest.importorskip("cv2")


def random_camera(rng: np.random.Generator, name: str, *, skew: float = 0.0, n_distortion: int = 8) -> Camera:
    f = rng.uniform(600.0, 1200.0)
    matrix = np.array([[f, skew, rng.uniform(300, 340)], [0.0, f * rng.uniform(0.95, 1.05), rng.uniform(220, 260)], [0, 0, 1]])
    distortion = rng.uniform(-1, 1, 8) * np.array([0.3, 0.1, 0.01, 0.01, 0.05, 0.2, 0.05, 0.02])
    rotvec = rng.uniform(-0.6, 0.6, 3) + np.array([0.0, 0.0, rng.uniform(-3, 3)])
    translation = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.4, 0.7)])
    return Camera(name, (640, 480), matrix, distortion[:n_distortion], rotvec, translation)


def random_group(seed: int, n: int = 4, **kwargs) -> CameraGroup:
    rng = np.random.default_rng(seed)
    return CameraGroup([random_camera(rng, f"cam{i}", **kwargs) for i in range(n)])


def numpy_projection(camera: Camera, points: np.ndarray) -> np.ndarray:
    """The model of the module docs, written out in NumPy (skew included)."""
    pc = points @ camera.rotation_camera_from_world.T + camera.translation_camera_from_world_m
    x, y = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]
    k1, k2, p1, p2, k3, k4, k5, k6 = camera.distortion
    r2 = x * x + y * y
    q = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
    xd = x * q + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * q + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    k = camera.matrix
    return np.stack([k[0, 0] * xd + k[0, 1] * yd + k[0, 2], k[1, 1] * yd + k[1, 2]], axis=-1)


def test_group_project_matches_cv2_project_points_with_full_rational_distortion():
    group = random_group(0, n=5)
    rng = np.random.default_rng(1)
    points = rng.uniform(-0.08, 0.08, (500, 3))
    pixels = group.project(points)
    assert pixels.shape == (5, 500, 2)
    for c, camera in enumerate(group):
        expected, _ = cv2.projectPoints(
            points, camera.rotvec_camera_from_world, camera.translation_camera_from_world_m, camera.matrix, camera.distortion
        )
        np.testing.assert_allclose(pixels[c], expected[:, 0, :], rtol=0, atol=1e-9)


@pytest.mark.parametrize("n_distortion", [4, 5])
def test_short_distortion_vectors_are_padded_and_match_cv2(n_distortion):
    group = random_group(2, n=3, n_distortion=n_distortion)
    points = np.random.default_rng(3).uniform(-0.08, 0.08, (100, 3))
    for camera, pixels in zip(group, group.project(points)):
        assert camera.distortion.shape == (8,) and np.all(camera.distortion[n_distortion:] == 0)
        expected, _ = cv2.projectPoints(
            points, camera.rotvec_camera_from_world, camera.translation_camera_from_world_m, camera.matrix,
            camera.distortion[:n_distortion],
        )
        np.testing.assert_allclose(pixels, expected[:, 0, :], rtol=0, atol=1e-9)


def test_skew_is_applied_as_in_the_numpy_formula():
    group = random_group(4, n=3, skew=3.5)
    points = np.random.default_rng(5).uniform(-0.08, 0.08, (200, 3))
    pixels = group.project(points)
    for c, camera in enumerate(group):
        np.testing.assert_allclose(pixels[c], numpy_projection(camera, points), rtol=0, atol=1e-9)
    # skew really moves u by skew · y'' (and cv2, which ignores it, disagrees)
    camera = group[0]
    expected, _ = cv2.projectPoints(
        points, camera.rotvec_camera_from_world, camera.translation_camera_from_world_m, camera.matrix, camera.distortion
    )
    assert np.abs(pixels[0, :, 0] - expected[:, 0, 0]).max() > 0.01


def test_points_behind_the_camera_project_to_nan():
    camera = Camera("front", (640, 480), [[800, 0, 320], [0, 800, 240], [0, 0, 1]], np.zeros(5), np.zeros(3), [0.0, 0.0, 0.5])
    points = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.6], [0.01, 0.0, -0.5], [np.nan, 0.0, 0.0]])
    pixels = camera.project(points)
    np.testing.assert_allclose(pixels[0], [320.0, 240.0])
    assert np.all(np.isnan(pixels[1:]))


def test_project_keeps_leading_axes_and_single_camera_agrees_with_group():
    group = random_group(6, n=2)
    points = np.random.default_rng(7).uniform(-0.05, 0.05, (3, 4, 3))
    pixels = group.project(points)
    assert pixels.shape == (2, 3, 4, 2)
    np.testing.assert_array_equal(pixels[1], group[1].project(points))
    np.testing.assert_array_equal(pixels[0], group["cam0"].project(points))
    with pytest.raises(armo.ShapeError, match="points"):
        group.project(np.zeros((4, 2)))


def test_extrinsic_properties_are_consistent():
    camera = random_group(8, n=1)[0]
    world_from_camera = camera.world_from_camera
    np.testing.assert_allclose(world_from_camera @ camera.camera_from_world, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(world_from_camera[:3, 3], camera.position_m, atol=1e-15)
    rotation, _ = cv2.Rodrigues(camera.rotvec_camera_from_world)
    np.testing.assert_allclose(camera.rotation_camera_from_world, rotation, atol=1e-12)
    # the centre projects nowhere: it is on the camera plane
    assert np.all(np.isnan(camera.project(camera.position_m)))


@pytest.mark.parametrize(
    "field, kwargs",
    [
        ("matrix", dict(matrix=[[np.nan, 0, 320], [0, 800, 240], [0, 0, 1]])),
        ("distortion", dict(distortion=[0.1, np.nan, 0, 0, 0])),
        ("rotvec_camera_from_world", dict(rotvec=[0.0, np.inf, 0.0])),
        ("translation_camera_from_world_m", dict(translation=[0.0, 0.0, np.nan])),
        ("focal", dict(matrix=[[-800, 0, 320], [0, 800, 240], [0, 0, 1]])),
        ("image_size_px", dict(size=(0, 480))),
    ],
)
def test_invalid_calibration_values_name_the_camera_and_the_field(field, kwargs):
    args = dict(size=(640, 480), matrix=[[800, 0, 320], [0, 800, 240], [0, 0, 1]], distortion=np.zeros(5),
                rotvec=np.zeros(3), translation=[0.0, 0.0, 0.5])
    args.update(kwargs)
    with pytest.raises(armo.InvalidValueError, match=f"'side-left'.*{field}"):
        Camera("side-left", args["size"], args["matrix"], args["distortion"], args["rotvec"], args["translation"])


def test_bad_shapes_raise_shape_error():
    with pytest.raises(armo.ShapeError, match="distortion"):
        Camera("a", (640, 480), np.eye(3), np.zeros(6), np.zeros(3), np.zeros(3))
    with pytest.raises(armo.ShapeError, match="matrix"):
        Camera("a", (640, 480), np.eye(2), np.zeros(5), np.zeros(3), np.zeros(3))


def test_native_binding_rejects_bad_shapes_naming_the_argument():
    from armo import _native

    group = random_group(9, n=2)
    names, sizes, matrices, distortions, rotvecs, translations = group._arrays()
    with pytest.raises(armo.ShapeError, match="distortions"):
        _native.project_points((names, sizes, matrices, distortions[:, :5], rotvecs, translations), np.zeros((1, 3)))
    with pytest.raises(armo.ShapeError, match="observations"):
        _native.triangulate(group._arrays(), np.zeros((1, 3, 2, 3)), threshold_px=5.0)
    with pytest.raises(armo.InvalidValueError, match="threshold_px"):
        _native.triangulate(group._arrays(), np.zeros((1, 2, 2, 3)), threshold_px=-1.0)


def test_group_indexing_names_and_dict_round_trip():
    group = random_group(10, n=3, skew=1.0)
    assert len(group) == 3 and group.names == ("cam0", "cam1", "cam2")
    assert group["cam2"] is group[2] and group[-1] is group[2]
    with pytest.raises(KeyError, match="cam9"):
        group["cam9"]
    tables = group.to_dict()
    assert set(tables) == {"cam_0", "cam_1", "cam_2", "metadata"}
    assert set(tables["cam_0"]) == {"name", "size", "matrix", "distortions", "rotation", "translation"}
    assert CameraGroup.from_dict(tables) == group
    assert CameraGroup.from_cameras(list(group)) == group
    # a rotation given as a matrix, and cam_10 read after cam_2 (not in string order)
    tables = {f"cam_{i}": random_group(20 + i, n=1)[0].to_dict() | {"name": f"c{i}"} for i in range(12)}
    matrix_table = dict(tables["cam_3"])
    matrix_table["rotation"] = Camera.from_dict(matrix_table).rotation_camera_from_world.tolist()
    tables["cam_3"] = matrix_table
    read = CameraGroup.from_dict(tables)
    assert read.names == tuple(f"c{i}" for i in range(12))
    np.testing.assert_allclose(read[3].rotvec_camera_from_world, Camera.from_dict(tables["cam_3"]).rotvec_camera_from_world)
    with pytest.raises(armo.InvalidValueError, match="unique"):
        CameraGroup([group[0], group[0]])


def test_from_dict_nan_is_an_invalid_value_naming_the_camera():
    table = random_group(11, n=1)[0].to_dict()
    table["translation"] = [0.0, float("nan"), 0.5]
    with pytest.raises(armo.InvalidValueError, match="'cam0'.*translation"):
        CameraGroup.from_dict({"cam_0": table})


def test_rotation_matrix_to_rotvec_is_robust_near_pi():
    from armo.cameras import _rotation_from_rotvec, _rotvec_from_rotation

    for rotvec in ([0.0, 0.0, np.pi - 1e-9], [1e-10, 0, 0], [0.3, -2.0, 1.0], np.array([1.0, 1.0, -1.0]) / np.sqrt(3) * 3.1):
        rotvec = np.asarray(rotvec, dtype=float)
        back = _rotvec_from_rotation(_rotation_from_rotvec(rotvec), "x")
        np.testing.assert_allclose(back, rotvec, atol=1e-8)
