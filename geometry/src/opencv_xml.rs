//! Readers for OpenCV `FileStorage` XML calibrations (`<opencv_storage>`), as written by
//! `cv::FileStorage` and shipped with the Wildtrack dataset:
//!
//! ```xml
//! <opencv_storage>
//!   <camera_matrix type_id="opencv-matrix"><rows>3</rows><cols>3</cols><dt>d</dt>
//!     <data>fx 0 cx 0 fy cy 0 0 1</data></camera_matrix>
//!   <distortion_coefficients type_id="opencv-matrix"><rows>5</rows><cols>1</cols><dt>d</dt>
//!     <data>k1 k2 p1 p2 k3</data></distortion_coefficients>
//! </opencv_storage>
//! <opencv_storage><rvec> r1 r2 r3 </rvec><tvec> t1 t2 t3 </tvec></opencv_storage>
//! ```
//!
//! A node is either an `opencv-matrix` (its `<data>` must hold rows × cols numbers) or a
//! plain whitespace-separated list of numbers.

use std::path::Path;

use nalgebra::Matrix3;

use crate::camera::{Distortion, Intrinsics};
use crate::error::{GeometryError, Result};

/// Intrinsics and distortion from an OpenCV XML file with `camera_matrix` and
/// `distortion_coefficients` (OpenCV order k1, k2, p1, p2, k3).
pub fn read_opencv_intrinsics(path: impl AsRef<Path>) -> Result<(Intrinsics, Distortion)> {
    let path = path.as_ref();
    parse_opencv_intrinsics(&read(path)?, path)
}

/// [`read_opencv_intrinsics`] on the text of a file; `path` is only used in error
/// messages.
pub fn parse_opencv_intrinsics(text: &str, path: &Path) -> Result<(Intrinsics, Distortion)> {
    let doc = parse(text, path)?;
    let k = numbers(&doc, path, "camera_matrix")?;
    if k.len() != 9 {
        return Err(GeometryError::file(
            path,
            format!("camera_matrix: expected 9 numbers (3×3), got {}", k.len()),
        ));
    }
    let k = Matrix3::from_row_slice(&k);
    let intrinsics = Intrinsics::from_matrix(&k).map_err(|e| e.in_file(path, "camera_matrix"))?;
    let distortion = Distortion::from_opencv(&numbers(&doc, path, "distortion_coefficients")?)
        .map_err(|e| e.in_file(path, "distortion_coefficients"))?;
    Ok((intrinsics, distortion))
}

/// `rvec` (Rodrigues, radians) and `tvec` from an OpenCV XML file; `tvec` is multiplied by
/// `metres_per_unit` (0.01 for Wildtrack's centimetres) and returned in metres.
pub fn read_opencv_extrinsics(
    path: impl AsRef<Path>,
    metres_per_unit: f64,
) -> Result<([f64; 3], [f64; 3])> {
    let path = path.as_ref();
    parse_opencv_extrinsics(&read(path)?, path, metres_per_unit)
}

/// [`read_opencv_extrinsics`] on the text of a file; `path` is only used in error
/// messages.
pub fn parse_opencv_extrinsics(
    text: &str,
    path: &Path,
    metres_per_unit: f64,
) -> Result<([f64; 3], [f64; 3])> {
    let doc = parse(text, path)?;
    let three = |name: &str| -> Result<[f64; 3]> {
        let v = numbers(&doc, path, name)?;
        <[f64; 3]>::try_from(v.as_slice()).map_err(|_| {
            GeometryError::file(path, format!("{name}: expected 3 numbers, got {}", v.len()))
        })
    };
    let rvec = three("rvec")?;
    let tvec = three("tvec")?;
    Ok((rvec, tvec.map(|t| t * metres_per_unit)))
}

fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|source| GeometryError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn parse<'a>(text: &'a str, path: &Path) -> Result<roxmltree::Document<'a>> {
    let doc = roxmltree::Document::parse(text)
        .map_err(|e| GeometryError::file(path, format!("not valid XML: {e}")))?;
    if doc.root_element().tag_name().name() != "opencv_storage" {
        return Err(GeometryError::file(
            path,
            format!(
                "expected an <opencv_storage> root element, found <{}>",
                doc.root_element().tag_name().name()
            ),
        ));
    }
    Ok(doc)
}

/// The numbers of the top-level node `name`: an `opencv-matrix` or a plain list.
fn numbers(doc: &roxmltree::Document, path: &Path, name: &str) -> Result<Vec<f64>> {
    let node = doc
        .root_element()
        .children()
        .find(|n| n.is_element() && n.tag_name().name() == name)
        .ok_or_else(|| GeometryError::file(path, format!("missing element <{name}>")))?;
    let child = |tag: &str| {
        node.children()
            .find(|n| n.is_element() && n.tag_name().name() == tag)
    };
    let (text, expected) = match child("data") {
        Some(data) => {
            let dim = |tag: &str| -> Result<usize> {
                let raw = child(tag)
                    .and_then(|n| n.text())
                    .ok_or_else(|| GeometryError::file(path, format!("{name}: missing <{tag}>")))?;
                raw.trim().parse().map_err(|_| {
                    GeometryError::file(path, format!("{name}/{tag}: not a whole number: {raw:?}"))
                })
            };
            let (rows, cols) = (dim("rows")?, dim("cols")?);
            let expected = rows.checked_mul(cols).ok_or_else(|| {
                GeometryError::file(
                    path,
                    format!("{name}: rows × cols = {rows} × {cols} is too large"),
                )
            })?;
            (data.text().unwrap_or(""), Some(expected))
        }
        None => (node.text().unwrap_or(""), None),
    };
    let values = text
        .split_whitespace()
        .map(|token| {
            let value: f64 = token.parse().map_err(|_| {
                GeometryError::file(path, format!("{name}: not a number: {token:?}"))
            })?;
            if value.is_finite() {
                Ok(value)
            } else {
                Err(GeometryError::file(
                    path,
                    format!("{name}: not finite: {token:?}"),
                ))
            }
        })
        .collect::<Result<Vec<f64>>>()?;
    if let Some(expected) = expected
        && values.len() != expected
    {
        return Err(GeometryError::file(
            path,
            format!(
                "{name}: rows × cols = {expected} but <data> holds {} numbers",
                values.len()
            ),
        ));
    }
    if values.is_empty() {
        return Err(GeometryError::file(path, format!("{name}: no numbers")));
    }
    Ok(values)
}
