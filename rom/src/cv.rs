//! cv (in progress).
