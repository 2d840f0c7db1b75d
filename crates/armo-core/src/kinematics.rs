//! kinematics (work in progress).
