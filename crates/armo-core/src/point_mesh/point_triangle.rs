//! The exact closest point of a triangle to a point, by Voronoi regions.
//!
//! Ericson, *Real-Time Collision Detection* (2005), §5.1.5 `ClosestPtPointTriangle`: the
//! query point `p` is classified against the Voronoi regions of the triangle's vertices, then
//! of its edges, then its face, using only dot products of the edge vectors with `p − a`,
//! `p − b`, `p − c`:
//!
//! ```text
//! d1 = ab·ap  d2 = ac·ap  d3 = ab·bp  d4 = ac·bp  d5 = ab·cp  d6 = ac·cp
//! vertex a:  d1 ≤ 0, d2 ≤ 0                   vertex b:  d3 ≥ 0, d4 ≤ d3
//! vertex c:  d6 ≥ 0, d5 ≤ d6
//! edge ab:   vc = d1 d4 − d3 d2 ≤ 0, d1 ≥ 0, d3 ≤ 0      →  a + v ab,   v = d1 / (d1 − d3)
//! edge ac:   vb = d5 d2 − d1 d6 ≤ 0, d2 ≥ 0, d6 ≤ 0      →  a + w ac,   w = d2 / (d2 − d6)
//! edge bc:   va = d3 d6 − d5 d4 ≤ 0, d4 − d3 ≥ 0, d5 − d6 ≥ 0
//!                                      →  b + w (c − b),  w = (d4 − d3) / ((d4 − d3) + (d5 − d6))
//! face:      v = vb / (va + vb + vc),  w = vc / (va + vb + vc)   →  a + v ab + w ac
//! ```
//!
//! `va + vb + vc = ‖ab × ac‖²`, so the face case divides by the squared doubled area, and the
//! edge cases divide by quantities that vanish when edges have zero length: Ericson's routine
//! returns NaN for degenerate triangles (zero area, collinear or repeated vertices). parry's
//! triangle projection has known wrong answers there too (parry issue #76), which is why armo
//! uses its own. A triangle is treated as degenerate when
//! `‖ab × ac‖² ≤ ε² · (longest edge)⁴` with `ε = 1e-12` (its thickness is below `ε` times its
//! length); the closest point is then the closest point on its three edges, each a clamped
//! segment projection that handles zero length, so the answer is always finite and on the
//! triangle's point set (a segment or a point).

use nalgebra::Vector3;

/// Relative thickness below which a triangle is handled as segments (see the module docs).
const DEGENERATE_RELATIVE_THICKNESS: f64 = 1e-12;

/// The closest point of a triangle `(a, b, c)` to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriangleProjection {
    /// The closest point, metres, in the frame of the triangle.
    pub point: Vector3<f64>,
    /// Barycentric coordinates `(b0, b1, b2)` of `point`: `point = b0 a + b1 b + b2 c`,
    /// each in `[0, 1]`, summing to 1.
    pub barycentric: [f64; 3],
    /// Squared distance from the query point to `point`, m².
    pub sq_distance: f64,
}

impl TriangleProjection {
    fn new(p: &Vector3<f64>, point: Vector3<f64>, barycentric: [f64; 3]) -> Self {
        Self { point, barycentric, sq_distance: (p - point).norm_squared() }
    }
}

/// Exact closest point of the triangle `(a, b, c)` to `p` (Ericson §5.1.5), robust for
/// degenerate triangles (see the module docs). All inputs must be finite.
///
/// # Example
/// ```
/// use armo_core::point_mesh::closest_point_on_triangle;
/// use nalgebra::Vector3;
/// let (a, b, c) = (Vector3::zeros(), Vector3::x(), Vector3::y());
/// let proj = closest_point_on_triangle(&Vector3::new(0.25, 0.25, 2.0), &a, &b, &c);
/// assert!((proj.sq_distance - 4.0).abs() < 1e-15);
/// assert!((proj.barycentric[1] - 0.25).abs() < 1e-15);
/// ```
pub fn closest_point_on_triangle(
    p: &Vector3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    c: &Vector3<f64>,
) -> TriangleProjection {
    let ab = b - a;
    let ac = c - a;
    let longest_sq = ab.norm_squared().max(ac.norm_squared()).max((c - b).norm_squared());
    let normal_sq = ab.cross(&ac).norm_squared();
    let eps = DEGENERATE_RELATIVE_THICKNESS;
    if normal_sq <= eps * eps * longest_sq * longest_sq {
        return closest_point_on_degenerate_triangle(p, a, b, c);
    }

    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return TriangleProjection::new(p, *a, [1.0, 0.0, 0.0]);
    }

    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return TriangleProjection::new(p, *b, [0.0, 1.0, 0.0]);
    }

    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return TriangleProjection::new(p, a + ab * v, [1.0 - v, v, 0.0]);
    }

    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return TriangleProjection::new(p, *c, [0.0, 0.0, 1.0]);
    }

    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return TriangleProjection::new(p, a + ac * w, [1.0 - w, 0.0, w]);
    }

    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return TriangleProjection::new(p, b + (c - b) * w, [0.0, 1.0 - w, w]);
    }

    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    TriangleProjection::new(p, a + ab * v + ac * w, [1.0 - v - w, v, w])
}

/// Parameter `t ∈ [0, 1]` of the closest point `a + t (b − a)` of segment `ab` to `p`
/// (0 for a zero-length segment).
pub(crate) fn closest_segment_parameter(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let ab = b - a;
    let len_sq = ab.norm_squared();
    if len_sq <= 0.0 {
        return 0.0;
    }
    ((p - a).dot(&ab) / len_sq).clamp(0.0, 1.0)
}

/// Closest point on the union of the three edges; ties go to the first edge (ab, bc, ca).
fn closest_point_on_degenerate_triangle(
    p: &Vector3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    c: &Vector3<f64>,
) -> TriangleProjection {
    let t = closest_segment_parameter(p, a, b);
    let mut best = TriangleProjection::new(p, a + (b - a) * t, [1.0 - t, t, 0.0]);
    let t = closest_segment_parameter(p, b, c);
    let candidate = TriangleProjection::new(p, b + (c - b) * t, [0.0, 1.0 - t, t]);
    if candidate.sq_distance < best.sq_distance {
        best = candidate;
    }
    let t = closest_segment_parameter(p, c, a);
    let candidate = TriangleProjection::new(p, c + (a - c) * t, [t, 0.0, 1.0 - t]);
    if candidate.sq_distance < best.sq_distance {
        best = candidate;
    }
    best
}
