//! The rest mesh and skinning weights: all triangle primitives of the first mesh node using
//! the skin, merged; weights read as float or normalized unsigned byte/short, checked, with
//! joints remapped to armo's order.

use super::accessor::{component_name, read_accessor, type_name};
use super::FileContext;
use crate::body_model::{VertexInfluences, MAX_INFLUENCES};
use crate::error::Result;
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::{Mode, Semantic};
use nalgebra::Vector3;

/// Largest deviation from 1 of a vertex's weight sum that is renormalised; beyond it the file
/// is rejected.
pub(crate) const WEIGHT_SUM_READ_TOLERANCE: f64 = 0.01;
/// Most vertices (and most triangles) of a model armo reads: a mouse mesh has thousands; the
/// bound turns a file whose primitives multiply one accessor into a clear error, not an
/// allocation that aborts the process.
pub(crate) const MAX_MESH_ELEMENTS: usize = 5_000_000;

/// Checks, before anything is read, that the merged mesh stays within [`MAX_MESH_ELEMENTS`].
fn check_mesh_size(mesh: &gltf::Mesh, ctx: &FileContext) -> Result<()> {
    let (mut vertices, mut triangles) = (0usize, 0usize);
    for primitive in mesh.primitives() {
        let count = primitive.get(&Semantic::Positions).map_or(0, |a| a.count());
        vertices = vertices.saturating_add(count);
        triangles = triangles.saturating_add(primitive.indices().map_or(count, |a| a.count()) / 3);
    }
    if vertices > MAX_MESH_ELEMENTS || triangles > MAX_MESH_ELEMENTS {
        return Err(ctx.error(format!(
            "mesh {} merges {} primitives into {vertices} vertices and {triangles} triangles; armo \
             reads at most {MAX_MESH_ELEMENTS} of each (a mouse mesh has thousands)",
            mesh.index(),
            mesh.primitives().len()
        )));
    }
    Ok(())
}

/// The merged mesh of a skin.
pub(crate) struct SkinnedMesh {
    pub(crate) rest_vertices: Vec<Vector3<f64>>,
    pub(crate) faces: Vec<[u32; 3]>,
    pub(crate) skin: Vec<VertexInfluences>,
}

fn mode_name(mode: Mode) -> &'static str {
    match mode {
        Mode::Points => "POINTS (0)",
        Mode::Lines => "LINES (1)",
        Mode::LineLoop => "LINE_LOOP (2)",
        Mode::LineStrip => "LINE_STRIP (3)",
        Mode::Triangles => "TRIANGLES (4)",
        Mode::TriangleStrip => "TRIANGLE_STRIP (5)",
        Mode::TriangleFan => "TRIANGLE_FAN (6)",
    }
}

/// The first node (by index) that has both a mesh and `skin`.
pub(crate) fn find_mesh<'a>(
    document: &'a gltf::Document,
    skin: &gltf::Skin,
    ctx: &FileContext,
) -> Result<gltf::Mesh<'a>> {
    document
        .nodes()
        .find(|n| n.mesh().is_some() && n.skin().map(|s| s.index()) == Some(skin.index()))
        .and_then(|n| n.mesh())
        .ok_or_else(|| {
            ctx.error(format!(
                "no node uses skin {} with a mesh; armo needs a node with both \"mesh\" and \
                 \"skin\": {}",
                skin.index(),
                skin.index()
            ))
        })
}

/// Reads and merges the primitives of `mesh`; `armo_from_skin` maps skin joint indices to
/// armo's.
pub(crate) fn read_mesh(
    mesh: &gltf::Mesh,
    armo_from_skin: &[usize],
    buffers: &[Vec<u8>],
    ctx: &FileContext,
) -> Result<SkinnedMesh> {
    check_mesh_size(mesh, ctx)?;
    let mut rest_vertices = Vec::new();
    let mut faces = Vec::new();
    let mut skin = Vec::new();
    let m = mesh.index();
    for primitive in mesh.primitives() {
        let p = primitive.index();
        let here = format!("primitive {p} of mesh {m}");
        if primitive.mode() != Mode::Triangles {
            return Err(ctx.error(format!(
                "{here} has mode {}; armo needs triangle lists, mode TRIANGLES (4) \
                 (triangulate the mesh before exporting)",
                mode_name(primitive.mode())
            )));
        }
        let base = rest_vertices.len();
        // POSITION
        let positions = primitive.get(&Semantic::Positions).ok_or_else(|| {
            ctx.error(format!("{here} has no POSITION attribute; armo needs vertex positions"))
        })?;
        if positions.dimensions() != Dimensions::Vec3 || positions.data_type() != DataType::F32 {
            return Err(ctx.error(format!(
                "POSITION of {here} is {} of {}; glTF needs VEC3 of FLOAT",
                type_name(positions.dimensions()),
                component_name(positions.data_type())
            )));
        }
        let positions = read_accessor(&positions, buffers, &format!("POSITION of {here}"), ctx)?;
        let n = positions.count();
        for v in 0..n {
            let e = positions.element(v);
            let x = Vector3::new(e[0], e[1], e[2]);
            if !x.iter().all(|c| c.is_finite()) {
                return Err(ctx.error(format!(
                    "vertex {v} of {here} (vertex {} of the merged mesh) has position {:?}; \
                     positions must be finite",
                    base + v,
                    [x.x, x.y, x.z]
                )));
            }
            rest_vertices.push(x);
        }
        // JOINTS_0 / WEIGHTS_0 (and any further sets)
        let mut influences: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
        let mut set = 0;
        loop {
            let joints = primitive.get(&Semantic::Joints(set));
            let weights = primitive.get(&Semantic::Weights(set));
            let (joints, weights) = match (joints, weights) {
                (None, None) if set > 0 => break,
                (Some(j), Some(w)) => (j, w),
                (None, None) => {
                    return Err(ctx.error(format!(
                        "{here} has no JOINTS_0 attribute; armo needs JOINTS_0 and WEIGHTS_0 \
                         (a skinned mesh)"
                    )))
                }
                (None, Some(_)) => {
                    return Err(ctx.error(format!(
                        "{here} has WEIGHTS_{set} but no JOINTS_{set}; armo needs both"
                    )))
                }
                (Some(_), None) => {
                    return Err(ctx.error(format!(
                        "{here} has JOINTS_{set} but no WEIGHTS_{set}; armo needs both"
                    )))
                }
            };
            if joints.dimensions() != Dimensions::Vec4
                || !matches!(joints.data_type(), DataType::U8 | DataType::U16)
            {
                return Err(ctx.error(format!(
                    "JOINTS_{set} of {here} is {} of {}; glTF needs VEC4 of UNSIGNED_BYTE or \
                     UNSIGNED_SHORT",
                    type_name(joints.dimensions()),
                    component_name(joints.data_type())
                )));
            }
            let weight_type_ok = match weights.data_type() {
                DataType::F32 => true,
                DataType::U8 | DataType::U16 => weights.normalized(),
                _ => false,
            };
            if weights.dimensions() != Dimensions::Vec4 || !weight_type_ok {
                return Err(ctx.error(format!(
                    "WEIGHTS_{set} of {here} is {} of {}{}; glTF needs VEC4 of FLOAT, or of \
                     normalized UNSIGNED_BYTE or UNSIGNED_SHORT",
                    type_name(weights.dimensions()),
                    if weights.normalized() { "normalized " } else { "" },
                    component_name(weights.data_type())
                )));
            }
            let jv = read_accessor(&joints, buffers, &format!("JOINTS_{set} of {here}"), ctx)?;
            let wv = read_accessor(&weights, buffers, &format!("WEIGHTS_{set} of {here}"), ctx)?;
            for (what, count) in [("JOINTS", jv.count()), ("WEIGHTS", wv.count())] {
                if count != n {
                    return Err(ctx.error(format!(
                        "{what}_{set} of {here} has {count} elements but POSITION has {n}; \
                         every vertex attribute needs one element per vertex"
                    )));
                }
            }
            for (v, vertex_influences) in influences.iter_mut().enumerate() {
                for c in 0..4 {
                    let w = wv.element(v)[c];
                    let j = jv.element(v)[c] as usize;
                    if !w.is_finite() || w < 0.0 {
                        return Err(ctx.error(format!(
                            "vertex {v} of {here} (vertex {} of the merged mesh) has weight {w} \
                             in WEIGHTS_{set}; weights must be finite and >= 0",
                            base + v
                        )));
                    }
                    if w == 0.0 {
                        continue;
                    }
                    let a = *armo_from_skin.get(j).ok_or_else(|| {
                        ctx.error(format!(
                            "vertex {v} of {here} (vertex {} of the merged mesh) is weighted to \
                             skin joint {j}, but the skin has {} joints",
                            base + v,
                            armo_from_skin.len()
                        ))
                    })?;
                    match vertex_influences.iter_mut().find(|(ja, _)| *ja == a) {
                        Some(entry) => entry.1 += w,
                        None => vertex_influences.push((a, w)),
                    }
                }
            }
            set += 1;
        }
        for (v, inf) in influences.iter().enumerate() {
            let sum: f64 = inf.iter().map(|(_, w)| w).sum();
            if (sum - 1.0).abs() > WEIGHT_SUM_READ_TOLERANCE {
                return Err(ctx.error(format!(
                    "the skinning weights of vertex {v} of {here} (vertex {} of the merged mesh) \
                     sum to {sum}; they must sum to 1 (within {WEIGHT_SUM_READ_TOLERANCE}; \
                     normalize the weights before exporting)",
                    base + v
                )));
            }
            if inf.len() > MAX_INFLUENCES {
                return Err(ctx.error(format!(
                    "vertex {v} of {here} (vertex {} of the merged mesh) has {} non-zero joint \
                     influences; armo allows at most {MAX_INFLUENCES} (limit the influences per \
                     vertex to 4 before exporting)",
                    base + v,
                    inf.len()
                )));
            }
            let mut vi = VertexInfluences::default();
            for (s, &(j, w)) in inf.iter().enumerate() {
                vi.joints[s] = j as u32;
                vi.weights[s] = w / sum;
            }
            vi.count = inf.len() as u8;
            skin.push(vi);
        }
        // Indices
        let triangle_indices: Vec<usize> = match primitive.indices() {
            None => (0..n).collect(),
            Some(acc) => {
                if acc.dimensions() != Dimensions::Scalar
                    || !matches!(acc.data_type(), DataType::U8 | DataType::U16 | DataType::U32)
                {
                    return Err(ctx.error(format!(
                        "the indices of {here} are {} of {}; glTF needs SCALAR of UNSIGNED_BYTE, \
                         UNSIGNED_SHORT or UNSIGNED_INT",
                        type_name(acc.dimensions()),
                        component_name(acc.data_type())
                    )));
                }
                read_accessor(&acc, buffers, &format!("indices of {here}"), ctx)?
                    .values
                    .iter()
                    .map(|&i| i as usize)
                    .collect()
            }
        };
        if triangle_indices.len() % 3 != 0 {
            return Err(ctx.error(format!(
                "{here} has {} indices, not a multiple of 3; a triangle list needs 3 per triangle",
                triangle_indices.len()
            )));
        }
        if let Some(&bad) = triangle_indices.iter().find(|&&i| i >= n) {
            return Err(ctx.error(format!(
                "the indices of {here} use vertex {bad}, but the primitive has {n} vertices"
            )));
        }
        let to_u32 = |i: usize| -> Result<u32> {
            u32::try_from(base + i).map_err(|_| ctx.error("the merged mesh has more than 2^32 vertices"))
        };
        for t in triangle_indices.chunks_exact(3) {
            faces.push([to_u32(t[0])?, to_u32(t[1])?, to_u32(t[2])?]);
        }
    }
    if rest_vertices.is_empty() {
        return Err(ctx.error(format!("mesh {m} has no vertices; armo needs a triangle mesh")));
    }
    Ok(SkinnedMesh { rest_vertices, faces, skin })
}
