//! How a long job tells its caller how far it is (the binary draws progress bars).

/// Progress of one job: a total (when known), steps done, and a short message.
/// Every method has a no-op default.
pub trait Progress: Sync {
    /// The number of steps the job expects (frames, views); `None`: unknown.
    fn set_total(&self, _total: Option<u64>) {}
    /// `steps` more steps are done.
    fn advance(&self, _steps: u64) {}
    /// A new stage of the job starts: steps done back to 0.
    fn reset(&self) {}
    /// What the job is doing now.
    fn message(&self, _message: &str) {}
    /// The job is done with this progress (the caller may clear its display).
    fn finish(&self) {}
}

/// Reports nothing.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoProgress;

impl Progress for NoProgress {}
