//! `crosswatch synth`: render a synthetic multi-camera scene with ground truth.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Args, Debug)]
pub struct SynthArgs {
    /// The scene: crossing (pedestrians on a zebra crossing, a bus hides one from a
    /// camera) or intersection (four legs, turning vehicles, cyclists, pedestrians).
    #[arg(long)]
    pub scene: String,
    /// Output folder (site.toml, cameras/, ID.avi, gt/ID/gt.txt, world.csv).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the ground texture and the colours.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Duration in seconds (default: the scene's, 14 s or 16 s).
    #[arg(long)]
    pub seconds: Option<f64>,
}

pub fn run(args: &SynthArgs) -> Result<()> {
    let scene = crosswatch_synth::scene(&args.scene, args.seed, args.seconds)?;
    let bar = ProgressBar::new(scene.frame_count() * scene.cameras.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} rendering [{bar:25}] {pos}/{len} frames {per_sec}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let files = crosswatch_synth::write_scene(&scene, &args.out, |done, _| bar.set_position(done))
        .with_context(|| format!("writing scene {:?} into {}", args.scene, args.out.display()))?;
    bar.finish_and_clear();
    println!(
        "scene {:?} (seed {}): {} cameras × {} frames at {} fps, {} world rows; site file {}",
        scene.name,
        scene.seed,
        files.cameras.len(),
        files.frames_per_camera,
        scene.fps,
        files.world_rows,
        files.site_file.display()
    );
    for c in &files.cameras {
        println!(
            "  {}: {} ({} ground-truth boxes)",
            c.id,
            c.video.display(),
            c.gt_boxes
        );
    }
    Ok(())
}
