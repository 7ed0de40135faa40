//! What the server holds between requests: how to open the store, the token, the
//! site geometries, and one snapshot of the store (a query session, its sites and
//! derived formula versions), taken again when the store changed (a derive or an
//! ingest published something) and reused otherwise.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::SystemTime;

use crosswatch_geometry::SiteGeometry;
use crosswatch_query::Session;
use crosswatch_schema::layout;
use crosswatch_store::Store;

use crate::error::error_chain;
use crate::video::{HashCache, Recordings, recordings};
use crate::{Deriver, Result, ServeError, ServeOptions};

/// Opens the store the dashboard reads (the binary's `--store`, `--dataset-url`).
pub type StoreOpener = Box<dyn Fn() -> std::result::Result<Store, String> + Send + Sync>;

/// The server's state, shared by every request.
pub struct AppState {
    dir: PathBuf,
    opener: StoreOpener,
    token: Option<String>,
    sites: BTreeMap<String, SiteGeometry>,
    video_dirs: Vec<PathBuf>,
    video_hashes: HashCache,
    /// With `--allow-derive`: the derive job and this process's CSRF token.
    deriver: Option<Deriver>,
    csrf_token: Option<String>,
    /// Held while a derivation runs (one at a time).
    deriving: tokio::sync::Mutex<()>,
    snapshot: tokio::sync::Mutex<Option<Cached>>,
}

struct Cached {
    fingerprint: Fingerprint,
    snapshot: Arc<Snapshot>,
}

/// What the store holds, as of one fingerprint.
pub(crate) struct Snapshot {
    pub session: Session,
    /// The sites with derived views (`track_days`), in name order.
    pub sites: Vec<String>,
    /// The formula versions with derived views, ascending.
    pub versions: Vec<i64>,
    /// What the recordings give: stills and backdrops.
    pub recordings: Recordings,
}

/// The store's published state: (path, length, modification time) of the log and of
/// every derived-partition manifest. A derive, a seal or an ingest changes it.
type Fingerprint = Vec<(PathBuf, u64, Option<SystemTime>)>;

impl AppState {
    /// The state for the store in `dir`, which must exist (the dashboard never
    /// creates a store), the site files to draw, and the folders where recordings
    /// that moved since their ingest are looked for (by file name).
    ///
    /// With `options.allow_derive`, `deriver` runs the page's derivations (and must
    /// be given); a random CSRF token is drawn for this process.
    pub fn new(
        dir: &Path,
        opener: StoreOpener,
        options: &ServeOptions,
        deriver: Option<Deriver>,
    ) -> Result<AppState> {
        if !dir.join(layout::LOG_FILE).is_file() {
            return Err(ServeError::Request(format!(
                "{}: no store here (no {}); run `crosswatch import` or `crosswatch ingest` first, or pass --store",
                dir.display(),
                layout::LOG_FILE
            )));
        }
        let mut sites = BTreeMap::new();
        for f in &options.site_files {
            let g = SiteGeometry::load(f).map_err(|e| {
                ServeError::Request(format!("--site {}: {}", f.display(), error_chain(&e)))
            })?;
            sites.insert(g.site.clone(), g);
        }
        for d in &options.video_dirs {
            if !d.is_dir() {
                return Err(ServeError::Request(format!(
                    "--videos {}: not a folder",
                    d.display()
                )));
            }
        }
        let deriver = match (options.allow_derive, deriver) {
            (true, Some(d)) => Some(d),
            (true, None) => {
                return Err(ServeError::Internal(
                    "--allow-derive without a deriver".into(),
                ));
            }
            (false, _) => None,
        };
        let csrf_token = deriver.as_ref().map(|_| {
            use rand::Rng;
            let bytes: [u8; 24] = rand::rng().random();
            bytes.iter().map(|b| format!("{b:02x}")).collect::<String>()
        });
        Ok(AppState {
            dir: dir.to_owned(),
            opener,
            token: options.token.clone(),
            sites,
            video_dirs: options.video_dirs.clone(),
            video_hashes: HashCache::default(),
            deriver,
            csrf_token,
            deriving: tokio::sync::Mutex::new(()),
            snapshot: tokio::sync::Mutex::new(None),
        })
    }

    pub(crate) fn token(&self) -> Option<&str> {
        self.token.as_deref()
    }

    pub(crate) fn site_geometry(&self, site: &str) -> Option<&SiteGeometry> {
        self.sites.get(site)
    }

    /// The CSRF token `POST /api/derive` needs; None without `--allow-derive`.
    pub(crate) fn csrf_token(&self) -> Option<&str> {
        self.csrf_token.as_deref()
    }

    /// The derive job and the lock that keeps derivations one at a time.
    pub(crate) fn deriver(&self) -> Option<(&Deriver, &tokio::sync::Mutex<()>)> {
        self.deriver.as_ref().map(|d| (d, &self.deriving))
    }

    pub(crate) fn video_hashes(&self) -> &HashCache {
        &self.video_hashes
    }

    /// Opens the store (for what only the log answers: `check`, stills).
    pub(crate) fn open_store(&self) -> Result<Store> {
        (self.opener)().map_err(ServeError::Internal)
    }

    /// The store as it is now: the cached snapshot, or a new one when the store
    /// changed since.
    pub(crate) async fn snapshot(&self) -> Result<Arc<Snapshot>> {
        let fingerprint = fingerprint(&self.dir);
        let mut cached = self.snapshot.lock().await;
        if let Some(c) = cached.as_ref()
            && c.fingerprint == fingerprint
        {
            return Ok(c.snapshot.clone());
        }
        let store = self.open_store()?;
        // The store's connection is not shared between threads: the session is
        // opened on this worker thread, which the runtime hands its other tasks.
        let (session, recordings) = tokio::task::block_in_place(|| -> Result<_> {
            let session =
                tokio::runtime::Handle::current().block_on(crosswatch_query::open(&store, None))?;
            Ok((session, recordings(&store, &self.video_dirs)?))
        })?;
        drop(store);
        let sites = if session.ctx.table_exist("track_days").unwrap_or(false) {
            let batches = crosswatch_query::run_sql(
                &session.ctx,
                "SELECT DISTINCT site FROM track_days ORDER BY site",
            )
            .await?;
            let mut sites = Vec::new();
            for b in &batches {
                let column = arrow::compute::cast(b.column(0), &arrow::datatypes::DataType::Utf8)?;
                let column = column
                    .as_any()
                    .downcast_ref::<arrow::array::StringArray>()
                    .ok_or_else(|| ServeError::Internal("track_days.site is not text".into()))?;
                sites.extend(column.iter().flatten().map(str::to_owned));
            }
            sites
        } else {
            Vec::new()
        };
        let versions = session.derived_versions.clone();
        let snapshot = Arc::new(Snapshot {
            session,
            sites,
            versions,
            recordings,
        });
        *cached = Some(Cached {
            fingerprint,
            snapshot: snapshot.clone(),
        });
        Ok(snapshot)
    }
}

fn fingerprint(dir: &Path) -> Fingerprint {
    let mut out = Vec::new();
    for name in [
        layout::LOG_FILE.to_owned(),
        format!("{}-wal", layout::LOG_FILE),
    ] {
        push(&mut out, &dir.join(name));
    }
    let mut stack = vec![dir.join(layout::DERIVED_MANIFEST_DIR)];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let path = e.path();
            if path.is_dir() {
                stack.push(path);
            } else {
                push(&mut out, &path);
            }
        }
    }
    out.sort();
    out
}

fn push(out: &mut Fingerprint, path: &Path) {
    if let Ok(m) = std::fs::metadata(path) {
        out.push((path.to_owned(), m.len(), m.modified().ok()));
    }
}
