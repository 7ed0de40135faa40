//! Video decoding: a file in, BGR frames with timestamps out.
//!
//! [`VideoSource`] wraps an OpenCV `VideoCapture` using the FFmpeg backend. Opening a source
//! decodes the first frame straight away, so a file that does not exist, cannot be opened or
//! yields no frames (zero-length, corrupt) fails in [`VideoSource::open`] with an error naming
//! it, never later in the middle of a pipeline.
//!
//! Decoding is synchronous: [`VideoSource::next_frame`] decodes one frame on the caller's thread.
//!
//! **Decode health.** OpenCV ends a stream the same way at its true end and at a point where
//! the file is cut or damaged, and a container's frame count is only its header's claim (an
//! MP4 cut from a stream announces the pre-roll frames before its edit list, which no decoder
//! shows). A source therefore keeps the evidence — frames decoded, timestamps it had to
//! repair — and [`judge`] decides at the end, counting the file's packets (demuxed, not
//! decoded: [`count_packets`]) only when the decoded frames fall short of the header:
//! packets missing means the file is truncated or damaged; packets all present means the
//! header overcounts what a decoder shows.

use std::path::{Path, PathBuf};

use opencv::core::{Mat, MatTraitConst};
use opencv::videoio::{self, VideoCapture, VideoCaptureTrait, VideoCaptureTraitConst};

use crate::error::{IngestError, Result};

/// One decoded video frame.
#[derive(Debug)]
pub struct Frame {
    /// Position in the stream, counting from 0.
    pub index: u64,
    /// Presentation time in seconds from the start of the stream: the container's timestamp
    /// (`CAP_PROP_POS_MSEC` / 1000) when it gives one, otherwise `index / fps`.
    pub t_s: f64,
    /// The picture, 8-bit BGR (`CV_8UC3`).
    pub image: Mat,
}

/// A video file opened for sequential decoding.
///
/// Iterating a `VideoSource` yields `Result<Frame>` until the end of the stream; it ends after
/// the first error.
pub struct VideoSource {
    path: PathBuf,
    capture: VideoCapture,
    fps: f64,
    width_px: u32,
    height_px: u32,
    frame_count: Option<u64>,
    /// The first frame, decoded by `open` to prove the file is decodable, not yet handed out.
    pending: Option<Frame>,
    /// Index of the next frame `decode` will produce.
    next_index: u64,
    /// Timestamp of the last frame decoded, seconds.
    last_t_s: Option<f64>,
    /// Frames whose container timestamp did not increase, re-timed one frame period after
    /// the previous frame.
    timestamps_repaired: u64,
    finished: bool,
}

impl std::fmt::Debug for VideoSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoSource")
            .field("path", &self.path)
            .field("fps", &self.fps)
            .field("width_px", &self.width_px)
            .field("height_px", &self.height_px)
            .field("frame_count", &self.frame_count)
            .field("next_index", &self.next_index)
            .finish_non_exhaustive()
    }
}

impl VideoSource {
    /// Opens `path` with OpenCV's FFmpeg backend and decodes its first frame.
    ///
    /// Fails with [`IngestError::Io`] when the file cannot be found or read, and with
    /// [`IngestError::Video`] when it is empty, is not a video FFmpeg can open, yields no
    /// frame, or its container reports no frame rate. Every error names `path`.
    pub fn open(path: &Path) -> Result<VideoSource> {
        let metadata = std::fs::metadata(path).map_err(|source| IngestError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        if !metadata.is_file() {
            return Err(video_error(path, "not a regular file"));
        }
        if metadata.len() == 0 {
            return Err(video_error(path, "file is empty (0 bytes)"));
        }
        let path_str = path
            .to_str()
            .ok_or_else(|| video_error(path, "path is not valid UTF-8 (OpenCV needs UTF-8)"))?;

        let capture = VideoCapture::from_file(path_str, videoio::CAP_FFMPEG)
            .map_err(|e| video_error(path, format!("FFmpeg backend failed to open it: {e}")))?;
        let is_opened = capture
            .is_opened()
            .map_err(|e| video_error(path, format!("FFmpeg backend failed to open it: {e}")))?;
        if !is_opened {
            return Err(video_error(
                path,
                "FFmpeg backend cannot open it (not a video, unsupported codec or corrupt)",
            ));
        }

        let fps = capture
            .get(videoio::CAP_PROP_FPS)
            .map_err(|e| video_error(path, format!("cannot read the frame rate: {e}")))?;
        if !(fps.is_finite() && fps > 0.0) {
            return Err(video_error(path, "the container reports no frame rate"));
        }
        let frame_count = capture
            .get(videoio::CAP_PROP_FRAME_COUNT)
            .ok()
            .filter(|n| n.is_finite() && *n >= 1.0)
            .map(|n| n.round() as u64);

        let mut source = VideoSource {
            path: path.to_path_buf(),
            capture,
            fps,
            width_px: 0,
            height_px: 0,
            frame_count,
            pending: None,
            next_index: 0,
            last_t_s: None,
            timestamps_repaired: 0,
            finished: false,
        };
        let first = source
            .decode()?
            .ok_or_else(|| video_error(path, "no frame could be decoded (empty or corrupt)"))?;
        let size = first
            .image
            .size()
            .map_err(|e| video_error(path, e.to_string()))?;
        source.width_px = u32::try_from(size.width)
            .map_err(|_| video_error(path, "first frame has a negative width"))?;
        source.height_px = u32::try_from(size.height)
            .map_err(|_| video_error(path, "first frame has a negative height"))?;
        source.pending = Some(first);
        Ok(source)
    }

    /// The file this source decodes.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Nominal frame rate from the container, frames per second (always finite and > 0).
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// Width of the decoded frames in pixels (that of the first frame).
    pub fn width_px(&self) -> u32 {
        self.width_px
    }

    /// Height of the decoded frames in pixels (that of the first frame).
    pub fn height_px(&self) -> u32 {
        self.height_px
    }

    /// Number of frames the container claims to hold, if it says. An estimate for some
    /// formats: iterate to the end for the true count.
    pub fn frame_count(&self) -> Option<u64> {
        self.frame_count
    }

    /// Returns the next frame, or `Ok(None)` at the end of the stream.
    ///
    /// OpenCV does not distinguish a decode failure in mid-stream from the end of the stream;
    /// both end it.
    pub fn next_frame(&mut self) -> Result<Option<Frame>> {
        if let Some(frame) = self.pending.take() {
            return Ok(Some(frame));
        }
        self.decode()
    }

    /// Decodes one frame from the capture.
    fn decode(&mut self) -> Result<Option<Frame>> {
        if self.finished {
            return Ok(None);
        }
        let mut image = Mat::default();
        let got_frame = self
            .capture
            .read(&mut image)
            .map_err(|e| self.error(format!("decoding frame {}: {e}", self.next_index)))?;
        if !got_frame || image.empty() {
            self.finished = true;
            return Ok(None);
        }
        let index = self.next_index;
        self.next_index += 1;
        let mut t_s = self.timestamp_s(index);
        if let Some(last_t_s) = self.last_t_s
            && t_s <= last_t_s
        {
            // A timestamp going backwards (or standing still) would give the trackers a
            // non-positive time step: re-time the frame and count it.
            self.timestamps_repaired += 1;
            t_s = last_t_s + 1.0 / self.fps;
        }
        self.last_t_s = Some(t_s);
        Ok(Some(Frame { index, t_s, image }))
    }

    /// Timestamp of the frame just read: the container's, or `index / fps` when the container
    /// gives none (0 after the first frame, negative or not finite).
    fn timestamp_s(&self, index: u64) -> f64 {
        let from_index_s = index as f64 / self.fps;
        match self.capture.get(videoio::CAP_PROP_POS_MSEC) {
            Ok(pos_ms) if pos_ms.is_finite() && (pos_ms > 0.0 || (index == 0 && pos_ms == 0.0)) => {
                pos_ms / 1000.0
            }
            _ => from_index_s,
        }
    }

    /// Frames decoded so far (those handed out and the one `open` holds).
    pub fn frames_decoded(&self) -> u64 {
        self.next_index
    }

    /// Frames whose container timestamp went backwards or stood still, and were re-timed.
    pub fn timestamps_repaired(&self) -> u64 {
        self.timestamps_repaired
    }

    fn error(&self, reason: impl Into<String>) -> IngestError {
        video_error(&self.path, reason)
    }
}

impl Iterator for VideoSource {
    type Item = Result<Frame>;

    fn next(&mut self) -> Option<Self::Item> {
        match self.next_frame() {
            Ok(frame) => frame.map(Ok),
            Err(e) => {
                self.finished = true;
                Some(Err(e))
            }
        }
    }
}

/// The packets of `path`'s video stream, demuxed and not decoded (OpenCV's raw mode): how
/// many frames the file really holds, whatever its header says. `None` when this OpenCV
/// build has no raw mode. Reads the whole file, at the speed of the disk.
pub fn count_packets(path: &Path) -> Result<Option<u64>> {
    let path_str = path
        .to_str()
        .ok_or_else(|| video_error(path, "path is not valid UTF-8 (OpenCV needs UTF-8)"))?;
    let mut capture = VideoCapture::from_file(path_str, videoio::CAP_FFMPEG)
        .map_err(|e| video_error(path, format!("FFmpeg backend failed to open it: {e}")))?;
    if !capture.is_opened().unwrap_or(false) {
        return Err(video_error(path, "FFmpeg backend cannot open it again"));
    }
    // Raw mode (-1) must be set before the first grab; a build without it refuses.
    if !capture.set(videoio::CAP_PROP_FORMAT, -1.0).unwrap_or(false) {
        return Ok(None);
    }
    let mut packets = 0u64;
    while capture
        .grab()
        .map_err(|e| video_error(path, format!("demuxing packet {packets}: {e}")))?
    {
        packets += 1;
    }
    Ok(Some(packets))
}

/// How a decoded stream ended, judged from its evidence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DecodeVerdict {
    /// The decoded frames are what the header announces (within its slack), or it
    /// announces nothing.
    Whole,
    /// Fewer frames decoded than the header announces, but the file holds all the packets
    /// the header counts: the header's count is not what a decoder shows (edit-list
    /// pre-roll, an estimate from the duration).
    HeaderEstimate,
    /// Fewer packets than the header announces: the file is cut short or damaged.
    Truncated,
    /// Decoding stopped before the end of the stream (`--max-frames`): nothing to judge.
    Stopped,
}

/// The evidence of one decode, recorded with its run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DecodeHealth {
    /// Frames the container's header announces, if it says.
    pub frames_announced: Option<u64>,
    /// Frames decoded from the stream (before start-frame skipping and decimation).
    pub frames_decoded: u64,
    /// Packets of the video stream the file holds, counted only when the decoded frames
    /// fall short of the header.
    pub packets_demuxed: Option<u64>,
    /// Frames whose timestamp went backwards or stood still, re-timed.
    pub timestamps_repaired: u64,
    pub verdict: DecodeVerdict,
}

/// The slack a header's count gets: 1 %, at least one frame (containers that derive the
/// count from the duration round it).
fn header_slack(announced: u64) -> u64 {
    (announced / 100).max(1)
}

/// Whether a stream that reached its end after `decoded` frames is whole, judged against the
/// header's `announced` count and, when the two disagree, the `packets` the file holds
/// (`count` is called only then).
pub fn judge(
    announced: Option<u64>,
    decoded: u64,
    count: impl FnOnce() -> Result<Option<u64>>,
) -> Result<(DecodeVerdict, Option<u64>)> {
    let Some(announced) = announced else {
        return Ok((DecodeVerdict::Whole, None));
    };
    let slack = header_slack(announced);
    if decoded + slack >= announced {
        return Ok((DecodeVerdict::Whole, None));
    }
    let packets = count()?;
    let verdict = match packets {
        Some(p) if p + slack >= announced => DecodeVerdict::HeaderEstimate,
        _ => DecodeVerdict::Truncated,
    };
    Ok((verdict, packets))
}

impl DecodeHealth {
    /// `Ok` unless the verdict is [`DecodeVerdict::Truncated`]: then an error naming `path`
    /// with the counts.
    pub fn check(&self, path: &Path) -> Result<()> {
        if self.verdict != DecodeVerdict::Truncated {
            return Ok(());
        }
        let announced = self.frames_announced.unwrap_or(0);
        let holds = match self.packets_demuxed {
            Some(p) => format!("the file holds {p} of them"),
            None => "this OpenCV cannot count the file's packets".to_string(),
        };
        Err(video_error(
            path,
            format!(
                "decoded {} of the {announced} frames its container announces and {holds} (truncated or corrupt)",
                self.frames_decoded
            ),
        ))
    }
}

fn video_error(path: &Path, reason: impl Into<String>) -> IngestError {
    IngestError::Video {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

impl Frame {
    /// The frame in grey, row-major bytes (`width × height`): what fusion's template
    /// search reads.
    pub fn grey_bytes(&self) -> Result<Vec<u8>> {
        use opencv::core::MatTraitConstManual;
        use opencv::imgproc;
        let mut grey = Mat::default();
        imgproc::cvt_color_def(&self.image, &mut grey, imgproc::COLOR_BGR2GRAY)?;
        let grey = if grey.is_continuous() {
            grey
        } else {
            grey.try_clone()?
        };
        Ok(grey.data_bytes()?.to_vec())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn never() -> Result<Option<u64>> {
        panic!("packets are counted only when the frames fall short")
    }

    #[test]
    fn a_stream_that_decodes_what_its_header_announces_is_whole_without_counting() {
        assert_eq!(
            judge(Some(795), 795, never).unwrap(),
            (DecodeVerdict::Whole, None)
        );
        // 1 % slack for headers that estimate from the duration.
        assert_eq!(
            judge(Some(795), 788, never).unwrap().0,
            DecodeVerdict::Whole
        );
        assert_eq!(judge(None, 3, never).unwrap().0, DecodeVerdict::Whole);
    }

    #[test]
    fn a_short_decode_is_a_header_estimate_when_every_packet_is_there() {
        // An MP4 cut from a stream: 152 packets announced and present, 127 shown.
        assert_eq!(
            judge(Some(152), 127, || Ok(Some(152))).unwrap(),
            (DecodeVerdict::HeaderEstimate, Some(152))
        );
    }

    #[test]
    fn a_short_decode_with_packets_missing_or_uncountable_is_truncated() {
        assert_eq!(
            judge(Some(795), 314, || Ok(Some(314))).unwrap(),
            (DecodeVerdict::Truncated, Some(314))
        );
        assert_eq!(
            judge(Some(795), 314, || Ok(None)).unwrap().0,
            DecodeVerdict::Truncated
        );
        let health = DecodeHealth {
            frames_announced: Some(795),
            frames_decoded: 314,
            packets_demuxed: Some(314),
            timestamps_repaired: 0,
            verdict: DecodeVerdict::Truncated,
        };
        let message = health
            .check(Path::new("/v/cut.avi"))
            .unwrap_err()
            .to_string();
        assert!(
            message.contains("/v/cut.avi")
                && message.contains("decoded 314 of the 795")
                && message.contains("truncated or corrupt"),
            "{message}"
        );
    }
}
