"""Results of a fit, kept: the results store (HDF5) and the :class:`Results` that reads it.

::

    results = armo.results.fit_to_store(model, cameras, observations, "results.h5", options=...)
    results = armo.load_results("results.h5")     # frames read when asked for
    results.joints(slice(0, 600))                 # (600, J, 3) metres
"""

from armo.results.reader import load_results
from armo.results.results import Frames, Results
from armo.results.store import FORMAT_VERSION, ResultsStoreError
from armo.results.stored_fit import ArrayObservations, Observations, fit_to_store

__all__ = [
    "ArrayObservations",
    "FORMAT_VERSION",
    "Frames",
    "Observations",
    "Results",
    "ResultsStoreError",
    "fit_to_store",
    "load_results",
]
