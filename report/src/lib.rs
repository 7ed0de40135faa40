//! Pictures and tables planners look at, made from a query session's derived views:
//!
//! | output | function |
//! |---|---|
//! | occupancy heat map (PNG, top-down or over a camera frame) | [`heatmap_png`] |
//! | trajectories coloured by class (PNG, top-down or over a camera frame) | [`trajectories_png`] |
//! | counts, dominant class, speed percentiles, risk levels, critical events (Markdown, CSV, JSON) | [`summary`] |
//! | occupancy cells as GeoJSON polygons (site metres or WGS84) | [`geojson`] |
//! | a site's zones and count lines over a camera frame (PNG) | [`zones_png`] |
//! | what changed between two formula versions (Markdown, JSON) | [`compare`] |
//! | a video with each user's box coloured by risk level; one annotated frame (PNG) | [`render_video`], [`annotated_frame_png`] |
//! | a camera frame seen from above, in site metres (PNG with alpha) | [`top_down_png`] |
//!
//! Every function but [`compare`] reads the session's selected formula version (`Session::formula_version`)
//! and `positions`; none writes the store. Top-down pictures have +y up and x to the
//! right, metre axes, Hershey-font labels. Over a camera frame, ground points are
//! projected through the inverse of an image → metres homography
//! ([`CameraView::world_from_image`]).
//!
//! Functions are `async` (DataFusion); drawing itself is synchronous OpenCV.

mod backdrop;
mod canvas;
mod colour;
mod compare;
mod data;
mod error;
mod geo;
mod heatmap;
mod render;
mod summary;
mod trajectories;
mod zones;

use std::path::PathBuf;

use serde::Serialize;

pub use backdrop::{MAX_TOP_DOWN_PX, top_down_png};
pub use canvas::{Background, CameraView, ColourBar, Projection, TopDown, first_video_frame};
pub use colour::{ColourMap, class_bgr, class_rgb};
pub use compare::{
    ChangedParameter, CompareOptions, Comparison, CountChange, Mover, Movers, compare,
};
pub use data::utc;
pub use error::{ReportError, Result};
pub use geo::{GeoReference, WGS84_A_M, WGS84_E2, geojson};
pub use heatmap::{Extent, HeatValue, HeatmapOptions, heatmap_png};
pub use render::{
    AnnotatedBox, CAPTION_LINE_PX, LINE_PX, RenderStats, annotated_frame_png, level_bgr,
    render_video, risk_levels_of_run,
};
pub use summary::{
    CSV_HEADER, ClassCount, InteractionLevelCount, IntervalCounts, PetEvent, RiskLevelCount,
    SpeedPercentiles, Summary, SummaryOptions, TtcEvent, UNRATED, summary, summary_with,
};
pub use trajectories::{MAX_GAP_S, TrajectoryOptions, trajectories_png};
pub use zones::{COUNT_LINE_BGR, ZonesOptions, zone_bgr, zones_png};

/// A picture that was written, and how to find things in it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rendered {
    pub path: PathBuf,
    pub width_px: i32,
    pub height_px: i32,
    /// Where a ground point (metres) lands in the picture.
    pub projection: Projection,
    /// The colour bar of a heat map.
    pub colour_bar: Option<ColourBar>,
    /// Cells (heat map) or objects (trajectories) drawn.
    pub items_drawn: usize,
}
