"""Constant-memory quantiles of per-frame figures, against numpy's over the same values."""

import numpy as np

from stream_cari.timings import BIN_RATIO, Timings


def test_quantiles_come_within_half_a_bin_of_numpys_in_fixed_memory():
    timings = Timings()
    assert timings.median_p95() == {} and len(timings) == 0
    values = np.random.default_rng(5).gamma(4.0, 6.0, 20_000)
    bins = timings.counts.size
    for value in values:
        timings.add(float(value))
    timings.add(1e9)  # a frame stuck for minutes lands in the last bin
    figures = timings.median_p95()
    half_bin = np.sqrt(BIN_RATIO)
    assert np.median(values) / half_bin <= figures["median_ms"] <= np.median(values) * half_bin
    assert np.percentile(values, 95) / half_bin <= figures["p95_ms"] <= np.percentile(values, 95) * half_bin
    assert timings.counts.size == bins and len(timings) == values.size + 1
    assert timings.counts.nbytes < 20_000


def test_figures_too_small_to_time_read_back_as_nothing():
    # A stage that had nothing to do on most frames (the texture's, between bakes).
    timings = Timings()
    for value in [0.0, -0.001, 0.0, 5.0]:
        timings.add(value)
    assert timings.median_p95()["median_ms"] == 0.0
    assert 5.0 / BIN_RATIO < timings.median_p95()["p95_ms"] < 5.0 * BIN_RATIO


def test_one_series_takes_in_another():
    first, second = Timings(), Timings()
    for value in (1.0, 2.0):
        first.add(value)
    for value in (30.0, 40.0, 50.0):
        second.add(value)
    first.extend(second)
    assert len(first) == 5 and 30.0 / BIN_RATIO < first.median_p95()["median_ms"] < 30.0 * BIN_RATIO
