"""Terrain: height maps, robot-centred patches, testbed generation, DEM import.

* :class:`HeightMap` — immutable elevation grid (first array axis is x; NaN = unknown).
* :mod:`~safefilter.terrain.patches` — robot-centred, yaw-aligned patches in numpy
  and (differentiable) torch; :class:`PatchSpec` fixes the index convention.
* :mod:`~safefilter.terrain.generate` — seeded testbeds: rock beds (low / medium / high) and, through
  :mod:`~safefilter.terrain.natural`, natural ground (hills / side_slope / ridges); :data:`TERRAIN_KINDS` names them all.
* :mod:`~safefilter.terrain.analysis` — geometric traversability screen (slope, steps, free cells).
* :mod:`~safefilter.terrain.dem` — real DEMs from arrays, ``.npz`` and GeoTIFF, rescaled.
"""

from safefilter.terrain import analysis as _analysis
from safefilter.terrain import dem as _dem
from safefilter.terrain import generate as _generate
from safefilter.terrain import heightmap as _heightmap
from safefilter.terrain import natural as _natural
from safefilter.terrain import patches as _patches
from safefilter.terrain.analysis import *  # noqa: F403
from safefilter.terrain.dem import *  # noqa: F403
from safefilter.terrain.generate import *  # noqa: F403
from safefilter.terrain.heightmap import *  # noqa: F403
from safefilter.terrain.natural import *  # noqa: F403
from safefilter.terrain.patches import *  # noqa: F403

__all__ = list(
    dict.fromkeys(  # NATURAL_FAMILIES is in both generate and natural
        [
            *_heightmap.__all__,
            *_patches.__all__,
            *_analysis.__all__,
            *_generate.__all__,
            *_natural.__all__,
            *_dem.__all__,
        ]
    )
)
