"""A batch driven through an engine: what ``stream-cari batch`` runs, and its report.

:func:`run_batch` skips the clips whose outputs are up to date, plans the
rest as tasks (:func:`~stream_cari.batch_segments.plan_tasks`: a clip each,
or its segments), hands them to an engine
(:mod:`stream_cari.batch_engines`) and gathers each clip's result into a
:class:`BatchReport`, showing a :class:`BatchProgress` as frames are done.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from stream_cari.batch import (STATUSES, BatchClip, BatchOptions, ClipResult, Engine, FrameCounts, up_to_date)
from stream_cari.batch_segments import plan_tasks


@dataclass
class BatchReport:
    """The whole batch: each clip's result in the input's order, the engine, the time it took."""

    engine: str
    workers: int
    address: str | None = None
    results: list[ClipResult] = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def failed(self) -> list[ClipResult]:
        return [result for result in self.results if result.status == "failed"]

    def summary(self) -> dict:
        """JSON-ready: per clip, the totals, the engine and its workers."""
        clips = [result.as_json() for result in sorted(self.results, key=lambda result: result.clip.index)]
        frames_in = sum(clip["frames_in"] for clip in clips)
        totals = {"clips": len(clips), **{status: sum(clip["status"] == status for clip in clips) for status in STATUSES},
                  "frames_in": frames_in, "frames_out": sum(clip["frames_out"] for clip in clips),
                  "frames_with_face": sum(clip["frames_with_face"] for clip in clips),
                  "fps": frames_in / self.wall_s if self.wall_s > 0 else 0.0, "wall_s": self.wall_s}
        return {"engine": self.engine, "workers": self.workers, "address": self.address, "clips": clips,
                "totals": totals}


@dataclass
class BatchProgress:
    """What the batch has done so far, for a progress display.

    ``video_s_done`` counts the seconds of video processed (running clips
    in proportion to their frames), ``video_s_total`` those of every clip
    to run: their ratio to the time taken gives the time left.
    """

    clips_total: int
    clips_ended: int = 0
    frames_done: int = 0
    video_s_done: float = 0.0
    video_s_total: float = 0.0
    elapsed_s: float = 0.0

    @property
    def fps(self) -> float:
        """Frames a second, summed over the workers."""
        return self.frames_done / self.elapsed_s if self.elapsed_s > 0 else 0.0

    @property
    def seconds_left(self) -> float | None:
        if self.video_s_done <= 0 or self.elapsed_s <= 0:
            return None
        return max(0.0, self.video_s_total - self.video_s_done) * self.elapsed_s / self.video_s_done


def run_batch(clips: list[BatchClip], options: BatchOptions, engine: Engine,
              on_progress: Callable[[BatchProgress], None] | None = None,
              on_result: Callable[[ClipResult], None] | None = None) -> BatchReport:
    """Every clip of ``clips`` through ``engine``, skipping those whose output is up to date.

    A clip that fails (its input, a worker that dies) fails alone: the rest
    go on and the report lists it with its error. The longest clips start
    first, and a clip much longer than a worker's share is processed as
    segments at once (:mod:`stream_cari.batch_segments`), so that no worker
    is left waiting on one long clip at the end.

    Parameters
    ----------
    clips : list of BatchClip
        From :func:`~stream_cari.batch.find_clips`.
    options : BatchOptions
    engine : Engine
    on_progress : callable, optional
        Called with a :class:`BatchProgress` as frames are done.
    on_result : callable, optional
        Called with each clip's :class:`ClipResult` as it ends (skipped ones
        first).

    Returns
    -------
    BatchReport
        Interrupted (Ctrl-C), it is not returned: the clips still running
        drop their outputs and :class:`KeyboardInterrupt` goes on.
    """
    started = time.perf_counter()
    report = BatchReport(engine=engine.name, workers=engine.workers, address=engine.address)

    def ended(result: ClipResult) -> None:
        report.results.append(result)
        if on_result is not None:
            on_result(result)

    to_run = []
    for clip in clips:
        if up_to_date(clip, options):
            ended(ClipResult(clip, "skipped"))
        else:
            to_run.append(clip)
    tasks, splits, refused = plan_tasks(to_run, options, engine.workers)
    for result in refused:
        ended(result)
    progress = BatchProgress(clips_total=len(clips), clips_ended=len(report.results),
                             video_s_total=sum(task.video_s for task in tasks))
    by_index = {task.index: task for task in tasks}
    ended_frames, ended_video_s = 0, 0.0
    # The running tasks' frame counts as the engine last gave them.
    running: FrameCounts = {}

    def show(counts: FrameCounts | None = None) -> None:
        if counts is not None:
            running.clear()
            running.update(counts)
        if on_progress is None:
            return
        progress.elapsed_s = time.perf_counter() - started
        progress.frames_done = ended_frames + sum(done for done, _ in running.values())
        progress.video_s_done = ended_video_s + sum(
            by_index[index].video_s * min(1.0, done / expected)
            for index, (done, expected) in running.items() if expected)
        on_progress(progress)

    results = engine.run(tasks, show)
    try:
        for result in results:
            running.pop(result.task.index, None)
            ended_frames += (result.report or {}).get("frames_in", 0)
            ended_video_s += result.task.video_s
            if result.task.segment is None:
                clip_result = ClipResult(result.task.clip, result.status, result.report, result.error, result.wall_s)
            else:
                clip_result = splits[result.task.clip.index].add(result)
            if clip_result is not None:
                progress.clips_ended += 1
                ended(clip_result)
            show()
    finally:
        results.close()
        for split in splits.values():
            split.abandon()
    report.wall_s = time.perf_counter() - started
    return report
