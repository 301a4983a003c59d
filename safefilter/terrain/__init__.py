"""Terrain: height maps, robot-centred patches, testbed generation, DEM import.

* :class:`HeightMap` — immutable elevation grid (first array axis is x; NaN = unknown).
* :mod:`~safefilter.terrain.patches` — robot-centred, yaw-aligned patches in numpy
  and (differentiable) torch; :class:`PatchSpec` fixes the index convention.
* :mod:`~safefilter.terrain.generate` — seeded rock testbeds (low / medium / high).
* :mod:`~safefilter.terrain.analysis` — geometric traversability screen (slope, steps, free cells).
* :mod:`~safefilter.terrain.dem` — real DEMs from arrays, ``.npz`` and GeoTIFF, rescaled.
"""

from safefilter.terrain.analysis import (
    LineProfile,
    TerrainAnalysis,
    TraversabilityLimits,
    analyze,
    line_profile,
)
from safefilter.terrain.dem import LAYOUTS, from_array, load_dem, resample, save_dem
from safefilter.terrain.generate import (
    DIFFICULTIES,
    EVAL_SEEDS,
    TRAIN_SEEDS,
    DifficultyParams,
    Hazard,
    Testbed,
    TestbedLayout,
    generate,
    seed_split,
    testbed_seeds,
)
from safefilter.terrain.heightmap import HeightMap, bilinear
from safefilter.terrain.patches import (
    NORMALIZE_CLIP,
    MapTensor,
    Patches,
    PatchSpec,
    extract_patches,
    extract_patches_torch,
    normalize_heights,
    patch_points,
)

__all__ = [
    "HeightMap",
    "bilinear",
    "PatchSpec",
    "Patches",
    "MapTensor",
    "patch_points",
    "extract_patches",
    "extract_patches_torch",
    "normalize_heights",
    "NORMALIZE_CLIP",
    "TraversabilityLimits",
    "TerrainAnalysis",
    "LineProfile",
    "analyze",
    "line_profile",
    "DifficultyParams",
    "TestbedLayout",
    "Hazard",
    "Testbed",
    "DIFFICULTIES",
    "generate",
    "testbed_seeds",
    "seed_split",
    "TRAIN_SEEDS",
    "EVAL_SEEDS",
    "from_array",
    "load_dem",
    "save_dem",
    "resample",
    "LAYOUTS",
]
