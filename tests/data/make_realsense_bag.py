"""Writes tests/data/realsense_v2.57.7.bag with librealsense 2.57.7, the last recorder that writes .bag.

Run with that version installed (pip install pyrealsense2==2.57.7.10387):
    python tests/data/make_realsense_bag.py
The file holds tests/realsense_files.py's pattern: RecordingSpec(n_frames=5).
"""

import sys
from pathlib import Path

here = Path(__file__).resolve().parent
sys.path.insert(0, str(here.parent))
import realsense_files  # noqa: E402

if __name__ == "__main__":
    assert realsense_files.recording_suffix() == ".bag", "needs pyrealsense2 <= 2.57 (2.58 and later write .db3)"
    realsense_files.write_recording(here / "realsense_v2.57.7.bag", realsense_files.RecordingSpec(n_frames=5))
