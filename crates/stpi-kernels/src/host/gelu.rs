//! GELU (tanh-approximate and erf-exact) and GeGLU, elementwise, with their derivatives.

use std::mem::MaybeUninit;

use burn::backend::flex::FlexTensor;

use super::exp_erf::{erf, exp};
use super::{dense, par_fill, par_fill2, tensor, values};

/// √(2/π), the tanh-GELU's inner scale.
const SQRT_2_OVER_PI: f32 = 0.797_884_6;
const GELU_CUBIC: f32 = 0.044_715;

/// tanh-GELU and its derivative at `x`, through `0.5·(1 + tanh(u)) = σ(2u)`.
#[inline(always)]
fn gelu_tanh(x: f32) -> (f32, f32) {
    let x2 = x * x;
    let two_u = 2.0 * SQRT_2_OVER_PI * x * (1.0 + GELU_CUBIC * x2);
    let s = 1.0 / (1.0 + exp(-two_u));
    let d_two_u = 2.0 * SQRT_2_OVER_PI * (1.0 + 3.0 * GELU_CUBIC * x2);
    (x * s, s + x * s * (1.0 - s) * d_two_u)
}

/// Exact (erf) GELU and its derivative at `x`.
#[inline(always)]
fn gelu_erf(x: f32) -> (f32, f32) {
    let cdf = 0.5 * (1.0 + erf(x * core::f32::consts::FRAC_1_SQRT_2));
    let pdf = exp(-0.5 * x * x)
        * (0.5 * core::f32::consts::FRAC_2_SQRT_PI * core::f32::consts::FRAC_1_SQRT_2);
    (x * cdf, cdf + x * pdf)
}

/// GELU of every element: tanh approximation or, if `exact`, erf.
#[expect(
    clippy::redundant_closure,
    reason = "a function item's `Fn::call` shim stays out of line and the loop stays scalar"
)]
pub(crate) fn gelu(x: &FlexTensor, exact: bool) -> FlexTensor {
    // Each branch instantiates the pass with a closure, which (unlike a function item's
    // `Fn::call` shim) inlines into the loop, so the loop vectorises.
    if exact {
        map_gelu(x, |v| gelu_erf(v))
    } else {
        map_gelu(x, |v| gelu_tanh(v))
    }
}

fn map_gelu(x: &FlexTensor, f: impl Fn(f32) -> (f32, f32) + Sync) -> FlexTensor {
    let x = dense(x);
    let xs = values(&x);
    let fill = |start: usize, slots: &mut [MaybeUninit<f32>]| {
        for (slot, &v) in slots.iter_mut().zip(&xs[start..]) {
            slot.write(f(v).0);
        }
    };
    // SAFETY: a chunk of the output starting at `start` is no longer than `xs[start..]` (both
    // have `xs.len()` elements), so the zip writes every slot.
    let out = unsafe { par_fill(xs.len(), 1, fill) };
    tensor(out, x.layout().shape().clone())
}

/// ∂L/∂x of [`gelu`] given ∂L/∂y.
#[expect(
    clippy::redundant_closure,
    reason = "a function item's `Fn::call` shim stays out of line and the loop stays scalar"
)]
pub(crate) fn gelu_backward(x: &FlexTensor, grad: &FlexTensor, exact: bool) -> FlexTensor {
    if exact {
        map_gelu_slope(x, grad, |v| gelu_erf(v))
    } else {
        map_gelu_slope(x, grad, |v| gelu_tanh(v))
    }
}

fn map_gelu_slope(
    x: &FlexTensor,
    grad: &FlexTensor,
    f: impl Fn(f32) -> (f32, f32) + Sync,
) -> FlexTensor {
    let (x, grad) = (dense(x), dense(grad));
    let (xs, gs) = (values(&x), values(&grad));
    assert_eq!(
        xs.len(),
        gs.len(),
        "GELU backward: gradient and input differ in size"
    );
    let fill = |start: usize, slots: &mut [MaybeUninit<f32>]| {
        for ((slot, &v), &g) in slots.iter_mut().zip(&xs[start..]).zip(&gs[start..]) {
            slot.write(g * f(v).1);
        }
    };
    // SAFETY: `xs` and `gs` have the output's length (asserted), so from `start` on both are at
    // least as long as the chunk and the zip writes every slot.
    let out = unsafe { par_fill(xs.len(), 1, fill) };
    tensor(out, x.layout().shape().clone())
}

/// GeGLU: tanh-GELU(gate) · up, elementwise over equal shapes.
pub(crate) fn gelu_glu(gate: &FlexTensor, up: &FlexTensor) -> FlexTensor {
    let (gate, up) = (dense(gate), dense(up));
    assert_eq!(
        gate.layout().shape(),
        up.layout().shape(),
        "GeGLU: gate and up differ in shape"
    );
    let (gs, us) = (values(&gate), values(&up));
    let fill = |start: usize, slots: &mut [MaybeUninit<f32>]| {
        for ((slot, &g), &u) in slots.iter_mut().zip(&gs[start..]).zip(&us[start..]) {
            slot.write(gelu_tanh(g).0 * u);
        }
    };
    // SAFETY: gate and up have the same shape (asserted), so from `start` on both are at least
    // as long as the output's chunk and the zip writes every slot.
    let out = unsafe { par_fill(gs.len(), 1, fill) };
    tensor(out, gate.layout().shape().clone())
}

/// (∂L/∂gate, ∂L/∂up) of [`gelu_glu`] given ∂L/∂y, in one pass.
pub(crate) fn gelu_glu_backward(
    gate: &FlexTensor,
    up: &FlexTensor,
    grad: &FlexTensor,
) -> (FlexTensor, FlexTensor) {
    let (gate, up, grad) = (dense(gate), dense(up), dense(grad));
    let (gs, us, ds) = (values(&gate), values(&up), values(&grad));
    let fill = |start: usize, sg: &mut [MaybeUninit<f32>], su: &mut [MaybeUninit<f32>]| {
        let end = start + sg.len();
        for (i, (slot_g, slot_u)) in (start..end).zip(sg.iter_mut().zip(su.iter_mut())) {
            let (value, slope) = gelu_tanh(gs[i]);
            slot_g.write(ds[i] * us[i] * slope);
            slot_u.write(ds[i] * value);
        }
    };
    // SAFETY: the two chunks have equal lengths, and the loop writes slot `i − start` of both
    // for every `i` in `start..start + len`, or panics on an out-of-range input index first.
    let (d_gate, d_up) = unsafe { par_fill2(gs.len(), fill) };
    let shape = gate.layout().shape().clone();
    (tensor(d_gate, shape.clone()), tensor(d_up, shape))
}
