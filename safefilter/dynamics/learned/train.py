"""Training and scoring the learned forward model on a transition dataset.

:func:`train_learned_dynamics` fits a :class:`~safefilter.dynamics.learned.model.LearnedKinodynamicModel`
to the transitions ``(patch_t, roll, pitch, u_next) → state_next`` of a
:class:`~safefilter.data.dataset.TransitionDataset` (any object with its
arrays); :func:`evaluate_dynamics` scores one against the analytic model.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch

from safefilter.dynamics.kinodynamic import KinodynamicModel
from safefilter.dynamics.learned.model import (
    ForwardDynamicsNet,
    LearnedDynamicsConfig,
    LearnedKinodynamicModel,
    analytic_on_patch,
    dynamics_targets,
)
from safefilter.errors import ConfigError, InputError

__all__ = [
    "DynamicsTrainConfig",
    "DynamicsMetrics",
    "DynamicsTrainResult",
    "train_learned_dynamics",
    "evaluate_dynamics",
]


@dataclass(frozen=True)
class DynamicsTrainConfig:
    """Training of the learned model.

    Attributes
    ----------
    epochs, batch_size : int
    lr, weight_decay : float
    seed : int
    model : LearnedDynamicsConfig
        Architecture (``output_scale`` is replaced by the training targets' standard deviations).
    num_threads : int or None
    """

    epochs: int = 40
    batch_size: int = 128
    lr: float = 2e-3
    weight_decay: float = 1e-5
    seed: int = 0
    model: LearnedDynamicsConfig = field(default_factory=LearnedDynamicsConfig)
    num_threads: int | None = None

    def to_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in asdict(self).items() if k != "model"}
        out["model"] = self.model.to_dict()
        return out


@dataclass(frozen=True)
class DynamicsMetrics:
    """One-step errors on a dataset (RMSE), learned model vs the analytic model on the same patch.

    Attributes
    ----------
    n : int
    position_rmse, roll_rmse, pitch_rmse, yaw_rmse, z_rmse : float
        The learned model [m, rad, rad, rad, m].
    analytic_position_rmse, analytic_roll_rmse, analytic_pitch_rmse, analytic_yaw_rmse, analytic_z_rmse : float
        The analytic :class:`KinodynamicModel` (evaluated on the patch).
    """

    n: int
    position_rmse: float
    roll_rmse: float
    pitch_rmse: float
    yaw_rmse: float
    z_rmse: float
    analytic_position_rmse: float
    analytic_roll_rmse: float
    analytic_pitch_rmse: float
    analytic_yaw_rmse: float
    analytic_z_rmse: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class DynamicsTrainResult:
    model: LearnedKinodynamicModel
    config: DynamicsTrainConfig
    history: list[dict[str, float]]
    metrics: DynamicsMetrics | None
    train_metrics: DynamicsMetrics
    seconds: float


def _tensors(ds: Any, dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
    patch = torch.tensor(np.asarray(ds.patch_t), dtype=dtype)
    rp = torch.tensor(np.asarray(ds.state_t)[:, 3:5], dtype=dtype)
    u = torch.tensor(np.asarray(ds.u_next), dtype=dtype)
    y = torch.tensor(dynamics_targets(ds.state_t, ds.state_next), dtype=dtype)
    return patch, rp, u, y


def _rmse(pred: torch.Tensor, y: torch.Tensor) -> dict[str, float]:
    e = (pred - y).double()
    e[:, 2] = torch.remainder(e[:, 2] + math.pi, 2 * math.pi) - math.pi
    f = lambda v: float(torch.sqrt(torch.mean(v * v))) if v.numel() else math.nan  # noqa: E731
    return {
        "position": float(torch.sqrt(torch.mean(e[:, 0] ** 2 + e[:, 1] ** 2))) if len(e) else math.nan,
        "roll": f(e[:, 3]),
        "pitch": f(e[:, 4]),
        "yaw": f(e[:, 2]),
        "z": f(e[:, 5]),
    }


@torch.no_grad()
def evaluate_dynamics(model: LearnedKinodynamicModel, dataset: Any, *, batch_size: int = 512) -> DynamicsMetrics:
    """One-step RMSE of ``model`` and of the analytic model on ``dataset`` (a TransitionDataset)."""
    patch, rp, u, y = _tensors(dataset, model.dtype)
    preds, bases = [], []
    for i in range(0, len(y), batch_size):
        sl = slice(i, i + batch_size)
        preds.append(model.predict(patch[sl], rp[sl], u[sl]))
        bases.append(
            analytic_on_patch(model.kinematics, patch[sl], rp[sl, 1], u[sl], model.config.dt, model.patch_spec)
        )
    cat = lambda xs: torch.cat(xs) if xs else torch.zeros(0, 6, dtype=model.dtype)  # noqa: E731
    m, a = _rmse(cat(preds), y), _rmse(cat(bases), y)
    return DynamicsMetrics(
        n=len(y),
        position_rmse=m["position"],
        roll_rmse=m["roll"],
        pitch_rmse=m["pitch"],
        yaw_rmse=m["yaw"],
        z_rmse=m["z"],
        analytic_position_rmse=a["position"],
        analytic_roll_rmse=a["roll"],
        analytic_pitch_rmse=a["pitch"],
        analytic_yaw_rmse=a["yaw"],
        analytic_z_rmse=a["z"],
    )


def train_learned_dynamics(
    train_ds: Any, val_ds: Any | None, config: DynamicsTrainConfig | None = None, *, progress: bool = True
) -> DynamicsTrainResult:
    """Train a :class:`LearnedKinodynamicModel` on logged transitions (MSE of the scaled outputs, Adam).

    The command of a transition is ``u_next`` (the one executed from t to t+1) and the
    input patch ``patch_t``; everything random is drawn from ``config.seed`` inside
    :func:`torch.random.fork_rng`.
    """
    from tqdm.auto import tqdm

    config = DynamicsTrainConfig() if config is None else config
    if not isinstance(config, DynamicsTrainConfig):
        raise ConfigError(f"config must be a DynamicsTrainConfig, got {type(config).__name__}")
    if len(train_ds) == 0:
        raise InputError("train_ds is empty")
    spec = config.model.patch_spec()
    if tuple(train_ds.metadata.patch_shape) != spec.shape:
        raise InputError(f"the dataset has patches of {train_ds.metadata.patch_shape}, the model takes {spec.shape}")
    if abs(float(train_ds.metadata.control_dt) - config.model.dt) > 1e-9:
        raise InputError(f"the dataset's control_dt {train_ds.metadata.control_dt} differs from the model's dt")
    threads = torch.get_num_threads()
    if config.num_threads is not None:
        torch.set_num_threads(config.num_threads)
    t0 = time.perf_counter()
    try:
        patch, rp, u, y = _tensors(train_ds, torch.float32)
        kin = KinodynamicModel()
        with torch.no_grad():
            base = torch.cat(
                [
                    analytic_on_patch(
                        kin, patch[i : i + 1024], rp[i : i + 1024, 1], u[i : i + 1024], config.model.dt, spec
                    )
                    for i in range(0, len(y), 1024)
                ]
            )
        resid = (y - base) if config.model.residual else y
        e = resid.clone()
        e[:, 2] = torch.remainder(e[:, 2] + math.pi, 2 * math.pi) - math.pi
        scale = tuple(max(float(v), 1e-4) for v in e.std(dim=0))
        model_cfg = LearnedDynamicsConfig(**{**config.model.to_dict(), "output_scale": scale})
        history: list[dict[str, float]] = []
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            gen = torch.Generator().manual_seed(config.seed)
            net = ForwardDynamicsNet(model_cfg)
            opt = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
            sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.epochs)
            sc = net.output_scale
            n = len(y)
            bar = tqdm(range(config.epochs), desc="train dynamics", unit="epoch", disable=not progress)
            for _ in bar:
                net.train()
                perm = torch.randperm(n, generator=gen)
                total = 0.0
                for i in range(0, n, config.batch_size):
                    idx = perm[i : i + config.batch_size]
                    p, r, c, b, t = patch[idx], rp[idx], u[idx], base[idx], resid[idx]
                    pred = net(p, r, c, b if model_cfg.residual else torch.zeros_like(b))
                    err = (pred - t) / sc
                    err = torch.cat(
                        [
                            err[:, :2],
                            ((torch.remainder(pred[:, 2:3] - t[:, 2:3] + math.pi, 2 * math.pi) - math.pi) / sc[2]),
                            err[:, 3:],
                        ],
                        dim=1,
                    )
                    loss = (err * err).mean()
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    total += float(loss.detach()) * len(idx)
                sched.step()
                history.append({"train_loss": total / n})
                bar.set_postfix(loss=f"{total / n:.4f}")
            bar.close()
        model = LearnedKinodynamicModel(net, kin)
        train_metrics = evaluate_dynamics(model, train_ds)
        metrics = evaluate_dynamics(model, val_ds) if val_ds is not None and len(val_ds) else None
    finally:
        torch.set_num_threads(threads)
    return DynamicsTrainResult(model, config, history, metrics, train_metrics, time.perf_counter() - t0)
