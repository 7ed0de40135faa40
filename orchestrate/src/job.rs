//! Running a `job.toml` (its format: `crosswatch_schema::job_file`): each input in
//! turn into the job's own log, sealed into the job's dataset.

use std::path::Path;

pub use crosswatch_schema::job_file::{IngestParameters, JobFile, JobKind};

use crate::camera_ingest::{
    DEFAULT_BATCH_FRAMES, DEFAULT_DETECT_EVERY, DetectorChoice, IngestOptions, IngestSummary,
    ingest_camera, parse_start_unix_s,
};
use crate::error::{Context, OrchestrateError, Result};
use crate::import::{ImportSummary, import_trajectories};
use crate::progress::Progress;
use crate::store_config::StoreConfig;

/// A checked job file, ready to run.
#[derive(Debug, Clone)]
pub struct Job {
    file: JobFile,
}

impl std::ops::Deref for Job {
    type Target = JobFile;
    fn deref(&self) -> &JobFile {
        &self.file
    }
}

/// What a job did, per input.
#[derive(Debug)]
pub enum JobOutcome {
    Imported(Vec<ImportSummary>),
    Ingested(Vec<IngestSummary>),
}

/// Where a job's ingest takes what its parameters leave unset (the caller's
/// `--model` / `--ort-lib`, from flags or its environment).
#[derive(Debug, Clone, Default)]
pub struct JobDefaults {
    pub model: Option<std::path::PathBuf>,
    pub ort_lib: Option<std::path::PathBuf>,
}

impl Job {
    /// Reads and checks a job file; relative paths are relative to its folder.
    pub fn load(path: &Path) -> Result<Job> {
        let text = std::fs::read_to_string(path).map_err(|source| OrchestrateError::Io {
            path: path.to_owned(),
            what: "cannot read the job file",
            source,
        })?;
        Job::parse(&text, path.parent().unwrap_or(Path::new(".")))
            .with_context(|| format!("{}: not a valid job file", path.display()))
    }

    /// A job from its text, paths resolved against `base`.
    pub fn parse(text: &str, base: &Path) -> Result<Job> {
        Ok(Job {
            file: JobFile::parse(text, base)?,
        })
    }

    /// The store configuration of this job: its own log, sealing into its dataset,
    /// with the object-store options of `base`.
    pub fn store_config(&self, base: &StoreConfig) -> StoreConfig {
        StoreConfig {
            dir: self.store.clone(),
            dataset_url: Some(self.dataset_url.clone()),
            object_store_options: base.object_store_options.clone(),
            lock_wait: base.lock_wait,
        }
    }

    /// The ingest options of an `ingest_video` job.
    pub fn ingest_options(&self, defaults: &JobDefaults) -> Result<IngestOptions> {
        let p = &self.parameters;
        let options = IngestOptions {
            detector: DetectorChoice::from_flags(
                p.model.as_deref().or(defaults.model.as_deref()),
                p.ort_lib.as_deref().or(defaults.ort_lib.as_deref()),
                p.motion_only,
            )?,
            detect_every: p.detect_every.unwrap_or(DEFAULT_DETECT_EVERY),
            fps: p.fps,
            start_unix_s: parse_start_unix_s("start", &self.start)?,
            batch_frames: p.batch_frames.unwrap_or(DEFAULT_BATCH_FRAMES),
            max_frames: p.max_frames,
            seal_every_batches: p.seal_every_batches.unwrap_or(0),
        };
        Ok(options)
    }

    /// Runs every input of the job, one after another.
    pub fn run(
        &self,
        base: &StoreConfig,
        defaults: &JobDefaults,
        progress: &dyn Progress,
    ) -> Result<JobOutcome> {
        let config = self.store_config(base);
        match self.kind {
            JobKind::ImportTrajectories => {
                let site = self
                    .site
                    .as_deref()
                    .ok_or_else(|| OrchestrateError::Internal("checked on load: a site".into()))?;
                let start_unix_s = parse_start_unix_s("start", &self.start)?;
                let mut done = Vec::new();
                for input in &self.inputs {
                    done.push(import_trajectories(
                        &config,
                        input,
                        site,
                        start_unix_s,
                        progress,
                    )?);
                }
                Ok(JobOutcome::Imported(done))
            }
            JobKind::IngestVideo => {
                let camera = self.camera.as_deref().ok_or_else(|| {
                    OrchestrateError::Internal("checked on load: a camera".into())
                })?;
                let options = self.ingest_options(defaults)?;
                let mut done = Vec::new();
                for input in &self.inputs {
                    done.push(ingest_camera(&config, input, camera, &options, progress)?);
                }
                Ok(JobOutcome::Ingested(done))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const INGEST: &str = "kind = \"ingest_video\"\n\
        dataset_url = \"ds\"\n\
        store = \"scratch/job\"\n\
        inputs = [\"a.avi\"]\n\
        camera = \"cam.toml\"\n";

    use std::path::PathBuf;

    #[test]
    fn parameters_are_typed_and_paths_relative_to_the_job_file() {
        let text = format!(
            "{INGEST}[parameters]\nmotion_only = true\nmax_frames = 250\nmodel = \"m.onnx\"\n"
        );
        let job = Job::parse(&text, Path::new("/jobs")).unwrap();
        assert_eq!(job.store, Path::new("/jobs/scratch/job"));
        assert_eq!(job.inputs, [PathBuf::from("/jobs/a.avi")]);
        assert_eq!(job.dataset_url, "/jobs/ds");
        assert_eq!(
            job.parameters.model.as_deref(),
            Some(Path::new("/jobs/m.onnx"))
        );
        let options = job.ingest_options(&JobDefaults::default()).unwrap();
        assert_eq!(options.detector, DetectorChoice::Motion);
        assert_eq!(options.max_frames, Some(250));
        assert_eq!(options.detect_every, DEFAULT_DETECT_EVERY);
        assert_eq!(options.batch_frames, DEFAULT_BATCH_FRAMES);
    }

    #[test]
    fn unknown_or_mistyped_parameters_are_refused_by_name() {
        for (bad, named) in [
            ("detect_evry = 2", "detect_evry"),
            ("max_frames = \"many\"", "max_frames"),
        ] {
            let text = format!("{INGEST}[parameters]\n{bad}\n");
            let e = Job::parse(&text, Path::new("/jobs"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(named), "{bad}: {e}");
        }
        // A model without ONNX Runtime's library cannot run.
        let text = format!("{INGEST}[parameters]\nmodel = \"m.onnx\"\n");
        let job = Job::parse(&text, Path::new("/jobs")).unwrap();
        let e = job.ingest_options(&JobDefaults::default()).unwrap_err();
        assert!(e.to_string().contains("--ort-lib"), "{e}");
        let defaults = JobDefaults {
            model: None,
            ort_lib: Some("/lib/libonnxruntime.so".into()),
        };
        assert!(matches!(
            job.ingest_options(&defaults).unwrap().detector,
            DetectorChoice::Yolox { .. }
        ));
    }
}
