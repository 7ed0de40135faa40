//! The jobs crosswatch runs, composed from the library crates: what a command does
//! between parsing its arguments and printing its result.
//!
//! - [`StoreConfig`]: where the log is and where its segments go; every job opens
//!   the store through it (no process-wide state).
//! - [`camera_ingest`]: one camera's video → checkpointed batches in the log.
//! - [`recordings`]: a camera's files (a folder, a glob) in time order, each its own run.
//! - [`stream_ingest`]: a live camera, one run per UTC hour, through losses and restarts.
//! - [`site_ingest`]: every camera of a site in parallel, fused on the ground plane.
//! - [`watch`]: every live camera of a site, with a fused run per period (from the log).
//! - [`import`]: a trajectory CSV into the log.
//! - [`reproject`]: world points again after a calibration change (no video).
//! - [`derive`]: re-projection, then every derived view of a formula set.
//! - [`job`]: a `job.toml` for schedulers, typed.
//! - [`eval_world`]: a run's ground tracks against world ground truth.
//! - [`export`]: a run's track points as a MOTChallenge file.
//!
//! Nothing here prints: long work reports through [`Progress`], and every job
//! returns a summary for the caller to show.

pub mod camera_ingest;
pub mod derive;
pub mod error;
pub mod eval_world;
pub mod export;
pub mod import;
pub mod job;
pub mod progress;
pub mod recordings;
pub mod reproject;
pub mod site_ingest;
pub mod store_config;
pub mod stream_ingest;
pub mod watch;

pub use error::{Context, OrchestrateError, Result};
pub use progress::{NoProgress, Progress};
pub use store_config::StoreConfig;
