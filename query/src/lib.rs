//! The query side: a DataFusion session over the sealed log, SQL views with Rust
//! UDFs, formula-versioned derivation into Parquet, and export. This crate never
//! decodes video and never writes the log except through `crosswatch-store`.

pub mod count_lines;
pub mod counts;
pub mod derive;
pub mod encounters;
pub mod error;
pub mod export;
pub mod grid;
pub mod kinematics;
pub mod manifest_table;
pub mod movements;
pub mod partition;
pub mod pet;
pub mod risk;
pub mod samples;
pub mod session;
pub mod speeds;
pub mod udf;
pub mod views;

pub use derive::{DeriveOptions, DeriveReport, derive, derive_partitions, derive_with_site};
pub use error::{QueryError, Result};
pub use session::{Session, open, run_sql, stream_sql};
