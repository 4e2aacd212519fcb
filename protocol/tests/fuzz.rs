//! Decoders never panic: random bytes into every control decoder, random header values
//! and payload lengths into every hot-path decoder.

use proptest::prelude::*;
use protocol::{
    coordinator_to_node, node_to_coordinator, ControlToCoordinator, ControlToNode, Expected,
    PredictionHeader, ProtocolError, ResponseHeader, RoundRule, Setup, Shape, SubsystemId,
    PROTOCOL_VERSION,
};

fn expected() -> Expected {
    Expected {
        nonce: 42,
        subsystem: SubsystemId::arm(1).unwrap(),
        round: RoundRule::Exactly(3),
        shape: Shape::new(2, 4),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn control_decoders_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let _ = ControlToNode::decode(&bytes);
        let _ = ControlToCoordinator::decode(&bytes);
    }

    #[test]
    fn control_decoders_never_panic_behind_a_valid_version(body in proptest::collection::vec(any::<u8>(), 0..256)) {
        let mut bytes = vec![PROTOCOL_VERSION as u8];
        bytes.extend_from_slice(&body);
        let _ = ControlToNode::decode(&bytes);
        let _ = ControlToCoordinator::decode(&bytes);
    }

    #[test]
    fn mutated_setup_never_panics(flip in 0usize..64, value in any::<u8>(), cut in 0usize..64) {
        let bytes = ControlToNode::Setup(Setup {
            nonce: 7,
            subsystem: SubsystemId::Object,
            scenario_toml: "samples = 801".into(),
            settings: vec![9; 16],
        }).encode().unwrap();
        let mut m = bytes.clone();
        let i = flip % m.len();
        m[i] = value;
        let _ = ControlToNode::decode(&m);
        let _ = ControlToNode::decode(&bytes[..cut.min(bytes.len())]);
    }

    #[test]
    fn prediction_headers_give_typed_errors(
        version in prop_oneof![Just(PROTOCOL_VERSION), any::<u32>()],
        kind in 0u32..5, nonce in prop_oneof![Just(42u64), any::<u64>()],
        round in 0u64..6, subsystem in 0u32..3,
        n_sequences in prop_oneof![Just(2u32), any::<u32>()],
        samples in prop_oneof![Just(4u32), any::<u32>()],
        len in 0usize..40,
    ) {
        let h = PredictionHeader { protocol_version: version, kind, nonce, round, subsystem, n_sequences, samples, reserved: 0 };
        let payload = vec![0.0; len];
        match coordinator_to_node::decode(&h, &payload, &expected()) {
            Ok(_) => {
                prop_assert_eq!(version, PROTOCOL_VERSION);
                prop_assert_eq!(nonce, 42);
            }
            Err(e) => prop_assert!(matches!(e,
                ProtocolError::VersionMismatch { .. } | ProtocolError::UnexpectedKind { .. }
                | ProtocolError::NonceMismatch { .. } | ProtocolError::RoundMismatch { .. }
                | ProtocolError::SubsystemMismatch { .. } | ProtocolError::ShapeMismatch { .. }
                | ProtocolError::PayloadLength { .. }), "{e}"),
        }
    }

    #[test]
    fn response_headers_give_typed_errors(
        version in prop_oneof![Just(PROTOCOL_VERSION), any::<u32>()],
        kind in 0u32..5, nonce in prop_oneof![Just(42u64), any::<u64>()],
        round in 0u64..6, subsystem in 0u32..3,
        n_sequences in prop_oneof![Just(2u32), any::<u32>()],
        samples in prop_oneof![Just(4u32), any::<u32>()],
        status in 0u32..8, len in 0usize..40,
        cost in any::<f64>(),
    ) {
        let h = ResponseHeader {
            protocol_version: version, kind, nonce, round, subsystem, n_sequences, samples,
            reserved: 0, local_cost: cost, iterations: 1, status, gradient_norm: 0.0, solve_seconds: 0.0,
        };
        let payload = vec![0.0; len];
        match node_to_coordinator::decode(&h, &payload, &expected()) {
            Ok(r) => {
                prop_assert_eq!(r.data.len(), 16);
                prop_assert_eq!(round, 3);
            }
            Err(e) => prop_assert!(matches!(e,
                ProtocolError::VersionMismatch { .. } | ProtocolError::UnexpectedKind { .. }
                | ProtocolError::NonceMismatch { .. } | ProtocolError::RoundMismatch { .. }
                | ProtocolError::SubsystemMismatch { .. } | ProtocolError::ShapeMismatch { .. }
                | ProtocolError::PayloadLength { .. } | ProtocolError::UnknownStatus { .. }), "{e}"),
        }
    }
}
