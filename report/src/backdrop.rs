//! A camera frame seen from above: the frame resampled onto the site's ground plane,
//! metres on both axes, through the camera's own pixel ↔ ground map (distortion
//! included) — the dashboard's map background.

use crosswatch_geometry::GroundMapper;
use opencv::core::{self, Mat, MatTrait, MatTraitConst, Scalar, Vector};
use opencv::imgproc;

use crate::{ReportError, Result};

/// Most pixels a top-down picture has.
pub const MAX_TOP_DOWN_PX: usize = 1_500_000;

/// The ground extent `[x0, y0, x1, y1]` (metres) of `frame` seen from above at
/// `px_per_m`, +y up, as a PNG with an alpha channel: transparent where the ground
/// is outside the frame, behind the camera or beyond its horizon. Pixel (0, 0) is
/// the extent's corner (x0, y1).
pub fn top_down_png(
    frame: &Mat,
    mapper: &GroundMapper,
    extent_m: [f64; 4],
    px_per_m: f64,
) -> Result<Vec<u8>> {
    let [x0, y0, x1, y1] = extent_m;
    let bad = |why: &str| ReportError::invalid("top-down extent", why.to_owned());
    if !(extent_m.iter().all(|v| v.is_finite()) && x1 > x0 && y1 > y0) {
        return Err(bad("needs finite x0 < x1 and y0 < y1"));
    }
    if !(px_per_m.is_finite() && px_per_m > 0.0) {
        return Err(bad("needs a positive resolution"));
    }
    let width = ((x1 - x0) * px_per_m).ceil() as usize;
    let height = ((y1 - y0) * px_per_m).ceil() as usize;
    if width.saturating_mul(height) > MAX_TOP_DOWN_PX {
        return Err(bad(&format!(
            "{width}×{height} px is more than {MAX_TOP_DOWN_PX} px"
        )));
    }
    let (cols, rows) = (frame.cols(), frame.rows());
    // The side of the horizon the ground is on, for a plain homography (camera
    // models refuse points behind the camera themselves).
    let ground_side = |u: f64, v: f64| -> bool {
        match mapper {
            GroundMapper::Homography(h) => {
                let m = h.world_from_image();
                let w = |u: f64, v: f64| m[(2, 0)] * u + m[(2, 1)] * v + m[(2, 2)];
                w(u, v).signum() == w(f64::from(cols) / 2.0, f64::from(rows)).signum()
            }
            _ => true,
        }
    };
    let (w, h) = (width as i32, height as i32);
    let mut map_u = Mat::new_rows_cols_with_default(h, w, core::CV_32FC1, Scalar::all(-1.0))?;
    let mut map_v = Mat::new_rows_cols_with_default(h, w, core::CV_32FC1, Scalar::all(-1.0))?;
    let mut alpha = Mat::new_rows_cols_with_default(h, w, core::CV_8UC1, Scalar::all(0.0))?;
    for i in 0..h {
        let y = y1 - (f64::from(i) + 0.5) / px_per_m;
        for j in 0..w {
            let x = x0 + (f64::from(j) + 0.5) / px_per_m;
            let Ok([u, v]) = mapper.ground_to_pixel([x, y]) else {
                continue;
            };
            let inside =
                u >= 0.0 && v >= 0.0 && u <= f64::from(cols - 1) && v <= f64::from(rows - 1);
            if inside && ground_side(u, v) {
                *map_u.at_2d_mut::<f32>(i, j)? = u as f32;
                *map_v.at_2d_mut::<f32>(i, j)? = v as f32;
                *alpha.at_2d_mut::<u8>(i, j)? = 255;
            }
        }
    }
    let mut ground = Mat::default();
    imgproc::remap(
        frame,
        &mut ground,
        &map_u,
        &map_v,
        imgproc::INTER_LINEAR,
        core::BORDER_CONSTANT,
        Scalar::all(0.0),
    )?;
    let mut channels = Vector::<Mat>::new();
    core::split(&ground, &mut channels)?;
    if channels.len() != 3 {
        return Err(ReportError::Internal(format!(
            "a camera frame of {} channels (BGR expected)",
            channels.len()
        )));
    }
    channels.push(alpha);
    let mut bgra = Mat::default();
    core::merge(&channels, &mut bgra)?;
    crate::canvas::encode_png(&bgra)
}
