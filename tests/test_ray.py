"""``--ray``: collection and evaluation as tasks on a (local) Ray, equal to ``--workers 1``; retries, resume.

One local Ray (2 CPUs) serves the module, started by the function ``--ray`` uses
(:func:`safefilter.parallel.init_ray`). The tests that need Ray skip only where the
``cluster`` extra is not installed; the missing-Ray message is tested everywhere (the
import is made to fail).
"""

from __future__ import annotations

import importlib
import ipaddress
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from safefilter.cli import main
from safefilter.data.dataset import FIELDS, TransitionDataset
from safefilter.errors import ConfigError, InputError
from safefilter.eval import benchmark as bm
from safefilter.parallel import RAY_EXTRA, RayExecutor, WorkUnitError, require_ray

COLLECT = ["--drives", "3", "--difficulties", "high", "--testbeds", "2", "--max-steps", "20", "--hazard-share", "1"]
EVALUATE = ["--quick", "--difficulties", "low", "--timeout", "1", "--no-plots", "--no-progress"]


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    pytest.importorskip("mujoco")
    from safefilter.parallel import init_ray

    assert not ray.is_initialized()
    init_ray(None, num_cpus=2)
    try:
        yield ray
    finally:
        ray.shutdown()


# ------------------------------------------------------------------------------ the local Ray
def _descendants() -> set[int]:
    children: dict[int, list[int]] = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                stat = Path(f"/proc/{name}/stat").read_text()
            except OSError:
                continue
            children.setdefault(int(stat.rsplit(")", 1)[1].split()[1]), []).append(int(name))
    out, todo = set(), [os.getpid()]
    while todo:
        pid = todo.pop()
        out.add(pid)
        todo += children.get(pid, [])
    return out


def _listening_addresses(pids: set[int]) -> list[ipaddress.IPv4Address | ipaddress.IPv6Address]:
    """Local addresses of the TCP sockets in LISTEN state that processes ``pids`` hold (Linux /proc)."""
    inodes = set()
    for pid in pids:
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    out: list[ipaddress.IPv4Address | ipaddress.IPv6Address] = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] != "0A" or fields[9] not in inodes:  # 0A: LISTEN
                continue
            raw = bytes.fromhex(fields[1].split(":")[0])
            words = [raw[i : i + 4][::-1] for i in range(0, len(raw), 4)]  # each 32-bit word is little-endian
            out.append(ipaddress.ip_address(b"".join(words)))
    return out


def _loopback(addr: ipaddress.IPv4Address | ipaddress.IPv6Address) -> bool:
    mapped = getattr(addr, "ipv4_mapped", None)
    return bool(addr.is_loopback or (mapped is not None and mapped.is_loopback))


def test_the_local_ray_listens_on_the_loopback_interface_only(local_ray):
    if not Path("/proc/net/tcp").exists():
        pytest.skip("needs Linux /proc to list listening sockets")
    addresses = _listening_addresses(_descendants())
    assert len(addresses) >= 3, addresses  # the GCS, the raylet's servers, the workers
    assert all(_loopback(a) for a in addresses), [str(a) for a in addresses]
    assert not _loopback(ipaddress.ip_address("0.0.0.0")) and not _loopback(ipaddress.ip_address("::"))
    assert local_ray.cluster_resources()["CPU"] == 2


# ------------------------------------------------------------------------------ collect
def _equal(a: TransitionDataset, b: TransitionDataset) -> bool:
    return all(
        np.array_equal(getattr(a, n), getattr(b, n), equal_nan=getattr(a, n).dtype.kind == "f") for n in FIELDS
    )


def test_collect_on_ray_writes_the_dataset_of_one_worker(local_ray, tmp_path, capsys):
    one, on_ray = tmp_path / "one.npz", tmp_path / "ray.npz"
    assert main(["collect", "--out", str(one), *COLLECT, "--workers", "1", "--no-progress"]) == 0
    assert main(["collect", "--out", str(on_ray), *COLLECT, "--ray", "--no-progress"]) == 0
    assert "drives run on Ray (1 node(s), 2 CPUs)" in capsys.readouterr().out
    a, b = TransitionDataset.load(one), TransitionDataset.load(on_ray)
    assert len(a) > 10 and _equal(a, b)
    assert local_ray.is_initialized()  # the command used this process's Ray and left it running


def test_branch_collection_on_ray_writes_the_chunks_of_one_worker_and_resumes(local_ray, tmp_path):
    from safefilter.data.branch_log import BranchLog
    from safefilter.data.branches import BranchConfig
    from safefilter.data.collect import CollectConfig
    from safefilter.data.counterfactual import collect_branches
    from safefilter.parallel import make_executor

    cfg = CollectConfig(max_steps=8, difficulties=("medium",), testbeds_per_difficulty=1)
    br = BranchConfig(every=4, n_random=0, max_steps=10)
    kw = dict(seed=2, config=cfg, branch=br, chunk_size=2, progress=False)
    one = collect_branches(3, out_dir=tmp_path / "one", **kw)
    with make_executor("ray", workers=2) as ex:
        on_ray = collect_branches(3, out_dir=tmp_path / "ray", executor=ex, **kw)
        assert [p.name for p in on_ray] == [p.name for p in one] == ["chunk_000000.npz", "chunk_000001.npz"]
        for a, b in zip(one, on_ray):
            la, lb = BranchLog.load(a), BranchLog.load(b)
            assert la.arrays.keys() == lb.arrays.keys()
            for k in la.arrays:
                np.testing.assert_array_equal(la.arrays[k], lb.arrays[k], err_msg=k)
        # resume on Ray: a lost chunk is collected again, identical; the kept one is not touched
        on_ray[1].unlink()
        stamp = on_ray[0].stat().st_mtime_ns
        collect_branches(3, out_dir=tmp_path / "ray", executor=ex, **kw)
        assert on_ray[0].stat().st_mtime_ns == stamp
        back = BranchLog.load(on_ray[1]).arrays
        for k, v in BranchLog.load(one[1]).arrays.items():
            np.testing.assert_array_equal(v, back[k], err_msg=k)


def test_a_drive_that_fails_on_ray_stops_the_collection_with_its_error(local_ray, monkeypatch):
    collect_mod = importlib.import_module("safefilter.data.collect")  # the module (the package shadows it)
    config = collect_mod.CollectConfig(max_steps=5, testbeds_per_difficulty=1, difficulties=("low",))

    def broken(job):  # a closure: travels to the workers by value
        raise RuntimeError(f"drive {job[0].index} broke")

    monkeypatch.setattr(collect_mod, "_run", broken)
    with RayExecutor(retries=1) as ex, pytest.raises(WorkUnitError, match=r"RuntimeError: drive 0 broke .*2 attempts"):
        collect_mod.collect(2, seed=0, config=config, progress=False, executor=ex)

    def wrong_dtype(job):  # arrays off the schema: refused like a bad file
        spec, cfg = job
        arrays, stats = collect_mod.run_drive(spec, cfg)
        return {**arrays, "u_t": arrays["u_t"].astype(np.float64)}, stats

    monkeypatch.setattr(collect_mod, "_run", wrong_dtype)
    with RayExecutor() as ex, pytest.raises(InputError, match="array u_t from a worker is float64"):
        collect_mod.collect(1, seed=0, config=config, progress=False, executor=ex)


# ------------------------------------------------------------------------------ evaluate
def _records(folder: Path) -> dict[str, dict]:
    return {r["key"]: bm.deterministic_view(r) for r in bm.load_records(folder / "episodes.jsonl")}


def test_quick_evaluation_on_ray_equals_one_worker_and_resumes(local_ray, tmp_path):
    one, on_ray, resumed = tmp_path / "one", tmp_path / "ray", tmp_path / "resumed"
    assert main(["evaluate", *EVALUATE, "--workers", "1", "--out", str(one)]) == 0
    assert main(["evaluate", *EVALUATE, "--ray", "--out", str(on_ray)]) == 0
    serial = _records(one)
    assert len(serial) == 3 and _records(on_ray) == serial
    assert json.loads((on_ray / "run.json").read_text())["ray"] == "local"
    assert "--ray" in (on_ray / "results.md").read_text()

    # an interrupted run left one episode: the rerun on Ray runs only the other two
    resumed.mkdir()
    first = (on_ray / "episodes.jsonl").read_text().splitlines()[0]
    (resumed / "episodes.jsonl").write_text(first + "\n")
    assert main(["evaluate", *EVALUATE, "--ray", "--out", str(resumed)]) == 0
    lines = (resumed / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 3 and lines[0] == first
    assert "(2 run now, 1 resumed)" in (resumed / "results.md").read_text()
    assert _records(resumed) == serial
    assert main(["evaluate", *EVALUATE, "--ray", "--out", str(resumed)]) == 0
    assert len((resumed / "episodes.jsonl").read_text().splitlines()) == 3
    assert "(0 run now, 3 resumed" in (resumed / "results.md").read_text()


def _fake_specs() -> list[bm.EpisodeSpec]:
    tb = [bm.TestbedSpec(f"t{k}", "custom", k, {"kind": "dem", "path": "nowhere.npz"}) for k in range(6)]
    return [bm.EpisodeSpec("mppi", t, timeout_s=1.0) for t in tb]


def test_failing_and_lost_tasks_are_retried_then_recorded_never_dropped(local_ray, tmp_path):
    specs = _fake_specs()
    behaviour = dict(zip((s.key for s in specs), ("ok", "flaky", "broken", "library", "crash", "other_key")))
    marks = tmp_path / "attempts"
    marks.mkdir()

    def runner(d):  # a closure: travels to the workers by value; fast fake episodes
        from safefilter.errors import InputError as LibraryError
        from safefilter.eval.runner import EpisodeSpec

        spec = EpisodeSpec.from_dict(d)
        mark = marks / spec.key
        with mark.open("a") as f:
            f.write("x")
        attempt = len(mark.read_text())
        what = behaviour[spec.key]
        if what == "broken" or (what == "flaky" and attempt == 1):
            raise RuntimeError(f"{spec.testbed.id} broke on attempt {attempt}")
        if what == "library":
            raise LibraryError("the planner refused")
        if what == "crash":
            os._exit(3)  # the worker process dies: Ray sees a lost task
        key = "0" * 16 if what == "other_key" else spec.key
        return {"key": key, "planner": spec.planner, "testbed": spec.testbed.id, "event": "timeout", "success": False}

    path = tmp_path / "episodes.jsonl"
    with RayExecutor(retries=1) as ex:
        run = bm.run_benchmark(specs, path, runner=runner, executor=ex, progress=False)
    attempts = {behaviour[s.key]: len((marks / s.key).read_text()) for s in specs}
    assert attempts == {"ok": 1, "flaky": 2, "broken": 2, "library": 1, "crash": 2, "other_key": 1}
    assert (run.ran, run.skipped) == (6, 0)
    assert sorted(run.errors) == ["mppi on t2", "mppi on t3", "mppi on t4", "mppi on t5"]
    events = {r["testbed"]: r["event"] for r in bm.load_records(path)}  # every unit on disk
    assert events == {"t0": "timeout", "t1": "timeout", "t2": "error", "t3": "error", "t4": "error", "t5": "error"}
    err = {r["testbed"]: r["error"] for r in run.records if r["event"] == "error"}
    assert err["t2"].startswith("WorkUnitError: RuntimeError: t2 broke on attempt 2") and "2 attempts" in err["t2"]
    assert err["t3"] == "InputError: the planner refused"  # a library error is the answer: not retried
    assert err["t4"].startswith("WorkUnitError: WorkerCrashedError") and "lost" in err["t4"]
    assert err["t5"].startswith("InputError: a worker returned the record of another episode")

    # resuming runs the four errored episodes again, and only them
    behaviour.update(dict.fromkeys(behaviour, "ok"))
    with RayExecutor(retries=1) as ex:
        again = bm.run_benchmark(specs, path, runner=runner, executor=ex, progress=False)
    assert (again.ran, again.skipped, again.errors) == (4, 2, {})
    assert all(r["event"] == "timeout" for r in again.records)


# ------------------------------------------------------------------------------ without Ray
def test_without_ray_the_option_names_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails as if it were not installed
    with pytest.raises(ConfigError, match=r"pip install -e '\.\[cluster\]'"):
        require_ray()
    assert main(["collect", "--out", str(tmp_path / "d.npz"), "--drives", "1", "--ray"]) == 1
    assert RAY_EXTRA in capsys.readouterr().err
    argv = ["evaluate", "--planners", "rollpitch", "--testbeds", "1", "--difficulties", "low", "--no-plots"]
    assert main([*argv, "--ray", "--out", str(tmp_path / "ev")]) == 1
    assert RAY_EXTRA in capsys.readouterr().err
    assert not (tmp_path / "ev" / "episodes.jsonl").exists()
    assert main(["collect", "--out", str(tmp_path / "b"), "--drives", "1", "--branches", "--ray"]) == 1
    assert RAY_EXTRA in capsys.readouterr().err
