//! Reading a model file: [`read_model`] and friends tie buffers, skeleton, mesh and metadata
//! together into a validated [`BodyModel`].

use super::buffers::resolve_buffers;
use super::mesh::{find_mesh, read_mesh};
use super::metadata::{merge, metadata_parts, ArmoMetadata};
use super::skeleton::read_skeleton;
use super::{sidecar_paths, FileContext};
use crate::body_model::{BodyModel, BodyModelParts};
use crate::error::{ArmoError, Result};
use serde::Deserialize;
use std::path::Path;

/// Choices for reading a model file.
#[derive(Clone, Debug, Default)]
pub struct ReadOptions {
    /// Name of the skin to read; `None` reads the first skin of the file.
    pub skin_name: Option<String>,
    /// Sidecar metadata as JSON text, used instead of looking for `<model>.armo.json` beside
    /// the file; `None` looks for the sidecar (only when reading from a path or folder).
    pub sidecar_json: Option<String>,
}

/// Reads a body model from a `.glb` or `.gltf` file (see `docs/model-format.md`), with its
/// sidecar metadata `<stem>.armo.json` if one lies beside it.
///
/// # Errors
/// [`ArmoError::Io`] if the file cannot be read; [`ArmoError::ModelFile`] if it is not glTF
/// or lacks what armo needs (the message says what and what would be right);
/// [`ArmoError::InvalidModel`] if the assembled model breaks an invariant of [`BodyModel::new`].
///
/// # Example
/// ```no_run
/// let model = armo_core::gltf_io::read_model(std::path::Path::new("my_rig.glb"))?;
/// println!("{} joints, {} vertices", model.n_joints(), model.n_vertices());
/// # Ok::<(), armo_core::ArmoError>(())
/// ```
pub fn read_model(path: &Path) -> Result<BodyModel> {
    read_model_with(path, &ReadOptions::default())
}

/// [`read_model`] with [`ReadOptions`].
pub fn read_model_with(path: &Path, options: &ReadOptions) -> Result<BodyModel> {
    let bytes = std::fs::read(path).map_err(|source| ArmoError::Io { path: path.display().to_string(), source })?;
    let folder = path.parent().map(|p| if p.as_os_str().is_empty() { Path::new(".") } else { p });
    let mut options = options.clone();
    if options.sidecar_json.is_none() {
        for sidecar in sidecar_paths(path) {
            if sidecar.is_file() {
                let text = std::fs::read_to_string(&sidecar)
                    .map_err(|source| ArmoError::Io { path: sidecar.display().to_string(), source })?;
                options.sidecar_json = Some(text);
                return read_impl(&bytes, &path.display().to_string(), folder, &options, Some(&sidecar.display().to_string()));
            }
        }
    }
    read_impl(&bytes, &path.display().to_string(), folder, &options, None)
}

/// Reads a body model from the bytes of a `.glb` or `.gltf` file. `name_for_errors` names it
/// in error messages; `folder` resolves external buffers (`None`: only embedded buffers work).
/// No sidecar is looked for; pass one through [`read_model_bytes_with`].
///
/// # Errors
/// As [`read_model`], without [`ArmoError::Io`] for the model itself.
pub fn read_model_bytes(bytes: &[u8], name_for_errors: &str, folder: Option<&Path>) -> Result<BodyModel> {
    read_model_bytes_with(bytes, name_for_errors, folder, &ReadOptions::default())
}

/// [`read_model_bytes`] with [`ReadOptions`] (e.g. sidecar metadata as text).
pub fn read_model_bytes_with(
    bytes: &[u8],
    name_for_errors: &str,
    folder: Option<&Path>,
    options: &ReadOptions,
) -> Result<BodyModel> {
    read_impl(bytes, name_for_errors, folder, options, None)
}

/// The wrapper around armo's key in `extras` (other keys of `extras` are ignored).
#[derive(Deserialize)]
struct SkinExtras {
    #[serde(default)]
    armo: Option<ArmoMetadata>,
}

/// Checks, before the glTF library sees the file, that every mesh primitive's `POSITION` names an
/// existing accessor (gltf-json 1.4 indexes it unchecked while validating, and panics).
fn check_position_accessors(bytes: &[u8], ctx: &FileContext) -> Result<()> {
    let json: std::borrow::Cow<'_, [u8]> = if bytes.starts_with(b"glTF") {
        match gltf::Glb::from_slice(bytes) {
            Ok(glb) => glb.json,
            Err(_) => return Ok(()), // the library reports a broken container itself
        }
    } else {
        std::borrow::Cow::Borrowed(bytes)
    };
    let Ok(root) = serde_json::from_slice::<serde_json::Value>(&json) else {
        return Ok(()); // not JSON: the library says so
    };
    let n_accessors = root.get("accessors").and_then(|a| a.as_array()).map_or(0, |a| a.len());
    let meshes = root.get("meshes").and_then(|m| m.as_array()).map(|m| m.as_slice()).unwrap_or(&[]);
    for (m, mesh) in meshes.iter().enumerate() {
        let primitives = mesh.get("primitives").and_then(|p| p.as_array()).map(|p| p.as_slice()).unwrap_or(&[]);
        for (p, primitive) in primitives.iter().enumerate() {
            if let Some(index) = primitive.get("attributes").and_then(|a| a.get("POSITION")) {
                let ok = index.as_u64().is_some_and(|i| i < n_accessors as u64);
                if !ok {
                    return Err(ctx.error(format!(
                        "meshes[{m}].primitives[{p}].attributes.POSITION is {index}, but the file has \
                         {n_accessors} accessors"
                    )));
                }
            }
        }
    }
    Ok(())
}

fn read_impl(
    bytes: &[u8],
    name: &str,
    folder: Option<&Path>,
    options: &ReadOptions,
    sidecar_name: Option<&str>,
) -> Result<BodyModel> {
    let ctx = FileContext { path: name.to_owned() };
    check_position_accessors(bytes, &ctx)?;
    // The glTF library indexes unchecked in places (a POSITION accessor index, checked above); a
    // panic inside it is this file's error, not a crash.
    let parsed = std::panic::catch_unwind(|| gltf::Gltf::from_slice(bytes)).map_err(|panic| {
        let what = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown".into());
        ctx.error(format!("the glTF library could not read this file (it failed with: {what})"))
    })?;
    let gltf = parsed.map_err(|e| match e {
        gltf::Error::Validation(errors) => {
            let list: Vec<String> = errors.iter().map(|(path, err)| format!("{}: {err}", path)).collect();
            ctx.error(format!(
                "the glTF does not follow the glTF 2.0 specification: {} (fix these entries; \
                 every mesh primitive needs POSITION, and indices must point at existing objects)",
                list.join("; ")
            ))
        }
        other => ctx.error(format!("not a valid glTF 2.0 file ({other}); armo reads .glb or .gltf skinned meshes")),
    })?;
    let document = &gltf.document;
    let skin = match &options.skin_name {
        None => document.skins().next().ok_or_else(|| {
            ctx.error("the file has no skin; armo needs a skinned mesh (a mesh bound to an armature, with \"skins\")")
        })?,
        Some(wanted) => document.skins().find(|s| s.name() == Some(wanted.as_str())).ok_or_else(|| {
            let names: Vec<String> = document.skins().map(|s| format!("{:?}", s.name().unwrap_or(""))).collect();
            ctx.error(format!("the file has no skin named {wanted:?}; its skins are [{}]", names.join(", ")))
        })?,
    };
    let mesh = find_mesh(document, &skin, &ctx)?;
    let buffers = resolve_buffers(document, gltf.blob.as_deref(), folder, &ctx)?;
    let skeleton = read_skeleton(document, &skin, &buffers, &ctx)?;
    let skinned = read_mesh(&mesh, &skeleton.armo_from_skin, &buffers, &ctx)?;

    let embedded_label = format!("skins[{}].extras.armo", skin.index());
    let embedded = match skin.extras() {
        None => None,
        Some(raw) => {
            let extras: SkinExtras = serde_json::from_str(raw.get())
                .map_err(|e| ctx.error(format!("invalid armo metadata in {embedded_label}: {e}")))?;
            extras.armo.map(|m| (m, embedded_label.clone()))
        }
    };
    let sidecar_label = format!("sidecar {}", sidecar_name.unwrap_or("metadata"));
    let sidecar = match &options.sidecar_json {
        None => None,
        Some(text) => {
            let m: ArmoMetadata = serde_json::from_str(text)
                .map_err(|e| ctx.error(format!("invalid armo metadata in {sidecar_label}: {e}")))?;
            Some((m, sidecar_label))
        }
    };
    let sourced = merge(embedded, sidecar);
    let meta = metadata_parts(&sourced, &skeleton.names, &skeleton.parents, skinned.rest_vertices.len())
        .map_err(|m| ctx.error(m))?;

    let model = BodyModel::new(BodyModelParts {
        joint_names: skeleton.names,
        parents: skeleton.parents,
        rest_rotvecs: skeleton.rest_rotvecs,
        rest_offsets: skeleton.rest_offsets,
        rest_vertices: skinned.rest_vertices,
        faces: skinned.faces,
        skin: skinned.skin,
        keypoints: meta.keypoints,
        dof_masks: meta.dof_masks,
        rotvec_bounds: meta.rotvec_bounds,
        bone_scale_bounds: meta.bone_scale_bounds,
        bone_group_names: meta.bone_group_names,
        bone_groups: meta.bone_groups,
    });
    // Name the file in the model's own consistency errors (e.g. bounds with min > max).
    model.map_err(|e| match e {
        ArmoError::InvalidModel(m) | ArmoError::Shape(m) | ArmoError::Value(m) => ctx.error(m),
        other => other,
    })
}
