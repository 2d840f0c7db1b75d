"""A child process for the interruption tests: fits a saved session into a results store.

Usage: python stored_fit_child.py SESSION.npz CAMERAS.json STORE.h5 [slow]
("slow": phases that never stop early, so that a signal surely lands mid-fit)
Exit status: 0 done, 130 interrupted (SIGINT or SIGTERM), as ``armo-fit fit`` does.
"""

from __future__ import annotations

import json
import signal
import sys

if __name__ == "__main__":
    # A signal while the imports below run kills the child outright (-SIGINT), as for any
    # program still starting: a KeyboardInterrupt inside numpy's C import would surface as an
    # ImportError and exit 1 (a CI flake). main() installs the handlers the tests are about.
    signal.signal(signal.SIGINT, signal.SIG_DFL)

import numpy as np  # noqa: E402

import armo  # noqa: E402
from armo.results import ArrayObservations, fit_to_store  # noqa: E402

#: Small but with several batches, so that kills land between and inside commits.
OPTIONS = armo.FitOptions(
    shape_frames=12, shape_iterations=(20, 30), pose_iterations=(10, 25), batch_size=8, batch_overlap=3, n_threads=2
)


#: Far longer phases (no early stop): a run that lasts seconds.
SLOW_OPTIONS = OPTIONS.replace(pose_iterations=(50, 2000), relative_tolerance=0.0)


def _print_progress(stage: str, done: int, total: int, **info: int) -> None:
    print(stage, done, total, flush=True)


def main(session_path: str, cameras_path: str, store_path: str, speed: str = "") -> int:
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.default_int_handler)
        data = np.load(session_path)
        cameras = armo.CameraGroup.from_dict(json.loads(open(cameras_path).read()))
        n = int(data["n_frames"])
        observations = ArrayObservations(data["keypoints"], [data[f"points_{t}"] for t in range(n)])
        fit_to_store(armo.BodyModel.load(), cameras, observations, store_path,
                     options=SLOW_OPTIONS if speed == "slow" else OPTIONS, progress=_print_progress)
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:5]))
