"""Unknown cells: can a patch tell a sensor's holes from occlusion, and what a pessimistic fill buys.

The sensor-fault suite (``benchmarks/sensor_faults.py``) finds that holes (discs of unknown cells,
:mod:`safefilter.terrain.faults`) make about a tenth of the patches look *safer* than their clean
version, and the input guard does not flag them. This script measures, on the same committed branch
logs and the shipped model's held-out testbeds, two questions behind that row:

1. **Can the patch's content tell a hole from occlusion?** An *enclosed* unknown cell has known cells
   on both sides along its row and along its column (not a strip at the patch's edge). The local map
   leaves such cells where a rock shadows the ground behind it from the camera. The share of enclosed
   cells is computed on training-testbed patches (its 0.999 quantile would be the guard's limit, as
   for the guard's other statistics) and on held-out patches with and without holes.
2. **What would a pessimistic fill buy?** The network's ``conservative_unknown`` pass fills unknown
   cells with level ground (``ground_fill``); a hole in a rock then reads as level ground. A further
   pass fills each unknown cell with the highest known height within ``k`` cells (a ``k``-step 3 × 3
   max dilation of the known cells; cells out of reach at ``ground_fill``) and the barrier would take
   the least of the passes. For each ``k``: false-safe and false alarms on clean patches, false-safe
   on holed patches, and holed patches safer than their clean version (both with the fill). Beside
   it, the output offset that gives the plain model the same clean false-safe rate, and the false
   alarms that offset costs: the fill is better than a lower threshold only where it costs fewer.

Run ``python benchmarks/unknown_cells.py [--model M.json]``; it writes
``benchmarks/results/sensor_faults/unknown_cells.{md,json}``. Deterministic for a given data and
seed; a few minutes on one core, most of it rebuilding patches.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from sensor_faults import DEFAULT_DATA, OUT, ROOT, _h, held_out_samples

from safefilter.barriers.tcbf import load_model
from safefilter.barriers.tcbf.io import default_model_path
from safefilter.terrain.faults import apply_fault

DILATIONS = (3, 6, 12, 30)


def enclosed_share(patches: np.ndarray) -> np.ndarray:
    """(B,) share of cells that are unknown with known cells left and right in their row and above and
    below in their column."""
    known = ~np.isnan(patches)

    def seen_before(k: np.ndarray, axis: int) -> np.ndarray:
        return np.maximum.accumulate(k, axis=axis)

    def seen_after(k: np.ndarray, axis: int) -> np.ndarray:
        return np.flip(np.maximum.accumulate(np.flip(k, axis), axis=axis), axis)

    enc = ~known
    for axis in (1, 2):
        enc &= seen_before(known, axis) & seen_after(known, axis)
    return enc.mean(axis=(1, 2))


def dilation_fill(patches: np.ndarray, k: int, ground_fill: float) -> np.ndarray:
    """Unknown cells filled with the highest known height within k cells (Chebyshev), else ground_fill."""
    t = torch.as_tensor(patches, dtype=torch.float32)[:, None]
    known = ~torch.isnan(t)
    low = torch.tensor(-1e9, dtype=torch.float32)
    x = torch.where(known, t, low)
    for _ in range(k):
        x = torch.where(known, x, F.max_pool2d(x, 3, 1, 1))
    x = torch.where(x < -1e8, torch.tensor(ground_fill, dtype=torch.float32), x)
    return x[:, 0].numpy().astype(np.float64)


def offset_for(h: np.ndarray, lab: np.ndarray, false_safe: float) -> float:
    """The smallest output offset c ≥ 0 for which the share of unsafe samples with h − c ≥ 0 is at most
    ``false_safe``."""
    hu = np.sort(h[lab])
    n_allowed = int(np.floor(false_safe * hu.size + 1e-9))  # unsafe samples that may stay at h - c >= 0
    if n_allowed >= hu.size:
        return 0.0
    c = float(hu[hu.size - n_allowed - 1])  # the largest unsafe h that must fall below 0
    return max(0.0, float(np.nextafter(c, np.inf)))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, default=default_model_path())
    p.add_argument("--data", nargs="+", default=DEFAULT_DATA, help="branch logs (files or folders)")
    p.add_argument("--calibration", type=int, default=20000, help="training patches for the statistic's quantile")
    p.add_argument("--eval", type=int, default=4000, help="held-out samples (every unsafe one, then safe ones)")
    p.add_argument("--quantile", type=float, default=0.999)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1, help="processes rebuilding the patches")
    p.add_argument("--out", type=Path, default=OUT)
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rng = np.random.default_rng(a.seed)
    model = load_model(a.model)
    fill = float(model.config.ground_fill)
    ds, held, cal, rows = held_out_samples(
        a.model, a.data, calibration=a.calibration, n_eval=a.eval, rng=rng, workers=a.workers
    )
    train_patches = ds.patch_t[cal].astype(np.float64)
    lab = ds.label_unsafe[rows]
    u, att = ds.u_t[rows], ds.state_t[rows, 3:5]
    clean = ds.patch_t[rows].astype(np.float64)
    holed = np.stack([apply_fault("holes", c.copy(), rng, severity=3) for c in clean])

    # 1. the enclosed-unknown statistic
    s_train = enclosed_share(train_patches)
    limit = float(np.quantile(s_train, a.quantile))
    s_clean, s_holed = enclosed_share(clean), enclosed_share(holed)
    enclosed = {
        "train_any_unknown": float(np.isnan(train_patches).any(axis=(1, 2)).mean()),
        "train_enclosed": float((s_train > 0).mean()),
        "train_quantile": limit,
        "train_max": float(s_train.max()),
        "held_clean_flagged": float((s_clean > limit).mean()),
        "held_holed_flagged": float((s_holed > limit).mean()),
        "held_holed_enclosed": float((s_holed > 0).mean()),
    }

    # 2. fills
    h_clean, h_holed = _h(model, clean, u, att), _h(model, holed, u, att)

    def scores(hc: np.ndarray, hh: np.ndarray) -> dict:
        return {
            "clean_false_safe": float((hc[lab] >= 0).mean()),
            "clean_false_alarm": float((hc[~lab] < 0).mean()),
            "holes_false_safe": float((hh[lab] >= 0).mean()),
            "holes_safer_than_clean": float((hh > hc + 0.01).mean()),
        }

    fills = {"0": scores(h_clean, h_holed)}
    for k in DILATIONS:
        hc = np.minimum(h_clean, _h(model, dilation_fill(clean, k, fill), u, att))
        hh = np.minimum(h_holed, _h(model, dilation_fill(holed, k, fill), u, att))
        row = scores(hc, hh)
        c = offset_for(h_clean, lab, row["clean_false_safe"])
        row["offset_same_false_safe"] = c
        row["offset_false_alarm"] = float((h_clean[~lab] - c < 0).mean())
        fills[str(k)] = row
        print(f"k={k}: {row}")

    result = {
        "model": str(a.model.relative_to(ROOT)) if a.model.is_relative_to(ROOT) else str(a.model),
        "n": int(lab.size),
        "n_unsafe": int(lab.sum()),
        "held_out_testbeds": len(held),
        "quantile": a.quantile,
        "enclosed": enclosed,
        "fills": fills,
        "command": "python benchmarks/unknown_cells.py",
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "unknown_cells.json").write_text(json.dumps(result, indent=2) + "\n")
    e = enclosed
    lines = [
        "# Unknown cells: holes against occlusion, and a pessimistic fill",
        "",
        f"`python benchmarks/unknown_cells.py` — model `{result['model']}`; {len(cal)} training-testbed patches; "
        f"{lab.size} held-out samples ({int(lab.sum())} unsafe) on {len(held)} held-out testbeds; holes at "
        "severity 3 (four discs of radius 3–10 cells).",
        "",
        "## 1. Enclosed unknown cells (known on both sides along the row and along the column)",
        "",
        "| patches | with unknown cells | with enclosed unknown cells | over the limit |",
        "|---|---|---|---|",
        f"| training testbeds | {e['train_any_unknown']:.1%} | {e['train_enclosed']:.1%} | — "
        f"(limit: quantile {a.quantile} = {e['train_quantile']:.1%} of the cells; max {e['train_max']:.1%}) |",
        f"| held out, clean | — | {(s_clean > 0).mean():.1%} | {e['held_clean_flagged']:.1%} |",
        f"| held out, holes | — | {e['held_holed_enclosed']:.1%} | {e['held_holed_flagged']:.1%} |",
        "",
        "The local map's own unknown cells (ground a rock hides from the camera) are enclosed in "
        f"{e['train_enclosed']:.0%} of the training patches, so a limit that keeps clean patches unflagged lets "
        f"{1 - e['held_holed_flagged']:.0%} of the holed ones through: a patch's content does not tell a sensor's "
        "hole from occlusion.",
        "",
        "## 2. A pessimistic fill: unknown cells at the highest known height within k cells",
        "",
        "| k | clean: false-safe | clean: false alarms | holes: false-safe | holes: safer than clean | "
        "offset for the same clean false-safe | its false alarms |",
        "|---|---|---|---|---|---|---|",
    ]
    for k, r in fills.items():
        off = f"{r['offset_same_false_safe']:.3f}" if "offset_same_false_safe" in r else "—"
        fa = f"{r['offset_false_alarm']:.1%}" if "offset_false_alarm" in r else "—"
        name = "0 (shipped: level-ground fill only)" if k == "0" else k
        lines.append(
            f"| {name} | {r['clean_false_safe']:.1%} | {r['clean_false_alarm']:.1%} | {r['holes_false_safe']:.1%} | "
            f"{r['holes_safer_than_clean']:.1%} | {off} | {fa} |"
        )
    lines += [
        "",
        "False-safe: share of the unsafe samples called safe (h ≥ 0); false alarms: share of the safe samples "
        "called unsafe; safer than clean: holed h above the clean h by more than 0.01, each with the same fill. "
        "The fill costs one more network pass on every patch with unknown cells.",
    ]
    (a.out / "unknown_cells.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
