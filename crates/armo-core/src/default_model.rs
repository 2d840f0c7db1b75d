//! The default laboratory mouse (`assets/mouse.glb`, built by `assets/build_mouse_model.py`),
//! compiled into the library: 30 joints (spine and head, four joints per limb, a segmented
//! tail), about 1,800 vertices, and the 14 standard keypoints.
//!
//! Two rigs of that mouse are built in ([`BUILTIN_RIGS`]): `head_fixed` (the default, for mice on
//! a treadmill) and `freely_moving` (`assets/mouse_freely_moving.glb`: the same mesh with wider
//! spine, neck, head and scapula rotation bounds, for mice that rear and groom).

use crate::body_model::BodyModel;
use crate::error::Result;
use crate::gltf_io::read_model_bytes;

/// The bytes of `assets/mouse.glb`.
pub const DEFAULT_MOUSE_GLB: &[u8] = include_bytes!("../../../assets/mouse.glb");
/// The bytes of `assets/mouse_freely_moving.glb`.
pub const FREELY_MOVING_MOUSE_GLB: &[u8] = include_bytes!("../../../assets/mouse_freely_moving.glb");
/// The built-in rigs: name, asset file, bytes.
pub const BUILTIN_RIGS: [(&str, &str, &[u8]); 2] = [
    ("head_fixed", "assets/mouse.glb", DEFAULT_MOUSE_GLB),
    ("freely_moving", "assets/mouse_freely_moving.glb", FREELY_MOVING_MOUSE_GLB),
];

impl BodyModel {
    /// The default mouse model (see the [module docs](crate::default_model)).
    ///
    /// # Errors
    /// Only if the embedded asset is broken, which the crate's tests exclude.
    ///
    /// # Example
    /// ```
    /// let mouse = armo_core::BodyModel::default_mouse()?;
    /// assert_eq!(mouse.n_joints(), 30);
    /// # Ok::<(), armo_core::ArmoError>(())
    /// ```
    pub fn default_mouse() -> Result<BodyModel> {
        read_model_bytes(DEFAULT_MOUSE_GLB, "assets/mouse.glb (built in)", None)
    }

    /// A built-in rig of the default mouse by name (see [`BUILTIN_RIGS`]).
    ///
    /// # Errors
    /// [`ArmoError::Value`](crate::ArmoError::Value) for an unknown name, listing the known ones.
    pub fn builtin_rig(name: &str) -> Result<BodyModel> {
        match BUILTIN_RIGS.iter().find(|(n, _, _)| *n == name) {
            Some((_, file, bytes)) => read_model_bytes(bytes, &format!("{file} (built in)"), None),
            None => {
                let known: Vec<&str> = BUILTIN_RIGS.iter().map(|(n, _, _)| *n).collect();
                Err(crate::ArmoError::Value(format!("no built-in rig {name:?}; the built-in rigs are {known:?}")))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::body_model::BodyModel;

    #[test]
    fn default_mouse_loads_with_30_joints_and_14_keypoints() {
        let model = match BodyModel::default_mouse() {
            Ok(m) => m,
            Err(e) => panic!("default mouse does not load: {e}"),
        };
        assert_eq!(model.n_joints(), 30);
        assert_eq!(model.n_keypoints(), 14);
        assert_eq!(model.joint_names()[0], "pelvis");
        assert!(model.n_vertices() > 1000 && model.n_faces() > 2000);
        let names: Vec<&str> = model.keypoints().iter().map(|k| k.name.as_str()).collect();
        for expected in ["nose", "left_eye", "right_hindpaw", "tail_base", "tail_tip"] {
            assert!(names.contains(&expected), "missing keypoint {expected}: {names:?}");
        }
    }

    #[test]
    fn freely_moving_rig_is_the_same_mouse_with_wider_trunk_bounds() {
        let (fixed, free) = match (BodyModel::builtin_rig("head_fixed"), BodyModel::builtin_rig("freely_moving")) {
            (Ok(a), Ok(b)) => (a, b),
            _ => panic!("a built-in rig does not load"),
        };
        assert_eq!(fixed.n_vertices(), free.n_vertices());
        assert_eq!(fixed.joint_names(), free.joint_names());
        let j = match fixed.joint_names().iter().position(|n| n == "spine_thoracic") {
            Some(j) => j,
            None => panic!("no thoracic spine joint"),
        };
        assert!(free.parts().rotvec_bounds[j].1[0] > fixed.parts().rotvec_bounds[j].1[0]);
        assert!(BodyModel::builtin_rig("rearing").is_err());
    }
}
