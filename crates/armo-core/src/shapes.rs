//! Simple closed meshes (for scenes, tests and benchmarks).

use nalgebra::Vector3;

/// A UV sphere of radius `radius_m` centred at `centre_m`: the two poles and `rings − 1`
/// rings of `segments` vertices, `2 + (rings − 1) · segments` vertices and
/// `2 · segments · (rings − 1)` triangles, counter-clockwise seen from outside.
///
/// # Shapes
/// - returns `(N, 3)` flat vertices (metres) and `(F,)` faces
///
/// `rings` must be at least 2 and `segments` at least 3 (a smaller request is raised to that).
pub fn uv_sphere(centre_m: Vector3<f64>, radius_m: f64, rings: usize, segments: usize) -> (Vec<f64>, Vec<[u32; 3]>) {
    let (rings, segments) = (rings.max(2), segments.max(3));
    let mut points = vec![centre_m + Vector3::new(0.0, 0.0, radius_m)];
    for i in 1..rings {
        let theta = std::f64::consts::PI * i as f64 / rings as f64;
        for j in 0..segments {
            let phi = 2.0 * std::f64::consts::PI * j as f64 / segments as f64;
            points.push(centre_m + Vector3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()) * radius_m);
        }
    }
    points.push(centre_m - Vector3::new(0.0, 0.0, radius_m));
    let ring = |i: usize, j: usize| (1 + (i - 1) * segments + j % segments) as u32;
    let south = (points.len() - 1) as u32;
    let mut faces = Vec::with_capacity(2 * segments * (rings - 1));
    for j in 0..segments {
        faces.push([0, ring(1, j), ring(1, j + 1)]);
        faces.push([south, ring(rings - 1, j + 1), ring(rings - 1, j)]);
    }
    for i in 1..rings - 1 {
        for j in 0..segments {
            faces.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
            faces.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
        }
    }
    (points.iter().flat_map(|p| [p.x, p.y, p.z]).collect(), faces)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uv_sphere_is_closed_outward_and_on_its_radius() {
        let centre = Vector3::new(0.1, -0.2, 0.3);
        let (vertices, faces) = uv_sphere(centre, 0.05, 8, 12);
        let n = vertices.len() / 3;
        assert_eq!((n, faces.len()), (2 + 7 * 12, 2 * 12 * 7));
        let v = |i: u32| Vector3::new(vertices[3 * i as usize], vertices[3 * i as usize + 1], vertices[3 * i as usize + 2]);
        // Euler characteristic of a sphere, every edge in two faces, normals pointing outwards.
        let mut edges = std::collections::HashMap::new();
        for f in &faces {
            for k in 0..3 {
                let (a, b) = (f[k].min(f[(k + 1) % 3]), f[k].max(f[(k + 1) % 3]));
                *edges.entry((a, b)).or_insert(0) += 1;
            }
            let normal = (v(f[1]) - v(f[0])).cross(&(v(f[2]) - v(f[0])));
            assert!(normal.dot(&((v(f[0]) + v(f[1]) + v(f[2])) / 3.0 - centre)) > 0.0);
        }
        assert!(edges.values().all(|&c| c == 2));
        assert_eq!(n as i64 - edges.len() as i64 + faces.len() as i64, 2);
        assert!((0..n as u32).all(|i| ((v(i) - centre).norm() - 0.05).abs() < 1e-15));
    }
}
