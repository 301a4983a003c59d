"""Speed of the simulation stack on one core: MuJoCo world, TerrainEnv, patches, rollouts.

Sections (each measured in this process):

1. **MuJoCo world** (``safefilter.sim.World``, default ``CrawlerParams``: 2 ms Euler,
   pyramidal cone, hfield at 0.02 m): real-time factor (simulated seconds per wall
   second) of the physics alone, driving a heading controller to the goal at
   0.6 m/s on generated testbeds (``safefilter.terrain.generate``; synthetic rocks
   if it is missing) and restarting at every event. Reference in the same
   process: the same model on flat ground (same hfield size, all zero), and the
   ratio rough / flat. Target ≥ 15×.
2. **TerrainEnv** at 10 Hz with the default local map (360 × 360 at 0.008 m,
   camera visibility and memory): per-step time (median, p99) of ``env.step``
   and of the local map alone (``observe`` + ``window``), and the env's real-time
   factor (0.1 s / median step). Target ≥ 15×.
3. **Patch extraction** (``safefilter.terrain.extract_patches`` numpy,
   ``extract_patches_torch`` forward and forward+backward) for B = 1 and 800 poses.
4. **Planner rollouts**: ``benchmarks/rollout_speed.py``'s ``run()`` (K = 800, T = 10).

Sections 3 and 4 are skipped (with a note) when their code is not importable.

Run: ``python benchmarks/sim_speed.py`` (``--quick`` for a short run, ``--seconds``,
``--repeats``). The load average is printed: this machine's 2 cores are shared,
and numbers measured under load are slower than the model is.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

TARGET_RTF = 15.0


# ---------------------------------------------------------------------------- scenarios
def scenarios(difficulties: tuple[str, ...], seeds: tuple[int, ...]) -> list[tuple[str, object, tuple, tuple]]:
    """(label, heightmap, start, goal) per testbed; synthetic rocks if ``generate`` is missing."""
    try:
        from safefilter.terrain import generate
    except ImportError:
        generate = None
    out = []
    if generate is not None:
        for d in difficulties:
            for s in seeds:
                tb = generate(d, seed=s)
                out.append((f"{d}/{s}", tb.heightmap, tuple(tb.start), tuple(tb.goal)))
        return out
    from safefilter.terrain import HeightMap

    for s in seeds:
        rng = np.random.default_rng(s)
        res = 0.02
        X, Y = np.meshgrid(np.arange(251) * res, np.arange(156) * res, indexing="ij")
        h = np.zeros_like(X)
        for _ in range(80):
            cx, cy = rng.uniform(0.8, 4.2), rng.uniform(0, 3.1)
            r, a = rng.uniform(0.05, 0.2), rng.uniform(0.02, 0.15)
            h += a * np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * r * r))
        out.append((f"synthetic/{s}", HeightMap(h, res), (0.45, 1.55, 0.0), (4.55, 1.55)))
    return out


def heading_command(state: np.ndarray, goal) -> tuple[float, float]:
    """0.6 m/s towards the goal with a proportional yaw-rate command."""
    err = np.arctan2(goal[1] - state[1], goal[0] - state[0]) - state[5]
    err = (err + np.pi) % (2 * np.pi) - np.pi
    return 0.6, float(np.clip(1.5 * err, -1.5, 1.5))


# ---------------------------------------------------------------------------- 1. world
def world_rtf(hm, start, goal, seconds: float) -> tuple[float, float]:
    """Real-time factors (wall clock, process CPU time) of the physics alone over ``seconds`` of driving."""
    from safefilter.sim.events import EventDetector
    from safefilter.sim.world import World

    world = World(hm)
    n_sub = int(round(0.1 / world.timestep))
    sim = 0.0
    wall = 0.0
    cpu = 0.0
    while sim < seconds - 1e-9:
        world.reset(start)
        det = EventDetector(bounds=hm.extent, goal=goal)
        det.update(0.0, world.state().as_vector(), (0.0, 0.0))
        while sim < seconds - 1e-9:
            s = world.state().as_vector()
            u = heading_command(s, goal)
            world.set_command(*u)
            t0, c0 = time.perf_counter(), time.process_time()
            world.step(n_sub)
            wall += time.perf_counter() - t0
            cpu += time.process_time() - c0
            sim += n_sub * world.timestep
            if det.update(world.time, world.state().as_vector(), u) is not None:
                break
    return sim / wall, sim / max(cpu, 1e-9)


def section_world(scen, seconds: float, repeats: int) -> dict:
    from safefilter.terrain import HeightMap

    rows = []
    for label, hm, start, goal in tqdm(scen, desc="MuJoCo world", leave=False):
        rtf = np.array([world_rtf(hm, start, goal, seconds) for _ in range(repeats)])
        flat = HeightMap(np.zeros(hm.shape), hm.resolution, hm.origin)
        ref = np.array([world_rtf(flat, start, goal, seconds) for _ in range(repeats)])
        rows.append((label, *np.median(rtf, axis=0), *np.median(ref, axis=0)))
    print("\n1. MuJoCo world: real-time factor of the physics (2 ms Euler steps, 10 Hz commands), medians")
    print("   wall = wall-clock time; cpu = this process's CPU time (less inflated when the cores are shared)")
    print(f"   {'testbed':<14} {'wall RTF':>9} {'cpu RTF':>8} {'flat wall':>10} {'flat cpu':>9} {'cpu rough/flat':>15}")
    for label, w, c, fw, fc in rows:
        print(f"   {label:<14} {w:>9.1f} {c:>8.1f} {fw:>10.1f} {fc:>9.1f} {c / fc:>15.2f}")
    wall = float(np.median([r[1] for r in rows]))
    cpu = float(np.median([r[2] for r in rows]))
    print(f"   median over testbeds: {wall:.1f}× (wall), {cpu:.1f}× (cpu); target ≥ {TARGET_RTF:g}×: "
          f"{'met' if wall >= TARGET_RTF else 'NOT met'} (wall), {'met' if cpu >= TARGET_RTF else 'NOT met'} (cpu)")
    return {"world_rtf_wall": wall, "world_rtf_cpu": cpu}


# ---------------------------------------------------------------------------- 2. env
def section_env(scen, steps: int) -> dict:
    from safefilter.sim.env import TerrainEnv

    env = TerrainEnv()
    step_ms, step_cpu_ms, map_ms = [], [], []
    for label, hm, start, goal in tqdm(scen, desc="TerrainEnv", leave=False):
        obs, info = env.reset(options={"heightmap": hm, "start": start, "goal": goal})
        for _ in range(steps):
            u = heading_command(info["state"], goal)
            t0, c0 = time.perf_counter(), time.process_time()
            obs, r, term, trunc, info = env.step(np.array(u, dtype=np.float32))
            step_ms.append((time.perf_counter() - t0) * 1e3)
            step_cpu_ms.append((time.process_time() - c0) * 1e3)
            vec = info["state"]
            t0 = time.perf_counter()
            env.mapper.observe(env.camera_position(vec), yaw=float(vec[5]), pitch=float(vec[4]))
            env.mapper.window(float(vec[0]), float(vec[1]))
            map_ms.append((time.perf_counter() - t0) * 1e3)
            if term or trunc:
                obs, info = env.reset(options={"heightmap": hm, "start": start, "goal": goal})
    step_ms = np.array(step_ms)
    cpu_med = float(np.median(step_cpu_ms))
    map_ms = np.array(map_ms)
    n = env.local_map_config.n_cells
    period = 1e3 / env.control_rate
    med = float(np.median(step_ms))
    print(f"\n2. TerrainEnv.step at {env.control_rate:g} Hz, local map {n}×{n} at {env.local_map_config.resolution} m "
          "(visibility + memory)")
    print(f"   env.step       median {med:7.3f} ms   p99 {np.percentile(step_ms, 99):7.3f} ms   ({step_ms.size} steps)")
    print(f"   local map only median {np.median(map_ms):7.3f} ms   p99 {np.percentile(map_ms, 99):7.3f} ms   "
          f"({np.median(map_ms) / med:.0%} of a step)")
    print(f"   env.step CPU   median {cpu_med:7.3f} ms (process time)")
    print(f"   env real-time factor {period / med:.1f}× (wall), {period / cpu_med:.1f}× (cpu); target ≥ "
          f"{TARGET_RTF:g}×: {'met' if period / med >= TARGET_RTF else 'NOT met'} (wall), "
          f"{'met' if period / cpu_med >= TARGET_RTF else 'NOT met'} (cpu)")
    return {"env_step_median_ms": med, "env_rtf_wall": period / med, "env_rtf_cpu": period / cpu_med}


# ---------------------------------------------------------------------------- 3. patches
def section_patches(hm, repeats: int) -> None:
    print("\n3. Patch extraction (100 × 40 at 0.008 m, default PatchSpec)")
    try:
        import torch

        from safefilter.terrain import MapTensor, extract_patches, extract_patches_torch
    except ImportError as exc:
        print(f"   skipped: patch extraction not importable ({exc})")
        return
    rng = np.random.default_rng(0)
    x0, x1, y0, y1 = hm.extent

    def timed(fn, n):
        for _ in range(3):
            fn()
        out = np.empty(n)
        for i in range(n):
            t0 = time.perf_counter()
            fn()
            out[i] = time.perf_counter() - t0
        return out * 1e3

    mt = MapTensor(hm, dtype=torch.float64)
    print(f"   {'B':>4} {'numpy ms':>9} {'torch fwd ms':>13} {'torch fwd+bwd ms':>17}   (medians)")
    for B in (1, 800):
        poses = np.column_stack(
            [rng.uniform(x0 + 0.5, x1 - 0.5, B), rng.uniform(y0 + 0.5, y1 - 0.5, B), rng.uniform(-np.pi, np.pi, B)]
        )
        t_np = timed(lambda: extract_patches(hm, poses), repeats)
        tp = torch.tensor(poses, dtype=torch.float64)
        t_fwd = timed(lambda: extract_patches_torch(mt, tp), repeats)
        tg = tp.clone().requires_grad_(True)

        def fwd_bwd():
            extract_patches_torch(mt, tg).heights.sum().backward()

        t_bwd = timed(fwd_bwd, repeats)
        print(f"   {B:>4} {np.median(t_np):>9.3f} {np.median(t_fwd):>13.3f} {np.median(t_bwd):>17.3f}")


# ---------------------------------------------------------------------------- 4. rollouts
def section_rollouts(repeats: int) -> None:
    print("\n4. Planner rollout batch (kinodynamic model), from benchmarks/rollout_speed.py")
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    try:
        rollout_speed = importlib.import_module("rollout_speed")
    except ImportError as exc:
        print(f"   skipped: benchmarks/rollout_speed.py not importable ({exc})")
        return
    finally:
        sys.path.pop(0)
    rows = rollout_speed.run(repeats=repeats)
    table = rollout_speed.format_table(rows) if hasattr(rollout_speed, "format_table") else "\n".join(map(str, rows))
    print("\n".join("   " + line for line in table.splitlines()))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per world measurement")
    p.add_argument("--repeats", type=int, default=3, help="repeats per world measurement")
    p.add_argument("--env-steps", type=int, default=150, help="env steps per testbed")
    p.add_argument("--quick", action="store_true", help="one testbed per difficulty, short runs")
    a = p.parse_args()
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    seeds = (0,) if a.quick else (0, 1)
    seconds = 4.0 if a.quick else a.seconds
    repeats = 1 if a.quick else a.repeats
    env_steps = 50 if a.quick else a.env_steps
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"sim_speed: one core (MuJoCo single-threaded, torch 1 thread); load average {load:.2f} "
          f"on {os.cpu_count()} CPUs")
    scen = scenarios(("low", "medium", "high"), seeds)
    section_world(scen, seconds, repeats)
    section_env(scen, env_steps)
    section_patches(scen[0][1], 20 if a.quick else 50)
    section_rollouts(10 if a.quick else 50)


if __name__ == "__main__":
    main()
