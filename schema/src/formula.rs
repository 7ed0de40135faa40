//! Formula parameters: the versioned knobs of every derived view.
//!
//! A formula set is stored in the log as canonical JSON; its sha256 identifies it.
//! Changing one value (`risk.theta_s = 0.7`) makes a new formula version, and
//! deriving it never touches video. Keys are dotted paths into this struct.

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::{RoadUserClass, SchemaError};

/// Every parameter of the derived views. Defaults are the thesis's (formula version 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormulaParams {
    pub speed: SpeedParams,
    pub ttc: TtcParams,
    pub interactions: InteractionParams,
    pub pet: PetParams,
    pub risk: RiskParams,
    pub grid: GridParams,
    pub counts: CountParams,
    /// Conflict typing and thresholds (added later: absent in older stored sets,
    /// which parse with the defaults; omitted from the canonical JSON while default
    /// so the hashes of older sets do not change).
    #[serde(default, skip_serializing_if = "ConflictParams::is_default")]
    pub conflicts: ConflictParams,
    /// How interaction instants are joined into encounters (added later, omitted
    /// from the canonical JSON while default, as `conflicts`).
    #[serde(default, skip_serializing_if = "EncounterParams::is_default")]
    pub encounters: EncounterParams,
    /// Road users' footprints for the footprint TTC and PET (added later, omitted
    /// from the canonical JSON while default, as `conflicts`).
    #[serde(default, skip_serializing_if = "FootprintParams::is_default")]
    pub footprint: FootprintParams,
    /// sha256 of the site geometry's canonical JSON the site views were derived
    /// with ([`crate::SiteGeometry::sha256`]); a changed polygon is a new formula
    /// version. None: no site geometry (no movement / conflict views).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub site_geometry_sha256: Option<String>,
}

/// Conflict thresholds and typing by the angle between the two users' headings:
/// SSAM's defaults (Gettman et al. 2008, *Surrogate Safety Assessment Model and
/// Validation: Final Report*, FHWA-HRT-08-051): TTC ≤ 1.5 s, PET ≤ 5 s, rear-end
/// below 30°, crossing above 85°, lane change in between.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConflictParams {
    /// An interaction instant with `ttc_s` at most this is a conflict.
    pub ttc_max_s: f64,
    /// An observed PET event with `pet_s` at most this is a conflict.
    pub pet_max_s: f64,
    /// Heading angles below this (degrees) are rear-end conflicts.
    pub rear_end_max_deg: f64,
    /// Heading angles above this (degrees) are crossing conflicts.
    pub crossing_min_deg: f64,
    /// Severity `serious` when the minimum TTC is at most this (s); else `slight`
    /// unless the PET rule applies. A crosswatch choice, not SSAM's.
    pub serious_ttc_max_s: f64,
    /// Severity `serious` when the PET is at most this (s).
    pub serious_pet_max_s: f64,
}

impl Default for ConflictParams {
    fn default() -> Self {
        ConflictParams {
            ttc_max_s: 1.5,
            pet_max_s: 5.0,
            rear_end_max_deg: 30.0,
            crossing_min_deg: 85.0,
            serious_ttc_max_s: 0.5,
            serious_pet_max_s: 1.0,
        }
    }
}

impl ConflictParams {
    pub fn is_default(&self) -> bool {
        *self == ConflictParams::default()
    }
}

/// A road user's footprint: a rectangle of the class's length (along the heading)
/// and width, centred on its position, as SSAM represents vehicles. The defaults are
/// typical extents: a pedestrian's body ellipse, a bicycle, a passenger car, a bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FootprintParams {
    pub length_m: PerClass<f64>,
    pub width_m: PerClass<f64>,
}

impl Default for FootprintParams {
    fn default() -> Self {
        FootprintParams {
            length_m: PerClass {
                pedestrian: 0.5,
                cyclist: 1.8,
                vehicle: 4.5,
                heavy_vehicle: 12.0,
            },
            width_m: PerClass {
                pedestrian: 0.5,
                cyclist: 0.6,
                vehicle: 1.8,
                heavy_vehicle: 2.5,
            },
        }
    }
}

impl FootprintParams {
    pub fn is_default(&self) -> bool {
        *self == FootprintParams::default()
    }
}

/// Speed S = Δd/Δt over a backward window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedParams {
    /// Velocity at t is (p(t) − p(t₀)) / (t − t₀), t₀ the earliest sample in [t − window_s, t].
    pub window_s: f64,
}

/// Time to collision: how it is predicted, and for which pairs (docs/validation.md).
///
/// The fields after `horizon_s` were added later: absent in older stored sets,
/// which parse with the defaults (the thesis's formula), and omitted from the
/// canonical JSON while default so the hashes of older sets do not change.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TtcParams {
    /// Two users closer than this have collided.
    pub collision_distance_m: f64,
    /// Predictions further ahead than this are not conflicts (TTC null; time to crossing null).
    pub horizon_s: f64,
    /// How the collision is predicted from the two users' positions and velocities.
    #[serde(default, skip_serializing_if = "TtcMethod::is_default")]
    pub method: TtcMethod,
    /// Whether TTC is given only to pairs closing in on each other (the distance
    /// between them falling by at least `closing_speed_min_mps`): pairs keeping
    /// their distance, such as people walking together, get none.
    #[serde(default, skip_serializing_if = "is_false")]
    pub approaching_only: bool,
    /// With `approaching_only`, the slowest closing speed −d‖Δp‖/dt that counts as
    /// approaching: above the speed noise of tracked positions (about 0.2–0.4 m/s
    /// between two users with a 1 s speed window and 0.1–0.2 m position noise).
    #[serde(
        default = "closing_speed_min_mps",
        skip_serializing_if = "is_default_closing_speed"
    )]
    pub closing_speed_min_mps: f64,
    /// The prediction step of `cv_discrete`: a frame of the data (TI predicts frame
    /// by frame), 0.1 s by default (10 Hz).
    #[serde(default = "step_s", skip_serializing_if = "is_default_step")]
    pub step_s: f64,
}

/// How TTC is predicted; the names are Traffic Intelligence's prediction methods
/// (`prediction.py`), documented in docs/validation.md.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TtcMethod {
    /// Constant velocities, the exact first time the users are within the collision
    /// distance (the thesis's classical TTC; TI's `CVExactPredictionParameters`).
    #[default]
    CvExact,
    /// Constant velocities predicted step by step (`ttc.step_s`): the first step
    /// k ≥ 1 at which the users are within the collision distance, k·step_s (TI's
    /// `ConstantPredictionParameters`).
    CvDiscrete,
    /// The crossing point of the two straight paths: each user occupies it while
    /// within half the collision distance of it; TTC is the centre of the overlap
    /// of the two occupancy intervals, none when they do not overlap (TI's
    /// `CVDirectPredictionParameters`).
    CrossingPoint,
    /// The users' footprints (`footprint.*`, heading along the velocity) moving at
    /// constant velocity: the first time the two rectangles touch; 0 when they do
    /// (SSAM's rectangle-based TTC, computed exactly rather than in 0.1 s steps).
    Footprint,
}

impl TtcMethod {
    pub fn is_default(&self) -> bool {
        *self == TtcMethod::default()
    }
}

fn closing_speed_min_mps() -> f64 {
    0.5
}

fn is_default_closing_speed(v: &f64) -> bool {
    *v == closing_speed_min_mps()
}

fn step_s() -> f64 {
    0.1
}

fn is_default_step(v: &f64) -> bool {
    *v == step_s()
}

fn is_false(v: &bool) -> bool {
    !*v
}

/// The pruned pair search of `interactions`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InteractionParams {
    /// Pairs further apart than this at an instant are not interactions.
    pub radius_m: f64,
    /// Whether the `interactions` view gets its per-instant rows. They are most of a
    /// long store's derived bytes (about one row per position at a busy junction);
    /// `false` writes the view empty, while `risk`, `encounters` and the conflicts,
    /// which are computed from the same pairs, are unchanged. Omitted from the
    /// canonical JSON while true, so the hashes of older sets do not change.
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub per_instant: bool,
}

fn yes() -> bool {
    true
}

fn is_true(v: &bool) -> bool {
    *v
}

/// Encounters: a pair's interaction instants at most `gap_s` apart are one
/// encounter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncounterParams {
    pub gap_s: f64,
}

impl Default for EncounterParams {
    fn default() -> Self {
        EncounterParams { gap_s: 1.0 }
    }
}

impl EncounterParams {
    pub fn is_default(&self) -> bool {
        *self == EncounterParams::default()
    }
}

/// Observed post-encroachment time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PetParams {
    /// Paths whose closest approach is further than this do not encroach.
    pub distance_m: f64,
    /// Encroachments with a larger time gap are not conflicts.
    pub max_s: f64,
    /// Which convention (added later; omitted from the canonical JSON while default).
    #[serde(default, skip_serializing_if = "PetMethod::is_default")]
    pub method: PetMethod,
}

/// How observed PET is measured (docs/validation.md).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PetMethod {
    /// The paths' closest point: the time between the two users' passages of the
    /// point where their paths (polylines, time linear along each segment) come
    /// closest, when that is within `distance_m` (crosswatch's convention).
    #[default]
    CrossingPoint,
    /// The smallest |t_a − t_b| over the two users' samples within `distance_m` of
    /// each other: the `distance_m` disc around each sample is the conflict zone
    /// (Traffic Intelligence's `computePET`).
    SampledZone,
    /// The smallest |t_a − t_b| over pairs of samples whose footprints overlap
    /// (`footprint.*`, heading along the path): the rectangles are the conflict zone
    /// (TI's `computePET` with bounding polygons; SSAM's rectangle-based PET).
    Footprint,
}

impl PetMethod {
    pub fn is_default(&self) -> bool {
        *self == PetMethod::default()
    }
}

/// The thesis's risk factor Φ (eqs 5.6–5.8) and pyramid (Table 5.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RiskParams {
    /// θ_s, applied to speed in km/h.
    pub theta_s: f64,
    /// θ_d, applied to the weighted distance d in m.
    pub theta_d: f64,
    /// θ_ω, applied to the class weight.
    pub theta_w: f64,
    /// θ_τ, applied to the time to the conflict point in s.
    pub theta_tau: f64,
    /// θ_p, applied to the predicted PET in s.
    pub theta_p: f64,
    /// Class weights ω.
    pub weight: PerClass<f64>,
    /// Pyramid thresholds per class: [moderate, high, fatal_injury] lower bounds on Φ.
    pub levels: PerClass<[f64; 3]>,
}

/// The occupancy grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridParams {
    pub cell_m: f64,
}

/// Counts per interval.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CountParams {
    pub interval_s: f64,
}

/// One value per road-user class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerClass<T> {
    pub pedestrian: T,
    pub cyclist: T,
    pub vehicle: T,
    pub heavy_vehicle: T,
}

impl<T> PerClass<T> {
    pub fn get(&self, class: RoadUserClass) -> &T {
        match class {
            RoadUserClass::Pedestrian => &self.pedestrian,
            RoadUserClass::Cyclist => &self.cyclist,
            RoadUserClass::Vehicle => &self.vehicle,
            RoadUserClass::HeavyVehicle => &self.heavy_vehicle,
        }
    }
}

impl Default for FormulaParams {
    fn default() -> Self {
        let vehicle_levels = [9.0, 12.0, 16.0];
        FormulaParams {
            speed: SpeedParams { window_s: 1.0 },
            ttc: TtcParams {
                collision_distance_m: 1.5,
                horizon_s: 10.0,
                method: TtcMethod::default(),
                approaching_only: false,
                closing_speed_min_mps: closing_speed_min_mps(),
                step_s: step_s(),
            },
            interactions: InteractionParams {
                radius_m: 30.0,
                per_instant: true,
            },
            pet: PetParams {
                distance_m: 1.0,
                max_s: 10.0,
                method: PetMethod::default(),
            },
            risk: RiskParams {
                theta_s: 0.5,
                theta_d: 1.0,
                theta_w: 1.0,
                theta_tau: 1.0,
                theta_p: 1.0,
                weight: PerClass {
                    pedestrian: 4.0,
                    cyclist: 3.0,
                    vehicle: 2.0,
                    heavy_vehicle: 1.0,
                },
                levels: PerClass {
                    pedestrian: [7.0, 10.0, 14.0],
                    cyclist: vehicle_levels,
                    vehicle: vehicle_levels,
                    heavy_vehicle: vehicle_levels,
                },
            },
            grid: GridParams { cell_m: 1.0 },
            counts: CountParams { interval_s: 900.0 },
            conflicts: ConflictParams::default(),
            encounters: EncounterParams::default(),
            footprint: FootprintParams::default(),
            site_geometry_sha256: None,
        }
    }
}

impl FormulaParams {
    /// Canonical JSON (struct field order, no whitespace): what is stored and hashed.
    pub fn canonical_json(&self) -> String {
        serde_json::to_string(self).expect("formula parameters always serialise")
    }

    /// sha256 of the canonical JSON.
    pub fn sha256(&self) -> String {
        crate::sha256_hex(self.canonical_json().as_bytes())
    }

    /// Parses stored canonical JSON and validates it.
    pub fn from_json(json: &str) -> Result<Self, SchemaError> {
        let params: FormulaParams =
            serde_json::from_str(json).map_err(|e| SchemaError::BadParameter {
                key: "<formula set>".into(),
                reason: e.to_string(),
            })?;
        params.validate()?;
        Ok(params)
    }

    /// Every settable dotted key with its current value, in order.
    pub fn entries(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        flatten("", &self.full_tree(), &mut out);
        out
    }

    /// The parameters as a JSON tree including default-valued sections the
    /// canonical JSON omits (so every key can be listed and set).
    fn full_tree(&self) -> Value {
        let mut tree = serde_json::to_value(self).expect("serialises");
        if let Value::Object(map) = &mut tree {
            map.entry("conflicts")
                .or_insert_with(|| json(&self.conflicts));
            map.entry("encounters")
                .or_insert_with(|| json(&self.encounters));
            map.entry("footprint")
                .or_insert_with(|| json(&self.footprint));
            if let Some(Value::Object(i)) = map.get_mut("interactions") {
                i.entry("per_instant")
                    .or_insert(Value::Bool(self.interactions.per_instant));
            }
            if let Some(Value::Object(t)) = map.get_mut("ttc") {
                let ttc = &self.ttc;
                t.entry("method").or_insert_with(|| json(&ttc.method));
                t.entry("approaching_only")
                    .or_insert(Value::Bool(ttc.approaching_only));
                t.entry("closing_speed_min_mps")
                    .or_insert_with(|| json(&ttc.closing_speed_min_mps));
                t.entry("step_s").or_insert_with(|| json(&ttc.step_s));
            }
            if let Some(Value::Object(t)) = map.get_mut("pet") {
                t.entry("method").or_insert_with(|| json(&self.pet.method));
            }
        }
        tree
    }

    /// Applies one `KEY=VALUE` change (`risk.theta_s=0.7`; spaces around either side
    /// ignored), as `crosswatch derive --set` and the dashboard take them.
    pub fn assign(&mut self, assignment: &str) -> Result<(), SchemaError> {
        let Some((key, value)) = assignment.split_once('=') else {
            return Err(SchemaError::BadParameter {
                key: assignment.trim().into(),
                reason: "expected KEY=VALUE (see `crosswatch formula` for the keys)".into(),
            });
        };
        self.set(key.trim(), value.trim())
    }

    /// Sets one dotted key (`risk.theta_s`) from its text form. Arrays are comma-separated
    /// (`risk.levels.pedestrian=7,10,14`). The result is validated.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), SchemaError> {
        let mut tree = self.full_tree();
        let known = || {
            self.entries()
                .into_iter()
                .map(|(k, _)| k)
                .collect::<Vec<_>>()
                .join(", ")
        };
        let mut slot = &mut tree;
        for part in key.split('.') {
            slot = match slot.get_mut(part) {
                Some(next) => next,
                None => {
                    return Err(SchemaError::UnknownParameter {
                        key: key.into(),
                        known: known(),
                    });
                }
            };
        }
        let bad = |reason: String| SchemaError::BadParameter {
            key: key.into(),
            reason,
        };
        let parse = |text: &str| -> Result<Value, SchemaError> {
            let v: f64 = text
                .trim()
                .parse()
                .map_err(|_| bad(format!("{text:?} is not a number")))?;
            serde_json::Number::from_f64(v)
                .map(Value::Number)
                .ok_or_else(|| bad(format!("{text:?} is not finite")))
        };
        *slot = match slot {
            Value::Number(_) => parse(value)?,
            Value::Bool(_) => match value.trim() {
                "true" => Value::Bool(true),
                "false" => Value::Bool(false),
                other => return Err(bad(format!("{other:?} is not true or false"))),
            },
            // A method name: serde checks it against the variants below.
            Value::String(_) => Value::String(value.trim().to_owned()),
            Value::Array(old) => {
                let items = value.split(',').map(parse).collect::<Result<Vec<_>, _>>()?;
                if items.len() != old.len() {
                    return Err(bad(format!(
                        "expected {} comma-separated numbers",
                        old.len()
                    )));
                }
                Value::Array(items)
            }
            _ => {
                return Err(SchemaError::UnknownParameter {
                    key: key.into(),
                    known: known(),
                });
            }
        };
        let updated: FormulaParams =
            serde_json::from_value(tree).map_err(|e| bad(e.to_string()))?;
        updated.validate()?;
        *self = updated;
        Ok(())
    }

    /// Rejects values for which a formula is undefined.
    pub fn validate(&self) -> Result<(), SchemaError> {
        let positive = [
            ("speed.window_s", self.speed.window_s),
            ("ttc.collision_distance_m", self.ttc.collision_distance_m),
            ("ttc.horizon_s", self.ttc.horizon_s),
            ("interactions.radius_m", self.interactions.radius_m),
            ("pet.distance_m", self.pet.distance_m),
            ("pet.max_s", self.pet.max_s),
            ("ttc.closing_speed_min_mps", self.ttc.closing_speed_min_mps),
            ("ttc.step_s", self.ttc.step_s),
            ("grid.cell_m", self.grid.cell_m),
            ("counts.interval_s", self.counts.interval_s),
            ("conflicts.ttc_max_s", self.conflicts.ttc_max_s),
            ("conflicts.pet_max_s", self.conflicts.pet_max_s),
            ("encounters.gap_s", self.encounters.gap_s),
            (
                "conflicts.serious_ttc_max_s",
                self.conflicts.serious_ttc_max_s,
            ),
            (
                "conflicts.serious_pet_max_s",
                self.conflicts.serious_pet_max_s,
            ),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(SchemaError::BadParameter {
                    key: key.into(),
                    reason: format!("must be a positive number, got {v}"),
                });
            }
        }
        let c = &self.conflicts;
        if !(c.rear_end_max_deg.is_finite()
            && c.crossing_min_deg.is_finite()
            && 0.0 <= c.rear_end_max_deg
            && c.rear_end_max_deg <= c.crossing_min_deg
            && c.crossing_min_deg <= 180.0)
        {
            return Err(SchemaError::BadParameter {
                key: "conflicts.rear_end_max_deg".into(),
                reason: format!(
                    "need 0 ≤ rear_end_max_deg ≤ crossing_min_deg ≤ 180, got {} and {}",
                    c.rear_end_max_deg, c.crossing_min_deg
                ),
            });
        }
        for class in RoadUserClass::ALL {
            let w = *self.risk.weight.get(class);
            if !w.is_finite() || (w - 5.0).abs() < 1e-12 {
                return Err(SchemaError::BadParameter {
                    key: format!("risk.weight.{class}"),
                    reason: format!("must be finite and not 5 (d divides by |5 − ω|), got {w}"),
                });
            }
            for (key, v) in [
                ("length_m", *self.footprint.length_m.get(class)),
                ("width_m", *self.footprint.width_m.get(class)),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(SchemaError::BadParameter {
                        key: format!("footprint.{key}.{class}"),
                        reason: format!("must be a positive number, got {v}"),
                    });
                }
            }
            let l = self.risk.levels.get(class);
            if !(l.iter().all(|v| v.is_finite()) && l[0] < l[1] && l[1] < l[2]) {
                return Err(SchemaError::BadParameter {
                    key: format!("risk.levels.{class}"),
                    reason: format!("must be three increasing numbers, got {l:?}"),
                });
            }
        }
        Ok(())
    }
}

/// A value as JSON, for the tree of every settable key.
fn json<T: Serialize>(v: &T) -> Value {
    serde_json::to_value(v).expect("serialises")
}

fn flatten(prefix: &str, value: &Value, out: &mut Vec<(String, String)>) {
    match value {
        Value::Object(map) => {
            for (k, v) in map {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, v, out);
            }
        }
        Value::Array(items) => out.push((
            prefix.to_owned(),
            items
                .iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(","),
        )),
        Value::String(text) => out.push((prefix.to_owned(), text.clone())),
        other => out.push((prefix.to_owned(), other.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_changes_value_and_hash() {
        let mut p = FormulaParams::default();
        let before = p.sha256();
        p.set("risk.theta_s", "0.7").unwrap();
        assert_eq!(p.risk.theta_s, 0.7);
        assert_ne!(p.sha256(), before);
        p.set("risk.levels.pedestrian", "6,9,13").unwrap();
        assert_eq!(p.risk.levels.pedestrian, [6.0, 9.0, 13.0]);
    }

    #[test]
    fn set_rejects_unknown_and_invalid() {
        let mut p = FormulaParams::default();
        assert!(matches!(
            p.set("risk.theta_x", "1"),
            Err(SchemaError::UnknownParameter { .. })
        ));
        assert!(p.set("speed.window_s", "-1").is_err());
        assert!(p.set("speed.window_s", "abc").is_err());
        assert!(p.set("risk.levels.pedestrian", "10,7,14").is_err());
        assert!(p.set("risk.weight.cyclist", "5").is_err());
        assert_eq!(p, FormulaParams::default(), "failed sets change nothing");
    }

    #[test]
    fn the_encounter_gap_and_per_instant_interactions_are_versioned_but_default_keeps_the_hash() {
        let default = FormulaParams::default();
        assert!(!default.canonical_json().contains("encounters"));
        assert!(!default.canonical_json().contains("per_instant"));
        let keys: Vec<String> = default.entries().into_iter().map(|(k, _)| k).collect();
        assert!(keys.contains(&"encounters.gap_s".to_owned()));
        assert!(keys.contains(&"interactions.per_instant".to_owned()));
        let mut p = default.clone();
        p.set("interactions.per_instant", "false").unwrap();
        assert!(!p.interactions.per_instant);
        assert_ne!(p.sha256(), default.sha256());
        assert_eq!(FormulaParams::from_json(&p.canonical_json()).unwrap(), p);
        assert!(p.set("interactions.per_instant", "no").is_err());
        let mut q = default.clone();
        q.set("encounters.gap_s", "2").unwrap();
        assert_ne!(q.sha256(), default.sha256());
        assert!(q.set("encounters.gap_s", "0").is_err());
    }

    #[test]
    fn the_ttc_and_pet_methods_are_versioned_but_default_keeps_the_hash() {
        let default = FormulaParams::default();
        let json = default.canonical_json();
        for key in [
            "method",
            "approaching_only",
            "closing_speed_min_mps",
            "step_s",
        ] {
            assert!(!json.contains(key), "{key} in {json}");
        }
        let keys: Vec<String> = default.entries().into_iter().map(|(k, _)| k).collect();
        for key in [
            "ttc.method",
            "ttc.approaching_only",
            "ttc.closing_speed_min_mps",
            "ttc.step_s",
            "pet.method",
        ] {
            assert!(keys.contains(&key.to_owned()), "{key}");
        }
        let mut p = default.clone();
        p.set("ttc.method", "cv_discrete").unwrap();
        p.set("ttc.step_s", "0.04170141784820684").unwrap();
        p.set("ttc.approaching_only", "true").unwrap();
        p.set("pet.method", "sampled_zone").unwrap();
        assert_eq!(p.ttc.method, TtcMethod::CvDiscrete);
        assert!(p.ttc.approaching_only);
        assert_eq!(p.pet.method, PetMethod::SampledZone);
        assert_ne!(p.sha256(), default.sha256());
        assert_eq!(FormulaParams::from_json(&p.canonical_json()).unwrap(), p);
        assert!(p.set("ttc.step_s", "0").is_err());
        assert!(p.set("pet.method", "closest").is_err());
        assert!(p.set("ttc.closing_speed_min_mps", "-1").is_err());
    }

    #[test]
    fn older_sets_without_conflicts_parse_and_keep_their_hash() {
        let p = FormulaParams::default();
        let json = p.canonical_json();
        assert!(!json.contains("conflicts") && !json.contains("site_geometry"));
        let back = FormulaParams::from_json(&json).unwrap();
        assert_eq!(back.conflicts, ConflictParams::default());
        assert_eq!(back.sha256(), p.sha256());
        let mut q = p.clone();
        q.set("conflicts.ttc_max_s", "2").unwrap();
        assert_eq!(q.conflicts.ttc_max_s, 2.0);
        assert_ne!(q.sha256(), p.sha256());
        assert_eq!(FormulaParams::from_json(&q.canonical_json()).unwrap(), q);
        assert!(
            p.entries()
                .iter()
                .any(|(k, v)| k == "conflicts.crossing_min_deg" && v == "85.0")
        );
        assert!(q.set("conflicts.rear_end_max_deg", "90").is_err());
        let mut r = p.clone();
        r.site_geometry_sha256 = Some("ab".into());
        assert_ne!(r.sha256(), p.sha256());
        assert_eq!(FormulaParams::from_json(&r.canonical_json()).unwrap(), r);
    }

    #[test]
    fn canonical_json_round_trips() {
        let p = FormulaParams::default();
        let back = FormulaParams::from_json(&p.canonical_json()).unwrap();
        assert_eq!(back, p);
        assert!(
            p.entries()
                .iter()
                .any(|(k, v)| k == "risk.theta_s" && v == "0.5")
        );
    }

    /// Found by the formula_set fuzz target: serde_json's default float parser is off
    /// by an ulp for some values, so a logged set read back had another hash.
    #[test]
    fn a_value_read_back_from_the_log_is_the_value_written() {
        let mut p = FormulaParams::default();
        p.set("ttc.horizon_s", "10.033333333333333").unwrap();
        let back = FormulaParams::from_json(&p.canonical_json()).unwrap();
        assert_eq!(back.sha256(), p.sha256());
        assert_eq!(back, p);
    }
}
