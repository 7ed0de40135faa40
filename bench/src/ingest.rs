//! `crosswatch-bench ingest VIDEO`: where ingest time goes, as ratios to decoding
//! alone, measured in one run on the same video; per-stage times of each pipeline
//! configuration; plus peak RSS.
//!
//! The pipeline rows run as `crosswatch ingest` does ([`Pipeline::push`]: detection on a
//! worker thread, overlapped with MOG2 and tracking) unless they say "sequential"
//! ([`Pipeline::process`], everything on one thread).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use crosswatch_ingest::detect::{DEFAULT_INTRA_THREADS, Detector, YoloxDetector};
use crosswatch_ingest::pipeline::{Pipeline, PipelineParams, StageTimes};
use crosswatch_ingest::video::{Frame, VideoSource};

fn frames(video: &Path, n: usize) -> Result<Vec<Frame>> {
    VideoSource::open(video)?
        .take(n)
        .collect::<Result<Vec<_>, _>>()
        .map_err(Into::into)
}

/// CPU time (user + system) of this process and of the calling thread so far, seconds,
/// from /proc (clock ticks of 10 ms). Unlike wall time, it does not grow when other
/// processes compete for the cores.
fn cpu_s() -> (f64, f64) {
    (
        stat_cpu_s("/proc/self/stat").unwrap_or(f64::NAN),
        stat_cpu_s("/proc/thread-self/stat").unwrap_or(f64::NAN),
    )
}

/// User + system CPU seconds of a `/proc/…/stat` file.
fn stat_cpu_s(path: &str) -> Option<f64> {
    let stat = std::fs::read_to_string(path).ok()?;
    // Fields after the parenthesised command name: state is field 3, utime 14, stime 15.
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// The threads of this process: id, name and CPU seconds so far.
fn threads_cpu_s() -> Vec<(String, String, f64)> {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return Vec::new();
    };
    tasks
        .flatten()
        .filter_map(|task| {
            let dir = task.path();
            let name = std::fs::read_to_string(dir.join("comm")).ok()?;
            let cpu = stat_cpu_s(&dir.join("stat").to_string_lossy())?;
            Some((
                task.file_name().to_string_lossy().into_owned(),
                name.trim().to_owned(),
                cpu,
            ))
        })
        .collect()
}

/// CPU milliseconds per frame over `f`: of the process, of the calling thread, and of each
/// thread `f` started and that is still alive at its end (the pipeline's workers), by name.
fn cpu_ms_per_frame(frames: usize, f: impl FnOnce() -> Result<()>) -> Result<CpuMs> {
    let before: std::collections::HashSet<String> =
        threads_cpu_s().into_iter().map(|(id, _, _)| id).collect();
    let (process0, thread0) = cpu_s();
    f()?;
    let (process1, thread1) = cpu_s();
    let per = |d: f64| 1e3 * d / frames.max(1) as f64;
    let mut workers: Vec<(String, f64)> = Vec::new();
    for (id, name, cpu) in threads_cpu_s() {
        if before.contains(&id) {
            continue;
        }
        match workers.iter_mut().find(|(n, _)| *n == name) {
            Some((_, total)) => *total += per(cpu),
            None => workers.push((name, per(cpu))),
        }
    }
    workers.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(CpuMs {
        process: per(process1 - process0),
        thread: per(thread1 - thread0),
        workers,
    })
}

/// CPU milliseconds per frame of one measured configuration.
#[derive(Debug, Clone, Default)]
struct CpuMs {
    process: f64,
    /// The calling (pipeline) thread.
    thread: f64,
    /// Threads started by the configuration, by name (`mog2`, `detect`, …).
    workers: Vec<(String, f64)>,
}

fn copy(frame: &Frame) -> Frame {
    Frame {
        index: frame.index,
        t_s: frame.t_s,
        image: frame.image.clone(),
    }
}

/// One measured configuration.
struct Row {
    name: String,
    fps: f64,
    stages: Option<StageTimes>,
    cpu_ms: Option<CpuMs>,
}

impl Row {
    /// Frames/s this configuration would reach on `cores` otherwise idle cores, from its CPU
    /// time: bounded by the busiest thread (the calling one or a worker) and by the total
    /// over the cores.
    fn idle_fps(&self, cores: f64) -> Option<f64> {
        let cpu = self.cpu_ms.as_ref()?;
        let busiest = cpu.workers.iter().map(|w| w.1).fold(cpu.thread, f64::max);
        let per_frame_ms = busiest.max(cpu.process / cores);
        (per_frame_ms > 0.0).then(|| 1e3 / per_frame_ms)
    }
}

fn pipeline_row(
    name: String,
    frames: &[Frame],
    detector: Option<Box<dyn Detector + Send>>,
    k: u32,
    overlapped: bool,
) -> Result<Row> {
    let params = PipelineParams {
        detect_every: k,
        ..PipelineParams::default()
    };
    let mut pipeline = Pipeline::new(detector, params)?;
    // The copies are made before the clock starts: ingest receives owned frames.
    let owned = if overlapped {
        frames.iter().map(copy).collect::<Vec<_>>()
    } else {
        Vec::new()
    };
    let t = Instant::now();
    let cpu_ms = cpu_ms_per_frame(frames.len(), || {
        if overlapped {
            for f in owned {
                pipeline.push(f)?;
            }
            pipeline.finish()?;
        } else {
            for f in frames {
                pipeline.process(f)?;
            }
        }
        Ok(())
    })?;
    Ok(Row {
        name,
        fps: frames.len() as f64 / t.elapsed().as_secs_f64(),
        stages: Some(pipeline.stage_times()),
        cpu_ms: Some(cpu_ms),
    })
}

/// Milliseconds per frame of each stage (detector steps per detected frame).
fn stage_ms(s: &StageTimes) -> serde_json::Value {
    let per_frame = |d: std::time::Duration| 1e3 * d.as_secs_f64() / s.frames.max(1) as f64;
    let split = s.detect_split.unwrap_or_default();
    let per_detection = |d: std::time::Duration| 1e3 * d.as_secs_f64() / split.frames.max(1) as f64;
    serde_json::json!({
        "mog2_ms_per_frame": per_frame(s.mog2),
        "regions_ms_per_frame": per_frame(s.regions),
        "track_ms_per_frame": per_frame(s.track),
        "detect_ms_per_frame": per_frame(s.detect),
        "detect_wait_ms_per_frame": per_frame(s.detect_wait),
        "mog2_wait_ms_per_frame": per_frame(s.mog2_wait),
        "detect_pre_ms_per_detection": per_detection(split.pre),
        "detect_network_ms_per_detection": per_detection(split.network),
        "detect_post_ms_per_detection": per_detection(split.post),
        "detections": split.frames,
    })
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
    let detector_with = |threads: usize| -> Result<Box<dyn Detector + Send>> {
        Ok(Box::new(YoloxDetector::with_threads(
            ort_lib, model, 0.3, 0.45, threads,
        )?))
    };
    let detector = || detector_with(DEFAULT_INTRA_THREADS);

    // Decode only, straight from the container.
    let t = Instant::now();
    let mut decoded = 0usize;
    let decode_cpu_ms = cpu_ms_per_frame(n, || {
        for f in VideoSource::open(video)?.take(n) {
            f?;
            decoded += 1;
        }
        Ok(())
    })?;
    let decode_fps = decoded as f64 / t.elapsed().as_secs_f64();

    // The rest on frames decoded beforehand, so that each figure is its own stage.
    let frames = frames(video, n)?;
    let mut rows = vec![Row {
        name: "decode only".to_owned(),
        fps: decode_fps,
        stages: None,
        cpu_ms: Some(decode_cpu_ms),
    }];
    for (threads, label) in [
        (
            DEFAULT_INTRA_THREADS,
            format!("{DEFAULT_INTRA_THREADS} ORT thread"),
        ),
        (0, "ORT default threads".to_owned()),
    ] {
        let mut d = detector_with(threads)?;
        let t = Instant::now();
        for f in &frames {
            d.detect(&f.image)?;
        }
        rows.push(Row {
            name: format!("detect every frame, {label}"),
            fps: frames.len() as f64 / t.elapsed().as_secs_f64(),
            stages: None,
            cpu_ms: None,
        });
    }
    for k in [1u32, 4, 8] {
        rows.push(pipeline_row(
            format!("pipeline k = {k}"),
            &frames,
            Some(detector()?),
            k,
            true,
        )?);
    }
    rows.push(pipeline_row(
        "pipeline k = 4, sequential".to_owned(),
        &frames,
        Some(detector()?),
        4,
        false,
    )?);
    rows.push(pipeline_row(
        "pipeline k = 4, sequential, ORT default threads".to_owned(),
        &frames,
        Some(detector_with(0)?),
        4,
        false,
    )?);
    rows.push(pipeline_row(
        "pipeline k = 4, motion only".to_owned(),
        &frames,
        None,
        4,
        true,
    )?);
    // Two camera streams in parallel (one per core), aggregate frames/s.
    let t = Instant::now();
    std::thread::scope(|scope| -> Result<()> {
        let handles: Vec<_> = (0..2)
            .map(|_| {
                let det = detector();
                let frames = &frames;
                scope.spawn(move || -> Result<Row> {
                    pipeline_row(String::new(), frames, Some(det?), 4, true)
                })
            })
            .collect();
        for h in handles {
            h.join()
                .map_err(|_| anyhow::anyhow!("a benchmark stream panicked"))??;
        }
        Ok(())
    })?;
    rows.push(Row {
        name: "2 parallel streams, k = 4 (total)".to_owned(),
        fps: 2.0 * frames.len() as f64 / t.elapsed().as_secs_f64(),
        stages: None,
        cpu_ms: None,
    });
    let rss = crate::record::peak_rss_mib();
    let k4_row = rows.iter().find(|r| r.name == "pipeline k = 4");
    let k4 = k4_row.map_or(0.0, |r| r.fps);
    // The same ratio from CPU times, for a machine whose 2 cores are not shared: decoding
    // is one thread; the pipeline is bounded by its busiest thread and by its total.
    let cores = 2.0;
    let decode_idle_fps = rows[0].idle_fps(1.0);
    let k4_idle_ratio = match (k4_row.and_then(|r| r.idle_fps(cores)), decode_idle_fps) {
        (Some(p), Some(d)) if d > 0.0 => Some(p / d),
        _ => None,
    };

    let result = serde_json::json!({
        "software_version": crosswatch_schema::SOFTWARE_VERSION,
        "build_profile": crate::record::BUILD_PROFILE,
        "unix_time_s": crate::record::unix_time_s()?,
        "video": video.display().to_string(),
        "frames": frames.len(),
        "stages": rows.iter().map(|r| serde_json::json!({
            "stage": r.name, "frames_per_s": r.fps, "ratio_to_decode": r.fps / decode_fps,
            "times": r.stages.as_ref().map(stage_ms),
            "cpu_ms_per_frame": r.cpu_ms.as_ref().map(|c| c.process),
            "calling_thread_cpu_ms_per_frame": r.cpu_ms.as_ref().map(|c| c.thread),
            "worker_threads_cpu_ms_per_frame": r.cpu_ms.as_ref().map(|c| {
                c.workers.iter().map(|(n, ms)| (n.clone(), serde_json::json!(ms)))
                    .collect::<serde_json::Map<_, _>>()
            }),
        })).collect::<Vec<_>>(),
        "k4_ratio_to_decode_from_cpu_time_on_2_idle_cores": k4_idle_ratio,
        "k4_ratio_to_decode": k4 / decode_fps,
        "k4_target_ratio": 0.12,
        "peak_rss_mib": rss,
    });
    let record = crate::record::write(results, "bench-ingest", &result)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&result)?);
        return Ok(());
    }
    println!("{}: {} frames", video.display(), frames.len());
    println!(
        "{:<48} {:>9} {:>9}   ms/frame: {:>5} {:>5} {:>5} {:>6} {:>5}   ms/detection: {:>5} {:>6} {:>5}",
        "stage",
        "frames/s",
        "× decode",
        "mog2",
        "regns",
        "track",
        "detect",
        "wait",
        "pre",
        "ORT",
        "post"
    );
    for r in &rows {
        print!("{:<48} {:>9.1} {:>9.3}", r.name, r.fps, r.fps / decode_fps);
        if let Some(s) = &r.stages {
            let m = stage_ms(s);
            let f = |k: &str| m[k].as_f64().unwrap_or(0.0);
            print!(
                "             {:>5.2} {:>5.2} {:>5.2} {:>6.2} {:>5.2}                 {:>5.2} {:>6.2} {:>5.2}",
                f("mog2_ms_per_frame"),
                f("regions_ms_per_frame"),
                f("track_ms_per_frame"),
                f("detect_ms_per_frame"),
                f("detect_wait_ms_per_frame"),
                f("detect_pre_ms_per_detection"),
                f("detect_network_ms_per_detection"),
                f("detect_post_ms_per_detection"),
            );
        }
        println!();
    }
    println!("CPU ms per frame (process / calling thread; worker threads):");
    for r in &rows {
        let Some(cpu) = &r.cpu_ms else { continue };
        let workers: Vec<String> = cpu
            .workers
            .iter()
            .map(|(n, ms)| format!("{n} {ms:.2}"))
            .collect();
        println!(
            "  {:<46} {:>6.2} / {:>6.2}   {}",
            r.name,
            cpu.process,
            cpu.thread,
            workers.join(", ")
        );
    }
    println!(
        "full pipeline k = 4: {:.3} × decode-only (target ≥ 0.12); from CPU time on 2 idle cores: {}",
        k4 / decode_fps,
        k4_idle_ratio.map_or("n/a".to_owned(), |r| format!("{r:.3} ×"))
    );
    if let Some(rss) = rss {
        println!("peak RSS {rss:.0} MiB");
    }
    println!("record: {}", record.display());
    Ok(())
}
