//! Rayon thread pools by size, built once and reused (building one per call costs more than
//! posing a frame).

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use rayon::ThreadPool;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

static POOLS: OnceLock<Mutex<HashMap<usize, Arc<ThreadPool>>>> = OnceLock::new();

fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Most threads one pool may have: oversubscribing a few times helps nothing; 100,000 OS
/// threads would exhaust the machine.
pub fn max_threads() -> usize {
    (4 * cores()).max(64)
}

/// Runs `work` on a pool of `n_threads` threads (`None`: rayon's global pool, one thread per core).
pub fn run_with_threads<T: Send>(n_threads: Option<i64>, work: impl FnOnce() -> T + Send) -> PyResult<T> {
    let Some(n) = n_threads else { return Ok(work()) };
    let n = usize::try_from(n).map_err(|_| PyValueError::new_err(format!("n_threads must be at least 1, got {n}")))?;
    if n == 0 {
        return Err(PyValueError::new_err("n_threads must be at least 1"));
    }
    let limit = max_threads();
    if n > limit {
        return Err(PyValueError::new_err(format!(
            "n_threads = {n} is more than armo starts ({limit}: 4 per core of this machine's {}, at least 64); \
             pass None for one per core",
            cores()
        )));
    }
    let pool = {
        let mut pools = POOLS.get_or_init(Default::default).lock().map_err(|_| PyValueError::new_err("thread pool lock poisoned"))?;
        match pools.get(&n) {
            Some(p) => p.clone(),
            None => {
                let p = Arc::new(
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(n)
                        .build()
                        .map_err(|e| PyValueError::new_err(format!("cannot start {n} threads: {e}")))?,
                );
                pools.insert(n, p.clone());
                p
            }
        }
    };
    Ok(pool.install(work))
}
