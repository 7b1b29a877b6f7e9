//! Every random draw of a run comes from (seed, participant, step, purpose), never from wall time, so a
//! restarted process (the GM or any participant) draws exactly what it drew before.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};

/// A generator dedicated to one purpose of one participant at one step.
pub fn rng_for(seed: u64, participant: &str, step: u32, purpose: &str) -> ChaCha8Rng {
    let digest = Sha256::digest(format!("{seed}\u{1f}{participant}\u{1f}{step}\u{1f}{purpose}").as_bytes());
    let mut bytes = [0u8; 32];
    bytes.copy_from_slice(&digest);
    ChaCha8Rng::from_seed(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn same_inputs_same_draws_and_different_purposes_differ() {
        let a: u64 = rng_for(7, "Alice", 3, "decay:hunger").random();
        let b: u64 = rng_for(7, "Alice", 3, "decay:hunger").random();
        let c: u64 = rng_for(7, "Alice", 3, "decay:thirst").random();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
