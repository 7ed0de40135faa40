//! Integration tests of crosswatch-fusion: synthetic multi-camera scenes with known ground
//! truth, the ground tracker, and the Wildtrack acceptance figures.

mod common;
mod synthetic;
mod tracker;
mod wildtrack;
