//! The EPFL Wildtrack calibrations: seven cameras, OpenCV XML, extrinsics in centimetres.
//!
//! Layout of the calibration folder:
//! `intrinsic_zero/intr_NAME.xml` (for the undistorted images the annotations refer to),
//! `intrinsic_original/intr_NAME.xml` (for the raw video), `extrinsic/extr_NAME.xml`.
//! View `i` of the annotation files is camera `C(i+1)` = [`WILDTRACK_CAMERAS`]`[i]`.

use std::path::Path;

use crate::camera::CameraModel;
use crate::error::Result;
use crate::opencv_xml::{read_opencv_extrinsics, read_opencv_intrinsics};

/// Camera names in view order (annotation `viewNum` 0 … 6 = C1 … C7).
pub const WILDTRACK_CAMERAS: [&str; 7] = [
    "CVLab1", "CVLab2", "CVLab3", "CVLab4", "IDIAP1", "IDIAP2", "IDIAP3",
];

/// Wildtrack's extrinsic unit (centimetres), in metres.
pub const WILDTRACK_METRES_PER_UNIT: f64 = 0.01;

/// Which Wildtrack intrinsics to load.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WildtrackIntrinsics {
    /// `intrinsic_zero/`: zero distortion, for the undistorted images of the dataset (and
    /// thus for its box annotations).
    Zero,
    /// `intrinsic_original/`: the lens distortion of the raw video.
    Original,
}

impl WildtrackIntrinsics {
    fn folder(self) -> &'static str {
        match self {
            WildtrackIntrinsics::Zero => "intrinsic_zero",
            WildtrackIntrinsics::Original => "intrinsic_original",
        }
    }
}

/// Loads one Wildtrack camera (e.g. `"CVLab1"`) from the `calibrations/` folder.
pub fn load_wildtrack_camera(
    calibrations_dir: impl AsRef<Path>,
    name: &str,
    intrinsics: WildtrackIntrinsics,
) -> Result<CameraModel> {
    let dir = calibrations_dir.as_ref();
    let intrinsic_path = dir
        .join(intrinsics.folder())
        .join(format!("intr_{name}.xml"));
    let extrinsic_path = dir.join("extrinsic").join(format!("extr_{name}.xml"));
    let (k, distortion) = read_opencv_intrinsics(&intrinsic_path)?;
    let (rvec, tvec_m) = read_opencv_extrinsics(&extrinsic_path, WILDTRACK_METRES_PER_UNIT)?;
    CameraModel::from_rodrigues(k, distortion, rvec, tvec_m)
        .map_err(|e| e.in_file(&extrinsic_path, "camera model"))
}

/// Loads all seven cameras in view order, with their names.
pub fn load_wildtrack_cameras(
    calibrations_dir: impl AsRef<Path>,
    intrinsics: WildtrackIntrinsics,
) -> Result<Vec<(String, CameraModel)>> {
    WILDTRACK_CAMERAS
        .iter()
        .map(|name| {
            load_wildtrack_camera(calibrations_dir.as_ref(), name, intrinsics)
                .map(|camera| (name.to_string(), camera))
        })
        .collect()
}

/// The ground position of a Wildtrack `positionID` in metres: a 480 × 1440 grid with 2.5 cm
/// spacing and origin (−3.0, −9.0): `X = −3.0 + 0.025·(id mod 480)`,
/// `Y = −9.0 + 0.025·(id div 480)`.
pub fn wildtrack_position_to_ground(position_id: u64) -> [f64; 2] {
    [
        -3.0 + 0.025 * (position_id % 480) as f64,
        -9.0 + 0.025 * (position_id / 480) as f64,
    ]
}
