"""``TCBFBarrier``: the learned traversability barrier as a :class:`~safefilter.barriers.base.Barrier`.

It plugs into :class:`~safefilter.filter.SafetyFilter` unchanged, with a
:class:`~safefilter.barriers.observation.TerrainObservation` as ``obs``:

* ``h_now(obs) = TCBF(patch at the current pose, obs.last_command)``;
* ``h_next(obs, u) = TCBF(patch at the pose the kinodynamic model predicts
  for u after obs.dt, u)``.

Both patches come from ``obs.heightmap`` (NaN = unknown, handled by the
network's mask) through the differentiable
:func:`~safefilter.terrain.extract_patches_torch`, so ∇_u h_next has both
paths the network was built for: through the predicted pose (where the
command drives the robot) and through the command input itself.

Heights relative to the robot
-----------------------------
Training patches are heights minus the robot's z at their instant
(:mod:`safefilter.data.collect`). The current patch uses ``obs.state[2]``.
For the predicted pose the barrier uses the measured z plus the change of z
the dynamics model predicts, ``z + (ẑ(u) − ẑ(0))`` (ẑ(0): the model's z for
standing still, one model call per observation): it keeps the measured
height and cancels any offset between the model's ride height and the
robot's (and the bias of unknown cells under the robot, which the model
fills with the lowest known height, for both terms alike).

Work per observation
--------------------
The torch copy of the map (:class:`~safefilter.terrain.MapTensor`), the
:class:`~safefilter.dynamics.HeightField`, the state tensor, ẑ(0) and
``h_now`` are computed once and cached in ``obs.cache``; every ``h_next``
call then costs one batched dynamics step, one batched patch extraction and
one network pass (forward, plus backward in ``linearize``). The network is
put in eval mode with ``requires_grad_(False)`` (gradients flow to u only)
and runs in its own dtype (float32 for the shipped model; the barrier's
command dtype follows it).

γ and the control period
------------------------
``gamma`` should be the one the network was trained with (its CBF loss term
asked for ``h_next ≥ (1 − γ) h_now`` over one control period of the
training data, 0.1 s for the shipped model): :meth:`TCBFBarrier.from_file`
reads it from the model's provenance. The network has learned one-step
transitions of the training period; an ``obs.dt`` far from it evaluates the
network off its training distribution.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from safefilter.barriers.base import Barrier
from safefilter.barriers.observation import TerrainObservation
from safefilter.barriers.tcbf.network import TCBF
from safefilter.dynamics.heightfield import HeightField
from safefilter.dynamics.kinodynamic import KinodynamicModel
from safefilter.errors import ConfigError, InputError
from safefilter.terrain.patches import MapTensor, PatchSpec, extract_patches_torch

__all__ = ["TCBFBarrier"]


@dataclass(frozen=True, eq=False)
class _Prepared:
    """Per-observation work, cached in ``obs.cache``."""

    map_tensor: MapTensor
    heightfield: HeightField
    state: torch.Tensor  # (6,) in the model's dtype
    z: torch.Tensor  # () measured z
    z_stay: torch.Tensor  # () the dynamics model's z for u = 0
    h_now: float


class TCBFBarrier(Barrier):
    """The T-CBF network as a barrier on :class:`TerrainObservation` s.

    Parameters
    ----------
    model : TCBF
        The network (frozen in place: ``eval()`` and ``requires_grad_(False)``).
    model_dynamics : object, optional
        Predicts the next pose: ``next_pose(state (6,)/(B, 6), u (B, 2), HeightField, dt) -> (B, 6)``,
        differentiable in u (default :class:`~safefilter.dynamics.KinodynamicModel`; the learned
        :class:`~safefilter.dynamics.LearnedKinodynamicModel` has the same interface).
    patch_spec : PatchSpec
        Patch geometry; its size must match the network's.
    gamma : float
        Decay rate γ ∈ (0, 1] (use the training value; see the module docstring).
    name : str

    Raises
    ------
    ConfigError
        Not a TCBF, a dynamics model without ``next_pose``, or a patch size the network does not take.
    """

    def __init__(
        self,
        model: TCBF,
        *,
        model_dynamics: Any = None,
        patch_spec: PatchSpec = PatchSpec(),
        gamma: float = 0.1,
        name: str = "tcbf",
    ) -> None:
        if not isinstance(model, TCBF):
            raise ConfigError(f"model must be a TCBF network, got {type(model).__name__}")
        if not isinstance(patch_spec, PatchSpec):
            raise ConfigError(f"patch_spec must be a PatchSpec, got {type(patch_spec).__name__}")
        if patch_spec.shape != (model.config.rows, model.config.cols):
            raise ConfigError(
                f"patch_spec is {patch_spec.shape}, the network takes {(model.config.rows, model.config.cols)}"
            )
        dynamics = KinodynamicModel() if model_dynamics is None else model_dynamics
        if not callable(getattr(dynamics, "next_pose", None)):
            raise ConfigError(f"model_dynamics must have a next_pose method, got {type(dynamics).__name__}")
        dtype = model.features.weight.dtype
        super().__init__(name=name, gamma=gamma, dtype=dtype)
        self.model = model.eval().requires_grad_(False)
        self.dynamics = dynamics
        self.patch_spec = patch_spec
        self._key = ("safefilter.tcbf", id(self), dtype)

    @classmethod
    def from_file(cls, path: str | os.PathLike | None = None, **kwargs: Any) -> TCBFBarrier:
        """A barrier over a saved model (``None``: the shipped default), γ from its provenance.

        Keyword arguments go to the constructor and override the file's γ.
        """
        from safefilter.barriers.tcbf.io import default_model_path, load_model, read_model_info

        path = default_model_path() if path is None else path
        info = read_model_info(path)
        if "gamma" not in kwargs:
            loss = ((info.provenance or {}).get("train_config") or {}).get("loss") or {}
            if "gamma" in loss:
                kwargs["gamma"] = float(loss["gamma"])
        return cls(load_model(path), **kwargs)

    # ------------------------------------------------------------------ preparation
    def _prepare(self, obs: Any) -> _Prepared:
        if not isinstance(obs, TerrainObservation):
            raise InputError(f"barrier {self.name!r} needs a TerrainObservation, got {type(obs).__name__}")
        prep = obs.cache.get(self._key)
        if prep is not None:
            return prep
        dtype = self.dtype
        hm = obs.heightmap
        shared = ("safefilter.map", dtype)  # the torch copies of the map, shared by every T-CBF barrier
        maps = obs.cache.get(shared)
        if maps is None:
            maps = (MapTensor(hm, dtype=dtype), HeightField(hm, dtype=dtype))
            obs.cache[shared] = maps
        map_tensor, hf = maps
        state = torch.tensor(obs.state, dtype=dtype)
        with torch.no_grad():
            stay = self.dynamics.next_pose(state[None], torch.zeros(1, 2, dtype=dtype), hf, obs.dt)
            z_stay = stay.reshape(-1, 6)[0, 2]
            u_last = torch.tensor(obs.last_command, dtype=dtype)[None]
            patch = extract_patches_torch(
                map_tensor, state[[0, 1, 5]][None], self.patch_spec, z_ref=state[2:3], nan_unknown=True
            ).heights
            h_now = float(self.model(patch, u_last)[0])
        prep = _Prepared(map_tensor, hf, state, state[2], z_stay, h_now)
        obs.cache[self._key] = prep
        return prep

    # ------------------------------------------------------------------ the protocol
    def h_now(self, obs: Any) -> float:
        """``TCBF(patch at the current pose, last command)``."""
        return self._prepare(obs).h_now

    def h_next(self, obs: Any, u: torch.Tensor) -> torch.Tensor:
        """``TCBF(patch at the predicted pose, u)`` for commands ``u`` of shape (..., 2); returns (...)."""
        prep = self._prepare(obs)
        if not isinstance(u, torch.Tensor) or u.ndim < 1 or u.shape[-1] != 2:
            raise InputError(f"u must be a tensor of shape (..., 2) = (v, omega), got {getattr(u, 'shape', u)!r}")
        batch = u.shape[:-1]
        U = u.reshape(-1, 2).to(self.dtype)
        B = U.shape[0]
        nxt = self.dynamics.next_pose(prep.state.expand(B, 6), U, prep.heightfield, obs.dt).reshape(B, 6)
        z_ref = prep.z + (nxt[:, 2] - prep.z_stay)
        patches = extract_patches_torch(
            prep.map_tensor, nxt[:, [0, 1, 5]], self.patch_spec, z_ref=z_ref, nan_unknown=True
        ).heights
        return self.model(patches, U).reshape(batch)

    def predicted_poses(self, obs: TerrainObservation, u: Any) -> np.ndarray:
        """The dynamics model's next states (..., 6) for commands ``u`` (..., 2) (for plots and checks)."""
        prep = self._prepare(obs)
        U = torch.as_tensor(np.asarray(u, dtype=np.float64)).to(self.dtype)
        batch = U.shape[:-1]
        U = U.reshape(-1, 2)
        with torch.no_grad():
            nxt = self.dynamics.next_pose(prep.state.expand(U.shape[0], 6), U, prep.heightfield, obs.dt)
        return nxt.reshape(*batch, 6).numpy().astype(np.float64)
