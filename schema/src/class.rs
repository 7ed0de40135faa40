//! Road-user classes.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::SchemaError;

/// The four road-user classes of the method (COCO classes map onto these at detection).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoadUserClass {
    Pedestrian,
    Cyclist,
    Vehicle,
    HeavyVehicle,
}

impl RoadUserClass {
    /// All classes, in weight order (most vulnerable first).
    pub const ALL: [RoadUserClass; 4] = [
        RoadUserClass::Pedestrian,
        RoadUserClass::Cyclist,
        RoadUserClass::Vehicle,
        RoadUserClass::HeavyVehicle,
    ];

    /// How far (m) a road user's footprint centre — what its position means in the log —
    /// lies beyond the ground point of its box's decision point (the bottom centre), along
    /// the camera's view: the box's bottom is the footprint's near edge as the camera sees
    /// it. Heading-averaged half depths (L + W)/π of typical L × W footprints: cyclist
    /// 1.8 × 0.6 m 0.76, vehicle 4.5 × 1.8 m 2.0, heavy vehicle 10 × 2.5 m 4.0; pedestrian
    /// 0.15, less than a 0.5 m disc's 0.25, because the lowest point of a walking person's
    /// box is a foot, nearer the body's centre than the shoulders' outline is. Single-camera
    /// runs and fused runs both place road users with it
    /// (`GroundMapper::footprint_centre_m` in geometry, the fusion's defaults).
    pub fn footprint_half_depth_m(self) -> f64 {
        match self {
            RoadUserClass::Pedestrian => 0.15,
            RoadUserClass::Cyclist => 0.76,
            RoadUserClass::Vehicle => 2.0,
            RoadUserClass::HeavyVehicle => 4.0,
        }
    }

    /// The name used in the log, in Parquet and in SQL.
    pub fn as_str(self) -> &'static str {
        match self {
            RoadUserClass::Pedestrian => "pedestrian",
            RoadUserClass::Cyclist => "cyclist",
            RoadUserClass::Vehicle => "vehicle",
            RoadUserClass::HeavyVehicle => "heavy_vehicle",
        }
    }
}

impl fmt::Display for RoadUserClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for RoadUserClass {
    type Err = SchemaError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        RoadUserClass::ALL
            .into_iter()
            .find(|c| c.as_str() == s)
            .ok_or_else(|| SchemaError::UnknownClass(s.to_owned()))
    }
}
