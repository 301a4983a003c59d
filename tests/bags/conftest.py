"""Fixtures of the bag tests: two short simulator drives; the helpers of bag_logs.py importable by name."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bag_logs.py, under --import-mode=importlib


@pytest.fixture(scope="session")
def sim_drives():
    """Two short simulator drives (one ends in a roll event) and what ``run_drive`` makes of them."""
    pytest.importorskip("mujoco")
    from safefilter.bags.sim import record_drive
    from safefilter.data.collect import CollectConfig, plan_drives, run_drive
    from safefilter.sim.localmap import LocalMapConfig

    config = CollectConfig(
        difficulties=("medium",),
        testbeds_per_difficulty=2,
        max_steps=30,
        local_map=LocalMapConfig(size=1.6, resolution=0.008),
    )
    out = []
    for spec in plan_drives(2, seed=0, config=config):
        arrays, stats = run_drive(spec, config)
        out.append((spec, arrays, stats, record_drive(spec, config)))
    return out
