//! Meshes drawn to PNG with a per-face scalar.
