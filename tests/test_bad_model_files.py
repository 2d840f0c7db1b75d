"""Broken model files and bad parameters raise armo's errors, with messages that say what is wrong.

Every broken file is SimpleSkin with one thing changed, written to a temporary folder.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import armo
from gltf_files import GltfFile


@pytest.fixture
def simple_skin(simple_skin_path) -> GltfFile:
    return GltfFile(simple_skin_path)


def load_error(path) -> armo.ArmoError:
    with pytest.raises(armo.ArmoError) as info:
        armo.BodyModel.load(path)
    return info.value


def message(error: Exception, path) -> str:
    """The error's message with the file's path taken out, so that no assertion on a word of
    it can be satisfied by the file name."""
    text = str(error)
    assert str(path) in text or path.name in text, f"the message names the file: {text}"
    return text.replace(str(path), "<path>").replace(path.name, "<file>")


def test_the_unmodified_copy_loads(simple_skin, tmp_path):
    m = armo.BodyModel.load(simple_skin.write(tmp_path / "ok.gltf"))
    assert m.n_vertices == 10


def test_missing_file_is_model_not_found_and_file_not_found(tmp_path):
    path = tmp_path / "nowhere" / "mouse.glb"
    with pytest.raises(armo.ModelNotFoundError) as info:
        armo.BodyModel.load(path)
    assert isinstance(info.value, FileNotFoundError)
    assert isinstance(info.value, armo.ModelFileError)
    assert "mouse.glb" in str(info.value)


@pytest.mark.parametrize(
    "name, content",
    [("garbage.gltf", b"this is not json {"), ("garbage.glb", bytes(range(256)) * 4), ("empty.gltf", b""),
     ("array.gltf", b"[1, 2, 3]")],
    ids=["text", "binary", "empty", "json_not_gltf"],
)
def test_garbage_is_a_model_file_error(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    error = load_error(path)
    assert isinstance(error, armo.ModelFileError)
    assert not isinstance(error, armo.ModelNotFoundError)
    message(error, path)  # names the file


def test_file_without_a_skin_is_an_error_saying_so(simple_skin, tmp_path):
    del simple_skin.json["skins"]
    del simple_skin.json["nodes"][0]["skin"]
    path = simple_skin.write(tmp_path / "model.gltf")
    error = load_error(path)
    assert isinstance(error, armo.ModelFileError)
    assert "skin" in message(error, path).lower()


def test_weights_summing_to_0_8_are_an_error_saying_so(simple_skin, tmp_path):
    index = simple_skin.attribute("WEIGHTS_0")
    simple_skin.set_accessor(index, simple_skin.accessor(index) * np.float32(0.8))
    path = simple_skin.write(tmp_path / "model.gltf")
    text = message(load_error(path), path).lower()
    assert "weight" in text and "0.8" in text and "vertex 0" in text


def test_a_cycle_in_node_children_is_an_error_saying_so(simple_skin, tmp_path):
    simple_skin.json["nodes"][0]["children"] = []
    simple_skin.json["nodes"][2]["children"] = [1]  # 1 → 2 → 1, nobody else's child
    path = simple_skin.write(tmp_path / "model.gltf")
    assert "cycle" in message(load_error(path), path).lower()


def test_a_node_with_two_parents_is_an_error_saying_so(simple_skin, tmp_path):
    simple_skin.json["nodes"][2]["children"] = [1]  # node 1: child of nodes 0 and 2
    path = simple_skin.write(tmp_path / "model.gltf")
    text = message(load_error(path), path)
    assert "tree" in text or "parent" in text


def test_nan_in_positions_is_an_error_saying_so(simple_skin, tmp_path):
    index = simple_skin.attribute("POSITION")
    positions = simple_skin.accessor(index).copy()
    positions[3, 1] = np.nan
    simple_skin.set_accessor(index, positions)
    path = simple_skin.write(tmp_path / "model.gltf")
    text = message(load_error(path), path).lower()
    assert "position" in text and "vertex 3" in text
    assert "nan" in text or "finite" in text


def test_accessor_count_beyond_its_buffer_is_an_error_saying_so(simple_skin, tmp_path):
    simple_skin.json["accessors"][simple_skin.attribute("POSITION")]["count"] = 11
    path = simple_skin.write(tmp_path / "model.gltf")
    text = message(load_error(path), path)
    assert "POSITION" in text and "11" in text


def test_accessor_counts_that_disagree_are_an_error_saying_so(simple_skin, tmp_path):
    simple_skin.json["accessors"][simple_skin.attribute("WEIGHTS_0")]["count"] = 9
    path = simple_skin.write(tmp_path / "model.gltf")
    text = message(load_error(path), path)
    assert "WEIGHTS_0" in text and "9" in text


def test_sidecar_naming_an_unknown_joint_is_an_error_naming_it(simple_skin, tmp_path):
    path = simple_skin.write(tmp_path / "rig.gltf")
    (tmp_path / "rig.armo.json").write_text(json.dumps({"dof_masks": {"no_such_joint": [True, False, True]}}))
    text = message(load_error(path), path)
    assert "no_such_joint" in text
    assert "rig.armo.json" in text, "the message says which file holds the bad name"


def test_sidecar_keypoint_on_an_unknown_joint_is_an_error_naming_it(simple_skin, tmp_path):
    path = simple_skin.write(tmp_path / "rig.gltf")
    (tmp_path / "rig.armo.json").write_text(json.dumps({"keypoints": [{"name": "k", "joint": "ghost_joint"}]}))
    assert "ghost_joint" in message(load_error(path), path)


def test_a_valid_sidecar_is_used(simple_skin, tmp_path):
    path = simple_skin.write(tmp_path / "rig.gltf")
    m = armo.BodyModel.load(path)
    sidecar = {"keypoints": [{"name": "tip", "vertices": [8, 9]}], "dof_masks": {m.joint_names[1]: [False, False, True]}}
    (tmp_path / "rig.armo.json").write_text(json.dumps(sidecar))
    m = armo.BodyModel.load(path)
    assert m.keypoint_names == ("tip",)
    np.testing.assert_array_equal(m.dof_masks[1], [False, False, True])


# --------------------------------------------------------------------------- bad parameters
def test_params_with_disagreeing_shapes_are_a_shape_error():
    with pytest.raises(armo.ShapeError):
        armo.Params(np.ones(3), np.zeros((2, 3, 3)), np.zeros((3, 3)), 1.0)
    with pytest.raises(armo.ShapeError):
        armo.Params(np.ones(3), np.zeros((2, 3, 4)), np.zeros((2, 3)), 1.0)
    with pytest.raises(ValueError):  # ShapeError is also a ValueError
        armo.Params(np.ones((3, 1)), np.zeros((2, 3, 3)), np.zeros((2, 3)), 1.0)


def test_params_for_another_joint_count_are_a_shape_error(model):
    params = armo.Params(np.ones(7), np.zeros((2, 7, 3)), np.zeros((2, 3)), 1.0)
    with pytest.raises(armo.ShapeError):
        model.pose(params)
    with pytest.raises(armo.ShapeError):
        model.pose_vjp(params, d_joints=np.zeros((2, 7, 3)))


def test_cotangents_of_the_wrong_shape_are_a_shape_error(model):
    params = model.rest_params(2)
    with pytest.raises(armo.ShapeError):
        model.pose_vjp(params, d_vertices=np.zeros((2, model.n_vertices - 1, 3)))
    with pytest.raises(armo.ShapeError):
        model.pose_vjp(params, d_keypoints=np.zeros((3, model.n_keypoints, 3)))
    with pytest.raises(armo.ShapeError):
        model.pose_vjp(params, d_joints=np.zeros((2, model.n_joints * 3)))


def test_nan_rotvecs_are_an_invalid_value_error(model):
    rotvecs = np.zeros((2, model.n_joints, 3))
    rotvecs[1, 4, 2] = np.nan
    params = model.rest_params(2).replace(rotvecs=rotvecs)
    with pytest.raises(armo.InvalidValueError, match="rotvecs"):
        model.pose(params)
    with pytest.raises(armo.InvalidValueError, match="rotvecs"):
        model.pose_vjp(params, d_joints=np.ones((2, model.n_joints, 3)))


def test_infinite_translation_and_nonpositive_scale_are_invalid_value_errors(model):
    params = model.rest_params(1)
    with pytest.raises(armo.InvalidValueError):
        model.pose(params.replace(translations=np.array([[0.0, np.inf, 0.0]])))
    with pytest.raises(armo.InvalidValueError, match="scale"):
        model.pose(params.replace(scale=0.0))
    with pytest.raises(armo.InvalidValueError, match="scale"):
        model.pose(params.replace(scale=np.nan))


def test_unequal_bone_scales_in_one_group_are_an_error_naming_both_joints(model):
    groups = model.bone_groups
    name, members = next((g, m) for g, m in groups.items() if len(m) >= 2)
    bone_scales = np.ones(model.n_joints)
    bone_scales[model.joint_index(members[1])] = 1.1
    params = model.rest_params(1).replace(bone_scales=bone_scales)
    with pytest.raises(armo.ArmoError) as info:
        model.pose(params)
    assert members[0] in str(info.value) and members[1] in str(info.value)
    with pytest.raises(armo.ArmoError):
        model.pose_vjp(params, d_joints=np.ones((1, model.n_joints, 3)))
