"""The face-mesh network's depth against ICT's surface: its scale and the offset every face shares.

The network gives each of its 468 points a relative depth, in the image's
pixel scale, growing away from the camera. Against the fitted face's depth at
the same points (:mod:`stream_cari.model.correspondence`), the model's growing
towards the camera, it is

    z ≈ −scale · s ((R X)_z + offset_i) + c,

s the camera scale (pixels per cm), c the frame's own offset (free), and
offset_i (cm) a per-point difference every real face shares, taken in the
camera's frame (measured on faces turned by at most 30°, where that and the
face's own frame differ little): the network's notion of a face's relief
against ICT's mean surface (on the annotated photos 0.4 cm RMS over the
points, where a person's own departure from it is about 0.2 cm). Left in, a
fit that takes the depth would read that shared difference as everyone's
identity and expression. ``stream_cari/data/mesh_depth.json``, written by
``benchmarks/fit_mesh_depth.py`` from fits that leave the depth out, holds
both. Rebuild it when the correspondence changes.

Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stream_cari.data import package_record
from stream_cari.errors import PackageDataError
from stream_cari.model.correspondence import MESH_POINT_COUNT

MESH_DEPTH_RESOURCE = "mesh_depth.json"
#: The network's depth is in the image's pixel scale: a scale outside this is a damaged file.
SCALE_RANGE = (0.5, 2.0)
#: The network's relief against ICT's is millimetres: an offset past this (cm) is a damaged file.
MAX_OFFSET_CM = 3.0


@dataclass(frozen=True)
class MeshDepth:
    """How the face-mesh network's depth relates to the model's.

    Attributes
    ----------
    scale : float
        The network's depth per pixel of the model's, s (R X)_z, sign flipped
        (the two grow in opposite directions).
    offset_cm : ndarray, shape (468,), float64
        Per face-mesh point, the network's depth (over ``scale`` and s, in the
        model's sense) minus ICT's surface depth that every face shares, model
        cm; its mean over the points is zero.
    """

    scale: float
    offset_cm: np.ndarray

    def model_depth_px(self, depths: np.ndarray) -> np.ndarray:
        """The network's depths (any shape, image pixels, away from the camera) as the model's:
        towards the camera, in pixels of s (R X)_z."""
        return -np.asarray(depths, np.float64) / self.scale

    @staticmethod
    def load(text: str | None = None) -> "MeshDepth":
        """The packaged relation, or one read from ``text``.

        Parameters
        ----------
        text : str, optional
            The content of a depth file (JSON: ``scale``, a number in
            ``SCALE_RANGE``, and ``offset_cm``, 468 numbers within
            ±``MAX_OFFSET_CM``); default: the packaged ``stream_cari/data/mesh_depth.json``.

        Raises
        ------
        PackageDataError
            The file is not JSON, or ``scale`` or ``offset_cm`` is missing or out of range.
        """
        record = package_record(MESH_DEPTH_RESOURCE, text)
        scale, offsets = record.get("scale"), record.get("offset_cm")
        if (not isinstance(scale, (int, float)) or isinstance(scale, bool) or not math.isfinite(scale)
                or not SCALE_RANGE[0] <= scale <= SCALE_RANGE[1]):
            raise PackageDataError(f"{MESH_DEPTH_RESOURCE}: scale must be a number in "
                                   f"[{SCALE_RANGE[0]:g}, {SCALE_RANGE[1]:g}], got {scale!r}")
        if (not isinstance(offsets, list) or len(offsets) != MESH_POINT_COUNT
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in offsets)):
            raise PackageDataError(f"{MESH_DEPTH_RESOURCE}: offset_cm must be a list of {MESH_POINT_COUNT} numbers")
        offset = np.asarray(offsets, np.float64)
        if not np.isfinite(offset).all() or np.abs(offset).max() > MAX_OFFSET_CM:
            raise PackageDataError(f"{MESH_DEPTH_RESOURCE}: offset_cm must be finite numbers within "
                                   f"±{MAX_OFFSET_CM:g}")
        return MeshDepth(float(scale), offset)
