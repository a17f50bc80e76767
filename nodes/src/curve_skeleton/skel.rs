//! The working skeleton that steps 1–7 of [`super`] edit: nodes with positions and adjacency, killed nodes
//! forwarding their vertices to the node that absorbed them.

use std::collections::BTreeSet;

use crate::types::V3;

/// Working skeleton: positions, adjacency, liveness, and a forward pointer for killed nodes.
#[derive(Clone, Debug, Default)]
pub(super) struct Skel {
    pub(super) pos: Vec<V3>,
    pub(super) adj: Vec<BTreeSet<u32>>,
    pub(super) alive: Vec<bool>,
    fwd: Vec<u32>,
}

impl Skel {
    pub(super) fn add(&mut self, p: V3) -> u32 {
        self.pos.push(p);
        self.adj.push(BTreeSet::new());
        self.alive.push(true);
        self.fwd.push(u32::MAX);
        (self.pos.len() - 1) as u32
    }
    pub(super) fn connect(&mut self, a: u32, b: u32) {
        if a != b {
            self.adj[a as usize].insert(b);
            self.adj[b as usize].insert(a);
        }
    }
    pub(super) fn deg(&self, a: u32) -> usize {
        self.adj[a as usize].len()
    }
    /// Kill `a`, sending its vertices to `to`.
    pub(super) fn kill(&mut self, a: u32, to: u32) {
        let nb: Vec<u32> = self.adj[a as usize].iter().copied().collect();
        for b in nb {
            self.adj[b as usize].remove(&a);
        }
        self.adj[a as usize].clear();
        self.alive[a as usize] = false;
        self.fwd[a as usize] = to;
    }
    fn resolve(&self, mut a: u32) -> u32 {
        let mut guard = 0;
        while (a as usize) < self.fwd.len() && !self.alive[a as usize] && guard < self.fwd.len() {
            a = self.fwd[a as usize];
            guard += 1;
        }
        a
    }
    /// Renumber the live nodes; labels are resolved and remapped.
    pub(super) fn compact(&self, labels: &mut [u32]) -> Skel {
        let mut map = vec![u32::MAX; self.pos.len()];
        let mut out = Skel::default();
        #[allow(clippy::needless_range_loop)] // i indexes alive, pos and map together
        for i in 0..self.pos.len() {
            if self.alive[i] {
                map[i] = out.add(self.pos[i]);
            }
        }
        for i in 0..self.pos.len() {
            if self.alive[i] {
                for &j in &self.adj[i] {
                    if map[j as usize] != u32::MAX {
                        out.connect(map[i], map[j as usize]);
                    }
                }
            }
        }
        for l in labels.iter_mut() {
            if *l != u32::MAX {
                let r = self.resolve(*l);
                *l = map.get(r as usize).copied().unwrap_or(u32::MAX);
            }
        }
        out
    }
    pub(super) fn edges(&self) -> Vec<[u32; 2]> {
        let mut e = Vec::new();
        for (a, l) in self.adj.iter().enumerate() {
            if self.alive[a] {
                for &b in l {
                    if (a as u32) < b {
                        e.push([a as u32, b]);
                    }
                }
            }
        }
        e
    }
    /// Connected component id of every node (dead nodes: u32::MAX).
    pub(super) fn components(&self) -> (Vec<u32>, usize) {
        let mut c = vec![u32::MAX; self.pos.len()];
        let mut k = 0;
        for s in 0..self.pos.len() {
            if !self.alive[s] || c[s] != u32::MAX {
                continue;
            }
            let mut st = vec![s as u32];
            c[s] = k;
            while let Some(u) = st.pop() {
                for &w in &self.adj[u as usize] {
                    if c[w as usize] == u32::MAX {
                        c[w as usize] = k;
                        st.push(w);
                    }
                }
            }
            k += 1;
        }
        (c, k as usize)
    }
}
