//! Shared support for the integration tests: where the shared scenes are, and loud skipping.

use std::path::PathBuf;

/// The shared scene folder (`../shared/scenes` beside the repository), if present.
pub fn shared_scenes() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/scenes");
    p.is_dir().then(|| p.canonicalize().unwrap_or(p))
}

/// Prints a skip message that shows up in test output.
pub fn skip(what: &str, why: &str) {
    eprintln!("SKIPPED {what}: {why}");
}

/// The shared scene file `file` (relative to `../shared/scenes`), or `None` after a skip
/// message for `what` when the folder or the file is absent.
pub fn shared_scene_file(what: &str, file: &str) -> Option<PathBuf> {
    let Some(root) = shared_scenes() else {
        skip(what, "../shared/scenes is absent");
        return None;
    };
    let path = root.join(file);
    if !path.is_file() {
        skip(what, &format!("{} is absent", path.display()));
        return None;
    }
    Some(path)
}

/// The snapshot text of a tree, the same from every backend: node, leaf and depth figures, the
/// SAH cost (K_T = K_I = 1, normalised by root area) to 6 significant digits, and
/// [`Bvh::digest`](sahbvh_kernels::Bvh::digest), which pins the tree bit for bit.
pub fn tree_digest(bvh: &sahbvh_kernels::Bvh) -> String {
    let s = bvh.stats(1.0, 1.0);
    format!(
        "nodes {}\nleaves {}\ndepth {}\nmax_leaf_size {}\nsah {} (K_T=1, K_I=1, normalised by root area)\ndigest {}\n",
        s.nodes,
        s.leaves,
        s.depth,
        s.max_leaf_size,
        significant(s.sah, 6),
        bvh.digest()
    )
}

/// `x` rounded to `digits` significant decimal digits, in plain notation.
pub fn significant(x: f64, digits: i32) -> String {
    if x == 0.0 || !x.is_finite() {
        return x.to_string();
    }
    let decimals = (digits - 1 - x.abs().log10().floor() as i32).max(0) as usize;
    format!("{x:.decimals$}")
}
pub mod soup;
