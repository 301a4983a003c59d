"""Training and evaluating T-CBF on logged transitions.

What the network is trained on (the convention of
:mod:`safefilter.data.dataset`): every sample i gives the pair
``(patch_t, u_t)`` — the patch at instant t and the command in effect at t —
with label ``label_unsafe``, and the pair ``(patch_next, u_next)`` at t+1.

* safe / unsafe terms: ``h = TCBF(patch_t, u_t)`` over the batch, split by
  ``label_unsafe``;
* CBF term, over the batch's *safe transitions* (t and t+1 both safe):
  ``h_now = TCBF(patch_t, u_t)``, ``h_next = TCBF(patch_next, u_next)``.

This is the row the filter builds at time t: ``h_now`` from the current patch
and the last command, ``h_next(u)`` from the patch at the predicted next pose
and the candidate command u. Gradients flow through both h_now and h_next.

Optimizer: Adam (``weight_decay`` is Adam's L2 term). Everything random
(initialization, shuffling, augmentation) is drawn inside
:func:`torch.random.fork_rng` from ``config.seed``, so the caller's global
torch RNG state is unchanged and two runs with the same seed (and thread
count) give the same weights.

Augmentation (``mirror=True``): each sample is reflected left–right with
probability 1/2 — patch columns reversed and ω negated, for both instants of
the sample. The robot and the labels (|roll|, |pitch|, immobilization) are
symmetric under this reflection.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from safefilter.barriers.tcbf.loss import LossConfig, tcbf_loss
from safefilter.barriers.tcbf.network import TCBF, TCBFConfig
from safefilter.data.dataset import TransitionDataset
from safefilter.errors import ConfigError, InputError

__all__ = [
    "SELECTIONS",
    "calibrate_offset",
    "with_offset",
    "TrainConfig",
    "Metrics",
    "EpochRecord",
    "TrainResult",
    "train_tcbf",
    "evaluate_tcbf",
    "roc_auc",
    "command_ranking",
    "state_groups",
]


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of :func:`train_tcbf`.

    Attributes
    ----------
    epochs : int
        Passes over the training set (the paper: 150).
    lr : float
        Adam learning rate.
    batch_size : int
        Samples per step.
    weight_decay : float
        Adam L2 coefficient.
    seed : int
        Seeds initialization, shuffling and augmentation.
    mirror : bool
        Left–right reflection augmentation.
    loss : LossConfig
        c, ε, γ of the loss.
    model : TCBFConfig
        Network architecture.
    device : str
        Torch device for training (the returned model is on the CPU).
    num_threads : int or None
        CPU threads torch uses during training (restored afterwards); None
        leaves torch's setting alone. On a shared machine 1 is often fastest.
    select : str
        Which epoch's weights are returned, a key of :data:`SELECTIONS`:
        ``"last"`` (the last epoch), ``"val_loss"`` (lowest total loss on the
        validation set) or ``"val_score"`` (highest ``accuracy − 2·false-safe
        excess over 5 % + 0.5·CBF condition`` on it) or ``"val_balanced"`` (the same with the
        balanced accuracy, plus 0.5·command ranking). Selecting needs a
        validation set that is *not* the set the model is reported on.
    rank_weight : float
        Weight of the **command-ranking** term (≥ 0; 0 leaves it out): over pairs of samples
        branched from the same state (same ``drive_id`` and ``step``), one safe and one
        unsafe, ``mean ReLU(rank_margin − (h_safe − h_unsafe))``. With it, batches hold whole
        states (all commands branched from one state land in the same batch).
    rank_margin : float
        Margin of the ranking term [h units].
    next_weight : float
        Weight of safe / unsafe hinge terms on the t+1 pair ``(patch_next, u_next)`` with
        ``next_unsafe`` (the pair the filter evaluates as ``h_next``; ≥ 0, 0 leaves them out).
    repeat : dict of str to int
        Oversampling by difficulty: each training sample of a difficulty named here appears that
        many times per epoch (whole branched states together; ≥ 1; not named: once). Nothing is
        copied; the epoch's order runs over the repeated indices. Empty (default): every sample
        once, the same order as without the option.
    """

    epochs: int = 150
    lr: float = 1e-3
    batch_size: int = 64
    weight_decay: float = 1e-5
    seed: int = 0
    mirror: bool = True
    loss: LossConfig = field(default_factory=LossConfig)
    model: TCBFConfig = field(default_factory=TCBFConfig)
    device: str = "cpu"
    num_threads: int | None = None
    select: str = "last"
    rank_weight: float = 0.0
    rank_margin: float = 0.1
    next_weight: float = 0.0
    repeat: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.repeat, dict) or not all(
            isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) and v >= 1
            for k, v in self.repeat.items()
        ):
            raise ConfigError(f"TrainConfig.repeat must map difficulty names to integers ≥ 1, got {self.repeat!r}")
        if self.select not in SELECTIONS:
            raise ConfigError(f"TrainConfig.select must be one of {sorted(SELECTIONS)}, got {self.select!r}")
        for name in ("epochs", "batch_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"TrainConfig.{name} must be a positive integer, got {v!r}")
        if self.num_threads is not None and (
            isinstance(self.num_threads, bool) or not isinstance(self.num_threads, int) or self.num_threads < 1
        ):
            raise ConfigError(f"TrainConfig.num_threads must be None or a positive integer, got {self.num_threads!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ConfigError(f"TrainConfig.seed must be an integer, got {self.seed!r}")
        if not (isinstance(self.lr, (int, float)) and math.isfinite(self.lr) and self.lr > 0):
            raise ConfigError(f"TrainConfig.lr must be a positive number, got {self.lr!r}")
        if not (
            isinstance(self.weight_decay, (int, float)) and math.isfinite(self.weight_decay) and self.weight_decay >= 0
        ):
            raise ConfigError(f"TrainConfig.weight_decay must be ≥ 0, got {self.weight_decay!r}")
        for name in ("rank_weight", "rank_margin", "next_weight"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"TrainConfig.{name} must be a number ≥ 0, got {v!r}")
        if not isinstance(self.loss, LossConfig):
            raise ConfigError("TrainConfig.loss must be a LossConfig")
        if not isinstance(self.model, TCBFConfig):
            raise ConfigError("TrainConfig.model must be a TCBFConfig")
        try:
            torch.device(self.device)
        except (RuntimeError, TypeError) as exc:
            raise ConfigError(f"TrainConfig.device {self.device!r} is not a torch device: {exc}") from exc

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        out = {k: v for k, v in asdict(self).items() if k not in ("loss", "model")}
        out["loss"] = self.loss.to_dict()
        out["model"] = self.model.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict`."""
        if not isinstance(data, dict):
            raise ConfigError("a TrainConfig must be a JSON object")
        data = dict(data)
        if "loss" in data:
            data["loss"] = LossConfig.from_dict(data["loss"])
        if "model" in data:
            data["model"] = TCBFConfig.from_dict(data["model"])
        try:
            return cls(**data)
        except TypeError as exc:
            raise ConfigError(f"invalid TrainConfig fields: {exc}") from exc


def _select_last(val_terms: dict[str, float] | None, val_metrics: Metrics | None) -> float:
    return 0.0


def _select_val_loss(val_terms: dict[str, float] | None, val_metrics: Metrics | None) -> float:
    return -val_terms["total"] if val_terms is not None else -math.inf


def _select_val_score(val_terms: dict[str, float] | None, val_metrics: Metrics | None) -> float:
    if val_metrics is None:
        return -math.inf
    m = val_metrics
    cbf = 0.0 if math.isnan(m.cbf_satisfied) else m.cbf_satisfied
    return m.accuracy - 2.0 * max(0.0, m.false_safe_rate - 0.05) + 0.5 * cbf


def _select_val_balanced(val_terms: dict[str, float] | None, val_metrics: Metrics | None) -> float:
    if val_metrics is None:
        return -math.inf
    m = val_metrics

    def z(v: float) -> float:
        return 0.0 if math.isnan(v) else v

    return (
        z(m.balanced_accuracy)
        - 2.0 * max(0.0, z(m.false_safe_rate) - 0.05)
        + 0.5 * z(m.cbf_satisfied)
        + 0.5 * z(m.command_ranking)
    )


SELECTIONS: dict[str, Callable[[dict[str, float] | None, Metrics | None], float]] = {
    "last": _select_last,
    "val_loss": _select_val_loss,
    "val_score": _select_val_score,
    "val_balanced": _select_val_balanced,
}
"""Epoch selection rules by name (``TrainConfig.select``): a score per epoch, higher is better.
``"last"`` scores every epoch alike and the last one wins the tie."""


def _fraction(num: int, den: int) -> float:
    return num / den if den else math.nan


@dataclass(frozen=True)
class Metrics:
    """Classification and CBF-condition scores of a model on a dataset.

    A sample is *predicted safe* when ``h(patch_t, u_t) ≥ 0``. Fractions over an
    empty subset are NaN (``None`` in :meth:`to_dict`).

    Attributes
    ----------
    n, n_safe, n_unsafe : int
        Samples; labelled safe / unsafe at t.
    accuracy : float
        Fraction of samples classified correctly.
    accuracy_safe, accuracy_unsafe : float
        Fraction of safe samples predicted safe; of unsafe samples predicted unsafe.
    false_safe_rate : float
        Fraction of unsafe samples predicted safe (``1 − accuracy_unsafe``),
        the number that matters most.
    n_safe_transitions : int
        Samples with t and t+1 both safe.
    cbf_satisfied : float
        Fraction of those with ``h_next ≥ (1 − γ) h_now``.
    gamma : float
        The γ used for ``cbf_satisfied``.
    balanced_accuracy : float
        Mean of ``accuracy_safe`` and ``accuracy_unsafe``.
    roc_auc : float
        Chance that a safe sample gets a higher h than an unsafe one (ties count half),
        over all samples: how well h separates the classes whatever the zero level.
    n_rank_pairs, command_ranking : int, float
        Pairs (safe, unsafe) of samples branched from the same state (same ``drive_id`` and
        ``step``: the same patch, another command), and the fraction of them where the safe
        command gets the higher h (ties count half).
    n_rank_states : int
        States with at least one such pair.
    """

    n: int
    n_safe: int
    n_unsafe: int
    accuracy: float
    accuracy_safe: float
    accuracy_unsafe: float
    false_safe_rate: float
    n_safe_transitions: int
    cbf_satisfied: float
    gamma: float
    balanced_accuracy: float = math.nan
    roc_auc: float = math.nan
    n_rank_pairs: int = 0
    command_ranking: float = math.nan
    n_rank_states: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN → None)."""
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Metrics:
        """Inverse of :meth:`to_dict`."""
        values: dict[str, Any] = {k: (math.nan if v is None else v) for k, v in data.items()}
        return cls(**values)


@dataclass(frozen=True)
class EpochRecord:
    """One epoch of training.

    Attributes
    ----------
    epoch : int
        1-based.
    train : dict
        Mean loss terms over the epoch's batches (``total``, ``unsafe``, ``safe``, ``cbf``).
    val : dict or None
        Loss terms on the whole validation set (no augmentation).
    val_metrics : Metrics or None
    seconds : float
        Wall time of the epoch [s].
    """

    epoch: int
    train: dict[str, float]
    val: dict[str, float] | None
    val_metrics: Metrics | None
    seconds: float


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train_tcbf` returns.

    Attributes
    ----------
    model : TCBF
        The trained network (the epoch ``config.select`` chose), on the CPU,
        in eval mode.
    config : TrainConfig
    history : list of EpochRecord
    metrics : Metrics or None
        On the validation set (None without one).
    train_metrics : Metrics
        On the training set.
    """

    model: TCBF
    config: TrainConfig
    history: list[EpochRecord]
    metrics: Metrics | None
    train_metrics: Metrics
    best_epoch: int = 0
    """The 1-based epoch whose weights :attr:`model` holds."""


@dataclass(frozen=True)
class _Tensors:
    patch_t: torch.Tensor
    u_t: torch.Tensor
    patch_next: torch.Tensor
    u_next: torch.Tensor
    unsafe: torch.Tensor
    pair: torch.Tensor
    next_unsafe: torch.Tensor
    group: torch.Tensor
    att_t: torch.Tensor
    att_next: torch.Tensor

    @classmethod
    def of(cls, ds: TransitionDataset, device: torch.device, dtype: torch.dtype) -> _Tensors:
        def t(a: np.ndarray, dt: torch.dtype | None = dtype) -> torch.Tensor:
            # the dataset's own (read-only) memory where dtype and device allow: training never writes to
            # these tensors, and a copy of the patches would double the largest allocation of a run
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
                return torch.as_tensor(np.asarray(a), dtype=dt, device=device)

        return cls(
            patch_t=t(ds.patch_t),
            u_t=t(ds.u_t),
            patch_next=t(ds.patch_next),
            u_next=t(ds.u_next),
            unsafe=t(ds.label_unsafe, torch.bool),
            pair=t(ds.safe_transition, torch.bool),
            next_unsafe=t(ds.next_unsafe, torch.bool),
            group=t(state_groups(ds), torch.long),
            att_t=t(np.asarray(ds.state_t)[:, 3:5]),
            att_next=t(np.asarray(ds.state_next)[:, 3:5]),
        )


def state_groups(ds: TransitionDataset) -> np.ndarray:
    """Group id per sample: equal exactly for samples of the same drive and instant (the same branched state)."""
    keys = np.stack([np.asarray(ds.drive_id, dtype=np.int64), np.asarray(ds.step, dtype=np.int64)], axis=1)
    if keys.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    return inverse.reshape(-1).astype(np.int64)


def _rank_hinge(h: torch.Tensor, group: torch.Tensor, unsafe: torch.Tensor, margin: float) -> torch.Tensor:
    """mean ReLU(margin − (h_safe − h_unsafe)) over (safe, unsafe) pairs of one group; exactly 0 without pairs."""
    pairs = (group[:, None] == group[None, :]) & ~unsafe[:, None] & unsafe[None, :]
    if not bool(pairs.any()):
        return h.sum() * 0.0
    diff = h[:, None] - h[None, :]
    return torch.relu(margin - diff[pairs]).mean()


def _check_dataset(ds: Any, model_config: TCBFConfig, what: str) -> None:
    if not isinstance(ds, TransitionDataset):
        raise InputError(f"{what} must be a TransitionDataset, got {type(ds).__name__}")
    shape = (model_config.rows, model_config.cols)
    if ds.metadata.patch_shape != shape:
        raise InputError(f"{what} has patches of {ds.metadata.patch_shape}, the model takes {shape}")


def _batch_loss(
    model: TCBF, data: _Tensors, idx: torch.Tensor, config: TrainConfig, flip: torch.Tensor | None
) -> tuple[torch.Tensor, dict[str, float]]:
    """The batch's total loss and its terms (the three T-CBF terms, then ranking and t+1 terms if weighted)."""
    loss = config.loss
    p_t, u_t = data.patch_t[idx], data.u_t[idx]
    pair = data.pair[idx]
    # the t+1 pairs: every sample's with the t+1 terms, else only the safe transitions'
    nxt = torch.ones_like(pair) if config.next_weight > 0 else pair
    p_n, u_n = data.patch_next[idx][nxt], data.u_next[idx][nxt]
    a_t, a_n = data.att_t[idx], data.att_next[idx][nxt]
    if flip is not None:
        # a left-right reflection negates ω and roll (the second entry of each)
        sign = torch.tensor([1.0, -1.0], dtype=u_t.dtype, device=u_t.device)
        roll_sign = torch.tensor([-1.0, 1.0], dtype=u_t.dtype, device=u_t.device)
        p_t = torch.where(flip[:, None, None], p_t.flip(-1), p_t)
        u_t = torch.where(flip[:, None], u_t * sign, u_t)
        a_t = torch.where(flip[:, None], a_t * roll_sign, a_t)
        f_n = flip[nxt]
        p_n = torch.where(f_n[:, None, None], p_n.flip(-1), p_n)
        u_n = torch.where(f_n[:, None], u_n * sign, u_n)
        a_n = torch.where(f_n[:, None], a_n * roll_sign, a_n)
    h = model(torch.cat([p_t, p_n]), torch.cat([u_t, u_n]), torch.cat([a_t, a_n]))
    b = len(idx)
    h_t, h_n_all = h[:b], h[b:]
    h_next = h_n_all[pair[nxt]]
    unsafe = data.unsafe[idx]
    terms = tcbf_loss(h_t[unsafe], h_t[~unsafe], h_next, h_t[pair], c=loss.c, eps=loss.eps, gamma=loss.gamma)
    total = terms.total
    parts = terms.item()
    if config.rank_weight > 0:
        rank = config.rank_weight * _rank_hinge(h_t, data.group[idx], unsafe, config.rank_margin)
        total = total + rank
        parts["rank"] = float(rank.detach())
    if config.next_weight > 0:
        n_unsafe = data.next_unsafe[idx]
        nterm = config.next_weight * (
            loss.c[0] * _hinge(h_n_all[n_unsafe] + loss.eps[0]) + loss.c[1] * _hinge(loss.eps[1] - h_n_all[~n_unsafe])
        )
        total = total + nterm
        parts["next"] = float(nterm.detach())
    parts["total"] = float(total.detach())
    return total, parts


def _hinge(x: torch.Tensor) -> torch.Tensor:
    return torch.relu(x).mean() if x.numel() else x.sum()


def repeated_samples(
    ds: TransitionDataset, group: torch.Tensor, repeat: dict[str, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """The epoch's sample indices (N',) and their group ids (N',) with ``repeat`` (TrainConfig):
    the k-th copy of a state is a group of its own (ids offset by k · groups). Without repeats:
    ``arange(n)`` and ``group`` itself."""
    n = len(ds)
    if not repeat:
        return torch.arange(n), group
    names = ds.metadata.difficulty_names
    unknown = sorted(set(repeat) - set(names))
    if unknown:
        raise ConfigError(
            f"TrainConfig.repeat names difficulties the data does not have: {unknown} (it has {list(names)})"
        )
    per_code = np.ones(len(names), dtype=np.int64)
    for name, k in repeat.items():
        per_code[names.index(name)] = k
    times = per_code[np.asarray(ds.difficulty, dtype=np.int64)]
    n_groups = int(group.max()) + 1 if n else 0
    index, groups = [], []
    for k in range(int(times.max()) if n else 0):
        sel = np.flatnonzero(times > k)
        index.append(sel)
        groups.append(group.numpy()[sel] + k * n_groups)
    if not index:
        return torch.arange(0), group[:0]
    return torch.from_numpy(np.concatenate(index)), torch.from_numpy(np.concatenate(groups))


def _order(n: int, group: torch.Tensor, by_group: bool, gen: torch.Generator) -> torch.Tensor:
    """An epoch's sample order: a permutation, or whole groups in a random order (for the ranking term)."""
    perm = torch.randperm(n, generator=gen)
    if not by_group or n == 0:
        return perm
    g = group.cpu()
    rank = torch.randperm(int(g.max()) + 1, generator=gen)
    # groups in random order, samples shuffled inside each (the permutation breaks ties)
    key = rank[g[perm]].double() * n + torch.arange(n, dtype=torch.float64)
    return perm[torch.argsort(key)]


@torch.no_grad()
def _predict(model: TCBF, data: _Tensors, batch_size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """h(patch_t, u_t) for every sample and h(patch_next, u_next) for the safe transitions."""
    n = data.u_t.shape[0]
    h_t = [
        model(data.patch_t[i : i + batch_size], data.u_t[i : i + batch_size], data.att_t[i : i + batch_size])
        for i in range(0, n, batch_size)
    ]
    pair_idx = torch.nonzero(data.pair).flatten()
    h_n = []
    for i in range(0, len(pair_idx), batch_size):
        j = pair_idx[i : i + batch_size]
        h_n.append(model(data.patch_next[j], data.u_next[j], data.att_next[j]))
    dtype = model.features.weight.dtype
    cat = lambda xs: torch.cat(xs) if xs else torch.zeros(0, dtype=dtype, device=data.u_t.device)  # noqa: E731
    return cat(h_t), cat(h_n)


def _metrics(h_t: torch.Tensor, h_next: torch.Tensor, data: _Tensors, gamma: float) -> Metrics:
    unsafe = data.unsafe
    pred_safe = h_t >= 0
    n = int(unsafe.numel())
    n_unsafe = int(unsafe.sum())
    n_safe = n - n_unsafe
    correct_safe = int((pred_safe & ~unsafe).sum())
    correct_unsafe = int((~pred_safe & unsafe).sum())
    h_now = h_t[data.pair]
    n_tr = int(h_now.numel())
    ok = int((h_next >= (1.0 - gamma) * h_now).sum())
    h_np = h_t.detach().cpu().double().numpy()
    unsafe_np = unsafe.cpu().numpy()
    n_pairs, n_states, ranking = command_ranking(h_np, data.group.cpu().numpy(), unsafe_np)
    acc_s, acc_u = _fraction(correct_safe, n_safe), _fraction(correct_unsafe, n_unsafe)
    return Metrics(
        n=n,
        n_safe=n_safe,
        n_unsafe=n_unsafe,
        accuracy=_fraction(correct_safe + correct_unsafe, n),
        accuracy_safe=_fraction(correct_safe, n_safe),
        accuracy_unsafe=_fraction(correct_unsafe, n_unsafe),
        false_safe_rate=_fraction(n_unsafe - correct_unsafe, n_unsafe),
        n_safe_transitions=n_tr,
        cbf_satisfied=_fraction(ok, n_tr),
        gamma=float(gamma),
        balanced_accuracy=0.5 * (acc_s + acc_u),
        roc_auc=roc_auc(h_np, unsafe_np),
        n_rank_pairs=n_pairs,
        command_ranking=ranking,
        n_rank_states=n_states,
    )


def roc_auc(h: np.ndarray, unsafe: np.ndarray) -> float:
    """P(h_safe > h_unsafe) over all (safe, unsafe) pairs, ties counted half (NaN without both classes)."""
    from scipy.stats import rankdata

    h = np.asarray(h, dtype=np.float64)
    unsafe = np.asarray(unsafe, dtype=bool)
    n_u = int(unsafe.sum())
    n_s = unsafe.size - n_u
    if n_u == 0 or n_s == 0:
        return math.nan
    ranks = rankdata(h)
    return float((ranks[~unsafe].sum() - n_s * (n_s + 1) / 2.0) / (n_s * n_u))


def command_ranking(h: np.ndarray, group: np.ndarray, unsafe: np.ndarray) -> tuple[int, int, float]:
    """(pairs, states, fraction): over (safe, unsafe) pairs of the same group, how often the safe one has the higher h.

    Ties count half; the fraction is NaN without pairs.
    """
    h = np.asarray(h, dtype=np.float64)
    group = np.asarray(group)
    unsafe = np.asarray(unsafe, dtype=bool)
    if h.size == 0:
        return 0, 0, math.nan
    order = np.argsort(group, kind="stable")
    g, hh, uu = group[order], h[order], unsafe[order]
    starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
    ends = np.r_[starts[1:], g.size]
    pairs = states = 0
    wins = 0.0
    for a, b in zip(starts, ends):
        if b - a < 2:
            continue
        u = uu[a:b]
        if u.all() or not u.any():
            continue
        hs, hu = hh[a:b][~u], hh[a:b][u]
        diff = hs[:, None] - hu[None, :]
        wins += float((diff > 0).sum()) + 0.5 * float((diff == 0).sum())
        pairs += diff.size
        states += 1
    return pairs, states, (wins / pairs if pairs else math.nan)


def evaluate_tcbf(
    model: TCBF, dataset: TransitionDataset, *, gamma: float = LossConfig.gamma, batch_size: int = 256
) -> Metrics:
    """Score a model on a dataset (no augmentation, no gradients).

    Parameters
    ----------
    model : TCBF
    dataset : TransitionDataset
    gamma : float
        γ of the CBF condition ``h_next ≥ (1 − γ) h_now``.
    batch_size : int
        Evaluation batch size (memory only; results do not depend on it).

    Returns
    -------
    Metrics
    """
    if not isinstance(model, TCBF):
        raise InputError(f"model must be a TCBF, got {type(model).__name__}")
    _check_dataset(dataset, model.config, "dataset")
    gamma = LossConfig(gamma=gamma).gamma
    data, h_t, h_n = _predict_dataset(model, dataset, batch_size)
    return _metrics(h_t, h_n, data, gamma)


def _predict_dataset(model: TCBF, dataset: TransitionDataset, batch_size: int):
    """``(tensors, h_t, h_next)`` of a dataset in eval mode (the model's mode is restored)."""
    param = model.features.weight
    data = _Tensors.of(dataset, param.device, param.dtype)
    was_training = model.training
    model.eval()
    try:
        h_t, h_n = _predict(model, data, batch_size)
    finally:
        model.train(was_training)
    return data, h_t, h_n


def calibrate_offset(
    model: TCBF, dataset: TransitionDataset, *, max_false_safe: float = 0.05, batch_size: int = 256
) -> float:
    """The smallest extra output offset [h units] that brings ``dataset``'s false-safe rate to ``max_false_safe``.

    A sample is predicted safe when ``h ≥ 0``; with ``h' = h − δ`` at most
    ``⌊max_false_safe · n_unsafe⌋`` unsafe samples keep ``h' ≥ 0``. Only ever
    more cautious: δ ≥ 0 (0 when the rate is already met). Calibrate on a set
    the model is not reported on (the trainer's selection testbeds), then
    apply it with :func:`with_offset`.

    Parameters
    ----------
    model : TCBF
    dataset : TransitionDataset
        Must contain unsafe samples.
    max_false_safe : float
        Target rate in [0, 1).

    Returns
    -------
    float
        δ to add to the model's ``output_offset``.
    """
    if not isinstance(model, TCBF):
        raise InputError(f"model must be a TCBF, got {type(model).__name__}")
    _check_dataset(dataset, model.config, "dataset")
    if not (isinstance(max_false_safe, (int, float)) and 0.0 <= max_false_safe < 1.0):
        raise ConfigError(f"max_false_safe must be in [0, 1), got {max_false_safe!r}")
    if not bool(np.asarray(dataset.label_unsafe).any()):
        raise InputError("calibrate_offset needs unsafe samples in the dataset")
    data, h_t, _ = _predict_dataset(model, dataset, batch_size)
    h_unsafe = np.sort(h_t[data.unsafe].cpu().numpy())[::-1]  # descending, in the model's dtype
    allowed = int(math.floor(max_false_safe * len(h_unsafe) + 1e-9))
    if allowed >= len(h_unsafe):
        return 0.0
    # every unsafe h above the (allowed+1)-th largest may stay safe; that one must drop below 0
    top = h_unsafe[allowed]
    delta = float(np.nextafter(top, np.array(np.inf, dtype=top.dtype)))
    return max(0.0, delta)


def with_offset(model: TCBF, delta: float) -> TCBF:
    """A copy of ``model`` with ``delta`` added to its ``output_offset`` (same weights, eval mode)."""
    if not isinstance(model, TCBF):
        raise InputError(f"model must be a TCBF, got {type(model).__name__}")
    if not (isinstance(delta, (int, float)) and math.isfinite(delta)):
        raise ConfigError(f"delta must be a finite number, got {delta!r}")
    from safefilter.barriers.tcbf.ensemble import TCBFEnsemble

    if isinstance(model, TCBFEnsemble):
        return model.with_offset(float(delta))
    from dataclasses import replace

    out = TCBF(replace(model.config, output_offset=model.config.output_offset + float(delta)))
    out.load_state_dict(model.state_dict())
    return out.to(model.features.weight.dtype).eval()


def _val_loss(model: TCBF, data: _Tensors, h_t: torch.Tensor, h_n: torch.Tensor, loss: LossConfig) -> dict[str, float]:
    terms = tcbf_loss(
        h_t[data.unsafe], h_t[~data.unsafe], h_n, h_t[data.pair], c=loss.c, eps=loss.eps, gamma=loss.gamma
    )
    return terms.item()


def train_tcbf(
    train_ds: TransitionDataset,
    val_ds: TransitionDataset | None,
    config: TrainConfig | None = None,
    *,
    progress: bool = True,
) -> TrainResult:
    """Train a T-CBF network with Adam on the three-term loss.

    Parameters
    ----------
    train_ds : TransitionDataset
        Training samples (balance them first; see :func:`safefilter.data.balance`).
    val_ds : TransitionDataset or None
        Held-out samples (by testbed), scored every epoch.
    config : TrainConfig, optional
    progress : bool
        Show a tqdm progress bar over the epochs.

    Returns
    -------
    TrainResult
    """
    config = TrainConfig() if config is None else config
    if not isinstance(config, TrainConfig):
        raise ConfigError(f"config must be a TrainConfig, got {type(config).__name__}")
    _check_dataset(train_ds, config.model, "train_ds")
    if len(train_ds) == 0:
        raise InputError("train_ds is empty")
    if val_ds is not None:
        _check_dataset(val_ds, config.model, "val_ds")
    if config.select != "last" and (val_ds is None or len(val_ds) == 0):
        raise ConfigError(f"TrainConfig.select={config.select!r} needs a non-empty validation set")
    threads = torch.get_num_threads()
    if config.num_threads is not None:
        torch.set_num_threads(config.num_threads)
    try:
        return _train(train_ds, val_ds, config, progress)
    finally:
        torch.set_num_threads(threads)


def _train(
    train_ds: TransitionDataset, val_ds: TransitionDataset | None, config: TrainConfig, progress: bool
) -> TrainResult:
    device = torch.device(config.device)
    loss_cfg = config.loss
    history: list[EpochRecord] = []

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = TCBF(config.model).to(device)
        gen = torch.Generator(device="cpu").manual_seed(config.seed)
        dtype = model.features.weight.dtype
        train = _Tensors.of(train_ds, device, dtype)
        val = _Tensors.of(val_ds, device, dtype) if val_ds is not None and len(val_ds) else None
        opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        best_score, best_epoch, best_state = -math.inf, 0, None
        index, group = repeated_samples(train_ds, train.group.cpu(), config.repeat)
        index = index.to(device)
        n = len(index)
        bar = tqdm(range(1, config.epochs + 1), desc="train T-CBF", unit="epoch", disable=not progress)
        for epoch in bar:
            t0 = time.perf_counter()
            model.train()
            perm = _order(n, group, config.rank_weight > 0, gen).to(device)
            if config.rank_weight > 0:
                group_flip = torch.rand(int(group.max()) + 1, generator=gen) < 0.5
            sums: dict[str, float] = {}
            for start in range(0, n, config.batch_size):
                pos = perm[start : start + config.batch_size]
                idx = index[pos]
                flip = None
                if config.mirror and config.rank_weight > 0:  # a whole state is mirrored or not: pairs stay pairs
                    flip = group_flip[group[pos.cpu()]].to(device)
                elif config.mirror:
                    flip = (torch.rand(len(idx), generator=gen) < 0.5).to(device)
                total, parts = _batch_loss(model, train, idx, config, flip)
                opt.zero_grad(set_to_none=True)
                total.backward()
                opt.step()
                for k, v in parts.items():
                    sums[k] = sums.get(k, 0.0) + v * len(idx)
            train_terms = {k: v / n for k, v in sums.items()}
            val_terms = val_metrics = None
            if val is not None:
                model.eval()
                h_t, h_n = _predict(model, val, 256)
                val_terms = _val_loss(model, val, h_t, h_n, loss_cfg)
                val_metrics = _metrics(h_t, h_n, val, loss_cfg.gamma)
            history.append(EpochRecord(epoch, train_terms, val_terms, val_metrics, time.perf_counter() - t0))
            score = SELECTIONS[config.select](val_terms, val_metrics)
            if score >= best_score:
                best_score, best_epoch = score, epoch
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            postfix = {"loss": f"{train_terms['total']:.4f}"}
            if val_metrics is not None:
                postfix["val_acc"] = f"{val_metrics.accuracy:.3f}"
                postfix["val_false_safe"] = f"{val_metrics.false_safe_rate:.3f}"
                if val_metrics.n_rank_pairs:
                    postfix["val_rank"] = f"{val_metrics.command_ranking:.3f}"
            bar.set_postfix(postfix)
        bar.close()
        # set at the first epoch unless every epoch scored NaN (a diverged val_loss)
        if best_state is None:
            raise InputError(
                f"no epoch had a finite selection score ({config.select!r}): training diverged; "
                "lower the learning rate or check the data"
            )
        model.load_state_dict(best_state)

    model = model.cpu().eval()
    train_metrics = evaluate_tcbf(model, train_ds, gamma=loss_cfg.gamma)
    metrics = evaluate_tcbf(model, val_ds, gamma=loss_cfg.gamma) if val_ds is not None else None
    return TrainResult(
        model=model, config=config, history=history, metrics=metrics, train_metrics=train_metrics, best_epoch=best_epoch
    )
