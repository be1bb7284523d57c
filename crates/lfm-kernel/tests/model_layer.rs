//! The model layer's integration tests, one module per file, in one test binary (one build
//! and link of the test crate instead of seven).

mod common;

mod classify;
mod model;
mod prediction;
mod readers;
mod select;
mod semi;
mod toy;
