"""Fit the population norm of :mod:`stream_cari.model.population`: the mean identity and landmark detail of real people.

Every person in the shared data counts once. The clips in
``../shared/recordings`` are fitted as ``stream-cari fit`` fits them, with the
identity gathered over the clip. ``hamilton_stage`` is left out: it has
several small faces and no one person. Each annotated photo in
``../shared/faces`` is fitted alone. Frames of one 300-VW video are one
person, so their fits are averaged first. The result is the project's own
fit of these people, so the shared bias of its fits is in the norm. Rebuild
it whenever the fit changes.

Writes ``stream_cari/data/population_identity.json``. The file holds no
picture or point of the data: only the mean coefficients, the mean landmark
detail at the 60 sparse points of the model (model cm) and how many people
they come from.

    python -m benchmarks.fit_population_mean
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np

from benchmarks.common import REPO_ROOT, annotated_faces, shared_dir, track_annotated
from stream_cari.jobs import run_fit
from stream_cari.model.population import POPULATION_RESOURCE
from stream_cari.stages import FitStage
from stream_cari.vision.tracking import FaceTracker

OUTPUT = REPO_ROOT / "stream_cari" / "data" / POPULATION_RESOURCE
#: Clips without one person to fit.
LEFT_OUT_CLIPS = ("hamilton_stage.mp4",)
#: Frames per clip: enough views for the identity to settle.
CLIP_FRAMES = 300


def person_of(photo_name: str) -> str:
    """The person a photo shows: 300-VW names its frames ``300vw_<video>_<frame>``; others are one each."""
    return photo_name.rsplit("_", 1)[0] if photo_name.startswith("300vw_") else photo_name


def clip_people() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each clip's person: (identity (100,), landmark detail (60, 3) cm) as ``stream-cari fit`` gives them."""
    clips = sorted(p for p in (shared_dir() / "recordings").glob("*.mp4") if p.name not in LEFT_OUT_CLIPS)
    people = {}
    with tempfile.TemporaryDirectory() as scratch:
        for clip in clips:
            record = run_fit(clip, json_path=Path(scratch) / f"{clip.stem}.json", max_frames=CLIP_FRAMES)
            people[clip.stem] = np.array(record["identity"]), np.array(record["sparse60_detail_cm"])
            print(f"{clip.stem:<24} {record['frames_used']:>4} frames  |identity| "
                  f"{np.linalg.norm(people[clip.stem][0]):.1f}")
    return people


def photo_people() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each photographed person: (identity, landmark detail), their photos' fits averaged."""
    tracker = FaceTracker()
    fit_stage = FitStage()
    by_person = defaultdict(list)
    for face in annotated_faces():
        result = track_annotated(face, tracker)
        fit = fit_stage(result.face, accumulate=False) if result else None
        if fit:
            by_person[person_of(face.name)].append((fit.identity, fit.detail60))
        fit_stage.reset()
    return {person: (np.mean([identity for identity, _ in fits], axis=0),
                     np.mean([detail for _, detail in fits], axis=0))
            for person, fits in by_person.items()}


def main() -> int:
    if not (shared_dir() / "recordings").is_dir() or not annotated_faces():
        print(f"no shared clips and photos under {shared_dir()}", file=sys.stderr)
        return 1
    clip_fits, photo_fits = clip_people(), photo_people()
    people = clip_fits | photo_fits
    identities = np.stack([identity for identity, _ in people.values()])
    mean = identities.mean(axis=0)
    detail = np.mean([detail for _, detail in people.values()], axis=0)
    clips = {name: identity for name, (identity, _) in clip_fits.items()}
    photos = {name: identity for name, (identity, _) in photo_fits.items()}
    norms = np.linalg.norm(identities, axis=1)
    print(f"{len(people)} people: mean identity norm {norms.mean():.1f} σ, norm of the mean {np.linalg.norm(mean):.1f} σ "
          f"(share {np.linalg.norm(mean) / norms.mean():.2f})")
    clip_mean, photo_mean = np.mean(list(clips.values()), axis=0), np.mean(list(photos.values()), axis=0)
    print(f"clips' mean {np.linalg.norm(clip_mean):.1f} σ, photos' mean {np.linalg.norm(photo_mean):.1f} σ, "
          f"{np.linalg.norm(clip_mean - photo_mean):.1f} σ apart, cosine "
          f"{clip_mean @ photo_mean / np.linalg.norm(clip_mean) / np.linalg.norm(photo_mean):.2f}")
    details = np.stack([detail for _, detail in people.values()])
    print(f"landmark detail: the people's rms {np.sqrt((details ** 2).sum(axis=2).mean()):.3f} cm, their mean's "
          f"{np.sqrt((detail ** 2).sum(axis=1).mean()):.3f} cm")
    # Written beside the file and renamed over it, so that a failed run leaves the old norm whole.
    partial = OUTPUT.with_name(OUTPUT.name + ".partial")
    partial.write_text(json.dumps({
        "description": "mean ICT identity coefficients and landmark detail (cm, at the 60 sparse points) of real "
                       "people's fits; see stream_cari/model/population.py",
        "fitted_by": "benchmarks/fit_population_mean.py",
        "people": len(people),
        "clips": len(clips),
        "photo_people": len(photos),
        "identity": np.round(mean, 6).tolist(),
        "detail_cm": np.round(detail, 6).tolist(),
    }))
    os.replace(partial, OUTPUT)
    print(f"wrote {OUTPUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
