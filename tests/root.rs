//! The one integration-test binary: every test module of `tests/` is a `mod` here, so the
//! workspace links one test executable instead of one per file.

mod bad_input;
mod cli;
mod codegen;
mod extremes;
// The fuzz targets' checks and their kept inputs (regression tests), replayed on stable.
#[path = "fuzz/src/lib.rs"]
mod fuzz_inputs;
mod gpu_build;
// The package targets Linux machines (Vulkan loader .debs, /proc, bash).
#[cfg(target_os = "linux")]
mod gpu_package;
mod proptests;
mod render;
mod scenes;
mod soak;
mod templates;
mod threads;
mod trace;
