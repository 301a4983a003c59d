"""``TCBFBarrier``: the learned traversability barrier as a :class:`~safefilter.barriers.base.Barrier`.

It plugs into :class:`~safefilter.filter.SafetyFilter` unchanged, with a
:class:`~safefilter.barriers.observation.TerrainObservation` as ``obs``:

* ``h_now(obs) = TCBF(patch at the current pose, obs.last_command)``;
* ``h_next(obs, u) = TCBF(patch at the pose the kinodynamic model predicts
  for u after obs.dt, u)``.

Both patches come from ``obs.heightmap`` (NaN = unknown, handled by the
network's mask) through the differentiable patch sampling of
:func:`~safefilter.terrain.extract_patches_torch` (:meth:`MapTensor.sample_patches
<safefilter.terrain.MapTensor.sample_patches>`, its core, without the input checks:
the barrier checks the predicted pose once), so ∇_u h_next has both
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
Only the part of the map one control period can reach is converted to
torch: a square around the robot of half-side ``v_reach · dt`` (the largest
speed the dynamics model lets through, 2.1 m/s for the V4W) plus the patch's
reach from the robot's centre (0.56 m) and 0.05 m — and, for the analytic
:class:`~safefilter.dynamics.KinodynamicModel`, which reads the map only under
its wheels, a smaller square (the wheels' reach, 0.2 m, instead of the
patch's) for its :class:`~safefilter.dynamics.HeightField`. Unknown cells are filled
with the lowest known height of the *whole* map, so the crop changes no
value. The torch copy of that crop (:class:`~safefilter.terrain.MapTensor`),
its :class:`~safefilter.dynamics.HeightField`, the state tensor, ẑ(0) and
``h_now`` are computed once and cached in ``obs.cache``; every ``h_next``
call then costs one batched dynamics step, one batched patch extraction and
one network pass (forward, plus backward in ``linearize``); its numbers are those of
the public functions, bit for bit (``tests/barriers/tcbf/test_fast_paths.py``). The network is
put in eval mode with ``requires_grad_(False)`` (gradients flow to u only)
and runs in its own dtype (float32 for the shipped model; the barrier's
command dtype follows it).

Horizon
-------
With ``horizon=N > 1``, ``h_next(obs, u) = min_k TCBF(patch at pose_k(u), u)`` over the poses
the dynamics model reaches holding u for k = 1 … N periods: the condition then asks the
command to stay safe for N steps, not one. It is never above the one-step value (k = 1 is
among them), so a command it accepts meets the one-step condition too; where it accepts
none, :class:`~safefilter.filter.FilterCascade` can fall back to the one-step filter.
The map crop grows with N.

Input guard
-----------
With ``guard=`` (a :class:`~safefilter.barriers.tcbf.guard.PatchGuard`) a patch no
training terrain looks like is called unsafe: ``h = min(h, −guard.unsafe_value)``.
At the current pose all of the guard's checks run, with the measured attitude (and
the observation's own record: ``obs.map_age`` and ``obs.pose_jump``, :meth:`PatchGuard.rejects`), and a
flag there marks the whole observation (``h_now`` and every ``h_next``); at a predicted pose only the
impulse, plateau and clipped checks run (the patch alone). :meth:`TCBFBarrier.from_file` loads the
guard written beside the model (``<model>.guard.json``) when there is one. The checks read the patch
values without graph; a float32 barrier runs them with the guard's NumPy twin
(:func:`~safefilter.barriers.tcbf.onnx_geometry.guard_flags`, the same flags as
:meth:`PatchGuard.flags`, in a fraction of its time at batch 1).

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

import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from safefilter.barriers.base import Barrier
from safefilter.barriers.observation import TerrainObservation
from safefilter.barriers.tcbf.guard import PatchGuard
from safefilter.barriers.tcbf.network import TCBF
from safefilter.barriers.tcbf.onnx_geometry import guard_flags, reachable_crop
from safefilter.dynamics.heightfield import HeightField
from safefilter.dynamics.kinodynamic import KinodynamicModel
from safefilter.errors import ConfigError, InputError
from safefilter.robot import V4W
from safefilter.terrain.patches import MapTensor, PatchSpec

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
    flagged: bool = False  # the guard flagged the current patch: every h is unsafe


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
    v_reach : float, optional
        Largest |v| [m/s] the dynamics model executes; it sizes the map crop. Default: from
        the ``robot`` spec of ``model_dynamics`` (or of its ``kinematics``), else the V4W's 2.1 m/s.
    crop : bool
        Convert only the reachable part of the map (module docstring); ``False`` converts all of it.
    guard : PatchGuard, optional
        Input guard (module docstring); None checks nothing.
    horizon : int
        N ≥ 1 control periods: ``h_next(u)`` is the least T-CBF value over the poses the command
        reaches held for 1 … N periods (module docstring); 1 is the one-step barrier.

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
        v_reach: float | None = None,
        crop: bool = True,
        guard: PatchGuard | None = None,
        horizon: int = 1,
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
        if v_reach is None:
            robot = getattr(dynamics, "robot", None) or getattr(getattr(dynamics, "kinematics", None), "robot", None)
            robot = V4W if robot is None else robot
            v_reach = max(abs(robot.v_min), abs(robot.v_max))
        if not (isinstance(v_reach, (int, float)) and math.isfinite(v_reach) and v_reach >= 0):
            raise ConfigError(f"v_reach must be a non-negative speed [m/s], got {v_reach!r}")
        self.v_reach = float(v_reach)
        self.crop = bool(crop)
        if guard is not None and not isinstance(guard, PatchGuard):
            raise ConfigError(f"guard must be a PatchGuard or None, got {type(guard).__name__}")
        self.guard = guard
        self._guard_limits: tuple[Any, dict] | None = None  # (the guard, its limits for the NumPy twin)
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ConfigError(f"horizon must be an integer ≥ 1, got {horizon!r}")
        self.horizon = horizon
        along, across = patch_spec.along(), patch_spec.across()
        self._patch_reach = float(math.hypot(np.abs(along).max(), np.abs(across).max()))
        self._wheels_only = isinstance(dynamics, KinodynamicModel)
        # per-call constants: the patch's sample offsets and the pose columns the patch reads
        self._along = torch.as_tensor(along, dtype=dtype)[None, :, None]
        self._across = torch.as_tensor(across, dtype=dtype)[None, None, :]
        self._pose_cols = torch.tensor([0, 1, 5])
        self._nan = torch.tensor(float("nan"), dtype=dtype)
        r = getattr(dynamics, "robot", V4W)
        self._wheel_reach = 0.5 * math.hypot(r.wheelbase, r.track)
        # this instance's entries in obs.cache: a sentinel object, not id(self) — a barrier created after
        # another one was freed may get its id and would read the other's entries of a live observation
        self._key = ("safefilter.tcbf", object(), dtype)

    @classmethod
    def from_file(cls, path: str | os.PathLike | None = None, **kwargs: Any) -> TCBFBarrier:
        """A barrier over a saved model (``None``: the shipped default), γ from its provenance and the
        guard written beside it (``<model>.guard.json``) when there is one.

        Keyword arguments go to the constructor and override the file's γ and guard
        (``guard=None`` turns the guard off).
        """
        from safefilter.barriers.tcbf.io import default_model_path, load_model, read_model_info

        path = default_model_path() if path is None else path
        info = read_model_info(path)
        if "guard" not in kwargs:
            side = guard_path(path)
            if side.is_file():
                kwargs["guard"] = PatchGuard.load(side)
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
        reach = self.v_reach * obs.dt * self.horizon
        half = reach + self._patch_reach + 0.05 if self.crop else None
        # the analytic model reads the map only under its wheels: a smaller crop for its HeightField
        half_hf = reach + self._wheel_reach + 0.05 if self.crop and self._wheels_only else half
        shared = ("safefilter.map", dtype, half, half_hf)  # torch copies of the map, shared by T-CBF barriers
        maps = obs.cache.get(shared)
        if maps is None:
            x, y = obs.state[0], obs.state[1]
            hm, fill = reachable_crop(obs.heightmap, x, y, half)
            hm_hf = hm if half_hf == half else reachable_crop(obs.heightmap, x, y, half_hf)[0]
            maps = (MapTensor(hm, dtype=dtype, fill=fill), HeightField(hm_hf, dtype=dtype, fill=fill))
            obs.cache[shared] = maps
        map_tensor, hf = maps
        state = torch.tensor(obs.state, dtype=dtype)
        with torch.no_grad():
            stay = self._step(state[None], torch.zeros(1, 2, dtype=dtype), hf, obs.dt)
            z_stay = stay.reshape(-1, 6)[0, 2]
            u_last = torch.tensor(obs.last_command, dtype=dtype)[None]
            vals, valid = map_tensor.sample_patches(
                state.index_select(0, self._pose_cols)[None], self._along, self._across
            )
            patch = torch.where(valid, vals - state[2], self._nan)  # the observation's state is finite
            h_now = float(self.model(patch, u_last, state[3:5][None])[0])
            guard = self.guard
            flagged = guard is not None and (guard.rejects(obs) or bool(self._flags(patch, state[3:5][None])[0]))
        if flagged:
            h_now = min(h_now, -self.guard.unsafe_value)  # type: ignore[union-attr]
        prep = _Prepared(map_tensor, hf, state, state[2], z_stay, h_now, flagged)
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
        N = self.horizon
        nxt = self._step(prep.state.expand(B, 6), U, prep.heightfield, obs.dt).reshape(B, 6)
        if N > 1:  # u held for N periods: every pose on the way, one batched patch and network pass
            poses = [nxt]
            for _ in range(N - 1):
                poses.append(self._step(poses[-1], U, prep.heightfield, obs.dt).reshape(B, 6))
            nxt, U = torch.cat(poses), U.repeat(N, 1)
        if not bool(torch.isfinite(nxt).all()):
            raise InputError(f"barrier {self.name!r}: the dynamics model predicted a non-finite pose")
        # extract_patches_torch(nan_unknown=True) without its checks: the poses are finite, z_ref too
        z_ref = prep.z + (nxt[:, 2] - prep.z_stay)
        vals, valid = prep.map_tensor.sample_patches(nxt.index_select(1, self._pose_cols), self._along, self._across)
        patches = torch.where(valid, vals - z_ref[:, None, None], self._nan)
        h = self.model(patches, U, nxt[:, 3:5])
        if self.guard is not None:
            if prep.flagged:
                flags = torch.ones(h.shape, dtype=torch.bool)
            else:
                flags = self._flags(patches.detach(), None)
            if bool(flags.any()):
                h = torch.where(flags, torch.minimum(h, torch.full_like(h, -self.guard.unsafe_value)), h)
        if N > 1:
            h = h.reshape(N, B).amin(dim=0)
        return h.reshape(batch)

    numpy_guard = True
    """Class switch: a float32 barrier checks its guard with the NumPy twin of :meth:`PatchGuard.flags`
    (:func:`~safefilter.barriers.tcbf.onnx_geometry.guard_flags`: the same float32 arithmetic, the same
    flags, a fraction of the time at batch 1); False uses the torch guard (tests compare both ways)."""

    def _flags(self, patches: torch.Tensor, attitude: torch.Tensor | None) -> torch.Tensor:
        """(B,) bool: the guard flags the patches (B, rows, cols) without graph; ``attitude`` (B, 2) at the
        current pose (every check), None at predicted poses (impulse, plateau, clipped)."""
        guard, at_pose = self.guard, attitude is not None
        assert guard is not None
        if self.numpy_guard and self.dtype == torch.float32:
            if self._guard_limits is None or self._guard_limits[0] is not guard:
                self._guard_limits = (guard, asdict(guard))
            att = None if attitude is None else attitude.numpy()
            limits = self._guard_limits[1]
            return torch.from_numpy(guard_flags(limits, patches.numpy(), att, self.patch_spec, at_pose=at_pose))
        return guard.flags(patches, attitude, self.patch_spec, at_pose=at_pose)

    def _step(self, state: torch.Tensor, U: torch.Tensor, hf: HeightField, dt: float) -> torch.Tensor:
        """The dynamics model's next states (B, 6) for states (B, 6) and commands (B, 2) of the barrier's dtype."""
        if self._wheels_only:  # KinodynamicModel: these inputs pass its checks, so skip them
            return self.dynamics._step(state, U, hf, float(dt))
        return self.dynamics.next_pose(state, U, hf, dt)

    def predicted_poses(self, obs: TerrainObservation, u: Any) -> np.ndarray:
        """The dynamics model's next states (..., 6) for commands ``u`` (..., 2) (for plots and checks)."""
        prep = self._prepare(obs)
        U = torch.as_tensor(np.asarray(u, dtype=np.float64)).to(self.dtype)
        batch = U.shape[:-1]
        U = U.reshape(-1, 2)
        with torch.no_grad():
            nxt = self.dynamics.next_pose(prep.state.expand(U.shape[0], 6), U, prep.heightfield, obs.dt)
        return nxt.reshape(*batch, 6).numpy().astype(np.float64)


def guard_path(model_path: str | os.PathLike) -> Path:
    """Where the guard of a model file lives: ``<model>.guard.json`` beside its ``.json``."""
    p = Path(model_path)
    stem = p.name[: -len(".json")] if p.name.endswith(".json") else p.name
    return p.with_name(stem + ".guard.json")
