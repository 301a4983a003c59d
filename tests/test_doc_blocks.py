"""Every code block of the documentation runs, and every public name it shows imports from where it says.

* Every ```python block of README.md and docs/*.md is executed. The blocks of one
  page run in order in one namespace (a later block may use what an earlier one
  defined), each page in a fresh one. A block is skipped only when it is marked
  as not runnable: a ``<!-- no-test -->`` line right before it, or ``# not run``
  as its first line (keep those for blocks that truly cannot run in a test, such
  as a long training run). A block that needs an optional package that is not
  installed (MuJoCo, gymnasium, scipy) is skipped, and the page's test says so.
* Every ``from safefilter... import ...`` and ``import safefilter...`` line of
  those blocks and of the inline code spans of README.md, docs/*.md and
  benchmarks/README.md imports, and every dotted name ``safefilter.x.y.Name``
  shown on those pages resolves.
* Every class name in inline code (``ClassName`` or ``ClassName.member``) is
  defined in some module of the package, with that member.
* The README's "What is in the box" table: every class name (CamelCase) in the
  row of a ``safefilter/<package>/`` folder is an attribute of that package, or
  of a module of it that the same cell names (``tcbf/``, ``registry.py``).
* Every inline code span that is a path in the repository (``safefilter/...``,
  ``benchmarks/...``, ``tests/...``, ``examples/...``, ``docs/...``) exists.

Registries an example may add to (solvers, planners, policies) are restored
after each page.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import re
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RUN_PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
NAME_PAGES = [*RUN_PAGES, ROOT / "benchmarks" / "README.md"]

_FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```", re.S | re.M)
_INLINE = re.compile(r"(?<!`)`([^`\n]+(?:\n[^`\n]+)?)`(?!`)")
_DOTTED = re.compile(r"\bsafefilter(?:\.[A-Za-z_][A-Za-z0-9_]*)+")
_NO_TEST = "<!-- no-test -->"
_NOT_RUN = "# not run"

# optional packages: a block (or a name) needing one that is missing is skipped, not failed
_OPTIONAL = {
    "mujoco": ("TerrainEnv", "World(", "safefilter.sim", "mujoco"),
    "gymnasium": ("TerrainEnv", "SafetyFilterWrapper", "gymnasium"),
    "scipy": ("scipy",),
}


def _rel(page: Path) -> str:
    return str(page.relative_to(ROOT))


def python_blocks(page: Path) -> list[tuple[int, str, bool]]:
    """(line number, code, runnable) of every ```python block of ``page``."""
    text = page.read_text(encoding="utf-8")
    out = []
    for m in _FENCE.finditer(text):
        if m.group(1) != "python":
            continue
        line = text.count("\n", 0, m.start()) + 1
        code = m.group(2)
        before = text[: m.start()].rstrip().splitlines()
        marked = (bool(before) and before[-1].strip() == _NO_TEST) or code.lstrip().startswith(_NOT_RUN)
        out.append((line, code, not marked))
    return out


def _prose(text: str) -> str:
    """``text`` without its fenced blocks (where inline code spans are looked for)."""
    return _FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)


def inline_spans(page: Path) -> list[str]:
    return [m.group(1) for m in _INLINE.finditer(_prose(page.read_text(encoding="utf-8")))]


def _missing_optional(code: str) -> list[str]:
    return [
        mod
        for mod, needles in _OPTIONAL.items()
        if any(n in code for n in needles) and importlib.util.find_spec(mod) is None
    ]


# ---------------------------------------------------------------------------- the blocks run

@pytest.fixture
def agg_backend():
    """Plots go to the non-interactive Agg backend (and are closed afterwards)."""
    try:
        import matplotlib
    except ImportError:
        yield
        return
    matplotlib.use("Agg", force=True)
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


PAGES_WITH_CODE = [p for p in RUN_PAGES if python_blocks(p)]


def test_the_pages_with_code_are_found():
    names = {_rel(p) for p in PAGES_WITH_CODE}
    assert {"README.md", "docs/extending.md"} <= names
    # skipping a block is the exception: most of them run
    blocks = [b for p in PAGES_WITH_CODE for b in python_blocks(p)]
    assert sum(runnable for _, _, runnable in blocks) >= len(blocks) - 2


@pytest.mark.parametrize("page", PAGES_WITH_CODE, ids=_rel)
def test_every_python_block_of_the_page_runs(page, restore_registries, agg_backend, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a block that writes a file writes it here
    namespace: dict = {"__name__": f"docs_{page.stem}"}
    skipped, ran = [], 0
    for line, code, runnable in python_blocks(page):
        if not runnable:
            skipped.append(f"{_rel(page)}:{line} (marked not run)")
            continue
        missing = _missing_optional(code)
        if missing:
            skipped.append(f"{_rel(page)}:{line} (needs {', '.join(missing)})")
            continue
        start = time.perf_counter()
        exec(compile(code, f"{page}:{line}", "exec"), namespace)
        ran += 1
        elapsed = time.perf_counter() - start
        # a slow example belongs in a cheaper form in the doc, not in a skip list
        assert elapsed < 30.0, f"{_rel(page)}:{line} took {elapsed:.1f} s"
    if skipped and not ran:
        pytest.skip("; ".join(skipped))


# ---------------------------------------------------------------------------- names import


def _import_statements(code: str) -> list[tuple[str, list[str]]]:
    """(module, names) of every ``from safefilter... import`` / ``import safefilter...`` in ``code``."""
    try:
        tree = ast.parse(code)
    except SyntaxError:  # an inline fragment such as ``from safefilter.sim import X  # needs ...``
        tree = None
    out = []
    if tree is not None:
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                if node.module.split(".")[0] == "safefilter":
                    out.append((node.module, [a.name for a in node.names]))
            elif isinstance(node, ast.Import):
                out += [(a.name, []) for a in node.names if a.name.split(".")[0] == "safefilter"]
        return out
    for m in re.finditer(r"from\s+(safefilter[\w.]*)\s+import\s+\(?([\w\s,]+)\)?", code):
        out.append((m.group(1), [n.strip() for n in m.group(2).split(",") if n.strip()]))
    for m in re.finditer(r"(?<!from )\bimport\s+(safefilter[\w.]*)", code):
        out.append((m.group(1), []))
    return out


def _resolve(dotted: str):
    """Import the longest module prefix of ``dotted``, then get the rest as attributes."""
    parts = dotted.split(".")
    obj, i = None, len(parts)
    while i > 0:
        try:
            obj = importlib.import_module(".".join(parts[:i]))
            break
        except ModuleNotFoundError as exc:
            if exc.name is None or not ".".join(parts[:i]).startswith(exc.name):
                raise  # the module exists but needs something that is missing
            i -= 1
    assert obj is not None, dotted
    for name in parts[i:]:
        obj = getattr(obj, name)
    return obj


def _needs_missing_optional(dotted: str) -> bool:
    return bool(_missing_optional(dotted))


def _shown_names(page: Path) -> list[tuple[str, str]]:
    """(where, dotted name) of every import and dotted name ``page`` shows."""
    text = page.read_text(encoding="utf-8")
    codes = [(f"block at line {line}", code) for line, code, _ in python_blocks(page)]
    codes += [(f"`{span}`", span) for span in inline_spans(page) if "safefilter" in span]
    out = []
    for where, code in codes:
        for module, names in _import_statements(code):
            out.append((where, module))
            out += [(where, f"{module}.{n}") for n in names if n != "*"]
    for m in _DOTTED.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        out.append((f"line {line}", m.group(0)))
    return out


@pytest.mark.parametrize("page", NAME_PAGES, ids=_rel)
def test_every_name_shown_imports_from_where_the_page_says(page):
    shown = _shown_names(page)
    problems = []
    for where, dotted in dict.fromkeys(shown):
        if _needs_missing_optional(dotted):
            continue
        try:
            _resolve(dotted)
        except (ImportError, AttributeError) as exc:
            problems.append(f"{_rel(page)} {where}: {dotted}: {type(exc).__name__}: {exc}")
    assert not problems, "\n".join(problems)


def test_the_import_check_would_catch_a_wrong_place():
    with pytest.raises((ImportError, AttributeError)):
        _resolve("safefilter.sim.NoSuchName")
    with pytest.raises((ImportError, AttributeError)):
        _resolve("safefilter.nosuchmodule.Thing")
    assert _import_statements("from safefilter.sim import A, B  # needs MuJoCo") == [("safefilter.sim", ["A", "B"])]
    assert _import_statements("from safefilter.x import (\n    A,\n    B,\n)\n") == [("safefilter.x", ["A", "B"])]


# a class name a page uses as a stand-in for the reader's own (``register_solver("name", Factory)``)
_PLACEHOLDERS = {"Factory", "True", "False", "None"}
_CLASS_NAME = re.compile(r"(?<![\w.])([A-Z][A-Za-z0-9]*[a-z][A-Za-z0-9]*)(?:\.([a-z_]\w*))?")


def _public_modules() -> list:
    import pkgutil

    import safefilter

    mods = [safefilter]
    for info in pkgutil.walk_packages(safefilter.__path__, "safefilter."):
        if any(part.startswith("_") for part in info.name.split(".")[1:]):
            continue
        try:
            mods.append(importlib.import_module(info.name))
        except ImportError:  # a module of an optional extra that is not installed
            continue
    return mods


def _has_member(cls, attr: str) -> bool:
    """A class attribute, or a field declared in the class body (dataclasses, NamedTuples)."""
    return hasattr(cls, attr) or any(attr in getattr(c, "__annotations__", {}) for c in getattr(cls, "__mro__", ()))


def test_every_class_named_in_inline_code_exists():
    """A bare ``ClassName`` or ``ClassName.member`` in inline code is defined somewhere in the package."""
    mods = _public_modules()
    problems = []
    for page in NAME_PAGES:
        for span in inline_spans(page):
            for m in _CLASS_NAME.finditer(span):
                name, attr = m.group(1), m.group(2)
                if name in _PLACEHOLDERS:
                    continue
                owners = [getattr(mod, name) for mod in mods if hasattr(mod, name)]
                if not owners:
                    if not _needs_missing_optional(name):
                        problems.append(f"{_rel(page)}: `{span}`: no {name} in the package")
                elif attr and not any(_has_member(o, attr) for o in owners):
                    problems.append(f"{_rel(page)}: `{span}`: {name} has no member {attr}")
    assert not problems, "\n".join(problems)


# ---------------------------------------------------------------------------- the README's package table


def _box_rows() -> list[tuple[str, str]]:
    """(folder, owns cell) of the README's "What is in the box" table rows for ``safefilter/<pkg>/``."""
    text = README.read_text(encoding="utf-8")
    start = text.index("## What is in the box")
    end = text.find("\n## ", start + 1)
    rows = []
    for line in text[start:end].splitlines():
        m = re.match(r"\|\s*`(safefilter/[a-z_]+/)`\s*\|(.*)\|\s*$", line)
        if m:
            rows.append((m.group(1), m.group(2)))
    return rows


def test_the_package_table_names_classes_where_they_live():
    rows = _box_rows()
    assert {folder for folder, _ in rows} >= {"safefilter/filter/", "safefilter/sim/", "safefilter/loop/"}
    problems = []
    for folder, cell in rows:
        package = folder.strip("/").replace("/", ".")
        modules = [package]
        for span in re.findall(r"`([^`]+)`", cell):  # submodules the cell names: `tcbf/`, `registry.py`
            sub = re.fullmatch(r"([a-z_]+)(?:/|\.py)", span)
            if sub:
                modules.append(f"{package}.{sub.group(1)}")
        for span in re.findall(r"`([A-Z][A-Za-z0-9]*[a-z][A-Za-z0-9]*)`", cell):
            dotted = f"{package}.{span}"
            if _needs_missing_optional(dotted):
                continue
            if not any(hasattr(importlib.import_module(m), span) for m in modules):
                problems.append(f"README: `{span}` in the `{folder}` row is not in {' / '.join(modules)}")
    assert not problems, "\n".join(problems)


# ---------------------------------------------------------------------------- paths in inline code

_PATH = re.compile(r"(?:safefilter|benchmarks|tests|examples|docs)/[\w./-]*")


@pytest.mark.parametrize("page", NAME_PAGES, ids=_rel)
def test_paths_in_inline_code_exist(page):
    missing = []
    for span in inline_spans(page):
        if _PATH.fullmatch(span) and not any(c in span for c in "<>*"):
            if not (ROOT / span).exists():
                missing.append(span)
    assert not missing, f"{_rel(page)}: no such path: {missing}"
