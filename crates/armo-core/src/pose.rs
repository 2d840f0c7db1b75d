//! pose (work in progress).
