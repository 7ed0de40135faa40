//! A trajectory CSV (`track_id,class,t,x,y`) into the log, then sealed.

use std::path::Path;

use crosswatch_ingest::trajectory_csv::read_trajectory_csv;
use crosswatch_schema::{NewRun, RunKind, SOFTWARE_VERSION, layout};
use crosswatch_store::AppendOutcome;
use serde::Serialize;

use crate::camera_ingest::params_json;
use crate::error::Result;
use crate::progress::Progress;
use crate::store_config::StoreConfig;

/// What an import did.
#[derive(Debug, Clone)]
pub struct ImportSummary {
    pub outcome: AppendOutcome,
    /// Segments the seal after the import wrote.
    pub sealed_segments: usize,
}

#[derive(Serialize)]
struct ImportRunParams {
    start_unix_s: f64,
}

/// Imports `file` as trajectories of `site`, `t = 0` at `start_unix_s`. The whole
/// file is validated before anything is written; importing it again adds nothing.
pub fn import_trajectories(
    config: &StoreConfig,
    file: &Path,
    site: &str,
    start_unix_s: f64,
    progress: &dyn Progress,
) -> Result<ImportSummary> {
    layout::validate_site_name(site)?;
    progress.message(&format!("reading {}", file.display()));
    let csv = read_trajectory_csv(file, start_unix_s)?;
    progress.message(&format!(
        "appending {} tracks, {} points",
        csv.tracks.len(),
        csv.rows
    ));
    let mut store = config.open()?;
    let run = NewRun {
        kind: RunKind::ImportTrajectories,
        site: site.to_owned(),
        camera: None,
        source_path: file.display().to_string(),
        content_sha256: csv.content_sha256.clone(),
        params_json: params_json(&ImportRunParams { start_unix_s })?,
        software_version: SOFTWARE_VERSION.to_owned(),
    };
    let outcome = store.append_trajectory_import(&run, &csv.tracks)?;
    progress.message("sealing Parquet segments");
    let sealed = store.seal()?;
    progress.finish();
    Ok(ImportSummary {
        outcome,
        sealed_segments: sealed.len(),
    })
}
