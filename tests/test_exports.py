"""Exports of fitted results (armo.exports): NWB, movement, CSV, animated glTF, OBJ."""

from __future__ import annotations

import dataclasses
import datetime
import json
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

import armo
from armo.results.results import Results

FPS = 60.0
N_FRAMES = 20


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def session(model: armo.BodyModel):
    from armo.synth import make_session

    return make_session(n_frames=N_FRAMES, seed=1, model=model)


@pytest.fixture(scope="module")
def results(model: armo.BodyModel, session) -> Results:
    """A tiny real fit (a few seconds), with the 2D inputs, at 60 fps."""
    options = armo.FitOptions(shape_frames=10, shape_iterations=(20, 20), pose_iterations=(5, 10), batch_size=15, n_threads=1)
    fit = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points, options=options)
    return Results.from_fit(fit, session.cameras, fps=FPS, keypoints_2d=session.keypoints)


@pytest.fixture(scope="module")
def offset_results(results: Results) -> Results:
    """The same fit as if it started at recording frame 1000 (frame numbers != positions)."""
    return dataclasses.replace(results, frame_indices=np.asarray(results.frame_indices) + 1000)


# ----------------------------------------------------------------------------- glTF helpers (the spec, in NumPy)
_COMPONENTS = {5126: "<f4", 5125: "<u4", 5123: "<u2", 5121: "u1"}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def read_glb(path: Path) -> tuple[dict, bytes, int]:
    data = Path(path).read_bytes()
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert (magic, version) == (0x46546C67, 2)
    json_length, json_type = struct.unpack_from("<II", data, 12)
    assert json_type == 0x4E4F534A and json_length % 4 == 0
    document = json.loads(data[20 : 20 + json_length])
    bin_length, bin_type = struct.unpack_from("<II", data, 20 + json_length)
    assert bin_type == 0x004E4942
    binary = data[28 + json_length : 28 + json_length + bin_length]
    assert len(binary) == bin_length
    return document, binary, length if length == len(data) else -1


def accessor_array(document: dict, binary: bytes, index: int) -> np.ndarray:
    accessor = document["accessors"][index]
    view = document["bufferViews"][accessor["bufferView"]]
    assert "byteStride" not in view
    dtype = np.dtype(_COMPONENTS[accessor["componentType"]])
    width = _WIDTH[accessor["type"]]
    start = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
    assert start % dtype.itemsize == 0
    assert accessor.get("byteOffset", 0) + accessor["count"] * width * dtype.itemsize <= view["byteLength"]
    values = np.frombuffer(binary, dtype=dtype, count=accessor["count"] * width, offset=start)
    return values.reshape(accessor["count"], width).astype(np.float64)


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """x, y, z, w unit quaternion → 3 x 3 rotation (glTF's convention)."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def trs_matrix(translation, rotation, scale) -> np.ndarray:
    """glTF's local transform T · R · S."""
    m = np.eye(4)
    m[:3, :3] = quaternion_matrix(np.asarray(rotation, dtype=np.float64)) * np.asarray(scale, dtype=np.float64)[None, :]
    m[:3, 3] = translation
    return m


def node_globals(nodes: list[dict], roots: list[int], local: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
    """Global transforms of every node reachable from ``roots`` (parent global · local)."""
    result: dict[int, np.ndarray] = {}
    stack = [(root, np.eye(4)) for root in roots]
    for _ in range(10 * len(nodes)):
        if not stack:
            break
        node, parent = stack.pop()
        result[node] = parent @ local[node]
        stack.extend((child, result[node]) for child in nodes[node].get("children", []))
    assert not stack
    return result


def skin_vertices(positions, joints, weights, joint_globals: list[np.ndarray], inverse_binds: np.ndarray) -> np.ndarray:
    """glTF skinning: v' = Σ_k w_k · global(joint_k) · IBM_k · v."""
    matrices = np.stack([g @ ibm for g, ibm in zip(joint_globals, inverse_binds)])  # (J, 4, 4)
    homogeneous = np.concatenate([positions, np.ones((len(positions), 1))], axis=1)
    per_influence = np.einsum("nkab,nb->nka", matrices[joints.astype(np.int64)], homogeneous)
    return np.einsum("nk,nka->na", weights, per_influence)[:, :3]


def skin_glb_keyframe(document: dict, binary: bytes, keyframe: int) -> np.ndarray:
    """The skinned mesh of an animated glb at one keyframe, evaluated as the glTF 2.0 spec says."""
    nodes = document["nodes"]
    animation = document["animations"][0]
    local_trs = {
        i: [list(n.get("translation", [0, 0, 0])), list(n.get("rotation", [0, 0, 0, 1])), list(n.get("scale", [1, 1, 1]))]
        for i, n in enumerate(nodes)
    }
    for n in nodes:
        assert "matrix" not in n  # animated nodes must use TRS
    for channel in animation["channels"]:
        sampler = animation["samplers"][channel["sampler"]]
        value = accessor_array(document, binary, sampler["output"])[keyframe]
        slot = {"translation": 0, "rotation": 1, "scale": 2}[channel["target"]["path"]]
        local_trs[channel["target"]["node"]][slot] = value
    local = {i: trs_matrix(*trs) for i, trs in local_trs.items()}
    scene = document["scenes"][document.get("scene", 0)]
    globals_ = node_globals(nodes, scene["nodes"], local)
    skin = document["skins"][0]
    inverse_binds = accessor_array(document, binary, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    mesh_node = next(n for n in nodes if "skin" in n)
    primitive = document["meshes"][mesh_node["mesh"]]["primitives"][0]
    attributes = primitive["attributes"]
    return skin_vertices(
        accessor_array(document, binary, attributes["POSITION"]),
        accessor_array(document, binary, attributes["JOINTS_0"]),
        accessor_array(document, binary, attributes["WEIGHTS_0"]),
        [globals_[j] for j in skin["joints"]],
        inverse_binds,
    )


def rest_inverse_binds(model: armo.BodyModel) -> np.ndarray:
    """(G*_j)^{-1} in float64 from the model's rest rotations and offsets."""
    from armo.exports.gltf_animation import quaternion_from_rotvec

    globals_ = []
    for j, parent in enumerate(model.parents):
        local = trs_matrix(model.rest_offsets[j], quaternion_from_rotvec(model.rest_rotvecs[j]), [1, 1, 1])
        globals_.append(local if parent < 0 else globals_[parent] @ local)
    return np.linalg.inv(np.stack(globals_))


def skin_float64(model: armo.BodyModel, results: Results, frame: int, quaternions: np.ndarray) -> np.ndarray:
    """glTF skinning in float64 of the exporter's node transforms: joint j (rotation
    ``quaternions[j]``, translation α_j J*_j) under armo_root (translation γ, scale σ)."""
    root = trs_matrix(results.translations([frame])[0], [0, 0, 0, 1], [results.scale] * 3)
    globals_: list[np.ndarray] = []
    for j, parent in enumerate(model.parents):
        local = trs_matrix(results.bone_scales[j] * model.rest_offsets[j], quaternions[j], [1, 1, 1])
        globals_.append((root if parent < 0 else globals_[parent]) @ local)
    weights = model.skin_weights
    n, n_joints = weights.shape
    joints = np.broadcast_to(np.arange(n_joints), (n, n_joints))
    return skin_vertices(model.rest_vertices, joints, weights, globals_, rest_inverse_binds(model))


def failing_after(results: Results, n_calls: int) -> Results:
    """``results`` whose per-frame reads raise after ``n_calls`` reads (a failure mid-export)."""
    calls = {"n": 0}

    def read(name: str, positions: np.ndarray) -> np.ndarray:
        calls["n"] += 1
        if calls["n"] > n_calls:
            raise RuntimeError("disk gone mid-export")
        return results._read(name, positions)

    return dataclasses.replace(results, _read=read)


# ----------------------------------------------------------------------------- package
def test_import_armo_exports_stays_light() -> None:
    import subprocess

    code = (
        "import sys, armo, armo.exports; "
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in "
        "{'pynwb', 'hdmf', 'ndx_pose', 'movement', 'xarray', 'pandas', 'pygltflib', 'h5py'}); print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_export_dispatches_by_format_and_suffix(results: Results, tmp_path: Path) -> None:
    from armo.exports import ExportError, export, format_from_path

    assert [format_from_path(p) for p in ("a.nwb", "a.nc", "a.CSV", "a.glb", "meshes")] == ["nwb", "movement", "csv", "gltf", "obj"]
    assert Path(export(results, tmp_path / "j.csv")).is_file()
    assert Path(export(results, tmp_path / "anim.bin", "glb")).is_file()
    written = export(results, tmp_path / "meshes", "obj", frames=[0])
    assert [Path(p).name for p in written] == ["frame_000000.obj"]
    with pytest.raises(ExportError, match="unknown export format"):
        export(results, tmp_path / "x.csv", "fbx")
    with pytest.raises(ExportError, match="suffix"):
        export(results, tmp_path / "x.fbx")


# ----------------------------------------------------------------------------- CSV
def test_csv_reads_back_exactly_with_units_in_the_header(offset_results: Results, tmp_path: Path) -> None:
    import pandas as pd

    from armo.exports import to_csv

    path = tmp_path / "out" / "joints.csv"  # the folder is created
    to_csv(offset_results, path, chunk_frames=7)
    lines = path.read_text().splitlines()
    assert lines[0].startswith("#") and "metres" in lines[0]
    assert any("radians" in line for line in lines if line.startswith("#"))
    assert any("degrees" in line for line in lines if line.startswith("#"))
    table = pd.read_csv(path, comment="#")
    names = offset_results.joint_names
    assert list(table.columns[:3]) == ["frame", "time_s", "final"]
    assert table.shape == (N_FRAMES, 3 + 7 * len(names))
    np.testing.assert_array_equal(table["frame"], offset_results.frame_indices)
    np.testing.assert_array_equal(table["time_s"], offset_results.frame_indices / FPS)
    np.testing.assert_array_equal(table["final"], 1)
    joints = offset_results.joints()
    rotvecs = offset_results.rotvecs()
    for j, name in enumerate(names):
        for a, axis in enumerate("xyz"):
            np.testing.assert_array_equal(table[f"{name}_{axis}_m"].to_numpy(), joints[:, j, a])
            np.testing.assert_array_equal(table[f"{name}_r{axis}_rad"].to_numpy(), rotvecs[:, j, a])
        np.testing.assert_array_equal(table[f"{name}_angle_deg"].to_numpy(), offset_results.joint_angles_deg()[:, j])
    # chunking does not change the file
    to_csv(offset_results, tmp_path / "whole.csv", chunk_frames=1000)
    assert (tmp_path / "whole.csv").read_bytes() == path.read_bytes()


def test_csv_without_fps_and_with_unfinished_frames(results: Results, tmp_path: Path) -> None:
    import pandas as pd

    from armo.exports import to_csv

    done = np.ones(N_FRAMES, dtype=bool)
    done[12:] = False
    partial = dataclasses.replace(results, fps=None, frames_done=done)
    to_csv(partial, tmp_path / "j.csv", frames=slice(10, 15))
    table = pd.read_csv(tmp_path / "j.csv", comment="#")
    assert "time_s" not in table.columns
    np.testing.assert_array_equal(table["frame"], np.arange(10, 15))
    np.testing.assert_array_equal(table["final"], [1, 1, 0, 0, 0])


# ----------------------------------------------------------------------------- OBJ
def test_obj_files_per_frame_read_back(offset_results: Results, model: armo.BodyModel, tmp_path: Path) -> None:
    from armo.exports import to_obj

    written = to_obj(offset_results, tmp_path / "meshes", frames=[0, 13], chunk_frames=1)
    assert [Path(p).name for p in written] == ["frame_001000.obj", "frame_001013.obj"]
    expected = offset_results.vertices([0, 13])
    for path, vertices in zip(written, expected):
        lines = Path(path).read_text().splitlines()
        v = np.array([[float(x) for x in line.split()[1:]] for line in lines if line.startswith("v ")])
        f = np.array([[int(x) for x in line.split()[1:]] for line in lines if line.startswith("f ")])
        np.testing.assert_array_equal(v, vertices)
        np.testing.assert_array_equal(f, model.faces + 1)


# ----------------------------------------------------------------------------- movement
def test_movement_dataset_is_movements_own_layout(offset_results: Results) -> None:
    from movement.filtering import filter_by_confidence
    from movement.kinematics import compute_speed, compute_velocity

    from armo.exports import to_movement

    ds = to_movement(offset_results)
    assert ds.position.dims == ("time", "space", "keypoints", "individuals")
    assert ds.confidence.dims == ("time", "keypoints", "individuals")
    assert list(ds.keypoints.values) == list(offset_results.keypoint_names)
    assert list(ds.individuals.values) == ["mouse"]
    assert ds.attrs["source_software"] == "armo" and ds.attrs["fps"] == FPS and ds.attrs["time_unit"] == "seconds"
    np.testing.assert_allclose(ds.time.values, offset_results.frame_indices / FPS, rtol=0, atol=0)
    np.testing.assert_array_equal(ds.frame.values, offset_results.frame_indices)
    keypoints = offset_results.keypoints()
    np.testing.assert_array_equal(ds.position.sel(individuals="mouse", space="z").values, keypoints[:, :, 2])
    np.testing.assert_array_equal(
        ds.position.sel(individuals="mouse").transpose("time", "keypoints", "space").values, keypoints
    )
    velocity = compute_velocity(ds.position)
    assert velocity.shape == ds.position.shape and np.all(np.isfinite(velocity.values))
    np.testing.assert_allclose(velocity.sel(space="x").values[1:-1, :, 0], (keypoints[2:, :, 0] - keypoints[:-2, :, 0]) / (2 / FPS), rtol=1e-9)
    assert compute_speed(ds.position).dims == ("time", "keypoints", "individuals")
    assert not np.any(np.isnan(filter_by_confidence(ds.position, ds.confidence, threshold=0.6).values))

    joints = to_movement(offset_results, what="joints", individual="m1")
    assert list(joints.keypoints.values) == list(offset_results.joint_names)
    np.testing.assert_array_equal(joints.position.sel(individuals="m1").transpose("time", "keypoints", "space").values, offset_results.joints())


def test_movement_without_fps_uses_frames_and_unfinished_frames_get_confidence_0(results: Results) -> None:
    from armo.exports import to_movement

    done = np.ones(N_FRAMES, dtype=bool)
    done[-3:] = False
    ds = to_movement(dataclasses.replace(results, fps=None, frames_done=done))
    assert ds.attrs["time_unit"] == "frames"
    np.testing.assert_array_equal(ds.time.values, np.arange(N_FRAMES))
    np.testing.assert_array_equal(ds.confidence.values[:, 0, 0], done.astype(float))


@pytest.mark.parametrize("engine", [None, "scipy"])
def test_movement_netcdf_reads_back(results: Results, tmp_path: Path, engine) -> None:
    import xarray as xr

    from armo.exports import export, to_movement

    path = tmp_path / "pose.nc"
    export(results, path, "movement", engine=engine, what="joints")
    with xr.open_dataset(path, engine=engine) as ds:
        expected = to_movement(results, what="joints")
        np.testing.assert_array_equal(ds.position.values, expected.position.values)
        assert list(ds.keypoints.values) == list(results.joint_names)
        assert ds.attrs["fps"] == FPS and ds.attrs["source_software"] == "armo"


# ----------------------------------------------------------------------------- NWB
def _nwb_kwargs() -> dict:
    return dict(
        session_start_time=datetime.datetime(2024, 5, 1, 9, 30, tzinfo=datetime.timezone.utc),
        identifier="armo-test-session",
        subject_id="m17",
        sex="F",
        age="P90D",
        experimenter=["Doe, Jane"],
        institution="Test Institute",
        lab="Test Lab",
        nwbfile={"experiment_description": "treadmill, synthetic test session"},
    )


def _inspect(path: Path, *, validate: bool = True) -> list:
    """nwbinspector's messages on the file (printed); returns those of importance
    BEST_PRACTICE_VIOLATION or above (CRITICAL, PYNWB_VALIDATION, ERROR)."""
    from nwbinspector import Importance, inspect_nwbfile

    messages = [m for m in inspect_nwbfile(nwbfile_path=path, skip_validate=not validate) if m is not None]
    for m in messages:
        print(f"nwbinspector: {m.importance.name} {m.check_function_name} {m.location}: {m.message}")
    return [m for m in messages if m.importance.value >= Importance.BEST_PRACTICE_VIOLATION.value]


def test_nwb_reads_back_and_is_clean_under_nwbinspector(offset_results: Results, tmp_path: Path) -> None:
    import pynwb

    from armo.exports import to_nwb

    path = tmp_path / "session.nwb"
    to_nwb(offset_results, path, include_2d=True, chunk_frames=8, **_nwb_kwargs())
    assert not list(tmp_path.glob("*.tmp*"))
    serious = _inspect(path)
    assert serious == [], [f"{m.importance.name}: {m.message}" for m in serious]

    keypoints, joints, detections = offset_results.keypoints(), offset_results.joints(), offset_results.keypoints_2d()
    with pynwb.NWBHDF5IO(path, "r") as io:
        nwb = io.read()
        assert nwb.subject.species == "Mus musculus" and nwb.subject.subject_id == "m17" and nwb.subject.age == "P90D"
        assert nwb.session_start_time.tzinfo is not None
        behavior = nwb.processing["behavior"]
        skeletons = behavior["Skeletons"]
        assert list(skeletons["armo_keypoints"].nodes[:]) == list(offset_results.keypoint_names)
        joint_skeleton = skeletons["armo_joints"]
        assert list(joint_skeleton.nodes[:]) == list(offset_results.joint_names)
        parents = offset_results.model.parents
        assert sorted(map(tuple, joint_skeleton.edges[:].tolist())) == sorted((int(p), j) for j, p in enumerate(parents) if p >= 0)

        kp3d = behavior["armo_keypoints_3d"]
        assert kp3d.skeleton.name == "armo_keypoints" and kp3d.source_software == "armo"
        for k, name in enumerate(offset_results.keypoint_names):
            series = kp3d.pose_estimation_series[name]
            assert series.unit == "meters" and series.rate == FPS
            assert series.starting_time == pytest.approx(1000 / FPS, abs=1e-12)
            assert series.data.chunks == (8, 3)
            np.testing.assert_array_equal(series.data[:], keypoints[:, k])
        joint_series = behavior["armo_joints_3d"].pose_estimation_series
        for j, name in enumerate(offset_results.joint_names):
            np.testing.assert_array_equal(joint_series[name].data[:], joints[:, j])

        assert sorted(kp3d.pose_estimations) == sorted(offset_results.cameras.names)
        for c, camera in enumerate(offset_results.cameras):
            per_camera = kp3d.pose_estimations[camera.name]
            device = per_camera.device
            assert device.name == camera.name
            np.testing.assert_array_equal(device.intrinsic_matrix[:], camera.matrix)
            np.testing.assert_array_equal(device.translation_vector[:], camera.translation_camera_from_world_m)
            assert nwb.devices[camera.name] is device
            for k, name in enumerate(offset_results.keypoint_names):
                series = per_camera.pose_estimation_series[name]
                assert series.unit == "pixels"
                np.testing.assert_array_equal(series.data[:], detections[:, c, k, :2])
                np.testing.assert_array_equal(series.confidence[:], detections[:, c, k, 2])


def test_nwb_loads_into_movement_in_3d(results: Results, tmp_path: Path) -> None:
    from movement.io import load_poses

    from armo.exports import to_nwb

    path = tmp_path / "session.nwb"
    to_nwb(results, path, **_nwb_kwargs())
    ds = load_poses.from_nwb_file(path, pose_estimation_key="armo_keypoints_3d")
    assert ds.sizes["space"] == 3 and ds.attrs["fps"] == FPS
    order = [list(results.keypoint_names).index(name) for name in ds.keypoints.values]
    np.testing.assert_array_equal(ds.position.values[:, :, :, 0], results.keypoints()[:, order].transpose(0, 2, 1))
    joints = load_poses.from_nwb_file(path, pose_estimation_key="armo_joints_3d")
    assert joints.sizes["keypoints"] == len(results.joint_names)


def test_nwb_with_gaps_uses_timestamps(offset_results: Results, tmp_path: Path) -> None:
    import pynwb

    from armo.exports import to_nwb

    path = tmp_path / "gaps.nwb"
    to_nwb(offset_results, path, frames=[0, 2, 3, 9], include_joints=False, **_nwb_kwargs())
    assert _inspect(path, validate=False) == []
    with pynwb.NWBHDF5IO(path, "r") as io:
        series = io.read().processing["behavior"]["armo_keypoints_3d"].pose_estimation_series["nose"]
        assert series.rate is None
        np.testing.assert_allclose(series.timestamps[:], (1000 + np.array([0, 2, 3, 9])) / FPS, rtol=1e-15)
        np.testing.assert_array_equal(series.data[:], offset_results.keypoints([0, 2, 3, 9])[:, 0])


def test_nwb_needs_fps_and_the_2d_inputs(results: Results, tmp_path: Path) -> None:
    from armo.exports import ExportError, to_nwb

    with pytest.raises(ExportError, match="fps="):
        to_nwb(dataclasses.replace(results, fps=None), tmp_path / "a.nwb", **_nwb_kwargs())
    with pytest.raises(ExportError, match="2D"):
        to_nwb(dataclasses.replace(results, _keypoints_2d=None), tmp_path / "a.nwb", include_2d=True, **_nwb_kwargs())
    assert not list(tmp_path.iterdir())


# ----------------------------------------------------------------------------- glTF
def test_gltf_keyframes_skin_to_the_fitted_mesh(offset_results: Results, model: armo.BodyModel, tmp_path: Path) -> None:
    """Skinning the file as the glTF spec says, at every keyframe, gives results.vertices
    (float32 rounding of the file's data only)."""
    from armo.exports import to_gltf_animation

    path = tmp_path / "anim.glb"
    to_gltf_animation(offset_results, path, chunk_frames=7)
    document, binary, length = read_glb(path)
    assert length == path.stat().st_size
    expected = offset_results.vertices()
    extent = np.ptp(expected[0], axis=0).max()
    assert extent > 0.05  # a mouse, in metres
    for keyframe in range(N_FRAMES):
        skinned = skin_glb_keyframe(document, binary, keyframe)
        np.testing.assert_allclose(skinned, expected[keyframe], rtol=0, atol=1e-6 * extent)


def test_gltf_node_transforms_equal_armos_posing_in_float64(results: Results, model: armo.BodyModel) -> None:
    """The exporter's node rotations quat(exp(θ) exp(θ*)), translations α J* and root (γ, σ),
    skinned in float64, give results.vertices to 1e-9 relative; the reversed product does not."""
    from armo.exports.gltf_animation import joint_quaternions, quaternion_from_rotvec, quaternion_multiply

    quaternions = joint_quaternions(results.rotvecs(), model.rest_rotvecs)
    assert np.linalg.norm(results.rotvecs(), axis=-1).max() > 0.1  # a real pose, not the rest pose
    expected = results.vertices()
    extent = np.ptp(expected[0], axis=0).max()
    for t in (0, N_FRAMES // 2, N_FRAMES - 1):
        np.testing.assert_allclose(skin_float64(model, results, t, quaternions[t]), expected[t], rtol=0, atol=1e-9 * extent)
        wrong_order = quaternion_multiply(quaternion_from_rotvec(model.rest_rotvecs), quaternion_from_rotvec(results.rotvecs([t])[0]))
        assert np.abs(skin_float64(model, results, t, wrong_order) - expected[t]).max() > 1e-3 * extent
        inverse = joint_quaternions(-results.rotvecs([t]), model.rest_rotvecs)[0]
        assert np.abs(skin_float64(model, results, t, inverse) - expected[t]).max() > 1e-3 * extent


def test_gltf_file_structure(offset_results: Results, model: armo.BodyModel, tmp_path: Path) -> None:
    import pygltflib

    from armo.exports import to_gltf_animation

    path = tmp_path / "anim.glb"
    to_gltf_animation(offset_results, path, frames=[1, 4, 5, 11])
    gltf = pygltflib.GLTF2().load(str(path))
    assert gltf.asset.version == "2.0" and len(gltf.animations) == 1
    document, binary, _ = read_glb(path)
    assert document["buffers"] == [{"byteLength": len(binary)}]
    for view in document["bufferViews"]:
        assert view["byteOffset"] % 4 == 0 and view["byteOffset"] + view["byteLength"] <= len(binary)
    animation = document["animations"][0]
    assert animation["name"] == "armo_fit" and animation["extras"]["armo"]["fps"] == FPS
    nodes = document["nodes"]
    targets = [(c["target"]["node"], c["target"]["path"]) for c in animation["channels"]]
    assert len(set(targets)) == len(targets) == model.n_joints + 1
    assert sorted(nodes[n]["name"] for n, p in targets if p == "rotation") == sorted(model.joint_names)
    (root,) = [n for n, p in targets if p == "translation"]
    assert nodes[root]["name"] == "armo_root" and nodes[root]["scale"] == [offset_results.scale] * 3
    times = {s["input"] for s in animation["samplers"]}
    assert len(times) == 1
    time_accessor = document["accessors"][times.pop()]
    t = accessor_array(document, binary, document["accessors"].index(time_accessor))[:, 0]
    expected_times = np.float32((1000 + np.array([1, 4, 5, 11])) / FPS)
    np.testing.assert_array_equal(t, expected_times)
    assert time_accessor["min"] == [float(expected_times[0])] and time_accessor["max"] == [float(expected_times[-1])]
    assert time_accessor["count"] == 4 and np.all(np.diff(t) > 0)
    for sampler in animation["samplers"]:
        assert sampler["interpolation"] == "LINEAR"
        values = accessor_array(document, binary, sampler["output"])
        assert len(values) == 4
        if values.shape[1] == 4:
            np.testing.assert_allclose(np.linalg.norm(values, axis=1), 1.0, atol=1e-6)
            assert np.all(np.sum(values[1:] * values[:-1], axis=1) >= 0)  # the short way between keyframes
    np.testing.assert_allclose(skin_glb_keyframe(document, binary, 2), offset_results.vertices([5])[0], atol=1e-7)
    # still an armo model file: same rest mesh and skeleton
    loaded = armo.BodyModel.load(path)
    assert loaded.joint_names == model.joint_names
    np.testing.assert_array_equal(loaded.rest_vertices, model.rest_vertices)
    np.testing.assert_array_equal(loaded.faces, model.faces)


def test_gltf_needs_fps_and_ordered_frames(results: Results, tmp_path: Path) -> None:
    from armo.exports import ExportError, to_gltf_animation

    with pytest.raises(ExportError, match="fps="):
        to_gltf_animation(dataclasses.replace(results, fps=None), tmp_path / "a.glb")
    to_gltf_animation(dataclasses.replace(results, fps=None), tmp_path / "a.glb", fps=30.0)
    assert read_glb(tmp_path / "a.glb")[0]["animations"][0]["extras"]["armo"]["fps"] == 30.0
    with pytest.raises(ExportError, match="increasing"):
        to_gltf_animation(results, tmp_path / "b.glb", frames=[3, 2])


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize("fmt", ["csv", "gltf", "nwb", "movement"])
def test_unwritable_path_names_the_path(results: Results, tmp_path: Path, fmt: str) -> None:
    from armo.exports import ExportWriteError, export

    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    target = blocker / "sub" / f"out.{fmt}"
    options = _nwb_kwargs() if fmt == "nwb" else {}
    with pytest.raises(ExportWriteError) as caught:
        export(results, target, fmt, **options)
    assert isinstance(caught.value, armo.ArmoError) and isinstance(caught.value, OSError)
    assert str(target) in str(caught.value)


def test_obj_into_a_file_is_refused(results: Results, tmp_path: Path) -> None:
    from armo.exports import ExportWriteError, to_obj

    (tmp_path / "meshes").write_text("a file")
    with pytest.raises(ExportWriteError, match="meshes"):
        to_obj(results, tmp_path / "meshes", frames=[0])


@pytest.mark.parametrize("fmt", ["csv", "gltf", "nwb"])
def test_failed_export_keeps_the_old_file(results: Results, tmp_path: Path, fmt: str) -> None:
    from armo.exports import export

    path = tmp_path / f"out.{'glb' if fmt == 'gltf' else fmt}"
    path.write_text("the previous export")
    broken = failing_after(results, 2)
    options = {**(_nwb_kwargs() if fmt == "nwb" else {}), "chunk_frames": 5}
    with pytest.raises(RuntimeError, match="mid-export"):
        export(broken, path, fmt, **options)
    assert path.read_text() == "the previous export"
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]
    export(results, path, fmt, **options)  # a good export replaces it
    assert path.stat().st_size > 100


@pytest.mark.parametrize(
    "fmt, modules",
    [("nwb", ["pynwb"]), ("nwb", ["ndx_pose"]), ("movement", ["movement", "movement.io", "movement.io.load_poses"])],
)
def test_missing_optional_dependency_says_how_to_install(results: Results, tmp_path: Path, monkeypatch, fmt, modules) -> None:
    from armo.exports import MissingDependencyError, export

    for name in modules:
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(MissingDependencyError, match=r'pip install "armo\[io\]"'):
        export(results, tmp_path / f"out.{fmt}", fmt)
