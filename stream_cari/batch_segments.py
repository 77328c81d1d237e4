"""A long clip as segments processed at once: where to cut it, the face its segments share, their join.

A clip much longer than a worker's share of the batch would keep one worker
busy while the others wait at the end. :func:`plan_tasks` cuts such a clip
into segments of about half a worker's share (:data:`MIN_SEGMENT_S` at
least), fits the person's identity once over the whole clip
(:func:`clip_identity`) and gives every segment that identity and its
landmark detail to hold (:attr:`~stream_cari.config.FitConfig.held_identity`,
``held_detail``), so that each shows the same face. Once every segment of it is done, :class:`SplitClip` joins
their videos without re-encoding, the input's sound copied in once
(:class:`~stream_cari.io.video_join.JoinedVideo`), and records the output as
complete. Each segment starts its tracking and its kept texture afresh.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from itertools import count

import numpy as np

from stream_cari.batch import (BatchClip, BatchOptions, BatchTask, ClipResult, Segment, TaskResult, claim_output,
                               complete_output, give_up_output, part_path, remove_parts)
from stream_cari.config import FitConfig, SmoothingConfig
from stream_cari.errors import StreamCariError
from stream_cari.io.image_sources import IMAGE_SUFFIXES
from stream_cari.io.video_join import JoinedVideo
from stream_cari.io.video_source import VideoFileSource
from stream_cari.job_driver import for_stills
from stream_cari.pipeline import PipelineConfig
from stream_cari.stages import FitStage, LandmarkStage

#: The shortest segment, in seconds of video: each costs a worker's start (its interpreter, the
#: networks and the face model: about 2 s here, README "Benchmarks") and starts its tracking afresh,
#: and the clip's identity is fitted first (about 2.5 s): a minute keeps that within a few per cent.
MIN_SEGMENT_S = 60.0
#: Frames, spread over the whole clip, whose fits give the identity its segments hold.
IDENTITY_SAMPLES = 12


def segment_count(clip: BatchClip, share_s: float, options: BatchOptions) -> int:
    """How many segments ``clip`` is processed in (1: whole) when each worker's share of the batch is
    ``share_s`` seconds of video: a video longer than that share, in parts of half of it, none shorter
    than :data:`MIN_SEGMENT_S`. A batch limited to each clip's first frames, or told to keep clips
    whole, cuts none."""
    if (options.whole_clips or options.max_frames is not None or clip.input.suffix.lower() in IMAGE_SUFFIXES
            or clip.duration_s <= share_s or clip.duration_s < 2 * MIN_SEGMENT_S):
        return 1
    return max(2, min(int(clip.duration_s // MIN_SEGMENT_S), math.ceil(clip.duration_s / (share_s / 2))))


def clip_identity(clip: BatchClip, config: PipelineConfig,
                  samples: int = IDENTITY_SAMPLES) -> FitConfig | None:
    """The person's identity and landmark detail over a whole clip: the mean of the fits of ``samples``
    frames spread evenly over its span (:attr:`BatchClip.start_s`, :attr:`BatchClip.duration_s`), each
    fitted alone as ``photo`` fits a picture.

    Returns
    -------
    FitConfig or None
        ``config.fit`` holding them (``held_identity``: ICT's coefficients,
        standard deviations; ``held_detail``: 60 × 3, model cm); None when no
        sampled frame shows a face.

    Raises
    ------
    InputError
        The clip cannot be read or sought in.
    """
    landmarks = LandmarkStage(for_stills(config.tracking))
    fit = FitStage(config.fit, smoothing=SmoothingConfig(enabled=False))
    identities, details = [], []
    with VideoFileSource(clip.input) as source:
        for number in range(samples):
            source.segment(clip.start_s + clip.duration_s * (number + 0.5) / samples, math.inf)
            frame = next(iter(source), None)
            if frame is None:
                continue
            # Each sample is a photo of its own: nothing carries over from the last.
            landmarks.reset()
            fit.reset()
            face = landmarks(frame).face
            result = fit(face, accumulate=False) if face is not None else None
            if result:
                identities.append(result.identity)
                details.append(result.detail60)
    if not identities:
        return None
    return replace(config.fit, held_identity=tuple(float(value) for value in np.mean(identities, axis=0)),
                   held_detail=tuple(tuple(float(value) for value in row) for row in np.mean(details, axis=0)))


@dataclass
class SplitClip:
    """A clip processed as segments: their results gathered, then joined into the clip's output."""

    clip: BatchClip
    #: The manifest written when the clip was claimed (:func:`~stream_cari.batch.claim_output`).
    pending: dict
    segments: list[Segment]
    results: dict[int, TaskResult] = field(default_factory=dict)
    started: float = field(default_factory=time.perf_counter)
    ended: bool = False

    def add(self, result: TaskResult) -> ClipResult | None:
        """One segment's result; the clip's, joined or failed, once every segment has one."""
        self.results[result.task.segment.number] = result
        if len(self.results) < len(self.segments):
            return None
        ordered = [self.results[number] for number in range(len(self.segments))]
        unfinished = [result for result in ordered if result.status != "done"]
        try:
            if unfinished:
                give_up_output(self.clip)
                first = unfinished[0]
                error = None if first.error is None else (
                    f"segment {first.task.segment.number + 1} of {len(self.segments)}: {first.error}")
                return ClipResult(self.clip, "failed" if error else first.status, error=error, wall_s=self._wall_s())
            try:
                self._join([result.report for result in ordered])
            except Exception as exc:  # a join that fails fails its clip alone, as a worker's error does
                give_up_output(self.clip)
                message = str(exc) if isinstance(exc, StreamCariError) else f"joining its segments: {exc}"
                return ClipResult(self.clip, "failed", error=message, wall_s=self._wall_s())
            complete_output(self.clip, self.pending)
            self.ended = True
            return ClipResult(self.clip, "done", self._merged([result.report for result in ordered]),
                              wall_s=self._wall_s())
        finally:
            if self.ended or unfinished:
                self.ended = True
                remove_parts(self.clip.output)

    def abandon(self) -> None:
        """The batch stopped before every segment ended (Ctrl-C): drop what its segments wrote."""
        if not self.ended:
            self.ended = True
            remove_parts(self.clip.output)
            give_up_output(self.clip)

    def _join(self, reports: list[dict]) -> None:
        origin_s = reports[0]["first_timestamp_s"]
        offsets_s = [report["first_timestamp_s"] - origin_s for report in reports]
        with JoinedVideo(self.clip.output, [segment.part for segment in self.segments], offsets_s,
                         audio_from=self.clip.input, origin_s=origin_s):
            pass

    def _merged(self, reports: list[dict]) -> dict:
        """The clip's report from its segments': their counts summed, their warnings kept."""
        frames_in = sum(report["frames_in"] for report in reports)
        wall_s = self._wall_s()
        return {"frames_in": frames_in, "frames_out": sum(report["frames_out"] for report in reports),
                "frames_with_face": sum(report["frames_with_face"] for report in reports),
                "fps": frames_in / wall_s if wall_s > 0 else 0.0, "segments": len(reports),
                "warnings": [f"segment {number + 1}: {warning}" for number, report in enumerate(reports)
                             for warning in report["warnings"]]}

    def _wall_s(self) -> float:
        return time.perf_counter() - self.started


def plan_tasks(clips: list[BatchClip], options: BatchOptions,
               workers: int) -> tuple[list[BatchTask], dict[int, SplitClip], list[ClipResult]]:
    """The tasks that run ``clips`` on ``workers``: a task a clip, or a task a segment of a long one.

    Returns
    -------
    tasks : list of BatchTask
        Longest first.
    splits : dict
        By clip index, each clip cut into segments, to gather their results.
    refused : list of ClipResult
        Clips to cut that failed before any segment ran (an output no batch
        made stands under their name).
    """
    total_s = sum(clip.video_s for clip in clips)
    share_s = total_s / workers
    numbers = count()
    tasks, splits, refused = [], {}, []
    try:
        for clip in clips:
            parts = segment_count(clip, share_s, options) if workers > 1 else 1
            cut = _cut(clip, options, parts, numbers) if parts > 1 else None
            if isinstance(cut, ClipResult):
                refused.append(cut)
            elif cut is None:
                tasks.append(BatchTask(next(numbers), clip, options))
            else:
                splits[clip.index], segment_tasks = cut
                tasks.extend(segment_tasks)
    except BaseException:  # interrupted while fitting a clip's identity: the clips claimed so far go
        for split in splits.values():
            split.abandon()
        raise
    return sorted(tasks, key=lambda task: -task.video_s), splits, refused


def _cut(clip: BatchClip, options: BatchOptions, parts: int,
         numbers: Iterator[int]) -> tuple[SplitClip, list[BatchTask]] | ClipResult | None:
    """``clip`` claimed and cut into ``parts`` segments, their tasks numbered from ``numbers``; a failed
    result where its output cannot be claimed; None where it is processed whole (no sampled frame shows
    a face, or it cannot be sought in: its job says what is wrong)."""
    try:
        pending = claim_output(clip, options)
    except StreamCariError as exc:
        return ClipResult(clip, "failed", error=str(exc))
    try:
        held_fit = clip_identity(clip, options.config)
    except StreamCariError:
        held_fit = None
    except BaseException:
        give_up_output(clip)
        raise
    if held_fit is None:
        return None
    bounds = [clip.start_s + clip.duration_s * number / parts for number in range(parts)] + [math.inf]
    segments = [Segment(number, parts, bounds[number], bounds[number + 1], part_path(clip.output, number))
                for number in range(parts)]
    held = BatchOptions(config=replace(options.config, fit=held_fit))
    return SplitClip(clip, pending, segments), [BatchTask(next(numbers), clip, held, segment) for segment in segments]
