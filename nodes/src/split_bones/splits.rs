//! Step 4 of [`super::split_bones`]: pieces of a curve split at the interior node minimising Eq. 9, greedily,
//! largest drop first, then the merge pass.

use rayon::prelude::*;

use super::cost::{Candidate, CurveCosts};
use super::{SplitOptions, SplitReport};

#[derive(Clone, Copy, Debug)]
pub(super) struct Piece {
    pub(super) curve: usize,
    /// Joint positions (indices into the curve path).
    pub(super) s: usize,
    pub(super) e: usize,
    /// Owned node positions (inclusive).
    pub(super) lo: usize,
    pub(super) hi: usize,
}

/// Step 4: split the curves greedily, largest drop first, then undo the splits the merge pass finds useless.
pub(super) fn split_pieces(
    curves: &[Vec<u32>],
    costs: &CurveCosts,
    opt: &SplitOptions,
) -> (Vec<Piece>, SplitReport) {
    let mut pieces: Vec<Piece> = curves
        .iter()
        .enumerate()
        .map(|(c, p)| Piece {
            curve: c,
            s: 0,
            e: p.len() - 1,
            lo: 0,
            hi: p.len() - 1,
        })
        .collect();
    let mut cand: Vec<Option<Candidate>> = pieces.par_iter().map(|p| costs.best(p)).collect();
    let mut splits = vec![0usize; curves.len()];
    let mut report = SplitReport {
        curves: curves.len(),
        ..Default::default()
    };
    while pieces.len() < opt.max_bones {
        let pick = (0..pieces.len())
            .filter(|&k| splits[pieces[k].curve] < opt.max_splits_per_curve)
            .filter_map(|k| cand[k].map(|c| (k, c)))
            .filter(|(_, c)| c.1 >= opt.epsilon_split)
            .max_by(|a, b| a.1 .1.total_cmp(&b.1 .1));
        let Some((k, (i, _, old, new))) = pick else {
            break;
        };
        let p = pieces[k];
        let a = Piece { e: i, hi: i, ..p };
        let b = Piece {
            s: i,
            lo: i + 1,
            ..p
        };
        pieces[k] = a;
        pieces.push(b);
        cand[k] = costs.best(&a);
        cand.push(costs.best(&b));
        splits[p.curve] += 1;
        report.splits += 1;
        report.drops.push((old, new));
    }
    merge_pieces(&mut pieces, &mut splits, &mut report, costs, opt);
    (pieces, report)
}

/// Step 4, merge pass: undo a split when the same criterion would not split the merged piece at all (greedy
/// splitting of a curve with several hinges can first cut a rigid part in the middle).
pub(super) fn merge_pieces(
    pieces: &mut Vec<Piece>,
    splits: &mut [usize],
    report: &mut SplitReport,
    costs: &CurveCosts,
    opt: &SplitOptions,
) {
    loop {
        let mut best_merge: Option<(usize, usize, f64)> = None;
        for a in 0..pieces.len() {
            for b in 0..pieces.len() {
                let (pa, pb) = (pieces[a], pieces[b]);
                if a == b || pa.curve != pb.curve || pa.e != pb.s || pa.hi + 1 != pb.lo {
                    continue;
                }
                let merged = Piece {
                    e: pb.e,
                    hi: pb.hi,
                    ..pa
                };
                let drop = costs.best(&merged).map_or(0.0, |c| c.1);
                if drop < opt.epsilon_split && best_merge.is_none_or(|m| drop < m.2) {
                    best_merge = Some((a, b, drop));
                }
            }
        }
        let Some((a, b, _)) = best_merge else { break };
        let pb = pieces[b];
        pieces[a].e = pb.e;
        pieces[a].hi = pb.hi;
        pieces.remove(b);
        splits[pb.curve] -= 1;
        report.splits -= 1;
        report.merges += 1;
    }
}
