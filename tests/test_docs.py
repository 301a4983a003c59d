"""The code in the documentation runs and does what the text says.

* Every ```python block of docs/extending.md is executed on its own, in a fresh
  namespace; each carries its own ``assert`` lines (like a doctest). A block
  preceded by a ``<!-- no-test -->`` line is skipped.
* The README's "Filter a command in ten lines" example is executed and its
  result compared with the values its last comment line promises.
* The README keeps what CI and users rely on: the demo and test commands
  between their markers, and local links that resolve.

Blocks that register a solver, a planner or a policy would leak into the other
tests; every registry is restored after each block.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
EXTENDING = ROOT / "docs" / "extending.md"

_FENCE = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def python_blocks(path: Path) -> list[tuple[int, str, bool]]:
    """(line number, code, skipped) of every ```python block in ``path``."""
    text = path.read_text(encoding="utf-8")
    blocks = []
    for m in _FENCE.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        before = text[: m.start()].rstrip().splitlines()
        skipped = bool(before) and before[-1].strip() == "<!-- no-test -->"
        blocks.append((line, m.group(1), skipped))
    return blocks


EXTENDING_BLOCKS = python_blocks(EXTENDING)


def test_the_extension_guide_has_an_example_per_extension_point():
    text = EXTENDING.read_text(encoding="utf-8")
    for heading in ("## (a) A barrier", "## (b) A QP backend", "## (c) A planner", "## (d) An infeasibility policy"):
        assert heading in text
    runnable = [code for _, code, skipped in EXTENDING_BLOCKS if not skipped]
    assert len(runnable) >= 4
    for needle in ("Barrier)", "GradientBarrier)", "register_solver(", "register_planner(", "register_policy("):
        assert any(needle in code for code in runnable), needle
    # every runnable block checks something
    assert all("assert " in code for code in runnable)


@pytest.mark.parametrize(
    "line, code, skipped",
    EXTENDING_BLOCKS,
    ids=[f"extending.md:{line}" for line, _, _ in EXTENDING_BLOCKS],
)
def test_extending_example_runs(line, code, skipped, restore_registries):
    if skipped:
        pytest.skip("marked <!-- no-test -->")
    if "TerrainEnv" in code:
        pytest.importorskip("mujoco")
        pytest.importorskip("gymnasium")
    namespace: dict = {"__name__": f"docs_extending_{line}"}
    exec(compile(code, f"{EXTENDING}:{line}", "exec"), namespace)


def test_extension_examples_leave_the_registries_as_they_were():
    from safefilter.qp import available_solvers

    assert "slsqp" not in available_solvers()
    planners = importlib.import_module("safefilter.nominal.registry").PLANNERS
    assert "head_for_goal" not in planners


def _section(text: str, heading: str) -> str:
    start = text.index(heading)
    end = text.find("\n## ", start + len(heading))
    return text[start : end if end >= 0 else len(text)]


def test_readme_ten_line_example():
    text = README.read_text(encoding="utf-8")
    blocks = [code for _, code, _ in python_blocks(README)]
    example = next(code for code in blocks if "FunctionBarrier(" in code and "disc" in code)
    assert example in _section(text, "## Filter a command in ten lines")
    assert len([ln for ln in example.splitlines() if ln.strip()]) <= 12
    namespace: dict = {}
    exec(compile(example, f"{README}:ten-line example", "exec"), namespace)
    res = namespace["res"]
    # the last line promises: (0.572, 0.039), PROJECTED, {'disc': 0.0018}
    promise = example.strip().splitlines()[-1]
    assert "(0.572, 0.039), PROJECTED, {'disc': 0.0018}" in promise
    np.testing.assert_allclose(res.u, [0.572, 0.039], atol=5e-4)
    assert res.status.name == "PROJECTED"
    assert res.margin["disc"] == pytest.approx(0.0018, abs=5e-5)


def test_readme_keeps_the_commands_ci_and_users_run():
    text = README.read_text(encoding="utf-8")
    for marker in ("demo-command", "test-command"):
        block = re.search(rf"<!-- {marker} -->\n```\n(.+?)\n```\n<!-- /{marker} -->", text)
        assert block, marker
        assert block.group(1).startswith("pip install torch==2.13.0 && pip install -e ")
    assert "safefilter demo" in text and "pytest" in text
    assert len(text.splitlines()) <= 250


@pytest.mark.parametrize(
    "page",
    [README, *sorted((ROOT / "docs").glob("*.md")), ROOT / "benchmarks" / "README.md",
     ROOT / "benchmarks" / "results" / "README.md"],
    ids=lambda p: str(p.relative_to(ROOT)),
)
def test_local_links_resolve(page):
    text = page.read_text(encoding="utf-8")
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+://", target):
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        assert dest.exists(), f"{page.name}: broken link {target}"
        if anchor and dest.suffix == ".md":
            assert anchor in _anchors(dest), f"{page.name}: no heading for #{anchor} in {dest.name}"


def _anchors(page: Path) -> set[str]:
    """GitHub's heading anchors of a Markdown page."""
    out = set()
    for line in page.read_text(encoding="utf-8").splitlines():
        m = re.match(r"#+ (.+)", line)
        if m:
            slug = re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-")
            out.add(slug)
    return out
