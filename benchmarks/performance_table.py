"""The performance table of docs/benchmarks.md, measured and written by this script (never typed by hand).

Runs the filter-latency cases of ``benchmarks/filter_latency.py`` that the targets of
the filter-step issue name — each against a reference measured in the same run — and
writes ``benchmarks/results/performance/latest.md`` (the table, the machine, the date,
the command) and the table between the ``<!-- performance-table -->`` markers of
docs/benchmarks.md. Every figure is machine-dependent; the ratios are what carries
across machines.

Run ``python benchmarks/performance_table.py [--n-iter N] [--no-docs] [--keep-tcbf]`` (a few
minutes on one core; ``--n-iter 1000`` for a quick look). ``--keep-tcbf`` measures every row but
the T-CBF ones, which it copies from the table it replaces (the header then gives their date).
"""

from __future__ import annotations

import argparse
import platform
import re
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import filter_latency as fl  # noqa: E402  (the benchmark module next to this script)

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "performance" / "latest.md"
DOCS = ROOT / "docs" / "benchmarks.md"
START, END = "<!-- performance-table:start -->", "<!-- performance-table:end -->"


TCBF_ROWS = ("| `filter()`, shipped T-CBF", "| `filter()`, the same with its input guard")


def kept_tcbf_row(path: Path = OUT) -> tuple[str, str]:
    """The T-CBF rows of the table in ``path`` (one text) and the date they were measured (``--keep-tcbf``)."""
    text = path.read_text() if path.exists() else ""
    rows = [line for line in text.splitlines() if line.startswith(TCBF_ROWS)]
    date = re.search(r" on (\d{4}-\d{2}-\d{2}),", text)
    if not rows or date is None:
        raise SystemExit(f"--keep-tcbf: no T-CBF row (and date) in {path}; run without --keep-tcbf")
    return "\n".join(rows), date.group(1)


def rows(n_iter: int, seed: int, *, tcbf: bool = True) -> list[tuple[str, float, str, float | None, str]]:
    """(what, median µs, reference, ratio to it, target) per row (the T-CBF row only with ``tcbf``)."""
    cases = fl.projected_cases(seed)
    ca = fl.bench_control_affine(n_iter, seed)
    an = fl.bench_analytic(cases, n_iter)
    ag = fl.bench_autograd(cases, n_iter)
    ba = fl.bench_batch(cases, reps=max(20, n_iter // 100), seed=seed)
    qp = ca["qp"][0]
    out = [
        ("closed-form QP alone, 2 variables, 1 row", qp, "—", None, "—"),
        ("`filter()`, analytic barrier with its own gradient, projecting", an["projected"][0],
         f"the QP alone ({qp:.1f} µs)", an["projected"][0] / qp, "≤ 15 µs"),
        ("`filter()`, analytic barrier, passing (no QP)", an["passed"][0], "—", None, "—"),
        ("`filter()`, the same barrier through autograd (`FunctionBarrier`)", ag["filter"][0],
         f"its h_next fwd + bwd + fwd ({ag['reference'][0]:.0f} µs)", ag["filter"][0] / ag["reference"][0],
         "≤ 100 µs"),
        ("`filter()`, `ControlAffineBarrier` with `grad_h`, projecting", ca["grad_h_projected"][0],
         f"the QP alone ({qp:.1f} µs)", ca["grad_h_projected"][0] / qp, "≤ 20 µs"),
        ("`filter()`, `ControlAffineBarrier` by autograd, projecting", ca["autograd_projected"][0],
         f"h fwd + bwd ({ca['h_fwd_bwd'][0]:.0f} µs)", ca["autograd_projected"][0] / ca["h_fwd_bwd"][0], "≤ 80 µs"),
        ("`filter_batch()`, 1024 commands, per command", ba["total"][0],
         f"its QP part ({ba['qp'][0]:.2f} µs)", ba["total"][0] / ba["qp"][0], "≤ 1 µs"),
    ]
    if tcbf:
        tc = fl.bench_tcbf(fl.tcbf_episode_cases(seed=seed), reps=max(1, n_iter // 2000))
        net = tc["net_fwd_bwd"][0]
        h_now_next = tc["passes"][True]
        out.append(
            (f"`filter()`, shipped T-CBF, fresh observations of two MPPI drives (h_next {h_now_next[0]:.2f}, "
             f"backward {h_now_next[1]:.2f} per call)", tc["reuse"][0],
             f"the network's fwd + bwd at batch 1 ({net:.0f} µs)", tc["reuse"][0] / net, "≤ 2000 µs and ≤ 2.5×")
        )
        out.append(
            ("`filter()`, the same with its input guard (`TCBFBarrier.from_file()`, as the benchmarks run it)",
             tc["guard_numpy"][0], f"the network's fwd + bwd at batch 1 ({net:.0f} µs)", tc["guard_numpy"][0] / net,
             "≤ 2000 µs and ≤ 2.5×")
        )
    return out


def table(data: list[tuple[str, float, str, float | None, str]], n_iter: int, kept: tuple[str, str] | None = None) -> str:
    """The markdown table; ``kept``: the T-CBF rows (and their date) copied from an earlier run."""
    flag = " --keep-tcbf" if kept else ""
    also = f"; the T-CBF rows are kept from the run of {kept[1]}" if kept else ""
    head = [
        f"Measured by `python benchmarks/performance_table.py --n-iter {n_iter}{flag}` on "
        f"{time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, {torch.get_num_threads()} "
        f"torch thread, torch {torch.__version__} (machine-dependent: the ratios, each against a reference "
        f"measured in the same run, carry across machines; the targets are the filter-step issue's{also}).",
        "",
        "| what | median | reference (same run) | ratio | target |",
        "|---|---|---|---|---|",
    ]
    for what, med, ref, ratio, target in data:
        r = "—" if ratio is None else f"{ratio:.2f}×"
        m = f"{med / 1000:.2f} ms" if med >= 1000 else f"{med:.2f} µs" if med < 10 else f"{med:.0f} µs"
        head.append(f"| {what} | {m} | {ref} | {r} | {target} |")
    if kept:
        head.append(kept[0])
    return "\n".join(head)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-iter", type=int, default=4000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-docs", action="store_true", help="write only benchmarks/results/performance/latest.md")
    p.add_argument("--keep-tcbf", action="store_true", help="copy the T-CBF row from the current table")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    kept = kept_tcbf_row() if a.keep_tcbf else None
    text = table(rows(a.n_iter, a.seed, tcbf=kept is None), a.n_iter, kept)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text("# Filter performance (generated)\n\n" + text + "\n")
    if not a.no_docs:
        doc = DOCS.read_text()
        if START not in doc or END not in doc:
            raise SystemExit(f"{DOCS} lacks the {START} … {END} markers")
        before, rest = doc.split(START, 1)
        _, after = rest.split(END, 1)
        DOCS.write_text(before + START + "\n" + text + "\n" + END + after)
    print(text)


if __name__ == "__main__":
    main()
