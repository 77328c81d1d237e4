"""Frame sinks: H.264 video file with the input's audio, PNG sequence, single image.

Every sink is an :class:`~stream_cari.io.atomic.AtomicOutput`: it writes under
a temporary name beside the output and renames it into place only when
closed successfully (or published with the command's other outputs);
:meth:`abort` (or an exception inside the ``with`` block) removes the
temporary file, so nothing half-written is ever left under the output's name.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import shutil
import tempfile
import threading
import time
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np

from stream_cari.errors import OutputError
from stream_cari.io.atomic import (FRAME_FOLDER_RECORD, FRAME_NAME, AtomicOutput, PublishedOnExit,
                                   frame_folder_frames, frame_folder_record, temp_prefix)
from stream_cari.io.clock import RestartingClock
from stream_cari.timings import Timings

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = {".mp4", ".mkv", ".mov"}
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp"}
VIDEO_CODEC = "libx264"
VIDEO_PIXEL_FORMAT = "yuv420p"
#: x264 quality (constant rate factor): 18 is visually lossless, keeping
#: landmark overlays crisp.
VIDEO_CRF = "18"
#: x264 speed preset. The encoder shares two cores with tracking and software rendering, and on a
#: saturated machine every millisecond it takes is one the frames wait for. "ultrafast" (adaptive
#: quantisation already off) took 2.75 ms of CPU per 640×480 frame against 4.76 for "superfast" with
#: aq-mode=0, for files about twice as large (2.7 against 1.2 Mbit/s on a caricature of the
#: astronaut clip) at a Y PSNR of 46.2 against 48.8 dB, no difference to see. Benched alternately:
#: liveportrait_d0 58.3–70.0 fps against 51.9–65.1, obama 55.3–62.2 against 48.3–58.7, astronaut
#: 74.8–79.3 against 69.6–76.7, each frame in the encoder 0.4–0.5 frames sooner.
VIDEO_PRESET = "ultrafast"
#: Cores the pipeline keeps busy (tracking on the caller's thread, drawing on the GL thread): x264's
#: threads get the others, one at least. On two cores a single thread beside them gave more frames
#: a second than x264's own choice of three, sharing the cores, benched alternately at 640×480:
#: astronaut 80.1–84.5 fps against 74.3–75.8, liveportrait_d3 78.4–85.7 against 74.5–78.8,
#: obama 70.9–74.9 against 69.8–72.6, with each frame in the encoder 0.1–0.4 frames sooner.
#: `process` at 1920×1080 gave 22.2–23.5 fps against 23.5–24.4.
PIPELINE_CORES = 2
#: x264's tuning: none of the frames it holds back for lookahead or frame threads, so each frame's
#: packet comes out of the write that hands it in (a frame later without), for the same file, bit
#: rate and quality at this preset. Slices, not frames, share more than one thread.
VIDEO_TUNE = "zerolatency"
#: Time base of the video's timestamps: MPEG's 90 kHz clock holds the common frame rates' steps
#: (1/25, 1001/30000 s, a phone's 1/600 ticks) exactly, so a variable-rate input keeps its timing.
VIDEO_TIME_BASE = Fraction(1, 90000)
#: Audio codecs MP4/MKV/MOV can carry as they are; others are re-encoded to AAC.
COPYABLE_AUDIO = {"aac", "mp3", "opus", "alac", "ac3", "eac3", "flac"}
#: The same by codec id: the decoder reading a stream may have a name of its own (mp3's is "mp3float").
_COPYABLE_AUDIO_IDS = frozenset(av.codec.Codec(name, "r").id for name in COPYABLE_AUDIO)


def encoder_threads() -> int:
    """How many threads x264 gets: the cores this process may run on, less :data:`PIPELINE_CORES`; 1 at least."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, usable - PIPELINE_CORES)


def _check_frame(image: np.ndarray, size: tuple[int, int]) -> None:
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be uint8 (H, W, 3) BGR, got {image.dtype} {image.shape}")
    if (image.shape[1], image.shape[0]) != size:
        raise ValueError(f"image must be {size[0]}x{size[1]}, got {image.shape[1]}x{image.shape[0]}")


class JsonListFile(AtomicOutput):
    """A JSON object whose last member is a list, written one item at a time.

    A landmark job's records took 115 KB a frame as Python objects: kept for
    the end, an hour of 30 fps video would hold 12 GB. The text is what
    ``json.dumps`` of the whole object gives, member order included.

    Parameters
    ----------
    path : Path
    head : dict
        The members before the list, JSON-ready.
    list_name : str
        The list's member name.
    """

    def __init__(self, path: Path, head: dict, list_name: str) -> None:
        super().__init__(path, ".part")
        self._file = None
        try:
            self._file = open(self.temp_path, "w", encoding="utf-8")
            self._file.write(json.dumps(head)[:-1] + (", " if head else "") + json.dumps(list_name) + ": [")
        except OSError as exc:
            self._discard()
            raise OutputError(f"output {self.path}: could not be written ({exc})") from exc

    def write(self, item: dict) -> None:
        """Append one JSON-ready item to the list."""
        try:
            self._file.write((", " if self.frames_written else "") + json.dumps(item))
        except OSError as exc:
            raise OutputError(f"output {self.path}: could not be written ({exc})") from exc
        self.frames_written += 1

    def _finish(self) -> None:
        self._file.write("]}")
        self._file.close()

    def _discard(self) -> None:
        if self._file is not None:
            self._file.close()
        super()._discard()


class VideoFileSink(AtomicOutput):
    """H.264 video through PyAV, each frame at its input's time, audio copied through.

    A frame written with a timestamp is shown at that time after the first
    frame's, so a variable-rate input (a phone's, slower in low light) stays
    in step with its copied sound, and a live recording that dropped frames
    still plays in real time; without one, frames follow each other at
    ``fps``.

    Parameters
    ----------
    path : Path
        ``.mp4``, ``.mkv`` or ``.mov``.
    size : (int, int)
        Frame width and height. H.264 in 4:2:0 needs even sizes: an odd edge
        is padded by repeating the last row or column.
    fps : float
    audio_from : Path, optional
        A media file whose first audio stream is copied into the output
        (re-encoded to AAC when the container cannot carry its codec).
    sound_ends_with_picture : bool
        Copy the sound only up to the end of the last frame written (a job
        stopped after its first frames), not to the end of ``audio_from``.
    """

    def __init__(self, path: Path, size: tuple[int, int], fps: float,
                 audio_from: Path | None = None, sound_ends_with_picture: bool = False) -> None:
        if Path(path).suffix.lower() not in VIDEO_SUFFIXES:
            raise OutputError(f"output {path}: video outputs must end in {', '.join(sorted(VIDEO_SUFFIXES))}")
        if fps <= 0:
            raise OutputError(f"output {path}: frame rate must be > 0, got {fps}")
        super().__init__(path, Path(path).suffix)
        self.size = tuple(size)
        self.fps = fps
        self.audio_from = audio_from
        self.sound_ends_with_picture = sound_ends_with_picture
        self._pad = (self.size[0] % 2, self.size[1] % 2)
        # Every frame is converted into this one buffer, then copied into the planes of one frame
        # handed to the encoder each time: x264 copies the picture before encode() returns, so no
        # frame's planes (460 KB at 640×480, mapped afresh by each new frame) are allocated per frame.
        width, height = self.size[0] + self._pad[0], self.size[1] + self._pad[1]
        self._yuv = np.empty((height * 3 // 2, width), np.uint8)
        # I420 as OpenCV writes it: the Y rows, then U and V at half the size each, one after the other.
        chroma = self._yuv[height:].reshape(2, height // 2, width // 2)
        self._yuv_planes = (self._yuv[:height], chroma[0], chroma[1])
        self._frame = av.VideoFrame(width, height, VIDEO_PIXEL_FORMAT)
        self._first_timestamp_s: float | None = None
        self._next_pts = 0
        self._audio_source = self._audio_in = self._audio_out = None
        self._audio_declared = False
        try:
            self._container = av.open(str(self.temp_path), mode="w", format=self._format())
            rate = Fraction(fps).limit_denominator(1001)
            self._video = self._container.add_stream(VIDEO_CODEC, rate=rate)
            self._video.width, self._video.height = width, height
            self._video.pix_fmt = VIDEO_PIXEL_FORMAT
            self._video.options = {"crf": VIDEO_CRF, "preset": VIDEO_PRESET, "tune": VIDEO_TUNE,
                                   "threads": str(encoder_threads())}
            self._video.codec_context.time_base = VIDEO_TIME_BASE
        except (av.FFmpegError, OSError) as exc:
            self._discard()
            raise OutputError(f"output {path}: cannot start the video encoder ({exc})") from exc

    def _format(self) -> str:
        return {".mp4": "mp4", ".mov": "mov", ".mkv": "matroska"}[self.path.suffix.lower()]

    def write(self, image: np.ndarray, timestamp_s: float | None = None) -> None:
        """Append one BGR uint8 frame of the sink's size, shown at ``timestamp_s`` (seconds, the input's clock).

        A timestamp not after the last frame's (a container's repeated stamp)
        is moved one tick on: every frame is kept.
        """
        _check_frame(image, self.size)
        if timestamp_s is None:
            seconds = self.frames_written / self.fps
        else:
            if not math.isfinite(timestamp_s):
                raise ValueError(f"timestamp_s must be a finite number of seconds, got {timestamp_s}")
            if self._first_timestamp_s is None:
                self._first_timestamp_s = timestamp_s
            seconds = timestamp_s - self._first_timestamp_s
        if any(self._pad):
            image = cv2.copyMakeBorder(image, 0, self._pad[1], 0, self._pad[0], cv2.BORDER_REPLICATE)
        # OpenCV's BT.601 conversion is about a millisecond faster per 640×480 frame than swscale's.
        cv2.cvtColor(image, cv2.COLOR_BGR2YUV_I420, dst=self._yuv)
        frame = self._frame_holding(self._yuv_planes)
        frame.pts = max(round(seconds / VIDEO_TIME_BASE), self._next_pts)
        frame.time_base = VIDEO_TIME_BASE
        self._next_pts = frame.pts + 1
        self._declare_audio_stream()
        try:
            for packet in self._video.encode(frame):
                self._container.mux(packet)
        except (av.FFmpegError, OSError) as exc:
            raise OutputError(f"output {self.path}: encoding failed ({exc})") from exc
        self.frames_written += 1

    def _frame_holding(self, planes: tuple[np.ndarray, ...]) -> av.VideoFrame:
        """The encoder's frame with ``planes`` (Y, U, V, uint8, each of its plane's size) copied in."""
        frame = self._frame
        # Should the encoder still hold the last picture's buffer, this gives the frame a new one.
        frame.make_writable()
        for plane, rows in zip(frame.planes, planes):
            np.frombuffer(plane, np.uint8).reshape(plane.height, plane.line_size)[:, :plane.width] = rows
        return frame

    def _declare_audio_stream(self) -> None:
        """Declare the output's audio stream, once: FFmpeg needs every stream before the first packet.

        Done at the first frame, not on opening: opening the input again for
        its sound takes 11 ms (FFmpeg probes its streams, obama.mp4), which a
        :class:`BackgroundSink` spends on its own thread, beside the first
        frame's tracking, instead of before it.
        """
        if self._audio_declared:
            return
        self._audio_declared = True
        if self.audio_from is None:
            return
        try:
            self._audio_source = av.open(str(self.audio_from))
        except (av.FFmpegError, OSError) as exc:
            raise OutputError(f"output {self.path}: cannot read the sound of {self.audio_from} ({exc})") from exc
        if not self._audio_source.streams.audio:
            self._audio_source.close()
            self._audio_source = None
            return
        # The one a player plays, as FFmpeg picks it.
        self._audio_in = self._audio_source.streams.best("audio")
        if self._audio_in.codec_context.codec.id in _COPYABLE_AUDIO_IDS:
            self._audio_out = self._container.add_stream_from_template(self._audio_in)
        else:
            self._audio_out = self._container.add_stream("aac", rate=self._audio_in.codec_context.sample_rate)

    def _copy_audio(self) -> None:
        """Mux the audio after the video: MP4, MKV and MOV do not need interleaving.

        The video's first frame is shown at 0, whatever its input time was:
        the sound is moved by as much, so each sound stays with its picture.
        Sound from before the first frame gets negative times: MP4 and MOV
        skip it by an edit list, Matroska starts both streams that much later.
        """
        if self._audio_out is None:
            return
        origin_s = self._first_timestamp_s or 0.0
        # Seconds after the first frame where the sound stops: the last frame's end.
        end_s = (self._next_pts - 1) * VIDEO_TIME_BASE + 1.0 / self.fps if self.sound_ends_with_picture else math.inf
        if self._audio_in.codec_context.codec.id in _COPYABLE_AUDIO_IDS:
            # On the clock the video's frames were given (the source carries it across restarts).
            clock, time_base, last_dts = RestartingClock(), self._audio_in.time_base, None
            for packet in self._audio_source.demux(self._audio_in):
                if packet.dts is None:
                    continue
                step_s = float((packet.duration or 0) * time_base)
                dts = round((clock(float(packet.dts * time_base), step_s) - origin_s) / time_base)
                if dts * time_base >= end_s:
                    break
                if last_dts is not None and dts <= last_dts:
                    continue  # a repeated packet: the container takes no step back
                if packet.pts is not None:
                    packet.pts += dts - packet.dts
                packet.dts, last_dts = dts, dts
                packet.stream = self._audio_out
                self._container.mux(packet)
            return
        rate = self._audio_in.codec_context.sample_rate
        resampler = av.AudioResampler(format="fltp", layout=self._audio_in.codec_context.layout, rate=rate)
        # In samples from the first frame, counted on from the input's first sound.
        next_pts: int | None = None
        for frame in self._audio_source.decode(self._audio_in):
            if next_pts is None:
                next_pts = round(((float(frame.time) if frame.time is not None else 0.0) - origin_s) * rate)
            if next_pts / rate >= end_s:
                break
            for converted in resampler.resample(frame):
                converted.pts, converted.time_base = next_pts, Fraction(1, rate)
                next_pts += converted.samples
                for packet in self._audio_out.encode(converted):
                    self._container.mux(packet)
        for packet in self._audio_out.encode(None):
            self._container.mux(packet)

    def _close_audio_source(self) -> None:
        if self._audio_source is not None:
            self._audio_source.close()

    def _finish(self) -> None:
        self._declare_audio_stream()
        try:
            for packet in self._video.encode(None):
                self._container.mux(packet)
            self._copy_audio()
        except av.FFmpegError as exc:
            self._container.close()
            raise OSError(str(exc)) from exc
        finally:
            self._close_audio_source()
        self._container.close()

    def _abort_writer(self) -> None:
        self._close_audio_source()
        try:
            self._container.close()
        except (av.FFmpegError, OSError) as exc:
            log.debug("closing an aborted video: %s", exc)


class ImageFileSink(AtomicOutput):
    """One picture (the first frame written; a second write is an error)."""

    def __init__(self, path: Path, size: tuple[int, int]) -> None:
        if Path(path).suffix.lower() not in IMAGE_SUFFIXES:
            raise OutputError(f"output {path}: image outputs must end in {', '.join(sorted(IMAGE_SUFFIXES))}")
        super().__init__(path, Path(path).suffix)
        self.size = tuple(size)

    def write(self, image: np.ndarray, timestamp_s: float | None = None) -> None:
        """Write the one BGR uint8 frame (a picture has no time: ``timestamp_s`` is not kept)."""
        _check_frame(image, self.size)
        if self.frames_written:
            raise OutputError(f"output {self.path}: a single image cannot hold a second frame")
        ok, encoded = cv2.imencode(self.path.suffix.lower(), image)
        if not ok:
            raise OutputError(f"output {self.path}: image encoding failed")
        try:
            self.temp_path.write_bytes(encoded.tobytes())
        except OSError as exc:
            raise OutputError(f"output {self.path}: could not be written ({exc})") from exc
        self.frames_written = 1

    def _finish(self) -> None:
        if not self.frames_written:
            raise OutputError(f"output {self.path}: no frame was written")


class PngSequenceSink(AtomicOutput):
    """Numbered PNG files ``frame_000000.png …`` in a folder, which appears whole on close.

    The frames go into a new folder beside the output, with a record of
    them (:data:`~stream_cari.io.atomic.FRAME_FOLDER_RECORD`), renamed into
    place when complete. A folder already under the name is replaced only
    when ``replace`` allows it and it still holds nothing but the frames of
    an earlier run, as its own record lists them
    (:func:`~stream_cari.io.atomic.frame_folder_frames`); anything else
    there is an :class:`OutputError` and is left as it is.
    """

    def __init__(self, folder: Path, size: tuple[int, int], replace: bool = False) -> None:
        folder = Path(folder)
        if folder.exists() and not folder.is_dir():
            raise OutputError(f"output {folder}: exists and is not a folder; a folder of frames needs a new name")
        super().__init__(folder, folder=True)
        self.size = tuple(size)
        self.replace = replace

    def write(self, image: np.ndarray, timestamp_s: float | None = None) -> None:
        """Write the next BGR uint8 frame as a numbered PNG (``timestamp_s`` is not kept: the numbers order them)."""
        _check_frame(image, self.size)
        target = self.temp_path / FRAME_NAME.format(self.frames_written)
        # Encoded in memory and written here: libpng writing the file itself prints its own errors.
        ok, encoded = cv2.imencode(".png", image)
        if not ok:
            raise OutputError(f"output {self.path}: could not encode {target.name}")
        try:
            target.write_bytes(encoded.tobytes())
        except OSError as exc:
            raise OutputError(f"output {self.path}: could not write {target.name} ({exc})") from exc
        self.frames_written += 1

    def _finish(self) -> None:
        (self.temp_path / FRAME_FOLDER_RECORD).write_bytes(frame_folder_record(self.frames_written))

    def _rename_into_place(self) -> None:
        if not os.path.lexists(self.target):
            os.rename(self.temp_path, self.target)
            return
        if not self.replace or frame_folder_frames(self.target) is None:
            raise OutputError(f"output {self.path}: a folder appeared under its name while the frames were "
                              f"written; it was left as it is")
        # The earlier frames move aside into an empty folder of their own (a rename onto an empty
        # folder replaces it), the new ones take their place, and only then are the earlier removed.
        earlier = Path(tempfile.mkdtemp(prefix=temp_prefix(self.target.name) + "replaced.",
                                        dir=self.target.parent))
        os.replace(self.target, earlier)
        try:
            os.rename(self.temp_path, self.target)
        except OSError:
            os.rename(earlier, self.target)
            raise
        shutil.rmtree(earlier, ignore_errors=True)


#: Frames a :class:`BackgroundSink` holds before ``write`` waits: enough to ride out an encoder
#: hiccup (a keyframe, a slow disk), few enough to keep memory small.
BACKGROUND_QUEUE_FRAMES = 4


class BackgroundSink(PublishedOnExit):
    """A sink written from a thread of its own, so encoding overlaps the next frames' work.

    ``write`` checks the frame and queues it; when ``BACKGROUND_QUEUE_FRAMES``
    are waiting it waits too, so no frame is ever dropped. PyAV and OpenCV
    release the GIL while they convert and encode, so the encoder runs on the
    second core meanwhile. An error in the writer (a full disk) is raised by
    the next ``write`` or by ``close``, and the output is discarded as the
    wrapped sink's ``abort`` does.

    Parameters
    ----------
    sink
        Any sink of :func:`open_sink`; this object owns it from now on.

    Attributes
    ----------
    write_ms : Timings
        Milliseconds each frame took in the wrapped sink's ``write``.
    latency_ms : Timings
        Milliseconds from each frame's ``latency_from`` (see :meth:`write`) to
        the end of its write, for the frames given one.
    """

    def __init__(self, sink) -> None:
        self.sink = sink
        self.path = sink.path
        self.write_ms = Timings()
        self.latency_ms = Timings()
        self._queue: queue.Queue[tuple[np.ndarray, float | None, float | None] | None] = queue.Queue(
            maxsize=BACKGROUND_QUEUE_FRAMES)
        self._error: BaseException | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="stream-cari-writer", daemon=True)
        self._thread.start()

    @property
    def frames_written(self) -> int:
        return self.sink.frames_written

    def _run(self) -> None:
        # At the caller's priority: see stream_cari/threads.py for why the encoder is not lowered.
        while (item := self._queue.get()) is not None:
            if self._error is not None:
                continue
            image, timestamp_s, latency_from = item
            start = time.perf_counter()
            try:
                self.sink.write(image, timestamp_s)
            except BaseException as exc:  # handed to the caller's thread by write() or close()
                self._error = exc
            written = time.perf_counter()
            self.write_ms.add((written - start) * 1e3)
            if latency_from is not None:
                self.latency_ms.add((written - latency_from) * 1e3)

    def _raise_error(self) -> None:
        if self._error is not None:
            raise self._error

    def write(self, image: np.ndarray, timestamp_s: float | None = None, latency_from: float | None = None) -> None:
        """Queue one BGR uint8 frame of the sink's size (and its time, as the wrapped sink's ``write``
        takes it); the caller must not change the image afterwards. ``latency_from``, a
        ``time.perf_counter()`` (the frame's decoding), starts its count in ``latency_ms``."""
        self._raise_error()
        _check_frame(image, self.sink.size)
        self._queue.put((image, timestamp_s, latency_from))

    def _stop(self) -> None:
        self._queue.put(None)
        self._thread.join()

    def finish(self) -> None:
        """Write what is queued and complete the file under its temporary name (see :meth:`publish`)."""
        if self._closed:
            return
        self._closed = True
        self._stop()
        if self._error is not None:
            self.sink.abort()
            raise self._error
        self.sink.finish()

    def publish(self) -> None:
        """Finish the file if need be and move it to its name."""
        self.finish()
        self.sink.publish()

    def close(self) -> None:
        """Write what is queued, then finish the file and move it to its name."""
        self.publish()

    def abort(self) -> None:
        """Drop what is queued and the file; the output name is left untouched."""
        if not self._closed:
            self._closed = True
            while True:
                try:
                    self._queue.get_nowait()
                except queue.Empty:
                    break
            self._stop()
        self.sink.abort()


def check_sink_suffix(path: Path) -> None:
    """Refuse a name :func:`open_sink` has no sink for (checked before a job starts, as well as there).

    Raises
    ------
    OutputError
        Naming the suffix and the ones known.
    """
    suffix = Path(path).suffix.lower()
    if suffix and suffix not in VIDEO_SUFFIXES | IMAGE_SUFFIXES:
        raise OutputError(f"output {path}: unknown suffix {suffix!r} "
                          f"(video: {', '.join(sorted(VIDEO_SUFFIXES))}; image: .png, .jpg; "
                          f"no suffix: a folder of PNG frames)")


def is_folder_output(path: Path) -> bool:
    """Whether :func:`open_sink` writes ``path`` as a folder of PNG frames: a name without a suffix."""
    return not Path(path).suffix


def open_sink(path: Path, size: tuple[int, int], fps: float, audio_from: Path | None = None,
              single_frame: bool = False, sound_ends_with_picture: bool = False,
              replace_folder: bool = False) -> AtomicOutput:
    """The sink for an output path: by suffix a video or an image; no suffix, a PNG folder.

    ``audio_from`` and ``sound_ends_with_picture`` are for a video (:class:`VideoFileSink`),
    ``replace_folder`` for a folder (:class:`PngSequenceSink`).

    Raises
    ------
    OutputError
        Unknown suffix, unwritable folder, or an image output for several frames.
    """
    path = Path(path)
    check_sink_suffix(path)
    suffix = path.suffix.lower()
    if suffix in VIDEO_SUFFIXES:
        return VideoFileSink(path, size, fps, audio_from, sound_ends_with_picture)
    if suffix in IMAGE_SUFFIXES:
        if not single_frame:
            raise OutputError(f"output {path}: a single image cannot hold a video; "
                              f"use .mp4 or a folder name for a PNG sequence")
        return ImageFileSink(path, size)
    return PngSequenceSink(path, size, replace=replace_folder)
