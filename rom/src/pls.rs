//! pls (in progress).
