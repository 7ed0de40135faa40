-- crosswatch event log, migration 0006: what each re-projection of a run did.
--
-- One row per re-projection of a run's track points under a calibration, written in the
-- transaction of its world points: how many track points the run had, how many world
-- points were added, and how many track points were left out because their decision
-- point does not map to the ground under that calibration (above its horizon). A run
-- whose track points are all accounted for by such a row is not re-projected again.
CREATE TABLE reprojections (
    run_id            INTEGER NOT NULL REFERENCES runs(run_id),
    calibration_id    INTEGER NOT NULL REFERENCES calibrations(calibration_id),
    track_points      INTEGER NOT NULL,
    world_points      INTEGER NOT NULL,
    unmappable_points INTEGER NOT NULL,
    created_at        TEXT    NOT NULL,
    PRIMARY KEY (run_id, calibration_id, track_points)
);

CREATE TRIGGER reprojections_no_update BEFORE UPDATE ON reprojections BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on reprojections'); END;
CREATE TRIGGER reprojections_no_delete BEFORE DELETE ON reprojections BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on reprojections'); END;
