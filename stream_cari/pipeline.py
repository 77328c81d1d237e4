"""The one module that wires the stages of a frame together, on two threads.

    frame → landmarks (track, smooth) → SMM fit → dense fitted mesh → texture
          → caricature mesh → render → frame out

:class:`Pipeline` is the Python API (``stream-cari process`` and ``photo`` are
thin layers over it, in :mod:`stream_cari.jobs`). The stages before the GL
side (:mod:`stream_cari.stages`) run on the caller's thread; the GL side
(:mod:`stream_cari.render_stage`) on a thread of its own, so the next frame's
tracking overlaps the last one's rendering.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
from threadpoolctl import ThreadpoolController

from stream_cari.config import FitConfig, RenderConfig, TrackingConfig
from stream_cari.fitting.morphable import FitResult
from stream_cari.heap import HeapTrimmer
from stream_cari.limits import MAX_FRAME_SIDE
from stream_cari.model.face_model import FaceModel
from stream_cari.model.sparse import sparse_vertex_ids
from stream_cari.render_stage import DrawJob, RenderStage
from stream_cari.stages import CaricatureStage, FitStage, LandmarkStage
from stream_cari.timings import FrameTimings
from stream_cari.types import Frame, Pose, RenderedFrame, TrackedFace, check_pose
from stream_cari.vision.landmarks import use_one_opencv_thread
from stream_cari.warp.caricature import CaricatureParams
from stream_cari.warp.dense import DenseFaceBuilder

#: Per-frame stages, in order, as the reports name them.
STAGES = ("decode", "detect", "landmarks", "smoothing", "fit", "dense", "exaggerate", "tps", "normals", "texture",
          "render", "readback", "draw", "encode")
#: Frames handed to the GL thread ahead of the one being returned by ``process_stream``: each more
#: keeps both cores a little busier and costs a frame of latency.
STREAM_DEPTH = 1


@dataclass(frozen=True)
class PipelineConfig:
    """Everything a :class:`Pipeline` needs; each part validates itself."""

    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    fit: FitConfig = field(default_factory=FitConfig)
    caricature: CaricatureParams = field(default_factory=CaricatureParams)
    render: RenderConfig = field(default_factory=RenderConfig)


class Pipeline:
    """Frames in, caricature frames out: the stages of one video, with their state.

    Tracking, fitting and the meshes run on the caller's thread; the GL side
    (:class:`RenderStage`) on a thread of its own. :meth:`process` waits for
    each frame; :meth:`process_stream` keeps the next frame's tracking and
    fitting going while the last one renders, which overlaps the software
    rasteriser's threads with the rest and is how ``stream-cari process``
    runs. While a frame is processed BLAS runs on one thread: its products are
    small, and idle OpenBLAS threads spinning on the second core cost more
    than they give. For the same reason a Pipeline sets OpenCV to one thread
    for the whole process (:func:`~stream_cari.vision.landmarks.use_one_opencv_thread`).

    Parameters
    ----------
    config : PipelineConfig
    face_model : FaceModel, optional
        Default :func:`stream_cari.assets.load_face_model`.

    Examples
    --------
    >>> from stream_cari.io.sources import open_source
    >>> from stream_cari.pipeline import Pipeline, PipelineConfig
    >>> with open_source("recordings/astronaut.mp4") as source, Pipeline() as pipeline:
    ...     for rendered in pipeline.process_stream(source):
    ...         image = rendered.image          # BGR caricature frame
    """

    def __init__(self, config: PipelineConfig = PipelineConfig(), face_model: FaceModel | None = None) -> None:
        self.config = config
        use_one_opencv_thread()
        self.landmarks = LandmarkStage(config.tracking)
        # Every entry point below holds BLAS to one thread around its whole frame.
        self.fit = FitStage(config.fit, face_model, config.tracking.smoothing, limit_blas=False)
        model = self.fit.face_model
        self._blas = ThreadpoolController()
        self._gl = ThreadPoolExecutor(max_workers=1, thread_name_prefix="stream-cari-gl")
        try:
            self._render = self._gl.submit(RenderStage, model, config.render, sparse_vertex_ids(model)).result()
        except BaseException:
            self._gl.shutdown()
            raise
        self.atlas = self._render.atlas
        # Frames build the dense meshes only where they are drawn (and at the TPS anchors).
        self.caricature = CaricatureStage(self.fit.sparse_model, DenseFaceBuilder(model, rows=self._render.mesh_rows),
                                          config.fit.dense_source, config.caricature)
        self._track_id: int | None = None
        self._heap = HeapTrimmer()
        #: The latest frame's face and fit, for callers that want more than pixels (with
        #: :meth:`process_stream` "latest" is the frame being tracked, ahead of the output);
        #: :attr:`last_caricature` is its mesh.
        self.last_face: TrackedFace | None = None
        self.last_fit: FitResult | None = None

    def __enter__(self) -> "Pipeline":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def close(self) -> None:
        """Release the GL context and its thread."""
        try:
            self._gl.submit(self._render.release).result()
        finally:
            self._gl.shutdown()

    def reset(self) -> None:
        """Forget the tracked person: landmarks, identity, texture, last avatar."""
        self.landmarks.reset()
        self.fit.reset()
        self.caricature.builder.reset()
        self._gl.submit(self._render.reset).result()
        self._track_id = None
        self.last_face = self.last_fit = None

    @property
    def last_caricature(self) -> np.ndarray | None:
        """The latest fit's caricature at every model vertex, shape (V, 3), float32, cm; None without a face.

        Frames build only the drawn vertices; this builds all of them (a few
        milliseconds), with the current exaggeration settings.
        """
        if not self.last_fit:
            return None
        return self.caricature.full_meshes(self.last_fit)[1]

    def warm_up(self, frame_size: tuple[int, int]) -> None:
        """Do now what the first frame of ``frame_size`` (width, height) would otherwise wait for.

        The renderer's shaders are compiled and its frame-sized textures made
        (see :meth:`RenderStage.warm_up`); what is tracked stays as it was,
        and a camera's first frame does not wait for them.
        """
        self._gl.submit(self._render.warm_up, frame_size).result()

    def set_caricature(self, params: CaricatureParams) -> None:
        """Change the exaggeration from the next frame on."""
        self.caricature.params = params
        self.config = replace(self.config, caricature=params)

    def set_render(self, settings: RenderConfig) -> None:
        """Change mode, style or background from the next frame on (the feather width stays)."""
        self._gl.submit(self._render.set_render, settings).result()
        self.config = replace(self.config, render=settings)

    def texture_image(self) -> np.ndarray:
        """The person's current atlas texture, RGB, bottom row first (a copy)."""
        return self._gl.submit(self._render.texture_image).result()

    def atlas_mask(self, vertex_flags: np.ndarray) -> np.ndarray:
        """A per-vertex flag rasterised into the atlas; see :meth:`FaceRenderer.atlas_mask`."""
        return self._gl.submit(self._render.renderer.atlas_mask, vertex_flags).result()

    def process(self, frame: Frame) -> RenderedFrame:
        """One frame through every stage, waiting for its picture.

        Returns
        -------
        RenderedFrame
            The caricature frame; without a face, the input unchanged (overlay)
            or the last avatar frame (avatar).
        """
        with self._blas.limit(limits=1, user_api="blas"):
            return self._gl.submit(self._render.draw, self._front(frame)).result()

    def process_stream(self, frames: Iterable[Frame], depth: int = STREAM_DEPTH,
                       next_ready: Callable[[], bool] | None = None,
                       on_drawn: Callable[[RenderedFrame], None] | None = None) -> Iterator[RenderedFrame]:
        """Every frame through every stage, in order, the next ones tracked while the last renders.

        Parameters
        ----------
        frames : iterable of Frame
        depth : int
            Frames handed to the GL thread ahead of the one being returned
            (≥ 1): more keeps both cores busier, each costs a frame of latency.
        next_ready : callable, optional
            For a live source: whether its next frame is already waiting.
            When it is not, the frames rendering are finished and yielded
            before waiting for it, so a camera slower than the pipeline gets
            each frame back as soon as it is drawn; when it is, they keep
            rendering while the next is tracked. Default: always ready.
        on_drawn : callable, optional
            Called on the GL thread with each frame as soon as it is drawn, in
            order, before it is yielded: for outputs (an encoder, a virtual
            camera) that need not wait for the next frame's tracking, which
            ends after the drawing. It must not change the image. What it
            raises is raised where that frame would have been yielded.

        Yields
        ------
        RenderedFrame
            One per input frame, in input order. When a frame's tracking or fit
            raises, the frames already rendering are yielded first, then the
            exception propagates; ``frames`` can be passed to a new call.
        """
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        pending: deque[Future] = deque()
        with self._blas.limit(limits=1, user_api="blas"):
            try:
                for frame in frames:
                    try:
                        job = self._front(frame)
                    except Exception:
                        while pending:
                            yield pending.popleft().result()
                        raise
                    pending.append(self._gl.submit(self._draw_handing_over, job, on_drawn))
                    while len(pending) > depth or (pending and next_ready is not None and not next_ready()):
                        yield pending.popleft().result()
                while pending:
                    yield pending.popleft().result()
            finally:
                for future in pending:
                    future.cancel()
                for future in pending:
                    if not future.cancelled():
                        future.exception()

    def _draw_handing_over(self, job: DrawJob, on_drawn: Callable[[RenderedFrame], None] | None) -> RenderedFrame:
        """On the GL thread: ``job`` drawn, then handed to ``on_drawn``."""
        rendered = self._render.draw(job)
        if on_drawn is not None:
            on_drawn(rendered)
        return rendered

    def render_again(self, frame: Frame, settings: RenderConfig) -> np.ndarray:
        """The last processed frame drawn with other settings, without tracking or fitting again.

        ``frame`` must be the frame last given to :meth:`process` (it supplies
        the overlay's picture and the turntable's time).
        """
        return self._gl.submit(self._render.draw_again, frame, settings).result()

    def draw_person(self, pose: Pose, frame_size: tuple[int, int], settings: RenderConfig | None = None,
                    expression: np.ndarray | None = None) -> np.ndarray:
        """The last fitted person, unexaggerated, drawn as an avatar at any pose from the kept texture alone.

        The person is the last processed frame's fit (:attr:`last_fit`: under
        :meth:`process_stream`, the frame being tracked, one ahead of the one
        returned), with the identity's mean + identity modes whatever the
        fit's ``dense_source``.

        Parameters
        ----------
        pose : Pose
            The camera: a rotation (orthonormal, determinant +1), an image
            position and a scale above 0, in pixels of a frame of ``frame_size``.
        frame_size : (int, int)
            Width and height of the picture, each in 1–``MAX_FRAME_SIDE``.
        settings : RenderConfig, optional
            Style and background (default the pipeline's); drawn as an avatar
            whatever its mode, and at ``pose``: its ``camera`` and
            ``turntable_deg`` are not used.
        expression : ndarray, shape (E,), optional
            Blendshape weights in [0, 1], in ``SparseModel.expression_names``
            order; default none: the person's neutral face.

        Returns
        -------
        ndarray, shape (height, width, 3), uint8
            BGR.

        Raises
        ------
        ValueError
            No face was fitted in the last frame processed, or an argument is
            out of range (the message names it).
        """
        if not self.last_fit:
            raise ValueError("no person to draw: the last frame processed had no face, "
                             "or none was processed since the pipeline was made or reset")
        check_pose(pose, "pose")
        if (len(np.shape(frame_size)) != 1 or len(frame_size) != 2
                or not all(isinstance(side, (int, np.integer)) and not isinstance(side, bool)
                           and 1 <= side <= MAX_FRAME_SIDE for side in frame_size)):
            raise ValueError(f"frame_size must be (width, height), two whole numbers in 1–{MAX_FRAME_SIDE}, "
                             f"got {frame_size!r}")
        if settings is not None and not isinstance(settings, RenderConfig):
            raise ValueError(f"settings must be a RenderConfig, got {type(settings).__name__}")
        neutral = np.zeros_like(self.last_fit.expression)
        expression = neutral if expression is None else np.asarray(expression, np.float64)
        if expression.shape != neutral.shape:
            raise ValueError(f"expression must have the model's {neutral.size} weights, got shape {expression.shape}")
        if not (np.isfinite(expression).all() and (expression >= 0.0).all() and (expression <= 1.0).all()):
            raise ValueError("expression weights must be numbers in [0, 1]")
        vertices = self.caricature.builder.from_model(self.last_fit.identity, expression)
        return self._gl.submit(self._render.draw_mesh, vertices, pose, (int(frame_size[0]), int(frame_size[1])),
                               settings or self.config.render).result()

    def _front(self, frame: Frame) -> DrawJob:
        """Landmarks, fit and meshes for one frame: everything before the GL side."""
        # Before the frame's work: a long run's heap gives its free pages back now and then.
        self._heap.frame_done()
        timings = FrameTimings()
        result = self.landmarks(frame, timings)
        fit = self.fit(result.face, timestamp_s=frame.timestamp_s, timings=timings)
        self.last_face, self.last_fit = result.face, fit
        settings = self.config.render
        if not fit:
            return DrawJob(frame, fit, None, None, False, settings, timings, result.detected,
                           result.reason or fit.reason)
        new_track = result.face.track_id != self._track_id
        self._track_id = result.face.track_id
        fitted, caricature = self.caricature(fit, timings)
        with timings.stage("normals"):
            normals = self._render.normals.with_faces(caricature)
        return DrawJob(frame, fit, fitted, caricature, new_track, settings, timings, result.detected,
                       normals=normals)
