"""``OnnxTCBFBarrier``: the exported T-CBF on onnxruntime, a barrier with its own gradient.

The deploy twin of :class:`~safefilter.barriers.tcbf.TCBFBarrier` (one-step form): the same
``h_now`` / ``h_next`` on :class:`~safefilter.barriers.observation.TerrainObservation` s, from the
files ``safefilter export --onnx DIR`` writes (:mod:`~safefilter.barriers.tcbf.onnx_export`):
the T-CBF graphs (value, and value with its derivative), optionally the learned dynamics'
graph (its step and the step's Jacobian; without it the analytic :class:`~safefilter.barriers.tcbf.onnx_geometry.Kinematics`
predicts the pose, as ``TCBFBarrier``'s default :class:`~safefilter.dynamics.KinodynamicModel`
does), and the input guard the T-CBF sidecar names.

The map crop, the patches at poses, the analytic step and the guard's statistics are NumPy
(:mod:`~safefilter.barriers.tcbf.onnx_geometry`): no torch code runs when this barrier is
evaluated. This module imports no torch itself, but the package does (``safefilter/__init__.py``
and the barrier contract, :mod:`safefilter.barriers.base`, import it), so torch must be installed.

Loading never executes code: the sidecar is JSON; the ``.onnx`` bytes are read once, their
sha256 checked against the sidecar (a modified file is a :class:`~safefilter.errors.FileFormatError`)
and those same bytes handed to an ``onnxruntime.InferenceSession`` (no custom-op library is
registered); the session's input and output names, dtypes and shapes must equal the sidecar's.

Gradient
--------
``gradient="jvp"`` (default): exact. The derivative of the predicted pose in u (the dynamics'
Jacobian graph, or :meth:`Kinematics.step_dot`), of the patch samples at that pose (the bilinear
slopes of the map, as torch's ``grid_sample`` backward) and of the attitude are pushed through the
network in forward mode by the T-CBF's Jacobian graph: one batched onnxruntime run per graph.
``gradient="fd"``: central differences in u with steps :data:`FD_STEP`, the four perturbed commands
as one batched run. h_next is piecewise smooth — a patch sample whose interpolation touches an
unknown cell turns NaN, and the network's mask changes — so a difference quotient that straddles
such a switch is far from the autograd gradient; in float32 the step cannot be made small enough to
avoid them without rounding taking over (``docs/deploy.md`` has the measurements). The value at
``u0`` is computed first and the derivative only when the filter asks for it
(:meth:`OnnxTCBFBarrier.begin_linearize`), as the autograd barrier defers its backward pass.

Examples
--------
>>> from safefilter.barriers.tcbf.onnx_barrier import OnnxTCBFBarrier
>>> barrier = OnnxTCBFBarrier.from_dir("out/deploy")  # doctest: +SKIP
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safefilter.barriers.base import GradientBarrier
from safefilter.barriers.linearization import LazyLinearization, Linearization
from safefilter.barriers.observation import TerrainObservation
from safefilter.barriers.tcbf.onnx_geometry import F32, MapGrid, guard_flags, patches_at, patches_dot, reachable_crop
from safefilter.barriers.tcbf.onnx_io import GuardLimits, OnnxNetwork, guard_from_sidecar, read_sidecar
from safefilter.barriers.tcbf.onnx_kinematics import Kinematics, compose_body_step, compose_body_step_dot
from safefilter.errors import ConfigError, FileFormatError, InputError
from safefilter.robot import V4W
from safefilter.terrain.patches import PatchSpec

__all__ = ["OnnxTCBFBarrier", "FD_STEP", "GRADIENTS"]

FD_STEP = (1e-3, 1e-3)
"""Central-difference steps (δ_v [m/s], δ_ω [rad/s]) of ``gradient="fd"``."""

GRADIENTS = ("jvp", "fd")
"""The gradient modes (module docstring)."""


@dataclass(frozen=True, eq=False)
class _Prepared:
    """Per-observation work, cached in ``obs.cache``."""

    grid: MapGrid  # the crop the patches are read from
    grid_hf: MapGrid  # the crop the analytic model's wheels read
    state: np.ndarray  # (1, 6) float32
    z_stay: np.float32  # the dynamics' z for u = 0
    dyn_patch: np.ndarray | None  # (1, R, C): the learned model's patch at the current pose
    h_now: float
    flagged: bool
    memo: dict  # float32 command bytes -> h_next


class OnnxTCBFBarrier(GradientBarrier):
    """The exported T-CBF as an own-gradient barrier on :class:`TerrainObservation` s (module docstring).

    Parameters
    ----------
    network : OnnxNetwork
        The T-CBF value graph (kind ``"tcbf"``); its Jacobian graph is loaded from its sidecar.
    dynamics : OnnxNetwork, optional
        The learned forward model's graph (kind ``"dynamics"``: the step and its Jacobian in u);
        None: the analytic ``kinematics``.
    kinematics : Kinematics, optional
        The analytic model without ``dynamics`` (default: V4W, as ``KinodynamicModel()``).
    gamma : float, optional
        γ ∈ (0, 1]; default the sidecar's (the training value).
    name : str
    v_reach : float, optional
        Largest |v| [m/s] the dynamics execute (sizes the map crop); default from the robot.
    crop : bool
        Read only the reachable part of the map (as ``TCBFBarrier``; no value changes).
    guard : GuardLimits, optional
        The input guard; None checks nothing.
    gradient : {"jvp", "fd"}
        Exact forward-mode derivative or central differences (module docstring).
    fd_step : (float, float)
        (δ_v, δ_ω) of ``gradient="fd"``.
    threads : int
        onnxruntime intra-op threads of the T-CBF Jacobian graph loaded here.
    """

    def __init__(
        self,
        network: OnnxNetwork,
        *,
        dynamics: OnnxNetwork | None = None,
        kinematics: Kinematics | None = None,
        gamma: float | None = None,
        name: str = "tcbf",
        v_reach: float | None = None,
        crop: bool = True,
        guard: GuardLimits | None = None,
        gradient: str = "jvp",
        fd_step: tuple[float, float] = FD_STEP,
        threads: int = 1,
    ) -> None:
        if not isinstance(network, OnnxNetwork) or network.kind != "tcbf":
            raise ConfigError("network must be the OnnxNetwork of an exported T-CBF value graph (kind 'tcbf')")
        if dynamics is not None and (not isinstance(dynamics, OnnxNetwork) or dynamics.kind != "dynamics"):
            raise ConfigError("dynamics must be None or the OnnxNetwork of an exported dynamics graph")
        if dynamics is not None and kinematics is not None:
            raise ConfigError("give either dynamics (the learned model) or kinematics (the analytic one), not both")
        if gradient not in GRADIENTS:
            raise ConfigError(f"gradient must be one of {GRADIENTS}, got {gradient!r}")
        try:
            self.patch_spec = PatchSpec(**network.sidecar["conventions"]["patch"]["spec"])
            gamma = float(network.sidecar["barrier"]["gamma"]) if gamma is None else gamma
            if dynamics is not None:
                dconv = dynamics.sidecar["conventions"]
                kinematics = Kinematics.from_dict(dconv["kinematics"])
                self.dynamics_spec = PatchSpec(**dconv["patch"]["spec"])
                self.dynamics_dt = float(dconv["dt"])
        except (KeyError, TypeError, ValueError, ConfigError) as exc:
            raise FileFormatError(f"an ONNX sidecar ({network.path}, {dynamics and dynamics.path}): {exc}") from exc
        super().__init__(name=name, gamma=gamma)
        self.network, self.dynamics, self.gradient = network, dynamics, gradient
        self.network_jvp = network.jacobian(threads=threads)
        self.attitude_inputs = "attitude" in network.input_names
        self.kinematics = Kinematics() if kinematics is None else kinematics
        robot = self.kinematics.robot
        v_reach = max(abs(robot.v_min), abs(robot.v_max)) if v_reach is None else v_reach
        if isinstance(v_reach, bool) or not (
            isinstance(v_reach, (int, float)) and math.isfinite(v_reach) and v_reach >= 0
        ):
            raise ConfigError(f"v_reach must be a non-negative speed [m/s], got {v_reach!r}")
        self.v_reach = float(v_reach)
        self.crop = bool(crop)
        if guard is not None and not isinstance(guard, GuardLimits):
            raise ConfigError(f"guard must be GuardLimits or None, got {type(guard).__name__}")
        self.guard = guard
        dv, dw = (float(s) for s in fd_step)
        if not (dv > 0 and dw > 0 and math.isfinite(dv) and math.isfinite(dw)):
            raise ConfigError(f"fd_step must be two positive finite steps, got {fd_step!r}")
        self.fd_step = (dv, dw)
        spec = self.patch_spec
        self._patch_reach = float(math.hypot(np.abs(spec.along()).max(), np.abs(spec.across()).max()))
        r = robot if dynamics is None else V4W  # TCBFBarrier's wheel reach: the analytic model's robot
        self._wheel_reach = 0.5 * math.hypot(r.wheelbase, r.track)
        self._key = ("safefilter.onnx_tcbf", object())  # a sentinel, not id(self) (see TCBFBarrier)

    @classmethod
    def from_files(
        cls, network: str | os.PathLike, dynamics: str | os.PathLike | None = None, *, threads: int = 1, **kwargs: Any
    ) -> OnnxTCBFBarrier:
        """A barrier over exported files: the T-CBF ``.onnx`` (or its sidecar) and its Jacobian graph,
        optionally the dynamics ``.onnx``, and the guard the T-CBF sidecar names (every sha256 checked).

        Keyword arguments go to the constructor (``guard=None`` turns the guard off).
        """
        net = OnnxNetwork.load(network, threads=threads, kind="tcbf")
        dyn = None if dynamics is None else OnnxNetwork.load(dynamics, threads=threads, kind="dynamics")
        if "guard" not in kwargs:
            kwargs["guard"] = guard_from_sidecar(net)
        return cls(net, dynamics=dyn, threads=threads, **kwargs)

    @classmethod
    def from_dir(cls, directory: str | os.PathLike, *, learned_dynamics: bool = True, **kwargs: Any) -> OnnxTCBFBarrier:
        """:meth:`from_files` on the one T-CBF (and, with ``learned_dynamics``, the one dynamics) export in a folder."""
        found: dict[str, list[Path]] = {"tcbf": [], "dynamics": []}
        for side in sorted(Path(directory).glob("*.onnx.json")):
            doc = read_sidecar(side)
            if isinstance(doc, dict) and doc.get("kind") in found:
                found[doc["kind"]].append(side)
        if len(found["tcbf"]) != 1 or (learned_dynamics and len(found["dynamics"]) != 1):
            raise FileFormatError(
                f"{directory} must hold one T-CBF export{' and one dynamics export' if learned_dynamics else ''}; "
                f"found {[p.name for p in found['tcbf'] + found['dynamics']]} (name the files with from_files)"
            )
        return cls.from_files(found["tcbf"][0], found["dynamics"][0] if learned_dynamics else None, **kwargs)

    # ------------------------------------------------------------------ preparation
    def _prepare(self, obs: Any) -> _Prepared:
        if not isinstance(obs, TerrainObservation):
            raise InputError(f"barrier {self.name!r} needs a TerrainObservation, got {type(obs).__name__}")
        prep = obs.cache.get(self._key)
        if prep is not None:
            return prep
        if self.dynamics is not None and abs(obs.dt - self.dynamics_dt) > 1e-9:
            raise InputError(f"the exported dynamics predict steps of {self.dynamics_dt:g} s, got dt = {obs.dt!r}")
        reach = self.v_reach * obs.dt
        half = reach + self._patch_reach + 0.05 if self.crop else None
        half_hf = reach + self._wheel_reach + 0.05 if self.crop and self.dynamics is None else half
        shared = ("safefilter.onnx_map", half, half_hf)  # NumPy crops of the map, shared by ONNX T-CBF barriers
        maps = obs.cache.get(shared)
        if maps is None:
            x, y = obs.state[0], obs.state[1]
            hm, fill = reachable_crop(obs.heightmap, x, y, half)
            grid = MapGrid(hm, fill)
            maps = (grid, grid if half_hf == half else MapGrid(reachable_crop(obs.heightmap, x, y, half_hf)[0], fill))
            obs.cache[shared] = maps
        grid, grid_hf = maps
        state = obs.state.astype(F32)[None]
        dyn_patch = None
        if self.dynamics is not None:
            dyn_patch = patches_at(grid, state[:, [0, 1, 5]], self.dynamics_spec, state[:, 2])
        z_stay = self._step(state, np.zeros((1, 2), F32), grid_hf, obs.dt, dyn_patch)[0, 2]
        patch = patches_at(grid, state[:, [0, 1, 5]], self.patch_spec, state[:, 2])
        h_now = float(self._net(patch, obs.last_command.astype(F32)[None], state[:, 3:5])[0])
        g = self.guard
        flagged = g is not None and (
            g.rejects(obs) or bool(guard_flags(g.as_dict(), patch, state[:, 3:5], self.patch_spec, at_pose=True)[0])
        )
        if flagged:
            h_now = min(h_now, -self.guard.unsafe_value)  # type: ignore[union-attr]
        prep = _Prepared(grid, grid_hf, state, z_stay, dyn_patch, h_now, flagged, {})
        obs.cache[self._key] = prep
        return prep

    def _net(self, patches: np.ndarray, U: np.ndarray, attitude: np.ndarray) -> np.ndarray:
        args = (patches, U, attitude) if self.attitude_inputs else (patches, U)
        return self.network.run(*args)[0]

    def _dyn_inputs(self, U: np.ndarray, patch: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, ...]:
        B = U.shape[0]
        return np.broadcast_to(patch, (B, *patch.shape[1:])), np.broadcast_to(S[:, 3:5], (B, 2)), U

    def _step(self, S: np.ndarray, U: np.ndarray, grid: MapGrid, dt: float, patch: np.ndarray | None) -> np.ndarray:
        """States (B, 6) after U (B, 2) from the shared state S (1, 6); ``patch``: the learned model's patch there."""
        if self.dynamics is None:
            return self.kinematics.step(S, U, grid, dt)
        assert patch is not None
        d = self.dynamics.run(*self._dyn_inputs(U, patch, S))[0]  # (its second output: the Jacobian)
        return compose_body_step(np.broadcast_to(S, (U.shape[0], 6)), d)

    def _guarded(self, prep: _Prepared, h: np.ndarray, patches: np.ndarray) -> np.ndarray:
        """Where the guard flags a patch (or the whole observation): h ← min(h, −unsafe_value)."""
        g = self.guard
        if g is None:
            return np.ones(h.shape, bool)
        flags = (
            np.ones(h.shape, bool)
            if prep.flagged
            else guard_flags(g.as_dict(), patches, None, self.patch_spec, at_pose=False)
        )
        c = -g.unsafe_value
        keep = np.where(flags, (h < c) + 0.5 * (h == c), 1.0)  # how much of h's derivative min(h, c) keeps
        h[:] = np.where(flags, np.minimum(h, c), h)
        return keep

    def _values(self, obs: TerrainObservation, U: np.ndarray) -> np.ndarray:
        """h_next (B,) float64 for float32 commands U (B, 2): one batched run per graph."""
        prep = self._prepare(obs)
        nxt = self._step(prep.state, U, prep.grid_hf, obs.dt, prep.dyn_patch)
        z_ref = prep.state[0, 2] + (nxt[:, 2] - prep.z_stay)
        patches = patches_at(prep.grid, nxt[:, [0, 1, 5]], self.patch_spec, z_ref)
        h = self._net(patches, U, nxt[:, 3:5]).astype(np.float64)
        self._guarded(prep, h, patches)
        return h

    def _jvp(self, obs: TerrainObservation, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """h_next (B,) and its exact gradient (B, 2) for float32 commands U (B, 2)."""
        prep = self._prepare(obs)
        S = prep.state
        if self.dynamics is None:
            nxt, nd = self.kinematics.step_dot(S, U, prep.grid_hf, obs.dt)
        else:
            assert prep.dyn_patch is not None
            d, dd = self.dynamics.run(*self._dyn_inputs(U, prep.dyn_patch, S))
            nxt, nd = compose_body_step_dot(np.broadcast_to(S, (U.shape[0], 6)), d, dd)
        z_ref = S[0, 2] + (nxt[:, 2] - prep.z_stay)
        patches, pdot = patches_dot(
            prep.grid, nxt[:, [0, 1, 5]], self.patch_spec, z_ref, nd[..., [0, 1, 5]], nd[..., 2]
        )
        if self.attitude_inputs:
            h, hdot = self.network_jvp.run(patches, U, nxt[:, 3:5], pdot, nd[..., 3:5])
        else:
            h, hdot = self.network_jvp.run(patches, U, pdot)
        h = h.astype(np.float64)
        keep = self._guarded(prep, h, patches)
        return h, hdot.astype(np.float64) * keep[:, None]

    def _commands(self, u: Any) -> np.ndarray:
        U = np.asarray(u, dtype=np.float64)
        if U.ndim not in (1, 2) or U.shape[-1] != 2 or not np.isfinite(U).all():
            raise InputError(f"u must be finite commands of shape (2,) or (B, 2) = (v, omega), got {np.shape(u)}")
        return U.reshape(-1, 2).astype(F32)

    def _fd(self, obs: TerrainObservation, U: np.ndarray) -> np.ndarray:
        """Central-difference gradients (B, 2): the 4·B perturbed commands as one batch."""
        dv, dw = self.fd_step
        rows = np.repeat(np.asarray(U, np.float64), 4, axis=0).reshape(-1, 4, 2)
        rows[:, 0, 0] += dv
        rows[:, 1, 0] -= dv
        rows[:, 2, 1] += dw
        rows[:, 3, 1] -= dw
        r32 = rows.astype(F32)
        den = np.stack([r32[:, 0, 0] - r32[:, 1, 0], r32[:, 2, 1] - r32[:, 3, 1]], axis=1).astype(np.float64)
        h = self._values(obs, r32.reshape(-1, 2)).reshape(-1, 4)
        return np.stack([h[:, 0] - h[:, 1], h[:, 2] - h[:, 3]], axis=1) / den

    def _value_at(self, obs: TerrainObservation, u32: np.ndarray) -> float:
        memo = self._prepare(obs).memo
        key = u32.tobytes()
        if key not in memo:
            memo[key] = float(self._values(obs, u32[None])[0])
        return memo[key]

    def _gradient(self, obs: TerrainObservation, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.gradient == "jvp":
            return self._jvp(obs, U)
        return self._values(obs, U), self._fd(obs, U)

    # ------------------------------------------------------------------ the contract
    def h_now(self, obs: Any) -> float:
        """``TCBF(patch at the current pose, last command)`` (the guard's verdict included)."""
        return self._prepare(obs).h_now

    def evaluate_next(self, obs: Any, u: np.ndarray) -> float | np.ndarray:
        """``h_next`` for ``u`` (2,) (a float) or (B, 2) (a float64 array (B,))."""
        U = self._commands(u)
        if np.ndim(u) == 1:
            return self._value_at(obs, U[0])
        return self._values(obs, U)

    def linearize(self, obs: Any, u0: np.ndarray) -> Linearization:
        """Value and gradient (2,) of ``h_next`` at ``u0``."""
        U = self._commands(u0)
        h, g = self._gradient(obs, U)
        return Linearization(self._prepare(obs).memo.setdefault(U[0].tobytes(), float(h[0])), g[0])

    def begin_linearize(self, obs: Any, u0: np.ndarray) -> LazyLinearization:
        """The value at ``u0`` now, the gradient when the filter asks for it."""
        U = self._commands(u0)
        value = self._value_at(obs, U[0])
        return LazyLinearization(value, grad_fn=lambda: self._gradient(obs, U)[1][0])

    def linearize_batch(self, obs: Any, U0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values (B,) and gradients (B, 2) at the rows of ``U0``, in one batch."""
        return self._gradient(obs, self._commands(U0))

    def predicted_poses(self, obs: TerrainObservation, u: Any) -> np.ndarray:
        """The dynamics' next states (..., 6) for commands ``u`` (..., 2) (float64)."""
        prep = self._prepare(obs)
        U = np.asarray(u, dtype=np.float64)
        out = self._step(prep.state, U.reshape(-1, 2).astype(F32), prep.grid_hf, obs.dt, prep.dyn_patch)
        return out.astype(np.float64).reshape(*U.shape[:-1], 6)
