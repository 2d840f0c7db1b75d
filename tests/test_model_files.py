"""The default mouse model, glTF files (SimpleSkin, round trip) and keypoint replacement."""

from __future__ import annotations

import json

import numpy as np
import pytest

import armo
from gltf_files import GltfFile
from sampling import random_params

JOINT_NAMES = (
    "pelvis", "spine_lumbar", "spine_thoracic", "neck", "head",
    "scapula_l", "shoulder_l", "elbow_l", "wrist_l",
    "scapula_r", "shoulder_r", "elbow_r", "wrist_r",
    "hip_l", "knee_l", "ankle_l", "foot_l",
    "hip_r", "knee_r", "ankle_r", "foot_r",
    *(f"tail_{k}" for k in range(9)),
)  # fmt: skip
KEYPOINT_NAMES = (
    "nose", "mouth", "left_eye", "right_eye", "left_ear", "right_ear", "left_forepaw",
    "right_forepaw", "left_ankle", "right_ankle", "left_hindpaw", "right_hindpaw", "tail_base",
    "tail_tip",
)  # fmt: skip


# --------------------------------------------------------------------------- the default mouse
def test_default_model_has_the_30_named_joints_parents_first(model):
    assert model.n_joints == 30
    assert model.joint_names == JOINT_NAMES
    assert model.parents[0] == -1
    assert np.all((model.parents[1:] >= 0) & (model.parents[1:] < np.arange(1, 30)))
    assert model.joint_names[model.parents[model.joint_index("knee_l")]] == "hip_l"
    assert model.joint_names[model.parents[model.joint_index("tail_0")]] == "pelvis"


def test_default_model_has_the_14_keypoints_as_vertex_sets(model):
    assert model.keypoint_names == KEYPOINT_NAMES
    for k in model.keypoints:
        assert k.vertices, k.name
        assert all(0 <= v < model.n_vertices for v in k.vertices)


def test_default_model_mesh_size_is_like_armos(model):
    assert 1600 <= model.n_vertices <= 2000
    assert 3200 <= model.n_faces <= 4000
    assert model.rest_vertices.shape == (model.n_vertices, 3)
    assert model.faces.shape == (model.n_faces, 3)
    length_m = np.ptp(model.rest_vertices[:, 0])
    assert 0.1 < length_m < 0.25, "nose to tail tip, metres (adult mouse ~ 0.18 m)"


def test_default_mesh_is_a_closed_oriented_manifold_of_genus_0(model):
    faces = model.faces
    assert faces.min() == 0 and faces.max() == model.n_vertices - 1
    assert len(np.unique(faces)) == model.n_vertices, "no unused vertices"
    assert np.all((faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2]))
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    undirected, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert np.all(counts == 2), f"{np.sum(counts != 2)} edges not in exactly two faces"
    assert len(np.unique(directed, axis=0)) == len(directed), "faces not consistently oriented"
    euler = model.n_vertices - len(undirected) + model.n_faces
    assert euler == 2
    # outward orientation: positive signed volume
    v = model.rest_vertices[faces]
    volume = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6
    assert volume > 0


def test_default_skin_weights_are_normalised_with_at_most_4_influences(model):
    w = model.skin_weights
    assert w.shape == (model.n_vertices, model.n_joints)
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.max(np.count_nonzero(w, axis=1)) <= 4
    assert np.all(w.sum(axis=0) > 0), "every joint carries some vertex"


def test_default_model_free_parameter_count(model):
    n_groups = len(model.bone_groups)
    assert model.n_free_params == int(model.dof_masks.sum()) + n_groups + 3 + 1
    assert 80 <= model.n_free_params <= 100
    assert not model.dof_masks.all(), "some components are frozen (e.g. no lateral knee rotation)"
    lo, hi = model.rotvec_bounds
    assert np.all(lo <= hi)
    alo, ahi = model.bone_scale_bounds
    assert np.all((alo <= 1) & (1 <= ahi))


def test_default_model_bone_groups_are_consistent(model):
    groups = model.bone_group_index
    assert groups.shape == (model.n_joints,)
    for name, members in model.bone_groups.items():
        assert members, name
        assert all(groups[model.joint_index(m)] == groups[model.joint_index(members[0])] for m in members)
    assert groups[0] == -1 or "pelvis" in sum(model.bone_groups.values(), ())


# --------------------------------------------------------------------------- SimpleSkin
def test_simple_skin_loads(simple_skin_path):
    m = armo.BodyModel.load(simple_skin_path)
    gltf = GltfFile(simple_skin_path)
    assert m.n_vertices == 10 and m.n_joints == 2 and m.n_faces == 8
    np.testing.assert_array_equal(m.rest_vertices, gltf.accessor(gltf.attribute("POSITION")).astype(float))
    np.testing.assert_array_equal(m.faces.ravel(), gltf.accessor(gltf.json["meshes"][0]["primitives"][0]["indices"]).ravel())
    assert set(m.joint_names) == {gltf.node_name(n) for n in gltf.json["skins"][0]["joints"]}
    # default metadata: one keypoint per joint, at the joint
    assert m.keypoint_names == m.joint_names
    assert [k.joint for k in m.keypoints] == list(m.joint_names)


def simple_skin_gltf_skinning(gltf: GltfFile, rotations: dict[int, np.ndarray]) -> np.ndarray:
    """glTF's equation, v' = Σ_j w_ij · globalTransform(joint_j) · IBM_j · v_i, (N, 3)."""
    skin = gltf.json["skins"][0]
    ibms = gltf.accessor(skin["inverseBindMatrices"]).astype(float).reshape(-1, 4, 4).transpose(0, 2, 1)
    joint_matrices = np.stack([gltf.global_transform(n, rotations) @ ibm for n, ibm in zip(skin["joints"], ibms)])
    positions = gltf.accessor(gltf.attribute("POSITION")).astype(float)
    joints = gltf.accessor(gltf.attribute("JOINTS_0")).astype(int)
    weights = gltf.accessor(gltf.attribute("WEIGHTS_0")).astype(float)
    homogeneous = np.concatenate([positions, np.ones((len(positions), 1))], axis=1)
    out = np.zeros_like(homogeneous)
    for i in range(len(positions)):
        for j, w in zip(joints[i], weights[i]):
            out[i] += w * joint_matrices[j] @ homogeneous[i]
    return out[:, :3]


def armo_pose_by_node_rotations(m: armo.BodyModel, gltf: GltfFile, rotations: dict[int, np.ndarray]) -> np.ndarray:
    """Poses ``m`` like the glTF nodes: θ from the node quaternions (mapped by joint name);
    the root joint's node position becomes the translation γ."""
    skin_nodes = gltf.json["skins"][0]["joints"]
    node_of_joint = {gltf.node_name(n): n for n in skin_nodes}
    quats = np.array([rotations.get(node_of_joint[name], gltf.json["nodes"][node_of_joint[name]].get("rotation", [0, 0, 0, 1]))
                      for name in m.joint_names], dtype=float)
    rotvecs = m.rotvecs_from_local_rotations(quats)
    root_node = node_of_joint[m.joint_names[0]]
    root_world = gltf.global_transform(root_node, rotations)
    # armo's root sits at J*_root; glTF's at its node's position (ancestors carry no rotation here)
    gamma = root_world[:3, 3] - m.rest_offsets[0]
    params = armo.Params(np.ones(m.n_joints), rotvecs[None], gamma[None], 1.0)
    return m.pose(params).vertices[0]


def test_simple_skin_node_translations_match_armo_offsets(simple_skin_path):
    """The condition under which armo's skinning is glTF's: non-root node translations = J*_j."""
    m = armo.BodyModel.load(simple_skin_path)
    gltf = GltfFile(simple_skin_path)
    node_of_joint = {gltf.node_name(n): n for n in gltf.json["skins"][0]["joints"]}
    for j, name in enumerate(m.joint_names[1:], start=1):
        node = gltf.json["nodes"][node_of_joint[name]]
        np.testing.assert_allclose(m.rest_offsets[j], node.get("translation", [0, 0, 0]), atol=1e-7)


def test_simple_skin_animation_keyframes_reproduce_gltf_skinning(simple_skin_path):
    m = armo.BodyModel.load(simple_skin_path)
    gltf = GltfFile(simple_skin_path)
    animation = gltf.json["animations"][0]
    channel = animation["channels"][0]
    assert channel["target"]["path"] == "rotation"
    sampler = animation["samplers"][channel["sampler"]]
    keyframes = gltf.accessor(sampler["output"]).astype(float)
    assert len(keyframes) == 12
    moved = 0.0
    for q in keyframes:
        rotations = {channel["target"]["node"]: q}
        want = simple_skin_gltf_skinning(gltf, rotations)
        got = armo_pose_by_node_rotations(m, gltf, rotations)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
        moved = max(moved, np.max(np.abs(want - simple_skin_gltf_skinning(gltf, {}))))
    assert moved > 0.3, "the keyframes do bend the skin"


def test_simple_skin_random_rotations_of_both_joints_reproduce_gltf_skinning(simple_skin_path, rng):
    m = armo.BodyModel.load(simple_skin_path)
    gltf = GltfFile(simple_skin_path)
    for _ in range(5):
        rotations = {n: rng.normal(size=4) for n in gltf.json["skins"][0]["joints"]}
        rotations = {n: q / np.linalg.norm(q) for n, q in rotations.items()}
        want = simple_skin_gltf_skinning(gltf, rotations)
        got = armo_pose_by_node_rotations(m, gltf, rotations)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- round trip
def test_saved_glb_loads_back_as_the_same_model(model, tmp_path):
    path = tmp_path / "m.glb"
    model.save(path)
    back = armo.BodyModel.load(path)
    assert back.joint_names == model.joint_names
    np.testing.assert_array_equal(back.parents, model.parents)
    np.testing.assert_array_equal(back.faces, model.faces)
    assert back.keypoints == model.keypoints
    np.testing.assert_array_equal(back.dof_masks, model.dof_masks)
    for a, b in zip(back.rotvec_bounds + back.bone_scale_bounds, model.rotvec_bounds + model.bone_scale_bounds):
        np.testing.assert_array_equal(a, b)
    assert back.bone_groups == model.bone_groups
    np.testing.assert_array_equal(back.bone_group_index, model.bone_group_index)
    assert back.n_free_params == model.n_free_params
    f32 = 2.0**-23  # float32 resolution, relative
    extent = np.max(np.abs(model.rest_vertices))
    np.testing.assert_allclose(back.rest_vertices, model.rest_vertices, rtol=0, atol=2 * f32 * extent)
    np.testing.assert_allclose(back.rest_joint_positions, model.rest_joint_positions, rtol=0, atol=4 * f32 * extent)
    np.testing.assert_allclose(back.rest_offsets, model.rest_offsets, rtol=0, atol=4 * f32 * extent)
    np.testing.assert_allclose(back.rest_rotvecs, model.rest_rotvecs, rtol=0, atol=1e-6)
    np.testing.assert_allclose(back.skin_weights, model.skin_weights, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(back.skin_weights > 0, model.skin_weights > 0)


def test_saving_a_loaded_copy_again_is_stable(model, tmp_path):
    model.save(tmp_path / "a.glb")
    once = armo.BodyModel.load(tmp_path / "a.glb")
    once.save(tmp_path / "b.glb")
    twice = armo.BodyModel.load(tmp_path / "b.glb")
    np.testing.assert_array_equal(twice.rest_vertices, once.rest_vertices)
    np.testing.assert_allclose(twice.skin_weights, once.skin_weights, rtol=0, atol=1e-7)


def test_saved_glb_is_read_by_pygltflib_with_the_skin_and_30_joints(model, tmp_path):
    pygltflib = pytest.importorskip("pygltflib")
    path = tmp_path / "m.glb"
    model.save(path)
    assert path.read_bytes()[:4] == b"glTF"
    gltf = pygltflib.GLTF2().load(str(path))
    assert gltf.asset.version == "2.0"
    assert len(gltf.skins) >= 1
    skin = gltf.skins[0]
    assert len(skin.joints) == 30
    assert {gltf.nodes[n].name for n in skin.joints} == set(model.joint_names)
    assert skin.inverseBindMatrices is not None
    mesh_nodes = [n for n in gltf.nodes if n.mesh is not None and n.skin == 0]
    assert mesh_nodes
    primitive = gltf.meshes[mesh_nodes[0].mesh].primitives[0]
    assert gltf.accessors[primitive.attributes.POSITION].count == model.n_vertices
    assert primitive.attributes.JOINTS_0 is not None and primitive.attributes.WEIGHTS_0 is not None
    assert gltf.accessors[primitive.indices].count == 3 * model.n_faces


def test_saved_simple_skin_poses_like_the_original(simple_skin_path, tmp_path, rng):
    m = armo.BodyModel.load(simple_skin_path)
    m.save(tmp_path / "s.glb")
    back = armo.BodyModel.load(tmp_path / "s.glb")
    params = armo.Params(np.ones(2), rng.uniform(-1, 1, (3, 2, 3)), rng.uniform(-1, 1, (3, 3)), 1.3)
    for a, b in zip(m.pose(params), back.pose(params)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)


# --------------------------------------------------------------------------- keypoint sets
def dlc_bodyparts(shared_data) -> list[str]:
    """The ``bodyparts`` list of a DeepLabCut config.yaml (parsed by hand, no yaml needed)."""
    lines = (shared_data / "dlc_openfield" / "config.yaml").read_text().splitlines()
    start = lines.index("bodyparts:") + 1
    parts = []
    for line in lines[start:]:
        if not line.startswith("- "):
            break
        parts.append(line[2:].strip())
    return parts


def dlc_keypoint_set(model, bodyparts):
    by_name = {k.name: k for k in model.keypoints}
    mapping = {"snout": ("vertices", "nose"), "leftear": ("vertices", "left_ear"),
               "rightear": ("vertices", "right_ear"), "tailbase": ("joint", "tail_0")}
    spec = []
    for part in bodyparts:
        kind, target = mapping[part]
        if kind == "vertices":
            spec.append({"name": part, "vertices": list(by_name[target].vertices)})
        else:
            spec.append({"name": part, "joint": target})
    return {"keypoints": spec}


def assert_keypoints_follow_definitions(m: armo.BodyModel, params: armo.Params) -> None:
    posed = m.pose(params)
    for i, k in enumerate(m.keypoints):
        if k.vertices is not None:
            want = posed.vertices[:, list(k.vertices)].mean(axis=1)
        else:
            want = posed.joints[:, m.joint_index(k.joint)]
        np.testing.assert_allclose(posed.keypoints[:, i], want, rtol=0, atol=1e-12, err_msg=k.name)


def test_dlc_keypoint_set_replaces_the_keypoints(model, shared_data, rng):
    bodyparts = dlc_bodyparts(shared_data)
    assert bodyparts == ["snout", "leftear", "rightear", "tailbase"]
    dlc = model.with_keypoints(dlc_keypoint_set(model, bodyparts))
    assert dlc.keypoint_names == tuple(bodyparts)
    assert dlc.keypoints[3].joint == "tail_0" and dlc.keypoints[3].vertices is None
    assert dlc.keypoints[0].vertices == model.keypoints[0].vertices
    assert model.keypoint_names == KEYPOINT_NAMES, "the original model is unchanged"
    params = random_params(dlc, rng, n_frames=2)
    assert_keypoints_follow_definitions(dlc, params)
    np.testing.assert_allclose(dlc.pose(params).keypoints[:, 0], model.pose(params).keypoints[:, 0], rtol=0, atol=1e-13)


def test_keypoint_set_from_a_json_file_or_a_list(model, tmp_path, rng):
    spec = {"keypoints": [{"name": "a", "vertices": [0, 5, 17]}, {"name": "b", "joint": "head"}, {"name": "c", "vertices": [42]}]}
    path = tmp_path / "kp.json"
    path.write_text(json.dumps(spec))
    from_file = model.with_keypoints(path)
    from_str = model.with_keypoints(str(path))
    from_list = model.with_keypoints(spec["keypoints"])
    for m in (from_file, from_str, from_list):
        assert m.keypoint_names == ("a", "b", "c")
        assert m.keypoints[0].vertices == (0, 5, 17) and m.keypoints[1].joint == "head"
    params = random_params(model, rng, n_frames=2)
    assert_keypoints_follow_definitions(from_file, params)
    posed = from_file.pose(params)
    np.testing.assert_allclose(posed.keypoints[:, 2], posed.vertices[:, 42], rtol=0, atol=1e-15)


def test_keypoint_with_unknown_joint_is_an_error_naming_it(model):
    with pytest.raises(armo.ArmoError, match="no_such_joint"):
        model.with_keypoints([{"name": "x", "joint": "no_such_joint"}])


def test_keypoint_with_out_of_range_vertex_is_an_error_naming_it(model):
    bad = model.n_vertices + 7
    with pytest.raises(armo.ArmoError, match=str(bad)):
        model.with_keypoints([{"name": "x", "vertices": [0, bad]}])


def test_keypoint_without_vertices_or_joint_is_an_error(model):
    with pytest.raises(armo.ArmoError):
        model.with_keypoints([{"name": "x"}])
    with pytest.raises(armo.ArmoError):
        model.with_keypoints([{"name": "x", "vertices": []}])


def test_keypoint_file_that_is_not_json_is_an_error_naming_the_file(model, tmp_path):
    path = tmp_path / "dlc_keypoints.json"
    path.write_text("snout: [1, 2]\n")
    with pytest.raises(armo.InvalidValueError, match="dlc_keypoints.json"):
        model.with_keypoints(path)


def test_simple_skin_with_node_translations_equal_to_rest_offsets_needs_no_translation(simple_skin_path, tmp_path, rng):
    """docs/model-format.md: with node translations = J*_j, armo's skinning (γ = 0) is glTF's."""
    m = armo.BodyModel.load(simple_skin_path)
    gltf = GltfFile(simple_skin_path)
    node_of_joint = {gltf.node_name(n): n for n in gltf.json["skins"][0]["joints"]}
    for j, name in enumerate(m.joint_names):
        gltf.json["nodes"][node_of_joint[name]]["translation"] = m.rest_offsets[j].tolist()
    m2 = armo.BodyModel.load(gltf.write(tmp_path / "moved.gltf"))
    np.testing.assert_array_equal(m2.rest_vertices, m.rest_vertices)
    np.testing.assert_allclose(simple_skin_gltf_skinning(gltf, {}), m.rest_vertices, rtol=0, atol=1e-7)
    for _ in range(3):
        rotations = {n: q / np.linalg.norm(q) for n, q in ((n, rng.normal(size=4)) for n in node_of_joint.values())}
        quats = np.array([rotations[node_of_joint[name]] for name in m.joint_names])
        params = armo.Params(np.ones(2), m.rotvecs_from_local_rotations(quats)[None], np.zeros((1, 3)), 1.0)
        np.testing.assert_allclose(m.pose(params).vertices[0], simple_skin_gltf_skinning(gltf, rotations), rtol=0, atol=1e-7)
