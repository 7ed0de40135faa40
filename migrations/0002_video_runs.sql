-- crosswatch event log, migration 0002: video runs in checkpointed batches.

-- Detections are logged twice: as the detector gave them ('raw') and after the
-- background-subtraction refinement ('refined').
ALTER TABLE detections ADD COLUMN stage TEXT NOT NULL DEFAULT 'raw' CHECK (stage IN ('raw', 'refined'));

-- One row per committed batch of a run, written in the batch's own transaction:
-- the checkpoint a resumed ingest restarts after.
CREATE TABLE run_checkpoints (
    run_id           INTEGER NOT NULL REFERENCES runs(run_id),
    batch_index      INTEGER NOT NULL,
    first_frame_index INTEGER NOT NULL,
    last_frame_index INTEGER NOT NULL,
    frames           INTEGER NOT NULL,
    detections       INTEGER NOT NULL,
    track_points     INTEGER NOT NULL,
    world_points     INTEGER NOT NULL,
    created_at       TEXT    NOT NULL,
    PRIMARY KEY (run_id, batch_index)
);

-- How a run ended. A run with no 'completed' row is incomplete: its committed batches
-- stay, and ingesting the same input again resumes it.
CREATE TABLE run_outcomes (
    outcome_id INTEGER PRIMARY KEY,
    run_id     INTEGER NOT NULL REFERENCES runs(run_id),
    outcome    TEXT    NOT NULL CHECK (outcome IN ('completed', 'failed')),
    detail     TEXT    NOT NULL,
    created_at TEXT    NOT NULL
);

CREATE TRIGGER run_checkpoints_no_update BEFORE UPDATE ON run_checkpoints BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on run_checkpoints'); END;
CREATE TRIGGER run_checkpoints_no_delete BEFORE DELETE ON run_checkpoints BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on run_checkpoints'); END;
CREATE TRIGGER run_outcomes_no_update BEFORE UPDATE ON run_outcomes BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on run_outcomes'); END;
CREATE TRIGGER run_outcomes_no_delete BEFORE DELETE ON run_outcomes BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on run_outcomes'); END;
