"""Loads a π0.5 exported by `stpi-convert` back into openpi's own JAX π0.5 and checks its outputs (issue 18.4).

`scripts/make_openpi_fixtures.py` builds a tiny π0.5 with openpi's code, records its outputs in
`tests/fixtures/openpi/reference.safetensors` and writes its weights under the PyTorch names openpi's
JAX->PyTorch converter uses. `stpi-convert` re-exports those weights under π0.5's LeRobot names (no
`model.` prefix, the tied embedding stored once as `paligemma_with_expert.paligemma.lm_head.weight`, F32,
the action expert's unused `lm_head` absent). This script takes such an export and

  1. maps it back onto openpi's JAX parameter tree: the exact inverse of the generator's mapping,
     obtained by running the generator's own functions (`openpi_pytorch_state`, which calls
     `vision_keys` and `gemma_layer_keys`) on a tree whose every element holds its own index, so
     each exported tensor's elements are scattered straight back to the JAX elements they came from;
  2. checks that every element of every openpi parameter received exactly one value (no missing
     leaf, no missing tensor, no unused tensor except the documented ones below) and that shapes agree;
  3. builds the same tiny openpi π0.5 (the generator's `import_openpi` patches and the config its
     `perturbed_model` returns), creates a fresh instance from another seed, loads those
     parameters, and repeats the generator's computations on the inputs stored in
     `reference.safetensors`: `posemb_sincos`, (a) the joint prefix+suffix velocity at the stored x_t
     and time, the velocity at t = 1 via `sample_actions(num_steps=1)`'s KV-cache path, (b)
     `sample_actions` with the generator's SAMPLE_STEPS, (c) `compute_loss` with the generator's rng;
  4. prints max |Δ| of each against the stored outputs and exits non-zero if any exceeds 1e-4 (or
     if step 2 fails). For information it also prints max |Δ| between the loaded weights and the
     generator's own (re-created from its seed); 0 means the export round-trips the values exactly.

Documented tensors that may be present but have no openpi parameter:
  - `paligemma_with_expert.gemma_expert.lm_head.weight`: PI0Pytorch's never used expert LM head (openpi's
    converter saves it; the generator fills it with noise; a LeRobot-layout export may omit it);
  - `paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight`: the tied twin of
    `lm_head.weight`; if present it must equal `lm_head.weight` bit for bit.

Producing the export (in /work/main):
  STPI_KEEP_EXPORT=/work/openpi-export cargo test --workspace --test openpi_parity exported
  (writes /work/openpi-export/model.safetensors from the `openpi_pytorch` fixture)

Running it (the venv and openpi source as described in `scripts/make_openpi_fixtures.py`; CPU, ~1 min):
  /work/venvs/openpi/bin/python scripts/check_openpi_export.py [EXPORT] [--openpi-src DIR] [--reference FILE]
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import make_openpi_fixtures as gen  # noqa: E402

TOLERANCE = 1e-4
EXPERT_LM_HEAD = "paligemma_with_expert.gemma_expert.lm_head.weight"
LM_HEAD = "paligemma_with_expert.paligemma.lm_head.weight"
EMBED_TOKENS = "paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight"


def index_mapping(leaves: dict, depth: int):
    """For each PyTorch name the generator writes, the flat indices of the JAX elements it holds.

    `leaves`: "/"-joined JAX path -> array. Returns (offsets: path -> (start, size, shape),
    total, mapping: torch name -> int64 array of global element indices, in the tensor's layout).
    """
    offsets, ids, start = {}, {}, 0
    for path, value in leaves.items():
        size = int(np.prod(value.shape))
        offsets[path] = (start, size, tuple(value.shape))
        ids[path] = np.arange(start, start + size, dtype=np.int64).reshape(value.shape)
        start += size
    state = gen.openpi_pytorch_state(ids, depth, np.random.default_rng(0))
    mapping = {k: v for k, v in state.items() if v.dtype == np.int64}
    not_from_tree = sorted(set(state) - set(mapping))
    # The expert's LM head is the one tensor the generator makes up rather than takes from the tree.
    assert not_from_tree == [EXPERT_LM_HEAD], not_from_tree
    return offsets, start, mapping


def load_export(path: Path) -> dict:
    from safetensors import safe_open

    with safe_open(str(path), "np") as f:
        return {k: f.get_tensor(k) for k in f.keys()}


def scatter(export: dict, offsets: dict, total: int, mapping: dict) -> tuple[dict, bool]:
    """The JAX leaves filled from `export`, and whether every element got exactly one value."""
    ok = True
    values = np.full(total, np.nan, np.float32)
    hits = np.zeros(total, np.int64)
    missing = sorted(set(mapping) - set(export))
    unused = sorted(set(export) - set(mapping))
    documented = [k for k in unused if k in (EXPERT_LM_HEAD, EMBED_TOKENS)]
    undocumented = [k for k in unused if k not in documented]
    dtypes = sorted({str(v.dtype) for v in export.values()})
    print(f"export: {len(export)} tensors ({', '.join(dtypes)}); generator's mapping: {len(mapping)} tensors "
          f"taken from the JAX tree (+ {EXPERT_LM_HEAD}, not from it)")
    print(f"missing tensors: {len(missing)} {missing}")
    print(f"unused tensors: {len(undocumented)} undocumented {undocumented}, "
          f"{len(documented)} documented {documented}")
    ok &= not missing and not undocumented
    if EMBED_TOKENS in export:
        same = LM_HEAD in export and np.array_equal(export[EMBED_TOKENS], export[LM_HEAD])
        print(f"tied twin {EMBED_TOKENS} equals lm_head bit for bit: {same}")
        ok &= same
    for name, index in mapping.items():
        if name not in export:
            continue
        tensor = export[name]
        if tensor.shape != index.shape:
            print(f"shape mismatch: {name} exported {tensor.shape}, expected {index.shape}")
            ok = False
            continue
        values[index.ravel()] = tensor.astype(np.float32).ravel()
        np.add.at(hits, index.ravel(), 1)
    leaves = {p: values[s:s + n].reshape(shape) for p, (s, n, shape) in offsets.items()}
    unfilled = [p for p, (s, n, _) in offsets.items() if (hits[s:s + n] == 0).any()]
    repeated = [p for p, (s, n, _) in offsets.items() if (hits[s:s + n] > 1).any()]
    nonfinite = [p for p, v in leaves.items() if not np.isfinite(v).all()]
    print(f"openpi parameters: {len(offsets)} leaves, {total} elements; "
          f"elements with a value: {int((hits > 0).sum())}/{total}; "
          f"leaves not fully filled: {len(unfilled)} {unfilled}; leaves written twice: {len(repeated)} {repeated}; "
          f"non-finite leaves: {len(nonfinite)} {nonfinite}")
    ok &= not unfilled and not repeated and not nonfinite
    return leaves, ok


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("export", type=Path, nargs="?", default=Path("/work/openpi-export/model.safetensors"))
    parser.add_argument("--openpi-src", type=Path, default=Path("/work/venvs/openpi-src"))
    parser.add_argument("--reference", type=Path, default=gen.OUT / "reference.safetensors")
    args = parser.parse_args()
    import jax
    import jax.numpy as jnp
    from flax import nnx, traverse_util
    from safetensors.numpy import load_file

    jax.config.update("jax_default_matmul_precision", "highest")
    pi0, pi0_config, model_mod, gemma = gen.import_openpi(args.openpi_src)
    # The generator's model (its config, and its weights for the informational comparison below).
    config, _, generator_flat = gen.perturbed_model(pi0_config, gen.SEED)
    depth = gemma.get_config(config.paligemma_variant).depth
    # A fresh model from another seed: every value it ends up with must come from the export.
    net = config.create(jax.random.key(gen.SEED + 1000))
    params = nnx.state(net, nnx.Param)
    tree = traverse_util.flatten_dict(params.to_pure_dict())
    paths = {"/".join(map(str, k)): k for k in tree}
    offsets, total, mapping = index_mapping({p: np.asarray(tree[k]) for p, k in paths.items()}, depth)

    print(f"export: {args.export}")
    leaves, ok = scatter(load_export(args.export), offsets, total, mapping)
    params.replace_by_pure_dict(traverse_util.unflatten_dict(
        {k: jnp.asarray(leaves[p]) for p, k in paths.items()}))
    nnx.update(net, params)
    loaded = traverse_util.flatten_dict(nnx.state(net, nnx.Param).to_pure_dict())
    took = all(np.array_equal(np.asarray(loaded[k]), leaves[p], equal_nan=True) for p, k in paths.items())
    print(f"model holds the loaded values: {took}")
    ok &= took

    weight_diff = max(float(np.abs(leaves[p] - generator_flat[p]).max()) for p in paths)
    print(f"loaded weights vs the generator's (seed {gen.SEED}), max |Δ|: {weight_diff:.3g} (information)")

    ref = load_file(str(args.reference))
    obs = gen.observation(model_mod, ref["images"].astype(np.uint8), ref["image_masks"].astype(bool),
                          ref["tokens"].astype(np.int32), ref["token_mask"].astype(bool))
    got = {}
    width = net.action_in_proj.out_features
    got["time_embedding"] = pi0.posemb_sincos(jnp.asarray(ref["embedding_time"]), width,
                                              min_period=4e-3, max_period=4.0)
    got["velocity"] = gen.joint_velocity(pi0, model_mod, net, obs, jnp.asarray(ref["x_t"]), jnp.asarray(ref["time"]))
    noise = jnp.asarray(ref["sample_noise"])
    got["velocity_t1"] = noise - net.sample_actions(jax.random.key(0), obs, num_steps=1, noise=noise)
    got["sample_actions"] = net.sample_actions(jax.random.key(0), obs, num_steps=gen.SAMPLE_STEPS, noise=noise)
    loss_rng = jax.random.key(gen.SEED + 1)
    got["loss"] = net.compute_loss(loss_rng, obs, jnp.asarray(ref["loss_actions"]), train=False)
    # The noise and time compute_loss draws (weight-independent; confirms the same rng stream).
    _, noise_rng, time_rng = jax.random.split(loss_rng, 3)
    got["loss_noise"] = jax.random.normal(noise_rng, ref["loss_noise"].shape)
    got["loss_time"] = jax.random.beta(time_rng, 1.5, 1, ref["loss_time"].shape) * 0.999 + 0.001

    print(f"outputs vs {args.reference} (tolerance {TOLERANCE:g}):")
    for name, value in got.items():
        value = np.asarray(value, np.float32)
        if value.shape != ref[name].shape:
            print(f"  {name:15} shape {value.shape} != stored {ref[name].shape}  FAIL")
            ok = False
            continue
        diff = float(np.abs(value - ref[name]).max())
        good = diff <= TOLERANCE
        ok &= good
        print(f"  {name:15} {str(value.shape):13} max |Δ| {diff:.3e}  (stored |max| {np.abs(ref[name]).max():.4g})"
              f"  {'ok' if good else 'FAIL'}")
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
