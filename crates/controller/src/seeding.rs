//! Deterministic seeding. Every random stream of a run is derived from the run seed and a
//! stream label, so that results never depend on thread scheduling, process layout or
//! iteration order.

use rand::SeedableRng;

/// The generator type used by agents and worlds.
pub type SwarmRng = rand_pcg::Pcg64Mcg;

/// SplitMix64 finaliser: a bijective, well-mixing map on `u64`.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Stream labels, so that the streams of one run never coincide.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// An agent's own controller generator (indexed by agent).
    Agent = 1,
    /// World set-up: start positions (indexed by 0).
    WorldInit = 2,
    /// Radio noise of one sender in one step (indexed by step and sender).
    RadioNoise = 3,
    /// Listening-buffer subset of one receiver in one step (indexed by step and receiver).
    RadioBuffer = 4,
    /// Temporary-failure schedule (indexed by failure round).
    Failures = 5,
    /// Sensor noise of the Elisa-3 world (indexed by physics tick and robot).
    Sensors = 6,
    /// Entropy normalisation placements.
    Metrics = 7,
}

/// A seed for `stream` at indices `(a, b)` of the run with seed `seed`.
pub fn derive_seed(seed: u64, stream: Stream, a: u64, b: u64) -> u64 {
    mix64(mix64(mix64(seed ^ mix64(stream as u64)) ^ a) ^ b.wrapping_mul(0xD6E8_FEB8_6659_FD93))
}

/// A generator for `stream` at indices `(a, b)`.
pub fn rng_for(seed: u64, stream: Stream, a: u64, b: u64) -> SwarmRng {
    SwarmRng::seed_from_u64(derive_seed(seed, stream, a, b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn derived_streams_are_reproducible_and_distinct() {
        let a: u64 = rng_for(7, Stream::Agent, 3, 0).random();
        let b: u64 = rng_for(7, Stream::Agent, 3, 0).random();
        let c: u64 = rng_for(7, Stream::Agent, 4, 0).random();
        let d: u64 = rng_for(7, Stream::RadioNoise, 3, 0).random();
        let e: u64 = rng_for(8, Stream::Agent, 3, 0).random();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, d);
        assert_ne!(a, e);
    }
}
