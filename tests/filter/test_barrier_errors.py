"""on_barrier_error: a barrier that raises or returns NaN either reaches the caller or brakes, and says so."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from safefilter import BarrierError, ConfigError, FilterStatus, FunctionBarrier, SafetyFilter

BOX = ([-1.0, -1.0], [1.0, 1.0])


def _raising():
    def h_next(obs, u):
        if obs == "bad":
            raise RuntimeError("lidar died")
        return 0.5 - u[..., 0]

    return FunctionBarrier(h_now=lambda o: 0.0, h_next=h_next, gamma=0.5, name="lidar")


def _nan_now():
    return FunctionBarrier(h_now=lambda o: math.nan if o == "bad" else 0.0,
                           h_next=lambda o, u: 0.5 - u[..., 0] + 0.0 * torch.zeros(()), gamma=0.5, name="nan")


def test_the_default_raises():
    flt = SafetyFilter([_raising()], *BOX)
    assert flt.on_barrier_error == "raise"
    with pytest.raises(BarrierError, match="lidar died"):
        flt.filter(np.array([0.9, 0.0]), "bad")
    with pytest.raises(BarrierError, match="lidar died"):
        flt.filter_batch(np.array([[0.9, 0.0], [0.1, 0.0]]), "bad")


@pytest.mark.parametrize("make, match", [(_raising, "lidar died"), (_nan_now, "non-finite")])
def test_brake_returns_the_backup_with_its_own_status(make, match):
    other = FunctionBarrier(h_now=lambda o: 1.0, h_next=lambda o, u: 1.0 - u[..., 1] ** 2, gamma=0.5, name="ok")
    flt = SafetyFilter([other, make()], *BOX, on_barrier_error="brake", backup=[0.0, 0.2])
    res = flt.filter(np.array([0.9, 0.3]), "bad")
    assert res.status is FilterStatus.FALLBACK_BARRIER_ERROR
    np.testing.assert_array_equal(res.u, [0.0, 0.2])
    assert match in res.message and "backup command" in res.message
    assert all(math.isnan(v) for v in [*res.h_now.values(), *res.h_next.values(), *res.margin.values()])
    assert res.n_linearizations == 0 and res.solver_status is None
    # the same filter goes on normally once the barrier works again
    ok = flt.filter(np.array([0.9, 0.3]), "good")
    assert ok.status is FilterStatus.PROJECTED and ok.u[0] == pytest.approx(0.5)


def test_brake_in_a_batch_gives_every_row_the_backup():
    flt = SafetyFilter([_raising()], *BOX, on_barrier_error="brake")
    res = flt.filter_batch(np.array([[0.9, 0.0], [0.1, 0.5], [2.0, 0.0]]), "bad")
    assert (res.status == FilterStatus.FALLBACK_BARRIER_ERROR).all()
    np.testing.assert_array_equal(res.u, np.zeros((3, 2)))
    assert res.clipped.tolist() == [False, False, True]
    assert np.isnan(res.h_next["lidar"]).all() and "lidar died" in res.message
    good = flt.filter_batch(np.array([[0.9, 0.0], [0.1, 0.5]]), "good")
    assert good.status.tolist() == [FilterStatus.PROJECTED, FilterStatus.PASSED]


def test_bad_commands_are_still_input_errors_and_the_option_is_checked():
    from safefilter import InputError

    flt = SafetyFilter([_raising()], *BOX, on_barrier_error="brake")
    with pytest.raises(InputError):
        flt.filter(np.array([np.nan, 0.0]), "bad")
    with pytest.raises(ConfigError, match="on_barrier_error"):
        SafetyFilter([_raising()], *BOX, on_barrier_error="ignore")
