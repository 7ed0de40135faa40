//! Failpoints: named places just before each durable step of the store (a temporary
//! file's write, fsync, rename, a folder's fsync, a manifest write, an object-store
//! put, a SQLite commit), where a test can make the process crash.
//!
//! Compiled in only with the `failpoints` feature (test builds: the workspace's test
//! targets enable it); without it [`hit`] is an empty inline function. A test arms
//! one failpoint, by name or `*` for "any", and the `nth` time (1-based) a matching
//! failpoint is reached the process aborts — no destructor runs, nothing is
//! flushed, as in a power cut of the process — or, in-process, the step returns
//! [`crate::StoreError::Injected`] and the caller drops everything as it would on a crash.
//!
//! A process arms itself from `CROSSWATCH_FAILPOINT=NAME[@N]` (default N = 1) when the
//! binary calls [`arm_from_env`]; `CROSSWATCH_FAILPOINT_LOG=FILE` appends the name of
//! every failpoint reached to FILE, which is how a test counts a command's durable
//! steps before crashing it at each one in turn.

use crate::Result;

/// Every failpoint, in the order a seal meets them. `docs/store.md` lists where each is.
pub const FAILPOINTS: &[&str] = &[
    "file.write",
    "file.fsync",
    "file.rename",
    "dir.fsync",
    "object.put",
    "manifest.write",
    "manifest.fsync",
    "manifest.rename",
    "manifest.put",
    "stray.remove",
    "commit.seal",
    "commit.publish",
    "commit.batch",
    "commit.outcome",
    "commit.decode",
    "commit.run",
    "commit.calibration",
    "commit.reprojection",
    "commit.derivations",
    "derived.publish",
    "commit.import",
    "commit.formula",
    "commit.fused",
];

/// What an armed failpoint does when it fires.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// `std::process::abort()`: the process dies on the spot.
    Abort,
    /// The step returns [`crate::StoreError::Injected`] (for in-process simulations).
    Error,
}

#[cfg(feature = "failpoints")]
mod imp {
    use std::sync::Mutex;

    use super::Action;

    pub(super) struct Armed {
        pub name: String,
        pub nth: u64,
        pub seen: u64,
        pub action: Action,
    }

    pub(super) static ARMED: Mutex<Option<Armed>> = Mutex::new(None);
    pub(super) static LOG: Mutex<Option<std::path::PathBuf>> = Mutex::new(None);
}

/// Reached just before a durable step named `name` (one of [`FAILPOINTS`]).
#[cfg(feature = "failpoints")]
pub fn hit(name: &'static str) -> Result<()> {
    debug_assert!(FAILPOINTS.contains(&name), "unknown failpoint {name}");
    if let Some(path) = imp::LOG.lock().expect("failpoint log").as_ref() {
        use std::io::Write;
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
        {
            let _ = writeln!(f, "{name}");
        }
    }
    let mut armed = imp::ARMED.lock().expect("failpoint state");
    let Some(a) = armed.as_mut() else {
        return Ok(());
    };
    if a.name != "*" && a.name != name {
        return Ok(());
    }
    a.seen += 1;
    if a.seen != a.nth {
        return Ok(());
    }
    match a.action {
        Action::Abort => {
            eprintln!("failpoint {name} (#{}): aborting", a.nth);
            std::process::abort();
        }
        Action::Error => {
            *armed = None;
            Err(crate::StoreError::Injected { failpoint: name })
        }
    }
}

/// Reached just before a durable step (no-op: built without `failpoints`).
#[cfg(not(feature = "failpoints"))]
#[inline(always)]
pub fn hit(_name: &'static str) -> Result<()> {
    Ok(())
}

/// Arms the failpoint `name` (or `*`, any) to fire the `nth` time it is reached
/// (1-based); `None` disarms. Without the `failpoints` feature this does nothing.
pub fn arm(spec: Option<(&str, u64, Action)>) {
    #[cfg(feature = "failpoints")]
    {
        *imp::ARMED.lock().expect("failpoint state") = spec.map(|(name, nth, action)| imp::Armed {
            name: name.to_owned(),
            nth: nth.max(1),
            seen: 0,
            action,
        });
    }
    #[cfg(not(feature = "failpoints"))]
    let _ = spec;
}

/// Whether this build has failpoints.
pub const ENABLED: bool = cfg!(feature = "failpoints");

/// Arms from `CROSSWATCH_FAILPOINT` / `CROSSWATCH_FAILPOINT_LOG` (see the module
/// docs). Only test builds read them; a release build ignores both.
pub fn arm_from_env() -> Result<()> {
    #[cfg(feature = "failpoints")]
    {
        if let Some(path) = std::env::var_os("CROSSWATCH_FAILPOINT_LOG") {
            *imp::LOG.lock().expect("failpoint log") = Some(path.into());
        }
        let Ok(spec) = std::env::var("CROSSWATCH_FAILPOINT") else {
            return Ok(());
        };
        let (name, nth) = match spec.split_once('@') {
            Some((name, n)) => (
                name,
                n.parse::<u64>().map_err(|_| {
                    crate::StoreError::Internal(format!(
                        "CROSSWATCH_FAILPOINT={spec:?}: expected NAME[@N] with N a count"
                    ))
                })?,
            ),
            None => (spec.as_str(), 1),
        };
        if name != "*" && !FAILPOINTS.contains(&name) {
            return Err(crate::StoreError::Internal(format!(
                "CROSSWATCH_FAILPOINT={spec:?}: no failpoint {name:?} (known: {})",
                FAILPOINTS.join(", ")
            )));
        }
        arm(Some((name, nth, Action::Abort)));
    }
    Ok(())
}
