//! Video decoding: a file in, BGR frames with timestamps out.
//!
//! [`VideoSource`] wraps an OpenCV `VideoCapture` using the FFmpeg backend. Opening a source
//! decodes the first frame straight away, so a file that does not exist, cannot be opened or
//! yields no frames (zero-length, corrupt) fails in [`VideoSource::open`] with an error naming
//! it, never later in the middle of a pipeline.
//!
//! Decoding is synchronous: [`VideoSource::next_frame`] decodes one frame on the caller's thread.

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
        Ok(Some(Frame {
            index,
            t_s: self.timestamp_s(index),
            image,
        }))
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
