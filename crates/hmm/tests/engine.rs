//! The engine's integration tests, one module per file, in one test binary (one build and
//! link of the test crate instead of six).

mod common;

mod brute_force;
mod control;
mod degenerate;
mod em;
mod long_and_zeros;
mod sampling;
