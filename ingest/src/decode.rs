//! Threaded decoding: a [`VideoSource`] decoded on its own named thread into a bounded channel,
//! with an optional start frame, decimation to a target rate and a frame-rate override.
//!
//! [`DecodedStream::spawn`] opens the file on the caller's thread (so a missing or corrupt file
//! fails there, naming it), then moves the source to a thread named `decode:<file name>` that
//! sends frames into a [`std::sync::mpsc::sync_channel`] of `channel_capacity` frames. Decoding
//! thus overlaps with whatever the consumer does (detection, tracking), and the bounded channel
//! keeps at most `channel_capacity` decoded frames (≈ 1.3 MB each at 768 × 576) in memory.
//!
//! - **Start frame**: frames before `start_frame` are decoded and dropped, not seeked over:
//!   seeking (`CAP_PROP_POS_FRAMES`) is not frame-exact for every codec (MS-MPEG4 AVI seeks to
//!   key frames), and indices and timestamps must not depend on it. The cost is one decode per
//!   skipped frame (≈ 2–4 ms at 768 × 576).
//! - **Frame-rate override**: `fps_override` replaces the container's rate for timestamps
//!   (t_s = index / fps_override) and as the source rate for decimation. PETS 2009's AVI header
//!   says 10 fps; it was recorded at about 7.
//! - **Decimation**: with source rate R and `target_fps` T < R, the frame at position
//!   n = index − start_frame is kept when ⌊n·T/R⌋ > ⌊(n − 1)·T/R⌋ (n = 0 is always kept), so the
//!   output rate is T on average and the kept frames are as evenly spread as whole frames allow:
//!   25 → 10 fps keeps frames 0, 3, 5, 8, 10, …; 10 → 5 keeps every other frame. A target at or
//!   above R keeps every frame. Kept frames keep their original index and timestamp.
//!
//! Errors on the decode thread (a decode failure, a frame whose size differs from the first
//! frame's: [`IngestError::FrameSizeChanged`] naming the file and frame) are sent to the consumer
//! as the stream's last item; a panic of the thread becomes [`IngestError::DecodeThread`].

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use opencv::core::MatTraitConst;
use serde::{Deserialize, Serialize};

use crate::error::{IngestError, Result};
use crate::video::{DecodeHealth, DecodeVerdict, Frame, VideoSource, count_packets, judge};

/// How a video is decoded: where to start, which frames to keep, how to time them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DecodeParams {
    /// Index (from 0) of the first frame delivered; earlier frames are decoded and dropped.
    pub start_frame: u64,
    /// Keep frames so that the output rate is about this many frames per second (of the source
    /// rate after `fps_override`); `None` keeps every frame.
    pub target_fps: Option<f64>,
    /// The true frame rate when the container's is wrong: timestamps become index / this, and
    /// decimation uses it as the source rate. `None` trusts the container.
    pub fps_override: Option<f64>,
    /// Capacity of the channel between the decode thread and the consumer, frames (≥ 1).
    pub channel_capacity: usize,
}

impl Default for DecodeParams {
    fn default() -> Self {
        DecodeParams {
            start_frame: 0,
            target_fps: None,
            fps_override: None,
            channel_capacity: 8,
        }
    }
}

impl DecodeParams {
    /// Checks the ranges: rates finite and > 0, capacity ≥ 1.
    pub fn validate(&self) -> Result<()> {
        for (name, value) in [
            ("target_fps", self.target_fps),
            ("fps_override", self.fps_override),
        ] {
            if let Some(v) = value
                && !(v.is_finite() && v > 0.0)
            {
                return Err(IngestError::InvalidParams(format!(
                    "decode.{name} = {v} must be finite and > 0"
                )));
            }
        }
        if self.channel_capacity == 0 {
            return Err(IngestError::InvalidParams(
                "decode.channel_capacity must be at least 1".to_string(),
            ));
        }
        Ok(())
    }
}

/// Decides which frames a decimation to `target_fps` keeps. Positions count from the first
/// delivered frame (the start frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decimator {
    /// Kept frames per source frame, in (0, 1]; 1 keeps all.
    ratio: f64,
}

impl Decimator {
    /// A decimator from `source_fps` to `target_fps` (`None`: keep all).
    pub fn new(source_fps: f64, target_fps: Option<f64>) -> Decimator {
        let ratio = match target_fps {
            Some(t) if source_fps > 0.0 && t < source_fps => t / source_fps,
            _ => 1.0,
        };
        Decimator { ratio }
    }

    /// Whether the frame at `position` (0 = the first delivered frame) is kept.
    pub fn keeps(&self, position: u64) -> bool {
        if position == 0 || self.ratio >= 1.0 {
            return true;
        }
        // A small epsilon so that exact ratios (10 → 5 fps) do not fall to rounding.
        let slot = |n: u64| (n as f64 * self.ratio + 1e-9).floor();
        slot(position) > slot(position - 1)
    }
}

/// Frames of one video decoded on a background thread. Iterate it (or call [`Self::recv`]) for
/// `Result<Frame>`; after an error the stream ends. Dropping it stops the thread.
pub struct DecodedStream {
    path: PathBuf,
    source_fps: f64,
    container_fps: f64,
    width_px: u32,
    height_px: u32,
    frame_count: Option<u64>,
    counters: Arc<DecodeCounters>,
    receiver: Option<Receiver<Result<Frame>>>,
    handle: Option<JoinHandle<()>>,
    finished: bool,
    /// The stream ended at the source's end (not at an error or a panic).
    reached_end: bool,
}

/// What the decode thread has seen, for [`DecodedStream::finish`].
#[derive(Debug, Default)]
struct DecodeCounters {
    frames_decoded: AtomicU64,
    timestamps_repaired: AtomicU64,
}

impl std::fmt::Debug for DecodedStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DecodedStream")
            .field("path", &self.path)
            .field("source_fps", &self.source_fps)
            .field("width_px", &self.width_px)
            .field("height_px", &self.height_px)
            .finish_non_exhaustive()
    }
}

impl DecodedStream {
    /// Opens `path` (errors naming it come from here) and starts its decode thread.
    pub fn spawn(path: &Path, params: &DecodeParams) -> Result<DecodedStream> {
        params.validate()?;
        let source = VideoSource::open(path)?;
        let container_fps = source.fps();
        let source_fps = params.fps_override.unwrap_or(container_fps);
        let (width_px, height_px) = (source.width_px(), source.height_px());
        let frame_count = source.frame_count();
        let (sender, receiver) = sync_channel(params.channel_capacity);
        let counters = Arc::new(DecodeCounters::default());
        let name = format!(
            "decode:{}",
            path.file_name()
                .map_or_else(|| path.to_string_lossy(), |n| n.to_string_lossy())
        );
        let job = DecodeJob {
            source,
            start_frame: params.start_frame,
            fps_override: params.fps_override,
            decimator: Decimator::new(source_fps, params.target_fps),
            width_px,
            height_px,
            counters: Arc::clone(&counters),
        };
        let handle = std::thread::Builder::new()
            .name(name)
            .spawn(move || job.run(&sender))
            .map_err(|e| IngestError::DecodeThread {
                path: path.to_path_buf(),
                reason: format!("cannot start: {e}"),
            })?;
        Ok(DecodedStream {
            path: path.to_path_buf(),
            source_fps,
            container_fps,
            width_px,
            height_px,
            frame_count,
            counters,
            receiver: Some(receiver),
            handle: Some(handle),
            finished: false,
            reached_end: false,
        })
    }

    /// The file being decoded.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The source rate used for timestamps and decimation: the override, else the container's.
    pub fn source_fps(&self) -> f64 {
        self.source_fps
    }

    /// The rate the container claims.
    pub fn container_fps(&self) -> f64 {
        self.container_fps
    }

    /// Frame width, pixels (every frame has it, or the stream fails).
    pub fn width_px(&self) -> u32 {
        self.width_px
    }

    /// Frame height, pixels.
    pub fn height_px(&self) -> u32 {
        self.height_px
    }

    /// Frames the container claims to hold (before start frame and decimation), if it says.
    pub fn frame_count(&self) -> Option<u64> {
        self.frame_count
    }

    /// The next kept frame, `Ok(None)` at the end of the stream, or the decode thread's error.
    pub fn recv(&mut self) -> Result<Option<Frame>> {
        if self.finished {
            return Ok(None);
        }
        let received = match &self.receiver {
            Some(receiver) => receiver.recv().ok(),
            None => None,
        };
        match received {
            Some(Ok(frame)) => Ok(Some(frame)),
            Some(Err(e)) => {
                self.finished = true;
                Err(e)
            }
            None => {
                // The sender is gone: normal end, or a panic of the thread.
                self.finished = true;
                match self.handle.take().map(JoinHandle::join) {
                    Some(Err(_)) => Err(IngestError::DecodeThread {
                        path: self.path.clone(),
                        reason: "the thread panicked".to_string(),
                    }),
                    _ => {
                        self.reached_end = true;
                        Ok(None)
                    }
                }
            }
        }
    }
}

impl DecodedStream {
    /// The decode's evidence and its verdict. After [`Self::recv`] returned `Ok(None)` (the
    /// end of the stream) this judges it, counting the file's packets when the frames fall
    /// short of the header (see [`crate::video`]); before, it reports
    /// [`DecodeVerdict::Stopped`]. Call [`DecodeHealth::check`] to fail a truncated one.
    pub fn finish(&mut self) -> Result<DecodeHealth> {
        let frames_decoded = self.counters.frames_decoded.load(Ordering::Acquire);
        let timestamps_repaired = self.counters.timestamps_repaired.load(Ordering::Acquire);
        let (verdict, packets_demuxed) = if self.reached_end {
            judge(self.frame_count, frames_decoded, || {
                count_packets(&self.path)
            })?
        } else {
            (DecodeVerdict::Stopped, None)
        };
        Ok(DecodeHealth {
            frames_announced: self.frame_count,
            frames_decoded,
            packets_demuxed,
            timestamps_repaired,
            verdict,
        })
    }
}

impl Iterator for DecodedStream {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Self::Item> {
        self.recv().transpose()
    }
}

impl Drop for DecodedStream {
    fn drop(&mut self) {
        // Dropping the receiver makes the thread's next (or pending) send fail, so it stops.
        self.receiver = None;
        if let Some(handle) = self.handle.take() {
            let _ = handle.join();
        }
    }
}

/// What the decode thread owns.
struct DecodeJob {
    source: VideoSource,
    start_frame: u64,
    fps_override: Option<f64>,
    decimator: Decimator,
    width_px: u32,
    height_px: u32,
    counters: Arc<DecodeCounters>,
}

impl DecodeJob {
    fn run(mut self, sender: &SyncSender<Result<Frame>>) {
        loop {
            let next = self.source.next_frame();
            self.counters
                .frames_decoded
                .store(self.source.frames_decoded(), Ordering::Release);
            self.counters
                .timestamps_repaired
                .store(self.source.timestamps_repaired(), Ordering::Release);
            let item = match next {
                Ok(None) => return,
                Ok(Some(frame)) => {
                    if frame.index < self.start_frame
                        || !self.decimator.keeps(frame.index - self.start_frame)
                    {
                        continue;
                    }
                    self.check_and_time(frame)
                }
                Err(e) => Err(e),
            };
            let failed = item.is_err();
            if sender.send(item).is_err() || failed {
                return; // the consumer is gone, or the stream ends with its error
            }
        }
    }

    fn check_and_time(&self, frame: Frame) -> Result<Frame> {
        check_frame(
            self.source.path(),
            (self.width_px, self.height_px),
            self.fps_override,
            frame,
        )
    }
}

/// Checks that `frame` is `expected` (width, height) pixels and applies the rate override to its
/// timestamp. Errors name `path` and the frame.
fn check_frame(
    path: &Path,
    expected: (u32, u32),
    fps_override: Option<f64>,
    mut frame: Frame,
) -> Result<Frame> {
    let size = frame.image.size().map_err(|e| IngestError::Video {
        path: path.to_path_buf(),
        reason: format!("frame {}: {e}", frame.index),
    })?;
    let got = (size.width.max(0) as u32, size.height.max(0) as u32);
    if got != expected {
        return Err(IngestError::FrameSizeChanged {
            path: path.to_path_buf(),
            frame: frame.index,
            width_px: expected.0,
            height_px: expected.1,
            got_width_px: got.0,
            got_height_px: got.1,
        });
    }
    if let Some(fps) = fps_override {
        frame.t_s = frame.index as f64 / fps;
    }
    Ok(frame)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kept(source: f64, target: Option<f64>, n: u64) -> Vec<u64> {
        let d = Decimator::new(source, target);
        (0..n).filter(|&i| d.keeps(i)).collect()
    }

    #[test]
    fn decimation_25_to_10_keeps_two_of_five() {
        assert_eq!(kept(25.0, Some(10.0), 11), vec![0, 3, 5, 8, 10]);
        assert_eq!(kept(25.0, Some(10.0), 250).len(), 100);
    }

    #[test]
    fn decimation_10_to_5_keeps_every_other_frame() {
        assert_eq!(kept(10.0, Some(5.0), 10), vec![0, 2, 4, 6, 8]);
    }

    #[test]
    fn no_or_higher_target_keeps_everything() {
        assert_eq!(kept(10.0, None, 5), vec![0, 1, 2, 3, 4]);
        assert_eq!(kept(10.0, Some(30.0), 5), vec![0, 1, 2, 3, 4]);
    }

    #[test]
    fn a_frame_of_another_size_is_an_error_naming_file_and_frame() {
        use opencv::core::{CV_8UC3, Mat, Scalar};
        let image = Mat::new_rows_cols_with_default(240, 320, CV_8UC3, Scalar::all(0.0)).unwrap();
        let frame = Frame {
            index: 17,
            t_s: 1.7,
            image,
        };
        let path = Path::new("/videos/cam1.avi");
        let err = check_frame(path, (768, 576), None, frame).expect_err("size changed");
        let message = err.to_string();
        assert!(
            matches!(err, IngestError::FrameSizeChanged { frame: 17, .. }),
            "{err:?}"
        );
        assert!(
            message.contains("/videos/cam1.avi") && message.contains("frame 17"),
            "{message}"
        );
    }

    #[test]
    fn the_rate_override_retimes_frames() {
        use opencv::core::{CV_8UC3, Mat, Scalar};
        let image = Mat::new_rows_cols_with_default(4, 6, CV_8UC3, Scalar::all(0.0)).unwrap();
        let frame = Frame {
            index: 14,
            t_s: 1.4,
            image,
        };
        let frame = check_frame(Path::new("x.avi"), (6, 4), Some(7.0), frame).unwrap();
        assert!((frame.t_s - 2.0).abs() < 1e-12, "{}", frame.t_s);
    }

    #[test]
    fn bad_rates_are_rejected() {
        let params = DecodeParams {
            target_fps: Some(0.0),
            ..DecodeParams::default()
        };
        assert!(matches!(
            params.validate(),
            Err(IngestError::InvalidParams(_))
        ));
    }
}
