-- crosswatch event log, migration 0003: multi-camera fusion.
--
-- A fused run is a run of kind 'ingest_video' with camera NULL: its objects are the
-- fused road users, its world_points their fused ground positions (sigma 1 when seen
-- by several cameras, cameras = the contributing camera ids). Its inputs are the
-- per-camera video runs of the same site ingest, listed here. (A new run kind would
-- need the runs table rebuilt, because SQLite cannot alter a CHECK constraint; a
-- fused run is told apart by having rows in fusion_inputs.)
CREATE TABLE fusion_inputs (
    fused_run_id   INTEGER NOT NULL REFERENCES runs(run_id),
    camera_run_id  INTEGER NOT NULL REFERENCES runs(run_id),
    camera         TEXT    NOT NULL,
    time_offset_s  REAL    NOT NULL,
    is_reference   INTEGER NOT NULL CHECK (is_reference IN (0, 1)),
    PRIMARY KEY (fused_run_id, camera_run_id)
);
CREATE INDEX fusion_inputs_by_camera_run ON fusion_inputs(camera_run_id);

-- Which single-view object (a per-camera track) contributed to which fused object,
-- over which time span and with how many fused points.
CREATE TABLE fused_members (
    fused_object_id  INTEGER NOT NULL REFERENCES objects(object_id),
    member_object_id INTEGER NOT NULL REFERENCES objects(object_id),
    first_t_s        REAL    NOT NULL,
    last_t_s         REAL    NOT NULL,
    points           INTEGER NOT NULL,
    PRIMARY KEY (fused_object_id, member_object_id)
);
CREATE INDEX fused_members_by_member ON fused_members(member_object_id);

CREATE TRIGGER fusion_inputs_no_update BEFORE UPDATE ON fusion_inputs BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on fusion_inputs'); END;
CREATE TRIGGER fusion_inputs_no_delete BEFORE DELETE ON fusion_inputs BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on fusion_inputs'); END;
CREATE TRIGGER fused_members_no_update BEFORE UPDATE ON fused_members BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on fused_members'); END;
CREATE TRIGGER fused_members_no_delete BEFORE DELETE ON fused_members BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on fused_members'); END;
