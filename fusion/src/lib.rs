//! Multi-camera fusion for crosswatch (thesis 3.4 and 4.4, DESIGN.md §2 step 6): several
//! overlapping calibrated cameras → one set of road users on the ground plane.
//!
//! - [`fuse_frame`]: one frame of observations (boxes) from every camera → one
//!   [`FusedPoint`] per road user: camera correspondence ([`cameras_seeing_ground`]), point
//!   correspondence on the epipolar segment inside the circle of radius d·θ
//!   ([`epipolar_search_segment`]) with normalised cross-correlation of an α×α template
//!   ([`Template`]) when images are given, one-to-one assignment (Hungarian) per camera, and
//!   a ground-constrained weighted least-squares position (see [`fuse_frame`] for why that,
//!   not the thesis's midpoint).
//! - [`GroundTracker`]: constant-velocity Kalman filters on the ground plane ("double
//!   tracking") that turn fused points into fused objects with stable ids, predicted through
//!   misses.
//! - [`merge_duplicate_tracks`]: after the last frame, the fused tracks that are one road
//!   user split by per-frame fusion (close all along, never seen at once by one camera)
//!   become one; [`drop_contradicted_tracks`] drops the tracks that other working cameras
//!   should have seen where nothing hid them, but did not (one camera's false track), and
//!   [`drop_shadowed_predictions`] the predictions where another track observes the road
//!   user; [`finish_tracks`] runs the three in order.
//!
//! Frames and units: the world frame is metric with the ground at z = 0 (as in
//! `crosswatch-geometry`); pixels are those of the recorded (distorted) image unless a name
//! says `undistorted`. Pure Rust on nalgebra: no OpenCV.

mod correspondence;
mod duplicates;
mod error;
mod fuse;
mod ncc;
mod params;
mod tracker;

use crosswatch_geometry::CameraModel;
use crosswatch_schema::RoadUserClass;

pub use correspondence::{
    SearchSegment, cameras_seeing_ground, epipolar_search_segment, ground_covariance,
    image_from_ground, sees_ground,
};
pub use duplicates::{
    FinishedTracks, drop_contradicted_tracks, drop_shadowed_predictions, finish_tracks,
    merge_duplicate_tracks,
};
pub use error::{FusionError, Result};
pub use fuse::fuse_frame;
pub use ncc::{Template, best_ncc_along};
pub use params::{
    DEFAULT_THETA_BY_CLASS, FusionParams, TYPICAL_FOOTPRINT_M, TYPICAL_HEIGHT_M, class_index,
};
pub use tracker::{FusedTrackPoint, GroundTracker, TrackerParams};

/// One calibrated camera of a site.
#[derive(Debug, Clone, PartialEq)]
pub struct FusionCamera {
    /// The camera's name (appears in errors).
    pub camera_id: String,
    /// Its calibration (`camera_from_world`, intrinsics, distortion).
    pub model: CameraModel,
    /// Width and height of its images, in pixels.
    pub image_size_px: [u32; 2],
}

/// An 8-bit grey image, row-major, `width_px × height_px` bytes.
#[derive(Debug, Clone, Copy)]
pub struct GrayImage<'a> {
    pub width_px: usize,
    pub height_px: usize,
    pub data: &'a [u8],
}

/// One box of one camera at the frame being fused.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Index of the camera in the `cameras` slice.
    pub camera: usize,
    /// The single-view track id in that camera.
    pub track_id: u64,
    pub class: RoadUserClass,
    /// The box in the recorded image, pixels.
    pub left_px: f64,
    pub top_px: f64,
    pub width_px: f64,
    pub height_px: f64,
    /// The road user's heading on the ground (radians from the x axis), when known — the
    /// ground tracker's estimate for the fused object this track belonged to last frame
    /// ([`GroundTracker::heading_of_member`]). Makes an elongated road user's footprint
    /// depth along each view exact instead of heading-averaged.
    pub heading_rad: Option<f64>,
}

/// The cameras of a point's members, (camera, track id), as a bit set (cameras ≥ 128 share
/// the last bit, which only makes the camera rules stricter); its `count_ones` is how many
/// cameras saw the point.
pub(crate) fn camera_bits(members: &[(usize, u64)]) -> u128 {
    members
        .iter()
        .fold(0u128, |bits, &(camera, _)| bits | 1u128 << camera.min(127))
}

/// One frame fused ([`fuse_frame`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FusedFrame {
    /// One point per road user.
    pub points: Vec<FusedPoint>,
    /// Indices (in the slice given to [`fuse_frame`]) of the observations left out because
    /// their decision point does not map to the ground of their camera, ascending.
    pub unmapped: Vec<usize>,
}

/// One road user at one frame, fused over the cameras that see it.
#[derive(Debug, Clone, PartialEq)]
pub struct FusedPoint {
    /// Position on the ground plane, metres.
    pub ground_m: [f64; 2],
    /// Standard deviation of the position (RMS over the two axes), metres.
    pub std_m: f64,
    /// Certainty: 1 when seen by ≥ 2 cameras, 0 when by one.
    pub sigma: f64,
    /// The class by vote of the members (ties: the seed's class).
    pub class: RoadUserClass,
    /// The contributing (camera, track id) pairs, sorted.
    pub members: Vec<(usize, u64)>,
    /// Indices of the contributing observations in the slice given to [`fuse_frame`], sorted.
    pub observations: Vec<usize>,
    /// Covariance of `ground_m`, m².
    pub covariance_m2: [[f64; 2]; 2],
    /// The DLT triangulation of the members' correspondences (metres; a foot point
    /// triangulates near z = 0), when two members have a baseline and it succeeds.
    pub triangulated_m: Option<[f64; 3]>,
    /// The cameras that contradict the point, as a bit set (bit i: camera i, as in
    /// `members`): they were working at this frame (they reported boxes), the point lies in
    /// their image, and none of their boxes is near where the road user would appear (so
    /// it is not hidden behind one either). One camera's false detection is contradicted
    /// by every other camera that sees its place.
    pub contradicted_by: u128,
}
