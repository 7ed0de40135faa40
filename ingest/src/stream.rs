//! Live video: a camera's stream (`rtsp://`, `http(s)://` MJPEG, MPEG-TS or HLS, `udp://`
//! MPEG-TS) read through OpenCV's FFmpeg backend on its own thread, with connect and read
//! timeouts, reconnection with backoff, and a bounded queue that drops rather than waits.
//!
//! - **Clock.** Every frame carries the wall-clock time it was received
//!   ([`LiveFrame::received_unix_s`], the system clock when the decoder returned it). OpenCV's
//!   capture API does not expose a stream's own wall clock (RTCP sender reports, HLS
//!   program date-time), so receive time is the one clock every source has; it lags the
//!   scene by the network and decoder latency, the same for every frame of a connection.
//! - **First connection.** [`LiveStream::connect`] opens the source and reads its first frame
//!   on the caller's thread, within the open and read timeouts: a bad URL, an unreachable
//!   server or a stream that never delivers a frame fails there, naming the URL, before the
//!   caller has logged anything.
//! - **Losses.** When a read fails or stalls beyond the read timeout (the server went away, the
//!   network dropped, the stream ended), the thread sends [`StreamItem::Lost`] with the reason
//!   and reconnects: it waits `reconnect_initial_s`, doubling up to `reconnect_max_s`, until a
//!   connection delivers a frame again. The consumer ends its tracks at a loss: no track
//!   bridges a gap.
//! - **Drop policy.** The decode thread never waits for the consumer (a live source cannot be
//!   paused: its server or socket buffer would fill, and the latency grow without bound). A
//!   frame that finds the queue of `queue_frames` frames full is dropped and counted
//!   ([`StreamHealth::frames_dropped`]); the consumer sees the next frame it gets one frame
//!   time later than it should. A loss is always delivered (it waits for room), so the
//!   consumer never misses a gap.
//! - **Decimation.** With `target_fps` T, a frame is kept when its receive time falls in a
//!   later 1/T-second slot than the last kept frame's, so the kept rate is at most T.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use opencv::core::{Mat, MatTraitConst, Vector};
use opencv::videoio::{self, VideoCapture, VideoCaptureTrait, VideoCaptureTraitConst};
use serde::{Deserialize, Serialize};

use crate::error::{IngestError, Result};

/// The URL schemes a stream may have.
pub const STREAM_SCHEMES: [&str; 5] = ["rtsp", "rtsps", "http", "https", "udp"];

/// A stream's address, checked, with a form safe to log (no password).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamUrl {
    url: String,
    redacted: String,
}

impl StreamUrl {
    /// Whether `text` is a URL (`scheme://…`) rather than a file path: a stream, or a URL
    /// [`Self::parse`] refuses with its reason.
    pub fn is_url(text: &str) -> bool {
        text.split_once("://").is_some_and(|(scheme, _)| {
            !scheme.is_empty()
                && scheme
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || matches!(c, '+' | '-' | '.'))
        })
    }

    /// Checks `text`: a known scheme, a host, no whitespace or control characters.
    pub fn parse(text: &str) -> Result<StreamUrl> {
        let bad = |reason: &str| IngestError::Stream {
            url: redact(text),
            reason: reason.to_string(),
        };
        let Some((scheme, rest)) = text.split_once("://") else {
            return Err(bad("not a URL (expected scheme://host…)"));
        };
        if !STREAM_SCHEMES.contains(&scheme.to_ascii_lowercase().as_str()) {
            return Err(bad(&format!(
                "unknown scheme {scheme:?}: a stream is one of {}",
                STREAM_SCHEMES.join(", ")
            )));
        }
        if text.chars().any(|c| c.is_whitespace() || c.is_control()) {
            return Err(bad("contains whitespace or control characters"));
        }
        let authority = rest.split(['/', '?', '#']).next().unwrap_or("");
        let host_port = authority.rsplit_once('@').map_or(authority, |(_, h)| h);
        let host = match host_port.strip_prefix('[') {
            Some(v6) => v6.split(']').next().unwrap_or(""),
            None => host_port.split(':').next().unwrap_or(""),
        };
        if host.is_empty() && scheme != "udp" {
            return Err(bad("has no host"));
        }
        if let Some(port) = host_port.rsplit_once(':').map(|(_, p)| p)
            && !host_port.ends_with(']')
            && !port.is_empty()
            && port.parse::<u16>().is_err()
        {
            return Err(bad(&format!(
                "port {port:?} is not a number from 0 to 65535"
            )));
        }
        Ok(StreamUrl {
            url: text.to_string(),
            redacted: redact(text),
        })
    }

    /// The URL as given (with any password: for the decoder only).
    pub fn as_str(&self) -> &str {
        &self.url
    }

    /// The URL with any password replaced by `***`: for logs, errors and the event log.
    pub fn redacted(&self) -> &str {
        &self.redacted
    }
}

impl std::fmt::Display for StreamUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.redacted)
    }
}

/// `scheme://user:password@host…` → `scheme://user:***@host…`.
fn redact(text: &str) -> String {
    let Some((scheme, rest)) = text.split_once("://") else {
        return text.to_string();
    };
    let end = rest.find(['/', '?', '#']).unwrap_or(rest.len());
    let (authority, tail) = rest.split_at(end);
    match authority.rsplit_once('@') {
        Some((user_info, host)) => {
            let user = user_info.split(':').next().unwrap_or("");
            if user_info.contains(':') {
                format!("{scheme}://{user}:***@{host}{tail}")
            } else {
                text.to_string()
            }
        }
        None => text.to_string(),
    }
}

/// How a live stream is read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StreamParams {
    /// Longest wait for a connection to open, seconds.
    pub open_timeout_s: f64,
    /// Longest wait for a frame before the connection counts as lost, seconds.
    pub read_timeout_s: f64,
    /// First wait before reconnecting after a loss, seconds; doubled after every failed
    /// attempt.
    pub reconnect_initial_s: f64,
    /// Longest wait between reconnection attempts, seconds.
    pub reconnect_max_s: f64,
    /// Frames the queue to the consumer holds; a frame that finds it full is dropped.
    pub queue_frames: usize,
    /// Keep at most this many frames per second (by receive time); `None` keeps all.
    pub target_fps: Option<f64>,
}

impl Default for StreamParams {
    fn default() -> Self {
        StreamParams {
            open_timeout_s: 10.0,
            read_timeout_s: 5.0,
            reconnect_initial_s: 0.5,
            reconnect_max_s: 30.0,
            queue_frames: 50,
            target_fps: None,
        }
    }
}

impl StreamParams {
    /// Checks the ranges: times finite and > 0 (timeouts at least 1 ms), a queue of ≥ 1.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("open_timeout_s", self.open_timeout_s),
            ("read_timeout_s", self.read_timeout_s),
            ("reconnect_initial_s", self.reconnect_initial_s),
            ("reconnect_max_s", self.reconnect_max_s),
        ] {
            if !(v.is_finite() && (0.001..=86_400.0).contains(&v)) {
                return Err(IngestError::InvalidParams(format!(
                    "stream.{name} = {v} must be between 0.001 and 86400 seconds"
                )));
            }
        }
        if self.reconnect_max_s < self.reconnect_initial_s {
            return Err(IngestError::InvalidParams(format!(
                "stream.reconnect_max_s = {} is below stream.reconnect_initial_s = {}",
                self.reconnect_max_s, self.reconnect_initial_s
            )));
        }
        if self.queue_frames == 0 {
            return Err(IngestError::InvalidParams(
                "stream.queue_frames must be at least 1".to_string(),
            ));
        }
        if let Some(t) = self.target_fps
            && !(t.is_finite() && t > 0.0)
        {
            return Err(IngestError::InvalidParams(format!(
                "stream target fps {t} must be finite and > 0"
            )));
        }
        Ok(())
    }
}

/// One frame of a live stream.
#[derive(Debug)]
pub struct LiveFrame {
    /// Wall-clock time the frame was received, Unix seconds.
    pub received_unix_s: f64,
    /// The picture, 8-bit BGR.
    pub image: Mat,
}

/// What a live stream delivers.
#[derive(Debug)]
pub enum StreamItem {
    Frame(LiveFrame),
    /// The connection was lost at `at_unix_s` (why: `reason`); the thread is reconnecting,
    /// and the next frame comes from a new connection.
    Lost {
        at_unix_s: f64,
        reason: String,
    },
}

/// A stream's counters, readable while it runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StreamHealth {
    pub connected: bool,
    /// Frames read from the source.
    pub frames_received: u64,
    /// Frames dropped because the queue was full.
    pub frames_dropped: u64,
    /// Frames decimation left out.
    pub frames_skipped: u64,
    /// Connections lost.
    pub losses: u64,
    /// Successful reconnections.
    pub reconnects: u64,
    /// Receive time of the newest frame, Unix seconds.
    pub last_frame_unix_s: Option<f64>,
}

#[derive(Debug, Default)]
struct Counters {
    connected: AtomicBool,
    frames_received: AtomicU64,
    frames_dropped: AtomicU64,
    frames_skipped: AtomicU64,
    losses: AtomicU64,
    reconnects: AtomicU64,
    /// f64 bits; 0 = none yet.
    last_frame_unix_s: AtomicU64,
}

/// A live stream read on its own thread. Dropping it stops the thread (within the read
/// timeout).
pub struct LiveStream {
    url: StreamUrl,
    width_px: u32,
    height_px: u32,
    /// The rate the source announces, if it announces a plausible one.
    announced_fps: Option<f64>,
    counters: Arc<Counters>,
    stop: Arc<AtomicBool>,
    receiver: Option<Receiver<StreamItem>>,
    handle: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for LiveStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveStream")
            .field("url", &self.url.redacted())
            .field("width_px", &self.width_px)
            .field("height_px", &self.height_px)
            .finish_non_exhaustive()
    }
}

/// Now, Unix seconds.
pub fn now_unix_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl LiveStream {
    /// Connects to `url` and reads its first frame on this thread (errors name the URL), then
    /// reads on on a thread named `stream:<camera>`.
    pub fn connect(url: &StreamUrl, params: &StreamParams, camera: &str) -> Result<LiveStream> {
        params.validate()?;
        let mut connection = Connection::open(url, params)?;
        let first = connection
            .read()
            .map_err(|reason| stream_error(url, reason))?;
        let size = first.size().map_err(|e| stream_error(url, e.to_string()))?;
        let (width_px, height_px) = (size.width.max(0) as u32, size.height.max(0) as u32);
        let counters = Arc::new(Counters::default());
        counters.connected.store(true, Ordering::Release);
        let stop = Arc::new(AtomicBool::new(false));
        let (sender, receiver) = sync_channel(params.queue_frames);
        let announced_fps = connection.announced_fps;
        let job = StreamJob {
            url: url.clone(),
            params: params.clone(),
            expected: (width_px, height_px),
            counters: Arc::clone(&counters),
            stop: Arc::clone(&stop),
            last_kept_slot: None,
        };
        let handle = std::thread::Builder::new()
            .name(format!("stream:{camera}"))
            .spawn(move || job.run(connection, first, &sender))
            .map_err(|e| stream_error(url, format!("cannot start its thread: {e}")))?;
        Ok(LiveStream {
            url: url.clone(),
            width_px,
            height_px,
            announced_fps,
            counters,
            stop,
            receiver: Some(receiver),
            handle: Some(handle),
        })
    }

    pub fn url(&self) -> &StreamUrl {
        &self.url
    }

    pub fn width_px(&self) -> u32 {
        self.width_px
    }

    pub fn height_px(&self) -> u32 {
        self.height_px
    }

    /// The frame rate the source announces, when it is plausible (0.1–1000 frames/s).
    pub fn announced_fps(&self) -> Option<f64> {
        self.announced_fps
    }

    /// The next item, or `None` when none came within `timeout` (the thread is
    /// reconnecting, or the source is slow).
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<StreamItem>> {
        let Some(receiver) = &self.receiver else {
            return Ok(None);
        };
        match receiver.recv_timeout(timeout) {
            Ok(item) => Ok(Some(item)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(stream_error(
                &self.url,
                "the stream's thread stopped (a bug in crosswatch)",
            )),
        }
    }

    /// The stream's counters now.
    pub fn health(&self) -> StreamHealth {
        let c = &self.counters;
        let last = f64::from_bits(c.last_frame_unix_s.load(Ordering::Acquire));
        StreamHealth {
            connected: c.connected.load(Ordering::Acquire),
            frames_received: c.frames_received.load(Ordering::Acquire),
            frames_dropped: c.frames_dropped.load(Ordering::Acquire),
            frames_skipped: c.frames_skipped.load(Ordering::Acquire),
            losses: c.losses.load(Ordering::Acquire),
            reconnects: c.reconnects.load(Ordering::Acquire),
            last_frame_unix_s: (last > 0.0).then_some(last),
        }
    }
}

impl Drop for LiveStream {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        self.receiver = None;
        if let Some(handle) = self.handle.take() {
            let _ = handle.join();
        }
    }
}

fn stream_error(url: &StreamUrl, reason: impl Into<String>) -> IngestError {
    IngestError::Stream {
        url: url.redacted().to_string(),
        reason: reason.into(),
    }
}

/// One open connection to the source.
struct Connection {
    capture: VideoCapture,
    announced_fps: Option<f64>,
}

impl Connection {
    fn open(url: &StreamUrl, params: &StreamParams) -> Result<Connection> {
        let ms = |s: f64| (s * 1000.0).round().clamp(1.0, i32::MAX as f64) as i32;
        let settings = Vector::<i32>::from_slice(&[
            videoio::CAP_PROP_OPEN_TIMEOUT_MSEC,
            ms(params.open_timeout_s),
            videoio::CAP_PROP_READ_TIMEOUT_MSEC,
            ms(params.read_timeout_s),
        ]);
        let capture =
            VideoCapture::from_file_with_params(url.as_str(), videoio::CAP_FFMPEG, &settings)
                .map_err(|e| stream_error(url, format!("FFmpeg backend failed to open it: {e}")))?;
        let opened = capture.is_opened().unwrap_or(false);
        if !opened {
            return Err(stream_error(
                url,
                format!(
                    "cannot connect within {} s (unreachable, refused, not found, or not a video stream)",
                    params.open_timeout_s
                ),
            ));
        }
        let announced_fps = capture
            .get(videoio::CAP_PROP_FPS)
            .ok()
            .filter(|f| f.is_finite() && (0.1..=1000.0).contains(f));
        Ok(Connection {
            capture,
            announced_fps,
        })
    }

    /// The next frame, or why there is none.
    fn read(&mut self) -> std::result::Result<Mat, String> {
        let mut image = Mat::default();
        match self.capture.read(&mut image) {
            Ok(true) if !image.empty() => Ok(image),
            Ok(_) => Err("no frame within the read timeout, or the stream ended".to_string()),
            Err(e) => Err(format!("decoding failed: {e}")),
        }
    }
}

/// What the stream's thread owns.
struct StreamJob {
    url: StreamUrl,
    params: StreamParams,
    expected: (u32, u32),
    counters: Arc<Counters>,
    stop: Arc<AtomicBool>,
    last_kept_slot: Option<i64>,
}

impl StreamJob {
    fn run(mut self, mut connection: Connection, first: Mat, sender: &SyncSender<StreamItem>) {
        let mut next = Some(first);
        loop {
            if self.stop.load(Ordering::Acquire) {
                return;
            }
            let image = match next.take() {
                Some(image) => Ok(image),
                None => connection.read(),
            };
            let lost = match image {
                Ok(image) => match self.frame_size_problem(&image) {
                    None => {
                        if !self.offer(image, sender) {
                            return; // the consumer is gone
                        }
                        continue;
                    }
                    Some(problem) => problem,
                },
                Err(reason) => reason,
            };
            self.counters.connected.store(false, Ordering::Release);
            self.counters.losses.fetch_add(1, Ordering::AcqRel);
            if sender
                .send(StreamItem::Lost {
                    at_unix_s: now_unix_s(),
                    reason: lost,
                })
                .is_err()
            {
                return;
            }
            drop(connection);
            match self.reconnect() {
                Some((c, image)) => {
                    connection = c;
                    next = Some(image);
                }
                None => return, // stopped while reconnecting
            }
        }
    }

    fn frame_size_problem(&self, image: &Mat) -> Option<String> {
        let size = image.size().ok()?;
        let got = (size.width.max(0) as u32, size.height.max(0) as u32);
        (got != self.expected).then(|| {
            format!(
                "a frame is {}×{} px, but the stream started at {}×{} px",
                got.0, got.1, self.expected.0, self.expected.1
            )
        })
    }

    /// Hands a frame on unless decimation skips it or the queue is full. False when the
    /// consumer is gone.
    fn offer(&mut self, image: Mat, sender: &SyncSender<StreamItem>) -> bool {
        let received_unix_s = now_unix_s();
        let c = &self.counters;
        c.frames_received.fetch_add(1, Ordering::AcqRel);
        c.last_frame_unix_s
            .store(received_unix_s.to_bits(), Ordering::Release);
        if let Some(fps) = self.params.target_fps {
            let slot = (received_unix_s * fps).floor() as i64;
            if self.last_kept_slot.is_some_and(|s| s >= slot) {
                c.frames_skipped.fetch_add(1, Ordering::AcqRel);
                return true;
            }
            self.last_kept_slot = Some(slot);
        }
        match sender.try_send(StreamItem::Frame(LiveFrame {
            received_unix_s,
            image,
        })) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                c.frames_dropped.fetch_add(1, Ordering::AcqRel);
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    }

    /// Reconnects with backoff until a connection delivers a frame of the stream's size;
    /// `None` when told to stop first.
    fn reconnect(&mut self) -> Option<(Connection, Mat)> {
        let mut wait_s = self.params.reconnect_initial_s;
        loop {
            if !self.sleep(wait_s) {
                return None;
            }
            wait_s = (wait_s * 2.0).min(self.params.reconnect_max_s);
            let Ok(mut connection) = Connection::open(&self.url, &self.params) else {
                continue;
            };
            let Ok(image) = connection.read() else {
                continue;
            };
            if self.frame_size_problem(&image).is_some() {
                continue;
            }
            self.counters.connected.store(true, Ordering::Release);
            self.counters.reconnects.fetch_add(1, Ordering::AcqRel);
            return Some((connection, image));
        }
    }

    /// Sleeps `s` seconds in short steps; false when told to stop meanwhile.
    fn sleep(&self, s: f64) -> bool {
        let until = std::time::Instant::now() + Duration::from_secs_f64(s);
        while std::time::Instant::now() < until {
            if self.stop.load(Ordering::Acquire) {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20).min(until - std::time::Instant::now()));
        }
        !self.stop.load(Ordering::Acquire)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_are_told_from_files() {
        assert!(StreamUrl::is_url("rtsp://127.0.0.1:8554/cam"));
        assert!(StreamUrl::is_url("HTTP://cam.local/video.mjpg"));
        assert!(StreamUrl::is_url("udp://@:1234"));
        assert!(
            StreamUrl::is_url("ftp://host/a.mp4"),
            "refused by parse, not taken as a file"
        );
        assert!(!StreamUrl::is_url("recordings/cam1.mp4"));
        assert!(!StreamUrl::is_url("recordings/odd name://x.mp4"));
    }

    #[test]
    fn bad_urls_are_refused_with_the_reason() {
        for (url, why) in [
            ("rtsp:/127.0.0.1/cam", "not a URL"),
            ("ftp://host/cam", "unknown scheme"),
            ("rtsp:///cam", "no host"),
            ("rtsp://host:99999/cam", "port"),
            ("http://host/a b", "whitespace"),
        ] {
            let err = StreamUrl::parse(url).expect_err(url).to_string();
            assert!(err.contains(why), "{url}: {err}");
        }
        assert!(StreamUrl::parse("udp://@:1234").is_ok());
        assert!(StreamUrl::parse("rtsp://[::1]:8554/cam").is_ok());
    }

    #[test]
    fn passwords_never_reach_logs() {
        let url = StreamUrl::parse("rtsp://admin:s3cret@10.0.0.5:554/stream1").unwrap();
        assert_eq!(url.redacted(), "rtsp://admin:***@10.0.0.5:554/stream1");
        assert_eq!(url.as_str(), "rtsp://admin:s3cret@10.0.0.5:554/stream1");
        let err = StreamUrl::parse("ftp://admin:s3cret@host/x").unwrap_err();
        assert!(!err.to_string().contains("s3cret"), "{err}");
        assert_eq!(
            StreamUrl::parse("http://host/p?a@b").unwrap().redacted(),
            "http://host/p?a@b"
        );
    }

    #[test]
    fn an_unreachable_server_fails_within_the_open_timeout_naming_the_url() {
        // A port nothing listens on: the connection is refused at once.
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        drop(listener);
        let url = StreamUrl::parse(&format!("http://127.0.0.1:{port}/cam.ts")).unwrap();
        let params = StreamParams {
            open_timeout_s: 2.0,
            read_timeout_s: 2.0,
            ..StreamParams::default()
        };
        let started = std::time::Instant::now();
        let err = LiveStream::connect(&url, &params, "cam").expect_err("nothing listens");
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "{:?}",
            started.elapsed()
        );
        assert!(
            err.to_string().contains(&format!("127.0.0.1:{port}")),
            "{err}"
        );
    }

    #[test]
    fn bad_stream_parameters_are_refused() {
        let params = StreamParams {
            queue_frames: 0,
            ..StreamParams::default()
        };
        assert!(params.validate().is_err());
        let params = StreamParams {
            read_timeout_s: f64::NAN,
            ..StreamParams::default()
        };
        assert!(params.validate().is_err());
    }
}
