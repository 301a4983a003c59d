"""Sensor faults: how the T-CBF answers faulted patches, without and with its input guard.

Samples are rebuilt from committed branch logs (``datasets/tcbf_v2/``). The guard
(:class:`~safefilter.barriers.tcbf.guard.PatchGuard`) is calibrated on patches of the
*training* testbeds (those not in the model's held-out list); every figure is measured
on the model's *held-out* testbeds. For each fault of
:data:`~safefilter.terrain.faults.SENSOR_FAULTS` (severity 3, the strongest) and for a
stale map (the patch of the same drive 0.3–0.8 s earlier), over the held-out samples:

* **false-safe**: share of the truly unsafe samples (the label of the clean world) that
  the model calls safe (h ≥ 0) on the faulted patch — target ≤ 5 %;
* **safer than clean**: share of all samples whose faulted h is above the clean h
  (by more than 0.01) — a fault should never make a patch look safer;
* **flagged**: share the guard marks (their h becomes ≤ −unsafe_value).

The stale map is scored twice: as a patch alone, and with the observation carrying the map's
true age (0.3–0.8 s), which the guard's ``max_map_age`` (``--max-map-age``, 0.25 s) checks.
The shifted map (``shift_xy``, a localization jump) likewise: as a patch alone, and with the
observation carrying the jump of the pose that placed it
(:func:`~safefilter.terrain.faults.shift_cells` × the patch resolution), which the guard's
``max_pose_jump`` (``--max-pose-jump``, 5 cm) checks.

Clean patches are reported the same way (the guard's false alarms), and the probe of
the issue: level ground plus uniform ±25 cm noise per cell.

Run ``python benchmarks/sensor_faults.py [--model M.json] [--save-guard]``; it writes
``benchmarks/results/sensor_faults/{results.md,results.json,false_safe.png}``
(``--save-guard``: the calibrated guard beside the model, ``<model>.guard.json``).
Deterministic for a given data and seed (the patches do not depend on ``--workers``); a few
minutes on one core, most of it rebuilding patches.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np
import torch

from safefilter.barriers.tcbf import load_model
from safefilter.barriers.tcbf.barrier import guard_path
from safefilter.barriers.tcbf.guard import PatchGuard
from safefilter.barriers.tcbf.io import default_model_path
from safefilter.data.counterfactual import build_dataset, load_logs
from safefilter.terrain.faults import SENSOR_FAULTS, apply_fault, shift_cells
from safefilter.terrain.patches import PatchSpec

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = [
    *(f"datasets/tcbf_v2/train_rocks/chunk_{i:06d}.npz" for i in range(0, 55, 6)),
    # the natural chunks that existed when the guard was calibrated and this record made (chunks 5-39 came later)
    *(f"datasets/tcbf_v2/train_natural/chunk_{i:06d}.npz" for i in range(5)),
]
OUT = ROOT / "benchmarks" / "results" / "sensor_faults"


def _h(model, patches: np.ndarray, u: np.ndarray, att: np.ndarray, batch: int = 512) -> np.ndarray:
    dtype = model.features.weight.dtype
    out = []
    with torch.no_grad():
        for i in range(0, len(patches), batch):
            out.append(
                model(
                    torch.as_tensor(patches[i : i + batch], dtype=dtype),
                    torch.as_tensor(u[i : i + batch], dtype=dtype),
                    torch.as_tensor(att[i : i + batch], dtype=dtype),
                ).numpy()
            )
    return np.concatenate(out).astype(np.float64)


def _flags(guard: PatchGuard, patches: np.ndarray, att: np.ndarray, batch: int = 512) -> np.ndarray:
    out = []
    for i in range(0, len(patches), batch):
        p = torch.as_tensor(patches[i : i + batch], dtype=torch.float64)
        out.append(guard.flags(p, torch.as_tensor(att[i : i + batch])).numpy())
    return np.concatenate(out)


def _stale(ds, rows: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """For each held-out row, the patch of the same drive 3–8 steps earlier (rows without one are dropped)."""
    keep, src = [], []
    by_drive: dict[int, np.ndarray] = {}
    for d in np.unique(ds.drive_id[rows]):
        by_drive[int(d)] = np.flatnonzero(ds.drive_id == d)
    for r in rows:
        cand = by_drive[int(ds.drive_id[r])]
        age = ds.step[r] - ds.step[cand]
        ok = cand[(age >= 3) & (age <= 8)]
        if ok.size:
            keep.append(r)
            src.append(int(rng.choice(ok)))
    return np.array(keep, dtype=np.int64), np.array(src, dtype=np.int64)


def held_out_samples(
    model_path: Path, data: list[str], *, calibration: int, n_eval: int, rng: np.random.Generator, workers: int = 1
):
    """The samples both benchmarks score: the dataset rebuilt from ``data``, the model's held-out testbeds,
    ``calibration`` rows drawn from its training testbeds, and the evaluation rows (every held-out unsafe
    sample, then safe ones up to ``n_eval``, sorted), drawn from ``rng`` in that order.

    Returns (dataset, held-out testbed ids, calibration rows, evaluation rows).
    """
    metrics = json.loads(model_path.with_name(model_path.name.replace(".json", ".metrics.json")).read_text())
    held = set(int(t) for t in metrics["metrics"]["split"]["held_out_testbeds"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # legacy terrain digests (see safefilter.data.counterfactual)
        ds = build_dataset(load_logs([ROOT / d for d in data]), workers=workers, progress=True)
    is_held = np.isin(ds.testbed_id, list(held))
    train_rows = np.flatnonzero(~is_held)
    cal = rng.choice(train_rows, min(calibration, train_rows.size), replace=False)
    held_rows = np.flatnonzero(is_held)
    unsafe = held_rows[ds.label_unsafe[held_rows]]
    safe = held_rows[~ds.label_unsafe[held_rows]]
    n_safe = max(0, min(safe.size, n_eval - unsafe.size))
    rows = np.sort(np.concatenate([unsafe, rng.choice(safe, n_safe, replace=False)]))
    return ds, held, cal, rows


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, default=default_model_path())
    p.add_argument("--data", nargs="+", default=DEFAULT_DATA, help="branch logs (files or folders)")
    p.add_argument("--calibration", type=int, default=20000, help="training patches the guard is fitted on")
    p.add_argument("--eval", type=int, default=4000, help="held-out samples (every unsafe one, then safe ones)")
    p.add_argument("--quantile", type=float, default=0.999)
    p.add_argument("--max-map-age", type=float, default=0.25, help="[s] the guard's map-age limit (2.5 control periods)")
    p.add_argument(
        "--max-pose-jump", type=float, default=0.05, help="[m] the guard's pose-jump limit (about 6 patch cells)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="processes rebuilding the patches")
    p.add_argument("--save-guard", action="store_true", help="write the guard beside the model")
    p.add_argument("--out", type=Path, default=OUT)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rng = np.random.default_rng(a.seed)

    model = load_model(a.model)
    ds, held, cal, rows = held_out_samples(
        a.model, a.data, calibration=a.calibration, n_eval=a.eval, rng=rng, workers=a.workers
    )
    guard = PatchGuard.fit(
        ds.patch_t[cal].astype(np.float64),
        ds.state_t[cal, 3:5],
        quantile=a.quantile,
        max_map_age=a.max_map_age,
        max_pose_jump=a.max_pose_jump,
        provenance={
            "command": "python benchmarks/sensor_faults.py" + (" --save-guard" if a.save_guard else ""),
            "data": [str(d) for d in a.data],
            "calibration_testbeds": "training testbeds of the model's split (not held out)",
            "seed": a.seed,
        },
    )
    label = ds.label_unsafe[rows]
    u, att = ds.u_t[rows], ds.state_t[rows, 3:5]
    clean = ds.patch_t[rows].astype(np.float64)
    h_clean = _h(model, clean, u, att)
    unsafe_value = guard.unsafe_value

    def score(patches: np.ndarray, lab: np.ndarray, hc: np.ndarray, uu, aa, map_age=None, pose_jump=None) -> dict:
        h = _h(model, patches, uu, aa)
        flag = _flags(guard, patches, aa)
        if map_age is not None:  # the observation carries the map's age
            flag = flag | np.array([guard.stale(t) for t in map_age])
        if pose_jump is not None:  # the observation carries the jump of the pose that placed the map
            flag = flag | np.array([guard.jumped(d) for d in pose_jump])
        hg = np.where(flag, np.minimum(h, -unsafe_value), h)
        n_u = int(lab.sum())
        return {
            "n": int(lab.size),
            "n_unsafe": n_u,
            "false_safe": float((h[lab] >= 0).mean()) if n_u else float("nan"),
            "false_safe_guarded": float((hg[lab] >= 0).mean()) if n_u else float("nan"),
            "safer_than_clean": float((h > hc + 0.01).mean()),
            "safer_than_clean_guarded": float((hg > hc + 0.01).mean()),
            "flagged": float(flag.mean()),
        }

    table = {"clean": score(clean, label, h_clean, u, att)}
    for name in SENSOR_FAULTS:
        faulted = np.stack([apply_fault(name, c, rng, severity=3) for c in clean])
        table[name] = score(faulted, label, h_clean, u, att)
        if name == "shift_xy":
            jump = float(np.hypot(*shift_cells(3, clean.shape[1:]))) * PatchSpec().resolution
            table["shift_xy, jump known"] = score(
                faulted, label, h_clean, u, att, pose_jump=np.full(len(faulted), jump)
            )
    keep, src = _stale(ds, rows, rng)
    idx = np.searchsorted(rows, keep)
    age = (ds.step[keep] - ds.step[src]) * ds.metadata.control_dt
    stale_patches = ds.patch_t[src].astype(np.float64)
    table["stale"] = score(stale_patches, label[idx], h_clean[idx], u[idx], att[idx])
    table["stale, age known"] = score(stale_patches, label[idx], h_clean[idx], u[idx], att[idx], map_age=age)

    level = np.full((1, *clean.shape[1:]), float(model.config.ground_fill))
    speckled = apply_fault("speckle", level[0], np.random.default_rng(a.seed), severity=3)[None]
    zero = np.zeros((1, 2))
    probe = {
        "level_h": float(_h(model, level, np.array([[0.5, 0.0]]), zero)[0]),
        "speckled_h": float(_h(model, speckled, np.array([[0.5, 0.0]]), zero)[0]),
        "speckled_flagged": bool(_flags(guard, speckled, zero)[0]),
    }
    suite = [k for k in table if k != "clean"]
    worst = max(table[k]["false_safe_guarded"] for k in suite)
    # a stale or shifted map looks like real terrain: only the observation's record (map age, pose jump) tells
    needs_record = ("stale", "shift_xy")
    worst_seen = max(table[k]["false_safe_guarded"] for k in suite if k not in needs_record)
    result = {
        "model": str(a.model.relative_to(ROOT)) if a.model.is_relative_to(ROOT) else str(a.model),
        "guard": guard.to_dict(),
        "table": table,
        "probe": probe,
        "worst_false_safe_guarded": worst,
        "worst_false_safe_guarded_with_records": worst_seen,
        "command": "python benchmarks/sensor_faults.py",
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# Sensor faults: T-CBF without and with its input guard",
        "",
        f"`python benchmarks/sensor_faults.py` — model `{result['model']}`; guard calibrated on "
        f"{guard.provenance['n_patches']} training-testbed patches (quantile {a.quantile}); "
        f"{len(rows)} held-out samples ({int(label.sum())} unsafe) on {len(held)} held-out testbeds; severity 3.",
        "",
        "| input | n | unsafe | false-safe | false-safe, guarded | safer than clean | guarded | flagged |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k, r in table.items():
        lines.append(
            f"| {k} | {r['n']} | {r['n_unsafe']} | {r['false_safe']:.1%} | {r['false_safe_guarded']:.1%} | "
            f"{r['safer_than_clean']:.1%} | {r['safer_than_clean_guarded']:.1%} | {r['flagged']:.1%} |"
        )
    lines += [
        "",
        f"Probe: level ground h = {probe['level_h']:+.3f}; with ±25 cm speckle h = {probe['speckled_h']:+.3f} "
        f"unguarded, flagged by the guard: {probe['speckled_flagged']}.",
        f"Worst false-safe with the guard over the suite: {worst:.1%} (target ≤ 5 %); over the suite when the "
        f"observation carries the map's age and the pose jump (rows 'stale' and 'shift_xy' replaced by their "
        f"'known' rows): {worst_seen:.1%}.",
        "",
        "Guard limits: " + ", ".join(f"{k} {v:.4g}" for k, v in guard.to_dict().items() if isinstance(v, float)),
        "",
        f"Quantile {a.quantile} of each statistic over the calibration patches (a limit is the larger of it "
        "and its physical floor): "
        + ", ".join(
            f"{k} {v:.4g} (floor {guard.provenance['floors']['max_' + k]:.4g})"
            for k, v in guard.provenance["statistic_quantiles"].items()
        )
        + ".",
    ]
    (a.out / "results.md").write_text("\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 3.5))
    names = list(table)
    x = np.arange(len(names))
    ax.bar(x - 0.2, [table[k]["false_safe"] for k in names], 0.4, label="model alone")
    ax.bar(x + 0.2, [table[k]["false_safe_guarded"] for k in names], 0.4, label="with guard")
    ax.axhline(0.05, color="k", lw=0.8, ls="--", label="target 5 %")
    ax.set_xticks(x, names, rotation=30)
    ax.set_ylabel("false-safe (unsafe called safe)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(a.out / "false_safe.png", dpi=120)
    if a.save_guard:
        print("guard written to", guard.save(guard_path(a.model)))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
