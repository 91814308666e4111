//! Shared support for the integration tests: where the shared scenes are, loud skipping (or
//! failing, when CI requires what is missing), and the workspace's binaries.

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

/// Whether the environment variable `name` is `1`: CI sets `SAHBVH_REQUIRE_GPU` and
/// `SAHBVH_REQUIRE_SCENES` so that a missing adapter or scene fails instead of skipping.
fn required(name: &str) -> bool {
    std::env::var(name).as_deref() == Ok("1")
}

/// Skips `what` loudly because `why` (a missing adapter); panics instead under
/// `SAHBVH_REQUIRE_GPU=1`.
pub fn skip_without_gpu(what: &str, why: &str) {
    if required("SAHBVH_REQUIRE_GPU") {
        panic!("{what}: SAHBVH_REQUIRE_GPU=1 but no GPU: {why}");
    }
    skip(what, why);
}

/// Skips `what` loudly because `why` (a missing shared scene); panics instead under
/// `SAHBVH_REQUIRE_SCENES=1`.
pub fn skip_without_scene(what: &str, why: &str) {
    if required("SAHBVH_REQUIRE_SCENES") {
        panic!("{what}: SAHBVH_REQUIRE_SCENES=1 but {why}");
    }
    skip(what, why);
}

/// The shared scene folder, or `None` after [`skip_without_scene`] for `what`.
pub fn shared_scenes_or_skip(what: &str) -> Option<PathBuf> {
    let root = shared_scenes();
    if root.is_none() {
        skip_without_scene(what, "../shared/scenes is absent");
    }
    root
}

/// The shared scene file `file` (relative to `../shared/scenes`), or `None` after
/// [`skip_without_scene`] for `what` when the folder or the file is absent.
pub fn shared_scene_file(what: &str, file: &str) -> Option<PathBuf> {
    let root = shared_scenes_or_skip(what)?;
    let path = root.join(file);
    if !path.is_file() {
        skip_without_scene(what, &format!("{} is absent", path.display()));
        return None;
    }
    Some(path)
}

/// A target of the `sahbvh` package that tests run as a user would.
#[derive(Clone, Copy, Debug)]
pub enum Target {
    /// A binary (`--bin`).
    Bin(&'static str),
    /// An example (`--example`).
    Example(&'static str),
}

/// A command running `target` of the `sahbvh` package from the system's temporary folder (scenes
/// are found relative to the arguments, never the working directory).
///
/// `CARGO_BIN_EXE_*` exists only for the tests of the package that owns a binary, and this
/// workspace keeps one test binary in `tests/`; so the target is built here through `escargot`
/// (`cargo build -p sahbvh` with this test's profile: a no-op when it is up to date), once per
/// target and test run.
pub fn sahbvh_command(target: Target) -> std::process::Command {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    static BUILT: OnceLock<Mutex<HashMap<String, PathBuf>>> = OnceLock::new();
    let key = format!("{target:?}");
    let mut built = BUILT
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let path = built
        .entry(key)
        .or_insert_with(|| {
            let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../runtime/Cargo.toml");
            let build = escargot::CargoBuild::new()
                .manifest_path(manifest)
                .package("sahbvh")
                .current_release();
            let build = match target {
                Target::Bin(name) => build.bin(name),
                Target::Example(name) => build.example(name),
            };
            build
                .run()
                .unwrap_or_else(|e| panic!("building {target:?} of sahbvh: {e}"))
                .path()
                .to_path_buf()
        })
        .clone();
    drop(built);
    let mut cmd = std::process::Command::new(path);
    cmd.current_dir(std::env::temp_dir());
    cmd
}

/// The snapshot text of a tree, the same from every backend: node, leaf and depth figures, the
/// SAH cost (K_T = K_I = 1, normalised by root area) to 6 significant digits, and
/// [`Bvh::digest`](sahbvh_kernels::Bvh::digest), which pins the tree bit for bit, and the digest
/// of its breadth-first renumbering, which pins it whatever the numbering.
pub fn tree_digest(bvh: &sahbvh_kernels::Bvh) -> String {
    let s = bvh.stats(1.0, 1.0);
    format!(
        "nodes {}\nleaves {}\ndepth {}\nmax_leaf_size {}\nsah {} (K_T=1, K_I=1, normalised by root area)\ndigest {}\nbreadth-first digest {}\n",
        s.nodes,
        s.leaves,
        s.depth,
        s.max_leaf_size,
        significant(s.sah, 6),
        bvh.digest(),
        // Numbering-independent: the same tree gives the same value in any node order.
        bvh.breadth_first().digest()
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
