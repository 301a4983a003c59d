"""Simulator runs logged as a robot logs them (:class:`~safefilter.bags.write.RunLog`), to write as bags.

* :func:`record_drive` — one drive of :func:`safefilter.data.collect.run_drive`
  (the same environment, driver, lead-in and stop rules, step for step), with
  the robot's local map, pose, attitude and the executed command of every
  instant. Importing its bag must give the dataset ``run_drive`` gives
  (``tests/bags``).
* :func:`record_episode` — a closed-loop episode (:func:`~safefilter.loop.run_episode`)
  with the observation the filter saw at every step: the map, the pose, the
  nominal command (the operator's ``cmd_vel``) and the command the robot
  executed (the filter's output, after the env's clipping). Replaying its bag
  (:func:`~safefilter.bags.replay.replay_bag`) must reproduce the filter's decisions.

Timing: the map, pose and IMU of instant k are stamped t_k; the command
decided at k is stamped t_k (the drive's command in effect at k + 1).
Needs the ``sim`` extra (MuJoCo).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from safefilter.bags.write import RunLog
from safefilter.barriers.observation import TerrainObservation
from safefilter.data.collect import CollectConfig, DriveSpec, drive_stop, start_drive
from safefilter.errors import SimulationError
from safefilter.loop.episode import EpisodeResult, run_episode
from safefilter.loop.observe import EnvObserver
from safefilter.sim.events import EventDetector
from safefilter.sim.localmap import local_heightmap
from safefilter.terrain.heightmap import HeightMap

__all__ = ["record_drive", "record_episode"]


def record_drive(spec: DriveSpec, config: CollectConfig) -> RunLog:
    """The drive ``run_drive(spec, config)`` drives, as a robot's log (module docstring)."""
    env, driver, _, obs, info = start_drive(spec, config)
    res = config.local_map.resolution
    detector = EventDetector(config.labels.criteria)
    times, states, commands = [0.0], [info["state"][:6].copy()], [np.zeros(2)]
    maps = [local_heightmap(obs, res)]
    detector.update(0.0, states[0], commands[0])
    event_at = None
    for _ in range(config.max_steps):
        u = driver.command(info["state"], info["time"])
        try:
            obs, _, terminated, truncated, info = env.step(np.array(u, dtype=np.float64))
        except SimulationError:
            break
        s = info["state"][:6].copy()
        times.append(float(info["time"]))
        states.append(s)
        commands.append(np.asarray(info["command"], dtype=np.float64))
        maps.append(local_heightmap(obs, res))
        event_at, stop = drive_stop(detector, times, s, commands[-1], event_at, terminated or truncated, info, config)
        if stop is not None:
            break
    S, U = np.array(states), np.array(commands)
    return RunLog(
        map_times=np.array(times),
        maps=maps,
        pose_times=np.array(times),
        poses=S,
        cmd_times=np.array(times[:-1]),
        cmds=U[1:],  # decided at k, in effect at k + 1
        imu_times=np.array(times),
        imu=S[:, 3:6],
        extra={"spec": spec},
    )


class _Recorder:
    """An EnvObserver that keeps every observation (its map rounded to float32, as grid_map stores it)."""

    def __init__(self, env: Any, float32_maps: bool) -> None:
        self.inner = EnvObserver(env)
        self.dt = self.inner.dt
        self.float32 = float32_maps
        self.seen: list[TerrainObservation] = []

    def reset(self) -> None:
        self.inner.reset()
        self.seen.clear()

    def __call__(self, obs: dict, info: dict) -> TerrainObservation:
        o = self.inner(obs, info)
        if self.float32:
            hm = o.heightmap
            o = replace(o, heightmap=HeightMap(hm.heights.astype(np.float32), hm.resolution, hm.origin), cache={})
        self.seen.append(o)
        return o


def record_episode(
    env: Any,
    controller: Any,
    safety_filter: Any,
    *,
    seed: int | None = None,
    options: dict | None = None,
    max_steps: int | None = None,
    float32_maps: bool = True,
) -> tuple[EpisodeResult, RunLog]:
    """A closed-loop episode and its log (module docstring).

    Parameters
    ----------
    env, controller, safety_filter, seed, options, max_steps
        As :func:`~safefilter.loop.run_episode` (the observer is the default
        :class:`~safefilter.loop.EnvObserver`, footprint prior included).
    float32_maps : bool
        The filter sees the map rounded to float32 — what a grid_map message can hold —, so that the
        bag holds exactly the map the filter saw.

    Returns
    -------
    (EpisodeResult, RunLog)
    """
    rec = _Recorder(env, float32_maps)
    ep = run_episode(env, controller, safety_filter, seed=seed, options=options, max_steps=max_steps, observe=rec)
    n = ep.n_steps
    t = ep.time[:n]
    poses = np.array([o.state for o in rec.seen[:n]]).reshape(n, 6)
    log = RunLog(
        map_times=t,
        maps=[o.heightmap for o in rec.seen[:n]],
        pose_times=t,
        poses=poses,
        cmd_times=t,
        cmds=ep.nominal,
        imu_times=t,
        imu=poses[:, 3:6],
        executed_times=t,
        executed=ep.applied,
    )
    return ep, log
