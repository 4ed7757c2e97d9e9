//! The hand-written kernels of the geometry and matching crates as [`BridgedOp`]s, so the
//! training graph back-propagates through the very code that runs forward.
//!
//! Tensor layouts: points `[N, 3]`, weights `[N]`, rotations `[3, 3]`, translations `[3]`,
//! twists `[6]` (translation first).

use anchorreg_geometry::kabsch::{KabschSolution, kabsch};
use anchorreg_geometry::se3::PoseGrad;
use anchorreg_geometry::sync::{PairwisePose, SyncOptions, ViewGraph};
use anchorreg_geometry::{Se3, So3, Twist};
use anchorreg_matching::coherence::{
    CoherenceBlock, CoherenceCost, CoherenceInput, coherence_cost, coherence_vjp,
};
use anchorreg_matching::sinkhorn::{
    BackwardOptions, PlanGradient, SinkhornOptions, SinkhornOutput, SinkhornProblem,
    SinkhornScalar, sinkhorn, sinkhorn_backward,
};
use nalgebra::{Matrix3, Point3, Vector3};

use crate::RegisterError;
use crate::bridge::{BridgedOp, HostScalar, HostTensor};

fn points(t: &HostTensor, what: &str) -> Result<Vec<Point3<f64>>, RegisterError> {
    if t.shape.len() != 2 || t.shape[1] != 3 {
        return Err(RegisterError::Shape {
            what: what.into(),
            expected: vec![-1, 3],
            got: t.shape.clone(),
        });
    }
    Ok(t.data
        .chunks(3)
        .map(|c| Point3::new(c[0], c[1], c[2]))
        .collect())
}

fn points_tensor(p: &[Vector3<f64>]) -> HostTensor {
    HostTensor {
        data: p.iter().flat_map(|v| [v.x, v.y, v.z]).collect(),
        shape: vec![p.len() as i64, 3],
    }
}

fn matrix3(t: &HostTensor, what: &str) -> Result<Matrix3<f64>, RegisterError> {
    if t.shape != [3, 3] {
        return Err(RegisterError::Shape {
            what: what.into(),
            expected: vec![3, 3],
            got: t.shape.clone(),
        });
    }
    Ok(Matrix3::from_row_slice(&t.data))
}

fn vector3(t: &HostTensor, what: &str) -> Result<Vector3<f64>, RegisterError> {
    if t.shape != [3] {
        return Err(RegisterError::Shape {
            what: what.into(),
            expected: vec![3],
            got: t.shape.clone(),
        });
    }
    Ok(Vector3::from_column_slice(&t.data))
}

fn matrix_tensor(m: &Matrix3<f64>) -> HostTensor {
    let mut data = Vec::with_capacity(9);
    for r in 0..3 {
        for c in 0..3 {
            data.push(m[(r, c)]);
        }
    }
    HostTensor {
        data,
        shape: vec![3, 3],
    }
}

fn vector_tensor(v: &Vector3<f64>) -> HostTensor {
    HostTensor {
        data: vec![v.x, v.y, v.z],
        shape: vec![3],
    }
}

fn pose_grad(grads: &[HostTensor]) -> Result<PoseGrad, RegisterError> {
    Ok(PoseGrad {
        d_rotation: matrix3(&grads[0], "rotation gradient")?,
        d_translation: vector3(&grads[1], "translation gradient")?,
    })
}

/// Weighted Kabsch: inputs `(source [N,3], target [N,3], weights [N])`, outputs
/// `(R [3,3], t [3])` of `T_ij`, which maps the source (camera `i`) into the target
/// (camera `j`).
#[derive(Default)]
pub struct KabschOp {
    saved: Option<KabschSaved>,
}

/// What the Kabsch backward pass needs: the inputs and the factorization.
struct KabschSaved {
    src: Vec<Point3<f64>>,
    dst: Vec<Point3<f64>>,
    weights: Vec<f64>,
    solution: KabschSolution,
}

impl BridgedOp for KabschOp {
    fn name(&self) -> &str {
        "kabsch"
    }

    fn forward(&mut self, inputs: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
        let src = points(&inputs[0], "kabsch source")?;
        let dst = points(&inputs[1], "kabsch target")?;
        let weights = inputs[2].data.clone();
        let solution = kabsch(&src, &dst, &weights).map_err(RegisterError::geometry("kabsch"))?;
        let outputs = vec![
            matrix_tensor(solution.pose.rotation.matrix()),
            vector_tensor(&solution.pose.translation),
        ];
        self.saved = Some(KabschSaved {
            src,
            dst,
            weights,
            solution,
        });
        Ok(outputs)
    }

    fn backward(&self, output_grads: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
        let KabschSaved {
            src,
            dst,
            weights,
            solution,
        } = self.saved.as_ref().ok_or_else(|| RegisterError::Kernel {
            op: "kabsch".into(),
            reason: "backward before forward".into(),
        })?;
        let g = pose_grad(output_grads)?;
        let grad = solution
            .vjp(src, dst, weights, &g)
            .map_err(RegisterError::geometry("kabsch"))?;
        Ok(vec![
            points_tensor(&grad.d_src),
            points_tensor(&grad.d_dst),
            HostTensor {
                data: grad.d_weights,
                shape: vec![weights.len() as i64],
            },
        ])
    }
}

/// The retraction `T' = T * Exp(xi)`: inputs `(R [3,3], t [3], xi [6])`, outputs
/// `(R' [3,3], t' [3])`.
#[derive(Default)]
pub struct RetractOp {
    saved: Option<(Se3, Twist)>,
}

impl BridgedOp for RetractOp {
    fn name(&self) -> &str {
        "retract"
    }

    fn forward(&mut self, inputs: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
        let rotation = So3::from_matrix(matrix3(&inputs[0], "retract rotation")?)
            .map_err(RegisterError::geometry("retract"))?;
        let pose = Se3::new(rotation, vector3(&inputs[1], "retract translation")?);
        if inputs[2].shape != [6] {
            return Err(RegisterError::Shape {
                what: "retract twist".into(),
                expected: vec![6],
                got: inputs[2].shape.clone(),
            });
        }
        let xi = Twist::from_column_slice(&inputs[2].data);
        let moved = pose.retract(&xi);
        self.saved = Some((pose, xi));
        Ok(vec![
            matrix_tensor(moved.rotation.matrix()),
            vector_tensor(&moved.translation),
        ])
    }

    fn backward(&self, output_grads: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
        let (pose, xi) = self.saved.as_ref().ok_or_else(|| RegisterError::Kernel {
            op: "retract".into(),
            reason: "backward before forward".into(),
        })?;
        let (g_pose, g_xi) = pose.retract_vjp(xi, &pose_grad(output_grads)?);
        Ok(vec![
            matrix_tensor(&g_pose.d_rotation),
            vector_tensor(&g_pose.d_translation),
            HostTensor {
                data: g_xi.iter().copied().collect(),
                shape: vec![6],
            },
        ])
    }
}

/// Sinkhorn normalization with slack (the matching crate's fast path): inputs
/// `(scores [m, n], dustbin [])`, output the augmented plan `[m+1, n+1]`. The backward
/// pass is the implicit-differentiation VJP at the fixed point, exact when the forward
/// iterations converged.
///
/// `T` is the precision of the host copies and of the plan: `f64` by default; `f32` for
/// the coarse plans, whose passes over a 4097 x 4097 kernel are bound by memory
/// bandwidth (the backward solve accumulates in `f64` either way).
pub struct SinkhornOp<T = f64> {
    options: SinkhornOptions,
    backward: BackwardOptions,
    saved: Option<SinkhornOutput<T>>,
}

impl SinkhornOp<f64> {
    /// An `f64` Sinkhorn op with the given stopping rule and the default backward solve.
    pub fn new(options: SinkhornOptions) -> Self {
        Self::with_backward(options, BackwardOptions::default())
    }
}

impl<T> SinkhornOp<T> {
    /// A Sinkhorn op with the given stopping rule and backward solve.
    pub fn with_backward(options: SinkhornOptions, backward: BackwardOptions) -> Self {
        Self {
            options,
            backward,
            saved: None,
        }
    }
}

impl<T: HostScalar + SinkhornScalar> BridgedOp<T> for SinkhornOp<T> {
    fn name(&self) -> &str {
        "sinkhorn"
    }

    fn forward(&mut self, inputs: &[HostTensor<T>]) -> Result<Vec<HostTensor<T>>, RegisterError> {
        let scores = &inputs[0];
        if scores.shape.len() != 2 {
            return Err(RegisterError::Shape {
                what: "sinkhorn scores".into(),
                expected: vec![-1, -1],
                got: scores.shape.clone(),
            });
        }
        if inputs[1].data.len() != 1 {
            return Err(RegisterError::Shape {
                what: "sinkhorn dustbin score".into(),
                expected: vec![],
                got: inputs[1].shape.clone(),
            });
        }
        let (m, n) = (scores.shape[0] as usize, scores.shape[1] as usize);
        let problem = SinkhornProblem::new(&scores.data, m, n, inputs[1].data[0]);
        let output =
            sinkhorn(&problem, &self.options).map_err(RegisterError::matching("sinkhorn"))?;
        let plan = HostTensor {
            data: output.plan.clone(),
            shape: vec![m as i64 + 1, n as i64 + 1],
        };
        self.saved = Some(output);
        Ok(vec![plan])
    }

    fn backward(
        &self,
        output_grads: &[HostTensor<T>],
    ) -> Result<Vec<HostTensor<T>>, RegisterError> {
        let forward = self.saved.as_ref().ok_or_else(|| RegisterError::Kernel {
            op: "sinkhorn".into(),
            reason: "backward before forward".into(),
        })?;
        let grad = sinkhorn_backward(
            forward,
            PlanGradient::Augmented(&output_grads[0].data),
            &self.backward,
        )
        .map_err(RegisterError::matching("sinkhorn"))?;
        Ok(vec![
            HostTensor {
                data: grad.scores,
                shape: vec![forward.rows as i64, forward.cols as i64],
            },
            HostTensor {
                data: vec![grad.dustbin],
                shape: vec![],
            },
        ])
    }
}

/// The spatial-coherence cost of a batch of equally sized blocks (the matching crate's
/// kernel): input `sigma []`, output `eta [B, R, S]`. Points, anchors and blocks are
/// fixed data of the op (they carry no gradient in training: they come from depth).
pub struct CoherenceOp {
    points_i: Vec<[f64; 3]>,
    points_j: Vec<[f64; 3]>,
    anchors_i: Vec<[f64; 3]>,
    anchors_j: Vec<[f64; 3]>,
    blocks: Vec<CoherenceBlock>,
    saved: Option<(f64, CoherenceCost)>,
}

impl CoherenceOp {
    /// An op over `blocks` (all of the same `R x S` size) of candidate pairs between
    /// `points_i` and `points_j`, with the matched anchors `anchors_i[a] <-> anchors_j[a]`.
    pub fn new(
        points_i: Vec<[f64; 3]>,
        points_j: Vec<[f64; 3]>,
        anchors_i: Vec<[f64; 3]>,
        anchors_j: Vec<[f64; 3]>,
        blocks: Vec<CoherenceBlock>,
    ) -> Self {
        Self {
            points_i,
            points_j,
            anchors_i,
            anchors_j,
            blocks,
            saved: None,
        }
    }

    fn input(&self) -> CoherenceInput<'_> {
        CoherenceInput {
            points_i: &self.points_i,
            points_j: &self.points_j,
            anchors_i: &self.anchors_i,
            anchors_j: &self.anchors_j,
        }
    }
}

impl BridgedOp for CoherenceOp {
    fn name(&self) -> &str {
        "spatial coherence"
    }

    fn forward(&mut self, inputs: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
        let sigma = inputs[0].data.first().copied().unwrap_or(f64::NAN);
        let (r, s) = match self.blocks.first() {
            Some(b) => (b.rows.len(), b.cols.len()),
            None => {
                return Err(RegisterError::Kernel {
                    op: self.name().into(),
                    reason: "no blocks".into(),
                });
            }
        };
        if self
            .blocks
            .iter()
            .any(|b| b.rows.len() != r || b.cols.len() != s)
        {
            return Err(RegisterError::Kernel {
                op: self.name().into(),
                reason: "blocks differ in size".into(),
            });
        }
        let cost = coherence_cost(&self.input(), sigma, &self.blocks)
            .map_err(RegisterError::matching("spatial coherence"))?;
        let data: Vec<f64> = cost.eta.iter().flatten().copied().collect();
        self.saved = Some((sigma, cost));
        Ok(vec![HostTensor {
            data,
            shape: vec![self.blocks.len() as i64, r as i64, s as i64],
        }])
    }

    fn backward(&self, output_grads: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
        let (sigma, cost) = self.saved.as_ref().ok_or_else(|| RegisterError::Kernel {
            op: "spatial coherence".into(),
            reason: "backward before forward".into(),
        })?;
        let per_block = cost.eta.first().map_or(0, Vec::len);
        let grad_eta: Vec<Vec<f64>> = output_grads[0]
            .data
            .chunks(per_block.max(1))
            .map(<[f64]>::to_vec)
            .collect();
        let grads = coherence_vjp(&self.input(), *sigma, &self.blocks, cost, &grad_eta)
            .map_err(RegisterError::matching("spatial coherence"))?;
        Ok(vec![HostTensor {
            data: vec![grads.sigma],
            shape: vec![],
        }])
    }
}

/// One transformation-synchronization step over `V` views (the geometry crate's kernel):
/// inputs `(R_ij [E,3,3], t_ij [E,3], confidence [E])` for the edges, output the
/// camera-to-world poses `(R_wc [V,3,3], t_wc [V,3])`, view 0 at the identity. The
/// warm start (the previous absolute poses) is fixed data: the trainer detaches it.
pub struct SyncStepOp {
    views: usize,
    edges: Vec<(usize, usize)>,
    warm: Vec<Se3>,
    graph: Option<ViewGraph>,
}

impl SyncStepOp {
    /// A step over `views` views with edges `(i, j)` (in the order of the input rows),
    /// warm-started from camera-to-world poses `warm`.
    pub fn new(views: usize, edges: Vec<(usize, usize)>, warm: Vec<Se3>) -> Self {
        Self {
            views,
            edges,
            warm,
            graph: None,
        }
    }
}

impl BridgedOp for SyncStepOp {
    fn name(&self) -> &str {
        "synchronization step"
    }

    fn forward(&mut self, inputs: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
        let e = self.edges.len();
        if inputs[0].shape != [e as i64, 3, 3]
            || inputs[1].shape != [e as i64, 3]
            || inputs[2].shape != [e as i64]
        {
            return Err(RegisterError::Shape {
                what: "synchronization inputs".into(),
                expected: vec![e as i64, 3, 3],
                got: inputs[0].shape.clone(),
            });
        }
        let mut pairwise = Vec::with_capacity(e);
        for (k, &(i, j)) in self.edges.iter().enumerate() {
            let r = Matrix3::from_row_slice(&inputs[0].data[9 * k..9 * k + 9]);
            let t = Vector3::from_column_slice(&inputs[1].data[3 * k..3 * k + 3]);
            let rotation =
                So3::from_matrix(r).map_err(RegisterError::geometry("synchronization step"))?;
            pairwise.push(PairwisePose {
                i,
                j,
                t_ij: Se3::new(rotation, t),
                confidence: inputs[2].data[k].max(0.0),
            });
        }
        let graph = ViewGraph::new(self.views, &pairwise, &SyncOptions::default())
            .map_err(RegisterError::geometry("synchronization step"))?;
        let poses = graph
            .step(&self.warm)
            .map_err(RegisterError::geometry("synchronization step"))?;
        self.graph = Some(graph);
        let mut rotations = Vec::with_capacity(9 * self.views);
        let mut translations = Vec::with_capacity(3 * self.views);
        for p in &poses {
            rotations.extend(matrix_tensor(p.rotation.matrix()).data);
            translations.extend(vector_tensor(&p.translation).data);
        }
        Ok(vec![
            HostTensor {
                data: rotations,
                shape: vec![self.views as i64, 3, 3],
            },
            HostTensor {
                data: translations,
                shape: vec![self.views as i64, 3],
            },
        ])
    }

    fn backward(&self, output_grads: &[HostTensor]) -> Result<Vec<HostTensor>, RegisterError> {
        let graph = self.graph.as_ref().ok_or_else(|| RegisterError::Kernel {
            op: "synchronization step".into(),
            reason: "backward before forward".into(),
        })?;
        let d_poses: Vec<PoseGrad> = (0..self.views)
            .map(|v| PoseGrad {
                d_rotation: Matrix3::from_row_slice(&output_grads[0].data[9 * v..9 * v + 9]),
                d_translation: Vector3::from_column_slice(&output_grads[1].data[3 * v..3 * v + 3]),
            })
            .collect();
        let grads = graph
            .step_vjp(&self.warm, &d_poses)
            .map_err(RegisterError::geometry("synchronization step"))?;
        let e = self.edges.len() as i64;
        Ok(vec![
            HostTensor {
                data: grads
                    .d_pairwise
                    .iter()
                    .flat_map(|g| matrix_tensor(&g.d_rotation).data)
                    .collect(),
                shape: vec![e, 3, 3],
            },
            HostTensor {
                data: grads
                    .d_pairwise
                    .iter()
                    .flat_map(|g| vector_tensor(&g.d_translation).data)
                    .collect(),
                shape: vec![e, 3],
            },
            HostTensor {
                data: grads.d_confidence.clone(),
                shape: vec![e],
            },
        ])
    }
}
