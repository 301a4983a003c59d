"""Training T-CBF: it separates flat from cliff patches, is seeded, and its metrics are exact."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safefilter.barriers.tcbf.loss import LossConfig
from safefilter.barriers.tcbf.network import TCBF, TCBFConfig
from safefilter.barriers.tcbf.train import (
    SELECTIONS,
    Metrics,
    command_ranking,
    roc_auc,
    state_groups,
    calibrate_offset,
    with_offset,
    TrainConfig,
    evaluate_tcbf,
    train_tcbf,
)
from safefilter.data.dataset import (
    balance,
    split_by_testbed,
)
from safefilter.errors import ConfigError, InputError
from synthetic_data import synthetic


FAST = TrainConfig(epochs=6, lr=3e-3, batch_size=32, seed=0, num_threads=1)


def test_short_training_separates_flat_from_cliff_on_held_out_testbeds():
    train_ds, val_ds = split_by_testbed(balance(synthetic(), seed=0), 0.2, seed=0)
    assert not set(train_ds.testbed_id.tolist()) & set(val_ds.testbed_id.tolist())
    result = train_tcbf(train_ds, val_ds, FAST, progress=False)
    m = result.metrics
    assert m is not None and m.n == len(val_ds) and m.n_unsafe > 0 and m.n_safe > 0
    assert m.accuracy >= 0.95
    assert m.false_safe_rate <= 0.05
    assert len(result.history) == FAST.epochs
    assert result.history[-1].train["total"] < result.history[0].train["total"]
    assert result.history[-1].val_metrics == m
    assert not result.model.training


def test_training_is_seeded_and_leaves_global_rng_alone():
    ds = synthetic(n_testbeds=3, per_testbed=8)
    cfg = TrainConfig(
        epochs=2,
        batch_size=8,
        seed=5,
        num_threads=1,
        model=TCBFConfig(conv_channels=(4, 8), conv_kernels=(2, 3), conv_strides=(2, 4)),
    )
    torch.manual_seed(123)
    state, threads = torch.random.get_rng_state(), torch.get_num_threads()
    a = train_tcbf(ds, None, cfg, progress=False)
    assert torch.equal(torch.random.get_rng_state(), state)
    assert torch.get_num_threads() == threads
    b = train_tcbf(ds, None, cfg, progress=False)
    c = train_tcbf(ds, None, TrainConfig(**{**cfg.__dict__, "seed": 6}), progress=False)
    sa, sb, sc = a.model.state_dict(), b.model.state_dict(), c.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)
    assert a.metrics is None and a.history[0].val is None


@pytest.mark.parametrize("select", ["val_loss", "val_score"])
def test_selection_keeps_the_weights_of_the_best_validation_epoch(select):
    """The returned model is the chosen epoch's: its validation loss/metrics are that epoch's record."""
    train_ds, val_ds = split_by_testbed(balance(synthetic(n_testbeds=6, per_testbed=16), seed=1), 0.34, seed=1)
    cfg = TrainConfig(epochs=4, lr=3e-2, batch_size=32, seed=2, num_threads=1, select=select,
                      model=TCBFConfig(conv_channels=(4, 8), conv_kernels=(2, 3), conv_strides=(2, 4)))
    result = train_tcbf(train_ds, val_ds, cfg, progress=False)
    scores = [SELECTIONS[select](r.val, r.val_metrics) for r in result.history]
    best = max(range(len(scores)), key=lambda i: (scores[i], i))  # ties: the later epoch
    assert result.best_epoch == best + 1
    assert result.best_epoch < cfg.epochs  # this seed and lr peak early: the restore path is exercised
    assert result.metrics == result.history[best].val_metrics
    last = train_tcbf(train_ds, val_ds, TrainConfig(**{**cfg.__dict__, "select": "last"}), progress=False)
    assert last.best_epoch == cfg.epochs and last.metrics == last.history[-1].val_metrics
    with pytest.raises(ConfigError, match="validation set"):
        train_tcbf(train_ds, None, cfg, progress=False)


@pytest.mark.parametrize("target", [0.0, 0.1, 0.25])
def test_calibrated_offset_meets_the_false_safe_target_exactly_and_only_tightens(target):
    ds = synthetic(n_testbeds=4, per_testbed=20, seed=3)
    model = TCBF(TCBFConfig(conv_channels=(4, 8), conv_kernels=(2, 3), conv_strides=(2, 4)))
    with torch.no_grad():  # an untrained net calls most samples safe: shift its zero level up first
        model.head.mlp[-1].bias += 1.0
    before = evaluate_tcbf(model, ds)
    assert before.false_safe_rate > 0.5
    delta = calibrate_offset(model, ds, max_false_safe=target)
    calibrated = with_offset(model, delta)
    after = evaluate_tcbf(calibrated, ds)
    allowed = int(np.floor(target * ds.n_unsafe + 1e-9))
    assert delta > 0 and calibrated.config.output_offset == pytest.approx(delta)
    assert after.false_safe_rate <= target and after.n_unsafe - round(after.accuracy_unsafe * after.n_unsafe) == allowed
    patch, u = torch.tensor(ds.patch_t[:5]), torch.tensor(ds.u_t[:5])
    with torch.no_grad():
        assert torch.allclose(calibrated(patch, u), model(patch, u) - delta)
    assert calibrate_offset(calibrated, ds, max_false_safe=min(1.0 - 1e-6, target + 0.3)) == 0.0  # already met
    with pytest.raises(ConfigError):
        calibrate_offset(model, ds, max_false_safe=1.0)


def _constant_model(value: float) -> TCBF:
    """A T-CBF whose output is exactly ``value`` for every input (last layer zeroed)."""
    model = TCBF(TCBFConfig())
    last = model.head.mlp[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(value)
    return model


def test_metrics_exact_for_constant_barriers():
    ds = synthetic(n_testbeds=2, per_testbed=10)
    n, n_unsafe = len(ds), ds.n_unsafe
    n_tr = int(ds.safe_transition.sum())
    safe_everywhere = evaluate_tcbf(_constant_model(1.0), ds, gamma=0.1)
    assert safe_everywhere == Metrics(
        n=n,
        n_safe=n - n_unsafe,
        n_unsafe=n_unsafe,
        accuracy=(n - n_unsafe) / n,
        accuracy_safe=1.0,
        accuracy_unsafe=0.0,
        false_safe_rate=1.0,
        n_safe_transitions=n_tr,
        cbf_satisfied=1.0,  # 1 ≥ 0.9 · 1
        gamma=0.1,
        balanced_accuracy=0.5,
        roc_auc=0.5,  # every h ties
        n_rank_pairs=0,  # every sample is its own state here
        command_ranking=safe_everywhere.command_ranking,
        n_rank_states=0,
    )
    assert np.isnan(safe_everywhere.command_ranking)
    unsafe_everywhere = evaluate_tcbf(_constant_model(-1.0), ds, gamma=0.1)
    assert unsafe_everywhere.accuracy_unsafe == 1.0 and unsafe_everywhere.false_safe_rate == 0.0
    assert unsafe_everywhere.accuracy_safe == 0.0
    assert unsafe_everywhere.cbf_satisfied == 0.0  # −1 < 0.9 · (−1)
    assert evaluate_tcbf(_constant_model(-1.0), ds, gamma=1.0).cbf_satisfied == 0.0  # −1 < 0 · (−1)
    on_boundary = evaluate_tcbf(_constant_model(0.0), ds, gamma=0.5)
    assert on_boundary.cbf_satisfied == 1.0 and on_boundary.accuracy_safe == 1.0  # h = 0 counts as safe


def test_metrics_to_dict_turns_nan_into_none():
    ds = synthetic(n_testbeds=2, per_testbed=4)
    only_safe = ds.subset(~ds.label_unsafe)
    m = evaluate_tcbf(_constant_model(0.5), only_safe)
    assert m.n_unsafe == 0 and np.isnan(m.false_safe_rate)
    d = m.to_dict()
    assert d["false_safe_rate"] is None and d["accuracy_unsafe"] is None and d["accuracy"] == 1.0
    back = Metrics.from_dict(d)
    assert np.isnan(back.false_safe_rate) and back.accuracy == 1.0


def test_train_config_round_trip_and_validation():
    cfg = TrainConfig(epochs=3, loss=LossConfig(gamma=0.3), model=TCBFConfig(head="concat"))
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.to_dict()["epochs"] == 3 and TrainConfig().epochs == 150
    for bad in (
        dict(epochs=0),
        dict(lr=-1.0),
        dict(batch_size=2.5),
        dict(weight_decay=-0.1),
        dict(device="toaster"),
        dict(num_threads=0),
        dict(select="best"),
    ):
        with pytest.raises(ConfigError):
            TrainConfig(**bad)
    with pytest.raises(ConfigError):
        TrainConfig.from_dict({"epochs": 3, "momentum": 0.9})


def test_patch_shape_mismatch_is_an_input_error():
    ds = synthetic(n_testbeds=2, per_testbed=4, rows=20, cols=8)
    with pytest.raises(InputError, match="the model takes"):
        train_tcbf(ds, None, FAST, progress=False)
    with pytest.raises(InputError):
        evaluate_tcbf(TCBF(), ds)


# ------------------------------------------------------------------ ranking, AUC, branched data
def test_roc_auc_and_command_ranking_are_exact_on_small_cases():
    h = np.array([0.9, 0.1, 0.5, 0.5, -0.2])
    unsafe = np.array([False, True, False, True, True])
    # safe {0.9, 0.5} vs unsafe {0.1, 0.5, -0.2}: 0.9 beats 3, 0.5 beats 2 and ties 1 → 5.5 / 6
    assert roc_auc(h, unsafe) == pytest.approx(5.5 / 6, abs=1e-15)
    assert np.isnan(roc_auc(h, np.zeros(5, dtype=bool)))
    group = np.array([0, 0, 1, 1, 2])
    # group 0: 0.9 > 0.1 (win); group 1: 0.5 = 0.5 (half); group 2: one class only
    assert command_ranking(h, group, unsafe) == (2, 2, 0.75)
    assert command_ranking(h, np.arange(5), unsafe)[0] == 0 and np.isnan(command_ranking(h, np.arange(5), unsafe)[2])


def _branched(n_states: int = 40, *, seed: int = 0):
    """Per state one patch and four commands: on a cliff patch driving forward is unsafe, stopping or reversing safe."""
    base = synthetic(n_testbeds=n_states // 4, per_testbed=8, seed=seed)
    rng = np.random.default_rng(seed)
    idx = np.repeat(np.arange(n_states) * 2 + 1, 4) % len(base)  # cliff patches (odd samples are cliffs)
    flat = np.repeat(np.arange(n_states) * 2, 4) % len(base)
    pick = np.where(np.repeat(np.arange(n_states) % 2 == 0, 4), idx, flat)
    ds = base.subset(pick)
    v = np.tile([0.0, -0.4, 0.5, 1.0], n_states).astype(np.float32)
    u = np.stack([v, rng.uniform(-0.3, 0.3, v.size).astype(np.float32)], axis=1)
    cliff = base.label_unsafe[pick]
    unsafe = cliff & (v > 0)
    from dataclasses import replace

    return replace(
        ds,
        u_t=u,
        u_next=u,
        label_unsafe=unsafe,
        next_unsafe=unsafe,
        unsafe_reason=np.where(unsafe, 1, 0).astype(np.uint8),
        drive_id=np.repeat(np.arange(n_states), 4),
        step=np.zeros(4 * n_states, dtype=np.int64),
        testbed_id=np.repeat(np.arange(n_states) // 4, 4),
    )


def test_state_groups_name_the_branched_state():
    ds = _branched(8)
    g = state_groups(ds)
    assert g.shape == (32,) and len(np.unique(g)) == 8
    assert np.all(g.reshape(8, 4) == g.reshape(8, 4)[:, :1])


def test_ranking_and_next_terms_train_and_are_reported():
    train = _branched(48, seed=0)
    val = _branched(16, seed=1)
    cfg = TrainConfig(epochs=8, lr=3e-3, batch_size=32, seed=0, num_threads=1, rank_weight=1.0, next_weight=0.5)
    result = train_tcbf(train, val, cfg, progress=False)
    assert {"rank", "next"} <= set(result.history[-1].train)
    m = result.metrics
    assert m is not None and m.n_rank_states == 8 and m.n_rank_pairs == 8 * 2 * 2
    assert m.command_ranking >= 0.9  # the safe commands (stop, reverse) above driving into the drop
    with pytest.raises(ConfigError):
        TrainConfig(rank_weight=-1.0)


def test_tradeoff_curve_is_exact_for_a_constant_barrier():
    from safefilter.barriers.tcbf.tradeoff import tradeoff_curve

    ds = synthetic(n_testbeds=2, per_testbed=10)
    curve = tradeoff_curve(_constant_model(0.3), ds, deltas=np.array([-0.1, 0.2, 0.3, 0.31, 1.0]))
    # h − δ ≥ 0 ⇔ δ ≤ 0.3 (float32 0.3 is a hair above 0.3)
    np.testing.assert_array_equal(curve.false_safe, [1, 1, 1, 0, 0])
    np.testing.assert_array_equal(curve.safe_accuracy, [1, 1, 1, 0, 0])
    np.testing.assert_array_equal(curve.balanced_accuracy, [0.5] * 5)
    assert curve.at_false_safe(0.05) == (0.31, 0.5)
    with pytest.raises(InputError):
        tradeoff_curve(_constant_model(0.3), ds.subset(~ds.label_unsafe))


def test_repeat_oversamples_a_difficulty_by_whole_states():
    from dataclasses import replace

    from safefilter.barriers.tcbf.train import repeated_samples

    ds = _branched(12)
    names = ds.metadata.difficulty_names
    ds = replace(ds, difficulty=np.where(np.arange(len(ds)) < 16, 1, 2).astype(np.int8))  # 4 states each of two
    group = torch.from_numpy(state_groups(ds))
    index, g = repeated_samples(ds, group, {})
    assert torch.equal(index, torch.arange(len(ds))) and torch.equal(g, group)
    index, g = repeated_samples(ds, group, {names[1]: 3})
    counts = np.bincount(index.numpy(), minlength=len(ds))
    assert counts[:16].tolist() == [3] * 16 and counts[16:].tolist() == [1] * (len(ds) - 16)
    # every copy of a state is a state of its own, and keeps the state's samples together
    pairs = {(int(i), int(k)) for i, k in zip(index, g)}
    assert len({k for _, k in pairs}) == 4 * 3 + (len(ds) - 16) // 4
    for k in {k for _, k in pairs}:
        members = sorted(i for i, kk in pairs if kk == k)
        assert len(members) == 4 and len({int(group[i]) for i in members}) == 1
    with pytest.raises(ConfigError, match="does not have"):
        repeated_samples(ds, group, {"moon": 2})
    for bad in ({"medium": 0}, {"medium": 1.5}, {"medium": True}, ["medium"]):
        with pytest.raises(ConfigError, match="repeat"):
            TrainConfig(repeat=bad)


def test_training_with_repeats_of_one_is_training_without_and_repeats_change_it():
    train = _branched(24, seed=0)
    names = train.metadata.difficulty_names
    cfg = TrainConfig(epochs=2, lr=3e-3, batch_size=16, seed=0, num_threads=1, rank_weight=1.0)
    plain = train_tcbf(train, None, cfg, progress=False).model.state_dict()
    ones = TrainConfig(**{**cfg.__dict__, "repeat": {n: 1 for n in names}})
    same = train_tcbf(train, None, ones, progress=False).model.state_dict()
    assert all(torch.equal(plain[k], same[k]) for k in plain)
    twice = TrainConfig(**{**cfg.__dict__, "repeat": {names[int(train.difficulty[0])]: 2}})
    other = train_tcbf(train, None, twice, progress=False).model.state_dict()
    assert not all(torch.equal(plain[k], other[k]) for k in plain)
    assert TrainConfig.from_dict(twice.to_dict()) == twice


def test_the_repeat_option_of_safefilter_train_parses_name_k_pairs():
    from safefilter.commands.train import _repeat_arg

    assert _repeat_arg("") == {} and _repeat_arg("medium=2, high=3") == {"medium": 2, "high": 3}
    for bad in ("medium", "medium=0", "=2", "medium=x"):
        with pytest.raises(ConfigError, match="--repeat"):
            _repeat_arg(bad)
