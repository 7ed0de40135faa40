//! Export for BI tools and notebooks: one zstd Parquet file per table, every formula
//! version included (column `formula_version`).

use std::path::{Path, PathBuf};

use crosswatch_store::{FileInfo, Store};

use crate::Result;
use crate::derive::write_df;
use crate::session;
use crate::views::all_view_names;

/// Writes `positions.parquet`, `formula_sets.parquet` and `VIEW.parquet` for each
/// derived view into `out` — the site views (movements, TMC, conflicts, …) too once a
/// derivation with a site file made them. Returns (file, info) per file written.
pub async fn export_parquet(store: &Store, out: &Path) -> Result<Vec<(PathBuf, FileInfo)>> {
    let s = session::open(store, None).await?;
    let mut tables = vec![
        ("positions".to_owned(), "positions".to_owned()),
        ("formula_sets".to_owned(), "formula_sets".to_owned()),
    ];
    for view in all_view_names() {
        if s.ctx.table_exist(format!("{view}_all"))? {
            tables.push((view.to_string(), format!("{view}_all")));
        }
    }
    let mut written = Vec::new();
    for (name, table) in tables {
        let path = out.join(format!("{name}.parquet"));
        let info = write_df(s.ctx.table(table.as_str()).await?, &path).await?;
        written.push((path, info));
    }
    Ok(written)
}
