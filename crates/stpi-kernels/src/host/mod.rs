//! The kernels themselves, on Flex tensors: a strided batched matmul that writes its output
//! once, and row- or element-parallel passes, with their derivatives, for GELU, GeGLU, RMS and
//! layer normalisation, RoPE, the masked softmax and the embedding lookup, plus Σx²; `exp` and
//! `erf` are branch-free polynomials so that those passes vectorise.
//!
//! Every pass splits its output into fixed chunks over the rayon pool, so a result never
//! depends on the thread count or on scheduling (bit-exact resume and data-parallel runs rely
//! on that). Outputs are written into uninitialised capacity: Flex's own `empty` zero-fills a
//! byte vector and then copies it into an aligned one, which cost a fifth of a CPU training
//! step's single-threaded time.

mod embedding;
mod exp_erf;
mod gelu;
mod matmul;
mod norms;
mod reduce;
mod rope;
mod softmax;

pub(crate) use embedding::{embedding, embedding_backward};
pub(crate) use gelu::{gelu, gelu_backward, gelu_glu, gelu_glu_backward};
pub(crate) use matmul::{is_transposed, matmul};
pub(crate) use norms::{layer_norm, layer_norm_backward, rms_normalize, rms_normalize_backward};
pub(crate) use reduce::square_sum;
pub(crate) use rope::rope;
pub(crate) use softmax::{MASKED_SCORE, masked_softmax, masked_softmax_backward};

use std::mem::MaybeUninit;

use burn::backend::flex::{FlexTensor, Layout};
use burn::tensor::{Bytes, DType, Shape};
use rayon::prelude::*;

/// Elements per parallel chunk of an elementwise pass: large enough that the split costs
/// nothing next to the work, small enough to spread a [676, 3072] activation over the pool.
const CHUNK: usize = 1 << 14;

/// `tensor` laid out densely, copied only when its layout is not already.
fn contiguous(tensor: &FlexTensor) -> FlexTensor {
    if tensor.is_contiguous() {
        tensor.clone()
    } else {
        tensor.to_contiguous()
    }
}

/// A contiguous f32 view of `tensor`.
fn dense(tensor: &FlexTensor) -> FlexTensor {
    assert_eq!(tensor.dtype(), DType::F32, "fused kernels take f32 tensors");
    contiguous(tensor)
}

/// `slots` as the values written into them.
///
/// # Safety
/// Every slot must have been written.
unsafe fn written(slots: &mut [MaybeUninit<f32>]) -> &mut [f32] {
    // SAFETY: `MaybeUninit<f32>` has the size and alignment of `f32`, so the cast keeps the
    // slice's length and bounds; the caller guarantees that every slot is initialised, and the
    // returned borrow is the input's, so nothing else reaches the slots meanwhile.
    unsafe { &mut *(slots as *mut [MaybeUninit<f32>] as *mut [f32]) }
}

fn values(tensor: &FlexTensor) -> &[f32] {
    let start = tensor.layout().start_offset();
    &tensor.storage::<f32>()[start..start + tensor.layout().num_elements()]
}

fn tensor(values: Vec<f32>, shape: Shape) -> FlexTensor {
    debug_assert_eq!(values.len(), shape.num_elements());
    FlexTensor::new(
        Bytes::from_elems(values),
        Layout::contiguous(shape),
        DType::F32,
    )
}

/// A vector of `len` values, each chunk of `CHUNK` (a multiple of `row` when rows must stay
/// whole) written once by `fill(first_index, chunk)` on the pool.
///
/// # Safety
/// `fill` must write every slot of each chunk it is given: the vector's length is set to `len`
/// over memory that only `fill` initialises.
unsafe fn par_fill(
    len: usize,
    row: usize,
    fill: impl Fn(usize, &mut [MaybeUninit<f32>]) + Sync,
) -> Vec<f32> {
    let chunk = (CHUNK / row.max(1)).max(1) * row.max(1);
    let mut out = Vec::with_capacity(len);
    let slots = &mut out.spare_capacity_mut()[..len];
    if len <= chunk {
        // One chunk: handing it to the pool would only add a thread hop.
        fill(0, slots);
    } else {
        slots
            .par_chunks_mut(chunk)
            .enumerate()
            .for_each(|(i, slots)| fill(i * chunk, slots));
    }
    // SAFETY: `out` has capacity `len`; the chunks cover 0..len, and the caller's `fill` has
    // written every slot of each (a panic in `fill` unwinds past this with the length still 0).
    unsafe { out.set_len(len) };
    out
}

/// Two outputs of `len` values written chunk by chunk in one pass, as [`par_fill`].
///
/// # Safety
/// `fill` must write every slot of both chunks it is given.
unsafe fn par_fill2(
    len: usize,
    fill: impl Fn(usize, &mut [MaybeUninit<f32>], &mut [MaybeUninit<f32>]) + Sync,
) -> (Vec<f32>, Vec<f32>) {
    let mut a = Vec::with_capacity(len);
    let mut b = Vec::with_capacity(len);
    a.spare_capacity_mut()[..len]
        .par_chunks_mut(CHUNK)
        .zip(b.spare_capacity_mut()[..len].par_chunks_mut(CHUNK))
        .enumerate()
        .for_each(|(i, (sa, sb))| fill(i * CHUNK, sa, sb));
    // SAFETY: both vectors have capacity `len`; the chunks cover 0..len in each, and the
    // caller's `fill` has written every slot of both.
    unsafe {
        a.set_len(len);
        b.set_len(len);
    }
    (a, b)
}

#[cfg(test)]
mod tests {
    //! Inputs that the kernels' `unsafe` code would turn into reads outside a storage or into
    //! output slots left unwritten are refused with a panic instead.

    use burn::backend::flex::{FlexTensor, Layout};
    use burn::tensor::{Bytes, DType, Shape, TensorData};

    fn filled(shape: &[usize]) -> FlexTensor {
        let len = shape.iter().product();
        super::tensor(vec![0.5; len], Shape::from(shape.to_vec()))
    }

    #[test]
    #[should_panic(expected = "lhs's layout reaches elements 0..=7 of a 6-element storage")]
    fn matmul_refuses_a_layout_that_reaches_past_its_storage() {
        // Flex's `Layout::new` takes any strides: a [2, 4] view of 6 values is constructible.
        let short = FlexTensor::new(
            Bytes::from_elems(vec![1.0f32; 6]),
            Layout::contiguous(Shape::from(vec![2, 4])),
            DType::F32,
        );
        super::matmul(&short, &filled(&[4, 3]));
    }

    #[test]
    #[should_panic(expected = "GELU backward: gradient and input differ in size")]
    fn gelu_backward_refuses_a_short_gradient() {
        super::gelu_backward(&filled(&[4, 8]), &filled(&[3, 8]), false);
    }

    #[test]
    #[should_panic(expected = "RMS backward: gradient and input differ in size")]
    fn rms_backward_refuses_a_short_gradient() {
        super::rms_normalize_backward(&filled(&[4, 8]), &filled(&[3, 8]), 1e-6);
    }

    #[test]
    #[should_panic(expected = "LayerNorm backward: gradient and input differ in size")]
    fn layer_norm_backward_refuses_a_short_gradient() {
        super::layer_norm_backward(&filled(&[4, 8]), &filled(&[8]), &filled(&[3, 8]), 1e-6);
    }

    #[test]
    #[should_panic(expected = "softmax backward: gradient and output differ in size")]
    fn softmax_backward_refuses_a_short_gradient() {
        let visible = FlexTensor::from_data(TensorData::from([[[true; 4]; 2]]));
        super::masked_softmax_backward(
            &filled(&[1, 1, 2, 4]),
            &visible,
            &filled(&[1, 1, 1, 4]),
            1.0,
        );
    }
}
