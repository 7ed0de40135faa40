//! Where a job's log lives and where its sealed segments go: the one way every job
//! opens the store.

use std::path::PathBuf;

use crosswatch_store::{Dataset, Store};

use crate::error::{Context, Result};

/// The store folder (SQLite log), and optionally a dataset URL for its segments
/// (`file:///abs/path`, `s3://bucket/prefix` or a folder) with the object store's
/// options (`aws_endpoint_url`, `aws_region`, …: the caller reads them from wherever
/// it keeps settings; libraries never read the environment).
#[derive(Debug, Clone, Default)]
pub struct StoreConfig {
    pub dir: PathBuf,
    pub dataset_url: Option<String>,
    pub object_store_options: Vec<(String, String)>,
    /// How long a write waits for another process's (None: the store's default).
    pub lock_wait: Option<std::time::Duration>,
}

impl StoreConfig {
    /// A store folder whose segments stay in its own `segments/` folder.
    pub fn local(dir: impl Into<PathBuf>) -> StoreConfig {
        StoreConfig {
            dir: dir.into(),
            ..StoreConfig::default()
        }
    }

    /// The same configuration for another store folder (a job's own log).
    pub fn with_dir(&self, dir: impl Into<PathBuf>) -> StoreConfig {
        StoreConfig {
            dir: dir.into(),
            ..self.clone()
        }
    }

    /// Opens (creating or migrating) the store and points it at the dataset.
    pub fn open(&self) -> Result<Store> {
        let wait = self
            .lock_wait
            .unwrap_or(crosswatch_store::DEFAULT_LOCK_WAIT);
        let mut store = Store::open_waiting(&self.dir, wait)
            .with_context(|| format!("opening store {}", self.dir.display()))?;
        if let Some(url) = &self.dataset_url {
            let dataset = Dataset::open(url, &self.object_store_options)
                .with_context(|| format!("opening dataset {url}"))?;
            store.set_dataset(dataset);
        }
        // A seal that crashed after its commit left its manifest unwritten.
        store
            .recover()
            .with_context(|| format!("recovering store {}", self.dir.display()))?;
        Ok(store)
    }
}
