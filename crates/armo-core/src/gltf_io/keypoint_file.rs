//! Keypoint sets on their own: a JSON file `{"keypoints": [...]}` (same entries as the
//! model metadata's `keypoints`) that maps a lab's DeepLabCut, SLEAP or DANNCE points onto a
//! model's vertices or joints.

use super::metadata::{keypoints_from_specs, KeypointSpec};
use crate::body_model::{BodyModel, Keypoint};
use crate::error::{ArmoError, Result};
use serde::Deserialize;
use std::path::Path;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct KeypointFile {
    keypoints: Vec<KeypointSpec>,
}

fn parse(model: &BodyModel, file: KeypointFile, where_: &str) -> std::result::Result<Vec<Keypoint>, String> {
    keypoints_from_specs(&file.keypoints, model.joint_names(), model.n_vertices(), where_)
}

/// Reads a keypoint set for `model` from a JSON file
/// `{"keypoints": [{"name": "nose", "vertices": [12, 13]}, {"name": "neck", "joint": "neck"}]}`.
/// Use [`BodyModel::with_keypoints`] to put them on the model.
///
/// # Errors
/// [`ArmoError::Io`] if the file cannot be read; [`ArmoError::ModelFile`] (naming the file)
/// for invalid JSON, unknown joint names, vertex indices out of range, empty vertex sets,
/// duplicate names, or an entry with both or neither of `vertices` and `joint`.
pub fn read_keypoints_file(model: &BodyModel, path: &Path) -> Result<Vec<Keypoint>> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ArmoError::Io { path: name.clone(), source })?;
    let bad = |message: String| ArmoError::ModelFile { path: name.clone(), message };
    let file: KeypointFile = serde_json::from_str(&text)
        .map_err(|e| bad(format!("not a keypoint file ({e}); expected {{\"keypoints\": [{{\"name\": ..., \"vertices\": [...]}} or {{\"name\": ..., \"joint\": ...}}]}}")))?;
    parse(model, file, "keypoint file").map_err(bad)
}

/// The same as [`read_keypoints_file`] from an already parsed JSON value (for the Python
/// side, which passes dicts as JSON).
///
/// # Errors
/// [`ArmoError::Value`] with the same messages as [`read_keypoints_file`].
pub fn keypoints_from_json(model: &BodyModel, value: &serde_json::Value) -> Result<Vec<Keypoint>> {
    let file = KeypointFile::deserialize(value)
        .map_err(|e| ArmoError::Value(format!("not a keypoint set ({e}); expected {{\"keypoints\": [{{\"name\": ..., \"vertices\": [...]}} or {{\"name\": ..., \"joint\": ...}}]}}")))?;
    parse(model, file, "keypoint set").map_err(ArmoError::Value)
}
