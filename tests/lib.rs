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

pub mod soup;
