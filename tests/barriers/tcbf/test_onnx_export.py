"""ONNX export of the T-CBF (and the learned dynamics) and the onnxruntime barrier.

``safefilter export --onnx`` writes the shipped tcbf_default and dynamics_default once (module
fixture); the ONNX barrier is compared with the torch barrier on the observations of a freshly
simulated short episode (a synthetic map with unknown cells when MuJoCo is absent): h, gradients,
filtered commands and statuses; the files' checks (sha256, sidecar, shapes); the error without the
extra; no torch code on the evaluation path; the hand-written forward-mode rules against autograd.
"""

from __future__ import annotations

import ast
import hashlib
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

from safefilter import SafetyFilter  # noqa: E402
from safefilter.barriers.observation import TerrainObservation  # noqa: E402
from safefilter.barriers.tcbf import TCBF, OnnxTCBFBarrier, TCBFBarrier, TCBFConfig, read_model_info  # noqa: E402
from safefilter.barriers.tcbf.guard import PatchGuard  # noqa: E402
from safefilter.barriers.tcbf.onnx_export import export_onnx  # noqa: E402
from safefilter.barriers.tcbf.onnx_geometry import guard_flags, patches_at  # noqa: E402
from safefilter.barriers.tcbf.onnx_graphs import DynJVP, TCBFJVP  # noqa: E402
from safefilter.barriers.tcbf.onnx_io import OnnxNetwork  # noqa: E402
from safefilter.cli import main  # noqa: E402
from safefilter.dynamics.learned import load_default_dynamics  # noqa: E402
from safefilter.errors import ConfigError, FileFormatError, InputError  # noqa: E402
from safefilter.terrain import HeightMap, PatchSpec, extract_patches_torch  # noqa: E402
from safefilter.terrain.faults import SENSOR_FAULTS, apply_fault  # noqa: E402
from safefilter.terrain.generate import generate, testbed_seeds  # noqa: E402

BOX = ((-0.8, -1.5), (1.0, 1.5))  # the benchmark's command box [m/s], [rad/s]
FILES = ("tcbf_default.onnx", "tcbf_default.jvp.onnx", "dynamics_default.onnx")


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    """One torch thread while this module runs (a shared 2-core machine; the count is put back)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def exported(tmp_path_factory, _one_thread) -> Path:
    """``safefilter export --onnx DIR`` of the shipped models (the CLI is the export under test)."""
    out = tmp_path_factory.mktemp("onnx")
    assert main(["export", "--onnx", str(out), "--check-rows", "16"]) == 0
    return out


class _Recorder:
    """A filter wrapper that keeps every (u_nom, observation) pair it is given."""

    def __init__(self, flt: SafetyFilter) -> None:
        self.flt, self.rows = flt, []

    def filter(self, u_nom, obs):
        self.rows.append((np.array(u_nom, dtype=float), obs))
        return self.flt.filter(u_nom, obs)

    def reset(self) -> None:
        self.flt.reset()

    @property
    def barriers(self):
        return self.flt.barriers


def _synthetic_cases(n: int = 40) -> list[tuple[np.ndarray, TerrainObservation]]:
    rng = np.random.default_rng(0)
    hm = generate("medium", seed=testbed_seeds("medium", 1, split="train", offset=200)[0]).heightmap
    h = hm.heights.copy()
    h[rng.random(h.shape) < 0.02] = np.nan  # scattered unknown cells and an unknown band
    h[:, 100:110] = np.nan
    hm = HeightMap(h, hm.resolution, hm.origin)
    x0, x1, y0, y1 = hm.extent
    cases = []
    for _ in range(n):
        x, y = rng.uniform(x0 + 0.8, x1 - 0.8), rng.uniform(y0 + 0.8, y1 - 0.8)
        z = float(np.nan_to_num(hm.height_at(x, y), nan=0.0)) + 0.06
        state = np.array([x, y, z, rng.normal(0, 0.05), rng.normal(0, 0.05), rng.uniform(-np.pi, np.pi)])
        obs = TerrainObservation(state, hm, last_command=rng.uniform(*BOX), dt=0.1)
        cases.append((rng.uniform(*BOX), obs))
    return cases


@pytest.fixture(scope="module")
def cases() -> list[tuple[np.ndarray, TerrainObservation]]:
    """(u_nom, observation) of a 40-step go-to-goal drive filtered by the torch T-CBF on a medium
    training testbed (local map: unknown cells), or synthetic observations without MuJoCo."""
    try:
        from safefilter.loop.episode import run_episode
        from safefilter.nominal import GoToGoalController
        from safefilter.sim import TerrainEnv
    except ImportError:
        return _synthetic_cases()
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return _synthetic_cases()
    tb = generate("medium", seed=testbed_seeds("medium", 1, split="train", offset=200)[0])
    env = TerrainEnv(heightmap=tb.heightmap, start=tb.start, goal=tb.goal, timeout=30.0)
    rec = _Recorder(SafetyFilter([TCBFBarrier.from_file()], *BOX, on_infeasible="slack"))
    run_episode(env, GoToGoalController(), rec, seed=0, max_steps=40)
    return rec.rows


def _fresh(obs: TerrainObservation) -> TerrainObservation:
    """The same observation with an empty cache."""
    return TerrainObservation(obs.state, obs.heightmap, obs.last_command, obs.dt, obs.map_age, obs.pose_jump)


def _barriers(exported: Path, learned: bool) -> tuple[TCBFBarrier, OnnxTCBFBarrier]:
    torch_barrier = TCBFBarrier.from_file(model_dynamics=load_default_dynamics() if learned else None)
    return torch_barrier, OnnxTCBFBarrier.from_dir(exported, learned_dynamics=learned)


def _commands(u_nom: np.ndarray, rng: np.random.Generator, n: int = 8) -> np.ndarray:
    return np.concatenate([u_nom[None], rng.uniform(*BOX, size=(n, 2))])


def _mask_differs(tb: TCBFBarrier, ob: OnnxTCBFBarrier, obs: TerrainObservation, u: np.ndarray) -> bool:
    """Whether the two barriers' patches at the pose ``u`` leads to differ in which cells are unknown."""
    o1, o2 = _fresh(obs), _fresh(obs)
    prep1, prep2 = tb._prepare(o1), ob._prepare(o2)
    with torch.no_grad():
        nxt = tb.dynamics.next_pose(prep1.state[None], torch.tensor(u, dtype=torch.float32)[None], prep1.heightfield,
                                    obs.dt).reshape(1, 6)  # fmt: skip
        p1 = extract_patches_torch(prep1.map_tensor, nxt[:, [0, 1, 5]], tb.patch_spec,
                                   z_ref=prep1.z + (nxt[:, 2] - prep1.z_stay), nan_unknown=True).heights  # fmt: skip
    nxt2 = ob.predicted_poses(o2, u[None]).astype(np.float32)
    p2 = patches_at(prep2.grid, nxt2[:, [0, 1, 5]], ob.patch_spec, prep2.state[0, 2] + (nxt2[:, 2] - prep2.z_stay))
    return bool((torch.isnan(p1).numpy() != np.isnan(p2)).any())


# ------------------------------------------------------------------ the files
def test_the_cli_writes_the_graphs_sidecars_and_guard(exported):
    for name in FILES:
        blob = (exported / name).read_bytes()
        side = json.loads((exported / (name + ".json")).read_text())
        assert side["format"] == "safefilter.onnx" and side["onnx_file"] == name
        assert side["onnx_sha256"] == hashlib.sha256(blob).hexdigest() == side["provenance"]["onnx_sha256"]
        assert side["check"]["max_abs_diff"] <= 1e-5 and side["opset"] == 18
        assert side["inputs"][0] == {**side["inputs"][0], "name": "patch", "dtype": "float32", "shape": ["batch", 100, 40]}
        for key in ("safefilter_version", "torch_version", "onnx_version", "onnxruntime_version", "created_utc"):
            assert side["provenance"][key]
    tcbf = json.loads((exported / "tcbf_default.onnx.json").read_text())
    info = read_model_info(Path(__file__).parents[3] / "safefilter/models/tcbf_default.json")
    assert tcbf["provenance"]["source_sha256"] == info.weights_sha256
    assert tcbf["barrier"]["gamma"] == TCBFBarrier.from_file().gamma
    assert tcbf["jacobian"]["file"] == "tcbf_default.jvp.onnx"
    guard = exported / "tcbf_default.guard.json"
    assert tcbf["barrier"]["guard"]["sha256"] == hashlib.sha256(guard.read_bytes()).hexdigest()
    dyn = json.loads((exported / "dynamics_default.onnx.json").read_text())
    assert dyn["conventions"]["dt"] == 0.1 and [o["name"] for o in dyn["outputs"]] == ["delta", "delta_dot"]


def test_export_is_deterministic(exported):
    """Exporting the shipped T-CBF again gives the same bytes (node metadata such as source paths is
    dropped, the protobuf serialized deterministically)."""
    import onnx

    from safefilter.barriers.tcbf import load_default
    from safefilter.barriers.tcbf.onnx_export import _export_graph
    from safefilter.barriers.tcbf.onnx_graphs import TCBFGraph

    meta = {p.key: p.value for p in onnx.load(exported / "tcbf_default.onnx").metadata_props}
    example = (torch.zeros(2, 100, 40), torch.zeros(2, 2))
    blob = _export_graph(TCBFGraph(load_default()).eval(), example, ("patch", "u"), ["h"], "again", meta)
    assert blob == (exported / "tcbf_default.onnx").read_bytes()


# ------------------------------------------------------------------ agreement with the torch barrier
@pytest.mark.parametrize("learned", [False, True], ids=["analytic", "learned_dynamics"])
def test_h_matches_the_torch_barrier(exported, cases, learned):
    """|Δh| ≤ 1e-5 for h_now and h_next on every observation and 9 commands each, except where the two
    patches differ in an unknown cell: h jumps where a sample starts to interpolate an unknown cell (the
    network's mask changes), and a pose that differs by float32 rounding can land on either side."""
    tb, ob = _barriers(exported, learned)
    rng = np.random.default_rng(1)
    n = jumps = 0
    for u_nom, obs in cases:
        o1, o2 = _fresh(obs), _fresh(obs)
        assert abs(tb.h_now(o1) - ob.h_now(o2)) <= 1e-5
        U = _commands(u_nom, rng)
        poses_t, poses_o = tb.predicted_poses(o1, U), ob.predicted_poses(o2, U)
        np.testing.assert_allclose(poses_o, poses_t, atol=1e-5)
        diff = np.abs(np.asarray(tb.evaluate_next(o1, U)) - ob.evaluate_next(o2, U))
        for k in np.flatnonzero(diff > 1e-5):
            assert _mask_differs(tb, ob, obs, U[k]), (U[k], diff[k])
            jumps += 1
        n += len(U)
    assert jumps <= 0.01 * n


@pytest.mark.parametrize("learned", [False, True], ids=["analytic", "learned_dynamics"])
def test_the_exact_gradient_matches_autograd(exported, cases, learned):
    tb, ob = _barriers(exported, learned)
    rng = np.random.default_rng(2)
    errors = []
    for u_nom, obs in cases[::2]:
        U = _commands(u_nom, rng, 4)
        v1, g1 = tb.linearize_batch(_fresh(obs), U)
        v2, g2 = ob.linearize_batch(_fresh(obs), U)
        same = np.abs(v1 - v2) <= 1e-5  # rows on the same smooth piece of h
        errors += list(np.abs(g1 - g2)[same].max(axis=1) / np.maximum(1.0, np.abs(g1[same]).max(axis=1)))
    assert np.median(errors) <= 1e-5 and np.max(errors) <= 1e-3


@pytest.mark.parametrize("learned", [False, True], ids=["analytic", "learned_dynamics"])
def test_filtered_commands_match_the_torch_barrier(exported, cases, learned):
    """Same statuses; |Δu| ≤ 1e-4 on at least 95 % of the steps and ≤ 1e-3 on all (the cutting-plane
    loop can amplify float32 rounding in ill-conditioned steps: docs/deploy.md)."""
    tb, ob = _barriers(exported, learned)
    f1 = SafetyFilter([tb], *BOX, on_infeasible="slack")
    f2 = SafetyFilter([ob], *BOX, on_infeasible="slack")
    du, statuses = [], set()
    for u_nom, obs in cases:
        r1, r2 = f1.filter(u_nom, _fresh(obs)), f2.filter(u_nom, _fresh(obs))
        assert r1.status is r2.status
        statuses.add(r1.status.value)
        du.append(float(np.abs(r1.u - r2.u).max()))
    du = np.asarray(du)
    assert "projected" in statuses  # the episode exercises the QP, not only pass-through
    assert (du <= 1e-4).mean() >= 0.95 and du.max() <= 1e-3


def test_the_finite_difference_gradient_is_an_option_and_differs(exported, cases):
    """gradient="fd" works (one batch of 4 perturbed commands) but straddles the patch's unknown-cell
    switches: on this episode it is far from autograd somewhere, which is why "jvp" is the default."""
    tb, _ = _barriers(exported, False)
    fd = OnnxTCBFBarrier.from_dir(exported, learned_dynamics=False, gradient="fd")
    worst = 0.0
    for u_nom, obs in cases[:20]:
        g1, g2 = tb.linearize(_fresh(obs), u_nom).grad, fd.linearize(_fresh(obs), u_nom).grad
        assert np.isfinite(g2).all()
        worst = max(worst, float(np.abs(g1 - g2).max()))
    assert worst > 1e-2


def test_the_guard_matches_the_torch_guard_on_faulty_patches():
    guard = PatchGuard.load(Path(__file__).parents[3] / "safefilter/models/tcbf_default.guard.json")
    rng = np.random.default_rng(0)
    r, c = np.mgrid[0:100, 0:40] * 0.008
    clean = -0.06 + 0.05 * np.sin(6 * r) * np.cos(9 * c)
    clean[:, :5] = np.nan
    patches = [clean] + [apply_fault(name, clean, rng, severity=s) for name in SENSOR_FAULTS for s in (1, 3)]
    P = np.asarray(patches, dtype=np.float32)
    att = rng.normal(0, 0.3, size=(len(P), 2)).astype(np.float32)
    limits = {k: getattr(guard, k) for k in ("max_impulse", "max_plateau", "max_tilt", "height_center",
                                             "max_height", "impulse_tol", "max_clipped", "clip_edge_tol")}  # fmt: skip
    for at_pose in (True, False):
        ref = guard.flags(torch.from_numpy(P), torch.from_numpy(att), PatchSpec(), at_pose=at_pose).numpy()
        got = guard_flags(limits, P, att, PatchSpec(), at_pose=at_pose)
        np.testing.assert_array_equal(got, ref)
        assert ref.any() and not ref.all()  # the faults trip the guard, the clean patch does not


# ------------------------------------------------------------------ loading
def _copy(exported: Path, tmp_path: Path) -> Path:
    out = tmp_path / "copy"
    shutil.copytree(exported, out)
    return out


@pytest.mark.parametrize("name", [*FILES, "tcbf_default.guard.json"])
def test_a_modified_file_is_rejected(exported, tmp_path, name):
    out = _copy(exported, tmp_path)
    blob = bytearray((out / name).read_bytes())
    blob[len(blob) // 2] ^= 0x01
    (out / name).write_bytes(bytes(blob))
    with pytest.raises(FileFormatError, match="sha256"):
        OnnxTCBFBarrier.from_dir(out)


def test_a_missing_sidecar_or_wrong_shapes_are_the_library_error(exported, tmp_path):
    out = _copy(exported, tmp_path)
    (out / "tcbf_default.onnx.json").unlink()
    with pytest.raises(FileFormatError):
        OnnxNetwork.load(out / "tcbf_default.onnx")
    with pytest.raises(FileFormatError, match="one T-CBF export"):
        OnnxTCBFBarrier.from_dir(out)
    out = _copy(exported, tmp_path / "b")
    side = out / "dynamics_default.onnx.json"
    doc = json.loads(side.read_text())
    doc["inputs"][0]["shape"] = ["batch", 100, 39]
    side.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match="differ from the sidecar"):
        OnnxNetwork.load(side)
    ob = OnnxTCBFBarrier.from_dir(exported)
    obs = TerrainObservation(np.zeros(6), HeightMap(np.zeros((50, 50)), 0.02), dt=0.1)
    with pytest.raises(InputError):
        ob.evaluate_next(obs, np.zeros(3))
    with pytest.raises(InputError, match="0.1 s"):
        ob.h_now(TerrainObservation(np.zeros(6), HeightMap(np.zeros((50, 50)), 0.02), dt=0.05))


def test_without_the_extra_the_error_names_it(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "onnx", None)
    with pytest.raises(ConfigError, match=r"safefilter\[onnx\]"):
        export_onnx(tmp_path)
    assert main(["export", "--onnx", str(tmp_path)]) == 1
    assert "safefilter[onnx]" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    with pytest.raises(ConfigError, match=r"safefilter\[onnx\]"):
        OnnxNetwork.load(tmp_path / "x.onnx")


# ------------------------------------------------------------------ torch-free
def _torch_calls(fn) -> list[str]:
    """Python and C functions of the torch package called while ``fn()`` runs."""
    root = str(Path(torch.__file__).parent)
    hits: list[str] = []

    def hook(frame, event, arg):
        if event == "call" and frame.f_code.co_filename.startswith(root):
            hits.append(frame.f_code.co_name)
        elif event == "c_call" and str(getattr(arg, "__module__", None) or "").startswith("torch"):
            hits.append(repr(arg))

    sys.setprofile(hook)
    try:
        fn()
    finally:
        sys.setprofile(None)
    return hits


@pytest.mark.parametrize("learned", [False, True], ids=["analytic", "learned_dynamics"])
def test_no_torch_code_runs_when_the_onnx_barrier_filters(exported, cases, learned):
    """The package imports torch (safefilter/__init__.py and the barrier contract in barriers/base.py do),
    so a torch-blocked import is not possible; what is checked: not one torch function is called while a
    SafetyFilter with the ONNX barrier filters fresh observations (the torch barrier's own calls show the
    check sees them)."""
    tb, ob = _barriers(exported, learned)
    for barrier, expect_torch in ((ob, False), (tb, True)):
        flt = SafetyFilter([barrier], *BOX, on_infeasible="slack")
        obs = [(u, _fresh(o)) for u, o in cases[:5]]
        hits = _torch_calls(lambda: [flt.filter(u, o) for u, o in obs])  # noqa: B023
        assert bool(hits) is expect_torch, hits[:5]


def test_the_deploy_modules_import_no_torch():
    here = Path(__file__).parents[3] / "safefilter/barriers/tcbf"
    for name in ("onnx_barrier", "onnx_io", "onnx_geometry", "onnx_kinematics"):
        tree = ast.parse((here / f"{name}.py").read_text())
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                assert not any(m == "torch" or m.startswith("torch.") for m in mods), (name, mods)
                for m in mods:  # safefilter modules on the deploy path that do not pull torch in themselves
                    if m.startswith("safefilter."):
                        assert m in {
                            "safefilter.barriers.base", "safefilter.barriers.linearization",
                            "safefilter.barriers.observation", "safefilter.errors", "safefilter.fileio",
                            "safefilter.robot", "safefilter.terrain.heightmap", "safefilter.terrain.patches",
                        } or m.startswith("safefilter.barriers.tcbf.onnx_"), (name, m)  # fmt: skip


# ------------------------------------------------------------------ the forward-mode rules
@pytest.mark.parametrize(
    "config",
    [
        TCBFConfig(),
        TCBFConfig(head="concat", activation="tanh", attitude_inputs=True, output_offset=0.1),
        TCBFConfig(activation="elu", conservative_unknown=False),
        TCBFConfig(activation="softplus", attitude_inputs=True),
        TCBFConfig(activation="relu", head="concat"),
    ],
    ids=["default", "concat-tanh-attitude", "elu-plain", "softplus-attitude", "relu-concat"],
)
def test_the_tcbf_forward_mode_equals_autograd_in_float64(config):
    torch.manual_seed(0)
    model = TCBF(config).double().requires_grad_(False)
    B = 4
    patch = -0.06 + 0.08 * torch.randn(B, 100, 40, dtype=torch.float64)
    patch[::2, 10:20, 3:9] = float("nan")
    u, att = torch.randn(B, 2, dtype=torch.float64), 0.3 * torch.randn(B, 2, dtype=torch.float64)
    pdot = torch.where(torch.isnan(patch)[:, None], 0.0, torch.randn(B, 2, 100, 40, dtype=torch.float64))
    adot = torch.randn(B, 2, 2, dtype=torch.float64)
    args = (patch, u, att, pdot, adot) if config.attitude_inputs else (patch, u, pdot)
    h, h_dot = TCBFJVP(model)(*args)
    p, uu, a = patch.clone().requires_grad_(True), u.clone().requires_grad_(True), att.clone().requires_grad_(True)
    ref = model(p, uu, a if config.attitude_inputs else None)
    gp, gu, ga = torch.autograd.grad(ref.sum(), (p, uu, a), allow_unused=True)
    expected = gu + (torch.nan_to_num(gp)[:, None] * pdot).sum((2, 3))
    if config.attitude_inputs:
        expected = expected + (ga[:, None, :] * adot).sum(-1)
    torch.testing.assert_close(h, ref, rtol=0, atol=1e-12)
    torch.testing.assert_close(h_dot, expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("limit", ["clamp", "soft"])
def test_the_numpy_kinematics_and_its_derivative_equal_torch(limit):
    """Kinematics.step / step_dot (NumPy, float32) against KinodynamicModel and autograd, commands at and
    beyond the speed and steering limits included."""
    from safefilter.barriers.tcbf.onnx_geometry import MapGrid
    from safefilter.barriers.tcbf.onnx_kinematics import Kinematics
    from safefilter.dynamics import HeightField, KinodynamicModel

    rng = np.random.default_rng(3)
    x = np.arange(120) * 0.008
    h = 0.05 * np.sin(7 * x)[:, None] * np.cos(5 * x)[None, :]
    h[:, 90:] = np.nan
    hm = HeightMap(h, 0.008)
    state = np.array([0.48, 0.45, 0.06, 0.02, -0.05, 0.3], dtype=np.float32)
    U = np.concatenate([rng.uniform((-1.0, -2.0), (2.5, 2.0), size=(30, 2)), [[0.0, 0.4], [2.5, 0.0], [1.0, 1.9]]])
    U = U.astype(np.float32)
    kin = KinodynamicModel(limit=limit)
    ut = torch.from_numpy(U).requires_grad_(True)
    ref = kin.next_pose(torch.from_numpy(state)[None].expand(len(U), 6), ut, HeightField(hm), 0.1)
    J = torch.stack([torch.autograd.grad(ref[:, j].sum(), ut, retain_graph=True)[0] for j in range(6)], dim=1)
    nxt, dot = Kinematics(limit=limit).step_dot(state[None], U, MapGrid(hm), 0.1)
    np.testing.assert_allclose(nxt, ref.detach().numpy(), atol=1e-5)
    np.testing.assert_allclose(np.swapaxes(dot, 1, 2), J.numpy(), atol=1e-4, rtol=1e-4)


def test_the_dynamics_forward_mode_equals_autograd_in_float64():
    model = load_default_dynamics()
    model.net.double()
    B = 6
    torch.manual_seed(1)
    patch = -0.06 + 0.05 * torch.randn(B, 100, 40, dtype=torch.float64)
    patch[::2, 10:20, 3:9] = float("nan")
    u = torch.tensor([[0.0, 0.5], [1.0, 0.0], [2.5, 2.0], [-1.0, -0.3], [0.6, -1.8], [0.3, 0.2]], dtype=torch.float64)
    rp = 0.2 * torch.randn(B, 2, dtype=torch.float64)  # the limits are active in rows 0, 2, 3, 4
    delta, delta_dot = DynJVP(model)(patch, rp, u)
    uu = u.clone().requires_grad_(True)
    ref = model.predict(patch, rp, uu)
    J = torch.stack([torch.autograd.grad(ref[:, j].sum(), uu, retain_graph=True)[0] for j in range(6)], dim=1)
    torch.testing.assert_close(delta, ref.detach(), rtol=0, atol=1e-12)
    torch.testing.assert_close(delta_dot, J, rtol=1e-9, atol=1e-12)
