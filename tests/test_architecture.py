"""The layering rule: every import of every module, top-level or inside a function, goes down the
layers of the block diagram, never up or sideways.

``study`` is split into subpackages; each may import only the subpackages listed for it (and
itself). ``solvers_bench`` and ``paper_figures`` import ``study`` only, never each other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: subpackage of ``study`` -> the subpackages it may import (besides itself)
LAYERS: dict[str, set[str]] = {
    "common": set(),
    "data": set(),
    "patient": {"common", "data"},
    "devices": {"common", "data"},
    "control": {"common", "data"},
    "safety": {"common"},
    "sim": {"common", "data", "patient", "devices", "control", "safety"},
    "identification": {"common", "data", "patient", "devices", "control", "sim"},
    "experiments": {"common", "data", "patient", "devices", "control", "safety", "sim", "identification"},
    "cli": {"common", "data", "patient", "devices", "control", "safety", "sim", "identification",
            "experiments"},
    # the gymnasium environment: an open-loop run stepped by an agent (nothing imports it)
    "envs": {"common", "data", "patient", "devices", "sim"},
}  # fmt: skip
TOP = {
    "study": {"study"},
    "solvers_bench": {"study", "solvers_bench"},
    "paper_figures": {"study", "paper_figures"},
}


def _imports(path: Path, root: Path) -> list[tuple[int, str]]:
    """Every absolute module name imported by ``path`` (relative imports resolved), with its line."""
    tree = ast.parse(path.read_text(), filename=str(path))
    parts = list(path.relative_to(root).with_suffix("").parts)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = parts[: len(parts) - node.level]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((node.lineno, name))
    return out


def violations(root: Path = ROOT) -> list[str]:
    """Imports against the rule, as ``file:line: a -> b`` lines."""
    bad = []
    for top, allowed_tops in TOP.items():
        for path in sorted((root / top).rglob("*.py")):
            rel = path.relative_to(root)
            sub = rel.parts[1] if top == "study" and len(rel.parts) > 2 else None
            for line, name in _imports(path, root):
                head = name.split(".")[0]
                if head not in TOP:
                    continue
                if head not in allowed_tops:
                    bad.append(f"{rel}:{line}: {top} -> {name}")
                    continue
                if top == "study" and head == "study":
                    target = name.split(".")[1] if "." in name else None
                    if sub is None or target is None or target == sub:
                        continue  # the package's own entry points, or within one subpackage
                    if target not in LAYERS.get(sub, set()):
                        bad.append(f"{rel}:{line}: study.{sub} -> {name}")
    return bad


def test_every_subpackage_has_a_layer() -> None:
    subs = {p.name for p in (ROOT / "study").iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert subs <= set(LAYERS), f"subpackages without a layer: {sorted(subs - set(LAYERS))}"


#: known violations being removed (the safety layer moves out of the controller into the loop)
PENDING: set[str] = set()


def test_imports_follow_the_layers() -> None:
    bad = [b for b in violations() if b.split(":")[0] not in PENDING]
    assert not bad, "imports against the layering rule:\n" + "\n".join(bad)


def test_rule_catches_a_reversed_import(tmp_path: Path) -> None:
    """The checker itself: a control module importing the loop, and a benchmark importing a figure
    script, are both reported."""
    for top in TOP:
        (tmp_path / top).mkdir()
    (tmp_path / "study" / "control").mkdir()
    (tmp_path / "study" / "control" / "x.py").write_text("def f():\n    from study.sim.loop import run\n")
    (tmp_path / "solvers_bench" / "y.py").write_text("import paper_figures.plotting\n")
    bad = violations(tmp_path)
    assert any("study.control -> study.sim.loop" in b for b in bad)
    assert any("solvers_bench -> paper_figures.plotting" in b for b in bad)


if __name__ == "__main__":
    pytest.main([__file__])


#: functions allowed past 60 lines, with the reason: the plant's right-hand side (13 coupled
#: equations written out for speed) and argparse declarations (one call per option)
LONG_ALLOWED = {("study/patient/plant.py", "_scalar_rhs"), ("study/cli/run.py", "_add_controller_options")}


def test_no_function_is_longer_than_60_lines() -> None:
    long = []
    for top in TOP:
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = str(path.relative_to(ROOT))
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.end_lineno is not None:
                    n = node.end_lineno - node.lineno + 1
                    if n > 60 and (rel, node.name) not in LONG_ALLOWED:
                        long.append(f"{rel}:{node.lineno} {node.name}: {n} lines")
    assert not long, "functions longer than 60 lines:\n" + "\n".join(long)
