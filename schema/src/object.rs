//! Which road user a row is about.

/// A road user in a dataset. Each writer's log numbers its own objects, so the log's
/// `object_id` alone is not unique once several logs seal into one dataset: an object
/// is its run's key and its id in that run's log. Every join or grouping by object
/// (in Rust, or in SQL over `run_key` and `object_id` columns) uses both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ObjectKey<'a> {
    pub run_key: &'a str,
    pub object_id: i64,
}

impl std::fmt::Display for ObjectKey<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.run_key, self.object_id)
    }
}
