//! Decoders never panic: random bytes into every control decoder, random header values
//! and payload lengths into every hot-path decoder.

use proptest::prelude::*;
use protocol::{
    coordinator_to_node, node_to_coordinator, ControlToCoordinator, ControlToNode, Expected,
    PredictionHeader, ResponseHeader, RoundRule, Setup, Shape, SubsystemId, WireError,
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
        let h = PredictionHeader { protocol_version: version, kind, nonce, round, subsystem, n_sequences, samples, stage: 0, proximal_weight: 0.0, step: 0 };
        let payload = vec![0.0; len];
        match coordinator_to_node::decode(&h, &payload, &expected()) {
            Ok(_) => {
                prop_assert_eq!(version, PROTOCOL_VERSION);
                prop_assert_eq!(nonce, 42);
            }
            Err(e) => prop_assert!(matches!(e,
                WireError::VersionMismatch { .. } | WireError::UnexpectedKind { .. }
                | WireError::NonceMismatch { .. } | WireError::RoundMismatch { .. }
                | WireError::SubsystemMismatch { .. } | WireError::ShapeMismatch { .. }
                | WireError::PayloadLength { .. }), "{e}"),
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
            min_curvature: f64::NAN, cpu_seconds: 0.0,
        };
        let payload = vec![0.0; len];
        match node_to_coordinator::decode(&h, &payload, &expected()) {
            Ok(r) => {
                prop_assert_eq!(r.data.len(), 16);
                prop_assert_eq!(round, 3);
            }
            Err(e) => prop_assert!(matches!(e,
                WireError::VersionMismatch { .. } | WireError::UnexpectedKind { .. }
                | WireError::NonceMismatch { .. } | WireError::RoundMismatch { .. }
                | WireError::SubsystemMismatch { .. } | WireError::ShapeMismatch { .. }
                | WireError::PayloadLength { .. } | WireError::UnknownStatus { .. }), "{e}"),
        }
    }
}

// Every other decoder and parser of the crate: names, codes, registration, file names.
proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn name_parsers_never_panic_and_round_trip(text in ".{0,48}", bytes in proptest::collection::vec(any::<u8>(), 0..48)) {
        let lossy = String::from_utf8_lossy(&bytes).into_owned();
        for t in [&text, &lossy] {
            if let Ok(s) = t.parse::<SubsystemId>() {
                prop_assert_eq!(&s.to_string(), t);
                prop_assert_eq!(SubsystemId::from_code(s.code()), s);
            }
            if let Ok(run) = protocol::RunId::new(t) {
                prop_assert_eq!(run.as_str(), t.as_str());
                let file = format!("{}something", run.prefix());
                prop_assert_eq!(protocol::ipc::run_of_file_name(&file), Some(run));
            }
            let _ = protocol::ipc::run_of_file_name(t);
            let _ = protocol::ipc::run_of_file_name(&format!("armada{t}"));
        }
    }

    #[test]
    fn codes_never_panic(code in any::<u32>(), n in any::<u32>(), m in any::<u32>()) {
        let _ = protocol::SolveStatus::from_code(code);
        let _ = protocol::MessageKind::from_code(code);
        let _ = SubsystemId::arm(code);
        prop_assert_eq!(SubsystemId::from_code(code).code(), code);
        let _ = Shape::new(n, m).payload_len();
    }

    #[test]
    fn registrations_are_validated_without_panics(
        version in prop_oneof![Just(PROTOCOL_VERSION), any::<u32>()],
        claimed in any::<u32>(), channel in any::<u32>(), pid in any::<u32>(),
        flip in 0usize..32, value in any::<u8>(),
    ) {
        let r = protocol::Register {
            protocol_version: version,
            subsystem: SubsystemId::from_code(claimed),
            pid,
        };
        let ok = r.validate(SubsystemId::from_code(channel)).is_ok();
        prop_assert_eq!(ok, version == PROTOCOL_VERSION && claimed == channel);
        let bytes = ControlToCoordinator::Register(r).encode().unwrap();
        prop_assert_eq!(ControlToCoordinator::decode(&bytes).unwrap(), ControlToCoordinator::Register(r));
        let mut m = bytes.clone();
        let i = flip % m.len();
        m[i] = value;
        let _ = ControlToCoordinator::decode(&m);
        for cut in 0..bytes.len() {
            prop_assert!(ControlToCoordinator::decode(&bytes[..cut]).is_err());
        }
    }

    #[test]
    fn hot_path_decoders_never_panic_on_any_header(
        version in any::<u32>(), kind in any::<u32>(), nonce in any::<u64>(),
        round in any::<u64>(), subsystem in any::<u32>(), n_sequences in any::<u32>(),
        samples in any::<u32>(), reserved in any::<u32>(), status in any::<u32>(),
        len in 0usize..64, at_least in any::<bool>(), weight in any::<f64>(),
    ) {
        let payload = vec![f64::NAN; len];
        let expected = Expected {
            round: if at_least { RoundRule::AtLeast(round / 2) } else { RoundRule::Exactly(3) },
            ..expected()
        };
        let p = PredictionHeader { protocol_version: version, kind, nonce, round, subsystem, n_sequences, samples, stage: reserved, proximal_weight: weight, step: round };
        let _ = coordinator_to_node::decode(&p, &payload, &expected);
        let r = ResponseHeader {
            protocol_version: version, kind, nonce, round, subsystem, n_sequences, samples,
            reserved, local_cost: f64::NAN, iterations: reserved, status,
            gradient_norm: f64::INFINITY, solve_seconds: -1.0, min_curvature: weight, cpu_seconds: -weight,
        };
        let _ = node_to_coordinator::decode(&r, &payload, &expected);
    }
}

#[test]
fn file_names_give_their_run() {
    use protocol::ipc::run_of_file_name;
    let run = protocol::RunId::new("r1a2b-5f3e9c01-9d0c4e7a").unwrap();
    assert_eq!(
        run_of_file_name(&format!("{}_global_mgmt", run.prefix())),
        Some(run.clone())
    );
    assert_eq!(
        run_of_file_name("armada2_ab_x"),
        protocol::RunId::new("ab").ok()
    );
    for bad in [
        "",
        "armada",
        "armada_ab_",
        "armada3_ab_",
        "armada2_ab",
        "armada2ab_",
        "iox2_x",
        "armada99_x_",
    ] {
        assert_eq!(run_of_file_name(bad), None, "{bad}");
    }
}
