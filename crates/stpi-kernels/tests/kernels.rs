//! The fused CPU kernels agree with the composed Burn ops they replace, in value and in every
//! input's gradient, on the autodiff and the plain Flex backends.

use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use stpi_kernels::{self as kernels, reference};

fn device() -> Device {
    Device::flex().autodiff()
}

fn random<const D: usize>(shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::random(shape, Distribution::Normal(0.0, 1.5), device).require_grad()
}

/// Largest |a − b| relative to the largest |b|, so the bound reads the same at any scale.
fn relative_error<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
    let scale = b.clone().abs().max().into_scalar::<f32>().max(1e-6);
    (a - b).abs().max().into_scalar::<f32>() / scale
}

/// The value of `f` and the gradients of a fixed random projection of it with respect to
/// `inputs`.
fn value_and_grads<const D: usize, const O: usize>(
    f: impl Fn(Vec<Tensor<D>>) -> Tensor<O>,
    inputs: &[Tensor<D>],
    projection: &Tensor<O>,
) -> (Tensor<O>, Vec<Tensor<D>>) {
    let inputs: Vec<_> = inputs
        .iter()
        .map(|t| t.clone().detach().require_grad())
        .collect();
    let out = f(inputs.clone());
    let grads = (out.clone() * projection.clone()).sum().backward();
    let grads = inputs
        .iter()
        .map(|t| t.grad(&grads).expect("every input is tracked"))
        .map(|g| Tensor::from_data(g.into_data(), &Device::flex()))
        .collect();
    (out.detach(), grads)
}

fn assert_agree<const D: usize, const O: usize>(
    name: &str,
    fused: impl Fn(Vec<Tensor<D>>) -> Tensor<O>,
    composed: impl Fn(Vec<Tensor<D>>) -> Tensor<O>,
    inputs: &[Tensor<D>],
    tolerance: f32,
) {
    let out_shape = composed(inputs.to_vec()).dims();
    let projection = Tensor::random(out_shape, Distribution::Normal(0.0, 1.0), &device());
    let (ours, our_grads) = value_and_grads(&fused, inputs, &projection);
    let (theirs, their_grads) = value_and_grads(&composed, inputs, &projection);
    let err = relative_error(ours, theirs);
    assert!(
        err < tolerance,
        "{name}: value differs by {err:e} (relative)"
    );
    for (i, (a, b)) in our_grads.into_iter().zip(their_grads).enumerate() {
        let err = relative_error(a, b);
        assert!(
            err < tolerance,
            "{name}: gradient of input {i} differs by {err:e}"
        );
    }

    // Without autodiff the kernels run on plain Flex tensors.
    let plain: Vec<_> = inputs
        .iter()
        .map(|t| Tensor::from_data(t.to_data(), &Device::flex()))
        .collect();
    let err = relative_error(fused(plain.clone()), composed(plain));
    assert!(
        err < tolerance,
        "{name}: plain Flex value differs by {err:e}"
    );
}

#[test]
fn matmul_matches_burn_for_batched_and_strided_operands() {
    let d = device();
    let lhs = random([2, 3, 37, 24], &d);
    let rhs = random([2, 3, 24, 29], &d);
    assert_agree(
        "matmul",
        |t| kernels::matmul(t[0].clone(), t[1].clone()),
        |t| reference::matmul(t[0].clone(), t[1].clone()),
        &[lhs, rhs],
        1e-5,
    );

    // A transposed right operand (attention's q·kᵀ) is read through its strides.
    let q = random([2, 1, 40, 16], &d);
    let k = random([2, 1, 33, 16], &d);
    let fused = |t: Vec<Tensor<4>>| kernels::matmul(t[0].clone(), t[1].clone().swap_dims(2, 3));
    let composed =
        |t: Vec<Tensor<4>>| reference::matmul(t[0].clone(), t[1].clone().swap_dims(2, 3));
    assert_agree("matmul q·kᵀ", fused, composed, &[q, k], 1e-5);

    // A transposed left operand (a weight gradient's xᵀ) whose own gradient is computed in its
    // layout, on one matrix and on a batch.
    let x = random([33, 40], &d);
    let y = random([33, 29], &d);
    assert_agree(
        "matmul xᵀ·y",
        |t| kernels::matmul(t[0].clone().transpose(), t[1].clone()),
        |t| reference::matmul(t[0].clone().transpose(), t[1].clone()),
        &[x, y],
        1e-5,
    );
    let x = random([3, 33, 40], &d);
    let y = random([3, 33, 29], &d);
    assert_agree(
        "matmul batched xᵀ·y",
        |t| kernels::matmul(t[0].clone().swap_dims(1, 2), t[1].clone()),
        |t| reference::matmul(t[0].clone().swap_dims(1, 2), t[1].clone()),
        &[x, y],
        1e-5,
    );

    // Many matrices, each too small to thread: one pool task per matrix.
    let a = random([16, 64, 64], &d);
    let b = random([16, 64, 128], &d);
    assert_agree(
        "matmul over the pool",
        |t| kernels::matmul(t[0].clone(), t[1].clone()),
        |t| reference::matmul(t[0].clone(), t[1].clone()),
        &[a, b],
        1e-5,
    );

    // Large enough for gemm's own threading (above 192³ multiply-adds).
    let a = random([300, 256], &d);
    let b = random([256, 200], &d);
    assert_agree(
        "matmul threaded",
        |t| kernels::matmul(t[0].clone(), t[1].clone()),
        |t| reference::matmul(t[0].clone(), t[1].clone()),
        &[a, b],
        1e-5,
    );

    // The same with a transposed rhs (x · Wᵀ, as a linear layer's input gradient), which gemm
    // repacks itself.
    let a = random([300, 256], &d);
    let w = random([200, 256], &d);
    assert_agree(
        "matmul threaded, transposed rhs",
        |t| kernels::matmul(t[0].clone(), t[1].clone().transpose()),
        |t| reference::matmul(t[0].clone(), t[1].clone().transpose()),
        &[a, w],
        1e-5,
    );
}

#[test]
fn matmul_is_bit_identical_on_any_number_of_threads() {
    let d = Device::flex();
    let x = Tensor::<2>::random([300, 256], Distribution::Normal(0.0, 1.0), &d);
    let w = Tensor::<2>::random([200, 256], Distribution::Normal(0.0, 1.0), &d);
    let pair = Tensor::<3>::random([2, 300, 256], Distribution::Normal(0.0, 1.0), &d);
    let (rows, weight) = (
        Tensor::<2>::random([2, 1152], Distribution::Normal(0.0, 1.0), &d),
        Tensor::<2>::random([384, 1152], Distribution::Normal(0.0, 1.0), &d),
    );
    // x · Wᵀ and the pair times its transpose are split into column blocks by the kernel, x · W
    // is threaded by gemm; the transposed pair times the pair runs one matrix per thread on two
    // threads and is threaded by gemm on three. On two
    // rows gemm sums a 64-column block's 1152 products in other depth blocks than all 384
    // columns', so that product is right only if it is split into the same blocks on one
    // thread as on several.
    let products = || {
        kernels::on_compute_pool(|| {
            [
                kernels::matmul(x.clone(), w.clone().transpose()).into_data(),
                kernels::matmul(x.clone(), w.clone().transpose().reshape([256, 200])).into_data(),
                kernels::matmul(pair.clone(), pair.clone().swap_dims(1, 2)).into_data(),
                kernels::matmul(pair.clone().swap_dims(1, 2), pair.clone()).into_data(),
                kernels::matmul(rows.clone(), weight.clone().transpose()).into_data(),
            ]
        })
    };
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a thread pool")
            .install(products)
    };
    let one = on(1);
    for threads in [2, 3] {
        assert_eq!(on(threads), one, "{threads} threads differ from one");
    }
}

#[test]
fn the_compute_pool_passes_a_panic_on_instead_of_waiting_for_its_helpers() {
    // The pool's other threads poll for work until the work ends; were a panic to skip telling
    // them, the scope would wait for them for ever.
    let (sender, receiver) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .expect("a thread pool");
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pool.install(|| {
                kernels::on_compute_pool(|| {
                    let x = Tensor::<2>::random([300, 256], Distribution::Default, &Device::flex());
                    let product = kernels::matmul(x.clone(), x.transpose());
                    panic!("the work fails after {:?}", product.dims())
                })
            })
        }));
        sender.send(outcome.is_err()).ok();
    });
    let panicked = receiver
        .recv_timeout(std::time::Duration::from_secs(60))
        .expect("on_compute_pool returns from a panicking work");
    assert!(panicked, "the work's panic reaches the caller");
}

#[test]
fn embedding_matches_burn_with_repeated_and_unused_ids() {
    // Ids 3 and 9 repeat, so their rows sum several gradients; most of the 40 rows are unused
    // and the 40 × 500 gradient spans several chunks of the pass.
    let ids = [[3, 9, 0, 3], [9, 39, 3, 1]];
    let d = device();
    let table = random([40, 500], &d);
    let tracked_ids = Tensor::<2, Int>::from_data(ids, &d);
    let projection = Tensor::<3>::random([2, 4, 500], Distribution::Normal(0.0, 1.0), &d);
    let (ours, our_grad) = value_and_grads(
        |t| kernels::embedding(t[0].clone(), tracked_ids.clone()),
        std::slice::from_ref(&table),
        &projection,
    );
    let (theirs, their_grad) = value_and_grads(
        |t| reference::embedding(t[0].clone(), tracked_ids.clone()),
        std::slice::from_ref(&table),
        &projection,
    );
    assert_eq!(ours.into_data(), theirs.into_data(), "rows differ");
    let err = relative_error(our_grad[0].clone(), their_grad[0].clone());
    assert!(err < 1e-6, "table gradient differs by {err:e}");

    // Without autodiff.
    let plain = Device::flex();
    let (table, ids) = (
        Tensor::<2>::from_data(table.to_data(), &plain),
        Tensor::<2, Int>::from_data(ids, &plain),
    );
    assert_eq!(
        kernels::embedding(table.clone(), ids.clone()).into_data(),
        reference::embedding(table, ids).into_data()
    );
}

#[test]
fn matmul_over_an_empty_inner_axis_is_zero() {
    let d = Device::flex();
    let out = kernels::matmul(
        Tensor::<2>::zeros([3, 0], &d),
        Tensor::<2>::zeros([0, 4], &d),
    );
    assert_eq!(out.dims(), [3, 4]);
    assert_eq!(out.abs().sum().into_scalar::<f32>(), 0.0);
}

#[test]
fn linear_matches_the_layer_forward_with_and_without_bias() {
    let d = device();
    for bias in [true, false] {
        let layer: Linear = LinearConfig::new(24, 40).with_bias(bias).init(&d);
        let x = random([2, 7, 24], &d);
        let ours = kernels::linear(&layer, x.clone());
        let theirs = layer.forward(x.clone());
        assert!(relative_error(ours.clone(), theirs.clone()) < 1e-5);

        // The weight and bias gradients, through the module's parameters.
        let grads = ours.sum().backward();
        let reference_grads = theirs.sum().backward();
        let weight = |g| {
            Tensor::<2>::from_data(
                layer.weight.val().grad(g).unwrap().into_data(),
                &Device::flex(),
            )
        };
        assert!(relative_error(weight(&grads), weight(&reference_grads)) < 1e-5);
        if let Some(b) = &layer.bias {
            let bias_grad =
                |g| Tensor::<1>::from_data(b.val().grad(g).unwrap().into_data(), &Device::flex());
            assert!(relative_error(bias_grad(&grads), bias_grad(&reference_grads)) < 1e-5);
        }
        let input = |g| Tensor::<3>::from_data(x.grad(g).unwrap().into_data(), &Device::flex());
        assert!(relative_error(input(&grads), input(&reference_grads)) < 1e-5);
    }
}

#[test]
fn gelu_variants_match_the_composed_ops() {
    let d = device();
    // Wide enough to span several parallel chunks, including the tails.
    let x = random([3, 129, 301], &d);
    assert_agree(
        "gelu tanh",
        |t| kernels::gelu_tanh(t[0].clone()),
        |t| reference::gelu_tanh(t[0].clone()),
        std::slice::from_ref(&x),
        1e-5,
    );
    assert_agree(
        "gelu erf",
        |t| kernels::gelu_erf(t[0].clone()),
        |t| reference::gelu_erf(t[0].clone()),
        std::slice::from_ref(&x),
        1e-5,
    );
    let up = random([3, 129, 301], &d);
    assert_agree(
        "GeGLU",
        |t| kernels::gelu_glu(t[0].clone(), t[1].clone()),
        |t| reference::gelu_glu(t[0].clone(), t[1].clone()),
        &[x, up],
        1e-5,
    );
}

#[test]
fn gelu_tanh_is_hf_gelu_pytorch_tanh() {
    // torch.nn.functional.gelu(x, approximate="tanh") at these points (torch 2.9.1, f32).
    let x = [-4.0f32, -1.5, -0.25, 0.0, 0.3, 1.0, 2.5, 6.0];
    let expected = [
        -7.021_427e-5f32,
        -0.100_428_43,
        -0.100_324_646,
        0.0,
        0.185_370_94,
        0.841_192,
        2.484_915_7,
        6.0,
    ];
    let out = kernels::gelu_tanh(Tensor::<1>::from_floats(x, &Device::flex()));
    let err = relative_error(out, Tensor::from_floats(expected, &Device::flex()));
    assert!(err < 1e-5, "{err:e}");
}

#[test]
fn rms_normalize_matches_the_composed_op() {
    let d = device();
    let x = random([2, 45, 768], &d);
    assert_agree(
        "rms",
        |t| kernels::rms_normalize(t[0].clone(), 1e-6),
        |t| reference::rms_normalize(t[0].clone(), 1e-6),
        &[x],
        1e-5,
    );
    // A non-contiguous input (a transposed view) is read correctly.
    let y = random([2, 64, 45], &d);
    assert_agree(
        "rms strided",
        |t| kernels::rms_normalize(t[0].clone().swap_dims(1, 2), 1e-6),
        |t| reference::rms_normalize(t[0].clone().swap_dims(1, 2), 1e-6),
        &[y],
        1e-5,
    );
}

#[test]
fn parameters_reach_the_kernels_through_param_values() {
    // A `Param` (as LoRA reparameterises it) is just a tracked tensor to the kernels.
    let d = device();
    let weight = Param::from_tensor(Tensor::<2>::random([8, 4], Distribution::Default, &d));
    let x = Tensor::<2>::random([5, 8], Distribution::Default, &d);
    let grads = kernels::matmul(x, weight.val()).sum().backward();
    assert!(weight.val().grad(&grads).is_some());
}

#[test]
fn masked_softmax_matches_mask_fill_and_softmax() {
    use burn::tensor::Bool;
    let d = device();
    let (batch, heads, groups, q_len, k_len) = (2, 2, 3, 5, 7);
    let scores = random([batch, heads, groups * q_len, k_len], &d);
    // Random visibility, with query 1 of the first sample seeing nothing (a padding row).
    let flags: Vec<bool> = (0..batch * q_len * k_len)
        .map(|i| i / k_len != 1 && (i * 7919) % 5 != 0)
        .collect();
    let visible = Tensor::<3, Bool>::from_data(TensorData::new(flags, [batch, q_len, k_len]), &d);
    let scale = 0.125;
    let mask = visible.clone();
    let fused = move |t: Vec<Tensor<4>>| kernels::masked_softmax(t[0].clone(), mask.clone(), scale);
    let mask = visible.clone();
    let composed =
        move |t: Vec<Tensor<4>>| reference::masked_softmax(t[0].clone(), mask.clone(), scale);
    assert_agree(
        "masked softmax",
        fused,
        composed,
        std::slice::from_ref(&scores),
        1e-5,
    );

    // The row with nothing visible is a uniform average, not NaN.
    let probs = kernels::masked_softmax(scores, visible, scale);
    let row = probs
        .slice([0..1, 0..1, 1..2, 0..k_len])
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    assert!(
        row.iter().all(|&p| (p - 1.0 / k_len as f32).abs() < 1e-6),
        "{row:?}"
    );
}

#[test]
fn square_sum_matches_the_composed_sum() {
    let d = Device::flex();
    let x = Tensor::<2>::random([301, 257], Distribution::Normal(0.0, 2.0), &d);
    let ours = kernels::square_sum(x.clone()).into_scalar::<f32>();
    let theirs = x.square().sum().into_scalar::<f32>();
    assert!((ours - theirs).abs() <= 1e-5 * theirs, "{ours} vs {theirs}");
}

/// Split-half cos/sin tables [batch, 1, seq, head_dim] at positions 0..batch·seq, each
/// frequency θ^(−2i/head_dim) appearing in both halves, as HF Gemma builds them.
fn rope_tables(
    batch: usize,
    seq: usize,
    head_dim: usize,
    device: &Device,
) -> (Tensor<4>, Tensor<4>) {
    let half = head_dim / 2;
    let angles: Vec<f32> = (0..batch * seq)
        .flat_map(|position| {
            (0..head_dim).map(move |j| {
                let frequency = 10_000f64.powf(-2.0 * (j % half) as f64 / head_dim as f64);
                (position as f64 * frequency) as f32
            })
        })
        .collect();
    let table = |f: fn(f32) -> f32| {
        let values: Vec<f32> = angles.iter().map(|&a| f(a)).collect();
        Tensor::<4>::from_data(TensorData::new(values, [batch, 1, seq, head_dim]), device)
    };
    (table(f32::cos), table(f32::sin))
}

#[test]
fn rope_matches_the_composed_rotation_on_a_transposed_view() {
    let d = device();
    let (batch, seq, heads, head_dim) = (2, 11, 3, 16);
    let (cos, sin) = rope_tables(batch, seq, head_dim, &d);
    // Heads as the decoder makes them: a projection [b, s, h·d] viewed as [b, h, s, d].
    let x = random([batch, seq, heads * head_dim], &d);
    let heads_of = move |t: Tensor<3>| t.reshape([batch, seq, heads, head_dim]).swap_dims(1, 2);
    let (c, s) = (cos.clone(), sin.clone());
    let fused =
        move |t: Vec<Tensor<3>>| kernels::rope(heads_of(t[0].clone()), c.clone(), s.clone());
    let composed =
        move |t: Vec<Tensor<3>>| reference::rope(heads_of(t[0].clone()), cos.clone(), sin.clone());
    assert_agree("rope", fused, composed, &[x], 1e-5);
}

#[test]
fn layer_norm_matches_burns_layer_norm() {
    let d = device();
    // Rows offset from zero, so a one-pass variance would lose digits.
    let x = random([3, 41, 384], &d) + 4.0;
    let weight = random([384], &d);
    let bias = random([384], &d);
    let weight_2 = weight.clone().reshape([1, 384]);
    let bias_2 = bias.clone().reshape([1, 384]);
    // The parameters ride along as rows of a [3, 384]-shaped input list; split them back out.
    let inputs = [x.clone().reshape([123, 384]), weight_2, bias_2];
    let run = |f: fn(Tensor<2>, Tensor<1>, Tensor<1>, f64) -> Tensor<2>| {
        move |t: Vec<Tensor<2>>| {
            f(
                t[0].clone(),
                t[1].clone().reshape([384]),
                t[2].clone().reshape([384]),
                1e-6,
            )
        }
    };
    assert_agree(
        "layer norm",
        run(kernels::layer_norm::<2>),
        run(reference::layer_norm::<2>),
        &inputs,
        1e-5,
    );
}

#[test]
#[should_panic(expected = "head width 5 is odd")]
fn rope_refuses_an_odd_head_width() {
    // The split-half rotation pairs two values with two and would leave each row's fifth slot
    // unwritten (uninitialised memory in the output).
    let d = Device::flex();
    let (cos, sin) = rope_tables(1, 3, 5, &d);
    let x = Tensor::<4>::random([1, 2, 3, 5], Distribution::Default, &d);
    kernels::rope(x, cos, sin);
}

#[test]
fn attention_matches_burns_attention_op() {
    let d = device();
    let (q, k, v) = (
        random([2, 3, 17, 16], &d),
        random([2, 3, 17, 16], &d),
        random([2, 3, 17, 16], &d),
    );
    assert_agree(
        "attention",
        |t| kernels::attention(t[0].clone(), t[1].clone(), t[2].clone(), 0.25),
        |t| reference::attention(t[0].clone(), t[1].clone(), t[2].clone(), 0.25),
        &[q, k, v],
        1e-5,
    );
}
