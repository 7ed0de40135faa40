//! What the dashboard draws from the recordings themselves, when they are at hand:
//! the run's source path, or a file of that name in a `--videos` folder, whose
//! content hash is the run's (checked once per file version).
//!
//! - The annotated still of a moment (`GET /api/still`): the video frame of a run
//!   nearest to a time, every tracked user's box coloured by its risk level, the
//!   encounter's two users bold, and a caption. A fused run has no video of its
//!   own: its still is its reference camera's frame, each camera box labelled with
//!   the fused object it belongs to.
//! - A camera's frame seen from above, under the overview's map
//!   (`GET /api/backdrop`): the first frame of the camera's newest run with a
//!   recording at hand, through the camera's newest calibration.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use crosswatch_report::AnnotatedBox;
use crosswatch_schema::RiskLevel;
use crosswatch_store::Store;

use crate::params::Params;
use crate::{Result, ServeError};

/// Where a run's stills come from.
#[derive(Debug, Clone)]
pub(crate) struct StillSource {
    pub site: String,
    /// The run whose frames and boxes are drawn: the run itself, or a fused run's
    /// reference camera run.
    pub camera_run_id: i64,
    pub camera: String,
    /// The fused run whose objects the boxes are labelled with.
    pub fused_run_id: Option<i64>,
    /// The path the camera run recorded.
    pub recorded_path: String,
    pub content_sha256: String,
    /// The recording, where found (see the module's doc).
    pub video: Option<PathBuf>,
}

/// A camera's backdrop: the recording of one of its runs and its calibration.
#[derive(Debug, Clone)]
pub(crate) struct Backdrop {
    /// The camera run whose recording's first frame is drawn (a key of
    /// [`Recordings::stills`]).
    pub run_key: String,
    /// The camera's newest calibration (`calibrations.model_json`).
    pub calibration_json: String,
}

/// What the store's recordings give the dashboard.
#[derive(Debug, Clone, Default)]
pub(crate) struct Recordings {
    /// Each video run's still source, by run key.
    pub stills: BTreeMap<String, StillSource>,
    /// By (site, camera): cameras with a calibration and a recording at hand.
    pub backdrops: BTreeMap<(String, String), Backdrop>,
}

/// The recordings of every video run of the store.
pub(crate) fn recordings(store: &Store, video_dirs: &[PathBuf]) -> Result<Recordings> {
    let runs: HashMap<i64, crosswatch_store::RunRecord> =
        store.runs()?.into_iter().map(|r| (r.run_id, r)).collect();
    let mut out = BTreeMap::new();
    let mut backdrops = BTreeMap::new();
    for (run_id, site, camera) in store.video_runs()? {
        let Some(run) = runs.get(&run_id) else {
            continue;
        };
        let inputs = store.fusion_inputs(run_id)?;
        let (camera_run_id, camera, fused_run_id) = if inputs.is_empty() {
            (run_id, camera, None)
        } else {
            let Some(reference) = inputs.iter().find(|i| i.is_reference).or(inputs.first()) else {
                continue;
            };
            (
                reference.camera_run_id,
                reference.camera.clone(),
                Some(run_id),
            )
        };
        let Some(camera_run) = runs.get(&camera_run_id) else {
            continue;
        };
        let source = StillSource {
            site,
            camera_run_id,
            camera,
            fused_run_id,
            recorded_path: camera_run.source_path.clone(),
            content_sha256: camera_run.content_sha256.clone(),
            video: find_video(&camera_run.source_path, video_dirs),
        };
        // The newest of a camera's runs with its recording at hand (runs come in
        // run-id order).
        if fused_run_id.is_none() && !source.camera.is_empty() && source.video.is_some() {
            let calibration = store.calibrations(&source.site, &source.camera)?.pop();
            if let Some(c) = calibration {
                backdrops.insert(
                    (source.site.clone(), source.camera.clone()),
                    Backdrop {
                        run_key: run.run_key.clone(),
                        calibration_json: c.model_json,
                    },
                );
            }
        }
        out.insert(run.run_key.clone(), source);
    }
    Ok(Recordings {
        stills: out,
        backdrops,
    })
}

/// The recorded path when it is a file, else the first `--videos` folder holding a
/// file of that name.
fn find_video(recorded: &str, video_dirs: &[PathBuf]) -> Option<PathBuf> {
    let recorded = Path::new(recorded);
    if recorded.is_file() {
        return Some(recorded.to_owned());
    }
    let name = recorded.file_name()?;
    video_dirs
        .iter()
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}

/// Content hashes of video files already read, by (path, length, modification time).
pub(crate) type HashCache = std::sync::Mutex<HashMap<(PathBuf, u64, Option<SystemTime>), String>>;

/// The source's video when its content is the run's; else why not.
fn verified_video(source: &StillSource, hashes: &HashCache, run_key: &str) -> Result<PathBuf> {
    let Some(video) = &source.video else {
        let name = Path::new(&source.recorded_path)
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        return Err(ServeError::NotFound(format!(
            "run {run_key}: its video {} is not at hand (start the dashboard with --videos DIR, \
             a folder holding {name})",
            source.recorded_path
        )));
    };
    let meta = std::fs::metadata(video).map_err(|e| {
        ServeError::NotFound(format!("run {run_key}: video {}: {e}", video.display()))
    })?;
    let key = (video.clone(), meta.len(), meta.modified().ok());
    let cached = hashes.lock().ok().and_then(|h| h.get(&key).cloned());
    let sha256 = match cached {
        Some(s) => s,
        None => {
            let (_, sha256) =
                tokio::task::block_in_place(|| crosswatch_store::parquet_file::hash_file(video))?;
            if let Ok(mut h) = hashes.lock() {
                h.insert(key, sha256.clone());
            }
            sha256
        }
    };
    if sha256 != source.content_sha256 {
        return Err(ServeError::NotFound(format!(
            "run {run_key}: {} is not the run's video (its content differs from what was ingested)",
            video.display()
        )));
    }
    Ok(video.clone())
}

/// Longest accepted time distance between a box's frame and a risk row, seconds.
const LEVEL_TOLERANCE_S: f64 = 0.05;

/// What the stills and backdrops read: the store's recordings as of one snapshot,
/// its query session, sites and derived versions, and the hashes already taken.
pub(crate) struct Footage<'a> {
    pub recordings: &'a Recordings,
    pub session: &'a crosswatch_query::Session,
    pub sites: &'a [String],
    pub versions: &'a [i64],
    pub hashes: &'a HashCache,
}

/// `GET /api/still?run_key=K&t_s=T[&a=ID&b=ID][&version=V]`: PNG. `open_store` gives
/// the log (the frames and boxes).
pub(crate) async fn still_png(
    footage: &Footage<'_>,
    open_store: impl FnOnce() -> Result<Store>,
    p: &Params,
) -> Result<Vec<u8>> {
    let run_key = p.required("run_key")?;
    let source = footage.recordings.stills.get(run_key).ok_or_else(|| {
        ServeError::NotFound(format!(
            "parameter \"run_key\": {run_key:?} is not a video run of the store"
        ))
    })?;
    let t_s = p.float("t_s")?;
    let highlight: Vec<i64> = [p.int("a")?, p.int("b")?].into_iter().flatten().collect();
    let version = if footage.versions.is_empty() {
        None
    } else {
        Some(p.version("version", footage.versions)?)
    };
    let video = verified_video(source, footage.hashes, run_key)?;

    // The frame, its boxes, and (fused run) which fused object each box belongs to.
    let (frame_index, frame_t_s, points, shown_as) = tokio::task::block_in_place(|| {
        let store = open_store()?;
        let (frame_index, frame_t_s) = store
            .frame_nearest(source.camera_run_id, t_s)?
            .ok_or_else(|| ServeError::NotFound(format!("run {run_key}: no frames logged")))?;
        let points = store.track_points_of_frame(source.camera_run_id, frame_index)?;
        // A camera object → the object the views know it as (itself, or its fused object).
        let shown_as: HashMap<i64, i64> = match source.fused_run_id {
            None => points.iter().map(|p| (p.object_id, p.object_id)).collect(),
            Some(fused) => store
                .fused_members_of_run(fused)?
                .into_iter()
                .filter(|(_, _, run)| *run == source.camera_run_id)
                .map(|(fused, member, _)| (member, fused))
                .collect(),
        };
        Ok::<_, ServeError>((frame_index, frame_t_s, points, shown_as))
    })?;

    let levels = match version {
        Some(v) => levels_near(footage.session, v, run_key, &source.site, frame_t_s).await?,
        None => HashMap::new(),
    };
    let mut boxes = Vec::with_capacity(points.len());
    let mut seen = Vec::new();
    for pt in &points {
        let shown = shown_as.get(&pt.object_id).copied();
        let highlighted = shown.is_some_and(|o| highlight.contains(&o));
        if highlighted {
            seen.extend(shown);
        }
        boxes.push(AnnotatedBox {
            left_px: pt.left_px,
            top_px: pt.top_px,
            width_px: pt.width_px,
            height_px: pt.height_px,
            label: match shown {
                Some(o) => format!("{o} {}", pt.class),
                None => format!("({} {})", pt.object_id, pt.class),
            },
            level: shown.and_then(|o| levels.get(&o).copied()),
            highlight: highlighted,
        });
    }
    let mut caption = vec![format!(
        "{} | camera {} | frame {frame_index} | {}",
        source.site,
        if source.camera.is_empty() {
            "-"
        } else {
            &source.camera
        },
        crosswatch_report::utc(frame_t_s)
    )];
    if !highlight.is_empty() {
        let missing: Vec<String> = highlight
            .iter()
            .filter(|o| !seen.contains(o))
            .map(|o| o.to_string())
            .collect();
        let users: Vec<String> = highlight.iter().map(|o| o.to_string()).collect();
        caption.push(format!(
            "bold: users {}{}",
            users.join(" and "),
            if missing.is_empty() {
                String::new()
            } else {
                format!(
                    " ({} not tracked in this view at this frame)",
                    missing.join(", ")
                )
            }
        ));
    }
    Ok(tokio::task::block_in_place(|| {
        crosswatch_report::annotated_frame_png(&video, frame_index, &boxes, &caption)
    })?)
}

/// Each object's risk level at the risk instant nearest `t_s` (within
/// [`LEVEL_TOLERANCE_S`]).
async fn levels_near(
    session: &crosswatch_query::Session,
    version: i64,
    run_key: &str,
    site: &str,
    t_s: f64,
) -> Result<HashMap<i64, RiskLevel>> {
    use crosswatch_query::views::float_literal;
    if !crate::sql::has_table(session, "risk_all") {
        return Ok(HashMap::new());
    }
    let q = format!(
        "SELECT object_id, t_s, level FROM risk_all WHERE formula_version = {version} \
         AND site = {} AND run_key = {} AND level IS NOT NULL \
         AND t_s >= {} AND t_s <= {} ORDER BY object_id, abs(t_s - {})",
        crate::sql::quote(site),
        crate::sql::quote(run_key),
        float_literal(t_s - LEVEL_TOLERANCE_S),
        float_literal(t_s + LEVEL_TOLERANCE_S),
        float_literal(t_s),
    );
    let mut out = HashMap::new();
    for row in crate::sql::query_rows(session, &q).await? {
        let (Some(object), Some(level)) = (row["object_id"].as_i64(), row["level"].as_str()) else {
            continue;
        };
        if let Ok(level) = level.parse::<RiskLevel>() {
            out.entry(object).or_insert(level);
        }
    }
    Ok(out)
}

/// Largest side of a backdrop's extent, metres.
pub(crate) const MAX_BACKDROP_SPAN_M: f64 = 5_000.0;
/// Finest backdrop resolution, pixels per metre.
const MAX_BACKDROP_PX_PER_M: f64 = 20.0;

/// `GET /api/backdrop?site=S&camera=C&x0=…&y0=…&x1=…&y1=…`: PNG of the extent
/// (metres) from above, transparent where the camera does not see the ground.
pub(crate) fn backdrop_png(footage: &Footage<'_>, p: &Params) -> Result<Vec<u8>> {
    let site = p.site(footage.sites)?;
    let camera = p.required("camera")?;
    let cameras: Vec<&str> = footage
        .recordings
        .backdrops
        .keys()
        .filter(|(s, _)| *s == site)
        .map(|(_, c)| c.as_str())
        .collect();
    let Some(backdrop) = footage
        .recordings
        .backdrops
        .get(&(site.clone(), camera.to_owned()))
    else {
        return Err(ServeError::NotFound(format!(
            "parameter \"camera\": {camera:?} has no calibration and recording at hand for site {site} (cameras: {})",
            if cameras.is_empty() {
                "none".to_owned()
            } else {
                cameras.join(", ")
            }
        )));
    };
    let [x0, y0, x1, y1] = ["x0", "y0", "x1", "y1"].map(|k| p.float(k));
    let (x0, y0, x1, y1) = (x0?, y0?, x1?, y1?);
    let (dx, dy) = (x1 - x0, y1 - y0);
    if !(dx > 0.0 && dy > 0.0 && dx <= MAX_BACKDROP_SPAN_M && dy <= MAX_BACKDROP_SPAN_M) {
        return Err(ServeError::Request(format!(
            "parameters \"x0\" … \"y1\": need x0 < x1 and y0 < y1, each side at most {MAX_BACKDROP_SPAN_M} m"
        )));
    }
    let px_per_m = MAX_BACKDROP_PX_PER_M
        .min((0.95 * crosswatch_report::MAX_TOP_DOWN_PX as f64 / (dx * dy)).sqrt());
    let source = footage
        .recordings
        .stills
        .get(&backdrop.run_key)
        .ok_or_else(|| {
            ServeError::Internal(format!("backdrop run {} unknown", backdrop.run_key))
        })?;
    let video = verified_video(source, footage.hashes, &backdrop.run_key)?;
    let mapper = crosswatch_geometry::LoggedCalibration::from_json(&backdrop.calibration_json)
        .and_then(|c| c.mapper())
        .map_err(|e| {
            ServeError::Internal(format!(
                "site {site} camera {camera}: its logged calibration: {}",
                crate::error::error_chain(&e)
            ))
        })?;
    tokio::task::block_in_place(|| {
        let frame = crosswatch_report::first_video_frame(&video)?;
        Ok(crosswatch_report::top_down_png(
            &frame,
            &mapper,
            [x0, y0, x1, y1],
            px_per_m,
        )?)
    })
}
