"""LeRobot's ACTPolicy timed on command: the other half of ``bench/lerobot_speed.py``.

Runs under LeRobot's own Python environment (it imports only torch and lerobot, never this
project), started by ``bench/lerobot_speed.py`` with ``--lerobot-python``. It reads one JSON
command per line on stdin and answers one JSON line on stdout:

* ``{"cmd": "init", "config": {...}}`` -> builds ACTPolicy (random weights, no download; with
  ``"last_stage": "layer3"`` or ``"layer2"`` its ResNet18 ends after that stage, as this project's
  cpu and tiny presets' backbones do: the one change made to LeRobot's model), its AdamW with
  LeRobot's parameter groups, a synthetic training batch and a one-sample observation; answers
  the parameter count and versions;
* ``{"cmd": "train", "steps": n}`` -> n training steps as ``lerobot-train``'s ``update_policy``
  does them (forward, backward, grad-norm clip 10, AdamW step); answers the seconds per step;
* ``{"cmd": "infer", "calls": n}`` -> n ``select_action`` calls (temporal ensembling, so each
  call queries the network as ours does); answers milliseconds per call;
* ``{"cmd": "quit"}``.

``lerobot.policies``' package ``__init__`` imports every policy LeRobot ships (GR00T needs
diffusers, the VLAs transformers); only ACT is wanted, so the package is registered without
running that ``__init__`` and ACT's own modules import as usual.
"""

from __future__ import annotations

import json
import sys
import time
import types
from pathlib import Path
from typing import Any


def _import_act() -> tuple[Any, Any, Any, Any]:
    import lerobot

    if "lerobot.policies" not in sys.modules:
        pkg = types.ModuleType("lerobot.policies")
        pkg.__path__ = [str(Path(lerobot.__file__).parent / "policies")]
        sys.modules["lerobot.policies"] = pkg
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    return ACTConfig, ACTPolicy, FeatureType, PolicyFeature


STAGE_CHANNELS = {"layer2": 128, "layer3": 256, "layer4": 512}


def cut_backbone(model: Any, last_stage: str, dim_model: int) -> None:
    """ACT's ResNet18 ended after ``last_stage`` (its later stages dropped) and the 1x1 projection of the
    image features resized to that stage's channels: the truncated backbones of this project's presets
    (ACT as shipped ends after layer4). Everything else stays LeRobot's own."""
    import torch

    if last_stage not in STAGE_CHANNELS:
        raise ValueError(f"unknown ResNet18 stage {last_stage!r}; known: {list(STAGE_CHANNELS)}")
    getter = model.backbone  # torchvision's IntermediateLayerGetter: an ordered ModuleDict of the stages
    names = list(getter.keys())
    for name in names[names.index(last_stage) + 1:]:
        del getter[name]
    getter.return_layers = {last_stage: "feature_map"}
    model.encoder_img_feat_input_proj = torch.nn.Conv2d(STAGE_CHANNELS[last_stage], dim_model, kernel_size=1)


class Bench:
    """One ACTPolicy with its optimiser, training batch and observation."""

    def __init__(self, cfg: dict[str, Any]) -> None:
        import lerobot
        import torch

        torch.set_num_threads(int(cfg["threads"]))
        torch.manual_seed(0)
        ACTConfig, ACTPolicy, FeatureType, PolicyFeature = _import_act()
        h, w = cfg["image_hw"]
        cams = [f"observation.images.{c}" for c in cfg["cameras"]]
        inputs = {"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(cfg["state_dim"],))}
        inputs.update({c: PolicyFeature(type=FeatureType.VISUAL, shape=(3, h, w)) for c in cams})
        outputs = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(cfg["action_dim"],))}
        config = ACTConfig(input_features=inputs, output_features=outputs, device="cpu",
                           chunk_size=cfg["chunk"], n_action_steps=1, temporal_ensemble_coeff=0.01,
                           pretrained_backbone_weights=None, vision_backbone="resnet18",
                           dim_model=cfg["hidden"], n_heads=cfg["heads"], dim_feedforward=cfg["ff"],
                           n_encoder_layers=cfg["enc_layers"], n_decoder_layers=cfg["dec_layers"],
                           n_vae_encoder_layers=cfg["cvae_layers"], latent_dim=cfg["latent_dim"],
                           dropout=cfg["dropout"], kl_weight=cfg["beta"])
        self.torch = torch
        self.policy = ACTPolicy(config)
        last_stage = cfg.get("last_stage", "layer4")
        if last_stage != "layer4":
            cut_backbone(self.policy.model, last_stage, cfg["hidden"])
        preset = config.get_optimizer_preset()
        self.opt = torch.optim.AdamW(self.policy.get_optim_params(), lr=preset.lr, betas=preset.betas,
                                     eps=preset.eps, weight_decay=preset.weight_decay)
        self.clip = preset.grad_clip_norm
        B, k = cfg["batch_size"], cfg["chunk"]
        g = torch.Generator().manual_seed(0)
        self.batch = {"observation.state": torch.randn(B, cfg["state_dim"], generator=g),
                      "action": torch.randn(B, k, cfg["action_dim"], generator=g),
                      "action_is_pad": torch.zeros(B, k, dtype=torch.bool)}
        self.batch.update({c: torch.rand(B, 3, h, w, generator=g) for c in cams})
        self.obs = {"observation.state": torch.randn(1, cfg["state_dim"], generator=g)}
        self.obs.update({c: torch.rand(1, 3, h, w, generator=g) for c in cams})
        self.info = {"params": sum(p.numel() for p in self.policy.parameters() if p.requires_grad),
                     "lerobot": lerobot.__version__, "torch": torch.__version__,
                     "threads": torch.get_num_threads()}

    def train(self, steps: int) -> list[float]:
        torch, times = self.torch, []
        self.policy.train()
        for _ in range(steps):
            t = time.perf_counter()
            loss, _ = self.policy.forward(self.batch)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.clip, error_if_nonfinite=False)
            self.opt.step()
            self.opt.zero_grad()
            times.append(time.perf_counter() - t)
        return times

    def infer(self, calls: int) -> list[float]:
        times = []
        self.policy.reset()
        for _ in range(calls):
            t = time.perf_counter()
            self.policy.select_action(self.obs)
            times.append(1000 * (time.perf_counter() - t))
        return times


def main() -> int:
    bench: Bench | None = None
    for line in sys.stdin:
        msg = json.loads(line)
        cmd = msg["cmd"]
        if cmd == "quit":
            break
        if cmd == "init":
            bench = Bench(msg["config"])
            answer: dict[str, Any] = bench.info
        elif bench is None:
            answer = {"error": "send init first"}
        elif cmd == "train":
            answer = {"times_s": bench.train(int(msg["steps"]))}
        elif cmd == "infer":
            answer = {"times_ms": bench.infer(int(msg["calls"]))}
        else:
            answer = {"error": f"unknown command {cmd!r}"}
        print(json.dumps(answer), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
