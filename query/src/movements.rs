//! What planners count: movements through a site's zones, turning-movement counts,
//! typed conflicts and safety per movement pair. Computed in Rust from the
//! trajectories (`positions`), the `interactions` view and the `pet` events, for a
//! [`SiteGeometry`]. Definitions are in `docs/movements.md`; in short:
//!
//! - **movement**: a user's leg zones (kind `approach` or `exit`) in the order visited,
//!   as runs of consecutive samples inside one zone. With at least two runs the origin
//!   is the first run's zone, the destination the last's; one run is no movement.
//!   Named `origin→destination` by the zones' `approach` labels.
//! - **turn**: the signed heading change Δ from the entry heading (first sample of the
//!   origin run to the first sample after it) to the exit heading (the sample before
//!   the destination run to its last sample), counter-clockwise positive in the y-up
//!   frame, so Δ > 0 is a left turn: |Δ| < 45° through, 45° ≤ |Δ| ≤ 135° left (Δ > 0)
//!   or right (Δ < 0), |Δ| > 135° u-turn.
//! - **crosswalk crossing** (pedestrians and cyclists): a run of samples inside a
//!   `crosswalk` zone whose entry and exit points (the samples just outside, or the
//!   first / last inside when the track starts / ends there) are at least half the
//!   crosswalk's length apart along its axis (the direction of its longest edge).
//! - **conflict**: one row per pair: the instant of minimum `ttc_s` among the pair's
//!   interaction instants with `ttc_s ≤ conflicts.ttc_max_s`, else the pair's observed
//!   PET event if `pet_s ≤ conflicts.pet_max_s`; typed by the angle between the two
//!   headings (SSAM: rear-end < 30°, crossing > 85°, lane change between), located
//!   (users' midpoint at the TTC instant, else the PET conflict point) and labelled
//!   with the `conflict_area` zone containing that point.
//! - **count lines**: see [`crate::count_lines`].

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, Schema};
use crosswatch_geometry::{SiteGeometry, ZoneKind};
use crosswatch_schema::formula::ConflictParams;

use crate::Result;
use crate::count_lines::{self, LineCount, LineCrossing};
use crate::partition::Owned;
use crate::pet::{PetEvent, Trajectory};

/// Turn classes (and `crossing` for a crosswalk crossing).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Turn {
    Left,
    Through,
    Right,
    UTurn,
    Crossing,
}

impl Turn {
    pub fn as_str(self) -> &'static str {
        match self {
            Turn::Left => "left",
            Turn::Through => "through",
            Turn::Right => "right",
            Turn::UTurn => "u_turn",
            Turn::Crossing => "crossing",
        }
    }
}

/// Signed angle from `a` to `b` in degrees, (−180, 180], counter-clockwise positive.
pub fn signed_angle_deg(a: [f64; 2], b: [f64; 2]) -> f64 {
    let cross = a[0] * b[1] - a[1] * b[0];
    let dot = a[0] * b[0] + a[1] * b[1];
    cross.atan2(dot).to_degrees()
}

/// The turn for a heading change Δ (degrees, counter-clockwise positive, y-up).
pub fn classify_turn(delta_deg: f64) -> Turn {
    let m = delta_deg.abs();
    if m < 45.0 {
        Turn::Through
    } else if m <= 135.0 {
        if delta_deg > 0.0 {
            Turn::Left
        } else {
            Turn::Right
        }
    } else {
        Turn::UTurn
    }
}

/// One row of `movements`.
#[derive(Debug, Clone, PartialEq)]
pub struct Movement {
    pub site: String,
    pub object_id: i64,
    pub class: String,
    pub origin: String,
    pub destination: String,
    pub movement: String,
    pub turn: Turn,
    pub t_enter_s: f64,
    pub t_exit_s: f64,
}

/// Runs (zone index, first sample, last sample) of consecutive samples inside one
/// zone of `zones` (first listed zone wins where zones overlap).
fn runs(tr: &Trajectory, zones: &[usize], site: &SiteGeometry) -> Vec<(usize, usize, usize)> {
    let mut out: Vec<(usize, usize, usize)> = Vec::new();
    let mut prev: Option<usize> = None;
    for k in 0..tr.t_s.len() {
        let z = zones
            .iter()
            .copied()
            .find(|&z| site.zones[z].contains(tr.x_m[k], tr.y_m[k]));
        match (z, prev) {
            (Some(z), Some(p)) if z == p => out.last_mut().expect("open run").2 = k,
            (Some(z), _) => out.push((z, k, k)),
            (None, _) => {}
        }
        prev = z;
    }
    out
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn point(tr: &Trajectory, k: usize) -> [f64; 2] {
    [tr.x_m[k], tr.y_m[k]]
}

/// Every user's movement and crosswalk crossings, ordered by site, object, time.
/// Trajectories of other sites than `site.site` are ignored.
pub fn movements(site: &SiteGeometry, trajs: &[Trajectory]) -> Vec<Movement> {
    let legs: Vec<usize> = (0..site.zones.len())
        .filter(|&z| site.zones[z].kind.is_leg())
        .collect();
    let crosswalks: Vec<usize> = (0..site.zones.len())
        .filter(|&z| site.zones[z].kind == ZoneKind::Crosswalk)
        .collect();
    let mut out = Vec::new();
    for tr in trajs.iter().filter(|t| t.site == site.site) {
        let row = |origin: &str, destination: &str, movement: String, turn, t0, t1| Movement {
            site: tr.site.clone(),
            object_id: tr.object_id,
            class: tr.class.clone(),
            origin: origin.to_owned(),
            destination: destination.to_owned(),
            movement,
            turn,
            t_enter_s: t0,
            t_exit_s: t1,
        };
        let r = runs(tr, &legs, site);
        if r.len() >= 2 {
            let (o, i0, i1) = r[0];
            let (d, j0, j1) = *r.last().expect("two runs");
            let entry = sub(point(tr, i1 + 1), point(tr, i0));
            let exit = sub(point(tr, j1), point(tr, j0 - 1));
            let turn = classify_turn(signed_angle_deg(entry, exit));
            let (o, d) = (site.zones[o].label(), site.zones[d].label());
            out.push(row(o, d, format!("{o}→{d}"), turn, tr.t_s[i0], tr.t_s[j1]));
        }
        if matches!(tr.class.as_str(), "pedestrian" | "cyclist") {
            for (z, k0, k1) in runs(tr, &crosswalks, site) {
                let zone = &site.zones[z];
                let (axis, lo, hi) = long_axis(&zone.polygon);
                let before = point(tr, k0.saturating_sub(1));
                let after = point(tr, (k1 + 1).min(tr.t_s.len() - 1));
                let proj = |p: [f64; 2]| p[0] * axis[0] + p[1] * axis[1];
                if (proj(after) - proj(before)).abs() >= 0.5 * (hi - lo) {
                    let l = zone.label();
                    out.push(row(
                        l,
                        l,
                        l.to_owned(),
                        Turn::Crossing,
                        tr.t_s[k0],
                        tr.t_s[k1],
                    ));
                }
            }
        }
    }
    out.sort_by(|a, b| {
        (&a.site, a.object_id)
            .cmp(&(&b.site, b.object_id))
            .then(a.t_enter_s.total_cmp(&b.t_enter_s))
    });
    out
}

/// Unit direction of a polygon's longest edge, and the extent of its vertices
/// projected on it.
fn long_axis(ring: &[[f64; 2]]) -> ([f64; 2], f64, f64) {
    let n = ring.len();
    let (mut best, mut len) = ([1.0, 0.0], 0.0);
    for i in 0..n {
        let e = sub(ring[(i + 1) % n], ring[i]);
        let l = e[0].hypot(e[1]);
        if l > len {
            (best, len) = ([e[0] / l, e[1] / l], l);
        }
    }
    let proj: Vec<f64> = ring
        .iter()
        .map(|p| p[0] * best[0] + p[1] * best[1])
        .collect();
    let lo = proj.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = proj.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (best, lo, hi)
}

/// One row of `tmc`: vehicle-style movements (not crosswalk crossings) by the
/// interval of `t_enter_s`, class and approach (origin).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TmcRow {
    pub site: String,
    pub interval_start_s: i64,
    pub class: String,
    pub approach: String,
    pub left: i64,
    pub through: i64,
    pub right: i64,
    pub u_turn: i64,
}

fn interval_start(t: f64, interval_s: f64) -> f64 {
    (t / interval_s).floor() * interval_s
}

/// Turning-movement counts per `interval_s` (intervals of `t_enter_s`).
pub fn tmc(movements: &[Movement], interval_s: f64) -> Vec<TmcRow> {
    let mut acc: BTreeMap<(String, i64, String, String), [i64; 4]> = BTreeMap::new();
    for m in movements.iter().filter(|m| m.turn != Turn::Crossing) {
        let start = interval_start(m.t_enter_s, interval_s).round() as i64;
        let c = acc
            .entry((m.site.clone(), start, m.class.clone(), m.origin.clone()))
            .or_default();
        c[match m.turn {
            Turn::Left => 0,
            Turn::Through => 1,
            Turn::Right => 2,
            _ => 3,
        }] += 1;
    }
    acc.into_iter()
        .map(|((site, interval_start_s, class, approach), c)| TmcRow {
            site,
            interval_start_s,
            class,
            approach,
            left: c[0],
            through: c[1],
            right: c[2],
            u_turn: c[3],
        })
        .collect()
}

/// The busiest rolling window of one length for one class.
#[derive(Debug, Clone, PartialEq)]
pub struct Peak {
    pub site: String,
    /// The UTC day the window starts on.
    pub date: String,
    pub class: String,
    /// 3600 (peak hour) or 900 (peak 15 minutes).
    pub window_s: f64,
    /// Start of the window: the `t_enter_s` of its first movement.
    pub start_s: f64,
    /// Movements (not crosswalk crossings) entering in [start_s, start_s + window_s).
    pub users: i64,
}

/// Peak hour and peak 15 minutes of one day (`date`) per site and class, rolling:
/// the window may start at the `t_enter_s` of any movement the day owns (`owned`),
/// the exact maximum over all window positions; a window counts every movement of
/// `movements` that enters in it (so one starting late in the day runs into the
/// next). Ties go to the earliest window.
pub fn peak_periods(movements: &[Movement], owned: &Owned, date: &str) -> Vec<Peak> {
    let mut times: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    for m in movements.iter().filter(|m| m.turn != Turn::Crossing) {
        times
            .entry((m.site.clone(), m.class.clone()))
            .or_default()
            .push(m.t_enter_s);
    }
    let mut out = Vec::new();
    for ((site, class), mut t) in times {
        t.sort_by(f64::total_cmp);
        let Some(first_owned) = t.iter().position(|&x| owned.contains_s(x)) else {
            continue;
        };
        for window_s in [3600.0, 900.0] {
            let (mut best, mut start, mut j) = (0usize, t[first_owned], 0usize);
            for i in 0..t.len() {
                if !owned.contains_s(t[i]) {
                    continue;
                }
                j = j.max(i);
                while j < t.len() && t[j] < t[i] + window_s {
                    j += 1;
                }
                if j - i > best {
                    (best, start) = (j - i, t[i]);
                }
            }
            out.push(Peak {
                site: site.clone(),
                date: date.to_owned(),
                class: class.clone(),
                window_s,
                start_s: start,
                users: best as i64,
            });
        }
    }
    out
}

/// One instant of a pair from the `interactions` view.
#[derive(Debug, Clone, PartialEq)]
pub struct InteractionSample {
    pub site: String,
    pub object_a: i64,
    pub object_b: i64,
    pub t_s: f64,
    pub ttc_s: Option<f64>,
    pub pet_pred_s: Option<f64>,
    pub speed_a_mps: Option<f64>,
    pub speed_b_mps: Option<f64>,
}

/// Conflict types by heading angle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ConflictType {
    RearEnd,
    LaneChange,
    Crossing,
    /// A heading could not be found (a user never moved 0.5 m).
    Unclassified,
}

impl ConflictType {
    pub fn as_str(self) -> &'static str {
        match self {
            ConflictType::RearEnd => "rear_end",
            ConflictType::LaneChange => "lane_change",
            ConflictType::Crossing => "crossing",
            ConflictType::Unclassified => "unclassified",
        }
    }
}

/// SSAM's rule: rear-end below `rear_end_max_deg`, crossing above
/// `crossing_min_deg`, lane change in between (both bounds belong to lane change).
pub fn classify_conflict(angle_deg: f64, p: &ConflictParams) -> ConflictType {
    if angle_deg < p.rear_end_max_deg {
        ConflictType::RearEnd
    } else if angle_deg > p.crossing_min_deg {
        ConflictType::Crossing
    } else {
        ConflictType::LaneChange
    }
}

/// One row of `conflicts`.
#[derive(Debug, Clone, PartialEq)]
pub struct Conflict {
    pub site: String,
    pub object_a: i64,
    pub object_b: i64,
    pub t_s: f64,
    pub conflict_type: ConflictType,
    pub angle_deg: Option<f64>,
    pub movement_a: Option<String>,
    pub movement_b: Option<String>,
    pub ttc_min_s: Option<f64>,
    pub pet_s: Option<f64>,
    pub speed_a_mps: Option<f64>,
    pub speed_b_mps: Option<f64>,
    /// `serious` or `slight`.
    pub severity: &'static str,
    /// Where the conflict happened: the midpoint of the two users at `t_s` (TTC
    /// rows) or the PET conflict point (PET-only rows).
    pub x_m: f64,
    pub y_m: f64,
    /// The first listed `conflict_area` zone containing (x_m, y_m); None outside.
    pub zone: Option<String>,
}

/// Index of the first sample at or after `t` (the last sample when none).
fn sample_at(tr: &Trajectory, t: f64) -> usize {
    tr.t_s
        .partition_point(|&s| s < t - 1e-6)
        .min(tr.t_s.len() - 1)
}

/// A user's heading at `t`: the direction of its most recent displacement of at
/// least 0.5 m ending at the sample at or after `t` (looking forward when it had
/// not yet moved that far). For a moving user this is the direction of its
/// `speeds` velocity; a stopped user keeps the direction it last moved in.
pub fn heading_at(tr: &Trajectory, t: f64) -> Option<[f64; 2]> {
    const MIN_M: f64 = 0.5;
    let k = sample_at(tr, t);
    let p = point(tr, k);
    let far = |j: usize| {
        let d = sub(p, point(tr, j));
        d[0].hypot(d[1]) >= MIN_M
    };
    if let Some(j) = (0..k).rev().find(|&j| far(j)) {
        return Some(sub(p, point(tr, j)));
    }
    (k + 1..tr.t_s.len())
        .find(|&j| far(j))
        .map(|j| sub(point(tr, j), p))
}

/// Speed at `t` as `speeds` defines it (backward difference over `window_s` ending at
/// the sample at or after `t`); forward to the next sample for a first sample.
pub fn speed_at(tr: &Trajectory, t: f64, window_s: f64) -> Option<f64> {
    let k = sample_at(tr, t);
    let j = if k == 0 {
        if tr.t_s.len() < 2 {
            return None;
        }
        1
    } else {
        tr.t_s
            .partition_point(|&s| s < tr.t_s[k] - window_s - 1e-6)
            .min(k - 1)
    };
    let dt = (tr.t_s[k] - tr.t_s[j]).abs();
    let d = sub(point(tr, k), point(tr, j));
    (dt > 0.0).then(|| d[0].hypot(d[1]) / dt)
}

/// Unsigned angle between two headings, degrees in [0, 180].
pub fn angle_between_deg(a: [f64; 2], b: [f64; 2]) -> f64 {
    signed_angle_deg(a, b).abs()
}

/// Typed conflicts, one per pair (see the module docs). `speed_window_s` is
/// `speed.window_s` (speeds of PET-only rows).
pub fn conflicts(
    trajs: &[Trajectory],
    interactions: &[InteractionSample],
    pet_events: &[PetEvent],
    movements: &[Movement],
    params: &ConflictParams,
    speed_window_s: f64,
) -> Vec<Conflict> {
    let by_id: HashMap<(&str, i64), &Trajectory> = trajs
        .iter()
        .map(|t| ((t.site.as_str(), t.object_id), t))
        .collect();
    // A user's movement: its leg movement, else its first crosswalk crossing.
    let mut movement_of: HashMap<(&str, i64), &str> = HashMap::new();
    for m in movements {
        let key = (m.site.as_str(), m.object_id);
        if m.turn != Turn::Crossing || !movement_of.contains_key(&key) {
            movement_of.insert(key, m.movement.as_str());
        }
    }
    let mut ttc_best: BTreeMap<(&str, i64, i64), &InteractionSample> = BTreeMap::new();
    for s in interactions {
        let Some(ttc) = s.ttc_s.filter(|&t| t <= params.ttc_max_s) else {
            continue;
        };
        ttc_best
            .entry((s.site.as_str(), s.object_a, s.object_b))
            .and_modify(|b| {
                let old = b.ttc_s.expect("kept rows have TTC");
                if ttc < old || (ttc == old && s.t_s < b.t_s) {
                    *b = s;
                }
            })
            .or_insert(s);
    }
    let pet_of: BTreeMap<(&str, i64, i64), &PetEvent> = pet_events
        .iter()
        .filter(|e| e.pet_s <= params.pet_max_s)
        .map(|e| ((e.site.as_str(), e.object_a, e.object_b), e))
        .collect();
    let mut keys: Vec<(&str, i64, i64)> = ttc_best.keys().chain(pet_of.keys()).copied().collect();
    keys.sort();
    keys.dedup();
    let mut out = Vec::new();
    for key in keys {
        let (site, a, b) = key;
        let (Some(ta), Some(tb)) = (by_id.get(&(site, a)), by_id.get(&(site, b))) else {
            continue;
        };
        let pet = pet_of.get(&key).copied();
        let (t_s, t_a, t_b, ttc_min_s, speed_a, speed_b) = match ttc_best.get(&key) {
            Some(s) => (s.t_s, s.t_s, s.t_s, s.ttc_s, s.speed_a_mps, s.speed_b_mps),
            None => {
                let e = pet.expect("a key is in one of the two maps");
                (
                    e.t_a_s.max(e.t_b_s),
                    e.t_a_s,
                    e.t_b_s,
                    None,
                    speed_at(ta, e.t_a_s, speed_window_s),
                    speed_at(tb, e.t_b_s, speed_window_s),
                )
            }
        };
        let angle = match (heading_at(ta, t_a), heading_at(tb, t_b)) {
            (Some(ha), Some(hb)) => Some(angle_between_deg(ha, hb)),
            _ => None,
        };
        let pet_s = pet.map(|e| e.pet_s);
        let (x_m, y_m) = match (ttc_min_s, pet) {
            (Some(_), _) | (None, None) => {
                let (pa, pb) = (point(ta, sample_at(ta, t_s)), point(tb, sample_at(tb, t_s)));
                ((pa[0] + pb[0]) / 2.0, (pa[1] + pb[1]) / 2.0)
            }
            (None, Some(e)) => (e.x_m, e.y_m),
        };
        let serious = ttc_min_s.is_some_and(|t| t <= params.serious_ttc_max_s)
            || pet_s.is_some_and(|p| p <= params.serious_pet_max_s);
        out.push(Conflict {
            site: site.to_owned(),
            object_a: a,
            object_b: b,
            t_s,
            conflict_type: angle
                .map_or(ConflictType::Unclassified, |g| classify_conflict(g, params)),
            angle_deg: angle,
            movement_a: movement_of.get(&(site, a)).map(|s| s.to_string()),
            movement_b: movement_of.get(&(site, b)).map(|s| s.to_string()),
            ttc_min_s,
            pet_s,
            speed_a_mps: speed_a,
            speed_b_mps: speed_b,
            severity: if serious { "serious" } else { "slight" },
            x_m,
            y_m,
            zone: None,
        });
    }
    out
}

/// An unordered movement pair, sorted; a user without a movement is `-`.
fn pair(c: &Conflict) -> (String, String) {
    let a = c.movement_a.clone().unwrap_or_else(|| "-".into());
    let b = c.movement_b.clone().unwrap_or_else(|| "-".into());
    if a <= b { (a, b) } else { (b, a) }
}

/// One row of `conflict_counts`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConflictCount {
    pub site: String,
    pub interval_start_s: i64,
    pub movement_a: String,
    pub movement_b: String,
    pub conflict_type: String,
    pub severity: String,
    pub conflicts: i64,
}

/// Conflicts by interval of `t_s`, unordered movement pair, type and severity.
pub fn conflict_counts(conflicts: &[Conflict], interval_s: f64) -> Vec<ConflictCount> {
    let mut acc: BTreeMap<(String, i64, String, String, &str, &str), i64> = BTreeMap::new();
    for c in conflicts {
        let (a, b) = pair(c);
        let start = interval_start(c.t_s, interval_s).round() as i64;
        *acc.entry((
            c.site.clone(),
            start,
            a,
            b,
            c.conflict_type.as_str(),
            c.severity,
        ))
        .or_default() += 1;
    }
    acc.into_iter()
        .map(
            |((site, interval_start_s, movement_a, movement_b, t, s), n)| ConflictCount {
                site,
                interval_start_s,
                movement_a,
                movement_b,
                conflict_type: t.to_owned(),
                severity: s.to_owned(),
                conflicts: n,
            },
        )
        .collect()
}

/// One row of `movement_pair_risk`.
#[derive(Debug, Clone, PartialEq)]
pub struct PairRisk {
    pub site: String,
    /// The UTC day of the movements and conflicts counted.
    pub date: String,
    pub movement_a: String,
    pub movement_b: String,
    pub conflicts: i64,
    pub serious: i64,
    /// Users of the pair: users of movement_a plus users of movement_b (once when
    /// they are the same movement).
    pub users: i64,
    pub conflicts_per_1000_users: f64,
    /// 1 = most conflicts per 1,000 users (ties: more conflicts, then names).
    pub rank: i64,
}

/// Movement pairs with at least one conflict, ranked by conflicts per 1,000 users of
/// the pair, over one day (`date`: `movements` and `conflicts` are that day's). A
/// user without a movement counts as the movement `-`, which has no users: such a
/// pair's rate is 0 (ranked last).
pub fn rank_movement_pairs(
    movements: &[Movement],
    conflicts: &[Conflict],
    date: &str,
) -> Vec<PairRisk> {
    let mut users: HashMap<(&str, &str), i64> = HashMap::new();
    for m in movements {
        *users
            .entry((m.site.as_str(), m.movement.as_str()))
            .or_default() += 1;
    }
    let mut acc: BTreeMap<(String, String, String), (i64, i64)> = BTreeMap::new();
    for c in conflicts {
        let (a, b) = pair(c);
        let e = acc.entry((c.site.clone(), a, b)).or_default();
        e.0 += 1;
        e.1 += i64::from(c.severity == "serious");
    }
    let mut out: Vec<PairRisk> = acc
        .into_iter()
        .map(|((site, a, b), (n, serious))| {
            let u = |m: &str| users.get(&(site.as_str(), m)).copied().unwrap_or(0);
            let pair_users = if a == b { u(&a) } else { u(&a) + u(&b) };
            PairRisk {
                conflicts_per_1000_users: if pair_users > 0 {
                    1000.0 * n as f64 / pair_users as f64
                } else {
                    0.0
                },
                site,
                date: date.to_owned(),
                movement_a: a,
                movement_b: b,
                conflicts: n,
                serious,
                users: pair_users,
                rank: 0,
            }
        })
        .collect();
    out.sort_by(|x, y| {
        x.site
            .cmp(&y.site)
            .then(
                y.conflicts_per_1000_users
                    .total_cmp(&x.conflicts_per_1000_users),
            )
            .then(y.conflicts.cmp(&x.conflicts))
            .then((&x.movement_a, &x.movement_b).cmp(&(&y.movement_a, &y.movement_b)))
    });
    let mut rank = 0;
    for k in 0..out.len() {
        rank = if k > 0 && out[k].site == out[k - 1].site {
            rank + 1
        } else {
            1
        };
        out[k].rank = rank;
    }
    out
}

/// Labels each conflict with the first listed `conflict_area` zone containing its
/// location (None outside every conflict area).
pub fn label_conflict_areas(site: &SiteGeometry, conflicts: &mut [Conflict]) {
    for c in conflicts {
        c.zone = site
            .zones
            .iter()
            .find(|z| z.kind == ZoneKind::ConflictArea && z.contains(c.x_m, c.y_m))
            .map(|z| z.name.clone());
    }
}

/// One row of `zone_conflict_counts`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ZoneConflictCount {
    pub site: String,
    pub zone: String,
    pub interval_start_s: i64,
    pub conflict_type: String,
    pub severity: String,
    pub conflicts: i64,
}

/// Conflicts inside a conflict area, by zone, interval of `t_s`, type and severity.
/// Conflicts outside every conflict area are not counted here.
pub fn zone_conflict_counts(conflicts: &[Conflict], interval_s: f64) -> Vec<ZoneConflictCount> {
    let mut acc: BTreeMap<(String, String, i64, &str, &str), i64> = BTreeMap::new();
    for c in conflicts {
        let Some(zone) = &c.zone else { continue };
        let start = interval_start(c.t_s, interval_s).round() as i64;
        *acc.entry((
            c.site.clone(),
            zone.clone(),
            start,
            c.conflict_type.as_str(),
            c.severity,
        ))
        .or_default() += 1;
    }
    acc.into_iter()
        .map(
            |((site, zone, interval_start_s, t, s), n)| ZoneConflictCount {
                site,
                zone,
                interval_start_s,
                conflict_type: t.to_owned(),
                severity: s.to_owned(),
                conflicts: n,
            },
        )
        .collect()
}

/// Everything the site views hold, for one formula version.
#[derive(Debug, Clone, Default)]
pub struct SiteViews {
    pub movements: Vec<Movement>,
    pub tmc: Vec<TmcRow>,
    pub tmc_peaks: Vec<Peak>,
    pub conflicts: Vec<Conflict>,
    pub conflict_counts: Vec<ConflictCount>,
    pub movement_pair_risk: Vec<PairRisk>,
    pub line_crossings: Vec<LineCrossing>,
    pub line_counts: Vec<LineCount>,
    pub zone_conflict_counts: Vec<ZoneConflictCount>,
}

/// Computes every site view of one day (`date`, owning `owned`) from what the
/// partition read: the movements, conflicts and crossings of every trajectory,
/// kept where the day owns them (see [`crate::partition`]); interval counts over
/// all of them, kept where the day owns the interval's start; the day's peaks and
/// movement-pair ranking.
pub fn site_views(
    site: &SiteGeometry,
    trajs: &[Trajectory],
    interactions: &[InteractionSample],
    pet_events: &[PetEvent],
    params: &crosswatch_schema::FormulaParams,
    owned: &Owned,
    date: &str,
) -> SiteViews {
    let movements = movements(site, trajs);
    let interval = params.counts.interval_s;
    let mut conflicts = conflicts(
        trajs,
        interactions,
        pet_events,
        &movements,
        &params.conflicts,
        params.speed.window_s,
    );
    label_conflict_areas(site, &mut conflicts);
    let line_crossings = count_lines::line_crossings(site, trajs);
    let starts = |t: i64| owned.contains_s(t as f64);
    let mut views = SiteViews {
        line_counts: count_lines::line_counts(&line_crossings, interval),
        zone_conflict_counts: zone_conflict_counts(&conflicts, interval),
        tmc: tmc(&movements, interval),
        tmc_peaks: peak_periods(&movements, owned, date),
        conflict_counts: conflict_counts(&conflicts, interval),
        ..SiteViews::default()
    };
    views.line_counts.retain(|r| starts(r.interval_start_s));
    views
        .zone_conflict_counts
        .retain(|r| starts(r.interval_start_s));
    views.tmc.retain(|r| starts(r.interval_start_s));
    views.conflict_counts.retain(|r| starts(r.interval_start_s));
    views.movements = movements
        .into_iter()
        .filter(|m| owned.contains_s(m.t_enter_s))
        .collect();
    views.conflicts = conflicts
        .into_iter()
        .filter(|c| owned.contains_s(c.t_s))
        .collect();
    views.line_crossings = line_crossings
        .into_iter()
        .filter(|c| owned.contains_s(c.t_s))
        .collect();
    views.movement_pair_risk = rank_movement_pairs(&views.movements, &views.conflicts, date);
    views
}

enum Col {
    S(Vec<Option<String>>),
    F(Vec<Option<f64>>),
    I(Vec<i64>),
}

fn batch(cols: Vec<(&str, Col)>, version: i64) -> Result<RecordBatch> {
    let n = match &cols[0].1 {
        Col::S(v) => v.len(),
        Col::F(v) => v.len(),
        Col::I(v) => v.len(),
    };
    let mut fields = Vec::new();
    let mut arrays: Vec<ArrayRef> = Vec::new();
    for (name, col) in cols {
        let (ty, nullable, a): (DataType, bool, ArrayRef) = match col {
            Col::S(v) => (DataType::Utf8, true, Arc::new(StringArray::from(v))),
            Col::F(v) => (DataType::Float64, true, Arc::new(Float64Array::from(v))),
            Col::I(v) => (DataType::Int64, false, Arc::new(Int64Array::from(v))),
        };
        fields.push(Field::new(name, ty, nullable));
        arrays.push(a);
    }
    fields.push(Field::new("formula_version", DataType::Int64, false));
    arrays.push(Arc::new(Int64Array::from_value(version, n)));
    Ok(RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays)?)
}

fn s<T>(rows: &[T], f: impl Fn(&T) -> String) -> Col {
    Col::S(rows.iter().map(|r| Some(f(r))).collect())
}
fn so<T>(rows: &[T], f: impl Fn(&T) -> Option<String>) -> Col {
    Col::S(rows.iter().map(f).collect())
}
fn fo<T>(rows: &[T], f: impl Fn(&T) -> Option<f64>) -> Col {
    Col::F(rows.iter().map(f).collect())
}
fn i<T>(rows: &[T], f: impl Fn(&T) -> i64) -> Col {
    Col::I(rows.iter().map(f).collect())
}

impl SiteViews {
    /// The record batch of one site view (see [`crate::views::VIEWS`]).
    pub fn batch(&self, view: &str, version: i64) -> Result<RecordBatch> {
        match view {
            "movements" => {
                let r = &self.movements;
                batch(
                    vec![
                        ("site", s(r, |m| m.site.clone())),
                        ("object_id", i(r, |m| m.object_id)),
                        ("class", s(r, |m| m.class.clone())),
                        ("origin", s(r, |m| m.origin.clone())),
                        ("destination", s(r, |m| m.destination.clone())),
                        ("movement", s(r, |m| m.movement.clone())),
                        ("turn", s(r, |m| m.turn.as_str().into())),
                        ("t_enter_s", fo(r, |m| Some(m.t_enter_s))),
                        ("t_exit_s", fo(r, |m| Some(m.t_exit_s))),
                    ],
                    version,
                )
            }
            "tmc" => {
                let r = &self.tmc;
                batch(
                    vec![
                        ("site", s(r, |m| m.site.clone())),
                        ("interval_start_s", i(r, |m| m.interval_start_s)),
                        ("class", s(r, |m| m.class.clone())),
                        ("approach", s(r, |m| m.approach.clone())),
                        ("left", i(r, |m| m.left)),
                        ("through", i(r, |m| m.through)),
                        ("right", i(r, |m| m.right)),
                        ("u_turn", i(r, |m| m.u_turn)),
                    ],
                    version,
                )
            }
            "tmc_peaks" => {
                let r = &self.tmc_peaks;
                batch(
                    vec![
                        ("site", s(r, |m| m.site.clone())),
                        ("date", s(r, |m| m.date.clone())),
                        ("class", s(r, |m| m.class.clone())),
                        ("window_s", fo(r, |m| Some(m.window_s))),
                        ("start_s", fo(r, |m| Some(m.start_s))),
                        ("users", i(r, |m| m.users)),
                    ],
                    version,
                )
            }
            "conflicts" => {
                let r = &self.conflicts;
                batch(
                    vec![
                        ("site", s(r, |c| c.site.clone())),
                        ("object_a", i(r, |c| c.object_a)),
                        ("object_b", i(r, |c| c.object_b)),
                        ("t_s", fo(r, |c| Some(c.t_s))),
                        ("type", s(r, |c| c.conflict_type.as_str().into())),
                        ("angle_deg", fo(r, |c| c.angle_deg)),
                        ("movement_a", so(r, |c| c.movement_a.clone())),
                        ("movement_b", so(r, |c| c.movement_b.clone())),
                        ("ttc_min_s", fo(r, |c| c.ttc_min_s)),
                        ("pet_s", fo(r, |c| c.pet_s)),
                        ("speed_a_mps", fo(r, |c| c.speed_a_mps)),
                        ("speed_b_mps", fo(r, |c| c.speed_b_mps)),
                        ("severity", s(r, |c| c.severity.into())),
                        ("x_m", fo(r, |c| Some(c.x_m))),
                        ("y_m", fo(r, |c| Some(c.y_m))),
                        ("zone", so(r, |c| c.zone.clone())),
                    ],
                    version,
                )
            }
            "conflict_counts" => {
                let r = &self.conflict_counts;
                batch(
                    vec![
                        ("site", s(r, |c| c.site.clone())),
                        ("interval_start_s", i(r, |c| c.interval_start_s)),
                        ("movement_a", s(r, |c| c.movement_a.clone())),
                        ("movement_b", s(r, |c| c.movement_b.clone())),
                        ("type", s(r, |c| c.conflict_type.clone())),
                        ("severity", s(r, |c| c.severity.clone())),
                        ("conflicts", i(r, |c| c.conflicts)),
                    ],
                    version,
                )
            }
            "movement_pair_risk" => {
                let r = &self.movement_pair_risk;
                batch(
                    vec![
                        ("site", s(r, |c| c.site.clone())),
                        ("date", s(r, |c| c.date.clone())),
                        ("movement_a", s(r, |c| c.movement_a.clone())),
                        ("movement_b", s(r, |c| c.movement_b.clone())),
                        ("conflicts", i(r, |c| c.conflicts)),
                        ("serious", i(r, |c| c.serious)),
                        ("users", i(r, |c| c.users)),
                        (
                            "conflicts_per_1000_users",
                            fo(r, |c| Some(c.conflicts_per_1000_users)),
                        ),
                        ("rank", i(r, |c| c.rank)),
                    ],
                    version,
                )
            }
            "line_crossings" => {
                let r = &self.line_crossings;
                batch(
                    vec![
                        ("site", s(r, |c| c.site.clone())),
                        ("line", s(r, |c| c.line.clone())),
                        ("object_id", i(r, |c| c.object_id)),
                        ("class", s(r, |c| c.class.clone())),
                        ("direction", s(r, |c| c.direction.as_str().into())),
                        ("t_s", fo(r, |c| Some(c.t_s))),
                        ("x_m", fo(r, |c| Some(c.x_m))),
                        ("y_m", fo(r, |c| Some(c.y_m))),
                    ],
                    version,
                )
            }
            "line_counts" => {
                let r = &self.line_counts;
                batch(
                    vec![
                        ("site", s(r, |c| c.site.clone())),
                        ("line", s(r, |c| c.line.clone())),
                        ("class", s(r, |c| c.class.clone())),
                        ("direction", s(r, |c| c.direction.clone())),
                        ("interval_start_s", i(r, |c| c.interval_start_s)),
                        ("users", i(r, |c| c.users)),
                        ("crossings", i(r, |c| c.crossings)),
                    ],
                    version,
                )
            }
            "zone_conflict_counts" => {
                let r = &self.zone_conflict_counts;
                batch(
                    vec![
                        ("site", s(r, |c| c.site.clone())),
                        ("zone", s(r, |c| c.zone.clone())),
                        ("interval_start_s", i(r, |c| c.interval_start_s)),
                        ("type", s(r, |c| c.conflict_type.clone())),
                        ("severity", s(r, |c| c.severity.clone())),
                        ("conflicts", i(r, |c| c.conflicts)),
                    ],
                    version,
                )
            }
            other => Err(crate::QueryError::Internal(format!("no site view {other}"))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turn_bands_and_sign() {
        // Heading north, then west: counter-clockwise, a left turn in a y-up frame.
        assert_eq!(
            classify_turn(signed_angle_deg([0.0, 1.0], [-1.0, 0.0])),
            Turn::Left
        );
        assert_eq!(
            classify_turn(signed_angle_deg([0.0, 1.0], [1.0, 0.0])),
            Turn::Right
        );
        assert_eq!(classify_turn(44.9), Turn::Through);
        assert_eq!(classify_turn(-45.0), Turn::Right);
        assert_eq!(classify_turn(135.0), Turn::Left);
        assert_eq!(classify_turn(-135.1), Turn::UTurn);
        assert_eq!(
            classify_turn(signed_angle_deg([0.0, 1.0], [0.0, -1.0])),
            Turn::UTurn
        );
    }

    #[test]
    fn ssam_angle_bands() {
        let p = ConflictParams::default();
        assert_eq!(classify_conflict(29.9, &p), ConflictType::RearEnd);
        assert_eq!(classify_conflict(30.0, &p), ConflictType::LaneChange);
        assert_eq!(classify_conflict(85.0, &p), ConflictType::LaneChange);
        assert_eq!(classify_conflict(85.1, &p), ConflictType::Crossing);
    }

    #[test]
    fn peaks_roll_over_any_start() {
        let m = |t: f64| Movement {
            site: "s".into(),
            object_id: 0,
            class: "vehicle".into(),
            origin: "N".into(),
            destination: "S".into(),
            movement: "N→S".into(),
            turn: Turn::Through,
            t_enter_s: t,
            t_exit_s: t + 5.0,
        };
        // 0, then four in 850..1700: the peak 15 min starts at 850 (not on a quarter).
        let rows: Vec<Movement> = [0.0, 850.0, 900.0, 1000.0, 1700.0, 5000.0]
            .into_iter()
            .map(m)
            .collect();
        let p = peak_periods(&rows, &Owned::everything(), "1970-01-01");
        let q15 = p.iter().find(|p| p.window_s == 900.0).unwrap();
        assert_eq!((q15.start_s, q15.users), (850.0, 4));
        let h = p.iter().find(|p| p.window_s == 3600.0).unwrap();
        assert_eq!((h.start_s, h.users), (0.0, 5));
    }
}
