-- One frame's boxes of a run, read without scanning every run's track points: the
-- annotated still of an encounter (the dashboard) and a run's rendering.
CREATE INDEX track_points_by_run_frame ON track_points(run_id, frame_index);
