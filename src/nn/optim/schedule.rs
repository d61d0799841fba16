//! The multi-step learning-rate schedule of the reference trainer (spec §4.1).

use serde::{Deserialize, Serialize};

/// `torch.optim.lr_scheduler.MultiStepLR`: the rate is multiplied by `gamma` at every milestone
/// epoch, the scheduler being stepped once at the end of each epoch. The reference defaults
/// (milestones 15 and 20, γ = 0.25) give 1e-4 for epochs 0–14, 2.5e-5 for 15–19 and 6.25e-6 from 20.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MultiStepLr {
    /// Learning rate of epoch 0.
    pub base_lr: f64,
    /// Epochs at whose start the rate is multiplied by `gamma` (need not be sorted; a repeated
    /// milestone applies `gamma` once per occurrence, as in PyTorch's `Counter`).
    pub milestones: Vec<usize>,
    /// Multiplicative factor.
    pub gamma: f64,
}

impl MultiStepLr {
    /// A schedule with explicit milestones and factor.
    pub fn new(base_lr: f64, milestones: Vec<usize>, gamma: f64) -> Self {
        MultiStepLr {
            base_lr,
            milestones,
            gamma,
        }
    }

    /// The reference schedule: milestones [15, 20], γ = 0.25.
    pub fn reference(base_lr: f64) -> Self {
        Self::new(base_lr, vec![15, 20], 0.25)
    }

    /// The learning rate used during `epoch` (0-based). Computed as PyTorch's chained form does,
    /// by repeated multiplication in f64, so it equals `param_group["lr"]` bit for bit.
    pub fn lr(&self, epoch: usize) -> f64 {
        let mut lr = self.base_lr;
        // PyTorch applies the milestone factors of epoch 0 already when the scheduler is built.
        for e in 0..=epoch {
            for &m in &self.milestones {
                if m == e {
                    lr *= self.gamma;
                }
            }
        }
        lr
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_schedule() {
        let s = MultiStepLr::reference(1e-4);
        for e in 0..15 {
            assert_eq!(s.lr(e), 1e-4);
        }
        for e in 15..20 {
            assert_eq!(s.lr(e), 2.5e-5);
        }
        for e in 20..30 {
            assert_eq!(s.lr(e), 6.25e-6);
        }
    }

    #[test]
    fn repeated_and_unsorted_milestones() {
        let s = MultiStepLr::new(1.0, vec![3, 1, 3], 0.5);
        assert_eq!(s.lr(0), 1.0);
        assert_eq!(s.lr(1), 0.5);
        assert_eq!(s.lr(2), 0.5);
        assert_eq!(s.lr(3), 0.125);
    }
}
