"""The GL side of a frame: what the front hands it, the render stage, and the avatar's background.

:class:`RenderStage` owns the GL context, so :class:`~stream_cari.pipeline.Pipeline`
makes, uses and releases it on its GL thread. A frame's :class:`DrawJob` is
baked into the kept texture when :class:`~stream_cari.texture.keeper.TextureKeeper`
says so, then drawn with the pose :func:`~stream_cari.render.avatar.draw_pose` gives.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from stream_cari.assets import load_drawn_mesh
from stream_cari.config import RenderConfig
from stream_cari.fitting.morphable import FitResult
from stream_cari.io.image_sources import load_colour_image, resize_image
from stream_cari.model.atlas import build_atlas
from stream_cari.model.face_model import FaceModel
from stream_cari.model.geometry import (VertexNormals, facing_camera, live_region, occlusion_region,
                                        overlay_region)
from stream_cari.model.sparse import face_region_vertices
from stream_cari.render.avatar import HeadFraming, centred_pose, draw_pose
from stream_cari.render.renderer import FaceRenderer
from stream_cari.texture.keeper import TextureKeeper
from stream_cari.timings import FrameTimings
from stream_cari.types import Frame, Pose, RenderedFrame


class AvatarBackground:
    """The avatar's background at a frame's size: the settings' picture, or their colour.

    The picture is read when the settings are given (a bad path fails there);
    the background made for a frame size is kept until the size or the
    settings change.
    """

    def __init__(self, settings: RenderConfig) -> None:
        self.set(settings)

    def set(self, settings: RenderConfig) -> None:
        """New settings: their picture is read now."""
        self._picture_path = settings.background_image
        self._picture = self._load(settings)
        self._image: np.ndarray | None = None
        self._key: tuple | None = None

    def at(self, shape: tuple[int, ...], settings: RenderConfig) -> np.ndarray:
        """The background for a frame of ``shape`` (H, W, 3) under ``settings``; BGR uint8, kept between
        frames (not to be changed)."""
        key = (settings.background_image, settings.background_bgr, shape)
        if self._key != key:
            picture = self._load(settings) if settings.background_image != self._picture_path else self._picture
            if picture is not None:
                self._image = resize_image(picture, (shape[1], shape[0]))
            else:
                colour = np.array(settings.background_bgr, np.uint8)
                self._image = np.broadcast_to(colour, shape).copy()
            self._key = key
        return self._image

    @staticmethod
    def _load(settings: RenderConfig) -> np.ndarray | None:
        return load_colour_image(settings.background_image) if settings.background_image is not None else None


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


class RenderStage:
    """The GL side of a frame: the renderer, the kept texture it bakes into, and what to draw again.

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
        self.keeper = TextureKeeper(self.renderer.atlas_mask(inner))
        # Normals and facing of the drawn triangles, the decimated ones the renderer draws.
        self.normals = VertexNormals(self.renderer.triangles, self.mesh_rows.size)
        head = model.neutral
        self._neutral_rows = np.asarray(head[self.mesh_rows], np.float32)
        self._framing = HeadFraming.of(head)
        self.settings = config
        self._background = AvatarBackground(config)
        self.reset()

    def reset(self) -> None:
        """Forget the person's texture and the last avatar."""
        self.keeper.reset()
        self._last_avatar: np.ndarray | None = None
        self._last: tuple[FitResult, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]] | None = None

    def warm_up(self, frame_size: tuple[int, int]) -> None:
        """Bake and draw the mean head once over a blank picture of ``frame_size`` (width, height).

        llvmpipe compiles a shader for each state it is drawn in at the first
        such draw (for the bake and the render, tens of milliseconds), and
        the frame-sized textures are made at the first frame of a size: both
        happen here instead of on the first frame. Nothing of it is kept: the
        person's texture and the bake schedule are not touched.
        """
        width, height = frame_size
        picture = np.full((height, width, 3), 128, np.uint8)
        head = self._neutral_rows
        normals, face_normals = self.normals.with_faces(head)
        pose = centred_pose(np.eye(3), frame_size, self._framing)
        seen = facing_camera(face_normals, pose.rotation)
        self.renderer.bake(picture, head, normals, pose, seen)
        self.renderer.render(head, normals, pose, self.settings, picture, seen, frame_bgr=picture, fitted=head,
                             fit_pose=pose)

    def set_render(self, settings: RenderConfig) -> None:
        """New drawing settings (the background picture is read now, so a bad path fails here)."""
        self._background.set(settings)
        self.settings = settings

    def texture_image(self) -> np.ndarray:
        """The person's atlas texture with every bake so far taken in, RGB, bottom row first (a copy)."""
        return self.keeper.texture_image()

    def release(self) -> None:
        self.keeper.close()
        self.renderer.release()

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
        with timings.stage("texture"):
            if self.keeper.bake_due(fit.pose.rotation, fit.expression):
                fitted_normals, fitted_face_normals = self.normals.with_faces(job.fitted)
                seen = facing_camera(fitted_face_normals, fit.pose.rotation)
                self.keeper.take_in(self.renderer.bake(frame.image, job.fitted, fitted_normals, fit.pose, seen))
            atlas = self.keeper.changed_atlas()
            if atlas is not None:
                self.renderer.set_texture(atlas)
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
        pose = draw_pose(fit.pose, frame.timestamp_s, frame.size, settings, self._framing)
        base = frame.image if settings.mode == "overlay" else self._background.at(frame.image.shape, settings)
        return self.renderer.render(caricature, normals, pose, settings, base,
                                    facing_camera(face_normals, pose.rotation), frame_bgr=frame.image,
                                    fitted=fitted, fit_pose=fit.pose, timings=timings)

    def draw_mesh(self, vertices: np.ndarray, pose: Pose, frame_size: tuple[int, int],
                  settings: RenderConfig) -> np.ndarray:
        """A mesh at :attr:`mesh_rows` drawn as an avatar at ``pose`` from the kept texture alone.

        Parameters
        ----------
        vertices : ndarray, shape (R, 3), float32
            Model cm, one row per :attr:`mesh_rows`.
        pose : Pose
            The camera, in pixels of a frame of ``frame_size``.
        frame_size : (int, int)
            Width and height of the picture.
        settings : RenderConfig
            Style and background; drawn as ``mode="avatar"`` whatever its mode.

        Returns
        -------
        ndarray, shape (height, width, 3), uint8
            BGR.
        """
        settings = replace(settings, mode="avatar")
        normals, face_normals = self.normals.with_faces(vertices)
        width, height = frame_size
        base = self._background.at((height, width, 3), settings)
        return self.renderer.render(vertices, normals, pose, settings, base, facing_camera(face_normals, pose.rotation))

    def _without_face(self, frame: Frame, settings: RenderConfig) -> np.ndarray:
        if settings.mode == "overlay":
            return frame.image
        if self._last_avatar is not None and self._last_avatar.shape == frame.image.shape:
            return self._last_avatar
        return self._background.at(frame.image.shape, settings)
