//! savgol (in progress).
