//! Episode seeds and random rotations exactly as Monty HEAD draws them (ALGORITHM.md
//! 8.2): `s_k = int(sha256("{seed}-eval-{k}")) mod 2^32`, then NumPy's
//! `RandomState(s_k).uniform(0, 360, 3)` (MT19937 with the 53-bit double).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};

/// Monty's per-episode seed for global evaluation episode `k`.
pub fn episode_seed(seed: u64, k: usize) -> u32 {
    let digest = Sha256::digest(format!("{seed}-eval-{k}").as_bytes());
    // int(hex, 16) mod 2^32 is the digest's last four bytes, big-endian.
    u32::from_be_bytes([digest[28], digest[29], digest[30], digest[31]])
}

/// The seed of a training episode (our own scheme: training has no random choice in
/// Monty, but the surface policy draws headings).
pub fn training_seed(seed: u64, object_index: usize, epoch: usize) -> u64 {
    let digest = Sha256::digest(format!("{seed}-train-{object_index}-{epoch}").as_bytes());
    u64::from_be_bytes(digest[24..32].try_into().expect("8 bytes"))
}

/// The random stream of an episode's motor policy and goal-state generator: ChaCha8
/// seeded with the episode seed (Monty's `s_k` for evaluation, [`training_seed`] for
/// training).
pub fn policy_rng(episode_seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(episode_seed)
}

/// The seed of patch `patch`'s sensor-noise stream in the episode seeded `episode_seed`
/// (our own scheme): the first 8 bytes of `sha256("{episode_seed}-sensor-noise-{patch}")`,
/// so that the noise of every patch is a stream of its own, independent of the
/// policy's ([`policy_rng`]) and of the other patches'.
pub fn sensor_noise_seed(episode_seed: u64, patch: usize) -> u64 {
    let digest = Sha256::digest(format!("{episode_seed}-sensor-noise-{patch}").as_bytes());
    u64::from_be_bytes(digest[..8].try_into().expect("8 bytes"))
}

/// MT19937 as NumPy's legacy `RandomState(int)` seeds it (`init_genrand`), from the
/// `rand_mt` crate, with NumPy's 53-bit double.
#[derive(Debug, Clone)]
pub struct Mt19937(rand_mt::Mt);

impl Mt19937 {
    /// `init_genrand(seed)`.
    pub fn new(seed: u32) -> Self {
        Self(rand_mt::Mt::new(seed))
    }

    /// The next 32-bit output.
    pub fn next_u32(&mut self) -> u32 {
        self.0.next_u32()
    }

    /// NumPy's `random_sample`: `((a >> 5) * 2^26 + (b >> 6)) / 2^53`.
    pub fn next_f64(&mut self) -> f64 {
        let a = f64::from(self.next_u32() >> 5);
        let b = f64::from(self.next_u32() >> 6);
        (a * 67_108_864.0 + b) / 9_007_199_254_740_992.0
    }
}

/// The random rotation of global evaluation episode `k`: Euler "xyz" degrees, each
/// uniform in [0, 360) (per-angle, not uniform on SO(3), as Monty does).
pub fn monty_random_rotation(seed: u64, k: usize) -> [f64; 3] {
    let mut rng = Mt19937::new(episode_seed(seed, k));
    [0, 1, 2].map(|_| 360.0 * rng.next_f64())
}

/// `count` rotations for episodes `0..count`.
pub fn random_rotations(seed: u64, count: usize) -> Vec<[f64; 3]> {
    (0..count).map(|k| monty_random_rotation(seed, k)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The policy and every patch's noise draw different sequences (issue 19 item 5:
    /// the sensor module and the policy were both seeded with the episode seed).
    #[test]
    fn policy_and_sensor_noise_streams_differ() {
        use rand::RngCore;
        let first = |mut rng: ChaCha8Rng| (0..8).map(|_| rng.next_u64()).collect::<Vec<_>>();
        for k in 0..20 {
            let seed = u64::from(episode_seed(42, k));
            let mut streams = vec![first(policy_rng(seed))];
            streams.extend(
                (0..16).map(|i| first(ChaCha8Rng::seed_from_u64(sensor_noise_seed(seed, i)))),
            );
            for (a, x) in streams.iter().enumerate() {
                for y in &streams[a + 1..] {
                    assert!(
                        x.iter().zip(y).all(|(u, v)| u != v),
                        "episode {k}: shared draws"
                    );
                }
            }
            // Deterministic: the same seed gives the same stream.
            assert_eq!(first(policy_rng(seed)), streams[0]);
            assert_eq!(sensor_noise_seed(seed, 3), sensor_noise_seed(seed, 3));
        }
    }

    #[test]
    fn seeds_and_rotations_match_monty_test_vectors() {
        // ALGORITHM.md 8.2 test vectors (seed 42).
        let cases = [
            (0, 1_170_100_843, [73.186700, 104.706313, 188.557395]),
            (1, 1_680_878_960, [49.989097, 20.272075, 298.322875]),
            (2, 2_497_867_848, [110.385455, 294.530470, 201.130256]),
            (99, 2_982_750_665, [31.437693, 72.641259, 274.478904]),
            (230, 277_038_823, [351.575122, 68.350887, 304.588029]),
        ];
        for (k, seed, angles) in cases {
            assert_eq!(episode_seed(42, k), seed, "episode {k}");
            let got = monty_random_rotation(42, k);
            for i in 0..3 {
                assert!(
                    (got[i] - angles[i]).abs() < 1e-5,
                    "episode {k}: {got:?} vs {angles:?}"
                );
            }
        }
    }

    #[test]
    fn mt19937_matches_the_reference_output() {
        // The reference implementation's first output for init_genrand(5489).
        assert_eq!(Mt19937::new(5489).next_u32(), 3_499_211_612);
    }
}
