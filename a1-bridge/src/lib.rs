//! A1 low-level UDP bridge with a safety layer.
