"""A video file as a frame source, decoded by PyAV (FFmpeg): frames as a player shows them.

Timestamps are the container's presentation times, kept monotonic and
carried on across a restart of its clock (:mod:`stream_cari.io.clock`).
Damaged frames are gone past and counted, and where the container can no
longer be read the frames end with the reason kept (``decode_error``).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import av
import cv2
import numpy as np

from stream_cari.errors import InputError
from stream_cari.io.clock import RestartingClock
from stream_cari.io.source_base import DEFAULT_IMAGE_FPS, SourceBase, check_frame_size, checked_size
from stream_cari.threads import core_share, lower_current_thread_priority, usable_cores
from stream_cari.types import Frame

log = logging.getLogger(__name__)

#: OpenCV's rotation for each number of counter-clockwise quarter turns (PyAV's ``VideoFrame.rotation``
#: is the display matrix's counter-clockwise angle).
UPRIGHT_ROTATIONS = {1: cv2.ROTATE_90_COUNTERCLOCKWISE, 2: cv2.ROTATE_180, 3: cv2.ROTATE_90_CLOCKWISE}


#: What a folder given to ``batch`` holds as videos (any file PyAV reads can be given by name).
VIDEO_INPUT_SUFFIXES = {".mp4", ".mov", ".mkv", ".avi", ".webm", ".m4v", ".mpg", ".mpeg", ".ts", ".wmv", ".flv",
                        ".3gp"}


def media_span_s(path: Path) -> tuple[float, float]:
    """Where a video file's picture starts and how long it lasts, in seconds, as its video stream says
    (the container's span where the stream does not: it may hold sound that outlasts the picture);
    (0, 0) where it does not say or cannot be read (opening it as a source then says why)."""
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                return 0.0, 0.0
            stream = container.streams.best("video")
            if stream.duration and stream.time_base:
                start = stream.start_time if stream.start_time is not None else 0
                return float(start * stream.time_base), float(stream.duration * stream.time_base)
            start_s = container.start_time / av.time_base if container.start_time is not None else 0.0
            return start_s, container.duration / av.time_base if container.duration else 0.0
    except (av.FFmpegError, OSError, UnicodeDecodeError):
        return 0.0, 0.0


def _scaling_interpolation(from_size: tuple[int, int], to_size: tuple[int, int]) -> str:
    """FFmpeg's interpolation for scaling a picture of ``from_size`` to ``to_size`` (width, height).

    Shrinking, area averaging does not alias; enlarging, plain bilinear
    interpolation (as OpenCV's resize) is FFmpeg's cheapest, and its
    "BILINEAR" filter blurs more.
    """
    shrinks = to_size[0] <= from_size[0] and to_size[1] <= from_size[1]
    return "AREA" if shrinks else "FAST_BILINEAR"


class VideoFileSource(SourceBase):
    """A video file decoded by PyAV (FFmpeg).

    Attributes
    ----------
    fps : float
        The video stream's average frame rate.
    size : (int, int)
        Width and height of the frames delivered: the stream's own, or what
        :meth:`scaled` set.
    frames_in_header : int
        What the container claims (0 when unknown).
    frames_decoded : int
        How many frames the iteration has produced so far; after a full pass,
        compare with ``frames_in_header`` to spot a damaged file.
    frames_skipped : int
        Damaged frames (packets the decoder refused) gone past: the frames
        before and after damage are all delivered, and a file that starts
        damaged starts at its first frame that decodes.
    decode_error : str or None
        Why the file could not be read on, where it stopped (a container
        that can no longer be demuxed); None when it was read to its end.
    duration_s : float or None
        How long the container says it lasts: a damaged file may end its
        frames well before (a Matroska file has no frame count to tell).
    audio_path : Path or None
        This file, when it has an audio stream (sinks copy it through).
    first_decode_s, first_frame_wait_s : float
        Seconds the first frame took to decode, and how many of them a caller
        waited for. It decodes from the opening on, beside whatever the
        caller does meanwhile (a pipeline's set-up); ``size``,
        :meth:`scaled` and the iteration wait for it.
    can_rewind : bool
        True: :meth:`rewind` starts it over (and raises where the file
        cannot seek, raw H.264).

    Frames come out as a player shows them: a phone's portrait video, stored
    sideways with a display rotation, is turned upright (and its ``size`` is
    the upright one), so the caricature is drawn on the person as they
    stand and the output plays the right way up without the rotation; a
    video of non-square pixels (a DV or DVD recording's 720 × 576 shown at
    16:9) is stretched to square ones at the width it is shown at, so the
    tracker and the fit see the face in its true proportions and the output
    plays as the input did.
    """

    can_rewind = True

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            self._container = av.open(str(self.path))
        except (av.FFmpegError, UnicodeDecodeError) as exc:
            raise InputError(f"input {self.path}: not a readable video ({exc})") from exc
        if not self._container.streams.video:
            self._container.close()
            raise InputError(f"input {self.path}: holds no video stream")
        # As FFmpeg picks: not a cover picture stored as a stream of its own ahead of the video.
        self._stream = self._container.streams.best("video")
        self._stream.thread_type = "AUTO"
        if core_share() is not None:  # one of several jobs on the machine: FFmpeg's own choice is a thread a core
            self._stream.codec_context.thread_count = usable_cores()
        rate = self._stream.average_rate or self._stream.guessed_rate
        self.fps = float(rate) if rate else DEFAULT_IMAGE_FPS
        codec = self._stream.codec_context
        if codec.width <= 0 or codec.height <= 0:
            self._container.close()
            raise InputError(f"input {self.path}: video stream has no picture size")
        try:
            check_frame_size(f"input {self.path}", (codec.width, codec.height))
        except InputError:
            self._container.close()
            raise
        self.frames_in_header = int(self._stream.frames or 0)
        # A pixel's width over its height, as the player stretches it.
        pixel_aspect = self._stream.sample_aspect_ratio
        self._pixel_aspect = float(pixel_aspect) if pixel_aspect and pixel_aspect > 0 else 1.0
        self.audio_path = self.path if self._container.streams.audio else None
        #: How long the file says it lasts, seconds (None when it does not say).
        self.duration_s = self._container.duration / av.time_base if self._container.duration else None
        self.frames_decoded = 0
        self.frames_skipped = 0
        self.decode_error: str | None = None
        # Where the frames end, on the input's clock (a segment's end; the file's own end otherwise).
        self._end_s = math.inf
        self._frames = self._decoded_frames()
        # Counts rewind() calls: an iteration started before one ends there.
        self._passes = 0
        self._first: av.VideoFrame | None = None
        #: Counter-clockwise quarter turns that put a stored frame upright (set with the first frame).
        self._quarter_turns = 0
        #: The first frame's picture size as stored: (width, height) before any turn.
        self._stored_size = (int(codec.width), int(codec.height))
        self._upright_size = self._size = self._stored_size
        # Picture sizes other than the first's met so far (each is told once).
        self._other_sizes: set[tuple[int, int]] = set()
        # Set by scaled() or for non-square pixels; None: frames at the stream's own size.
        self._interpolation: str | None = None
        # The first frame's display rotation, which comes with the frames and not with the stream,
        # decides the size of the frames delivered. It decodes beside the caller's next steps:
        # an edit list's hidden frames make it slow (the frames before a cut are decoded first).
        # The codec opens with it and starts FFmpeg's decoding threads, which are to run below
        # tracking and rendering (stream_cari.threads).
        opener = ThreadPoolExecutor(max_workers=1, initializer=lower_current_thread_priority)
        self._first_decoding: Future | None = opener.submit(self._decode_first_frame)
        opener.shutdown(wait=False)

    def _decode_first_frame(self) -> av.VideoFrame | None:
        started = time.perf_counter()
        frame = self._next_frame()
        self.first_decode_s = time.perf_counter() - started
        return frame

    def _await_first_frame(self) -> None:
        """Wait (once) for the first frame's decoding, and take the turn and size it sets."""
        if self._first_decoding is None:
            return
        waited_from = time.perf_counter()
        self._first = self._first_decoding.result()
        self._first_decoding = None
        self.first_frame_wait_s = time.perf_counter() - waited_from
        rotation = self._first.rotation if self._first is not None else 0
        self._quarter_turns = round(rotation / 90) % 4
        if rotation % 90:
            log.warning("input %s: display rotation %s° taken as %d°", self.path, rotation, self._quarter_turns * 90)
        if self._first is not None:
            self._stored_size = (self._first.width, self._first.height)
        width, height = self._stored_size
        shown_width = max(1, round(width * self._pixel_aspect))
        # The pixel aspect stretches the picture: a stream that claims 100:1 pixels is no picture to take.
        check_frame_size(f"input {self.path}", (shown_width, height))
        if shown_width != width:
            self._interpolation = _scaling_interpolation(self._stored_size, (shown_width, height))
        self._upright_size = self._size = self._turned((shown_width, height))

    def _turned(self, size: tuple[int, int]) -> tuple[int, int]:
        """``size`` (width, height) with the sides swapped when the frames are turned a quarter: upright
        from stored, and stored from upright (the swap is its own inverse)."""
        return (size[1], size[0]) if self._quarter_turns % 2 else size

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the frames delivered, once the first frame has decoded."""
        self._await_first_frame()
        return self._size

    def _decoded_frames(self) -> Iterator[av.VideoFrame]:
        """The stream's frames in display order, as ``container.decode`` gives them, with less work
        on the frames an edit list hides.

        A clip cut without re-encoding starts at the keyframe before the cut,
        and the frames up to the cut are decoded only to be dropped. Those no
        other frame refers to need not be decoded at all, which shortens the
        wait for the first shown frame. Only for H.264, where a frame marked non-reference is one no frame refers
        to; HEVC's sub-layer non-reference pictures may be referenced by
        higher sub-layers.

        A packet the decoder refuses (damage in the file) is gone past: the
        next frames that decode follow. ``frames_skipped`` counts the frames
        lost to damage: the refused packets, and at the end, when there were
        any, every shown packet that gave no frame (a frame that referred to
        a damaged one may be dropped as well). Without damage it stays 0, as
        some codecs pack two frames into a packet or none.
        """
        codec = self._stream.codec_context
        skips_hidden = codec.name == "h264"
        shown_packets = frames_out = refused = 0
        for packet in self._container.demux(self._stream):
            if skips_hidden:
                codec.skip_frame = "NONREF" if packet.is_discard else "DEFAULT"
            shown_packets += int(packet.size > 0 and not packet.is_discard)
            try:
                frames = packet.decode()
            except av.FFmpegError as exc:
                refused += 1
                self.frames_skipped += 1
                log.debug("input %s: a damaged frame skipped after %d frames: %s", self.path,
                          self.frames_decoded, exc)
                continue
            frames_out += len(frames)
            yield from frames
        if refused:
            self.frames_skipped = max(self.frames_skipped, shown_packets - frames_out)

    def _next_frame(self) -> av.VideoFrame | None:
        """The next decoded frame; None at the end, or where the container cannot be read on (``decode_error``)."""
        try:
            return next(self._frames)
        except StopIteration:
            return None
        except av.FFmpegError as exc:
            # Damage past a frame's packet (the container's own structure) ends the stream here; the
            # caller reports how far it got (the jobs put it in the report the CLI prints).
            self.decode_error = str(exc)
            log.debug("input %s: decoding stopped after %d frames: %s", self.path, self.frames_decoded, exc)
            return None

    def _image(self, frame: av.VideoFrame) -> np.ndarray:
        """``frame`` as BGR uint8 of :attr:`size`, upright."""
        # Scaled as stored, then turned.
        width, height = self._turned(self._size)
        if (frame.width, frame.height) != self._stored_size:
            image = self._fitted(frame, (width, height))
        elif self._interpolation is None:
            image = frame.to_ndarray(format="bgr24")
        else:
            image = frame.to_ndarray(width=width, height=height, format="bgr24", interpolation=self._interpolation)
        return image if self._quarter_turns == 0 else cv2.rotate(image, UPRIGHT_ROTATIONS[self._quarter_turns])

    def _fitted(self, frame: av.VideoFrame, size: tuple[int, int]) -> np.ndarray:
        """A frame of another picture size than the first's, BGR uint8 of ``size`` (as stored).

        An adaptive stream (an HLS download) switches size with its bitrate;
        every frame must have the first's size for the tracker and the output.
        The picture is scaled as the first's would be, its aspect ratio kept
        (a face is not squeezed), with black bars where the shapes differ.
        """
        stored = (frame.width, frame.height)
        if stored not in self._other_sizes:
            self._other_sizes.add(stored)
            log.warning("input %s: the picture changes size from %dx%d to %dx%d at frame %d; such frames are "
                        "fitted into the first size", self.path, *self._stored_size, *stored, self.frames_decoded)
        width, height = size
        fit = min(self._stored_size[0] / frame.width, self._stored_size[1] / frame.height)
        inner_width = max(1, round(frame.width * fit * width / self._stored_size[0]))
        inner_height = max(1, round(frame.height * fit * height / self._stored_size[1]))
        picture = frame.to_ndarray(width=inner_width, height=inner_height, format="bgr24",
                                   interpolation=_scaling_interpolation(stored, (inner_width, inner_height)))
        image = np.zeros((height, width, 3), np.uint8)
        left, top = (width - inner_width) // 2, (height - inner_height) // 2
        image[top:top + inner_height, left:left + inner_width] = picture
        return image

    def __iter__(self) -> Iterator[Frame]:
        self._await_first_frame()
        previous, clock = -np.inf, RestartingClock()
        frame, self._first = self._first, None
        this_pass = self._passes
        while frame is not None:
            stamp = float(frame.time) if frame.time is not None else self.frames_decoded / self.fps
            if stamp >= self._end_s:
                return
            timestamp = clock(stamp, 1.0 / self.fps)
            # Containers may carry reordered or repeated stamps: keep them monotonic.
            timestamp = max(timestamp, previous)
            previous = timestamp
            yield Frame(self._image(frame), self.frames_decoded, timestamp)
            if self._passes != this_pass:
                return  # rewound meanwhile: the frames from here on are the next pass's
            self.frames_decoded += 1
            frame = self._next_frame()

    def scaled(self, size: tuple[int, int]) -> VideoFileSource:
        """This source, with the frames it decodes from now on at ``size`` = (width, height).

        FFmpeg scales in the same pass that converts to BGR, so a large
        video's conversion costs about what its output's does, about half of
        converting at full size and then scaling with OpenCV (README, Speed).
        """
        self._await_first_frame()
        self._size = checked_size(size)
        self._interpolation = _scaling_interpolation(self._stored_size, self._turned(self._size))
        return self

    def rewind(self) -> None:
        """Start the frames over from the first, without opening the file again.

        A recording looped this way (``live --loop``, the soak benchmark)
        runs as one long input would: opening a video each time starts
        FFmpeg's decoding threads anew, and resident memory creeps up with
        the openings (``benchmarks.soak --reopen``; README, Speed).
        An iteration under way ends there; the next one starts at the first
        frame, with indices from 0 again.

        Raises
        ------
        InputError
            Naming the file, where it cannot seek (raw H.264): it has to be
            opened again instead.
        """
        self._await_first_frame()
        self._end_s = math.inf
        # Back to the keyframe at the start; PyAV flushes the decoder, so no frame of the end remains.
        self._decode_again(lambda: self._container.seek(0), "back to the start")

    def _decode_again(self, seek: Callable[[], None], where: str) -> None:
        """End the iteration under way and decode anew from where ``seek`` moves the container (``where``
        says it in the error), indices from 0 again.

        Raises
        ------
        InputError
            Naming the file, where it cannot seek (raw H.264).
        """
        self._passes += 1
        self._frames.close()
        try:
            seek()
        except av.FFmpegError as exc:
            raise InputError(f"input {self.path}: cannot seek {where} ({exc})") from exc
        self._frames = self._decoded_frames()
        self.frames_decoded = 0
        self.decode_error = None
        self._first = self._next_frame()

    def segment(self, start_s: float, end_s: float) -> VideoFileSource:
        """This source, with only the frames shown from ``start_s`` up to (not including) ``end_s``, on
        the input's clock (the timestamps its frames carry), and no sound: one of the segments of a
        long clip processed at once (``stream-cari batch``), whose sound is copied once into their join.

        Unless the first frame is at ``start_s`` or later, it seeks to the
        keyframe before ``start_s`` and decodes from there; indices count from
        the segment's first frame. Call it before iterating. The container's frame
        count and length no longer describe what it gives: they read as
        unknown.

        Raises
        ------
        InputError
            Naming the file, where it cannot seek (raw H.264), or the times
            do not make a segment.
        """
        if not (math.isfinite(start_s) and start_s < end_s):
            raise InputError(f"input {self.path}: a segment must start at a time and end after it, "
                             f"got {start_s} to {end_s} s")
        self._await_first_frame()
        self.frames_in_header, self.duration_s, self.audio_path = 0, None, None
        self._end_s = end_s
        if self._first is not None and (self._first.time is None or self._first.time >= start_s):
            return self  # it starts at the first frame: nothing to seek
        self._decode_again(lambda: self._container.seek(int(start_s / self._stream.time_base), stream=self._stream),
                           f"to {start_s:.3f} s")
        while self._first is not None and self._first.time is not None and self._first.time < start_s:
            self._first = self._next_frame()
        return self

    def close(self) -> None:
        if self._first_decoding is not None:
            # Still decoding on the container: closing it under FFmpeg would crash. exception() only
            # waits; whatever the decoding raised is of no use to a closed source.
            self._first_decoding.exception()
        self._container.close()

