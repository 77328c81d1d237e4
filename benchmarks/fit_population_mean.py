"""Fit the population norm of :mod:`stream_cari.model.population`: the mean identity and landmark detail of real people.

Every person in the shared data counts once. The clips in
``../shared/recordings`` are fitted as ``stream-cari fit`` fits them, with the
identity gathered over the clip. ``hamilton_stage`` is left out: it has
several small faces and no one person. Each annotated photo in
``../shared/faces`` is fitted alone. Frames of one 300-VW video are one
person, so their fits are averaged first. The result is the project's own
fit of these people, so the shared bias of its fits is in the norm. Rebuild
it whenever the fit changes.

The landmark detail's drift with the yaw (:class:`~stream_cari.fitting.detail.PoseDrift`)
is fitted within people, over the clips' tracked frames and the photos of one
person, each frame's detail as the residual gives it; each person's detail is
then theirs less the drift at their yaws, and the norm's the people's mean.

Writes ``stream_cari/data/population_identity.json``. The file holds no
picture or point of the data: only the mean coefficients, the mean landmark
detail at the 60 sparse points of the model and its drift with the yaw
(model cm) and how many people they come from.

    python -m benchmarks.fit_population_mean
"""

from __future__ import annotations

import json
import sys
import tempfile
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from benchmarks.common import REPO_ROOT, annotated_faces, shared_dir, track_annotated
from stream_cari.config import TrackingConfig
from stream_cari.fitting.detail import PoseDrift
from stream_cari.io.atomic import write_file_atomic
from stream_cari.io.sources import open_source
from stream_cari.jobs import run_fit
from stream_cari.model.population import POPULATION_RESOURCE
from stream_cari.stages import FitStage, LandmarkStage
from stream_cari.types import Pose
from stream_cari.vision.tracking import FaceTracker

OUTPUT = REPO_ROOT / "stream_cari" / "data" / POPULATION_RESOURCE
#: Clips without one person to fit.
LEFT_OUT_CLIPS = ("hamilton_stage.mp4",)
#: Frames per clip: enough views for the identity to settle.
CLIP_FRAMES = 300


def person_of(photo_name: str) -> str:
    """The person a photo shows: 300-VW names its frames ``300vw_<video>_<frame>``; others are one each."""
    return photo_name.rsplit("_", 1)[0] if photo_name.startswith("300vw_") else photo_name


def clip_identities() -> dict[str, np.ndarray]:
    """Each clip's person's identity, (100,), as ``stream-cari fit`` gives it."""
    identities = {}
    with tempfile.TemporaryDirectory() as scratch:
        for clip in shared_clips():
            record = run_fit(clip, json_path=Path(scratch) / f"{clip.stem}.json", max_frames=CLIP_FRAMES)
            identities[clip.stem] = np.array(record["identity"])
            print(f"{clip.stem:<24} {record['frames_used']:>4} frames  |identity| "
                  f"{np.linalg.norm(identities[clip.stem]):.1f}")
    return identities


def shared_clips() -> list[Path]:
    return sorted(p for p in (shared_dir() / "recordings").glob("*.mp4") if p.name not in LEFT_OUT_CLIPS)


@dataclass
class Views:
    """One person's frames: each frame's own landmark detail, (n, 60, 3) cm, and its yaw, (n,) degrees."""

    details: list = field(default_factory=list)
    yaws: list = field(default_factory=list)

    def add(self, detail: np.ndarray, pose: Pose) -> None:
        self.details.append(np.array(detail))
        self.yaws.append(pose.euler_degrees()[0])


def clip_views() -> dict[str, Views]:
    """Each clip's frames as the video fit tracks them, their detail without the drift taken off."""
    people = {}
    for clip in shared_clips():
        landmarks, fit_stage, views = LandmarkStage(TrackingConfig()), FitStage(raw_detail=True), Views()
        with open_source(clip) as source:
            for frame in source:
                if frame.index >= CLIP_FRAMES:
                    break
                face = landmarks(frame).face
                fit = fit_stage(face, timestamp_s=frame.timestamp_s)
                if fit:
                    views.add(fit_stage.fitter.track.detail.last, fit.pose)
        people[clip.stem] = views
    return people


def photo_people() -> tuple[dict[str, np.ndarray], dict[str, Views]]:
    """Each photographed person's identity, their photos' fits averaged, and their photos' views."""
    tracker = FaceTracker()
    fit_stage = FitStage(raw_detail=True)
    identities, views = defaultdict(list), defaultdict(Views)
    for face in annotated_faces():
        result = track_annotated(face, tracker)
        fit = fit_stage(result.face, accumulate=False) if result else None
        if fit:
            identities[person_of(face.name)].append(fit.identity)
            views[person_of(face.name)].add(fit.detail60, fit.pose)
        fit_stage.reset()
    return {person: np.mean(fits, axis=0) for person, fits in identities.items()}, dict(views)


def pose_drift(people: dict[str, Views]) -> PoseDrift:
    """The detail's change per degree of yaw, within people: each person's frames about their own mean,
    so that who turns more does not count as a drift."""
    offsets, turns = [], []
    for views in people.values():
        details, yaws = np.stack(views.details), np.asarray(views.yaws)
        offsets.append((details - details.mean(axis=0)).reshape(len(details), -1))
        turns.append(yaws - yaws.mean())
    turns, offsets = np.concatenate(turns), np.concatenate(offsets)
    return PoseDrift((turns @ offsets / (turns @ turns)).reshape(-1, 3))


def person_detail(views: Views, drift: PoseDrift) -> np.ndarray:
    """A person's detail: the mean of their frames' details less the drift at each frame's yaw; (60, 3) cm."""
    return np.mean(views.details, axis=0) - np.mean(views.yaws) * drift.per_yaw_deg


def main() -> int:
    if not (shared_dir() / "recordings").is_dir() or not annotated_faces():
        print(f"no shared clips and photos under {shared_dir()}", file=sys.stderr)
        return 1
    clips, (photos, photo_views) = clip_identities(), photo_people()
    people = clips | photos
    identities = np.stack(list(people.values()))
    mean = identities.mean(axis=0)
    views = clip_views() | photo_views
    drift = pose_drift(views)
    details = np.stack([person_detail(person_views, drift) for person_views in views.values()])
    detail = details.mean(axis=0)
    norms = np.linalg.norm(identities, axis=1)
    print(f"{len(people)} people: mean identity norm {norms.mean():.1f} σ, norm of the mean {np.linalg.norm(mean):.1f} σ "
          f"(share {np.linalg.norm(mean) / norms.mean():.2f})")
    clip_mean, photo_mean = np.mean(list(clips.values()), axis=0), np.mean(list(photos.values()), axis=0)
    print(f"clips' mean {np.linalg.norm(clip_mean):.1f} σ, photos' mean {np.linalg.norm(photo_mean):.1f} σ, "
          f"{np.linalg.norm(clip_mean - photo_mean):.1f} σ apart, cosine "
          f"{clip_mean @ photo_mean / np.linalg.norm(clip_mean) / np.linalg.norm(photo_mean):.2f}")
    print(f"detail drift: rms {np.sqrt((drift.per_yaw_deg ** 2).sum(axis=1).mean()) * 10:.3f} cm per 10° of yaw")
    print(f"landmark detail: the people's rms {np.sqrt((details ** 2).sum(axis=2).mean()):.3f} cm, their mean's "
          f"{np.sqrt((detail ** 2).sum(axis=1).mean()):.3f} cm")
    # Written beside the file and renamed over it, so that a failed run leaves the old norm whole.
    write_file_atomic(OUTPUT, json.dumps({
        "description": "mean ICT identity coefficients and landmark detail (cm, at the 60 sparse points) of real "
                       "people's fits; see stream_cari/model/population.py",
        "fitted_by": "benchmarks/fit_population_mean.py",
        "people": len(people),
        "clips": len(clips),
        "photo_people": len(photos),
        "identity": np.round(mean, 6).tolist(),
        "detail_cm": np.round(detail, 6).tolist(),
        "detail_per_yaw_deg_cm": np.round(drift.per_yaw_deg, 7).tolist(),
    }).encode())
    print(f"wrote {OUTPUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
