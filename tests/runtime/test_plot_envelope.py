"""Thinning series for figures keeps every peak (so every limit violation shows)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from exo_hil.report.plots import envelope


@settings(max_examples=60, deadline=None)
@given(
    y=arrays(np.float64, st.integers(1, 30_000), elements=st.floats(-1e6, 1e6)),
    points=st.integers(4, 5000),
)
def test_envelope_keeps_the_extremes_of_every_stretch(y: np.ndarray, points: int) -> None:
    t = np.arange(len(y)) * 1e-3
    tt, yy = envelope(t, y, points)
    n = len(y)
    bucket = -(-2 * n // points)  # samples per bucket (two kept of each), tail kept whole
    assert len(tt) == len(yy) <= (n if n <= points else points + 2 + bucket)
    assert np.all(np.diff(tt) > 0)  # time order, no sample twice
    # every kept point is a real sample, and the extremes are kept
    assert np.array_equal(yy, y[np.round(tt * 1e3).astype(int)])
    assert yy.max() == y.max() and yy.min() == y.min()


def test_a_single_spike_survives_thinning() -> None:
    y = np.zeros(20_000)
    y[12_345] = 0.0201  # one sample just over a 0.02 limit
    tt, yy = envelope(np.arange(20_000) * 1e-3, y, 2000)
    assert len(yy) <= 2000 + 20
    assert 0.0201 in yy and abs(tt[np.argmax(yy)] - 12.345) < 1e-9
