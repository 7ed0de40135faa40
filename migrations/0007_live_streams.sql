-- crosswatch event log, migration 0007: live streams.
--
-- A live camera is ingested as one run per period (a UTC hour by default). Frames a
-- stream dropped because processing fell behind are counted with the batch that follows
-- them, in its own transaction.
ALTER TABLE run_checkpoints ADD COLUMN frames_dropped INTEGER NOT NULL DEFAULT 0;

-- One row per gap in a camera's stream: from the last frame received before it to the
-- first frame after it (Unix seconds), and why (the connection was lost, the ingest was
-- not running). `run_id` is the run the gap ends in. No track bridges a gap: the tracks
-- after it are new objects.
CREATE TABLE stream_gaps (
    site       TEXT    NOT NULL,
    camera     TEXT    NOT NULL,
    from_t_s   REAL    NOT NULL,
    to_t_s     REAL    NOT NULL,
    reason     TEXT    NOT NULL,
    run_id     INTEGER NOT NULL REFERENCES runs(run_id),
    created_at TEXT    NOT NULL,
    PRIMARY KEY (site, camera, from_t_s),
    CHECK (to_t_s >= from_t_s)
);

CREATE TRIGGER stream_gaps_no_update BEFORE UPDATE ON stream_gaps BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on stream_gaps'); END;
CREATE TRIGGER stream_gaps_no_delete BEFORE DELETE ON stream_gaps BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on stream_gaps'); END;
