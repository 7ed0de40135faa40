//! A request's query parameters, validated into values that are safe to put into a
//! query: a site among the store's sites, a class, whole UTC days, a derived formula
//! version, bounded integers, a column from a fixed list. Unknown or repeated
//! parameters are refused, naming them.

use std::collections::BTreeMap;

use crosswatch_query::views::float_literal;
use crosswatch_schema::{RiskLevel, RoadUserClass, layout};

use crate::{Result, ServeError};

/// Seconds in a UTC day.
const DAY_S: f64 = 86_400.0;

/// The parameters of one request.
#[derive(Debug)]
pub struct Params {
    values: BTreeMap<String, String>,
}

/// A period of whole UTC days, `from` to `to` inclusive, as [from_s, to_s).
#[derive(Debug, Clone, PartialEq)]
pub struct Period {
    pub from_date: Option<String>,
    pub to_date: Option<String>,
    pub from_s: f64,
    pub to_s: f64,
}

impl Period {
    /// SQL: `column` (seconds) within the period.
    pub fn filter_s(&self, column: &str) -> String {
        format!(
            "{column} >= {} AND {column} < {}",
            float_literal(self.from_s),
            float_literal(self.to_s)
        )
    }

    /// SQL: a `date` column (YYYY-MM-DD text) within the period.
    pub fn filter_date(&self, column: &str) -> String {
        let mut parts = vec!["TRUE".to_owned()];
        if let Some(d) = &self.from_date {
            parts.push(format!("{column} >= '{d}'"));
        }
        if let Some(d) = &self.to_date {
            parts.push(format!("{column} <= '{d}'"));
        }
        parts.join(" AND ")
    }
}

impl Params {
    /// `pairs` as they came (decoded), accepting only the names in `allowed`.
    pub fn new(pairs: Vec<(String, String)>, allowed: &[&str]) -> Result<Params> {
        let mut values = BTreeMap::new();
        for (k, v) in pairs {
            if !allowed.contains(&k.as_str()) {
                return Err(ServeError::Request(format!(
                    "unknown parameter {k:?} (this endpoint takes {})",
                    if allowed.is_empty() {
                        "none".to_owned()
                    } else {
                        allowed.join(", ")
                    }
                )));
            }
            if values.insert(k.clone(), v).is_some() {
                return Err(ServeError::Request(format!("parameter {k:?} given twice")));
            }
        }
        Ok(Params { values })
    }

    /// Whether `key` was given (and not empty).
    pub fn has(&self, key: &str) -> bool {
        self.get(key).is_some()
    }

    fn get(&self, key: &str) -> Option<&str> {
        self.values
            .get(key)
            .map(String::as_str)
            .filter(|v| !v.is_empty())
    }

    /// `site`: required, one of `known`.
    pub fn site(&self, known: &[String]) -> Result<String> {
        let Some(site) = self.get("site") else {
            return Err(ServeError::Request(format!(
                "parameter \"site\" is required (sites: {})",
                known.join(", ")
            )));
        };
        if known.iter().any(|k| k == site) {
            Ok(site.to_owned())
        } else {
            Err(ServeError::NotFound(format!(
                "site {site:?} is not in the store (sites: {})",
                known.join(", ")
            )))
        }
    }

    /// `from` and `to`: UTC dates (YYYY-MM-DD), both optional, `to` inclusive.
    pub fn period(&self) -> Result<Period> {
        let date = |key: &str| -> Result<Option<(String, f64)>> {
            let Some(text) = self.get(key) else {
                return Ok(None);
            };
            let days = layout::parse_date_days(text).ok_or_else(|| {
                ServeError::Request(format!(
                    "parameter {key:?}: {text:?} is not a UTC date YYYY-MM-DD"
                ))
            })?;
            Ok(Some((text.to_owned(), days as f64 * DAY_S)))
        };
        let from = date("from")?;
        let to = date("to")?;
        if let (Some(f), Some(t)) = (&from, &to)
            && f.1 > t.1
        {
            return Err(ServeError::Request(format!(
                "parameter \"from\" ({}) is after \"to\" ({})",
                f.0, t.0
            )));
        }
        Ok(Period {
            from_s: from.as_ref().map_or(f64::MIN, |f| f.1),
            to_s: to.as_ref().map_or(f64::MAX, |t| t.1 + DAY_S),
            from_date: from.map(|f| f.0),
            to_date: to.map(|t| t.0),
        })
    }

    /// `class`: optional road-user class.
    pub fn class(&self) -> Result<Option<RoadUserClass>> {
        self.get("class")
            .map(|c| {
                c.parse::<RoadUserClass>().map_err(|_| {
                    ServeError::Request(format!(
                        "parameter \"class\": {c:?} is not pedestrian, cyclist, vehicle or heavy_vehicle"
                    ))
                })
            })
            .transpose()
    }

    /// `level`: optional risk-pyramid level.
    pub fn level(&self) -> Result<Option<RiskLevel>> {
        self.get("level")
            .map(|l| {
                RiskLevel::ALL
                    .into_iter()
                    .find(|k| k.as_str() == l)
                    .ok_or_else(|| {
                        let names: Vec<&str> = RiskLevel::ALL.iter().map(|k| k.as_str()).collect();
                        ServeError::Request(format!(
                            "parameter \"level\": {l:?} is not one of {}",
                            names.join(", ")
                        ))
                    })
            })
            .transpose()
    }

    /// `key`: a formula version among `derived`; the newest when absent.
    pub fn version(&self, key: &str, derived: &[i64]) -> Result<i64> {
        let newest = derived.iter().copied().max().ok_or_else(|| {
            ServeError::NotFound(
                "nothing has been derived yet; run `crosswatch derive` first".into(),
            )
        })?;
        let Some(text) = self.get(key) else {
            return Ok(newest);
        };
        match text.parse::<i64>() {
            Ok(v) if derived.contains(&v) => Ok(v),
            _ => Err(ServeError::Request(format!(
                "parameter {key:?}: {text:?} is not a derived formula version (derived: {derived:?})"
            ))),
        }
    }

    /// `key`: required, as given.
    pub fn required(&self, key: &str) -> Result<&str> {
        self.get(key)
            .ok_or_else(|| ServeError::Request(format!("parameter {key:?} is required")))
    }

    /// `key`: a required finite number.
    pub fn float(&self, key: &str) -> Result<f64> {
        let text = self.required(key)?;
        match text.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(ServeError::Request(format!(
                "parameter {key:?}: {text:?} is not a finite number"
            ))),
        }
    }

    /// `key`: an optional integer (an object id).
    pub fn int(&self, key: &str) -> Result<Option<i64>> {
        self.get(key)
            .map(|text| {
                text.parse::<i64>().map_err(|_| {
                    ServeError::Request(format!("parameter {key:?}: {text:?} is not an integer"))
                })
            })
            .transpose()
    }

    /// `key`: an integer in `0..=max`, `default` when absent.
    pub fn uint(&self, key: &str, default: u64, max: u64) -> Result<u64> {
        let Some(text) = self.get(key) else {
            return Ok(default);
        };
        match text.parse::<u64>() {
            Ok(v) if v <= max => Ok(v),
            _ => Err(ServeError::Request(format!(
                "parameter {key:?}: {text:?} is not an integer from 0 to {max}"
            ))),
        }
    }

    /// `key`: one of `options` (returned as the option itself), `default` when absent.
    pub fn choice(
        &self,
        key: &str,
        options: &[&'static str],
        default: &'static str,
    ) -> Result<&'static str> {
        let Some(text) = self.get(key) else {
            return Ok(default);
        };
        options.iter().copied().find(|o| *o == text).ok_or_else(|| {
            ServeError::Request(format!(
                "parameter {key:?}: {text:?} is not one of {}",
                options.join(", ")
            ))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(pairs: &[(&str, &str)], allowed: &[&str]) -> Result<Params> {
        Params::new(
            pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            allowed,
        )
    }

    #[test]
    fn unknown_and_repeated_parameters_are_refused_by_name() {
        let e = params(&[("sight", "x")], &["site"]).unwrap_err();
        assert!(e.to_string().contains("\"sight\""), "{e}");
        let e = params(&[("site", "a"), ("site", "b")], &["site"]).unwrap_err();
        assert!(e.to_string().contains("twice"), "{e}");
    }

    #[test]
    fn sites_must_be_known_so_no_text_reaches_a_query() {
        let known = vec!["pets2009".to_owned()];
        let p = params(&[("site", "pets2009' OR '1'='1")], &["site"]).unwrap();
        assert!(matches!(p.site(&known), Err(ServeError::NotFound(_))));
        let p = params(&[("site", "pets2009")], &["site"]).unwrap();
        assert_eq!(p.site(&known).unwrap(), "pets2009");
        assert!(params(&[], &["site"]).unwrap().site(&known).is_err());
    }

    #[test]
    fn periods_are_whole_utc_days() {
        let p = params(
            &[("from", "2009-03-31"), ("to", "2009-03-31")],
            &["from", "to"],
        )
        .unwrap();
        let period = p.period().unwrap();
        assert_eq!(period.from_s, 1_238_457_600.0);
        assert_eq!(period.to_s, 1_238_457_600.0 + DAY_S);
        assert_eq!(
            period.filter_date("date"),
            "TRUE AND date >= '2009-03-31' AND date <= '2009-03-31'"
        );
        for bad in ["2009-02-30", "yesterday", "2009-03-31'--", "1e9"] {
            let p = params(&[("from", bad)], &["from", "to"]).unwrap();
            assert!(p.period().is_err(), "{bad}");
        }
        let p = params(
            &[("from", "2009-04-01"), ("to", "2009-03-31")],
            &["from", "to"],
        )
        .unwrap();
        assert!(p.period().is_err());
    }

    #[test]
    fn versions_classes_levels_numbers_and_choices() {
        let p = params(
            &[
                ("version", "2"),
                ("class", "cyclist"),
                ("level", "high"),
                ("limit", "50"),
                ("sort", "min_ttc_s"),
            ],
            &["version", "class", "level", "limit", "sort"],
        )
        .unwrap();
        assert_eq!(p.version("version", &[1, 2]).unwrap(), 2);
        assert!(p.version("version", &[1]).is_err());
        assert_eq!(p.class().unwrap(), Some(RoadUserClass::Cyclist));
        assert_eq!(p.level().unwrap(), Some(RiskLevel::High));
        assert_eq!(p.uint("limit", 10, 100).unwrap(), 50);
        assert!(p.uint("limit", 10, 49).is_err());
        assert_eq!(
            p.choice("sort", &["first_t_s", "min_ttc_s"], "first_t_s")
                .unwrap(),
            "min_ttc_s"
        );
        assert!(p.choice("sort", &["first_t_s"], "first_t_s").is_err());
        let none = params(&[], &["version"]).unwrap();
        assert_eq!(none.version("version", &[1, 3]).unwrap(), 3);
        assert!(none.version("version", &[]).is_err());
    }
}
