//! Step 7 of the curve skeleton: merge adjacent nodes closer than `merge_distance`.

use std::collections::BinaryHeap;

use super::skel::Skel;

/// Step 7: merge adjacent nodes closer than `d` (shortest edge first, into the midpoint).
pub(super) fn merge_close(s: &mut Skel, d: f64) -> usize {
    #[derive(PartialEq)]
    struct E(f64, u32, u32);
    impl Eq for E {}
    impl PartialOrd for E {
        fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
            Some(self.cmp(o))
        }
    }
    impl Ord for E {
        fn cmp(&self, o: &Self) -> std::cmp::Ordering {
            o.0.total_cmp(&self.0)
        }
    }
    let mut heap = BinaryHeap::new();
    for e in s.edges() {
        heap.push(E(
            (s.pos[e[0] as usize] - s.pos[e[1] as usize]).norm(),
            e[0],
            e[1],
        ));
    }
    let mut merged = 0;
    while let Some(E(len, a, b)) = heap.pop() {
        if len > d {
            break;
        }
        if !s.alive[a as usize] || !s.alive[b as usize] || !s.adj[a as usize].contains(&b) {
            continue;
        }
        let mid = (s.pos[a as usize] + s.pos[b as usize]) * 0.5;
        let nb: Vec<u32> = s.adj[b as usize]
            .iter()
            .copied()
            .filter(|&x| x != a)
            .collect();
        s.kill(b, a);
        s.pos[a as usize] = mid;
        for x in nb {
            s.connect(a, x);
        }
        for &x in &s.adj[a as usize] {
            heap.push(E((s.pos[a as usize] - s.pos[x as usize]).norm(), a, x));
        }
        merged += 1;
    }
    merged
}
