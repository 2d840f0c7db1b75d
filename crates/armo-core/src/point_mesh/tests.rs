use super::*;
use crate::shapes::uv_sphere;
use crate::error::ArmoError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn v(p: [f64; 3]) -> Vector3<f64> {
    Vector3::new(p[0], p[1], p[2])
}


/// Random triangle soup in the unit cube, with degenerate faces mixed in: repeated indices,
/// collinear corners, all corners equal.
fn random_mesh_with_degenerates(rng: &mut ChaCha8Rng, n_vertices: usize, n_faces: usize) -> (Vec<f64>, Vec<[u32; 3]>) {
    let mut vertices: Vec<f64> = (0..n_vertices * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
    let n = n_vertices as u32;
    let mut faces: Vec<[u32; 3]> =
        (0..n_faces).map(|_| [rng.random_range(0..n), rng.random_range(0..n), rng.random_range(0..n)]).collect();
    // Repeated vertices.
    faces.push([0, 0, 1]);
    faces.push([2, 3, 2]);
    faces.push([4, 4, 4]);
    // Collinear corners: vertex c on the line through a and b (inside and beyond the segment).
    for (t, c) in [(0.3, n_vertices - 1), (1.7, n_vertices - 2)] {
        for k in 0..3 {
            vertices[3 * c + k] = vertices[15 + k] + t * (vertices[18 + k] - vertices[15 + k]);
        }
        faces.push([5, 6, c as u32]);
    }
    (vertices, faces)
}

/// Points inside, outside, far from the mesh, and exactly on its vertices, edges and faces.
fn probe_points(rng: &mut ChaCha8Rng, vertices: &[f64], faces: &[[u32; 3]], n_random: usize) -> Vec<f64> {
    let mut points = Vec::new();
    for _ in 0..n_random {
        points.extend((0..3).map(|_| rng.random_range(-1.5..1.5)));
    }
    for _ in 0..10 {
        points.extend((0..3).map(|_| rng.random_range(-100.0..100.0)));
    }
    for f in faces.iter().step_by(7) {
        let corner = |m: usize| v([vertices[3 * f[m] as usize], vertices[3 * f[m] as usize + 1], vertices[3 * f[m] as usize + 2]]);
        let (a, b, c) = (corner(0), corner(1), corner(2));
        let (s, t): (f64, f64) = (rng.random(), rng.random());
        let (s, t) = if s + t > 1.0 { (1.0 - s, 1.0 - t) } else { (s, t) };
        for p in [a, (a + b) * 0.5, b + (c - b) * t, a + (b - a) * s + (c - a) * t] {
            points.extend(p.iter());
        }
    }
    points
}

/// Independent reference: the plane projection if it falls inside, else the best of the
/// three clamped segment projections.
fn reference_sq_distance(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>, c: &Vector3<f64>) -> f64 {
    let segment = |a: &Vector3<f64>, b: &Vector3<f64>| {
        let ab = b - a;
        let t = if ab.norm_squared() > 0.0 { ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0) } else { 0.0 };
        (p - (a + ab * t)).norm_squared()
    };
    let mut best = segment(a, b).min(segment(b, c)).min(segment(c, a));
    let (e0, e1) = (b - a, c - a);
    let (g00, g01, g11) = (e0.dot(&e0), e0.dot(&e1), e1.dot(&e1));
    let det = g00 * g11 - g01 * g01;
    if det > 1e-12 * g00 * g11 {
        let (r0, r1) = (e0.dot(&(p - a)), e1.dot(&(p - a)));
        let s = (g11 * r0 - g01 * r1) / det;
        let t = (g00 * r1 - g01 * r0) / det;
        if s >= 0.0 && t >= 0.0 && s + t <= 1.0 {
            best = best.min((p - (a + e0 * s + e1 * t)).norm_squared());
        }
    }
    best
}

#[test]
fn closest_point_on_triangle_matches_independent_reference_including_degenerates() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let random = |rng: &mut ChaCha8Rng| v([rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]);
    for case in 0..20_000 {
        let a = random(&mut rng);
        let mut b = random(&mut rng);
        let mut c = random(&mut rng);
        match case % 5 {
            1 => b = a,                         // repeated vertex
            2 => c = a + (b - a) * 0.4,         // collinear, inside
            3 => c = a + (b - a) * -0.8,        // collinear, outside the segment
            4 if case % 10 == 4 => (b, c) = (a, a), // a single point
            _ => {}
        }
        let p = random(&mut rng) * 2.0;
        let proj = closest_point_on_triangle(&p, &a, &b, &c);
        let reference = reference_sq_distance(&p, &a, &b, &c);
        assert!((proj.sq_distance - reference).abs() <= 1e-12 * reference.max(1e-3), "case {case}: {proj:?} vs {reference}");
        let [b0, b1, b2] = proj.barycentric;
        assert!(proj.barycentric.iter().all(|&x| (0.0..=1.0).contains(&x)), "case {case}: {proj:?}");
        assert!((b0 + b1 + b2 - 1.0).abs() < 1e-14);
        assert!((a * b0 + b * b1 + c * b2 - proj.point).norm() < 1e-14);
        assert!(((p - proj.point).norm_squared() - proj.sq_distance).abs() < 1e-15);
    }
}

#[test]
fn closest_point_on_triangle_regions_have_the_analytic_answer() {
    let (a, b, c) = (Vector3::zeros(), Vector3::x(), Vector3::y());
    let cases: [([f64; 3], [f64; 3], f64); 7] = [
        ([0.2, 0.3, -0.5], [0.5, 0.2, 0.3], 0.25),   // face
        ([-1.0, -1.0, 0.0], [1.0, 0.0, 0.0], 2.0),   // vertex a
        ([2.0, -0.5, 0.0], [0.0, 1.0, 0.0], 1.25),   // vertex b
        ([-0.1, 3.0, 0.0], [0.0, 0.0, 1.0], 4.01),   // vertex c
        ([0.5, -2.0, 1.0], [0.5, 0.5, 0.0], 5.0),    // edge ab
        ([-3.0, 0.25, 0.0], [0.75, 0.0, 0.25], 9.0), // edge ca
        ([1.0, 1.0, 0.0], [0.0, 0.5, 0.5], 0.5),     // edge bc
    ];
    for (p, bary, sq) in cases {
        let proj = closest_point_on_triangle(&v(p), &a, &b, &c);
        for (got, want) in proj.barycentric.iter().zip(bary) {
            assert!((got - want).abs() < 1e-15, "{p:?}: {proj:?}");
        }
        assert!((proj.sq_distance - sq).abs() < 1e-14, "{p:?}: {proj:?}");
    }
}

fn assert_bvh_matches_brute_force(mesh: &MeshBvh, points: &[f64]) {
    let nearest = mesh.query(points).unwrap();
    assert_eq!(nearest.len(), points.len() / 3);
    for (p, n) in points.chunks_exact(3).zip(&nearest) {
        let brute = mesh.nearest_brute_force(&point_at(p)).unwrap();
        assert!((n.sq_distance - brute.sq_distance).abs() <= 1e-12, "{p:?}: bvh {n:?} vs brute force {brute:?}");
        let face = mesh.faces()[n.triangle as usize];
        let q: Vector3<f64> = face.iter().zip(&n.barycentric).map(|(&i, &b)| mesh.vertices()[i as usize] * b).sum();
        assert!((q - n.point).norm() < 1e-13);
    }
}

#[test]
fn bvh_query_equals_brute_force_on_random_meshes_with_degenerate_triangles() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for (n_vertices, n_faces) in [(3, 1), (8, 2), (30, 50), (200, 400)] {
        let (vertices, faces) = random_mesh_with_degenerates(&mut rng, n_vertices.max(8), n_faces);
        let mesh = MeshBvh::new(&vertices, &faces).unwrap();
        let points = probe_points(&mut rng, &vertices, &faces, 300);
        assert_bvh_matches_brute_force(&mesh, &points);
    }
}

#[test]
fn bvh_query_equals_brute_force_on_a_sphere_inside_outside_and_on_it() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (vertices, faces) = sphere(16, 30, 0.02);
    let mesh = MeshBvh::new(&vertices, &faces).unwrap();
    let mut points = probe_points(&mut rng, &vertices, &faces, 0);
    points.extend((0..600).map(|_| rng.random_range(-0.03..0.03)));
    points.extend(&vertices); // exactly on the vertices
    assert_bvh_matches_brute_force(&mesh, &points);
    // Points exactly on the surface are at distance 0.
    for n in mesh.query(&vertices).unwrap() {
        assert!(n.sq_distance < 1e-30);
    }
}

#[test]
fn refitted_bvh_is_exact_after_the_vertices_move() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (vertices, faces) = sphere(10, 20, 1.0);
    let mut mesh = MeshBvh::new(&vertices, &faces).unwrap();
    for step in 0..4 {
        let moved: Vec<f64> = vertices.iter().map(|x| x * (1.0 + 0.3 * step as f64) + rng.random_range(-0.2..0.2)).collect();
        mesh.update_vertices(&moved).unwrap();
        let points: Vec<f64> = (0..900).map(|_| rng.random_range(-2.5..2.5)).collect();
        assert_bvh_matches_brute_force(&mesh, &points);
        let fresh = MeshBvh::new(&moved, &faces).unwrap();
        for (a, b) in mesh.query(&points).unwrap().iter().zip(fresh.query(&points).unwrap()) {
            assert!((a.sq_distance - b.sq_distance).abs() <= 1e-12);
        }
    }
    mesh.rebuild();
    let points: Vec<f64> = (0..300).map(|_| rng.random_range(-2.0..2.0)).collect();
    assert_bvh_matches_brute_force(&mesh, &points);
}

#[test]
fn cached_requery_is_exact_on_same_vertices_and_an_upper_bound_after_motion() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (vertices, faces) = sphere(12, 24, 1.0);
    let mut mesh = MeshBvh::new(&vertices, &faces).unwrap();
    let points: Vec<f64> = (0..600).map(|_| rng.random_range(-1.5..1.5)).collect();
    let exact = mesh.query(&points).unwrap();
    let triangles: Vec<u32> = exact.iter().map(|n| n.triangle).collect();
    assert_eq!(mesh.requery_cached(&points, &triangles).unwrap(), exact);
    let moved: Vec<f64> = vertices.iter().map(|x| x + rng.random_range(-0.02..0.02)).collect();
    mesh.update_vertices(&moved).unwrap();
    let cached = mesh.requery_cached(&points, &triangles).unwrap();
    let fresh = mesh.query(&points).unwrap();
    let mut changed = 0;
    for (c, f) in cached.iter().zip(&fresh) {
        assert!(c.sq_distance >= f.sq_distance - 1e-15);
        changed += usize::from(c.triangle != f.triangle);
    }
    assert!(changed > 0, "the motion should move some nearest triangles");
}

fn loss_at(vertices: &[f64], faces: &[[u32; 3]], points: &[f64]) -> f64 {
    point_cloud_loss_and_vjp(vertices, faces, points).unwrap().loss
}

#[test]
fn loss_gradient_matches_central_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let (vertices, faces) = sphere(6, 10, 1.0);
    let vertices: Vec<f64> = vertices.iter().map(|x| x + rng.random_range(-0.05..0.05)).collect();
    let points: Vec<f64> = (0..120).map(|_| rng.random_range(-1.4..1.4)).collect();
    let result = point_cloud_loss_and_vjp(&vertices, &faces, &points).unwrap();
    let h = 1e-6;
    let mut fd = vec![0.0; vertices.len()];
    for i in 0..vertices.len() {
        let mut plus = vertices.clone();
        let mut minus = vertices.clone();
        plus[i] += h;
        minus[i] -= h;
        fd[i] = (loss_at(&plus, &faces, &points) - loss_at(&minus, &faces, &points)) / (2.0 * h);
    }
    let diff: f64 = fd.iter().zip(&result.d_vertices).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
    let norm: f64 = result.d_vertices.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!(norm > 1e-3);
    assert!(diff / norm < 1e-6, "relative error {}", diff / norm);
    for (i, (a, b)) in fd.iter().zip(&result.d_vertices).enumerate() {
        assert!((a - b).abs() <= 1e-6 * norm, "component {i}: fd {a} vs analytic {b}");
    }
    // Per-point distances agree with the loss.
    let mean = result.sq_distances.iter().sum::<f64>() / result.sq_distances.len() as f64;
    assert!((mean - result.loss).abs() < 1e-15);
}

#[test]
fn cached_loss_gradient_matches_finite_differences_of_the_cached_loss() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (vertices, faces) = sphere(5, 8, 1.0);
    let points: Vec<f64> = (0..60).map(|_| rng.random_range(-1.3..1.3)).collect();
    let mesh = MeshBvh::new(&vertices, &faces).unwrap();
    let triangles: Vec<u32> = mesh.query(&points).unwrap().iter().map(|n| n.triangle).collect();
    let moved: Vec<f64> = vertices.iter().map(|x| x + rng.random_range(-0.05..0.05)).collect();
    let cached_loss = |vs: &[f64]| {
        let m = MeshBvh::new(vs, &faces).unwrap();
        m.point_cloud_loss_and_vjp(&points, NearestSearch::Cached(&triangles)).unwrap()
    };
    let result = cached_loss(&moved);
    let h = 1e-6;
    let mut max_err: f64 = 0.0;
    for i in 0..moved.len() {
        let mut plus = moved.clone();
        let mut minus = moved.clone();
        plus[i] += h;
        minus[i] -= h;
        let fd = (cached_loss(&plus).loss - cached_loss(&minus).loss) / (2.0 * h);
        max_err = max_err.max((fd - result.d_vertices[i]).abs());
    }
    let norm: f64 = result.d_vertices.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!(max_err < 1e-6 * norm, "max error {max_err}, gradient norm {norm}");
}

#[test]
fn loss_and_gradient_are_identical_for_one_and_two_threads() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let (vertices, faces) = sphere(30, 60, 0.02);
    let points: Vec<f64> = (0..3 * 2000).map(|_| rng.random_range(-0.03..0.03)).collect();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| point_cloud_loss_and_vjp(&vertices, &faces, &points).unwrap())
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.loss.to_bits(), two.loss.to_bits());
    assert!(one.d_vertices.iter().zip(&two.d_vertices).all(|(a, b)| a.to_bits() == b.to_bits()));
    assert_eq!(one, two);
}

#[test]
fn empty_cloud_gives_zero_loss_and_zero_gradient() {
    let (vertices, faces) = sphere(4, 6, 1.0);
    let result = point_cloud_loss_and_vjp(&vertices, &faces, &[]).unwrap();
    assert_eq!(result.loss, 0.0);
    assert_eq!(result.d_vertices, vec![0.0; vertices.len()]);
    assert!(result.sq_distances.is_empty() && result.nearest.is_empty());
    // Also for a mesh without faces.
    assert_eq!(point_cloud_loss_and_vjp(&vertices, &[], &[]).unwrap().loss, 0.0);
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let (vertices, faces) = sphere(4, 6, 1.0);
    let shape = |r: Result<PointCloudLoss>| matches!(r, Err(ArmoError::Shape(_)));
    let value = |r: Result<PointCloudLoss>| matches!(r, Err(ArmoError::Value(_)));
    assert!(shape(point_cloud_loss_and_vjp(&vertices[1..], &faces, &[0.0; 3])));
    assert!(shape(point_cloud_loss_and_vjp(&vertices, &faces, &[0.0; 4])));
    assert!(shape(point_cloud_loss_and_vjp(&vertices, &[[0, 1, 999]], &[0.0; 3])));
    assert!(shape(point_cloud_loss_and_vjp(&vertices, &[], &[0.0; 3])));
    assert!(value(point_cloud_loss_and_vjp(&vertices, &faces, &[0.0, f64::NAN, 0.0])));
    let mut bad = vertices.clone();
    bad[4] = f64::INFINITY;
    assert!(value(point_cloud_loss_and_vjp(&bad, &faces, &[0.0; 3])));
    let mut mesh = MeshBvh::new(&vertices, &faces).unwrap();
    assert!(matches!(mesh.requery_cached(&[0.0; 3], &[99_999]), Err(ArmoError::Shape(_))));
    assert!(matches!(mesh.requery_cached(&[0.0; 6], &[0]), Err(ArmoError::Shape(_))));
    assert!(matches!(mesh.update_vertices(&vertices[3..]), Err(ArmoError::Shape(_))));
    assert!(matches!(mesh.update_vertices(&bad), Err(ArmoError::Value(_))));
    // The mesh is unchanged by the failed updates.
    assert_eq!(mesh.vertices().len() * 3, vertices.len());
    assert!(mesh.vertices().iter().all(|p| p.iter().all(|x| x.is_finite())));
}

#[test]
fn tiny_meshes_of_one_and_two_faces_refit_correctly() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for faces in [vec![[0, 1, 2]], vec![[0, 1, 2], [1, 3, 2]], vec![[0, 1, 2], [1, 3, 2], [0, 3, 1]]] {
        let vertices: Vec<f64> = (0..12).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut mesh = MeshBvh::new(&vertices, &faces).unwrap();
        let points: Vec<f64> = (0..300).map(|_| rng.random_range(-3.0..3.0)).collect();
        assert_bvh_matches_brute_force(&mesh, &points);
        let moved: Vec<f64> = vertices.iter().map(|x| x + 5.0 + rng.random_range(-1.0..1.0)).collect();
        mesh.update_vertices(&moved).unwrap();
        assert_bvh_matches_brute_force(&mesh, &points);
    }
}

#[test]
fn hinted_queries_equal_brute_force_whatever_the_hints() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (vertices, faces) = random_mesh_with_degenerates(&mut rng, 200, 400);
    let mesh = MeshBvh::new(&vertices, &faces).unwrap();
    let points = probe_points(&mut rng, &vertices, &faces, 300);
    // Good hints (the true nearest faces) and bad ones (random faces) give the same distances.
    let good: Vec<u32> = mesh.query(&points).unwrap().iter().map(|n| n.triangle).collect();
    let bad: Vec<u32> = good.iter().map(|_| rng.random_range(0..faces.len() as u32)).collect();
    for hints in [&good, &bad] {
        for (p, n) in points.chunks_exact(3).zip(mesh.query_from_hints(&points, hints).unwrap()) {
            let brute = mesh.nearest_brute_force(&Vector3::new(p[0], p[1], p[2])).unwrap();
            assert!((n.sq_distance - brute.sq_distance).abs() <= 1e-12, "{} vs {}", n.sq_distance, brute.sq_distance);
        }
    }
}

#[test]
fn exact_queries_are_refused_after_moving_vertices_without_a_refit() {
    let (vertices, faces) = sphere(6, 8, 1.0);
    let mut mesh = MeshBvh::new(&vertices, &faces).unwrap();
    let moved: Vec<f64> = vertices.iter().map(|x| x * 2.0).collect();
    mesh.move_vertices(&moved).unwrap();
    let err = mesh.query(&[0.0, 0.0, 3.0]).unwrap_err();
    assert!(err.to_string().contains("update_vertices"), "{err}");
    assert!(mesh.requery_cached(&[0.0, 0.0, 3.0], &[0]).is_ok());
    mesh.update_vertices(&moved).unwrap();
    assert!(mesh.query(&[0.0, 0.0, 3.0]).is_ok());
}

/// A UV sphere of radius `r` at the origin.
fn sphere(rings: usize, segments: usize, r: f64) -> (Vec<f64>, Vec<[u32; 3]>) {
    uv_sphere(Vector3::zeros(), r, rings, segments)
}
