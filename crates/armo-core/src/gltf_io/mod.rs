//! glTF 2.0 model files: reading skinned meshes into a [`BodyModel`](crate::BodyModel), writing one back as GLB,
//! and reading keypoint sets. The file format and armo's metadata are specified in
//! `docs/model-format.md`; this module implements that contract.
//!
//! Reading a model, in order:
//! 1. the buffers are resolved (GLB binary chunk, base64 `data:` URIs, or `.bin` files beside
//!    the model) and every accessor is read with bounds checks ([`accessor`](self) helpers);
//! 2. the skin's joints are ordered root first, parents before children (a stable topological
//!    order: a file already in that order keeps it), with exactly one root;
//! 3. the rest (bind) pose comes from the inverse bind matrices, `IBM_j = (G*_j)^{-1}`:
//!    `[exp(θ*_j) | J*_j] = (G*_parent)^{-1} G*_j` (for the root, `G*_root` itself). The node
//!    transforms of the file do not enter the rest model (glTF's bind pose is the IBMs), so
//!    non-joint ancestors of the root have no effect on it;
//! 4. all triangle primitives of the first mesh node using the skin are merged, weights
//!    checked (sum within 0.01 of 1) and renormalised in f64;
//! 5. armo's metadata (`skins[i].extras.armo`, then the sidecar `<model>.armo.json`, which wins
//!    key by key) supplies keypoints, DOF masks, bounds and bone-scale groups, with the
//!    documented defaults.
//!
//! Joint names are the joint nodes' names; a joint node without a name is called
//! `node_<index>` (its glTF node index), which [`joint_order_from_gltf`] relies on too.

mod accessor;
mod buffers;
mod keypoint_file;
mod mesh;
mod metadata;
mod posing;
mod read;
mod skeleton;
mod write;

pub use keypoint_file::{keypoints_from_json, read_keypoints_file};
pub use posing::{joint_order_from_gltf, rotvecs_from_local_rotations};
pub use read::{read_model, read_model_bytes, read_model_bytes_with, read_model_with, ReadOptions};
pub use write::{to_glb_bytes, write_glb};

use crate::error::ArmoError;

/// Suffix of the sidecar metadata file; see [`sidecar_paths`].
pub const SIDECAR_SUFFIX: &str = ".armo.json";

/// The sidecar metadata files armo looks for beside a model, in order (the first that exists
/// is used): `<stem>.armo.json` (`mouse.glb` → `mouse.armo.json`), then
/// `<file name>.armo.json` (`mouse.glb.armo.json`).
pub fn sidecar_paths(model_path: &std::path::Path) -> [std::path::PathBuf; 2] {
    let stem = model_path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let name = model_path.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    [
        model_path.with_file_name(format!("{stem}{SIDECAR_SUFFIX}")),
        model_path.with_file_name(format!("{name}{SIDECAR_SUFFIX}")),
    ]
}

/// Where errors of one file are reported: builds [`ArmoError::ModelFile`] for it.
#[derive(Clone, Debug)]
pub(crate) struct FileContext {
    pub(crate) path: String,
}

impl FileContext {
    pub(crate) fn error(&self, message: impl Into<String>) -> ArmoError {
        ArmoError::ModelFile { path: self.path.clone(), message: message.into() }
    }
}
