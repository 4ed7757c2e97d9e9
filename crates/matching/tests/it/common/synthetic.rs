//! Synthetic partial multi-matching problems with known ground truth, shared by the
//! multi-matching tests and benchmark.

#![allow(dead_code)]

use anchorreg_matching::multimatch::{PairwiseMatching, SparseBlock};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How a synthetic problem is drawn.
#[derive(Debug, Clone, Copy)]
pub struct SyntheticSpec {
    /// Number of frames `k`.
    pub frames: usize,
    /// Ground-truth universe size.
    pub universe: usize,
    /// Probability that a frame observes a universe point.
    pub observe: f64,
    /// Points per frame that belong to no universe point.
    pub outliers: usize,
    /// Fraction of ground-truth pairwise matches replaced by a wrong one.
    pub wrong: f64,
    /// Fraction of ground-truth pairwise matches removed.
    pub missing: f64,
    /// Extra low-mass entries per row (the spread of a soft plan).
    pub spread: usize,
    /// Seed.
    pub seed: u64,
}

/// A drawn problem: frame sizes, ground-truth labels and noisy pairwise matchings.
pub struct Synthetic {
    /// Points per frame.
    pub frame_sizes: Vec<usize>,
    /// Per frame, per point, the ground-truth universe id.
    pub truth: Vec<Vec<Option<usize>>>,
    /// Noisy soft matchings for every pair `i < j`.
    pub pairs: Vec<PairwiseMatching>,
}

pub fn synthetic(spec: SyntheticSpec) -> Synthetic {
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let mut truth = Vec::with_capacity(spec.frames);
    for _ in 0..spec.frames {
        let mut labels: Vec<Option<usize>> = (0..spec.universe)
            .filter(|_| rng.random_bool(spec.observe))
            .map(Some)
            .collect();
        labels.extend(std::iter::repeat_n(None, spec.outliers));
        labels.shuffle(&mut rng);
        truth.push(labels);
    }
    let frame_sizes: Vec<usize> = truth.iter().map(Vec::len).collect();
    let mut pairs = Vec::new();
    for i in 0..spec.frames {
        for j in i + 1..spec.frames {
            let mut where_j = vec![None; spec.universe];
            for (q, u) in truth[j].iter().enumerate() {
                if let Some(u) = *u {
                    where_j[u] = Some(q);
                }
            }
            let mj = frame_sizes[j];
            let mut triplets = Vec::new();
            for (p, u) in truth[i].iter().enumerate() {
                if let Some(q) = u.and_then(|u| where_j[u]) {
                    let r: f64 = rng.random();
                    if r < spec.missing {
                        // dropped
                    } else if r < spec.missing + spec.wrong {
                        let mut q2 = rng.random_range(0..mj);
                        if q2 == q {
                            q2 = (q2 + 1) % mj;
                        }
                        triplets.push((p, q2, rng.random_range(0.5..1.0)));
                    } else {
                        triplets.push((p, q, rng.random_range(0.5..1.0)));
                    }
                }
                for _ in 0..spec.spread {
                    triplets.push((p, rng.random_range(0..mj), rng.random_range(0.0..0.05)));
                }
            }
            let block = SparseBlock::from_triplets(frame_sizes[i], mj, &triplets)
                .expect("synthetic triplets are in range");
            pairs.push(PairwiseMatching { i, j, block });
        }
    }
    Synthetic {
        frame_sizes,
        truth,
        pairs,
    }
}

/// Precision and recall of predicted pairwise matches against the ground truth.
pub fn precision_recall(
    truth: &[Vec<Option<usize>>],
    predicted: &[anchorreg_matching::multimatch::PairMatches],
) -> (f64, f64) {
    let mut n_pred = 0usize;
    let mut n_correct = 0usize;
    for pm in predicted {
        for &(p, q) in &pm.matches {
            n_pred += 1;
            if truth[pm.i][p].is_some() && truth[pm.i][p] == truth[pm.j][q] {
                n_correct += 1;
            }
        }
    }
    let k = truth.len();
    let mut n_truth = 0usize;
    for i in 0..k {
        for j in i + 1..k {
            let mut in_j = std::collections::HashSet::new();
            for u in truth[j].iter().flatten() {
                in_j.insert(*u);
            }
            n_truth += truth[i]
                .iter()
                .flatten()
                .filter(|u| in_j.contains(u))
                .count();
        }
    }
    let precision = if n_pred == 0 {
        1.0
    } else {
        n_correct as f64 / n_pred as f64
    };
    let recall = if n_truth == 0 {
        1.0
    } else {
        n_correct as f64 / n_truth as f64
    };
    (precision, recall)
}
