//! Fused runs: the multi-camera result of a site ingest (migration 0003).
//!
//! A fused run (kind `ingest_video`, camera NULL) holds the fused objects and their
//! world points; `fusion_inputs` lists the per-camera runs it combines and
//! `fused_members` maps each contributing single-view object to its fused object. The
//! whole run is one transaction: it is in the log completely or not at all.

use std::collections::HashMap;

use crosswatch_schema::{NewRun, RoadUserClass, WorldPointEvent, layout};
use rusqlite::{OptionalExtension, TransactionBehavior, params};

use crate::{AppendOutcome, NOW, Result, Store, StoreError, sql_error};

/// One per-camera run a fused run combines.
#[derive(Debug, Clone, PartialEq)]
pub struct FusionInput {
    pub camera_run_id: i64,
    pub camera: String,
    pub time_offset_s: f64,
    pub is_reference: bool,
}

/// A fused road user.
#[derive(Debug, Clone, PartialEq)]
pub struct FusedObject {
    /// The fused track id (the run's `source_track_id`).
    pub track_id: String,
    pub class: RoadUserClass,
}

/// A single-view object's part in a fused object.
#[derive(Debug, Clone, PartialEq)]
pub struct FusedMember {
    pub fused_track_id: String,
    /// The per-camera run and its track id (`source_track_id`).
    pub camera_run_id: i64,
    pub member_track_id: String,
    pub first_t_s: f64,
    pub last_t_s: f64,
    pub points: u64,
}

impl Store {
    /// Appends a fused run with its inputs, objects, world points (`track_id` = a fused
    /// track id) and member map, in one transaction, completed. The same run key twice
    /// adds nothing. Errors for a world point or member of an unknown fused track, an
    /// input that is not a run, or a member track the camera run does not have.
    pub fn append_fused_run(
        &mut self,
        run: &NewRun,
        inputs: &[FusionInput],
        objects: &[FusedObject],
        points: &[WorldPointEvent],
        members: &[FusedMember],
    ) -> Result<AppendOutcome> {
        layout::validate_site_name(&run.site)?;
        let run_key = run.run_key();
        let sql = sql_error(self.log_path());
        let tx = self
            .conn_mut()
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&sql)?;
        if let Some(run_id) = crate::find_run(&tx, &run_key).map_err(&sql)? {
            return Ok(AppendOutcome::AlreadyPresent { run_id });
        }
        let run_id = crate::insert_run(&tx, run, &run_key).map_err(&sql)?;
        {
            let mut input = tx
                .prepare_cached(
                    "INSERT INTO fusion_inputs (fused_run_id, camera_run_id, camera, time_offset_s, is_reference) \
                     VALUES (?1, ?2, ?3, ?4, ?5)",
                )
                .map_err(&sql)?;
            for i in inputs {
                input
                    .execute(params![
                        run_id,
                        i.camera_run_id,
                        i.camera,
                        i.time_offset_s,
                        i.is_reference
                    ])
                    .map_err(&sql)?;
            }
            let mut ids: HashMap<&str, i64> = HashMap::new();
            let mut object = tx
                .prepare_cached(
                    "INSERT INTO objects (run_id, source_track_id, class) VALUES (?1, ?2, ?3)",
                )
                .map_err(&sql)?;
            for o in objects {
                object
                    .execute(params![run_id, o.track_id, o.class.as_str()])
                    .map_err(&sql)?;
                ids.insert(&o.track_id, tx.last_insert_rowid());
            }
            let fused = |track_id: &str| {
                ids.get(track_id).copied().ok_or_else(|| {
                    StoreError::Internal(format!("fused run: track {track_id:?} has no object"))
                })
            };
            let mut world = tx
                .prepare_cached(
                    "INSERT INTO world_points (object_id, t_s, x_m, y_m, sigma, cameras, calibration_id) \
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                )
                .map_err(&sql)?;
            for w in points {
                world
                    .execute(params![
                        fused(&w.track_id)?,
                        w.t_s,
                        w.x_m,
                        w.y_m,
                        w.sigma,
                        w.cameras,
                        w.calibration_id
                    ])
                    .map_err(&sql)?;
            }
            let mut find_member = tx
                .prepare_cached(
                    "SELECT object_id FROM objects WHERE run_id = ?1 AND source_track_id = ?2",
                )
                .map_err(&sql)?;
            let mut member = tx
                .prepare_cached(
                    "INSERT INTO fused_members (fused_object_id, member_object_id, first_t_s, last_t_s, points) \
                     VALUES (?1, ?2, ?3, ?4, ?5)",
                )
                .map_err(&sql)?;
            for m in members {
                let member_id: i64 = find_member
                    .query_row(params![m.camera_run_id, m.member_track_id], |r| r.get(0))
                    .optional()
                    .map_err(&sql)?
                    .ok_or_else(|| {
                        StoreError::Internal(format!(
                            "fused run: run {} has no track {:?}",
                            m.camera_run_id, m.member_track_id
                        ))
                    })?;
                member
                    .execute(params![
                        fused(&m.fused_track_id)?,
                        member_id,
                        m.first_t_s,
                        m.last_t_s,
                        m.points as i64
                    ])
                    .map_err(&sql)?;
            }
        }
        tx.execute(
            &format!(
                "INSERT INTO run_outcomes (run_id, outcome, detail, created_at) VALUES (?1, 'completed', ?2, {NOW})"
            ),
            params![run_id, format!("{} fused objects, {} world points", objects.len(), points.len())],
        )
        .map_err(&sql)?;
        crate::failpoint::hit("commit.fused")?;
        tx.commit().map_err(&sql)?;
        Ok(AppendOutcome::Added {
            run_id,
            objects: objects.len() as u64,
            points: points.len() as u64,
        })
    }

    /// The run keys of the per-camera runs that are inputs of some fused run: their
    /// world points are single-view and superseded by the fused run's (see
    /// `positions`). Run keys, not ids: the dataset may hold other writers' runs.
    pub fn fused_camera_runs(&self) -> Result<Vec<String>> {
        let sql = sql_error(self.log_path());
        let mut stmt = self
            .conn_ref()
            .prepare(
                "SELECT DISTINCT r.run_key FROM fusion_inputs f JOIN runs r ON r.run_id = f.camera_run_id \
                 ORDER BY r.run_key",
            )
            .map_err(&sql)?;
        let rows = stmt.query_map([], |r| r.get(0)).map_err(&sql)?;
        rows.collect::<rusqlite::Result<Vec<String>>>()
            .map_err(&sql)
    }

    /// Whether the run is an input of some fused run.
    pub fn is_fusion_input(&self, camera_run_id: i64) -> Result<bool> {
        self.conn_ref()
            .query_row(
                "SELECT EXISTS (SELECT 1 FROM fusion_inputs WHERE camera_run_id = ?1)",
                [camera_run_id],
                |r| r.get(0),
            )
            .map_err(sql_error(self.log_path()))
    }

    /// The fused run's inputs (empty for any other run).
    pub fn fusion_inputs(&self, fused_run_id: i64) -> Result<Vec<FusionInput>> {
        let sql = sql_error(self.log_path());
        let mut stmt = self
            .conn_ref()
            .prepare(
                "SELECT camera_run_id, camera, time_offset_s, is_reference FROM fusion_inputs \
                 WHERE fused_run_id = ?1 ORDER BY camera_run_id",
            )
            .map_err(&sql)?;
        let rows = stmt
            .query_map([fused_run_id], |r| {
                Ok(FusionInput {
                    camera_run_id: r.get(0)?,
                    camera: r.get(1)?,
                    time_offset_s: r.get(2)?,
                    is_reference: r.get(3)?,
                })
            })
            .map_err(&sql)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(&sql)
    }

    /// The single-view objects behind each fused object of a fused run:
    /// `(fused object id, member object id, the member's camera run id)`.
    pub fn fused_members_of_run(&self, fused_run_id: i64) -> Result<Vec<(i64, i64, i64)>> {
        let sql = sql_error(self.log_path());
        let mut stmt = self
            .conn_ref()
            .prepare(
                "SELECT m.fused_object_id, m.member_object_id, mo.run_id FROM fused_members m \
                 JOIN objects f ON f.object_id = m.fused_object_id \
                 JOIN objects mo ON mo.object_id = m.member_object_id \
                 WHERE f.run_id = ?1 ORDER BY m.fused_object_id, m.member_object_id",
            )
            .map_err(&sql)?;
        let rows = stmt
            .query_map([fused_run_id], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
            .map_err(&sql)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(&sql)
    }

    /// World points of one run, in time order.
    pub fn world_points_of_run(&self, run_id: i64) -> Result<Vec<LoggedWorldPoint>> {
        let sql = sql_error(self.log_path());
        let mut stmt = self
            .conn_ref()
            .prepare(
                "SELECT o.object_id, o.source_track_id, o.class, w.t_s, w.x_m, w.y_m, w.sigma, w.cameras, \
                 w.calibration_id \
                 FROM world_points w JOIN objects o ON o.object_id = w.object_id \
                 WHERE o.run_id = ?1 ORDER BY w.t_s, o.object_id, w.world_point_id",
            )
            .map_err(&sql)?;
        let rows = stmt
            .query_map([run_id], |r| {
                Ok(LoggedWorldPoint {
                    object_id: r.get(0)?,
                    track_id: r.get(1)?,
                    class: r.get(2)?,
                    t_s: r.get(3)?,
                    x_m: r.get(4)?,
                    y_m: r.get(5)?,
                    sigma: r.get(6)?,
                    cameras: r.get(7)?,
                    calibration_id: r.get(8)?,
                })
            })
            .map_err(&sql)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(&sql)
    }
}

/// A world point as logged, with its object.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedWorldPoint {
    pub object_id: i64,
    pub track_id: String,
    pub class: String,
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub sigma: f64,
    pub cameras: String,
    pub calibration_id: Option<i64>,
}
