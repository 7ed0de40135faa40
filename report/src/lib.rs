//! Planning outputs (being written).
