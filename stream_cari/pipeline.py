"""The one module that wires the stages of a frame together.

    frame → landmarks (track, smooth) → SMM fit → dense fitted mesh → texture
          → caricature mesh → render → frame out

:class:`Pipeline` is the Python API (``stream-cari process`` and ``photo`` are
thin layers over it, in :mod:`stream_cari.jobs`); the stages are small objects
with a ``reset``. The GL side runs on a thread of its own, so the next
frame's tracking overlaps the last one's rendering.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
from threadpoolctl import ThreadpoolController

from stream_cari.assets import load_drawn_mesh
from stream_cari.config import FitConfig, RenderConfig, TrackingConfig
from stream_cari.fitting.morphable import FitResult
from stream_cari.heap import HeapTrimmer
from stream_cari.io.sources import load_colour_image, resize_image
from stream_cari.model.atlas import build_atlas
from stream_cari.model.face_model import FaceModel
from stream_cari.model.geometry import (VertexNormals, facing_camera, live_region, occlusion_region,
                                        overlay_region)
from stream_cari.model.sparse import face_region_vertices, sparse_vertex_ids
from stream_cari.render.renderer import FaceRenderer
from stream_cari.stages import CaricatureStage, FitStage, LandmarkStage
from stream_cari.texture.face_texture import FaceTexture, push_pull_fill
from stream_cari.threads import lower_current_thread_priority
from stream_cari.timings import FrameTimings
from stream_cari.types import Frame, Pose, RenderedFrame, TrackedFace, rotation_from_euler
from stream_cari.vision.landmarks import use_one_opencv_thread
from stream_cari.warp.caricature import CaricatureParams
from stream_cari.warp.dense import DenseFaceBuilder

#: Per-frame stages, in order, as the reports name them.
STAGES = ("decode", "detect", "landmarks", "smoothing", "fit", "dense", "exaggerate", "tps", "texture", "render",
          "readback", "draw", "encode")
#: Avatar with a fixed camera: the head fills this share of the frame's height.
AVATAR_HEAD_FRACTION = 0.8
#: The turntable swings at this rate.
TURNTABLE_HZ = 0.25
#: The frame is baked into the texture (two GL passes over the whole mesh, the costliest part of a
#: frame on a software rasteriser) only when it may show something new: a view of the head this far
#: from every view baked so far, or a face moved this much since the last bake, or this many frames
#: went by; and at most one frame in three. A still head's texture then costs nothing; a turning
#: head's fills in, and a head that keeps turning between views already baked adds nothing.
#: 4° apart: the kept texture holds each texel's most frontal view, and views closer than that add
#: almost nothing to it (bakes on liveportrait_d3: 73 at 2° from the last bake, 50 now; skin and
#: still-head stability as before).
BAKE_ROTATION_DEG = 4.0
BAKE_EXPRESSION_CHANGE = 0.15
BAKE_MAX_INTERVAL = 15
BAKE_MIN_INTERVAL = 3
#: Views remembered for that test (the oldest are forgotten): a few seconds of turning.
BAKED_VIEWS_KEPT = 256
#: Frames handed to the GL thread ahead of the one being returned by ``process_stream``. Two kept
#: both cores busier, 3–7 % more frames a second (``stream-cari bench``: astronaut 68 against 67,
#: video_retalking_2 62 against 60), for a frame more of latency: 3.1 frames from decoding to
#: encoded against 2.1.
STREAM_DEPTH = 1
#: A refresh of the texture's fill (eq. 11–12, about 6 ms) runs beside the GL thread and is taken
#: this many drawn frames after it started (not counting those while a bake is taken in), waited
#: for if it is not done: a bake frame no longer pays for it, and the output does not depend on how
#: the threads were scheduled.
FILL_LAG_FRAMES = 2


@dataclass(frozen=True)
class PipelineConfig:
    """Everything a :class:`Pipeline` needs; each part validates itself."""

    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    fit: FitConfig = field(default_factory=FitConfig)
    caricature: CaricatureParams = field(default_factory=CaricatureParams)
    render: RenderConfig = field(default_factory=RenderConfig)


@dataclass(frozen=True)
class DrawJob:
    """What the front of the pipeline hands the render stage for one frame.

    ``fit`` is falsy when there is no face; the meshes are then None. ``timings`` holds the front's
    milliseconds so far, and the GL side adds its own; ``detected``: the detector ran. ``normals`` are the
    caricature's vertex and drawn-triangle normals, made on the front's thread: the GL thread
    is the longer of the two.
    """

    frame: Frame
    fit: FitResult
    fitted: np.ndarray | None
    caricature: np.ndarray | None
    new_track: bool
    settings: RenderConfig
    timings: FrameTimings
    detected: bool
    reason: str = ""
    normals: tuple[np.ndarray, np.ndarray] | None = None


class BakeSchedule:
    """Which frames are baked into the texture (the ``BAKE_*`` rules above)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """A new person: the next frame is baked."""
        self._last_expression: np.ndarray | None = None
        self._views: deque[np.ndarray] = deque(maxlen=BAKED_VIEWS_KEPT)
        self._frames_since = 0

    def due(self, rotation: np.ndarray, expression: np.ndarray) -> bool:
        """Whether this frame (the fit's rotation (3, 3) and expression weights) is to be baked."""
        if self._last_expression is None or self._frames_since + 1 >= BAKE_MAX_INTERVAL:
            return True
        if self._frames_since + 1 < BAKE_MIN_INTERVAL:
            return False
        # The angle between two rotations: cos θ = (trace(AᵀB) − 1) / 2, for every baked view at once.
        cosines = (np.einsum("nij,ij->n", np.asarray(self._views), rotation) - 1.0) / 2.0
        new_view = np.degrees(np.arccos(np.clip(cosines.max(), -1.0, 1.0))) >= BAKE_ROTATION_DEG
        return bool(new_view or np.abs(expression - self._last_expression).max() >= BAKE_EXPRESSION_CHANGE)

    def record(self, baked: bool, rotation: np.ndarray, expression: np.ndarray) -> None:
        """What this frame did."""
        if baked:
            self._last_expression = expression
            self._views.append(rotation)
            self._frames_since = 0
        else:
            self._frames_since += 1


class RenderStage:
    """The GL side of a frame: kept texture, bake policy, drawing, backgrounds.

    It owns the GL context, so it is made, used and released on one thread
    (the :class:`Pipeline`'s GL thread).

    Parameters
    ----------
    model : FaceModel
    config : RenderConfig
    keep_rows : ndarray of int, optional
        Model vertices the meshes handed to :meth:`draw` hold besides the
        drawn ones (the fit's sparse vertices).

    Attributes
    ----------
    mesh_rows : ndarray, shape (R,), int64
        The model vertex of each row of the meshes :meth:`draw` takes: the
        drawn (decimated) mesh's vertices and ``keep_rows``, sorted.
    """

    def __init__(self, model: FaceModel, config: RenderConfig, keep_rows: np.ndarray | None = None) -> None:
        seam, overlay_triangles = overlay_region(model, config.feather_cm)
        self.atlas = build_atlas(model, config.texture_scale)
        inner_vertices = face_region_vertices(model)
        drawn = load_drawn_mesh(model, self.atlas, overlay_triangles)
        self.mesh_rows = np.union1d(drawn.vertex_ids, np.zeros(0, np.int64) if keep_rows is None else keep_rows)
        self.renderer = FaceRenderer(model, self.atlas, seam, overlay_triangles, live_region(model, inner_vertices),
                                     drawn=drawn, mesh_rows=self.mesh_rows, occludable=occlusion_region(model))
        inner = np.zeros(model.vertex_count, np.float32)
        inner[inner_vertices] = 1.0
        self.texture = FaceTexture(self.renderer.atlas_mask(inner))
        # Normals and facing of the drawn triangles, the decimated ones the renderer draws.
        self.normals = VertexNormals(self.renderer.triangles, self.mesh_rows.size)
        head = model.neutral
        self._neutral_rows = np.asarray(head[self.mesh_rows], np.float32)
        self._head_centre_y = float(head[:, 1].min() + head[:, 1].max()) / 2.0
        self._head_height = float(head[:, 1].max() - head[:, 1].min())
        self.settings = config
        self._background: np.ndarray | None = None
        self._background_key: tuple | None = None
        self._background_picture = self._load_background(config)
        self._uploaded_texture = -1
        self.bakes = BakeSchedule()
        # Below the frame's threads: the fill is taken FILL_LAG_FRAMES later (see stream_cari.threads).
        self._fill_worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="stream-cari-fill",
                                               initializer=lower_current_thread_priority)
        # A bake's texels are taken into the kept texture (FaceTexture.update: 1.5 ms median, up to
        # 4, on liveportrait_d3) below the frame's threads while the frame is drawn, and land at the
        # next frame, waited for if not done; the texture is the worker's meanwhile.
        self._update_worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="stream-cari-update",
                                                 initializer=lower_current_thread_priority)
        self._pending_update: Future | None = None
        self.reset()

    def _take_update(self) -> None:
        """Wait for the pending texture update, if any: from here on the texture is this thread's."""
        if self._pending_update is not None:
            self._pending_update.result()
            self._pending_update = None

    def reset(self) -> None:
        """Forget the person's texture and the last avatar."""
        self._take_update()
        self.texture.reset()
        # A fill still running is for the last person: it finishes and is dropped.
        self._pending_fill: Future | None = None
        self._draws_since_fill = 0
        self._last_avatar: np.ndarray | None = None
        self.bakes.reset()
        self._last: tuple[FitResult, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]] | None = None

    def warm_up(self, frame_size: tuple[int, int]) -> None:
        """Bake and draw the mean head once over a blank picture of ``frame_size`` (width, height).

        llvmpipe compiles a shader for each state it is drawn in at the first
        such draw (16 ms for the bake's and the render's on this machine), and
        the frame-sized textures are made at the first frame of a size: both
        happen here instead of on the first frame. Nothing of it is kept: the
        person's texture and the bake schedule are not touched.
        """
        width, height = frame_size
        picture = np.full((height, width, 3), 128, np.uint8)
        head = self._neutral_rows
        normals, face_normals = self.normals.with_faces(head)
        pose = self._centred_pose(np.eye(3), frame_size)
        seen = facing_camera(face_normals, pose.rotation)
        self.renderer.bake(picture, head, normals, pose, seen)
        self.renderer.render(head, normals, pose, self.settings, picture, seen, frame_bgr=picture, fitted=head,
                             fit_pose=pose)

    def set_render(self, settings: RenderConfig) -> None:
        """New drawing settings (the background picture is read now, so a bad path fails here)."""
        self._background_picture = self._load_background(settings)
        self._background_key = None
        self.settings = settings

    def texture_image(self) -> np.ndarray:
        """The person's atlas texture with every bake so far taken in, RGB, bottom row first (a copy)."""
        self._take_update()
        return self.texture.texture().copy()

    def release(self) -> None:
        self._update_worker.shutdown(wait=True)
        self._fill_worker.shutdown(wait=True)
        self.renderer.release()

    def _refresh_fill(self) -> None:
        """Take a finished fill when its frame has come; start the next when one is due.

        The first fill of a person is made at once: until it lands, the unseen
        side of the head would be drawn black.
        """
        texture = self.texture
        self._draws_since_fill += 1
        if self._pending_fill is not None and self._draws_since_fill >= FILL_LAG_FRAMES:
            texture.apply_fill(self._pending_fill.result())
            self._pending_fill = None
        if self._pending_fill is None and texture.fill_due():
            inputs = texture.fill_inputs()
            if texture.filled_once:
                self._pending_fill = self._fill_worker.submit(push_pull_fill, *inputs)
                self._draws_since_fill = 0
            else:
                texture.apply_fill(push_pull_fill(*inputs))

    def draw(self, job: DrawJob) -> RenderedFrame:
        """Bake (when due) and draw one frame; a bake's texels are in the texture from the next frame on
        (a new person's first, at once)."""
        frame, fit, timings = job.frame, job.fit, job.timings
        if not fit:
            return RenderedFrame(self._without_face(frame, job.settings), frame.index, frame.timestamp_s, False,
                                 timings.ms, job.reason, detected=job.detected)
        if job.new_track:
            # A new person: their texture starts empty (filled from what the first bake sees).
            self.reset()
        start = time.perf_counter()
        self._take_update()
        bake = self.bakes.due(fit.pose.rotation, fit.expression)
        if bake:
            fitted_normals, fitted_face_normals = self.normals.with_faces(job.fitted)
            seen = facing_camera(fitted_face_normals, fit.pose.rotation)
            observed = self.renderer.bake(frame.image, job.fitted, fitted_normals, fit.pose, seen)
            if self.texture.filled_once:
                self._pending_update = self._update_worker.submit(self.texture.update, observed)
            else:
                # A new person's first view: taken in at once, or the head would be drawn black.
                self.texture.update(observed)
        self.bakes.record(bake, fit.pose.rotation, fit.expression)
        if self._pending_update is None:
            self._refresh_fill()
            atlas = self.texture.current()
            if self.texture.version != self._uploaded_texture:
                self.renderer.set_texture(atlas)
                self._uploaded_texture = self.texture.version
        timings.add("texture", (time.perf_counter() - start) * 1e3)
        self._last = (fit, job.fitted, job.caricature, job.normals)
        image = self.draw_again(frame, job.settings, timings)
        if job.settings.mode == "avatar":
            self._last_avatar = image
        return RenderedFrame(image, frame.index, frame.timestamp_s, True, timings.ms, detected=job.detected)

    def draw_again(self, frame: Frame, settings: RenderConfig, timings: FrameTimings | None = None) -> np.ndarray:
        """The last drawn caricature over ``frame`` (or the background) as ``settings`` say; the drawing's
        and read-back's milliseconds into ``timings``."""
        if self._last is None:
            raise ValueError("nothing to draw again: no frame with a face since the last reset")
        fit, fitted, caricature, (normals, face_normals) = self._last
        pose = self._draw_pose(fit.pose, frame, settings)
        base = frame.image if settings.mode == "overlay" else self._background_for(frame, settings)
        return self.renderer.render(caricature, normals, pose, settings, base,
                                    facing_camera(face_normals, pose.rotation), frame_bgr=frame.image,
                                    fitted=fitted, fit_pose=fit.pose, timings=timings)

    def _background_for(self, frame: Frame, settings: RenderConfig) -> np.ndarray:
        """The avatar's background at the frame's size: the picture, or the colour (kept between frames)."""
        key = (settings.background_image, settings.background_bgr, frame.image.shape)
        if self._background_key != key:
            if settings.background_image != self.settings.background_image:
                picture = self._load_background(settings)
            else:
                picture = self._background_picture
            if picture is not None:
                self._background = resize_image(picture, frame.size)
            else:
                colour = np.array(settings.background_bgr, np.uint8)
                self._background = np.broadcast_to(colour, frame.image.shape).copy()
            self._background_key = key
        return self._background

    @staticmethod
    def _load_background(settings: RenderConfig) -> np.ndarray | None:
        return load_colour_image(settings.background_image) if settings.background_image is not None else None

    def _without_face(self, frame: Frame, settings: RenderConfig) -> np.ndarray:
        if settings.mode == "overlay":
            return frame.image
        if self._last_avatar is not None and self._last_avatar.shape == frame.image.shape:
            return self._last_avatar
        return self._background_for(frame, settings)

    def _draw_pose(self, pose: Pose, frame: Frame, settings: RenderConfig) -> Pose:
        """The camera: the person's pose (overlay, avatar following), or a centred frontal head."""
        if settings.mode == "overlay":
            return pose
        turn = rotation_from_euler(settings.turntable_deg * np.sin(2 * np.pi * TURNTABLE_HZ * frame.timestamp_s),
                                   0.0, 0.0)
        if settings.camera == "follow":
            return Pose(pose.rotation @ turn, pose.translation, pose.scale)
        return self._centred_pose(turn, frame.size)

    def _centred_pose(self, rotation: np.ndarray, frame_size: tuple[int, int]) -> Pose:
        """The head turned by ``rotation`` in the middle of the frame, AVATAR_HEAD_FRACTION of its height."""
        width, height = frame_size
        scale = AVATAR_HEAD_FRACTION * height / self._head_height
        return Pose(rotation, np.array([width / 2.0, height / 2.0 + scale * self._head_centre_y]), scale)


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
        (see :meth:`RenderStage.warm_up`); what is tracked stays as it was.
        A camera's first frame comes back about 20 ms sooner.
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
