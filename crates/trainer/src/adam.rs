//! Adam (Kingma and Ba) over named libtorch tensors, with a state that is saved and
//! restored exactly, so a resumed run takes the same next step as an uninterrupted one.
//!
//! Update for parameter `p` with gradient `g` at step `t` (1-based):
//!
//! ```text
//! m <- b1 m + (1 - b1) g
//! v <- b2 v + (1 - b2) g^2
//! p <- p - lr * (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use tch::{Kind, Tensor};

use crate::TrainerError;

/// Adam's hyper-parameters and moments.
pub struct Adam {
    learning_rate: f64,
    betas: [f64; 2],
    epsilon: f64,
    step: i64,
    first_moments: BTreeMap<String, Tensor>,
    second_moments: BTreeMap<String, Tensor>,
}

impl Adam {
    /// A fresh optimizer (step 0, zero moments).
    pub fn new(learning_rate: f64, betas: [f64; 2], epsilon: f64) -> Self {
        Self {
            learning_rate,
            betas,
            epsilon,
            step: 0,
            first_moments: BTreeMap::new(),
            second_moments: BTreeMap::new(),
        }
    }

    /// Sets the learning rate of the next updates (a schedule's value for the step).
    pub fn set_learning_rate(&mut self, learning_rate: f64) {
        self.learning_rate = learning_rate;
    }

    /// The learning rate of the next update.
    pub fn learning_rate(&self) -> f64 {
        self.learning_rate
    }

    /// Steps taken so far.
    pub fn steps_taken(&self) -> i64 {
        self.step
    }

    /// Drops the moments of the parameters `keep` rejects (e.g. a backbone frozen at a
    /// resume: it takes no more updates, so its moments would only be carried along).
    pub fn retain(&mut self, keep: impl Fn(&str) -> bool) {
        self.first_moments.retain(|name, _| keep(name));
        self.second_moments.retain(|name, _| keep(name));
    }

    /// Applies one update to `params` (name, tensor) in place, given their gradients in
    /// the same order. Non-finite gradients are rejected before anything changes.
    pub fn step(
        &mut self,
        params: &[(String, Tensor)],
        grads: &[Tensor],
    ) -> Result<(), TrainerError> {
        if params.len() != grads.len() {
            return Err(TrainerError::Shape {
                what: "Adam gradients".into(),
                expected: vec![params.len() as i64],
                got: vec![grads.len() as i64],
            });
        }
        for ((name, _), grad) in params.iter().zip(grads) {
            let finite = grad.isfinite().all().int64_value(&[]) == 1;
            if !finite {
                return Err(TrainerError::NonFinite {
                    what: format!("gradient of {name}"),
                });
            }
        }
        self.step += 1;
        let [b1, b2] = self.betas;
        let bias1 = 1.0 - b1.powi(self.step as i32);
        let bias2 = 1.0 - b2.powi(self.step as i32);
        tch::no_grad(|| -> Result<(), TrainerError> {
            for ((name, param), grad) in params.iter().zip(grads) {
                let grad = grad.to_kind(param.kind());
                let m = self
                    .first_moments
                    .entry(name.clone())
                    .or_insert_with(|| param.zeros_like());
                *m = &*m * b1 + &grad * (1.0 - b1);
                let v = self
                    .second_moments
                    .entry(name.clone())
                    .or_insert_with(|| param.zeros_like());
                *v = &*v * b2 + grad.square() * (1.0 - b2);
                let update =
                    (&*m / bias1) / ((&*v / bias2).sqrt() + self.epsilon) * self.learning_rate;
                let mut param = param.shallow_clone();
                let _updated = param
                    .f_sub_(&update)
                    .map_err(TrainerError::torch(format!("Adam update of {name}")))?;
            }
            Ok(())
        })
    }

    /// Writes the moments and the step count to a safetensors file, atomically.
    pub fn save(&self, path: &Path) -> Result<(), TrainerError> {
        let mut named: Vec<(String, Tensor)> = vec![(
            "step".into(),
            Tensor::from_slice(&[self.step]).to_kind(Kind::Int64),
        )];
        for (name, m) in &self.first_moments {
            named.push((format!("m.{name}"), m.shallow_clone()));
        }
        for (name, v) in &self.second_moments {
            named.push((format!("v.{name}"), v.shallow_clone()));
        }
        let temporary = path.with_extension("safetensors.tmp");
        Tensor::write_safetensors(&named, &temporary)
            .map_err(TrainerError::torch("write optimizer state"))?;
        std::fs::rename(&temporary, path).map_err(|source| TrainerError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Restores the moments and the step count written by [`Adam::save`].
    pub fn load(&mut self, path: &Path) -> Result<(), TrainerError> {
        let tensors = Tensor::read_safetensors(path)
            .map_err(TrainerError::torch(format!("read {}", path.display())))?;
        self.first_moments.clear();
        self.second_moments.clear();
        let mut step = None;
        for (name, tensor) in tensors {
            if name == "step" {
                step = Some(tensor.int64_value(&[0]));
            } else if let Some(rest) = name.strip_prefix("m.") {
                self.first_moments.insert(rest.to_string(), tensor);
            } else if let Some(rest) = name.strip_prefix("v.") {
                self.second_moments.insert(rest.to_string(), tensor);
            } else {
                return Err(TrainerError::Config {
                    reason: format!("{}: unexpected tensor {name}", path.display()),
                });
            }
        }
        self.step = step.ok_or_else(|| TrainerError::Config {
            reason: format!("{}: no step count", path.display()),
        })?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn quadratic_grad(p: &Tensor) -> Tensor {
        // d/dp of |p - 3|^2
        (p - 3.0) * 2.0
    }

    #[test]
    fn the_first_step_moves_each_coordinate_by_the_learning_rate() {
        let p = Tensor::from_slice(&[0.0f64, 10.0]);
        let params = vec![("p".to_string(), p.shallow_clone())];
        let mut adam = Adam::new(0.1, [0.9, 0.999], 1e-8);
        adam.step(&params, &[quadratic_grad(&p)]).unwrap();
        let values = Vec::<f64>::try_from(&p).unwrap();
        assert_relative_eq!(values[0], 0.1, epsilon = 1e-6);
        assert_relative_eq!(values[1], 9.9, epsilon = 1e-6);
    }

    #[test]
    fn it_minimizes_a_quadratic() {
        let p = Tensor::from_slice(&[0.0f64, 10.0]);
        let params = vec![("p".to_string(), p.shallow_clone())];
        let mut adam = Adam::new(0.1, [0.9, 0.99], 1e-8);
        for _ in 0..500 {
            adam.step(&params, &[quadratic_grad(&p)]).unwrap();
        }
        for v in Vec::<f64>::try_from(&p).unwrap() {
            assert_relative_eq!(v, 3.0, epsilon = 1e-2);
        }
    }

    #[test]
    fn a_resumed_optimizer_takes_the_same_next_step() {
        let dir = std::env::temp_dir().join(format!("anchorreg-adam-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("adam.safetensors");

        let p = Tensor::from_slice(&[0.0f64, 10.0, -4.0]);
        let params = vec![("p".to_string(), p.shallow_clone())];
        let mut adam = Adam::new(0.05, [0.9, 0.99], 1e-8);
        for _ in 0..5 {
            adam.step(&params, &[quadratic_grad(&p)]).unwrap();
        }
        adam.save(&path).unwrap();
        let snapshot = p.copy();
        adam.step(&params, &[quadratic_grad(&p)]).unwrap();
        let uninterrupted = Vec::<f64>::try_from(&p).unwrap();

        let q = snapshot;
        let params = vec![("p".to_string(), q.shallow_clone())];
        let mut resumed = Adam::new(0.05, [0.9, 0.99], 1e-8);
        resumed.load(&path).unwrap();
        assert_eq!(resumed.steps_taken(), 5);
        resumed.step(&params, &[quadratic_grad(&q)]).unwrap();
        assert_eq!(Vec::<f64>::try_from(&q).unwrap(), uninterrupted);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_non_finite_gradient_is_rejected_and_nothing_changes() {
        let p = Tensor::from_slice(&[1.0f64, 2.0]);
        let params = vec![("p".to_string(), p.shallow_clone())];
        let mut adam = Adam::new(0.1, [0.9, 0.99], 1e-8);
        let bad = Tensor::from_slice(&[f64::NAN, 0.0]);
        assert!(matches!(
            adam.step(&params, &[bad]),
            Err(TrainerError::NonFinite { .. })
        ));
        assert_eq!(Vec::<f64>::try_from(&p).unwrap(), vec![1.0, 2.0]);
        assert_eq!(adam.steps_taken(), 0);
    }
}
