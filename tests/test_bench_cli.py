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


def test_trainer_ab_stock_row_is_torch_and_the_patch_is_undone():
    import torch

    import learned.epact.model as model_module
    from learned.epact.dropout import Dropout
    from learned.epact.fused_adamw import DenseViewAdamW

    bench = _load("trainer_ab")
    attend = model_module.attend
    with bench.stock_functions():
        assert model_module.attend is not attend
    assert model_module.attend is attend
    mc, batch = bench.model_config("tiny")
    stock = bench.make_stock(bench.Ours(mc, batch, "fp32"))
    assert not any(isinstance(m, Dropout) for m in stock.model.modules())
    assert any(isinstance(m, torch.nn.Dropout) for m in stock.model.modules())
    assert type(stock.opt) is torch.optim.AdamW and not isinstance(stock.opt, DenseViewAdamW)
    row = bench.measure("tiny", "fp32", rounds=1, steps=1)
    assert row["stock"] > 0 and row["ours"] > 0 and row["ratio"] > 0


def test_trainer_ab_refuses_unknown_presets_and_precisions_before_building_anything():
    bench = _load("trainer_ab")
    for argv in (["--presets", "cpu,huge"], ["--precision", "fp16"]):
        with pytest.raises(SystemExit):
            bench.main(argv)
