//! A generic, log-space hidden Markov model engine (skeleton; filled by the crates/hmm issue).
