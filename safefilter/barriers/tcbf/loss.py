"""The T-CBF training loss: three hinge terms.

.. math::

    L = c_1 \\,\\mathrm{mean}_{unsafe} \\mathrm{ReLU}(h(o) + ε_1)
      + c_2 \\,\\mathrm{mean}_{safe} \\mathrm{ReLU}(ε_2 − h(o))
      + c_3 \\,\\mathrm{mean}_{safe\\ transitions}
            \\mathrm{ReLU}(ε_3 − (h_{next} − (1 − γ)\\,h_{now}))

Each term is zero exactly when its inequality holds with its margin
(``h ≤ −ε1`` on unsafe samples, ``h ≥ ε2`` on safe samples,
``h_next − (1 − γ) h_now ≥ ε3`` on safe transitions) and grows linearly with
the violation otherwise.

How the CBF term differs from the paper
---------------------------------------
The paper (eq. 5c) writes ``ReLU(ε3 − (h(o_{t+1})·u_e + α(h(o_t))))`` with α
an extended class-K function, i.e. it asks for ``h_{t+1} ≥ −α(h_t)``. Two
things change here:

* **The condition.** ``h_{t+1} ≥ −α(h_t)`` lets a safe state (h_t > 0) be
  followed by an *unsafe* one (h_{t+1} < 0) whenever h_{t+1} ≥ −α(h_t): it does
  not keep {h ≥ 0} forward invariant. The standard discrete-time CBF condition
  ``h_{t+1} − h_t ≥ −γ h_t``, i.e. ``h_{t+1} ≥ (1 − γ) h_t`` with γ ∈ (0, 1],
  does: h_t ≥ 0 implies h_{t+1} ≥ 0, and h may decay toward the boundary at
  most geometrically. This is the same condition the filter enforces
  (DESIGN.md), with α(h) = γ h linear.
* **The command.** ``h(o_{t+1})·u_e`` multiplies a scalar by an encoded
  command; here the command is an *input* of the network
  (``h_next = TCBF(patch_{t+1}, u)``), so ``h_next`` is just a number and the
  product disappears (see :mod:`safefilter.barriers.tcbf.network`).

Mean, not sum
-------------
The paper sums each term over its subset. Here each term is the **mean** over
its subset, so the weights c are independent of the batch size and of the
safe/unsafe mix of a batch (with sums, a batch with more unsafe samples would
weigh the unsafe term more, and changing the batch size would rescale the
learning rate). An empty subset contributes exactly 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from safefilter.errors import ConfigError, InputError

__all__ = ["LossConfig", "LossTerms", "tcbf_loss"]


def _triple(value: Any, name: str) -> tuple[float, float, float]:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be three non-negative numbers, got {value!r}") from exc
    if len(out) != 3 or not all(math.isfinite(v) and v >= 0 for v in out):
        raise ConfigError(f"{name} must be three non-negative finite numbers, got {value!r}")
    return out


def _check_gamma(gamma: Any) -> float:
    try:
        g = float(gamma)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"gamma must be a number in (0, 1], got {gamma!r}") from exc
    if not 0.0 < g <= 1.0:
        raise ConfigError(f"gamma must be in (0, 1], got {gamma!r}")
    return g


@dataclass(frozen=True)
class LossConfig:
    """Weights, margins and decay rate of :func:`tcbf_loss`.

    Attributes
    ----------
    c : (float, float, float)
        Weights of the unsafe, safe and CBF terms (≥ 0).
    eps : (float, float, float)
        Margins ε1, ε2, ε3 (≥ 0) in units of h.
    gamma : float
        Discrete CBF decay rate γ ∈ (0, 1]: the condition is
        ``h_next ≥ (1 − γ) h_now``.
    """

    c: tuple[float, float, float] = (1.0, 1.0, 1.0)
    eps: tuple[float, float, float] = (0.1, 0.1, 0.01)
    gamma: float = 0.1

    def __post_init__(self) -> None:
        object.__setattr__(self, "c", _triple(self.c, "LossConfig.c"))
        object.__setattr__(self, "eps", _triple(self.eps, "LossConfig.eps"))
        object.__setattr__(self, "gamma", _check_gamma(self.gamma))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {"c": list(self.c), "eps": list(self.eps), "gamma": self.gamma}

    @classmethod
    def from_dict(cls, data: Any) -> LossConfig:
        """Inverse of :meth:`to_dict`; unknown keys are a :class:`ConfigError`."""
        if not isinstance(data, dict):
            raise ConfigError(f"a LossConfig must be a JSON object, got {type(data).__name__}")
        extra = sorted(set(data) - {"c", "eps", "gamma"})
        if extra:
            raise ConfigError(f"unknown LossConfig fields: {extra}")
        return cls(**data)


@dataclass(frozen=True)
class LossTerms:
    """The loss and its three weighted terms (0-d tensors; ``total`` is their sum).

    Attributes
    ----------
    total : Tensor
    unsafe : Tensor
        ``c1 · mean ReLU(h_unsafe + ε1)``.
    safe : Tensor
        ``c2 · mean ReLU(ε2 − h_safe)``.
    cbf : Tensor
        ``c3 · mean ReLU(ε3 − (h_next − (1 − γ) h_now))``.
    """

    total: torch.Tensor
    unsafe: torch.Tensor
    safe: torch.Tensor
    cbf: torch.Tensor

    def item(self) -> dict[str, float]:
        """The four values as Python floats."""
        return {k: float(getattr(self, k).detach()) for k in ("total", "unsafe", "safe", "cbf")}


def _vector(x: Any, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{name} must be a torch tensor, got {type(x).__name__}")
    if x.ndim != 1:
        raise InputError(f"{name} must be 1-D (one h per sample), got shape {tuple(x.shape)}")
    return x


def _hinge_mean(x: torch.Tensor) -> torch.Tensor:
    """mean ReLU(x); exactly 0 (keeping the graph and dtype) for an empty x."""
    if x.numel() == 0:
        return x.sum()
    return torch.relu(x).mean()


def tcbf_loss(
    h_unsafe: torch.Tensor,
    h_safe: torch.Tensor,
    h_next: torch.Tensor,
    h_now: torch.Tensor,
    *,
    c: tuple[float, float, float] = LossConfig.c,
    eps: tuple[float, float, float] = LossConfig.eps,
    gamma: float = LossConfig.gamma,
) -> LossTerms:
    """The three-term T-CBF loss (see the module docstring).

    Parameters
    ----------
    h_unsafe : Tensor, shape (n_u,)
        h on samples labelled unsafe.
    h_safe : Tensor, shape (n_s,)
        h on samples labelled safe.
    h_next, h_now : Tensor, shape (n_t,)
        h at t+1 and at t on safe transitions (both ends safe).
    c, eps : (float, float, float)
        Weights and margins (≥ 0).
    gamma : float
        Decay rate γ ∈ (0, 1].

    Returns
    -------
    LossTerms
    """
    c = _triple(c, "c")
    eps = _triple(eps, "eps")
    gamma = _check_gamma(gamma)
    h_unsafe = _vector(h_unsafe, "h_unsafe")
    h_safe = _vector(h_safe, "h_safe")
    h_next = _vector(h_next, "h_next")
    h_now = _vector(h_now, "h_now")
    if h_next.shape != h_now.shape:
        raise InputError(
            f"h_next and h_now must have the same shape, got {tuple(h_next.shape)} and {tuple(h_now.shape)}"
        )
    unsafe = c[0] * _hinge_mean(h_unsafe + eps[0])
    safe = c[1] * _hinge_mean(eps[1] - h_safe)
    cbf = c[2] * _hinge_mean(eps[2] - (h_next - (1.0 - gamma) * h_now))
    return LossTerms(total=unsafe + safe + cbf, unsafe=unsafe, safe=safe, cbf=cbf)
