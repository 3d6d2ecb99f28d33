"""Reference numbers for stpi-train's AdamW and global-norm clipping, from PyTorch itself.

Two parameters (shapes [2, 3] and [4]) take four steps of `torch.optim.AdamW` with the paper's
betas/eps and a visible weight decay, each step's gradients first clipped by
`torch.nn.utils.clip_grad_norm_` (max norm 1.0, so some steps clip and some do not). The
learning rate changes every step, as under a schedule. Writes
tests/fixtures/optimizer/adamw.json.

    /work/venvs/parity/bin/python scripts/make_optimizer_fixture.py
"""

import json
import pathlib

import torch

torch.manual_seed(0)
a = torch.nn.Parameter(torch.randn(2, 3, dtype=torch.float32))
b = torch.nn.Parameter(torch.randn(4, dtype=torch.float32))
config = {"beta1": 0.9, "beta2": 0.95, "eps": 1e-8, "weight_decay": 0.1, "clip_norm": 1.0}
opt = torch.optim.AdamW(
    [a, b],
    lr=1e-2,
    betas=(config["beta1"], config["beta2"]),
    eps=config["eps"],
    weight_decay=config["weight_decay"],
)
out = {"config": config, "initial": {"a": a.detach().flatten().tolist(), "b": b.detach().tolist()}, "steps": []}
for step, (lr, scale) in enumerate([(1e-2, 0.3), (2e-2, 2.0), (5e-3, 0.05), (1e-2, 4.0)]):
    ga = torch.randn(2, 3) * scale
    gb = torch.randn(4) * scale
    a.grad, b.grad = ga.clone(), gb.clone()
    norm = torch.nn.utils.clip_grad_norm_([a, b], config["clip_norm"])
    for group in opt.param_groups:
        group["lr"] = lr
    opt.step()
    out["steps"].append(
        {
            "lr": lr,
            "grad_a": ga.flatten().tolist(),
            "grad_b": gb.tolist(),
            "norm": float(norm),
            "a": a.detach().flatten().tolist(),
            "b": b.detach().tolist(),
        }
    )
out["torch"] = torch.__version__
path = pathlib.Path(__file__).resolve().parent.parent / "tests/fixtures/optimizer/adamw.json"
path.write_text(json.dumps(out, indent=1) + "\n")
print(f"wrote {path}")
