//! The camera TOML file: one camera of a site, its frame size and its calibration.
//!
//! ```toml
//! id = "view001"              # camera id, unique within the site
//! site = "pets2009-s2l1"      # the site (intersection) the camera belongs to
//! width_px = 768              # frame size of the video, pixels (> 0)
//! height_px = 576
//! fps = 7.0                   # optional: overrides the container's frame rate
//!
//! # exactly one calibration:
//! tsai = "View_001.xml"       # (a) a PETS Tsai XML; relative to this file's folder
//! # homography = [[h11, h12, h13], [h21, h22, h23], [h31, h32, h33]]
//! #                           # (b) world_from_image: pixel → ground metres, invertible
//! # [pinhole]                 # (c) an OpenCV pinhole camera
//! # fx = 1743.4               #     focal lengths and principal point, pixels
//! # fy = 1735.2
//! # cx = 934.5
//! # cy = 444.4
//! # skew = 0.0                #     optional, pixels
//! # k1 = -0.43                #     optional distortion (OpenCV), default 0
//! # k2 = 0.61
//! # k3 = -0.69
//! # p1 = 0.0082
//! # p2 = 0.0019
//! # rvec = [1.759, 0.467, -0.332]   # camera_from_world, Rodrigues, radians
//! # tvec_m = [-5.259, 0.454, 9.867] # camera_from_world translation, metres
//! ```
//!
//! Unknown keys are rejected (catches typos). Every number must be finite; the frame size
//! positive; a homography invertible; a Tsai file must exist, parse and have the same frame
//! size. Errors name this file and the field (and the referenced file where relevant).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::camera::{CameraModel, Distortion, Intrinsics};
use crate::error::{GeometryError, Result};
use crate::homography::Homography;
use crate::mapper::GroundMapper;
use crate::tsai::TsaiModel;

/// The raw content of a camera TOML file (as written; see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraFileSpec {
    /// Camera id, unique within the site.
    pub id: String,
    /// Site (intersection) id.
    pub site: String,
    /// Frame width in pixels.
    pub width_px: u32,
    /// Frame height in pixels.
    pub height_px: u32,
    /// Frame-rate override (frames per second) for containers whose header is wrong.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    /// `world_from_image`, row-major.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub homography: Option<[[f64; 3]; 3]>,
    /// Path of a PETS Tsai XML calibration, relative to the TOML file's folder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tsai: Option<PathBuf>,
    /// An inline pinhole calibration.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pinhole: Option<PinholeSpec>,
}

/// The `[pinhole]` table of a camera file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PinholeSpec {
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Skew, pixels.
    #[serde(default)]
    pub skew: f64,
    /// Radial distortion k1.
    #[serde(default)]
    pub k1: f64,
    /// Radial distortion k2.
    #[serde(default)]
    pub k2: f64,
    /// Radial distortion k3.
    #[serde(default)]
    pub k3: f64,
    /// Tangential distortion p1.
    #[serde(default)]
    pub p1: f64,
    /// Tangential distortion p2.
    #[serde(default)]
    pub p2: f64,
    /// Rodrigues vector of `camera_from_world`, radians.
    pub rvec: [f64; 3],
    /// Translation of `camera_from_world`, metres.
    pub tvec_m: [f64; 3],
}

/// A loaded and validated camera file.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFile {
    /// The TOML file it was read from.
    pub path: PathBuf,
    /// Camera id.
    pub id: String,
    /// Site id.
    pub site: String,
    /// Frame width in pixels.
    pub width_px: u32,
    /// Frame height in pixels.
    pub height_px: u32,
    /// Frame-rate override, frames per second.
    pub fps_override: Option<f64>,
    /// The calibration as a pixel ↔ ground map.
    pub mapper: GroundMapper,
    /// The resolved path of the Tsai file, when the calibration is one.
    pub tsai_path: Option<PathBuf>,
    /// The file's content as written.
    pub spec: CameraFileSpec,
}

impl CameraFile {
    /// Reads, parses and validates a camera TOML file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| GeometryError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and validates TOML text; `path` names the file in errors and its folder is
    /// the base of relative paths.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let spec: CameraFileSpec = toml::from_str(text).map_err(|e| {
            GeometryError::file(
                path,
                format!("invalid camera file: {}", e.to_string().trim_end()),
            )
        })?;
        Self::from_spec(spec, path)
    }

    /// Validates a parsed spec; `path` as in [`CameraFile::parse`].
    pub fn from_spec(spec: CameraFileSpec, path: &Path) -> Result<Self> {
        let bad = |field: &str, problem: String| {
            GeometryError::file(path, format!("field `{field}`: {problem}"))
        };
        for (field, value) in [("id", &spec.id), ("site", &spec.site)] {
            if value.trim().is_empty() {
                return Err(bad(field, "must not be empty".into()));
            }
        }
        for (field, value) in [("width_px", spec.width_px), ("height_px", spec.height_px)] {
            if value == 0 {
                return Err(bad(field, "frame size must be positive".into()));
            }
        }
        if let Some(fps) = spec.fps
            && !(fps.is_finite() && fps > 0.0)
        {
            return Err(bad(
                "fps",
                format!("must be a positive finite number, got {fps}"),
            ));
        }
        let given: Vec<&str> = [
            spec.homography.is_some().then_some("homography"),
            spec.tsai.is_some().then_some("tsai"),
            spec.pinhole.is_some().then_some("pinhole"),
        ]
        .into_iter()
        .flatten()
        .collect();
        if given.len() != 1 {
            return Err(GeometryError::file(
                path,
                format!(
                    "exactly one calibration is needed (`homography`, `tsai` or `[pinhole]`), found {}",
                    if given.is_empty() {
                        "none".to_string()
                    } else {
                        given.join(", ")
                    }
                ),
            ));
        }
        let mut tsai_path = None;
        let mapper = if let Some(rows) = &spec.homography {
            for (r, row) in rows.iter().enumerate() {
                for (c, v) in row.iter().enumerate() {
                    if !v.is_finite() {
                        return Err(bad(
                            "homography",
                            format!("entry [{r}][{c}] is not finite ({v})"),
                        ));
                    }
                }
            }
            GroundMapper::Homography(
                Homography::from_rows(*rows).map_err(|e| bad("homography", e.to_string()))?,
            )
        } else if let Some(relative) = &spec.tsai {
            let base = path.parent().unwrap_or_else(|| Path::new(""));
            let resolved = base.join(relative);
            if !resolved.is_file() {
                return Err(bad(
                    "tsai",
                    format!(
                        "Tsai calibration {} does not exist (resolved against {})",
                        resolved.display(),
                        if base.as_os_str().is_empty() {
                            ".".to_string()
                        } else {
                            base.display().to_string()
                        }
                    ),
                ));
            }
            let model =
                TsaiModel::from_xml_file(&resolved).map_err(|e| bad("tsai", e.to_string()))?;
            if (model.width_px, model.height_px) != (spec.width_px, spec.height_px) {
                return Err(bad(
                    "tsai",
                    format!(
                        "{} is for {}×{} px images but the camera's frame size is {}×{} px",
                        resolved.display(),
                        model.width_px,
                        model.height_px,
                        spec.width_px,
                        spec.height_px
                    ),
                ));
            }
            tsai_path = Some(resolved);
            GroundMapper::Tsai(model)
        } else if let Some(p) = &spec.pinhole {
            let scalars = [
                ("pinhole.fx", p.fx),
                ("pinhole.fy", p.fy),
                ("pinhole.cx", p.cx),
                ("pinhole.cy", p.cy),
                ("pinhole.skew", p.skew),
                ("pinhole.k1", p.k1),
                ("pinhole.k2", p.k2),
                ("pinhole.k3", p.k3),
                ("pinhole.p1", p.p1),
                ("pinhole.p2", p.p2),
            ];
            for (field, value) in scalars {
                if !value.is_finite() {
                    return Err(bad(field, format!("must be finite, got {value}")));
                }
            }
            for (field, values) in [("pinhole.rvec", p.rvec), ("pinhole.tvec_m", p.tvec_m)] {
                if values.iter().any(|v| !v.is_finite()) {
                    return Err(bad(field, format!("must be finite, got {values:?}")));
                }
            }
            for (field, value) in [("pinhole.fx", p.fx), ("pinhole.fy", p.fy)] {
                if value <= 0.0 {
                    return Err(bad(
                        field,
                        format!("focal length must be positive, got {value}"),
                    ));
                }
            }
            let intrinsics = Intrinsics {
                fx_px: p.fx,
                fy_px: p.fy,
                cx_px: p.cx,
                cy_px: p.cy,
                skew_px: p.skew,
            };
            let distortion = Distortion {
                k1: p.k1,
                k2: p.k2,
                k3: p.k3,
                p1: p.p1,
                p2: p.p2,
            };
            GroundMapper::Camera(
                CameraModel::from_rodrigues(intrinsics, distortion, p.rvec, p.tvec_m)
                    .map_err(|e| bad("pinhole", e.to_string()))?,
            )
        } else {
            return Err(GeometryError::Internal(
                "calibration kind checked above".into(),
            ));
        };
        if let Some(model) = mapper.camera_model() {
            ensure_sees_ground(model, spec.width_px, spec.height_px)
                .map_err(|problem| bad(mapper.kind(), problem))?;
        }
        Ok(CameraFile {
            path: path.to_path_buf(),
            id: spec.id.clone(),
            site: spec.site.clone(),
            width_px: spec.width_px,
            height_px: spec.height_px,
            fps_override: spec.fps,
            mapper,
            tsai_path,
            spec,
        })
    }
}

/// Pixels per side of the grid [`ensure_sees_ground`] tries.
const GROUND_CHECK_GRID: u32 = 16;

/// Refuses a camera that sees the ground plane z = 0 at no pixel of its image: every
/// pixel's ray meets it behind the camera (or runs parallel). That is a camera looking
/// away from the ground, as a left-handed world frame, a world with z down, or a sign
/// error in the extrinsics gives; no detection of it could ever be placed.
fn ensure_sees_ground(
    model: &CameraModel,
    width_px: u32,
    height_px: u32,
) -> std::result::Result<(), String> {
    let (w, h) = (f64::from(width_px), f64::from(height_px));
    let n = f64::from(GROUND_CHECK_GRID);
    let sees = (0..=GROUND_CHECK_GRID).any(|i| {
        (0..=GROUND_CHECK_GRID).any(|j| {
            let pixel_px = [w * f64::from(i) / n, h * f64::from(j) / n];
            model.pixel_to_ground(pixel_px).is_ok()
        })
    });
    if sees {
        return Ok(());
    }
    let [_, _, centre_z_m] = model.centre_in_world();
    Err(format!(
        "the ground plane z = 0 lies behind the camera at every pixel of its {width_px}×{height_px} px image \
         (camera centre at z = {centre_z_m:.3} m): the camera looks away from the ground. \
         A left-handed world frame (as game engines export), a world with z pointing down, or \
         a sign error in the rotation or translation does this; crosswatch's world frame is \
         right-handed with z up and the ground at z = 0"
    ))
}
