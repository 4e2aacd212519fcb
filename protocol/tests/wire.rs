//! Names, encode/decode round trips, and every decoder's rejections.

use protocol::plant::{measurement_len, FromPlant, PlantHeader, PlantKind, ToPlant};
use protocol::{
    coordinator_to_node, node_to_coordinator, plant_service_name, service_name, Channel,
    ControlToCoordinator, ControlToNode, Expected, MessageKind, PlantChannel, Prediction,
    PredictionKind, Register, Response, RoundRule, RunId, Setup, Shape, Shutdown, SolveStatus,
    SolveSummary, SubsystemId, ToNode, WireError, PROTOCOL_VERSION,
};

fn arm(i: u32) -> SubsystemId {
    SubsystemId::arm(i).unwrap()
}

#[test]
fn subsystem_names_round_trip_and_errors_name_the_text() {
    for s in [SubsystemId::Object, arm(1), arm(64)] {
        assert_eq!(s.to_string().parse::<SubsystemId>().unwrap(), s);
        assert_eq!(SubsystemId::from_code(s.code()), s);
    }
    assert_eq!(arm(3).to_string(), "arm-3");
    assert_eq!(SubsystemId::Object.to_string(), "object");
    for bad in [
        "arm-0",
        "arm-01",
        "arm-",
        "arm-x",
        "Arm-1",
        "objects",
        "",
        "arm--1",
        "arm-+1",
        "arm-99999999999",
    ] {
        let err = bad.parse::<SubsystemId>().unwrap_err();
        assert_eq!(err, WireError::InvalidSubsystem { text: bad.into() });
        assert!(err.to_string().contains(&format!("{bad:?}")));
    }
    assert!(SubsystemId::arm(0).is_err());
}

#[test]
fn run_ids_are_validated() {
    for ok in ["a", "run-1_B", &"x".repeat(32)] {
        assert_eq!(RunId::new(ok).unwrap().as_str(), ok);
    }
    for bad in ["", "a b", "a/b", "a.b", "é", &"x".repeat(33)] {
        let err = RunId::new(bad).unwrap_err();
        assert!(
            matches!(err, WireError::InvalidRunId { ref text, .. } if text == bad),
            "{err}"
        );
    }
    let a = RunId::fresh();
    let b = RunId::fresh();
    assert_ne!(a, b);
    assert_eq!(RunId::new(a.as_str()).unwrap(), a);
}

#[test]
fn prefixes_are_prefix_free_and_names_fit_iceoryx2() {
    let a = RunId::new("a").unwrap();
    let ab = RunId::new("a_b").unwrap();
    assert!(!ab.prefix().starts_with(&a.prefix()));
    assert!(!a.prefix().starts_with(&ab.prefix()));
    let long = RunId::new(&"z".repeat(32)).unwrap();
    let config = protocol::run_config(&long);
    assert_eq!(config.global.prefix.to_string(), long.prefix());
    let name = service_name(&long, Channel::ControlToCoordinator, &arm(4_000_000_000));
    assert!(iceoryx2::prelude::ServiceName::new(&name).is_ok(), "{name}");
    assert_eq!(
        service_name(&a, Channel::NodeToCoordinator, &SubsystemId::Object),
        "armada/a/node_to_coordinator/object"
    );
}

const NONCE: u64 = 0xfeed_beef;

fn expected(subsystem: SubsystemId, round: RoundRule, shape: Shape) -> Expected {
    Expected {
        nonce: NONCE,
        subsystem,
        round,
        shape,
    }
}

#[test]
fn prediction_round_trip_and_rejections() {
    let shape = Shape::new(2, 3);
    let data: Vec<f64> = (0..12).map(f64::from).collect();
    let msg = ToNode::Predict(Prediction {
        nonce: NONCE,
        round: 5,
        subsystem: arm(2),
        shape,
        data: &data,
        stage: 3,
        step: 0,
        proximal_weight: 0.125,
    });
    let header = msg.header().unwrap();
    assert_eq!(header.kind, MessageKind::Predict.code());
    assert_eq!((header.stage, header.proximal_weight), (3, 0.125));
    let exp = expected(arm(2), RoundRule::Exactly(5), shape);
    assert_eq!(
        coordinator_to_node::decode(&header, &data, &exp).unwrap(),
        msg
    );
    assert!(coordinator_to_node::decode(
        &header,
        &data,
        &expected(arm(2), RoundRule::AtLeast(5), shape)
    )
    .is_ok());

    let bad = |h: protocol::PredictionHeader, payload: &[f64], e: &Expected| {
        coordinator_to_node::decode(&h, payload, e).unwrap_err()
    };
    let h = protocol::PredictionHeader {
        protocol_version: 99,
        ..header
    };
    assert_eq!(
        bad(h, &data, &exp),
        WireError::VersionMismatch {
            ours: PROTOCOL_VERSION,
            theirs: 99
        }
    );
    let h = protocol::PredictionHeader {
        kind: MessageKind::Response.code(),
        ..header
    };
    assert!(matches!(
        bad(h, &data, &exp),
        WireError::UnexpectedKind { kind: 3, .. }
    ));
    // A continuation weight that no proximal term can have.
    for weight in [-1.0, f64::NAN, f64::INFINITY] {
        let h = protocol::PredictionHeader {
            proximal_weight: weight,
            ..header
        };
        assert!(matches!(
            bad(h, &data, &exp),
            WireError::InvalidProximalWeight { stage: 3, .. }
        ));
    }
    let h = protocol::PredictionHeader { kind: 77, ..header };
    assert!(matches!(
        bad(h, &data, &exp),
        WireError::UnexpectedKind { kind: 77, .. }
    ));
    let h = protocol::PredictionHeader { nonce: 1, ..header };
    assert_eq!(
        bad(h, &data, &exp),
        WireError::NonceMismatch {
            expected: NONCE,
            got: 1
        }
    );
    let h = protocol::PredictionHeader { round: 4, ..header };
    assert_eq!(
        bad(h, &data, &exp),
        WireError::RoundMismatch {
            expected: 5,
            got: 4
        }
    );
    assert_eq!(
        bad(h, &data, &expected(arm(2), RoundRule::AtLeast(5), shape)),
        WireError::RoundMismatch {
            expected: 5,
            got: 4
        }
    );
    let h = protocol::PredictionHeader {
        subsystem: 0,
        ..header
    };
    assert_eq!(
        bad(h, &data, &exp),
        WireError::SubsystemMismatch {
            expected: arm(2),
            got: SubsystemId::Object
        }
    );
    let h = protocol::PredictionHeader {
        n_sequences: 3,
        ..header
    };
    assert!(matches!(
        bad(h, &data, &exp),
        WireError::ShapeMismatch {
            got_sequences: 3,
            ..
        }
    ));
    let h = protocol::PredictionHeader {
        samples: 2,
        ..header
    };
    assert!(matches!(
        bad(h, &data, &exp),
        WireError::ShapeMismatch { got_samples: 2, .. }
    ));
    assert_eq!(
        bad(header, &data[..11], &exp),
        WireError::PayloadLength {
            expected: 12,
            got: 11
        }
    );
    let huge = protocol::PredictionHeader {
        n_sequences: u32::MAX,
        samples: u32::MAX,
        ..header
    };
    let exp_huge = expected(
        arm(2),
        RoundRule::Exactly(5),
        Shape::new(u32::MAX, u32::MAX),
    );
    assert!(matches!(
        bad(huge, &data, &exp_huge),
        WireError::PayloadLength { .. }
    ));

    // Sending side: data must match its shape.
    let wrong = ToNode::Predict(Prediction {
        nonce: NONCE,
        round: 5,
        subsystem: arm(2),
        shape,
        data: &data[..3],
        stage: 0,
        step: 0,
        proximal_weight: 0.0,
    });
    assert_eq!(
        wrong.header().unwrap_err(),
        WireError::PayloadLength {
            expected: 12,
            got: 3
        }
    );
}

#[test]
fn hot_shutdown_round_trip() {
    let msg = ToNode::Shutdown {
        nonce: NONCE,
        round: 9,
        subsystem: SubsystemId::Object,
    };
    let header = msg.header().unwrap();
    assert!(msg.payload().is_empty());
    // Shape is not checked for a Shutdown; nonce and subsystem are.
    let exp = expected(
        SubsystemId::Object,
        RoundRule::AtLeast(0),
        Shape::new(65, 801),
    );
    assert_eq!(
        coordinator_to_node::decode(&header, &[], &exp).unwrap(),
        msg
    );
    let exp = expected(arm(1), RoundRule::AtLeast(0), Shape::new(65, 801));
    assert!(matches!(
        coordinator_to_node::decode(&header, &[], &exp),
        Err(WireError::SubsystemMismatch { .. })
    ));
}

fn summary() -> SolveSummary {
    SolveSummary {
        local_cost: 1.5,
        iterations: 12,
        status: SolveStatus::MaxIterations,
        gradient_norm: 1e-4,
        solve_seconds: 0.25,
        cpu_seconds: 0.125,
        min_curvature: None,
    }
}

#[test]
fn response_round_trip_and_rejections() {
    let shape = Shape::new(65, 801);
    let data = vec![0.5; 2 * 65 * 801];
    let msg = Response {
        nonce: NONCE,
        round: 3,
        subsystem: SubsystemId::Object,
        shape,
        summary: summary(),
        data: &data,
    };
    let header = msg.header().unwrap();
    let exp = expected(SubsystemId::Object, RoundRule::Exactly(3), shape);
    assert_eq!(
        node_to_coordinator::decode(&header, &data, &exp).unwrap(),
        msg
    );
    // The plain local curvature of a continuation stage travels (NaN when none).
    assert!(header.min_curvature.is_nan());
    // Both clocks of the node's computation travel.
    assert_eq!((header.solve_seconds, header.cpu_seconds), (0.25, 0.125));
    let curved = Response {
        summary: SolveSummary {
            min_curvature: Some(-0.0125),
            ..summary()
        },
        ..msg
    };
    assert_eq!(
        node_to_coordinator::decode(&curved.header().unwrap(), &data, &exp).unwrap(),
        curved
    );

    let bad = |h: protocol::ResponseHeader, payload: &[f64]| {
        node_to_coordinator::decode(&h, payload, &exp).unwrap_err()
    };
    use protocol::ResponseHeader as H;
    assert_eq!(
        bad(
            H {
                protocol_version: 0,
                ..header
            },
            &data
        ),
        WireError::VersionMismatch {
            ours: PROTOCOL_VERSION,
            theirs: 0
        }
    );
    assert!(matches!(
        bad(
            H {
                kind: MessageKind::Predict.code(),
                ..header
            },
            &data
        ),
        WireError::UnexpectedKind { kind: 1, .. }
    ));
    assert_eq!(
        bad(H { nonce: 2, ..header }, &data),
        WireError::NonceMismatch {
            expected: NONCE,
            got: 2
        }
    );
    assert_eq!(
        bad(H { round: 4, ..header }, &data),
        WireError::RoundMismatch {
            expected: 3,
            got: 4
        }
    );
    assert_eq!(
        bad(
            H {
                subsystem: 7,
                ..header
            },
            &data
        ),
        WireError::SubsystemMismatch {
            expected: SubsystemId::Object,
            got: arm(7)
        }
    );
    assert!(matches!(
        bad(
            H {
                n_sequences: 64,
                ..header
            },
            &data
        ),
        WireError::ShapeMismatch { .. }
    ));
    assert_eq!(
        bad(header, &data[1..]),
        WireError::PayloadLength {
            expected: data.len(),
            got: data.len() - 1
        }
    );
    assert_eq!(
        bad(
            H {
                status: 0,
                ..header
            },
            &data
        ),
        WireError::UnknownStatus { code: 0 }
    );
    for s in [
        SolveStatus::Converged,
        SolveStatus::MaxIterations,
        SolveStatus::MaxTime,
        SolveStatus::Stalled,
        SolveStatus::Failed,
    ] {
        assert_eq!(SolveStatus::from_code(s.code()).unwrap(), s);
    }
}

#[test]
fn control_round_trips() {
    let setup = ControlToNode::Setup(Setup {
        nonce: NONCE,
        subsystem: arm(3),
        scenario_toml: "[arms]\ncount = 3\n".into(),
        settings: vec![1, 2, 3],
    });
    assert_eq!(
        ControlToNode::decode(&setup.encode().unwrap()).unwrap(),
        setup
    );
    let shutdown = ControlToNode::Shutdown(Shutdown {
        reason: "done".into(),
    });
    assert_eq!(
        ControlToNode::decode(&shutdown.encode().unwrap()).unwrap(),
        shutdown
    );
    let register = ControlToCoordinator::Register(Register::new(SubsystemId::Object));
    assert_eq!(
        ControlToCoordinator::decode(&register.encode().unwrap()).unwrap(),
        register
    );
}

#[test]
fn control_decoders_reject_bad_input() {
    let bytes = ControlToNode::Shutdown(Shutdown {
        reason: "done".into(),
    })
    .encode()
    .unwrap();
    // Another protocol version: the error names both.
    let mut other = bytes.clone();
    other[0] = (PROTOCOL_VERSION + 1) as u8; // small varints are one byte
    let err = ControlToNode::decode(&other).unwrap_err();
    assert_eq!(
        err,
        WireError::VersionMismatch {
            ours: PROTOCOL_VERSION,
            theirs: PROTOCOL_VERSION + 1
        }
    );
    assert!(err
        .to_string()
        .contains(&format!("version {}", PROTOCOL_VERSION + 1)));
    // Truncated, trailing, empty, unknown variant.
    assert!(matches!(
        ControlToNode::decode(&bytes[..bytes.len() - 1]),
        Err(WireError::Decode(_))
    ));
    let mut trailing = bytes.clone();
    trailing.push(0);
    assert!(matches!(
        ControlToNode::decode(&trailing),
        Err(WireError::Decode(_))
    ));
    assert!(matches!(
        ControlToNode::decode(&[]),
        Err(WireError::Decode(_))
    ));
    assert!(matches!(
        ControlToCoordinator::decode(&[PROTOCOL_VERSION as u8, 9]),
        Err(WireError::Decode(_))
    ));
    // A length prefix far beyond the data must not allocate or panic.
    let mut huge = vec![PROTOCOL_VERSION as u8, 1, 0xfd];
    huge.extend_from_slice(&u64::MAX.to_le_bytes());
    assert!(matches!(
        ControlToNode::decode(&huge),
        Err(WireError::Decode(_))
    ));
}

#[test]
fn registration_checks_version_and_channel() {
    let ok = Register::new(arm(1));
    assert!(ok.validate(arm(1)).is_ok());
    let old = Register {
        protocol_version: 0,
        ..ok
    };
    let err = old.validate(arm(1)).unwrap_err();
    assert_eq!(
        err,
        WireError::VersionMismatch {
            ours: PROTOCOL_VERSION,
            theirs: 0
        }
    );
    assert!(err
        .to_string()
        .contains(&format!("speaks version {PROTOCOL_VERSION}")));
    assert!(err.to_string().contains("sent version 0"));
    assert_eq!(
        ok.validate(arm(2)).unwrap_err(),
        WireError::RegistrationMismatch {
            channel: arm(2),
            claimed: arm(1)
        }
    );
}

#[test]
fn tangent_and_adjoint_round_trips_keep_their_kinds() {
    let shape = Shape::new(2, 3);
    let data: Vec<f64> = (0..12).map(|i| 0.5 * f64::from(i)).collect();
    for kind in [MessageKind::Tangent, MessageKind::Adjoint] {
        let p = Prediction {
            nonce: NONCE,
            round: 6,
            subsystem: arm(1),
            shape,
            data: &data,
            stage: 0,
            step: 0,
            proximal_weight: 0.0,
        };
        let msg = if kind == MessageKind::Tangent {
            ToNode::Tangent(p)
        } else {
            ToNode::Adjoint(p)
        };
        let header = msg.header().unwrap();
        assert_eq!(header.kind, kind.code());
        let exp = expected(arm(1), RoundRule::AtLeast(6), shape);
        assert_eq!(
            coordinator_to_node::decode(&header, &data, &exp).unwrap(),
            msg
        );
        // The shape checks apply as to a prediction.
        assert!(coordinator_to_node::decode(&header, &data[..10], &exp).is_err());
    }
}

#[test]
fn step_and_commit_round_trips_carry_their_step() {
    let shape = Shape::new(2, 3);
    let data: Vec<f64> = (0..12).map(f64::from).collect();
    for kind in [PredictionKind::Step, PredictionKind::Commit] {
        let msg = kind.message(Prediction {
            nonce: NONCE,
            round: 9,
            subsystem: arm(2),
            shape,
            data: &data,
            stage: 0,
            step: 17,
            proximal_weight: 0.0,
        });
        let header = msg.header().unwrap();
        assert_eq!(header.step, 17);
        let code = if kind == PredictionKind::Step { 7 } else { 8 };
        assert_eq!(header.kind, code);
        let exp = expected(arm(2), RoundRule::AtLeast(9), shape);
        let back = coordinator_to_node::decode(&header, &data, &exp).unwrap();
        assert_eq!(back, msg);
        match back {
            ToNode::Step(p) | ToNode::Commit(p) => assert_eq!(p.step, 17),
            other => panic!("{kind:?} came back as {other:?}"),
        }
    }
}

#[test]
fn plant_samples_are_checked_and_plant_messages_round_trip() {
    let data = [0.1, 0.2, 0.3, 0.4, 1.0, 2.0, 3.0, 4.0];
    assert_eq!(measurement_len(arm(1)), 8);
    assert_eq!(measurement_len(SubsystemId::Object), 4);
    let h = PlantHeader::new(PlantKind::Measurement, NONCE, 3, arm(1), data.len());
    assert_eq!(h.step, 3);
    h.check(&data, PlantKind::Measurement, NONCE, arm(1), 8)
        .unwrap();
    assert_eq!(
        h.check(&data, PlantKind::Plan, NONCE, arm(1), 8),
        Err(WireError::UnexpectedKind {
            kind: PlantKind::Measurement as u32,
            channel: "plant"
        })
    );
    assert_eq!(
        h.check(&data, PlantKind::Measurement, NONCE + 1, arm(1), 8),
        Err(WireError::NonceMismatch {
            expected: NONCE + 1,
            got: NONCE
        })
    );
    assert_eq!(
        h.check(&data, PlantKind::Measurement, NONCE, arm(2), 8),
        Err(WireError::SubsystemMismatch {
            expected: arm(2),
            got: arm(1)
        })
    );
    assert_eq!(
        h.check(&data[..4], PlantKind::Measurement, NONCE, arm(1), 8),
        Err(WireError::PayloadLength {
            expected: 8,
            got: 4
        })
    );
    let mut nan = data;
    nan[2] = f64::NAN;
    let err = h
        .check(&nan, PlantKind::Measurement, NONCE, arm(1), 8)
        .unwrap_err();
    assert!(
        err.to_string()
            .contains("non-finite number in the plant sample of arm-1 for step 3"),
        "{err}"
    );
    let old = PlantHeader {
        protocol_version: 7,
        ..h
    };
    assert!(matches!(
        old.check(&data, PlantKind::Measurement, NONCE, arm(1), 8),
        Err(WireError::VersionMismatch { theirs: 7, .. })
    ));
    for m in [
        ToPlant::Start { nonce: NONCE },
        ToPlant::Advance { step: 4 },
        ToPlant::Stop {
            reason: "done".into(),
        },
    ] {
        assert_eq!(ToPlant::decode(&m.encode().unwrap()).unwrap(), m);
    }
    let r = FromPlant::Measured {
        step: 2,
        state: data.to_vec(),
    };
    assert_eq!(FromPlant::decode(&r.encode().unwrap()).unwrap(), r);
    assert!(FromPlant::decode(&[1, 2, 3]).is_err());
    assert_eq!(
        plant_service_name(&RunId::new("r1").unwrap(), PlantChannel::Plan, Some(arm(2))),
        "armada/r1/plant_plan/arm-2"
    );
    assert_eq!(
        plant_service_name(&RunId::new("r1").unwrap(), PlantChannel::Command, None),
        "armada/r1/plant_command"
    );
}
