//! `crosswatch synth`: render a synthetic multi-camera scene with ground truth.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Args, Debug)]
pub struct SynthArgs {
    /// The scene: crossing (pedestrians on a zebra crossing, a bus hides one from a
    /// camera), intersection (four legs, turning vehicles, cyclists, pedestrians) or plaza
    /// (fourteen pedestrians on a square, four cameras).
    #[arg(long)]
    pub scene: String,
    /// Output folder (site.toml, cameras/, ID.avi, gt/ID/gt.txt, world.csv).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the ground texture and the colours.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Duration in seconds (default: the scene's, 14 s, 16 s or 20 s).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Draw pedestrians as real people: walking sequences cut from this video by
    /// `--person-crops-gt` (for example PETS 2009's vtest.avi), so that YOLOX detects them.
    #[arg(long, requires = "person_crops_gt")]
    pub person_crops: Option<PathBuf>,
    /// The MOTChallenge ground truth (gt.txt) of `--person-crops`.
    #[arg(long, requires = "person_crops")]
    pub person_crops_gt: Option<PathBuf>,
    /// The frame rate the crops' video was recorded at (their walking pace); default: the
    /// `frameRate` of a MOTChallenge seqinfo.ini beside the ground truth.
    #[arg(long)]
    pub person_crops_fps: Option<f64>,
}

/// The `frameRate` of the seqinfo.ini beside a MOTChallenge ground truth, if any.
fn seqinfo_frame_rate(gt: &std::path::Path) -> Option<f64> {
    let ini = gt.parent()?.join("seqinfo.ini");
    let text = std::fs::read_to_string(ini).ok()?;
    text.lines()
        .find_map(|l| l.trim().strip_prefix("frameRate="))
        .and_then(|v| v.trim().parse().ok())
}

pub fn run(args: &SynthArgs) -> Result<()> {
    let scene = crosswatch_synth::scene(&args.scene, args.seed, args.seconds)?;
    let crops = match (&args.person_crops, &args.person_crops_gt) {
        (Some(video), Some(gt)) => {
            let fps = args
                .person_crops_fps
                .or_else(|| seqinfo_frame_rate(gt))
                .with_context(|| {
                    format!(
                        "--person-crops-fps: not given, and no seqinfo.ini with a frameRate beside {}",
                        gt.display()
                    )
                })?;
            let crops = crosswatch_synth::PersonCrops::cut(
                video,
                gt,
                fps,
                crosswatch_synth::CropOptions::default(),
            )?;
            println!(
                "{} walking sequences of real people cut from {}",
                crops.sequences.len(),
                video.display()
            );
            Some(crops)
        }
        _ => None,
    };
    let bar = ProgressBar::new(scene.frame_count() * scene.cameras.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} rendering [{bar:25}] {pos}/{len} frames {per_sec}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let files = crosswatch_synth::write_scene(&scene, &args.out, crops.as_ref(), |done, _| {
        bar.set_position(done)
    })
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
