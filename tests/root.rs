//! The one integration-test binary: every test module of `tests/` is a `mod` here, so the
//! workspace links one test executable instead of one per file.

mod bad_input;
mod cli;
mod codegen;
mod extremes;
mod gpu_build;
// The package targets Linux machines (Vulkan loader .debs, /proc, bash).
#[cfg(target_os = "linux")]
mod gpu_package;
mod proptests;
mod render;
mod scenes;
mod trace;
