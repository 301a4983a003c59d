"""A learned forward kinodynamic model (the role TAL plays in the T-CBF paper).

``LearnedKinodynamicModel`` predicts where one control period of a command
takes the robot on rocky terrain — trained on the same logged drives as
T-CBF — with the interface of the analytic
:class:`~safefilter.dynamics.KinodynamicModel`
(``step(state, u, terrain, dt)``, ``next_pose``), so either can drive the
barrier or a planner.

What it predicts
----------------
From the elevation patch at the current pose (100 × 40 cells, heights
relative to the robot's z, NaN = unknown: the T-CBF patch), the current roll
and pitch and the command u = (v, ω) it predicts

    (Δx_b, Δy_b, Δψ, roll', pitch', Δz)

— the displacement in the body frame of the current pose [m], the yaw change
[rad], the next roll and pitch [rad] and the change of z [m].

Residual on the analytic model
------------------------------
With ``residual=True`` (default) the network predicts a *correction* to the
analytic model evaluated on the same patch: the Ackermann arc of
:class:`KinodynamicModel` (speed and steering limits, slope projection) and
the plane through the four wheel contacts, looked up in the patch itself
(it covers the wheels at the next pose: it spans −0.26 … +0.54 m along the
heading and ±0.16 m across). The network thus learns what the geometry
misses — wheel slip on steep faces, the servo's lag, the chassis resting on
rocks, suspension articulation — and starts from the geometric answer. The
patch's unknown cells are filled with its lowest known height for the
geometric part (as :class:`~safefilter.dynamics.HeightField` does with a map).

Network
-------
A small CNN over (normalized heights, validity mask) like T-CBF's (stride-2
convolutions), an MLP over [CNN features, roll, pitch, v, ω, the analytic
prediction], six outputs scaled by the per-output standard deviations of
the training targets (stored with the model). Default: 4 → 8 → 16 channels,
32 features, two hidden layers of 64: 42,114 parameters (165 kB as float32).

Limits
------
One control period only: ``dt`` must equal the training period
(``config.dt``; a different ``dt`` is an :class:`InputError`). The state has
no velocity, so the model cannot know the speed the robot actually has
(inertia); it learns the average response to a command.

Training (:func:`~safefilter.dynamics.learned.train.train_learned_dynamics`)
and files (:mod:`safefilter.dynamics.learned.io`) live beside this module.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, cast

import numpy as np
import torch
from torch import nn

from safefilter.dynamics.heightfield import HeightField
from safefilter.dynamics.kinodynamic import KinodynamicModel, _check_dt, _wrap_angle
from safefilter.errors import ConfigError, InputError
from safefilter.terrain.heightmap import HeightMap
from safefilter.terrain.patches import MapTensor, PatchSpec, extract_patches_torch

__all__ = [
    "LearnedDynamicsConfig",
    "ForwardDynamicsNet",
    "LearnedKinodynamicModel",
    "OUTPUT_NAMES",
    "dynamics_targets",
    "analytic_on_patch",
]

OUTPUT_NAMES = ("dx_body", "dy_body", "dyaw", "roll_next", "pitch_next", "dz")
"""The six predicted quantities, in order (metres and radians)."""


def _ints(value: Any, name: str) -> tuple[int, ...]:
    try:
        out = tuple(int(v) for v in value)
    except TypeError as exc:
        raise ConfigError(f"LearnedDynamicsConfig.{name} must be a sequence of integers, got {value!r}") from exc
    if any(v < 1 for v in out):
        raise ConfigError(f"LearnedDynamicsConfig.{name} must hold positive integers, got {value!r}")
    return out


@dataclass(frozen=True)
class LearnedDynamicsConfig:
    """Architecture and conventions of a :class:`LearnedKinodynamicModel`.

    Attributes
    ----------
    rows, cols, resolution, forward_offset
        The patch (:class:`~safefilter.terrain.PatchSpec` fields) [cells, m].
    dt : float
        The control period it predicts [s].
    height_clip : float
        Relative heights are clipped to ±height_clip [m] and divided by it.
    conv_channels, conv_kernels, conv_strides : tuple of int
    feature_dim : int
    hidden : tuple of int
        Hidden widths of the MLP.
    residual : bool
        Predict a correction to the analytic model on the patch (module docstring).
    output_scale : tuple of 6 floats
        Per-output scale of the network's outputs [m or rad] (set from the training targets).
    v_scale, omega_scale : float
        Command scales [m/s], [rad/s].
    """

    rows: int = 100
    cols: int = 40
    resolution: float = 0.008
    forward_offset: float = 0.14
    dt: float = 0.1
    height_clip: float = 0.5
    conv_channels: tuple[int, ...] = (4, 8, 16)
    conv_kernels: tuple[int, ...] = (2, 3, 3)
    conv_strides: tuple[int, ...] = (2, 2, 2)
    feature_dim: int = 32
    hidden: tuple[int, ...] = (64, 64)
    residual: bool = True
    output_scale: tuple[float, ...] = (0.05, 0.01, 0.05, 0.05, 0.05, 0.01)
    v_scale: float = 1.0
    omega_scale: float = 2.0

    def __post_init__(self) -> None:
        for name in ("conv_channels", "conv_kernels", "conv_strides", "hidden"):
            object.__setattr__(self, name, _ints(getattr(self, name), name))
        n = len(self.conv_channels)
        if n == 0 or len(self.conv_kernels) != n or len(self.conv_strides) != n:
            raise ConfigError("LearnedDynamicsConfig conv_channels, conv_kernels, conv_strides must be equally long")
        scale = tuple(float(v) for v in self.output_scale)
        if len(scale) != 6 or not all(math.isfinite(v) and v > 0 for v in scale):
            raise ConfigError(
                f"LearnedDynamicsConfig.output_scale must be 6 positive numbers, got {self.output_scale!r}"
            )
        object.__setattr__(self, "output_scale", scale)
        for name in ("dt", "height_clip", "resolution", "v_scale", "omega_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"LearnedDynamicsConfig.{name} must be positive, got {v!r}")
        self.patch_spec()  # validates rows, cols, forward_offset

    def patch_spec(self) -> PatchSpec:
        """The patch geometry."""
        return PatchSpec(
            rows=int(self.rows),
            cols=int(self.cols),
            resolution=float(self.resolution),
            forward_offset=float(self.forward_offset),
        )

    def conv_output_size(self) -> tuple[int, int]:
        h, w = self.rows, self.cols
        for k, s in zip(self.conv_kernels, self.conv_strides):
            p = (k - 1) // 2
            h, w = (h + 2 * p - k) // s + 1, (w + 2 * p - k) // s + 1
        return h, w

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Any) -> LearnedDynamicsConfig:
        if not isinstance(data, dict):
            raise ConfigError("a LearnedDynamicsConfig must be a JSON object")
        extra = sorted(set(data) - {f.name for f in fields(cls)})
        if extra:
            raise ConfigError(f"unknown LearnedDynamicsConfig fields: {extra}")
        return cls(**data)


# ---------------------------------------------------------------------- geometry on the patch
def _fill_unknown(patch: torch.Tensor, fallback: float) -> torch.Tensor:
    """NaN cells → the lowest known height of their patch (``fallback`` for a patch with none)."""
    known = patch == patch
    big = torch.finfo(patch.dtype).max
    low = torch.where(known, patch, torch.full_like(patch, big)).amin(dim=(-2, -1), keepdim=True)
    low = torch.where(low >= big, torch.full_like(low, fallback), low)
    return torch.where(known, patch, low.expand_as(patch))


def _patch_lookup(filled: torch.Tensor, spec: PatchSpec, s: torch.Tensor, l: torch.Tensor) -> torch.Tensor:
    """Bilinear height of patch ``filled`` (B, R, C) at body-frame points s (along), l (left), each (B, P).

    Points outside the patch are clamped to its border (zero gradient there).
    """
    B, R, C = filled.shape
    res = spec.resolution
    r = ((s - float(spec.along()[0])) / res).clamp(0.0, R - 1.0)
    c = ((l - float(spec.across()[0])) / res).clamp(0.0, C - 1.0)
    r0 = torch.clamp(torch.floor(r.detach()), max=R - 2.0)
    c0 = torch.clamp(torch.floor(c.detach()), max=C - 2.0)
    fr, fc = r - r0, c - c0
    base = (torch.arange(B, device=filled.device) * (R * C))[:, None] + r0.long() * C + c0.long()
    flat = filled.reshape(-1)
    h00 = flat[base]
    h10 = flat[base + C]
    h01 = flat[base + 1]
    h11 = flat[base + C + 1]
    return h00 + fr * (h10 - h00) + fc * (h01 - h00) + fr * fc * (h11 - h10 - h01 + h00)


def analytic_on_patch(
    kin: KinodynamicModel, patch: torch.Tensor, pitch: torch.Tensor, u: torch.Tensor, dt: float, spec: PatchSpec
) -> torch.Tensor:
    """The analytic model's one-step prediction in the body frame, from a patch instead of a map.

    Parameters
    ----------
    kin : KinodynamicModel
    patch : Tensor (B, R, C)
        Heights relative to the robot's z [m]; NaN = unknown (filled with the patch's lowest known height).
    pitch : Tensor (B,)
        Current pitch [rad] (for the slope projection).
    u : Tensor (B, 2)
        Commands (v, ω).
    dt : float
    spec : PatchSpec

    Returns
    -------
    Tensor (B, 6)
        (Δx_b, Δy_b, Δψ, roll', pitch', Δz) as :data:`OUTPUT_NAMES`; differentiable in u.
    """
    v, w = kin.limit_command(u).unbind(-1)
    s = v * torch.cos(pitch) if kin.slope_projection else v
    dpsi = w * dt
    chord = s * dt * torch.sinc(dpsi * (0.5 / math.pi))
    dx, dy = chord * torch.cos(0.5 * dpsi), chord * torch.sin(0.5 * dpsi)
    cx, cy = kin.contact_points(dx, dy, dpsi)  # (B, 4): FL, FR, RL, RR in the body frame of t
    filled = _fill_unknown(patch, -kin.ride_height)
    zc = _patch_lookup(filled, spec, cx, cy)
    L, W = kin.robot.wheelbase, kin.robot.track
    front, rear = 0.5 * (zc[:, 0] + zc[:, 1]), 0.5 * (zc[:, 2] + zc[:, 3])
    left, right = 0.5 * (zc[:, 0] + zc[:, 2]), 0.5 * (zc[:, 1] + zc[:, 3])
    pitch_n = torch.atan(-(front - rear) / L)
    roll_n = torch.atan((left - right) / W * torch.cos(pitch_n))
    dz = zc.mean(dim=-1) + kin.ride_height
    return torch.stack([dx, dy, dpsi, roll_n, pitch_n, dz], dim=-1)


def dynamics_targets(state_t: np.ndarray, state_next: np.ndarray) -> np.ndarray:
    """The six targets (:data:`OUTPUT_NAMES`) of transitions state_t → state_next, each (N, 6)."""
    s0 = np.asarray(state_t, dtype=np.float64)
    s1 = np.asarray(state_next, dtype=np.float64)
    d = s1[:, :2] - s0[:, :2]
    c, s = np.cos(s0[:, 5]), np.sin(s0[:, 5])
    dyaw = (s1[:, 5] - s0[:, 5] + np.pi) % (2 * np.pi) - np.pi
    return np.stack(
        [c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], dyaw, s1[:, 3], s1[:, 4], s1[:, 2] - s0[:, 2]], axis=1
    )


# ---------------------------------------------------------------------- network
def _output_layer(mlp: nn.Sequential) -> nn.Linear:
    """The last layer of :class:`ForwardDynamicsNet`'s MLP (a Linear; its weight's dtype is the net's)."""
    return cast(nn.Linear, mlp[-1])


class ForwardDynamicsNet(nn.Module):
    """CNN over the patch + MLP over [features, roll, pitch, v, ω, analytic prediction] → 6 outputs."""

    output_scale: torch.Tensor  # buffers registered in __init__
    input_scale: torch.Tensor

    def __init__(self, config: LearnedDynamicsConfig) -> None:
        super().__init__()
        self.config = config
        layers: list[nn.Module] = []
        c_in = 2
        for c_out, k, s in zip(config.conv_channels, config.conv_kernels, config.conv_strides):
            layers += [nn.Conv2d(c_in, c_out, k, stride=s, padding=(k - 1) // 2), nn.SiLU()]
            c_in = c_out
        self.cnn = nn.Sequential(*layers)
        oh, ow = config.conv_output_size()
        self.features = nn.Sequential(nn.Linear(c_in * oh * ow, config.feature_dim), nn.SiLU())
        sizes = [config.feature_dim + 4 + 6, *config.hidden, 6]
        mlp: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            mlp.append(nn.Linear(a, b))
            if i < len(sizes) - 2:
                mlp.append(nn.SiLU())
        self.mlp = nn.Sequential(*mlp)
        with torch.no_grad():  # start at the analytic answer (residual) / at zero
            out = _output_layer(self.mlp)
            out.weight.mul_(0.1)
            out.bias.zero_()
        self.register_buffer("output_scale", torch.tensor(config.output_scale, dtype=torch.float32), persistent=False)
        self.register_buffer(
            "input_scale",
            torch.tensor([1.0, 1.0, config.v_scale, config.omega_scale], dtype=torch.float32),
            persistent=False,
        )

    def forward(self, patch: torch.Tensor, roll_pitch: torch.Tensor, u: torch.Tensor, baseline: torch.Tensor):
        """Outputs (B, 6) in the units of :data:`OUTPUT_NAMES` (corrections when residual)."""
        cfg = self.config
        dtype = _output_layer(self.mlp).weight.dtype
        patch = patch.to(dtype)
        mask = patch == patch
        heights = torch.nan_to_num(patch, nan=0.0).clamp(-cfg.height_clip, cfg.height_clip) / cfg.height_clip
        x = self.cnn(torch.stack([heights, mask.to(dtype)], dim=1))
        feats = self.features(x.flatten(1))
        scale = self.output_scale.to(dtype)
        inputs = torch.cat([roll_pitch.to(dtype), u.to(dtype)], dim=-1) / self.input_scale.to(dtype)
        z = torch.cat([feats, inputs, baseline.to(dtype) / scale], dim=-1)
        return self.mlp(z) * scale


class LearnedKinodynamicModel:
    """The learned one-step model with :class:`KinodynamicModel`'s interface.

    Parameters
    ----------
    net : ForwardDynamicsNet
        Trained network (frozen in place: eval mode, ``requires_grad_(False)``).
    kinematics : KinodynamicModel, optional
        The analytic model of the residual (and the command limits).
    """

    def __init__(self, net: ForwardDynamicsNet, kinematics: KinodynamicModel | None = None) -> None:
        if not isinstance(net, ForwardDynamicsNet):
            raise ConfigError(f"net must be a ForwardDynamicsNet, got {type(net).__name__}")
        self.net = net.eval().requires_grad_(False)
        self.config = net.config
        self.kinematics = KinodynamicModel() if kinematics is None else kinematics
        self.patch_spec = self.config.patch_spec()

    @property
    def dtype(self) -> torch.dtype:
        return _output_layer(self.net.mlp).weight.dtype

    def _map(self, terrain: Any, dtype: torch.dtype) -> MapTensor:
        if isinstance(terrain, MapTensor):
            return terrain
        if isinstance(terrain, HeightField):
            terrain = terrain.heightmap
        if not isinstance(terrain, HeightMap):
            raise InputError(f"terrain must be a HeightMap, HeightField or MapTensor, got {type(terrain).__name__}")
        return terrain.derived(("learned_dynamics_map", dtype), lambda: MapTensor(terrain, dtype=dtype))

    def predict(self, patch: torch.Tensor, roll_pitch: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """(Δx_b, Δy_b, Δψ, roll', pitch', Δz) (B, 6) from patches (B, R, C), (roll, pitch) (B, 2), u (B, 2)."""
        base = analytic_on_patch(self.kinematics, patch, roll_pitch[:, 1], u, self.config.dt, self.patch_spec)
        if not self.config.residual:
            base_in = torch.zeros_like(base)
            return self.net(patch, roll_pitch, u, base_in)
        return base + self.net(patch, roll_pitch, u, base)

    def step(self, state: torch.Tensor, u: torch.Tensor, terrain: Any, dt: float) -> torch.Tensor:
        """State (..., 6) after command ``u`` (..., 2) for one period ``dt`` (must equal ``config.dt``).

        ``terrain`` is the robot's elevation map (HeightMap, HeightField or MapTensor; NaN =
        unknown). ``state`` and ``u`` broadcast; differentiable in u (and state).
        """
        if not isinstance(state, torch.Tensor) or not isinstance(u, torch.Tensor):
            raise InputError("state and u must be torch tensors (use next_pose for array-likes)")
        if state.ndim < 1 or state.shape[-1] != 6 or u.ndim < 1 or u.shape[-1] != 2:
            raise InputError(f"state must be (..., 6) and u (..., 2), got {tuple(state.shape)}, {tuple(u.shape)}")
        _check_dt(dt)
        if abs(float(dt) - self.config.dt) > 1e-9:
            raise InputError(f"this learned model predicts steps of {self.config.dt:g} s, got dt = {dt!r}")
        dtype = self.dtype
        state, u = state.to(dtype), u.to(dtype)
        if not (bool(torch.isfinite(state).all()) and bool(torch.isfinite(u).all())):
            raise InputError("state and u must be finite")
        try:
            batch = torch.broadcast_shapes(state.shape[:-1], u.shape[:-1])
        except RuntimeError as exc:
            raise InputError(f"state {tuple(state.shape)} and u {tuple(u.shape)} do not broadcast") from exc
        mt = self._map(terrain, dtype)
        n = math.prod(batch)
        S = state.expand(*batch, 6).reshape(n, 6)
        U = u.expand(*batch, 2).reshape(n, 2)
        # one state shared by many commands (the barrier's and the planner's case): one patch
        src = state.reshape(-1, 6) if math.prod(state.shape[:-1]) == 1 else S
        patches = extract_patches_torch(
            mt, src[:, [0, 1, 5]], self.patch_spec, z_ref=src[:, 2], nan_unknown=True
        ).heights
        if patches.shape[0] != n:
            patches = patches.expand(n, *patches.shape[1:])
        d = self.predict(patches, S[:, 3:5], U)
        yaw = S[:, 5]
        c, s = torch.cos(yaw), torch.sin(yaw)
        x = S[:, 0] + c * d[:, 0] - s * d[:, 1]
        y = S[:, 1] + s * d[:, 0] + c * d[:, 1]
        out = torch.stack([x, y, S[:, 2] + d[:, 5], d[:, 3], d[:, 4], _wrap_angle(yaw + d[:, 2])], dim=-1)
        return out.reshape(*batch, 6)

    def next_pose(self, state: Any, u: Any, terrain: Any, dt: float) -> torch.Tensor:
        """:meth:`step` that also takes array-likes (like :meth:`KinodynamicModel.next_pose`)."""
        dtype = self.dtype
        try:
            st = state if isinstance(state, torch.Tensor) else torch.as_tensor(np.asarray(state, dtype=np.float64))
            ut = u if isinstance(u, torch.Tensor) else torch.as_tensor(np.asarray(u, dtype=np.float64))
        except (TypeError, ValueError) as exc:
            raise InputError(f"state and u must be numeric arrays: {exc}") from exc
        return self.step(st.to(dtype), ut.to(dtype), terrain, dt)
