//! Ordinary Kriging (in progress).
