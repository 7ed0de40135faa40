//! Camera geometry for crosswatch (DESIGN.md §2 steps 5–6, §5): pure Rust on nalgebra.
//!
//! - [`CameraModel`]: pinhole camera with a [`Lens`] (OpenCV radial/tangential distortion,
//!   or Tsai's radial model) and `camera_from_world` extrinsics; projection, undistortion,
//!   viewing rays, pixel → ground. Every full calibration is one.
//! - Two-view geometry: [`essential_matrix`], [`fundamental_matrix`], [`epipolar_line`],
//!   [`point_line_distance_px`], DLT triangulation ([`triangulate_dlt`]).
//! - [`Homography`] (`world_from_image`, pixels → ground metres): normalised DLT, RANSAC,
//!   residuals, and the ground homography of a pinhole camera.
//! - [`TsaiModel`]: the PETS 2009 Tsai calibrations (a [`CameraModel`] with a Tsai lens).
//! - [`GroundMapper`]: one pixel ↔ ground interface over all three calibration kinds, and
//!   the one meaning of a road user's position: its footprint centre
//!   ([`GroundMapper::footprint_centre_m`]).
//! - Readers: PETS Tsai XML ([`TsaiModel::from_xml_file`]), OpenCV XML / Wildtrack
//!   ([`read_opencv_intrinsics`], [`load_wildtrack_cameras`]) and the camera TOML file
//!   ([`CameraFile`]).
//!
//! Conventions: the world frame is metric with the ground plane at z = 0; pixel coordinates
//! are used as given (x right, y down, OpenCV's convention; the crate never shifts by half a
//! pixel); names carry units (`_m`, `_px`, `_s`) and frames (`camera_from_world`,
//! `world_from_image`, `point_in_world`).

mod camera;
mod camera_file;
mod error;
mod homography;
mod logged;
mod mapper;
mod opencv_xml;
pub mod site;
mod site_cameras;
mod tsai;
mod two_view;
mod wildtrack;

pub use camera::{CameraModel, Distortion, Intrinsics, Lens, Ray};
pub use camera_file::{CameraFile, CameraFileSpec, PinholeSpec};
pub use error::{GeometryError, Result};
pub use homography::{Homography, HomographyFit, RansacOptions, Residual};
pub use logged::LoggedCalibration;
pub use mapper::{GroundMapper, bottom_centre_px, viewing_direction_on_ground};
pub use opencv_xml::{
    parse_opencv_extrinsics, parse_opencv_intrinsics, read_opencv_extrinsics,
    read_opencv_intrinsics,
};
pub use site::{CountLine, SiteGeometry, Zone, ZoneKind};
pub use site_cameras::{CameraSource, SiteCamera, SiteCameras};
pub use tsai::{TsaiModel, TsaiParametersMm};
pub use two_view::{
    epipolar_line, essential_matrix, fundamental_matrix, point_line_distance_px, relative_pose,
    triangulate_dlt, triangulate_dlt_views,
};
pub use wildtrack::{
    WILDTRACK_CAMERAS, WILDTRACK_METRES_PER_UNIT, WildtrackIntrinsics, load_wildtrack_camera,
    load_wildtrack_cameras, wildtrack_position_to_ground,
};
