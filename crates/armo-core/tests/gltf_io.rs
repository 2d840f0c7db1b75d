//! Reading, writing and keypoint files of `armo_core::gltf_io`, on the Khronos SimpleSkin
//! sample, small fixtures built here, and broken variants of both.

use armo_core::gltf_io::{
    joint_order_from_gltf, keypoints_from_json, read_keypoints_file, read_model, read_model_bytes,
    read_model_bytes_with, rotvecs_from_local_rotations, to_glb_bytes, write_glb, ReadOptions,
};
use armo_core::rotation::exp_so3;
use armo_core::{ArmoError, BodyModel, KeypointSource};
use base64::Engine as _;
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// The real test data folder: `$ARMO_TEST_DATA`, else `../shared/data` beside the repository.
fn shared_data() -> PathBuf {
    std::env::var_os("ARMO_TEST_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"))
}

/// glTF's SimpleSkin sample, or `None` (the test then returns early, saying why) when the real
/// data is absent; under `CI=true` missing data is a failure.
fn simple_skin_path() -> Option<PathBuf> {
    let path = shared_data().join("gltf/SimpleSkin.gltf");
    if path.is_file() {
        return Some(path);
    }
    assert!(std::env::var("CI").as_deref() != Ok("true"), "{} is missing; under CI=true missing data is a failure", path.display());
    eprintln!("skipped: real test data not found at {} (set ARMO_TEST_DATA to its folder)", path.display());
    None
}

/// Returns from the test when SimpleSkin is absent (see [`simple_skin_path`]).
macro_rules! require_simple_skin {
    () => {
        match simple_skin_path() {
            Some(path) => path,
            None => return,
        }
    };
}

fn simple_skin_json() -> Value {
    let path = simple_skin_path().expect("callers check require_simple_skin! first");
    let text = std::fs::read_to_string(path).expect("SimpleSkin.gltf is readable");
    serde_json::from_str(&text).expect("SimpleSkin.gltf is JSON")
}

fn to_bytes(doc: &Value) -> Vec<u8> {
    serde_json::to_vec(doc).expect("serialisable")
}

fn load(doc: &Value) -> armo_core::Result<BodyModel> {
    read_model_bytes(&to_bytes(doc), "test.gltf", None)
}

fn expect_err(result: armo_core::Result<BodyModel>) -> ArmoError {
    match result {
        Ok(_) => panic!("expected an error, the model loaded"),
        Err(e) => e,
    }
}

/// The message of a `ModelFile` error; panics on any other kind.
fn model_file_message(result: armo_core::Result<BodyModel>) -> String {
    match expect_err(result) {
        ArmoError::ModelFile { path, message } => {
            assert_eq!(path, "test.gltf");
            message
        }
        other => panic!("expected ArmoError::ModelFile, got {other:?}"),
    }
}

fn assert_contains(message: &str, parts: &[&str]) {
    for p in parts {
        assert!(message.contains(p), "message {message:?} lacks {p:?}");
    }
}

/// Decodes buffer `b` of a glTF JSON with base64 data URIs.
fn buffer_bytes(doc: &Value, b: usize) -> Vec<u8> {
    let uri = doc["buffers"][b]["uri"].as_str().expect("data uri");
    let (_, data) = uri.split_once(',').expect("comma");
    base64::engine::general_purpose::STANDARD.decode(data).expect("base64")
}

fn set_buffer_bytes(doc: &mut Value, b: usize, bytes: &[u8]) {
    let uri = format!("data:application/octet-stream;base64,{}", base64::engine::general_purpose::STANDARD.encode(bytes));
    doc["buffers"][b]["uri"] = json!(uri);
    doc["buffers"][b]["byteLength"] = json!(bytes.len());
}

fn put_f32(bytes: &mut [u8], offset: usize, value: f32) {
    bytes[offset..offset + 4].copy_from_slice(&value.to_le_bytes());
}

/// SimpleSkin's IBMs live in buffer 2: joint 0's matrix at byte 0, joint 1's at byte 64.
fn set_ibm_translation(doc: &mut Value, joint: usize, t: [f32; 3]) {
    let mut b = buffer_bytes(doc, 2);
    for (c, v) in t.iter().enumerate() {
        put_f32(&mut b, joint * 64 + 48 + 4 * c, *v);
    }
    set_buffer_bytes(doc, 2, &b);
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("armo-gltf-io-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

// ---------------------------------------------------------------------------------------
// SimpleSkin as shipped

#[test]
fn simple_skin_loads_with_counts_tree_rest_transforms_and_weights() {
    let simple_skin = require_simple_skin!();
    let model = read_model(&simple_skin).expect("SimpleSkin loads");
    assert_eq!(model.n_vertices(), 10);
    assert_eq!(model.n_faces(), 8);
    assert_eq!(model.n_joints(), 2);
    assert_eq!(model.joint_names(), ["node_1", "node_2"]);
    assert_eq!(model.parents(), [None, Some(0)]);
    // Both IBMs are translate(-0.5, -1, 0): both joints rest at (0.5, 1, 0) in the bind
    // frame, so joint 1 sits at the origin of joint 0 (the node hierarchy's (0, 1, 0) is
    // not the bind pose of this sample).
    assert!((model.rest_offsets()[0] - Vector3::new(0.5, 1.0, 0.0)).norm() < 1e-12);
    assert!(model.rest_offsets()[1].norm() < 1e-12);
    assert!(model.parts().rest_rotvecs.iter().all(|r| r.norm() < 1e-12));
    assert!((model.rest_vertices()[9] - Vector3::new(1.0, 2.0, 0.0)).norm() < 1e-12);
    // Vertex 0: only joint 0 (the zero weight of joint 1 is dropped); vertex 2: 0.75 / 0.25.
    let s0 = &model.skin()[0];
    assert_eq!((s0.count, s0.joints[0], s0.weights[0]), (1, 0, 1.0));
    let pairs: Vec<(usize, f64)> = model.skin()[2].iter().collect();
    assert_eq!(pairs, [(0, 0.75), (1, 0.25)]);
    let last: Vec<(usize, f64)> = model.skin()[9].iter().collect();
    assert_eq!(last, [(1, 1.0)]);
    // Defaults: one keypoint per joint, the non-root joint its own bone group, ±π, free DOFs.
    assert_eq!(model.n_keypoints(), 2);
    assert_eq!(model.keypoints()[1].source, KeypointSource::Joint(1));
    assert_eq!(model.parts().bone_group_names, ["node_2"]);
    assert_eq!(model.bone_groups(), [None, Some(0)]);
    assert_eq!(model.dof_masks(), [[true; 3], [true; 3]]);
    assert_eq!(model.parts().rotvec_bounds[1].1, [std::f64::consts::PI; 3]);
    assert_eq!(model.parts().bone_scale_bounds[0], (0.5, 2.0));
}

#[test]
fn simple_skin_with_ibms_matching_the_nodes_puts_joint_1_at_0_1_0() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    set_ibm_translation(&mut doc, 0, [0.0, 0.0, 0.0]);
    set_ibm_translation(&mut doc, 1, [0.0, -1.0, 0.0]);
    let model = load(&doc).expect("loads");
    assert!(model.rest_offsets()[0].norm() < 1e-12);
    assert!((model.rest_offsets()[1] - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
    assert!((model.rest_joint_positions()[1] - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
}

#[test]
fn absent_inverse_bind_matrices_mean_identity() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    doc["skins"][0].as_object_mut().expect("object").remove("inverseBindMatrices");
    let model = load(&doc).expect("loads");
    assert!(model.rest_offsets().iter().all(|o| o.norm() == 0.0));
}

#[test]
fn rotated_rest_frames_come_from_the_ibms_relative_to_the_parent() {
    require_simple_skin!();
    // Joint 0 rotated 90° about z at (0.5, 1, 0); joint 1 rotated a further 90° about z and
    // 1 m along joint 0's x axis, i.e. at (0.5, 2, 0) in the bind frame.
    let mut doc = simple_skin_json();
    let mut b = buffer_bytes(&doc, 2);
    let write_ibm = |b: &mut Vec<u8>, j: usize, angle: f64, t: Vector3<f64>| {
        let r = exp_so3(&Vector3::new(0.0, 0.0, angle));
        let rt = r.transpose();
        let tt = -(rt * t);
        let mut m = nalgebra::Matrix4::<f64>::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&rt);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&tt);
        for (k, x) in m.as_slice().iter().enumerate() {
            put_f32(b, j * 64 + 4 * k, *x as f32);
        }
    };
    let half_pi = std::f64::consts::FRAC_PI_2;
    write_ibm(&mut b, 0, half_pi, Vector3::new(0.5, 1.0, 0.0));
    write_ibm(&mut b, 1, 2.0 * half_pi - 1e-3, Vector3::new(0.5, 2.0, 0.0));
    set_buffer_bytes(&mut doc, 2, &b);
    let model = load(&doc).expect("loads");
    let rv = &model.parts().rest_rotvecs;
    assert!((rv[0] - Vector3::new(0.0, 0.0, half_pi)).norm() < 1e-6, "{:?}", rv[0]);
    assert!((rv[1] - Vector3::new(0.0, 0.0, half_pi - 1e-3)).norm() < 1e-6, "{:?}", rv[1]);
    assert!((model.rest_offsets()[1] - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-6, "{:?}", model.rest_offsets()[1]);
}

#[test]
fn joints_listed_child_first_are_reordered_and_joints_0_remapped() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    doc["skins"][0]["joints"] = json!([2, 1]);
    let model = load(&doc).expect("loads");
    assert_eq!(model.joint_names(), ["node_1", "node_2"]);
    assert_eq!(model.parents(), [None, Some(0)]);
    // JOINTS_0 is (0, 1, ..) = skin joints (node_2, node_1): vertex 0's weight 1 on skin joint
    // 0 now belongs to armo joint 1 (node_2).
    let v0: Vec<(usize, f64)> = model.skin()[0].iter().collect();
    assert_eq!(v0, [(1, 1.0)]);
    assert_eq!(joint_order_from_gltf(&model, &["node_2", "node_1"]).expect("known"), [1, 0]);
}

#[test]
fn external_bin_buffer_with_percent_encoded_name_is_read_from_the_models_folder() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    let dir = temp_dir("external-bin");
    let bytes = buffer_bytes(&doc, 0);
    std::fs::write(dir.join("simple skin.bin"), &bytes).expect("write bin");
    doc["buffers"][0]["uri"] = json!("simple%20skin.bin");
    let path = dir.join("simple.gltf");
    std::fs::write(&path, to_bytes(&doc)).expect("write gltf");
    let model = read_model(&path).expect("loads with the external buffer");
    assert_eq!(model.n_vertices(), 10);
    let msg = model_file_message(load(&doc));
    assert_contains(&msg, &["external file", "no folder"]);
}

/// Writes `doc` with buffer 0 pointing at `uri` into a fresh folder holding `simple.bin` (buffer
/// 0's bytes); returns the read result and the folder.
fn load_with_buffer_uri(name: &str, uri: &str) -> (armo_core::Result<BodyModel>, PathBuf) {
    let mut doc = simple_skin_json();
    let dir = temp_dir(name);
    std::fs::write(dir.join("simple.bin"), buffer_bytes(&doc, 0)).expect("write bin");
    doc["buffers"][0]["uri"] = json!(uri);
    let path = dir.join("simple.gltf");
    std::fs::write(&path, to_bytes(&doc)).expect("write gltf");
    (read_model(&path), dir)
}

fn expect_model_file_error(result: armo_core::Result<BodyModel>, parts: &[&str]) {
    match expect_err(result) {
        ArmoError::ModelFile { message, .. } => assert_contains(&message, parts),
        other => panic!("expected ArmoError::ModelFile, got {other:?}"),
    }
}

#[test]
fn buffer_uris_outside_the_models_folder_are_refused() {
    require_simple_skin!();
    let (ok, dir) = load_with_buffer_uri("confined-ok", "simple.bin");
    assert!(ok.is_ok(), "{ok:?}");
    let outside = dir.parent().expect("temp dir has a parent").join(format!("armo-outside-{}.bin", std::process::id()));
    std::fs::copy(dir.join("simple.bin"), &outside).expect("copy");
    let absolute = outside.display().to_string();
    for uri in [absolute.as_str(), "../simple.bin", "sub/../../simple.bin", "file:///dev/zero", "/dev/zero"] {
        let (result, _) = load_with_buffer_uri("confined-bad", uri);
        expect_model_file_error(result, &["buffer 0", "inside the model's folder"]);
    }
    let _ = std::fs::remove_file(outside);
}

#[cfg(unix)]
#[test]
fn buffer_links_leaving_the_folder_and_special_files_are_refused() {
    require_simple_skin!();
    let dir = temp_dir("links");
    std::os::unix::fs::symlink("/dev/zero", dir.join("zero.bin")).ok();
    let (result, _) = load_with_buffer_uri("links", "zero.bin");
    expect_model_file_error(result, &["buffer 0", "outside the model's folder"]);
    // a FIFO inside the folder: refused before opening (opening would block forever)
    let fifo = dir.join("fifo.bin");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status().map(|s| s.success()).unwrap_or(false);
    if made {
        let (result, _) = load_with_buffer_uri("links", "fifo.bin");
        expect_model_file_error(result, &["buffer 0", "not a regular file"]);
    }
}

#[test]
fn a_buffer_file_shorter_than_its_byte_length_is_refused_and_only_byte_length_is_read() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    let dir = temp_dir("lengths");
    let mut bytes = buffer_bytes(&doc, 0);
    let declared = bytes.len();
    bytes.extend_from_slice(&[0u8; 1000]); // trailing bytes beyond byteLength are ignored
    std::fs::write(dir.join("long.bin"), &bytes).expect("write bin");
    doc["buffers"][0]["uri"] = json!("long.bin");
    let path = dir.join("long.gltf");
    std::fs::write(&path, to_bytes(&doc)).expect("write gltf");
    assert!(read_model(&path).is_ok());
    doc["buffers"][0]["byteLength"] = json!(declared + 5000);
    std::fs::write(&path, to_bytes(&doc)).expect("write gltf");
    expect_model_file_error(read_model(&path), &["declares byteLength", "holds only"]);
    doc["buffers"][0]["byteLength"] = json!(1u64 << 40);
    std::fs::write(&path, to_bytes(&doc)).expect("write gltf");
    expect_model_file_error(read_model(&path), &["byteLength"]);
}

#[test]
fn a_position_accessor_the_file_lacks_is_an_error_not_a_panic() {
    let doc = json!({
        "asset": {"version": "2.0"},
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "nodes": [{"mesh": 0, "skin": 0}, {"name": "root"}],
        "skins": [{"joints": [1]}],
    });
    let message = model_file_message(load(&doc));
    assert_contains(&message, &["meshes[0].primitives[0].attributes.POSITION", "0 accessors"]);
}

// ---------------------------------------------------------------------------------------
// Broken files

#[test]
fn missing_file_is_an_io_error() {
    match read_model(Path::new("/nonexistent/armo/model.glb")) {
        Err(ArmoError::Io { path, .. }) => assert!(path.contains("model.glb")),
        other => panic!("expected Io, got {other:?}"),
    }
}

#[test]
fn bytes_that_are_not_gltf_are_rejected() {
    let msg = model_file_message(read_model_bytes(b"hello, not a model", "test.gltf", None));
    assert_contains(&msg, &["not a valid glTF"]);
}

#[test]
fn file_without_a_skin_is_rejected() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    doc.as_object_mut().expect("object").remove("skins");
    doc["nodes"][0].as_object_mut().expect("object").remove("skin");
    assert_contains(&model_file_message(load(&doc)), &["no skin"]);
}

#[test]
fn skin_without_a_mesh_node_is_rejected() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    doc["nodes"][0].as_object_mut().expect("object").remove("mesh");
    assert_contains(&model_file_message(load(&doc)), &["no node uses skin 0 with a mesh"]);
}

#[test]
fn primitive_without_position_is_rejected() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    doc["meshes"][0]["primitives"][0]["attributes"].as_object_mut().expect("object").remove("POSITION");
    assert_contains(&model_file_message(load(&doc)), &["glTF 2.0 specification", "attributes[\"POSITION\"]: Missing data"]);
}

#[test]
fn primitive_without_joints_0_is_rejected() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    doc["meshes"][0]["primitives"][0]["attributes"].as_object_mut().expect("object").remove("JOINTS_0");
    assert_contains(&model_file_message(load(&doc)), &["no JOINTS_0"]);
}

#[test]
fn non_triangle_primitive_is_rejected() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    doc["meshes"][0]["primitives"][0]["mode"] = json!(1);
    assert_contains(&model_file_message(load(&doc)), &["mode LINES (1)", "TRIANGLES (4)"]);
}

#[test]
fn weights_summing_to_0_8_are_rejected_naming_the_vertex_and_sum() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    let mut b = buffer_bytes(&doc, 1);
    put_f32(&mut b, 160 + 3 * 16, 0.55); // vertex 3: 0.55 + 0.25 = 0.8
    set_buffer_bytes(&mut doc, 1, &b);
    let msg = model_file_message(load(&doc));
    assert_contains(&msg, &["vertex 3 ", "sum to 0.8", "must sum to 1"]);
}

#[test]
fn weights_off_by_less_than_0_01_are_renormalised() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    let mut b = buffer_bytes(&doc, 1);
    put_f32(&mut b, 160 + 3 * 16, 0.755); // vertex 3: 0.755 + 0.25 = 1.005
    set_buffer_bytes(&mut doc, 1, &b);
    let model = load(&doc).expect("loads");
    let w: Vec<f64> = model.skin()[3].iter().map(|(_, w)| w).collect();
    assert!((w[0] + w[1] - 1.0).abs() < 1e-15);
    assert!((w[0] - 0.755f32 as f64 / (0.755f32 as f64 + 0.25)).abs() < 1e-15);
}

#[test]
fn cycle_in_node_children_is_rejected_naming_the_nodes() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    doc["nodes"][2]["children"] = json!([1]);
    doc["nodes"][0].as_object_mut().expect("object").remove("children");
    let msg = model_file_message(load(&doc));
    assert_contains(&msg, &["cycle: node_1 -> node_2 -> node_1"]);
}

#[test]
fn node_with_two_parents_is_rejected() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    doc["nodes"][0]["children"] = json!([1, 2]);
    let msg = model_file_message(load(&doc));
    assert_contains(&msg, &["node 2 (node_2) is a child of both"]);
}

#[test]
fn two_root_joints_are_rejected_naming_both() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    doc["nodes"][1].as_object_mut().expect("object").remove("children");
    doc["nodes"][0]["children"] = json!([1, 2]);
    let msg = model_file_message(load(&doc));
    assert_contains(&msg, &["2 trees", "node_1, node_2", "exactly one root"]);
}

#[test]
fn nan_position_is_rejected_naming_the_vertex() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    let mut b = buffer_bytes(&doc, 0);
    put_f32(&mut b, 48 + 4 * 12 + 4, f32::NAN); // vertex 4, y
    set_buffer_bytes(&mut doc, 0, &b);
    let msg = model_file_message(load(&doc));
    assert_contains(&msg, &["vertex 4 ", "NaN", "must be finite"]);
}

#[test]
fn nan_inverse_bind_matrix_is_rejected() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    let mut b = buffer_bytes(&doc, 2);
    put_f32(&mut b, 64 + 20, f32::NAN);
    set_buffer_bytes(&mut doc, 2, &b);
    assert_contains(&model_file_message(load(&doc)), &["inverse bind matrix of joint \"node_2\"", "NaN"]);
}

#[test]
fn scaled_inverse_bind_matrix_is_rejected_as_not_rigid() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    let mut b = buffer_bytes(&doc, 2);
    for k in [0, 5, 10] {
        put_f32(&mut b, 4 * k, 100.0); // a centimetre rig
    }
    set_buffer_bytes(&mut doc, 2, &b);
    let msg = model_file_message(load(&doc));
    assert_contains(&msg, &["node_1", "not rigid", "axis lengths 100.000000", "Apply"]);
}

#[test]
fn wrong_attribute_count_is_rejected() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    doc["accessors"][3]["count"] = json!(9);
    let msg = model_file_message(load(&doc));
    assert_contains(&msg, &["WEIGHTS_0", "9 elements but POSITION has 10"]);
}

#[test]
fn accessor_running_past_its_buffer_view_is_rejected() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    doc["accessors"][1]["count"] = json!(11);
    let msg = model_file_message(load(&doc));
    assert_contains(&msg, &["POSITION", "do not fit"]);
}

#[test]
fn too_few_inverse_bind_matrices_are_rejected() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    doc["accessors"][4]["count"] = json!(1);
    assert_contains(&model_file_message(load(&doc)), &["2 joints", "only 1 matrices"]);
}

#[test]
fn index_out_of_range_is_rejected() {
    require_simple_skin!();
    let mut doc = simple_skin_json();
    let mut b = buffer_bytes(&doc, 0);
    b[0..2].copy_from_slice(&12u16.to_le_bytes());
    set_buffer_bytes(&mut doc, 0, &b);
    assert_contains(&model_file_message(load(&doc)), &["use vertex 12", "10 vertices"]);
}

// ---------------------------------------------------------------------------------------
// Fixtures with more joints: a chain of 6 joints along x and one triangle.

/// A glTF with a 6-joint chain (1 m apart along x), one triangle and the given influences
/// `(JOINTS_0, WEIGHTS_0)` per vertex, plus optionally `(JOINTS_1, WEIGHTS_1)`;
/// `weight_type` is 5126 (float), 5121 (normalized u8) or 5123 (normalized u16).
fn chain_fixture(sets: &[[[u16; 4]; 3]], weights: &[[[f64; 4]; 3]], weight_type: u32) -> Value {
    let mut bin: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut push = |bin: &mut Vec<u8>, bytes: Vec<u8>, accessor: Value| {
        while bin.len() % 4 != 0 {
            bin.push(0);
        }
        views.push(json!({"buffer": 0, "byteOffset": bin.len(), "byteLength": bytes.len()}));
        bin.extend_from_slice(&bytes);
        let mut a = accessor;
        a["bufferView"] = json!(views.len() - 1);
        accessors.push(a);
        accessors.len() - 1
    };
    let positions: [[f32; 3]; 3] = [[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let pos = push(&mut bin, positions.iter().flatten().flat_map(|x| x.to_le_bytes()).collect(),
        json!({"componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [5, 1, 0]}));
    let idx = push(&mut bin, [0u16, 1, 2].iter().flat_map(|x| x.to_le_bytes()).collect(),
        json!({"componentType": 5123, "count": 3, "type": "SCALAR"}));
    let mut attributes = serde_json::Map::new();
    attributes.insert("POSITION".into(), json!(pos));
    for (s, (js, ws)) in sets.iter().zip(weights).enumerate() {
        let jb: Vec<u8> = js.iter().flatten().flat_map(|x| x.to_le_bytes()).collect();
        let ja = push(&mut bin, jb, json!({"componentType": 5123, "count": 3, "type": "VEC4"}));
        let wb: Vec<u8> = match weight_type {
            5126 => ws.iter().flatten().flat_map(|&x| (x as f32).to_le_bytes()).collect(),
            5121 => ws.iter().flatten().map(|&x| (x * 255.0).round() as u8).collect(),
            _ => ws.iter().flatten().flat_map(|&x| ((x * 65535.0).round() as u16).to_le_bytes()).collect(),
        };
        let wa = push(&mut bin, wb, json!({"componentType": weight_type, "normalized": weight_type != 5126, "count": 3, "type": "VEC4"}));
        attributes.insert(format!("JOINTS_{s}"), json!(ja));
        attributes.insert(format!("WEIGHTS_{s}"), json!(wa));
    }
    let mut ibm = Vec::new();
    for j in 0..6 {
        let mut m = [0f32; 16];
        m[0] = 1.0;
        m[5] = 1.0;
        m[10] = 1.0;
        m[15] = 1.0;
        m[12] = -(j as f32);
        ibm.extend(m.iter().flat_map(|x| x.to_le_bytes()));
    }
    let ibm = push(&mut bin, ibm, json!({"componentType": 5126, "count": 6, "type": "MAT4"}));
    let mut nodes: Vec<Value> = (0..6)
        .map(|j| {
            let mut n = json!({"name": format!("j{j}"), "translation": [if j == 0 { 0.0 } else { 1.0 }, 0.0, 0.0]});
            if j < 5 {
                n["children"] = json!([j + 1]);
            }
            n
        })
        .collect();
    nodes.push(json!({"name": "mesh", "mesh": 0, "skin": 0}));
    let uri = format!("data:application/octet-stream;base64,{}", base64::engine::general_purpose::STANDARD.encode(&bin));
    json!({
        "asset": {"version": "2.0"},
        "scenes": [{"nodes": [0, 6]}],
        "nodes": nodes,
        "meshes": [{"primitives": [{"attributes": attributes, "indices": idx}]}],
        "skins": [{"joints": [0, 1, 2, 3, 4, 5], "inverseBindMatrices": ibm}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": bin.len(), "uri": uri}],
    })
}

#[test]
fn chain_fixture_loads_with_rest_offsets_one_metre_apart() {
    let joints = [[[0, 1, 0, 0]; 3]];
    let weights = [[[0.5, 0.5, 0.0, 0.0]; 3]];
    let model = load(&chain_fixture(&joints, &weights, 5126)).expect("loads");
    assert_eq!(model.n_joints(), 6);
    assert_eq!(model.parents(), [None, Some(0), Some(1), Some(2), Some(3), Some(4)]);
    for j in 1..6 {
        assert!((model.rest_offsets()[j] - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
    }
}

#[test]
fn normalized_u8_and_u16_weights_are_read_and_renormalised() {
    let joints = [[[0, 1, 2, 0]; 3]];
    let weights = [[[0.2, 0.3, 0.5, 0.0]; 3]];
    for weight_type in [5121, 5123] {
        let model = load(&chain_fixture(&joints, &weights, weight_type)).expect("loads");
        let w: Vec<(usize, f64)> = model.skin()[1].iter().collect();
        assert_eq!(w.len(), 3);
        let sum: f64 = w.iter().map(|p| p.1).sum();
        assert!((sum - 1.0).abs() < 1e-15);
        assert!((w[1].1 - 0.3).abs() < 3e-3, "{weight_type}: {w:?}");
    }
}

#[test]
fn non_normalized_integer_weights_are_rejected() {
    let joints = [[[0, 1, 0, 0]; 3]];
    let weights = [[[0.5, 0.5, 0.0, 0.0]; 3]];
    let mut doc = chain_fixture(&joints, &weights, 5121);
    let wa = doc["meshes"][0]["primitives"][0]["attributes"]["WEIGHTS_0"].as_u64().expect("index") as usize;
    doc["accessors"][wa]["normalized"] = json!(false);
    assert_contains(&model_file_message(load(&doc)), &["WEIGHTS_0", "normalized UNSIGNED_BYTE"]);
}

#[test]
fn five_influences_through_joints_1_are_rejected_but_zero_weights_there_are_fine() {
    let joints = [[[0, 1, 2, 3]; 3], [[4, 0, 0, 0]; 3]];
    let five = [[[0.2; 4]; 3], [[0.2, 0.0, 0.0, 0.0]; 3]];
    let msg = model_file_message(load(&chain_fixture(&joints, &five, 5126)));
    assert_contains(&msg, &["vertex 0 ", "5 non-zero joint influences", "at most 4"]);
    let four = [[[0.25; 4]; 3], [[0.0; 4]; 3]];
    let model = load(&chain_fixture(&joints, &four, 5126)).expect("zero JOINTS_1 weights are fine");
    assert_eq!(model.skin()[2].count, 4);
}

#[test]
fn weighted_joint_index_beyond_the_skin_is_rejected() {
    require_simple_skin!();
    let joints = [[[0, 9, 0, 0]; 3]];
    let weights = [[[0.5, 0.5, 0.0, 0.0]; 3]];
    let msg = model_file_message(load(&chain_fixture(&joints, &weights, 5126)));
    assert_contains(&msg, &["skin joint 9", "6 joints"]);
}

// ---------------------------------------------------------------------------------------
// Metadata

fn with_embedded_metadata(meta: Value) -> Value {
    let mut doc = simple_skin_json();
    doc["skins"][0]["extras"] = json!({"armo": meta, "other_tool": {"x": 1}});
    doc
}

#[test]
fn embedded_metadata_sets_keypoints_masks_bounds_and_groups() {
    require_simple_skin!();
    let doc = with_embedded_metadata(json!({
        "format": "armo-model", "version": 1, "units": "metres",
        "keypoints": [{"name": "tip", "vertices": [8, 9]}, {"name": "base", "joint": "node_1"}],
        "dof_masks": {"node_2": [false, true, false]},
        "rotvec_bounds": {"node_2": {"min": [0, -2.4, 0], "max": [0, 0.1, 0]}},
        "bone_scale_bounds": {"node_2": [0.8, 1.25]},
    }));
    // Group order is the document's, not alphabetical: pass the groups as raw sidecar text
    // (a serde_json::Value would sort them).
    let options = ReadOptions {
        sidecar_json: Some(r#"{"bone_scale_groups": {"z_group": ["node_2"], "a_group": ["node_1"]}}"#.into()),
        ..Default::default()
    };
    let model = read_model_bytes_with(&to_bytes(&doc), "test.gltf", None, &options).expect("loads");
    assert_eq!(model.keypoints()[0].source, KeypointSource::Vertices(vec![8, 9]));
    assert_eq!(model.keypoints()[1].source, KeypointSource::Joint(0));
    assert_eq!(model.dof_masks(), [[true; 3], [false, true, false]]);
    assert_eq!(model.parts().rotvec_bounds[1], ([0.0, -2.4, 0.0], [0.0, 0.1, 0.0]));
    assert_eq!(model.parts().bone_scale_bounds[1], (0.8, 1.25));
    // Document order, not alphabetical.
    assert_eq!(model.parts().bone_group_names, ["z_group", "a_group"]);
    assert_eq!(model.bone_groups(), [Some(1), Some(0)]);
}

#[test]
fn sidecar_wins_key_by_key_over_embedded_metadata() {
    require_simple_skin!();
    let dir = temp_dir("sidecar-merge");
    let doc = with_embedded_metadata(json!({
        "keypoints": [{"name": "embedded", "joint": "node_1"}],
        "dof_masks": {"node_2": [false, false, true]}
    }));
    let path = dir.join("rig.gltf");
    std::fs::write(&path, to_bytes(&doc)).expect("write");
    std::fs::write(dir.join("rig.armo.json"), r#"{"keypoints": [{"name": "sidecar", "vertices": [0]}]}"#).expect("write");
    let model = read_model(&path).expect("loads");
    assert_eq!(model.keypoints()[0].name, "sidecar");
    assert_eq!(model.dof_masks()[1], [false, false, true]);
}

#[test]
fn sidecar_naming_an_unknown_joint_is_rejected_naming_it() {
    require_simple_skin!();
    let dir = temp_dir("sidecar-unknown");
    let path = dir.join("rig.gltf");
    std::fs::write(&path, to_bytes(&simple_skin_json())).expect("write");
    std::fs::write(dir.join("rig.armo.json"), r#"{"dof_masks": {"knee_l": [false, true, false]}}"#).expect("write");
    match read_model(&path) {
        Err(ArmoError::ModelFile { message, .. }) => {
            assert_contains(&message, &["rig.armo.json", "dof_masks", "unknown joint \"knee_l\"", "\"node_1\", \"node_2\""])
        }
        other => panic!("expected ModelFile, got {other:?}"),
    }
}

#[test]
fn metadata_errors_name_what_is_wrong() {
    require_simple_skin!();
    let cases: [(Value, &[&str]); 7] = [
        (json!({"keypoints": [{"name": "nose", "vertices": [3, 10, 11]}]}), &["\"nose\"", "10, 11", "10 vertices"]),
        (json!({"keypoints": [{"name": "nose", "joint": "snout"}]}), &["unknown joint \"snout\""]),
        (json!({"keypoints": [{"name": "nose", "joint": "node_1", "vertices": [1]}]}), &["both"]),
        (json!({"bone_scale_groups": {"g": ["node_1"], "h": ["node_1"]}}), &["\"node_1\" is in both group \"g\" and group \"h\""]),
        (json!({"dof_mask": {}}), &["unknown field `dof_mask`"]),
        (json!({"units": "millimetres"}), &["metres"]),
        (json!({"rotvec_bounds": {"node_2": {"min": [0, 1, 0], "max": [0, 0, 0]}}}), &["node_2", "min <= max"]),
    ];
    for (meta, expected) in cases {
        let msg = model_file_message(load(&with_embedded_metadata(meta.clone())));
        assert_contains(&msg, expected);
    }
}

#[test]
fn sidecar_text_can_be_passed_with_bytes() {
    require_simple_skin!();
    let options = ReadOptions { sidecar_json: Some(r#"{"keypoints": []}"#.into()), ..Default::default() };
    let model = read_model_bytes_with(&to_bytes(&simple_skin_json()), "test.gltf", None, &options).expect("loads");
    assert_eq!(model.n_keypoints(), 0);
}

// ---------------------------------------------------------------------------------------
// Writing

fn assert_same_model(a: &BodyModel, b: &BodyModel) {
    assert_eq!(a.joint_names(), b.joint_names());
    assert_eq!(a.parents(), b.parents());
    assert_eq!(a.faces(), b.faces());
    assert_eq!(a.keypoints(), b.keypoints());
    assert_eq!(a.dof_masks(), b.dof_masks());
    assert_eq!(a.parts().rotvec_bounds, b.parts().rotvec_bounds);
    assert_eq!(a.parts().bone_scale_bounds, b.parts().bone_scale_bounds);
    assert_eq!(a.parts().bone_group_names, b.parts().bone_group_names);
    assert_eq!(a.bone_groups(), b.bone_groups());
    assert_eq!(a.n_vertices(), b.n_vertices());
    for (p, q) in a.rest_vertices().iter().zip(b.rest_vertices()) {
        assert!((p - q).norm() <= 1e-7 * (1.0 + p.norm()), "{p:?} vs {q:?}");
    }
    for j in 0..a.n_joints() {
        assert!((a.rest_offsets()[j] - b.rest_offsets()[j]).norm() < 1e-6);
        assert!((a.rest_rotations()[j] - b.rest_rotations()[j]).norm() < 1e-6);
    }
    for (s, t) in a.skin().iter().zip(b.skin()) {
        assert_eq!(s.count, t.count);
        for ((j, w), (k, v)) in s.iter().zip(t.iter()) {
            assert_eq!(j, k);
            assert!((w - v).abs() < 1e-7);
        }
    }
}

#[test]
fn write_then_read_gives_the_same_model_for_simple_skin_with_metadata() {
    require_simple_skin!();
    let doc = with_embedded_metadata(json!({
        "keypoints": [{"name": "tip", "vertices": [8, 9]}, {"name": "base", "joint": "node_1"}],
        "dof_masks": {"node_2": [false, true, false]},
        "rotvec_bounds": {"node_2": {"min": [0, -2.4, 0], "max": [0, 0.1, 0]}},
        "bone_scale_bounds": {"node_2": [0.8, 1.25]},
        "bone_scale_groups": {"z_group": ["node_2"], "a_group": ["node_1"]}
    }));
    let model = load(&doc).expect("loads");
    let dir = temp_dir("roundtrip");
    let path = dir.join("simple.glb");
    write_glb(&model, &path).expect("writes");
    let back = read_model(&path).expect("reads back");
    assert_same_model(&model, &back);
}

#[test]
fn write_then_read_gives_the_same_model_for_a_rotated_random_rig() {
    // Rest rotations, offsets and weights that are not representable in float32.
    let base = load(&chain_fixture(&[[[0, 1, 2, 3]; 3]], &[[[0.1, 0.2, 0.3, 0.4]; 3]], 5126)).expect("loads");
    let mut parts = base.parts().clone();
    for j in 0..parts.joint_names.len() {
        parts.rest_rotvecs[j] = Vector3::new(0.1 * j as f64 + 0.01, -0.3, 0.7 / (j as f64 + 1.0));
        parts.rest_offsets[j] = Vector3::new(0.0123 * j as f64, 0.1 / 3.0, -0.02);
    }
    parts.rest_vertices[1] = Vector3::new(0.1, 0.2, 1.0 / 3.0);
    let model = BodyModel::new(parts).expect("valid");
    let bytes = to_glb_bytes(&model).expect("writes");
    let back = read_model_bytes(&bytes, "mem.glb", None).expect("reads back");
    assert_same_model(&model, &back);
}

#[test]
fn written_glb_is_valid_gltf_with_padded_chunks_and_position_bounds() {
    let simple_skin = require_simple_skin!();
    let model = read_model(&simple_skin).expect("loads");
    let bytes = to_glb_bytes(&model).expect("writes");
    assert_eq!(&bytes[0..4], b"glTF");
    assert_eq!(u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]), 2);
    assert_eq!(u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, bytes.len());
    let json_len = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]) as usize;
    assert_eq!(json_len % 4, 0);
    assert_eq!(&bytes[16..20], b"JSON");
    assert_eq!(bytes.len() % 4, 0);
    let gltf = gltf::Gltf::from_slice(&bytes).expect("the gltf crate validates it");
    let doc: Value = serde_json::from_slice(&bytes[20..20 + json_len]).expect("JSON chunk");
    assert_eq!(doc["accessors"][0]["min"], json!([0.0, 0.0, 0.0]));
    assert_eq!(doc["accessors"][0]["max"], json!([1.0, 2.0, 0.0]));
    assert_eq!(doc["skins"][0]["extras"]["armo"]["format"], json!("armo-model"));
    let mesh = gltf.meshes().next().expect("mesh");
    let prim = mesh.primitives().next().expect("primitive");
    let joints = prim.get(&gltf::Semantic::Joints(0)).expect("JOINTS_0");
    assert_eq!(joints.data_type(), gltf::accessor::DataType::U16);
    assert_eq!(prim.indices().expect("indices").data_type(), gltf::accessor::DataType::U32);
    // Node TRS = (J*_j, quat(θ*_j)); joint 0 at (0.5, 1, 0).
    assert_eq!(doc["nodes"][0]["translation"], json!([0.5, 1.0, 0.0]));
    assert_eq!(doc["nodes"][0]["children"], json!([1]));
}

#[test]
fn written_node_transforms_times_ibms_are_identity_so_viewers_show_the_rest_mesh() {
    let model = BodyModel::default_mouse().expect("default mouse loads");
    let bytes = to_glb_bytes(&model).expect("writes");
    let gltf = gltf::Gltf::from_slice(&bytes).expect("valid");
    let blob = gltf.blob.clone().expect("BIN chunk");
    let skin = gltf.skins().next().expect("skin");
    let ibms: Vec<[[f32; 4]; 4]> = skin
        .reader(|_| Some(&blob[..]))
        .read_inverse_bind_matrices()
        .expect("IBMs")
        .collect();
    // Global transform of each joint node from the hierarchy (parents come first).
    let n = model.n_joints();
    let mut global = vec![nalgebra::Matrix4::<f64>::identity(); n];
    for node in gltf.nodes().take(n) {
        let local = nalgebra::Matrix4::from(node.transform().matrix()).cast::<f64>();
        let j = node.index();
        global[j] = match model.parents()[j] {
            None => local,
            Some(p) => global[p] * local,
        };
    }
    for j in 0..n {
        let ibm = nalgebra::Matrix4::from(ibms[j]).cast::<f64>();
        let product = global[j] * ibm;
        assert!((product - nalgebra::Matrix4::identity()).abs().max() < 1e-5, "joint {j}: {product}");
    }
}

// ---------------------------------------------------------------------------------------
// Keypoint files and posing

#[test]
fn keypoint_file_maps_names_to_vertices_and_joints() {
    let simple_skin = require_simple_skin!();
    let model = read_model(&simple_skin).expect("loads");
    let dir = temp_dir("keypoints");
    let path = dir.join("dlc.json");
    std::fs::write(&path, r#"{"keypoints": [{"name": "top", "vertices": [8, 9]}, {"name": "hinge", "joint": "node_2"}]}"#)
        .expect("write");
    let kps = read_keypoints_file(&model, &path).expect("parses");
    assert_eq!(kps.len(), 2);
    assert_eq!(kps[0].source, KeypointSource::Vertices(vec![8, 9]));
    assert_eq!(kps[1].source, KeypointSource::Joint(1));
    let with = model.with_keypoints(kps).expect("valid");
    assert_eq!(with.n_keypoints(), 2);

    std::fs::write(&path, r#"{"keypoints": [{"name": "hinge", "joint": "elbow"}]}"#).expect("write");
    match read_keypoints_file(&model, &path) {
        Err(ArmoError::ModelFile { path: p, message }) => {
            assert!(p.ends_with("dlc.json"));
            assert_contains(&message, &["\"hinge\"", "unknown joint \"elbow\""]);
        }
        other => panic!("expected ModelFile, got {other:?}"),
    }
    std::fs::write(&path, r#"{"points": []}"#).expect("write");
    assert!(matches!(read_keypoints_file(&model, &path), Err(ArmoError::ModelFile { .. })));
    assert!(matches!(read_keypoints_file(&model, &dir.join("absent.json")), Err(ArmoError::Io { .. })));
}

#[test]
fn keypoints_from_json_value_checks_like_the_file() {
    let simple_skin = require_simple_skin!();
    let model = read_model(&simple_skin).expect("loads");
    let kps = keypoints_from_json(&model, &json!({"keypoints": [{"name": "a", "vertices": [0]}]})).expect("ok");
    assert_eq!(kps[0].source, KeypointSource::Vertices(vec![0]));
    match keypoints_from_json(&model, &json!({"keypoints": [{"name": "a", "vertices": [10]}]})) {
        Err(ArmoError::Value(m)) => assert_contains(&m, &["vertex index 10", "10 vertices"]),
        other => panic!("expected Value, got {other:?}"),
    }
    match keypoints_from_json(&model, &json!({"keypoints": [{"name": "a", "vertices": [0]}, {"name": "a", "joint": "node_1"}]})) {
        Err(ArmoError::Value(m)) => assert_contains(&m, &["\"a\" is defined twice"]),
        other => panic!("expected Value, got {other:?}"),
    }
}

#[test]
fn rotvecs_from_local_rotations_are_zero_at_rest_and_recover_a_pose() {
    let base = load(&chain_fixture(&[[[0, 1, 0, 0]; 3]], &[[[0.5, 0.5, 0.0, 0.0]; 3]], 5126)).expect("loads");
    let mut parts = base.parts().clone();
    for j in 0..parts.joint_names.len() {
        parts.rest_rotvecs[j] = Vector3::new(0.2, -0.1 * j as f64, 0.3);
    }
    let model = BodyModel::new(parts).expect("valid");
    let quat = |r: &nalgebra::Matrix3<f64>| UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    let rest: Vec<UnitQuaternion<f64>> = model.rest_rotations().iter().map(quat).collect();
    let zero = rotvecs_from_local_rotations(&model, &rest).expect("ok");
    assert!(zero.iter().all(|t| t.norm() < 1e-12));
    let theta: Vec<Vector3<f64>> = (0..model.n_joints()).map(|j| Vector3::new(0.3, 0.05 * j as f64, -0.4)).collect();
    let posed: Vec<UnitQuaternion<f64>> =
        theta.iter().zip(model.rest_rotations()).map(|(t, r)| quat(&(exp_so3(t) * r))).collect();
    let back = rotvecs_from_local_rotations(&model, &posed).expect("ok");
    for (a, b) in theta.iter().zip(&back) {
        assert!((a - b).norm() < 1e-12, "{a:?} vs {b:?}");
    }
    assert!(matches!(rotvecs_from_local_rotations(&model, &rest[..2]), Err(ArmoError::Shape(_))));
    assert!(matches!(joint_order_from_gltf(&model, &["j0", "nope"]), Err(ArmoError::InvalidModel(m)) if m.contains("\"nope\"")));
}

#[test]
fn default_mouse_survives_a_write_read_round_trip() {
    let model = BodyModel::default_mouse().expect("default mouse loads");
    let back = read_model_bytes(&to_glb_bytes(&model).expect("writes"), "mem.glb", None).expect("reads back");
    assert_same_model(&model, &back);
}

#[test]
fn keypoint_offsets_survive_a_write_read_round_trip_and_bad_ones_are_refused() {
    let model = BodyModel::default_mouse().expect("default mouse loads");
    let offsets: Vec<Vector3<f64>> = (0..model.n_keypoints())
        .map(|k| Vector3::new(0.001 * k as f64, -0.0003, 1.0 / 3.0 * 1e-2))
        .collect();
    let placed = model
        .with_keypoint_offsets(&offsets)
        .expect("valid offsets");
    let back = read_model_bytes(&to_glb_bytes(&placed).expect("writes"), "mem.glb", None)
        .expect("reads back");
    assert_same_model(&placed, &back);
    for (kp, d) in back.keypoints().iter().zip(&offsets) {
        assert_eq!(
            kp.offset_m, *d,
            "{}: offsets are read back to the bit",
            kp.name
        );
    }
    // Weights travel as float32, so blends agree to rounding; the carriers exactly.
    let carriers = |m: &BodyModel| {
        m.keypoint_blends()
            .iter()
            .map(|b| b.carrier)
            .collect::<Vec<_>>()
    };
    assert_eq!(carriers(&back), carriers(&placed));
    // Offsets far from the body, or not numbers, are refused naming the keypoint.
    let mut far = offsets.clone();
    far[2] = Vector3::new(2.0, 0.0, 0.0);
    match model.with_keypoint_offsets(&far) {
        Err(ArmoError::InvalidModel(m)) => assert_contains(
            &m,
            &[&format!("{:?}", model.keypoints()[2].name), "at most 1 m"],
        ),
        other => panic!("expected InvalidModel, got {other:?}"),
    }
    let json = serde_json::json!({"keypoints": [{"name": "x", "joint": model.joint_names()[1], "offset_m": [0.0, 5.0, 0.0]}]});
    match armo_core::gltf_io::keypoints_from_json(&model, &json) {
        Err(ArmoError::Value(m)) => assert_contains(&m, &["\"x\"", "offset_m"]),
        other => panic!("expected Value, got {other:?}"),
    }
}
