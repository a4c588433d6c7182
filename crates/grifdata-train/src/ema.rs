//! An exponential moving average of the trained weights ([`Ema`]): the copy a finished policy
//! run keeps (Diffusion Policy, robomimic and most BC code roll out the average, not the last
//! step's weights). Stored in a checkpoint as `ema.<name>` beside the tensors, so a resumed
//! run averages on from where it was.

/// The running average of a list of tensors, in the optimizer's order.
#[derive(Debug, Clone, PartialEq)]
pub struct Ema {
    /// The longest horizon: the average's decay once warmed up.
    pub decay: f32,
    /// The averaged values, one per tracked tensor.
    pub shadow: Vec<Vec<f32>>,
    /// Updates so far.
    pub updates: u64,
}

impl Ema {
    /// An average that starts at `tensors`' values.
    #[must_use]
    pub fn new(decay: f32, tensors: &[&[f32]]) -> Self {
        Ema {
            decay,
            shadow: tensors.iter().map(|t| t.to_vec()).collect(),
            updates: 0,
        }
    }

    /// The decay of update `k` (0-based): `min(decay, (1 + k) / (10 + k))`, so the first
    /// steps' random weights leave the average quickly (the warm-up of `timm` and Diffusion
    /// Policy).
    #[must_use]
    pub fn decay_at(&self, k: u64) -> f32 {
        let k = k as f32;
        self.decay.min((1.0 + k) / (10.0 + k))
    }

    /// Moves the average toward `tensors` (the same list, in the same order, as at
    /// [`Ema::new`]).
    pub fn update(&mut self, tensors: &[&[f32]]) {
        let d = self.decay_at(self.updates);
        self.updates += 1;
        for (s, t) in self.shadow.iter_mut().zip(tensors) {
            for (a, v) in s.iter_mut().zip(t.iter()) {
                *a = d * *a + (1.0 - d) * v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Ema;

    #[test]
    fn the_average_warms_up_then_follows_at_its_decay() {
        let mut e = Ema::new(0.9, &[&[0.0, 10.0]]);
        // Update 0 keeps a tenth of the old value: the start leaves fast.
        e.update(&[&[1.0, 0.0]]);
        assert!((e.shadow[0][0] - 0.9).abs() < 1e-6, "{:?}", e.shadow);
        assert!((e.shadow[0][1] - 1.0).abs() < 1e-6, "{:?}", e.shadow);
        // Once warmed up the decay is the cap.
        assert!((e.decay_at(1000) - 0.9).abs() < 1e-6);
        assert!(e.decay_at(5) < 0.9);
        // A constant input is a fixed point.
        for _ in 0..200 {
            e.update(&[&[1.0, 0.0]]);
        }
        assert!((e.shadow[0][0] - 1.0).abs() < 1e-5 && e.shadow[0][1].abs() < 1e-5);
        assert_eq!(e.updates, 201);
    }
}
