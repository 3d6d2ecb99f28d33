//! Layer checkpointing (`[memory] checkpointing = "layers"`): a training forward keeps only the
//! inputs of every transformer layer, and the backward pass recomputes each layer's forward,
//! from the top down, when its gradient is needed.
//!
//! Burn 0.22.1 has no user-level `checkpoint(fn)`, and its own gradient checkpointing
//! (`Device::gradient_checkpointing`) recomputes only ops marked memory-bound, never a matmul's
//! or a fused kernel's inputs. So the backward is done here in segments. While [`record`] runs
//! a forward, every [`segment`] (one layer) runs without a tape, on detached inputs and weights,
//! and hands its outputs on as fresh leaves; the rest of the forward (embeddings, norms, heads,
//! losses: the glue) is taped as usual. [`Recording::backward`] then backpropagates the loss
//! through the glue to those leaves, and walks the segments from the last: each one is run
//! again with a tape from its recorded inputs, and backpropagated from Σ ⟨output, gradient⟩,
//! which gives its weights' gradients and its inputs'. A tensor of the glue that feeds
//! segments is cut once ([`cut`]): segments see a leaf, and the glue below it is
//! backpropagated when the segments above are done.
//!
//! Outside [`record`] (inference, and the other modes) [`segment`] is a plain call and
//! [`cut`] the identity, so the graph of a run without layer checkpointing is unchanged.

use std::cell::RefCell;

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::tensor::{Gradients, Tensor};
use serde::{Deserialize, Serialize};

/// How a training step trades compute for activation memory.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Checkpointing {
    /// Everything autodiff keeps stays alive until backward.
    #[default]
    None,
    /// Burn's own gradient checkpointing: ops it marks memory-bound are recomputed.
    Ops,
    /// Every transformer layer is recomputed in backward from its input ([`record`]).
    Layers,
}

impl Checkpointing {
    pub fn name(self) -> &'static str {
        match self {
            Checkpointing::None => "none",
            Checkpointing::Ops => "ops",
            Checkpointing::Layers => "layers",
        }
    }
}

/// A tensor crossing a segment's boundary.
#[derive(Clone, Debug)]
pub enum Value {
    Rank2(Tensor<2>),
    Rank3(Tensor<3>),
    Rank4(Tensor<4>),
}

macro_rules! each {
    ($value:expr, $t:ident => $body:expr) => {
        match $value {
            Value::Rank2($t) => Value::Rank2($body),
            Value::Rank3($t) => Value::Rank3($body),
            Value::Rank4($t) => Value::Rank4($body),
        }
    };
}

impl Value {
    pub fn rank2(self) -> Tensor<2> {
        match self {
            Value::Rank2(t) => t,
            other => panic!("expected a rank-2 value, got {other:?}"),
        }
    }

    pub fn rank3(self) -> Tensor<3> {
        match self {
            Value::Rank3(t) => t,
            other => panic!("expected a rank-3 value, got {other:?}"),
        }
    }

    pub fn rank4(self) -> Tensor<4> {
        match self {
            Value::Rank4(t) => t,
            other => panic!("expected a rank-4 value, got {other:?}"),
        }
    }

    fn is_tracked(&self) -> bool {
        match self {
            Value::Rank2(t) => t.is_tracked(),
            Value::Rank3(t) => t.is_tracked(),
            Value::Rank4(t) => t.is_tracked(),
        }
    }

    fn is_leaf(&self) -> bool {
        match self {
            Value::Rank2(t) => t.is_require_grad(),
            Value::Rank3(t) => t.is_require_grad(),
            Value::Rank4(t) => t.is_require_grad(),
        }
    }

    fn detach(self) -> Self {
        each!(self, t => t.detach())
    }

    /// A new leaf holding the same values.
    fn leaf(self) -> Self {
        each!(self, t => t.detach().require_grad())
    }

    fn take_grad(&self, grads: &mut Gradients) -> Option<Value> {
        match self {
            Value::Rank2(t) => t.grad_remove(grads).map(Value::Rank2),
            Value::Rank3(t) => t.grad_remove(grads).map(Value::Rank3),
            Value::Rank4(t) => t.grad_remove(grads).map(Value::Rank4),
        }
    }

    fn add(self, other: Value) -> Value {
        match (self, other) {
            (Value::Rank2(a), Value::Rank2(b)) => Value::Rank2(a + b),
            (Value::Rank3(a), Value::Rank3(b)) => Value::Rank3(a + b),
            (Value::Rank4(a), Value::Rank4(b)) => Value::Rank4(a + b),
            (a, b) => panic!("gradients of different ranks: {a:?}, {b:?}"),
        }
    }

    /// Σ self · grad: backpropagated, it gives `self` exactly `grad` (the sum's and the
    /// product's backward steps multiply by 1).
    fn dot(self, grad: Value) -> Tensor<1> {
        match (self, grad) {
            (Value::Rank2(a), Value::Rank2(g)) => (a * g).sum(),
            (Value::Rank3(a), Value::Rank3(g)) => (a * g).sum(),
            (Value::Rank4(a), Value::Rank4(g)) => (a * g).sum(),
            (a, g) => panic!("a gradient of another rank: {a:?}, {g:?}"),
        }
    }
}

type Forward = Box<dyn Fn(Vec<Value>) -> Vec<Value>>;

struct Segment {
    /// As the forward gave them: leaves of the recording, or constants.
    inputs: Vec<Value>,
    /// Indices into [`Recording::leaves`].
    outputs: Vec<usize>,
    /// The layer's forward with its trainable weights.
    forward: Forward,
}

enum Event {
    /// `original` (taped glue) stands behind leaf `leaf` from here on.
    Cut {
        /// Boxed: a segment is a few words, a value a whole tensor handle.
        original: Box<Value>,
        leaf: usize,
    },
    Segment(Segment),
}

/// What a forward under [`record`] left for its backward.
#[derive(Default)]
pub struct Recording {
    /// Every leaf handed out, with the gradient gathered for it so far.
    leaves: Vec<(Value, Option<Value>)>,
    events: Vec<Event>,
}

thread_local! {
    static RECORDING: RefCell<Option<Recording>> = const { RefCell::new(None) };
}

fn recording() -> bool {
    RECORDING.with(|r| r.borrow().is_some())
}

fn push_leaf(value: Value) -> usize {
    RECORDING.with(|r| {
        let mut r = r.borrow_mut();
        let r = r.as_mut().expect("recording");
        r.leaves.push((value, None));
        r.leaves.len() - 1
    })
}

fn push_event(event: Event) {
    RECORDING.with(|r| {
        r.borrow_mut()
            .as_mut()
            .expect("recording")
            .events
            .push(event)
    });
}

/// Runs `forward` (one micro-batch's, on this thread) with layer checkpointing.
pub fn record<T>(forward: impl FnOnce() -> T) -> (T, Recording) {
    RECORDING.with(|r| *r.borrow_mut() = Some(Recording::default()));
    let out = forward();
    let recording = RECORDING
        .with(|r| r.borrow_mut().take())
        .expect("recording");
    (out, recording)
}

/// `value` as segments should see it: under [`record`], a tracked tensor of the glue is
/// replaced by a leaf, so that the glue below it is backpropagated once, after every segment
/// that reads it. Call it once for a tensor several segments read, and use what it returns
/// everywhere after.
pub fn cut(value: Value) -> Value {
    if !recording() || !value.is_tracked() || value.is_leaf() {
        return value;
    }
    let leaf = value.clone().leaf();
    let index = push_leaf(leaf.clone());
    push_event(Event::Cut {
        original: Box::new(value),
        leaf: index,
    });
    leaf
}

/// `forward(module, inputs)`, under [`record`] kept as a segment: run without a tape now and
/// again with one in backward. `inputs` must hold every tracked tensor `forward` reads
/// (anything it captures is a constant).
pub fn segment<M: Module + 'static>(
    module: &M,
    inputs: Vec<Value>,
    forward: impl Fn(&M, Vec<Value>) -> Vec<Value> + 'static,
) -> Vec<Value> {
    // First: it initialises lazy weights, which the frozen copy below must not see uninitialised.
    let trains = trains(module);
    let needs_grad = trains || inputs.iter().any(Value::is_tracked);
    if !recording() || !needs_grad {
        return forward(module, inputs);
    }
    let inputs: Vec<Value> = inputs.into_iter().map(cut).collect();
    let frozen = module.clone().no_grad();
    let outputs = forward(&frozen, inputs.iter().cloned().map(Value::detach).collect());
    let leaves: Vec<Value> = outputs.into_iter().map(Value::leaf).collect();
    let indices = leaves.iter().map(|l| push_leaf(l.clone())).collect();
    let module = module.clone();
    push_event(Event::Segment(Segment {
        inputs,
        outputs: indices,
        forward: Box::new(move |inputs| forward(&module, inputs)),
    }));
    leaves
}

/// A layer of one tensor in, one out (a ViT block), as a [`segment`].
pub fn layer<M: Module + 'static>(
    module: &M,
    x: Tensor<3>,
    forward: fn(&M, Tensor<3>) -> Tensor<3>,
) -> Tensor<3> {
    let mut out = segment(module, vec![Value::Rank3(x)], move |m, mut inputs| {
        vec![Value::Rank3(forward(m, inputs.remove(0).rank3()))]
    });
    out.remove(0).rank3()
}

/// Whether any weight of `module` needs a gradient. Initialises the lazy ones, as the layer's
/// forward would: a copy of a lazy parameter shares its initialiser, so the copy frozen for
/// the tapeless forward would freeze the original too.
fn trains<M: Module>(module: &M) -> bool {
    struct Trains(bool);
    impl ModuleVisitor for Trains {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0 |= param.val().is_require_grad();
        }
    }
    let mut visitor = Trains(false);
    module.visit(&mut visitor);
    visitor.0
}

impl Recording {
    /// The gradients of `loss` with respect to `model`'s parameters, as one taped backward
    /// would give them (within float rounding: sums of several contributions may be added in
    /// another order).
    pub fn backward<M: Module>(mut self, loss: Tensor<1>, model: &M) -> GradientsParams {
        let mut params = GradientsAccumulator::new();
        self.gather(loss.backward(), model, &mut params);
        // Gradients owed to the glue behind cuts.
        let mut owed: Vec<(Value, Value)> = Vec::new();
        while let Some(event) = self.events.pop() {
            match event {
                Event::Cut { original, leaf } => {
                    if let Some(grad) = self.leaves[leaf].1.take() {
                        owed.push((*original, grad));
                    }
                }
                Event::Segment(segment) => {
                    // The glue above this segment may read its outputs.
                    self.settle(std::mem::take(&mut owed), model, &mut params);
                    // Its inputs are leaves: no glue is consumed in passing them theirs.
                    let inputs = self.replay(segment, model, &mut params);
                    self.settle(inputs, model, &mut params);
                }
            }
        }
        self.settle(owed, model, &mut params);
        params.grads()
    }

    /// Backpropagates Σ ⟨original, gradient⟩ over what is owed, in one pass.
    fn settle<M: Module>(
        &mut self,
        owed: Vec<(Value, Value)>,
        model: &M,
        params: &mut GradientsAccumulator<M>,
    ) {
        let seed = owed
            .into_iter()
            .map(|(original, grad)| original.dot(grad))
            .reduce(|a, b| a + b);
        if let Some(seed) = seed {
            self.gather(seed.backward(), model, params);
        }
    }

    /// The segment's backward; returns the gradients owed to its inputs.
    fn replay<M: Module>(
        &mut self,
        segment: Segment,
        model: &M,
        params: &mut GradientsAccumulator<M>,
    ) -> Vec<(Value, Value)> {
        let grads: Vec<Option<Value>> = segment
            .outputs
            .iter()
            .map(|&i| self.leaves[i].1.take())
            .collect();
        if grads.iter().all(Option::is_none) {
            return Vec::new();
        }
        let inputs: Vec<Value> = segment
            .inputs
            .iter()
            .map(|v| {
                if v.is_tracked() {
                    v.clone().leaf()
                } else {
                    v.clone()
                }
            })
            .collect();
        let outputs = (segment.forward)(inputs.clone());
        let seed = outputs
            .into_iter()
            .zip(grads)
            .filter_map(|(out, grad)| grad.map(|g| out.dot(g)))
            .reduce(|a, b| a + b)
            .expect("one output has a gradient");
        let mut backward = seed.backward();
        let owed = segment
            .inputs
            .into_iter()
            .zip(&inputs)
            .filter_map(|(original, leaf)| {
                let grad = leaf.take_grad(&mut backward)?;
                Some((original, grad))
            })
            .collect();
        self.gather(backward, model, params);
        owed
    }

    /// Files the leaves' gradients of one backward pass, and adds its parameters'.
    fn gather<M: Module>(
        &mut self,
        mut grads: Gradients,
        model: &M,
        params: &mut GradientsAccumulator<M>,
    ) {
        for (leaf, gathered) in &mut self.leaves {
            if let Some(grad) = leaf.take_grad(&mut grads) {
                *gathered = Some(match gathered.take() {
                    Some(sum) => sum.add(grad),
                    None => grad,
                });
            }
        }
        params.accumulate(model, GradientsParams::from_grads(grads, model));
    }
}
