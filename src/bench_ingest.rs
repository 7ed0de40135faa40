//! `crosswatch bench --ingest VIDEO`: where ingest time goes, as ratios to decoding
//! alone, measured in one run on the same video; plus peak RSS.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use crosswatch_ingest::detect::{Detector, YoloxDetector};
use crosswatch_ingest::pipeline::{Pipeline, PipelineParams};
use crosswatch_ingest::video::{Frame, VideoSource};

fn frames(video: &Path, n: usize) -> Result<Vec<Frame>> {
    VideoSource::open(video)?
        .take(n)
        .collect::<Result<Vec<_>, _>>()
        .map_err(Into::into)
}

/// Peak resident set size of this process, from /proc (kB → MiB).
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn pipeline_fps(
    frames: &[Frame],
    detector: Option<Box<dyn Detector + Send>>,
    k: u32,
) -> Result<f64> {
    let params = PipelineParams {
        detect_every: k,
        ..PipelineParams::default()
    };
    let mut pipeline = Pipeline::new(detector, params)?;
    let t = Instant::now();
    for f in frames {
        pipeline.process(f)?;
    }
    Ok(frames.len() as f64 / t.elapsed().as_secs_f64())
}

pub fn run(
    video: &Path,
    model: Option<&Path>,
    ort_lib: Option<&Path>,
    n: usize,
    json: bool,
    results: &Path,
) -> Result<()> {
    let model =
        model.context("--model (or CROSSWATCH_MODEL) is needed for the ingest benchmark")?;
    let ort_lib =
        ort_lib.context("--ort-lib (or CROSSWATCH_ORT_LIB) is needed for the ingest benchmark")?;
    let detector = || -> Result<Box<dyn Detector + Send>> {
        Ok(Box::new(YoloxDetector::new(ort_lib, model, 0.3, 0.45)?))
    };

    // Decode only, straight from the container.
    let t = Instant::now();
    let mut decoded = 0usize;
    for f in VideoSource::open(video)?.take(n) {
        f?;
        decoded += 1;
    }
    let decode_fps = decoded as f64 / t.elapsed().as_secs_f64();

    // The rest on frames decoded beforehand, so that each figure is its own stage.
    let frames = frames(video, n)?;
    let mut d = detector()?;
    let t = Instant::now();
    for f in &frames {
        d.detect(&f.image)?;
    }
    let detect_fps = frames.len() as f64 / t.elapsed().as_secs_f64();
    let mut rows = vec![
        ("decode only".to_owned(), decode_fps),
        ("detect every frame".to_owned(), detect_fps),
    ];
    for k in [1u32, 4, 8] {
        rows.push((
            format!("pipeline k = {k}"),
            pipeline_fps(&frames, Some(detector()?), k)?,
        ));
    }
    rows.push((
        "pipeline k = 4, motion only".to_owned(),
        pipeline_fps(&frames, None, 4)?,
    ));
    // Two camera streams in parallel (one per core), aggregate frames/s.
    let t = Instant::now();
    std::thread::scope(|scope| -> Result<()> {
        let handles: Vec<_> = (0..2)
            .map(|_| {
                let det = detector();
                let frames = &frames;
                scope.spawn(move || -> Result<f64> { pipeline_fps(frames, Some(det?), 4) })
            })
            .collect();
        for h in handles {
            h.join()
                .map_err(|_| anyhow::anyhow!("a benchmark stream panicked"))??;
        }
        Ok(())
    })?;
    rows.push((
        "2 parallel streams, k = 4 (total)".to_owned(),
        2.0 * frames.len() as f64 / t.elapsed().as_secs_f64(),
    ));
    let rss = peak_rss_mib();

    let result = serde_json::json!({
        "software_version": crosswatch_schema::SOFTWARE_VERSION,
        "unix_time_s": std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH)?.as_secs(),
        "video": video.display().to_string(),
        "frames": frames.len(),
        "stages": rows.iter().map(|(name, fps)| serde_json::json!({
            "stage": name, "frames_per_s": fps, "ratio_to_decode": fps / decode_fps
        })).collect::<Vec<_>>(),
        "peak_rss_mib": rss,
    });
    std::fs::create_dir_all(results).with_context(|| format!("creating {}", results.display()))?;
    let record = results.join(format!("bench-ingest-{}.json", result["unix_time_s"]));
    std::fs::write(&record, serde_json::to_string_pretty(&result)?)
        .with_context(|| format!("writing {}", record.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&result)?);
        return Ok(());
    }
    println!("{}: {} frames", video.display(), frames.len());
    println!("{:<36} {:>10} {:>10}", "stage", "frames/s", "× decode");
    for (name, fps) in &rows {
        println!("{name:<36} {fps:>10.1} {:>10.3}", fps / decode_fps);
    }
    if let Some(rss) = rss {
        println!("peak RSS {rss:.0} MiB");
    }
    println!("record: {}", record.display());
    Ok(())
}
