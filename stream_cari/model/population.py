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

from dataclasses import dataclass

import numpy as np

from stream_cari.data import package_record
from stream_cari.errors import PackageDataError
from stream_cari.fitting.detail import PoseDrift
from stream_cari.model.sparse import SPARSE_POINT_COUNT

POPULATION_RESOURCE = "population_identity.json"
#: A mean of people lies well inside the N(0, 1) prior: a coefficient past this is a damaged file.
MAX_MEAN_COEFFICIENT = 10.0
#: The landmarks' convention against ICT's surface is millimetres: a mean detail past this (cm) is a damaged file.
MAX_MEAN_DETAIL_CM = 2.0
#: The detail's drift with the pose is a fraction of a millimetre a degree: past this (cm a degree), a damaged file.
MAX_DRIFT_CM_PER_DEG = 0.05


@dataclass(frozen=True)
class PopulationNorm:
    """The mean identity of real people's fits.

    Attributes
    ----------
    identity : ndarray, shape (100,), float64
        Mean identity coefficients, ICT standard deviations.
    people : int
        How many people it is the mean of.
    detail : ndarray, shape (60, 3), float64
        Their mean landmark detail at the sparse points, model cm
        (:mod:`stream_cari.fitting.detail`): the part of every fit's residual
        that is the landmarks' convention against ICT's surface, not a person.
    drift : PoseDrift
        How every person's detail moves as the head turns (a fit's error,
        taken off each frame's detail).
    """

    identity: np.ndarray
    people: int
    detail: np.ndarray
    drift: PoseDrift

    @staticmethod
    def load(text: str | None = None, identity_count: int = 100) -> "PopulationNorm":
        """The packaged norm, or one read from ``text``.

        Parameters
        ----------
        text : str, optional
            The content of a norm file (JSON: ``identity``, a list of
            ``identity_count`` numbers, ``detail_cm`` and ``detail_per_yaw_deg_cm``,
            60 rows of 3 numbers each, and ``people``, an integer ≥ 2);
            default: the packaged ``stream_cari/data/population_identity.json``.
        identity_count : int
            The face model's number of identity modes.

        Returns
        -------
        PopulationNorm

        Raises
        ------
        PackageDataError
            The file is not JSON, or its coefficients are not ``identity_count``
            finite numbers within the prior's range, or its detail and drift not
            60 × 3 finite numbers within ``MAX_MEAN_DETAIL_CM`` and
            ``MAX_DRIFT_CM_PER_DEG``, or ``people`` is not an integer of at least 2.
        """
        record = package_record(POPULATION_RESOURCE, text)
        values, people = record.get("identity"), record.get("people")
        if (not isinstance(values, list) or len(values) != identity_count
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)):
            raise PackageDataError(f"{POPULATION_RESOURCE}: identity must be a list of {identity_count} numbers")
        identity = np.asarray(values, np.float64)
        if not np.isfinite(identity).all() or np.abs(identity).max(initial=0.0) > MAX_MEAN_COEFFICIENT:
            raise PackageDataError(f"{POPULATION_RESOURCE}: identity must be {identity_count} finite numbers within "
                                   f"±{MAX_MEAN_COEFFICIENT:g} standard deviations")
        if not isinstance(people, int) or isinstance(people, bool) or people < 2:
            raise PackageDataError(f"{POPULATION_RESOURCE}: people must be an integer of at least 2 (a mean of real "
                                   f"people), got {people!r}")
        detail = _points(record, "detail_cm", MAX_MEAN_DETAIL_CM)
        drift = PoseDrift(_points(record, "detail_per_yaw_deg_cm", MAX_DRIFT_CM_PER_DEG))
        return PopulationNorm(identity, people, detail, drift)


def _points(record: dict, key: str, bound: float) -> np.ndarray:
    """A norm file's 60 × 3 array under ``key``, each value within ±``bound``, or PackageDataError saying
    what is wrong."""
    rows = record.get(key)
    if (not isinstance(rows, list) or len(rows) != SPARSE_POINT_COUNT
            or not all(isinstance(row, list) and len(row) == 3 for row in rows)
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for row in rows for v in row)):
        raise PackageDataError(f"{POPULATION_RESOURCE}: {key} must be {SPARSE_POINT_COUNT} rows of 3 numbers")
    points = np.asarray(rows, np.float64)
    if not np.isfinite(points).all() or np.abs(points).max() > bound:
        raise PackageDataError(f"{POPULATION_RESOURCE}: {key} must be finite numbers within ±{bound:g}")
    return points
