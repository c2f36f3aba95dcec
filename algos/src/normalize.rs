//! Running observation normalisation (parallel Welford), as OmniSafe's `obs_normalize`.

/// Running mean and variance per observation element.
#[derive(Debug, Clone, PartialEq)]
pub struct RunningNorm {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub count: f64,
    /// Normalised values are clipped to ± this.
    pub clip: f32,
}

impl RunningNorm {
    pub fn new(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
            clip: 10.0,
        }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Folds a batch of rows (`n × dim`, row-major) into the statistics.
    pub fn update(&mut self, rows: &[f32]) {
        let d = self.dim();
        let n = (rows.len() / d) as f64;
        if n == 0.0 {
            return;
        }
        for j in 0..d {
            let col = rows.iter().skip(j).step_by(d).map(|&x| x as f64);
            let mean_b = col.clone().sum::<f64>() / n;
            let var_b = col.map(|x| (x - mean_b).powi(2)).sum::<f64>() / n;
            let delta = mean_b - self.mean[j];
            let total = self.count + n;
            let m2 = self.var[j] * self.count + var_b * n + delta * delta * self.count * n / total;
            self.mean[j] += delta * n / total;
            self.var[j] = m2 / total;
        }
        self.count += n;
    }

    /// Normalises rows in place: (x − μ)/√(σ² + 1e-8), clipped.
    pub fn apply(&self, rows: &mut [f32]) {
        let d = self.dim();
        for row in rows.chunks_exact_mut(d) {
            for (j, x) in row.iter_mut().enumerate() {
                let z = (*x as f64 - self.mean[j]) / (self.var[j] + 1e-8).sqrt();
                *x = (z as f32).clamp(-self.clip, self.clip);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batched_updates_match_the_whole_sample() {
        let data: Vec<f32> = (0..40).map(|i| ((i * 37) % 11) as f32 - 3.0).collect();
        let mut a = RunningNorm::new(2);
        a.count = 0.0;
        a.update(&data[..10]);
        a.update(&data[10..]);
        let col0: Vec<f64> = data.iter().step_by(2).map(|&x| x as f64).collect();
        let m = col0.iter().sum::<f64>() / 20.0;
        let v = col0.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 20.0;
        assert!((a.mean[0] - m).abs() < 1e-9 && (a.var[0] - v).abs() < 1e-9);
        let mut row = [m as f32, 0.0];
        a.apply(&mut row);
        assert!(row[0].abs() < 1e-5);
    }
}
