"""Exaggeration of the sparse face: the paper's section 3 (eq. 13–16, figure 6).

With S_a the mean sparse face (the GFM's 60 sparse vertices) and S_p the
person's sparse face, both (60, 3) in model cm. The paper's S_p goes
through the landmarks; ours is the fitted face plus the person's landmark
detail, what the landmarks show and the identity modes do not reach
(:mod:`stream_cari.fitting.detail`), and S_a has the norm's:

* **Global structure** (eq. 13–15). D = S_p − S_a; per axis, a threshold T of
  20 % of the largest |D| on that axis; coordinates whose difference passes
  it are pushed out, S_g = S_a + b D, the others stay at S_p. The equations
  as printed test D > T (only positive differences are exaggerated): that is
  ``threshold="positive"``, the symmetric |D| > T is ``threshold="symmetric"``,
  and the default ``threshold="none"`` exaggerates every difference
  (Brennan's rule; see ``CaricatureParams.threshold`` for why).
* **Local shape** (figure 6). Per organ (brows, eyes, nose, mouth, jaw), the
  mean organ is first moved so its centroid sits on the person's, then the
  same rule with the organ's own thresholds: the organ's shape is
  exaggerated, not its position.
* **Blend** (eq. 16). S_c = (1 − w) S_g + w S_l.
* **A face still** (past the paper). Each point's move S_c − S_p is softly
  held under ``max_move_cm`` (:func:`held_move`): its direction is kept, and
  a stronger caricature still moves every point further. Then no two
  neighbouring points come nearer than ``kept_gap`` of their distance in
  S_p (:func:`gap_held`), and in the face drawn, expression and all, they at
  most meet: organs exaggerated on their own do not run into each other, an
  eye does not shut, and the surface between them does not fold. A pair
  held there stays at its limit as the strength rises, so past it a
  stronger caricature no longer moves those points further.

Here b = 1 + ``STRENGTH_GAIN`` × strength, so strength 0 gives S_c = S_p
exactly. Per-organ weights scale the strength of that organ's points, in both
steps. S_a is the population's mean face by default (Brennan's norm,
:mod:`stream_cari.model.population`), ICT's mean face as an option.

Pure numpy.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.spatial import Delaunay, QhullError

from stream_cari.limits import MAX_ORGAN_WEIGHT, MAX_STRENGTH
from stream_cari.model.sparse import ORGANS, SPARSE_POINT_COUNT

#: The paper's threshold: 20 % of the largest difference on each axis.
THRESHOLD_FRACTION = 0.2
THRESHOLD_RULES = ("none", "symmetric", "positive")
#: The organs' points one organ after another, where each organ starts, and each point's organ:
#: eq. 16's per-organ steps as whole-array operations (a Python loop over the seven costs more than
#: the arithmetic).
_ORGAN_POINTS = np.concatenate(list(ORGANS.values()))
_ORGAN_SIZES = np.array([len(points) for points in ORGANS.values()])
_ORGAN_STARTS = np.concatenate([[0], np.cumsum(_ORGAN_SIZES)[:-1]])
_ORGAN_OF_POINT = np.repeat(np.arange(len(ORGANS)), _ORGAN_SIZES)
#: Presets of the local weight w (eq. 16).
STYLES = {"global": 0.0, "local": 1.0, "balanced": 0.5}
#: b − 1 per unit of strength. A fit's identity is a shrunk estimate of the person's: the prior pulls
#: it towards the mean, and on the shared talking-head clips the fitted identity's difference from the
#: population's mean face, as dlib sees it projected onto the frame, is about a quarter of the
#: person's own difference from the mean shape of real faces (``benchmarks/caricature_direction.py``).
#: At b = 2 the face moves too little to see. Strength 1 (b = 4.5), with the landmark detail and no
#: threshold, is judged a little further out than a 2D Brennan warp of 1.5× (ratio 1.33 against 1.29);
#: at a gain of 4 the judged cos fell from 0.30 to 0.22 (300 frames of each shared clip).
STRENGTH_GAIN = 3.5
#: How much the landmark detail (:mod:`stream_cari.fitting.detail`) counts in S_p − S_a against the
#: identity's difference. The detail is what the fit left over: the identity and expression took
#: what they could of each trait, and a frame's residual is spread over a centimetre and averaged over
#: the track, so it too understates the trait. On the shared clips twice the detail exaggerated along
#: the person's own deviation more closely than the detail as it is (``benchmarks/caricature_direction.py``,
#: measured before the yaw's drift was taken off: judged cos 0.39 against 0.36); three times
#: distorted more (identity 0.41).
DETAIL_GAIN = 2.0
#: How far (cm, model space) a point may move at most (:func:`held_move`). A fit's largest differences
#: from the norm are its least certain (a chin pressed up by 1.2 cm, brows raised by 0.7 cm: part of it
#: expression or pose the identity took), and unheld at b = 8 the largest moves reach 7 cm: faces
#: dlib's detector no longer finds as faces (half the sampled frames at strength 2 on the shared clips).
#: Held at 2.5 cm it finds 73 % of them against 53 %, and the judged cos at strength 2 is 0.27 against
#: 0.18. On those clips the median point moves 0.74 cm at strength 1 and keeps 99.8 % of its move (the
#: tenth most held: 96 %); at strength 2, 1.5 cm and 97 % (73 %).
MAX_MOVE_CM = 2.5
#: The average face S_a the exaggeration departs from: the mean of real people's fits (Brennan's
#: norm, :mod:`stream_cari.model.population`) or ICT's own mean face (the paper's GFM).
NORMS = ("population", "ict")
#: The share of each gap between neighbouring sparse points that the caricature keeps at least
#: (:func:`gap_held`). Unheld, the dense mesh folded over (triangles turned over against the fitted
#: face's) in up to 1120 of the face's triangles in a frame at ``balanced`` 2 on the shared clips, and
#: in ``local`` from strength 1: obama's eyes went under a fold at ``global`` 2, video_retalking_2's brows
#: came down over his eyes, ``local`` pressed the nose base into the upper lip. Keeping half of each gap,
#: at most 340 (what is left is mostly an open mouth's lips, some of the lids and nostrils, which no
#: sparse point holds), and dlib reads ``balanced`` 2 along the person's own deviation at cos 0.29
#: against 0.27 (300 frames of each clip); with a first version of the hold, keeping 35 % or 65 %
#: measured 0.24 and 0.21 against 0.29 (150 frames; ``benchmarks/caricature_direction.py --kept-gap``).
KEPT_GAP = 0.5
#: Rounds of :func:`gap_held` before one share for every move settles what is left. Pairs that share a
#: point settle together over rounds; on the shared clips' fits, at every style and strength up to 10,
#: 32 rounds give the moves 1000 do, and a call takes 0.15 ms at strength 1 (0.55 ms at 10).
GAP_ROUNDS = 32
#: How far past its limit (cm) a pair's closing may stand and count as held: a pair shortened to its
#: limit lands on it give or take a rounding, and would count as over it round after round.
GAP_TOLERANCE_CM = 1e-9
#: A point bringing this share of a pair's closing or more is shortened by the pair's whole share; one
#: bringing less, in proportion (:func:`gap_held`). Shortened by the whole share, a point that barely
#: closed a gap lost much of its move and got it back when its move turned (a jaw point jumping 17 px
#: between frames on video_retalking_3); with a quarter, the frames' moves change by over 2 mm more
#: than unheld in 3 of 2051 steps at the default, against 9.
FULL_SHARE_PART = 0.25


def default_organ_weights() -> dict[str, float]:
    return {name: 1.0 for name in ORGANS}


@dataclass(frozen=True)
class CaricatureParams:
    """How to exaggerate.

    Attributes
    ----------
    strength : float
        b = 1 + ``STRENGTH_GAIN`` × strength in eq. 13–15: 0 leaves the face
        as fitted, 1 multiplies the fit's difference from the mean by 4.5 (a
        caricature you see at a glance), 2 is strong. In [0, ``MAX_STRENGTH``].
    local_weight : float
        w of eq. 16 in [0, 1]: 0 global structure only, 1 local shape only.
    threshold : {"none", "symmetric", "positive"}
        Every difference exaggerated (Brennan's rule, default), the paper's
        ``|D| > T``, or its ``D > T`` as printed. The paper's threshold leaves
        a coordinate whose difference is under a fifth of its axis's largest
        as fitted; on the shared clips dlib judges the two alike (ratio 1.29
        and cos 0.30 against Brennan's 1.30 and 0.31), but Brennan's sparse step
        points along the person's deviation more closely.
    organ_weights : dict of str to float
        Multiplies the strength per organ (keys of ``ORGANS``), each in
        [0, ``MAX_ORGAN_WEIGHT``].
    identity_only : bool
        Exaggerate the neutral face only and add the expression back, so a
        smile stays the person's smile (default); False exaggerates the
        expressive face as fitted.
    norm : {"population", "ict"}
        Which average face is S_a: the mean of real people's fits (default),
        or ICT's mean face, whose difference from real people every fit shares.
    landmark_detail : bool
        Exaggerate the person's landmark detail too, what the landmarks show
        and the identity modes do not reach (:mod:`stream_cari.fitting.detail`;
        default), as the paper's S_p goes through the landmarks; False
        exaggerates the fitted identity alone.
    max_move_cm : float
        L of :func:`held_move`, cm, > 0: how far a point may move at most
        (default ``MAX_MOVE_CM``); ``math.inf`` moves every point the full
        S_c − S_p of eq. 13–16 ((b − 1) D where a difference passes). Past a
        strength of about 3 most points near the limit, and more strength
        changes little.
    kept_gap : float
        In [0, 1]: the share of the frontal distance between neighbouring
        sparse points of S_p that the caricature keeps at least, neighbours
        of the face drawn never passing each other (:func:`gap_held`; default
        ``KEPT_GAP``). 0 leaves the moves as eq. 13–16 and the length's hold
        give them: neighbours may then meet and pass each other (``gap_held``
        itself at 0 lets them meet, not pass).
    """

    strength: float = 1.0
    local_weight: float = STYLES["balanced"]
    threshold: str = "none"
    organ_weights: dict[str, float] = field(default_factory=default_organ_weights)
    identity_only: bool = True
    norm: str = "population"
    landmark_detail: bool = True
    max_move_cm: float = MAX_MOVE_CM
    kept_gap: float = KEPT_GAP

    def __post_init__(self) -> None:
        if not 0.0 <= self.strength <= MAX_STRENGTH:
            raise ValueError(f"strength must be a number in [0, {MAX_STRENGTH:g}], got {self.strength}")
        if not 0.0 <= self.local_weight <= 1.0:
            raise ValueError(f"local_weight must be in [0, 1], got {self.local_weight}")
        if self.threshold not in THRESHOLD_RULES:
            raise ValueError(f"threshold must be one of {THRESHOLD_RULES}, got {self.threshold!r}")
        if not self.max_move_cm > 0.0:
            raise ValueError(f"max_move_cm must be a length above 0 (cm; math.inf: no limit), got {self.max_move_cm}")
        if not 0.0 <= self.kept_gap <= 1.0:
            raise ValueError(f"kept_gap must be a share in [0, 1], got {self.kept_gap}")
        if self.norm not in NORMS:
            raise ValueError(f"norm must be one of {NORMS}, got {self.norm!r}")
        unknown = set(self.organ_weights) - set(ORGANS)
        if unknown:
            raise ValueError(f"organ_weights has unknown organs {sorted(unknown)}; known: {sorted(ORGANS)}")
        outside = {k: v for k, v in self.organ_weights.items() if not 0.0 <= v <= MAX_ORGAN_WEIGHT}
        if outside:
            raise ValueError(f"organ_weights must be numbers in [0, {MAX_ORGAN_WEIGHT:g}], got {outside}")

    @staticmethod
    def from_style(style: str, **overrides) -> "CaricatureParams":
        """A preset (``global``, ``local``, ``balanced``) with optional overrides."""
        if style not in STYLES:
            raise ValueError(f"style must be one of {tuple(STYLES)}, got {style!r}")
        return CaricatureParams(local_weight=STYLES[style], **overrides)

    def point_strengths(self) -> np.ndarray:
        """b − 1 per sparse point, shape (60,): ``STRENGTH_GAIN × strength × organ weight``."""
        strengths = np.full(SPARSE_POINT_COUNT, STRENGTH_GAIN * float(self.strength))
        for name, points in ORGANS.items():
            strengths[points] *= self.organ_weights.get(name, 1.0)
        return strengths


def exaggerate_difference(mean: np.ndarray, person: np.ndarray, strengths: np.ndarray, threshold: str,
                          limit: np.ndarray | None = None) -> np.ndarray:
    """Eq. 13–15 on one point set: push coordinates whose difference passes the threshold.

    Parameters
    ----------
    mean, person : ndarray, shape (n, 3)
        S_a and S_p (or organs of each, centroid-aligned), cm.
    strengths : ndarray, shape (n,)
        b − 1 per point.
    threshold : {"symmetric", "positive", "none"}
    limit : ndarray, shape (3,) or (n, 3), optional
        The threshold T per axis, or per point and axis (each organ's own);
        default: 20 % of this set's largest |difference| on each axis.

    Returns
    -------
    ndarray, shape (n, 3)
        S_a + b D where the difference passes, S_p elsewhere.
    """
    difference = person - mean
    if limit is None:
        limit = THRESHOLD_FRACTION * np.abs(difference).max(axis=0)
    exaggerated = mean + (1.0 + strengths[:, None]) * difference
    return np.where(_passes(difference, limit, threshold), exaggerated, person)


def passes_threshold(difference: np.ndarray, threshold: str) -> np.ndarray:
    """Which coordinates of S_p − S_a are exaggerated: past 20 % of the axis's largest |difference|.

    ``"symmetric"`` tests |D| > T, ``"positive"`` D > T as printed, ``"none"`` passes every
    coordinate; (n, 3) → (n, 3) bool.
    """
    return _passes(difference, THRESHOLD_FRACTION * np.abs(difference).max(axis=0), threshold)


def _passes(difference: np.ndarray, limit: np.ndarray, threshold: str) -> np.ndarray:
    """The threshold rule for limits given per axis (3,) or per point and axis (n, 3)."""
    if threshold == "none":
        return np.ones(np.shape(difference), bool)
    return np.abs(difference) > limit if threshold == "symmetric" else difference > limit


def departure_faces(params: CaricatureParams, norms: Mapping[str, tuple[np.ndarray, np.ndarray]],
                    fitted: np.ndarray, neutral: np.ndarray, detail: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """S_a and S_p of eq. 13: the average face the exaggeration departs from, and the face it exaggerates.

    With ``params.identity_only`` S_p is the person's neutral face, so that
    the caller, adding the exaggeration's displacement S_c − S_p to the
    fitted face, carries the expression over unchanged (a smile stays the
    person's smile); otherwise S_p is the fitted face, expression and all.
    With ``params.landmark_detail`` S_p has the person's landmark detail
    too, what the landmarks show and the identity modes do not reach (the
    paper's S_p goes through the landmarks), and S_a the norm's, each
    weighted by ``DETAIL_GAIN``.

    Parameters
    ----------
    params : CaricatureParams
        ``norm`` picks S_a, ``identity_only`` and ``landmark_detail`` S_p.
    norms : mapping of str to (ndarray, ndarray), each shape (60, 3)
        Under each name of ``NORMS``: the average face and the landmark
        detail it has (the people's mean detail, whichever the mean face), model cm.
    fitted : ndarray, shape (60, 3)
        The fitted sparse face (``FitResult.sparse60``), model cm.
    neutral : ndarray, shape (60, 3)
        The same person without expression, mean + B α, model cm.
    detail : ndarray, shape (60, 3)
        The person's landmark detail (``FitResult.detail60``), model cm.

    Returns
    -------
    norm, person : ndarray, shape (60, 3)
        S_a and S_p.
    """
    faces = (("fitted", fitted), ("neutral", neutral)) + ((("detail", detail),) if params.landmark_detail else ())
    for name, points in faces:
        if np.shape(points) != (SPARSE_POINT_COUNT, 3):
            raise ValueError(f"{name} must have shape ({SPARSE_POINT_COUNT}, 3), got {np.shape(points)}")
    if params.norm not in norms:
        raise ValueError(f"norms must hold the face of norm {params.norm!r}, got {sorted(norms)}")
    norm, norm_detail = norms[params.norm]
    person = neutral if params.identity_only else fitted
    if not params.landmark_detail:
        return norm, person
    return norm + DETAIL_GAIN * norm_detail, person + DETAIL_GAIN * detail


def caricature_sparse(mean: np.ndarray, person: np.ndarray, params: CaricatureParams,
                      drawn: np.ndarray | None = None) -> np.ndarray:
    """S_c from S_a and S_p (eq. 13–16), each move held (:func:`held_move`, :func:`gap_held`); shape (60, 3), cm.

    Parameters
    ----------
    mean : ndarray, shape (60, 3)
        S_a.
    person : ndarray, shape (60, 3)
        S_p.
    params : CaricatureParams
    drawn : ndarray, shape (60, 3), optional
        The face the move S_c − S_p will be added to (default S_p): with
        ``identity_only`` S_p is the neutral face, and the face drawn is the
        fitted one, its expression and all. :func:`gap_held` keeps S_p's gaps
        and lets no two neighbours of the drawn face pass each other.

    Raises
    ------
    ValueError
        When a face has another shape or a coordinate that is not finite.
    """
    mean = np.asarray(mean, np.float64)
    person = np.asarray(person, np.float64)
    drawn = person if drawn is None else np.asarray(drawn, np.float64)
    for name, points in (("mean", mean), ("person", person), ("drawn", drawn)):
        if points.shape != (SPARSE_POINT_COUNT, 3):
            raise ValueError(f"{name} must have shape ({SPARSE_POINT_COUNT}, 3), got {points.shape}")
        if not np.isfinite(points).all():
            raise ValueError(f"{name} must hold finite coordinates (cm), got {np.count_nonzero(~np.isfinite(points))} "
                             "that are not")
    strengths = params.point_strengths()
    global_shape = exaggerate_difference(mean, person, strengths, params.threshold)
    # Each organ: the mean organ moved onto the person's organ centroid, its difference exaggerated
    # past the organ's own threshold.
    organ_mean, organ_person = mean[_ORGAN_POINTS], person[_ORGAN_POINTS]
    centroid_shift = (np.add.reduceat(organ_person - organ_mean, _ORGAN_STARTS, axis=0)
                      / _ORGAN_SIZES[:, None])[_ORGAN_OF_POINT]
    organ_mean = organ_mean + centroid_shift
    limit = THRESHOLD_FRACTION * np.maximum.reduceat(np.abs(organ_person - organ_mean), _ORGAN_STARTS,
                                                      axis=0)[_ORGAN_OF_POINT]
    local_shape = np.empty_like(person)
    local_shape[_ORGAN_POINTS] = exaggerate_difference(organ_mean, organ_person, strengths[_ORGAN_POINTS],
                                                       params.threshold, limit)
    blended = (1.0 - params.local_weight) * global_shape + params.local_weight * local_shape
    move = held_move(blended - person, params.max_move_cm)
    if params.kept_gap > 0.0:
        move = gap_held(drawn, move, neighbour_pairs(mean), params.kept_gap, reference=person)
    return person + move


def neighbour_pairs(face: np.ndarray) -> np.ndarray:
    """The neighbouring sparse points: the edges of the Delaunay triangulation of ``face`` seen from the front.

    A video's norm is the same every frame: the pairs of the last few faces
    are kept (a triangulation costs more than the rest of eq. 13–16).

    Parameters
    ----------
    face : ndarray, shape (n, 3)
        A sparse face (the norm S_a), model cm; its x and y are the frontal view.

    Returns
    -------
    ndarray, shape (m, 2), int64
        Each edge once, lower index first: brow over eyelid, upper lid over lower, nose over lip,
        lip over chin, and so on; none when the points make no triangle (all on one line). Of
        points at one spot the triangulation keeps one, and the others have no neighbours.
    """
    frontal = np.ascontiguousarray(np.asarray(face, np.float64)[:, :2])
    return _neighbour_pairs(frontal.tobytes(), len(frontal))


@lru_cache(maxsize=8)
def _neighbour_pairs(frontal_bytes: bytes, count: int) -> np.ndarray:
    try:
        triangles = Delaunay(np.frombuffer(frontal_bytes, np.float64).reshape(count, 2)).simplices
    except QhullError:
        # Points all on one line or one spot have no triangles: no one's neighbour.
        triangles = np.zeros((0, 3), np.int64)
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [0, 2]]]), axis=1)
    pairs = np.unique(edges, axis=0).astype(np.int64)
    # Shared by every caller of the cache: read-only, so none can change another's.
    pairs.flags.writeable = False
    return pairs


def gap_held(drawn: np.ndarray, move: np.ndarray, pairs: np.ndarray, kept: float,
             reference: np.ndarray | None = None) -> np.ndarray:
    """The moves with what would close a gap between neighbours past ``1 − kept`` of it taken off.

    The gap of a pair is their frontal (x, y) distance in ``reference`` (S_p,
    the neutral face, which changes only as slowly as the identity does), and
    the closing is how much nearer the moves bring them along that line; in
    ``drawn``, the face the moves are added to, whatever its expression, two
    points may come to meet along it but not pass. Exaggerated separately,
    two organs can meet and pass (in ``local`` the nose base and the upper
    lip each move away from their own centre, onto each other), a thin
    aperture can shut (eyelids), a brow can come down over its eye: the dense
    warp then folds the surface there.

    Of a pair closed too far by e, with c₁ and c₂ how far each point moves
    towards the other (0 for one moving away or across), the moves towards
    each other are cut by e / (c₁ + c₂): each point's whole move is shortened
    by that share, or, when it brings under ``FULL_SHARE_PART`` of the
    closing, by that share times its part over ``FULL_SHARE_PART``, so that
    one barely closing the gap keeps nearly all of its move and the moves
    change smoothly from frame to frame. Each point takes the least share of
    its pairs, in rounds, as pairs that share a point settle together;
    whatever is still closed past the limit after ``GAP_ROUNDS`` is taken off
    by one share for every move, so that every pair keeps at least ``kept``
    of its gap. A move that closes no gap past the limit is left as it is.

    Parameters
    ----------
    drawn : ndarray, shape (n, 3)
        The sparse face the moves are added to, model cm.
    move : ndarray, shape (n, 3)
        The moves, cm.
    pairs : ndarray, shape (m, 2), int
        The neighbour pairs (:func:`neighbour_pairs`).
    kept : float
        The share of each gap kept at least, in [0, 1]: 0 lets neighbours meet, not pass.
    reference : ndarray, shape (n, 3), optional
        The face whose gaps are kept (default ``drawn``), model cm.

    Returns
    -------
    ndarray, shape (n, 3)
        Each point's move scaled by a share in [0, 1], cm.
    """
    first, second = pairs[:, 0], pairs[:, 1]
    reference = drawn if reference is None else reference
    separation = reference[second, :2] - reference[first, :2]
    gap = np.linalg.norm(separation, axis=1)
    along = separation / np.maximum(gap, np.finfo(np.float64).tiny)[:, None]
    # An expression that narrows a gap (lips pressed, an eye shut) narrows the room to close it, down
    # to none: in the drawn face the points meet at most.
    allowed = np.minimum((1.0 - kept) * gap, ((drawn[second, :2] - drawn[first, :2]) * along).sum(axis=1))
    allowed = np.maximum(allowed, 0.0)
    move = np.array(move, np.float64)

    def towards_each_other() -> tuple[np.ndarray, np.ndarray]:
        """How far each point of a pair moves towards the other: the closing is their sum."""
        return (move[first, :2] * along).sum(axis=1), -(move[second, :2] * along).sum(axis=1)

    for _ in range(GAP_ROUNDS):
        first_towards, second_towards = towards_each_other()
        excess = first_towards + second_towards - allowed
        over = excess > GAP_TOLERANCE_CM
        if not over.any():
            return move
        first_part, second_part = (np.maximum(part[over], 0.0) for part in (first_towards, second_towards))
        towards = first_part + second_part
        # The cut of the moves towards each other that brings the pair to its limit, the moves away
        # kept; a point that brings less than FULL_SHARE_PART of the closing takes it in proportion.
        pair_cut = excess[over] / towards
        point_share = np.ones(len(move))
        for points, part in ((first, first_part), (second, second_part)):
            weight = np.minimum(part / (FULL_SHARE_PART * towards), 1.0)
            np.minimum.at(point_share, points[over], 1.0 - pair_cut * weight)
        move *= point_share[:, None]
    # One share for every move scales every closing alike, so it brings each pair within its limit.
    closing = sum(towards_each_other())
    over = closing > allowed + GAP_TOLERANCE_CM
    if over.any():
        move *= np.min(allowed[over] / closing[over])
    return move


def held_move(move: np.ndarray, limit_cm: float) -> np.ndarray:
    """Each point's move softly held under ``limit_cm``: m |m|⁻¹ · |m| / (1 + (|m| / L)⁴)^¼.

    The held length grows with |m| (a stronger caricature still moves every
    point further) and approaches L; at L / 2 it is 98.5 % of |m|. Computed
    as m / (r (1 + r⁻⁴)^¼) for r = |m| / L past 1, so that no power overflows.

    Parameters
    ----------
    move : ndarray, shape (n, 3)
        S_c − S_p per point, cm.
    limit_cm : float
        L, cm; ``math.inf`` leaves every move as it is.

    Returns
    -------
    ndarray, shape (n, 3)
        The held moves, each along its own move.
    """
    ratio = np.linalg.norm(move, axis=1, keepdims=True) / limit_cm
    small, large = np.minimum(ratio, 1.0), np.maximum(ratio, 1.0)
    return move * np.where(ratio <= 1.0, (1.0 + small ** 4) ** -0.25, 1.0 / (large * (1.0 + large ** -4) ** 0.25))
