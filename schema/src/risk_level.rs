//! The levels of the thesis's risk pyramid (Table 5.2).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::SchemaError;

/// A risk-pyramid level, lowest first: `Ord` is the pyramid's order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RiskLevel {
    None,
    Moderate,
    High,
    FatalInjury,
}

impl RiskLevel {
    /// Every level, lowest first.
    pub const ALL: [RiskLevel; 4] = [
        RiskLevel::None,
        RiskLevel::Moderate,
        RiskLevel::High,
        RiskLevel::FatalInjury,
    ];

    /// The name in the `risk` view and in SQL.
    pub fn as_str(self) -> &'static str {
        match self {
            RiskLevel::None => "none",
            RiskLevel::Moderate => "moderate",
            RiskLevel::High => "high",
            RiskLevel::FatalInjury => "fatal_injury",
        }
    }

    /// 0 for the lowest level, 3 for the highest.
    pub fn rank(self) -> usize {
        self as usize
    }

    /// The level of Φ for a class whose moderate, high and fatal/injury levels start at
    /// `lower_bounds` (each level includes its lower bound).
    pub fn of_phi(phi: f64, lower_bounds: [f64; 3]) -> RiskLevel {
        if phi < lower_bounds[0] {
            RiskLevel::None
        } else if phi < lower_bounds[1] {
            RiskLevel::Moderate
        } else if phi < lower_bounds[2] {
            RiskLevel::High
        } else {
            RiskLevel::FatalInjury
        }
    }

    /// A SQL expression giving the rank of the level named by the column `column`
    /// (NULL for anything else).
    pub fn rank_sql(column: &str) -> String {
        let cases: String = RiskLevel::ALL
            .iter()
            .map(|l| format!(" WHEN '{}' THEN {}", l.as_str(), l.rank()))
            .collect();
        format!("CASE {column}{cases} END")
    }
}

impl fmt::Display for RiskLevel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for RiskLevel {
    type Err = SchemaError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        RiskLevel::ALL
            .into_iter()
            .find(|l| l.as_str() == s)
            .ok_or_else(|| SchemaError::UnknownRiskLevel(s.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_ranks_and_bounds() {
        for (i, l) in RiskLevel::ALL.into_iter().enumerate() {
            assert_eq!(l.rank(), i);
            assert_eq!(l.as_str().parse::<RiskLevel>().unwrap(), l);
        }
        assert!("severe".parse::<RiskLevel>().is_err());
        let b = [7.0, 10.0, 14.0];
        assert_eq!(RiskLevel::of_phi(6.99, b), RiskLevel::None);
        assert_eq!(RiskLevel::of_phi(7.0, b), RiskLevel::Moderate);
        assert_eq!(RiskLevel::of_phi(13.0, b), RiskLevel::High);
        assert_eq!(RiskLevel::of_phi(14.0, b), RiskLevel::FatalInjury);
        assert_eq!(
            RiskLevel::rank_sql("level"),
            "CASE level WHEN 'none' THEN 0 WHEN 'moderate' THEN 1 WHEN 'high' THEN 2 WHEN 'fatal_injury' THEN 3 END"
        );
    }
}
