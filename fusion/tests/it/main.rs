//! Integration tests of crosswatch-fusion: synthetic multi-camera scenes with known ground
//! truth, the ground tracker.

mod common;
mod synthetic;
mod tracker;
