//! Seeded procedural scenes.
