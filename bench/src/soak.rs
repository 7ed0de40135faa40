//! `crosswatch-bench soak --minutes 30`: `crosswatch watch` of a live site for a long time,
//! sampled from outside.
//!
//! A local RTSP server (`scripts/rtsp_server.py`, GStreamer) serves the video, looped to
//! outlast the soak, to every camera of a generated site (PETS 2009 Tsai calibrations,
//! View_001…, all watching the same stream: the load is real, the geometry is not the
//! point). `crosswatch watch` runs from the release build beside this binary, with short
//! runs (`--run-length-s`, default 300 s) so that the soak crosses many run boundaries,
//! seals and fused runs. Every `--sample-s` seconds the watch's RSS and open file
//! descriptors (/proc) and its health files are read. The record gives the least-squares
//! slopes of RSS (MiB/hour) and of open files (per hour) after a warm-up (the first two
//! run ends, at least a fifth of the soak, at most half), the slope of RSS over the whole
//! soak, the frames received, processed and dropped, and what the log holds at the end
//! (`crosswatch check` must pass).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

pub struct SoakBench<'a> {
    pub video: &'a Path,
    /// The folder of the PETS 2009 Tsai calibrations (`View_001.xml`, …).
    pub calibrations: &'a Path,
    pub model: Option<&'a Path>,
    pub ort_lib: Option<&'a Path>,
    pub cameras: usize,
    pub minutes: f64,
    pub sample_s: f64,
    pub run_length_s: u32,
    pub crosswatch: Option<&'a Path>,
    pub json: bool,
    pub results: &'a Path,
}

/// A child process killed (SIGKILL) and reaped when dropped.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// One sample of the watch process.
#[derive(Debug, Clone, Copy)]
struct Sample {
    t_s: f64,
    rss_mib: f64,
    open_files: f64,
    threads: f64,
    received: u64,
    processed: u64,
    dropped: u64,
}

fn status_field(pid: u32, field: &str) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn open_files(pid: u32) -> Option<f64> {
    Some(std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as f64)
}

/// Least-squares slope of `y` over `x`.
fn slope(points: &[(f64, f64)]) -> Option<f64> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

/// The video looped (stream copy) to last at least `seconds`.
fn looped_video(video: &Path, dir: &Path, seconds: f64) -> Result<PathBuf> {
    let probe = Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-show_entries",
            "format=duration",
            "-of",
            "csv=p=0",
        ])
        .arg(video)
        .output()
        .context("running ffprobe (scripts/setup.sh installs ffmpeg)")?;
    let duration_s: f64 = String::from_utf8_lossy(&probe.stdout)
        .trim()
        .parse()
        .with_context(|| format!("{}: no duration from ffprobe", video.display()))?;
    let loops = (seconds / duration_s).ceil() as u64;
    let out = dir.join("looped.avi");
    let status = Command::new("ffmpeg")
        .args([
            "-v",
            "error",
            "-y",
            "-stream_loop",
            &loops.to_string(),
            "-i",
        ])
        .arg(video)
        .args(["-c", "copy"])
        .arg(&out)
        .status()
        .context("running ffmpeg")?;
    if !status.success() {
        bail!("ffmpeg could not loop {}", video.display());
    }
    Ok(out)
}

fn rtsp_server(video: &Path, port: u16) -> Result<Killed> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/rtsp_server.py");
    let mut child = Command::new("/usr/bin/python3")
        .arg(&script)
        .arg(video)
        .arg(port.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting {}", script.display()))?;
    let stdout = child.stdout.take().context("the server's stdout")?;
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line)?;
    if line.trim() != "ready" {
        bail!("the RTSP server did not start (scripts/setup.sh installs GStreamer's RTSP server)");
    }
    Ok(Killed(child))
}

fn health_counts(dir: &Path) -> (u64, u64, u64) {
    let mut counts = (0, 0, 0);
    let Ok(entries) = std::fs::read_dir(dir) else {
        return counts;
    };
    for e in entries.flatten() {
        if e.path().extension().is_none_or(|x| x != "json") {
            continue;
        }
        let Ok(text) = std::fs::read_to_string(e.path()) else {
            continue;
        };
        let Ok(h) = serde_json::from_str::<serde_json::Value>(&text) else {
            continue;
        };
        let n = |k: &str| h[k].as_u64().unwrap_or(0);
        counts.0 += n("frames_received");
        counts.1 += n("frames_processed");
        counts.2 += n("frames_dropped");
    }
    counts
}

pub fn run(b: &SoakBench<'_>) -> Result<()> {
    let model = b
        .model
        .context("--model (or CROSSWATCH_MODEL) is needed for the soak")?;
    let ort_lib = b
        .ort_lib
        .context("--ort-lib (or CROSSWATCH_ORT_LIB) is needed for the soak")?;
    if !(b.minutes > 0.0 && b.sample_s > 0.0 && b.cameras > 0) {
        bail!("--minutes, --sample-s and --cameras must be positive");
    }
    let crosswatch = match b.crosswatch {
        Some(p) => p.to_path_buf(),
        None => std::env::current_exe()?.with_file_name("crosswatch"),
    };
    let dir = std::env::temp_dir().join(format!("crosswatch-soak-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let video = looped_video(b.video, &dir, b.minutes * 60.0 + 120.0)?;
    let port = {
        let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
        listener.local_addr()?.port()
    };
    let url = format!("rtsp://127.0.0.1:{port}/cam");
    let _server = rtsp_server(&video, port)?;

    // The site: cameras View_001… of the calibrations folder, all on the one stream.
    let mut site = String::from("site = \"pets2009\"\nreference_camera = \"view001\"\n");
    for i in 1..=b.cameras {
        let xml = b.calibrations.join(format!("View_{i:03}.xml"));
        if !xml.is_file() {
            bail!("{}: no such calibration", xml.display());
        }
        std::fs::write(
            dir.join(format!("view{i:03}.toml")),
            format!(
                "id = \"view{i:03}\"\nsite = \"pets2009\"\nwidth_px = 768\nheight_px = 576\ntsai = {:?}\n",
                xml.display().to_string()
            ),
        )?;
        site.push_str(&format!(
            "[[cameras]]\nid = \"view{i:03}\"\nstream = {url:?}\ncalibration = \"view{i:03}.toml\"\n"
        ));
    }
    let site_file = dir.join("site.toml");
    std::fs::write(&site_file, site)?;
    let store = dir.join("store");
    let health = dir.join("health");
    let log = std::fs::File::create(dir.join("watch.log"))?;
    let started = Instant::now();
    let mut watch = Killed(
        Command::new(&crosswatch)
            .arg("--store")
            .arg(&store)
            .arg("watch")
            .arg(&site_file)
            .arg("--model")
            .arg(model)
            .arg("--ort-lib")
            .arg(ort_lib)
            .arg("--health-dir")
            .arg(&health)
            .args(["--run-length-s", &b.run_length_s.to_string()])
            .env_remove("CROSSWATCH_STORE")
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {}", crosswatch.display()))?,
    );
    let pid = watch.0.id();
    let total = Duration::from_secs_f64(b.minutes * 60.0);
    let bar = indicatif::ProgressBar::new(total.as_secs());
    bar.set_style(
        indicatif::ProgressStyle::with_template("soak [{bar:30}] {pos}/{len} s {msg}")
            .expect("a valid template"),
    );
    let mut samples = Vec::new();
    while started.elapsed() < total {
        std::thread::sleep(Duration::from_secs_f64(b.sample_s));
        if let Some(status) = watch.0.try_wait()? {
            bail!(
                "crosswatch watch ended early ({status}); see {}",
                dir.join("watch.log").display()
            );
        }
        let (received, processed, dropped) = health_counts(&health);
        let sample = Sample {
            t_s: started.elapsed().as_secs_f64(),
            rss_mib: status_field(pid, "VmRSS:").unwrap_or(f64::NAN) / 1024.0,
            open_files: open_files(pid).unwrap_or(f64::NAN),
            threads: status_field(pid, "Threads:").unwrap_or(f64::NAN),
            received,
            processed,
            dropped,
        };
        bar.set_position(sample.t_s as u64);
        bar.set_message(format!(
            "RSS {:.0} MiB, {} files, {} received, {} dropped",
            sample.rss_mib, sample.open_files, received, dropped
        ));
        samples.push(sample);
    }
    bar.finish_and_clear();
    let peak_rss_mib = status_field(pid, "VmHWM:").map(|kb| kb / 1024.0);
    drop(watch);

    // After a warm-up: the first two run ends (the first complete run's seal and fused
    // run allocate what every later one reuses), at least a fifth of the soak, at most
    // half of it.
    let soak_s = b.minutes * 60.0;
    let warm_up_s = (2.0 * f64::from(b.run_length_s))
        .max(0.2 * soak_s)
        .min(0.5 * soak_s);
    let steady: Vec<&Sample> = samples.iter().filter(|s| s.t_s >= warm_up_s).collect();
    let per_hour = |samples: &[&Sample], f: fn(&Sample) -> f64| {
        slope(
            &samples
                .iter()
                .map(|s| (s.t_s / 3600.0, f(s)))
                .collect::<Vec<_>>(),
        )
    };
    let all: Vec<&Sample> = samples.iter().collect();
    let rss_slope = per_hour(&steady, |s| s.rss_mib);
    let rss_slope_whole = per_hour(&all, |s| s.rss_mib);
    let files_slope = per_hour(&steady, |s| s.open_files);
    let threads_slope = per_hour(&steady, |s| s.threads);
    let last = samples.last().copied();
    let check = Command::new(&crosswatch)
        .arg("--store")
        .arg(&store)
        .arg("check")
        .output()?;
    let runs = Command::new(&crosswatch)
        .arg("--store")
        .arg(&store)
        .args(["runs", "--format", "json"])
        .output()?;
    let (completed_camera_runs, fused_runs) = count_runs(&String::from_utf8_lossy(&runs.stdout));
    let result = serde_json::json!({
        "software_version": crosswatch_schema::SOFTWARE_VERSION,
        "build_profile": crate::record::BUILD_PROFILE,
        "unix_time_s": crate::record::unix_time_s()?,
        "video": b.video.display().to_string(),
        "cameras": b.cameras,
        "minutes": b.minutes,
        "run_length_s": b.run_length_s,
        "samples": samples.len(),
        "warm_up_s": warm_up_s,
        "rss_mib_first_last": [steady.first().map(|s| s.rss_mib), last.map(|s| s.rss_mib)],
        "rss_slope_mib_per_hour": rss_slope,
        "rss_slope_whole_soak_mib_per_hour": rss_slope_whole,
        "open_files_first_last": [steady.first().map(|s| s.open_files), last.map(|s| s.open_files)],
        "open_files_slope_per_hour": files_slope,
        "threads_slope_per_hour": threads_slope,
        "peak_rss_mib": peak_rss_mib,
        "peak_rss_mib_per_camera": peak_rss_mib.map(|m| m / b.cameras as f64),
        "frames_received": last.map(|s| s.received),
        "frames_processed": last.map(|s| s.processed),
        "frames_dropped": last.map(|s| s.dropped),
        "completed_camera_runs": completed_camera_runs,
        "fused_runs": fused_runs,
        "store_check_passed": check.status.success(),
        "load_average": crate::record::load_average(),
        "series": samples.iter().map(|s| serde_json::json!([
            s.t_s, s.rss_mib, s.open_files, s.threads, s.received, s.processed, s.dropped
        ])).collect::<Vec<_>>(),
        "series_columns": ["t_s", "rss_mib", "open_files", "threads", "received", "processed", "dropped"],
    });
    let record = crate::record::write(b.results, "bench-soak", &result)?;
    if b.json {
        println!("{}", serde_json::to_string_pretty(&result)?);
    } else {
        let fmt = |v: Option<f64>| v.map_or("n/a".to_owned(), |v| format!("{v:+.2}"));
        println!(
            "soak: {} cameras, {:.0} min, runs of {} s, {} samples after a {:.0} s warm-up",
            b.cameras,
            b.minutes,
            b.run_length_s,
            steady.len(),
            warm_up_s
        );
        println!(
            "RSS slope {} MiB/hour after the warm-up, {} over the whole soak (last {:.0} MiB, peak {:.0} MiB = {:.0} MiB per camera)",
            fmt(rss_slope),
            fmt(rss_slope_whole),
            last.map_or(f64::NAN, |s| s.rss_mib),
            peak_rss_mib.unwrap_or(f64::NAN),
            peak_rss_mib.unwrap_or(f64::NAN) / b.cameras as f64
        );
        println!(
            "open files slope {} per hour (last {}), threads slope {} per hour",
            fmt(files_slope),
            last.map_or(f64::NAN, |s| s.open_files),
            fmt(threads_slope)
        );
        if let Some(s) = last {
            println!(
                "frames: {} received, {} processed, {} dropped",
                s.received, s.processed, s.dropped
            );
        }
        println!(
            "log: {completed_camera_runs} completed camera runs, {fused_runs} fused runs; crosswatch check {}",
            if check.status.success() {
                "passed"
            } else {
                "FAILED"
            }
        );
        println!("record: {}", record.display());
    }
    if check.status.success() {
        let _ = std::fs::remove_dir_all(&dir);
    } else {
        eprintln!("the soak's files are kept in {}", dir.display());
    }
    Ok(())
}

/// Completed camera runs and fused runs, from `crosswatch runs --format json` (one JSON
/// object per line).
fn count_runs(ndjson: &str) -> (usize, usize) {
    let mut counts = (0, 0);
    for run in ndjson
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
    {
        if run["status"] != "completed" {
            continue;
        }
        if run["camera"].is_string() {
            counts.0 += 1;
        } else {
            counts.1 += 1;
        }
    }
    counts
}
