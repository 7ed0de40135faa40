//! The ground tracker on synthetic constant-velocity road users.

use crosswatch_fusion::{
    FusedPoint, FusedTrackPoint, GroundTracker, TrackerParams, drop_contradicted_tracks,
    drop_shadowed_predictions,
};
use crosswatch_schema::RoadUserClass;

fn point(ground_m: [f64; 2], members: Vec<(usize, u64)>) -> FusedPoint {
    FusedPoint {
        ground_m,
        std_m: 0.1,
        sigma: if members.len() >= 2 { 1.0 } else { 0.0 },
        class: RoadUserClass::Pedestrian,
        observations: (0..members.len()).collect(),
        members,
        covariance_m2: [[0.01, 0.0], [0.0, 0.01]],
        triangulated_m: None,
        contradicted_by: 0,
    }
}

/// A small deterministic jitter in [−a, a] (no random crate needed for the test).
fn jitter(i: usize, a: f64) -> f64 {
    let h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40;
    (h as f64 / (1u64 << 24) as f64 * 2.0 - 1.0) * a
}

#[test]
fn a_constant_velocity_target_keeps_one_id_through_a_one_second_gap() {
    let mut tracker = GroundTracker::new(TrackerParams::default());
    let (speed_x, speed_y) = (1.4, -0.5);
    let mut ids = Vec::new();
    let mut predicted_times = Vec::new();
    let mut last = None;
    for i in 0..60 {
        let t_s = i as f64 * 0.1;
        let truth = [2.0 + speed_x * t_s, 1.0 + speed_y * t_s];
        // Occluded in every camera from 2.0 s to 3.0 s (ten frames without a point).
        let points = if (2.0..3.0).contains(&(t_s + 1e-9)) {
            Vec::new()
        } else {
            vec![point(
                [
                    truth[0] + jitter(2 * i, 0.05),
                    truth[1] + jitter(2 * i + 1, 0.05),
                ],
                vec![(0, 7), (1, 3)],
            )]
        };
        let out = tracker.update(t_s, &points);
        for p in &out {
            ids.push(p.fused_id);
            if p.predicted {
                predicted_times.push(t_s);
                assert!(p.members.is_empty() && p.sigma == 0.0);
                // The prediction stays on the true path through the gap.
                let error_m = (p.x_m - truth[0]).hypot(p.y_m - truth[1]);
                assert!(error_m < 0.3, "t = {t_s}: predicted {error_m} m off");
            }
        }
        last = out.last().cloned();
    }
    ids.dedup();
    assert_eq!(ids, vec![1], "one fused id");
    assert_eq!(predicted_times.len(), 10, "{predicted_times:?}");
    let last = last.unwrap();
    assert!(
        (last.vx_mps - speed_x).abs() < 0.2 && (last.vy_mps - speed_y).abs() < 0.2,
        "{last:?}"
    );
    assert!(!last.predicted && last.sigma == 1.0);
}

#[test]
fn tracks_start_after_confirmation_and_end_after_the_max_miss_time() {
    let params = TrackerParams {
        confirm_hits: 3,
        max_miss_s: 0.5,
        ..TrackerParams::default()
    };
    let mut tracker = GroundTracker::new(params);
    let p = |t: f64| vec![point([t, 0.0], vec![(0, 1)])];
    assert!(tracker.update(0.0, &p(0.0)).is_empty(), "tentative");
    assert!(tracker.update(0.1, &p(0.1)).is_empty(), "tentative");
    // Confirmed at the third hit, which also reports the two tentative points.
    let confirmed = tracker.update(0.2, &p(0.2));
    let times: Vec<f64> = confirmed.iter().map(|q| q.t_s).collect();
    assert_eq!(times, vec![0.0, 0.1, 0.2], "{confirmed:?}");
    assert!(confirmed.iter().all(|q| q.fused_id == 1 && !q.predicted));
    // Predicted while the miss time is at most 0.5 s, then gone.
    for t in [0.3, 0.4, 0.5, 0.6, 0.7] {
        let out = tracker.update(t, &[]);
        assert_eq!(out.len(), 1, "t = {t}");
        assert!(out[0].predicted);
    }
    assert!(tracker.update(0.8, &[]).is_empty());
    // Someone reappearing far later is a new object.
    for t in [5.0, 5.1] {
        assert!(tracker.update(t, &p(t - 5.0)).is_empty());
    }
    assert_eq!(tracker.update(5.2, &p(0.2))[0].fused_id, 2);
}

#[test]
fn two_users_crossing_keep_their_ids() {
    // Two pedestrians on crossing paths (they meet at t = 2.5 s), each seen by its own pair
    // of cameras whose track ids stay the same: neither swaps ids.
    let mut tracker = GroundTracker::new(TrackerParams::default());
    let mut id_of = [None, None];
    for i in 0..50 {
        let t_s = i as f64 * 0.1;
        let a = [-2.5 + 1.0 * t_s, 0.0];
        let b = [0.0, -2.5 + 1.0 * t_s];
        let points = vec![
            point(a, vec![(0, 1), (1, 11)]),
            point(b, vec![(0, 2), (2, 21)]),
        ];
        for p in tracker.update(t_s, &points) {
            let who = if p.members.contains(&(0, 1)) {
                0
            } else if p.members.contains(&(0, 2)) {
                1
            } else {
                continue;
            };
            match id_of[who] {
                None => id_of[who] = Some(p.fused_id),
                Some(id) => assert_eq!(id, p.fused_id, "user {who} changed id at t = {t_s}"),
            }
        }
    }
    assert!(id_of[0].is_some() && id_of[1].is_some() && id_of[0] != id_of[1]);
}

#[test]
fn time_going_backwards_is_an_error() {
    let mut tracker = GroundTracker::new(TrackerParams::default());
    tracker.update(1.0, &[]);
    let message = tracker.try_update(0.5, &[]).unwrap_err().to_string();
    assert!(message.contains("before the previous update"), "{message}");
    assert!(
        GroundTracker::try_new(TrackerParams {
            gate_m: -1.0,
            ..TrackerParams::default()
        })
        .is_err()
    );
}

/// Smoothing uses later measurements too: on a turning, noisy target the smoothed track is
/// closer to the truth than the filtered one, most of all through a gap.
#[test]
fn smoothing_brings_the_track_closer_to_the_truth_than_filtering() {
    let mut tracker = GroundTracker::new(TrackerParams::default());
    let truth = |t_s: f64| [5.0 * (0.3 * t_s).sin(), 5.0 * (1.0 - (0.3 * t_s).cos())];
    let mut out = Vec::new();
    for i in 0..80 {
        let t_s = i as f64 * 0.1;
        let [x, y] = truth(t_s);
        let points = if (4.0..5.0).contains(&(t_s + 1e-9)) {
            Vec::new()
        } else {
            vec![point(
                [x + jitter(2 * i, 0.15), y + jitter(2 * i + 1, 0.15)],
                vec![(0, 1)],
            )]
        };
        out.extend(tracker.update(t_s, &points));
    }
    let rms_m = |points: &[crosswatch_fusion::FusedTrackPoint], gap_only: bool| {
        let errors: Vec<f64> = points
            .iter()
            .filter(|p| !gap_only || p.predicted)
            .map(|p| {
                let [x, y] = truth(p.t_s);
                (p.x_m - x).powi(2) + (p.y_m - y).powi(2)
            })
            .collect();
        assert!(!errors.is_empty());
        (errors.iter().sum::<f64>() / errors.len() as f64).sqrt()
    };
    let mut smoothed = out.clone();
    tracker.smooth(&mut smoothed);
    assert_eq!(smoothed.len(), out.len());
    let (filtered_m, smoothed_m) = (rms_m(&out, false), rms_m(&smoothed, false));
    assert!(
        smoothed_m < 0.8 * filtered_m,
        "RMS {smoothed_m} m smoothed vs {filtered_m} m filtered"
    );
    let (filtered_gap_m, smoothed_gap_m) = (rms_m(&out, true), rms_m(&smoothed, true));
    assert!(
        smoothed_gap_m < 0.5 * filtered_gap_m,
        "gap RMS {smoothed_gap_m} m smoothed vs {filtered_gap_m} m filtered"
    );
}

fn track_point(id: u64, t_s: f64, ground_m: [f64; 2], members: &[(usize, u64)]) -> FusedTrackPoint {
    FusedTrackPoint {
        fused_id: id,
        t_s,
        x_m: ground_m[0],
        y_m: ground_m[1],
        vx_mps: 0.0,
        vy_mps: 0.0,
        sigma: 0.0,
        class: RoadUserClass::Pedestrian,
        members: members.to_vec(),
        predicted: members.is_empty(),
        contradicted_by: 0,
    }
}

fn contradicted(mut point: FusedTrackPoint, by: u128) -> FusedTrackPoint {
    point.contradicted_by = by;
    point
}

/// Cameras 0 and 1 see what the others see; camera 2 detects almost nothing the others do
/// (its video is wrong), so its silence is no evidence. A track camera 1 contradicts at
/// every frame goes; one only camera 2 contradicts stays; one contradicted at under half
/// its frames stays; and with `max_contradicted_share` 1 nothing goes.
#[test]
fn a_track_reliable_cameras_contradict_is_dropped_and_a_broken_camera_drops_nothing() {
    let mut points = Vec::new();
    for f in 0..60 {
        let t = f64::from(f) * 0.1;
        // Two road users cameras 0 and 1 both see; camera 2 sees their places, silent.
        points.push(contradicted(
            track_point(1, t, [0.0, 0.0], &[(0, 1), (1, 1)]),
            0b100,
        ));
        points.push(contradicted(
            track_point(2, t, [5.0, 0.0], &[(0, 2), (1, 2)]),
            0b100,
        ));
    }
    for f in 0..10 {
        let t = f64::from(f) * 0.1;
        // Camera 0's false track: camera 1 sees the place and reports nothing there.
        points.push(contradicted(
            track_point(3, t, [10.0, 0.0], &[(0, 3)]),
            0b010,
        ));
        // Camera 0's track that only the broken camera 2 speaks against.
        points.push(contradicted(
            track_point(4, t, [15.0, 0.0], &[(0, 4)]),
            0b100,
        ));
        // Camera 1's track that camera 0 misses at 4 frames of 10.
        let by = if f < 4 { 0b001 } else { 0 };
        points.push(contradicted(track_point(5, t, [20.0, 0.0], &[(1, 5)]), by));
    }
    let keep_all = TrackerParams {
        max_contradicted_share: 1.0,
        ..TrackerParams::default()
    };
    assert_eq!(drop_contradicted_tracks(&mut points.clone(), &keep_all), 0);
    assert_eq!(
        drop_contradicted_tracks(&mut points, &TrackerParams::default()),
        1
    );
    let ids: std::collections::BTreeSet<u64> = points.iter().map(|p| p.fused_id).collect();
    assert_eq!(ids, [1, 2, 4, 5].into());
}

/// Track 2 coasts through a miss next to track 1's observed road user (0.4 m off) and then
/// 4 m away: only the prediction next to the observed road user goes.
#[test]
fn a_prediction_where_another_track_observes_the_road_user_is_dropped() {
    let mut points = Vec::new();
    for f in 0..10 {
        let t = f64::from(f) * 0.1;
        points.push(track_point(1, t, [t, 0.0], &[(0, 1)]));
        let (x, members): (f64, &[(usize, u64)]) = match f {
            4 | 5 => (t + 0.4, &[]),
            6 | 7 => (t + 4.0, &[]),
            _ => (t + 4.0, &[(1, 2)]),
        };
        points.push(track_point(2, t, [x, 0.0], members));
    }
    assert_eq!(
        drop_shadowed_predictions(&mut points, &TrackerParams::default()),
        2
    );
    assert_eq!(points.len(), 18);
    assert!(
        points
            .iter()
            .all(|p| !(p.fused_id == 2 && (p.t_s - 0.45).abs() < 0.1))
    );
}
