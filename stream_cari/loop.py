"""The one frame loop of every job: frames through a stream of the pipeline, each drawn frame to its outputs.

File jobs (:mod:`stream_cari.jobs`) and live runs (:mod:`stream_cari.live`)
differ only in where frames come from (a decoder, a capture thread) and
what they do between frames (live applies the panel's settings); both hand
their frames to :func:`run_frames`, which sends each frame's picture, as soon
as it is drawn, to one :class:`Outputs` fan-out (the recording or output file
through its encoder thread, the virtual camera, the panel) and times it in
one :class:`Latency` record.

Latency has one vocabulary: a frame *arrives* when it is decoded (a file) or
captured (a camera); ``arrival_to_output`` runs until every output has it (an
encoder's queue, the virtual camera, the panel), ``arrival_to_written`` until
the end of its write into the encoder, by which time the encoder has put its
packet into the file (the pipeline works ahead).
"""

from __future__ import annotations

import time
from collections import defaultdict, deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import closing
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from stream_cari.io.protocols import TimedFrameSink
from stream_cari.pipeline import STAGES, Pipeline
from stream_cari.timings import Timings
from stream_cari.types import Frame, RenderedFrame

#: Where a stream hands each frame's output as soon as it has it, in order, on whichever thread made
#: it: ``deliver(index, timestamp_s, image)``, the image None where nothing is drawn.
Deliver = Callable[[int, float, np.ndarray | None], None]
#: A stream of the pipeline: ``stream(frames, deliver)`` hands each frame's image to ``deliver``, in
#: order, and yields once per frame after that; it may work ahead, and deliver from another thread.
Stream = Callable[[Iterator[Frame], Deliver], Iterator[None]]


class Screen(Protocol):
    """An output that shows frames as they come and keeps none: a virtual camera, the panel."""

    def write(self, image: np.ndarray) -> None:
        """Show one BGR uint8 frame."""


@dataclass
class Latency:
    """Per-frame latency in the module's vocabulary, each series in constant memory."""

    #: From each frame's arrival until every output had it.
    arrival_to_output: Timings = field(default_factory=Timings)
    #: From each frame's arrival to the end of its write into the encoder (frames recorded only).
    arrival_to_written: Timings = field(default_factory=Timings)
    #: Between one frame's hand-over to the outputs and the next's.
    frame_interval: Timings = field(default_factory=Timings)
    #: ``time.perf_counter()`` of the last hand-over (None before the first).
    last_output_at: float | None = None

    def output(self, arrived_at: float) -> float:
        """Count a frame that arrived at ``arrived_at`` (``perf_counter``) and is out now; its latency in ms."""
        now = time.perf_counter()
        latency_ms = (now - arrived_at) * 1e3
        self.arrival_to_output.add(latency_ms)
        if self.last_output_at is not None:
            self.frame_interval.add((now - self.last_output_at) * 1e3)
        self.last_output_at = now
        return latency_ms

    def summary(self) -> dict:
        """``arrival_to_output``, ``arrival_to_written`` and ``frame_interval``: median and p95 ms each."""
        return {"arrival_to_output": self.arrival_to_output.median_p95(),
                "arrival_to_written": self.arrival_to_written.median_p95(),
                "frame_interval": self.frame_interval.median_p95()}


@dataclass
class FrameTally:
    """What the frames of a run showed: faces, detections, and each stage's milliseconds."""

    frames_processed: int = 0
    frames_with_face: int = 0
    detections: int = 0
    stage_ms: dict[str, Timings] = field(default_factory=lambda: defaultdict(Timings))

    def count(self, has_face: bool, detected: bool, stage_ms: dict[str, float]) -> None:
        """Count one processed frame: whether it had a face, whether the detector ran, its stages' ms."""
        self.frames_processed += 1
        self.frames_with_face += int(has_face)
        self.detections += int(detected)
        for name, value in stage_ms.items():
            self.stage_ms[name].add(value)

    def stages_summary(self) -> dict[str, dict[str, float]]:
        """Per stage, in pipeline order (others after, by name): median and p95 ms and frames timed."""
        stages = {}
        for name in [*STAGES, *sorted(set(self.stage_ms) - set(STAGES))]:
            values = self.stage_ms.get(name)
            if values:
                stages[name] = values.median_p95() | {"frames": len(values)}
        return stages


class Outputs:
    """Every drawn frame to each output, in order, its latency into one :class:`Latency`.

    Parameters
    ----------
    latency : Latency
        Where the frames' latencies are counted (a run's report).
    recording : TimedFrameSink, optional
        The file the frames are written to, each at its timestamp (a
        variable-rate video keeps in step with its sound; a live run's
        dropped frames leave gaps, so it plays in real time).
    screens : sequence of Screen
        Outputs that only show frames (virtual camera, panel).
    on_output : callable, optional
        Called with each frame's latency in ms once every output has it.
    """

    def __init__(self, latency: Latency, recording: TimedFrameSink | None = None, screens: Sequence[Screen] = (),
                 on_output: Callable[[float], None] | None = None) -> None:
        self.latency = latency
        self.recording = recording
        self.screens = tuple(screens)
        self.on_output = on_output
        self.frames_written = 0
        #: The timestamps of the first and the last frame delivered: how much of the input came through.
        self.first_timestamp_s: float | None = None
        self.last_timestamp_s: float | None = None
        #: (index, arrival time) of the frames not yet delivered, oldest first.
        self._arrivals: deque[tuple[int, float]] = deque()

    def arrived(self, frame: Frame, at: float) -> None:
        """``frame`` arrived at ``at`` (``perf_counter``): decoded or captured."""
        self._arrivals.append((frame.index, at))

    def deliver(self, index: int, timestamp_s: float, image: np.ndarray | None) -> None:
        """Frame ``index``'s picture (None: nothing drawn) to every output; earlier frames that never
        came (a frame that failed) are forgotten."""
        while self._arrivals[0][0] != index:
            self._arrivals.popleft()
        arrived_at = self._arrivals.popleft()[1]
        if self.first_timestamp_s is None:
            self.first_timestamp_s = timestamp_s
        self.last_timestamp_s = timestamp_s
        if image is not None:
            if self.recording is not None:
                self.recording.write(image, timestamp_s, latency_from=arrived_at)
                self.frames_written += 1
            for screen in self.screens:
                screen.write(image)
        latency_ms = self.latency.output(arrived_at)
        if self.on_output is not None:
            self.on_output(latency_ms)

    def finish_recording(self) -> Timings:
        """Complete the recording under its temporary name (published with the run's outputs); its
        frames' write times into the encoder, in ms (empty without one)."""
        if self.recording is None:
            return Timings()
        self.recording.finish()
        self.latency.arrival_to_written.extend(self.recording.latency_ms)
        return self.recording.write_ms


def caricature_stream(pipeline: Pipeline, tally: FrameTally, next_ready: Callable[[], bool] | None = None) -> Stream:
    """The stream of caricature jobs: frames through :meth:`Pipeline.process_stream`, each delivered from
    the GL thread once drawn (not after the next frame's tracking), counted into ``tally``.
    ``next_ready``: see :meth:`Pipeline.process_stream`."""
    def stream(frames: Iterator[Frame], deliver: Deliver) -> Iterator[None]:
        def drawn(rendered: RenderedFrame) -> None:
            deliver(rendered.index, rendered.timestamp_s, rendered.image)

        for rendered in pipeline.process_stream(frames, next_ready=next_ready, on_drawn=drawn):
            tally.count(rendered.has_face, rendered.detected, rendered.stage_ms)
            yield

    return stream


def run_frames(frames: Iterator[Frame], stream: Stream, outputs: Outputs,
               on_frame: Callable[[], None] | None = None) -> int:
    """Every frame of ``frames`` through ``stream`` to ``outputs``; the number of frames through.

    ``on_frame`` is called after each. The stream is closed before this
    returns or raises, so a frame still being drawn is delivered first.
    """
    count = 0
    with closing(stream(frames, outputs.deliver)) as processed:
        for _ in processed:
            count += 1
            if on_frame is not None:
                on_frame()
    return count
