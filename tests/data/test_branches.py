"""Counterfactual branches: exact restores, the drive unchanged, labels of held commands, logs, chunks."""

from __future__ import annotations

import numpy as np
import pytest

from safefilter.data.branch_log import LOG_FIELDS, BranchLog
from safefilter.data.branches import BRANCH_KINDS, BranchConfig, branch_commands, run_branch
from safefilter.data.collect import CollectConfig, plan_drives, run_drive, start_drive
from safefilter.data.counterfactual import (
    build_dataset,
    collect_branches,
    exact_terrain_digest,
    load_logs,
    run_branched_drive,
    terrain_digest,
)
from safefilter.data.dataset import DIFFICULTY_NAMES, REASON_FLAGS
from safefilter.errors import ConfigError, FileFormatError, InputError

CFG = CollectConfig(max_steps=30, difficulties=("medium", "high"), testbeds_per_difficulty=2)
BRANCH = BranchConfig(every=6, n_random=1)


@pytest.fixture(scope="module")
def drives():
    """Two branched drives and the plain drives of the same plan."""
    specs = plan_drives(2, seed=4, config=CFG)
    out = []
    for spec in specs:
        arrays, stats = run_branched_drive(spec, CFG, BRANCH)
        plain, _ = run_drive(spec, CFG)
        out.append((spec, arrays, stats, plain))
    return out


def _log(drives) -> BranchLog:
    meta = {
        "seed": 4,
        "difficulty_names": ["low", "medium", "high"],
        "collect_config": CFG.to_dict(),
        "branch_config": BRANCH.to_dict(),
    }
    return BranchLog.from_drives([a for _, a, _, _ in drives], meta)


# ------------------------------------------------------------------ config and commands
def test_branch_config_checks_and_round_trip():
    assert BranchConfig.from_dict(BranchConfig().to_dict()) == BranchConfig()
    for bad in ({"every": 0}, {"n_random": -1}, {"reverse_speed": (0.1, 0.3)}, {"v_range": (1.0, -1.0)}):
        with pytest.raises(ConfigError):
            BranchConfig(**bad)
    with pytest.raises(ConfigError):
        BranchConfig.from_dict({"every": 2, "bogus": 1})
    c = BranchConfig(every=3, first=2)
    assert [k for k in range(12) if c.branched(k)] == [2, 5, 8, 11]


def test_branch_commands_hold_stop_the_drive_a_reverse_and_random_ones():
    c = BranchConfig(n_random=4)
    cmds, kinds = branch_commands(np.random.default_rng(0), (0.7, -0.2), c)
    assert cmds.shape == (7, 2) and c.commands_per_state == 7
    assert [BRANCH_KINDS[k] for k in kinds] == ["stop", "drive", "reverse"] + ["random"] * 4
    np.testing.assert_array_equal(cmds[0], [0.0, 0.0])
    np.testing.assert_array_equal(cmds[1], [0.7, -0.2])
    assert c.reverse_speed[0] <= cmds[2, 0] <= c.reverse_speed[1] and abs(cmds[2, 1]) <= c.reverse_omega
    assert np.all((cmds[3:, 0] >= c.v_range[0]) & (cmds[3:, 0] <= c.v_range[1]))
    assert np.all((cmds[3:, 1] >= c.omega_range[0]) & (cmds[3:, 1] <= c.omega_range[1]))
    again, _ = branch_commands(np.random.default_rng(0), (0.7, -0.2), c)
    np.testing.assert_array_equal(cmds, again)


# ------------------------------------------------------------------ exact restores
def test_a_restored_snapshot_reproduces_the_continuation_bit_for_bit():
    spec = plan_drives(2, seed=1, config=CFG)[1]
    env, driver, *_ = start_drive(spec, CFG)
    for _ in range(3):
        env.step([0.6, 0.3])
    world = env.world
    snap = world.snapshot()

    def go():
        states = []
        for k in range(8):
            world.set_command(0.9, -0.4 + 0.1 * k)
            world.step(env.n_substeps)
            states.append(world.state().as_vector())
        return np.array(states)

    first = go()
    world.restore(snap)
    np.testing.assert_array_equal(go(), first)  # exactly, not approximately
    world.restore(snap)
    world.set_command(0.0, 0.0)
    world.step(env.n_substeps)
    assert not np.array_equal(world.state().as_vector(), first[0])  # a different command does differ
    with pytest.raises(InputError):
        world.restore(snap[:-1])


def test_branching_leaves_the_drive_exactly_as_without_branches(drives):
    for _, arrays, stats, plain in drives:
        states = arrays["step_state"][:, :6]
        np.testing.assert_array_equal(states[plain["step"]], plain["state_t"])
        np.testing.assert_array_equal(states[plain["step"] + 1], plain["state_next"])
        assert stats.steps == arrays["drive_steps"][0] - 1
        assert arrays["branch_step"].size > 0


def test_patches_rebuilt_from_the_log_equal_the_drive_s_own(drives):
    ds = build_dataset(_log(drives), progress=False)
    for spec, _, _, plain in drives:
        mine = ds.drive_id == spec.index
        common = np.intersect1d(ds.step[mine], plain["step"])
        assert common.size > 0
        for step in common:
            j = np.flatnonzero(plain["step"] == step)[0]
            rows = np.flatnonzero(mine & (ds.step == step))
            a, b = ds.patch_t[rows[0]], plain["patch_t"][j]
            np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
            np.testing.assert_allclose(np.nan_to_num(a), np.nan_to_num(b), atol=1e-6, rtol=0)
            # the branch that holds the drive's own command lands where the drive went next
            same = [r for r in rows if np.array_equal(ds.u_t[r], plain["u_next"][j])]
            assert same
            for r in same:
                np.testing.assert_array_equal(ds.state_next[r], plain["state_next"][j])
                np.testing.assert_allclose(
                    np.nan_to_num(ds.patch_next[r]), np.nan_to_num(plain["patch_next"][j]), atol=1e-6, rtol=0
                )


def test_collections_whose_drive_ids_repeat_are_joined_drive_by_drive(drives):
    """Two collections (seeds 4 and 5) number their drives alike: each branch keeps its own drive's patches
    and the dataset's drive ids stay apart (a state's group never mixes the two)."""
    one = _log(drives)
    one.metadata["drives"] = [int(d) for d in one.arrays["drive_id"]]
    other = BranchLog(dict(one.arrays), {**one.metadata, "seed": 5})
    single = build_dataset(one, progress=False)
    joined = build_dataset(BranchLog.concat([one, other]), progress=False)
    assert len(joined) == 2 * len(single)
    for name in ("patch_t", "patch_next", "label_unsafe", "u_t", "state_t"):
        np.testing.assert_array_equal(getattr(joined, name), np.concatenate([getattr(single, name)] * 2))
    first, second = joined.drive_id[: len(single)], joined.drive_id[len(single) :]
    assert not set(first.tolist()) & set(second.tolist())
    np.testing.assert_array_equal(first % 100_000, single.drive_id)


def test_samples_are_branches_with_both_labels_certain(drives):
    log = _log(drives)
    ds = build_dataset(log, progress=False)
    a = log.arrays
    kept = a["branch_certain"].all(axis=1)
    assert len(ds) == int(kept.sum())
    assert ds.metadata.difficulty_names == DIFFICULTY_NAMES  # a log of fewer kinds keeps its codes, today's names
    np.testing.assert_array_equal(ds.u_t, ds.u_next)  # the held command at t and at t+1
    np.testing.assert_array_equal(ds.label_unsafe, a["branch_unsafe"][kept, 0])
    np.testing.assert_array_equal(ds.next_unsafe, a["branch_unsafe"][kept, 1])
    assert np.array_equal(ds.unsafe_reason != 0, ds.label_unsafe)
    # standing still never counts as immobilized (|v| below the stuck criterion's speed)
    stop = a["branch_kind"] == 0
    assert not np.any(a["branch_reason"][stop] & REASON_FLAGS["immobilized"])
    # every branched state holds several commands from the same patch
    keys, counts = np.unique(np.stack([ds.drive_id, ds.step], axis=1), axis=0, return_counts=True)
    assert counts.max() > 1


def test_run_branch_leaves_labels_open_when_the_branch_cannot_close_them():
    spec = plan_drives(1, seed=0, config=CFG)[0]
    env, *_ = start_drive(spec, CFG)
    s = env.world.state().as_vector()
    T, S, U = np.array([0.0]), s[None, :], np.zeros((1, 2))
    out = run_branch(env, T, S, U, (0.0, 0.0), labels=CFG.labels, config=BranchConfig(max_steps=3))
    assert out.steps == 3 and out.end == "max_steps" and out.certain == (False, False)
    env.world.restore(env.world.snapshot())
    long = run_branch(env, T, S, U, (0.0, 0.0), labels=CFG.labels, config=BranchConfig(max_steps=25))
    assert long.end == "certain" and long.certain == (True, True) and long.unsafe == (False, False)


# ------------------------------------------------------------------ log files and chunks
def test_branch_log_round_trip_and_checks(tmp_path, drives):
    log = _log(drives)
    path = log.save(tmp_path / "log")
    assert path.name == "log.npz" and BranchLog.is_log(path)
    back = BranchLog.load(path)
    for name in LOG_FIELDS:
        np.testing.assert_array_equal(back.arrays[name], log.arrays[name])
    assert back.metadata == log.metadata
    with pytest.raises(InputError):
        BranchLog.concat([log, log])  # the same drives twice
    broken = dict(log.arrays)
    broken["drive_steps"] = broken["drive_steps"] + 1
    with pytest.raises(InputError):
        BranchLog(broken, {})
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    assert not BranchLog.is_log(tmp_path / "other.npz")
    with pytest.raises(FileFormatError):
        BranchLog.load(tmp_path / "other.npz")


def test_collection_in_chunks_resumes_and_refuses_another_config(tmp_path):
    cfg = CollectConfig(max_steps=8, difficulties=("medium",), testbeds_per_difficulty=1)
    br = BranchConfig(every=4, n_random=0, max_steps=10)
    paths = collect_branches(3, seed=2, out_dir=tmp_path, config=cfg, branch=br, chunk_size=2, progress=False)
    assert [p.name for p in paths] == ["chunk_000000.npz", "chunk_000001.npz"]
    whole = load_logs([tmp_path])
    assert whole.n_drives == 3 and list(whole.arrays["drive_id"]) == [0, 1, 2]
    # one chunk lost: running again collects only that one, and it comes back identical
    before = BranchLog.load(paths[1]).arrays
    paths[1].unlink()
    stamp = paths[0].stat().st_mtime_ns
    collect_branches(3, seed=2, out_dir=tmp_path, config=cfg, branch=br, chunk_size=2, progress=False)
    assert paths[0].stat().st_mtime_ns == stamp
    after = BranchLog.load(paths[1]).arrays
    for name in LOG_FIELDS:
        np.testing.assert_array_equal(after[name], before[name])
    # each chunk names the terrain it drove on; a rebuild on another terrain is refused
    meta = BranchLog.load(paths[0]).metadata
    assert meta["terrain_digest_um"] == {"0": terrain_digest("medium", 0), "1": terrain_digest("medium", 0)}
    bad = BranchLog.load(paths[0])
    bad.metadata["terrain_digest_um"]["0"] = "0" * 16
    with pytest.raises(FileFormatError, match="generator changed"):
        build_dataset(BranchLog.concat([bad]), progress=False)
    # a log of before 2026-12-22 carries the exact-byte digest: a mismatch warns (it differs across CPUs)
    legacy = BranchLog.load(paths[0])
    legacy.metadata["terrain_sha256"] = {"0": "0" * 16, "1": exact_terrain_digest("medium", 0)}
    del legacy.metadata["terrain_digest_um"]
    with pytest.warns(UserWarning, match="1 of 2 drives .* exact-byte terrain digest"):
        ds = build_dataset(BranchLog.concat([legacy]), progress=False)
    assert len(ds) == len(build_dataset(BranchLog.load(paths[0]), progress=False))
    with pytest.raises(ConfigError, match="branch_config"):
        collect_branches(
            3, seed=2, out_dir=tmp_path, config=cfg, branch=BranchConfig(every=5), chunk_size=2, progress=False
        )
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileFormatError):
        load_logs([tmp_path / "empty"])


def test_skipping_the_labelling_where_nothing_can_close_changes_nothing(monkeypatch):
    import safefilter.data.branches as branches

    cfg = CollectConfig(max_steps=14, difficulties=("high",), testbeds_per_difficulty=1)
    spec = plan_drives(1, seed=7, config=cfg)[0]
    fast, _ = run_branched_drive(spec, cfg, BranchConfig(every=5, n_random=1))
    monkeypatch.setattr(branches, "_may_close", lambda *args: True)  # label after every step
    slow, _ = run_branched_drive(spec, cfg, BranchConfig(every=5, n_random=1))
    for name in LOG_FIELDS:
        np.testing.assert_array_equal(fast[name], slow[name])
