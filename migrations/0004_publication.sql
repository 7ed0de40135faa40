-- A seal commits here first and publishes its dataset manifest after: the log is the
-- commit point, the manifest a deterministic copy that a crash at any step leaves
-- either unwritten (then the next seal, `crosswatch repair` or the next opening of
-- the store writes it) or whole.

-- This store's identity among the writers of a shared dataset: its segment file
-- names carry it, so that two logs never write, or clean up, each other's files.
CREATE TABLE store_identity (
    store_id TEXT NOT NULL
);
INSERT INTO store_identity (store_id) SELECT lower(hex(randomblob(8)));

-- The dataset manifest of each sealed batch, exactly as it is (to be) published, and
-- the dataset it belongs to.
CREATE TABLE manifests (
    manifest_id INTEGER PRIMARY KEY,
    dataset_url TEXT    NOT NULL,
    table_name  TEXT    NOT NULL,
    path        TEXT    NOT NULL,
    json        TEXT    NOT NULL,
    created_at  TEXT    NOT NULL,
    UNIQUE (dataset_url, path)
);

-- A manifest once it is durable in the dataset.
CREATE TABLE manifests_published (
    manifest_id  INTEGER PRIMARY KEY REFERENCES manifests(manifest_id),
    published_at TEXT    NOT NULL
);

-- The build that started a video run (crosswatch, OpenCV and ONNX Runtime versions,
-- the model's sha256): a resume under a different build is refused.
CREATE TABLE run_builds (
    run_id     INTEGER PRIMARY KEY REFERENCES runs(run_id),
    build_json TEXT    NOT NULL
);

-- How each attempt at a video run ended its decode: the frames the container announces,
-- the frames decoded, the packets the file holds (counted only when the two disagree),
-- the timestamps that went backwards and were re-timed, and the verdict drawn from them
-- ('whole', 'header_estimate', 'truncated', or 'stopped' at --max-frames).
CREATE TABLE decode_health (
    decode_health_id    INTEGER PRIMARY KEY,
    run_id              INTEGER NOT NULL REFERENCES runs(run_id),
    frames_announced    INTEGER,
    frames_decoded      INTEGER NOT NULL,
    packets_demuxed     INTEGER,
    timestamps_repaired INTEGER NOT NULL,
    verdict             TEXT    NOT NULL CHECK (verdict IN ('whole', 'header_estimate', 'truncated', 'stopped')),
    created_at          TEXT    NOT NULL
);

CREATE TRIGGER decode_health_no_update BEFORE UPDATE ON decode_health BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on decode_health'); END;
CREATE TRIGGER decode_health_no_delete BEFORE DELETE ON decode_health BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on decode_health'); END;
CREATE TRIGGER store_identity_no_update BEFORE UPDATE ON store_identity BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on store_identity'); END;
CREATE TRIGGER store_identity_no_delete BEFORE DELETE ON store_identity BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on store_identity'); END;
CREATE TRIGGER store_identity_one_row BEFORE INSERT ON store_identity BEGIN SELECT RAISE(ABORT, 'a store has one identity'); END;
CREATE TRIGGER manifests_no_update BEFORE UPDATE ON manifests BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on manifests'); END;
CREATE TRIGGER manifests_no_delete BEFORE DELETE ON manifests BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on manifests'); END;
CREATE TRIGGER manifests_published_no_update BEFORE UPDATE ON manifests_published BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on manifests_published'); END;
CREATE TRIGGER manifests_published_no_delete BEFORE DELETE ON manifests_published BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on manifests_published'); END;
CREATE TRIGGER run_builds_no_update BEFORE UPDATE ON run_builds BEGIN SELECT RAISE(ABORT, 'append-only: UPDATE on run_builds'); END;
CREATE TRIGGER run_builds_no_delete BEFORE DELETE ON run_builds BEGIN SELECT RAISE(ABORT, 'append-only: DELETE on run_builds'); END;
