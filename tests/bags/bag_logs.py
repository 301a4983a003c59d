"""Synthetic robot logs for the bag tests (no simulator): smooth terrain, robot-centred maps, a straight drive."""

from __future__ import annotations

import numpy as np

from safefilter.bags.write import RunLog
from safefilter.terrain.heightmap import HeightMap

RATE = 10.0
MAP_RES = 0.02


def terrain(x, y):
    """Smooth synthetic heights [m]."""
    return 0.04 * np.sin(2.0 * x) + 0.03 * np.cos(3.0 * y)


def window(x: float, y: float, *, size: float = 1.6, res: float = MAP_RES) -> HeightMap:
    """A robot-centred map of :func:`terrain` snapped to a world-fixed grid, with a few unknown cells."""
    n = int(round(size / res))
    ox = (np.floor(x / res) - n // 2) * res
    oy = (np.floor(y / res) - n // 2) * res
    X = ox + np.arange(n)[:, None] * res
    Y = oy + np.arange(n)[None, :] * res
    h = terrain(X, Y).astype(np.float32).astype(np.float64)
    h[(np.arange(n)[:, None] * 7 + np.arange(n)[None, :] * 3) % 23 == 0] = np.nan
    return HeightMap(h, res, (float(ox), float(oy)))


def synthetic_log(n: int = 40, *, speed: float = 0.3, roll: dict[int, float] | None = None, yaw: float = 0.4) -> RunLog:
    """A straight drive at ``speed`` [m/s] over :func:`terrain` at 10 Hz, with ``roll`` {instant: angle}."""
    t = np.arange(n) / RATE
    s = np.zeros((n, 6))
    s[:, 0] = 0.2 + speed * t * np.cos(yaw)
    s[:, 1] = -0.1 + speed * t * np.sin(yaw)
    s[:, 2] = terrain(s[:, 0], s[:, 1]) + 0.06
    s[:, 5] = yaw
    for k, r in (roll or {}).items():
        s[k, 3] = r
    u = np.tile([speed, 0.0], (n, 1))
    return RunLog(
        map_times=t,
        maps=[window(a, b) for a, b in s[:, :2]],
        pose_times=t,
        poses=s,
        cmd_times=t[:-1],
        cmds=u[1:],
        imu_times=t,
        imu=s[:, 3:6],
    )
