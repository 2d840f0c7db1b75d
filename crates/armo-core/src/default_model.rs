//! The default laboratory mouse (`assets/mouse.glb`, built by `assets/build_mouse_model.py`),
//! compiled into the library: 30 joints (spine and head, four joints per limb, a segmented
//! tail), about 1,800 vertices, and the 14 standard keypoints.

use crate::body_model::BodyModel;
use crate::error::Result;
use crate::gltf_io::read_model_bytes;

/// The bytes of `assets/mouse.glb`.
pub const DEFAULT_MOUSE_GLB: &[u8] = include_bytes!("../../../assets/mouse.glb");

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
}
