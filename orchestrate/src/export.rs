//! A video run's track points as a MOTChallenge file.

use std::path::Path;

use crosswatch_eval::MotBox;
use crosswatch_schema::RoadUserClass;

use crate::error::{Result, invalid};
use crate::store_config::StoreConfig;

/// Writes run `run_id`'s track points (only `class`'s, when given) to `out` in
/// MOTChallenge format (frame from 1, id = the log's object id); returns the boxes
/// written.
pub fn export_mot(
    config: &StoreConfig,
    run_id: i64,
    class: Option<RoadUserClass>,
    out: &Path,
) -> Result<usize> {
    let store = config.open()?;
    if !store.runs()?.iter().any(|r| r.run_id == run_id) {
        return invalid(format!(
            "store {} has no run {run_id}",
            config.dir.display()
        ));
    }
    let boxes: Vec<MotBox> = store
        .track_points_of_run(run_id)?
        .into_iter()
        .filter(|p| class.is_none_or(|c| p.class == c.as_str()))
        .map(|p| MotBox {
            frame: p.frame_index as u32 + 1,
            id: p.object_id,
            left_px: p.left_px,
            top_px: p.top_px,
            width_px: p.width_px,
            height_px: p.height_px,
            score: 1.0,
        })
        .collect();
    crosswatch_eval::write_mot(out, &boxes)?;
    Ok(boxes.len())
}
