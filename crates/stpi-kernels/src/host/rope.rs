//! The split-half rotary embedding, forward and (as the inverse rotation) backward.

use std::mem::MaybeUninit;

use burn::backend::flex::FlexTensor;

use super::{dense, par_fill, tensor, values};

/// Rotary embedding in the split-half layout: with x = [x₁, x₂] along the last axis,
/// `[x₁·cos − x₂·sin, x₂·cos + x₁·sin]`, reading x [batch, heads, seq, head_dim] at its strides
/// (the heads come out of a projection as a transposed view) and cos/sin [batch, 1, seq,
/// head_dim] with equal halves. `sign = −1` rotates the other way, which is the backward pass:
/// the gradient of a rotation is the inverse rotation.
pub(crate) fn rope(x: &FlexTensor, cos: &FlexTensor, sin: &FlexTensor, sign: f32) -> FlexTensor {
    let x = if x.layout().strides()[3] == 1 {
        x.clone()
    } else {
        dense(x)
    };
    let (cos, sin) = (dense(cos), dense(sin));
    let shape = x.layout().shape().clone();
    let (heads, seq, width) = (shape[1], shape[2], shape[3]);
    // An odd width would leave each row's last slot unwritten.
    assert!(
        width.is_multiple_of(2),
        "rope: head width {width} is odd; the split-half rotation needs two equal halves"
    );
    let half = width / 2;
    assert_eq!(
        cos.layout().shape()[2],
        seq,
        "rope tables cover another sequence length"
    );
    assert_eq!(
        cos.layout().shape()[3],
        width,
        "rope tables have another head width"
    );
    let strides = x.layout().strides().to_vec();
    let (data, start) = (x.storage::<f32>(), x.layout().start_offset() as isize);
    let (cs, ss) = (values(&cos), values(&sin));
    let fill = |first: usize, slots: &mut [MaybeUninit<f32>]| {
        for (i, row_out) in slots.chunks_mut(width).enumerate() {
            let row = first / width + i;
            let (b, h, s) = (row / (heads * seq), (row / seq) % heads, row % seq);
            let offset =
                start + b as isize * strides[0] + h as isize * strides[1] + s as isize * strides[2];
            let xr = &data[offset as usize..offset as usize + width];
            let table = (b * seq + s) * width;
            let (c, sn) = (&cs[table..table + width], &ss[table..table + width]);
            let (out1, out2) = row_out.split_at_mut(half);
            for j in 0..half {
                out1[j].write(xr[j] * c[j] - sign * xr[half + j] * sn[j]);
                out2[j].write(xr[half + j] * c[half + j] + sign * xr[j] * sn[half + j]);
            }
        }
    };
    // SAFETY: chunks hold whole rows, and as `width` is even (asserted) the loop writes slots
    // j and half + j of each row for every j below half, which are all of them.
    let out = unsafe { par_fill(shape.num_elements(), width, fill) };
    tensor(out, shape)
}
