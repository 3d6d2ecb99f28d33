//! The fused kernels under autodiff: each op records one backward step that calls the matching
//! host derivative, instead of the chain of elementwise steps the composed op would record.

use burn::backend::Flex;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind, binary, unary};
use burn::backend::autodiff::{Autodiff, NodeId};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::{BoolTensor, FloatTensor, IntTensor};

use crate::extension::FusedOps;
use crate::host;

/// The last two axes swapped, as a layout change only.
fn transposed(tensor: FlexTensor) -> FlexTensor {
    let rank = tensor.layout().num_dims();
    tensor.transpose(rank - 2, rank - 1)
}

/// `a · b`, laid out like the operand whose gradient it is: when that operand is a transposed
/// view (the tied LM head's embedding table, attention's kᵀ), the product is computed as
/// (bᵀ · aᵀ)ᵀ, so the gradient comes back dense in the layout of the tensor that was transposed
/// and neither the transpose's backward nor the sum into that tensor's gradient makes a
/// strided pass over it.
fn product_like(a: FlexTensor, b: FlexTensor, operand_transposed: bool) -> FlexTensor {
    if operand_transposed {
        transposed(host::matmul(&transposed(b), &transposed(a)))
    } else {
        host::matmul(&a, &b)
    }
}

#[derive(Debug)]
struct Matmul;

impl Backward<Flex, 2> for Matmul {
    /// The operands, each kept only when the other one needs a gradient, and whether each is a
    /// transposed view.
    type State = (Option<NodeId>, Option<NodeId>, [bool; 2]);

    fn backward(
        self,
        ops: Ops<Self::State, 2>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let (lhs, rhs, [lhs_transposed, rhs_transposed]) = ops.state;
        let lhs: Option<FlexTensor> = lhs.map(|id| checkpointer.retrieve_node_output(id));
        let rhs: Option<FlexTensor> = rhs.map(|id| checkpointer.retrieve_node_output(id));
        binary::<Flex, _, _>(
            ops.parents,
            ops.node,
            grads,
            |grad| {
                let rhs = rhs.expect("kept for the lhs gradient");
                product_like(grad, transposed(rhs), lhs_transposed)
            },
            |grad| {
                let lhs = lhs.expect("kept for the rhs gradient");
                product_like(transposed(lhs), grad, rhs_transposed)
            },
        );
    }
}

#[derive(Debug)]
struct Gelu;

impl Backward<Flex, 1> for Gelu {
    type State = (NodeId, bool);

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let (input, exact) = ops.state;
        let x: FlexTensor = checkpointer.retrieve_node_output(input);
        unary::<Flex, _>(ops.parents, ops.node, grads, |grad| {
            host::gelu_backward(&x, &grad, exact)
        });
    }
}

#[derive(Debug)]
struct GeluGlu;

impl Backward<Flex, 2> for GeluGlu {
    type State = (NodeId, NodeId);

    fn backward(
        self,
        ops: Ops<Self::State, 2>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let gate: FlexTensor = checkpointer.retrieve_node_output(ops.state.0);
        let up: FlexTensor = checkpointer.retrieve_node_output(ops.state.1);
        let grad = grads.consume::<Flex>(&ops.node);
        let (d_gate, d_up) = host::gelu_glu_backward(&gate, &up, &grad);
        let [gate_node, up_node] = ops.parents;
        if let Some(node) = gate_node {
            grads.register::<Flex>(node.id, d_gate);
        }
        if let Some(node) = up_node {
            grads.register::<Flex>(node.id, d_up);
        }
    }
}

#[derive(Debug)]
struct RmsNormalize;

impl Backward<Flex, 1> for RmsNormalize {
    type State = (NodeId, f64);

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let (input, eps) = ops.state;
        let x: FlexTensor = checkpointer.retrieve_node_output(input);
        unary::<Flex, _>(ops.parents, ops.node, grads, |grad| {
            host::rms_normalize_backward(&x, &grad, eps)
        });
    }
}

#[derive(Debug)]
struct MaskedSoftmax;

impl Backward<Flex, 1> for MaskedSoftmax {
    /// The probabilities (the op's output), the mask and the scale.
    type State = (FlexTensor, FlexTensor, f32);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (probs, visible, scale) = ops.state;
        unary::<Flex, _>(ops.parents, ops.node, grads, |grad| {
            host::masked_softmax_backward(&probs, &visible, &grad, scale)
        });
    }
}

#[derive(Debug)]
struct Rope;

impl Backward<Flex, 1> for Rope {
    /// The cos and sin tables.
    type State = (FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (cos, sin) = ops.state;
        unary::<Flex, _>(ops.parents, ops.node, grads, |grad| {
            host::rope(&grad, &cos, &sin, -1.0)
        });
    }
}

#[derive(Debug)]
struct Embedding;

impl Backward<Flex, 1> for Embedding {
    /// The token ids and the table's row count.
    type State = (FlexTensor, usize);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (ids, rows) = ops.state;
        unary::<Flex, _>(ops.parents, ops.node, grads, |grad| {
            host::embedding_backward(&grad, &ids, rows)
        });
    }
}

#[derive(Debug)]
struct LayerNorm;

impl Backward<Flex, 3> for LayerNorm {
    /// x, weight, and eps.
    type State = (NodeId, NodeId, f64);

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let (x, weight, eps) = ops.state;
        let x: FlexTensor = checkpointer.retrieve_node_output(x);
        let weight: FlexTensor = checkpointer.retrieve_node_output(weight);
        let grad = grads.consume::<Flex>(&ops.node);
        let (dx, dw, db) = host::layer_norm_backward(&x, &weight, &grad, eps);
        for (parent, value) in ops.parents.into_iter().zip([dx, dw, db]) {
            if let Some(node) = parent {
                grads.register::<Flex>(node.id, value);
            }
        }
    }
}

impl<C: CheckpointStrategy> FusedOps for Autodiff<Flex, C> {
    fn fused_matmul(lhs: FloatTensor<Self>, rhs: FloatTensor<Self>) -> FloatTensor<Self> {
        let (lhs_tracked, rhs_tracked) = (lhs.is_tracked(), rhs.is_tracked());
        match Matmul
            .prepare::<C>([lhs.node(), rhs.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(mut prep) => {
                let lhs_state = rhs_tracked.then(|| prep.checkpoint(&lhs));
                let rhs_state = lhs_tracked.then(|| prep.checkpoint(&rhs));
                let layouts = [
                    host::is_transposed(lhs.primitive()),
                    host::is_transposed(rhs.primitive()),
                ];
                let output = host::matmul(lhs.primitive(), rhs.primitive());
                prep.finish((lhs_state, rhs_state, layouts), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(host::matmul(lhs.primitive(), rhs.primitive())),
        }
    }

    fn fused_gelu(x: FloatTensor<Self>, exact: bool) -> FloatTensor<Self> {
        match Gelu.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(mut prep) => {
                let state = (prep.checkpoint(&x), exact);
                prep.finish(state, host::gelu(x.primitive(), exact))
            }
            OpsKind::UnTracked(prep) => prep.finish(host::gelu(x.primitive(), exact)),
        }
    }

    fn fused_gelu_glu(gate: FloatTensor<Self>, up: FloatTensor<Self>) -> FloatTensor<Self> {
        match GeluGlu
            .prepare::<C>([gate.node(), up.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(mut prep) => {
                let state = (prep.checkpoint(&gate), prep.checkpoint(&up));
                prep.finish(state, host::gelu_glu(gate.primitive(), up.primitive()))
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(host::gelu_glu(gate.primitive(), up.primitive()))
            }
        }
    }

    fn fused_rms_normalize(x: FloatTensor<Self>, eps: f64) -> FloatTensor<Self> {
        match RmsNormalize
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(mut prep) => {
                let state = (prep.checkpoint(&x), eps);
                prep.finish(state, host::rms_normalize(x.primitive(), eps))
            }
            OpsKind::UnTracked(prep) => prep.finish(host::rms_normalize(x.primitive(), eps)),
        }
    }

    fn fused_masked_softmax(
        scores: FloatTensor<Self>,
        visible: BoolTensor<Self>,
        scale: f32,
    ) -> FloatTensor<Self> {
        let probs = host::masked_softmax(scores.primitive(), &visible, scale);
        match MaskedSoftmax
            .prepare::<C>([scores.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => prep.finish((probs.clone(), visible, scale), probs),
            OpsKind::UnTracked(prep) => prep.finish(probs),
        }
    }

    /// Differentiable through the composed ops; the fused pass serves gradients, which live
    /// outside autodiff.
    fn fused_square_sum(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let square = Self::float_mul(x.clone(), x);
        Self::float_sum(square)
    }

    fn fused_rope(
        x: FloatTensor<Self>,
        cos: FloatTensor<Self>,
        sin: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        let (cos, sin) = (cos.into_primitive(), sin.into_primitive());
        let out = host::rope(x.primitive(), &cos, &sin, 1.0);
        match Rope.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((cos, sin), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }

    fn fused_embedding(table: FloatTensor<Self>, ids: IntTensor<Self>) -> FloatTensor<Self> {
        let out = host::embedding(table.primitive(), &ids);
        let rows = table.primitive().layout().shape()[0];
        match Embedding
            .prepare::<C>([table.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => prep.finish((ids, rows), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }

    fn fused_layer_norm(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        eps: f64,
    ) -> FloatTensor<Self> {
        let out = host::layer_norm(x.primitive(), weight.primitive(), bias.primitive(), eps);
        match LayerNorm
            .prepare::<C>([x.node(), weight.node(), bias.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(mut prep) => {
                let state = (prep.checkpoint(&x), prep.checkpoint(&weight), eps);
                prep.finish(state, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}
