//! Error statistics as evo's `PE.get_all_statistics` reports them.

/// Statistics of a list of errors, as evo reports them: `rmse = sqrt(mean e²)`, `mean`,
/// `median` (mean of the two middle values for an even count), `std` (population, as
/// `numpy.std`), `min`, `max`, `sse = Σ e²`; plus the count.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stats {
    /// Root mean square.
    pub rmse: f64,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Smallest error.
    pub min: f64,
    /// Largest error.
    pub max: f64,
    /// Sum of squared errors.
    pub sse: f64,
    /// Number of errors.
    pub count: usize,
}

impl Stats {
    /// Statistics of `errors`; `None` when it is empty.
    pub fn of(errors: &[f64]) -> Option<Stats> {
        if errors.is_empty() {
            return None;
        }
        let n = errors.len() as f64;
        let sse: f64 = errors.iter().map(|e| e * e).sum();
        let mean = errors.iter().sum::<f64>() / n;
        let var = errors.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / n;
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        let mid = sorted.len() / 2;
        let median = if sorted.len() % 2 == 1 {
            sorted[mid]
        } else {
            (sorted[mid - 1] + sorted[mid]) / 2.0
        };
        Some(Stats {
            rmse: (sse / n).sqrt(),
            mean,
            median,
            std: var.sqrt(),
            min: sorted[0],
            max: sorted[sorted.len() - 1],
            sse,
            count: errors.len(),
        })
    }

    /// Every statistic multiplied by `k` (`sse` by `k²`), e.g. 100 for metres → centimetres.
    pub fn scaled(&self, k: f64) -> Stats {
        Stats {
            rmse: self.rmse * k,
            mean: self.mean * k,
            median: self.median * k,
            std: self.std * k.abs(),
            min: self.min * k,
            max: self.max * k,
            sse: self.sse * k * k,
            count: self.count,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_numpy_definitions() {
        let s = Stats::of(&[3.0, 1.0, 4.0, 1.0]).unwrap();
        assert_eq!(s.count, 4);
        assert_eq!(s.min, 1.0);
        assert_eq!(s.max, 4.0);
        assert_eq!(s.median, 2.0);
        assert_eq!(s.mean, 2.25);
        assert_eq!(s.sse, 27.0);
        assert!((s.rmse - (27.0f64 / 4.0).sqrt()).abs() < 1e-15);
        // numpy.std([3,1,4,1]) = sqrt(mean((x-2.25)^2)) = sqrt(1.6875)
        assert!((s.std - 1.6875f64.sqrt()).abs() < 1e-15);
        assert_eq!(Stats::of(&[2.0, 1.0, 3.0]).unwrap().median, 2.0);
        assert!(Stats::of(&[]).is_none());
    }
}
