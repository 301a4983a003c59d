"""The three-term T-CBF loss: exact values, margins, empty subsets, validation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from safefilter.barriers.tcbf.loss import LossConfig, LossTerms, tcbf_loss
from safefilter.errors import ConfigError, InputError

T = lambda *v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
EMPTY = torch.zeros(0, dtype=torch.float64)
KW = dict(c=(1.0, 1.0, 1.0), eps=(0.1, 0.2, 0.05), gamma=0.25)


def _only(term: str, **parts) -> LossTerms:
    args = {"h_unsafe": EMPTY, "h_safe": EMPTY, "h_next": EMPTY, "h_now": EMPTY, **parts}
    return tcbf_loss(**args, **KW)


def test_unsafe_term_zero_exactly_when_h_below_minus_eps1():
    # h ≤ −ε1 = −0.1 satisfies the inequality with margin (including the boundary)
    assert _only("unsafe", h_unsafe=T(-0.1, -0.5, -3.0)).unsafe.item() == 0.0
    # h = −0.05 violates the margin by 0.05; h = 0.3 by 0.4; mean over the 3 samples
    out = _only("unsafe", h_unsafe=T(-0.05, 0.3, -1.0)).unsafe.item()
    assert out == pytest.approx((0.05 + 0.4 + 0.0) / 3, abs=1e-15)


def test_safe_term_zero_exactly_when_h_above_eps2():
    assert _only("safe", h_safe=T(0.2, 0.7, 5.0)).safe.item() == 0.0
    out = _only("safe", h_safe=T(0.15, -0.3)).safe.item()
    assert out == pytest.approx((0.05 + 0.5) / 2, abs=1e-15)


def test_cbf_term_zero_exactly_when_discrete_condition_holds_with_margin():
    gamma, eps3 = KW["gamma"], KW["eps"][2]
    h_now = T(1.0, 0.4, -0.2)
    # exactly on the margin: h_next = (1 − γ) h_now + ε3
    h_next = (1 - gamma) * h_now + eps3
    assert _only("cbf", h_next=h_next, h_now=h_now).cbf.item() == pytest.approx(0.0, abs=1e-15)
    assert _only("cbf", h_next=h_next + 0.3, h_now=h_now).cbf.item() == 0.0
    # below the margin by 0.02, 0.1 and 0 → mean 0.04
    out = _only("cbf", h_next=h_next - T(0.02, 0.1, -0.01), h_now=h_now).cbf.item()
    assert out == pytest.approx((0.02 + 0.1 + 0.0) / 3, abs=1e-12)
    # h_next ≥ (1 − γ) h_now but without the ε3 margin is still penalized
    assert _only("cbf", h_next=T(0.75), h_now=T(1.0)).cbf.item() == pytest.approx(eps3, abs=1e-15)


def test_total_is_weighted_sum_and_weights_scale_terms():
    h_u, h_s, h_n, h_0 = T(0.0), T(0.0), T(0.0), T(1.0)
    terms = tcbf_loss(h_u, h_s, h_n, h_0, c=(2.0, 3.0, 5.0), eps=(0.1, 0.2, 0.05), gamma=0.25)
    assert terms.unsafe.item() == pytest.approx(2.0 * 0.1)
    assert terms.safe.item() == pytest.approx(3.0 * 0.2)
    assert terms.cbf.item() == pytest.approx(5.0 * (0.05 + 0.75))
    assert terms.total.item() == pytest.approx(terms.unsafe.item() + terms.safe.item() + terms.cbf.item())
    assert set(terms.item()) == {"total", "unsafe", "safe", "cbf"}


def test_mean_not_sum_duplicating_samples_leaves_loss_unchanged():
    h_u, h_s = T(0.3, -0.05), T(0.0, 0.5, -1.0)
    one = tcbf_loss(h_u, h_s, EMPTY, EMPTY, **KW).total.item()
    two = tcbf_loss(h_u.repeat(2), h_s.repeat(3), EMPTY, EMPTY, **KW).total.item()
    assert two == pytest.approx(one, abs=1e-15)


def test_empty_subsets_give_zero_terms_with_a_graph():
    h = torch.tensor([0.0], dtype=torch.float64, requires_grad=True)
    terms = tcbf_loss(h[:0], h, h[:0], h[:0], **KW)
    assert terms.unsafe.item() == 0.0 and terms.cbf.item() == 0.0
    terms.total.backward()
    assert h.grad is not None and h.grad.item() == pytest.approx(-1.0)  # d/dh ReLU(ε2 − h) = −1


def test_gradients_are_c_over_n_on_violated_samples_only():
    h_u = torch.tensor([0.5, -1.0], dtype=torch.float64, requires_grad=True)
    tcbf_loss(h_u, EMPTY, EMPTY, EMPTY, c=(4.0, 1.0, 1.0), eps=(0.1, 0.1, 0.1), gamma=0.5).total.backward()
    assert h_u.grad.tolist() == [2.0, 0.0]
    h_now = torch.tensor([1.0], dtype=torch.float64, requires_grad=True)
    h_next = torch.tensor([0.0], dtype=torch.float64, requires_grad=True)
    tcbf_loss(EMPTY, EMPTY, h_next, h_now, c=(1.0, 1.0, 3.0), eps=(0.1, 0.1, 0.1), gamma=0.25).total.backward()
    assert h_next.grad.item() == pytest.approx(-3.0)
    assert h_now.grad.item() == pytest.approx(3.0 * 0.75)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-3, 3), max_size=6),
    st.lists(st.floats(-3, 3), max_size=6),
    st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), max_size=6),
    st.floats(0.01, 1.0),
)
def test_matches_numpy_reference(h_u, h_s, pairs, gamma):
    c, eps = (0.5, 2.0, 1.5), (0.1, 0.05, 0.2)
    h_n = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    got = tcbf_loss(T(*h_u), T(*h_s), T(*h_n[0]), T(*h_n[1]), c=c, eps=eps, gamma=gamma)

    def ref(x):
        return float(np.maximum(x, 0).mean()) if len(x) else 0.0

    assert got.unsafe.item() == pytest.approx(c[0] * ref(np.array(h_u) + eps[0]), abs=1e-12)
    assert got.safe.item() == pytest.approx(c[1] * ref(eps[1] - np.array(h_s)), abs=1e-12)
    assert got.cbf.item() == pytest.approx(c[2] * ref(eps[2] - (h_n[0] - (1 - gamma) * h_n[1])), abs=1e-12)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(gamma=0.0),
        dict(gamma=1.5),
        dict(gamma=float("nan")),
        dict(eps=(0.1, -0.1, 0.0)),
        dict(c=(1.0, 1.0)),
        dict(c="abc"),
    ],
)
def test_invalid_config_raises_config_error(kwargs):
    with pytest.raises(ConfigError):
        LossConfig(**kwargs)
    with pytest.raises(ConfigError):
        tcbf_loss(T(0.0), T(0.0), T(0.0), T(0.0), **{**KW, **kwargs})


def test_invalid_inputs_raise_input_error():
    with pytest.raises(InputError, match="same shape"):
        tcbf_loss(T(0.0), T(0.0), T(0.0, 1.0), T(0.0), **KW)
    with pytest.raises(InputError, match="1-D"):
        tcbf_loss(T(0.0).reshape(1, 1), T(0.0), T(0.0), T(0.0), **KW)
    with pytest.raises(InputError, match="torch tensor"):
        tcbf_loss([0.0], T(0.0), T(0.0), T(0.0), **KW)


def test_loss_config_round_trip_and_defaults():
    cfg = LossConfig(c=(1, 2, 3), eps=(0.0, 0.1, 0.2), gamma=1)
    assert LossConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.c == (1.0, 2.0, 3.0) and isinstance(cfg.gamma, float)
    with pytest.raises(ConfigError, match="unknown"):
        LossConfig.from_dict({"c": [1, 1, 1], "alpha": 0.3})
