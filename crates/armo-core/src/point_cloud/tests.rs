use super::*;
use crate::error::ArmoError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_cloud(rng: &mut ChaCha8Rng, n: usize, n_duplicates: usize) -> Vec<f64> {
    let mut points: Vec<f64> = (0..n * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
    for _ in 0..n_duplicates {
        let (i, j) = (rng.random_range(0..n), rng.random_range(0..n));
        for a in 0..3 {
            points[3 * j + a] = points[3 * i + a];
        }
    }
    // a few points on a coarse lattice: many exact ties in distance
    for j in 0..n / 10 {
        for a in 0..3 {
            points[3 * j + a] = (rng.random_range(-3..3) as f64) * 0.25;
        }
    }
    points
}

fn brute_force(points: &[f64], q: &[f64], k: usize, exclude: Option<usize>) -> Vec<(f64, usize)> {
    let mut all: Vec<(f64, usize)> = points
        .chunks_exact(3)
        .enumerate()
        .filter(|(i, _)| Some(*i) != exclude)
        .map(|(i, p)| {
            let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
            (dx * dx + dy * dy + dz * dz, i)
        })
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    all.truncate(k);
    all
}

#[test]
fn knn_equals_brute_force_with_duplicates_and_ties() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for &(n, k) in &[(1usize, 1usize), (5, 3), (5, 9), (200, 1), (500, 8), (2000, 20)] {
        let points = random_cloud(&mut rng, n, n / 5);
        let tree = KdTree::new(&points).unwrap();
        let mut queries = random_cloud(&mut rng, 50, 0);
        queries.extend_from_slice(&points[..3 * n.min(20)]);
        let got = tree.knn(&queries, k).unwrap();
        assert_eq!(got.k, k.min(n));
        for (qi, q) in queries.chunks_exact(3).enumerate() {
            let want = brute_force(&points, q, k, None);
            let row = qi * got.k..(qi + 1) * got.k;
            let got_row: Vec<(f64, usize)> =
                got.sq_distances[row.clone()].iter().copied().zip(got.indices[row].iter().copied()).collect();
            assert_eq!(got_row, want, "n {n}, k {k}, query {qi}");
        }
    }
}

#[test]
fn knn_of_members_excludes_self_and_equals_brute_force() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let points = random_cloud(&mut rng, 800, 200);
    let tree = KdTree::new(&points).unwrap();
    let got = tree.knn_of_members(10).unwrap();
    for (i, q) in points.chunks_exact(3).enumerate() {
        let want = brute_force(&points, q, 10, Some(i));
        let got_row: Vec<(f64, usize)> =
            got.sq_distances[i * 10..i * 10 + 10].iter().copied().zip(got.indices[i * 10..i * 10 + 10].iter().copied()).collect();
        assert_eq!(got_row, want, "point {i}");
    }
}

#[test]
fn all_points_identical_is_exact() {
    let points: Vec<f64> = std::iter::repeat_n([0.5, -0.25, 2.0], 100).flatten().collect();
    let tree = KdTree::new(&points).unwrap();
    let got = tree.knn(&[0.5, -0.25, 2.0], 5).unwrap();
    assert_eq!(got.indices, vec![0, 1, 2, 3, 4]);
    assert!(got.sq_distances.iter().all(|&d| d == 0.0));
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    assert!(matches!(KdTree::new(&[0.0, 1.0]), Err(ArmoError::Shape(_))));
    assert!(matches!(KdTree::new(&[0.0, f64::NAN, 1.0]), Err(ArmoError::Value(_))));
    let tree = KdTree::new(&[0.0; 6]).unwrap();
    assert!(matches!(tree.knn(&[0.0; 3], 0), Err(ArmoError::Value(_))));
    assert!(matches!(tree.knn(&[0.0; 4], 1), Err(ArmoError::Shape(_))));
    let empty = KdTree::new(&[]).unwrap();
    assert!(matches!(empty.knn(&[0.0; 3], 1), Err(ArmoError::Shape(_))));
    assert_eq!(empty.knn(&[], 1).unwrap().indices.len(), 0);
    assert!(matches!(crop_box(&[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 1.0]), Err(ArmoError::Value(_))));
    assert!(matches!(voxel_downsample(&[0.0; 3], 0.0, None), Err(ArmoError::Value(_))));
    assert!(matches!(voxel_downsample(&[0.0; 3], 0.1, Some(0)), Err(ArmoError::Value(_))));
    let bad = OutlierOptions { std_ratio: Some(f64::NAN), ..Default::default() };
    assert!(matches!(statistical_outlier_inliers(&[0.0; 9], &bad), Err(ArmoError::Value(_))));
    let bad = OutlierOptions { k: 0, ..Default::default() };
    assert!(matches!(statistical_outlier_inliers(&[0.0; 9], &bad), Err(ArmoError::Value(_))));
    assert_eq!(statistical_outlier_inliers(&[], &OutlierOptions::default()).unwrap(), Vec::<usize>::new());
    assert_eq!(statistical_outlier_inliers(&[1.0; 3], &OutlierOptions::default()).unwrap(), vec![0]);
}

/// A dense cluster (Gaussian, σ = 1 cm) with sparse points planted far outside it.
fn cluster_with_outliers(rng: &mut ChaCha8Rng) -> (Vec<f64>, usize) {
    let mut points = Vec::new();
    for _ in 0..3000 {
        let mut s = [0.0; 3];
        for v in &mut s {
            // sum of uniforms: roughly Gaussian
            *v = (0..4).map(|_| rng.random_range(-0.01..0.01)).sum::<f64>();
        }
        points.extend(s);
    }
    let n_inliers = points.len() / 3;
    for _ in 0..30 {
        points.extend([0, 1, 2].map(|_| rng.random_range(0.2..0.5) * if rng.random_bool(0.5) { 1.0 } else { -1.0 }));
    }
    (points, n_inliers)
}

#[test]
fn outlier_removal_removes_planted_outliers_and_keeps_the_cluster() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (points, n_inliers) = cluster_with_outliers(&mut rng);
    let kept = statistical_outlier_inliers(&points, &OutlierOptions::default()).unwrap();
    assert!(kept.iter().all(|&i| i < n_inliers), "an outlier survived");
    assert!(kept.len() as f64 > 0.95 * n_inliers as f64, "kept only {} of {n_inliers}", kept.len());
    // the absolute test alone: 2 cm mean distance
    let absolute = OutlierOptions { std_ratio: None, max_mean_distance_m: Some(0.02), ..Default::default() };
    let kept = statistical_outlier_inliers(&points, &absolute).unwrap();
    assert!(kept.iter().all(|&i| i < n_inliers));
    assert!(kept.len() as f64 > 0.99 * n_inliers as f64);
    // mean distances match the brute force
    let means = mean_neighbour_distances(&points[..600], 5).unwrap();
    for (i, q) in points[..600].chunks_exact(3).enumerate() {
        let want = brute_force(&points[..600], q, 5, Some(i)).iter().map(|(d, _)| d.sqrt()).sum::<f64>() / 5.0;
        assert!((means[i] - want).abs() < 1e-15);
    }
}

#[test]
fn voxel_centroids_are_the_means_of_their_voxels() {
    // two voxels of 1 m at the cloud's origin (0, 0, 0)
    let points = [0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.2, 0.1, 0.9, 1.5, 0.0, 0.0, 1.9, 0.4, 0.2];
    let grid = voxel_downsample(&points, 1.0, None).unwrap();
    assert_eq!(grid.counts, vec![3, 2]);
    let want = [0.7 / 3.0, 0.2, 1.4 / 3.0, 1.7, 0.2, 0.1];
    for (g, w) in grid.centroids.iter().zip(want) {
        assert!((g - w).abs() < 1e-12, "{:?}", grid.centroids);
    }
    assert_eq!(grid.voxel_m, 1.0);
}

#[test]
fn voxel_bound_holds_and_grows_the_voxel() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let points: Vec<f64> = (0..20000 * 3).map(|_| rng.random_range(0.0..0.1)).collect();
    let free = voxel_downsample(&points, 0.002, None).unwrap();
    assert!(free.counts.len() > 5000);
    let bounded = voxel_downsample(&points, 0.002, Some(1000)).unwrap();
    assert!(bounded.counts.len() <= 1000 && bounded.counts.len() > 100, "{}", bounded.counts.len());
    assert!(bounded.voxel_m > 0.002);
    assert_eq!(bounded.counts.iter().sum::<usize>(), 20000);
}

#[test]
fn crop_keeps_the_closed_box() {
    let points = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0001, 0.5, 0.5, -0.5, 0.5, 0.5];
    assert_eq!(crop_box(&points, [0.0; 3], [1.0; 3]).unwrap(), vec![0, 1]);
    assert_eq!(gather_points(&points, &[1, 0]).unwrap(), vec![1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
    assert!(gather_points(&points, &[4]).is_err());
}

fn with_threads<T: Send>(n: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap().install(f)
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (points, _) = cluster_with_outliers(&mut rng);
    let queries = random_cloud(&mut rng, 1000, 0);
    let run = || {
        let tree = KdTree::new(&points).unwrap();
        (
            tree.knn(&queries, 7).unwrap(),
            tree.knn_of_members(7).unwrap(),
            mean_neighbour_distances(&points, 20).unwrap(),
            statistical_outlier_inliers(&points, &OutlierOptions::default()).unwrap(),
            voxel_downsample(&points, 0.001, Some(500)).unwrap(),
        )
    };
    let one = with_threads(1, run);
    let two = with_threads(2, run);
    assert_eq!(one.0, two.0);
    assert_eq!(one.1, two.1);
    assert_eq!(one.2.iter().map(|d| d.to_bits()).collect::<Vec<_>>(), two.2.iter().map(|d| d.to_bits()).collect::<Vec<_>>());
    assert_eq!(one.3, two.3);
    assert_eq!(one.4, two.4);
}
