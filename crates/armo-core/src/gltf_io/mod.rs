//! glTF 2.0 model files (work in progress).
