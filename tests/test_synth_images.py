"""The synthetic world's infrared frames and masks (make_session(images=True), armo.synth.infrared)."""

from __future__ import annotations

import numpy as np
import pytest

import armo.synth
from armo.synth import infrared


@pytest.fixture(scope="module")
def session():
    return armo.synth.make_session(3, seed=5, images=True, lick_tube=True)


def test_images_and_masks_come_from_the_scene_and_are_deterministic(session) -> None:
    assert session.images.shape == session.masks.shape == (3, 8, 480, 640)
    assert session.images.dtype == session.masks.dtype == np.uint8
    again = armo.synth.make_session(3, seed=5, images=True, lick_tube=True)
    np.testing.assert_array_equal(again.images, session.images)
    other = armo.synth.make_session(3, seed=6, images=True, lick_tube=True)
    assert not np.array_equal(other.images, session.images)
    for t, c in [(0, 0), (2, 5)]:
        _, _, objects = session.render(t, c)
        np.testing.assert_array_equal(session.masks[t, c], infrared.class_mask(objects))
    counts = np.bincount(session.masks.ravel(), minlength=4)
    assert all(counts > 0), counts  # background, mouse, treadmill and occluders all appear
    # the same session without images is the same session
    plain = armo.synth.make_session(3, seed=5, lick_tube=True)
    np.testing.assert_array_equal(plain.keypoints, session.keypoints)
    assert plain.images is None and plain.masks is None


def test_the_mouse_and_props_are_lit_and_empty_space_is_dark(session) -> None:
    images, masks = session.images.astype(float), session.masks
    mean = [images[masks == k].mean() for k in range(4)]
    assert mean[0] < 10 < mean[1] and mean[3] > mean[1], mean
    # exposure changes from frame to frame and view to view
    mouse_means = np.array([[images[t, c][masks[t, c] == 1].mean() for c in range(8)] for t in range(3)])
    assert mouse_means.std() / mouse_means.mean() > 0.05


def test_keypoints_project_onto_the_mouse_where_visible(session) -> None:
    pixels, visible = session.projected_keypoints()
    assert pixels.shape == (3, 8, session.model.n_keypoints, 2) and visible.mean() > 0.5
    inside = np.rint(pixels[visible]).astype(int)
    t, c, _ = np.nonzero(visible)
    on = session.masks[t, c, np.clip(inside[:, 1], 0, 479), np.clip(inside[:, 0], 0, 639)]
    assert np.mean(on == 1) > 0.85  # a visible keypoint lies on the mouse's silhouette (or its edge)


def test_vignetting_and_falloff_of_a_plane_facing_the_camera() -> None:
    rng = np.random.default_rng(0)
    width, height, f = 200, 150, 100.0
    matrix = np.array([[f, 0, 99.5], [0, f, 74.5], [0, 0, 1.0]])
    depth = np.full((height, width), 0.3)
    vertices = np.array([[-1.0, -1.0, 0.3], [1.0, -1.0, 0.3], [0.0, 1.0, 0.3]])
    faces = np.array([[0, 1, 2]])
    dots = infrared.DotPattern(rng, width, height, spacing_px=1e6)  # no dots
    image = infrared.render_infrared(rng, matrix, depth, np.zeros((height, width), np.int64),
                                     np.full((height, width), armo.synth.MOUSE), vertices, faces,
                                     np.zeros((height, width, 3)), np.ones(1), dots, gain=0.5).astype(float)
    centre, corner = image[70:80, 95:105].mean(), image[:10, :10].mean()
    ray = np.hypot(95 / f, 70 / f)
    cos = 1 / np.sqrt(1 + ray ** 2)
    expected = (infrared.AMBIENT + cos) * cos ** 4 / (infrared.AMBIENT + 1.0)  # Lambert × cos⁴ vignetting
    assert abs((corner - 3) / (centre - 3) - expected) < 0.05 * expected + 0.02
