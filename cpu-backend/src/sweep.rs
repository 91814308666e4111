//! Full-sweep SAH reference builder.
