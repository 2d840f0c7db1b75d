//! A z-buffer rasterizer: depth, triangle and object id per pixel of a pinhole camera, as a
//! depth sensor sees a scene (used to synthesise point clouds).
//!
//! # Conventions
//!
//! Vertices are given in the camera frame (OpenCV: x right, y down, z forward, metres); the
//! caller transforms them, so the rasterizer knows only the undistorted pinhole intrinsics
//! ([`RasterCamera`]; depth sensors deliver undistorted depth). A camera-frame point projects
//! to `u = fx x/z + cx`, `v = fy y/z + cy`, and pixel `(row, col)` is sampled at its centre,
//! `(u, v) = (col, row)` (OpenCV's convention: pixel centres at integer coordinates).
//! Depth is the distance along the optical axis, `z`, not along the ray.
//!
//! # Depth (perspective-correct)
//!
//! The ray through pixel `(u, v)` is `X(t) = t d`, `d = ((u − cx)/fx, (v − cy)/fy, 1)`, so
//! `z = t`. For the triangle's plane `n·X = k` (`n = (v1 − v0) × (v2 − v0)`, `k = n·v0`),
//!
//! ```text
//! z(u, v) = k / (n·d(u, v))      ⇔      1/z = (n_x (u − cx)/fx + n_y (v − cy)/fy + n_z) / k
//! ```
//!
//! i.e. `1/z` is affine in screen space (the perspective-correct interpolation of depth), and
//! the depth written is exactly the ray–plane intersection. A plane through the camera centre
//! (`k = 0`) is seen edge-on and covers no pixel.
//!
//! # Near plane
//!
//! Triangles are clipped against `z ≥ near` (Sutherland–Hodgman) in the camera frame before
//! projection, leaving a triangle or a quadrilateral (split into two triangles along a
//! diagonal). The point where a mesh edge crosses the near plane is computed from the edge's
//! endpoints in a fixed order (lower vertex index first), so the two faces sharing that edge
//! get bitwise the same point and no crack opens along the clipped border. Depth still comes
//! from the unclipped triangle's plane.
//!
//! # Coverage (fill rule)
//!
//! A pixel centre `p` is inside a screen triangle oriented with positive area when each edge
//! function `w_ab(p) = (a − p) × (b − p)` is positive, or zero on a "top-left" edge (`b_y > a_y`,
//! or `b_y = a_y` and `b_x < a_x`; the same as moving `p` by an infinitesimal `(−ε, −ε²)`).
//! `w_ab` is evaluated so that `w_ba` is bitwise `−w_ab` (the same two products, subtracted the
//! other way), so of two faces sharing an edge exactly one covers a pixel centre on it, and a
//! closed mesh renders without cracks or double coverage.
//!
//! # Visibility and parallelism
//!
//! The nearest fragment wins; at exactly equal depth the lower face index wins. Triangles are
//! set up in parallel, binned into bands of rows, and the bands rendered in parallel (rayon,
//! current pool), each going through its triangles in face order: the result does not depend on
//! the number of threads. Back-face culling is optional ([`RasterOptions::cull_back_faces`];
//! front faces are counter-clockwise seen from outside, i.e. their normal `n` points towards
//! the camera: `k < 0`).

use crate::error::{ArmoError, Result};
use nalgebra::Vector3;
use rayon::prelude::*;

/// Rows per rendering band (one rayon task each).
const BAND_ROWS: usize = 8;
/// Largest image side accepted, pixels.
const MAX_IMAGE_SIDE_PX: usize = 1 << 15;

/// Undistorted pinhole intrinsics and image size of the rendering camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RasterCamera {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (pixel centres at integer coordinates).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Image width W, pixels.
    pub width: usize,
    /// Image height H, pixels.
    pub height: usize,
}

impl RasterCamera {
    fn validate(&self) -> Result<()> {
        if !(self.fx.is_finite() && self.fx > 0.0 && self.fy.is_finite() && self.fy > 0.0) {
            return Err(ArmoError::Value(format!(
                "focal lengths must be finite and positive, got fx = {}, fy = {}",
                self.fx, self.fy
            )));
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return Err(ArmoError::Value(format!("principal point must be finite, got ({}, {})", self.cx, self.cy)));
        }
        for (name, side) in [("width", self.width), ("height", self.height)] {
            if side == 0 || side > MAX_IMAGE_SIDE_PX {
                return Err(ArmoError::Value(format!(
                    "image {name} is {side} px; it must be between 1 and {MAX_IMAGE_SIDE_PX}"
                )));
            }
        }
        Ok(())
    }
}

/// Options of [`rasterize`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RasterOptions {
    /// Near clipping plane, metres along the optical axis (> 0): geometry closer is cut away.
    pub near_m: f64,
    /// Skip faces whose front (counter-clockwise side) faces away from the camera.
    pub cull_back_faces: bool,
}

impl Default for RasterOptions {
    /// `near_m = 1 mm`, no culling.
    fn default() -> Self {
        Self { near_m: 1e-3, cull_back_faces: false }
    }
}

/// The rendered images, `(H, W)` row-major each.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthRender {
    /// Image width W, pixels.
    pub width: usize,
    /// Image height H, pixels.
    pub height: usize,
    /// Depth along the optical axis, metres; `+inf` where no face covers the pixel.
    pub depth: Vec<f64>,
    /// Index of the visible face, or −1 where empty.
    pub triangle: Vec<i32>,
    /// Object id of the visible face (0 for every face if none were given), or −1 where empty.
    pub object: Vec<i32>,
    /// Whether a face covers the pixel.
    pub mask: Vec<bool>,
}

impl DepthRender {
    /// The covered pixels back-projected into the camera frame, as a depth sensor reports its
    /// points, in row-major pixel order: `(P, 3)` flat, metres, camera frame.
    pub fn points_in_camera(&self, camera: &RasterCamera) -> Vec<f64> {
        let mut points = Vec::new();
        for (i, &z) in self.depth.iter().enumerate() {
            if z.is_finite() {
                let (row, col) = (i / self.width, i % self.width);
                points.extend([(col as f64 - camera.cx) / camera.fx * z, (row as f64 - camera.cy) / camera.fy * z, z]);
            }
        }
        points
    }
}

/// Renders faces into depth, face-id and object-id images with a z-buffer.
///
/// # Shapes
/// - `vertices_in_camera`: `(N, 3)` flat, metres, camera frame (x right, y down, z forward)
/// - `faces`: `(F, 3)` vertex indices
/// - `face_objects`: `(F,)` object id per face (e.g. mouse 0, treadmill 1, head post 2), each
///   at most `i32::MAX`; `None`: every face is object 0
/// - returns `(H, W)` images ([`DepthRender`])
///
/// # Errors
/// [`ArmoError::Shape`] for bad lengths or face indices; [`ArmoError::Value`] for non-finite
/// vertices, bad intrinsics, image size or near plane, or too large ids.
///
/// # Example
/// ```
/// use armo_core::rasterizer::{rasterize, RasterCamera, RasterOptions};
/// let camera = RasterCamera { fx: 100.0, fy: 100.0, cx: 2.0, cy: 2.0, width: 5, height: 5 };
/// // A large triangle 0.5 m in front of the camera, facing it.
/// let vertices = [-1.0, -1.0, 0.5, 3.0, -1.0, 0.5, -1.0, 3.0, 0.5];
/// let render = rasterize(&vertices, &[[0, 1, 2]], None, &camera, &RasterOptions::default()).unwrap();
/// assert!(render.depth.iter().all(|&z| (z - 0.5).abs() < 1e-12));
/// assert!(render.triangle.iter().all(|&t| t == 0));
/// ```
pub fn rasterize(
    vertices_in_camera: &[f64],
    faces: &[[u32; 3]],
    face_objects: Option<&[u32]>,
    camera: &RasterCamera,
    options: &RasterOptions,
) -> Result<DepthRender> {
    let mut out = DepthRender { width: 0, height: 0, depth: Vec::new(), triangle: Vec::new(), object: Vec::new(), mask: Vec::new() };
    rasterize_into(vertices_in_camera, faces, face_objects, camera, options, &mut out)?;
    Ok(out)
}

/// [`rasterize`] into the buffers of an earlier render (resized as needed), which saves
/// allocating and faulting in about 5 MB per 640×480 frame when rendering many frames. `out`
/// is left unchanged on error.
///
/// # Errors
/// As [`rasterize`].
pub fn rasterize_into(
    vertices_in_camera: &[f64],
    faces: &[[u32; 3]],
    face_objects: Option<&[u32]>,
    camera: &RasterCamera,
    options: &RasterOptions,
    out: &mut DepthRender,
) -> Result<()> {
    camera.validate()?;
    if !(options.near_m.is_finite() && options.near_m > 0.0) {
        return Err(ArmoError::Value(format!("near_m must be finite and positive, got {}", options.near_m)));
    }
    let vertices = check_vertices(vertices_in_camera, faces)?;
    if faces.len() > i32::MAX as usize {
        return Err(ArmoError::Value(format!("{} faces; at most {} can be rendered", faces.len(), i32::MAX)));
    }
    if let Some(objects) = face_objects {
        if objects.len() != faces.len() {
            return Err(ArmoError::Shape(format!(
                "{} face object ids for {} faces; give one per face",
                objects.len(),
                faces.len()
            )));
        }
        if let Some((f, id)) = objects.iter().enumerate().find(|(_, &id)| id > i32::MAX as u32) {
            return Err(ArmoError::Value(format!("object id {id} of face {f} is above {}", i32::MAX)));
        }
    }

    let setups: Vec<TriangleSetup> = faces
        .par_iter()
        .enumerate()
        .with_min_len(256)
        .flat_map_iter(|(f, face)| {
            let object = face_objects.map_or(0, |o| o[f] as i32);
            TriangleSetup::new(&vertices, face, f as i32, object, camera, options)
        })
        .collect();

    let (width, height) = (camera.width, camera.height);
    let n_bands = height.div_ceil(BAND_ROWS);
    let mut bands: Vec<Vec<u32>> = vec![Vec::new(); n_bands];
    for (s, setup) in setups.iter().enumerate() {
        for band in &mut bands[setup.rows.0 / BAND_ROWS..=setup.rows.1 / BAND_ROWS] {
            band.push(s as u32);
        }
    }

    let n_pixels = width * height;
    (out.width, out.height) = (width, height);
    out.depth.resize(n_pixels, f64::INFINITY);
    out.triangle.resize(n_pixels, -1);
    out.object.resize(n_pixels, -1);
    out.mask.resize(n_pixels, false);
    let band_len = width * BAND_ROWS;
    out.depth
        .par_chunks_mut(band_len)
        .zip(out.triangle.par_chunks_mut(band_len))
        .zip(out.object.par_chunks_mut(band_len))
        .zip(out.mask.par_chunks_mut(band_len))
        .zip(bands.par_iter())
        .enumerate()
        .for_each(|(band, ((((depth, triangle), object), mask), members))| {
            depth.fill(f64::INFINITY);
            triangle.fill(-1);
            object.fill(-1);
            let first_row = band * BAND_ROWS;
            let last_row = first_row + depth.len() / width - 1;
            for &s in members {
                let setup = &setups[s as usize];
                let rows = (setup.rows.0.max(first_row), setup.rows.1.min(last_row));
                setup.for_each_covered(rows, camera, |row, col, z| {
                    let i = (row - first_row) * width + col;
                    if z < depth[i] {
                        depth[i] = z;
                        triangle[i] = setup.face;
                        object[i] = setup.object;
                    }
                });
            }
            for (m, &t) in mask.iter_mut().zip(triangle.iter()) {
                *m = t >= 0;
            }
        });
    Ok(())
}

/// A face clipped, projected and ready to scan.
#[derive(Clone, Debug)]
struct TriangleSetup {
    face: i32,
    object: i32,
    /// The screen polygon after near clipping, as a fan of 1 or 2 triangles (`None`: zero
    /// area), `(u, v)` pixels.
    triangles: [Option<ScreenTriangle>; 2],
    /// `n_x/fx, n_y/fy, n_z, k`: `z = k / (n_x/fx (u − cx) + n_y/fy (v − cy) + n_z)`.
    plane: [f64; 4],
    /// Pixel rows and columns the polygon's box covers, inclusive, inside the image.
    rows: (usize, usize),
    cols: (usize, usize),
}

/// A clip-space vertex: its camera-frame position and, for an original corner, its index.
#[derive(Clone, Copy)]
struct ClipVertex {
    position: Vector3<f64>,
    index: u32,
}

impl TriangleSetup {
    fn new(
        vertices: &[Vector3<f64>],
        face: &[u32; 3],
        face_index: i32,
        object: i32,
        camera: &RasterCamera,
        options: &RasterOptions,
    ) -> Option<Self> {
        let corners = face.map(|i| ClipVertex { position: vertices[i as usize], index: i });
        let [v0, v1, v2] = corners.map(|c| c.position);
        let n = (v1 - v0).cross(&(v2 - v0));
        let k = n.dot(&v0);
        if k == 0.0 || !k.is_finite() || (options.cull_back_faces && k > 0.0) {
            return None;
        }
        let clipped = clip_near(&corners, options.near_m)?;
        let mut polygon = [[0.0; 2]; 4];
        for (screen, p) in polygon.iter_mut().zip(&clipped.vertices[..clipped.len]) {
            *screen = [camera.fx * p.x / p.z + camera.cx, camera.fy * p.y / p.z + camera.cy];
        }
        let polygon_points = &polygon[..clipped.len];
        let (mut u_min, mut u_max, mut v_min, mut v_max) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for [u, v] in polygon_points {
            (u_min, u_max, v_min, v_max) = (u_min.min(*u), u_max.max(*u), v_min.min(*v), v_max.max(*v));
        }
        let cols = pixel_range(u_min, u_max, camera.width)?;
        let rows = pixel_range(v_min, v_max, camera.height)?;
        let plane = [n.x / camera.fx, n.y / camera.fy, n.z, k];
        let triangles = [
            ScreenTriangle::new(polygon[0], polygon[1], polygon[2]),
            if clipped.len == 4 { ScreenTriangle::new(polygon[0], polygon[2], polygon[3]) } else { None },
        ];
        if triangles.iter().all(Option::is_none) {
            return None;
        }
        Some(Self { face: face_index, object, triangles, plane, rows, cols })
    }

    /// Depth at pixel centre `(u, v)`: the ray–plane intersection (module docs).
    fn depth_at(&self, u: f64, v: f64, camera: &RasterCamera) -> f64 {
        let [a, b, c, k] = self.plane;
        k / (a * (u - camera.cx) + b * (v - camera.cy) + c)
    }

    /// Calls `visit(row, col, depth)` for each pixel centre in `rows` (inclusive) the clipped
    /// polygon covers under the fill rule, triangle by triangle of its fan.
    fn for_each_covered(&self, rows: (usize, usize), camera: &RasterCamera, mut visit: impl FnMut(usize, usize, f64)) {
        for triangle in self.triangles.iter().flatten() {
            let (cols, tri_rows) = (triangle.pixel_box(camera), triangle.pixel_rows(camera));
            let (Some(cols), Some(tri_rows)) = (cols, tri_rows) else { continue };
            let cols = (cols.0.max(self.cols.0), cols.1.min(self.cols.1));
            for row in rows.0.max(tri_rows.0)..=rows.1.min(tri_rows.1) {
                let v = row as f64;
                let Some((first, last)) = triangle.row_span(v, cols) else { continue };
                for col in first..=last {
                    let u = col as f64;
                    if triangle.covers([u, v]) {
                        let z = self.depth_at(u, v, camera);
                        if z > 0.0 && z.is_finite() {
                            visit(row, col, z);
                        }
                    }
                }
            }
        }
    }
}

/// A screen triangle with positive orientation (`orient(a, b, c) > 0`).
#[derive(Clone, Copy, Debug)]
struct ScreenTriangle {
    corners: [[f64; 2]; 3],
    /// Per edge `(corners[m], corners[m + 1])`: whether it is top-left (covers on `w = 0`).
    top_left: [bool; 3],
}

impl ScreenTriangle {
    /// `None` for zero area (covers nothing; its neighbours cover its line).
    fn new(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> Option<Self> {
        let area = orient(a, b, c);
        let corners = if area > 0.0 {
            [a, b, c]
        } else if area < 0.0 {
            [a, c, b]
        } else {
            return None;
        };
        let top_left = [0, 1, 2].map(|m| is_top_left(corners[m], corners[(m + 1) % 3]));
        Some(Self { corners, top_left })
    }

    fn covers(&self, p: [f64; 2]) -> bool {
        (0..3).all(|m| {
            let w = orient(self.corners[m], self.corners[(m + 1) % 3], p);
            w > 0.0 || (w == 0.0 && self.top_left[m])
        })
    }

    /// A conservative bound (one pixel wider) of the columns within `cols` that row `v` can
    /// have inside: where each edge function, linear along the row, `w(u) = α u + β` with
    /// `α = a_y − b_y`, is not negative. [`Self::covers`] decides each pixel of it exactly.
    fn row_span(&self, v: f64, cols: (usize, usize)) -> Option<(usize, usize)> {
        let (mut lo, mut hi) = (cols.0 as f64, cols.1 as f64);
        for m in 0..3 {
            let (a, b) = (self.corners[m], self.corners[(m + 1) % 3]);
            let alpha = a[1] - b[1];
            let beta = a[0] * (b[1] - v) - (a[1] - v) * b[0];
            if alpha > 0.0 {
                lo = lo.max(-beta / alpha - 1.0);
            } else if alpha < 0.0 {
                hi = hi.min(-beta / alpha + 1.0);
            }
        }
        // Also false for NaN.
        if lo <= hi {
            Some((lo.ceil() as usize, hi.floor() as usize))
        } else {
            None
        }
    }

    fn pixel_box(&self, camera: &RasterCamera) -> Option<(usize, usize)> {
        let us = self.corners.map(|c| c[0]);
        pixel_range(us[0].min(us[1]).min(us[2]), us[0].max(us[1]).max(us[2]), camera.width)
    }

    fn pixel_rows(&self, camera: &RasterCamera) -> Option<(usize, usize)> {
        let vs = self.corners.map(|c| c[1]);
        pixel_range(vs[0].min(vs[1]).min(vs[2]), vs[0].max(vs[1]).max(vs[2]), camera.height)
    }
}

/// `(a − p) × (b − p)`: positive when `p` is on the left of `a → b` (y down: clockwise on
/// screen). `orient(b, a, p)` is bitwise `−orient(a, b, p)`.
#[inline]
fn orient(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> f64 {
    (a[0] - p[0]) * (b[1] - p[1]) - (a[1] - p[1]) * (b[0] - p[0])
}

/// Exactly one of `a → b` and `b → a` is top-left (for `a ≠ b`).
#[inline]
fn is_top_left(a: [f64; 2], b: [f64; 2]) -> bool {
    b[1] > a[1] || (b[1] == a[1] && b[0] < a[0])
}

/// Integer pixel centres in `[lo, hi]`, clamped to `0..size`; `None` if there are none.
fn pixel_range(lo: f64, hi: f64, size: usize) -> Option<(usize, usize)> {
    let first = lo.ceil().max(0.0);
    let last = hi.floor().min(size as f64 - 1.0);
    // Also false for NaN.
    if first <= last {
        Some((first as usize, last as usize))
    } else {
        None
    }
}

/// A triangle clipped to `z ≥ near`: 3 or 4 camera-frame vertices.
struct Clipped {
    vertices: [Vector3<f64>; 4],
    len: usize,
}

/// Sutherland–Hodgman against the near plane; `None` when nothing is left.
fn clip_near(corners: &[ClipVertex; 3], near: f64) -> Option<Clipped> {
    let inside = corners.map(|c| c.position.z >= near);
    if inside.iter().all(|&i| i) {
        let [a, b, c] = corners.map(|c| c.position);
        return Some(Clipped { vertices: [a, b, c, c], len: 3 });
    }
    if !inside.iter().any(|&i| i) {
        return None;
    }
    let mut vertices = [Vector3::zeros(); 4];
    let mut len = 0;
    for m in 0..3 {
        let (cur, next) = (corners[m], corners[(m + 1) % 3]);
        if inside[m] {
            vertices[len] = cur.position;
            len += 1;
        }
        if inside[m] != inside[(m + 1) % 3] {
            vertices[len] = near_crossing(cur, next, near);
            len += 1;
        }
    }
    Some(Clipped { vertices, len })
}

/// Where edge `ab` crosses `z = near`, computed from the endpoint with the lower index so that
/// both faces of the edge get the same point.
fn near_crossing(a: ClipVertex, b: ClipVertex, near: f64) -> Vector3<f64> {
    let (a, b) = if (a.index, a.position.z) <= (b.index, b.position.z) { (a, b) } else { (b, a) };
    let t = (near - a.position.z) / (b.position.z - a.position.z);
    let mut p = a.position + (b.position - a.position) * t;
    p.z = near;
    p
}

/// `(N, 3)` flat → points; lengths, finiteness and face indices.
fn check_vertices(vertices: &[f64], faces: &[[u32; 3]]) -> Result<Vec<Vector3<f64>>> {
    if vertices.len() % 3 != 0 {
        return Err(ArmoError::Shape(format!(
            "vertices_in_camera has {} values, not a multiple of 3: expected (N, 3) flat",
            vertices.len()
        )));
    }
    if let Some(i) = vertices.iter().position(|v| !v.is_finite()) {
        return Err(ArmoError::Value(format!("vertex {} has a non-finite coordinate ({})", i / 3, vertices[i])));
    }
    let n = vertices.len() / 3;
    if let Some((f, face)) = faces.iter().enumerate().find(|(_, face)| face.iter().any(|&i| i as usize >= n)) {
        return Err(ArmoError::Shape(format!(
            "face {f} is {face:?}, but there are only {n} vertices (indices must be below {n})"
        )));
    }
    Ok(vertices.chunks_exact(3).map(|p| Vector3::new(p[0], p[1], p[2])).collect())
}


#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const VGA: RasterCamera = RasterCamera { fx: 600.0, fy: 600.0, cx: 319.5, cy: 239.5, width: 640, height: 480 };

    fn flat(points: &[Vector3<f64>]) -> Vec<f64> {
        points.iter().flat_map(|p| [p.x, p.y, p.z]).collect()
    }

    fn ray(camera: &RasterCamera, row: usize, col: usize) -> Vector3<f64> {
        Vector3::new((col as f64 - camera.cx) / camera.fx, (row as f64 - camera.cy) / camera.fy, 1.0)
    }

    /// Independent ray–plane intersection (z of the hit) for face `f`.
    fn ray_plane_depth(vertices: &[f64], face: &[u32; 3], d: &Vector3<f64>) -> f64 {
        let p = face.map(|i| Vector3::new(vertices[3 * i as usize], vertices[3 * i as usize + 1], vertices[3 * i as usize + 2]));
        let n = (p[1] - p[0]).cross(&(p[2] - p[0])).normalize();
        let t = n.dot(&p[0]) / n.dot(d);
        (d * t).z
    }


    /// Unit cube `[−s, s]³ + centre`, outward counter-clockwise faces.
    fn cube(s: f64, centre: Vector3<f64>) -> (Vec<f64>, Vec<[u32; 3]>) {
        let points: Vec<Vector3<f64>> = (0..8)
            .map(|i| centre + Vector3::new(if i & 1 == 0 { -s } else { s }, if i & 2 == 0 { -s } else { s }, if i & 4 == 0 { -s } else { s }))
            .collect();
        let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let faces = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
        (flat(&points), faces)
    }

    /// A `n × n`-cell grid of triangles on the plane through `origin` spanned by `du`, `dv`.
    fn grid(n: usize, origin: Vector3<f64>, du: Vector3<f64>, dv: Vector3<f64>, jitter: &mut dyn FnMut() -> Vector3<f64>) -> (Vec<f64>, Vec<[u32; 3]>) {
        let mut points = Vec::new();
        for i in 0..=n {
            for j in 0..=n {
                let border = i == 0 || j == 0 || i == n || j == n;
                let p = origin + du * j as f64 + dv * i as f64;
                points.push(if border { p } else { p + jitter() });
            }
        }
        let id = |i: usize, j: usize| (i * (n + 1) + j) as u32;
        let mut faces = Vec::new();
        for i in 0..n {
            for j in 0..n {
                if (i + j) % 2 == 0 {
                    faces.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                    faces.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
                } else {
                    faces.push([id(i, j), id(i + 1, j), id(i, j + 1)]);
                    faces.push([id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)]);
                }
            }
        }
        (flat(&points), faces)
    }

    /// How many faces cover each pixel (the fill rule, without the depth test).
    fn coverage_counts(vertices: &[f64], faces: &[[u32; 3]], camera: &RasterCamera, options: &RasterOptions) -> Vec<u32> {
        let vs = check_vertices(vertices, faces).unwrap();
        let mut counts = vec![0u32; camera.width * camera.height];
        for (f, face) in faces.iter().enumerate() {
            if let Some(setup) = TriangleSetup::new(&vs, face, f as i32, 0, camera, options) {
                setup.for_each_covered((0, camera.height - 1), camera, |row, col, _| counts[row * camera.width + col] += 1);
            }
        }
        counts
    }

    fn render(vertices: &[f64], faces: &[[u32; 3]], objects: Option<&[u32]>, camera: &RasterCamera, options: &RasterOptions) -> DepthRender {
        rasterize(vertices, faces, objects, camera, options).unwrap()
    }

    #[test]
    fn single_triangle_depth_is_the_analytic_ray_plane_intersection() {
        // Plane z = 0.6 + 0.2 x − 0.1 y, a triangle on it.
        let on_plane = |x: f64, y: f64| Vector3::new(x, y, 0.6 + 0.2 * x - 0.1 * y);
        let vertices = flat(&[on_plane(-0.2, -0.15), on_plane(0.25, -0.1), on_plane(0.0, 0.2)]);
        let out = render(&vertices, &[[0, 1, 2]], Some(&[7]), &VGA, &RasterOptions::default());
        let mut covered = 0;
        let p: Vec<Vector3<f64>> = vertices.chunks(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect();
        let mut pixels = vec![(0, 0), (479, 639), (50, 600), (240, 320)];
        for [b0, b1, b2] in [[1.0 / 3.0; 3], [0.6, 0.2, 0.2], [0.1, 0.8, 0.1], [0.2, 0.1, 0.7], [0.45, 0.45, 0.1]] {
            let x = p[0] * b0 + p[1] * b1 + p[2] * b2;
            pixels.push(((600.0 * x.y / x.z + 239.5).round() as usize, (600.0 * x.x / x.z + 319.5).round() as usize));
        }
        for (row, col) in pixels {
            let i = row * 640 + col;
            let d = ray(&VGA, row, col);
            // z = 0.6 + 0.2 z dx − 0.1 z dy  ⇒  z = 0.6 / (1 − 0.2 dx + 0.1 dy).
            let analytic = 0.6 / (1.0 - 0.2 * d.x + 0.1 * d.y);
            // Inside test in 3D: the hit's barycentrics.
            let hit = d * analytic;
            let (e0, e1, r) = (p[1] - p[0], p[2] - p[0], hit - p[0]);
            let n = e0.cross(&e1);
            let (s, t) = (r.cross(&e1).dot(&n) / n.norm_squared(), e0.cross(&r).dot(&n) / n.norm_squared());
            if s > 0.0 && t > 0.0 && s + t < 1.0 {
                covered += 1;
                assert!((out.depth[i] - analytic).abs() < 1e-9, "pixel ({row}, {col}): {} vs {analytic}", out.depth[i]);
                assert_eq!((out.triangle[i], out.object[i], out.mask[i]), (0, 7, true));
            } else {
                assert_eq!((out.depth[i], out.triangle[i], out.object[i], out.mask[i]), (f64::INFINITY, -1, -1, false));
            }
        }
        assert!(covered >= 5);
        // Back-projected points lie on the plane.
        let points = out.points_in_camera(&VGA);
        assert_eq!(points.len() / 3, out.mask.iter().filter(|&&m| m).count());
        for p in points.chunks(3) {
            assert!((p[2] - (0.6 + 0.2 * p[0] - 0.1 * p[1])).abs() < 1e-12);
        }
    }

    #[test]
    fn shared_edges_and_vertices_on_pixel_centres_are_covered_exactly_once() {
        // fx = 128 and z = 1: grid vertices project exactly onto integer pixel centres, so many
        // centres lie exactly on edges and vertices.
        let camera = RasterCamera { fx: 128.0, fy: 128.0, cx: 40.0, cy: 30.0, width: 80, height: 60 };
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for jittered in [false, true] {
            let mut jitter = || if jittered { Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 0.0) / 128.0 } else { Vector3::zeros() };
            let (vertices, faces) = grid(12, Vector3::new(-36.0 / 128.0, -24.0 / 128.0, 1.0), Vector3::new(6.0 / 128.0, 0.0, 0.0), Vector3::new(0.0, 4.0 / 128.0, 0.0), &mut jitter);
            let counts = coverage_counts(&vertices, &faces, &camera, &RasterOptions::default());
            // The grid spans columns 4..=76 and rows 6..=54.
            for row in 0..60 {
                for col in 0..80 {
                    let c = counts[row * 80 + col];
                    let interior = (5..76).contains(&col) && (7..54).contains(&row);
                    if interior {
                        assert_eq!(c, 1, "pixel ({row}, {col}), jittered {jittered}");
                    } else {
                        assert!(c <= 1, "pixel ({row}, {col}) covered {c} times");
                    }
                }
            }
        }
    }

    fn assert_rows_and_columns_have_no_holes(mask: &[bool], width: usize, height: usize) {
        for row in 0..height {
            let cols: Vec<usize> = (0..width).filter(|&c| mask[row * width + c]).collect();
            if let (Some(first), Some(last)) = (cols.first(), cols.last()) {
                assert_eq!(cols.len(), last - first + 1, "hole in row {row}");
            }
        }
        for col in 0..width {
            let rows: Vec<usize> = (0..height).filter(|&r| mask[r * width + col]).collect();
            if let (Some(first), Some(last)) = (rows.first(), rows.last()) {
                assert_eq!(rows.len(), last - first + 1, "hole in column {col}");
            }
        }
    }

    #[test]
    fn closed_sphere_renders_without_cracks_and_with_exact_depth() {
        let centre = Vector3::new(0.01, -0.005, 0.3);
        let r = 0.05;
        let (vertices, faces) = crate::shapes::uv_sphere(centre, r, 30, 60);
        let culled = RasterOptions { cull_back_faces: true, ..Default::default() };
        for options in [RasterOptions::default(), culled] {
            let out = render(&vertices, &faces, None, &VGA, &options);
            assert_rows_and_columns_have_no_holes(&out.mask, 640, 480);
            let mut n_covered = 0;
            for row in 0..480 {
                for col in 0..640 {
                    let i = row * 640 + col;
                    let d = ray(&VGA, row, col).normalize();
                    let miss = (centre - d * centre.dot(&d)).norm();
                    if miss < 0.97 * r {
                        assert!(out.mask[i], "empty pixel ({row}, {col}) inside the silhouette");
                    }
                    if miss > r {
                        assert!(!out.mask[i], "pixel ({row}, {col}) outside the sphere is covered");
                    }
                    if out.mask[i] {
                        n_covered += 1;
                        let face = &faces[out.triangle[i] as usize];
                        let expected = ray_plane_depth(&vertices, face, &ray(&VGA, row, col));
                        assert!((out.depth[i] - expected).abs() < 1e-9);
                        // The visible surface is the front half.
                        assert!(out.depth[i] < centre.z);
                    }
                }
            }
            assert!(n_covered > 20_000);
            // Fill rule: with culling each pixel is covered by exactly one front face; without,
            // by one front and one back face.
            let counts = coverage_counts(&vertices, &faces, &VGA, &options);
            let per_pixel = if options.cull_back_faces { 1 } else { 2 };
            for (i, &c) in counts.iter().enumerate() {
                if out.mask[i] {
                    let (row, col) = (i / 640, i % 640);
                    let d = ray(&VGA, row, col).normalize();
                    if (centre - d * centre.dot(&d)).norm() < 0.97 * r {
                        assert_eq!(c, per_pixel, "pixel ({row}, {col})");
                    }
                }
            }
        }
    }

    #[test]
    fn closed_cube_renders_without_cracks() {
        // Seen obliquely, so three faces and their shared edges are visible.
        let rotation = nalgebra::Rotation3::from_euler_angles(0.5, 0.7, 0.2);
        let (vertices, faces) = cube(0.04, Vector3::zeros());
        let moved: Vec<f64> = vertices
            .chunks(3)
            .flat_map(|p| {
                let q = rotation * Vector3::new(p[0], p[1], p[2]) + Vector3::new(0.0, 0.0, 0.4);
                [q.x, q.y, q.z]
            })
            .collect();
        let culled = RasterOptions { cull_back_faces: true, ..Default::default() };
        let out = render(&moved, &faces, None, &VGA, &culled);
        assert_rows_and_columns_have_no_holes(&out.mask, 640, 480);
        let visible: std::collections::BTreeSet<i32> = out.triangle.iter().filter(|&&t| t >= 0).map(|&t| t / 2).collect();
        assert_eq!(visible.len(), 3, "three cube faces should be visible");
        for (i, &t) in out.triangle.iter().enumerate() {
            if t >= 0 {
                let expected = ray_plane_depth(&moved, &faces[t as usize], &ray(&VGA, i / 640, i % 640));
                assert!((out.depth[i] - expected).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn front_object_wins_whatever_the_face_order() {
        // A square at depth z spanning x/z, y/z ∈ [a0, a1].
        let quad = |z: f64, a0: f64, a1: f64| {
            [Vector3::new(a0, a0, 1.0), Vector3::new(a1, a0, 1.0), Vector3::new(a1, a1, 1.0), Vector3::new(a0, a1, 1.0)].map(|p| p * z)
        };
        let mut points = quad(0.5, -0.2, 0.15).to_vec();
        points.extend(quad(0.8, -0.1, 0.25));
        let vertices = flat(&points);
        let front = [[0, 1, 2], [0, 2, 3]];
        let back = [[4, 5, 6], [4, 6, 7]];
        for (faces, objects) in [([front, back].concat(), [1, 1, 2, 2]), ([back, front].concat(), [2, 2, 1, 1])] {
            let out = render(&vertices, &faces, Some(&objects), &VGA, &RasterOptions::default());
            // Centre: both overlap; the front (object 1, z = 0.5) wins.
            let centre = 240 * 640 + 320;
            assert_eq!(out.object[centre], 1);
            assert!((out.depth[centre] - 0.5).abs() < 1e-12);
            assert_eq!(objects[out.triangle[centre] as usize], 1);
            // At x/z = y/z = 0.2 only the back square.
            let only_back = ((0.2 * 600.0 + 239.5) as usize) * 640 + (0.2 * 600.0 + 319.5) as usize;
            assert_eq!(out.object[only_back], 2);
            assert!((out.depth[only_back] - 0.8).abs() < 1e-12);
            assert_eq!(out.object[0], -1);
        }
    }

    #[test]
    fn triangles_crossing_the_near_plane_are_clipped_not_dropped() {
        // A tessellated plane z = 0.25 + y, crossing near = 0.2 at y = −0.05, in view.
        let near = 0.2;
        let origin = Vector3::new(-1.0, -1.0, 0.25 - 1.0);
        let du = Vector3::new(0.25, 0.0, 0.0);
        let dv = Vector3::new(0.0, 0.25, 0.25);
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let mut jitter = || du * rng.random_range(-0.3..0.3) + dv * rng.random_range(-0.3..0.3);
        let (vertices, faces) = grid(8, origin, du, dv, &mut jitter);
        let options = RasterOptions { near_m: near, cull_back_faces: false };
        let out = render(&vertices, &faces, None, &VGA, &options);
        let counts = coverage_counts(&vertices, &faces, &VGA, &options);
        let mut n_checked = 0;
        for row in 0..480 {
            for col in 0..640 {
                let i = row * 640 + col;
                let d = ray(&VGA, row, col);
                // Ray–plane: z = 0.25 + z d_y.
                let z = 0.25 / (1.0 - d.y);
                let hit = d * z;
                let within = hit.x.abs() < 0.99 && hit.y.abs() < 0.99;
                if within && z > near + 1e-6 && z > 0.0 {
                    assert!(out.mask[i], "pixel ({row}, {col}) beyond the near plane is empty");
                    assert!((out.depth[i] - z).abs() < 1e-9);
                    assert_eq!(counts[i], 1, "pixel ({row}, {col})");
                    n_checked += 1;
                } else if z < near - 1e-6 && z > 0.0 {
                    assert!(!out.mask[i], "pixel ({row}, {col}) nearer than the near plane is covered");
                }
                if out.mask[i] {
                    assert!(out.depth[i] >= near - 1e-12);
                }
            }
        }
        assert!(n_checked > 10_000);
        assert!(out.mask.iter().any(|&m| !m), "part of the plane is cut away");
    }

    #[test]
    fn back_faces_are_culled_only_on_request() {
        // Normal (v1 − v0) × (v2 − v0) = +z: pointing away from the camera, a back face.
        let vertices = [-0.1, -0.1, 1.0, 0.1, -0.1, 1.0, -0.1, 0.1, 1.0];
        let culled = RasterOptions { cull_back_faces: true, ..Default::default() };
        let centre = 240 * 640 + 300;
        assert!(render(&vertices, &[[0, 1, 2]], None, &VGA, &RasterOptions::default()).mask[centre]);
        assert!(!render(&vertices, &[[0, 1, 2]], None, &VGA, &culled).mask.iter().any(|&m| m));
        assert!(render(&vertices, &[[0, 2, 1]], None, &VGA, &culled).mask[centre]);
    }

    #[test]
    fn render_is_identical_for_one_and_two_threads() {
        let (mut vertices, mut faces) = crate::shapes::uv_sphere(Vector3::new(0.0, 0.0, 0.3), 0.05, 30, 60);
        let (cube_vertices, cube_faces) = cube(0.05, Vector3::new(0.03, 0.02, 0.33));
        let offset = (vertices.len() / 3) as u32;
        vertices.extend(cube_vertices);
        faces.extend(cube_faces.iter().map(|f| f.map(|i| i + offset)));
        let objects: Vec<u32> = (0..faces.len()).map(|f| u32::from(f >= faces.len() - 12)).collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| render(&vertices, &faces, Some(&objects), &VGA, &RasterOptions::default()))
        };
        let (one, two) = (run(1), run(2));
        assert_eq!(one, two);
        assert!(one.object.contains(&0) && one.object.contains(&1));
    }

    #[test]
    fn rendering_into_reused_buffers_equals_a_fresh_render() {
        let (sphere_vertices, sphere_faces) = crate::shapes::uv_sphere(Vector3::new(0.0, 0.0, 0.3), 0.05, 12, 24);
        let (cube_vertices, cube_faces) = cube(0.03, Vector3::new(0.02, 0.0, 0.25));
        let small = RasterCamera { width: 320, height: 200, ..VGA };
        let mut out = render(&cube_vertices, &cube_faces, None, &VGA, &RasterOptions::default());
        for camera in [VGA, small, VGA] {
            rasterize_into(&sphere_vertices, &sphere_faces, None, &camera, &RasterOptions::default(), &mut out).unwrap();
            assert_eq!(out, render(&sphere_vertices, &sphere_faces, None, &camera, &RasterOptions::default()));
        }
        let before = out.clone();
        assert!(rasterize_into(&[f64::NAN; 3], &[], None, &VGA, &RasterOptions::default(), &mut out).is_err());
        assert_eq!(out, before);
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let vertices = [0.0, 0.0, 1.0, 1.0, 0.0, 1.0, 0.0, 1.0, 1.0];
        let ok = RasterOptions::default();
        let is_shape = |r: Result<DepthRender>| matches!(r, Err(ArmoError::Shape(_)));
        let is_value = |r: Result<DepthRender>| matches!(r, Err(ArmoError::Value(_)));
        assert!(is_shape(rasterize(&vertices[1..], &[[0, 1, 2]], None, &VGA, &ok)));
        assert!(is_shape(rasterize(&vertices, &[[0, 1, 3]], None, &VGA, &ok)));
        assert!(is_shape(rasterize(&vertices, &[[0, 1, 2]], Some(&[0, 1]), &VGA, &ok)));
        assert!(is_value(rasterize(&vertices, &[[0, 1, 2]], Some(&[u32::MAX]), &VGA, &ok)));
        assert!(is_value(rasterize(&[f64::NAN; 9], &[[0, 1, 2]], None, &VGA, &ok)));
        assert!(is_value(rasterize(&vertices, &[[0, 1, 2]], None, &RasterCamera { fx: 0.0, ..VGA }, &ok)));
        assert!(is_value(rasterize(&vertices, &[[0, 1, 2]], None, &RasterCamera { width: 0, ..VGA }, &ok)));
        assert!(is_value(rasterize(&vertices, &[[0, 1, 2]], None, &VGA, &RasterOptions { near_m: 0.0, ..ok })));
        // Degenerate and behind-the-camera faces are not errors: they cover nothing.
        let out = rasterize(&[0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, -1.0], &[[0, 1, 2], [0, 0, 0]], None, &VGA, &ok).unwrap();
        assert!(out.mask.iter().all(|&m| !m));
        let empty = rasterize(&[], &[], None, &VGA, &ok).unwrap();
        assert!(empty.depth.iter().all(|z| z.is_infinite()));
    }
}
