"""Synthetic recordings with known truth: a head-fixed mouse on a spherical treadmill, seen by
four D435-like stereo cameras (8 IR views), with noisy, occluded, outlier-ridden 2D keypoints and
depth point clouds. For testing and benchmarking the fit::

    import armo.synth
    session = armo.synth.make_session(n_frames=600, seed=1, noise_px=2.0)
    session.keypoints        # (T, C, K, 3) x px, y px, confidence
    session.points           # T arrays (P, 3), metres, world frame
    session.truth            # armo.Params
    session.truth_vertices(slice(0, 10))   # (10, N, 3), posed on demand

Modules: :mod:`~armo.synth.rig` (treadmill, head post, cameras), :mod:`~armo.synth.motion`
(shape and behaviour), :mod:`~armo.synth.detections`, :mod:`~armo.synth.depth`,
:mod:`~armo.synth.session`; every option is a field of :class:`SynthOptions`.
"""

from armo.synth.depth import BACKGROUND, HEAD_POST, MOUSE, SPHERE, rasterize
from armo.synth.detections import DETECTION_KINDS
from armo.synth.motion import BEHAVIOURS
from armo.synth.options import SynthOptions
from armo.synth.session import DEPTH_VIEWS, SyntheticSession, make_session

__all__ = [
    "BACKGROUND",
    "BEHAVIOURS",
    "DEPTH_VIEWS",
    "DETECTION_KINDS",
    "HEAD_POST",
    "MOUSE",
    "SPHERE",
    "SynthOptions",
    "SyntheticSession",
    "make_session",
    "rasterize",
]
