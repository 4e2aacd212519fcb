//! The frames that carry a relayed subsystem's messages between hosts
//! (`protocol::ipc::Frame`): every kind survives its encoding unchanged, and a frame of
//! another protocol version, a truncated one or trailing bytes are refused by name.

use protocol::ipc::Frame;
use protocol::plant::{PlantHeader, PlantKind};
use protocol::{PredictionHeader, ResponseHeader, SubsystemId, WireError, PROTOCOL_VERSION};

fn frames() -> Vec<Frame> {
    let arm = SubsystemId::arm(2).expect("arm");
    let request = PredictionHeader {
        protocol_version: PROTOCOL_VERSION,
        kind: 1,
        nonce: 0xfeed_beef,
        round: 7,
        subsystem: 2,
        n_sequences: 2,
        samples: 3,
        stage: 1,
        proximal_weight: 0.25,
        step: 4,
    };
    let response = ResponseHeader {
        nonce: 0xfeed_beef,
        round: 7,
        ..ResponseHeader::default()
    };
    let plant = PlantHeader::new(PlantKind::Measurement, 0xfeed_beef, 4, arm, 3);
    vec![
        Frame::Request {
            header: request,
            // Exact values: signed zero, subnormals and extremes cross unchanged.
            data: vec![-0.0, f64::MIN_POSITIVE / 3.0, f64::MAX, 1.0 / 3.0],
        },
        Frame::Response {
            header: response,
            data: vec![std::f64::consts::PI; 9],
        },
        Frame::Measurement {
            header: plant,
            data: vec![0.1, -0.2, 0.3],
        },
        Frame::Plan {
            header: PlantHeader::new(PlantKind::Plan, 1, 4, arm, 2),
            data: vec![1.5, -2.5],
        },
        Frame::ToNode(vec![1, 2, 3]),
        Frame::ToCoordinator(Vec::new()),
        Frame::Lost {
            reason: "its node process (pid 12) is gone".into(),
        },
        Frame::End {
            reason: "the coordinator's process is gone".into(),
        },
    ]
}

#[test]
fn every_frame_survives_its_encoding_bit_for_bit() {
    for frame in frames() {
        let bytes = frame.encode().expect("encode");
        let back = Frame::decode(&bytes).expect("decode");
        assert_eq!(back, frame);
        if let (Frame::Request { data: a, .. }, Frame::Request { data: b, .. }) = (&back, &frame) {
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(a), bits(b));
        }
    }
}

#[test]
fn frames_of_another_version_or_cut_short_are_refused() {
    let frame = &frames()[0];
    let bytes = frame.encode().expect("encode");
    // The version comes first, as a bincode varint: below 251 it is one byte.
    let mut other = bytes.clone();
    other[0] = u8::try_from(PROTOCOL_VERSION + 1).expect("small version");
    assert!(matches!(
        Frame::decode(&other),
        Err(WireError::VersionMismatch { theirs, ours }) if theirs == PROTOCOL_VERSION + 1 && ours == PROTOCOL_VERSION
    ));
    for cut in [1, bytes.len() / 2, bytes.len() - 1] {
        assert!(
            matches!(Frame::decode(&bytes[..cut]), Err(WireError::Decode(_))),
            "a frame cut at {cut} of {} bytes was taken",
            bytes.len()
        );
    }
    let mut longer = bytes.clone();
    longer.push(0);
    let err = Frame::decode(&longer).expect_err("trailing byte");
    assert!(err.to_string().contains("1 trailing bytes"), "{err}");
}
