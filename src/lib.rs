//! # cosma
//!
//! Analyses deforming surface meshes while a simulation runs, with the
//! spectral CoSMA autoencoder on semi-regular meshes.
//!
//! # Layers
//!
//! Lowest first; a module imports only the ones above it in this list
//! (`tests/layers.rs` fails on an import that climbs, or on two files of
//! one module importing each other):
//!
//! - [`mesh`]: triangle meshes, their adjacency, geometry queries,
//!   repair, simplification, and the file formats (OBJ, PLY, VTK, d3plot).
//! - [`semireg`]: semi-regular meshes (subdivision, ingest, remeshing,
//!   transfer maps) and the padded patches the network reads.
//! - [`model`]: the spectral CoSMA network: one hand-written forward and
//!   backward for training, encoding and decoding; candle owns the
//!   parameters and is the test oracle.
//! - [`gallop`]: the GALLOP data set and the published protocol on it.
//! - [`analysis`]: PCA, deformation branches, per-patch pattern scores and
//!   their pictures.
//! - [`component`]: one component prepared for encoding (remeshed once,
//!   its frame).
//! - [`source`]: solver output on disk: which path is what (the layout),
//!   mesh-file runs, LS-DYNA d3plot families, whole-model VTK, and shell
//!   parts as components.
//! - [`config`]: the daemon's configuration file, one table per section,
//!   validated with errors naming the key.
//! - [`store`]: the daemon's sled store and its typed records.
//! - [`decisions`]: the daemon's decisions over stored records (a finished
//!   run's alert, a component's branches and scores), as pure functions.
//! - [`cluster`]: the transport past one machine: states over a NATS
//!   JetStream work queue, templates, latents and a lease in its buckets.
//! - [`api`]: the HTTP API, its answer types (shared with `cosma query`)
//!   and its metrics.
//! - [`daemon`]: the long-running service: watching, the ingest pipeline,
//!   the analyst, webhooks; [`daemon::service::Daemon`] starts and stops it.
//!
//! The `cosma` binary (`src/main.rs` and `src/cli/`: one file per command,
//! the benches and the demo data generators) sits on top and is not part of
//! the library.

#![warn(missing_docs)]

pub mod analysis;
pub mod api;
pub mod cluster;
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
