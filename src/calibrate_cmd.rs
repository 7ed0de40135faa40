//! `crosswatch calibrate`: chessboard intrinsics, stereo pairs, homographies.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use crosswatch_geometry::{CameraFileSpec, Homography, RansacOptions};
use crosswatch_ingest::calibrate::{
    CameraIntrinsics, IntrinsicsCalibration, calibrate_intrinsics, calibrate_stereo,
};
use crosswatch_orchestrate::StoreConfig;

#[derive(Subcommand, Debug)]
pub enum CalibrateCommand {
    /// Intrinsics (K, distortion) from chessboard images.
    Intrinsics(IntrinsicsArgs),
    /// Stereo extrinsics (R, T, E, F) of a camera pair with fixed intrinsics.
    Stereo(StereoArgs),
    /// An image → ground homography from ≥ 4 point pairs (CSV u,v,x_m,y_m).
    Homography(HomographyArgs),
    /// Add a camera file's calibration to the log as the camera's newest version
    /// (`crosswatch derive` then re-projects that camera's runs).
    Add {
        /// The camera file (TOML).
        #[arg(long)]
        camera: PathBuf,
    },
}

#[derive(Args, Debug)]
pub struct IntrinsicsArgs {
    /// Images, as a glob (quote it): 'calib/left*.jpg'.
    #[arg(long)]
    images: String,
    /// Inner corners, columns x rows.
    #[arg(long, default_value = "9x6")]
    pattern: String,
    /// Side of a square in metres.
    #[arg(long)]
    square_m: f64,
    /// Estimate fx = fy.
    #[arg(long)]
    fix_aspect: bool,
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
pub struct StereoArgs {
    #[arg(long)]
    left: String,
    #[arg(long)]
    right: String,
    #[arg(long, default_value = "9x6")]
    pattern: String,
    #[arg(long)]
    square_m: f64,
    /// Intrinsics of the left camera (from `calibrate intrinsics`); calibrated from the
    /// left images when not given.
    #[arg(long)]
    left_intrinsics: Option<PathBuf>,
    #[arg(long)]
    right_intrinsics: Option<PathBuf>,
    /// Estimate fx = fy when calibrating intrinsics here.
    #[arg(long)]
    fix_aspect: bool,
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
pub struct HomographyArgs {
    /// CSV with header u,v,x_m,y_m: image pixels and ground metres.
    #[arg(long)]
    points: PathBuf,
    /// Camera id written into the camera file.
    #[arg(long, default_value = "cam1")]
    camera: String,
    #[arg(long)]
    site: String,
    #[arg(long)]
    width_px: u32,
    #[arg(long)]
    height_px: u32,
    /// RANSAC inlier threshold in metres (used with more than 4 points).
    #[arg(long, default_value_t = 0.25)]
    threshold_m: f64,
    /// The camera file to write.
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    json: bool,
}

fn pattern(text: &str) -> Result<(i32, i32)> {
    let (c, r) = text
        .split_once(['x', 'X'])
        .with_context(|| format!("--pattern {text:?}: expected COLSxROWS, e.g. 9x6"))?;
    Ok((c.trim().parse()?, r.trim().parse()?))
}

fn expand(glob_text: &str) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = glob::glob(glob_text)
        .with_context(|| format!("{glob_text:?} is not a valid glob"))?
        .collect::<Result<_, _>>()?;
    files.sort();
    if files.is_empty() {
        bail!("{glob_text:?} matches no file");
    }
    Ok(files)
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("{}: cannot write", path.display()))
}

fn read_intrinsics(path: &Path) -> Result<CameraIntrinsics> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let calib: IntrinsicsCalibration = toml::from_str(&text)
        .with_context(|| format!("{}: not an intrinsics file", path.display()))?;
    Ok(calib.camera)
}

pub fn run(config: &StoreConfig, cmd: &CalibrateCommand) -> Result<()> {
    match cmd {
        CalibrateCommand::Add { camera } => {
            let (record, new) = crosswatch_orchestrate::reproject::add_calibration(config, camera)?;
            println!(
                "{}/{}: calibration version {}{}",
                record.site,
                record.camera,
                record.version,
                if new {
                    " (new)"
                } else {
                    " (identical to the newest: nothing added)"
                }
            );
            Ok(())
        }
        CalibrateCommand::Intrinsics(a) => {
            let calib = calibrate_intrinsics(
                &expand(&a.images)?,
                pattern(&a.pattern)?,
                a.square_m,
                a.fix_aspect,
            )?;
            write(&a.out, &toml::to_string_pretty(&calib)?)?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&calib)?);
            } else {
                let c = &calib.camera;
                println!(
                    "{} images used, {} skipped; fx {:.3} fy {:.3} cx {:.3} cy {:.3} px; reprojection RMS {:.4} px (mean per image {:.4}); written to {}",
                    calib.images.len(),
                    calib.skipped.len(),
                    c.fx_px,
                    c.fy_px,
                    c.cx_px,
                    c.cy_px,
                    calib.reprojection_rms_px,
                    calib.mean_image_rms_px,
                    a.out.display()
                );
                for s in &calib.skipped {
                    println!("  skipped {}: {}", s.path.display(), s.reason);
                }
            }
            Ok(())
        }
        CalibrateCommand::Stereo(a) => {
            let (left, right) = (expand(&a.left)?, expand(&a.right)?);
            let p = pattern(&a.pattern)?;
            let intrinsics = |file: &Option<PathBuf>,
                              images: &[PathBuf]|
             -> Result<CameraIntrinsics> {
                match file {
                    Some(f) => read_intrinsics(f),
                    None => Ok(calibrate_intrinsics(images, p, a.square_m, a.fix_aspect)?.camera),
                }
            };
            let li = intrinsics(&a.left_intrinsics, &left)?;
            let ri = intrinsics(&a.right_intrinsics, &right)?;
            let pair = calibrate_stereo(&left, &right, p, a.square_m, &li, &ri)?;
            write(&a.out, &toml::to_string_pretty(&pair)?)?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&pair)?);
            } else {
                println!(
                    "{} pairs used, {} skipped; RMS {:.4} px; baseline {:.4} m; written to {}",
                    pair.pairs.len(),
                    pair.skipped.len(),
                    pair.rms_px,
                    pair.baseline_m,
                    a.out.display()
                );
            }
            Ok(())
        }
        CalibrateCommand::Homography(a) => {
            let mut reader = csv::ReaderBuilder::new()
                .trim(csv::Trim::All)
                .from_path(&a.points)
                .with_context(|| format!("{}: cannot read", a.points.display()))?;
            let (mut pixels, mut ground) = (Vec::new(), Vec::new());
            for (i, row) in reader.records().enumerate() {
                let line = i + 2;
                let row =
                    row.with_context(|| format!("{}:{line}: unreadable row", a.points.display()))?;
                let v: Vec<f64> = (0..4)
                    .map(|k| {
                        row.get(k)
                            .and_then(|s| s.parse::<f64>().ok())
                            .filter(|v| v.is_finite())
                            .with_context(|| {
                                format!(
                                    "{}:{line}: expected four numbers u,v,x_m,y_m",
                                    a.points.display()
                                )
                            })
                    })
                    .collect::<Result<_>>()?;
                pixels.push([v[0], v[1]]);
                ground.push([v[2], v[3]]);
            }
            let options = RansacOptions {
                threshold_m: a.threshold_m,
                ..RansacOptions::default()
            };
            let fit = Homography::estimate(&pixels, &ground, &options)
                .with_context(|| format!("{}: no homography", a.points.display()))?;
            let spec = CameraFileSpec {
                id: a.camera.clone(),
                site: a.site.clone(),
                width_px: a.width_px,
                height_px: a.height_px,
                fps: None,
                homography: Some(fit.homography.to_rows()),
                tsai: None,
                pinhole: None,
            };
            write(&a.out, &toml::to_string_pretty(&spec)?)?;
            // The file must load as a camera file.
            crosswatch_geometry::CameraFile::load(&a.out)?;
            let residuals: Vec<serde_json::Value> = fit
                .residuals
                .iter()
                .zip(&fit.inliers)
                .map(|(r, inlier)| serde_json::json!({"world_m": r.world_m, "image_px": r.image_px, "inlier": inlier}))
                .collect();
            if a.json {
                println!(
                    "{}",
                    serde_json::json!({"homography": fit.homography.to_rows(), "residuals": residuals})
                );
            } else {
                println!(
                    "{} points, {} inliers; written to {}",
                    pixels.len(),
                    fit.inliers.iter().filter(|i| **i).count(),
                    a.out.display()
                );
                for (k, (r, inlier)) in fit.residuals.iter().zip(&fit.inliers).enumerate() {
                    println!(
                        "  point {:>3}: {:.4} m, {:.3} px{}",
                        k + 1,
                        r.world_m,
                        r.image_px,
                        if *inlier { "" } else { "  (outlier)" }
                    );
                }
            }
            Ok(())
        }
    }
}
