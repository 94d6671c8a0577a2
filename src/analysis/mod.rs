//! What the engineer reads: embeddings of every timestep, their PCA,
//! deformation branches found without labels, and per-patch pattern scores,
//! plus the pictures of them.
//!
//! Everything here except [`plot`] and [`render`] (which write files) is
//! pure: numbers in, numbers out.

pub mod plot;
pub mod render;
