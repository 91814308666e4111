//! The one integration-test binary: every test module of `tests/` is a `mod` here, so the
//! workspace links one test executable instead of one per file.

mod cli;
mod scenes;
mod extremes;
mod bad_input;
mod proptests;
mod render;
mod trace;
