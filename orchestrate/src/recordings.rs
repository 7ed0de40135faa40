//! A camera's recordings — many files, each a stretch of one timeline — ingested in time
//! order, each file its own video run at its own start time.
//!
//! A file's start time comes from one [`StartTimes`] source: the time its name carries (a
//! pattern), the container's `creation_time` (MP4/MOV), a CSV of `file,start` rows, or, for a
//! single file, `--start`. Every input is checked before the first file is ingested: a glob
//! that matches nothing, a name without the pattern, a file the CSV does not list, two files
//! starting at the same instant — each an error naming the file and nothing is logged.
//!
//! Files are taken in start order. After each, the timeline is checked against the next
//! file's start: a gap (the next file starts later than this one's last frame plus a frame
//! period) or an overlap (earlier) longer than the time source's resolution and two frame
//! periods is reported in the summary. Tracks do not continue from one file into the next:
//! each file is its own run, so ingesting a folder again adds nothing, and a new file at the
//! end adds one run.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crosswatch_schema::layout;
use serde::Serialize;

use crate::camera_ingest::{IngestOptions, IngestSummary, ingest_camera, parse_start_unix_s};
use crate::error::{Context, OrchestrateError, Result, invalid};
use crate::progress::Progress;
use crate::store_config::StoreConfig;

/// Where the files' start times come from.
#[derive(Debug, Clone, PartialEq)]
pub enum StartTimes {
    /// One file, starting at this Unix time (`--start`).
    Given(f64),
    /// The UTC time each file name carries, by a pattern (`--time-from-name`, see
    /// [`layout::parse_time_in_name`]).
    FromName(String),
    /// The container's `creation_time` (`--time-from-metadata`: MP4, MOV).
    FromContainer,
    /// A CSV with a `file` column (a file name or path) and a `start` column (Unix
    /// seconds or RFC 3339) (`--times`).
    FromCsv(PathBuf),
}

impl StartTimes {
    /// The resolution of the times, seconds: what a gap or overlap must exceed to be
    /// reported (names and headers of whole seconds hide up to 1 s).
    fn resolution_s(&self) -> f64 {
        match self {
            StartTimes::FromName(pattern) if !pattern.contains("%f") => 1.0,
            StartTimes::FromContainer => 1.0,
            _ => 0.0,
        }
    }
}

/// One file of a camera's timeline.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Recording {
    pub path: PathBuf,
    pub start_unix_s: f64,
}

/// A camera's files in start order, and how finely their start times are known.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Timeline {
    pub recordings: Vec<Recording>,
    /// Gaps and overlaps up to this many seconds are not reported.
    pub resolution_s: f64,
}

/// The files `inputs` name (paths, or globs matched in name order), each once, with their
/// start times, in start order. Errors name the input or file.
pub fn plan_recordings(inputs: &[String], times: &StartTimes) -> Result<Timeline> {
    let mut files: Vec<PathBuf> = Vec::new();
    for input in inputs {
        if input.contains(['*', '?', '[']) {
            let matched: Vec<PathBuf> = glob::glob(input)
                .map_err(|e| {
                    OrchestrateError::Invalid(format!("{input:?} is not a valid glob: {e}"))
                })?
                .filter_map(std::result::Result::ok)
                .filter(|p| p.is_file())
                .collect();
            if matched.is_empty() {
                return invalid(format!("{input:?} matches no file"));
            }
            files.extend(matched);
        } else {
            files.push(PathBuf::from(input));
        }
    }
    let mut seen = std::collections::HashSet::new();
    files.retain(|f| seen.insert(f.canonicalize().unwrap_or_else(|_| f.clone())));
    if files.is_empty() {
        return invalid("no video given");
    }
    let csv = match times {
        StartTimes::FromCsv(path) => Some(read_times_csv(path)?),
        _ => None,
    };
    let mut plan = Vec::with_capacity(files.len());
    for path in files {
        let start_unix_s = match times {
            StartTimes::Given(t) => {
                if seen.len() > 1 {
                    return invalid(format!(
                        "{} files given: --start times one file; give each its time with --time-from-name, --time-from-metadata or --times",
                        seen.len()
                    ));
                }
                *t
            }
            StartTimes::FromName(pattern) => {
                let name = path
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                layout::parse_time_in_name(&name, pattern).ok_or_else(|| {
                    OrchestrateError::Invalid(format!(
                        "{}: its name carries no time matching --time-from-name {pattern:?}",
                        path.display()
                    ))
                })?
            }
            StartTimes::FromContainer => {
                crosswatch_ingest::container::creation_time_unix_s(&path)?.ok_or_else(|| {
                    OrchestrateError::Invalid(format!(
                        "{}: its container leaves creation_time unset; give the start by --time-from-name or --times",
                        path.display()
                    ))
                })?
            }
            StartTimes::FromCsv(csv_path) => {
                let table = csv.as_ref().expect("read above");
                let by_path = table.get(&path.display().to_string());
                let by_name = path
                    .file_name()
                    .and_then(|n| table.get(&n.to_string_lossy().into_owned()));
                *by_path.or(by_name).ok_or_else(|| {
                    OrchestrateError::Invalid(format!(
                        "{}: not listed in {}",
                        path.display(),
                        csv_path.display()
                    ))
                })?
            }
        };
        if let Some(problem) = layout::utc_range_problem(start_unix_s) {
            return invalid(format!("{}: start time {problem}", path.display()));
        }
        plan.push(Recording { path, start_unix_s });
    }
    plan.sort_by(|a, b| a.start_unix_s.total_cmp(&b.start_unix_s));
    for pair in plan.windows(2) {
        if pair[0].start_unix_s == pair[1].start_unix_s {
            return invalid(format!(
                "{} and {} start at the same time ({}): one camera records one timeline",
                pair[0].path.display(),
                pair[1].path.display(),
                pair[0].start_unix_s
            ));
        }
    }
    Ok(Timeline {
        recordings: plan,
        resolution_s: times.resolution_s(),
    })
}

/// `file,start` rows → start time by the `file` text.
fn read_times_csv(path: &Path) -> Result<HashMap<String, f64>> {
    let bad = |reason: String| OrchestrateError::Invalid(format!("{}: {reason}", path.display()));
    let mut reader = csv::Reader::from_path(path).map_err(|e| bad(e.to_string()))?;
    let headers = reader.headers().map_err(|e| bad(e.to_string()))?.clone();
    let column = |name: &str| {
        headers
            .iter()
            .position(|h| h.trim() == name)
            .ok_or_else(|| bad(format!("no {name:?} column (expected file,start)")))
    };
    let (file_col, start_col) = (column("file")?, column("start")?);
    let mut table = HashMap::new();
    for (i, row) in reader.records().enumerate() {
        let line = i + 2;
        let row = row.map_err(|e| bad(format!("line {line}: {e}")))?;
        let file = row.get(file_col).unwrap_or("").trim().to_string();
        let start = row.get(start_col).unwrap_or("").trim();
        let t = parse_start_unix_s(&format!("{}:{line} start", path.display()), start)?;
        if table.insert(file.clone(), t).is_some() {
            return Err(bad(format!("line {line}: {file:?} is listed twice")));
        }
    }
    Ok(table)
}

/// Where the timeline of two consecutive files does not join up.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TimelineBreak {
    pub after: PathBuf,
    pub before: PathBuf,
    /// Next start − (last frame + one frame period), seconds: > 0 a gap, < 0 an overlap.
    pub seconds: f64,
}

/// One file's ingest within a timeline.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingSummary {
    pub path: PathBuf,
    pub start_unix_s: f64,
    /// Time of its last logged frame, Unix seconds.
    pub last_frame_unix_s: Option<f64>,
    pub ingest: IngestSummary,
}

/// What ingesting a camera's recordings did.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingsSummary {
    pub files: Vec<RecordingSummary>,
    pub gaps: Vec<TimelineBreak>,
    pub overlaps: Vec<TimelineBreak>,
}

/// Ingests each recording of `timeline` (from [`plan_recordings`]) as its own run of the camera
/// of `camera_file`, in order; `options.start_unix_s` is replaced by each file's start. A
/// file that fails stops the ingest with an error naming it (the files before it stay
/// logged; running again resumes it).
pub fn ingest_recordings(
    config: &StoreConfig,
    timeline: &Timeline,
    camera_file: &Path,
    options: &IngestOptions,
    progress: &dyn Progress,
) -> Result<RecordingsSummary> {
    let plan = &timeline.recordings;
    let store = config.open()?;
    let mut files: Vec<RecordingSummary> = Vec::with_capacity(plan.len());
    let mut spans = Vec::with_capacity(plan.len());
    for (i, recording) in plan.iter().enumerate() {
        progress.reset();
        let progress = &FileProgress {
            inner: progress,
            label: format!("{} ({}/{})", recording.path.display(), i + 1, plan.len()),
        };
        progress.message("");
        let file_options = IngestOptions {
            start_unix_s: recording.start_unix_s,
            ..options.clone()
        };
        let ingest = ingest_camera(
            config,
            &recording.path,
            camera_file,
            &file_options,
            progress,
        )
        .with_context(|| format!("{}", recording.path.display()))?;
        let span = store.frame_span(ingest.run_id)?;
        spans.push(span);
        files.push(RecordingSummary {
            path: recording.path.clone(),
            start_unix_s: recording.start_unix_s,
            last_frame_unix_s: span.map(|s| s.last_t_s),
            ingest,
        });
    }
    let resolution_s = timeline.resolution_s;
    let (mut gaps, mut overlaps) = (Vec::new(), Vec::new());
    for (pair, span) in files.windows(2).zip(&spans) {
        let Some(span) = span else {
            continue;
        };
        let period_s = if span.frames > 1 {
            (span.last_t_s - span.first_t_s) / (span.frames - 1) as f64
        } else {
            0.0
        };
        let seconds = pair[1].start_unix_s - (span.last_t_s + period_s);
        if seconds.abs() <= resolution_s.max(2.0 * period_s) {
            continue;
        }
        let gap = TimelineBreak {
            after: pair[0].path.clone(),
            before: pair[1].path.clone(),
            seconds,
        };
        if seconds > 0.0 {
            gaps.push(gap);
        } else {
            overlaps.push(gap);
        }
    }
    progress.finish();
    Ok(RecordingsSummary {
        files,
        gaps,
        overlaps,
    })
}

/// One file's progress within the timeline: its messages carry the file, and its end is
/// not the timeline's.
struct FileProgress<'a> {
    inner: &'a dyn Progress,
    label: String,
}

impl Progress for FileProgress<'_> {
    fn set_total(&self, total: Option<u64>) {
        self.inner.set_total(total);
    }
    fn advance(&self, steps: u64) {
        self.inner.advance(steps);
    }
    fn message(&self, message: &str) {
        let sep = if message.is_empty() { "" } else { " " };
        self.inner.message(&format!("{}{sep}{message}", self.label));
    }
}
