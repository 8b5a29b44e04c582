"""The house rules that code review alone would let slip: imports run downward, one episode loop."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOWER = ("robot", "sim", "baselines", "learned", "policies", "hardware")
SOURCES = [p for p in ROOT.rglob("*.py") if ".venv" not in p.parts and "tests" not in p.parts]


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_lower_layers_never_import_the_harness():
    upward = [f"{p.relative_to(ROOT)} imports {m}" for p in SOURCES if p.relative_to(ROOT).parts[0] in LOWER
              for m in _imports(p) if m == "harness" or m.startswith("harness.") or m == "compare"]
    assert not upward, upward


def test_robot_layer_imports_nothing_above_it():
    above = ("sim", "baselines", "learned", "policies", "hardware", "harness")
    bad = [f"{p.relative_to(ROOT)} imports {m}" for p in (ROOT / "robot").rglob("*.py")
           for m in _imports(p) if m.split(".")[0] in above]
    assert not bad, bad


def test_one_episode_loop():
    """Only robot/rollout.py calls both a policy's act and a robot's act inside one loop."""
    loops = []
    for p in SOURCES:
        for node in ast.walk(ast.parse(p.read_text())):
            if not isinstance(node, (ast.While, ast.For)):
                continue
            calls = [c for c in ast.walk(node) if isinstance(c, ast.Call) and isinstance(c.func, ast.Attribute)
                     and c.func.attr == "act"]
            receivers = {ast.unparse(c.func.value) for c in calls}
            if any("policy" in r or "expert" in r for r in receivers) and len(receivers) > 1:
                loops.append(f"{p.relative_to(ROOT)}:{node.lineno}")
    assert loops == [], loops


def test_the_harness_and_the_arm_share_the_policy_factory_without_importing_each_other():
    """harness/ and hardware/ both build policies through policies/, which imports neither."""
    bad = [f"{p.relative_to(ROOT)} imports {m}" for p in SOURCES if p.relative_to(ROOT).parts[0] in ("harness", "policies")
           for m in _imports(p) if m.split(".")[0] == "hardware"]
    assert not bad, bad
    users = {p.relative_to(ROOT).parts[0] for p in SOURCES for m in _imports(p) if m.startswith("policies.factory")}
    assert {"harness", "hardware"} <= users
