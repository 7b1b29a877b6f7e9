//! The run's seeded draws (see [`scenario::draw`]): the agents draw from the same function as the GM.

pub use scenario::draw::rng_for;
