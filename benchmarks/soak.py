"""Soak test: a long closed loop with the safety filter, watching memory and latency.

A go-to-goal controller (:class:`safefilter.nominal.simple.GoToGoalController`)
drives the kinematic model (:class:`safefilter.dynamics.KinodynamicModel`) over
generated medium testbeds (:func:`safefilter.terrain.generate`), every command
filtered by a :class:`safefilter.barriers.terrain.RollPitchBarrier`. An episode
ends when the robot is within the goal tolerance, leaves the map, is stuck
(moved less than 1 cm over ``--stuck-steps`` steps: the filter keeps braking
because its linearization at the nominal command finds no safe command, or the
controller's plan stalls), or reaches the step limit; the next one starts on a new testbed (next seed), so maps,
their cached height fields and the filter's state come and go all the time.

Measured, in windows of ``--window`` steps (default 1,000 of 10,000):

* the median and p99 wall time of the ``filter()`` call and of the whole step
  (controller + observation + filter + model step) [µs];
* the resident set size (``VmRSS`` of ``/proc/self/status``) at the end of the
  window [MiB] and the number of objects tracked by the garbage collector.

Printed at the end: the slope of RSS over the windows (least squares, MiB per
1,000 steps; also without the first window, which includes warm-up), and the
ratio of the last window's median latency to the first's (and to the second's).
Episode resets (testbed generation) are not timed.

Run ``python benchmarks/soak.py [--steps N] [--window W] [--seed S]``.
"""

from __future__ import annotations

import argparse
import gc
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from safefilter import FilterStatus, SafetyFilter
from safefilter.barriers.observation import TerrainObservation
from safefilter.barriers.terrain import RollPitchBarrier
from safefilter.dynamics import HeightField, KinodynamicModel
from safefilter.nominal.simple import GoToGoalController
from safefilter.terrain import generate

U_MIN, U_MAX = (-0.8, -1.5), (1.0, 1.5)


def rss_mib() -> float:
    """Current resident set size [MiB] (Linux ``/proc/self/status``)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


@dataclass
class Window:
    """Measurements of one window of steps."""

    filter_s: list = field(default_factory=list)
    step_s: list = field(default_factory=list)
    rss_mib: float = math.nan
    gc_objects: int = 0


def slope_per_1000(steps: np.ndarray, values: np.ndarray) -> float:
    """Least-squares slope of ``values`` against ``steps``, per 1,000 steps."""
    if len(steps) < 2:
        return math.nan
    return float(np.polyfit(steps, values, 1)[0] * 1000.0)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--window", type=int, default=1_000)
    parser.add_argument("--seed", type=int, default=10_000, help="first testbed seed (evaluation split)")
    parser.add_argument("--dt", type=float, default=0.1, help="control period [s]")
    parser.add_argument("--max-episode-steps", type=int, default=400)
    parser.add_argument("--stuck-steps", type=int, default=20)
    parser.add_argument("--tilt-max", type=float, default=math.radians(20.0), help="roll and pitch limit [rad]")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    model = KinodynamicModel()
    controller = GoToGoalController(u_min=U_MIN, u_max=U_MAX)
    barrier = RollPitchBarrier(model=model, roll_max=args.tilt_max, pitch_max=args.tilt_max, gamma=0.3)
    flt = SafetyFilter([barrier], U_MIN, U_MAX)

    def new_episode(seed: int):
        bed = generate("medium", seed=seed)
        hf = HeightField(bed.heightmap, dtype=torch.float64)  # the model's (the barrier keeps its own)
        x, y, yaw = (torch.tensor(v, dtype=torch.float64) for v in bed.start)
        state = model.pose_on_terrain(x, y, yaw, hf)
        return bed, hf, state

    seed = args.seed
    bed, hf, state = new_episode(seed)
    u_prev = np.zeros(2)
    episode_steps = 0
    counts = {s: 0 for s in FilterStatus}
    episodes = {"goal": 0, "off_map": 0, "stuck": 0, "step_limit": 0}
    trail: list[np.ndarray] = []
    worst_tilt = 0.0
    windows: list[Window] = []
    win = Window()
    clock = time.perf_counter
    for step in tqdm(range(args.steps), desc="soak", file=sys.stderr, mininterval=1.0):
        t0 = clock()
        s_np = state.numpy()
        u_nom = controller.act(s_np, hf, bed.goal)
        obs = TerrainObservation(s_np, bed.heightmap, last_command=u_prev, dt=args.dt)
        t1 = clock()
        res = flt.filter(u_nom, obs)
        t2 = clock()
        state = model.step(state, torch.from_numpy(res.u), hf, args.dt)
        t3 = clock()
        win.filter_s.append(t2 - t1)
        win.step_s.append(t3 - t0)
        counts[res.status] += 1
        u_prev = res.u
        episode_steps += 1
        worst_tilt = max(worst_tilt, abs(float(state[3])), abs(float(state[4])))
        trail.append(s_np[:2].copy())

        done = None
        if controller.last_info is not None and controller.last_info.done:
            done = "goal"
        elif not bool(model.on_map(state, hf, margin=0.05)):
            done = "off_map"
        elif len(trail) > args.stuck_steps and np.hypot(*(trail[-1] - trail[-1 - args.stuck_steps])) < 0.01:
            done = "stuck"
        elif episode_steps >= args.max_episode_steps:
            done = "step_limit"
        if done is not None:
            episodes[done] += 1
            seed += 1
            bed, hf, state = new_episode(seed)
            flt.reset()
            u_prev = np.zeros(2)
            episode_steps = 0
            trail = []

        if (step + 1) % args.window == 0:
            win.rss_mib = rss_mib()
            win.gc_objects = len(gc.get_objects())
            windows.append(win)
            win = Window()

    print(f"safefilter soak — {args.steps} steps, torch {torch.__version__}, 1 thread, dt {args.dt} s, "
          f"tilt limit {math.degrees(args.tilt_max):.0f}°")
    print(f"episodes: {sum(episodes.values())} ({', '.join(f'{k} {v}' for k, v in episodes.items())}); "
          f"statuses: {', '.join(f'{s.value} {n}' for s, n in counts.items() if n)}")
    print(f"largest |roll| or |pitch| reached: {math.degrees(worst_tilt):.1f}° (limit {math.degrees(args.tilt_max):.0f}°)\n")
    print(f"{'window':>6} {'steps':>13} {'filter med':>11} {'p99':>9} {'step med':>10} {'p99':>9} {'RSS MiB':>9} {'gc objects':>11}")
    for i, w in enumerate(windows):
        f = np.asarray(w.filter_s) * 1e6
        s = np.asarray(w.step_s) * 1e6
        print(f"{i:>6} {i * args.window:>6}-{(i + 1) * args.window - 1:<6} {np.median(f):>11.1f} "
              f"{np.percentile(f, 99):>9.1f} {np.median(s):>10.1f} {np.percentile(s, 99):>9.1f} "
              f"{w.rss_mib:>9.2f} {w.gc_objects:>11d}")
    ends = np.array([(i + 1) * args.window for i in range(len(windows))], dtype=float)
    rss = np.array([w.rss_mib for w in windows])
    objs = np.array([w.gc_objects for w in windows], dtype=float)
    med_f = [float(np.median(w.filter_s)) for w in windows]
    med_s = [float(np.median(w.step_s)) for w in windows]
    print()
    print(f"RSS slope:        {slope_per_1000(ends, rss):+.3f} MiB / 1000 steps (all windows), "
          f"{slope_per_1000(ends[1:], rss[1:]):+.3f} (without the first)")
    print(f"gc objects slope: {slope_per_1000(ends, objs):+.1f} / 1000 steps (all), "
          f"{slope_per_1000(ends[1:], objs[1:]):+.1f} (without the first)")
    if len(windows) >= 2:
        print(f"latency ratio last/first window (medians): filter {med_f[-1] / med_f[0]:.3f}, step {med_s[-1] / med_s[0]:.3f}")
    if len(windows) >= 3:
        print(f"latency ratio last/second window (medians): filter {med_f[-1] / med_f[1]:.3f}, step {med_s[-1] / med_s[1]:.3f}")


if __name__ == "__main__":
    main()
