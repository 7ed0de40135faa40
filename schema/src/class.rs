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
