//! What a video container says about when it was recorded: the `creation_time` of an ISO
//! base media file (MP4, MOV, M4V, 3GP), read from its movie header box (`moov/mvhd`), which
//! counts seconds since 1904-01-01 UTC. Cameras and recorders write it when they close a
//! file; FFmpeg shows it as the `creation_time` tag.
//!
//! Only the boxes are walked (their headers read, their bodies skipped), so a file of any
//! length costs a few small reads.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use crate::error::{IngestError, Result};

/// Seconds from 1904-01-01 (the ISO base media epoch) to 1970-01-01.
const ISO_EPOCH_TO_UNIX_S: u64 = 2_082_844_800;

/// The recording's `creation_time`, Unix seconds: `Ok(None)` when the file is an ISO base
/// media file whose header leaves it unset (0); an error naming the file when it is not one
/// (AVI, Matroska, MPEG-TS carry no such header) or is cut before its movie header.
pub fn creation_time_unix_s(path: &Path) -> Result<Option<f64>> {
    let io = |source| IngestError::Io {
        path: path.to_path_buf(),
        source,
    };
    let bad = |reason: &str| IngestError::BadFile {
        path: path.to_path_buf(),
        reason: format!("creation_time: {reason}"),
    };
    let mut file = File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    let moov = find_box(&mut file, 0, len, b"moov")
        .map_err(io)?
        .ok_or_else(|| {
            bad("not an MP4/MOV file with a movie header (only those carry a creation time crosswatch reads; give the start times by --time-from-name or --times)")
        })?;
    let mvhd = find_box(&mut file, moov.0, moov.1, b"mvhd")
        .map_err(io)?
        .ok_or_else(|| bad("its movie box has no header (mvhd)"))?;
    file.seek(SeekFrom::Start(mvhd.0)).map_err(io)?;
    let mut head = [0u8; 12];
    file.read_exact(&mut head).map_err(io)?;
    let seconds = match head[0] {
        0 => u64::from(u32::from_be_bytes([head[4], head[5], head[6], head[7]])),
        1 => u64::from_be_bytes([
            head[4], head[5], head[6], head[7], head[8], head[9], head[10], head[11],
        ]),
        v => return Err(bad(&format!("movie header version {v} is unknown"))),
    };
    if seconds == 0 {
        return Ok(None);
    }
    let unix = seconds
        .checked_sub(ISO_EPOCH_TO_UNIX_S)
        .ok_or_else(|| bad("the creation time is before 1970"))?;
    Ok(Some(unix as f64))
}

/// The body (start, end) of the first box of `kind` among the boxes in `start..end`.
fn find_box(
    file: &mut File,
    start: u64,
    end: u64,
    kind: &[u8; 4],
) -> std::io::Result<Option<(u64, u64)>> {
    let mut at = start;
    while at + 8 <= end {
        file.seek(SeekFrom::Start(at))?;
        let mut header = [0u8; 8];
        file.read_exact(&mut header)?;
        let size32 = u32::from_be_bytes([header[0], header[1], header[2], header[3]]);
        let (body, size) = match size32 {
            0 => (at + 8, end - at), // to the end of the enclosing box
            1 => {
                let mut large = [0u8; 8];
                file.read_exact(&mut large)?;
                (at + 16, u64::from_be_bytes(large))
            }
            n => (at + 8, u64::from(n)),
        };
        if size < body - at || at + size > end {
            return Ok(None); // not a box structure (another container), or cut
        }
        if &header[4..8] == kind {
            return Ok(Some((body, at + size)));
        }
        at += size;
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn boxed(kind: &[u8; 4], body: &[u8]) -> Vec<u8> {
        let mut out = ((body.len() + 8) as u32).to_be_bytes().to_vec();
        out.extend_from_slice(kind);
        out.extend_from_slice(body);
        out
    }

    fn file_of(bytes: &[u8]) -> tempfile::NamedTempFile {
        let mut f = tempfile::NamedTempFile::new().unwrap();
        f.write_all(bytes).unwrap();
        f
    }

    #[test]
    fn reads_version_0_and_1_movie_headers() {
        // 2009-03-31T12:00:00Z = 1238500800 Unix.
        let iso = 1_238_500_800u64 + ISO_EPOCH_TO_UNIX_S;
        let mut v0 = vec![0u8, 0, 0, 0];
        v0.extend_from_slice(&(iso as u32).to_be_bytes());
        v0.extend_from_slice(&[0u8; 92]);
        let mut bytes = boxed(b"ftyp", b"isom\0\0\0\0");
        bytes.extend(boxed(b"free", &[0u8; 5]));
        bytes.extend(boxed(b"moov", &boxed(b"mvhd", &v0)));
        let f = file_of(&bytes);
        assert_eq!(
            creation_time_unix_s(f.path()).unwrap(),
            Some(1_238_500_800.0)
        );

        let mut v1 = vec![1u8, 0, 0, 0];
        v1.extend_from_slice(&iso.to_be_bytes());
        v1.extend_from_slice(&[0u8; 100]);
        let f = file_of(&boxed(b"moov", &boxed(b"mvhd", &v1)));
        assert_eq!(
            creation_time_unix_s(f.path()).unwrap(),
            Some(1_238_500_800.0)
        );
    }

    #[test]
    fn an_unset_time_is_none_and_another_container_is_an_error_naming_the_file() {
        let f = file_of(&boxed(b"moov", &boxed(b"mvhd", &[0u8; 100])));
        assert_eq!(creation_time_unix_s(f.path()).unwrap(), None);
        let f = file_of(b"RIFF\x10\0\0\0AVI LIST");
        let err = creation_time_unix_s(f.path()).unwrap_err().to_string();
        assert!(
            err.contains(&f.path().display().to_string()) && err.contains("--time-from-name"),
            "{err}"
        );
    }
}
