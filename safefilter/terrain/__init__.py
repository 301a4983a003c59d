"""Terrain: height maps, robot-centred patches, testbed generation, DEM import."""

from safefilter.terrain.heightmap import HeightMap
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
    "PatchSpec",
    "Patches",
    "MapTensor",
    "patch_points",
    "extract_patches",
    "extract_patches_torch",
    "normalize_heights",
    "NORMALIZE_CLIP",
]
