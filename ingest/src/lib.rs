//! Inputs to events. This crate turns files (trajectory CSV, video) into typed
//! events from `crosswatch-schema`; it never opens the store: the binary hands its
//! events to `crosswatch-store`'s log API.

pub mod detect;
pub mod error;
pub mod trajectory_csv;
pub mod video;

pub use error::{IngestError, Result};
