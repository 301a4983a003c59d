"""A learned forward kinodynamic model: the network and model, its training, its files.

:mod:`~safefilter.dynamics.learned.model` (what it predicts and how),
:mod:`~safefilter.dynamics.learned.train`, :mod:`~safefilter.dynamics.learned.io`.
"""

from safefilter.dynamics.learned import io, model, train
from safefilter.dynamics.learned.io import *  # noqa: F403
from safefilter.dynamics.learned.model import *  # noqa: F403
from safefilter.dynamics.learned.train import *  # noqa: F403

__all__ = [*model.__all__, *train.__all__, *io.__all__]
