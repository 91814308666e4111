//! Step 2 of a level: bin sets merged in group order (a large node's partial reductions; every
//! node's own reduction runs in the split step). On the GPU the `bin` kernel's work groups merge
//! their bins into the task's set with atomics instead (the `task_sets` partial): keys merge by
//! min/max and counts add, so both give the same bins bit for bit.

use crate::bin::bin_merge;
use sahbvh_kernels::Bin;

/// Merges bin set `slot` of `sets` (consecutive sets of `out.len()` bins) into `out`.
pub(crate) fn merge_bin_set(out: &mut [Bin], sets: &[Bin], slot: usize) {
    let n = out.len();
    for (o, x) in out.iter_mut().zip(&sets[slot * n..(slot + 1) * n]) {
        bin_merge(o, x);
    }
}
