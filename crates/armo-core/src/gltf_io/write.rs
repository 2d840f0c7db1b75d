//! Writing a model as a GLB 2.0 file: one mesh (POSITION float VEC3 with min/max, JOINTS_0
//! unsigned short, WEIGHTS_0 float, unsigned int indices), one skin with its inverse bind
//! matrices `(G*_j)^{-1}` and armo's metadata in `skins[0].extras.armo`, and a joint node
//! hierarchy whose TRS is `(J*_j, quat(θ*_j), 1)`, so that the file's default pose is the
//! rest pose. Node `j` is joint `j`; the mesh node comes last.

use super::metadata::{metadata_of, ArmoMetadata};
use crate::body_model::BodyModel;
use crate::error::{ArmoError, Result};
use nalgebra::{Rotation3, UnitQuaternion};
use serde::Serialize;
use serde_json::{json, Value};
use std::path::Path;

const GLB_MAGIC: &[u8; 4] = b"glTF";
const GLB_VERSION: u32 = 2;
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;

#[derive(Serialize)]
struct SkinExtrasOut<'a> {
    armo: &'a ArmoMetadata,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct SkinOut<'a> {
    name: &'static str,
    joints: Vec<usize>,
    inverse_bind_matrices: usize,
    skeleton: usize,
    extras: SkinExtrasOut<'a>,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct DocumentOut<'a> {
    asset: Value,
    scene: usize,
    scenes: Value,
    nodes: Vec<Value>,
    meshes: Value,
    skins: [SkinOut<'a>; 1],
    accessors: Vec<Value>,
    buffer_views: Vec<Value>,
    buffers: Value,
}

/// Appends a buffer view holding `bytes` (4-byte aligned) and returns its index.
fn push_view(bin: &mut Vec<u8>, views: &mut Vec<Value>, bytes: &[u8], target: Option<u32>) -> usize {
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let mut view = json!({"buffer": 0, "byteOffset": bin.len(), "byteLength": bytes.len()});
    if let Some(t) = target {
        view["target"] = json!(t);
    }
    bin.extend_from_slice(bytes);
    views.push(view);
    views.len() - 1
}

/// The GLB bytes of `model`; see the module docs for the layout.
///
/// # Errors
/// [`ArmoError::Value`] if the model has more than 65,535 joints or 2³² vertices (not
/// representable in the file), or if JSON serialisation fails.
pub fn to_glb_bytes(model: &BodyModel) -> Result<Vec<u8>> {
    let n_joints = model.n_joints();
    let n_vertices = model.n_vertices();
    if n_joints > usize::from(u16::MAX) {
        return Err(ArmoError::Value(format!(
            "the model has {n_joints} joints; a GLB written by armo holds at most 65535 (JOINTS_0 is UNSIGNED_SHORT)"
        )));
    }
    if u32::try_from(n_vertices).is_err() {
        return Err(ArmoError::Value(format!("the model has {n_vertices} vertices; glTF indices hold at most 2^32")));
    }
    let mut bin = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();

    // POSITION, with exact float32 min/max.
    let positions: Vec<[f32; 3]> = model.rest_vertices().iter().map(|v| [v.x as f32, v.y as f32, v.z as f32]).collect();
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    let mut bytes = Vec::with_capacity(n_vertices * 12);
    for p in &positions {
        for c in 0..3 {
            lo[c] = lo[c].min(p[c]);
            hi[c] = hi[c].max(p[c]);
            bytes.extend_from_slice(&p[c].to_le_bytes());
        }
    }
    let view = push_view(&mut bin, &mut views, &bytes, Some(ARRAY_BUFFER));
    let f64s = |a: [f32; 3]| a.map(f64::from).to_vec();
    accessors.push(json!({"bufferView": view, "componentType": FLOAT, "count": n_vertices, "type": "VEC3",
                          "min": f64s(lo), "max": f64s(hi)}));
    let position_accessor = accessors.len() - 1;

    // JOINTS_0 and WEIGHTS_0 (unused slots: joint 0 with weight 0).
    let mut joint_bytes = Vec::with_capacity(n_vertices * 8);
    let mut weight_bytes = Vec::with_capacity(n_vertices * 16);
    for inf in model.skin() {
        for s in 0..4 {
            let used = s < inf.count as usize;
            let j = if used { inf.joints[s] as u16 } else { 0 };
            let w = if used { inf.weights[s] as f32 } else { 0.0 };
            joint_bytes.extend_from_slice(&j.to_le_bytes());
            weight_bytes.extend_from_slice(&w.to_le_bytes());
        }
    }
    let view = push_view(&mut bin, &mut views, &joint_bytes, Some(ARRAY_BUFFER));
    accessors.push(json!({"bufferView": view, "componentType": UNSIGNED_SHORT, "count": n_vertices, "type": "VEC4"}));
    let joints_accessor = accessors.len() - 1;
    let view = push_view(&mut bin, &mut views, &weight_bytes, Some(ARRAY_BUFFER));
    accessors.push(json!({"bufferView": view, "componentType": FLOAT, "count": n_vertices, "type": "VEC4"}));
    let weights_accessor = accessors.len() - 1;

    // Indices.
    let mut index_bytes = Vec::with_capacity(model.n_faces() * 12);
    for face in model.faces() {
        for &v in face {
            index_bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    let view = push_view(&mut bin, &mut views, &index_bytes, Some(ELEMENT_ARRAY_BUFFER));
    accessors.push(json!({"bufferView": view, "componentType": UNSIGNED_INT, "count": model.n_faces() * 3, "type": "SCALAR"}));
    let indices_accessor = accessors.len() - 1;

    // Inverse bind matrices (G*_j)^{-1} = [Rᵀ | −Rᵀ t], column-major.
    let mut ibm_bytes = Vec::with_capacity(n_joints * 64);
    for (r, t) in model.rest_world_rotations().iter().zip(model.rest_joint_positions()) {
        let rt = r.transpose();
        let tt = -(rt * t);
        let mut m = nalgebra::Matrix4::<f64>::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&rt);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&tt);
        for x in m.as_slice() {
            ibm_bytes.extend_from_slice(&(*x as f32).to_le_bytes());
        }
    }
    let view = push_view(&mut bin, &mut views, &ibm_bytes, None);
    accessors.push(json!({"bufferView": view, "componentType": FLOAT, "count": n_joints, "type": "MAT4"}));
    let ibm_accessor = accessors.len() - 1;

    // Joint nodes (node j = joint j), then the mesh node.
    let mut nodes = Vec::with_capacity(n_joints + 1);
    for j in 0..n_joints {
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(model.rest_rotations()[j]));
        let o = model.rest_offsets()[j];
        let mut node = json!({
            "name": model.joint_names()[j],
            // `+ 0.0` turns -0.0 into 0.0.
            "translation": [o.x as f32 + 0.0, o.y as f32 + 0.0, o.z as f32 + 0.0],
            "rotation": [q.i as f32, q.j as f32, q.k as f32, q.w as f32],
        });
        if !model.children()[j].is_empty() {
            node["children"] = json!(model.children()[j]);
        }
        nodes.push(node);
    }
    nodes.push(json!({"name": "armo_mesh", "mesh": 0, "skin": 0}));

    let metadata = metadata_of(model);
    let document = DocumentOut {
        asset: json!({"version": "2.0", "generator": concat!("armo-core ", env!("CARGO_PKG_VERSION"))}),
        scene: 0,
        scenes: json!([{"nodes": [0, n_joints]}]),
        nodes,
        meshes: json!([{"name": "armo_mesh", "primitives": [{
            "attributes": {"POSITION": position_accessor, "JOINTS_0": joints_accessor, "WEIGHTS_0": weights_accessor},
            "indices": indices_accessor, "mode": 4}]}]),
        skins: [SkinOut {
            name: "armo_skin",
            joints: (0..n_joints).collect(),
            inverse_bind_matrices: ibm_accessor,
            skeleton: 0,
            extras: SkinExtrasOut { armo: &metadata },
        }],
        accessors,
        buffer_views: views,
        buffers: json!([{"byteLength": bin.len()}]),
    };
    let mut json_bytes = serde_json::to_vec(&document)
        .map_err(|e| ArmoError::Value(format!("cannot serialise the model as glTF JSON: {e}")))?;
    while json_bytes.len() % 4 != 0 {
        json_bytes.push(b' ');
    }
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let total = 12 + 8 + json_bytes.len() + 8 + bin.len();
    let total = u32::try_from(total)
        .map_err(|_| ArmoError::Value(format!("the GLB would be {total} bytes; GLB files hold at most 4 GiB")))?;
    let mut out = Vec::with_capacity(total as usize);
    out.extend_from_slice(GLB_MAGIC);
    out.extend_from_slice(&GLB_VERSION.to_le_bytes());
    out.extend_from_slice(&total.to_le_bytes());
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    out.extend_from_slice(&json_bytes);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
    out.extend_from_slice(&bin);
    Ok(out)
}

/// Writes `model` as a GLB 2.0 file that standard glTF tools (Blender, three.js, the Khronos
/// validator) read and that [`read_model`](super::read_model) reads back as the same model
/// (positions and rest transforms to float32 precision, everything else exactly).
///
/// # Errors
/// As [`to_glb_bytes`], and [`ArmoError::Io`] if the file cannot be written.
pub fn write_glb(model: &BodyModel, path: &Path) -> Result<()> {
    let bytes = to_glb_bytes(model)?;
    std::fs::write(path, bytes).map_err(|source| ArmoError::Io { path: path.display().to_string(), source })
}
