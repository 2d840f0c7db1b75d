//! skinning (work in progress).
