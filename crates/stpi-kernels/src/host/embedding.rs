//! The token-embedding lookup, and the table's gradient built over the pool.

use std::mem::MaybeUninit;

use burn::backend::flex::FlexTensor;
use burn::tensor::{DType, Shape};

use super::{contiguous, dense, par_fill, tensor, values, written};

/// Token ids as rows of a table of `rows` rows.
fn row_indices(ids: &FlexTensor, rows: usize) -> Vec<usize> {
    let ids = contiguous(ids);
    let (start, len) = (ids.layout().start_offset(), ids.layout().num_elements());
    let row = |id: i64| {
        assert!(
            (0..rows as i64).contains(&id),
            "embedding: token id {id} outside the table's {rows} rows"
        );
        id as usize
    };
    match ids.dtype() {
        DType::I64 => ids.storage::<i64>()[start..start + len]
            .iter()
            .map(|&id| row(id))
            .collect(),
        DType::I32 => ids.storage::<i32>()[start..start + len]
            .iter()
            .map(|&id| row(id.into()))
            .collect(),
        other => panic!("embedding: token ids must be i64 or i32, not {other:?}"),
    }
}

/// Rows of `table` [rows, width] at `ids` [..] → [.., width].
pub(crate) fn embedding(table: &FlexTensor, ids: &FlexTensor) -> FlexTensor {
    let table = dense(table);
    let (rows, width) = (table.layout().shape()[0], table.layout().shape()[1]);
    let (values, index) = (values(&table), row_indices(ids, rows));
    let fill = |start: usize, slots: &mut [MaybeUninit<f32>]| {
        for (row_out, &id) in slots.chunks_mut(width).zip(&index[start / width.max(1)..]) {
            for (slot, &v) in row_out
                .iter_mut()
                .zip(&values[id * width..(id + 1) * width])
            {
                slot.write(v);
            }
        }
    };
    // SAFETY: the output has one `width`-long row per id and chunks hold whole rows, so each
    // output row meets its id and copies a table row of its own length into every slot.
    let out = unsafe { par_fill(index.len() * width, width, fill) };
    let mut dims = ids.layout().shape().to_vec();
    dims.push(width);
    tensor(out, Shape::from(dims))
}

/// ∂L/∂table of [`embedding`] from ∂L/∂out [.., width]: row r sums the gradients of the tokens
/// with id r, in token order. Each chunk of rows zeroes and fills itself, so the table's
/// gradient is built over the pool in one pass.
pub(crate) fn embedding_backward(grad: &FlexTensor, ids: &FlexTensor, rows: usize) -> FlexTensor {
    let grad = dense(grad);
    let width = grad.layout().shape()[grad.layout().num_dims() - 1];
    let (grads, index) = (values(&grad), row_indices(ids, rows));
    // Tokens by row; the sort is stable, so within a row they stay in token order.
    let mut by_row: Vec<usize> = (0..index.len()).collect();
    by_row.sort_by_key(|&t| index[t]);
    let fill = |start: usize, slots: &mut [MaybeUninit<f32>]| {
        slots.fill(MaybeUninit::new(0.0));
        // SAFETY: `fill` has just written every slot of the chunk.
        let slots = unsafe { written(slots) };
        let first = start / width.max(1);
        let end = first + slots.len() / width.max(1);
        let from = by_row.partition_point(|&t| index[t] < first);
        for &t in by_row[from..].iter().take_while(|&&t| index[t] < end) {
            let row = &mut slots[(index[t] - first) * width..][..width];
            for (acc, &g) in row.iter_mut().zip(&grads[t * width..(t + 1) * width]) {
                *acc += g;
            }
        }
    };
    // SAFETY: each chunk zeroes all of its slots before it adds into them.
    let out = unsafe { par_fill(rows * width, width, fill) };
    tensor(out, Shape::from(vec![rows, width]))
}
