//! Pinhole cameras with OpenCV's lens distortion: projection, its Jacobian, and undistortion.
//!
//! A world point `p` (metres) goes to the camera frame by the world-to-camera extrinsics
//! (OpenCV's convention), then through OpenCV's rational distortion model (8 coefficients in
//! OpenCV's order `k1, k2, p1, p2, k3, k4, k5, k6`) and the intrinsic matrix, which keeps a skew
//! term `s` (MATLAB and Label3D calibrations have one; OpenCV's own are 0):
//!
//! ```text
//! (X, Y, Z) = R p + t                          R = rotation_camera_from_world, t = translation
//! x = X / Z,   y = Y / Z,   r² = x² + y²
//! q(r²) = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)        (radial factor)
//! x'' = x q + 2 p1 x y + p2 (r² + 2 x²)
//! y'' = y q + p1 (r² + 2 y²) + 2 p2 x y
//! u = fx x'' + s y'' + cx,     v = fy y'' + cy
//! ```
//!
//! A point with `Z ≤` [`MIN_DEPTH_M`] is behind (or on) the camera and has no projection.
//!
//! # Jacobian
//!
//! `∂(u, v)/∂p = A · D · N · R` (2×3), the chain of the four steps above:
//!
//! ```text
//! A = [fx  s ]      D = ∂(x'', y'')/∂(x, y)       N = ∂(x, y)/∂(X, Y, Z) = [1/Z  0   −X/Z²]
//!     [0   fy]                                                              [0   1/Z  −Y/Z²]
//! q' = dq/dr² = (n' d − n d') / d²,   n' = k1 + 2 k2 r² + 3 k3 r⁴,   d' = k4 + 2 k5 r² + 3 k6 r⁴
//! D₁₁ = q + 2 x² q' + 2 p1 y + 6 p2 x          D₁₂ = 2 x y q' + 2 p1 x + 2 p2 y
//! D₂₁ = 2 x y q' + 2 p1 x + 2 p2 y             D₂₂ = q + 2 y² q' + 6 p1 y + 2 p2 x
//! ```
//!
//! (`n`, `d` are the numerator and denominator of `q`; `∂r²/∂x = 2x`, so `∂(x q)/∂x = q + 2x² q'`.)
//!
//! # Undistortion
//!
//! [`Camera::undistort_normalized`] inverts `(x, y) ↦ (x'', y'')` as `cv2.undistortPoints` does,
//! by the fixed-point iteration `x ← (x''₀ − Δx(x, y)) / q(r²)` (Δ the tangential terms), and
//! then polishes the result with Newton steps on `D`, so that it is exact to rounding wherever the
//! distortion is invertible.

use crate::error::{ArmoError, Result};
use crate::rotation::exp_so3;
use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector2, Vector3};

/// The smallest camera-frame depth (metres) that a projected point may have.
pub const MIN_DEPTH_M: f64 = 1e-6;

/// A calibrated camera: intrinsics with skew, OpenCV's 8 distortion coefficients and
/// world-to-camera extrinsics (SI units).
///
/// The fields are public for reading; build cameras with [`Camera::new`] or
/// [`Camera::from_rotvec`], which validate, and call [`Camera::validate`] after editing one.
///
/// # Example
///
/// ```
/// use armo_core::camera::Camera;
/// use nalgebra::{Matrix3, Vector3};
///
/// let matrix = Matrix3::new(800.0, 0.0, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0);
/// let camera = Camera::from_rotvec("cam0", [640, 480], &matrix, [0.0; 8], &Vector3::zeros(), &Vector3::zeros())?;
/// let pixel = camera.project(&Vector3::new(0.0, 0.0, 1.0)).expect("in front of the camera");
/// assert_eq!((pixel.x, pixel.y), (320.0, 240.0));
/// # Ok::<(), armo_core::ArmoError>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// The camera's name (unique within a camera group).
    pub name: String,
    /// Image width and height, pixels.
    pub image_size_px: [u32; 2],
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Skew (the intrinsic matrix's entry (0, 1)), pixels.
    pub skew: f64,
    /// `k1, k2, p1, p2, k3, k4, k5, k6` (OpenCV's order).
    pub distortion: [f64; 8],
    /// `R` of `p_camera = R p_world + t`.
    pub rotation_camera_from_world: Matrix3<f64>,
    /// `t` of `p_camera = R p_world + t`, metres.
    pub translation_camera_from_world_m: Vector3<f64>,
}

impl Camera {
    /// A camera from its intrinsic matrix `[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`, distortion
    /// and world-to-camera rotation matrix and translation (metres). Fails with
    /// [`ArmoError::Value`] naming the camera and the field if a value is not finite, a focal
    /// length is not positive, the matrix is not of that form or the rotation is not one.
    pub fn new(
        name: impl Into<String>,
        image_size_px: [u32; 2],
        matrix: &Matrix3<f64>,
        distortion: [f64; 8],
        rotation_camera_from_world: &Matrix3<f64>,
        translation_camera_from_world_m: &Vector3<f64>,
    ) -> Result<Self> {
        let name = name.into();
        let bad = |field: &str, what: String| ArmoError::Value(format!("camera {name:?}: {field} {what}"));
        if matrix.iter().any(|v| !v.is_finite()) {
            return Err(bad("matrix", format!("must be finite, got {:?}", matrix.transpose().as_slice())));
        }
        if matrix[(1, 0)] != 0.0 || matrix[(2, 0)] != 0.0 || matrix[(2, 1)] != 0.0 || matrix[(2, 2)] != 1.0 {
            return Err(bad(
                "matrix",
                format!(
                    "must be [[fx, skew, cx], [0, fy, cy], [0, 0, 1]], got rows {:?}",
                    (0..3).map(|r| [matrix[(r, 0)], matrix[(r, 1)], matrix[(r, 2)]]).collect::<Vec<_>>()
                ),
            ));
        }
        let camera = Self {
            image_size_px,
            fx: matrix[(0, 0)],
            fy: matrix[(1, 1)],
            cx: matrix[(0, 2)],
            cy: matrix[(1, 2)],
            skew: matrix[(0, 1)],
            distortion,
            rotation_camera_from_world: *rotation_camera_from_world,
            translation_camera_from_world_m: *translation_camera_from_world_m,
            name,
        };
        camera.validate()?;
        Ok(camera)
    }

    /// Like [`Camera::new`], with the rotation as an axis-angle vector (radians).
    pub fn from_rotvec(
        name: impl Into<String>,
        image_size_px: [u32; 2],
        matrix: &Matrix3<f64>,
        distortion: [f64; 8],
        rotvec_camera_from_world: &Vector3<f64>,
        translation_camera_from_world_m: &Vector3<f64>,
    ) -> Result<Self> {
        let name = name.into();
        if rotvec_camera_from_world.iter().any(|v| !v.is_finite()) {
            return Err(ArmoError::Value(format!(
                "camera {name:?}: rotvec_camera_from_world must be finite, got {:?}",
                rotvec_camera_from_world.as_slice()
            )));
        }
        Self::new(name, image_size_px, matrix, distortion, &exp_so3(rotvec_camera_from_world), translation_camera_from_world_m)
    }

    /// Checks every field: finite values, positive focal lengths and image size, a proper
    /// rotation (orthonormal to 1e-6, determinant +1).
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, what: String| Err(ArmoError::Value(format!("camera {:?}: {field} {what}", self.name)));
        for (field, value) in [("fx", self.fx), ("fy", self.fy)] {
            if !(value.is_finite() && value > 0.0) {
                return bad(field, format!("must be finite and positive (pixels), got {value}"));
            }
        }
        for (field, value) in [("cx", self.cx), ("cy", self.cy), ("skew", self.skew)] {
            if !value.is_finite() {
                return bad(field, format!("must be finite, got {value}"));
            }
        }
        if self.image_size_px.contains(&0) {
            return bad("image_size_px", format!("must be positive (width, height), got {:?}", self.image_size_px));
        }
        if self.distortion.iter().any(|v| !v.is_finite()) {
            return bad("distortion", format!("must be finite, got {:?}", self.distortion));
        }
        let r = &self.rotation_camera_from_world;
        if r.iter().any(|v| !v.is_finite()) {
            return bad("rotation_camera_from_world", format!("must be finite, got {:?}", r.transpose().as_slice()));
        }
        let orthonormality_error = (r.transpose() * r - Matrix3::identity()).amax();
        if orthonormality_error > 1e-6 || r.determinant() <= 0.0 {
            return bad(
                "rotation_camera_from_world",
                format!(
                    "must be a rotation matrix (orthonormal, determinant +1), got |RᵀR − I|max = \
                     {orthonormality_error:e}, det = {}",
                    r.determinant()
                ),
            );
        }
        let t = &self.translation_camera_from_world_m;
        if t.iter().any(|v| !v.is_finite()) {
            return bad("translation_camera_from_world_m", format!("must be finite, got {:?}", t.as_slice()));
        }
        Ok(())
    }

    /// The intrinsic matrix `[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// The camera centre in the world frame, `−Rᵀ t`, metres.
    pub fn position_m(&self) -> Vector3<f64> {
        -(self.rotation_camera_from_world.transpose() * self.translation_camera_from_world_m)
    }

    /// A world point (metres) in the camera frame.
    pub fn to_camera_frame(&self, p_world: &Vector3<f64>) -> Vector3<f64> {
        self.rotation_camera_from_world * p_world + self.translation_camera_from_world_m
    }

    /// The radial factor `q(r²)` and its derivative `dq/dr²`.
    fn radial(&self, r2: f64) -> (f64, f64) {
        let [k1, k2, _, _, k3, k4, k5, k6] = self.distortion;
        let n = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let d = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6));
        let dn = k1 + r2 * (2.0 * k2 + r2 * 3.0 * k3);
        let dd = k4 + r2 * (2.0 * k5 + r2 * 3.0 * k6);
        (n / d, (dn * d - n * dd) / (d * d))
    }

    /// Distorts normalized coordinates `(x, y) ↦ (x'', y'')`.
    pub fn distort_normalized(&self, normalized: &Vector2<f64>) -> Vector2<f64> {
        self.distort_normalized_with_jacobian(normalized).0
    }

    /// `(x'', y'')` and `D = ∂(x'', y'')/∂(x, y)` (module docs).
    pub fn distort_normalized_with_jacobian(&self, normalized: &Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
        let [_, _, p1, p2, ..] = self.distortion;
        let (x, y) = (normalized.x, normalized.y);
        let r2 = x * x + y * y;
        let (q, dq) = self.radial(r2);
        let distorted = Vector2::new(
            x * q + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * q + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        );
        let off = 2.0 * x * y * dq + 2.0 * p1 * x + 2.0 * p2 * y;
        let jacobian = Matrix2::new(
            q + 2.0 * x * x * dq + 2.0 * p1 * y + 6.0 * p2 * x,
            off,
            off,
            q + 2.0 * y * y * dq + 6.0 * p1 * y + 2.0 * p2 * x,
        );
        (distorted, jacobian)
    }

    /// Pixel coordinates of distorted normalized coordinates (the intrinsic matrix).
    fn to_pixel(&self, distorted: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(self.fx * distorted.x + self.skew * distorted.y + self.cx, self.fy * distorted.y + self.cy)
    }

    /// The pixel `(u, v)` of a world point (metres), or `None` if the point is behind the camera
    /// (depth ≤ [`MIN_DEPTH_M`]) or the distortion model overflows there.
    pub fn project(&self, p_world: &Vector3<f64>) -> Option<Vector2<f64>> {
        let p = self.to_camera_frame(p_world);
        if p.z.is_nan() || p.z <= MIN_DEPTH_M {
            return None;
        }
        let pixel = self.to_pixel(&self.distort_normalized(&Vector2::new(p.x / p.z, p.y / p.z)));
        (pixel.x.is_finite() && pixel.y.is_finite()).then_some(pixel)
    }

    /// The pixel of a world point and `∂(u, v)/∂p_world` (2×3, pixels per metre; module docs),
    /// or `None` where [`Camera::project`] gives none.
    pub fn project_with_jacobian(&self, p_world: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        let p = self.to_camera_frame(p_world);
        if p.z.is_nan() || p.z <= MIN_DEPTH_M {
            return None;
        }
        let inv_z = 1.0 / p.z;
        let normalized = Vector2::new(p.x / p.z, p.y / p.z);
        let (distorted, d) = self.distort_normalized_with_jacobian(&normalized);
        let pixel = self.to_pixel(&distorted);
        let a = Matrix2::new(self.fx, self.skew, 0.0, self.fy);
        let n = Matrix2x3::new(inv_z, 0.0, -normalized.x * inv_z, 0.0, inv_z, -normalized.y * inv_z);
        let jacobian = a * d * n * self.rotation_camera_from_world;
        (pixel.iter().chain(jacobian.iter()).all(|v| v.is_finite())).then_some((pixel, jacobian))
    }

    /// The undistorted normalized coordinates `(x, y) = (X/Z, Y/Z)` of a pixel (what
    /// `cv2.undistortPoints` returns, but converged to rounding), or `None` if the pixel is not
    /// finite or the iteration does not converge (outside the region where the distortion is
    /// invertible).
    pub fn undistort_normalized(&self, pixel: &Vector2<f64>) -> Option<Vector2<f64>> {
        if !(pixel.x.is_finite() && pixel.y.is_finite()) {
            return None;
        }
        let yd = (pixel.y - self.cy) / self.fy;
        let xd = (pixel.x - self.cx - self.skew * yd) / self.fx;
        let target = Vector2::new(xd, yd);
        if self.distortion.iter().all(|&k| k == 0.0) {
            return Some(target);
        }
        let [_, _, p1, p2, ..] = self.distortion;
        // cv2.undistortPoints' fixed-point iteration.
        let mut xy = target;
        for _ in 0..20 {
            let (x, y) = (xy.x, xy.y);
            let r2 = x * x + y * y;
            let (q, _) = self.radial(r2);
            let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            let next = Vector2::new((xd - dx) / q, (yd - dy) / q);
            if !(next.x.is_finite() && next.y.is_finite()) {
                return None;
            }
            let step = (next - xy).amax();
            xy = next;
            if step < 1e-15 {
                break;
            }
        }
        // Newton polish.
        for _ in 0..4 {
            let (distorted, d) = self.distort_normalized_with_jacobian(&xy);
            let residual = distorted - target;
            if residual.amax() < 1e-15 {
                break;
            }
            xy -= d.try_inverse()? * residual;
        }
        let residual = (self.distort_normalized(&xy) - target).amax();
        (xy.x.is_finite() && xy.y.is_finite() && residual < 1e-9).then_some(xy)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random camera looking at the origin from about 0.5 m, with strong distortion.
    pub(crate) fn random_camera(rng: &mut ChaCha8Rng, index: usize, distortion_scale: f64) -> Camera {
        let rotvec = Vector3::new(rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6), rng.random_range(-3.0..3.0));
        let translation = Vector3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), rng.random_range(0.4..0.7));
        let f = rng.random_range(500.0..1200.0);
        let matrix = Matrix3::new(
            f,
            rng.random_range(-2.0..2.0),
            rng.random_range(300.0..340.0),
            0.0,
            f * rng.random_range(0.95..1.05),
            rng.random_range(220.0..260.0),
            0.0,
            0.0,
            1.0,
        );
        let s = distortion_scale;
        let distortion = [
            s * rng.random_range(-0.3..0.3),
            s * rng.random_range(-0.1..0.1),
            s * rng.random_range(-0.01..0.01),
            s * rng.random_range(-0.01..0.01),
            s * rng.random_range(-0.05..0.05),
            s * rng.random_range(-0.2..0.2),
            s * rng.random_range(-0.05..0.05),
            s * rng.random_range(-0.02..0.02),
        ];
        Camera::from_rotvec(format!("cam{index}"), [640, 480], &matrix, distortion, &rotvec, &translation)
            .expect("valid random camera")
    }

    fn random_point(rng: &mut ChaCha8Rng) -> Vector3<f64> {
        Vector3::new(rng.random_range(-0.08..0.08), rng.random_range(-0.08..0.08), rng.random_range(-0.08..0.08))
    }

    #[test]
    fn project_with_jacobian_matches_central_finite_differences_on_distorted_cameras() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let h = 1e-6;
        let mut checked = 0;
        for c in 0..20 {
            let camera = random_camera(&mut rng, c, 1.0);
            for _ in 0..20 {
                let p = random_point(&mut rng);
                let Some((pixel, jacobian)) = camera.project_with_jacobian(&p) else { continue };
                assert_eq!(Some(pixel), camera.project(&p));
                let mut fd = Matrix2x3::zeros();
                for m in 0..3 {
                    let mut plus = p;
                    plus[m] += h;
                    let mut minus = p;
                    minus[m] -= h;
                    let (Some(a), Some(b)) = (camera.project(&plus), camera.project(&minus)) else { panic!("near p") };
                    fd.set_column(m, &((a - b) / (2.0 * h)));
                }
                let error = (fd - jacobian).norm() / jacobian.norm();
                assert!(error < 1e-7, "camera {c} p {p:?}: relative error {error:e}\nfd {fd}\nanalytic {jacobian}");
                checked += 1;
            }
        }
        assert!(checked > 300, "only {checked} points in front of the cameras");
    }

    #[test]
    fn project_matches_the_formula_at_a_hand_computed_point() {
        let matrix = Matrix3::new(800.0, 1.5, 320.0, 0.0, 810.0, 240.0, 0.0, 0.0, 1.0);
        let distortion = [0.1, -0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.005];
        let camera = Camera::new("c", [640, 480], &matrix, distortion, &Matrix3::identity(), &Vector3::new(0.0, 0.0, 1.0))
            .expect("valid");
        let (x, y) = (0.1f64, -0.05f64); // p = (0.1, -0.05, 0) → camera (0.1, -0.05, 1)
        let r2 = x * x + y * y;
        let q = (1.0 + 0.1 * r2 - 0.05 * r2 * r2 + 0.01 * r2 * r2 * r2) / (1.0 + 0.02 * r2 - 0.01 * r2 * r2 + 0.005 * r2 * r2 * r2);
        let xd = x * q + 2.0 * 0.001 * x * y - 0.002 * (r2 + 2.0 * x * x);
        let yd = y * q + 0.001 * (r2 + 2.0 * y * y) + 2.0 * -0.002 * x * y;
        let pixel = camera.project(&Vector3::new(0.1, -0.05, 0.0)).expect("in front");
        assert!((pixel.x - (800.0 * xd + 1.5 * yd + 320.0)).abs() < 1e-12);
        assert!((pixel.y - (810.0 * yd + 240.0)).abs() < 1e-12);
    }

    #[test]
    fn points_behind_or_on_the_camera_plane_have_no_projection() {
        let camera = Camera::new("c", [640, 480], &Matrix3::new(800.0, 0.0, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0), [0.0; 8], &Matrix3::identity(), &Vector3::zeros())
            .expect("valid");
        assert!(camera.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
        assert!(camera.project(&Vector3::new(0.1, 0.0, 0.0)).is_none());
        assert!(camera.project_with_jacobian(&Vector3::new(0.0, 0.0, -1.0)).is_none());
        assert!(camera.project(&Vector3::new(0.0, 0.0, 1e-3)).is_some());
    }

    #[test]
    fn undistort_inverts_distortion_to_rounding() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for c in 0..10 {
            let camera = random_camera(&mut rng, c, 1.0);
            for _ in 0..50 {
                let p = random_point(&mut rng);
                let pc = camera.to_camera_frame(&p);
                let Some(pixel) = camera.project(&p) else { continue };
                let n = camera.undistort_normalized(&pixel).expect("invertible near the centre");
                assert!((n - Vector2::new(pc.x / pc.z, pc.y / pc.z)).amax() < 1e-12, "camera {c}: {n:?}");
            }
        }
    }

    #[test]
    fn invalid_calibrations_are_rejected_naming_the_camera_and_the_field() {
        let k = Matrix3::new(800.0, 0.0, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0);
        let check = |result: Result<Camera>, field: &str| {
            let message = result.expect_err("must fail").to_string();
            assert!(message.contains("\"left\"") && message.contains(field), "{message}");
        };
        let mut nan_k = k;
        nan_k[(0, 2)] = f64::NAN;
        check(Camera::new("left", [640, 480], &nan_k, [0.0; 8], &Matrix3::identity(), &Vector3::zeros()), "matrix");
        let mut neg = k;
        neg[(1, 1)] = -5.0;
        check(Camera::new("left", [640, 480], &neg, [0.0; 8], &Matrix3::identity(), &Vector3::zeros()), "fy");
        let mut dist = [0.0; 8];
        dist[5] = f64::INFINITY;
        check(Camera::new("left", [640, 480], &k, dist, &Matrix3::identity(), &Vector3::zeros()), "distortion");
        check(Camera::new("left", [640, 480], &k, [0.0; 8], &(Matrix3::identity() * 2.0), &Vector3::zeros()), "rotation_camera_from_world");
        check(Camera::new("left", [640, 480], &k, [0.0; 8], &Matrix3::identity(), &Vector3::new(0.0, f64::NAN, 0.0)), "translation_camera_from_world_m");
        check(Camera::from_rotvec("left", [640, 480], &k, [0.0; 8], &Vector3::new(f64::NAN, 0.0, 0.0), &Vector3::zeros()), "rotvec_camera_from_world");
        check(Camera::new("left", [0, 480], &k, [0.0; 8], &Matrix3::identity(), &Vector3::zeros()), "image_size_px");
    }
}
