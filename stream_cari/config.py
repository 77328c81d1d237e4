"""Frozen configuration records, one per stage, with documented defaults."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from stream_cari.errors import InputError
from stream_cari.limits import MAX_DEPTH_SIGMA_CM, MAX_FACE_INDEX, MAX_TURNTABLE_DEG, MIN_DEPTH_SIGMA_CM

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
    thorough : bool
        Run BlazeFace's full-range model even when the short-range one found
        a face, so small faces beside a large one count too (the full-range
        model's cost on every detection). The jobs turn it on for still images.
    """

    kind: str = "blazeface"
    min_score: float = 0.5
    nms_iou: float = 0.3
    face_index: int | None = None
    thorough: bool = False

    def __post_init__(self) -> None:
        if self.kind not in DETECTOR_KINDS:
            raise InputError(f"detector kind must be one of {DETECTOR_KINDS}, got {self.kind!r}")
        if not 0.0 < self.min_score < 1.0:
            raise InputError(f"detector min_score must be in (0, 1), got {self.min_score}")
        if self.face_index is not None and not 0 <= self.face_index <= MAX_FACE_INDEX:
            raise InputError(f"face index must be in 0-{MAX_FACE_INDEX}, got {self.face_index}")


#: A fresh track's crop settles within a few passes; more would only cost time.
MAX_SETTLE_PASSES = 10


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
    settle_passes : int
        A fresh track refines the detector's crop for up to this many network
        passes until it settles, so that a still face's first points are
        where the later frames' will be (4 for video; a still image takes 1,
        the crop the landmark map was fitted on and the most accurate one on
        the annotated stills: see :mod:`stream_cari.vision.tracking`).
    """

    presence_threshold: float = 0.5
    roi_scale: float = 1.5
    settle_passes: int = 4

    def __post_init__(self) -> None:
        if not 0.0 < self.presence_threshold < 1.0:
            raise InputError(
                f"presence_threshold must be in (0, 1), got {self.presence_threshold}"
            )
        if self.roi_scale < 1.0:
            raise InputError(f"roi_scale must be >= 1, got {self.roi_scale}")
        if not 1 <= self.settle_passes <= MAX_SETTLE_PASSES:
            raise InputError(f"settle_passes must be in [1, {MAX_SETTLE_PASSES}], got {self.settle_passes}")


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


IDENTITY_METHODS = ("map", "paper")
FIT_LANDMARKS = ("mesh", "sparse60")
DENSE_SOURCES = ("model", "tps")


@dataclass(frozen=True)
class FitConfig:
    """Fitting the sparse morphable model to one frame's landmarks.

    Attributes
    ----------
    landmarks : {"mesh", "sparse60"}
        What the fit matches: ``"mesh"`` the face-mesh network's 468 points as
        fixed points of the ICT surface (:mod:`stream_cari.model.correspondence`),
        ``"sparse60"`` the paper's 60 points mapped from them, the cheek contour
        sliding to the silhouette (kept for comparison).
    mesh_sigma_cm : float
        Expected error of one face-mesh point (``landmarks="mesh"``), in model
        centimetres: 468 neighbouring points err together, so each counts for
        less than one of the 60.
    depth_sigma_cm : float
        Expected error of the face-mesh network's relative depth at one point
        (``landmarks="mesh"``, ``identity_method="map"``), model centimetres,
        once its scale and the offset every face shares are taken off
        (:mod:`stream_cari.model.mesh_depth`); 0 (the default) leaves the depth
        out and fits the image plane alone, in [``MIN_DEPTH_SIGMA_CM``,
        ``MAX_DEPTH_SIGMA_CM``] otherwise. A weak cue: the network's depth is
        smooth and partly its own prior. At 0.5 the checks the project's own
        network makes improve: the two halves of one clip's identity come
        closer (``benchmarks/identity_consistency.py``: 2.4 σ against 2.9 σ,
        different people 6.1 σ as before) and a turning head's phantom
        expressions fall (p90 0.38 against 0.41). The independent checks get
        worse, so it is off: the fitted landmarks stand further from the
        annotated photos' (``benchmarks/landmark_accuracy.py``, inner 51,
        median 6.45 % of the eye distance against 6.29 %) and dlib reads the
        caricature as moving less along the person's own deviation
        (``benchmarks/caricature_direction.py``, cos 0.26 against 0.30 on the
        shared clips).
    network_relief : bool
        Match the face-mesh points (``landmarks="mesh"``) where the
        network's own relief puts them: each point's ICT surface point moved
        along the model's depth by the offset every face shares between the
        network's depth and ICT's surface (:mod:`stream_cari.model.mesh_depth`,
        measured on the annotated photos). The network's points move with a
        turn of the head as points of that relief do: on turning avatar
        renders of the shared clips' people, each point's sideways error per
        unit sin(yaw) follows that offset (correlation 0.76, slope 1.0 on
        liveportrait_d3; under a nod, 0.62–0.69). Matched at the surface, a
        turned face's points are partly read as a jaw and a mouth moved
        sideways with the turn. Measured with ``sideways_sparsity`` at 1, the
        relief against the surface: a neutral face turning ±35°
        (``benchmarks/phantom_expression.py``, largest weight median / p90)
        0.13 / 0.21 against 0.19 / 0.30; on the real clips the fitted jaw
        goes sideways with the head less on seven of nine (the median size
        of its slope 0.006 per 10° of yaw against 0.048; obama, turning ±32°,
        correlation 0.21 against 0.92), more on liveportrait_d6 and d9, which
        turn least (−0.15 and −0.16 against −0.03 and −0.04); the people's
        landmark detail drifts less with the yaw (0.044 cm per 10° against
        0.060). Off by default: the independent judge reads the caricature of
        such fits as less of the person (``benchmarks/caricature_direction.py``,
        the shared clips, 300 frames, with this default switched on and the
        population norm rebuilt from such fits: ratio 1.29 and cos 0.28
        against 1.33 and 0.32, most on turned clips: obama cos 0.41 against
        0.54), and the fitted landmarks stand a little further from the
        annotated photos' (``benchmarks/landmark_accuracy.py``, inner 51,
        median 6.37 % of the eye distance against 6.29 %). The packaged
        population norm and its yaw drift come from fits without it: rebuild
        them (``benchmarks/fit_population_mean.py``) with it on before
        judging a caricature of such fits.
    sideways_sparsity : float
        ``expression_sparsity`` is this many times larger for the jaw's and
        the mouth's sideways blendshapes (``jawLeft``, ``jawRight``,
        ``mouthLeft``, ``mouthRight``). In the image they move the face's
        points much as a small turn of the head does, and the fit's error in
        a turning head's pose was read as them: at 1, a neutral face turning
        ±35° (``benchmarks/phantom_expression.py``) had its largest weight at
        a median 0.19 (p90 0.30; 0.31 over every frame), mostly these four,
        and on the real clips the fitted jaw went sideways with the head
        (liveportrait_d3: 0.16 per 10° of yaw over 300 frames). At 2: 0.14
        (p90 0.17; 0.19 over every frame), d3's jaw 0.09 per 10°; 1.5 leaves
        the turn at 0.16. dlib reads the caricature as before (the shared
        clips, 300 frames: ratio 1.32 and cos 0.33 against 1.33 and 0.32;
        strength 2: 1.58 and 0.32). The error the four no longer take goes
        partly into the identity: the rendered head turns of
        ``benchmarks/scan_landmarks.py --rendered`` come to 2.21 mm against
        2.11, worse (the frontal renders 1.79 against 1.80), and the
        closed-lip photos read a little more ``jawOpen`` (median 0.06 against
        0.05). A sideways jaw or mouth of the face's own is read less fully:
        on a synthetic face a ``mouthLeft`` of 0.6 fits to 0.55 (0.58 at 1),
        a ``jawRight`` of 0.8 to 0.44 (0.51).
    identity_method : {"map", "paper"}
        ``"map"``: the MAP identity under the N(0, 1) prior on ICT's modes (one
        regularised solve). ``"paper"``: eq. 4–6, least squares over 200 sample
        faces, solved with the pseudo-inverse because its normal matrix is
        singular (kept for comparison).
    iterations : int
        Gauss–Newton rounds (contour, then pose, identity and expression
        together) for a photo or the first frame of a track.
    video_iterations : int
        Rounds for later frames, which start from the previous frame's
        pose, identity and expression: on the embedded clips one round gives
        the same pose accuracy and jitter as two or three.
    landmark_sigma_cm : float
        Expected landmark error, in model centimetres: weighs the landmarks
        against the prior. 1 px at a 300 px wide face is 0.05 cm; face-mesh
        landmarks mapped to iBUG are off by about 0.3 cm. The default sits
        between: the synthetic benchmark is best at 0.1, real landmarks' bias
        should not be read as identity.
    expression_prior : float
        Weight of ``|expression|²`` against the landmark term (σ-scaled). It
        keeps blendshapes that move the landmarks by a millimetre or two at
        zero, so they do not soak up identity; large ones (jaw, smile, blink)
        are barely affected. 20 is the best of a sweep on the synthetic
        benchmark.
    fit_expression : bool
        Solve the bounded expression weights; off fits a neutral face.
    identity_limit : float
        Identity coefficients are clipped to ±this many standard deviations,
        a guard for wild landmarks (the prior alone keeps them near ±3).
    robust_threshold : float
        Huber threshold in robust standard deviations of the reprojection
        error: landmarks further off are down-weighted.
    view_bin_deg : float
        Over a video the identity evidence is kept per view, a bin of yaw and
        pitch this many degrees wide (:mod:`stream_cari.fitting.evidence`).
    frames_per_view : float
        The most frames' worth of evidence one view counts for: frames of one
        view err alike, so a hundred of them must not outweigh the prior (their
        evidence is averaged, not added).
    max_evidence_frames : float
        The most frames' worth of evidence all views count for together: the
        errors of neighbouring views lean the same way as well, and uncapped,
        a long clip's many views take the identity out of the prior's range.
        4 keeps the shared clips' identities about as far from the mean as a
        face drawn from the prior, and brings the rendered head turns of
        ``benchmarks/scan_landmarks.py`` closest.
    identity_interval : int
        Over a video the identity evidence is added (counted for the frames
        since the last time: consecutive views are nearly the same) and the
        identity updated every this many frames. Less often saves part of the
        fit's time, but the identity then moves in steps: a still head's
        caricature changes more from frame to frame
        (``benchmarks/caricature_quality.py``), so the default is every frame.
    paper_samples : int
        Sample faces of the paper's raw SMM (eq. 1).
    dense_source : {"model", "tps"}
        Which dense mesh feeds the caricature: ``"model"`` the full ICT
        reconstruction from the fitted coefficients (default: the better one
        in ``benchmarks/fit_synthetic.py``), ``"tps"`` the GFM warped to the
        fitted sparse face (the paper's).
    held_identity : tuple of float, optional
        The person's identity (ICT's coefficients, standard deviations),
        known beforehand: every frame fits pose and expression to it, and no
        evidence moves it. ``batch`` fits a long clip's identity once over the
        whole clip and holds it in each of the segments it processes at once,
        so that every segment shows the same face. None (default): fitted.
    held_detail : tuple of tuple of float, optional
        The person's landmark detail at the 60 sparse points (60 rows of x,
        y, z, model cm; :mod:`stream_cari.fitting.detail`), known beforehand
        and held as ``held_identity`` is. None (default): gathered over the video.
    """

    landmarks: str = "mesh"
    mesh_sigma_cm: float = 0.3
    depth_sigma_cm: float = 0.0
    network_relief: bool = False
    expression_sparsity: float = 10.0
    sideways_sparsity: float = 2.0
    identity_method: str = "map"
    iterations: int = 2
    video_iterations: int = 1
    landmark_sigma_cm: float = 0.15
    expression_prior: float = 20.0
    fit_expression: bool = True
    identity_limit: float = 4.0
    robust_threshold: float = 2.5
    view_bin_deg: float = 10.0
    frames_per_view: float = 1.0
    max_evidence_frames: float = 4.0
    identity_interval: int = 1
    paper_samples: int = 200
    dense_source: str = "model"
    held_identity: tuple[float, ...] | None = None
    held_detail: tuple[tuple[float, float, float], ...] | None = None

    def __post_init__(self) -> None:
        if self.held_identity is not None and not all(math.isfinite(value) for value in self.held_identity):
            raise InputError("fit held_identity must hold finite numbers")
        if self.held_detail is not None:
            if len(self.held_detail) != 60 or not all(len(row) == 3 for row in self.held_detail):
                raise InputError("fit held_detail must be 60 rows of x, y, z")
            if not all(isinstance(value, (int, float)) and math.isfinite(value)
                       for row in self.held_detail for value in row):
                raise InputError("fit held_detail must hold finite numbers")
        if self.landmarks not in FIT_LANDMARKS:
            raise InputError(f"landmarks must be one of {FIT_LANDMARKS}, got {self.landmarks!r}")
        if self.identity_method not in IDENTITY_METHODS:
            raise InputError(f"identity_method must be one of {IDENTITY_METHODS}, got {self.identity_method!r}")
        if self.dense_source not in DENSE_SOURCES:
            raise InputError(f"dense_source must be one of {DENSE_SOURCES}, got {self.dense_source!r}")
        if self.iterations < 1 or self.video_iterations < 1:
            raise InputError(f"fit iterations must be >= 1, got {self.iterations} and {self.video_iterations}")
        for name in ("landmark_sigma_cm", "mesh_sigma_cm", "identity_limit", "robust_threshold", "view_bin_deg",
                     "frames_per_view", "max_evidence_frames"):
            if not 0.0 < getattr(self, name) < float("inf"):
                raise InputError(f"fit {name} must be finite and > 0, got {getattr(self, name)}")
        if self.depth_sigma_cm != 0.0 and not MIN_DEPTH_SIGMA_CM <= self.depth_sigma_cm <= MAX_DEPTH_SIGMA_CM:
            raise InputError(f"fit depth_sigma_cm must be 0 (no depth) or in [{MIN_DEPTH_SIGMA_CM:g}, "
                             f"{MAX_DEPTH_SIGMA_CM:g}], got {self.depth_sigma_cm}")
        for name in ("expression_prior", "expression_sparsity", "sideways_sparsity"):
            if not 0.0 <= getattr(self, name) < float("inf"):
                raise InputError(f"fit {name} must be finite and >= 0, got {getattr(self, name)}")
        if self.identity_interval < 1:
            raise InputError(f"fit identity_interval must be >= 1, got {self.identity_interval}")
        if self.paper_samples < 1:
            raise InputError(f"fit paper_samples must be >= 1, got {self.paper_samples}")

    @property
    def takes_depth(self) -> bool:
        """Whether the fit takes the face-mesh network's depth: the face-mesh points, the MAP identity and a
        ``depth_sigma_cm`` above 0 (the paper's 60 points and its eq. 5–6 are in the image plane)."""
        return self.landmarks == "mesh" and self.identity_method == "map" and self.depth_sigma_cm > 0.0

    @property
    def takes_relief(self) -> bool:
        """Whether the face-mesh points are matched at the network's relief (``network_relief`` with
        ``landmarks="mesh"``; the paper's 60 points are not the network's)."""
        return self.landmarks == "mesh" and self.network_relief


RENDER_MODES = ("overlay", "avatar")
RENDER_STYLES = ("textured", "cartoon")
AVATAR_CAMERAS = ("follow", "fixed")


@dataclass(frozen=True)
class RenderConfig:
    """How the caricature is drawn.

    Attributes
    ----------
    mode : {"overlay", "avatar"}
        ``overlay``: the caricature over the frame at the person's pose, its
        border faded into the frame, the rest of the frame untouched (the
        video-call look). ``avatar``: the textured head alone on a background.
    style : {"textured", "cartoon"}
        ``cartoon``: cel-shaded bands, flattened colours and an outline.
    background_bgr : (int, int, int)
        Avatar background colour (B, G, R).
    background_image : str or None
        Avatar background picture, scaled to the frame; overrides the colour.
    camera : {"follow", "fixed"}
        Avatar camera: where the person is (``follow``) or a centred, frontal
        head (``fixed``).
    turntable_deg : float
        Avatar only: swing the head about the vertical axis by up to this many
        degrees (0.25 Hz), to show it is 3D.
    ambient : float
        Share of light that does not depend on the surface direction. The
        light comes from the camera, so a surface facing it shows the texture
        unchanged; ambient sets how dark surfaces turned away become.
    feather_cm : float
        Overlay: how far in from the face's border the caricature fades in.
    outline_cm : float
        Cartoon outline width.
    texture_scale : float
        Size of the kept texture relative to the full 768 × 512 atlas. Half
        (the default) is enough for video, where the inner face is drawn from
        the live frame and the texture covers the sides, and it makes baking
        and filling four times cheaper; ``photo`` always uses at least the
        full size, for the exported mesh.
    """

    mode: str = "overlay"
    style: str = "textured"
    background_bgr: tuple[int, int, int] = (64, 56, 48)
    background_image: str | None = None
    camera: str = "follow"
    turntable_deg: float = 0.0
    ambient: float = 0.6
    feather_cm: float = 1.5
    outline_cm: float = 0.12
    texture_scale: float = 0.5

    def __post_init__(self) -> None:
        for name, allowed in (("mode", RENDER_MODES), ("style", RENDER_STYLES), ("camera", AVATAR_CAMERAS)):
            if getattr(self, name) not in allowed:
                raise InputError(f"render {name} must be one of {allowed}, got {getattr(self, name)!r}")
        if len(self.background_bgr) != 3 or not all(0 <= c <= 255 for c in self.background_bgr):
            raise InputError(f"background colour must be three values in 0–255, got {self.background_bgr}")
        if not 0.0 <= self.ambient <= 1.0:
            raise InputError(f"ambient must be in [0, 1], got {self.ambient}")
        for name in ("feather_cm", "outline_cm"):
            if not 0.0 <= getattr(self, name) < float("inf"):
                raise InputError(f"render {name} must be a finite number >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.turntable_deg <= MAX_TURNTABLE_DEG:
            raise InputError(f"render turntable_deg must be in [0, {MAX_TURNTABLE_DEG:g}], got {self.turntable_deg}")
        if not 0.0 < self.texture_scale <= 4.0:
            raise InputError(f"render texture_scale must be in (0, 4], got {self.texture_scale}")
