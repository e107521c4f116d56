//! State estimator process.
