//! Tandem team runner.
