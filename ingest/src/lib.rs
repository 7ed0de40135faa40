//! Inputs to events. This crate turns files (trajectory CSV, video) into typed
//! events from `crosswatch-schema`; it never opens the store: the binary hands its
//! events to `crosswatch-store`'s log API.

pub mod calibrate;
pub mod container;
pub mod decode;
pub mod detect;
pub mod error;
pub mod pipeline;
pub mod refine;
pub mod stream;
pub mod track;
pub mod trajectory_csv;
pub mod video;

pub use error::{IngestError, Result};

/// The OpenCV this crosswatch decodes and processes video with ("4.6.0").
pub fn opencv_version() -> String {
    opencv::core::get_version_string().unwrap_or_else(|e| format!("unknown ({e})"))
}
