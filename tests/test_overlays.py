"""Overlays of the fitted mesh on camera images (armo.overlays): where the pixels land, what the
videos and grids hold, which frames the sources give, and the errors on bad inputs."""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

import armo
from armo.cameras import Camera, CameraGroup
from armo.overlays import (
    KEYPOINT_PALETTE_RGB,
    ArraySource,
    OverlayInputError,
    OverlayRenderer,
    RecordingSource,
    SyntheticSource,
    VideoSource,
    overlay_frame,
    overlay_frames,
    overlay_grid,
    write_overlay_video,
)
from armo.overlays.cli import add_overlay_parser
from armo.overlays.images import to_rgb
from armo.results import ArrayObservations, fit_to_store
from armo.synth.depth import rasterize_numpy

N_FRAMES = 12
FPS = 60.0
#: radial and tangential distortion of the test camera (barrel, as most lenses)
DISTORTION = (-0.25, 0.05, 0.002, -0.001, 0.0)


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def session(model: armo.BodyModel):
    from armo.synth import make_session

    return make_session(n_frames=N_FRAMES, seed=1, model=model)


@pytest.fixture(scope="module")
def store(model: armo.BodyModel, session, tmp_path_factory) -> Path:
    """A tiny real fit written to a results store (a few seconds)."""
    path = tmp_path_factory.mktemp("overlays") / "results.h5"
    options = armo.FitOptions(shape_frames=6, shape_iterations=(20, 20), pose_iterations=(5, 10), batch_size=12, n_threads=1)
    fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), path, options=options,
                 fps=FPS, max_workers=1)
    return path


@pytest.fixture(scope="module")
def results(store: Path) -> armo.Results:
    return armo.load_results(store)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation taking direction ``a`` to direction ``b`` (Rodrigues)."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]) / s
    return np.eye(3) + s * k + (1 - c) * (k @ k)


@pytest.fixture(scope="module")
def distorted_results(results: armo.Results) -> armo.Results:
    """The results seen by a camera with strong barrel distortion, zoomed in, whose principal
    point is far from the mouse (so distortion moves its silhouette by 10-30 px)."""
    camera = results.cameras[0]
    matrix = np.array([[677.0, 0.0, 120.0], [0.0, 677.0, 100.0], [0.0, 0.0, 1.0]])
    centre = results.vertices([0])[0].mean(axis=0) @ camera.rotation_camera_from_world.T + camera.translation_camera_from_world_m
    wanted = np.linalg.solve(matrix, [320.0, 250.0, 1.0])  # the mouse's centre at pixel (320, 250)
    turn = rotation_between(centre, wanted)
    from armo.cameras import _rotvec_from_rotation

    distorted = Camera(camera.name, camera.image_size_px, matrix, DISTORTION,
                       _rotvec_from_rotation(turn @ camera.rotation_camera_from_world, camera.name),
                       turn @ camera.translation_camera_from_world_m)
    return dataclasses.replace(results, cameras=CameraGroup([distorted, *list(results.cameras)[1:]]))


def black(camera: Camera) -> np.ndarray:
    width, height = camera.image_size_px
    return np.zeros((height, width), dtype=np.uint8)


def centroid(image: np.ndarray, centre_px: np.ndarray, reach_px: float) -> np.ndarray:
    """Intensity-weighted centroid (x, y) of the pixels within ``reach_px`` of ``centre_px``."""
    x0, y0 = (int(np.floor(c - reach_px)) for c in centre_px)
    x1, y1 = (int(np.ceil(c + reach_px)) + 1 for c in centre_px)
    weight = image[y0:y1, x0:x1].astype(np.float64).sum(axis=2)
    rows, cols = np.mgrid[y0:y1, x0:x1]
    return np.array([(weight * cols).sum(), (weight * rows).sum()]) / weight.sum()


def isolated(pixels: np.ndarray, spacing_px: float, size_px: tuple[int, int], margin_px: float) -> np.ndarray:
    """Indices of the points farther than ``spacing_px`` from every other and inside the image."""
    distance = np.linalg.norm(pixels[:, None] - pixels[None], axis=-1)
    np.fill_diagonal(distance, np.inf)
    inside = np.all((pixels >= margin_px) & (pixels < np.array(size_px) - margin_px), axis=1)
    return np.flatnonzero(inside & (np.nanmin(distance, axis=1) > spacing_px))


# ----------------------------------------------------------------------------- where pixels land
def test_keypoint_markers_are_centred_on_the_distorted_projection(distorted_results: armo.Results) -> None:
    camera = distorted_results.cameras[0]
    radius = 3.0
    checked = 0
    for frame in (0, 6, 11):
        rgb = overlay_frame(distorted_results, camera.name, black(camera), frame, style="none", detections=False,
                            keypoint_radius_px=radius)
        expected = distorted_results.cameras.project(distorted_results.keypoints([frame])[0])[0]  # (K, 2), with distortion
        for k in isolated(expected, 2 * radius + 6, camera.image_size_px, radius + 4):
            assert np.linalg.norm(centroid(rgb, expected[k], radius + 2.5) - expected[k]) < 0.5
            # the marker's colour is the keypoint's palette colour, in every frame
            centre = np.rint(expected[k]).astype(int)
            assert np.abs(rgb[centre[1], centre[0]].astype(int) - KEYPOINT_PALETTE_RGB[k]).max() <= 2
            checked += 1
    assert checked >= 15


def test_detection_rings_are_centred_on_the_detections(distorted_results: armo.Results, rng: np.random.Generator) -> None:
    camera = distorted_results.cameras[0]
    renderer = OverlayRenderer(camera, distorted_results.model.faces, style="none", keypoints=False, detection_radius_px=5.0)
    grid = np.array([(60 + 100 * (k % 6), 80 + 120 * (k // 6)) for k in range(14)], dtype=np.float64)
    detections = np.column_stack([grid + rng.uniform(-0.5, 0.5, grid.shape), rng.uniform(0.1, 1.0, 14)])
    detections[3, 2] = 0.0  # not detected: not drawn
    rgb = renderer.draw(black(camera), None, detections_px=detections)
    for k in range(14):
        if k == 3:
            x, y = grid[3].astype(int)
            assert rgb[y - 10:y + 11, x - 10:x + 11].max() == 0
        else:
            assert np.linalg.norm(centroid(rgb, detections[k, :2], 7.5) - detections[k, :2]) < 0.5


def silhouette_of_projected_vertices(results: armo.Results, camera: Camera, frame: int) -> np.ndarray:
    """The mesh's silhouette from its vertices projected with distortion, each triangle filled
    with pixel centres inside it (NumPy, independent of the overlay's canvas and remap)."""
    pixels = CameraGroup([camera]).project(results.vertices([frame])[0])[0]
    flat = np.column_stack([pixels, np.ones(len(pixels))])  # (u, v, 1) through an identity pinhole is (u, v)
    faces = results.model.faces
    _, triangles, _ = rasterize_numpy(flat, faces, np.zeros(len(faces), np.int64), np.eye(3), camera.image_size_px)
    return triangles >= 0


def shaded_silhouette(results: armo.Results, camera: Camera, frame: int) -> np.ndarray:
    renderer = OverlayRenderer(camera, results.model.faces, style="shaded", alpha=1.0, keypoints=False)
    return renderer.render(black(camera), results.vertices([frame])[0]).max(axis=2) > 0


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


@pytest.mark.parametrize("frame", [0, 7])
def test_shaded_silhouette_matches_vertices_projected_with_distortion(distorted_results: armo.Results, frame: int) -> None:
    camera = distorted_results.cameras[0]
    overlay = shaded_silhouette(distorted_results, camera, frame)
    reference = silhouette_of_projected_vertices(distorted_results, camera, frame)
    assert reference.sum() > 5000
    assert iou(overlay, reference) > 0.95
    # the test can fail: ignoring the distortion (same pinhole) misses the silhouette
    pinhole = Camera(camera.name, camera.image_size_px, camera.matrix, np.zeros(5), camera.rotvec_camera_from_world,
                     camera.translation_camera_from_world_m)
    assert iou(shaded_silhouette(distorted_results, pinhole, frame), reference) < 0.8


def test_shaded_silhouette_without_distortion_matches_the_pinhole_projection(results: armo.Results) -> None:
    camera = results.cameras[2]
    assert iou(shaded_silhouette(results, camera, 3), silhouette_of_projected_vertices(results, camera, 3)) > 0.95


def test_shaded_mesh_is_blended_with_alpha(results: armo.Results) -> None:
    camera = results.cameras[0]
    vertices = results.vertices([0])[0]
    grey = np.full((480, 640), 100, np.uint8)
    other = np.full((480, 640), 7, np.uint8)

    def render(image: np.ndarray, alpha: float) -> np.ndarray:
        renderer = OverlayRenderer(camera, results.model.faces, alpha=alpha, keypoints=False)
        return renderer.render(image, vertices).astype(int)

    opaque = render(grey, 1.0)
    mesh = (opaque != 100).any(axis=2)
    assert mesh.sum() > 2000
    assert np.array_equal(opaque[mesh], render(other, 1.0)[mesh])  # no background shows through
    half = render(grey, 0.5)
    assert np.abs(half[mesh] - (100 + 0.5 * (opaque[mesh] - 100))).max() <= 1
    assert np.all(half[~mesh] == 100)
    assert np.all(render(grey, 0.0) == 100)


def test_wireframe_draws_only_the_visible_parts_of_edges() -> None:
    """A small square in front of a large one: the large square's diagonal disappears behind it."""
    camera = Camera("front", (200, 200), [[200.0, 0, 99.5], [0, 200.0, 99.5], [0, 0, 1]], np.zeros(5), np.zeros(3), np.zeros(3))
    far = [(-0.8, -0.8, 2.0), (0.8, -0.8, 2.0), (0.8, 0.8, 2.0), (-0.8, 0.8, 2.0)]
    near = [(-0.2, -0.2, 1.0), (0.2, -0.2, 1.0), (0.2, 0.2, 1.0), (-0.2, 0.2, 1.0)]
    vertices = np.array(far + near)
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 7], [5, 6, 7]])  # far: diagonal 0-2; near: diagonal 5-7
    renderer = OverlayRenderer(camera, faces, style="wireframe", alpha=1.0, mesh_colour_rgb=(255, 255, 255), keypoints=False,
                               cull_back_faces=False)  # an open mesh, wound away from the camera
    grey = renderer.render(np.zeros((200, 200), np.uint8), vertices)[..., 0].astype(int)
    # the far diagonal (pixel centres (k, k)) is drawn outside the near square (59.5..139.5) ...
    assert all(grey[k, k] > 100 for k in list(range(24, 55)) + list(range(145, 176)))
    # ... and hidden behind it (away from its edges and its own diagonal)
    assert all(grey[k, k] == 0 for k in list(range(64, 95)) + list(range(105, 136)))
    # the near square's diagonal (k, 199 − k) and the far square's border are drawn
    assert all(grey[199 - k, k] > 100 for k in range(64, 136))
    assert all(grey[19:21, k].max() > 100 for k in range(25, 175))


def test_wireframe_lies_on_the_shaded_silhouette(results: armo.Results) -> None:
    camera = results.cameras[0]
    renderer = OverlayRenderer(camera, results.model.faces, style="wireframe", alpha=1.0, keypoints=False)
    lines = renderer.render(black(camera), results.vertices([4])[0]).max(axis=2) > 0
    silhouette = shaded_silhouette(results, camera, 4)
    import cv2

    grown = cv2.dilate(silhouette.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0  # anti-aliased lines reach 2.2 px out
    assert lines.sum() > 0.5 * silhouette.sum()
    assert not (lines & ~grown).any()


# ----------------------------------------------------------------------------- videos and grids
def decode(path: Path) -> list[np.ndarray]:
    import av

    with av.open(str(path)) as container:
        return [frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)]


def test_overlay_video_holds_the_requested_frames_in_order(results: armo.Results, session, tmp_path: Path) -> None:
    source = SyntheticSource(session, 1)
    calls = []
    video = write_overlay_video(results, 1, source, tmp_path / "cam1.mp4", frames=(3, 9),
                                progress=lambda stage, done, total: calls.append((stage, done, total)))
    frames = decode(tmp_path / "cam1.mp4")
    assert (video.n_frames, len(frames), frames[0].shape) == (6, 6, (480, 640, 3))
    assert calls[-1] == ("overlay", 6, 6) and len(calls) == 6
    for i, frame in enumerate((3, 5, 8)):
        expected = overlay_frame(results, 1, source.image(frame), frame).astype(int)
        errors = [np.abs(decoded.astype(int) - expected).mean() for decoded in frames]
        assert int(np.argmin(errors)) == frame - 3 and errors[frame - 3] < 3.0
    import av

    with av.open(str(tmp_path / "cam1.mp4")) as container:
        stream = container.streams.video[0]
        assert stream.average_rate == Fraction(60) and stream.codec_context.pix_fmt == "yuv420p"


def test_odd_image_sizes_are_padded_to_even(results: armo.Results, tmp_path: Path) -> None:
    camera = results.cameras[0]
    odd = Camera(camera.name, (321, 241), camera.matrix, camera.distortion, camera.rotvec_camera_from_world,
                 camera.translation_camera_from_world_m)
    small = dataclasses.replace(results, cameras=CameraGroup([odd, *list(results.cameras)[1:]]))
    video = write_overlay_video(small, 0, ArraySource(np.zeros((N_FRAMES, 241, 321), np.uint8)), tmp_path / "odd.mp4", frames=(0, 4))
    frames = decode(tmp_path / "odd.mp4")
    assert (len(frames), frames[0].shape, video.width_px, video.height_px) == (4, (242, 322, 3), 322, 242)


def test_grid_png_is_frames_by_cameras(results: armo.Results, session, tmp_path: Path) -> None:
    import cv2

    names = results.cameras.names
    sources = {names[0]: SyntheticSource(session, 0), names[5]: SyntheticSource(session, 5)}
    grid = overlay_grid(results, sources, [0, 4, 10], tmp_path / "grid.png", style="wireframe")
    written = cv2.cvtColor(cv2.imread(str(tmp_path / "grid.png")), cv2.COLOR_BGR2RGB)
    assert written.shape == (3 * 480, 2 * 640, 3) and np.array_equal(written, grid)
    # row 1, column 1 is camera 5's frame 4 (below the label)
    expected = overlay_frame(results, names[5], sources[names[5]].image(4), 4, style="wireframe")
    assert np.array_equal(written[480 + 40:960, 640:1280], expected[40:])


# ----------------------------------------------------------------------------- sources
def write_test_video(path: Path, levels: list[int], size=(64, 48)) -> None:
    import av

    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=30)
        stream.width, stream.height, stream.pix_fmt = size[0], size[1], "yuv420p"
        for level in levels:
            image = np.full((size[1], size[0], 3), level, np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode(None):
            container.mux(packet)


def test_video_source_counts_frames_from_zero(tmp_path: Path) -> None:
    levels = [20 + 30 * i for i in range(7)]
    write_test_video(tmp_path / "levels.mp4", levels)
    source = VideoSource(tmp_path / "levels.mp4")
    frames = list(source)
    assert [n for n, _ in frames] == list(range(7))
    assert np.array_equal(source.frame_numbers, np.arange(7)) and source.fps == 30
    assert all(abs(image.mean() - level) < 2 and image.shape == (48, 64, 3) for (_, image), level in zip(frames, levels))
    assert all(image.shape == (48, 64) for _, image in VideoSource(tmp_path / "levels.mp4", grey=True))


def test_recording_source_gives_each_capture_its_number(tmp_path: Path, results: armo.Results) -> None:
    pytest.importorskip("pyrealsense2", reason="pyrealsense2 not installed")
    import realsense_files as rf

    path = rf.write_recording(tmp_path / f"rec{rf.recording_suffix()}", rf.RecordingSpec(n_frames=6, dropped={"infrared_1": frozenset({2})}))
    with RecordingSource(path) as source:
        frames = list(source)
        assert [n for n, _ in frames] == [0, 1, 3, 4, 5]  # capture 2 lost its infrared_1 frame
        assert all(np.array_equal(image, rf.infrared_pattern(n, 1)) for n, image in frames)
        assert source.fps == rf.FPS
    right = [n for n, _ in RecordingSource(path, stream="infrared_2", frame_numbers="device")]
    assert right == [rf.FIRST_FRAME_NUMBER + i for i in range(6)]
    with pytest.raises(OverlayInputError, match=r"no 'color' stream.*infrared_1"):
        RecordingSource(path, stream="color")

    # the recording's images are 64×48: the results' 640×480 camera refuses them
    with pytest.raises(OverlayInputError, match=r"64×48 px, but the camera's image is 640×480"):
        list(overlay_frames(results, 0, RecordingSource(path)))
    # with the recording's own camera, frames 3..5 are drawn; frames 0..5 lack the dropped frame 2
    camera = armo.realsense.Recording(path).camera_group()[0]
    own = dataclasses.replace(results, cameras=CameraGroup([camera, *list(results.cameras)[1:]]))
    video = write_overlay_video(own, camera.name, RecordingSource(path), tmp_path / "rec.mp4", frames=(3, 6))
    assert video.n_frames == 3 and len(decode(tmp_path / "rec.mp4")) == 3
    with pytest.raises(OverlayInputError, match=r"delivered frames 0\.\.5 \(5 frames\).*1 of the 6.*frame 2"):
        write_overlay_video(own, camera.name, RecordingSource(path), tmp_path / "gap.mp4", frames=(0, 6))
    assert list(tmp_path.glob("gap.mp4*")) == []


def test_synthetic_source_shows_the_scene_by_depth(session) -> None:
    source = SyntheticSource(session, session.cameras.names[0])
    image = source.image(0)
    depth, _, objects = session.render(0, source.view)
    assert image.dtype == np.uint8 and image.shape == (480, 640)
    assert np.all(image[objects < 0] == 0) and np.all(image[objects >= 0] >= 40)
    near, far = np.unravel_index(np.nanargmin(np.where(np.isfinite(depth), depth, np.nan)), depth.shape), \
        np.unravel_index(np.nanargmax(np.where(np.isfinite(depth), depth, np.nan)), depth.shape)
    assert image[near] == 255 and image[far] == 40
    assert [n for n, _ in source][:3] == [0, 1, 2]


# ----------------------------------------------------------------------------- images and errors
def test_sixteen_bit_images_are_stretched_for_display() -> None:
    depth = np.zeros((48, 64), np.uint16)
    depth[:, 32:] = np.linspace(1000, 3000, 32).astype(np.uint16)
    rgb = to_rgb(depth, display_range=(1000, 3000))
    assert rgb.shape == (48, 64, 3) and rgb.dtype == np.uint8
    assert np.all(rgb[:, :32] == 0) and rgb[0, 32, 0] == 0 and rgb[0, 63, 0] == 255
    assert np.all(np.diff(rgb[0, 32:, 0].astype(int)) >= 0)


def test_unknown_camera_names_the_cameras(results: armo.Results) -> None:
    with pytest.raises(OverlayInputError, match=r"no camera 'side'.*" + results.cameras.names[0]):
        overlay_frame(results, "side", black(results.cameras[0]), 0)


def test_image_of_the_wrong_size_names_both_sizes(results: armo.Results) -> None:
    name = results.cameras.names[3]
    with pytest.raises(OverlayInputError, match=rf"camera '{name}', frame 2: image is 320×240 px, but the camera's image is 640×480"):
        overlay_frame(results, name, np.zeros((240, 320), np.uint8), 2)
    with pytest.raises(OverlayInputError, match=r"shape \(480, 640, 2\)"):
        overlay_frame(results, name, np.zeros((480, 640, 2), np.uint8), 2)
    with pytest.raises(OverlayInputError, match=r"frame\(s\) \[99\] are not in the results \(fitted frames 0\.\.11\)"):
        overlay_frame(results, name, np.zeros((480, 640), np.uint8), 99)
    with pytest.raises(OverlayInputError, match="style must be one of shaded, wireframe, none"):
        overlay_frame(results, name, np.zeros((480, 640), np.uint8), 2, style="solid")


def test_video_shorter_than_the_fit_is_refused_before_writing(results: armo.Results, tmp_path: Path) -> None:
    write_test_video(tmp_path / "short.mp4", [50] * 5, size=(640, 480))
    with pytest.raises(OverlayInputError, match=r"video '.*short\.mp4' holds frames 0\.\.4 \(5 frames\), but 7 of the 12.*frame 5"):
        write_overlay_video(results, 0, VideoSource(tmp_path / "short.mp4"), tmp_path / "out.mp4")
    assert list(tmp_path.glob("out.mp4*")) == []
    video = write_overlay_video(results, 0, VideoSource(tmp_path / "short.mp4"), tmp_path / "out.mp4", frames=(None, 5))
    assert video.n_frames == 5


# ----------------------------------------------------------------------------- command line, imports
def test_overlay_command_writes_the_video_and_the_grid(store: Path, session, tmp_path: Path, capsys) -> None:
    source = SyntheticSource(session, 2)
    np.save(tmp_path / "cam2.npy", np.stack([image for _, image in source]))
    parser = argparse.ArgumentParser(prog="armo-fit")
    add_overlay_parser(parser.add_subparsers(dest="command"))
    name = session.cameras.names[2]
    args = parser.parse_args(["overlay", str(store), "--camera", name, "--video", str(tmp_path / "cam2.npy"),
                              "-o", str(tmp_path / "out.mp4"), "--style", "wireframe", "--frames", "2:6",
                              "--grid", str(tmp_path / "grid.png"), "--grid-frames", "3", "--no-progress"])
    assert args.run(args) == 0
    assert len(decode(tmp_path / "out.mp4")) == 4
    import cv2

    assert cv2.imread(str(tmp_path / "grid.png")).shape == (3 * 480, 640, 3)
    assert "wrote 4 frames (640×480, 60 fps" in capsys.readouterr().out
    bad = parser.parse_args(["overlay", str(store), "--camera", "nope", "--video", str(tmp_path / "cam2.npy"), "-o", "x.mp4"])
    with pytest.raises(OverlayInputError, match="no camera 'nope'"):
        bad.run(bad)


def test_import_armo_overlays_stays_light() -> None:
    code = "import sys, armo, armo.overlays; print(sorted(m for m in ('av', 'cv2', 'pyrealsense2') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
