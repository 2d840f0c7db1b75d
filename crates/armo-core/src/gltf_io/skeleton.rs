//! The kinematic tree of a skin: joint names, parents (the nearest ancestor node that is a
//! joint), a stable root-first order, and the rest rotations and offsets from the inverse bind
//! matrices.

use super::accessor::{component_name, read_accessor, type_name};
use super::FileContext;
use crate::error::Result;
use crate::rotation::log_so3;
use gltf::accessor::{DataType, Dimensions};
use nalgebra::{Matrix3, Matrix4, Vector3};
use std::collections::BTreeSet;

/// Largest deviation of `RᵀR` from the identity accepted for a rigid inverse bind matrix
/// (float32 files carry rounding noise of about 1e-7).
const RIGID_TOLERANCE: f64 = 1e-4;

/// The skeleton of a skin, in armo's joint order.
pub(crate) struct Skeleton {
    /// Joint names, `(J,)`.
    pub(crate) names: Vec<String>,
    /// Parents, `(J,)`.
    pub(crate) parents: Vec<Option<usize>>,
    /// θ*_j, `(J,)`.
    pub(crate) rest_rotvecs: Vec<Vector3<f64>>,
    /// J*_j, `(J,)`.
    pub(crate) rest_offsets: Vec<Vector3<f64>>,
    /// For each joint of `skin.joints` (file order), its armo index.
    pub(crate) armo_from_skin: Vec<usize>,
}

/// The name armo gives a node: its own, or `node_<index>` when it has none.
pub(crate) fn node_name(node: &gltf::Node) -> String {
    node.name().map(str::to_owned).unwrap_or_else(|| format!("node_{}", node.index()))
}

/// The parent node of every node, from the `children` lists; errors where a node has two.
fn node_parents(document: &gltf::Document, ctx: &FileContext) -> Result<Vec<Option<usize>>> {
    let n_nodes = document.nodes().len();
    let mut parent: Vec<Option<usize>> = vec![None; n_nodes];
    for node in document.nodes() {
        for child in node.children() {
            let c = child.index();
            if let Some(p) = parent[c] {
                return Err(ctx.error(format!(
                    "node {c} ({}) is a child of both node {p} and node {} ({}); glTF nodes must form \
                     trees (each node at most one parent)",
                    node_name(&child),
                    node.index(),
                    node_name(&node)
                )));
            }
            parent[c] = Some(node.index());
        }
    }
    Ok(parent)
}

/// The nearest ancestor of each of `joint_nodes` that is a joint (as a skin joint index), or an
/// error naming the nodes of a cycle. Each node's answer is found once and reused (the nearest
/// joint above `n` is its parent when that is a joint, else the parent's answer), so deep chains
/// cost time linear in the number of nodes; every chain is still walked to the top, so a cycle
/// is found even when it runs through joints only.
fn joint_parents(
    joint_nodes: &[usize],
    node_parent: &[Option<usize>],
    skin_index_of_node: &[Option<usize>],
    names: &dyn Fn(usize) -> String,
    ctx: &FileContext,
) -> Result<Vec<Option<usize>>> {
    let mut nearest_above: Vec<Option<Option<usize>>> = vec![None; node_parent.len()];
    let mut on_a_walk = vec![false; node_parent.len()];
    for &start in joint_nodes {
        // Up from `start` through nodes not yet answered, child first.
        let mut path = Vec::new();
        let mut current = start;
        let mut known_top = None;
        while nearest_above[current].is_none() {
            if on_a_walk[current] {
                // `current` is on this walk already: parent to child, current, then back down to it.
                let first = path.iter().position(|&n| n == current).unwrap_or(0);
                let mut cycle: Vec<String> = vec![names(current)];
                cycle.extend(path[first..].iter().rev().map(|&n| names(n)));
                return Err(ctx.error(format!(
                    "the node hierarchy has a cycle: {} (each node lists the next \
                     among its \"children\"); glTF nodes must form trees",
                    cycle.join(" -> ")
                )));
            }
            on_a_walk[current] = true;
            path.push(current);
            match node_parent[current] {
                Some(p) => current = p,
                None => break,
            }
        }
        if nearest_above[current].is_some() {
            known_top = Some(current);
        }
        // Answer the walked nodes top down.
        let mut above: Option<usize> = known_top.and_then(|top| skin_index_of_node[top].or(nearest_above[top].flatten()));
        for (i, &n) in path.iter().enumerate().rev() {
            let answer = if i + 1 == path.len() && known_top.is_none() { None } else { above };
            nearest_above[n] = Some(answer);
            above = skin_index_of_node[n].or(answer);
        }
    }
    Ok(joint_nodes.iter().map(|&n| nearest_above[n].flatten()).collect())
}

/// Checks that an inverse bind matrix is finite and rigid; returns `G*_j = IBM^{-1}` as
/// (rotation, translation).
fn rest_transform_from_ibm(
    ibm: &Matrix4<f64>,
    joint: &str,
    ctx: &FileContext,
) -> Result<(Matrix3<f64>, Vector3<f64>)> {
    if !ibm.iter().all(|x| x.is_finite()) {
        return Err(ctx.error(format!(
            "the inverse bind matrix of joint {joint:?} contains NaN or infinity: {:?}",
            ibm.as_slice()
        )));
    }
    let r: Matrix3<f64> = ibm.fixed_view::<3, 3>(0, 0).into_owned();
    let t: Vector3<f64> = ibm.fixed_view::<3, 1>(0, 3).into_owned();
    let bottom = [ibm[(3, 0)], ibm[(3, 1)], ibm[(3, 2)], ibm[(3, 3)]];
    let bottom_ok = (bottom[0].abs() + bottom[1].abs() + bottom[2].abs() + (bottom[3] - 1.0).abs()) < 1e-6;
    let deviation = (r.transpose() * r - Matrix3::identity()).abs().max();
    if !bottom_ok || deviation > RIGID_TOLERANCE || r.determinant() <= 0.0 {
        let scales: Vec<String> = (0..3).map(|c| format!("{:.6}", r.column(c).norm())).collect();
        return Err(ctx.error(format!(
            "the inverse bind matrix of joint {joint:?} is not rigid (axis lengths {}, determinant \
             {:.6}, bottom row {bottom:?}); armo needs rotation + translation only, in metres: \
             apply scale to the mesh and armature before exporting (Blender: Object > Apply > \
             All Transforms)",
            scales.join(", "),
            r.determinant()
        )));
    }
    // G* = IBM^{-1} = [Rᵀ | −Rᵀ t].
    let rt = r.transpose();
    // `+ 0.0` turns -0.0 into 0.0.
    Ok((rt, -(rt * t) + Vector3::zeros()))
}

/// Reads the skeleton of `skin`: tree, order and rest transforms.
pub(crate) fn read_skeleton(
    document: &gltf::Document,
    skin: &gltf::Skin,
    buffers: &[Vec<u8>],
    ctx: &FileContext,
) -> Result<Skeleton> {
    let joints: Vec<gltf::Node> = skin.joints().collect();
    let n_joints = joints.len();
    if n_joints == 0 {
        return Err(ctx.error(format!("skin {} has no joints; armo needs at least one", skin.index())));
    }
    let n_nodes = document.nodes().len();
    let all_names: Vec<String> = document.nodes().map(|n| node_name(&n)).collect();
    let names_of = |n: usize| all_names.get(n).cloned().unwrap_or_else(|| format!("node_{n}"));
    let mut skin_index_of_node: Vec<Option<usize>> = vec![None; n_nodes];
    for (s, node) in joints.iter().enumerate() {
        if let Some(first) = skin_index_of_node[node.index()] {
            return Err(ctx.error(format!(
                "skin {} lists node {} ({}) twice, as joints {first} and {s}; each joint must be \
                 listed once",
                skin.index(),
                node.index(),
                names_of(node.index())
            )));
        }
        skin_index_of_node[node.index()] = Some(s);
    }
    let skin_names: Vec<String> = joints.iter().map(node_name).collect();
    for (s, name) in skin_names.iter().enumerate() {
        if let Some(first) = skin_names[..s].iter().position(|n| n == name) {
            return Err(ctx.error(format!(
                "joints {first} and {s} of skin {} are both named {name:?}; armo needs unique \
                 joint names (rename one of the nodes)",
                skin.index()
            )));
        }
    }

    let node_parent = node_parents(document, ctx)?;
    let joint_nodes: Vec<usize> = joints.iter().map(|node| node.index()).collect();
    let skin_parent = joint_parents(&joint_nodes, &node_parent, &skin_index_of_node, &names_of, ctx)?;
    let roots: Vec<usize> = (0..n_joints).filter(|&s| skin_parent[s].is_none()).collect();
    if roots.len() != 1 {
        let names: Vec<&str> = roots.iter().map(|&s| skin_names[s].as_str()).collect();
        return Err(ctx.error(format!(
            "the joints of skin {} form {} trees, rooted at {}; armo needs exactly one root joint \
             (parent the others under one root bone)",
            skin.index(),
            roots.len(),
            names.join(", ")
        )));
    }

    // Stable topological order: always emit the smallest-index joint whose parent is emitted.
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); n_joints];
    for (s, p) in skin_parent.iter().enumerate() {
        if let Some(p) = *p {
            children[p].push(s);
        }
    }
    let mut ready: BTreeSet<usize> = roots.iter().copied().collect();
    let mut order = Vec::with_capacity(n_joints);
    while let Some(s) = ready.pop_first() {
        order.push(s);
        ready.extend(children[s].iter().copied());
    }
    // Every joint has a joint parent chain ending at the single root (cycles were excluded),
    // so `order` covers all joints.
    let mut armo_from_skin = vec![0; n_joints];
    for (a, &s) in order.iter().enumerate() {
        armo_from_skin[s] = a;
    }

    // Rest transforms G*_j in the model frame, skin order.
    let mut rest_world: Vec<(Matrix3<f64>, Vector3<f64>)> = vec![(Matrix3::identity(), Vector3::zeros()); n_joints];
    if let Some(accessor) = skin.inverse_bind_matrices() {
        if accessor.dimensions() != Dimensions::Mat4 || accessor.data_type() != DataType::F32 {
            return Err(ctx.error(format!(
                "the inverse bind matrices of skin {} are {} of {}; glTF needs MAT4 of FLOAT",
                skin.index(),
                type_name(accessor.dimensions()),
                component_name(accessor.data_type())
            )));
        }
        let ibms = read_accessor(&accessor, buffers, &format!("inverseBindMatrices of skin {}", skin.index()), ctx)?;
        if ibms.count() < n_joints {
            return Err(ctx.error(format!(
                "skin {} has {n_joints} joints but its inverseBindMatrices accessor has only {} \
                 matrices; it needs one per joint",
                skin.index(),
                ibms.count()
            )));
        }
        for (s, slot) in rest_world.iter_mut().enumerate() {
            let m = Matrix4::from_column_slice(ibms.element(s));
            *slot = rest_transform_from_ibm(&m, &skin_names[s], ctx)?;
        }
    }

    let mut names = Vec::with_capacity(n_joints);
    let mut parents = Vec::with_capacity(n_joints);
    let mut rest_rotvecs = Vec::with_capacity(n_joints);
    let mut rest_offsets = Vec::with_capacity(n_joints);
    for &s in &order {
        names.push(skin_names[s].clone());
        let (r_j, t_j) = rest_world[s];
        match skin_parent[s] {
            None => {
                parents.push(None);
                rest_rotvecs.push(log_so3(&r_j));
                rest_offsets.push(t_j);
            }
            Some(p) => {
                parents.push(Some(armo_from_skin[p]));
                let (r_p, t_p) = rest_world[p];
                rest_rotvecs.push(log_so3(&(r_p.transpose() * r_j)));
                rest_offsets.push(r_p.transpose() * (t_j - t_p));
            }
        }
    }
    Ok(Skeleton { names, parents, rest_rotvecs, rest_offsets, armo_from_skin })
}

#[cfg(test)]
mod tests {
    use super::joint_parents;
    use crate::gltf_io::FileContext;

    fn ctx() -> FileContext {
        FileContext { path: "chain.gltf".into() }
    }

    #[test]
    fn a_deep_chain_with_non_joint_nodes_between_joints_is_resolved_in_linear_time() {
        // 60,000 nodes in one chain, every third one a joint (a quadratic walk would take minutes,
        // the cubic one this replaced, days).
        let n_nodes: usize = 60_000;
        let node_parent: Vec<Option<usize>> = (0..n_nodes).map(|n| n.checked_sub(1)).collect();
        let joint_nodes: Vec<usize> = (0..n_nodes).step_by(3).rev().collect(); // deepest first
        let mut skin_index_of_node = vec![None; n_nodes];
        for (s, &n) in joint_nodes.iter().enumerate() {
            skin_index_of_node[n] = Some(s);
        }
        let names = |n: usize| format!("node{n}");
        let parents = joint_parents(&joint_nodes, &node_parent, &skin_index_of_node, &names, &ctx()).expect("a tree");
        for (s, &n) in joint_nodes.iter().enumerate() {
            let expected = if n == 0 { None } else { skin_index_of_node[n - 3] };
            assert_eq!(parents[s], expected, "joint at node {n}");
        }
    }

    #[test]
    fn a_cycle_above_a_joint_is_reported_with_its_nodes() {
        // 0 -> 1 -> 2 -> 0 (parents), joint at node 3 below node 0
        let node_parent = vec![Some(2), Some(0), Some(1), Some(0)];
        let skin_index_of_node = vec![None, None, None, Some(0)];
        let names = |n: usize| format!("node{n}");
        let error = joint_parents(&[3], &node_parent, &skin_index_of_node, &names, &ctx()).expect_err("a cycle");
        let message = error.to_string();
        assert!(message.contains("cycle") && message.contains("node0") && message.contains("node2"), "{message}");
    }
}
