//! The Wildtrack acceptance evaluation: the annotated boxes of all seven views of a frame
//! are fused by geometry alone (the dataset's images are not used) and the fused ground
//! positions are compared with the annotated ones.
//!
//! Dataset folder layout: `annotations_positions/NNNNNNNN.json` (one file per frame: a list
//! of persons with `personID`, `positionID` and one box per view, `-1` everywhere when the
//! person is not visible in that view) and `calibrations/` (see
//! [`crosswatch_geometry::load_wildtrack_camera`]). The boxes refer to the undistorted
//! images, so the `intrinsic_zero` calibrations are used.

use std::fmt;
use std::path::{Path, PathBuf};

use crosswatch_geometry::{
    WILDTRACK_CAMERAS, WildtrackIntrinsics, load_wildtrack_camera, wildtrack_position_to_ground,
};
use crosswatch_schema::RoadUserClass;
use serde_json::Value;

use crosswatch_fusion::{FusionCamera, FusionParams, Observation, fuse_frame};

use crate::error::{EvalError, Result};

/// Width and height of the Wildtrack images, pixels.
pub const WILDTRACK_IMAGE_SIZE_PX: [u32; 2] = [1920, 1080];

/// One annotated person of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct WildtrackPerson {
    pub person_id: u64,
    /// The annotated ground position (`positionID` → metres).
    pub ground_m: [f64; 2],
    /// (view index, [left, top, width, height] px) of every view that sees the person.
    pub boxes_px: Vec<(usize, [f64; 4])>,
}

/// One annotated frame.
#[derive(Debug, Clone, PartialEq)]
pub struct WildtrackFrame {
    /// The file name, e.g. `00000005.json`.
    pub file: String,
    pub persons: Vec<WildtrackPerson>,
}

/// The seven Wildtrack cameras (`intrinsic_zero`) as fusion cameras, in view order.
pub fn wildtrack_fusion_cameras(calibrations_dir: &Path) -> Result<Vec<FusionCamera>> {
    WILDTRACK_CAMERAS
        .iter()
        .map(|name| {
            let model = load_wildtrack_camera(calibrations_dir, name, WildtrackIntrinsics::Zero)
                .map_err(|source| EvalError::Geometry {
                    camera_id: name.to_string(),
                    what: format!(
                        "loading its calibration from {}",
                        calibrations_dir.display()
                    ),
                    source: Box::new(source),
                })?;
            Ok(FusionCamera {
                camera_id: name.to_string(),
                model,
                image_size_px: WILDTRACK_IMAGE_SIZE_PX,
            })
        })
        .collect()
}

/// Reads every `*.json` of the annotation folder, in file-name order.
pub fn load_wildtrack_annotations(annotations_dir: &Path) -> Result<Vec<WildtrackFrame>> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| EvalError::Io { path, source }
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(annotations_dir)
        .map_err(io(annotations_dir))?
        .map(|entry| entry.map(|e| e.path()).map_err(io(annotations_dir)))
        .collect::<Result<Vec<_>>>()?
        .into_iter()
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(EvalError::InvalidFile {
            path: annotations_dir.to_path_buf(),
            problem: "no .json annotation files".into(),
        });
    }
    files.iter().map(|path| read_frame(path)).collect()
}

fn read_frame(path: &Path) -> Result<WildtrackFrame> {
    let invalid = |problem: String| EvalError::InvalidFile {
        path: path.to_path_buf(),
        problem,
    };
    let text = std::fs::read_to_string(path).map_err(|source| EvalError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let json: Value = serde_json::from_str(&text).map_err(|e| invalid(format!("not JSON: {e}")))?;
    let persons_json = json
        .as_array()
        .ok_or_else(|| invalid("expected a list of persons".into()))?;
    let mut persons = Vec::with_capacity(persons_json.len());
    for (i, person) in persons_json.iter().enumerate() {
        let field = |name: &str| {
            person[name]
                .as_u64()
                .ok_or_else(|| invalid(format!("person {i}: missing or non-integer {name}")))
        };
        let person_id = field("personID")?;
        let position_id = field("positionID")?;
        let views = person["views"]
            .as_array()
            .ok_or_else(|| invalid(format!("person {person_id}: missing views")))?;
        let mut boxes_px = Vec::new();
        for view in views {
            let number = |name: &str| {
                view[name].as_f64().ok_or_else(|| {
                    invalid(format!(
                        "person {person_id}: a view without a numeric {name}"
                    ))
                })
            };
            let view_index = number("viewNum")?;
            let (xmin, ymin, xmax, ymax) = (
                number("xmin")?,
                number("ymin")?,
                number("xmax")?,
                number("ymax")?,
            );
            if [xmin, ymin, xmax, ymax] == [-1.0; 4] {
                continue; // not visible in this view
            }
            if !(0.0..WILDTRACK_CAMERAS.len() as f64).contains(&view_index)
                || view_index.fract() != 0.0
            {
                return Err(invalid(format!(
                    "person {person_id}: viewNum {view_index} (the dataset has views 0–6)"
                )));
            }
            if xmax <= xmin || ymax <= ymin {
                return Err(invalid(format!(
                    "person {person_id}, view {view_index}: empty box x {xmin}–{xmax}, y {ymin}–{ymax}"
                )));
            }
            boxes_px.push((view_index as usize, [xmin, ymin, xmax - xmin, ymax - ymin]));
        }
        persons.push(WildtrackPerson {
            person_id,
            ground_m: wildtrack_position_to_ground(position_id),
            boxes_px,
        });
    }
    Ok(WildtrackFrame {
        file: path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        persons,
    })
}

/// The figures of one evaluation (see [`evaluate_wildtrack`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct WildtrackReport {
    pub frames: usize,
    /// Annotated persons over all frames (person-frames) seen in at least one view.
    pub persons: usize,
    /// Boxes fed to the fusion.
    pub observations: usize,
    /// Fused points over all frames.
    pub fused_points: usize,
    /// Fused points seen by ≥ 2 cameras (σ = 1).
    pub multi_view_points: usize,
    /// Ground error (m) of every fused point against the annotated position of the person
    /// that most of its members belong to: median and 90th percentile.
    pub median_error_m: f64,
    pub p90_error_m: f64,
    /// Share of persons correctly associated across views: one fused point holds exactly
    /// that person's views (all its members are the person's, and all the person's views
    /// are in it).
    pub association_share: f64,
    /// Share of fused points whose members all belong to one person.
    pub pure_share: f64,
    /// On the correctly associated persons: median ground error (m) of the fused position
    /// (weighted least squares, what fusion returns), of the unweighted mean of the views'
    /// ground points (the thesis's midpoint, generalised) and of the DLT triangulation's
    /// (x, y); and of the single views' ground points over all boxes.
    pub median_weighted_m: f64,
    pub median_unweighted_m: f64,
    pub median_dlt_m: f64,
    pub median_single_view_m: f64,
}

impl fmt::Display for WildtrackReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "Wildtrack fusion (7 views, annotated boxes, geometry only): {} frames, {} persons, {} boxes",
            self.frames, self.persons, self.observations
        )?;
        writeln!(
            f,
            "fused points          {} ({} seen by ≥ 2 cameras)",
            self.fused_points, self.multi_view_points
        )?;
        writeln!(f, "ground error median   {:.3} m", self.median_error_m)?;
        writeln!(f, "ground error p90      {:.3} m", self.p90_error_m)?;
        writeln!(
            f,
            "persons associated    {:.2} % (one fused point holds exactly the person's views)",
            100.0 * self.association_share
        )?;
        writeln!(
            f,
            "pure fused points     {:.2} % (all members one person)",
            100.0 * self.pure_share
        )?;
        writeln!(
            f,
            "estimators (median on correctly associated persons): weighted LS {:.3} m, \
             unweighted mean {:.3} m, DLT {:.3} m; single view {:.3} m",
            self.median_weighted_m,
            self.median_unweighted_m,
            self.median_dlt_m,
            self.median_single_view_m
        )
    }
}

/// The fusion parameters for Wildtrack's boxes: the defaults without footprint depth.
/// Wildtrack's boxes are drawn around the annotated position, so their bottom centre maps to
/// it (single-view median 0.091 m), not to a near edge as a detector's box of a real road
/// user does; adding the pedestrian footprint depth there would measure the annotation
/// convention, not the fusion.
pub fn wildtrack_params() -> FusionParams {
    FusionParams {
        footprint_half_depth_m: [0.0; 4],
        footprint_half_depth_std_m: [0.0; 4],
        ..FusionParams::default()
    }
}

/// Fuses every annotated frame of a Wildtrack folder (`annotations_positions/`,
/// `calibrations/`) and compares the result with the annotations. Each box becomes an
/// [`Observation`] of class pedestrian whose track id is the person id (fusion never looks
/// at track ids; they only let the evaluation know who is who).
pub fn evaluate_wildtrack(dataset_dir: &Path, params: &FusionParams) -> Result<WildtrackReport> {
    let cameras = wildtrack_fusion_cameras(&dataset_dir.join("calibrations"))?;
    let frames = load_wildtrack_annotations(&dataset_dir.join("annotations_positions"))?;
    let mut report = WildtrackReport {
        frames: frames.len(),
        persons: 0,
        observations: 0,
        fused_points: 0,
        multi_view_points: 0,
        median_error_m: f64::NAN,
        p90_error_m: f64::NAN,
        association_share: 0.0,
        pure_share: 0.0,
        median_weighted_m: f64::NAN,
        median_unweighted_m: f64::NAN,
        median_dlt_m: f64::NAN,
        median_single_view_m: f64::NAN,
    };
    let (mut errors_m, mut weighted_m, mut unweighted_m, mut dlt_m, mut single_m) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut associated, mut pure) = (0usize, 0usize);
    for frame in &frames {
        let mut observations = Vec::new();
        let mut owner = Vec::new(); // person index of each observation
        for (p, person) in frame.persons.iter().enumerate() {
            for &(view, [left_px, top_px, width_px, height_px]) in &person.boxes_px {
                observations.push(Observation {
                    camera: view,
                    track_id: person.person_id,
                    class: RoadUserClass::Pedestrian,
                    left_px,
                    top_px,
                    width_px,
                    height_px,
                    heading_rad: None,
                });
                owner.push(p);
            }
        }
        report.persons += frame
            .persons
            .iter()
            .filter(|p| !p.boxes_px.is_empty())
            .count();
        report.observations += observations.len();
        for (o, &p) in observations.iter().zip(&owner) {
            let bottom = [o.left_px + 0.5 * o.width_px, o.top_px + o.height_px];
            if let Ok(g) = cameras[o.camera].model.pixel_to_ground(bottom) {
                single_m.push(distance(g, frame.persons[p].ground_m));
            }
        }
        let fused = fuse_frame(&cameras, &observations, None, params)
            .map_err(|source| EvalError::Fusion {
                what: format!("Wildtrack frame {}", frame.file),
                source: Box::new(source),
            })?
            .points;
        report.fused_points += fused.len();
        let mut fused_of_person: Vec<Vec<usize>> = vec![Vec::new(); frame.persons.len()];
        for (k, point) in fused.iter().enumerate() {
            if point.sigma >= 1.0 {
                report.multi_view_points += 1;
            }
            let mut counts: Vec<(usize, usize)> = Vec::new();
            for &i in &point.observations {
                let p = owner[i];
                if !fused_of_person[p].contains(&k) {
                    fused_of_person[p].push(k);
                }
                match counts.iter_mut().find(|(q, _)| *q == p) {
                    Some((_, n)) => *n += 1,
                    None => counts.push((p, 1)),
                }
            }
            let seed_person = owner[point.observations[0]];
            let best = counts.iter().map(|(_, n)| *n).max().unwrap_or(0);
            let majority = counts
                .iter()
                .find(|(q, n)| *n == best && *q == seed_person)
                .or_else(|| counts.iter().find(|(_, n)| *n == best))
                .map(|(q, _)| *q)
                .ok_or_else(|| EvalError::Internal("a fused point without members".into()))?;
            errors_m.push(distance(point.ground_m, frame.persons[majority].ground_m));
            if counts.len() == 1 {
                pure += 1;
            }
        }
        for (p, person) in frame.persons.iter().enumerate() {
            if person.boxes_px.is_empty() {
                continue;
            }
            let &[k] = fused_of_person[p].as_slice() else {
                continue;
            };
            let point = &fused[k];
            let views_of_person = owner.iter().filter(|&&q| q == p).count();
            if point.observations.iter().any(|&i| owner[i] != p)
                || point.observations.len() != views_of_person
            {
                continue;
            }
            associated += 1;
            weighted_m.push(distance(point.ground_m, person.ground_m));
            let grounds: Vec<[f64; 2]> = point
                .observations
                .iter()
                .filter_map(|&i| {
                    let o = &observations[i];
                    let bottom = [o.left_px + 0.5 * o.width_px, o.top_px + o.height_px];
                    cameras[o.camera].model.pixel_to_ground(bottom).ok()
                })
                .collect();
            if !grounds.is_empty() {
                let n = grounds.len() as f64;
                let mean = [
                    grounds.iter().map(|g| g[0]).sum::<f64>() / n,
                    grounds.iter().map(|g| g[1]).sum::<f64>() / n,
                ];
                unweighted_m.push(distance(mean, person.ground_m));
            }
            if let Some(t) = point.triangulated_m {
                dlt_m.push(distance([t[0], t[1]], person.ground_m));
            }
        }
    }
    report.median_error_m = quantile(&mut errors_m, 0.5);
    report.p90_error_m = quantile(&mut errors_m, 0.9);
    report.association_share = associated as f64 / report.persons.max(1) as f64;
    report.pure_share = pure as f64 / report.fused_points.max(1) as f64;
    report.median_weighted_m = quantile(&mut weighted_m, 0.5);
    report.median_unweighted_m = quantile(&mut unweighted_m, 0.5);
    report.median_dlt_m = quantile(&mut dlt_m, 0.5);
    report.median_single_view_m = quantile(&mut single_m, 0.5);
    Ok(report)
}

/// The q-quantile (nearest rank) of the values; NaN for none.
fn quantile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let rank = ((q * values.len() as f64).ceil() as usize).clamp(1, values.len());
    values[rank - 1]
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}
