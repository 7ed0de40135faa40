//! Live cameras end to end: vtest.avi streamed over RTSP by a local GStreamer RTSP server
//! (`rtsp_server.py`, started by each test on 127.0.0.1) and over HTTP MPEG-TS by
//! `ffmpeg -listen 1`; runs per period (shortened from an hour by the hidden
//! `--run-length-s`), a server killed and restarted mid-period, a SIGKILLed ingest
//! restarted, bad sources refused before anything is logged.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crate::*;

fn camera_file() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/pets2009/view001.toml")
}

fn now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    listener.local_addr().unwrap().port()
}

/// A child process killed (SIGKILL) and reaped when dropped.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// vtest.avi three times over, stream-copied (so a server never reaches its end in a test).
fn looped_video(dir: &Path) -> PathBuf {
    let out = dir.join("vtest-x3.avi");
    let status = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-stream_loop", "2", "-i"])
        .arg(shared_data("video/vtest.avi"))
        .args(["-c", "copy"])
        .arg(&out)
        .status()
        .expect("ffmpeg runs (scripts/setup.sh installs it)");
    assert!(status.success());
    out
}

/// The RTSP server on `port`, serving `video` at /cam; returns once it listens.
fn rtsp_server(video: &Path, port: u16) -> Killed {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/rtsp_server.py");
    let mut child = Command::new("/usr/bin/python3")
        .arg(script)
        .arg(video)
        .arg(port.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("Debian's python3 runs (scripts/setup.sh installs python3-gi and GStreamer's RTSP server)");
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let line = rx
        .recv_timeout(Duration::from_secs(30))
        .expect("the RTSP server starts within 30 s");
    assert_eq!(line.trim(), "ready", "the RTSP server did not start");
    Killed(child)
}

/// `crosswatch ingest` of a live `url`, with short runs, as a child process.
fn live_ingest(store: &Path, url: &str, run_length_s: u32, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_crosswatch"))
        .arg("--store")
        .arg(store)
        .args(["ingest", url, "--camera"])
        .arg(camera_file())
        .args([
            "--motion-only",
            "--batch-frames",
            "20",
            "--stream-timeout-s",
            "3",
        ])
        .args(["--run-length-s", &run_length_s.to_string()])
        .args(extra)
        .env_remove("CROSSWATCH_STORE")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the crosswatch binary runs")
}

fn wait_ok(child: Child, timeout: Duration) -> String {
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    // Reading the pipes on another thread: a child never blocks on a full pipe.
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(timeout) {
        Ok(out) => ok(&out.unwrap()),
        Err(_) => {
            let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
            panic!("the live ingest did not end within {timeout:?}");
        }
    }
}

/// Whether something listens on 127.0.0.1:`port` (from /proc/net/tcp, without connecting:
/// `ffmpeg -listen 1` serves its first client only).
fn listening(port: u16) -> bool {
    let table = std::fs::read_to_string("/proc/net/tcp").unwrap_or_default();
    let local = format!("0100007F:{port:04X}");
    table.lines().skip(1).any(|line| {
        let fields: Vec<&str> = line.split_whitespace().collect();
        fields.get(1) == Some(&local.as_str()) && fields.get(3) == Some(&"0A")
    })
}

fn log(store: &Path) -> rusqlite::Connection {
    rusqlite::Connection::open_with_flags(
        store.join("log.sqlite"),
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY,
    )
    .unwrap()
}

/// Polls the log until `sql` (one integer) reaches `at_least`.
fn wait_for(store: &Path, sql: &str, at_least: i64, timeout: Duration) {
    let started = Instant::now();
    loop {
        if store.join("log.sqlite").exists()
            && let Ok(n) = log(store).query_row(sql, [], |r| r.get::<_, i64>(0))
            && n >= at_least
        {
            return;
        }
        assert!(
            started.elapsed() < timeout,
            "{sql} did not reach {at_least} within {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Sleeps until `into_s` seconds into the next period of `length_s` that leaves at least
/// that much of it, and returns its start.
fn sleep_into_period(length_s: f64, into_s: f64) -> f64 {
    let now = now_s();
    let mut start = (now / length_s).floor() * length_s;
    if now > start + into_s {
        start += length_s;
    }
    std::thread::sleep(Duration::from_secs_f64(start + into_s - now));
    start
}

/// A camera's completed live runs: (run id, period start, period length).
fn completed_runs(store: &Path, camera: &str) -> Vec<(i64, f64, f64)> {
    let log = log(store);
    let mut stmt = log
        .prepare(
            "SELECT r.run_id, r.params_json FROM runs r WHERE r.camera = ?1 AND EXISTS \
             (SELECT 1 FROM run_outcomes o WHERE o.run_id = r.run_id AND o.outcome = 'completed') \
             ORDER BY r.run_id",
        )
        .unwrap();
    stmt.query_map([camera], |r| {
        Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?))
    })
    .unwrap()
    .map(|row| {
        let (id, params) = row.unwrap();
        let params: serde_json::Value = serde_json::from_str(&params).unwrap();
        (
            id,
            params["period_start_unix_s"].as_f64().unwrap(),
            params["run_length_s"].as_f64().unwrap(),
        )
    })
    .collect()
}

/// The checks every live camera's runs pass: each run's frames in its period, strictly
/// increasing in index and time (none logged twice); every completed run sealed; no
/// object of the camera with points on both sides of its gaps, and none of its frames
/// inside one. Returns the camera's gaps (from, to, reason, run).
fn check_live_store(store: &Path, camera: &str) -> Vec<(f64, f64, String, i64)> {
    let log = log(store);
    for (run_id, start, length) in completed_runs(store, camera) {
        let mut stmt = log
            .prepare("SELECT frame_index, t_s FROM frames WHERE run_id = ?1 ORDER BY frame_index")
            .unwrap();
        let frames: Vec<(i64, f64)> = stmt
            .query_map([run_id], |r| Ok((r.get(0)?, r.get(1)?)))
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert!(!frames.is_empty(), "run {run_id} has frames");
        for pair in frames.windows(2) {
            assert!(
                pair[1].0 > pair[0].0 && pair[1].1 > pair[0].1,
                "run {run_id}: frames {pair:?} are not strictly increasing"
            );
        }
        for (_, t) in &frames {
            assert!(
                *t >= start && *t < start + length,
                "run {run_id}: frame at {t} outside its period [{start}, {})",
                start + length
            );
        }
        let unsealed: i64 = log
            .query_row(
                "SELECT count(*) FROM world_points w JOIN objects o ON o.object_id = w.object_id \
                 WHERE o.run_id = ?1 AND w.world_point_id > (SELECT coalesce(max(last_row_id), 0) \
                 FROM segments WHERE table_name = 'world_points')",
                [run_id],
                |r| r.get(0),
            )
            .unwrap();
        assert_eq!(unsealed, 0, "run {run_id} is completed, so sealed");
    }
    let mut stmt = log
        .prepare(
            "SELECT from_t_s, to_t_s, reason, run_id FROM stream_gaps WHERE camera = ?1 \
             ORDER BY from_t_s",
        )
        .unwrap();
    let gaps: Vec<(f64, f64, String, i64)> = stmt
        .query_map([camera], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?))
        })
        .unwrap()
        .map(Result::unwrap)
        .collect();
    for (from, to, _, _) in &gaps {
        let bridging: i64 = log
            .query_row(
                "SELECT count(*) FROM (SELECT p.object_id FROM track_points p \
                 JOIN runs r ON r.run_id = p.run_id WHERE r.camera = ?3 GROUP BY p.object_id \
                 HAVING min(p.t_s) <= ?1 AND max(p.t_s) >= ?2)",
                rusqlite::params![from, to, camera],
                |r| r.get(0),
            )
            .unwrap();
        assert_eq!(bridging, 0, "no track bridges the gap [{from}, {to}]");
        let inside: i64 = log
            .query_row(
                "SELECT count(*) FROM frames f JOIN runs r ON r.run_id = f.run_id \
                 WHERE r.camera = ?3 AND f.t_s > ?1 AND f.t_s < ?2",
                rusqlite::params![from, to, camera],
                |r| r.get(0),
            )
            .unwrap();
        assert_eq!(inside, 0, "no frame inside the gap [{from}, {to}]");
    }
    gaps
}

/// Two periods and more over RTSP; the server is killed mid-period and restarted: the gap
/// is recorded, the ingest reconnects, and each period is one sealed run.
#[test]
fn rtsp_periods_with_a_server_restart() {
    let dir = tempfile::tempdir().unwrap();
    let video = looped_video(dir.path());
    let port = free_port();
    let url = format!("rtsp://127.0.0.1:{port}/cam");
    let store = dir.path().join("store");
    let length = 20.0;
    let server = rtsp_server(&video, port);
    let ingest = live_ingest(&store, &url, length as u32, &["--runs", "3", "--json"]);
    // Mid-period of a period the ingest saw from its start.
    wait_for(
        &store,
        "SELECT count(*) FROM frames",
        1,
        Duration::from_secs(60),
    );
    let period = sleep_into_period(length, 5.0);
    drop(server);
    std::thread::sleep(Duration::from_secs(2));
    // The old server is dead from here to the new one's start: the gap holds this instant
    // (frames the ingest still had buffered may be received after the kill).
    let down_at = now_s();
    let _server = rtsp_server(&video, port);
    let stdout = wait_ok(ingest, Duration::from_secs(150));
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(summary["runs"].as_array().unwrap().len(), 3, "{summary}");
    assert!(
        summary["health"]["reconnects"].as_u64().unwrap() >= 1,
        "{summary}"
    );

    let runs = completed_runs(&store, "view001");
    assert_eq!(
        runs.len(),
        3,
        "three periods, three completed runs: {runs:?}"
    );
    for pair in runs.windows(2) {
        assert_eq!(
            pair[1].1 - pair[0].1,
            length,
            "consecutive periods: {runs:?}"
        );
    }
    let gaps = check_live_store(&store, "view001");
    let restart: Vec<_> = gaps
        .iter()
        .filter(|(from, to, _, _)| *from < down_at && *to > down_at)
        .collect();
    assert_eq!(restart.len(), 1, "the restart is one gap: {gaps:?}");
    let (from, to, _, run_id) = restart[0];
    let run_of_period = runs
        .iter()
        .find(|r| r.1 == period)
        .expect("the killed period's run");
    assert_eq!(*run_id, run_of_period.0, "the gap ends in the period's run");
    assert!(
        *from > period && *to < period + length,
        "the gap [{from}, {to}] lies in its period"
    );
    // Frames on both sides of the gap in that run: the ingest reconnected within it.
    let log = log(&store);
    let (before, after): (i64, i64) = log
        .query_row(
            "SELECT sum(t_s <= ?2), sum(t_s >= ?3) FROM frames WHERE run_id = ?1",
            rusqlite::params![run_id, from, to],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .unwrap();
    assert!(
        before > 20 && after > 20,
        "{before} frames before, {after} after"
    );
    let points: i64 = log
        .query_row("SELECT count(*) FROM track_points", [], |r| r.get(0))
        .unwrap();
    assert!(
        points > 100,
        "the pedestrians are tracked: {points} track points"
    );
}

/// SIGKILL of a live ingest mid-period, then a restart: the period's run resumes after its
/// last committed frame (nothing twice), the time between is a gap, and the run completes.
#[test]
fn a_killed_live_ingest_resumes_its_period() {
    let dir = tempfile::tempdir().unwrap();
    let video = looped_video(dir.path());
    let port = free_port();
    let url = format!("rtsp://127.0.0.1:{port}/cam");
    let store = dir.path().join("store");
    let length = 30.0;
    let _server = rtsp_server(&video, port);
    let mut first = Killed(live_ingest(&store, &url, length as u32, &[]));
    wait_for(
        &store,
        "SELECT count(*) FROM frames",
        1,
        Duration::from_secs(60),
    );
    let period = sleep_into_period(length, 10.0);
    // On a loaded machine the first 10 s may commit fewer frames than the check below
    // needs: wait for more (at most until 16 s into the period, which leaves the restart
    // inside it), so that the kill comes mid-period with frames on both sides of it.
    let committed = || -> i64 {
        log(&store)
            .query_row(
                "SELECT count(*) FROM frames WHERE t_s >= ?1",
                [period],
                |r| r.get(0),
            )
            .unwrap()
    };
    while committed() <= 20 && now_s() < period + 16.0 {
        std::thread::sleep(Duration::from_millis(200));
    }
    let committed_before = committed();
    first.0.kill().unwrap();
    first.0.wait().unwrap();
    let killed_at = now_s();
    // The killed period's frames, committed before the kill.
    let frames_at_kill: i64 = log(&store)
        .query_row(
            "SELECT count(*) FROM frames WHERE t_s >= ?1",
            [period],
            |r| r.get(0),
        )
        .unwrap();
    assert!(frames_at_kill >= committed_before);
    std::thread::sleep(Duration::from_secs(2));
    assert!(
        now_s() < period + length - 10.0,
        "the restart is in the same period"
    );
    wait_ok(
        live_ingest(&store, &url, length as u32, &["--runs", "1"]),
        Duration::from_secs(90),
    );
    let runs = completed_runs(&store, "view001");
    let run = runs
        .iter()
        .find(|r| r.1 == period)
        .unwrap_or_else(|| panic!("the killed period's run completed: {runs:?}"));
    let gaps = check_live_store(&store, "view001");
    let restart: Vec<_> = gaps
        .iter()
        .filter(|(from, to, _, _)| *from <= killed_at && *to >= killed_at)
        .collect();
    assert_eq!(restart.len(), 1, "{gaps:?}");
    assert_eq!(restart[0].2, "ingest was not running");
    assert_eq!(restart[0].3, run.0);
    let frames: i64 = log(&store)
        .query_row(
            "SELECT count(*) FROM frames WHERE run_id = ?1",
            [run.0],
            |r| r.get(0),
        )
        .unwrap();
    assert!(
        frames_at_kill > 20 && frames > frames_at_kill + 20,
        "the resumed run has the frames before the kill ({frames_at_kill}) and after the restart ({frames} in all)"
    );
}

/// An HTTP MPEG-TS stream from `ffmpeg -listen 1`: runs complete, and the health file
/// says what the stream does.
#[test]
fn an_http_mpeg_ts_stream_ingests_with_a_health_file() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let url = format!("http://127.0.0.1:{port}/cam.ts");
    let _server = Killed(
        Command::new("ffmpeg")
            .args(["-v", "error", "-re", "-stream_loop", "-1", "-i"])
            .arg(shared_data("video/vtest.avi"))
            .args([
                "-c:v",
                "mpeg2video",
                "-q:v",
                "4",
                "-f",
                "mpegts",
                "-listen",
                "1",
                &url,
            ])
            .stdout(Stdio::null())
            .spawn()
            .expect("ffmpeg runs"),
    );
    let store = dir.path().join("store");
    let health = dir.path().join("view001.json");
    let started = Instant::now();
    while !listening(port) {
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "ffmpeg listens"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let health_arg = health.to_str().unwrap().to_string();
    wait_ok(
        live_ingest(
            &store,
            &url,
            6,
            &["--runs", "2", "--health-file", &health_arg],
        ),
        Duration::from_secs(60),
    );
    let runs = completed_runs(&store, "view001");
    assert_eq!(runs.len(), 2, "{runs:?}");
    check_live_store(&store, "view001");
    let full: i64 = log(&store)
        .query_row(
            "SELECT count(*) FROM frames WHERE run_id = ?1",
            [runs[1].0],
            |r| r.get(0),
        )
        .unwrap();
    assert!(
        (40..=70).contains(&full),
        "a 6 s period of a 10 fps stream: {full} frames"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&health).unwrap()).unwrap();
    assert_eq!(report["camera"], "view001", "{report}");
    assert_eq!(report["url"], url.as_str(), "{report}");
    let received = report["frames_received"].as_u64().unwrap();
    assert!(received >= 40, "{report}");
    let fps_in = report["fps_in"].as_f64().unwrap();
    assert!((5.0..15.0).contains(&fps_in), "a 10 fps stream: {report}");
    assert!(
        report["last_frame_unix_s"].as_f64().unwrap() > now_s() - 30.0,
        "{report}"
    );
}

/// Bad URLs, unreachable servers and a server that never sends: clear errors naming the
/// URL within the timeout, and nothing logged.
#[test]
fn bad_sources_fail_within_the_timeout_and_log_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let run = |url: &str| {
        let started = Instant::now();
        let out = crosswatch(
            &store,
            &[
                "ingest",
                url,
                "--camera",
                camera_file().to_str().unwrap(),
                "--motion-only",
                "--stream-timeout-s",
                "2",
            ],
        );
        let elapsed = started.elapsed();
        assert!(!out.status.success(), "{url} must fail");
        (String::from_utf8_lossy(&out.stderr).into_owned(), elapsed)
    };
    let (err, _) = run("ftp://127.0.0.1/cam");
    assert!(err.contains("unknown scheme"), "{err}");
    let (err, _) = run("rtsp://127.0.0.1:99999/cam");
    assert!(err.contains("port"), "{err}");
    let (err, _) = run("rtsp://admin:hunter2@127.0.0.1:1/cam");
    assert!(!err.contains("hunter2"), "no password in errors: {err}");

    // Nothing listens.
    let closed = free_port();
    let url = format!("http://127.0.0.1:{closed}/cam.ts");
    let (err, elapsed) = run(&url);
    assert!(
        err.contains(&url) && err.contains("cannot connect"),
        "{err}"
    );
    assert!(elapsed < Duration::from_secs(15), "{elapsed:?}");

    // A server that accepts and never sends a byte: a stall.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    std::thread::spawn(move || {
        let mut held = Vec::new();
        for stream in listener.incoming() {
            held.push(stream);
        }
    });
    for url in [
        format!("http://127.0.0.1:{port}/cam.ts"),
        format!("rtsp://127.0.0.1:{port}/cam"),
    ] {
        let (err, elapsed) = run(&url);
        assert!(err.contains(&url), "{err}");
        assert!(elapsed < Duration::from_secs(20), "{url}: {elapsed:?}");
    }
    let runs: i64 = if store.join("log.sqlite").exists() {
        log(&store)
            .query_row("SELECT count(*) FROM runs", [], |r| r.get(0))
            .unwrap()
    } else {
        0
    };
    assert_eq!(
        runs, 0,
        "nothing is logged for a stream that never delivered a frame"
    );
}

/// A site of two Tsai cameras (PETS 2009 View 001 and View 002), both live from `url`
/// (vtest.avi stands in for View 002's video, which the shared data does not have: the
/// test checks the path, not the quality of the fusion).
fn live_site(dir: &Path, urls: [&str; 2]) -> PathBuf {
    for view in ["001", "002"] {
        std::fs::write(
            dir.join(format!("view{view}.toml")),
            format!(
                "id = \"view{view}\"\nsite = \"pets2009\"\nwidth_px = 768\nheight_px = 576\nfps = 7.0\ntsai = {:?}\n",
                shared_data(&format!("pets2009/View_{view}.xml"))
                    .display()
                    .to_string()
            ),
        )
        .unwrap();
    }
    let site = dir.join("live-site.toml");
    std::fs::write(
        &site,
        format!(
            "site = \"pets2009\"\nreference_camera = \"view001\"\n\
             [[cameras]]\nid = \"view001\"\nstream = {:?}\ncalibration = \"view001.toml\"\n\
             [[cameras]]\nid = \"view002\"\nstream = {:?}\ncalibration = \"view002.toml\"\n",
            urls[0], urls[1]
        ),
    )
    .unwrap();
    site
}

/// `crosswatch watch` of a site, with short runs, as a child process.
fn watch(store: &Path, site: &Path, run_length_s: u32, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_crosswatch"))
        .arg("--store")
        .arg(store)
        .arg("watch")
        .arg(site)
        .args([
            "--motion-only",
            "--batch-frames",
            "20",
            "--stream-timeout-s",
            "3",
        ])
        .args(["--run-length-s", &run_length_s.to_string()])
        .args(extra)
        .env_remove("CROSSWATCH_STORE")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the crosswatch binary runs")
}

/// SIGKILL of `watch` mid-period, then a restart: each camera's run of the period resumes
/// (nothing twice) and completes, and the period gets one fused run of both cameras' runs
/// in which no fused track bridges the time the watch was down.
#[test]
fn a_killed_watch_resumes_and_fuses_its_period() {
    let dir = tempfile::tempdir().unwrap();
    let video = looped_video(dir.path());
    let port = free_port();
    let url = format!("rtsp://127.0.0.1:{port}/cam");
    let site = live_site(dir.path(), [&url, &url]);
    let store = dir.path().join("store");
    let health = dir.path().join("health");
    let length = 30.0;
    let _server = rtsp_server(&video, port);
    let health_arg = ["--health-dir", health.to_str().unwrap()];
    let mut first = Killed(watch(&store, &site, length as u32, &health_arg));
    wait_for(
        &store,
        "SELECT count(DISTINCT run_id) FROM frames",
        2,
        Duration::from_secs(60),
    );
    let period = sleep_into_period(length, 10.0);
    first.0.kill().unwrap();
    first.0.wait().unwrap();
    let killed_at = now_s();
    let frames_at_kill: i64 = log(&store)
        .query_row(
            "SELECT count(*) FROM frames WHERE t_s >= ?1",
            [period],
            |r| r.get(0),
        )
        .unwrap();
    std::thread::sleep(Duration::from_secs(2));
    assert!(
        now_s() < period + length - 10.0,
        "the restart is in the same period"
    );
    let mut extra = vec!["--runs", "1", "--json"];
    extra.extend(health_arg);
    let stdout = wait_ok(
        watch(&store, &site, length as u32, &extra),
        Duration::from_secs(120),
    );
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();

    // Each camera: the killed period's run completed, with the frames of before the kill
    // and after the restart, and one gap spanning the kill.
    let mut camera_runs = Vec::new();
    let mut gaps_of_kill = Vec::new();
    for camera in ["view001", "view002"] {
        let runs = completed_runs(&store, camera);
        let run = *runs
            .iter()
            .find(|r| r.1 == period)
            .unwrap_or_else(|| panic!("{camera}: the killed period's run completed: {runs:?}"));
        let gaps = check_live_store(&store, camera);
        let restart: Vec<_> = gaps
            .iter()
            .filter(|(from, to, _, _)| *from <= killed_at && *to >= killed_at)
            .collect();
        assert_eq!(restart.len(), 1, "{camera}: {gaps:?}");
        assert_eq!(restart[0].2, "ingest was not running");
        assert_eq!(restart[0].3, run.0);
        gaps_of_kill.push((restart[0].0, restart[0].1));
        camera_runs.push(run.0);
        let health: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(health.join(format!("{camera}.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(health["camera"], camera, "{health}");
        assert!(health["frames_received"].as_u64().unwrap() > 20, "{health}");
    }
    let frames: i64 = log(&store)
        .query_row(
            "SELECT count(*) FROM frames WHERE run_id IN (?1, ?2)",
            [camera_runs[0], camera_runs[1]],
            |r| r.get(0),
        )
        .unwrap();
    assert!(
        frames_at_kill > 40 && frames > frames_at_kill + 40,
        "the resumed runs have the frames before the kill ({frames_at_kill}) and after ({frames} in all)"
    );

    // One fused run of the period, of exactly those two runs.
    let log = log(&store);
    let mut stmt = log
        .prepare(
            "SELECT fused_run_id, group_concat(camera_run_id) FROM \
             (SELECT fused_run_id, camera_run_id FROM fusion_inputs ORDER BY camera_run_id) \
             GROUP BY fused_run_id",
        )
        .unwrap();
    let fused: Vec<(i64, String)> = stmt
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    // The cameras connect on their own threads, so either may have the lower run id;
    // `group_concat` lists the inputs in run id order.
    let expected = format!(
        "{},{}",
        camera_runs[0].min(camera_runs[1]),
        camera_runs[0].max(camera_runs[1])
    );
    let of_period: Vec<_> = fused
        .iter()
        .filter(|(_, inputs)| *inputs == expected)
        .collect();
    assert_eq!(of_period.len(), 1, "one fused run of the period: {fused:?}");
    let fused_run = of_period[0].0;
    let listed = summary["fused"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["period_start_unix_s"].as_f64() == Some(period))
        .unwrap_or_else(|| panic!("the summary lists the period's fused run: {summary}"));
    assert_eq!(
        listed["fused_run_id"].as_i64(),
        Some(fused_run),
        "{summary}"
    );
    assert_eq!(listed["cameras"], serde_json::json!(["view001", "view002"]));
    let (points, first, last): (i64, f64, f64) = log
        .query_row(
            "SELECT count(*), min(w.t_s), max(w.t_s) FROM world_points w \
             JOIN objects o ON o.object_id = w.object_id WHERE o.run_id = ?1",
            [fused_run],
            |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
        )
        .unwrap();
    assert!(
        points > 50,
        "the fused run has the walkers: {points} points"
    );
    assert!(
        first >= period && last < period + length,
        "fused points [{first}, {last}] lie in the period"
    );
    // The time no camera logged a frame: no fused object is on both sides of it.
    let down_from = gaps_of_kill.iter().map(|g| g.0).fold(f64::MIN, f64::max);
    let down_to = gaps_of_kill.iter().map(|g| g.1).fold(f64::MAX, f64::min);
    assert!(down_to - down_from > 1.0, "{gaps_of_kill:?}");
    let bridging: i64 = log
        .query_row(
            "SELECT count(*) FROM (SELECT w.object_id FROM world_points w \
             JOIN objects o ON o.object_id = w.object_id WHERE o.run_id = ?1 \
             GROUP BY w.object_id HAVING min(w.t_s) <= ?2 AND max(w.t_s) >= ?3)",
            rusqlite::params![fused_run, down_from, down_to],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(
        bridging, 0,
        "no fused track bridges [{down_from}, {down_to}]"
    );
    // The derived views take the fused run's points for its period.
    let rows = query_json(
        &store,
        &format!(
            "SELECT count(DISTINCT run_key) AS runs FROM positions WHERE t_s >= {period} AND t_s < {}",
            period + length
        ),
    );
    assert_eq!(rows[0]["runs"].as_i64(), Some(1), "{rows:?}");
}

/// `watch` refuses a site with a recorded camera, and a camera that never delivers a
/// frame, naming the camera, before anything is logged for it.
#[test]
fn watch_refuses_recorded_cameras_and_unreachable_streams_before_logging() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let run = |site: &Path| {
        let out = crosswatch(
            &store,
            &[
                "watch",
                site.to_str().unwrap(),
                "--motion-only",
                "--stream-timeout-s",
                "2",
            ],
        );
        assert!(!out.status.success(), "{} must fail", site.display());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let closed = format!("rtsp://127.0.0.1:{}/cam", free_port());
    let site = live_site(dir.path(), [&closed, &closed]);
    let err = run(&site);
    assert!(
        err.contains("view001") && err.contains(&closed),
        "names the camera and URL: {err}"
    );
    let recorded = dir.path().join("recorded.toml");
    std::fs::write(
        &recorded,
        std::fs::read_to_string(&site).unwrap().replacen(
            &format!("stream = {closed:?}"),
            &format!(
                "video = {:?}",
                shared_data("video/vtest.avi").display().to_string()
            ),
            1,
        ),
    )
    .unwrap();
    let err = run(&recorded);
    assert!(
        err.contains("view001") && err.contains("recorded video"),
        "{err}"
    );
    let runs: i64 = if store.join("log.sqlite").exists() {
        log(&store)
            .query_row("SELECT count(*) FROM runs", [], |r| r.get(0))
            .unwrap()
    } else {
        0
    };
    assert_eq!(runs, 0, "nothing is logged");

    // A reachable camera beside an unreachable one: the error names the unreachable one,
    // and nothing is ever logged for it (the reachable one may have started meanwhile).
    let port = free_port();
    let url = format!("rtsp://127.0.0.1:{port}/cam");
    let _server = rtsp_server(&shared_data("video/vtest.avi"), port);
    let mixed_dir = dir.path().join("mixed");
    std::fs::create_dir_all(&mixed_dir).unwrap();
    let mixed = live_site(&mixed_dir, [&url, &closed]);
    let out = crosswatch(&store, &["watch", mixed.to_str().unwrap(), "--motion-only"]);
    assert!(!out.status.success(), "{} must fail", mixed.display());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("view002") && err.contains(&closed) && !err.contains("\"view001\""),
        "names the unreachable camera only: {err}"
    );
    if store.join("log.sqlite").exists() {
        let logged: i64 = log(&store)
            .query_row(
                "SELECT count(*) FROM runs WHERE camera = 'view002'",
                [],
                |r| r.get(0),
            )
            .unwrap();
        assert_eq!(
            logged, 0,
            "nothing is logged for the camera that never connected"
        );
    }
}

/// Camera runs of an earlier period that no fused run has as inputs (here: logged by two
/// `ingest URL` processes, the same runs `watch` logs) are fused when `watch` starts.
#[test]
fn watch_fuses_earlier_unfused_periods_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let video = looped_video(dir.path());
    let port = free_port();
    let url = format!("rtsp://127.0.0.1:{port}/cam");
    let site = live_site(dir.path(), [&url, &url]);
    let store = dir.path().join("store");
    let length = 12;
    let _server = rtsp_server(&video, port);
    // Both connect early in one period.
    sleep_into_period(f64::from(length), 1.0);
    let ingests: Vec<Child> = ["view001", "view002"]
        .iter()
        .map(|camera| {
            Command::new(env!("CARGO_BIN_EXE_crosswatch"))
                .arg("--store")
                .arg(&store)
                .args(["ingest", &url, "--camera"])
                .arg(dir.path().join(format!("{camera}.toml")))
                // The default timeout: two clients connecting at once to the server's
                // first media can wait more than 3 s for a first frame under load.
                .args(["--motion-only", "--batch-frames", "20"])
                .args(["--run-length-s", &length.to_string(), "--runs", "1"])
                .env_remove("CROSSWATCH_STORE")
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for ingest in ingests {
        wait_ok(ingest, Duration::from_secs(60));
    }
    let runs: Vec<Vec<(i64, f64, f64)>> = ["view001", "view002"]
        .iter()
        .map(|camera| completed_runs(&store, camera))
        .collect();
    assert_eq!(runs[0].len(), 1, "{runs:?}");
    assert_eq!(runs[1].len(), 1, "{runs:?}");
    let period = runs[0][0].1;
    assert_eq!(
        runs[1][0].1, period,
        "both ingests completed the same period"
    );
    let stdout = wait_ok(
        watch(&store, &site, length, &["--runs", "1", "--json"]),
        Duration::from_secs(60),
    );
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    let listed = summary["fused"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["period_start_unix_s"].as_f64() == Some(period))
        .unwrap_or_else(|| panic!("the earlier period is fused at the start: {summary}"));
    let inputs: String = log(&store)
        .query_row(
            "SELECT group_concat(camera_run_id) FROM (SELECT camera_run_id FROM fusion_inputs \
             WHERE fused_run_id = ?1 ORDER BY camera_run_id)",
            [listed["fused_run_id"].as_i64().unwrap()],
            |r| r.get(0),
        )
        .unwrap();
    let (a, b) = (runs[0][0].0, runs[1][0].0);
    assert_eq!(
        inputs,
        format!("{},{}", a.min(b), a.max(b)),
        "the fused run's inputs are the two ingests' runs: watch logs the same runs"
    );
    // The watch's own period is fused too, and nothing is fused twice.
    let fused_runs: i64 = log(&store)
        .query_row(
            "SELECT count(DISTINCT fused_run_id) FROM fusion_inputs",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(fused_runs, 2, "{summary}");
}
