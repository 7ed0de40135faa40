//! Camera geometry (being written).
