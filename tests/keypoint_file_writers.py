"""Writers of genuine keypoint files for the reader tests, each made the way its tool makes it:
DeepLabCut tables with pandas in DeepLabCut's layout, SLEAP files with sleap-io, Lightning Pose
CSVs in its ``<model>_tracker`` layout, NWB files with pynwb + ndx-pose."""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np


def dlc_frame(points: np.ndarray, bodyparts: Sequence[str], *, individuals: Optional[Sequence[str]] = None,
              scorer: str = "DLC_resnet50_testOct30shuffle1_1030000", index=None, likelihood: bool = True):
    """A DeepLabCut predictions DataFrame: ``points`` (T, [I,] K, 3) x, y, likelihood."""
    import pandas as pd

    coords = ["x", "y", "likelihood"] if likelihood else ["x", "y"]
    if individuals is None:
        columns = pd.MultiIndex.from_product([[scorer], list(bodyparts), coords], names=["scorer", "bodyparts", "coords"])
    else:
        columns = pd.MultiIndex.from_product(
            [[scorer], list(individuals), list(bodyparts), coords], names=["scorer", "individuals", "bodyparts", "coords"]
        )
    data = points[..., : len(coords)].reshape(points.shape[0], -1)
    return pd.DataFrame(data, columns=columns, index=index)


def write_dlc(path: Path, frame) -> Path:
    """As DeepLabCut saves: ``to_hdf(key="df_with_missing")`` (predictions ``format="table"``;
    labelled data with three-level rows, which PyTables tables cannot hold, the fixed format) or
    ``to_csv``."""
    import pandas as pd

    path = Path(path)
    if path.suffix == ".h5":
        layout = "fixed" if isinstance(frame.index, pd.MultiIndex) else "table"
        frame.to_hdf(path, key="df_with_missing", format=layout, mode="w")
    else:
        frame.to_csv(path)
    return path


def write_lightning_pose(path: Path, points: np.ndarray, keypoint_names: Sequence[str], *,
                         model_type: str = "heatmap", image_names: Optional[Sequence[str]] = None) -> Path:
    """As Lightning Pose's PredictionHandler: scorer ``<model_type>_tracker``, x/y/likelihood;
    on labelled frames the rows are image paths and a ("set", "", "") column is added."""
    import pandas as pd

    columns = pd.MultiIndex.from_product(
        [[f"{model_type}_tracker"], list(keypoint_names), ["x", "y", "likelihood"]], names=["scorer", "bodyparts", "coords"]
    )
    df = pd.DataFrame(points.reshape(points.shape[0], -1), columns=columns)
    if image_names is not None:
        df[("set", "", "")] = np.array(["train"] * df.shape[0])
        df.index = list(image_names)
    df.to_csv(path)
    return Path(path)


def sleap_labels(points: np.ndarray, scores: np.ndarray, node_names: Sequence[str], track_names: Sequence[str],
                 *, frames: Sequence[int], fps: Optional[float] = 30.0, user_frame: Optional[int] = None):
    """sleap-io Labels: ``points`` (T, I, K, 2) (NaN: node absent), ``scores`` (T, I, K);
    predicted instances on tracks, and at row ``user_frame`` a user instance of track 0 whose
    points are the predicted ones + 1 (it must win)."""
    import sleap_io as sio

    skeleton = sio.Skeleton(list(node_names))
    tracks = [sio.Track(name) for name in track_names]
    video = sio.Video(filename="camera0.mp4", open_backend=False)
    if fps is not None:
        video.backend_metadata["fps"] = fps
    labeled = []
    for row, frame in enumerate(frames):
        instances = []
        for i, track in enumerate(tracks):
            if np.all(np.isnan(points[row, i])):
                continue
            instances.append(
                sio.PredictedInstance.from_numpy(
                    points_data=points[row, i], skeleton=skeleton, point_scores=scores[row, i], score=0.9, track=track
                )
            )
            if user_frame == row and i == 0:
                instances.append(sio.Instance.from_numpy(points_data=points[row, i] + 1.0, skeleton=skeleton, track=track))
        labeled.append(sio.LabeledFrame(video=video, frame_idx=int(frame), instances=instances))
    return sio.Labels(labeled_frames=labeled, videos=[video], skeletons=[skeleton], tracks=tracks)


def write_nwb(path: Path, points: np.ndarray, node_names: Sequence[str], *, rate: Optional[float] = 30.0,
              timestamps: Optional[np.ndarray] = None, names: Sequence[str] = ("PoseEstimation",),
              starting_time: float = 0.0) -> Path:
    """An NWB file with one ndx-pose PoseEstimation per entry of ``names``: ``points``
    (n_names, T, K, 3) x, y, confidence, one PoseEstimationSeries per node, a Skeleton."""
    from datetime import datetime, timezone

    from ndx_pose import PoseEstimation, PoseEstimationSeries, Skeleton, Skeletons
    from pynwb import NWBHDF5IO, NWBFile
    from pynwb.file import Subject

    nwbfile = NWBFile(
        session_description="armo keypoint reader test",
        identifier="armo-test",
        session_start_time=datetime(2024, 6, 11, tzinfo=timezone.utc),
    )
    nwbfile.subject = Subject(subject_id="mouse0", species="Mus musculus")
    behavior = nwbfile.create_processing_module(name="behavior", description="pose")
    skeleton = Skeleton(name="mouse", nodes=list(node_names), edges=np.array([[0, 1]], dtype="uint8"), subject=nwbfile.subject)
    behavior.add(Skeletons(skeletons=[skeleton]))
    camera = nwbfile.create_device(name="camera0", description="test camera")
    for e, name in enumerate(names):
        series = []
        for k, node in enumerate(node_names):
            timing = {"rate": rate, "starting_time": starting_time} if timestamps is None else {"timestamps": timestamps}
            series.append(
                PoseEstimationSeries(
                    name=node,
                    description=f"{node} in camera0",
                    data=points[e, :, k, :2],
                    unit="pixels",
                    reference_frame="(0,0) is the top left corner",
                    confidence=points[e, :, k, 2],
                    confidence_definition="softmax output",
                    **timing,
                )
            )
        behavior.add(
            PoseEstimation(
                name=name,
                pose_estimation_series=series,
                description="estimated positions",
                device=camera,
                scorer="DLC_resnet50",
                source_software="DeepLabCut",
                source_software_version="2.3.8",
                skeleton=skeleton,
            )
        )
    with NWBHDF5IO(str(path), mode="w") as io:
        io.write(nwbfile)
    return Path(path)
