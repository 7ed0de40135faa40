//! The `job.toml` format: one unit of work for a scheduler (cron, Slurm, Kubernetes
//! Jobs, Airflow). A job has its own SQLite log (a scratch folder) and seals into a
//! shared dataset; jobs for different cameras or hours run at the same time without
//! coordination (`docs/dataset.md`). Running one is `crosswatch-orchestrate`'s.
//!
//! ```toml
//! kind = "import_trajectories"          # or "ingest_video"
//! dataset_url = "s3://city/crosswatch"  # or file:///abs/path, or a folder
//! store = "scratch/job-0001"            # this job's own log (relative to the job file)
//! start = "2009-03-31T12:00:00Z"        # UTC time of t = 0 / of the first frame
//! inputs = ["hour-12.csv"]              # trajectory CSVs, or videos
//! site = "pets2009"                     # import_trajectories only
//! camera = "view_001.toml"              # ingest_video only: the camera file
//! [parameters]                          # ingest_video only: ingest options
//! motion_only = true
//! max_frames = 250
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::SchemaError;
use crate::layout;

/// A job file, paths resolved against its folder.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobFile {
    pub kind: JobKind,
    pub dataset_url: String,
    pub store: PathBuf,
    /// UTC time of t = 0 (imports) or of the first frame (videos): Unix seconds or
    /// RFC 3339, checked by [`JobFile::parse`] to be within the log's range.
    #[serde(default = "zero")]
    pub start: String,
    pub inputs: Vec<PathBuf>,
    pub site: Option<String>,
    pub camera: Option<PathBuf>,
    #[serde(default)]
    pub parameters: IngestParameters,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum JobKind {
    ImportTrajectories,
    IngestVideo,
}

/// An `ingest_video` job's `[parameters]`: the options of `crosswatch ingest`, by the
/// flags' names with `_` for `-`. Unset ones take the command's defaults.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct IngestParameters {
    pub model: Option<PathBuf>,
    pub ort_lib: Option<PathBuf>,
    #[serde(default)]
    pub motion_only: bool,
    pub detect_every: Option<u32>,
    pub fps: Option<f64>,
    pub batch_frames: Option<usize>,
    pub max_frames: Option<u64>,
    pub seal_every_batches: Option<usize>,
}

fn zero() -> String {
    "0".into()
}

impl JobFile {
    /// A job from its text, paths resolved against `base`; refused when a key is
    /// unknown or mistyped, `inputs` is empty, the kind lacks what it needs, or
    /// `start` is not a time in the log's range.
    pub fn parse(text: &str, base: &Path) -> Result<JobFile, SchemaError> {
        let bad = |reason: String| SchemaError::JobFile(reason);
        let mut job: JobFile = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        let rel = |p: &Path| {
            if p.is_absolute() {
                p.to_owned()
            } else {
                base.join(p)
            }
        };
        job.store = rel(&job.store);
        job.inputs = job.inputs.iter().map(|p| rel(p)).collect();
        job.camera = job.camera.as_deref().map(rel);
        job.parameters.model = job.parameters.model.as_deref().map(rel);
        job.parameters.ort_lib = job.parameters.ort_lib.as_deref().map(rel);
        if !job.dataset_url.contains("://") {
            job.dataset_url = rel(Path::new(&job.dataset_url)).display().to_string();
        }
        if job.inputs.is_empty() {
            return Err(bad("`inputs` is empty".into()));
        }
        match job.kind {
            JobKind::ImportTrajectories if job.site.is_none() => {
                return Err(bad("an import_trajectories job needs `site`".into()));
            }
            JobKind::ImportTrajectories if job.parameters != IngestParameters::default() => {
                return Err(bad(
                    "an import_trajectories job takes no [parameters]".into()
                ));
            }
            JobKind::IngestVideo if job.camera.is_none() => {
                return Err(bad(
                    "an ingest_video job needs `camera` (the camera file)".into()
                ));
            }
            _ => {}
        }
        if let Some(site) = &job.site {
            layout::validate_site_name(site)?;
        }
        job.start_unix_s()?;
        Ok(job)
    }

    /// `start` as Unix seconds.
    pub fn start_unix_s(&self) -> Result<f64, SchemaError> {
        let t_s = layout::parse_utc_s(&self.start).ok_or_else(|| {
            SchemaError::JobFile(format!(
                "start {:?}: expected Unix seconds or RFC 3339 UTC (2009-03-31T12:00:00Z)",
                self.start
            ))
        })?;
        match layout::utc_range_problem(t_s) {
            Some(problem) => Err(SchemaError::JobFile(format!(
                "start {:?}: {problem}",
                self.start
            ))),
            None => Ok(t_s),
        }
    }
}
