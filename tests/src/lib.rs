//! armada's integration tests (in `tests/`) and the test-only node build they start for
//! fault injection ([`fault`], the `armada-fault-node` binary).

pub mod fault;
