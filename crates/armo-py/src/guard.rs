//! The last line of defence at the FFI boundary: every binding runs its body through
//! [`guarded`], so a panic (a bug in armo or in a library it calls) reaches Python as
//! `armo.errors.ArmoError` — which `except Exception` catches — instead of pyo3's
//! `PanicException`, a `BaseException`. Inputs are validated before the core sees them; this
//! only catches what validation missed.

use crate::error::armo_exception;
use pyo3::prelude::*;
use std::panic::{catch_unwind, AssertUnwindSafe};

/// Runs a binding's body, turning a panic into `armo.errors.ArmoError`.
pub fn guarded<T>(body: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    // The body's captures are arguments and borrowed handles; after a panic none of them is
    // used again (the error goes straight to Python), so unwind safety holds.
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(result) => result,
        Err(payload) => Err(internal_error(payload.as_ref())),
    }
}

fn internal_error(payload: &(dyn std::any::Any + Send)) -> PyErr {
    let what = payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into());
    let message = format!(
        "internal error in armo's native core: {what} (this is a bug; please report it with the input that caused it)"
    );
    armo_exception("ArmoError", message)
}

/// Unwinds inside [`guarded`] with `message` as a panic's payload: lets the tests see that a
/// panic reaches Python as `armo.errors.ArmoError` (nothing else in armo is meant to panic).
#[pyfunction]
pub fn _panic_inside_guard(message: &str) -> PyResult<()> {
    guarded(|| std::panic::resume_unwind(Box::new(message.to_string())))
}
