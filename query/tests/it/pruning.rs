//! The pruned pair searches find exactly what brute force finds, on random scenes.

use std::collections::BTreeMap;

use crosswatch_query::pet::{Trajectory, observed_pet, observed_pet_brute_force};
use crosswatch_schema::formula::{FootprintParams, PetMethod, PetParams};
use crosswatch_schema::{FormulaParams, GroundSample, ImportedTrack, RoadUserClass};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::*;

pub(crate) fn random_scene(rng: &mut StdRng, tracks: usize) -> Vec<ImportedTrack> {
    (0..tracks)
        .map(|k| {
            let t0 = rng.random_range(0..40) as f64 / 10.0;
            let n = rng.random_range(1..60);
            let (mut x, mut y) = (rng.random_range(-50.0..50.0), rng.random_range(-50.0..50.0));
            let (vx, vy) = (rng.random_range(-8.0..8.0), rng.random_range(-8.0..8.0));
            let points = (0..n)
                .map(|i| {
                    // A little wobble so that velocities differ along a track.
                    x += vx * 0.1 + rng.random_range(-0.2..0.2);
                    y += vy * 0.1 + rng.random_range(-0.2..0.2);
                    GroundSample {
                        t_s: t0 + i as f64 / 10.0,
                        x_m: x,
                        y_m: y,
                    }
                })
                .collect();
            ImportedTrack {
                source_track_id: k.to_string(),
                class: RoadUserClass::ALL[k % 4],
                points,
            }
        })
        .collect()
}

/// (object_a, object_b, t_ms) → distance, by comparing every same-instant pair.
fn brute_force_interactions(
    tracks: &[ImportedTrack],
    radius_m: f64,
) -> BTreeMap<(i64, i64, i64), f64> {
    let mut out = BTreeMap::new();
    for (ia, a) in tracks.iter().enumerate() {
        for (ib, b) in tracks.iter().enumerate().skip(ia + 1) {
            for pa in &a.points {
                for pb in &b.points {
                    let (ta, tb) = (
                        (pa.t_s * 1000.0).round() as i64,
                        (pb.t_s * 1000.0).round() as i64,
                    );
                    let d = (pa.x_m - pb.x_m).hypot(pa.y_m - pb.y_m);
                    if ta == tb && d <= radius_m {
                        out.insert((ia as i64 + 1, ib as i64 + 1, ta), d);
                    }
                }
            }
        }
    }
    out
}

#[test]
fn pruned_interactions_equal_brute_force_on_random_scenes() {
    for seed in 0..4u64 {
        let mut rng = StdRng::seed_from_u64(seed);
        let tracks = random_scene(&mut rng, 40);
        let (_d, mut store) = store_with(&tracks);
        let mut params = FormulaParams::default();
        params.interactions.radius_m = rng.random_range(3.0..25.0);
        derive(&mut store, &params);
        let b = query(
            &store,
            "SELECT object_a, object_b, t_s, distance_m FROM interactions",
        );
        let found: BTreeMap<(i64, i64, i64), f64> = i64s(&b, "object_a")
            .into_iter()
            .zip(i64s(&b, "object_b"))
            .zip(f64s(&b, "t_s"))
            .zip(f64s(&b, "distance_m"))
            .map(|(((a, bb), t), d)| ((a, bb, (t.unwrap() * 1000.0).round() as i64), d.unwrap()))
            .collect();
        let expected = brute_force_interactions(&tracks, params.interactions.radius_m);
        assert!(
            !expected.is_empty(),
            "seed {seed}: the scene has interactions"
        );
        assert_eq!(
            found.len(),
            b.iter().map(|b| b.num_rows()).sum::<usize>(),
            "no duplicate pairs"
        );
        assert_eq!(
            found.keys().collect::<Vec<_>>(),
            expected.keys().collect::<Vec<_>>(),
            "seed {seed}: pruned search = brute force"
        );
        for (k, d) in &expected {
            assert!(close(found[k], *d, 1e-9));
        }
    }
}

#[test]
fn pruned_pet_equals_brute_force_on_random_scenes() {
    for seed in 0..40u64 {
        let mut rng = StdRng::seed_from_u64(1000 + seed);
        let trajs: Vec<Trajectory> = random_scene(&mut rng, 25)
            .into_iter()
            .enumerate()
            .map(|(k, t)| Trajectory {
                site: if k % 7 == 0 {
                    "other".into()
                } else {
                    "s".into()
                },
                object_id: k as i64 + 1,
                class: t.class.to_string(),
                t_s: t.points.iter().map(|p| p.t_s).collect(),
                x_m: t.points.iter().map(|p| p.x_m).collect(),
                y_m: t.points.iter().map(|p| p.y_m).collect(),
            })
            .collect();
        let params = PetParams {
            distance_m: rng.random_range(0.5..3.0),
            max_s: rng.random_range(0.5..5.0),
            method: [
                PetMethod::CrossingPoint,
                PetMethod::SampledZone,
                PetMethod::Footprint,
            ][seed as usize % 3],
        };
        let footprint = FootprintParams::default();
        let fast = observed_pet(&trajs, &params, &footprint, 1 + (seed as usize / 3) % 3);
        let slow = observed_pet_brute_force(&trajs, &params, &footprint);
        let key = |e: &crosswatch_query::pet::PetEvent| (e.site.clone(), e.object_a, e.object_b);
        assert_eq!(
            fast.iter().map(key).collect::<Vec<_>>(),
            slow.iter().map(key).collect::<Vec<_>>(),
            "seed {seed}"
        );
        for (f, s) in fast.iter().zip(&slow) {
            assert!(
                close(f.pet_s, s.pet_s, 1e-9) && close(f.min_distance_m, s.min_distance_m, 1e-9),
                "seed {seed}: {f:?} vs {s:?}"
            );
            // Footprints overlap only with their centres within the two reaches
            // (at most two buses' half diagonals).
            let within_m = match params.method {
                PetMethod::Footprint => 12.0f64.hypot(2.5),
                _ => params.distance_m,
            };
            assert!(f.min_distance_m <= within_m && f.pet_s <= params.max_s);
        }
        if seed == 0 {
            assert!(!slow.is_empty(), "the scenes have encroachments");
        }
    }
}
