//! Raw-byte fuzzing of every decoder inside `cargo test`: 20,000 random and mutated
//! inputs (see `fuzz_support`; the long run is `cargo bench -p armada-protocol --bench
//! fuzz_decoders -- COUNT`), and the seeds' layouts checked against the real decoders.

mod fuzz_support;

use fuzz_support::{prediction_header, response_header, seeds, split, PREDICTION_HEADER_BYTES};
use protocol::coordinator_to_node::{self, ToNode};
use protocol::{node_to_coordinator, ControlToCoordinator, ControlToNode};

#[test]
fn twenty_thousand_random_and_mutated_inputs_never_panic() {
    let outcome = fuzz_support::run(20_000, 0x00c0_ffee).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(outcome.inputs, 20_000);
    assert!(outcome.mutated > 15_000, "{outcome:?}");
}

/// The seeds are valid messages, so that their mutations reach every check: the byte
/// layout of the headers matches the decoders', and every seed decodes by one decoder.
#[test]
fn every_seed_is_a_valid_message() {
    for (k, s) in seeds().iter().enumerate() {
        let control = ControlToNode::decode(&s.bytes).is_ok()
            || ControlToCoordinator::decode(&s.bytes).is_ok();
        let (h, payload) = split(&s.bytes, PREDICTION_HEADER_BYTES);
        let prediction = coordinator_to_node::decode(&prediction_header(&h), &payload, &s.expected);
        let (h, payload) = split(&s.bytes, fuzz_support::RESPONSE_HEADER_BYTES);
        let response = node_to_coordinator::decode(&response_header(&h), &payload, &s.expected);
        let name = protocol::ipc::run_of_file_name(&String::from_utf8_lossy(&s.bytes)).is_some()
            || String::from_utf8_lossy(&s.bytes)
                .parse::<protocol::SubsystemId>()
                .is_ok();
        assert!(
            control || prediction.is_ok() || response.is_ok() || name,
            "seed {k} decodes nowhere: {prediction:?} {response:?}"
        );
        if let Ok(ToNode::Predict(p)) = prediction {
            assert_eq!(p.data.len(), 12);
            assert_eq!(p.proximal_weight, 0.25);
        }
        if let Ok(r) = response {
            assert_eq!(r.summary.local_cost, 12.5);
            assert_eq!(r.summary.cpu_seconds, 0.001);
        }
    }
}
