//! Flow-time sampling for training (SPEC §3.8): τ = 1 − (0.001 + 0.999·b), b ~ Beta(1.5, 1).
//! openpi draws its noise level from this Beta to emphasise noisy times; mirrored into our
//! convention (τ = 0 is noise), the same emphasis puts mass near τ = 0. The 0.001 is openpi's
//! floor on the noise level, so τ ≤ 0.999.

use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, RngExt};

/// α of the Beta(α, 1) distribution of b.
pub const BETA_ALPHA: f64 = 1.5;
/// Smallest noise level 1 − τ.
pub const MIN_NOISE_LEVEL: f64 = 0.001;

/// One flow time τ ∈ (0, 0.999], drawn from `rng`.
///
/// Beta(α, 1) has the CDF x^α, so b = U^(1/α) for U ~ Uniform[0, 1) samples it exactly by
/// inversion, with exactly one uniform draw per value (a general Beta sampler rejects a
/// variable number), so how far the RNG stream advances depends only on how many times were
/// drawn.
pub fn sample_flow_time<R: Rng + ?Sized>(rng: &mut R) -> f32 {
    let b = rng.random::<f64>().powf(1.0 / BETA_ALPHA);
    (1.0 - (MIN_NOISE_LEVEL + (1.0 - MIN_NOISE_LEVEL) * b)) as f32
}

/// `count` flow times, in draw order.
pub fn sample_flow_times<R: Rng + ?Sized>(rng: &mut R, count: usize) -> Vec<f32> {
    (0..count).map(|_| sample_flow_time(rng)).collect()
}

/// `count` flow times as a tensor on `device`, ready for [`crate::flow_pair`].
///
/// returns: `[count]`
pub fn sample_flow_times_tensor<R: Rng + ?Sized>(
    rng: &mut R,
    count: usize,
    device: &Device,
) -> Tensor<1> {
    let times = sample_flow_times(rng, count);
    Tensor::from_data(TensorData::new(times, [count]), device)
}

#[cfg(test)]
mod tests {
    use burn::tensor::Device;
    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;

    use super::*;

    const SAMPLES: usize = 200_000;

    #[test]
    fn noise_level_follows_the_shifted_beta() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let times = sample_flow_times(&mut rng, SAMPLES);
        assert!(times.iter().all(|&t| (0.0..=0.999).contains(&t)));

        // E[b] = α / (α + 1) = 0.6 for Beta(1.5, 1); sd(b) ≈ 0.26, so over 200k samples the
        // standard error of the mean is ≈ 6e-4 and 3e-3 is a five-sigma bound.
        let n = SAMPLES as f64;
        let mean_noise = times.iter().map(|&t| 1.0 - f64::from(t)).sum::<f64>() / n;
        let expected = MIN_NOISE_LEVEL + (1.0 - MIN_NOISE_LEVEL) * 0.6;
        assert!(
            (mean_noise - expected).abs() < 3e-3,
            "mean 1 − τ = {mean_noise}, expected {expected}"
        );

        // The shape, not only the mean: P(b ≤ x) = x^1.5 (standard error ≤ 1.2e-3 each).
        for x in [0.1, 0.25, 0.5, 0.75, 0.9] {
            let threshold = MIN_NOISE_LEVEL + (1.0 - MIN_NOISE_LEVEL) * x;
            let below = times
                .iter()
                .filter(|&&t| 1.0 - f64::from(t) <= threshold)
                .count() as f64;
            let expected = x.powf(BETA_ALPHA);
            assert!(
                (below / n - expected).abs() < 6e-3,
                "P(b ≤ {x}) = {}, expected {expected}",
                below / n
            );
        }
    }

    #[test]
    fn same_seed_same_times() {
        let draw = |seed| sample_flow_times(&mut ChaCha8Rng::seed_from_u64(seed), 64);
        assert_eq!(draw(3), draw(3));
        assert_ne!(draw(3), draw(4));

        // Resuming from a saved RNG state continues the same sequence.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let head = sample_flow_times(&mut rng, 32);
        let mut resumed = ChaCha8Rng::deserialize_state(&rng.serialize_state());
        let tail = sample_flow_times(&mut resumed, 32);
        assert_eq!([head, tail].concat(), draw(3));
    }

    #[test]
    fn tensor_holds_the_same_draws() {
        let device = Device::flex();
        let tensor = sample_flow_times_tensor(&mut ChaCha8Rng::seed_from_u64(11), 5, &device);
        assert_eq!(tensor.dims(), [5]);
        let expected = sample_flow_times(&mut ChaCha8Rng::seed_from_u64(11), 5);
        assert_eq!(tensor.into_data().try_to_vec::<f32>().unwrap(), expected);
    }
}
