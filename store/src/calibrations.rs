//! Versioned camera calibrations: a new calibration of a camera is a new version,
//! never an overwrite; re-appending an identical model returns its version.

use rusqlite::{OptionalExtension, TransactionBehavior, params};

use crate::{NOW, Result, Store, sql_error};

/// A calibration as recorded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CalibrationRecord {
    pub calibration_id: i64,
    pub site: String,
    pub camera: String,
    pub version: i64,
    /// The camera model as canonical JSON (the camera file's calibration).
    pub model_json: String,
}

impl Store {
    /// Appends a calibration of (site, camera) unless the same model is the newest
    /// version already. Returns the record and whether it is new.
    pub fn append_calibration(
        &mut self,
        site: &str,
        camera: &str,
        model_json: &str,
    ) -> Result<(CalibrationRecord, bool)> {
        // A site or camera that cannot name a partition would fail every later seal.
        crosswatch_schema::layout::validate_site_name(site)?;
        crosswatch_schema::layout::camera_partition(Some(camera))?;
        let sql = sql_error(self.log_path());
        let tx = self
            .conn_mut()
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(&sql)?;
        let newest: Option<(i64, i64, String)> = tx
            .query_row(
                "SELECT calibration_id, version, model_json FROM calibrations \
                 WHERE site = ?1 AND camera = ?2 ORDER BY version DESC LIMIT 1",
                params![site, camera],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
            )
            .optional()
            .map_err(&sql)?;
        if let Some((calibration_id, version, json)) = &newest
            && json == model_json
        {
            return Ok((
                CalibrationRecord {
                    calibration_id: *calibration_id,
                    site: site.to_owned(),
                    camera: camera.to_owned(),
                    version: *version,
                    model_json: json.clone(),
                },
                false,
            ));
        }
        let version = newest.map_or(1, |n| n.1 + 1);
        tx.execute(
            &format!(
                "INSERT INTO calibrations (site, camera, version, model_json, created_at) \
                 VALUES (?1, ?2, ?3, ?4, {NOW})"
            ),
            params![site, camera, version, model_json],
        )
        .map_err(&sql)?;
        let calibration_id = tx.last_insert_rowid();
        crate::failpoint::hit("commit.calibration")?;
        tx.commit().map_err(&sql)?;
        Ok((
            CalibrationRecord {
                calibration_id,
                site: site.to_owned(),
                camera: camera.to_owned(),
                version,
                model_json: model_json.to_owned(),
            },
            true,
        ))
    }

    /// Every calibration of a camera, oldest version first.
    pub fn calibrations(&self, site: &str, camera: &str) -> Result<Vec<CalibrationRecord>> {
        let mut stmt = self
            .conn_ref()
            .prepare(
                "SELECT calibration_id, site, camera, version, model_json FROM calibrations \
                 WHERE site = ?1 AND camera = ?2 ORDER BY version",
            )
            .map_err(|e| self.sql_err(e))?;
        stmt.query_map(params![site, camera], |r| {
            Ok(CalibrationRecord {
                calibration_id: r.get(0)?,
                site: r.get(1)?,
                camera: r.get(2)?,
                version: r.get(3)?,
                model_json: r.get(4)?,
            })
        })
        .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
        .map_err(|e| self.sql_err(e))
    }
}
