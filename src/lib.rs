//! # cosma
//!
//! Analyses deforming surface meshes while a simulation runs, with the
//! spectral CoSMA autoencoder on semi-regular meshes.
//!
//! # Layout
//!
//! - [`api`]: the daemon's HTTP API (components, scores, embedding, VTK, alerts, metrics).
//! - [`analysis`]: PCA, deformation branches, per-patch pattern scores and
//!   their pictures.
//! - [`config`]: the daemon's configuration file, its defaults and validation.
//! - [`component`]: one component prepared for encoding (remesh once, frame).
//! - [`decisions`]: the daemon's decisions over stored records (a finished
//!   run's alert, a component's branches and scores), as pure functions.
//! - [`daemon`]: the long-running service: watching solver output, ingest,
//!   store and HTTP API.
//! - [`mesh`]: triangle meshes, their adjacency, OBJ / PLY / VTK files.
//! - [`model`]: the spectral CoSMA network (candle), losses and training.
//! - [`store`]: the daemon's sled store (components, runs, latents, alerts).
//! - [`source`]: solver output on disk: the per-component mesh-file layout,
//!   LS-DYNA d3plot families and their shell parts as components.
//! - [`semireg`]: semi-regular meshes (subdivision, ingest, patch grids) and
//!   the padded patches the network reads.
//! - [`example`]: meshes cosma generates itself (demo, tests, benchmarks).
//! - [`gallop`]: the GALLOP data set and the published protocol on it.
//! - [`mod@bench`]: timing of the hot paths, printed by `cosma bench`.
//! - [`cli`]: the commands of the `cosma` binary (argument types and their
//!   execution; `main.rs` only parses and calls).

#![warn(missing_docs)]

pub mod analysis;
pub mod api;
pub mod component;
pub mod config;
pub mod daemon;
pub mod decisions;
pub mod gallop;
pub mod mesh;
pub mod model;
pub mod semireg;
pub mod source;
pub mod store;
