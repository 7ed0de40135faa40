//! The camera section of a site file: which cameras watch the site, their videos,
//! calibrations and clock offsets, and the reference camera of the fusion.
//!
//! ```toml
//! site = "synth-crossing"
//! reference_camera = "south"     # one of the ids below
//!
//! [[cameras]]
//! id = "south"                   # unique; equals the `id` of its calibration file
//! video = "south.avi"            # relative paths: against the site file's folder
//! # stream = "rtsp://10.0.0.5/s1" # instead of `video`: the live camera (`crosswatch watch`)
//! calibration = "cameras/south.toml"   # a camera file with a full model ([pinhole] or tsai)
//! time_offset_s = 0.0            # site time of the video's t = 0 (optional, default 0)
//! calibration_std_px = 3.0       # how far (px) the calibration may be from the image
//!                                # (optional; default: the fusion's, 10 px)
//!
//! # [[zones]] and [[count_lines]] may follow: they belong to the site geometry
//! # (`crate::SiteGeometry`, the same file's other sections) and are ignored here.
//! ```
//!
//! Validation (errors name the site file and the camera): at least one camera; non-empty,
//! unique ids; a reference camera that is listed; a finite time offset; a finite,
//! non-negative calibration deviation; exactly one of a
//! video file that exists and a stream URL; a calibration file that exists, loads, has the same id and site, and is a full
//! camera model (fusion triangulates and needs projection, not only a homography).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::camera::CameraModel;
use crate::camera_file::CameraFile;
use crate::error::{GeometryError, Result};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SiteSpec {
    site: String,
    reference_camera: Option<String>,
    #[serde(default)]
    cameras: Vec<CameraSpec>,
    // The site geometry's sections, parsed by `crate::site`.
    #[serde(default)]
    #[allow(dead_code)]
    zones: Option<toml::Value>,
    #[serde(default)]
    #[allow(dead_code)]
    count_lines: Option<toml::Value>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraSpec {
    id: String,
    video: Option<PathBuf>,
    stream: Option<String>,
    calibration: PathBuf,
    #[serde(default)]
    time_offset_s: f64,
    calibration_std_px: Option<f64>,
}

/// Where a site camera's frames come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CameraSource {
    /// A recorded video, resolved against the site file's folder.
    Video(PathBuf),
    /// A live stream's URL, as written (checked when it is opened).
    Stream(String),
}

impl std::fmt::Display for CameraSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CameraSource::Video(path) => write!(f, "video {}", path.display()),
            CameraSource::Stream(url) => write!(f, "stream {url}"),
        }
    }
}

/// One camera of a site.
#[derive(Debug, Clone)]
pub struct SiteCamera {
    pub id: String,
    pub source: CameraSource,
    /// The loaded calibration file.
    pub camera: CameraFile,
    /// Its full camera model (the calibration's `[pinhole]`, or its Tsai camera).
    pub model: CameraModel,
    /// Site time = video time + this, seconds.
    pub time_offset_s: f64,
    /// How far (px, one standard deviation) the calibration may be from what the camera
    /// images, when the site file says (fusion's `calibration_std_px` otherwise).
    pub calibration_std_px: Option<f64>,
}

/// The validated camera section of a site file.
#[derive(Debug, Clone)]
pub struct SiteCameras {
    pub path: PathBuf,
    pub site: String,
    pub cameras: Vec<SiteCamera>,
    /// Index of the reference camera in `cameras`.
    pub reference: usize,
}

impl SiteCameras {
    /// Reads and validates the camera section of a site file.
    pub fn load(path: &Path) -> Result<SiteCameras> {
        let text = std::fs::read_to_string(path).map_err(|source| GeometryError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses TOML text; `path` names the file in errors and its folder resolves paths.
    pub fn parse(text: &str, path: &Path) -> Result<SiteCameras> {
        let bad = |problem: String| GeometryError::file(path, problem);
        let spec: SiteSpec = toml::from_str(text)
            .map_err(|e| bad(format!("invalid site file: {}", e.to_string().trim_end())))?;
        if spec.cameras.is_empty() {
            return Err(bad(
                "lists no cameras (`[[cameras]]` with id, video or stream, calibration)".into(),
            ));
        }
        let base = path.parent().unwrap_or_else(|| Path::new(""));
        let mut cameras: Vec<SiteCamera> = Vec::with_capacity(spec.cameras.len());
        for c in spec.cameras {
            let cam = |problem: String| bad(format!("camera {:?}: {problem}", c.id));
            if c.id.trim().is_empty() {
                return Err(bad("a camera has an empty `id`".into()));
            }
            if cameras.iter().any(|k| k.id == c.id) {
                return Err(cam("duplicate camera id".into()));
            }
            if !c.time_offset_s.is_finite() {
                return Err(cam(format!(
                    "`time_offset_s` must be finite, got {}",
                    c.time_offset_s
                )));
            }
            if let Some(std_px) = c.calibration_std_px
                && !(std_px.is_finite() && std_px >= 0.0)
            {
                return Err(cam(format!(
                    "`calibration_std_px` must be finite and ≥ 0, got {std_px}"
                )));
            }
            let source = match (c.video, c.stream) {
                (Some(video), None) => {
                    let video = base.join(video);
                    if !video.is_file() {
                        return Err(cam(format!("video {} does not exist", video.display())));
                    }
                    CameraSource::Video(video)
                }
                (None, Some(url)) if !url.trim().is_empty() => CameraSource::Stream(url),
                (None, Some(_)) => return Err(cam("`stream` is empty".into())),
                (Some(_), Some(_)) => {
                    return Err(cam(
                        "gives both `video` and `stream`; a camera has one source".into(),
                    ));
                }
                (None, None) => {
                    return Err(cam(
                        "has no source: give `video` (a file) or `stream` (a live URL)".into(),
                    ));
                }
            };
            let calibration = base.join(&c.calibration);
            if !calibration.is_file() {
                return Err(cam(format!(
                    "calibration file {} does not exist",
                    calibration.display()
                )));
            }
            let camera =
                CameraFile::load(&calibration).map_err(|e| cam(format!("calibration: {e}")))?;
            if camera.id != c.id {
                return Err(cam(format!(
                    "calibration file {} is for camera {:?}",
                    calibration.display(),
                    camera.id
                )));
            }
            if camera.site != spec.site {
                return Err(cam(format!(
                    "calibration file {} is for site {:?}, the site file is for {:?}",
                    calibration.display(),
                    camera.site,
                    spec.site
                )));
            }
            let Some(model) = camera.mapper.camera_model().cloned() else {
                return Err(cam(format!(
                    "calibration file {} is a {} calibration; multi-camera fusion needs a full camera model (`[pinhole]` or `tsai`)",
                    calibration.display(),
                    camera.mapper.kind()
                )));
            };
            cameras.push(SiteCamera {
                id: c.id,
                source,
                camera,
                model,
                time_offset_s: c.time_offset_s,
                calibration_std_px: c.calibration_std_px,
            });
        }
        let reference_id = spec
            .reference_camera
            .ok_or_else(|| bad("`reference_camera` is missing".into()))?;
        let reference = cameras
            .iter()
            .position(|c| c.id == reference_id)
            .ok_or_else(|| {
                bad(format!(
                    "reference camera {reference_id:?} is not one of the listed cameras ({})",
                    cameras
                        .iter()
                        .map(|c| c.id.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })?;
        Ok(SiteCameras {
            path: path.to_path_buf(),
            site: spec.site,
            cameras,
            reference,
        })
    }
}
