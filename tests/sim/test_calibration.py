"""Calibration of the MuJoCo crawler against what a 1/10-scale crawler does.

* flat ground: forward speed and turn rate track the command;
* side slopes: driving along a 20° slope is safe, a 45° slope rolls it over;
* ledges: a step of two wheel radii (0.12 m) strands it, half a radius (0.03 m) does not.

Events are judged by the same detector and criteria the environment and the
T-CBF labels use (10 Hz samples).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco")

from safefilter.criteria import DEFAULT_CRITERIA  # noqa: E402
from safefilter.robot import V4W  # noqa: E402
from safefilter.sim.events import EventDetector  # noqa: E402
from safefilter.sim.world import World  # noqa: E402
from safefilter.terrain import HeightMap  # noqa: E402

RES = 0.02
NX, NY = 150, 100  # 3.0 m × 2.0 m


def grid():
    x = np.arange(NX)[:, None] * RES * np.ones((1, NY))
    y = np.ones((NX, 1)) * np.arange(NY)[None, :] * RES
    return x, y


def drive(world: World, v: float, omega: float, seconds: float, *, stop_on_event: bool = True):
    """Drive a constant command, sampling at 10 Hz; returns (event or None, states (T, 12))."""
    det = EventDetector(DEFAULT_CRITERIA, bounds=world.heightmap.extent)
    det.update(0.0, world.state().as_vector(), (0.0, 0.0))
    world.set_command(v, omega)
    states = []
    event = None
    for _ in range(int(round(seconds * 10))):
        world.step(50)
        s = world.state().as_vector()
        states.append(s)
        event = det.update(world.time, s, (v, omega))
        if event is not None and stop_on_event:
            break
    return event, np.array(states)


@pytest.fixture(scope="module")
def flat():
    return World(HeightMap(np.zeros((NX, NY)), RES))


@pytest.mark.parametrize("v", [0.5, 1.0])
def test_flat_speed_tracks_the_command(flat, v):
    flat.reset((0.3, 1.0, 0.0))
    event, states = drive(flat, v, 0.0, 1.5)
    assert event is None
    after_1s = states[10:]  # samples from t = 1.1 s
    assert np.all(np.abs(after_1s[:, 6] - v) <= 0.1 * v)  # body-frame forward speed
    assert np.all(np.abs(after_1s[:, 1] - 1.0) < 0.01)  # and straight


@pytest.mark.parametrize("omega", [0.5, -0.5])
def test_flat_turn_rate_tracks_the_command(flat, omega):
    flat.reset((0.6, 1.0, 0.0))
    event, states = drive(flat, 0.6, omega, 2.0)
    assert event is None
    yaw = np.unwrap(states[:, 5])
    rate = (yaw[-1] - yaw[9]) / (len(yaw) - 10) * 10  # mean yaw rate from t = 1 s to 2 s
    assert rate == pytest.approx(omega, rel=0.15)


def side_slope(deg: float) -> HeightMap:
    _, y = grid()
    return HeightMap(math.tan(math.radians(deg)) * (y - 1.0), RES)


@pytest.mark.parametrize("deg, rolls_over", [(20.0, False), (45.0, True)])
def test_side_slope_rollover(deg, rolls_over):
    # heading along the contour (+x), the slope rises to the robot's left
    w = World(side_slope(deg))
    w.reset((0.4, 1.0, 0.0))
    _, states = drive(w, 0.4, 0.0, 3.0, stop_on_event=False)
    det = EventDetector(DEFAULT_CRITERIA)
    events = [det.update(0.1 * (k + 1), s, (0.4, 0.0)) for k, s in enumerate(states)]
    if rolls_over:
        assert "rollover" in events
        # and it really went over (past the static tip angle, ≈ 47° roll), not just leaned
        assert np.max(np.abs(states[:, 3])) > math.radians(80.0)
    else:
        assert events == [None] * len(states)
        assert np.max(np.abs(states[:, 3])) < DEFAULT_CRITERIA.roll_thresh
        assert np.max(np.abs(states[:, 3])) > math.radians(deg)  # it does lean into the slope
        assert states[-1, 0] > 0.4 + 0.8 * 0.4 * 3.0  # and keeps driving along it


def ledge(height: float, at: float = 1.2) -> HeightMap:
    x, _ = grid()
    return HeightMap(np.where(x >= at, height, 0.0), RES)


@pytest.mark.parametrize(
    "height, stranded",
    [(2 * V4W.wheel_radius, True), (0.5 * V4W.wheel_radius, False)],
)
def test_ledge_strands_bump_does_not(height, stranded):
    w = World(ledge(height))
    w.reset((0.8, 1.0, 0.0))  # facing the step squarely, front wheels 0.16 m before it
    event, states = drive(w, 0.4, 0.0, 4.0)
    rear_axle_x = states[-1, 0] - 0.5 * V4W.wheelbase * math.cos(states[-1, 4])
    if stranded:
        assert event == "immobilized"
        assert rear_axle_x < 1.2  # the rear axle never got up the step
    else:
        assert event is None
        assert rear_axle_x > 1.2 + V4W.wheel_radius  # the whole robot is up on the step
        assert states[-1, 2] == pytest.approx(height + V4W.wheel_radius, abs=0.01)
