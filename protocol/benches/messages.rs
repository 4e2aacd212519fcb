//! Hot-path encode and decode of one round's messages, without iceoryx2: a `Vec<f64>`
//! stands in for the loaned shared-memory slice, so the numbers are the work the two ends do
//! around `loan_slice_uninit` / `send` / `receive`, not the transport itself.
//!
//! Each step mirrors the code that does it in the binaries:
//!
//! * request encode (coordinator): stage `first ++ second` in a reused buffer
//!   (`Iceoryx2Transport::exchange`), build the header (`ToNode::header`), copy the staged
//!   payload into the sample (`Tx::send`'s `write_from_slice`);
//! * request decode (node): `coordinator_to_node::decode` with `RoundRule::AtLeast`, then
//!   split the borrowed payload into its two sequences (`Worker::solve`); no copy;
//! * response encode (node): zero the payload, copy positions, prices and an arm's torques
//!   into it (`Worker::fill`), build the header (`Response::header`), copy into the sample;
//! * response decode (coordinator): `node_to_coordinator::decode` with `RoundRule::Exactly`
//!   (borrowed, `decode`), and with the owned copies of positions, prices and torques that
//!   `Iceoryx2Transport::convert` makes (`decode_owned`).
//!
//! Sizes are those of the built-in scenarios (`dual-arm`, `ring-n`: N = 10 intervals of
//! s = 20 substeps): sequences of `4 N s + 1 = 801` two-vectors. Every message of a round
//! is 2 sequences (the object's too: the sums `A = sum_j K_j z^_oj` and `sum_j beta^_j`, not
//! one sequence per arm); responses are 3 sequences for an arm (positions, prices, torques
//! zero-padded), 2 for the object. So a ring-64 message is a dual-arm message; what grows
//! with the arms is the round: `ring-64/round` encodes and decodes all 65 of each.

use criterion::{criterion_group, criterion_main, BenchmarkGroup, Criterion, Throughput};
use protocol::coordinator_to_node::{self, Prediction, PredictionHeader, ToNode};
use protocol::node_to_coordinator::{self, Response, ResponseHeader};
use protocol::{Expected, RoundRule, Shape, SolveStatus, SolveSummary, SubsystemId};
use std::hint::black_box;
use std::mem::size_of;

/// `N`, the control intervals of the built-in scenarios; an arm sends `2 N` torques.
const INTERVALS: usize = 10;
/// `4 Nf + 1` with `Nf = N s = 10 * 20`: two-vectors per sequence.
const SAMPLES: u32 = 801;
/// `f64` per sequence.
const SEQ: usize = 2 * SAMPLES as usize;
const NONCE: u64 = 0x5eed_cafe_f00d_beef;
const ROUND: u64 = 17;

/// Deterministic, non-trivial numbers (the values do not change the cost; zeros would
/// hide nothing, but look like a bench of `memset`).
fn sequence(salt: usize, len: usize) -> Vec<f64> {
    (0..len)
        .map(|i| ((i * 7 + salt * 13) as f64 * 0.37).sin())
        .collect()
}

/// One subsystem's side of a round: what it is sent and what it answers, plus the buffers
/// each end keeps from round to round.
struct Link {
    subsystem: SubsystemId,
    prediction: Shape,
    response: Shape,
    /// Predictions as the coordination loop holds them (`Request::first`, `second`).
    first: Vec<f64>,
    second: Vec<f64>,
    /// The local answer as `LocalProblem::respond` returns it.
    positions: Vec<f64>,
    price: Vec<f64>,
    torques: Vec<f64>,
    /// Coordinator's staging buffer and the node's payload buffer.
    staging: Vec<f64>,
    payload: Vec<f64>,
    /// Stand-ins for the loaned samples, and their headers.
    request_sample: Vec<f64>,
    request_header: PredictionHeader,
    response_sample: Vec<f64>,
    response_header: ResponseHeader,
}

impl Link {
    fn new(subsystem: SubsystemId) -> Self {
        let arm = matches!(subsystem, SubsystemId::Arm(_));
        let salt = subsystem.code() as usize;
        let prediction = Shape::new(2, SAMPLES);
        let response = Shape::new(if arm { 3 } else { 2 }, SAMPLES);
        let mut link = Self {
            subsystem,
            prediction,
            response,
            first: sequence(salt, SEQ),
            second: sequence(salt + 1, SEQ),
            positions: sequence(salt + 2, SEQ),
            price: sequence(salt + 3, SEQ),
            torques: if arm {
                sequence(salt + 4, 2 * INTERVALS)
            } else {
                Vec::new()
            },
            staging: Vec::with_capacity(prediction.payload_len().unwrap()),
            payload: vec![0.0; response.payload_len().unwrap()],
            request_sample: vec![0.0; prediction.payload_len().unwrap()],
            request_header: PredictionHeader::default(),
            response_sample: vec![0.0; response.payload_len().unwrap()],
            response_header: ResponseHeader::default(),
        };
        // Fill both samples once, so that the decode benches read real messages.
        link.encode_request();
        link.encode_response();
        link
    }

    fn summary() -> SolveSummary {
        SolveSummary {
            local_cost: 12.5,
            iterations: 4,
            status: SolveStatus::Converged,
            gradient_norm: 3e-11,
            solve_seconds: 2e-3,
            cpu_seconds: 1.5e-3,
            min_curvature: None,
        }
    }

    /// Coordinator: predictions into the outgoing sample.
    fn encode_request(&mut self) {
        self.staging.clear();
        self.staging.extend_from_slice(black_box(&self.first));
        self.staging.extend_from_slice(black_box(&self.second));
        let msg = ToNode::Predict(Prediction {
            nonce: NONCE,
            round: ROUND,
            subsystem: self.subsystem,
            shape: self.prediction,
            data: &self.staging,
            stage: 0,
            step: 0,
            proximal_weight: 0.0,
        });
        self.request_header = msg.header().unwrap();
        self.request_sample.copy_from_slice(msg.payload());
        black_box((&self.request_header, &self.request_sample));
    }

    /// Node: the received sample checked and split into its two sequences.
    fn decode_request(&self) {
        let expected = Expected {
            nonce: NONCE,
            subsystem: self.subsystem,
            round: RoundRule::AtLeast(ROUND),
            shape: self.prediction,
        };
        let msg = coordinator_to_node::decode(
            black_box(&self.request_header),
            black_box(&self.request_sample),
            &expected,
        )
        .unwrap();
        let ToNode::Predict(p) = msg else {
            panic!("not a prediction")
        };
        black_box(p.data.split_at(SEQ));
    }

    /// Node: the local answer into the outgoing sample.
    fn encode_response(&mut self) {
        self.payload.fill(0.0);
        self.payload[..SEQ].copy_from_slice(black_box(&self.positions));
        self.payload[SEQ..2 * SEQ].copy_from_slice(black_box(&self.price));
        let torques = black_box(&self.torques);
        self.payload[2 * SEQ..2 * SEQ + torques.len()].copy_from_slice(torques);
        let msg = Response {
            nonce: NONCE,
            round: ROUND,
            subsystem: self.subsystem,
            shape: self.response,
            summary: Self::summary(),
            data: &self.payload,
        };
        self.response_header = msg.header().unwrap();
        self.response_sample.copy_from_slice(msg.data);
        black_box((&self.response_header, &self.response_sample));
    }

    /// Coordinator: the received sample checked (borrowed).
    fn decode_response(&self) -> Response<'_> {
        let expected = Expected {
            nonce: NONCE,
            subsystem: self.subsystem,
            round: RoundRule::Exactly(ROUND),
            shape: self.response,
        };
        node_to_coordinator::decode(
            black_box(&self.response_header),
            black_box(&self.response_sample),
            &expected,
        )
        .unwrap()
    }

    /// Coordinator: checked, then copied out of the sample as the transport does.
    fn decode_response_owned(&self) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let r = self.decode_response();
        let data = r.data;
        let torques = match r.subsystem {
            SubsystemId::Arm(_) => data[2 * SEQ..2 * SEQ + 2 * INTERVALS].to_vec(),
            SubsystemId::Object => Vec::new(),
        };
        (data[..SEQ].to_vec(), data[SEQ..2 * SEQ].to_vec(), torques)
    }

    fn request_bytes(&self) -> u64 {
        (size_of::<PredictionHeader>() + 8 * self.prediction.payload_len().unwrap()) as u64
    }

    fn response_bytes(&self) -> u64 {
        (size_of::<ResponseHeader>() + 8 * self.response.payload_len().unwrap()) as u64
    }
}

fn one_message<M: criterion::measurement::Measurement>(
    group: &mut BenchmarkGroup<'_, M>,
    link: &mut Link,
) {
    group.throughput(Throughput::Bytes(link.request_bytes()));
    group.bench_function("request_encode", |b| b.iter(|| link.encode_request()));
    group.bench_function("request_decode", |b| b.iter(|| link.decode_request()));
    group.throughput(Throughput::Bytes(link.response_bytes()));
    group.bench_function("response_encode", |b| b.iter(|| link.encode_response()));
    group.bench_function("response_decode", |b| {
        b.iter(|| black_box(link.decode_response()))
    });
    group.bench_function("response_decode_owned", |b| {
        b.iter(|| black_box(link.decode_response_owned()))
    });
}

fn bench(c: &mut Criterion) {
    // dual-arm: one arm's messages and the object's.
    for (name, subsystem) in [
        ("dual-arm/arm", SubsystemId::arm(1).unwrap()),
        ("dual-arm/object", SubsystemId::Object),
    ] {
        let mut link = Link::new(subsystem);
        let mut group = c.benchmark_group(name);
        one_message(&mut group, &mut link);
        group.finish();
    }

    // ring-64: every message of one round (64 arms and the object).
    let mut links: Vec<Link> = (1..=64)
        .map(|i| Link::new(SubsystemId::arm(i).unwrap()))
        .chain([Link::new(SubsystemId::Object)])
        .collect();
    let request_bytes = links.iter().map(Link::request_bytes).sum();
    let response_bytes = links.iter().map(Link::response_bytes).sum();
    let mut group = c.benchmark_group("ring-64/round");
    group.throughput(Throughput::Bytes(request_bytes));
    group.bench_function("requests_encode", |b| {
        b.iter(|| links.iter_mut().for_each(Link::encode_request))
    });
    group.bench_function("requests_decode", |b| {
        b.iter(|| links.iter().for_each(Link::decode_request))
    });
    group.throughput(Throughput::Bytes(response_bytes));
    group.bench_function("responses_encode", |b| {
        b.iter(|| links.iter_mut().for_each(Link::encode_response))
    });
    group.bench_function("responses_decode", |b| {
        b.iter(|| {
            for link in &links {
                black_box(link.decode_response());
            }
        })
    });
    group.bench_function("responses_decode_owned", |b| {
        b.iter(|| {
            for link in &links {
                black_box(link.decode_response_owned());
            }
        })
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().measurement_time(std::time::Duration::from_secs(2)).warm_up_time(std::time::Duration::from_millis(500));
    targets = bench
}
criterion_main!(benches);
