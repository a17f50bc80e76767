//! Step 3 of the curve skeleton: collapse every cycle into one node at the mean of its nodes.

use std::collections::{BTreeSet, HashSet};

use crate::types::V3;

use super::skel::Skel;

/// Step 3: collapse every cycle into one node at the mean of its nodes (repeated until acyclic).
pub(super) fn collapse_cycles(s: &mut Skel) -> usize {
    let mut collapsed = 0;
    while let Some(cycle) = find_cycle(s) {
        let mean = cycle.iter().map(|&c| s.pos[c as usize]).sum::<V3>() / cycle.len() as f64;
        let inside: HashSet<u32> = cycle.iter().copied().collect();
        let mut outside = BTreeSet::new();
        for &c in &cycle {
            for &b in &s.adj[c as usize] {
                if !inside.contains(&b) {
                    outside.insert(b);
                }
            }
        }
        let new = s.add(mean);
        for &c in &cycle {
            s.kill(c, new);
        }
        for b in outside {
            s.connect(new, b);
        }
        collapsed += 1;
    }
    collapsed
}

fn find_cycle(s: &Skel) -> Option<Vec<u32>> {
    let k = s.pos.len();
    let mut state = vec![0u8; k];
    let mut parent = vec![u32::MAX; k];
    for root in 0..k {
        if !s.alive[root] || state[root] != 0 {
            continue;
        }
        let mut stack: Vec<(u32, Vec<u32>, usize)> =
            vec![(root as u32, s.adj[root].iter().copied().collect(), 0)];
        state[root] = 1;
        while let Some(top) = stack.last_mut() {
            let u = top.0;
            if top.2 < top.1.len() {
                let w = top.1[top.2];
                top.2 += 1;
                if w == parent[u as usize] {
                    continue;
                }
                match state[w as usize] {
                    1 => {
                        let at = stack.iter().rposition(|e| e.0 == w).unwrap_or(0);
                        return Some(stack[at..].iter().map(|e| e.0).collect());
                    }
                    0 => {
                        parent[w as usize] = u;
                        state[w as usize] = 1;
                        let nb = s.adj[w as usize].iter().copied().collect();
                        stack.push((w, nb, 0));
                    }
                    _ => {}
                }
            } else {
                state[u as usize] = 2;
                stack.pop();
            }
        }
    }
    None
}
