"""Terrain: height maps, robot-centred patches, testbed generation, DEM import."""

from safefilter.terrain.heightmap import HeightMap

__all__ = ["HeightMap"]
