//! The neutral trajectory CSV: `track_id,class,t,x,y` (t in s, x and y in m on the
//! site's ground plane). The whole file is validated before anything is returned, so
//! a rejected file commits nothing.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crosswatch_schema::{GroundSample, ImportedTrack, RoadUserClass};

use crate::{IngestError, Result};

/// The columns a trajectory file must have (in any order; others are ignored).
pub const COLUMNS: [&str; 5] = ["track_id", "class", "t", "x", "y"];

/// A validated trajectory file.
#[derive(Debug, Clone)]
pub struct TrajectoryFile {
    pub path: PathBuf,
    /// sha256 of the file's bytes: the run's content hash.
    pub content_sha256: String,
    /// Tracks in order of first appearance, samples in time order.
    pub tracks: Vec<ImportedTrack>,
    pub rows: u64,
}

/// Reads and validates a trajectory CSV. `start_unix_s` is the Unix time of `t = 0`.
pub fn read_trajectory_csv(path: &Path, start_unix_s: f64) -> Result<TrajectoryFile> {
    let bytes = std::fs::read(path).map_err(|source| IngestError::Io {
        path: path.to_owned(),
        source,
    })?;
    let content_sha256 = crosswatch_schema::sha256_hex(&bytes);
    let tracks = parse(path, &bytes, start_unix_s)?;
    let rows = tracks.iter().map(|t| t.points.len() as u64).sum();
    Ok(TrajectoryFile {
        path: path.to_owned(),
        content_sha256,
        tracks,
        rows,
    })
}

/// Parses and validates the bytes of a trajectory CSV, as [`read_trajectory_csv`]
/// does for a file on disk; `name` is only used in error messages.
pub fn parse_trajectory_csv(
    name: &Path,
    bytes: &[u8],
    start_unix_s: f64,
) -> Result<Vec<ImportedTrack>> {
    parse(name, bytes, start_unix_s)
}

fn parse(path: &Path, bytes: &[u8], start_unix_s: f64) -> Result<Vec<ImportedTrack>> {
    let bad_file = |reason: String| IngestError::BadFile {
        path: path.to_owned(),
        reason,
    };
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let header = reader
        .headers()
        .map_err(|e| bad_file(format!("cannot read the header: {e}")))?
        .clone();
    let mut index = [0usize; 5];
    for (slot, name) in index.iter_mut().zip(COLUMNS) {
        *slot = header.iter().position(|h| h == name).ok_or_else(|| {
            bad_file(format!(
                "missing column {name:?} (header must name {}; found {:?})",
                COLUMNS.join(","),
                header.iter().collect::<Vec<_>>()
            ))
        })?;
    }
    let [i_track, i_class, i_t, i_x, i_y] = index;

    let mut tracks: Vec<ImportedTrack> = Vec::new();
    let mut by_id: HashMap<String, usize> = HashMap::new();
    for record in reader.records() {
        let record = record.map_err(|e| {
            let line = e.position().map(|p| p.line()).unwrap_or(0);
            IngestError::BadRow {
                path: path.to_owned(),
                line,
                reason: format!("unreadable row: {e}"),
            }
        })?;
        let line = record.position().map(|p| p.line()).unwrap_or(0);
        let bad = |reason: String| IngestError::BadRow {
            path: path.to_owned(),
            line,
            reason,
        };
        let field = |i: usize, name: &str| -> Result<&str> {
            match record.get(i) {
                Some(v) if !v.is_empty() => Ok(v),
                _ => Err(bad(format!("missing value for column {name:?}"))),
            }
        };
        let number = |i: usize, name: &str| -> Result<f64> {
            let text = field(i, name)?;
            let v: f64 = text
                .parse()
                .map_err(|_| bad(format!("column {name:?}: {text:?} is not a number")))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(bad(format!(
                    "column {name:?}: {text:?} is not a finite number"
                )))
            }
        };
        let track_id = field(i_track, "track_id")?;
        let class_text = field(i_class, "class")?;
        let class: RoadUserClass = class_text.parse().map_err(|_| {
            bad(format!(
                "unknown class {class_text:?} (expected pedestrian, cyclist, vehicle or heavy_vehicle)"
            ))
        })?;
        let t = number(i_t, "t")?;
        if let Some(problem) = crosswatch_schema::layout::utc_range_problem(start_unix_s + t) {
            return Err(bad(format!(
                "column \"t\": {t} s after the start is {problem}; check the unit and --start"
            )));
        }
        let sample = GroundSample {
            t_s: start_unix_s + t,
            x_m: number(i_x, "x")?,
            y_m: number(i_y, "y")?,
        };

        let slot = *by_id.entry(track_id.to_owned()).or_insert_with(|| {
            tracks.push(ImportedTrack {
                source_track_id: track_id.to_owned(),
                class,
                points: Vec::new(),
            });
            tracks.len() - 1
        });
        let track = &mut tracks[slot];
        if track.class != class {
            return Err(bad(format!(
                "track {track_id:?} changes class from {} to {class}",
                track.class
            )));
        }
        if let Some(last) = track.points.last() {
            if sample.t_s < last.t_s {
                return Err(bad(format!(
                    "time goes backwards in track {track_id:?}: t = {t} after t = {}",
                    last.t_s - start_unix_s
                )));
            }
            if sample.t_s == last.t_s {
                return Err(bad(format!("duplicate time t = {t} in track {track_id:?}")));
            }
        }
        track.points.push(sample);
    }
    if tracks.is_empty() {
        return Err(bad_file("no trajectory rows".into()));
    }
    Ok(tracks)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse_str(text: &str) -> Result<Vec<ImportedTrack>> {
        parse(Path::new("mem.csv"), text.as_bytes(), 0.0)
    }

    #[test]
    fn reads_tracks_in_any_column_order() {
        let tracks = parse_str(
            "class,track_id,t,x,y\npedestrian,1,0,0,0\nvehicle,2,0,5,5\npedestrian,1,0.5,1,0\n",
        )
        .unwrap();
        assert_eq!(tracks.len(), 2);
        assert_eq!(tracks[0].points.len(), 2);
        assert_eq!(tracks[1].class, RoadUserClass::Vehicle);
    }

    #[test]
    fn rejects_with_line_and_reason() {
        let cases = [
            (
                "track_id,class,t,x\n1,pedestrian,0,0\n",
                "missing column \"y\"",
            ),
            (
                "track_id,class,t,x,y\n1,pedestrian,0,0\n",
                "mem.csv:2: missing value for column \"y\"",
            ),
            (
                "track_id,class,t,x,y\n1,pedestrian,0,abc,0\n",
                "mem.csv:2: column \"x\": \"abc\" is not a number",
            ),
            (
                "track_id,class,t,x,y\n1,pedestrian,0,NaN,0\n",
                "not a finite number",
            ),
            (
                "track_id,class,t,x,y\n1,tram,0,0,0\n",
                "mem.csv:2: unknown class \"tram\"",
            ),
            (
                "track_id,class,t,x,y\n1,pedestrian,1,0,0\n2,vehicle,0,0,0\n1,pedestrian,0.5,0,0\n",
                "mem.csv:4: time goes backwards",
            ),
            (
                "track_id,class,t,x,y\n1,pedestrian,1,0,0\n1,pedestrian,1,0,0\n",
                "duplicate time",
            ),
            (
                "track_id,class,t,x,y\n1,pedestrian,1,0,0\n1,cyclist,2,0,0\n",
                "changes class",
            ),
            ("track_id,class,t,x,y\n", "no trajectory rows"),
        ];
        for (text, want) in cases {
            let err = parse_str(text).unwrap_err().to_string();
            assert!(
                err.contains(want),
                "{text:?}: {err:?} should contain {want:?}"
            );
            assert!(err.starts_with("mem.csv"), "error names the file: {err}");
        }
    }
}
