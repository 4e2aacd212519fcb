//! Raw-byte fuzzing of every decoder of the wire, shared by the short run inside
//! `cargo test` (`tests/fuzz_bytes.rs`) and the long one run by hand
//! (`cargo bench -p armada-protocol --bench fuzz_decoders -- COUNT`).
//!
//! Each input is bytes as they could arrive: random bytes, or a valid encoding mutated
//! (bits flipped, bytes overwritten, cut short, extended, a chunk repeated, two header
//! fields swapped, a field set to an edge value). Every decoder gets every input:
//!
//! - the control plane: `ControlToNode::decode`, `ControlToCoordinator::decode` (and
//!   `Register::validate` on what decodes);
//! - the hot path: the bytes read as a `#[repr(C)]` header (zero-filled when short, as
//!   the receiver's sample always holds a whole header) followed by the `f64` payload,
//!   into `coordinator_to_node::decode` and `node_to_coordinator::decode`, with the
//!   expectations of the seed the input came from, so that mutated messages reach every
//!   check;
//! - names: the bytes as text into `RunId`, `SubsystemId` and `ipc::run_of_file_name`;
//! - codes: their first words into `MessageKind::from_code` and `SolveStatus::from_code`.
//!
//! A panic is caught, and reported with the input that caused it in hex (keep it as a
//! regression case in `tests/fuzz_bytes.rs`).

#![allow(dead_code)]

use std::panic::{catch_unwind, AssertUnwindSafe};

use protocol::coordinator_to_node::{self, PredictionHeader};
use protocol::node_to_coordinator::{self, ResponseHeader};
use protocol::{
    ControlToCoordinator, ControlToNode, Expected, MessageKind, Ready, Register, RoundRule, Setup,
    Shape, Shutdown, SolveStatus, SubsystemId, PROTOCOL_VERSION,
};

/// SplitMix64: small, fast, reproducible from its seed.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator from `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// The next 64 random bits.
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Bytes of a prediction header, field by field in its `#[repr(C)]` layout.
pub const PREDICTION_HEADER_BYTES: usize = 56;
/// Bytes of a response header.
pub const RESPONSE_HEADER_BYTES: usize = 88;

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    f64::from_bits(u64_at(b, at))
}

/// `bytes` split as a received sample: a whole header of `header` bytes (zero-filled if
/// `bytes` is shorter) and the `f64` payload after it (a last partial number dropped).
pub fn split(bytes: &[u8], header: usize) -> (Vec<u8>, Vec<f64>) {
    let mut h = bytes[..bytes.len().min(header)].to_vec();
    h.resize(header, 0);
    let payload = bytes
        .get(header..)
        .unwrap_or(&[])
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect();
    (h, payload)
}

/// The prediction header these 56 bytes hold.
pub fn prediction_header(b: &[u8]) -> PredictionHeader {
    PredictionHeader {
        protocol_version: u32_at(b, 0),
        kind: u32_at(b, 4),
        nonce: u64_at(b, 8),
        round: u64_at(b, 16),
        subsystem: u32_at(b, 24),
        n_sequences: u32_at(b, 28),
        samples: u32_at(b, 32),
        stage: u32_at(b, 36),
        proximal_weight: f64_at(b, 40),
        step: u64_at(b, 48),
    }
}

/// The response header these 88 bytes hold.
pub fn response_header(b: &[u8]) -> ResponseHeader {
    ResponseHeader {
        protocol_version: u32_at(b, 0),
        kind: u32_at(b, 4),
        nonce: u64_at(b, 8),
        round: u64_at(b, 16),
        subsystem: u32_at(b, 24),
        n_sequences: u32_at(b, 28),
        samples: u32_at(b, 32),
        reserved: u32_at(b, 36),
        local_cost: f64_at(b, 40),
        iterations: u32_at(b, 48),
        status: u32_at(b, 52),
        gradient_norm: f64_at(b, 56),
        solve_seconds: f64_at(b, 64),
        min_curvature: f64_at(b, 72),
        cpu_seconds: f64_at(b, 80),
    }
}

/// Appends the little-endian bytes of the fields of `h`, in the order given.
macro_rules! le_bytes {
    ($b:ident, $h:ident: $($field:ident),*) => {
        $($b.extend($h.$field.to_le_bytes());)*
    };
}

pub fn prediction_bytes(h: &PredictionHeader, payload: &[f64]) -> Vec<u8> {
    let mut b = Vec::with_capacity(PREDICTION_HEADER_BYTES + 8 * payload.len());
    le_bytes!(b, h: protocol_version, kind, nonce, round, subsystem, n_sequences, samples);
    le_bytes!(b, h: stage, proximal_weight, step);
    payload.iter().for_each(|v| b.extend(v.to_le_bytes()));
    b
}

pub fn response_bytes(h: &ResponseHeader, payload: &[f64]) -> Vec<u8> {
    let mut b = Vec::with_capacity(RESPONSE_HEADER_BYTES + 8 * payload.len());
    le_bytes!(b, h: protocol_version, kind, nonce, round, subsystem, n_sequences, samples);
    le_bytes!(b, h: reserved, local_cost, iterations, status, gradient_norm, solve_seconds);
    le_bytes!(b, h: min_curvature, cpu_seconds);
    payload.iter().for_each(|v| b.extend(v.to_le_bytes()));
    b
}

/// A valid encoding to mutate, with what its receiver expects.
#[derive(Debug, Clone)]
pub struct Seed {
    /// Its bytes.
    pub bytes: Vec<u8>,
    /// The receiver's expectations (for the hot-path decoders).
    pub expected: Expected,
}

/// Valid messages of every kind: control messages both ways, predictions of every kind,
/// a shutdown, responses, and names.
pub fn seeds() -> Vec<Seed> {
    let arm = SubsystemId::arm(2).expect("arm 2");
    let shape = Shape::new(2, 3);
    let expected = Expected {
        nonce: 0x5eed,
        subsystem: arm,
        round: RoundRule::AtLeast(4),
        shape,
    };
    let payload: Vec<f64> = (0..12).map(|i| i as f64 * 0.5 - 1.0).collect();
    let control = |bytes: Vec<u8>| Seed { bytes, expected };
    let mut out = vec![
        control(
            ControlToNode::Setup(Setup {
                nonce: 0x5eed,
                subsystem: arm,
                scenario_toml: "name = \"dual-arm\"\n[horizon]\nintervals = 10\n".into(),
                settings: br#"{"kind":"object-aware","trivial":false}"#.to_vec(),
            })
            .encode()
            .expect("encode"),
        ),
        control(
            ControlToNode::Shutdown(Shutdown {
                reason: "coordination converged".into(),
            })
            .encode()
            .expect("encode"),
        ),
        control(
            ControlToCoordinator::Register(Register::new(arm))
                .encode()
                .expect("encode"),
        ),
        control(
            ControlToCoordinator::Ready(Ready {
                subsystem: arm,
                nonce: 0x5eed,
                setup_micros: 1234,
            })
            .encode()
            .expect("encode"),
        ),
        control(b"armada23_r1a2b-5f3e9c01-9d0c4e7a_arm-2_predictions".to_vec()),
        control(b"arm-17".to_vec()),
    ];
    for kind in [
        MessageKind::Predict,
        MessageKind::Tangent,
        MessageKind::Adjoint,
        MessageKind::Simulate,
        MessageKind::Shutdown,
    ] {
        let h = PredictionHeader {
            protocol_version: PROTOCOL_VERSION,
            kind: kind.code(),
            nonce: 0x5eed,
            round: 5,
            subsystem: arm.code(),
            n_sequences: shape.n_sequences,
            samples: shape.samples,
            stage: 1,
            proximal_weight: 0.25,
            step: 2,
        };
        let data = if kind == MessageKind::Shutdown {
            &[][..]
        } else {
            &payload[..]
        };
        out.push(Seed {
            bytes: prediction_bytes(&h, data),
            expected,
        });
    }
    let response = ResponseHeader {
        protocol_version: PROTOCOL_VERSION,
        kind: MessageKind::Response.code(),
        nonce: 0x5eed,
        round: 4,
        subsystem: arm.code(),
        n_sequences: shape.n_sequences,
        samples: shape.samples,
        reserved: 0,
        local_cost: 12.5,
        iterations: 3,
        status: SolveStatus::Converged.code(),
        gradient_norm: 1e-9,
        solve_seconds: 0.002,
        min_curvature: f64::NAN,
        cpu_seconds: 0.001,
    };
    out.push(Seed {
        bytes: response_bytes(&response, &payload),
        expected: Expected {
            round: RoundRule::Exactly(4),
            ..expected
        },
    });
    out
}

/// Edge values a field may be set to.
const EDGES: [u64; 8] = [
    0,
    1,
    u32::MAX as u64,
    u64::MAX,
    0x7ff8_0000_0000_0000, // NaN
    0x7ff0_0000_0000_0000, // +inf
    0x8000_0000_0000_0000, // -0.0
    PROTOCOL_VERSION as u64,
];

/// `seed` mutated once or a few times.
pub fn mutate(rng: &mut Rng, seed: &[u8]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..1 + rng.below(3) {
        match rng.below(8) {
            0 if !b.is_empty() => {
                for _ in 0..1 + rng.below(8) {
                    let i = rng.below(b.len());
                    b[i] ^= 1 << rng.below(8);
                }
            }
            1 if !b.is_empty() => {
                let i = rng.below(b.len());
                b[i] = rng.next() as u8;
            }
            2 => {
                let cut = rng.below(b.len() + 1);
                b.truncate(cut);
            }
            3 => {
                for _ in 0..1 + rng.below(64) {
                    b.push(rng.next() as u8);
                }
            }
            4 if b.len() >= 8 => {
                // A chunk repeated in place (a length prefix that now lies).
                let at = rng.below(b.len() - 7);
                let chunk = b[at..at + 8].to_vec();
                let to = rng.below(b.len() + 1);
                b.splice(to..to, chunk);
            }
            5 if b.len() >= 16 => {
                // Two aligned header words swapped.
                let words = (b.len().min(RESPONSE_HEADER_BYTES) / 4).max(2);
                let (x, y) = (4 * rng.below(words), 4 * rng.below(words));
                for k in 0..4 {
                    if x + k < b.len() && y + k < b.len() {
                        b.swap(x + k, y + k);
                    }
                }
            }
            6 if b.len() >= 8 => {
                // A word set to an edge value.
                let at = 4 * rng.below(b.len() / 4);
                let v = EDGES[rng.below(EDGES.len())].to_le_bytes();
                let width = if rng.below(2) == 0 { 4 } else { 8 };
                for k in 0..width {
                    if at + k < b.len() {
                        b[at + k] = v[k];
                    }
                }
            }
            _ => {
                // A varint length prefix (bincode's 251..=254 markers) spliced in.
                let marker = [251u8, 252, 253, 254, 255][rng.below(5)];
                let at = rng.below(b.len() + 1);
                b.insert(at, marker);
            }
        }
    }
    b
}

/// Feeds `bytes` to every decoder (`expected`: what the hot-path receivers expect).
pub fn decode_all(bytes: &[u8], expected: &Expected) {
    if let Ok(ControlToCoordinator::Register(r)) = ControlToCoordinator::decode(bytes) {
        let _ = r.validate(expected.subsystem);
    }
    let _ = ControlToNode::decode(bytes);
    let (h, payload) = split(bytes, PREDICTION_HEADER_BYTES);
    let header = prediction_header(&h);
    let _ = coordinator_to_node::decode(&header, &payload, expected);
    let _ = coordinator_to_node::decode(
        &header,
        &payload,
        &Expected {
            round: RoundRule::Exactly(header.round),
            shape: Shape::new(header.n_sequences, header.samples),
            ..*expected
        },
    );
    let (h, payload) = split(bytes, RESPONSE_HEADER_BYTES);
    let header = response_header(&h);
    let exactly = Expected {
        round: RoundRule::Exactly(header.round),
        ..*expected
    };
    let _ = node_to_coordinator::decode(&header, &payload, &exactly);
    let _ = node_to_coordinator::decode(&header, &payload, expected);
    let text = String::from_utf8_lossy(bytes);
    let _ = text.parse::<protocol::RunId>();
    let _ = text.parse::<SubsystemId>();
    let _ = protocol::ipc::run_of_file_name(&text);
    if bytes.len() >= 8 {
        let _ = MessageKind::from_code(u32_at(bytes, 0));
        let _ = SolveStatus::from_code(u32_at(bytes, 4));
    }
}

/// What a fuzzing run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outcome {
    /// Inputs decoded (each by every decoder).
    pub inputs: u64,
    /// Of those, mutated valid encodings (the rest were random bytes).
    pub mutated: u64,
}

/// `count` inputs from `seed`; `Err` with the first input that made a decoder panic, in
/// hex.
pub fn run(count: u64, seed: u64) -> Result<Outcome, String> {
    let seeds = seeds();
    for s in &seeds {
        // The seeds themselves go through first.
        assert!(catch_unwind(|| decode_all(&s.bytes, &s.expected)).is_ok());
    }
    let mut rng = Rng::new(seed);
    let mut mutated = 0;
    for _ in 0..count {
        let s = &seeds[rng.below(seeds.len())];
        let input = if rng.below(8) == 0 {
            let len = rng.below(256);
            (0..len).map(|_| rng.next() as u8).collect()
        } else {
            mutated += 1;
            mutate(&mut rng, &s.bytes)
        };
        let expected = s.expected;
        if catch_unwind(AssertUnwindSafe(|| decode_all(&input, &expected))).is_err() {
            let hex: String = input.iter().map(|b| format!("{b:02x}")).collect();
            return Err(format!(
                "a decoder panicked on {} bytes: {hex}",
                input.len()
            ));
        }
    }
    Ok(Outcome {
        inputs: count,
        mutated,
    })
}
