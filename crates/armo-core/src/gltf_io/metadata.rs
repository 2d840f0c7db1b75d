//! armo's metadata (`skins[i].extras.armo` or the sidecar `<model>.armo.json`): its JSON
//! form, merging embedded and sidecar metadata key by key, and turning it into the model's
//! keypoints, DOF masks, bounds and bone-scale groups with the documented defaults.

use crate::body_model::{BodyModel, Keypoint, KeypointSource, MAX_KEYPOINT_OFFSET_M};
use nalgebra::Vector3;
use serde::de::{MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::f64::consts::PI;
use std::fmt;

/// The value of `"format"`.
pub(crate) const FORMAT_NAME: &str = "armo-model";
/// The newest metadata version this code reads and the one it writes.
pub(crate) const FORMAT_VERSION: u32 = 1;
/// Default bounds of α_j.
pub(crate) const DEFAULT_BONE_SCALE_BOUNDS: (f64, f64) = (0.5, 2.0);

/// A JSON object read and written in document order (serde_json's own map sorts its keys,
/// which would reorder the bone-scale groups); duplicate keys are an error.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct OrderedMap<T>(pub(crate) Vec<(String, T)>);

impl<T: Serialize> Serialize for OrderedMap<T> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            map.serialize_entry(k, v)?;
        }
        map.end()
    }
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for OrderedMap<T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct OrderedVisitor<T>(std::marker::PhantomData<T>);
        impl<'de, T: Deserialize<'de>> Visitor<'de> for OrderedVisitor<T> {
            type Value = OrderedMap<T>;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an object keyed by name")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut access: A) -> Result<Self::Value, A::Error> {
                let mut entries: Vec<(String, T)> = Vec::new();
                while let Some((k, v)) = access.next_entry::<String, T>()? {
                    if entries.iter().any(|(e, _)| *e == k) {
                        return Err(serde::de::Error::custom(format!("duplicate key {k:?}")));
                    }
                    entries.push((k, v));
                }
                Ok(OrderedMap(entries))
            }
        }
        deserializer.deserialize_map(OrderedVisitor(std::marker::PhantomData))
    }
}

/// One keypoint as written in JSON: exactly one of `vertices` and `joint`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub(crate) struct KeypointSpec {
    pub(crate) name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) vertices: Option<Vec<usize>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) joint: Option<String>,
    /// Displacement from the source, metres, rest pose, model frame (see
    /// [`Keypoint::offset_m`](crate::body_model::Keypoint::offset_m)); absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) offset_m: Option<[f64; 3]>,
}

/// Rotation-vector bounds of one joint, radians; a missing side defaults to ±π.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub(crate) struct RotvecBoundsSpec {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) min: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) max: Option<[f64; 3]>,
}

/// The whole metadata object; every key optional.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub(crate) struct ArmoMetadata {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) format: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) version: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) units: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) keypoints: Option<Vec<KeypointSpec>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) dof_masks: Option<OrderedMap<[bool; 3]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) rotvec_bounds: Option<OrderedMap<RotvecBoundsSpec>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) bone_scale_bounds: Option<OrderedMap<[f64; 2]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) bone_scale_groups: Option<OrderedMap<Vec<String>>>,
}

/// Metadata with the place each key came from (for error messages).
#[derive(Clone, Debug, Default)]
pub(crate) struct SourcedMetadata {
    pub(crate) metadata: ArmoMetadata,
    /// `(key, where it came from)`, e.g. `("dof_masks", "skins[0].extras.armo")`.
    pub(crate) sources: Vec<(&'static str, String)>,
}

impl SourcedMetadata {
    fn source(&self, key: &str) -> &str {
        self.sources.iter().find(|(k, _)| *k == key).map(|(_, s)| s.as_str()).unwrap_or("metadata")
    }
}

/// Merges `embedded` and `sidecar` key by key, the sidecar winning.
pub(crate) fn merge(
    embedded: Option<(ArmoMetadata, String)>,
    sidecar: Option<(ArmoMetadata, String)>,
) -> SourcedMetadata {
    let (emb, emb_label) = embedded.unwrap_or_default();
    let (side, side_label) = sidecar.unwrap_or_default();
    let mut sources = Vec::new();
    macro_rules! pick {
        ($field:ident) => {{
            if side.$field.is_some() {
                sources.push((stringify!($field), side_label.clone()));
                side.$field.clone()
            } else if emb.$field.is_some() {
                sources.push((stringify!($field), emb_label.clone()));
                emb.$field.clone()
            } else {
                None
            }
        }};
    }
    let metadata = ArmoMetadata {
        format: pick!(format),
        version: pick!(version),
        units: pick!(units),
        keypoints: pick!(keypoints),
        dof_masks: pick!(dof_masks),
        rotvec_bounds: pick!(rotvec_bounds),
        bone_scale_bounds: pick!(bone_scale_bounds),
        bone_scale_groups: pick!(bone_scale_groups),
    };
    SourcedMetadata { metadata, sources }
}

/// The metadata parts of a model, one entry per joint where per-joint.
#[derive(Clone, Debug)]
pub(crate) struct MetadataParts {
    pub(crate) keypoints: Vec<Keypoint>,
    pub(crate) dof_masks: Vec<[bool; 3]>,
    pub(crate) rotvec_bounds: Vec<([f64; 3], [f64; 3])>,
    pub(crate) bone_scale_bounds: Vec<(f64, f64)>,
    pub(crate) bone_group_names: Vec<String>,
    pub(crate) bone_groups: Vec<Option<usize>>,
}

/// Index of each named joint; an error listing every unknown name.
fn joint_indices<'a>(
    names: impl Iterator<Item = &'a str>,
    joint_names: &[String],
    where_: &str,
) -> Result<Vec<usize>, String> {
    let mut out = Vec::new();
    let mut unknown = Vec::new();
    for name in names {
        match joint_names.iter().position(|j| j == name) {
            Some(j) => out.push(j),
            None => unknown.push(format!("{name:?}")),
        }
    }
    if unknown.is_empty() {
        Ok(out)
    } else {
        Err(format!(
            "{where_} names unknown joint{} {}; the model's joints are {}",
            if unknown.len() == 1 { "" } else { "s" },
            unknown.join(", "),
            joint_list(joint_names)
        ))
    }
}

/// The joint names for an error message (all of them; models have tens of joints).
fn joint_list(joint_names: &[String]) -> String {
    joint_names.iter().map(|n| format!("{n:?}")).collect::<Vec<_>>().join(", ")
}

/// Turns keypoint specs into keypoints: unknown joints, out-of-range vertices, empty vertex
/// sets, duplicate names and specs with both or neither of `vertices`/`joint` are errors.
pub(crate) fn keypoints_from_specs(
    specs: &[KeypointSpec],
    joint_names: &[String],
    n_vertices: usize,
    where_: &str,
) -> Result<Vec<Keypoint>, String> {
    let mut out: Vec<Keypoint> = Vec::with_capacity(specs.len());
    for (k, spec) in specs.iter().enumerate() {
        let name = &spec.name;
        if out.iter().any(|kp| kp.name == *name) {
            return Err(format!("{where_}: keypoint {name:?} is defined twice; names must be unique"));
        }
        let source = match (&spec.vertices, &spec.joint) {
            (Some(vs), None) => {
                if vs.is_empty() {
                    return Err(format!(
                        "{where_}: keypoint {name:?} has an empty \"vertices\" list; it needs at \
                         least one vertex index"
                    ));
                }
                let bad: Vec<String> = vs.iter().filter(|&&v| v >= n_vertices).map(|v| v.to_string()).collect();
                if !bad.is_empty() {
                    return Err(format!(
                        "{where_}: keypoint {name:?} uses vertex index{} {}, but the mesh has \
                         {n_vertices} vertices (valid: 0 to {})",
                        if bad.len() == 1 { "" } else { "es" },
                        bad.join(", "),
                        n_vertices.saturating_sub(1)
                    ));
                }
                KeypointSource::Vertices(vs.clone())
            }
            (None, Some(joint)) => {
                let j = joint_indices(std::iter::once(joint.as_str()), joint_names, &format!("{where_}: keypoint {name:?}"))?;
                KeypointSource::Joint(j[0])
            }
            (Some(_), Some(_)) => {
                return Err(format!(
                    "{where_}: keypoint {k} ({name:?}) has both \"vertices\" and \"joint\"; give exactly one"
                ))
            }
            (None, None) => {
                return Err(format!(
                    "{where_}: keypoint {k} ({name:?}) has neither \"vertices\" nor \"joint\"; give exactly one"
                ))
            }
        };
        let offset_m = spec.offset_m.map_or_else(Vector3::zeros, Vector3::from);
        if !(offset_m.iter().all(|x| x.is_finite()) && offset_m.norm() <= MAX_KEYPOINT_OFFSET_M) {
            return Err(format!(
                "{where_}: keypoint {name:?} has \"offset_m\" {:?}; an offset must be finite and at most {MAX_KEYPOINT_OFFSET_M} m",
                offset_m.as_slice()
            ));
        }
        out.push(Keypoint {
            name: name.clone(),
            source,
            offset_m,
        });
    }
    Ok(out)
}

/// Resolves the metadata against the model's joints and vertices, filling the defaults.
pub(crate) fn metadata_parts(
    sourced: &SourcedMetadata,
    joint_names: &[String],
    parents: &[Option<usize>],
    n_vertices: usize,
) -> Result<MetadataParts, String> {
    let meta = &sourced.metadata;
    let n_joints = joint_names.len();
    if let Some(format) = &meta.format {
        if format != FORMAT_NAME {
            return Err(format!(
                "{}: \"format\" is {format:?}; armo reads {FORMAT_NAME:?}",
                sourced.source("format")
            ));
        }
    }
    if let Some(version) = meta.version {
        if version == 0 || version > FORMAT_VERSION {
            return Err(format!(
                "{}: \"version\" is {version}; this armo reads versions 1 to {FORMAT_VERSION} \
                 (upgrade armo)",
                sourced.source("version")
            ));
        }
    }
    if let Some(units) = &meta.units {
        if !matches!(units.as_str(), "metres" | "meters" | "m") {
            return Err(format!(
                "{}: \"units\" is {units:?}; armo models are in metres (scale the model and set \
                 \"units\": \"metres\")",
                sourced.source("units")
            ));
        }
    }

    let keypoints = match &meta.keypoints {
        Some(specs) => keypoints_from_specs(specs, joint_names, n_vertices, sourced.source("keypoints"))?,
        None => joint_names
            .iter()
            .enumerate()
            .map(|(j, n)| Keypoint::new(n.clone(), KeypointSource::Joint(j)))
            .collect(),
    };

    let mut dof_masks = vec![[true; 3]; n_joints];
    if let Some(map) = &meta.dof_masks {
        let where_ = format!("{}: \"dof_masks\"", sourced.source("dof_masks"));
        let idx = joint_indices(map.0.iter().map(|(k, _)| k.as_str()), joint_names, &where_)?;
        for (&j, (_, mask)) in idx.iter().zip(&map.0) {
            dof_masks[j] = *mask;
        }
    }

    let mut rotvec_bounds = vec![([-PI; 3], [PI; 3]); n_joints];
    if let Some(map) = &meta.rotvec_bounds {
        let where_ = format!("{}: \"rotvec_bounds\"", sourced.source("rotvec_bounds"));
        let idx = joint_indices(map.0.iter().map(|(k, _)| k.as_str()), joint_names, &where_)?;
        for (&j, (_, b)) in idx.iter().zip(&map.0) {
            rotvec_bounds[j] = (b.min.unwrap_or([-PI; 3]), b.max.unwrap_or([PI; 3]));
        }
    }

    let mut bone_scale_bounds = vec![DEFAULT_BONE_SCALE_BOUNDS; n_joints];
    if let Some(map) = &meta.bone_scale_bounds {
        let where_ = format!("{}: \"bone_scale_bounds\"", sourced.source("bone_scale_bounds"));
        let idx = joint_indices(map.0.iter().map(|(k, _)| k.as_str()), joint_names, &where_)?;
        for (&j, (_, b)) in idx.iter().zip(&map.0) {
            bone_scale_bounds[j] = (b[0], b[1]);
        }
    }

    let (bone_group_names, bone_groups) = match &meta.bone_scale_groups {
        None => {
            let mut names = Vec::new();
            let mut groups = vec![None; n_joints];
            for j in 0..n_joints {
                if parents[j].is_some() {
                    groups[j] = Some(names.len());
                    names.push(joint_names[j].clone());
                }
            }
            (names, groups)
        }
        Some(map) => {
            let where_ = format!("{}: \"bone_scale_groups\"", sourced.source("bone_scale_groups"));
            let mut groups: Vec<Option<usize>> = vec![None; n_joints];
            let mut names = Vec::new();
            for (g, (group, members)) in map.0.iter().enumerate() {
                let idx = joint_indices(members.iter().map(String::as_str), joint_names, &format!("{where_} group {group:?}"))?;
                for j in idx {
                    if let Some(other) = groups[j] {
                        return Err(format!(
                            "{where_}: joint {:?} is in both group {:?} and group {group:?}; a \
                             joint can share its bone scale with one group only",
                            joint_names[j], map.0[other].0
                        ));
                    }
                    groups[j] = Some(g);
                }
                names.push(group.clone());
            }
            (names, groups)
        }
    };

    Ok(MetadataParts { keypoints, dof_masks, rotvec_bounds, bone_scale_bounds, bone_group_names, bone_groups })
}

/// The complete metadata of `model` (every key explicit, so reading it back is exact).
pub(crate) fn metadata_of(model: &BodyModel) -> ArmoMetadata {
    let parts = model.parts();
    let names = &parts.joint_names;
    let keypoints = parts
        .keypoints
        .iter()
        .map(|kp| {
            let offset_m = (kp.offset_m != Vector3::zeros())
                .then(|| [kp.offset_m.x, kp.offset_m.y, kp.offset_m.z]);
            let (vertices, joint) = match &kp.source {
                KeypointSource::Vertices(vs) => (Some(vs.clone()), None),
                KeypointSource::Joint(j) => (None, Some(names[*j].clone())),
            };
            KeypointSpec {
                name: kp.name.clone(),
                vertices,
                joint,
                offset_m,
            }
        })
        .collect();
    let dof_masks = OrderedMap(names.iter().cloned().zip(parts.dof_masks.iter().copied()).collect());
    let rotvec_bounds = OrderedMap(
        names
            .iter()
            .cloned()
            .zip(parts.rotvec_bounds.iter().map(|&(lo, hi)| RotvecBoundsSpec { min: Some(lo), max: Some(hi) }))
            .collect(),
    );
    let bone_scale_bounds = OrderedMap(names.iter().cloned().zip(parts.bone_scale_bounds.iter().map(|&(lo, hi)| [lo, hi])).collect());
    let bone_scale_groups = OrderedMap(
        parts
            .bone_group_names
            .iter()
            .enumerate()
            .map(|(g, group)| {
                let members = (0..names.len()).filter(|&j| parts.bone_groups[j] == Some(g)).map(|j| names[j].clone()).collect();
                (group.clone(), members)
            })
            .collect(),
    );
    ArmoMetadata {
        format: Some(FORMAT_NAME.to_owned()),
        version: Some(FORMAT_VERSION),
        units: Some("metres".to_owned()),
        keypoints: Some(keypoints),
        dof_masks: Some(dof_masks),
        rotvec_bounds: Some(rotvec_bounds),
        bone_scale_bounds: Some(bone_scale_bounds),
        bone_scale_groups: Some(bone_scale_groups),
    }
}
