//! The audit sensor model: it samples the floor patch under the robot and
//! returns an audit score in `[0, 1]`.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::EnvError;

/// Score = the cell's dirt level plus Gaussian noise, clamped to `[0, 1]`.
/// A score above `dirty_threshold` counts as dirty.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Standard deviation of the additive Gaussian noise. Default 0: the
    /// paper's simulation reads the dirt level exactly.
    pub noise_sigma: f32,
    /// A score above this is dirty. Default 0 in simulation (eq. 4: any dirt
    /// rewards); the paper's real sensor uses 0.25 (section 6).
    pub dirty_threshold: f32,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            noise_sigma: 0.0,
            dirty_threshold: 0.0,
        }
    }
}

/// The dirty threshold the paper uses for its real sensor (section 6).
pub const REAL_SENSOR_DIRTY_THRESHOLD: f32 = 0.25;

impl SensorConfig {
    pub fn validate(&self) -> Result<(), EnvError> {
        if !(self.noise_sigma.is_finite() && self.noise_sigma >= 0.0) {
            return Err(EnvError::config(
                "sensor.noise_sigma",
                format!("must be a finite number >= 0, got {}", self.noise_sigma),
            ));
        }
        if !(0.0..1.0).contains(&self.dirty_threshold) {
            return Err(EnvError::config(
                "sensor.dirty_threshold",
                format!("must be in [0, 1), got {}", self.dirty_threshold),
            ));
        }
        Ok(())
    }

    /// Audit score of a patch with the given dirt level.
    #[inline]
    pub fn score<R: Rng + ?Sized>(&self, dirt: f32, rng: &mut R) -> f32 {
        if self.noise_sigma == 0.0 {
            return dirt;
        }
        (dirt + self.noise_sigma * standard_normal(rng)).clamp(0.0, 1.0)
    }

    #[inline]
    pub fn is_dirty(&self, score: f32) -> bool {
        score > self.dirty_threshold
    }
}

/// One standard normal draw (Box-Muller).
pub fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f32 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1], so ln is finite
    let u2: f64 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn noiseless_score_is_the_dirt_level() {
        let s = SensorConfig::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        assert_eq!(s.score(0.3, &mut rng), 0.3);
        assert!(s.is_dirty(0.1));
        assert!(!s.is_dirty(0.0));
    }

    #[test]
    fn noisy_score_is_clamped_and_unbiased_inside() {
        let s = SensorConfig {
            noise_sigma: 0.1,
            dirty_threshold: 0.25,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let n = 20_000;
        let mut sum = 0.0;
        for _ in 0..n {
            let v = s.score(0.5, &mut rng);
            assert!((0.0..=1.0).contains(&v));
            sum += v as f64;
        }
        let mean = sum / n as f64;
        assert!((mean - 0.5).abs() < 0.005, "mean {mean}");
        for _ in 0..1000 {
            let v = s.score(0.0, &mut rng);
            assert!((0.0..=1.0).contains(&v));
        }
        assert!(!s.is_dirty(0.25));
        assert!(s.is_dirty(0.26));
    }

    #[test]
    fn bad_config_names_the_field() {
        let s = SensorConfig {
            noise_sigma: -1.0,
            dirty_threshold: 0.0,
        };
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("sensor.noise_sigma"), "{e}");
    }
}
