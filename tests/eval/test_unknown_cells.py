"""The helpers of ``benchmarks/unknown_cells.py``: exact answers on small patches."""

from __future__ import annotations

from pathlib import Path

import numpy as np

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def _script(benchmark_script, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))  # it imports sensor_faults beside it
    return benchmark_script("unknown_cells")


def test_an_enclosed_cell_needs_known_cells_on_all_four_sides(benchmark_script, monkeypatch):
    uc = _script(benchmark_script, monkeypatch)
    p = np.zeros((1, 5, 4))
    p[0, 2, 1] = np.nan  # inside: known left, right, above, below
    p[0, 0, 2] = np.nan  # top row: nothing known above it
    p[0, 3, 3] = np.nan  # last column: nothing known right of it
    assert uc.enclosed_share(p)[0] == 1 / 20
    p[0, 2, 0] = p[0, 2, 2] = p[0, 2, 3] = np.nan  # the whole row unknown: no known cell left or right
    assert uc.enclosed_share(p)[0] == 0.0


def test_the_dilation_fill_takes_the_highest_known_height_within_reach(benchmark_script, monkeypatch):
    uc = _script(benchmark_script, monkeypatch)
    p = np.zeros((1, 1, 7))
    p[0, 0, 0] = 0.3
    p[0, 0, 1:] = np.nan
    filled = uc.dilation_fill(p, 2, -0.06)[0, 0]
    np.testing.assert_allclose(filled, [0.3, 0.3, 0.3, -0.06, -0.06, -0.06, -0.06], rtol=1e-6)
    assert np.array_equal(uc.dilation_fill(np.full((1, 2, 2), 0.1), 5, -0.06), np.full((1, 2, 2), 0.1, dtype=np.float32))


def test_the_offset_is_the_least_that_reaches_the_false_safe_rate(benchmark_script, monkeypatch):
    uc = _script(benchmark_script, monkeypatch)
    h = np.array([0.5, 0.2, 0.1, -0.1, 0.3])
    lab = np.array([True, True, True, True, False])  # four unsafe samples, three of them at h >= 0
    c = uc.offset_for(h, lab, 0.25)  # one of four may stay safe: 0.5
    assert ((h[lab] - c) >= 0).sum() == 1 and ((h[lab] - np.nextafter(c, -1)) >= 0).sum() == 2
    assert uc.offset_for(h, lab, 1.0) == 0.0
