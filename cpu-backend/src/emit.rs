//! Step 5 of a level, kernel `emit`: every task's output windows (its references, its leaf
//! triangles, its node), handed out so that the tasks write them in parallel.

use sahbvh_kernels::{GpuNode, NodeRecord, PrimRef};

/// Hands out ascending, non-overlapping windows of a buffer as separate mutable slices.
pub(crate) struct Windows<'a, T> {
    pub(crate) rest: &'a mut [T],
    /// Index in the buffer of `rest[0]`.
    at: u32,
}

impl<'a, T> Windows<'a, T> {
    pub(crate) fn new(buf: &'a mut [T]) -> Self {
        Windows { rest: buf, at: 0 }
    }

    /// The window `start..start + len`, which must start at or after the previous one's end.
    #[inline]
    pub(crate) fn take(&mut self, start: u32, len: u32) -> &'a mut [T] {
        let (_, tail) = std::mem::take(&mut self.rest).split_at_mut((start - self.at) as usize);
        let (mine, tail) = tail.split_at_mut(len as usize);
        self.rest = tail;
        self.at = start + len;
        mine
    }
}

/// What the partition job of one task writes: its references' window in the output buffer,
/// the same window of the triangle numbers, and its own node.
pub(crate) type TaskOutputs<'a> = (&'a mut [PrimRef], &'a mut [u32], &'a mut GpuNode);

/// [`TaskOutputs`] of every task, in one pass over the records (task ranges and nodes ascend
/// with the ordinal, in BFS order), so that the tasks write them in parallel.
pub(crate) fn task_outputs<'a>(
    refs: &'a mut [PrimRef],
    prims: &'a mut [u32],
    nodes: &'a mut [GpuNode],
    records: &[NodeRecord],
) -> Vec<TaskOutputs<'a>> {
    let (mut refs, mut prims, mut nodes) =
        (Windows::new(refs), Windows::new(prims), Windows::new(nodes));
    records
        .iter()
        .map(|r| {
            (
                refs.take(r.start, r.count),
                prims.take(r.start, r.count),
                &mut nodes.take(r.node, 1)[0],
            )
        })
        .collect()
}
