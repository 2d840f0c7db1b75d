#!/usr/bin/env python3
"""Build armo's default body model of an adult C57BL/6 laboratory mouse: ``assets/mouse.glb``.

Run once by the maintainers (``python assets/build_mouse_model.py``); runtime users never run it.
The build is deterministic (no randomness). Dependencies: ``assets/requirements-build.txt``.

How it is built
---------------
1. A signed distance field (SDF) made of smooth-unioned capsules, tapered capsules and ellipsoids,
   one primitive per body part, sampled on a 0.25 mm grid.
2. Marching cubes (scikit-image) -> largest connected component -> quadric decimation
   (fast-simplification) to ~3,600 faces -> a few Taubin smoothing steps.
3. A 30-joint skeleton with rest frames (x along the bone), skinning weights from the per-primitive
   SDF blend factors smoothed over the mesh, 14 keypoints as vertex sets, DOF masks, bounds and
   left/right bone-scale groups.
4. Checks (closed, manifold, outward, genus 0, no self-intersection, weights, keypoints, joints
   inside, no tearing at any bound) and the glTF 2.0 binary ``assets/mouse.glb`` with the armo
   metadata in ``skins[0].extras.armo`` (see docs/model-format.md).

Model frame: metres, +x anterior (towards the nose), +y the animal's left, +z dorsal; the root
joint ``pelvis`` at the origin. Internally everything is built in millimetres (``_mm``) and
converted to metres when the file is written.

Anatomy used (adult C57BL/6, ~10-16 weeks, ~25 g)
------------------------------------------------

=============================  ==========  ===========  ==============================================
quantity                       documented  used (mm)    source
=============================  ==========  ===========  ==============================================
nose to tail base              85-95 mm    92           [1] body length of adult B6 (~8.5-9.5 cm) [2]
tail (base to tip)             80-90 mm    85 visible   [1], [2] (tail ~ 0.9-1.0 x body length)
tail diameter base / tip       3-4 / ~1    3.2 / 1.1    [2]
femur length                   15-16 mm    15.0         [3] Beamer/Wergedal B6 femur ~15.5 mm
tibia length                   17-18 mm    17.2         [3], [4]
humerus length                 11-12 mm    11.0         [4]
ulna length                    ~13 mm      13.0         [4]
hind foot (heel to toe)        18-20 mm    19.5         [1] hind-foot length (JAX), [2]
forepaw                        ~6-7 mm     7.0          [2]
body width (widest, hips)      25-30 mm    27           [2]
body height (trunk, d-v)       20-25 mm    22           [2]
skull length                   ~22-24 mm   25 (skin)    [5] B6 skull length ~22-23 mm (+ soft tissue)
ear pinna (round)              ~10-12 mm   11 x 10      [2]
eye (visible globe)            ~3 mm       3.4          [2]
scapula length                 ~9-10 mm    9.4          [4]
=============================  ==========  ===========  ==============================================

Sources
[1] The Jackson Laboratory, Mouse Phenome Database / JAX phenotype data for C57BL/6J
    (body length, tail length, body weight; e.g. MPD projects Jaxpheno, Eumorphia).
[2] H. Hedrich (ed.), "The Laboratory Mouse", 2nd ed., Academic Press 2012 (anatomy chapters);
    M. J. Cook, "The Anatomy of the Laboratory Mouse", Academic Press 1965.
[3] W. G. Beamer, L. R. Donahue, C. J. Rosen, D. J. Baylink, "Genetic variability in adult bone
    density among inbred strains of mice", Bone 18:397 (1996); J. E. Wergedal et al., "Femur
    mechanical properties ... in eleven inbred strains of mice", Bone 36:111 (2005) (femur length).
[4] Limb-bone lengths of adult C57BL/6 mice as reported in micro-CT morphometry studies, e.g.
    Wergedal/Beamer et al. and the Hedrich chapter on the skeleton (humerus ~11-12 mm,
    ulna ~13 mm, tibia ~17-18 mm, scapula ~9-10 mm).
[5] Mouse skull morphometry (e.g. Richtsmeier et al., Dev. Dyn. 2000; Hedrich, skeleton chapter).
"""
from __future__ import annotations

import json
import math
import pathlib
import sys

import numpy as np
from scipy.spatial.transform import Rotation

HERE = pathlib.Path(__file__).resolve().parent

MM_TO_M = 1e-3
VOXEL_MM = 0.25
TARGET_FACES = 3602
GROUND_Z_MM = -23.5
TAIL_VISIBLE_LENGTH_MM = 85.0

# --------------------------------------------------------------------------------------------
# Skeleton (rest positions, mm). Order: root first, every parent before its child.
# --------------------------------------------------------------------------------------------

SIDES = (("l", +1.0), ("r", -1.0))
TAIL_JOINTS = 9
TAIL_BASE_MM = np.array([-10.0, 0.0, 0.0])
TAIL_DIRECTION = np.array([-1.0, 0.0, -0.13]) / np.linalg.norm([-1.0, 0.0, -0.13])
TAIL_LENGTH_FROM_JOINT_MM = 88.0  # tail_0 sits ~3 mm inside the rump; ~85 mm are visible
TAIL_RADIUS_BASE_MM = 1.6
TAIL_RADIUS_TIP_MM = 0.55


def joint_table():
    """(name, parent, position_mm) for the 30 joints, parents first."""
    joints = [
        ("pelvis", None, (0.0, 0.0, 0.0)),
        ("spine_lumbar", "pelvis", (14.0, 0.0, 3.0)),
        ("spine_thoracic", "spine_lumbar", (30.0, 0.0, 4.0)),
        ("neck", "spine_thoracic", (45.0, 0.0, 3.5)),
        ("head", "neck", (55.0, 0.0, 4.5)),
    ]
    for s, sy in SIDES:
        joints += [
            (f"scapula_{s}", "spine_thoracic", (41.0, 5.0 * sy, 6.0)),
            (f"shoulder_{s}", f"scapula_{s}", (37.0, 8.0 * sy, -2.0)),
            (f"elbow_{s}", f"shoulder_{s}", (32.0, 9.0 * sy, -11.7)),
            (f"wrist_{s}", f"elbow_{s}", (40.5, 9.5 * sy, -21.5)),
        ]
    for s, sy in SIDES:
        joints += [
            (f"hip_{s}", "pelvis", (1.0, 6.0 * sy, -3.0)),
            (f"knee_{s}", f"hip_{s}", (12.5, 11.0 * sy, -11.0)),
            (f"ankle_{s}", f"knee_{s}", (-2.0, 12.0 * sy, -20.0)),
            (f"foot_{s}", f"ankle_{s}", (9.5, 12.5 * sy, -22.0)),
        ]
    step_mm = TAIL_LENGTH_FROM_JOINT_MM / TAIL_JOINTS
    for k in range(TAIL_JOINTS):
        parent = "pelvis" if k == 0 else f"tail_{k - 1}"
        joints.append((f"tail_{k}", parent, tuple(TAIL_BASE_MM + TAIL_DIRECTION * step_mm * k)))
    return joints


JOINTS = joint_table()
JOINT_NAMES = [j[0] for j in JOINTS]
JOINT_INDEX = {n: i for i, n in enumerate(JOINT_NAMES)}
PARENTS = [None if p is None else JOINT_INDEX[p] for _, p, _ in JOINTS]
JOINT_POS_MM = np.array([j[2] for j in JOINTS], dtype=float)
TAIL_TIP_MM = TAIL_BASE_MM + TAIL_DIRECTION * TAIL_LENGTH_FROM_JOINT_MM


def forepaw_tip_mm(sy):
    return np.array([47.0, 9.8 * sy, -22.4])


def toe_tip_mm(sy):
    return np.array([15.5, 12.8 * sy, -22.4])


NOSE_TIP_MM = np.array([81.0, 0.0, 1.2])
SNOUT_BASE_MM = np.array([62.0, 0.0, 4.2])

# --------------------------------------------------------------------------------------------
# Signed distance primitives (mm)
# --------------------------------------------------------------------------------------------


def sdf_tapered_capsule(p, a, b, ra, rb):
    """Capsule from a (radius ra) to b (radius rb), radius interpolated along the axis."""
    ba = b - a
    t = np.clip(((p - a) @ ba) / (ba @ ba), 0.0, 1.0)
    closest = a + t[:, None] * ba
    return np.linalg.norm(p - closest, axis=1) - (ra + t * (rb - ra))


def sdf_ellipsoid(p, centre, semi_axes, rotation=None):
    """Approximate SDF of an ellipsoid (Quilez' bound); rotation: columns = local axes."""
    q = p - centre
    if rotation is not None:
        q = q @ rotation
    k0 = np.linalg.norm(q / semi_axes, axis=1)
    k1 = np.linalg.norm(q / semi_axes**2, axis=1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def smooth_union(d1, d2, k):
    """Polynomial smooth minimum with blend radius k (mm)."""
    if k <= 0:
        return np.minimum(d1, d2)
    h = np.clip(0.5 + 0.5 * (d2 - d1) / k, 0.0, 1.0)
    return d2 * (1 - h) + d1 * h - k * h * (1 - h)


def frame_from_normal(normal, up=(0.0, 0.0, 1.0)):
    """Rotation whose columns are (normal, up x normal..., up orthogonalised)."""
    x = np.asarray(normal, float) / np.linalg.norm(normal)
    z = np.asarray(up, float) - np.dot(up, x) * x
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


class Primitive:
    """One body part: an SDF, a blend radius, a bounding box and the joint that carries it."""

    def __init__(self, name, joint, blend_mm, sdf, bbox_lo, bbox_hi):
        self.name, self.joint, self.blend_mm, self.sdf = name, joint, blend_mm, sdf
        self.bbox_lo = np.asarray(bbox_lo, float) - blend_mm - 1.0
        self.bbox_hi = np.asarray(bbox_hi, float) + blend_mm + 1.0


def capsule(name, joint, blend_mm, a, b, ra, rb):
    a, b = np.asarray(a, float), np.asarray(b, float)
    r = max(ra, rb)
    return Primitive(name, joint, blend_mm, lambda p: sdf_tapered_capsule(p, a, b, ra, rb),
                     np.minimum(a, b) - r, np.maximum(a, b) + r)


def ellipsoid(name, joint, blend_mm, centre, semi_axes, rotation=None):
    c, s = np.asarray(centre, float), np.asarray(semi_axes, float)
    r = s.max()
    return Primitive(name, joint, blend_mm, lambda p: sdf_ellipsoid(p, c, s, rotation), c - r, c + r)


def pos(name):
    return JOINT_POS_MM[JOINT_INDEX[name]]


def surface_point_along(prims, start, direction, step_mm=0.02):
    """March from start (inside) along direction until the union of prims becomes positive."""
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    p = np.asarray(start, float)
    for _ in range(5000):
        d = min(pr.sdf(p[None])[0] for pr in prims)
        if d > 0:
            return p
        p = p + step_mm * direction
    raise RuntimeError("surface not found")


def body_primitives():
    """All primitives, trunk first (the order of the smooth unions)."""
    P = []
    # trunk, along the spine ("spine" = weights from the spine chain, see spine_weights)
    P.append(ellipsoid("rump", "spine", 4.0, (3.0, 0, 0.5), (16.0, 13.5, 11.5)))
    P.append(ellipsoid("abdomen", "spine", 5.0, (18.0, 0, 0.0), (15.0, 13.5, 12.0)))
    P.append(ellipsoid("chest", "spine", 5.0, (33.0, 0, 0.5), (14.0, 10.5, 10.0)))
    P.append(ellipsoid("neck", "spine", 4.0, (46.5, 0, 2.5), (10.0, 8.3, 7.8)))
    cranium = ellipsoid("cranium", "head", 3.0, (58.0, 0, 4.5), (9.5, 8.0, 7.0))
    snout = capsule("snout", "head", 3.0, SNOUT_BASE_MM, NOSE_TIP_MM - (1.9, 0, 0), 6.0, 1.9)
    P += [cranium, snout]
    # eyes: spheres set 0.4 mm inside the head surface so that they bulge ~1.6 mm
    for s, sy in SIDES:
        surf = surface_point_along([cranium, snout], (65.0, 0.0, 7.0), (0.0, sy, 0.35))
        centre = surf - 0.4 * np.array([0.0, sy, 0.35]) / np.linalg.norm([0.0, 1.0, 0.35])
        P.append(ellipsoid(f"eye_{s}", "head", 0.4, centre, (2.0, 2.0, 2.0)))
    # ears: round thin discs, facing forward-lateral, standing above and behind the eyes
    for s, sy in SIDES:
        rot = frame_from_normal((1.0, 0.6 * sy, 0.0))
        P.append(ellipsoid(f"ear_{s}", "head", 1.2, (55.5, 8.3 * sy, 13.5), (0.9, 5.8, 6.3), rot))
    # forelimbs
    for s, sy in SIDES:
        sc, sh, el, wr = (pos(f"{n}_{s}") for n in ("scapula", "shoulder", "elbow", "wrist"))
        P.append(ellipsoid(f"scapula_{s}", f"scapula_{s}", 3.0, (sc + sh) / 2, (4.0, 3.0, 5.5)))
        P.append(capsule(f"upper_arm_{s}", f"shoulder_{s}", 2.5, sh, el, 3.3, 2.3))
        P.append(capsule(f"forearm_{s}", f"elbow_{s}", 1.0, el, wr, 2.1, 1.35))
        P.append(capsule(f"forepaw_{s}", f"wrist_{s}", 0.6, wr, forepaw_tip_mm(sy), 1.35, 1.0))
    # hindlimbs
    for s, sy in SIDES:
        hp, kn, an, ft = (pos(f"{n}_{s}") for n in ("hip", "knee", "ankle", "foot"))
        P.append(capsule(f"thigh_{s}", f"hip_{s}", 3.0, hp, kn, 6.0, 3.4))
        P.append(capsule(f"shank_{s}", f"knee_{s}", 1.0, kn, an, 2.6, 1.45))
        P.append(capsule(f"metatarsus_{s}", f"ankle_{s}", 0.6, an - (1.2, 0, 0.2), ft, 1.45, 1.35))
        P.append(capsule(f"toes_{s}", f"foot_{s}", 0.6, ft, toe_tip_mm(sy), 1.3, 1.0))
    # tail: one tapered capsule per segment
    step = TAIL_LENGTH_FROM_JOINT_MM / TAIL_JOINTS
    for k in range(TAIL_JOINTS):
        a = TAIL_BASE_MM + TAIL_DIRECTION * step * k
        b = TAIL_BASE_MM + TAIL_DIRECTION * step * (k + 1)
        ra = tail_radius_mm(step * k)
        rb = tail_radius_mm(step * (k + 1))
        P.append(capsule(f"tail_{k}", f"tail_{k}", 2.5 if k == 0 else 0.3, a, b, ra, rb))
    return P


def tail_radius_mm(s_mm):
    t = s_mm / TAIL_LENGTH_FROM_JOINT_MM
    return TAIL_RADIUS_BASE_MM + (TAIL_RADIUS_TIP_MM - TAIL_RADIUS_BASE_MM) * t


# --------------------------------------------------------------------------------------------
# Surface extraction
# --------------------------------------------------------------------------------------------


def sample_sdf_grid(prims, voxel_mm):
    lo = np.array([-100.0, -19.0, -26.0])
    hi = np.array([86.0, 19.0, 22.0])
    axes = [np.arange(lo[i], hi[i] + voxel_mm, voxel_mm) for i in range(3)]
    grid = np.full([len(a) for a in axes], 10.0, dtype=np.float32)
    for pr in prims:
        idx_lo = [max(0, int(np.searchsorted(axes[i], pr.bbox_lo[i]) - 1)) for i in range(3)]
        idx_hi = [min(len(axes[i]), int(np.searchsorted(axes[i], pr.bbox_hi[i]) + 1)) for i in range(3)]
        sub = [axes[i][idx_lo[i]:idx_hi[i]] for i in range(3)]
        X, Y, Z = np.meshgrid(*sub, indexing="ij")
        pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
        d = pr.sdf(pts).reshape(X.shape).astype(np.float32)
        sl = tuple(slice(idx_lo[i], idx_hi[i]) for i in range(3))
        grid[sl] = smooth_union(grid[sl], d, pr.blend_mm)
    return grid, lo


def extract_surface(grid, origin_mm, voxel_mm):
    from skimage.measure import marching_cubes

    verts, faces, _, _ = marching_cubes(grid, level=0.0, spacing=(voxel_mm,) * 3)
    verts = verts + origin_mm
    return weld(verts, faces)


def weld(verts, faces):
    """Merge coincident vertices and drop unused ones."""
    key = np.round(verts / 1e-6).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    faces = inverse.reshape(-1)[faces]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    return compact(verts[first], faces)


def compact(verts, faces):
    used = np.unique(faces)
    remap = np.full(len(verts), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return verts[used], remap[faces]


def largest_component(verts, faces):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(verts)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, labels = connected_components(adj, directed=False)
    biggest = np.bincount(labels[faces[:, 0]]).argmax()
    return compact(verts, faces[labels[faces[:, 0]] == biggest])


def decimate(verts, faces, target_faces):
    import fast_simplification

    v, f = fast_simplification.simplify(verts.astype(np.float64), faces.astype(np.int64),
                                        target_count=target_faces, agg=7)
    return compact(np.asarray(v, float), np.asarray(f, np.int64))


def vertex_neighbours(n_verts, faces):
    from scipy.sparse import coo_matrix

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    a = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_verts, n_verts)).tocsr()
    a.data[:] = 1.0
    return a


def umbrella_operator(n_verts, faces):
    """Row-normalised adjacency (mean of neighbours)."""
    from scipy.sparse import diags

    a = vertex_neighbours(n_verts, faces)
    return diags(1.0 / np.asarray(a.sum(axis=1)).ravel()) @ a


def taubin_smooth(verts, faces, steps, lam=0.5, mu=-0.53):
    L = umbrella_operator(len(verts), faces)
    v = verts.copy()
    for _ in range(steps):
        v = v + lam * (L @ v - v)
        v = v + mu * (L @ v - v)
    return v


def build_mesh(prims):
    grid, origin = sample_sdf_grid(prims, VOXEL_MM)
    verts, faces = extract_surface(grid, origin, VOXEL_MM)
    verts, faces = largest_component(verts, faces)
    if signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1].copy()
    print(f"marching cubes: {len(verts)} vertices, {len(faces)} faces")
    verts = taubin_smooth(verts, faces, steps=5)  # removes voxel stair-steps before decimating
    verts, faces = decimate(verts, faces, TARGET_FACES)
    verts = taubin_smooth(verts, faces, steps=2)
    if signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1].copy()
    print(f"decimated: {len(verts)} vertices, {len(faces)} faces")
    return verts, faces


# --------------------------------------------------------------------------------------------
# Mesh checks
# --------------------------------------------------------------------------------------------


def signed_volume(verts, faces):
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def unique_edges(faces):
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)


def check_closed_and_oriented(faces):
    edges, counts = unique_edges(faces)
    if not np.all(counts == 2):
        raise AssertionError(f"mesh not closed: {np.sum(counts != 2)} edges not shared by 2 faces")
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    _, dcounts = np.unique(directed, axis=0, return_counts=True)
    if not np.all(dcounts == 1):
        raise AssertionError("faces not consistently oriented")
    return len(edges)


def check_manifold_vertices(n_verts, faces):
    """Each vertex's link (edges opposite to it) must be one single cycle."""
    links = [[] for _ in range(n_verts)]
    for a, b, c in faces:
        links[a].append((b, c))
        links[b].append((c, a))
        links[c].append((a, b))
    for v, link in enumerate(links):
        if not link:
            raise AssertionError(f"isolated vertex {v}")
        nxt = {}
        for a, b in link:
            if a in nxt:
                raise AssertionError(f"vertex {v}: link not a fan")
            nxt[a] = b
        start = link[0][0]
        cur, steps = start, 0
        while True:
            cur = nxt.get(cur)
            steps += 1
            if cur is None:
                raise AssertionError(f"vertex {v}: open link")
            if cur == start:
                break
        if steps != len(link):
            raise AssertionError(f"vertex {v}: link has several fans (non-manifold)")


def _segments_hit_triangles(p0, p1, a, b, c, eps=1e-9):
    """Vectorised Moller-Trumbore: does segment p0-p1 cross the interior of triangle abc?"""
    e1, e2, d = b - a, c - a, p1 - p0
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p0 - a
    u = inv * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    v = inv * np.einsum("ij,ij->i", d, q)
    t = inv * np.einsum("ij,ij->i", e2, q)
    return ok & (u > eps) & (v > eps) & (u + v < 1 - eps) & (t > eps) & (t < 1 - eps)


def candidate_face_pairs(verts, faces, pad=1e-9):
    """Face pairs with overlapping AABBs that share no vertex (sweep over sorted x)."""
    tri = verts[faces]
    lo, hi = tri.min(axis=1) - pad, tri.max(axis=1) + pad
    order = np.argsort(lo[:, 0])
    lo_s, hi_s = lo[order], hi[order]
    pairs = []
    n = len(faces)
    for i in range(n):
        j_end = np.searchsorted(lo_s[:, 0], hi_s[i, 0], side="right")
        js = np.arange(i + 1, j_end)
        if len(js) == 0:
            continue
        ov = np.all((lo_s[js] <= hi_s[i]) & (hi_s[js] >= lo_s[i]), axis=1)
        for j in js[ov]:
            pairs.append((order[i], order[j]))
    pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    fa, fb = faces[pairs[:, 0]], faces[pairs[:, 1]]
    share = (fa[:, :, None] == fb[:, None, :]).any(axis=(1, 2))
    return pairs[~share]


def self_intersecting_pairs(verts, faces):
    pairs = candidate_face_pairs(verts, faces)
    if len(pairs) == 0:
        return pairs
    ta, tb = verts[faces[pairs[:, 0]]], verts[faces[pairs[:, 1]]]
    hit = np.zeros(len(pairs), bool)
    for t1, t2 in ((ta, tb), (tb, ta)):
        for i, j in ((0, 1), (1, 2), (2, 0)):
            hit |= _segments_hit_triangles(t1[:, i], t1[:, j], t2[:, 0], t2[:, 1], t2[:, 2])
    return pairs[hit]


def winding_numbers(points, verts, faces):
    """Generalised winding number (van Oosterom-Strackee solid angles); ~1 inside, ~0 outside."""
    out = []
    for p in points:
        a, b, c = (verts[faces[:, k]] - p for k in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc
               + np.einsum("ij,ij->i", b, c) * la + np.einsum("ij,ij->i", c, a) * lb)
        out.append(np.sum(2.0 * np.arctan2(num, den)) / (4.0 * np.pi))
    return np.array(out)


def check_mesh(verts, faces):
    n_edges = check_closed_and_oriented(faces)
    check_manifold_vertices(len(verts), faces)
    vol = signed_volume(verts, faces)
    if vol <= 0:
        raise AssertionError("mesh is not outward oriented")
    chi = len(verts) - n_edges + len(faces)
    if chi != 2:
        raise AssertionError(f"Euler characteristic {chi} != 2 (genus {(2 - chi) // 2})")
    if not 3400 <= len(faces) <= 3800:
        raise AssertionError(f"face count {len(faces)} outside [3400, 3800]")
    bad = self_intersecting_pairs(verts, faces)
    if len(bad):
        raise AssertionError(f"{len(bad)} self-intersecting face pairs, e.g. near "
                             f"{verts[faces[bad[0, 0]]].mean(axis=0)} mm")
    print(f"mesh checks OK: V={len(verts)} E={n_edges} F={len(faces)} chi={chi} "
          f"volume={vol / 1000:.2f} cm^3, closed, manifold, outward, no self-intersection")


# --------------------------------------------------------------------------------------------
# Skeleton rest frames
# --------------------------------------------------------------------------------------------


def children_of(j):
    return [k for k, p in enumerate(PARENTS) if p == j]


def rest_world_rotations():
    """x along the bone to the first child (leaf: the parent's x), y ~ +y orthogonalised, z = x×y."""
    R = np.zeros((len(JOINTS), 3, 3))
    ey = np.array([0.0, 1.0, 0.0])
    for j in range(len(JOINTS)):
        kids = children_of(j)
        if kids:
            x = JOINT_POS_MM[kids[0]] - JOINT_POS_MM[j]
            x /= np.linalg.norm(x)
        else:
            x = R[PARENTS[j]][:, 0]
        y = ey - np.dot(ey, x) * x
        y /= np.linalg.norm(y)
        R[j] = np.stack([x, y, np.cross(x, y)], axis=1)
    return R


def rest_local_transforms(R_world):
    """θ*_j (local rotation matrices) and J*_j (offset in the parent's frame, mm)."""
    R_local = np.zeros_like(R_world)
    offsets = np.zeros((len(JOINTS), 3))
    for j, p in enumerate(PARENTS):
        if p is None:
            R_local[j] = R_world[j]
        else:
            R_local[j] = R_world[p].T @ R_world[j]
            offsets[j] = R_world[p].T @ (JOINT_POS_MM[j] - JOINT_POS_MM[p])
    return R_local, offsets


def rodrigues(rotvec):
    return Rotation.from_rotvec(rotvec).as_matrix()


def forward_kinematics(R_local, offsets, thetas, alphas=None):
    """G_j = Π [exp(θ_i) exp(θ*_i) | α_i J*_i] (4x4, mm)."""
    n = len(JOINTS)
    alphas = np.ones(n) if alphas is None else alphas
    G = np.zeros((n, 4, 4))
    for j, p in enumerate(PARENTS):
        L = np.eye(4)
        L[:3, :3] = rodrigues(thetas[j]) @ R_local[j]
        L[:3, 3] = alphas[j] * offsets[j]
        G[j] = L if p is None else G[p] @ L
    return G


def linear_blend_skin(verts, joints_idx, weights, G, G_rest):
    A = G @ np.linalg.inv(G_rest)  # (J,4,4)
    vh = np.concatenate([verts, np.ones((len(verts), 1))], axis=1)
    out = np.zeros((len(verts), 3))
    for k in range(joints_idx.shape[1]):
        Ak = A[joints_idx[:, k]]
        out += weights[:, k:k + 1] * np.einsum("nij,nj->ni", Ak, vh)[:, :3]
    return out


# --------------------------------------------------------------------------------------------
# Skinning weights
# --------------------------------------------------------------------------------------------

SPINE_CHAIN = ["pelvis", "spine_lumbar", "spine_thoracic", "neck", "head"]


def spine_weights(points, softness_mm=2.5):
    """Trunk weights: bone j owns [x_j, x_{j+1}] along x, with smooth (logistic) borders."""
    xs = np.array([pos(n)[0] for n in SPINE_CHAIN[1:]])  # borders between consecutive bones
    sig = 1.0 / (1.0 + np.exp(-(points[:, 0:1] - xs[None, :]) / softness_mm))  # (N, 4)
    upper = np.concatenate([np.ones((len(points), 1)), sig], axis=1)
    lower = np.concatenate([sig, np.zeros((len(points), 1))], axis=1)
    w = np.zeros((len(points), len(JOINTS)))
    for k, n in enumerate(SPINE_CHAIN):
        w[:, JOINT_INDEX[n]] = upper[:, k] - lower[:, k]
    return w


def primitive_blend_weights(verts, prims, temperature_mm=1.5):
    """Soft assignment of every vertex to the primitives (by their SDF values) -> joint weights."""
    d = np.stack([pr.sdf(verts) for pr in prims], axis=1)
    a = np.exp(-(d - d.min(axis=1, keepdims=True)) / temperature_mm)
    a /= a.sum(axis=1, keepdims=True)
    W = np.zeros((len(verts), len(JOINTS)))
    sw = spine_weights(verts)
    for k, pr in enumerate(prims):
        if pr.joint == "spine":
            W += a[:, k:k + 1] * sw
        else:
            W[:, JOINT_INDEX[pr.joint]] += a[:, k]
    return W


def smooth_weights_on_mesh(W, faces, steps, lam=0.5):
    L = umbrella_operator(len(W), faces)
    for _ in range(steps):
        W = (1 - lam) * W + lam * (L @ W)
    return W


def top4_float32(W):
    """Keep the 4 largest influences, renormalise in float32 so rows sum to 1 (f64 sum of f32)."""
    idx = np.argsort(-W, axis=1)[:, :4]
    w = np.take_along_axis(W, idx, axis=1)
    w = np.where(w < 1e-4, 0.0, w)
    w = (w / w.sum(axis=1, keepdims=True)).astype(np.float32)
    # put the float32 rounding residual on the largest weight
    w[:, 0] = np.float32(1.0) - w[:, 1:].sum(axis=1, dtype=np.float32)
    idx = np.where(w > 0, idx, 0).astype(np.uint16)
    return idx, w


def skinning_weights(verts, faces, prims):
    W = primitive_blend_weights(verts, prims)
    W = smooth_weights_on_mesh(W, faces, steps=25)
    return top4_float32(W)


def check_weights(joints_idx, weights):
    if weights.shape[1] != 4 or np.any(weights < 0):
        raise AssertionError("weights must be non-negative, 4 per vertex")
    err = np.abs(weights.astype(np.float64).sum(axis=1) - 1.0).max()
    if err > 1e-6:
        raise AssertionError(f"weight rows do not sum to 1 (max error {err:g})")
    print(f"weights OK: <=4 influences, max |row sum - 1| = {err:.2e} (f64 sum of f32)")


# --------------------------------------------------------------------------------------------
# Keypoints
# --------------------------------------------------------------------------------------------


def nearest_vertices(verts, target, count, mask=None):
    d = np.linalg.norm(verts - target, axis=1)
    if mask is not None:
        d = np.where(mask, d, np.inf)
    return sorted(int(i) for i in np.argsort(d)[:count])


def keypoint_vertex_sets(verts, prims):
    by_name = {p.name: p for p in prims}
    kp = {}
    front = verts[:, 0] > 60
    kp["nose"] = nearest_vertices(verts, NOSE_TIP_MM + (1.0, 0, 0), 4, front)
    snout_bottom = np.array([75.0, 0.0, -5.0])
    kp["mouth"] = nearest_vertices(verts, snout_bottom, 4, front & (np.abs(verts[:, 1]) < 2.5))
    for side, s, sy in (("left", "l", 1.0), ("right", "r", -1.0)):
        on_side = verts[:, 1] * sy > 0
        eye = by_name[f"eye_{s}"]
        eye_d = np.abs(eye.sdf(verts))
        eye_centre = _primitive_centre(eye)
        outward = eye_centre + np.array([0.0, 3.0 * sy, 1.0])
        kp[f"{side}_eye"] = nearest_vertices(verts, outward, 4, on_side & (eye_d < 0.6))
        ear = by_name[f"ear_{s}"]
        kp[f"{side}_ear"] = nearest_vertices(verts, _primitive_centre(ear) + (0, 0, 1.5), 6, on_side)
        kp[f"{side}_forepaw"] = nearest_vertices(
            verts, 0.5 * (pos(f"wrist_{s}") + forepaw_tip_mm(sy)), 6, on_side)
        kp[f"{side}_ankle"] = nearest_vertices(verts, pos(f"ankle_{s}"), 6, on_side)
        kp[f"{side}_hindpaw"] = nearest_vertices(verts, pos(f"foot_{s}"), 6, on_side)
    near_tail = np.abs(verts[:, 1]) < 4
    kp["tail_base"] = nearest_vertices(verts, TAIL_BASE_MM + TAIL_DIRECTION * 4.5, 6, near_tail)
    kp["tail_tip"] = nearest_vertices(verts, TAIL_TIP_MM + TAIL_DIRECTION * 2.0, 3, near_tail)
    order = ["nose", "mouth", "left_eye", "right_eye", "left_ear", "right_ear", "left_forepaw",
             "right_forepaw", "left_ankle", "right_ankle", "left_hindpaw", "right_hindpaw",
             "tail_base", "tail_tip"]
    return [(n, kp[n]) for n in order]


def _primitive_centre(prim):
    return 0.5 * (prim.bbox_lo + prim.bbox_hi)


def check_keypoints(keypoints, verts):
    for name, vs in keypoints:
        if not vs:
            raise AssertionError(f"keypoint {name} has no vertices")
        c = verts[vs].mean(axis=0)
        print(f"  keypoint {name:14s} {len(vs)} vertices, centroid {np.round(c, 1)} mm")


# --------------------------------------------------------------------------------------------
# DOF masks, bounds, bone-scale groups
# --------------------------------------------------------------------------------------------
# Components of θ_j are in the PARENT's frame: 0 = about the parent bone (twist), 1 = about the
# lateral axis (flexion/extension, pitch; + turns an anterior bone downwards), 2 = about the
# dorsal-ish axis (ab/adduction, yaw; + turns an anterior bone to the animal's left).


# Rotation bounds of the freely moving rig, widened from the head-fixed one where fits of real
# freely moving mice (DANNCE labels, bench/real_labels.py) left the spine's twist, the neck and
# the scapulae on their bounds in 40-50 % of the frames: a rearing, grooming mouse twists its
# trunk by up to ~40 deg per segment and pitches its head by up to ~70 deg.
FREELY_MOVING_BOUNDS = {
    "spine_lumbar": ([-0.7, -0.9, -0.9], [0.7, 0.9, 0.9]),
    "spine_thoracic": ([-0.7, -0.9, -0.9], [0.7, 0.9, 0.9]),
    "neck": ([-0.9, -1.2, -1.2], [0.9, 1.2, 1.2]),
    "head": ([-0.9, -1.1, -1.1], [0.9, 1.1, 1.1]),
}
FREELY_MOVING_SCAPULA = ([-0.6, -0.6], [0.6, 0.6])  # twist and pitch; abduction as head-fixed
RIGS = {"head_fixed": "mouse.glb", "freely_moving": "mouse_freely_moving.glb"}


def dof_table(rig="head_fixed"):
    """joint -> (mask, min_rad, max_rad); frozen components get [0, 0].

    ``rig`` "head_fixed" is the default mouse (head-fixed on a treadmill); "freely_moving" widens
    the spine, neck, head and scapula bounds (FREELY_MOVING_BOUNDS) for mice that rear and groom.
    """
    if rig not in RIGS:
        raise ValueError(f"unknown rig {rig!r}; known: {sorted(RIGS)}")
    T = {}

    def put(name, lo, hi):
        lo, hi = np.array(lo, float), np.array(hi, float)
        T[name] = ((lo != 0) | (hi != 0), lo, hi)

    pi = math.pi
    put("pelvis", [-pi, -pi, -pi], [pi, pi, pi])
    put("spine_lumbar", [-0.35, -0.6, -0.6], [0.35, 0.6, 0.6])
    put("spine_thoracic", [-0.35, -0.6, -0.6], [0.35, 0.6, 0.6])
    put("neck", [-0.5, -0.8, -0.9], [0.5, 0.8, 0.9])
    put("head", [-0.7, -0.8, -0.8], [0.7, 0.8, 0.8])
    for s, sy in SIDES:
        # yaw/roll signs mirrored so that "abduction" means away from the midline on both sides
        def mirrored(lo2, hi2):
            return (lo2, hi2) if sy > 0 else (-hi2, -lo2)

        a2 = mirrored(-0.4, 0.6)
        if rig == "freely_moving":
            (t_lo, p_lo), (t_hi, p_hi) = FREELY_MOVING_SCAPULA
            put(f"scapula_{s}", [t_lo, p_lo, a2[0]], [t_hi, p_hi, a2[1]])
        else:
            put(f"scapula_{s}", [-0.3, -0.45, a2[0]], [0.3, 0.45, a2[1]])
        a2 = mirrored(-0.6, 0.9)
        put(f"shoulder_{s}", [-0.7, -1.3, a2[0]], [0.7, 1.3, a2[1]])
        put(f"elbow_{s}", [0, -1.4, 0], [0, 1.0, 0])  # hinge: flexion (-) / extension (+)
        a2 = mirrored(-0.5, 0.5)
        put(f"wrist_{s}", [-1.0, -1.0, a2[0]], [1.0, 0.8, a2[1]])  # 0: pronation/supination
        a2 = mirrored(-0.5, 0.8)
        put(f"hip_{s}", [-0.7, -1.1, a2[0]], [0.7, 0.9, a2[1]])  # 1: flexion (-)
        put(f"knee_{s}", [0, -1.6, 0], [0, 0.8, 0])  # hinge: extension (-) / flexion (+)
        a2 = mirrored(-0.4, 0.4)
        put(f"ankle_{s}", [0, -1.2, a2[0]], [0, 1.2, a2[1]])
        a2 = mirrored(-0.3, 0.3)
        put(f"foot_{s}", [0, -1.0, a2[0]], [0, 0.8, a2[1]])
    put("tail_0", [0, -0.8, -0.8], [0, 0.8, 0.8])
    for k in range(1, TAIL_JOINTS):
        put(f"tail_{k}", [0, -0.5, -0.5], [0, 0.5, 0.5])
    if rig == "freely_moving":
        for name, (lo, hi) in FREELY_MOVING_BOUNDS.items():
            put(name, lo, hi)
    return T


def bone_scale_groups():
    """α_j scales J*_j (the bone from j's parent to j); left/right pairs share one scale."""
    G = {
        "lumbar": ["spine_lumbar"],
        "thoracic": ["spine_thoracic"],
        "neck": ["neck"],
        "skull_base": ["head"],
        "scapula": ["scapula_l", "scapula_r"],
        "shoulder_blade": ["shoulder_l", "shoulder_r"],
        "upper_arm": ["elbow_l", "elbow_r"],
        "forearm": ["wrist_l", "wrist_r"],
        "pelvis_width": ["hip_l", "hip_r"],
        "thigh": ["knee_l", "knee_r"],
        "shin": ["ankle_l", "ankle_r"],
        "metatarsus": ["foot_l", "foot_r"],
        "tail_base": ["tail_0"],
        "tail_proximal": ["tail_1", "tail_2", "tail_3"],
        "tail_middle": ["tail_4", "tail_5", "tail_6"],
        "tail_distal": ["tail_7", "tail_8"],
    }
    return G


# Wide enough for other animals than the adult B6 the mesh is drawn from: on real labels of a
# freely moving mouse (DANNCE, bench/RESULTS.md) the fit pressed five groups against the former
# (0.8, 1.25), and (0.6, 1.6) lowered its 3D error; σ carries the overall size.
BONE_SCALE_BOUNDS = (0.6, 1.6)


def count_free_parameters(dofs, groups):
    rot = int(sum(m.sum() for m, _, _ in dofs.values()))
    total = rot + len(groups) + 3 + 1
    print(f"free parameters: {rot} rotation components + {len(groups)} bone-scale groups "
          f"+ 3 translation + 1 scale = {total}")
    return total


# --------------------------------------------------------------------------------------------
# Rig checks
# --------------------------------------------------------------------------------------------


def check_joints_inside(verts, faces):
    w = winding_numbers(JOINT_POS_MM, verts, faces)
    outside = [JOINT_NAMES[j] for j in np.where(w < 0.5)[0]]
    if outside:
        raise AssertionError(f"joints outside the mesh: {outside}")
    print(f"joints inside the mesh: all {len(JOINTS)} (winding numbers {w.min():.3f}..{w.max():.3f})")


def check_no_tearing(verts, faces, joints_idx, weights, R_local, offsets, G_rest, dofs,
                     max_stretch=3.0):
    edges, _ = unique_edges(faces)
    rest_len = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
    worst = (1.0, "")
    for j, name in enumerate(JOINT_NAMES):
        if name == "pelvis":
            continue  # the root's rotation is rigid
        mask, lo, hi = dofs[name]
        for c in np.where(mask)[0]:
            for bound in (lo[c], hi[c]):
                th = np.zeros((len(JOINTS), 3))
                th[j, c] = bound
                G = forward_kinematics(R_local, offsets, th)
                v = linear_blend_skin(verts, joints_idx, weights, G, G_rest)
                ratio = (np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1) / rest_len).max()
                if ratio > worst[0]:
                    worst = (ratio, f"{name}[{c}]={bound:+.2f}")
    if worst[0] > max_stretch:
        raise AssertionError(f"edge stretches {worst[0]:.2f}x at {worst[1]}")
    print(f"no tearing: worst edge stretch {worst[0]:.2f}x (at {worst[1]}) over all bounds")


def print_bone_lengths():
    def length(a, b):
        return np.linalg.norm(pos(a) - pos(b))

    print(f"  nose to tail base: {NOSE_TIP_MM[0] - TAIL_BASE_MM[0]:.1f} mm; tail (joint to tip) "
          f"{TAIL_LENGTH_FROM_JOINT_MM:.1f} mm")
    print(f"  femur {length('hip_l', 'knee_l'):.1f}, tibia {length('knee_l', 'ankle_l'):.1f}, "
          f"humerus {length('shoulder_l', 'elbow_l'):.1f}, ulna {length('elbow_l', 'wrist_l'):.1f}, "
          f"scapula {length('scapula_l', 'shoulder_l'):.1f}, hind foot "
          f"{toe_tip_mm(1)[0] - pos('ankle_l')[0] + 2.6:.1f} mm")


# --------------------------------------------------------------------------------------------
# glTF output
# --------------------------------------------------------------------------------------------


def vertex_normals(verts, faces):
    fn = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    n = np.zeros_like(verts)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def armo_metadata(keypoints, dofs, groups):
    return {
        "format": "armo-model",
        "version": 1,
        "units": "metres",
        "keypoints": [{"name": n, "vertices": vs} for n, vs in keypoints],
        "dof_masks": {n: [bool(b) for b in dofs[n][0]] for n in JOINT_NAMES},
        "rotvec_bounds": {n: {"min": [float(x) for x in dofs[n][1]],
                              "max": [float(x) for x in dofs[n][2]]} for n in JOINT_NAMES},
        "bone_scale_bounds": {n: list(BONE_SCALE_BOUNDS) for n in JOINT_NAMES if n != "pelvis"},
        "bone_scale_groups": groups,
    }


def write_glb(path, verts_m, faces, normals, joints_idx, weights, R_local, offsets_m, G_rest_m,
              extras):
    import pygltflib as g

    blobs, views, accessors = [], [], []

    def add(array, target, component_type, type_, minmax=False):
        data = np.ascontiguousarray(array).tobytes()
        offset = sum(len(b) for b in blobs)
        pad = (-len(data)) % 4
        blobs.append(data + b"\x00" * pad)
        views.append(g.BufferView(buffer=0, byteOffset=offset, byteLength=len(data), target=target))
        acc = g.Accessor(bufferView=len(views) - 1, componentType=component_type,
                         count=len(array), type=type_)
        if minmax:
            acc.min = [float(x) for x in array.min(axis=0)]
            acc.max = [float(x) for x in array.max(axis=0)]
        accessors.append(acc)
        return len(accessors) - 1

    pos_acc = add(verts_m.astype(np.float32), g.ARRAY_BUFFER, g.FLOAT, g.VEC3, minmax=True)
    nrm_acc = add(normals.astype(np.float32), g.ARRAY_BUFFER, g.FLOAT, g.VEC3)
    jnt_acc = add(joints_idx.astype(np.uint16), g.ARRAY_BUFFER, g.UNSIGNED_SHORT, g.VEC4)
    wgt_acc = add(weights.astype(np.float32), g.ARRAY_BUFFER, g.FLOAT, g.VEC4)
    idx_acc = add(faces.astype(np.uint32).reshape(-1), g.ELEMENT_ARRAY_BUFFER, g.UNSIGNED_INT,
                  g.SCALAR)
    accessors[idx_acc].min, accessors[idx_acc].max = [int(faces.min())], [int(faces.max())]
    ibm = np.stack([np.linalg.inv(G).T.reshape(-1) for G in G_rest_m]).astype(np.float32)
    ibm_acc = add(ibm, None, g.FLOAT, g.MAT4)

    nodes = []
    for j, name in enumerate(JOINT_NAMES):
        q = Rotation.from_matrix(R_local[j]).as_quat()  # x, y, z, w (glTF order)
        nodes.append(g.Node(name=name, translation=[float(x) for x in offsets_m[j]],
                            rotation=[float(x) for x in q], scale=[1.0, 1.0, 1.0],
                            children=children_of(j)))
    mesh_node = len(nodes)
    nodes.append(g.Node(name="mouse", mesh=0, skin=0))
    prim = g.Primitive(attributes=g.Attributes(POSITION=pos_acc, NORMAL=nrm_acc, JOINTS_0=jnt_acc,
                                               WEIGHTS_0=wgt_acc), indices=idx_acc, mode=g.TRIANGLES)
    blob = b"".join(blobs)
    gltf = g.GLTF2(
        asset=g.Asset(version="2.0", generator="armo assets/build_mouse_model.py"),
        scene=0,
        scenes=[g.Scene(nodes=[0, mesh_node])],
        nodes=nodes,
        meshes=[g.Mesh(name="mouse", primitives=[prim])],
        skins=[g.Skin(name="mouse", joints=list(range(len(JOINT_NAMES))), skeleton=0,
                      inverseBindMatrices=ibm_acc, extras={"armo": extras})],
        accessors=accessors,
        bufferViews=views,
        buffers=[g.Buffer(byteLength=len(blob))],
    )
    gltf.set_binary_blob(blob)
    gltf.save_binary(str(path))


def read_back_and_verify(path, verts_m, faces, weights, extras):
    import pygltflib as g

    gl = g.GLTF2().load_binary(str(path))
    blob = gl.binary_blob()

    def read(acc_idx, dtype, width):
        acc = gl.accessors[acc_idx]
        view = gl.bufferViews[acc.bufferView]
        a = np.frombuffer(blob, dtype=dtype, count=acc.count * width,
                          offset=view.byteOffset + (acc.byteOffset or 0))
        return a.reshape(acc.count, width) if width > 1 else a

    prim = gl.meshes[0].primitives[0]
    P = read(prim.attributes.POSITION, np.float32, 3)
    I = read(prim.indices, np.uint32, 1).reshape(-1, 3)
    W = read(prim.attributes.WEIGHTS_0, np.float32, 4)
    J = read(prim.attributes.JOINTS_0, np.uint16, 4)
    M = read(gl.skins[0].inverseBindMatrices, np.float32, 16)
    assert np.allclose(P, verts_m, atol=1e-7) and np.array_equal(I, faces)
    assert np.abs(W.astype(np.float64).sum(axis=1) - 1).max() <= 1e-6
    assert J.max() < len(JOINT_NAMES)
    for m in M:
        A = m.reshape(4, 4).T.astype(np.float64)
        R = A[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-5) and abs(np.linalg.det(R) - 1) < 1e-5
        assert np.allclose(A[3], [0, 0, 0, 1])
    # node hierarchy reproduces the inverse bind matrices
    G = {}
    for j, node in enumerate(gl.nodes[:len(JOINT_NAMES)]):
        L = np.eye(4)
        L[:3, :3] = Rotation.from_quat(node.rotation).as_matrix()
        L[:3, 3] = node.translation
        p = PARENTS[j]
        G[j] = L if p is None else G[p] @ L
        assert np.allclose(G[j] @ M[j].reshape(4, 4).T, np.eye(4), atol=1e-5), node.name
    assert gl.skins[0].extras["armo"] == json.loads(json.dumps(extras))
    print(f"read back {path.name} with pygltflib: {len(P)} vertices, {len(I)} faces, "
          f"{len(gl.skins[0].joints)} joints, IBM rigid, hierarchy consistent, metadata intact "
          f"({path.stat().st_size / 1024:.0f} KiB)")


# --------------------------------------------------------------------------------------------


def main(argv=None):
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rig", choices=sorted(RIGS), default="head_fixed",
                        help="head_fixed: assets/mouse.glb (the default); freely_moving: "
                             "assets/mouse_freely_moving.glb (wider spine, neck, head and scapula bounds)")
    args = parser.parse_args(argv)
    out_path = HERE / RIGS[args.rig]
    prims = body_primitives()
    print_bone_lengths()
    verts, faces = build_mesh(prims)
    check_mesh(verts, faces)
    check_joints_inside(verts, faces)

    R_world = rest_world_rotations()
    R_local, offsets = rest_local_transforms(R_world)
    zeros = np.zeros((len(JOINTS), 3))
    G_rest = forward_kinematics(R_local, offsets, zeros)
    assert np.allclose(G_rest[:, :3, 3], JOINT_POS_MM)

    joints_idx, weights = skinning_weights(verts, faces, prims)
    check_weights(joints_idx, weights)

    dofs = dof_table(args.rig)
    groups = bone_scale_groups()
    n_free = count_free_parameters(dofs, groups)
    check_no_tearing(verts, faces, joints_idx, weights.astype(np.float64), R_local, offsets,
                     G_rest, dofs)

    keypoints = keypoint_vertex_sets(verts, prims)
    check_keypoints(keypoints, verts)

    verts_m = (verts * MM_TO_M).astype(np.float32)
    G_rest_m = G_rest.copy()
    G_rest_m[:, :3, 3] *= MM_TO_M
    extras = armo_metadata(keypoints, dofs, groups)
    write_glb(out_path, verts_m, faces, vertex_normals(verts, faces), joints_idx, weights,
              R_local, offsets * MM_TO_M, G_rest_m, extras)
    read_back_and_verify(out_path, verts_m, faces, weights, extras)
    print(f"wrote {out_path}: V={len(verts)} F={len(faces)} joints={len(JOINTS)} "
          f"free parameters={n_free}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
