//! `crosswatch job run job.toml`: one unit of work for a scheduler (cron, Slurm,
//! Kubernetes Jobs, Airflow). A job has its own SQLite log (a scratch folder) and
//! seals into a shared dataset; jobs for different cameras or hours run at the same
//! time without coordination (`docs/dataset.md`).
//!
//! ```toml
//! kind = "import_trajectories"          # or "ingest_video"
//! dataset_url = "s3://city/crosswatch"  # or file:///abs/path, or a folder
//! store = "scratch/job-0001"            # this job's own log (relative to the job file)
//! start = "2009-03-31T12:00:00Z"        # UTC time of t = 0 / of the first frame
//! inputs = ["hour-12.csv"]              # trajectory CSVs, or videos
//! site = "pets2009"                     # import_trajectories only
//! camera = "view_001.toml"              # ingest_video only: the camera file
//! [parameters]                          # ingest_video only: ingest flags
//! motion_only = true
//! max_frames = 250
//! ```

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use serde::Deserialize;

#[derive(Subcommand, Debug)]
pub enum JobCommand {
    /// Run the job a `job.toml` describes.
    Run {
        /// The job manifest.
        job: PathBuf,
    },
}

/// A job manifest.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Job {
    pub kind: JobKind,
    pub dataset_url: String,
    pub store: PathBuf,
    #[serde(default = "zero")]
    pub start: String,
    pub inputs: Vec<PathBuf>,
    pub site: Option<String>,
    pub camera: Option<PathBuf>,
    #[serde(default)]
    pub parameters: toml::Table,
}

#[derive(Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum JobKind {
    ImportTrajectories,
    IngestVideo,
}

fn zero() -> String {
    "0".into()
}

/// `crosswatch ingest`'s flags, parsed from the job's parameters.
#[derive(Parser, Debug)]
struct IngestFlags {
    #[command(flatten)]
    args: crate::ingest_cmd::IngestArgs,
}

impl Job {
    pub fn load(path: &Path) -> Result<Job> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read the job file", path.display()))?;
        let mut job: Job = toml::from_str(&text)
            .with_context(|| format!("{}: not a valid job file", path.display()))?;
        let base = path.parent().unwrap_or(Path::new("."));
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
        if !job.dataset_url.contains("://") {
            job.dataset_url = rel(Path::new(&job.dataset_url)).display().to_string();
        }
        if job.inputs.is_empty() {
            bail!("{}: `inputs` is empty", path.display());
        }
        match job.kind {
            JobKind::ImportTrajectories if job.site.is_none() => {
                bail!(
                    "{}: an import_trajectories job needs `site`",
                    path.display()
                )
            }
            JobKind::ImportTrajectories if !job.parameters.is_empty() => bail!(
                "{}: an import_trajectories job takes no [parameters]",
                path.display()
            ),
            JobKind::IngestVideo if job.camera.is_none() => {
                bail!(
                    "{}: an ingest_video job needs `camera` (the camera file)",
                    path.display()
                )
            }
            _ => {}
        }
        Ok(job)
    }

    /// `crosswatch ingest` arguments for one video of the job.
    fn ingest_args(&self, video: &Path) -> Result<crate::ingest_cmd::IngestArgs> {
        let mut argv: Vec<String> = vec!["ingest".into(), video.display().to_string()];
        argv.push("--camera".into());
        argv.push(
            self.camera
                .as_ref()
                .expect("checked on load")
                .display()
                .to_string(),
        );
        argv.push("--start".into());
        argv.push(self.start.clone());
        for (key, value) in &self.parameters {
            let flag = format!("--{}", key.replace('_', "-"));
            match value {
                toml::Value::Boolean(true) => argv.push(flag),
                toml::Value::Boolean(false) => {}
                toml::Value::String(s) => argv.extend([flag, s.clone()]),
                toml::Value::Integer(_) | toml::Value::Float(_) => {
                    argv.extend([flag, value.to_string()])
                }
                other => bail!("parameter {key} = {other}: expected a string, number or boolean"),
            }
        }
        Ok(IngestFlags::try_parse_from(&argv)
            .with_context(|| format!("job parameters as ingest flags: {}", argv[2..].join(" ")))?
            .args)
    }
}

pub fn run(cmd: &JobCommand) -> Result<()> {
    let JobCommand::Run { job } = cmd;
    let spec = Job::load(job)?;
    crate::set_dataset_url(&spec.dataset_url)?;
    match spec.kind {
        JobKind::ImportTrajectories => {
            for input in &spec.inputs {
                let args = crate::ImportTrajectoriesArgs {
                    file: input.clone(),
                    site: spec.site.clone().expect("checked on load"),
                    start: spec.start.clone(),
                };
                crate::import_trajectories(&spec.store, &args)?;
            }
        }
        JobKind::IngestVideo => {
            for input in &spec.inputs {
                let args = spec.ingest_args(input)?;
                crate::ingest_cmd::run(&spec.store, &args)?;
            }
        }
    }
    println!(
        "job {} done: {} input(s) sealed into {}",
        job.display(),
        spec.inputs.len(),
        spec.dataset_url
    );
    Ok(())
}
