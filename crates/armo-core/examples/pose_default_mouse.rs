//! Poses the default mouse without Python: bends the left knee and turns the head, then prints
//! where the nose and the left hind paw went, and the gradient of the nose height.
//!
//! Run: `cargo run -p armo-core --example pose_default_mouse`

use armo_core::pose::{pose, pose_vjp, PoseCotangents, PoseRequest};
use armo_core::{BodyModel, Params};

fn main() -> Result<(), armo_core::ArmoError> {
    let model = BodyModel::default_mouse()?;
    println!(
        "default mouse: {} joints, {} vertices, {} faces, {} keypoints, {} free parameters",
        model.n_joints(),
        model.n_vertices(),
        model.n_faces(),
        model.n_keypoints(),
        model.n_free_params()
    );
    let joint = |name: &str| model.joint_index(name).ok_or_else(|| armo_core::ArmoError::Value(format!("no joint {name}")));
    let mut params = Params::rest(model.n_joints(), 2);
    params.rotvecs[1][joint("knee_l")?].y = -0.6; // flex the left knee (radians)
    params.rotvecs[1][joint("neck")?].z = 0.4; // turn the head to the left
    let posed = pose(&model, &params, PoseRequest::KEYPOINTS)?;
    let k = model.n_keypoints();
    for name in ["nose", "left_hindpaw"] {
        let Some(i) = model.keypoints().iter().position(|kp| kp.name == name) else { continue };
        let at = |t: usize| &posed.keypoints[(t * k + i) * 3..(t * k + i) * 3 + 3];
        println!("{name:>13}: rest {:?} m -> posed {:?} m", at(0), at(1));
    }
    // ∂(nose height)/∂params: a cotangent of 1 on the nose's z in frame 1.
    if let Some(nose) = model.keypoints().iter().position(|kp| kp.name == "nose") {
        let mut d_keypoints = vec![0.0; 2 * k * 3];
        d_keypoints[(k + nose) * 3 + 2] = 1.0;
        let grad = pose_vjp(&model, &params, PoseCotangents { keypoints: Some(&d_keypoints), ..Default::default() })?;
        println!("∂ nose z / ∂ neck rotvec = {:?} m/rad", grad.rotvecs[1][joint("neck")?].as_slice());
    }
    Ok(())
}
