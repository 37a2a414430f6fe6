//! Adam (PyTorch's update rule, no weight decay) with its state in plain
//! tensors, so that a checkpoint can carry the moments and the step count
//! and a resumed run continues exactly; tch's own optimiser keeps that
//! state out of reach.

use tch::Tensor;

use crate::error::LearnError;

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

/// Adam over a fixed, named parameter list.
pub struct Adam {
    params: Vec<(String, Tensor)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    steps: u64,
}

/// What one step saw: the gradient norm before clipping.
#[derive(Debug, Clone, Copy)]
pub struct StepInfo {
    /// Global L2 norm of the gradients before clipping.
    pub grad_norm: f64,
}

impl Adam {
    /// Zeroed moments for `params` (name, tensor sharing the variable's storage).
    pub fn new(params: Vec<(String, Tensor)>) -> Adam {
        let m = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let v = params.iter().map(|(_, p)| p.zeros_like()).collect();
        Adam {
            params,
            m,
            v,
            steps: 0,
        }
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Zeroes gradients, back-propagates `loss`, clips the global gradient
    /// norm to `max_norm` and takes one step at `lr`.
    pub fn backward_step(&mut self, loss: &Tensor, lr: f64, max_norm: f64) -> StepInfo {
        for (_, p) in &mut self.params {
            p.zero_grad();
        }
        loss.backward();
        tch::no_grad(|| {
            let grads: Vec<Tensor> = self
                .params
                .iter()
                .map(|(_, p)| {
                    let g = p.grad();
                    if g.defined() {
                        g
                    } else {
                        p.zeros_like()
                    }
                })
                .collect();
            let norm = grads
                .iter()
                .map(|g| g.square().sum(tch::Kind::Double).double_value(&[]))
                .sum::<f64>()
                .sqrt();
            // torch.nn.utils.clip_grad_norm_'s rule.
            let scale = (max_norm / (norm + 1e-6)).min(1.0);
            self.steps += 1;
            let t = self.steps as f64;
            let bias1 = 1.0 - BETA1.powf(t);
            let bias2 = 1.0 - BETA2.powf(t);
            for (i, g) in grads.into_iter().enumerate() {
                let g = g * scale;
                let m = &self.m[i] * BETA1 + &g * (1.0 - BETA1);
                let v = &self.v[i] * BETA2 + g.square() * (1.0 - BETA2);
                let denom = (&v / bias2).sqrt() + EPS;
                let update = &m / denom * (lr / bias1);
                self.m[i].copy_(&m);
                self.v[i].copy_(&v);
                let p = &mut self.params[i].1;
                let _ = p.g_sub_(&update);
            }
            StepInfo { grad_norm: norm }
        })
    }

    /// The moments as named tensors (`m/<param>`, `v/<param>`), for a checkpoint.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (i, (name, _)) in self.params.iter().enumerate() {
            out.push((format!("m/{name}"), self.m[i].shallow_clone()));
            out.push((format!("v/{name}"), self.v[i].shallow_clone()));
        }
        out
    }

    /// Restores moments saved by [`Adam::state`] and the step count.
    pub fn load_state(
        &mut self,
        tensors: &[(String, Tensor)],
        steps: u64,
    ) -> Result<(), LearnError> {
        let find = |key: &str| {
            tensors
                .iter()
                .find(|(n, _)| n == key)
                .map(|(_, t)| t)
                .ok_or_else(|| LearnError::OptimiserState(format!("optimiser state lacks `{key}`")))
        };
        tch::no_grad(|| -> Result<(), LearnError> {
            for (i, (name, p)) in self.params.iter().enumerate() {
                for (slot, key) in [
                    (&mut self.m[i], format!("m/{name}")),
                    (&mut self.v[i], format!("v/{name}")),
                ] {
                    let t = find(&key)?;
                    if t.size() != p.size() {
                        return Err(LearnError::OptimiserState(format!(
                            "optimiser state `{key}` has shape {:?}, parameter has {:?}",
                            t.size(),
                            p.size()
                        )));
                    }
                    slot.copy_(t);
                }
            }
            Ok(())
        })?;
        self.steps = steps;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn, Device, Kind};

    #[test]
    fn gradients_do_not_accumulate_across_steps() {
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().var("w", &[3], nn::Init::Const(1.0));
        let mut adam = Adam::new(vec![("w".into(), w.shallow_clone())]);
        let x = Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        let loss = || (&w * &x).sum(Kind::Float);
        let a = adam.backward_step(&loss(), 0.0, 1e9).grad_norm;
        let b = adam.backward_step(&loss(), 0.0, 1e9).grad_norm;
        assert!((a - 14f64.sqrt()).abs() < 1e-5, "{a}");
        assert!((a - b).abs() < 1e-9, "first {a}, second {b}");
    }

    #[test]
    fn a_step_matches_pytorch_adam() {
        // One step from zero moments moves each weight by lr·sign(g).
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().var("w", &[2], nn::Init::Const(0.5));
        let mut adam = Adam::new(vec![("w".into(), w.shallow_clone())]);
        let x = Tensor::from_slice(&[3.0f32, -0.001]);
        adam.backward_step(&(&w * &x).sum(Kind::Float), 0.1, 1e9);
        let got = Vec::<f32>::try_from(&w).unwrap();
        assert!(
            (got[0] - 0.4).abs() < 1e-6 && (got[1] - 0.6).abs() < 1e-5,
            "{got:?}"
        );
    }
}
