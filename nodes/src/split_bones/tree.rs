//! Steps 5 and 6 of [`super::split_bones`]: joints, root and bone tree; hard weights and the motion of
//! vertex-less bones; the joints' vertex sets for the joint motion (Eq. 14).

use std::collections::HashMap;

use super::splits::Piece;
use crate::ssdr::motion::{choose_root, joint_vertex_sets_from_curve};
use crate::ssdr::transforms::Rt;
use crate::types::{CurveSkeleton, V3};

/// Step 5's result: the joints and the bone tree over them.
pub(super) struct BoneTree {
    pub(super) joints: Vec<V3>,
    /// The curve node of each joint.
    pub(super) joint_node: Vec<u32>,
    pub(super) parents: Vec<Option<u32>>,
    pub(super) bones: Vec<[u32; 2]>,
    /// The piece of each bone (`None`: a vertex-less bone linking two components).
    pub(super) bone_piece: Vec<Option<usize>>,
}

/// Step 5: joints at the pieces' end nodes, the root nearest the vertex centroid, and a spanning tree over the
/// pieces (BFS from the root), separate components linked by a bone between their nearest joints.
pub(super) fn bone_tree(
    curve: &CurveSkeleton,
    curves: &[Vec<u32>],
    pieces: &[Piece],
    rest: &[V3],
) -> BoneTree {
    let mut joint_of: HashMap<u32, u32> = HashMap::new();
    let mut joints = Vec::new();
    let mut joint_node = Vec::new();
    let mut piece_edges = Vec::new();
    for p in pieces {
        let path = &curves[p.curve];
        let mut j = |node: u32| {
            *joint_of.entry(node).or_insert_with(|| {
                joints.push(curve.nodes[node as usize]);
                joint_node.push(node);
                (joints.len() - 1) as u32
            })
        };
        let (a, b) = (j(path[p.s]), j(path[p.e]));
        piece_edges.push([a, b]);
    }
    let nj = joints.len();
    let centroid = rest.iter().sum::<V3>() / rest.len() as f64;
    let root = choose_root(&joints, &piece_edges, &centroid);
    let mut tree = BoneTree {
        joints,
        joint_node,
        parents: vec![None; nj],
        bones: Vec::new(),
        bone_piece: Vec::new(),
    };
    let mut inc = vec![Vec::new(); nj];
    for (e, &[a, b]) in piece_edges.iter().enumerate() {
        inc[a as usize].push(e);
        inc[b as usize].push(e);
    }
    let mut reached = vec![false; nj];
    let mut used_piece = vec![false; pieces.len()];
    let mut grow = |start: usize, reached: &mut Vec<bool>, tree: &mut BoneTree| {
        reached[start] = true;
        let mut queue = std::collections::VecDeque::from([start]);
        while let Some(x) = queue.pop_front() {
            for &e in &inc[x] {
                if used_piece[e] {
                    continue;
                }
                let [a, b] = piece_edges[e];
                let y = if a as usize == x { b } else { a } as usize;
                if reached[y] {
                    continue;
                }
                used_piece[e] = true;
                reached[y] = true;
                tree.parents[y] = Some(x as u32);
                tree.bones.push([x as u32, y as u32]);
                tree.bone_piece.push(Some(e));
                queue.push_back(y);
            }
        }
    };
    grow(root, &mut reached, &mut tree);
    while let Some(_first) = reached.iter().position(|r| !r) {
        let mut link: Option<(f64, usize, usize)> = None;
        for a in (0..nj).filter(|&a| reached[a]) {
            for b in (0..nj).filter(|&b| !reached[b]) {
                let d = (tree.joints[a] - tree.joints[b]).norm();
                if link.is_none_or(|l| d < l.0) {
                    link = Some((d, a, b));
                }
            }
        }
        let Some((_, a, b)) = link else { break };
        tree.parents[b] = Some(a as u32);
        tree.bones.push([a as u32, b as u32]);
        tree.bone_piece.push(None);
        grow(b, &mut reached, &mut tree);
    }
    tree
}

/// Step 6: each vertex hard-assigned to the bone of its piece; vertices of no bone's piece (the bone closing a
/// cycle was dropped) go to the nearest bone with data.
pub(super) fn hard_labels(
    tree: &BoneTree,
    pieces: &[Piece],
    units: &[Vec<Vec<u32>>],
    rest: &[V3],
) -> Vec<u32> {
    let n = rest.len();
    let nb = tree.bones.len();
    let mut label = vec![u32::MAX; n];
    for (b, p) in tree.bone_piece.iter().enumerate() {
        if let Some(e) = p {
            let pc = pieces[*e];
            for unit in &units[pc.curve][pc.lo..=pc.hi] {
                for &v in unit {
                    label[v as usize] = b as u32;
                }
            }
        }
    }
    if label.contains(&u32::MAX) {
        let (joints, bones) = (&tree.joints, &tree.bones);
        let seg = |b: usize, u: &V3| {
            let (a, c) = (joints[bones[b][0] as usize], joints[bones[b][1] as usize]);
            let d = c - a;
            let s = if d.norm_squared() > 0.0 {
                ((u - a).dot(&d) / d.norm_squared()).clamp(0.0, 1.0)
            } else {
                0.0
            };
            (u - (a + s * d)).norm()
        };
        let with_data: Vec<usize> = (0..nb).filter(|&b| tree.bone_piece[b].is_some()).collect();
        let pool: Vec<usize> = if with_data.is_empty() {
            (0..nb).collect()
        } else {
            with_data
        };
        for v in 0..n {
            if label[v] == u32::MAX {
                let u = rest[v];
                if let Some(&b) = pool
                    .iter()
                    .min_by(|&&a, &&b| seg(a, &u).total_cmp(&seg(b, &u)))
                {
                    label[v] = b as u32;
                }
            }
        }
    }
    label
}

/// Step 6: bones with too few vertices take the motion of their parent bone (or of the nearest bone with data).
pub(super) fn borrow_parent_motion(transforms: &mut [Vec<Rt>], label: &[u32], tree: &BoneTree) {
    let (joints, bones) = (&tree.joints, &tree.bones);
    let nb = bones.len();
    let mut size = vec![0usize; nb];
    for &l in label {
        if (l as usize) < nb {
            size[l as usize] += 1;
        }
    }
    let bone_of_child: HashMap<u32, usize> =
        bones.iter().enumerate().map(|(b, e)| (e[1], b)).collect();
    let mid = |b: usize| (joints[bones[b][0] as usize] + joints[bones[b][1] as usize]) / 2.0;
    for b in 0..nb {
        if size[b] >= 3 {
            continue;
        }
        let src = bone_of_child
            .get(&bones[b][0])
            .copied()
            .filter(|&pb| pb < b || size[pb] >= 3)
            .or_else(|| {
                (0..nb).filter(|&o| size[o] >= 3).min_by(|&x, &y| {
                    (mid(x) - mid(b))
                        .norm()
                        .total_cmp(&(mid(y) - mid(b)).norm())
                })
            });
        if let Some(s) = src {
            for f in transforms.iter_mut() {
                f[b] = f[s];
            }
        }
    }
}

/// Step 6: the curve-node vertex set of every joint for its motion (Eq. 14): exactly the joint's node (the
/// matching by position of [`joint_vertex_sets_from_curve`] can tie for coincident nodes), or that matching's
/// set when the node has no vertices.
pub(super) fn joint_sets(curve: &CurveSkeleton, tree: &BoneTree) -> Vec<Vec<u32>> {
    let sets = joint_vertex_sets_from_curve(&tree.joints, curve);
    tree.joint_node
        .iter()
        .zip(sets)
        .map(|(&k, s)| {
            if sets_nonempty(curve, k) {
                curve
                    .vertex_node
                    .iter()
                    .enumerate()
                    .filter(|(_, &x)| x == k)
                    .map(|(v, _)| v as u32)
                    .collect()
            } else {
                s
            }
        })
        .collect()
}

pub(super) fn sets_nonempty(curve: &CurveSkeleton, k: u32) -> bool {
    curve.vertex_node.contains(&k)
}
