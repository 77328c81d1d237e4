"""Frozen configuration records, one per stage, with documented defaults."""

from __future__ import annotations

from dataclasses import dataclass, field

from stream_cari.errors import InputError

DETECTOR_KINDS = ("blazeface", "haar")


@dataclass(frozen=True)
class DetectorConfig:
    """Face detection, run only when tracking is lost.

    Attributes
    ----------
    kind : {"blazeface", "haar"}
        BlazeFace short-range through ``cv2.dnn`` (default) or OpenCV's Haar
        cascade (the paper's AdaBoost detector). BlazeFace falls back to Haar
        when it finds nothing.
    min_score : float
        BlazeFace detections below this probability are discarded
        (MediaPipe's own threshold).
    nms_iou : float
        Boxes overlapping more than this are merged by score-weighted averaging.
    face_index : int or None
        With several faces, which to track: ``None`` takes the largest,
        N takes the N-th from the left (0-based).
    """

    kind: str = "blazeface"
    min_score: float = 0.5
    nms_iou: float = 0.3
    face_index: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in DETECTOR_KINDS:
            raise InputError(f"detector kind must be one of {DETECTOR_KINDS}, got {self.kind!r}")
        if not 0.0 < self.min_score < 1.0:
            raise InputError(f"detector min_score must be in (0, 1), got {self.min_score}")
        if self.face_index is not None and self.face_index < 0:
            raise InputError(f"face index must be >= 0, got {self.face_index}")


@dataclass(frozen=True)
class TrackerConfig:
    """Landmark tracking from frame to frame.

    Attributes
    ----------
    presence_threshold : float
        Tracking is lost (and the detector runs on the next frame) when the
        landmark network's face-presence probability falls below this.
    roi_scale : float
        The crop fed to the landmark network is this many times the size of
        the landmarks' bounding box (MediaPipe uses 1.5).
    """

    presence_threshold: float = 0.5
    roi_scale: float = 1.5

    def __post_init__(self) -> None:
        if not 0.0 < self.presence_threshold < 1.0:
            raise InputError(
                f"presence_threshold must be in (0, 1), got {self.presence_threshold}"
            )
        if self.roi_scale < 1.0:
            raise InputError(f"roi_scale must be >= 1, got {self.roi_scale}")


@dataclass(frozen=True)
class SmoothingConfig:
    """One Euro filter on landmark positions (Casiez et al., CHI 2012).

    Speeds are measured in face sizes (outer-eye-corner distances) per
    second, so the same parameters work for a small and a large face. The
    defaults come from a sweep with ``benchmarks/tracking_jitter.py``: still-
    head jitter about a third of the raw network's, tracking error on motion
    within 0.25 % of the eye distance of the raw network's.

    Attributes
    ----------
    enabled : bool
    min_cutoff_hz : float
        Cut-off at rest; lower means steadier but laggier when still.
    beta : float
        How fast the cut-off rises with speed (per face size per second).
    derivative_cutoff_hz : float
        Cut-off of the low-pass on the speed estimate itself.
    """

    enabled: bool = True
    min_cutoff_hz: float = 0.5
    beta: float = 15.0
    derivative_cutoff_hz: float = 1.0

    def __post_init__(self) -> None:
        for name in ("min_cutoff_hz", "derivative_cutoff_hz"):
            if getattr(self, name) <= 0.0:
                raise InputError(f"smoothing {name} must be > 0, got {getattr(self, name)}")
        if self.beta < 0.0:
            raise InputError(f"smoothing beta must be >= 0, got {self.beta}")


@dataclass(frozen=True)
class TrackingConfig:
    """Everything the landmark stage needs."""

    detector: DetectorConfig = field(default_factory=DetectorConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
