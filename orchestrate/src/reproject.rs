//! Calibration changes: logging a new calibration, and re-deriving world positions
//! after one. Image-space track points are facts; when a camera has a newer
//! calibration than a run's world points were mapped with, the run's decision points
//! are re-projected (to footprint centres, as ingest places them) and appended as world
//! points of that calibration (the old ones stay). No video is touched.

use std::path::Path;

use crosswatch_geometry::{CameraFile, LoggedCalibration};
use crosswatch_schema::RoadUserClass;
use crosswatch_store::{CalibrationRecord, Store};

use crate::camera_ingest::check_names;
use crate::error::{Context, Result};
use crate::store_config::StoreConfig;

/// Logs the calibration of `camera_file` as its camera's newest version (the next
/// derive re-projects that camera's runs with it). Returns the version and whether it
/// is new (an identical calibration adds nothing).
pub fn add_calibration(
    config: &StoreConfig,
    camera_file: &Path,
) -> Result<(CalibrationRecord, bool)> {
    let file = CameraFile::load(camera_file)?;
    check_names(&file)?;
    let json = LoggedCalibration::from_camera_file(&file)?.to_json();
    let mut store = config.open()?;
    Ok(store.append_calibration(&file.site, &file.id, &json)?)
}

/// One run re-projected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Reprojected {
    pub run_id: i64,
    /// The calibration version the run's points were mapped with.
    pub calibration_version: i64,
    pub world_points: u64,
    /// Track points left out: their decision point does not map to the ground under the
    /// new calibration.
    pub unmappable_points: u64,
}

/// Re-projects every video run whose camera has a newer calibration than its world
/// points, and seals what the log holds unsealed.
pub fn refresh(store: &mut Store) -> Result<Vec<Reprojected>> {
    let mut done = Vec::new();
    for (run_id, site, camera) in store.video_runs()? {
        let Some(newest) = store.calibrations(&site, &camera)?.pop() else {
            continue;
        };
        if store.run_has_world_points_of(run_id, newest.calibration_id)? {
            continue;
        }
        let mapper = LoggedCalibration::from_json(&newest.model_json)
            .and_then(|c| c.mapper())
            .with_context(|| {
                format!("calibration version {} of {site}/{camera}", newest.version)
            })?;
        // A decision point that does not map under the new calibration (above its
        // horizon) is left out and counted: one such point never fails a re-projection.
        let track_points = store.track_points_of_run(run_id)?;
        let points: Vec<_> = track_points
            .iter()
            .filter_map(|p| {
                // The log holds only known class names; an unknown one maps as its box's
                // decision point (no depth) rather than failing the re-projection.
                let half_depth_m = p
                    .class
                    .parse::<RoadUserClass>()
                    .map_or(0.0, RoadUserClass::footprint_half_depth_m);
                let [x_m, y_m] = mapper
                    .footprint_centre_m([p.foot_u_px, p.foot_v_px], half_depth_m)
                    .ok()?;
                Some((p.object_id, p.t_s, x_m, y_m))
            })
            .collect();
        let unmappable_points = (track_points.len() - points.len()) as u64;
        let n = store.append_reprojected_world_points(
            run_id,
            newest.calibration_id,
            &camera,
            &points,
            track_points.len() as u64,
            unmappable_points,
        )?;
        done.push(Reprojected {
            run_id,
            calibration_version: newest.version,
            world_points: n,
            unmappable_points,
        });
    }
    // Always: a crash after an earlier re-projection's commit and before its seal
    // left its points in the log only (a seal with nothing new does nothing).
    store.seal()?;
    Ok(done)
}
