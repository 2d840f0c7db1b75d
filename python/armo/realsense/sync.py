"""Matching the frames of several cameras by timestamp, with every dropped frame reported.

Each camera delivers frame sets in time order. :class:`FrameMatcher` repeatedly takes the earliest
pending timestamp ``t`` among the cameras and matches to it each camera whose next frame lies
within ``tolerance_s`` of ``t`` (default: half the shortest frame period). A camera whose next
frame is later than that has no frame at ``t``: it gets ``None`` in the matched set and a
:class:`DroppedFrame` in :attr:`FrameMatcher.drops`. Frames are never shifted onto a neighbouring
time: a camera's frame is used in exactly one matched set, the one at its own time.

Timestamps must share a clock. librealsense's ``global_time`` (the default on D400 cameras) and
``system_time`` are host times and comparable across devices; ``hardware_clock`` is each device's
own counter, and matching such recordings raises :class:`ClockMismatchError` unless
``allow_unrelated_clocks=True``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Iterator, Mapping, Optional, Sequence, Union

from armo.realsense.errors import ClockMismatchError
from armo.realsense.recording import Frameset, Recording

__all__ = ["FrameMatcher", "MatchedFrames", "DroppedFrame", "match_frames"]

_COMPARABLE_DOMAINS = ("global_time", "system_time")


@dataclass(frozen=True)
class DroppedFrame:
    """Camera ``camera`` has no frame at ``timestamp_s`` (the time of matched set ``index``)."""

    camera: str
    index: int
    timestamp_s: float


@dataclass(frozen=True)
class MatchedFrames:
    """One matched set: ``frames[camera]`` is that camera's frame set, or ``None`` if it dropped it.

    ``timestamp_s`` is the earliest timestamp of the set (seconds); ``index`` counts matched sets
    from 0.
    """

    index: int
    timestamp_s: float
    frames: Mapping[str, Optional[Frameset]]

    @property
    def complete(self) -> bool:
        """Whether every camera contributed a frame."""
        return all(frame is not None for frame in self.frames.values())

    @property
    def missing(self) -> tuple[str, ...]:
        """Cameras without a frame in this set."""
        return tuple(name for name, frame in self.frames.items() if frame is None)


class FrameMatcher:
    """Iterates matched frame sets of several cameras; collects the drops as it goes.

    Args:
        sources: camera name → :class:`Recording` (or any iterable of :class:`Frameset` in time
            order); a sequence of recordings is named by their serial numbers.
        tolerance_s: largest time difference within a matched set, seconds (default: half the
            shortest frame period of the recordings; required for plain iterables).
        allow_unrelated_clocks: match ``hardware_clock`` timestamps of different devices anyway.

    After (or during) iteration, :attr:`drops` lists every :class:`DroppedFrame` so far and
    :meth:`drop_counts` counts them per camera.
    """

    def __init__(
        self,
        sources: Union[Mapping[str, Iterable[Frameset]], Sequence[Recording]],
        *,
        tolerance_s: Optional[float] = None,
        allow_unrelated_clocks: bool = False,
    ) -> None:
        if not isinstance(sources, Mapping):
            named: dict[str, Iterable[Frameset]] = {}
            for recording in sources:
                name = recording.serial or str(recording.path)
                if name in named:
                    raise ValueError(f"two recordings of camera {name!r}: {recording.path}; pass a mapping of names")
                named[name] = recording
            sources = named
        if not sources:
            raise ValueError("FrameMatcher needs at least one camera")
        self.sources: Mapping[str, Iterable[Frameset]] = dict(sources)
        if tolerance_s is None:
            periods = [source.period_s for source in self.sources.values() if isinstance(source, Recording)]
            if len(periods) != len(self.sources):
                raise ValueError("tolerance_s is required when a source is not a Recording")
            tolerance_s = 0.5 * min(periods)
        if not tolerance_s > 0:
            raise ValueError(f"tolerance_s must be positive, got {tolerance_s}")
        self.tolerance_s = float(tolerance_s)
        self.allow_unrelated_clocks = allow_unrelated_clocks
        self.drops: list[DroppedFrame] = []
        self.n_matched = 0

    def drop_counts(self) -> dict[str, int]:
        """Dropped frames per camera so far."""
        counts = {name: 0 for name in self.sources}
        for drop in self.drops:
            counts[drop.camera] += 1
        return counts

    def summary(self) -> str:
        """One line per camera: frames dropped out of the matched sets so far."""
        counts = self.drop_counts()
        lines = [f"{self.n_matched} matched sets, tolerance {self.tolerance_s * 1000:.3f} ms"]
        for name, count in counts.items():
            times = [f"{d.timestamp_s:.6f}" for d in self.drops if d.camera == name]
            shown = ", ".join(times[:10]) + (", ..." if len(times) > 10 else "")
            lines.append(f"  {name}: {count} dropped" + (f" at {shown} s" if times else ""))
        return "\n".join(lines)

    def _check_clocks(self, heads: Mapping[str, Frameset]) -> None:
        if self.allow_unrelated_clocks or len(self.sources) < 2:
            return
        domains = {name: head.timestamp_domain for name, head in heads.items()}
        unrelated = {name: d for name, d in domains.items() if d not in _COMPARABLE_DOMAINS}
        if unrelated or len(set(domains.values())) > 1:
            raise ClockMismatchError(
                f"cannot match frames by time: timestamp domains {domains}; hardware_clock timestamps count "
                "each device's own clock. Record with global time enabled (rs.option.global_time_enabled, "
                "the D400 default), or pass allow_unrelated_clocks=True if the clocks are known to agree"
            )

    def __iter__(self) -> Iterator[MatchedFrames]:
        iterators = {name: iter(source) for name, source in self.sources.items()}
        heads: dict[str, Frameset] = {}
        for name, iterator in iterators.items():
            head = next(iterator, None)
            if head is not None:
                heads[name] = head
        self._check_clocks(heads)
        index = 0
        while heads:
            t = min(head.timestamp_s for head in heads.values())
            frames: dict[str, Optional[Frameset]] = {}
            for name in self.sources:
                head = heads.get(name)
                if head is not None and head.timestamp_s - t <= self.tolerance_s:
                    frames[name] = head
                    following = next(iterators[name], None)
                    if following is None:
                        del heads[name]
                    elif following.timestamp_s <= head.timestamp_s:
                        raise ValueError(
                            f"camera {name!r}: frame {following.frame_number} at {following.timestamp_s:.6f} s does not "
                            f"follow frame {head.frame_number} at {head.timestamp_s:.6f} s"
                        )
                    else:
                        heads[name] = following
                else:
                    frames[name] = None
                    self.drops.append(DroppedFrame(name, index, t))
            self.n_matched = index + 1
            yield MatchedFrames(index, t, frames)
            index += 1


def match_frames(
    sources: Union[Mapping[str, Iterable[Frameset]], Sequence[Recording]],
    *,
    tolerance_s: Optional[float] = None,
    allow_unrelated_clocks: bool = False,
) -> FrameMatcher:
    """A :class:`FrameMatcher` over ``sources``: iterate it for matched sets, then read ``.drops``.

    Example::

        matcher = armo.realsense.match_frames([Recording(p) for p in paths])
        for matched in matcher:
            if matched.complete:
                ...
        print(matcher.summary())
    """
    return FrameMatcher(sources, tolerance_s=tolerance_s, allow_unrelated_clocks=allow_unrelated_clocks)
