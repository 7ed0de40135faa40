-- crosswatch event log, migration 0001.
-- Append-only: never edit a released migration; add a new numbered file instead.
-- Every fact table rejects UPDATE and DELETE (triggers at the end of this file).
-- Units are in the column names: _s seconds, _m metres, _px pixels.

-- One processing of one input: a video file or a trajectory file.
-- run_key = sha256(content hash, kind, canonical parameters): the idempotency key.
CREATE TABLE runs (
    run_id           INTEGER PRIMARY KEY,
    run_key          TEXT    NOT NULL UNIQUE,
    kind             TEXT    NOT NULL CHECK (kind IN ('import_trajectories', 'ingest_video')),
    site             TEXT    NOT NULL,
    camera           TEXT,
    source_path      TEXT    NOT NULL,
    content_sha256   TEXT    NOT NULL,
    params_json      TEXT    NOT NULL,
    software_version TEXT    NOT NULL,
    created_at       TEXT    NOT NULL
);

-- A road user as the log knows it: one imported track or one tracked/fused object.
CREATE TABLE objects (
    object_id        INTEGER PRIMARY KEY,
    run_id           INTEGER NOT NULL REFERENCES runs(run_id),
    source_track_id  TEXT    NOT NULL,
    class            TEXT    NOT NULL CHECK (class IN ('pedestrian', 'cyclist', 'vehicle', 'heavy_vehicle')),
    UNIQUE (run_id, source_track_id)
);

-- Imported ground-plane trajectories (neutral CSV track_id,class,t,x,y).
CREATE TABLE trajectory_points (
    point_id   INTEGER PRIMARY KEY,
    object_id  INTEGER NOT NULL REFERENCES objects(object_id),
    t_s        REAL    NOT NULL,
    x_m        REAL    NOT NULL,
    y_m        REAL    NOT NULL
);

-- Decoded frames of a video run.
CREATE TABLE frames (
    run_id       INTEGER NOT NULL REFERENCES runs(run_id),
    frame_index  INTEGER NOT NULL,
    t_s          REAL    NOT NULL,
    PRIMARY KEY (run_id, frame_index)
);

-- Raw detector output, before refinement and tracking.
CREATE TABLE detections (
    detection_id INTEGER PRIMARY KEY,
    run_id       INTEGER NOT NULL REFERENCES runs(run_id),
    frame_index  INTEGER NOT NULL,
    class        TEXT    NOT NULL CHECK (class IN ('pedestrian', 'cyclist', 'vehicle', 'heavy_vehicle')),
    score        REAL    NOT NULL,
    left_px      REAL    NOT NULL,
    top_px       REAL    NOT NULL,
    width_px     REAL    NOT NULL,
    height_px    REAL    NOT NULL
);

-- Per-camera image-space track points: facts from which world points can be re-derived.
CREATE TABLE track_points (
    track_point_id INTEGER PRIMARY KEY,
    run_id         INTEGER NOT NULL REFERENCES runs(run_id),
    object_id      INTEGER NOT NULL REFERENCES objects(object_id),
    frame_index    INTEGER NOT NULL,
    t_s            REAL    NOT NULL,
    left_px        REAL    NOT NULL,
    top_px         REAL    NOT NULL,
    width_px       REAL    NOT NULL,
    height_px      REAL    NOT NULL,
    foot_u_px      REAL    NOT NULL,
    foot_v_px      REAL    NOT NULL,
    source         TEXT    NOT NULL CHECK (source IN ('cnn', 'klt', 'redetect'))
);

-- Versioned camera models: a correction is a new version, never an overwrite.
CREATE TABLE calibrations (
    calibration_id INTEGER PRIMARY KEY,
    site           TEXT    NOT NULL,
    camera         TEXT    NOT NULL,
    version        INTEGER NOT NULL,
    model_json     TEXT    NOT NULL,
    created_at     TEXT    NOT NULL,
    UNIQUE (site, camera, version)
);

-- Ground-plane positions of (fused) objects; sigma = 1 seen by several cameras, 0 by one.
CREATE TABLE world_points (
    world_point_id INTEGER PRIMARY KEY,
    object_id      INTEGER NOT NULL REFERENCES objects(object_id),
    t_s            REAL    NOT NULL,
    x_m            REAL    NOT NULL,
    y_m            REAL    NOT NULL,
    sigma          REAL    NOT NULL,
    cameras        TEXT    NOT NULL,
    calibration_id INTEGER REFERENCES calibrations(calibration_id)
);

-- Formula parameter sets; a derivation names the version it used.
CREATE TABLE formula_sets (
    formula_version INTEGER PRIMARY KEY,
    params_sha256   TEXT    NOT NULL UNIQUE,
    params_json     TEXT    NOT NULL,
    created_at      TEXT    NOT NULL
);

-- Manifest of sealed, immutable Parquet segments (written and fsynced before the row).
CREATE TABLE segments (
    segment_id   INTEGER PRIMARY KEY,
    table_name   TEXT    NOT NULL,
    site         TEXT    NOT NULL,
    date         TEXT    NOT NULL,
    path         TEXT    NOT NULL UNIQUE,
    first_row_id INTEGER NOT NULL,
    last_row_id  INTEGER NOT NULL,
    rows         INTEGER NOT NULL,
    bytes        INTEGER NOT NULL,
    sha256       TEXT    NOT NULL,
    created_at   TEXT    NOT NULL
);
CREATE INDEX segments_by_table ON segments(table_name, last_row_id);

-- Manifest of materialised derived views: one row per view, formula version and
-- input watermark (the newest segment_id the derivation read). Newer data gives a
-- new row at a higher watermark; readers take the highest.
CREATE TABLE derivations (
    derivation_id   INTEGER PRIMARY KEY,
    formula_version INTEGER NOT NULL REFERENCES formula_sets(formula_version),
    view_name       TEXT    NOT NULL,
    input_watermark INTEGER NOT NULL,
    path            TEXT    NOT NULL UNIQUE,
    rows            INTEGER NOT NULL,
    bytes           INTEGER NOT NULL,
    sha256          TEXT    NOT NULL,
    input_rows      INTEGER NOT NULL,
    created_at      TEXT    NOT NULL,
    UNIQUE (formula_version, view_name, input_watermark)
);

-- Events are never updated or deleted.
CREATE TRIGGER runs_no_update BEFORE UPDATE ON runs BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on runs'); END;
CREATE TRIGGER runs_no_delete BEFORE DELETE ON runs BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on runs'); END;
CREATE TRIGGER objects_no_update BEFORE UPDATE ON objects BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on objects'); END;
CREATE TRIGGER objects_no_delete BEFORE DELETE ON objects BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on objects'); END;
CREATE TRIGGER trajectory_points_no_update BEFORE UPDATE ON trajectory_points BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on trajectory_points'); END;
CREATE TRIGGER trajectory_points_no_delete BEFORE DELETE ON trajectory_points BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on trajectory_points'); END;
CREATE TRIGGER frames_no_update BEFORE UPDATE ON frames BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on frames'); END;
CREATE TRIGGER frames_no_delete BEFORE DELETE ON frames BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on frames'); END;
CREATE TRIGGER detections_no_update BEFORE UPDATE ON detections BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on detections'); END;
CREATE TRIGGER detections_no_delete BEFORE DELETE ON detections BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on detections'); END;
CREATE TRIGGER track_points_no_update BEFORE UPDATE ON track_points BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on track_points'); END;
CREATE TRIGGER track_points_no_delete BEFORE DELETE ON track_points BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on track_points'); END;
CREATE TRIGGER calibrations_no_update BEFORE UPDATE ON calibrations BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on calibrations'); END;
CREATE TRIGGER calibrations_no_delete BEFORE DELETE ON calibrations BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on calibrations'); END;
CREATE TRIGGER world_points_no_update BEFORE UPDATE ON world_points BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on world_points'); END;
CREATE TRIGGER world_points_no_delete BEFORE DELETE ON world_points BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on world_points'); END;
CREATE TRIGGER formula_sets_no_update BEFORE UPDATE ON formula_sets BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on formula_sets'); END;
CREATE TRIGGER formula_sets_no_delete BEFORE DELETE ON formula_sets BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on formula_sets'); END;
CREATE TRIGGER segments_no_update BEFORE UPDATE ON segments BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on segments'); END;
CREATE TRIGGER segments_no_delete BEFORE DELETE ON segments BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on segments'); END;
CREATE TRIGGER derivations_no_update BEFORE UPDATE ON derivations BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on derivations'); END;
CREATE TRIGGER derivations_no_delete BEFORE DELETE ON derivations BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on derivations'); END;
