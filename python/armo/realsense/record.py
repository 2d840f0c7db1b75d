"""Recording from connected RealSense D435 cameras: one file per camera, named by its serial number.

Each camera streams both infrared imagers (y8) and depth (z16), by default 640×480 at 60 fps, with
the IR emitter on. With several cameras and ``hardware_sync=True`` the first (by serial number) is
the sync master (``inter_cam_sync_mode`` 1) and the others slaves (2); cameras must be wired
together for that to take effect. librealsense writes ``.db3`` from version 2.58 and ``.bag``
before; :class:`armo.realsense.Recording` reads both.

Recording stops after ``duration_s`` or on Ctrl-C; either way every pipeline is stopped, which
closes its file.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence, Union

from armo.realsense._import import import_pyrealsense2, pyrealsense2_version
from armo.realsense.errors import NoDeviceError

__all__ = ["DeviceSettings", "list_devices", "plan_recording", "record", "recording_suffix", "SYNC_MASTER", "SYNC_SLAVE"]

#: ``rs.option.inter_cam_sync_mode`` values of D400 cameras.
SYNC_DEFAULT, SYNC_MASTER, SYNC_SLAVE = 0, 1, 2


@dataclass(frozen=True)
class DeviceSettings:
    """How one camera is recorded: streams of ``width``×``height`` at ``fps`` into ``path``."""

    serial: str
    path: Path
    width: int = 640
    height: int = 480
    fps: int = 60
    emitter: bool = True
    sync_mode: Optional[int] = None  # None: leave the camera's setting alone

    def streams(self) -> list[tuple[str, int, str]]:
        """(stream kind, index, format) of each stream recorded."""
        return [("depth", 0, "z16"), ("infrared", 1, "y8"), ("infrared", 2, "y8")]

    def config(self, rs: Any) -> Any:
        """The ``rs.config`` that records this camera."""
        config = rs.config()
        config.enable_device(self.serial)
        for kind, index, fmt in self.streams():
            stream = getattr(rs.stream, kind)
            if kind == "depth":
                config.enable_stream(stream, self.width, self.height, getattr(rs.format, fmt), self.fps)
            else:
                config.enable_stream(stream, index, self.width, self.height, getattr(rs.format, fmt), self.fps)
        config.enable_record_to_file(str(self.path))
        return config


def recording_suffix(version: Optional[str] = None) -> str:
    """The suffix librealsense's recorder writes: ``".db3"`` from 2.58, ``".bag"`` before."""
    if version is None:
        version = pyrealsense2_version()
    major, minor = (int(part) for part in version.split(".")[:2])
    return ".db3" if (major, minor) >= (2, 58) else ".bag"


def list_devices(context: Any = None) -> list[dict[str, str]]:
    """Connected RealSense devices: ``serial``, ``name`` and ``firmware`` of each, by serial number."""
    rs = import_pyrealsense2()
    context = rs.context() if context is None else context
    devices = []
    for device in context.query_devices():
        info = {}
        for key, field in (("serial", rs.camera_info.serial_number), ("name", rs.camera_info.name), ("firmware", rs.camera_info.firmware_version)):
            info[key] = device.get_info(field) if device.supports(field) else ""
        devices.append(info)
    return sorted(devices, key=lambda d: d["serial"])


def plan_recording(
    serials: Sequence[str],
    directory: Union[str, Path],
    *,
    suffix: str,
    width: int = 640,
    height: int = 480,
    fps: int = 60,
    emitter: bool = True,
    hardware_sync: bool = True,
) -> list[DeviceSettings]:
    """Settings per camera: file ``<directory>/<serial><suffix>``, sync master first, then slaves.

    Raises :class:`NoDeviceError` for an empty ``serials`` and ``ValueError`` for repeated ones.
    """
    if not serials:
        raise NoDeviceError(
            "no RealSense device found; connect a D435 by USB 3 (check it with `rs-enumerate-devices` "
            "or realsense-viewer) and try again"
        )
    if len(set(serials)) != len(serials):
        raise ValueError(f"serial numbers repeat: {list(serials)}")
    if width <= 0 or height <= 0 or fps <= 0:
        raise ValueError(f"width, height and fps must be positive, got {width}, {height}, {fps}")
    directory = Path(directory)
    ordered = sorted(serials)
    plans = []
    for position, serial in enumerate(ordered):
        sync = None
        if hardware_sync and len(ordered) > 1:
            sync = SYNC_MASTER if position == 0 else SYNC_SLAVE
        plans.append(DeviceSettings(serial, directory / f"{serial}{suffix}", width, height, fps, emitter, sync))
    return plans


def _configure_device(rs: Any, device: Any, settings: DeviceSettings) -> list[str]:
    """Sets the emitter and sync mode on the depth sensor; returns notes on what was unsupported."""
    notes = []
    sensor = device.first_depth_sensor()
    if sensor.supports(rs.option.emitter_enabled):
        sensor.set_option(rs.option.emitter_enabled, 1.0 if settings.emitter else 0.0)
    else:
        notes.append(f"{settings.serial}: no emitter control")
    if settings.sync_mode is not None:
        if sensor.supports(rs.option.inter_cam_sync_mode):
            sensor.set_option(rs.option.inter_cam_sync_mode, float(settings.sync_mode))
        else:
            notes.append(f"{settings.serial}: no hardware sync (inter_cam_sync_mode unsupported)")
    return notes


def record(
    directory: Union[str, Path],
    *,
    duration_s: Optional[float] = None,
    serials: Optional[Sequence[str]] = None,
    width: int = 640,
    height: int = 480,
    fps: int = 60,
    emitter: bool = True,
    hardware_sync: bool = True,
    progress: bool = True,
) -> list[Path]:
    """Records every connected camera (or those in ``serials``) until ``duration_s`` or Ctrl-C.

    Returns the files written, one per camera. Shows a tqdm bar per camera counting its frame sets.
    """
    rs = import_pyrealsense2()
    context = rs.context()
    connected = {info["serial"]: info for info in list_devices(context)}
    if serials is not None:
        unknown = [s for s in serials if s not in connected]
        if unknown:
            raise NoDeviceError(f"RealSense device(s) {unknown} not found; connected: {sorted(connected) or 'none'}")
    chosen = list(serials) if serials is not None else list(connected)
    plans = plan_recording(
        chosen, directory, suffix=recording_suffix(), width=width, height=height, fps=fps,
        emitter=emitter, hardware_sync=hardware_sync,
    )
    if duration_s is not None and not duration_s > 0:
        raise ValueError(f"duration_s must be positive, got {duration_s}")
    Path(directory).mkdir(parents=True, exist_ok=True)
    devices = {d.get_info(rs.camera_info.serial_number): d for d in context.query_devices()}

    from tqdm.auto import tqdm

    pipelines: list[tuple[DeviceSettings, Any, Any]] = []
    try:
        for position, settings in enumerate(plans):
            for note in _configure_device(rs, devices[settings.serial], settings):
                print(f"armo.realsense.record: {note}")
            pipeline = rs.pipeline(context)
            pipeline.start(settings.config(rs))
            bar = tqdm(desc=settings.serial, unit="frames", position=position, disable=not progress, leave=True)
            pipelines.append((settings, pipeline, bar))
        start = time.monotonic()
        try:
            while duration_s is None or time.monotonic() - start < duration_s:
                idle = True
                for _, pipeline, bar in pipelines:
                    frames = pipeline.poll_for_frames()
                    if frames:
                        bar.update(1)
                        idle = False
                if idle:
                    time.sleep(0.001)
        except KeyboardInterrupt:
            pass
    finally:
        for _, pipeline, bar in pipelines:
            try:
                pipeline.stop()  # closes the recording file
            finally:
                bar.close()
    return [settings.path for settings in plans]
