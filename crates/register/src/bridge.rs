//! The bridge between hand-written Rust kernels and libtorch autograd.
//!
//! A Rust kernel (Sinkhorn, Kabsch, the retraction, ...) cannot be recorded by
//! libtorch's tape. The bridge records it on a [`Tape`] of its own instead:
//!
//! - forward: the op's input tensors are copied to the host, the kernel runs, and its
//!   outputs come back as fresh *leaf* tensors that require grad, so the tch ops after
//!   it build their graph from those leaves;
//! - backward ([`Tape::backward`]): libtorch first back-propagates the loss to every
//!   target (the parameters and the bridged ops' output leaves). Then the bridged ops are
//!   processed in reverse order of creation: the gradient accumulated on an op's outputs
//!   is complete, because only later ops (already processed) consume them; the op's
//!   vector-Jacobian product turns it into input gradients `g_in`, which libtorch
//!   back-propagates further through the surrogate `sum_k <x_k, g_in_k>` (its gradient
//!   with respect to the inputs `x_k` is exactly `g_in_k`).
//!
//! The leaf passes keep the graph, since later passes walk parts of it again; the final
//! parameter pass is one ordinary backward through the network. No second copy of a
//! kernel in tch ops is needed.

use std::marker::PhantomData;

use tch::{Kind, Tensor};

use crate::RegisterError;

/// A scalar that host copies are made in: `f64`, every kernel's default, or `f32`, for
/// the bandwidth-bound kernels on large inputs (the coarse Sinkhorn plans of 4096 x 4096
/// cells), which then move half the bytes and skip a conversion each way.
pub trait HostScalar: tch::kind::Element + Copy + 'static {}

impl HostScalar for f32 {}
impl HostScalar for f64 {}

/// A dense host-side tensor: row-major values and a shape.
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor<T = f64> {
    /// Row-major values.
    pub data: Vec<T>,
    /// The shape; the product of its entries equals `data.len()`.
    pub shape: Vec<i64>,
}

impl<T: HostScalar> HostTensor<T> {
    /// Builds a host tensor, checking that the shape matches the data.
    pub fn new(data: Vec<T>, shape: Vec<i64>) -> Result<Self, RegisterError> {
        let numel: i64 = shape.iter().product();
        if numel < 0 || numel as usize != data.len() {
            return Err(RegisterError::Shape {
                what: "host tensor".into(),
                expected: shape,
                got: vec![data.len() as i64],
            });
        }
        Ok(Self { data, shape })
    }

    /// A tensor of zeros.
    pub fn zeros(shape: &[i64]) -> Self {
        let numel: i64 = shape.iter().product();
        Self {
            data: vec![T::ZERO; numel.max(0) as usize],
            shape: shape.to_vec(),
        }
    }

    /// Copies a tch tensor (any float kind, any device) to the host.
    pub fn from_tensor(tensor: &Tensor) -> Result<Self, RegisterError> {
        let shape = tensor.size();
        let flat = tensor
            .detach()
            .to_device(tch::Device::Cpu)
            .to_kind(T::KIND)
            .contiguous()
            .view([-1]);
        let data = Vec::<T>::try_from(&flat).map_err(RegisterError::torch("tensor to host"))?;
        Ok(Self { data, shape })
    }

    /// A tch tensor of the given kind and device holding these values (no grad).
    pub fn to_tensor(&self, like: &Tensor) -> Tensor {
        Tensor::from_slice(&self.data)
            .view(self.shape.as_slice())
            .to_kind(like.kind())
            .to_device(like.device())
    }
}

/// A hand-written kernel with its vector-Jacobian product, on host copies in `T`.
pub trait BridgedOp<T: HostScalar = f64> {
    /// A short name for error messages.
    fn name(&self) -> &str;

    /// Runs the kernel on host inputs; may keep what the backward pass needs.
    fn forward(&mut self, inputs: &[HostTensor<T>]) -> Result<Vec<HostTensor<T>>, RegisterError>;

    /// Given the gradient of the loss on each output (zeros where unused), returns the
    /// gradient on each input (same shapes as the inputs of [`BridgedOp::forward`]).
    fn backward(&self, output_grads: &[HostTensor<T>])
    -> Result<Vec<HostTensor<T>>, RegisterError>;
}

/// A recorded op with its host scalar erased: it copies tch tensors in and out itself.
trait TapeOp {
    fn name(&self) -> &str;

    /// The op's forward pass; outputs of `like`'s kind and device, without grad.
    fn forward_tensors(
        &mut self,
        inputs: &[&Tensor],
        like: &Tensor,
    ) -> Result<Vec<Tensor>, RegisterError>;

    /// The op's VJP: one gradient per input, each of that input's shape, kind and device.
    fn backward_tensors(
        &self,
        output_grads: &[&Tensor],
        inputs: &[Tensor],
    ) -> Result<Vec<Tensor>, RegisterError>;
}

struct Typed<T, O> {
    op: Box<O>,
    scalar: PhantomData<T>,
}

impl<T: HostScalar, O: BridgedOp<T>> TapeOp for Typed<T, O> {
    fn name(&self) -> &str {
        self.op.name()
    }

    fn forward_tensors(
        &mut self,
        inputs: &[&Tensor],
        like: &Tensor,
    ) -> Result<Vec<Tensor>, RegisterError> {
        let host: Vec<HostTensor<T>> = inputs
            .iter()
            .map(|t| HostTensor::from_tensor(t))
            .collect::<Result<_, _>>()?;
        let outputs = self.op.forward(&host)?;
        Ok(outputs.iter().map(|h| h.to_tensor(like)).collect())
    }

    fn backward_tensors(
        &self,
        output_grads: &[&Tensor],
        inputs: &[Tensor],
    ) -> Result<Vec<Tensor>, RegisterError> {
        let host: Vec<HostTensor<T>> = output_grads
            .iter()
            .map(|t| HostTensor::from_tensor(t))
            .collect::<Result<_, _>>()?;
        let input_grads = self.op.backward(&host)?;
        if input_grads.len() != inputs.len() {
            return Err(RegisterError::Kernel {
                op: self.name().to_string(),
                reason: format!(
                    "backward returned {} gradients for {} inputs",
                    input_grads.len(),
                    inputs.len()
                ),
            });
        }
        inputs
            .iter()
            .zip(&input_grads)
            .map(|(input, grad)| {
                if grad.shape != input.size() {
                    return Err(RegisterError::Shape {
                        what: format!("input gradient of {}", self.name()),
                        expected: input.size(),
                        got: grad.shape.clone(),
                    });
                }
                Ok(grad.to_tensor(input))
            })
            .collect()
    }
}

struct Record {
    op: Box<dyn TapeOp>,
    inputs: Vec<Tensor>,
    outputs: Vec<Tensor>,
}

/// The record of bridged ops of one forward pass, and its backward pass.
#[derive(Default)]
pub struct Tape {
    records: Vec<Record>,
}

impl Tape {
    /// An empty tape.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of bridged ops recorded.
    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// Whether no op is recorded.
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// Runs `op` on `inputs` and records it. The outputs are new leaf tensors (of the
    /// first input's kind and device) that require grad when any input does.
    pub fn apply<T: HostScalar, O: BridgedOp<T> + 'static>(
        &mut self,
        op: Box<O>,
        inputs: &[&Tensor],
    ) -> Result<Vec<Tensor>, RegisterError> {
        let mut op: Box<dyn TapeOp> = Box::new(Typed {
            op,
            scalar: PhantomData,
        });
        let like = inputs
            .first()
            .copied()
            .ok_or_else(|| RegisterError::Kernel {
                op: op.name().to_string(),
                reason: "a bridged op needs at least one input".into(),
            })?;
        let needs_grad = inputs.iter().any(|t| t.requires_grad());
        let outputs: Vec<Tensor> = op
            .forward_tensors(inputs, like)?
            .into_iter()
            .map(|t| t.set_requires_grad(needs_grad))
            .collect();
        if needs_grad {
            self.records.push(Record {
                op,
                inputs: inputs.iter().map(|t| t.shallow_clone()).collect(),
                outputs: outputs.iter().map(|t| t.shallow_clone()).collect(),
            });
        }
        Ok(outputs)
    }

    /// Back-propagates the scalar `loss` through libtorch and every recorded op, and
    /// returns the gradient of the loss with respect to each of `params` (zeros for a
    /// parameter the loss does not reach). The tape is consumed.
    ///
    /// Two phases keep the cost near one ordinary backward pass: first the gradients on
    /// the ops' output leaves are completed in reverse order, each libtorch pass asked
    /// only for leaves (so it walks the short stretch between ops, never the network);
    /// then one pass from `loss + sum_k surrogate_k` yields every parameter gradient, by
    /// linearity of the gradient in its roots.
    pub fn backward(self, loss: &Tensor, params: &[Tensor]) -> Result<Vec<Tensor>, RegisterError> {
        let mut leaves: Vec<Tensor> = Vec::new();
        let mut first_leaf = Vec::with_capacity(self.records.len());
        for record in &self.records {
            first_leaf.push(leaves.len());
            leaves.extend(record.outputs.iter().map(|t| t.shallow_clone()));
        }
        let mut leaf_grads: Vec<Tensor> = leaves.iter().map(|t| t.zeros_like()).collect();
        accumulate(loss, &leaves, &mut leaf_grads, "loss backward")?;

        let mut surrogates: Vec<Tensor> = Vec::new();
        for (r, record) in self.records.iter().enumerate().rev() {
            let offset = first_leaf[r];
            let output_grads: Vec<&Tensor> = leaf_grads[offset..offset + record.outputs.len()]
                .iter()
                .collect();
            let input_grads = record.op.backward_tensors(&output_grads, &record.inputs)?;
            let mut surrogate: Option<Tensor> = None;
            for (input, grad) in record.inputs.iter().zip(&input_grads) {
                if !input.requires_grad() {
                    continue;
                }
                let term = (input * grad).sum(Kind::Double);
                surrogate = Some(match surrogate {
                    Some(s) => s + term,
                    None => term,
                });
            }
            if let Some(surrogate) = surrogate {
                // Only the leaves of earlier ops can lie upstream of this op's inputs.
                accumulate(
                    &surrogate,
                    &leaves[..offset],
                    &mut leaf_grads[..offset],
                    record.op.name(),
                )?;
                surrogates.push(surrogate);
            }
        }

        let mut grads: Vec<Tensor> = params.iter().map(|p| p.zeros_like()).collect();
        let total = surrogates
            .into_iter()
            .fold(loss.to_kind(Kind::Double), |acc, s| acc + s);
        accumulate(&total, params, &mut grads, "parameter backward")?;
        Ok(grads)
    }
}

/// Adds `d root / d target` into `grads` for every target that requires grad.
fn accumulate(
    root: &Tensor,
    targets: &[Tensor],
    grads: &mut [Tensor],
    what: &str,
) -> Result<(), RegisterError> {
    let live: Vec<usize> = (0..targets.len())
        .filter(|&k| targets[k].requires_grad())
        .collect();
    if live.is_empty() || !root.requires_grad() {
        return Ok(());
    }
    let live_targets: Vec<&Tensor> = live.iter().map(|&k| &targets[k]).collect();
    let partial = Tensor::f_run_backward(&[root], &live_targets, true, false)
        .map_err(RegisterError::torch(what.to_string()))?;
    for (&k, g) in live.iter().zip(partial) {
        if g.defined() {
            grads[k] = &grads[k] + g;
        }
    }
    Ok(())
}
