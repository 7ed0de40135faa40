//! A calibration as the event log keeps it: self-contained (the camera file's content,
//! plus the Tsai XML itself when the camera file references one), so world positions
//! can be re-derived from the log alone, without the original files.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{CameraFile, CameraFileSpec, GeometryError, GroundMapper, Result, TsaiModel};

/// The `model_json` of a logged calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoggedCalibration {
    pub camera_file: CameraFileSpec,
    /// The referenced Tsai XML's text, when the calibration is a Tsai one.
    pub tsai_xml: Option<String>,
}

const LOGGED: &str = "<logged calibration>";

impl LoggedCalibration {
    /// Captures a loaded camera file (reading its Tsai file, if any).
    pub fn from_camera_file(camera: &CameraFile) -> Result<Self> {
        let tsai_xml = match &camera.tsai_path {
            Some(p) => Some(
                std::fs::read_to_string(p).map_err(|source| GeometryError::Io {
                    path: p.clone(),
                    source,
                })?,
            ),
            None => None,
        };
        Ok(LoggedCalibration {
            camera_file: camera.spec.clone(),
            tsai_xml,
        })
    }

    /// Canonical JSON (what the log stores and compares).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a calibration always serialises")
    }

    pub fn from_json(text: &str) -> Result<Self> {
        serde_json::from_str(text).map_err(|e| {
            GeometryError::file(Path::new(LOGGED), format!("invalid calibration: {e}"))
        })
    }

    /// The pixel ↔ ground map of this calibration.
    pub fn mapper(&self) -> Result<GroundMapper> {
        match &self.tsai_xml {
            Some(xml) => Ok(GroundMapper::Tsai(TsaiModel::from_xml_str(
                xml,
                Path::new(LOGGED),
            )?)),
            None => Ok(CameraFile::from_spec(self.camera_file.clone(), Path::new(LOGGED))?.mapper),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_logged_homography_maps_like_its_camera_file() {
        let dir = std::env::temp_dir().join(format!("cw-logged-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("cam.toml");
        std::fs::write(
            &path,
            "id = \"c\"\nsite = \"s\"\nwidth_px = 100\nheight_px = 100\nhomography = [[0.1, 0.0, 1.0], [0.0, 0.1, 2.0], [0.0, 0.0, 1.0]]\n",
        )
        .unwrap();
        let camera = CameraFile::load(&path).unwrap();
        let logged = LoggedCalibration::from_json(
            &LoggedCalibration::from_camera_file(&camera)
                .unwrap()
                .to_json(),
        )
        .unwrap();
        let p = logged
            .mapper()
            .unwrap()
            .pixel_to_ground([50.0, 20.0])
            .unwrap();
        assert!((p[0] - 6.0).abs() < 1e-12 && (p[1] - 4.0).abs() < 1e-12);
        std::fs::remove_dir_all(&dir).ok();
    }
}
