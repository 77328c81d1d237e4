"""Brennan's norm: the average face of real people, as the fit sees them.

A caricature exaggerates a face against the mean of the faces its viewers
know. ICT's mean face is not that mean: every fit of a real person differs
from it in much the same way (part of it the people, part of it the fit), and
exaggerating that shared difference gives everyone the same deformation. The
norm here is the mean identity of many real people's fits, made with the
project's own fit so that its shared bias is in the norm too:
``stream_cari/data/population_identity.json``, written by
``benchmarks/fit_population_mean.py``. Rebuild it when the fit changes.

Pure numpy.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources

import numpy as np

POPULATION_RESOURCE = "population_identity.json"


@dataclass(frozen=True)
class PopulationNorm:
    """The mean identity of real people's fits.

    Attributes
    ----------
    identity : ndarray, shape (100,), float64
        Mean identity coefficients, ICT standard deviations.
    people : int
        How many people it is the mean of.
    """

    identity: np.ndarray
    people: int

    @staticmethod
    def load(text: str | None = None, identity_count: int = 100) -> "PopulationNorm":
        """The packaged norm (or one from ``text``, the JSON file's content).

        Raises
        ------
        ValueError
            A file with the wrong number of coefficients, values that are not
            finite, or fewer than two people.
        """
        text = text if text is not None else (
            resources.files("stream_cari.data").joinpath(POPULATION_RESOURCE).read_text())
        record = json.loads(text)
        identity = np.asarray(record.get("identity", []), np.float64)
        people = int(record.get("people", 0))
        if identity.shape != (identity_count,) or not np.isfinite(identity).all():
            raise ValueError(f"{POPULATION_RESOURCE}: identity must be {identity_count} finite numbers, "
                             f"got shape {identity.shape}")
        if people < 2:
            raise ValueError(f"{POPULATION_RESOURCE}: a mean of real people needs at least 2, got {people}")
        return PopulationNorm(identity, people)
