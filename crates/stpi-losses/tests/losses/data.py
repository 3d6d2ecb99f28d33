"""Writes data.rs next to this file, the fixtures of reference.rs and masking.rs: random inputs
for every stpi-losses function and what PyTorch computes from them in float64 -- the losses,
their gradients w.r.t. the prediction, the flow-matching pair and the weighted total.

The references are written with PyTorch's own primitives (F.cross_entropy, boolean indexing,
F.l1_loss, F.mse_loss, autograd), not by transcribing the Rust code. Inputs are drawn in
float32 and printed in the shortest form that reads back as the same float32, so the Rust test
sees exactly the values PyTorch used.

    /work/venvs/parity/bin/python crates/stpi-losses/tests/losses/data.py
"""

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

torch.manual_seed(20240611)


def f32_list(t):
    return ", ".join(str(np.float32(x)) for x in t.detach().float().flatten().tolist())


def f64_list(t):
    return ", ".join(repr(float(x)) for x in t.detach().double().flatten().tolist())


def bool_list(t):
    return ", ".join("true" if x else "false" for x in t.flatten().tolist())


def int_list(t):
    return ", ".join(str(int(x)) for x in t.flatten().tolist())


out = []


def const(name, rust_type, length, values):
    out.append(f"pub const {name}: [{rust_type}; {length}] = [{values}];")


def scalar(name, value):
    out.append(f"pub const {name}: f64 = {float(value.detach())!r};")


def shape(name, dims):
    out.append(f"pub const {name}: [usize; {len(dims)}] = {list(dims)};")


def leaf(t):
    """The float32 input, widened to float64 for the reference computation."""
    return t.double().clone().requires_grad_(True)


# Caption cross-entropy: [batch 2, len 5, vocab 7]; sample 0 has 4 valid tokens, sample 1 has
# 2; masked targets are -100, out of the vocabulary, to show they are never looked up.
B, L, V = 2, 5, 7
logits = torch.randn(B, L, V) * 3.0
targets = torch.randint(0, V, (B, L))
valid = torch.tensor([[1, 1, 1, 1, 0], [1, 1, 0, 0, 0]], dtype=torch.bool)
targets[~valid] = -100
x = leaf(logits)
ce = F.cross_entropy(x.reshape(-1, V), targets.reshape(-1), ignore_index=-100)
ce.backward()
correct = ((logits.argmax(-1) == targets) & valid).sum()
shape("CAPTION_SHAPE", (B, L, V))
const("CAPTION_LOGITS", "f32", B * L * V, f32_list(logits))
const("CAPTION_TARGETS", "i64", B * L, int_list(targets))
const("CAPTION_VALID", "bool", B * L, bool_list(valid))
scalar("CAPTION_LOSS", ce)
const("CAPTION_GRAD", "f64", B * L * V, f64_list(x.grad))
out.append(f"pub const CAPTION_CORRECT: usize = {int(correct)};")

# Spatial L1: [batch 2, prompts 3, 6]; prompt (0, 1) is a point target (size dims masked),
# prompt (1, 2) is padding (all masked).
K = 3
pred_s = torch.randn(B, K, 6)
target_s = torch.randn(B, K, 6)
valid_s = torch.ones(B, K, 6, dtype=torch.bool)
valid_s[0, 1, 3:] = False
valid_s[1, 2, :] = False
x = leaf(pred_s)
ls = F.l1_loss(x[valid_s], target_s.double()[valid_s])
ls.backward()
shape("SPATIAL_SHAPE", (B, K, 6))
const("SPATIAL_PRED", "f32", B * K * 6, f32_list(pred_s))
const("SPATIAL_TARGET", "f32", B * K * 6, f32_list(target_s))
const("SPATIAL_VALID", "bool", B * K * 6, bool_list(valid_s))
scalar("SPATIAL_LOSS", ls)
const("SPATIAL_GRAD", "f64", B * K * 6, f64_list(x.grad))

# Temporal L1: [batch 2, prompts 3] seconds; prompt (1, 2) is padding.
pred_t = torch.rand(B, K) * 5.0
target_t = torch.rand(B, K) * 5.0
valid_t = torch.tensor([[1, 1, 1], [1, 1, 0]], dtype=torch.bool)
x = leaf(pred_t)
lt = F.l1_loss(x[valid_t], target_t.double()[valid_t])
lt.backward()
shape("TEMPORAL_SHAPE", (B, K))
const("TEMPORAL_PRED", "f32", B * K, f32_list(pred_t))
const("TEMPORAL_TARGET", "f32", B * K, f32_list(target_t))
const("TEMPORAL_VALID", "bool", B * K, bool_list(valid_t))
scalar("TEMPORAL_LOSS", lt)
const("TEMPORAL_GRAD", "f64", B * K, f64_list(x.grad))

# Flow matching: [batch 2, horizon 4, action_dim 5]; sample 1's last step is past the sub-task
# end; the shared mask has 3 real dims, the per-sample one 3 and 4.
H, A = 4, 5
v = torch.randn(B, H, A)
u = torch.randn(B, H, A)
steps = torch.tensor([[1, 1, 1, 1], [1, 1, 1, 0]], dtype=torch.bool)
dims_shared = torch.tensor([1, 1, 1, 0, 0], dtype=torch.bool)
dims_per_sample = torch.tensor([[1, 1, 1, 0, 0], [1, 1, 1, 1, 0]], dtype=torch.bool)
x = leaf(v)
elements = steps[:, :, None] & dims_shared[None, None, :]
lf = F.mse_loss(x[elements], u.double()[elements])
lf.backward()
elements = steps[:, :, None] & dims_per_sample[:, None, :]
lf_per_sample = F.mse_loss(v.double()[elements], u.double()[elements])
shape("FLOW_SHAPE", (B, H, A))
const("FLOW_V", "f32", B * H * A, f32_list(v))
const("FLOW_U", "f32", B * H * A, f32_list(u))
const("FLOW_STEPS", "bool", B * H, bool_list(steps))
const("FLOW_DIMS_SHARED", "bool", A, bool_list(dims_shared))
const("FLOW_DIMS_PER_SAMPLE", "bool", B * A, bool_list(dims_per_sample))
scalar("FLOW_LOSS_SHARED", lf)
const("FLOW_GRAD_SHARED", "f64", B * H * A, f64_list(x.grad))
scalar("FLOW_LOSS_PER_SAMPLE", lf_per_sample)

# Flow pair (SPEC 3.8): A_tau = tau A* + (1 - tau) w, u = A* - w.
actions = torch.randn(B, H, A)
noise = torch.randn(B, H, A)
tau = torch.rand(B)
t = tau.double()[:, None, None]
const("PAIR_ACTIONS", "f32", B * H * A, f32_list(actions))
const("PAIR_NOISE", "f32", B * H * A, f32_list(noise))
const("PAIR_TAU", "f32", B, f32_list(tau))
const("PAIR_NOISY", "f64", B * H * A, f64_list(t * actions.double() + (1 - t) * noise.double()))
const("PAIR_VELOCITY", "f64", B * H * A, f64_list(actions.double() - noise.double()))

# Weighted total with the paper's weights (SPEC 4) over the losses above.
vlm = 1.0 * ce + 5.0 * ls + 5.0 * lt
scalar("TOTAL_VLM", vlm)
scalar("TOTAL", 1.0 * vlm + 10.0 * lf)

header = "// @generated by data.py (PyTorch " + torch.__version__ + "); do not edit.\n"
text = header + "\n".join(out) + "\n"
Path(__file__).with_name("data.rs").write_text(text)
