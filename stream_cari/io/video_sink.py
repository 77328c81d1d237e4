"""H.264 video as a frame sink: x264 through PyAV, each frame at its input's time, the input's sound copied in.

The file is written under a temporary name and published whole
(:class:`~stream_cari.io.sink_base.FileSink`). The encoder's settings are
chosen for two cores shared with tracking and software rendering: see
:data:`VIDEO_PRESET`, :data:`PIPELINE_CORES` and :data:`VIDEO_TUNE`.
"""

from __future__ import annotations

import logging
import math
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np

from stream_cari.errors import OutputError
from stream_cari.io.clock import RestartingClock
from stream_cari.io.sink_base import FileSink, check_frame
from stream_cari.threads import usable_cores

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = {".mp4", ".mkv", ".mov"}
VIDEO_CODEC = "libx264"
VIDEO_PIXEL_FORMAT = "yuv420p"
#: x264 quality (constant rate factor): 18 is visually lossless, keeping
#: landmark overlays crisp.
VIDEO_CRF = "18"
#: x264 speed preset. The encoder shares two cores with tracking and software rendering, and on a
#: saturated machine every millisecond it takes is one the frames wait for. "ultrafast" (adaptive
#: quantisation already off) takes about half the CPU of "superfast", for files about twice as large
#: that look the same, and gives more frames a second (README, Speed).
VIDEO_PRESET = "ultrafast"
#: Cores the pipeline keeps busy (tracking on the caller's thread, drawing on the GL thread): x264's
#: threads get the others, one at least. On two cores a single thread beside them gives more frames
#: a second than x264's own choice of three, which compete with them for the cores (README, Speed).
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
    """How many threads x264 gets: the cores this process may use (:func:`~stream_cari.threads.usable_cores`),
    less :data:`PIPELINE_CORES`; 1 at least."""
    return max(1, usable_cores() - PIPELINE_CORES)


def container_format(path: Path) -> str:
    """FFmpeg's muxer for a video output's suffix (one of :data:`VIDEO_SUFFIXES`)."""
    return {".mp4": "mp4", ".mov": "mov", ".mkv": "matroska"}[Path(path).suffix.lower()]


def muxer_options(container_format: str) -> dict[str, str]:
    """MP4 and MOV with their index (``moov``) before the frames: a browser or a streaming server can
    start playing before the whole file has come (the muxer moves it there when the file is closed).
    A player reads Matroska's clusters in order without waiting for its index at the end."""
    return {"movflags": "+faststart"} if container_format in ("mp4", "mov") else {}


class SoundTrack:
    """The first audio stream of a media file, copied into an output being muxed.

    Copied as it is where the output's container can carry its codec
    (:data:`COPYABLE_AUDIO`), else re-encoded to AAC. Muxed after the video:
    MP4, MKV and MOV do not need interleaving.

    Parameters
    ----------
    container : av.container.OutputContainer
        The output, before its first packet.
    audio_from : Path, optional
        The media file whose sound is copied (None, or one without sound:
        nothing is).
    output_path : Path
        The output's name, for messages.
    """

    def __init__(self, container, audio_from: Path | None, output_path: Path) -> None:
        self._container = container
        self.audio_from = audio_from
        self._output_path = output_path
        self._source = self._in = self._out = None
        self._declared = False

    def declare(self) -> None:
        """Declare the output's audio stream, once: FFmpeg needs every stream before the first packet."""
        if self._declared:
            return
        self._declared = True
        if self.audio_from is None:
            return
        try:
            self._source = av.open(str(self.audio_from))
        except (av.FFmpegError, OSError) as exc:
            raise OutputError(f"output {self._output_path}: cannot read the sound of {self.audio_from} "
                              f"({exc})") from exc
        if not self._source.streams.audio:
            self._source.close()
            self._source = None
            return
        # The one a player plays, as FFmpeg picks it.
        self._in = self._source.streams.best("audio")
        if self._in.codec_context.codec.id in _COPYABLE_AUDIO_IDS:
            self._out = self._container.add_stream_from_template(self._in)
        else:
            self._out = self._container.add_stream("aac", rate=self._in.codec_context.sample_rate)

    def copy(self, origin_s: float, end_s: float) -> None:
        """Mux the sound shown from ``origin_s`` (the input's clock: the output's time 0) up to ``end_s``
        (seconds after the origin; ``math.inf`` for all of it).

        Each sound stays with its picture when ``origin_s`` is the first
        frame's input time. Sound from before it gets negative times: MP4 and
        MOV skip it by an edit list, Matroska starts both streams that much
        later.
        """
        if self._out is None:
            return
        if self._in.codec_context.codec.id in _COPYABLE_AUDIO_IDS:
            # On the clock the video's frames were given (the source carries it across restarts).
            clock, time_base, last_dts = RestartingClock(), self._in.time_base, None
            for packet in self._source.demux(self._in):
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
                packet.stream = self._out
                self._container.mux(packet)
            return
        rate = self._in.codec_context.sample_rate
        resampler = av.AudioResampler(format="fltp", layout=self._in.codec_context.layout, rate=rate)
        # In samples from the first frame, counted on from the input's first sound.
        next_pts: int | None = None
        for frame in self._source.decode(self._in):
            if next_pts is None:
                next_pts = round(((float(frame.time) if frame.time is not None else 0.0) - origin_s) * rate)
            if next_pts / rate >= end_s:
                break
            for converted in resampler.resample(frame):
                converted.pts, converted.time_base = next_pts, Fraction(1, rate)
                next_pts += converted.samples
                for packet in self._out.encode(converted):
                    self._container.mux(packet)
        for packet in self._out.encode(None):
            self._container.mux(packet)

    def close(self) -> None:
        if self._source is not None:
            self._source.close()


class VideoFileSink(FileSink):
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
        super().__init__(path, size, Path(path).suffix)
        try:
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
            self._container = av.open(str(self.temp_path), mode="w", format=self._format(),
                                      options=muxer_options(self._format()))
            self._sound = SoundTrack(self._container, audio_from, self.path)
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
        except BaseException:
            # Interrupted (Ctrl-C, SIGTERM) while the encoder starts: the temporary file goes too.
            self._discard()
            raise

    def _format(self) -> str:
        return container_format(self.path)

    def write(self, image: np.ndarray, timestamp_s: float | None = None) -> None:
        """Append one BGR uint8 frame of the sink's size, shown at ``timestamp_s`` (seconds, the input's clock).

        A timestamp not after the last frame's (a container's repeated stamp)
        is moved one tick on: every frame is kept.
        """
        check_frame(image, self.size)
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
        # OpenCV's BT.601 conversion is faster than swscale's.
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
        """Declare the output's audio stream at the first frame, not on opening: opening the input again
        for its sound takes a while (FFmpeg probes its streams), which a
        :class:`~stream_cari.io.background_sink.BackgroundSink` spends on its own thread, beside the
        first frame's tracking, instead of before it."""
        self._sound.declare()

    def _copy_audio(self) -> None:
        """The sound from the first frame's time on, to the last frame's end where it ends with the picture."""
        origin_s = self._first_timestamp_s or 0.0
        # Seconds after the first frame where the sound stops: the last frame's end.
        end_s = (self._next_pts - 1) * VIDEO_TIME_BASE + 1.0 / self.fps if self.sound_ends_with_picture else math.inf
        self._sound.copy(origin_s, end_s)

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
            self._sound.close()
        self._container.close()

    def _abort_writer(self) -> None:
        self._sound.close()
        try:
            self._container.close()
        except (av.FFmpegError, OSError) as exc:
            log.debug("closing an aborted video: %s", exc)
