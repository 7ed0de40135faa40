//! `crosswatch-bench streams VIDEO --streams 4`: several cameras at once on this machine's
//! cores, end to end (each stream decodes its own copy of the video, then runs the k = 4
//! pipeline with the YOLOX detector), total frames/s as a ratio to one stream's decoding
//! alone, measured in the same run, and peak RSS per configuration (the kernel's high-water
//! mark is reset before each).
//!
//! Configurations:
//! - **one thread set per stream**: every stream as `crosswatch ingest` runs one camera
//!   (`Pipeline::push`: its detection and MOG2 on their own worker threads);
//! - **streams shared by W workers**: W threads (W = the cores), each taking its streams in
//!   turn, frame by frame, through `Pipeline::process` (everything of a frame on that
//!   thread), each detector with one ONNX Runtime thread.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use crosswatch_ingest::detect::{Detector, YoloxDetector};
use crosswatch_ingest::pipeline::{Pipeline, PipelineParams};
use crosswatch_ingest::video::{Frame, VideoSource};

/// The k of the measured pipelines.
const DETECT_EVERY: u32 = 4;

/// Resets the process's peak RSS (`VmHWM`) to its current RSS (Linux ≥ 4.0).
fn reset_peak_rss() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// One measured configuration.
struct Measured {
    name: String,
    streams: usize,
    frames: usize,
    wall_s: f64,
    peak_rss_mib: Option<f64>,
}

impl Measured {
    fn fps(&self) -> f64 {
        self.frames as f64 / self.wall_s
    }
}

fn measure(name: String, streams: usize, f: impl FnOnce() -> Result<usize>) -> Result<Measured> {
    reset_peak_rss();
    let t = Instant::now();
    let frames = f()?;
    Ok(Measured {
        name,
        streams,
        frames,
        wall_s: t.elapsed().as_secs_f64(),
        peak_rss_mib: crate::record::peak_rss_mib(),
    })
}

/// Runs `f` on `n` scoped threads and sums what they return.
fn on_threads(n: usize, f: impl Fn(usize) -> Result<usize> + Sync) -> Result<usize> {
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..n)
            .map(|i| {
                let f = &f;
                std::thread::Builder::new()
                    .name(format!("bench:{i}"))
                    .spawn_scoped(scope, move || f(i))
            })
            .collect::<std::io::Result<_>>()?;
        let mut total = 0;
        for h in handles {
            total += h
                .join()
                .map_err(|_| anyhow::anyhow!("a benchmark thread panicked"))??;
        }
        Ok(total)
    })
}

/// Decodes `n` frames of `video` (looped when it is shorter) into `each`.
fn for_each_frame(
    video: &Path,
    n: usize,
    each: &mut dyn FnMut(Frame) -> Result<()>,
) -> Result<usize> {
    let mut done = 0usize;
    while done < n {
        let mut got = 0usize;
        for f in VideoSource::open(video)?.take(n - done) {
            each(f?)?;
            got += 1;
        }
        if got == 0 {
            bail!("{}: no frame decoded", video.display());
        }
        done += got;
    }
    Ok(done)
}

pub struct StreamsBench<'a> {
    pub video: &'a Path,
    pub model: Option<&'a Path>,
    pub ort_lib: Option<&'a Path>,
    pub streams: usize,
    pub workers: usize,
    pub frames: usize,
    pub json: bool,
    pub results: &'a Path,
}

pub fn run(b: &StreamsBench<'_>) -> Result<()> {
    let model = b
        .model
        .context("--model (or CROSSWATCH_MODEL) is needed for the streams benchmark")?;
    let ort_lib = b
        .ort_lib
        .context("--ort-lib (or CROSSWATCH_ORT_LIB) is needed for the streams benchmark")?;
    if b.streams == 0 || b.workers == 0 || b.frames == 0 {
        bail!("--streams, --workers and --frames must be at least 1");
    }
    let detector = || -> Result<Box<dyn Detector + Send>> {
        Ok(Box::new(YoloxDetector::with_threads(
            ort_lib, model, 0.3, 0.45, 1,
        )?))
    };
    let params = PipelineParams {
        detect_every: DETECT_EVERY,
        ..PipelineParams::default()
    };
    let n = b.frames;
    let open = || VideoSource::open(b.video);

    let mut rows = Vec::new();
    rows.push(measure("decode only, 1 stream".to_owned(), 1, || {
        for_each_frame(b.video, n, &mut |_| Ok(()))
    })?);
    let decode_fps = rows[0].fps();
    rows.push(measure(
        format!("1 stream, k = {DETECT_EVERY}, one thread set"),
        1,
        || {
            let mut pipeline = Pipeline::new(Some(detector()?), params.clone())?;
            let done = for_each_frame(b.video, n, &mut |f| {
                pipeline.push(f)?;
                Ok(())
            })?;
            pipeline.finish()?;
            Ok(done)
        },
    )?);
    rows.push(measure(
        format!(
            "{} streams, k = {DETECT_EVERY}, one thread set per stream",
            b.streams
        ),
        b.streams,
        || {
            on_threads(b.streams, |_| {
                let mut pipeline = Pipeline::new(Some(detector()?), params.clone())?;
                let done = for_each_frame(b.video, n, &mut |f| {
                    pipeline.push(f)?;
                    Ok(())
                })?;
                pipeline.finish()?;
                Ok(done)
            })
        },
    )?);
    let workers = b.workers.min(b.streams);
    rows.push(measure(
        format!(
            "{} streams, k = {DETECT_EVERY}, shared by {workers} workers",
            b.streams
        ),
        b.streams,
        || {
            on_threads(workers, |w| {
                // This worker's streams, taken in turn frame by frame.
                let mine: Vec<usize> = (0..b.streams).filter(|s| s % workers == w).collect();
                let mut lanes = Vec::new();
                for _ in &mine {
                    lanes.push((
                        open()?,
                        Pipeline::new(Some(detector()?), params.clone())?,
                        0usize,
                    ));
                }
                let mut done = 0usize;
                while lanes.iter().any(|l| l.2 < n) {
                    for (video, pipeline, count) in &mut lanes {
                        if *count >= n {
                            continue;
                        }
                        let frame = match video.next() {
                            Some(f) => f?,
                            None => {
                                *video = open()?;
                                continue;
                            }
                        };
                        pipeline.process(&frame)?;
                        *count += 1;
                        done += 1;
                    }
                }
                Ok(done)
            })
        },
    )?);

    let best = rows[2..]
        .iter()
        .map(|r| r.fps() / decode_fps)
        .fold(0.0, f64::max);
    let result = serde_json::json!({
        "software_version": crosswatch_schema::SOFTWARE_VERSION,
        "build_profile": crate::record::BUILD_PROFILE,
        "unix_time_s": crate::record::unix_time_s()?,
        "video": b.video.display().to_string(),
        "frames_per_stream": n,
        "streams": b.streams,
        "workers": workers,
        "cores": std::thread::available_parallelism().map(|c| c.get()).unwrap_or(0),
        "load_average": crate::record::load_average(),
        "decode_only_frames_per_s": decode_fps,
        "configurations": rows.iter().map(|r| serde_json::json!({
            "configuration": r.name,
            "streams": r.streams,
            "frames": r.frames,
            "wall_s": r.wall_s,
            "frames_per_s_total": r.fps(),
            "ratio_to_decode": r.fps() / decode_fps,
            "peak_rss_mib": r.peak_rss_mib,
            "peak_rss_mib_per_stream": r.peak_rss_mib.map(|m| m / r.streams as f64),
        })).collect::<Vec<_>>(),
        "best_multi_stream_ratio_to_decode": best,
        "target_ratio": 0.12,
        "target_peak_rss_mib_per_stream": 1024,
    });
    let record = crate::record::write(b.results, "bench-streams", &result)?;
    if b.json {
        println!("{}", serde_json::to_string_pretty(&result)?);
        return Ok(());
    }
    println!(
        "{}: {n} frames per stream, decoded by each stream (decode only: {decode_fps:.1} frames/s)",
        b.video.display()
    );
    println!(
        "{:<52} {:>10} {:>9} {:>14} {:>12}",
        "configuration", "frames/s", "× decode", "peak RSS MiB", "MiB/stream"
    );
    for r in &rows {
        println!(
            "{:<52} {:>10.1} {:>9.3} {:>14} {:>12}",
            r.name,
            r.fps(),
            r.fps() / decode_fps,
            r.peak_rss_mib.map_or("-".into(), |m| format!("{m:.0}")),
            r.peak_rss_mib
                .map_or("-".into(), |m| format!("{:.0}", m / r.streams as f64)),
        );
    }
    println!(
        "best with {} streams: {best:.3} × decode-only in total (target ≥ 0.12)",
        b.streams
    );
    println!("record: {}", record.display());
    Ok(())
}
