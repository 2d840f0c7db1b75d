//! A k-d tree over `(P, 3)` points with exact k-nearest-neighbour queries.
//!
//! Built by recursive median splits on the axis of largest extent of each node's bounding box
//! (`select_nth_unstable_by` on `(coordinate, index)`, so the tree is a pure function of the
//! input), down to leaves of at most [`LEAF_SIZE`] points: O(P log P). Each node keeps the
//! bounding box of its points. A query descends the nearer child first and skips a node whose
//! box is farther (squared distance strictly greater) than the current k-th best; candidates
//! are ordered by `(squared distance, index)`, so the result equals the brute force exactly,
//! ties and duplicate points included.

use super::check_cloud;
use crate::error::{ArmoError, Result};
use rayon::prelude::*;

/// Most points in a leaf.
const LEAF_SIZE: usize = 12;
/// Query points per rayon task.
const QUERIES_PER_TASK: usize = 64;
/// Marks a leaf in [`Node::left`].
const LEAF: u32 = u32::MAX;

#[derive(Clone, Debug)]
struct Node {
    lo: [f64; 3],
    hi: [f64; 3],
    /// Range of this node's points in [`KdTree::points`].
    start: u32,
    end: u32,
    /// Children, or [`LEAF`].
    left: u32,
    right: u32,
}

/// The k nearest neighbours of each query point.
#[derive(Clone, Debug, PartialEq)]
pub struct Neighbours {
    /// Neighbours per query, `k` (the `k` given, capped at P).
    pub k: usize,
    /// `(Q, k)` row-major: indices into the tree's points, nearest first.
    pub indices: Vec<usize>,
    /// `(Q, k)` row-major: squared distances, m², ascending per row.
    pub sq_distances: Vec<f64>,
}

/// A k-d tree over a fixed point set (see the module docs).
#[derive(Clone, Debug)]
pub struct KdTree {
    /// Points in tree order.
    points: Vec<[f64; 3]>,
    /// Original index of each point in tree order.
    original: Vec<u32>,
    nodes: Vec<Node>,
}

#[inline]
fn sq_dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    dx * dx + dy * dy + dz * dz
}

#[inline]
fn box_sq_dist(q: &[f64; 3], lo: &[f64; 3], hi: &[f64; 3]) -> f64 {
    let mut d = 0.0;
    for a in 0..3 {
        let e = if q[a] < lo[a] {
            lo[a] - q[a]
        } else if q[a] > hi[a] {
            q[a] - hi[a]
        } else {
            0.0
        };
        d += e * e;
    }
    d
}

/// The best `k` candidates so far, sorted by `(sq distance, index)`.
struct Best {
    k: usize,
    items: Vec<(f64, u32)>,
}

impl Best {
    fn worst(&self) -> f64 {
        if self.items.len() < self.k {
            f64::INFINITY
        } else {
            self.items[self.k - 1].0
        }
    }

    fn offer(&mut self, d: f64, i: u32) {
        let full = self.items.len() == self.k;
        if full {
            let (wd, wi) = self.items[self.k - 1];
            if (d, i) >= (wd, wi) {
                return;
            }
        }
        let at = self.items.partition_point(|&(bd, bi)| (bd, bi) < (d, i));
        if full {
            self.items.pop();
        }
        self.items.insert(at, (d, i));
    }
}

impl KdTree {
    /// Builds the tree.
    ///
    /// # Shapes
    /// - `points`: `(P, 3)` flat, metres, any frame (queries use the same frame)
    ///
    /// # Errors
    /// [`ArmoError::Shape`] if `points` is not a multiple of 3 long or has 2^32 − 1 points or
    /// more; [`ArmoError::Value`] for a non-finite coordinate.
    pub fn new(points: &[f64]) -> Result<Self> {
        let n = check_cloud("points", points)?;
        let mut items: Vec<([f64; 3], u32)> =
            points.chunks_exact(3).enumerate().map(|(i, p)| ([p[0], p[1], p[2]], i as u32)).collect();
        let mut nodes = Vec::with_capacity(2 * n / LEAF_SIZE + 1);
        if n > 0 {
            build(&mut items, 0, &mut nodes);
        }
        let (points, original) = items.into_iter().unzip();
        Ok(Self { points, original, nodes })
    }

    /// Number of points P.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the tree holds no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The `k` nearest points of the tree to each query point (see the module docs), in
    /// parallel over queries. `k` is capped at P.
    ///
    /// # Shapes
    /// - `queries`: `(Q, 3)` flat, metres
    /// - returns `(Q, min(k, P))` indices and squared distances
    ///
    /// # Errors
    /// [`ArmoError::Value`] if `k` is 0 or a query coordinate is not finite;
    /// [`ArmoError::Shape`] for a bad `queries` length or queries against an empty tree.
    pub fn knn(&self, queries: &[f64], k: usize) -> Result<Neighbours> {
        let q = check_cloud("queries", queries)?;
        self.check_k(k, q)?;
        let k = k.min(self.len());
        let rows: Vec<Vec<(f64, u32)>> = queries
            .par_chunks(3 * QUERIES_PER_TASK)
            .flat_map_iter(|chunk| chunk.chunks_exact(3).map(|p| self.search(&[p[0], p[1], p[2]], k, None)))
            .collect();
        Ok(self.to_neighbours(rows, k))
    }

    /// The `k` nearest *other* tree points of every tree point (point `i` never lists
    /// itself, though a duplicate of it at distance 0 may appear), in the original order.
    /// `k` is capped at P − 1.
    ///
    /// # Errors
    /// [`ArmoError::Value`] if `k` is 0; [`ArmoError::Shape`] if the tree has fewer than 2
    /// points.
    pub fn knn_of_members(&self, k: usize) -> Result<Neighbours> {
        if k == 0 {
            return Err(ArmoError::Value("k must be at least 1".into()));
        }
        if self.len() < 2 {
            return Err(ArmoError::Shape(format!("a point needs other points to have neighbours; the cloud has {}", self.len())));
        }
        let k = k.min(self.len() - 1);
        // queries in tree order: consecutive queries are spatial neighbours (warm caches);
        // rows are scattered back to the original order afterwards
        let rows: Vec<Vec<(f64, u32)>> = self
            .points
            .par_chunks(QUERIES_PER_TASK)
            .enumerate()
            .flat_map_iter(|(c, chunk)| {
                let mut stack = Vec::with_capacity(64);
                chunk
                    .iter()
                    .enumerate()
                    .map(|(j, p)| {
                        let t = c * QUERIES_PER_TASK + j;
                        self.search_with(p, k, Some(self.original[t]), &mut stack)
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
        let mut ordered: Vec<Vec<(f64, u32)>> = vec![Vec::new(); rows.len()];
        for (t, row) in rows.into_iter().enumerate() {
            ordered[self.original[t] as usize] = row;
        }
        Ok(self.to_neighbours(ordered, k))
    }

    fn check_k(&self, k: usize, n_queries: usize) -> Result<()> {
        if k == 0 {
            return Err(ArmoError::Value("k must be at least 1".into()));
        }
        if self.is_empty() && n_queries > 0 {
            return Err(ArmoError::Shape("the tree has no points, so queries have no neighbours".into()));
        }
        Ok(())
    }

    fn to_neighbours(&self, rows: Vec<Vec<(f64, u32)>>, k: usize) -> Neighbours {
        let mut indices = Vec::with_capacity(rows.len() * k);
        let mut sq_distances = Vec::with_capacity(rows.len() * k);
        for row in rows {
            for (d, i) in row {
                indices.push(i as usize);
                sq_distances.push(d);
            }
        }
        Neighbours { k, indices, sq_distances }
    }

    /// Exact search; `exclude` is an original index to skip.
    fn search(&self, q: &[f64; 3], k: usize, exclude: Option<u32>) -> Vec<(f64, u32)> {
        self.search_with(q, k, exclude, &mut Vec::with_capacity(64))
    }

    /// [`Self::search`] with a caller's stack of (node, lower bound) (reused between queries).
    fn search_with(&self, q: &[f64; 3], k: usize, exclude: Option<u32>, stack: &mut Vec<(u32, f64)>) -> Vec<(f64, u32)> {
        let mut best = Best { k, items: Vec::with_capacity(k + 1) };
        stack.clear();
        stack.push((0, box_sq_dist(q, &self.nodes[0].lo, &self.nodes[0].hi)));
        while let Some((id, bound)) = stack.pop() {
            if bound > best.worst() {
                continue;
            }
            let node = &self.nodes[id as usize];
            if node.left == LEAF {
                let mut worst = best.worst();
                for t in node.start as usize..node.end as usize {
                    let d = sq_dist(q, &self.points[t]);
                    // Farther than the k-th best cannot enter (equal may, by index).
                    if d > worst {
                        continue;
                    }
                    let o = self.original[t];
                    if Some(o) != exclude {
                        best.offer(d, o);
                        worst = best.worst();
                    }
                }
                continue;
            }
            let (l, r) = (&self.nodes[node.left as usize], &self.nodes[node.right as usize]);
            let (dl, dr) = (box_sq_dist(q, &l.lo, &l.hi), box_sq_dist(q, &r.lo, &r.hi));
            let worst = best.worst();
            // Push the farther first so the nearer is visited first; skip boxes beyond the k-th best.
            let (near, far) = if dl <= dr { ((node.left, dl), (node.right, dr)) } else { ((node.right, dr), (node.left, dl)) };
            if far.1 <= worst {
                stack.push(far);
            }
            if near.1 <= worst {
                stack.push(near);
            }
        }
        best.items
    }
}

/// Builds the subtree over `items` (which start at `offset` in the tree order); returns its
/// node id. Recursion depth is about log2(P / LEAF_SIZE).
fn build(items: &mut [([f64; 3], u32)], offset: usize, nodes: &mut Vec<Node>) -> u32 {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (p, _) in items.iter() {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let id = nodes.len() as u32;
    nodes.push(Node { lo, hi, start: offset as u32, end: (offset + items.len()) as u32, left: LEAF, right: LEAF });
    let extent = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    if items.len() <= LEAF_SIZE || extent.iter().all(|&e| e == 0.0) {
        return id;
    }
    let axis = if extent[0] >= extent[1] && extent[0] >= extent[2] {
        0
    } else if extent[1] >= extent[2] {
        1
    } else {
        2
    };
    let mid = items.len() / 2;
    items.select_nth_unstable_by(mid, |a, b| a.0[axis].total_cmp(&b.0[axis]).then(a.1.cmp(&b.1)));
    let (left_items, right_items) = items.split_at_mut(mid);
    let left = build(left_items, offset, nodes);
    let right = build(right_items, offset + mid, nodes);
    nodes[id as usize].left = left;
    nodes[id as usize].right = right;
    id
}
