"""Kinodynamic models: differentiable Ackermann kinematics on a height field, and a learned one.

State (x, y, z, roll, pitch, yaw) in the world frame, command (v, ω); angles in
the ZYX convention of :mod:`safefilter.dynamics.frames` (positive pitch = nose
down, positive roll = left side up).
"""

from safefilter.dynamics.frames import (
    rotation_matrix_from_rpy,
    rpy_from_quaternion,
    rpy_from_rotation_matrix,
    tilt_from_rpy,
)
from safefilter.dynamics.heightfield import HeightField, as_heightfield
from safefilter.dynamics.kinodynamic import COMMAND_NAMES, LIMITERS, STATE_NAMES, KinodynamicModel
from safefilter.dynamics.learned import (
    LearnedDynamicsConfig,
    LearnedKinodynamicModel,
    load_default_dynamics,
    load_learned_dynamics,
    save_learned_dynamics,
    train_learned_dynamics,
)
from safefilter.dynamics.rollout import rollout

__all__ = [
    "HeightField",
    "as_heightfield",
    "KinodynamicModel",
    "LearnedKinodynamicModel",
    "LearnedDynamicsConfig",
    "train_learned_dynamics",
    "save_learned_dynamics",
    "load_learned_dynamics",
    "load_default_dynamics",
    "LIMITERS",
    "STATE_NAMES",
    "COMMAND_NAMES",
    "rollout",
    "rotation_matrix_from_rpy",
    "rpy_from_rotation_matrix",
    "rpy_from_quaternion",
    "tilt_from_rpy",
]
