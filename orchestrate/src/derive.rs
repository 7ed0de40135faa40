//! `derive`: world points re-projected after calibration changes, then every derived
//! view of a formula set.

use crosswatch_geometry::SiteGeometry;
use crosswatch_query::{DeriveOptions, DeriveReport};
use crosswatch_schema::FormulaParams;
use crosswatch_store::Store;

use crate::error::{OrchestrateError, Result};
use crate::progress::Progress;
use crate::reproject::{Reprojected, refresh};
use crate::store_config::StoreConfig;

/// Which formula set to derive.
#[derive(Debug, Clone, Default)]
pub struct DeriveRequest {
    /// `KEY=VALUE` changes of formula parameters (`risk.theta_s=0.7`).
    pub set: Vec<String>,
    /// Start from the thesis defaults instead of the newest formula set.
    pub from_defaults: bool,
    /// A site geometry (zones, crosswalks, count lines): also the site views.
    pub site: Option<SiteGeometry>,
    /// Partitions at once, only some partitions, or a plan (see [`DeriveOptions`]).
    pub options: DeriveOptions,
}

/// What a derive did.
#[derive(Debug)]
pub struct DeriveSummary {
    pub reprojected: Vec<Reprojected>,
    pub report: DeriveReport,
}

/// The newest formula set in the log (with its version), or the defaults.
pub fn newest_formula_set(store: &Store) -> Result<(Option<i64>, FormulaParams)> {
    Ok(match store.formula_sets()?.pop() {
        Some((v, p)) => (Some(v), p),
        None => (None, FormulaParams::default()),
    })
}

/// Re-projects what a calibration change left behind, then derives every view of the
/// requested formula set (a new version when it differs from every logged set).
pub async fn derive(
    config: &StoreConfig,
    request: &DeriveRequest,
    progress: &dyn Progress,
) -> Result<DeriveSummary> {
    let mut store = config.open()?;
    // The formula set first: a bad `--set` is refused before anything is appended.
    let mut params = if request.from_defaults {
        FormulaParams::default()
    } else {
        newest_formula_set(&store)?.1
    };
    for kv in &request.set {
        params
            .assign(kv)
            .map_err(|e| OrchestrateError::Invalid(format!("--set {kv:?}: {e}")))?;
    }
    // A partition task (`--partition`) only reads the log: the plan (or the whole
    // derive) re-projected before it.
    let reprojected = if request.options.only.is_empty() {
        refresh(&mut store)?
    } else {
        Vec::new()
    };
    progress.set_total(None);
    if request.site.is_none() {
        // Without a site file, derive the newest formula set without site geometry.
        params.site_geometry_sha256 = None;
    }
    let report = crosswatch_query::derive_partitions(
        &mut store,
        &params,
        request.site.as_ref(),
        &request.options,
        &mut |partition| {
            progress.message(partition);
            progress.advance(1);
        },
    )
    .await?;
    progress.finish();
    Ok(DeriveSummary {
        reprojected,
        report,
    })
}
