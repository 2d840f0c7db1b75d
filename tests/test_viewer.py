"""The Rerun viewer (`armo.viewer.view`, `armo-fit view`): what a saved recording holds, read back
with rerun's own .rrd reader."""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import pytest

import armo
from armo.results import Results

rr = pytest.importorskip("rerun", reason="the viewer needs rerun-sdk (pip install 'armo[viewer]')")
from rerun.chunk import RrdReader  # noqa: E402

from armo.viewer import ViewOptions, view  # noqa: E402

N_FRAMES = 10
FPS = 60.0


@pytest.fixture(scope="module")
def session(model: armo.BodyModel):
    from armo.synth import make_session

    return make_session(n_frames=N_FRAMES, seed=3, model=model)


@pytest.fixture(scope="module")
def results(model: armo.BodyModel, session) -> Results:
    options = armo.FitOptions(shape_frames=5, shape_iterations=(5, 5), pose_iterations=(3, 3), batch_size=N_FRAMES, n_threads=1)
    fit = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points, options=options)
    return Results.from_fit(fit, session.cameras, fps=FPS, frame_indices=np.arange(N_FRAMES) + 500, keypoints_2d=session.keypoints)


def _chunks(path: Path) -> dict[str, list]:
    by_entity: dict[str, list] = collections.defaultdict(list)
    for chunk in RrdReader(path).stream().to_chunks():
        by_entity[chunk.entity_path].append(chunk)
    return by_entity


def _column(chunks: list, name: str) -> list:
    values: list = []
    for chunk in chunks:
        batch = chunk.to_record_batch()
        if name in batch.schema.names:
            values.extend(batch.column(name).to_pylist())
    return values


def test_recording_holds_every_entity_per_frame(tmp_path: Path, results: Results, session) -> None:
    path = tmp_path / "fit.rrd"
    sent = view(results, save=path, clouds=session.points)
    assert sent == N_FRAMES
    chunks = _chunks(path)
    per_frame = ["/world/mouse/mesh", "/world/mouse/joints", "/world/mouse/skeleton", "/world/mouse/keypoints",
                 "/world/detections/triangulated", "/world/cloud"]
    per_frame += [f"/world/cameras/{c.name}/{kind}" for c in results.cameras for kind in ("fitted", "detected")]
    for entity in per_frame:
        frames = _column([c for c in chunks[entity] if not c.is_static], "frame")
        assert sorted(frames) == list(range(500, 500 + N_FRAMES)), entity
    # the recording's frame timeline carries recording frame numbers; time is seconds at the fps
    times = _column(chunks["/world/mouse/keypoints"], "time")
    assert len(times) == N_FRAMES
    # cameras are static, with the calibration's pinhole
    static = [c for c in chunks[f"/world/cameras/{results.cameras[0].name}"] if c.is_static]
    matrices = _column(static, "Pinhole:image_from_camera")
    assert len(matrices) == 1
    np.testing.assert_allclose(np.asarray(matrices[0]).reshape(3, 3).T, results.cameras[0].matrix, rtol=1e-6)
    # triangle indices once, static
    faces = _column([c for c in chunks["/world/mouse/mesh"] if c.is_static], "Mesh3D:triangle_indices")
    np.testing.assert_array_equal(np.asarray(faces[0]), np.asarray(results.model.faces))


def test_keypoints_and_vertices_are_the_fit(tmp_path: Path, results: Results) -> None:
    path = tmp_path / "fit.rrd"
    view(results, save=path, options=ViewOptions(cloud=False))
    chunks = _chunks(path)
    sent = {f: np.asarray(p) for chunk in chunks["/world/mouse/keypoints"]
            for f, p in zip(_column([chunk], "frame"), _column([chunk], "Points3D:positions"))}
    for position, frame in enumerate(results.frame_indices):
        np.testing.assert_allclose(sent[int(frame)], results.keypoints([position])[0], atol=1e-6)
    mesh = [c for c in chunks["/world/mouse/mesh"] if not c.is_static]
    frames = _column(mesh, "frame")
    vertices = _column(mesh, "Mesh3D:vertex_positions")
    last = frames.index(int(results.frame_indices[-1]))
    np.testing.assert_allclose(np.asarray(vertices[last]), results.vertices([-1])[0], atol=1e-6)
    # the detected points on camera 0's image plane are the 2D inputs it saw
    camera = results.cameras[0].name
    detected = {f: np.asarray(p).reshape(-1, 2) for f, p in zip(
        _column(chunks[f"/world/cameras/{camera}/detected"], "frame"),
        _column(chunks[f"/world/cameras/{camera}/detected"], "Points2D:positions"))}
    inputs = results.keypoints_2d([0])[0, 0]
    seen = np.isfinite(inputs[:, 0]) & (inputs[:, 2] > 0)
    np.testing.assert_allclose(detected[int(results.frame_indices[0])], inputs[seen, :2], atol=1e-3)


def test_every_and_frames_select(tmp_path: Path, results: Results) -> None:
    path = tmp_path / "some.rrd"
    sent = view(results, save=path, frames=slice(2, 9), options=ViewOptions(every=3, cloud=False, cameras=False))
    assert sent == 3
    frames = _column(_chunks(path)["/world/mouse/joints"], "frame")
    assert sorted(frames) == [502, 505, 508]


def test_bad_options_are_errors() -> None:
    with pytest.raises(ValueError, match="every"):
        ViewOptions(every=0)
    with pytest.raises(ValueError, match="block_frames"):
        ViewOptions(block_frames=0)


def test_clouds_of_the_wrong_length_are_an_error(tmp_path: Path, results: Results, session) -> None:
    with pytest.raises(ValueError, match="arrays for 10 fitted frames"):
        view(results, save=tmp_path / "x.rrd", clouds=session.points[:3])


def test_command_line_saves_a_recording(tmp_path: Path, model: armo.BodyModel, session) -> None:
    from armo.cli import main
    from armo.results import fit_to_store
    from armo.results.stored_fit import ArrayObservations

    store = tmp_path / "results.h5"
    options = armo.FitOptions(shape_frames=5, shape_iterations=(5, 5), pose_iterations=(3, 3), batch_size=N_FRAMES, n_threads=1)
    fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), store, options=options,
                 frame_indices=np.arange(N_FRAMES) + 100, fps=FPS)
    recording = tmp_path / "view.rrd"
    assert main(["view", str(store), "--save", str(recording), "--frames", "103:106", "--no-cloud"]) == 0
    frames = _column(_chunks(recording)["/world/mouse/keypoints"], "frame")
    assert sorted(frames) == [103, 104, 105]
    assert main(["view", str(tmp_path / "missing.h5"), "--save", str(recording)]) == 2
