//! Step 4 of the curve skeleton: prune short leaf branches into their junction.

use super::skel::Skel;

/// Step 4: prune leaf branches whose path to a junction has ≤ `len` nodes (junction included).
pub(super) fn prune_leaves(s: &mut Skel, len: usize) -> usize {
    let mut removed = 0;
    loop {
        let mut changed = false;
        for leaf in 0..s.pos.len() as u32 {
            if !s.alive[leaf as usize] || s.deg(leaf) != 1 {
                continue;
            }
            let mut path = vec![leaf];
            let mut prev = leaf;
            let Some(&first) = s.adj[leaf as usize].iter().next() else {
                continue;
            };
            let mut cur = first;
            while s.deg(cur) == 2 && path.len() < len {
                path.push(cur);
                let next = s.adj[cur as usize].iter().copied().find(|&x| x != prev);
                prev = cur;
                match next {
                    Some(nx) => cur = nx,
                    None => break,
                }
            }
            if s.deg(cur) > 2 && path.len() < len {
                for &p in &path {
                    s.kill(p, cur);
                }
                removed += path.len();
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    removed
}
