//! `crosswatch eval wildtrack`: fuses the Wildtrack annotated boxes of all seven views frame
//! by frame (geometry only) and reports the ground error against the annotated positions
//! and the share of persons correctly associated across views.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use crosswatch_fusion::FusionParams;
use crosswatch_fusion::wildtrack::{evaluate_wildtrack, wildtrack_params};

#[derive(Args, Debug)]
pub struct WildtrackArgs {
    /// The Wildtrack folder (with `annotations_positions/` and `calibrations/`).
    #[arg(long)]
    pub dir: PathBuf,
    /// The reference camera (view index 0–6; C1 = 0).
    #[arg(long, default_value_t = 0)]
    pub reference_camera: usize,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &WildtrackArgs) -> Result<()> {
    for sub in ["annotations_positions", "calibrations"] {
        if !args.dir.join(sub).is_dir() {
            bail!(
                "{}: not a Wildtrack folder (no {sub}/ inside)",
                args.dir.display()
            );
        }
    }
    let params = FusionParams {
        reference_camera: args.reference_camera,
        ..wildtrack_params()
    };
    let report = evaluate_wildtrack(&args.dir, &params)
        .with_context(|| format!("evaluating the fusion on {}", args.dir.display()))?;
    if args.json {
        let json = serde_json::json!({
            "frames": report.frames,
            "persons": report.persons,
            "observations": report.observations,
            "fused_points": report.fused_points,
            "multi_view_points": report.multi_view_points,
            "median_error_m": report.median_error_m,
            "p90_error_m": report.p90_error_m,
            "association_share": report.association_share,
            "pure_share": report.pure_share,
            "median_weighted_m": report.median_weighted_m,
            "median_unweighted_m": report.median_unweighted_m,
            "median_dlt_m": report.median_dlt_m,
            "median_single_view_m": report.median_single_view_m,
        });
        println!("{json}");
    } else {
        print!("{report}");
    }
    Ok(())
}
