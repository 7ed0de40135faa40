//! The log's catalogue as Arrow tables: one row per run and per calibration, small
//! enough to read whole when a query session opens, so that results can be joined to
//! where they came from (`runs`, `calibrations`; `formula_sets` is the session's).

use std::sync::Arc;

use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use arrow::record_batch::RecordBatch;

use crate::seal::Column;
use crate::{Result, Store, StoreError};

/// The catalogue tables, by the names a session shows them under.
pub const CATALOGUE_TABLES: [&str; 2] = ["runs", "calibrations"];

/// A run's state in the `runs` table: imports are one transaction, so `completed`;
/// a video run is `completed` or `failed` by its last outcome, `incomplete` without
/// one (running, or killed and resumable).
const RUNS_SQL: &str = "SELECT r.run_id, r.run_key, r.kind, r.site, r.camera, r.source_path, \
       r.content_sha256, r.params_json, r.software_version, r.created_at, \
       (SELECT count(*) FROM objects o WHERE o.run_id = r.run_id) AS objects, \
       (SELECT count(*) FROM frames f WHERE f.run_id = r.run_id) AS frames, \
       CASE WHEN r.kind = 'import_trajectories' THEN 'completed' \
            ELSE coalesce((SELECT x.outcome FROM run_outcomes x WHERE x.run_id = r.run_id \
                           ORDER BY x.outcome_id DESC LIMIT 1), 'incomplete') END AS status \
     FROM runs r ORDER BY r.run_id";

const CALIBRATIONS_SQL: &str = "SELECT calibration_id, site, camera, version, model_json, \
     created_at FROM calibrations ORDER BY calibration_id";

/// The schema of a catalogue table, None for another name.
pub fn catalogue_schema(table: &str) -> Option<SchemaRef> {
    let f = |n: &str, t: DataType, nullable: bool| Field::new(n, t, nullable);
    let s = |n: &str| f(n, DataType::Utf8, false);
    let i = |n: &str| f(n, DataType::Int64, false);
    let fields = match table {
        "runs" => vec![
            i("run_id"),
            s("run_key"),
            s("kind"),
            s("site"),
            f("camera", DataType::Utf8, true),
            s("source_path"),
            s("content_sha256"),
            s("params_json"),
            s("software_version"),
            s("created_at"),
            i("objects"),
            i("frames"),
            s("status"),
        ],
        "calibrations" => vec![
            i("calibration_id"),
            s("site"),
            s("camera"),
            i("version"),
            s("model_json"),
            s("created_at"),
        ],
        _ => return None,
    };
    Some(Arc::new(Schema::new(fields)))
}

impl Store {
    /// A catalogue table ([`CATALOGUE_TABLES`]) read whole from the log.
    pub fn catalogue_table(&self, table: &str) -> Result<RecordBatch> {
        let (schema, sql) = match (catalogue_schema(table), table) {
            (Some(schema), "runs") => (schema, RUNS_SQL),
            (Some(schema), "calibrations") => (schema, CALIBRATIONS_SQL),
            _ => {
                return Err(StoreError::Internal(format!(
                    "{table} is not a catalogue table (known: {})",
                    CATALOGUE_TABLES.join(", ")
                )));
            }
        };
        let mut columns = schema
            .fields()
            .iter()
            .map(|f| Column::new(f))
            .collect::<Result<Vec<_>>>()?;
        let mut stmt = self.conn.prepare(sql).map_err(|e| self.sql_err(e))?;
        let mut rows = stmt.query([]).map_err(|e| self.sql_err(e))?;
        while let Some(row) = rows.next().map_err(|e| self.sql_err(e))? {
            for (k, c) in columns.iter_mut().enumerate() {
                c.push(row, k).map_err(|e| self.sql_err(e))?;
            }
        }
        let arrays = columns.iter_mut().map(Column::finish).collect();
        RecordBatch::try_new(schema, arrays)
            .map_err(|e| StoreError::Internal(format!("the {table} table: {e}")))
    }
}
