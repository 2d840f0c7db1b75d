//! Adam (Kingma & Ba, 2015) with a learning rate per variable.
//!
//! ```text
//! m ← β₁ m + (1 − β₁) g      v ← β₂ v + (1 − β₂) g²
//! x ← x − lr · m̂ / (√v̂ + ε),   m̂ = m / (1 − β₁ᵗ),  v̂ = v / (1 − β₂ᵗ)
//! ```

/// The state of Adam over a flat vector of variables.
#[derive(Clone, Debug)]
pub struct Adam {
    learning_rates: Vec<f64>,
    beta1: f64,
    beta2: f64,
    epsilon: f64,
    first_moment: Vec<f64>,
    second_moment: Vec<f64>,
    steps: i32,
}

impl Adam {
    /// Adam with the usual β₁ = 0.9, β₂ = 0.999, ε = 1e-8 and one learning rate per variable.
    pub fn new(learning_rates: Vec<f64>) -> Self {
        let n = learning_rates.len();
        Self {
            learning_rates,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
            first_moment: vec![0.0; n],
            second_moment: vec![0.0; n],
            steps: 0,
        }
    }

    /// One step: updates `x` in place from the gradient `g`.
    pub fn step(&mut self, x: &mut [f64], g: &[f64]) {
        debug_assert_eq!(x.len(), self.learning_rates.len());
        debug_assert_eq!(g.len(), x.len());
        self.steps += 1;
        let c1 = 1.0 - self.beta1.powi(self.steps);
        let c2 = 1.0 - self.beta2.powi(self.steps);
        for i in 0..x.len() {
            let m = self.beta1 * self.first_moment[i] + (1.0 - self.beta1) * g[i];
            let v = self.beta2 * self.second_moment[i] + (1.0 - self.beta2) * g[i] * g[i];
            self.first_moment[i] = m;
            self.second_moment[i] = v;
            x[i] -= self.learning_rates[i] * (m / c1) / ((v / c2).sqrt() + self.epsilon);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_minimises_a_badly_scaled_quadratic() {
        // f = 0.5 (1000 x0² + 0.001 x1²): Adam's per-variable normalisation copes with both.
        let mut x = vec![1.0, -1.0];
        let mut adam = Adam::new(vec![0.05, 0.05]);
        for _ in 0..2000 {
            let g = vec![1000.0 * x[0], 0.001 * x[1]];
            adam.step(&mut x, &g);
        }
        assert!(x[0].abs() < 1e-3 && x[1].abs() < 1e-2, "{x:?}");
    }
}
