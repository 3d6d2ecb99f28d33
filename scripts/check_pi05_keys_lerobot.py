"""Cross-check tests/fixtures/checkpoints/pi05/ against LeRobot's real PI05 module tree.

Builds LeRobot 0.4.4's own `PI05Pytorch` (src/lerobot/policies/pi05/modeling_pi05.py) at the fixture's
tiny sizes, saves it the way openpi's `examples/convert_jax_model_to_pytorch.py` does
(`safetensors.torch.save_model`, which keeps one name per tied tensor) and compares the key set with
the fixture's model.safetensors.

Why patches are needed: LeRobot 0.4.4's pi05 needs a patched transformers (git branch
`fix/lerobot_openpi`, not on PyPI) that gives Gemma an adaptive RMSNorm. With stock transformers
(4.57.x, LeRobot's own pin `>=4.57.1,<5`) we
  * stub `transformers.models.siglip.check` (LeRobot refuses to build otherwise);
  * shrink the variants (`get_gemma_config`) and PaliGemma's default SigLIP config to the fixture sizes;
  * replace each expert RMSNorm by the patched one's parameter layout (`dense`, no `weight`), exactly
    what use_adarms=True produces with the patched transformers. If the patched transformers is
    installed (norms already have `dense`), nothing is replaced.
Shapes are compared too, except where LeRobot hard-codes full-size values (SigLIP MLP 4304,
projector 2048, vocabulary 257152).

Run (needs a venv with lerobot==0.4.4 and transformers 4.57.x, e.g. /work/venvs/lerobot):
    /work/venvs/lerobot/bin/python scripts/check_pi05_keys_lerobot.py
"""

from __future__ import annotations

import json
import re
import sys
import tempfile
import types
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_model
from torch import nn

FIXTURE = Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "checkpoints" / "pi05"


class AdaRMSLayout(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dense = nn.Linear(dim, 3 * dim, bias=True)


def main() -> None:
    sizes = json.loads((FIXTURE / "config.json").read_text())["stpi_fixture_sizes"]
    check = types.ModuleType("transformers.models.siglip.check")
    check.check_whether_transformers_replace_is_installed_correctly = lambda: True
    sys.modules["transformers.models.siglip.check"] = check

    import lerobot
    import transformers
    from lerobot.policies.pi05 import modeling_pi05 as m
    from lerobot.policies.pi05.configuration_pi05 import PI05Config
    from transformers import PaliGemmaConfig

    print(f"lerobot {lerobot.__version__ if hasattr(lerobot, '__version__') else '?'}, "
          f"transformers {transformers.__version__}, torch {torch.__version__}")

    def tiny(variant):
        key = {"gemma_2b": "paligemma", "gemma_300m": "action_expert"}[variant]
        s = sizes[key]
        return m.GemmaConfig(width=s["width"], depth=s["depth"], mlp_dim=s["mlp_dim"], num_heads=s["num_heads"],
                             num_kv_heads=s["num_kv_heads"], head_dim=s["head_dim"])

    m.get_gemma_config = tiny
    real_mapping = m.CONFIG_MAPPING
    vision = {k: v for k, v in sizes["vision"].items()}

    class Mapping:
        def __getitem__(self, name):
            if name == "paligemma":
                return lambda: PaliGemmaConfig(vision_config=dict(vision, vision_use_head=False))
            return real_mapping[name]

    m.CONFIG_MAPPING = Mapping()
    image = sizes["vision"]["image_size"]
    config = PI05Config(dtype="float32", image_resolution=(image, image))
    model = m.PI05Pytorch(config)

    expert = model.paligemma_with_expert.gemma_expert.model
    patched = hasattr(expert.layers[0].input_layernorm, "dense") and expert.layers[0].input_layernorm.dense is not None
    if not patched:
        w = sizes["action_expert"]["width"]
        for layer in expert.layers:
            layer.input_layernorm = AdaRMSLayout(w)
            layer.post_attention_layernorm = AdaRMSLayout(w)
        expert.norm = AdaRMSLayout(w)
    print(f"expert norms: {'patched transformers (real adaRMS)' if patched else 'stock transformers, adaRMS layout substituted'}")

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.safetensors"
        save_model(model, str(path))
        with safe_open(str(path), framework="pt") as f:
            lerobot_shapes = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
    with safe_open(str(FIXTURE / "model.safetensors"), framework="pt") as f:
        fixture_shapes = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}

    only_lerobot = sorted(set(lerobot_shapes) - set(fixture_shapes))
    only_fixture = sorted(set(fixture_shapes) - set(lerobot_shapes))
    full_size = re.compile(r"(vision_tower\.vision_model\.encoder\.layers\.\d+\.mlp\.fc[12]\.|multi_modal_projector|lm_head)")
    shape_diff = [(k, lerobot_shapes[k], fixture_shapes[k]) for k in sorted(set(lerobot_shapes) & set(fixture_shapes))
                  if lerobot_shapes[k] != fixture_shapes[k] and not full_size.search(k)]
    print(f"LeRobot PI05Pytorch saved {len(lerobot_shapes)} tensors; fixture has {len(fixture_shapes)}")
    for k in only_lerobot:
        print("  only in LeRobot:", k)
    for k in only_fixture:
        print("  only in fixture:", k)
    for k, a, b in shape_diff:
        print(f"  shape differs: {k} lerobot {a} fixture {b}")
    if only_lerobot or only_fixture or shape_diff:
        raise SystemExit("MISMATCH")
    print("OK: identical key set; shapes equal wherever LeRobot does not hard-code full-size values")


if __name__ == "__main__":
    main()
