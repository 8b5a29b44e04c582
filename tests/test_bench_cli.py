"""Command-line parsing of the bench scripts (they are scripts, not a package: loaded by path)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_expert_bench_overrides_parse_numbers_tuples_and_refuse_unknown_fields():
    parse = _load("expert_success").parse_overrides
    got = parse(["leaf_push_weight=3", "miss_offset=[0.01, 0.02]"])
    assert got == {"leaf_push_weight": 3, "miss_offset": (0.01, 0.02)}
    with pytest.raises(ValueError, match="unknown ExpertConfig field"):
        parse(["no_such_field=1"])
    with pytest.raises(ValueError, match="FIELD=VALUE"):
        parse(["leaf_push_weight"])


def test_policy_bench_set_parses_json_and_refuses_items_without_a_value():
    from learned.epact.train import parse_set_items

    assert parse_set_items(["chunk=60", "image_hw=[96,128]", "backbone=resnet18-l2"]) == {
        "chunk": 60, "image_hw": [96, 128], "backbone": "resnet18-l2"}
    with pytest.raises(SystemExit):  # argparse error before any model is built
        _load("policy_speed").main(["--set", "chunk"])
