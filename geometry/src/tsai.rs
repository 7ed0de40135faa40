//! Tsai's camera model as used by the PETS 2009 calibrations (`View_00N.xml`).
//!
//! The files are in millimetres (world and sensor); [`TsaiModel`] holds everything in
//! metres. Image → camera (Tsai 1987, PETS convention):
//!
//! ```text
//! xd = dpx·(u − cx)/sx,  yd = dpy·(v − cy)          (distorted sensor coordinates)
//! xu = xd·(1 + κ1·r²),   yu = yd·(1 + κ1·r²),  r² = xd² + yd²
//! ray in the camera frame: (xu, yu, f)
//! X_cam = R·X_world + T,  R = Rz(rz)·Ry(ry)·Rx(rx)
//! ```
//!
//! Ground → image inverts the radial model exactly: `ru = rd·(1 + κ1·rd²)` is solved for rd
//! by Newton's method.
//!
//! This is a pinhole camera with its own lens model: [`TsaiModel::camera_model`] is the
//! same camera as a [`CameraModel`] (`K` from f, dpx, dpy, sx; [`Lens::TsaiRadial`]), and
//! every mapping here goes through it.

use std::path::Path;

use nalgebra::{Rotation3, Vector3};

use crate::camera::{CameraModel, Intrinsics, Lens, Ray};
use crate::error::{GeometryError, Result};

/// Millimetres → metres.
const M_PER_MM: f64 = 1e-3;

/// A Tsai camera (radial distortion κ1 in the undistortion direction), in SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct TsaiModel {
    /// Image width in pixels (`Geometry@width`).
    pub width_px: u32,
    /// Image height in pixels (`Geometry@height`).
    pub height_px: u32,
    /// Effective horizontal pixel pitch `dpx = dx·ncx/nfx`, in metres per pixel.
    pub dpx_m: f64,
    /// Vertical pixel pitch, in metres per pixel.
    pub dpy_m: f64,
    /// Effective focal length, in metres.
    pub focal_m: f64,
    /// Radial distortion κ1, in 1/m² (the file's 1/mm² × 10⁶).
    pub kappa1_per_m2: f64,
    /// Principal point x, in pixels.
    pub cx_px: f64,
    /// Principal point y, in pixels.
    pub cy_px: f64,
    /// Horizontal scale factor (dimensionless).
    pub sx: f64,
    rotation_camera_from_world: Rotation3<f64>,
    translation_camera_from_world_m: Vector3<f64>,
    /// The same camera as a [`CameraModel`] (see [`TsaiModel::camera_model`]).
    camera: CameraModel,
}

/// The raw parameters of a Tsai calibration, in the file's units (millimetres, radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TsaiParametersMm {
    pub width_px: u32,
    pub height_px: u32,
    pub dpx_mm: f64,
    pub dpy_mm: f64,
    pub focal_mm: f64,
    pub kappa1_per_mm2: f64,
    pub cx_px: f64,
    pub cy_px: f64,
    pub sx: f64,
    pub tx_mm: f64,
    pub ty_mm: f64,
    pub tz_mm: f64,
    pub rx_rad: f64,
    pub ry_rad: f64,
    pub rz_rad: f64,
}

impl TsaiModel {
    /// Builds the model from file-unit parameters, validating them: every value finite,
    /// image size, pixel pitches, focal length and sx positive.
    pub fn new(p: &TsaiParametersMm) -> Result<Self> {
        let values = [
            ("dpx", p.dpx_mm),
            ("dpy", p.dpy_mm),
            ("focal", p.focal_mm),
            ("kappa1", p.kappa1_per_mm2),
            ("cx", p.cx_px),
            ("cy", p.cy_px),
            ("sx", p.sx),
            ("tx", p.tx_mm),
            ("ty", p.ty_mm),
            ("tz", p.tz_mm),
            ("rx", p.rx_rad),
            ("ry", p.ry_rad),
            ("rz", p.rz_rad),
        ];
        for (name, value) in values {
            if !value.is_finite() {
                return Err(GeometryError::NonFinite(format!("Tsai parameter {name}")));
            }
        }
        for (name, value) in [
            ("dpx", p.dpx_mm),
            ("dpy", p.dpy_mm),
            ("focal", p.focal_mm),
            ("sx", p.sx),
        ] {
            if value <= 0.0 {
                return Err(GeometryError::InvalidParameter {
                    name: format!("Tsai parameter {name}"),
                    problem: format!("must be positive, got {value}"),
                });
            }
        }
        if p.width_px == 0 || p.height_px == 0 {
            return Err(GeometryError::InvalidParameter {
                name: "Tsai image size".into(),
                problem: format!("must be positive, got {}×{}", p.width_px, p.height_px),
            });
        }
        let rotation = Rotation3::from_axis_angle(&Vector3::z_axis(), p.rz_rad)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), p.ry_rad)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), p.rx_rad);
        let (dpx_m, dpy_m, focal_m) = (
            p.dpx_mm * M_PER_MM,
            p.dpy_mm * M_PER_MM,
            p.focal_mm * M_PER_MM,
        );
        let kappa1_per_m2 = p.kappa1_per_mm2 / (M_PER_MM * M_PER_MM);
        let translation_camera_from_world_m = Vector3::new(p.tx_mm, p.ty_mm, p.tz_mm) * M_PER_MM;
        let camera = CameraModel::with_lens(
            Intrinsics::new(p.sx * focal_m / dpx_m, focal_m / dpy_m, p.cx_px, p.cy_px),
            Lens::TsaiRadial {
                kappa: kappa1_per_m2 * focal_m * focal_m,
            },
            *rotation.matrix(),
            translation_camera_from_world_m,
        )
        .map_err(|e| GeometryError::InvalidParameter {
            name: "Tsai calibration".into(),
            problem: format!("not a valid pinhole camera: {e}"),
        })?;
        Ok(TsaiModel {
            width_px: p.width_px,
            height_px: p.height_px,
            dpx_m,
            dpy_m,
            focal_m,
            kappa1_per_m2,
            cx_px: p.cx_px,
            cy_px: p.cy_px,
            sx: p.sx,
            rotation_camera_from_world: rotation,
            translation_camera_from_world_m,
            camera,
        })
    }

    /// Reads a PETS 2009 Tsai calibration XML (`<Camera><Geometry …/><Intrinsic …/>
    /// <Extrinsic …/></Camera>`). Errors name the file and the missing or bad attribute.
    pub fn from_xml_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| GeometryError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_xml_str(&text, path)
    }

    /// Parses the XML text of a Tsai calibration; `path` is used in error messages.
    pub fn from_xml_str(text: &str, path: &Path) -> Result<Self> {
        let doc = roxmltree::Document::parse(text)
            .map_err(|e| GeometryError::file(path, format!("not valid XML: {e}")))?;
        let root = doc.root_element();
        if root.tag_name().name() != "Camera" {
            return Err(GeometryError::file(
                path,
                format!(
                    "expected a <Camera> root element (PETS Tsai calibration), found <{}>",
                    root.tag_name().name()
                ),
            ));
        }
        let element = |name: &str| {
            root.children()
                .find(|n| n.is_element() && n.tag_name().name() == name)
                .ok_or_else(|| GeometryError::file(path, format!("missing element <{name}>")))
        };
        let geometry = element("Geometry")?;
        let intrinsic = element("Intrinsic")?;
        let extrinsic = element("Extrinsic")?;
        let number = |node: roxmltree::Node, element: &str, attribute: &str| -> Result<f64> {
            let raw = node.attribute(attribute).ok_or_else(|| {
                GeometryError::file(path, format!("missing attribute {element}@{attribute}"))
            })?;
            let value: f64 = raw.trim().parse().map_err(|_| {
                GeometryError::file(
                    path,
                    format!("{element}@{attribute}: not a number: {raw:?}"),
                )
            })?;
            if !value.is_finite() {
                return Err(GeometryError::file(
                    path,
                    format!("{element}@{attribute}: not finite: {raw:?}"),
                ));
            }
            Ok(value)
        };
        let size = |attribute: &str| -> Result<u32> {
            let value = number(geometry, "Geometry", attribute)?;
            if value.fract() != 0.0 || value < 1.0 || value > f64::from(u32::MAX) {
                return Err(GeometryError::file(
                    path,
                    format!(
                        "Geometry@{attribute}: expected a positive whole number of pixels, got {value}"
                    ),
                ));
            }
            Ok(value as u32)
        };
        let parameters = TsaiParametersMm {
            width_px: size("width")?,
            height_px: size("height")?,
            dpx_mm: number(geometry, "Geometry", "dpx")?,
            dpy_mm: number(geometry, "Geometry", "dpy")?,
            focal_mm: number(intrinsic, "Intrinsic", "focal")?,
            kappa1_per_mm2: number(intrinsic, "Intrinsic", "kappa1")?,
            cx_px: number(intrinsic, "Intrinsic", "cx")?,
            cy_px: number(intrinsic, "Intrinsic", "cy")?,
            sx: number(intrinsic, "Intrinsic", "sx")?,
            tx_mm: number(extrinsic, "Extrinsic", "tx")?,
            ty_mm: number(extrinsic, "Extrinsic", "ty")?,
            tz_mm: number(extrinsic, "Extrinsic", "tz")?,
            rx_rad: number(extrinsic, "Extrinsic", "rx")?,
            ry_rad: number(extrinsic, "Extrinsic", "ry")?,
            rz_rad: number(extrinsic, "Extrinsic", "rz")?,
        };
        Self::new(&parameters).map_err(|e| e.in_file(path, "Tsai calibration"))
    }

    /// `R = Rz(rz)·Ry(ry)·Rx(rx)` of `camera_from_world`.
    pub fn rotation_camera_from_world(&self) -> &Rotation3<f64> {
        &self.rotation_camera_from_world
    }

    /// `T` of `camera_from_world`, in metres.
    pub fn translation_camera_from_world_m(&self) -> &Vector3<f64> {
        &self.translation_camera_from_world_m
    }

    /// The optical centre in world coordinates, `−Rᵀ·T`, in metres.
    pub fn centre_in_world(&self) -> [f64; 3] {
        self.camera.centre_in_world()
    }

    /// The viewing ray of a pixel (image → undistorted sensor point (xu, yu, f)).
    pub fn ray_in_world(&self, pixel_px: [f64; 2]) -> Result<Ray> {
        self.camera.ray_in_world(pixel_px)
    }

    /// Where the ray of a pixel meets the ground z = 0, in metres (exact in the model).
    /// Errors as [`crate::CameraModel::pixel_to_ground`].
    pub fn pixel_to_ground(&self, pixel_px: [f64; 2]) -> Result<[f64; 2]> {
        self.camera.pixel_to_ground(pixel_px)
    }

    /// Projects a world point in metres to a pixel. Errors: behind the camera, or no
    /// distorted radius exists for it (κ1 < 0 beyond the fold of the radial model).
    pub fn project(&self, point_in_world: [f64; 3]) -> Result<[f64; 2]> {
        crate::error::ensure_finite("world point", &point_in_world)?;
        let what = || {
            format!(
                "world point ({:.3}, {:.3}, {:.3}) m",
                point_in_world[0], point_in_world[1], point_in_world[2]
            )
        };
        if self.camera.point_in_camera(point_in_world)[2] <= 0.0 {
            return Err(GeometryError::BehindCamera(what()));
        }
        self.camera
            .project(point_in_world)
            .ok_or_else(|| GeometryError::NoConvergence(format!("Tsai distortion of {}", what())))
    }

    /// Projects a ground point (x, y, 0) in metres to a pixel.
    pub fn ground_to_pixel(&self, point_on_ground_m: [f64; 2]) -> Result<[f64; 2]> {
        self.project([point_on_ground_m[0], point_on_ground_m[1], 0.0])
    }

    /// The same camera as a [`CameraModel`], the one interface fusion, triangulation and
    /// epipolar geometry take: `K = [[sx·f/dpx, 0, cx], [0, f/dpy, cy], [0, 0, 1]]`, the
    /// lens [`Lens::TsaiRadial`] with κ = κ1·f², and the same `camera_from_world`. Both map
    /// every pixel and point alike (to rounding).
    pub fn camera_model(&self) -> &CameraModel {
        &self.camera
    }
}
