"""The T-CBF network: ``h = TCBF(patch, u)``, a learned traversability barrier.

Input
-----
``patch`` (B, rows, cols) — terrain heights [m] relative to the robot
(``h − z_robot``) on the yaw-aligned patch (default 100 × 40 cells of 0.008 m:
0.8 m along the heading × 0.32 m across); NaN marks an unknown cell.
``u`` (B, 2) — the command (v [m/s], ω [rad/s]).

What the model does with them
-----------------------------
1. **Validity mask and normalization** (inside the model, so every caller gets
   the same treatment). ``mask = ~isnan(patch)``; known cells become
   ``clip(patch, ±height_clip) / height_clip`` (RobotiXX's public code: ±0.5 m,
   divided by 0.5), unknown cells become ``unknown_fill``. The mask is a second
   input channel, so the network can learn to treat unknown terrain
   conservatively instead of mistaking it for flat ground. NaN never enters an
   arithmetic op (``nan_to_num`` first), so NaN cells give finite ``h`` and
   finite gradients (zero gradient w.r.t. an unknown cell's value).
2. **CNN** over the 2-channel image: strided 2-D convolutions, then a linear
   layer to a feature vector φ(o). The default stem is a 2 × 2 convolution
   of stride 2 (non-overlapping: it sees 0.016 m cells, still far below the
   0.06 m wheel radius); at batch 1 on a CPU the cost of a convolution is
   dominated by per-call overhead and by the input-gradient pass, and a 5 × 5
   stem at full resolution cost ≈ 4× more in forward + backward.
3. **Control encoder** ψ(u): a small MLP over ``(v / v_scale, ω / ω_scale)``
   (default: one layer of 32 with SiLU).
4. **Head** to the scalar ``h`` (h ≥ 0 safe), chosen by name from
   :data:`HEADS`:

   * ``"film"`` (default): ψ(u) produces a per-feature scale and shift,
     ``z = act(φ(o) ⊙ a(u) + b(u))`` (a starts near 1), then an MLP to ``h``.
   * ``"concat"``: an MLP over ``concat(φ(o), ψ(u))``.

Why the command must enter the head
-----------------------------------
The paper's loss writes ``h(o_{t+1})·u_e``: a patch score multiplied by the
encoded command. A product of a scalar with a fixed encoding can only rescale
h — it cannot say "this ledge is fine at 0.2 m/s but not at 1.5 m/s", and a
command that merely scales h flips the sign of the barrier for reversing
commands. In the filter, ∇_u h_next has two paths: (i) through the patch at
the pose the kinodynamic model predicts for u (geometry: *where* the robot
goes) and (ii) through the command input itself (dynamics: speed into a
slope, too little throttle on a ledge). Path (ii) exists only if u interacts
with the terrain features before the output, so both heads here mix ψ(u) with
φ(o) nonlinearly: FiLM multiplicatively per feature (speed can amplify the
weight of a hazard feature), concat through a hidden layer. Smooth
activations (SiLU by default) keep ∇_u h continuous, which the filter's
re-linearization relies on.

Size
----
The default configuration has 66,745 parameters (CNN 2→8→16→32→32 channels
over 100 × 40 → 50 × 20 → 25 × 10 → 13 × 5 → 7 × 3, φ of 64, ψ of 32, FiLM
head with one hidden layer of 64). At batch 1 with ``torch.set_num_threads(1)``
on the shared 2-core development machine (load average 2–4, medians):
forward ≈ 0.24 ms; forward + backward w.r.t. (patch, u), the filter's
h_next(u), ≈ 0.62–0.72 ms; forward + backward w.r.t. the parameters ≈ 0.86 ms.
A 5 × 5 full-resolution stem with the same widths took 1.6–1.8× longer for
forward + backward in the same process.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from safefilter.errors import ConfigError, InputError

__all__ = ["TCBFConfig", "TCBF", "HEADS", "ACTIVATIONS"]


ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {
    "silu": nn.SiLU,
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "tanh": nn.Tanh,
    "softplus": nn.Softplus,
}
"""Activation functions by name (the ``activation`` field of :class:`TCBFConfig`)."""


def _tuple_of_ints(value: Any, name: str) -> tuple[int, ...]:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise ConfigError(f"TCBFConfig.{name} must be a sequence of integers, got {value!r}")
    items = list(value)
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in items):
        raise ConfigError(f"TCBFConfig.{name} must contain integers, got {value!r}")
    return tuple(int(v) for v in items)


@dataclass(frozen=True)
class TCBFConfig:
    """Every architecture hyper-parameter of :class:`TCBF`.

    Attributes
    ----------
    rows, cols : int
        Patch size [cells]: ``rows`` along the heading, ``cols`` across.
    height_clip : float
        Relative heights are clipped to ``±height_clip`` [m] and divided by it.
    unknown_fill : float
        Normalized value in [-1, 1] given to unknown (NaN) cells (−1 = a drop
        of ``height_clip``); the mask channel marks them as well.
    v_scale, omega_scale : float
        Command scales [m/s], [rad/s]: the encoder sees ``(v / v_scale, ω / omega_scale)``.
    conv_channels, conv_kernels, conv_strides : tuple of int
        One entry per convolution layer (padding ``(kernel − 1) // 2``).
    feature_dim : int
        Size of the patch feature vector φ(o).
    encoder_hidden : tuple of int
        Hidden widths of the control encoder MLP.
    encoder_dim : int
        Size of ψ(u).
    head : str
        A key of :data:`HEADS` (``"film"`` or ``"concat"``).
    head_hidden : tuple of int
        Hidden widths of the MLP from the mixed features to ``h``.
    activation : str
        A key of :data:`ACTIVATIONS`.
    conservative_unknown : bool
        Unknown cells are never judged safer than level ground: for a patch
        with unknown cells, ``h = min(h(patch), h(patch with its unknown cells
        known, at ground_fill))``. Holds by construction for any weights, at
        the price of a second network pass on those patches.
    ground_fill : float
        Relative height [m] of the unknown cells in the conservative pass:
        level ground under the robot. Patches are heights minus the robot's
        reference z (the wheel centres), so level ground reads one wheel radius
        below it: −0.06 m for the V4W (the median cell of the collected patches
        is −0.067 m). A fill at 0 m (the wheel centres) would compare unknown
        cells with a 0.06 m step up.
    output_offset : float
        Subtracted from the network's output: ``h = net(patch, u) −
        output_offset``. 0 after training; :func:`~safefilter.barriers.tcbf.calibrate_offset`
        raises it so that a validation set's false-safe rate meets a target
        (a more cautious zero level of the same network).
    attitude_inputs : bool
        The robot's own attitude is an input besides the patch and the command: the command
        encoder sees ``(v / v_scale, ω / omega_scale, roll / attitude_scale, pitch / attitude_scale)``
        and :meth:`TCBF.forward` needs ``attitude`` (roll, pitch) [rad] of the patch's instant
        (in the barrier: measured for ``h_now``, the dynamics model's prediction for ``h_next``).
        False (the paper's input: patch and command only) by default.
    attitude_scale : float
        [rad].
    """

    rows: int = 100
    cols: int = 40
    height_clip: float = 0.5
    unknown_fill: float = 0.0
    v_scale: float = 1.0
    omega_scale: float = 2.0
    conv_channels: tuple[int, ...] = (8, 16, 32, 32)
    conv_kernels: tuple[int, ...] = (2, 3, 3, 3)
    conv_strides: tuple[int, ...] = (2, 2, 2, 2)
    feature_dim: int = 64
    encoder_hidden: tuple[int, ...] = ()
    encoder_dim: int = 32
    head: str = "film"
    head_hidden: tuple[int, ...] = (64,)
    activation: str = "silu"
    conservative_unknown: bool = True
    ground_fill: float = -0.06
    output_offset: float = 0.0
    attitude_inputs: bool = False
    attitude_scale: float = 0.5

    def __post_init__(self) -> None:
        for name in ("conservative_unknown", "attitude_inputs"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"TCBFConfig.{name} must be a bool, got {getattr(self, name)!r}")
        for name in ("conv_channels", "conv_kernels", "conv_strides", "encoder_hidden", "head_hidden"):
            object.__setattr__(self, name, _tuple_of_ints(getattr(self, name), name))
        for name in ("rows", "cols", "feature_dim", "encoder_dim"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value or value < 1:
                raise ConfigError(f"TCBFConfig.{name} must be a positive integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        for name in ("height_clip", "v_scale", "omega_scale", "attitude_scale"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"TCBFConfig.{name} must be a positive finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        fill = self.unknown_fill
        if isinstance(fill, bool) or not isinstance(fill, (int, float)) or not -1.0 <= fill <= 1.0:
            raise ConfigError(f"TCBFConfig.unknown_fill must be a number in [-1, 1], got {fill!r}")
        object.__setattr__(self, "unknown_fill", float(fill))
        g = self.ground_fill
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not abs(g) <= self.height_clip:
            raise ConfigError(
                f"TCBFConfig.ground_fill must be a height [m] within ±height_clip ({self.height_clip}), got {g!r}"
            )
        object.__setattr__(self, "ground_fill", float(g))
        off = self.output_offset
        if isinstance(off, bool) or not isinstance(off, (int, float)) or not math.isfinite(off):
            raise ConfigError(f"TCBFConfig.output_offset must be a finite number, got {off!r}")
        object.__setattr__(self, "output_offset", float(off))
        n = len(self.conv_channels)
        if n == 0 or len(self.conv_kernels) != n or len(self.conv_strides) != n:
            raise ConfigError(
                "TCBFConfig.conv_channels, conv_kernels and conv_strides must be non-empty and of equal length, "
                f"got {self.conv_channels}, {self.conv_kernels}, {self.conv_strides}"
            )
        if min(self.conv_channels) < 1 or min(self.conv_kernels) < 1 or min(self.conv_strides) < 1:
            raise ConfigError("TCBFConfig convolution channels, kernels and strides must be ≥ 1")
        if any(w < 1 for w in self.encoder_hidden + self.head_hidden):
            raise ConfigError("TCBFConfig hidden widths must be ≥ 1")
        if self.head not in HEADS:
            raise ConfigError(f"TCBFConfig.head must be one of {sorted(HEADS)}, got {self.head!r}")
        if self.activation not in ACTIVATIONS:
            raise ConfigError(f"TCBFConfig.activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        h, w = self.conv_output_size()
        if h < 1 or w < 1:
            raise ConfigError(f"TCBFConfig: the convolutions shrink a {self.rows} × {self.cols} patch to nothing")

    def conv_output_size(self) -> tuple[int, int]:
        """Spatial size (rows, cols) after the convolution stack."""
        h, w = self.rows, self.cols
        for k, s in zip(self.conv_kernels, self.conv_strides):
            p = (k - 1) // 2
            h = (h + 2 * p - k) // s + 1
            w = (w + 2 * p - k) // s + 1
        return h, w

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: Any) -> TCBFConfig:
        """Build from :meth:`to_dict` output; unknown keys are a :class:`ConfigError`."""
        if not isinstance(data, dict):
            raise ConfigError(f"a TCBFConfig must be a JSON object, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        extra = sorted(set(data) - known)
        if extra:
            raise ConfigError(f"unknown TCBFConfig fields: {extra}")
        return cls(**data)

    def to_json(self) -> str:
        """Serialize to a JSON string."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> TCBFConfig:
        """Parse :meth:`to_json` output."""
        try:
            data = json.loads(text)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"TCBFConfig JSON does not parse: {exc}") from exc
        return cls.from_dict(data)


def _apply(seq: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``seq(x)`` for a stack of ``Conv2d`` / ``Linear`` / activation modules, each applied as its
    function (the same operations; no module-call overhead, so no module hooks either)."""
    for module in seq:
        if isinstance(module, nn.Conv2d) and module.padding_mode == "zeros":
            x = F.conv2d(x, module.weight, module.bias, module.stride, module.padding, module.dilation, module.groups)
        elif isinstance(module, nn.Linear):
            x = F.linear(x, module.weight, module.bias)
        else:
            x = module.forward(x)
    return x


def _mlp(sizes: list[int], activation: str, *, last_activation: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or last_activation:
            layers.append(ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


class FiLMHead(nn.Module):
    """``h = MLP(act(φ ⊙ a(ψ) + b(ψ)))``: the command scales and shifts each patch feature.

    ``a`` starts near 1 (its bias is initialized to one), so at initialization
    the head sees roughly the unmodulated features.
    """

    def __init__(self, config: TCBFConfig) -> None:
        super().__init__()
        self.film = nn.Linear(config.encoder_dim, 2 * config.feature_dim)
        with torch.no_grad():
            self.film.bias[: config.feature_dim] += 1.0
        self.act = ACTIVATIONS[config.activation]()
        self.mlp = _mlp([config.feature_dim, *config.head_hidden, 1], config.activation, last_activation=False)

    def forward(self, features: torch.Tensor, u_enc: torch.Tensor) -> torch.Tensor:
        scale, shift = F.linear(u_enc, self.film.weight, self.film.bias).chunk(2, dim=-1)
        return _apply(self.mlp, self.act.forward(torch.addcmul(shift, features, scale))).squeeze(-1)


class ConcatHead(nn.Module):
    """``h = MLP(concat(φ, ψ))``."""

    def __init__(self, config: TCBFConfig) -> None:
        super().__init__()
        self.act = ACTIVATIONS[config.activation]()
        self.mlp = _mlp(
            [config.feature_dim + config.encoder_dim, *config.head_hidden, 1], config.activation, last_activation=False
        )

    def forward(self, features: torch.Tensor, u_enc: torch.Tensor) -> torch.Tensor:
        return _apply(self.mlp, torch.cat([self.act.forward(features), u_enc], dim=-1)).squeeze(-1)


HEADS: dict[str, type[nn.Module]] = {"film": FiLMHead, "concat": ConcatHead}
"""Heads by name (the ``head`` field of :class:`TCBFConfig`)."""


class TCBF(nn.Module):
    """Learned traversability barrier ``h(patch, u)`` (h ≥ 0 safe).

    Parameters
    ----------
    config : TCBFConfig, optional
        Architecture; the defaults take a 100 × 40 patch.

    Notes
    -----
    Parameters are float32 after construction; ``model.double()`` gives a
    float64 model (inputs are cast to the parameters' dtype).
    """

    command_scale: torch.Tensor  # buffer registered in __init__

    def __init__(self, config: TCBFConfig | None = None) -> None:
        super().__init__()
        config = TCBFConfig() if config is None else config
        if not isinstance(config, TCBFConfig):
            raise ConfigError(f"config must be a TCBFConfig, got {type(config).__name__}")
        self.config = config
        convs: list[nn.Module] = []
        c_in = 2
        for c_out, k, s in zip(config.conv_channels, config.conv_kernels, config.conv_strides):
            convs += [nn.Conv2d(c_in, c_out, k, stride=s, padding=(k - 1) // 2), ACTIVATIONS[config.activation]()]
            c_in = c_out
        self.cnn = nn.Sequential(*convs)
        oh, ow = config.conv_output_size()
        self.features = nn.Linear(c_in * oh * ow, config.feature_dim)
        n_in = 4 if config.attitude_inputs else 2
        self.encoder = _mlp([n_in, *config.encoder_hidden, config.encoder_dim], config.activation, last_activation=True)
        self.head = HEADS[config.head](config)
        self.register_buffer(
            "command_scale", torch.tensor([config.v_scale, config.omega_scale], dtype=torch.float32), persistent=False
        )

    @property
    def num_parameters(self) -> int:
        """Number of trainable parameters."""
        return sum(p.numel() for p in self.parameters())

    def normalize(self, patch: torch.Tensor) -> torch.Tensor:
        """The 2-channel network input (B, 2, rows, cols): normalized heights and validity mask.

        Parameters
        ----------
        patch : Tensor, shape (B, rows, cols)
            Relative heights [m]; NaN = unknown (±inf is clipped like any
            out-of-range height).
        """
        cfg = self.config
        mask = patch == patch  # False exactly at NaN cells
        # nan_to_num before anything else: NaN never reaches clamp or the
        # convolutions, and the gradient w.r.t. a NaN cell is exactly zero.
        # Filling with unknown_fill · height_clip makes unknown cells come out
        # of the clip-and-scale as unknown_fill.
        known = torch.nan_to_num(patch, nan=cfg.unknown_fill * cfg.height_clip)
        heights = known.clamp(-cfg.height_clip, cfg.height_clip) * (1.0 / cfg.height_clip)
        return torch.stack([heights, mask.to(patch.dtype)], dim=1)

    def encode_command(self, u: torch.Tensor, attitude: torch.Tensor | None = None) -> torch.Tensor:
        """ψ(u) (or ψ(u, attitude) with ``attitude_inputs``), shape (B, encoder_dim)."""
        x = u / self.command_scale.to(u.dtype)
        if self.config.attitude_inputs:
            assert attitude is not None  # forward checks it
            x = torch.cat([x, attitude / self.config.attitude_scale], dim=1)
        return _apply(self.encoder, x)

    def forward(self, patch: torch.Tensor, u: torch.Tensor, attitude: torch.Tensor | None = None) -> torch.Tensor:
        """Barrier value.

        Parameters
        ----------
        patch : Tensor, shape (B, rows, cols)
            Terrain heights relative to the robot [m]; NaN = unknown.
        u : Tensor, shape (B, 2)
            Commands (v [m/s], ω [rad/s]); must be finite.
        attitude : Tensor, shape (B, 2), optional
            (roll, pitch) [rad] of the robot at the patch's instant; required exactly when
            ``config.attitude_inputs`` (ignored otherwise).

        Returns
        -------
        Tensor, shape (B,)
            h (≥ 0 safe), in the parameters' dtype.
        """
        cfg = self.config
        if not isinstance(patch, torch.Tensor) or not isinstance(u, torch.Tensor):
            raise InputError("TCBF.forward expects torch tensors for patch and u")
        if patch.ndim != 3 or patch.shape[1:] != (cfg.rows, cfg.cols):
            raise InputError(f"patch must have shape (B, {cfg.rows}, {cfg.cols}), got {tuple(patch.shape)}")
        if u.ndim != 2 or u.shape[1] != 2 or u.shape[0] != patch.shape[0]:
            raise InputError(f"u must have shape ({patch.shape[0]}, 2) to match the patch batch, got {tuple(u.shape)}")
        dtype = self.features.weight.dtype
        patch = patch.to(dtype)
        u = u.to(dtype)
        if cfg.attitude_inputs:
            if not isinstance(attitude, torch.Tensor) or attitude.shape != u.shape:
                raise InputError(
                    f"this T-CBF takes the robot's attitude: attitude must be a ({u.shape[0]}, 2) tensor of "
                    f"(roll, pitch) [rad], got {getattr(attitude, 'shape', attitude)!r}"
                )
            attitude = attitude.to(dtype)
        else:
            attitude = None
        h = self._h(patch, u, attitude)
        if cfg.conservative_unknown:
            partly_unknown = torch.isnan(patch).flatten(1).any(dim=1)
            if patch.shape[0] == 1:  # one patch (the filter's case): no indexing
                if bool(partly_unknown[0]):
                    h_flat = self._h(torch.nan_to_num(patch, nan=cfg.ground_fill), u, attitude)
                    # the smaller of the two, as torch.minimum, but only its graph is kept: a gradient
                    # then runs back through one network, not two (at an exact tie: through h alone)
                    if bool(h_flat[0] < h[0]):
                        h = h_flat
            elif bool(partly_unknown.any()):
                idx = partly_unknown.nonzero().squeeze(1)
                att = None if attitude is None else attitude[idx]
                h_flat = self._h(torch.nan_to_num(patch[idx], nan=cfg.ground_fill), u[idx], att)
                h = h.index_put((idx,), torch.minimum(h[idx], h_flat))
        if cfg.output_offset:
            h = h - cfg.output_offset
        return h

    def _h(self, patch: torch.Tensor, u: torch.Tensor, attitude: torch.Tensor | None = None) -> torch.Tensor:
        """The network itself: (B, rows, cols) relative heights (NaN allowed), (B, 2) commands → (B,).

        The layers are applied as functions (:func:`_apply`): the same operations as calling the
        modules, without the module-call overhead, which at batch 1 is a sixth of the pass.
        """
        x = _apply(self.cnn, self.normalize(patch))
        features = F.linear(x.flatten(1), self.features.weight, self.features.bias)
        return self.head(features, self.encode_command(u, attitude))
