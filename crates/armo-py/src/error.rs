//! The one place where core errors become Python exceptions (classes in `armo.errors`).

use armo_core::ArmoError;
use pyo3::prelude::*;
use pyo3::exceptions::PyRuntimeError;

/// Converts a core error into the matching `armo.errors` exception.
pub fn to_py_err(error: ArmoError) -> PyErr {
    let class = match &error {
        ArmoError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => "ModelNotFoundError",
        ArmoError::Io { .. } | ArmoError::ModelFile { .. } => "ModelFileError",
        ArmoError::InvalidModel(_) => "InvalidModelError",
        ArmoError::Shape(_) => "ShapeError",
        ArmoError::Value(_) => "InvalidValueError",
        ArmoError::Diverged(_) => "FitDivergedError",
        ArmoError::Cancelled(_) => "CancelledError",
    };
    armo_exception(class, error.to_string())
}

/// An instance of the exception class `class` of `armo.errors` carrying `message` (a
/// `RuntimeError` if that module cannot be imported).
pub fn armo_exception(class: &str, message: String) -> PyErr {
    Python::attach(|py| {
        match py.import("armo.errors").and_then(|m| m.getattr(class)) {
            Ok(cls) => match cls.call1((message.clone(),)) {
                Ok(instance) => PyErr::from_value(instance),
                Err(e) => e,
            },
            Err(_) => PyRuntimeError::new_err(message),
        }
    })
}

/// `Result` with the error already converted.
pub trait IntoPyResult<T> {
    /// Maps the error through [`to_py_err`].
    fn into_py_result(self) -> PyResult<T>;
}

impl<T> IntoPyResult<T> for armo_core::Result<T> {
    fn into_py_result(self) -> PyResult<T> {
        self.map_err(to_py_err)
    }
}
