//! The branch-and-bound search (ALGORITHM.md §4–§5): the search, its upper bounds and its seed.

pub mod bnb;
mod coarse;
mod cube_test;
mod node;
pub(crate) mod pipeline;
pub(crate) mod schedule;
pub mod seed;
pub mod upper;
