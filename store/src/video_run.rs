//! Video runs: appended in checkpointed batches, resumable after a crash.
//!
//! Each batch (frames, raw and refined detections, track points, world points) is
//! one transaction that also appends its `run_checkpoints` row, so the newest
//! checkpoint says exactly which frames are in the log. A batch that does not
//! start after the newest checkpoint is refused: a resumed ingest cannot duplicate.

use std::collections::HashMap;

use crosswatch_schema::{NewRun, VideoBatch, layout};
use rusqlite::{OptionalExtension, TransactionBehavior, params};

use crate::{NOW, Result, Store, StoreError, sql_error};

/// Where a run stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunState {
    /// Just appended: nothing of it is in the log yet.
    New { run_id: i64 },
    /// Started before and not completed: resume after `last_frame_index`
    /// (None: no batch was committed).
    Incomplete {
        run_id: i64,
        last_frame_index: Option<u64>,
        batches: u64,
    },
    /// Completed: ingesting it again adds nothing.
    Completed { run_id: i64 },
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunOutcome {
    Completed,
    Failed,
}

/// What one batch appended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BatchCounts {
    pub frames: u64,
    pub detections: u64,
    pub track_points: u64,
    pub world_points: u64,
}

impl Store {
    /// Appends the run if its key is new; otherwise says how far it got.
    ///
    /// `build_json` names the build making the run (software versions, model hash):
    /// it is logged with a new run, and an incomplete run is resumed only by the same
    /// build — otherwise [`StoreError::BuildChanged`], and nothing is logged.
    pub fn begin_run(&mut self, run: &NewRun, build_json: &str) -> Result<RunState> {
        // A site or camera that cannot name a partition would fail every later seal.
        layout::validate_site_name(&run.site)?;
        layout::camera_partition(run.camera.as_deref())?;
        let run_key = run.run_key();
        let log_path = self.log_path().to_owned();
        let sql = sql_error(&log_path);
        let tx = self
            .conn_mut()
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&sql)?;
        let existing = crate::find_run(&tx, &run_key).map_err(&sql)?;
        let state = match existing {
            None => {
                let run_id = crate::insert_run(&tx, run, &run_key).map_err(&sql)?;
                tx.execute(
                    "INSERT INTO run_builds (run_id, build_json) VALUES (?1, ?2)",
                    params![run_id, build_json],
                )
                .map_err(&sql)?;
                RunState::New { run_id }
            }
            Some(run_id) => {
                let completed: bool = tx
                    .query_row(
                        "SELECT count(*) > 0 FROM run_outcomes WHERE run_id = ?1 AND outcome = 'completed'",
                        [run_id],
                        |r| r.get(0),
                    )
                    .map_err(&sql)?;
                let began: Option<String> = tx
                    .query_row(
                        "SELECT build_json FROM run_builds WHERE run_id = ?1",
                        [run_id],
                        |r| r.get(0),
                    )
                    .optional()
                    .map_err(&sql)?;
                if completed {
                    RunState::Completed { run_id }
                } else if let Some(began) = began.filter(|b| b != build_json) {
                    return Err(StoreError::BuildChanged {
                        path: log_path,
                        run_id,
                        began,
                        now: build_json.to_owned(),
                    });
                } else {
                    let (batches, last): (i64, Option<i64>) = tx
                        .query_row(
                            "SELECT count(*), max(last_frame_index) FROM run_checkpoints WHERE run_id = ?1",
                            [run_id],
                            |r| Ok((r.get(0)?, r.get(1)?)),
                        )
                        .map_err(&sql)?;
                    RunState::Incomplete {
                        run_id,
                        last_frame_index: last.map(|v| v as u64),
                        batches: batches as u64,
                    }
                }
            }
        };
        crate::failpoint::hit("commit.run")?;
        tx.commit().map_err(&sql)?;
        Ok(state)
    }

    /// Appends one batch of a video run and its checkpoint, atomically.
    pub fn append_video_batch(&mut self, run_id: i64, batch: &VideoBatch) -> Result<BatchCounts> {
        let (Some(first), Some(last)) = (
            batch.frames.iter().map(|f| f.frame_index).min(),
            batch.frames.iter().map(|f| f.frame_index).max(),
        ) else {
            return Ok(BatchCounts::default());
        };
        let sql = sql_error(self.log_path());
        let tx = self
            .conn_mut()
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&sql)?;
        let (batches, checkpoint): (i64, Option<i64>) = tx
            .query_row(
                "SELECT count(*), max(last_frame_index) FROM run_checkpoints WHERE run_id = ?1",
                [run_id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .map_err(&sql)?;
        if let Some(done) = checkpoint
            && first as i64 <= done
        {
            return Err(StoreError::Internal(format!(
                "run {run_id}: batch starts at frame {first}, but frames up to {done} are already committed"
            )));
        }
        let mut counts = BatchCounts::default();
        {
            let mut frame = tx
                .prepare_cached("INSERT INTO frames (run_id, frame_index, t_s) VALUES (?1, ?2, ?3)")
                .map_err(&sql)?;
            for f in &batch.frames {
                frame
                    .execute(params![run_id, f.frame_index as i64, f.t_s])
                    .map_err(&sql)?;
                counts.frames += 1;
            }
            let mut det = tx
                .prepare_cached(
                    "INSERT INTO detections (run_id, frame_index, stage, class, score, left_px, top_px, \
                     width_px, height_px) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
                )
                .map_err(&sql)?;
            for d in &batch.detections {
                det.execute(params![
                    run_id,
                    d.frame_index as i64,
                    d.stage.as_str(),
                    d.class.as_str(),
                    d.score,
                    d.bbox.left_px,
                    d.bbox.top_px,
                    d.bbox.width_px,
                    d.bbox.height_px
                ])
                .map_err(&sql)?;
                counts.detections += 1;
            }
            let mut objects: HashMap<String, i64> = HashMap::new();
            let mut find_object = tx
                .prepare_cached(
                    "SELECT object_id FROM objects WHERE run_id = ?1 AND source_track_id = ?2",
                )
                .map_err(&sql)?;
            let mut insert_object = tx
                .prepare_cached(
                    "INSERT INTO objects (run_id, source_track_id, class) VALUES (?1, ?2, ?3)",
                )
                .map_err(&sql)?;
            // The object of a track id: found, or created with the track's class. World
            // points name a track that must already have an object.
            let mut object_id = |track_id: &str, class: Option<&str>| -> Result<i64> {
                if let Some(id) = objects.get(track_id) {
                    return Ok(*id);
                }
                let found: Option<i64> = find_object
                    .query_row(params![run_id, track_id], |r| r.get(0))
                    .optional()
                    .map_err(&sql)?;
                let id = match (found, class) {
                    (Some(id), _) => id,
                    (None, Some(class)) => {
                        insert_object
                            .execute(params![run_id, track_id, class])
                            .map_err(&sql)?;
                        tx.last_insert_rowid()
                    }
                    (None, None) => {
                        return Err(StoreError::Internal(format!(
                            "run {run_id}: world point of track {track_id:?}, which has no track point"
                        )));
                    }
                };
                objects.insert(track_id.to_owned(), id);
                Ok(id)
            };
            let mut point = tx
                .prepare_cached(
                    "INSERT INTO track_points (run_id, object_id, frame_index, t_s, left_px, top_px, \
                     width_px, height_px, foot_u_px, foot_v_px, source) \
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
                )
                .map_err(&sql)?;
            for p in &batch.track_points {
                let id = object_id(&p.track_id, Some(p.class.as_str()))?;
                point
                    .execute(params![
                        run_id,
                        id,
                        p.frame_index as i64,
                        p.t_s,
                        p.bbox.left_px,
                        p.bbox.top_px,
                        p.bbox.width_px,
                        p.bbox.height_px,
                        p.foot_u_px,
                        p.foot_v_px,
                        p.source.as_str()
                    ])
                    .map_err(&sql)?;
                counts.track_points += 1;
            }
            let mut world = tx
                .prepare_cached(
                    "INSERT INTO world_points (object_id, t_s, x_m, y_m, sigma, cameras, calibration_id) \
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                )
                .map_err(&sql)?;
            for w in &batch.world_points {
                let id = object_id(&w.track_id, None)?;
                world
                    .execute(params![
                        id,
                        w.t_s,
                        w.x_m,
                        w.y_m,
                        w.sigma,
                        w.cameras,
                        w.calibration_id
                    ])
                    .map_err(&sql)?;
                counts.world_points += 1;
            }
        }
        for gap in &batch.gaps {
            tx.execute(
                &format!(
                    "INSERT INTO stream_gaps (site, camera, from_t_s, to_t_s, reason, run_id, created_at) \
                     SELECT site, camera, ?2, ?3, ?4, run_id, {NOW} FROM runs WHERE run_id = ?1 AND camera IS NOT NULL"
                ),
                params![run_id, gap.from_t_s, gap.to_t_s, gap.reason],
            )
            .map_err(&sql)?;
        }
        tx.execute(
            &format!(
                "INSERT INTO run_checkpoints (run_id, batch_index, first_frame_index, last_frame_index, \
                 frames, detections, track_points, world_points, frames_dropped, created_at) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, {NOW})"
            ),
            params![
                run_id,
                batches,
                first as i64,
                last as i64,
                counts.frames as i64,
                counts.detections as i64,
                counts.track_points as i64,
                counts.world_points as i64,
                i64::try_from(batch.frames_dropped).unwrap_or(i64::MAX)
            ],
        )
        .map_err(&sql)?;
        crate::failpoint::hit("commit.batch")?;
        tx.commit().map_err(&sql)?;
        Ok(counts)
    }

    /// Records how an attempt at run `run_id` ended its decode.
    pub fn record_decode_health(&mut self, run_id: i64, health: &DecodeHealthRecord) -> Result<()> {
        let as_i64 = |n: u64| i64::try_from(n).unwrap_or(i64::MAX);
        crate::failpoint::hit("commit.decode")?;
        self.conn_ref()
            .execute(
                &format!(
                    "INSERT INTO decode_health (run_id, frames_announced, frames_decoded, packets_demuxed, timestamps_repaired, verdict, created_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6, {NOW})"
                ),
                params![
                    run_id,
                    health.frames_announced.map(as_i64),
                    as_i64(health.frames_decoded),
                    health.packets_demuxed.map(as_i64),
                    as_i64(health.timestamps_repaired),
                    health.verdict
                ],
            )
            .map(|_| ())
            .map_err(|e| self.sql_err(e))
    }

    /// Records how a run ended (a run may fail, be resumed, then complete).
    pub fn finish_run(&mut self, run_id: i64, outcome: RunOutcome, detail: &str) -> Result<()> {
        let outcome = match outcome {
            RunOutcome::Completed => "completed",
            RunOutcome::Failed => "failed",
        };
        crate::failpoint::hit("commit.outcome")?;
        self.conn_ref()
            .execute(
                &format!(
                    "INSERT INTO run_outcomes (run_id, outcome, detail, created_at) VALUES (?1, ?2, ?3, {NOW})"
                ),
                params![run_id, outcome, detail],
            )
            .map(|_| ())
            .map_err(|e| self.sql_err(e))
    }
}

/// How one attempt at a video run ended its decode (see `decode_health` in the migrations).
#[derive(Debug, Clone, PartialEq)]
pub struct DecodeHealthRecord {
    pub frames_announced: Option<u64>,
    pub frames_decoded: u64,
    pub packets_demuxed: Option<u64>,
    pub timestamps_repaired: u64,
    /// `whole`, `header_estimate`, `truncated` or `stopped`.
    pub verdict: &'static str,
}

/// A run's logged frames ([`Store::frame_span`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameSpan {
    pub frames: u64,
    pub first_index: u64,
    pub first_t_s: f64,
    pub last_index: u64,
    pub last_t_s: f64,
    /// Frames of a live stream dropped over the run (checkpoints' `frames_dropped`).
    pub frames_dropped: u64,
}

/// A gap in a camera's live stream (migration 0007): no frame from `from_t_s` (the last
/// frame before it) to `to_t_s` (the first after it), Unix seconds.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamGap {
    pub site: String,
    pub camera: String,
    pub from_t_s: f64,
    pub to_t_s: f64,
    pub reason: String,
    /// The run the gap ends in.
    pub run_id: i64,
}

/// One logged track point, for export (MOTChallenge) and re-projection.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedTrackPoint {
    pub object_id: i64,
    /// The tracker's own id of the object (`objects.source_track_id`).
    pub track_id: String,
    pub class: String,
    pub frame_index: u64,
    pub t_s: f64,
    pub left_px: f64,
    pub top_px: f64,
    pub width_px: f64,
    pub height_px: f64,
    pub foot_u_px: f64,
    pub foot_v_px: f64,
    pub source: String,
}

/// Row counts and a content digest of everything a run logged.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDigest {
    pub frames: u64,
    pub detections: u64,
    pub track_points: u64,
    pub world_points: u64,
    /// sha256 over every event's content in a canonical order, surrogate keys
    /// replaced by the tracker's own ids: equal for equal event sets in any store.
    pub sha256: String,
}

impl Store {
    /// Every track point of a run, by frame then object.
    pub fn track_points_of_run(&self, run_id: i64) -> Result<Vec<LoggedTrackPoint>> {
        self.track_points_where(run_id, 0, i64::MAX)
    }

    /// The track points of one frame of a run, by object.
    pub fn track_points_of_frame(
        &self,
        run_id: i64,
        frame_index: u64,
    ) -> Result<Vec<LoggedTrackPoint>> {
        let frame = i64::try_from(frame_index).unwrap_or(i64::MAX);
        self.track_points_where(run_id, frame, frame)
    }

    /// The track points of a run's frames `first_frame..=last_frame`, by frame and object.
    pub fn track_points_of_frames(
        &self,
        run_id: i64,
        first_frame: u64,
        last_frame: u64,
    ) -> Result<Vec<LoggedTrackPoint>> {
        let index = |i: u64| i64::try_from(i).unwrap_or(i64::MAX);
        self.track_points_where(run_id, index(first_frame), index(last_frame))
    }

    /// Every logged frame of a run: (frame index, time), in frame order.
    pub fn frame_times_of_run(&self, run_id: i64) -> Result<Vec<(u64, f64)>> {
        let mut stmt = self
            .conn_ref()
            .prepare("SELECT frame_index, t_s FROM frames WHERE run_id = ?1 ORDER BY frame_index")
            .map_err(|e| self.sql_err(e))?;
        stmt.query_map([run_id], |r| Ok((r.get::<_, i64>(0)? as u64, r.get(1)?)))
            .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
            .map_err(|e| self.sql_err(e))
    }

    /// A run's logged frames: the first and last (index, time) and how many, None for a
    /// run without frames.
    pub fn frame_span(&self, run_id: i64) -> Result<Option<FrameSpan>> {
        self.conn_ref()
            .query_row(
                "SELECT count(*), \
                 (SELECT frame_index FROM frames WHERE run_id = ?1 ORDER BY frame_index LIMIT 1), \
                 (SELECT t_s FROM frames WHERE run_id = ?1 ORDER BY frame_index LIMIT 1), \
                 (SELECT frame_index FROM frames WHERE run_id = ?1 ORDER BY frame_index DESC LIMIT 1), \
                 (SELECT t_s FROM frames WHERE run_id = ?1 ORDER BY frame_index DESC LIMIT 1), \
                 (SELECT coalesce(sum(frames_dropped), 0) FROM run_checkpoints WHERE run_id = ?1) \
                 FROM frames WHERE run_id = ?1",
                [run_id],
                |r| {
                    let frames: i64 = r.get(0)?;
                    Ok((frames > 0).then(|| -> rusqlite::Result<FrameSpan> {
                        Ok(FrameSpan {
                            frames: frames as u64,
                            first_index: r.get::<_, i64>(1)? as u64,
                            first_t_s: r.get(2)?,
                            last_index: r.get::<_, i64>(3)? as u64,
                            last_t_s: r.get(4)?,
                            frames_dropped: r.get::<_, i64>(5)? as u64,
                        })
                    }))
                },
            )
            .map_err(|e| self.sql_err(e))?
            .transpose()
            .map_err(|e| self.sql_err(e))
    }

    /// The gaps of a camera's stream, in time order.
    pub fn stream_gaps(&self, site: &str, camera: &str) -> Result<Vec<StreamGap>> {
        let mut stmt = self
            .conn_ref()
            .prepare(
                "SELECT site, camera, from_t_s, to_t_s, reason, run_id FROM stream_gaps \
                 WHERE site = ?1 AND camera = ?2 ORDER BY from_t_s",
            )
            .map_err(|e| self.sql_err(e))?;
        stmt.query_map(params![site, camera], |r| {
            Ok(StreamGap {
                site: r.get(0)?,
                camera: r.get(1)?,
                from_t_s: r.get(2)?,
                to_t_s: r.get(3)?,
                reason: r.get(4)?,
                run_id: r.get(5)?,
            })
        })
        .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
        .map_err(|e| self.sql_err(e))
    }

    /// The logged frame of a run nearest to `t_s` (frame index, its time), None for a
    /// run without frames.
    pub fn frame_nearest(&self, run_id: i64, t_s: f64) -> Result<Option<(u64, f64)>> {
        let conn = self.conn_ref();
        let pick = |sql: &str| {
            conn.query_row(sql, params![run_id, t_s], |r| {
                Ok((r.get::<_, i64>(0)? as u64, r.get::<_, f64>(1)?))
            })
            .optional()
            .map_err(|e| self.sql_err(e))
        };
        let before = pick(
            "SELECT frame_index, t_s FROM frames WHERE run_id = ?1 AND t_s <= ?2 \
             ORDER BY t_s DESC, frame_index DESC LIMIT 1",
        )?;
        let after = pick(
            "SELECT frame_index, t_s FROM frames WHERE run_id = ?1 AND t_s > ?2 \
             ORDER BY t_s, frame_index LIMIT 1",
        )?;
        Ok(match (before, after) {
            (Some(b), Some(a)) => Some(if a.1 - t_s < t_s - b.1 { a } else { b }),
            (b, a) => b.or(a),
        })
    }

    fn track_points_where(
        &self,
        run_id: i64,
        first_frame: i64,
        last_frame: i64,
    ) -> Result<Vec<LoggedTrackPoint>> {
        let mut stmt = self
            .conn_ref()
            .prepare(
                "SELECT p.object_id, o.source_track_id, o.class, p.frame_index, p.t_s, p.left_px, p.top_px, p.width_px, \
                 p.height_px, p.foot_u_px, p.foot_v_px, p.source FROM track_points p \
                 JOIN objects o ON o.object_id = p.object_id WHERE p.run_id = ?1 \
                 AND p.frame_index BETWEEN ?2 AND ?3 ORDER BY p.frame_index, p.object_id",
            )
            .map_err(|e| self.sql_err(e))?;
        stmt.query_map(params![run_id, first_frame, last_frame], |r| {
            Ok(LoggedTrackPoint {
                object_id: r.get(0)?,
                track_id: r.get(1)?,
                class: r.get(2)?,
                frame_index: r.get::<_, i64>(3)? as u64,
                t_s: r.get(4)?,
                left_px: r.get(5)?,
                top_px: r.get(6)?,
                width_px: r.get(7)?,
                height_px: r.get(8)?,
                foot_u_px: r.get(9)?,
                foot_v_px: r.get(10)?,
                source: r.get(11)?,
            })
        })
        .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
        .map_err(|e| self.sql_err(e))
    }

    /// Counts and content digest of a run's events (see [`RunDigest`]).
    pub fn run_digest(&self, run_id: i64) -> Result<RunDigest> {
        use sha2::{Digest, Sha256};
        let queries: [(&str, &str); 4] = [
            (
                "frames",
                "SELECT frame_index, t_s FROM frames WHERE run_id = ?1 ORDER BY frame_index",
            ),
            (
                "detections",
                "SELECT frame_index, stage, class, score, left_px, top_px, width_px, height_px \
                 FROM detections WHERE run_id = ?1 ORDER BY detection_id",
            ),
            (
                "track_points",
                "SELECT o.source_track_id, o.class, p.frame_index, p.t_s, p.left_px, p.top_px, \
                 p.width_px, p.height_px, p.foot_u_px, p.foot_v_px, p.source FROM track_points p \
                 JOIN objects o ON o.object_id = p.object_id WHERE p.run_id = ?1 \
                 ORDER BY p.track_point_id",
            ),
            (
                "world_points",
                "SELECT o.source_track_id, w.t_s, w.x_m, w.y_m, w.sigma, w.cameras, w.calibration_id \
                 FROM world_points w JOIN objects o ON o.object_id = w.object_id \
                 WHERE o.run_id = ?1 ORDER BY w.world_point_id",
            ),
        ];
        let mut hasher = Sha256::new();
        let mut counts = [0u64; 4];
        for (k, (name, sql)) in queries.iter().enumerate() {
            hasher.update(name.as_bytes());
            let mut stmt = self.conn_ref().prepare(sql).map_err(|e| self.sql_err(e))?;
            let mut rows = stmt.query([run_id]).map_err(|e| self.sql_err(e))?;
            while let Some(row) = rows.next().map_err(|e| self.sql_err(e))? {
                let n = row.as_ref().column_count();
                for i in 0..n {
                    let v = row.get_ref(i).map_err(|e| self.sql_err(e))?;
                    hasher.update(format!("{v:?}\u{1f}").as_bytes());
                }
                hasher.update(b"\n");
                counts[k] += 1;
            }
        }
        Ok(RunDigest {
            frames: counts[0],
            detections: counts[1],
            track_points: counts[2],
            world_points: counts[3],
            sha256: hex::encode(hasher.finalize()),
        })
    }
}

impl Store {
    /// The video runs (kind `ingest_video`) with their site and camera.
    pub fn video_runs(&self) -> Result<Vec<(i64, String, String)>> {
        let mut stmt = self
            .conn_ref()
            .prepare("SELECT run_id, site, coalesce(camera, '') FROM runs WHERE kind = 'ingest_video' ORDER BY run_id")
            .map_err(|e| self.sql_err(e))?;
        stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
            .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
            .map_err(|e| self.sql_err(e))
    }

    /// Whether every track point of a run has its world point mapped with this
    /// calibration (a run resumed after a calibration change has the new one's for
    /// its later batches only), or a re-projection under it accounted for all of the
    /// run's track points (those that do not map under it are left out and counted,
    /// [`Store::append_reprojected_world_points`]).
    pub fn run_has_world_points_of(&self, run_id: i64, calibration_id: i64) -> Result<bool> {
        self.conn_ref()
            .query_row(
                "WITH tracked AS (SELECT count(*) AS n FROM track_points WHERE run_id = ?1) \
                 SELECT (SELECT count(*) FROM world_points w JOIN objects o ON o.object_id = w.object_id \
                         WHERE o.run_id = ?1 AND w.calibration_id = ?2) >= (SELECT n FROM tracked) \
                     OR EXISTS (SELECT 1 FROM reprojections \
                                WHERE run_id = ?1 AND calibration_id = ?2 \
                                  AND track_points = (SELECT n FROM tracked))",
                params![run_id, calibration_id],
                |r| r.get(0),
            )
            .map_err(|e| self.sql_err(e))
    }

    /// Whether the log holds a run with this key.
    pub fn has_run_key(&self, run_key: &str) -> Result<bool> {
        self.conn_ref()
            .query_row(
                "SELECT EXISTS (SELECT 1 FROM runs WHERE run_key = ?1)",
                [run_key],
                |r| r.get(0),
            )
            .map_err(|e| self.sql_err(e))
    }

    /// Appends re-projected world points of a run's objects under a calibration, in one
    /// transaction, except those the run already has under that calibration, together
    /// with the re-projection's `reprojections` row: the run's `track_points` it
    /// re-projected, and the `unmappable_points` among them that do not map to the ground
    /// under this calibration (left out). Each point is (object_id, t_s, x_m, y_m).
    pub fn append_reprojected_world_points(
        &mut self,
        run_id: i64,
        calibration_id: i64,
        cameras: &str,
        points: &[(i64, f64, f64, f64)],
        track_points: u64,
        unmappable_points: u64,
    ) -> Result<u64> {
        let sql = sql_error(self.log_path());
        let tx = self
            .conn_mut()
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&sql)?;
        // Checked under the write lock: of two processes re-projecting the same run
        // at once, the second finds the first one's points and adds nothing; points a
        // resumed run already mapped with this calibration are not added again.
        let present: std::collections::HashSet<(i64, u64)> = tx
            .prepare(
                "SELECT w.object_id, w.t_s FROM world_points w JOIN objects o ON o.object_id = w.object_id \
                 WHERE o.run_id = ?1 AND w.calibration_id = ?2",
            )
            .and_then(|mut stmt| {
                stmt.query_map(params![run_id, calibration_id], |r| {
                    Ok((r.get::<_, i64>(0)?, r.get::<_, f64>(1)?.to_bits()))
                })?
                .collect()
            })
            .map_err(&sql)?;
        let mut added = 0u64;
        {
            let mut stmt = tx
                .prepare(
                    "INSERT INTO world_points (object_id, t_s, x_m, y_m, sigma, cameras, calibration_id) \
                     VALUES (?1, ?2, ?3, ?4, 0, ?5, ?6)",
                )
                .map_err(&sql)?;
            for (object_id, t_s, x_m, y_m) in points {
                if present.contains(&(*object_id, t_s.to_bits())) {
                    continue;
                }
                stmt.execute(params![object_id, t_s, x_m, y_m, cameras, calibration_id])
                    .map_err(&sql)?;
                added += 1;
            }
        }
        tx.execute(
            &format!(
                "INSERT OR IGNORE INTO reprojections (run_id, calibration_id, track_points, world_points, unmappable_points, created_at) \
                 VALUES (?1, ?2, ?3, ?4, ?5, {NOW})"
            ),
            params![
                run_id,
                calibration_id,
                track_points as i64,
                added as i64,
                unmappable_points as i64
            ],
        )
        .map_err(&sql)?;
        crate::failpoint::hit("commit.reprojection")?;
        tx.commit().map_err(&sql)?;
        Ok(added)
    }
}
