//! The node's round server driven in one process through the in-memory link: the very
//! loop a node process runs, answering as its local problem does, bit for bit, and
//! ending as the protocol says.

mod common;

use std::thread::JoinHandle;
use std::time::Duration;

use common::{predictions, problem};
use protocol::{MessageKind, SolveStatus as WireStatus, SubsystemId, ToNode};
use subsystem_node::local::{default_options, LocalKind, LocalProblem, Subsystem};
use subsystem_node::node::memory::{pair, CoordinatorEnd, FromNode};
use subsystem_node::node::{codec, End, Server};
use subsystem_node::settings::NodeSettings;

const WAIT: Duration = Duration::from_secs(60);

/// A server for `subsystem` of `scenario` on its own thread, with its coordinator's end.
fn serve(
    subsystem: Subsystem,
    idle: Duration,
) -> (CoordinatorEnd, JoinHandle<subsystem_node::Result<End>>) {
    let (link, end) = pair(codec::wire_id(subsystem));
    let handle = std::thread::spawn(move || Server::new(link, idle).serve());
    (end, handle)
}

fn set_up(end: &CoordinatorEnd, scenario: &str, kind: LocalKind) {
    let toml = common::scenario(scenario).to_toml().unwrap();
    end.setup(&toml, &NodeSettings::for_kind(kind).encode())
        .unwrap();
    assert!(
        matches!(end.receive(WAIT), Some(FromNode::Ready(_))),
        "Ready after Setup"
    );
}

fn response(end: &CoordinatorEnd) -> (protocol::ResponseHeader, Vec<f64>) {
    match end.receive(WAIT) {
        Some(FromNode::Response(h, data)) => (h, data),
        other => panic!("expected a response, got {other:?}"),
    }
}

#[test]
fn the_server_answers_as_its_local_problem_does() {
    let p = problem("dual-arm");
    let kind = LocalKind::ObjectAware;
    let arm = Subsystem::Arm(1);
    let (first, second) = predictions(&p, arm, kind);
    let mut local = LocalProblem::new(&p, arm, kind, default_options(kind)).unwrap();
    local.warm_up().unwrap();
    let direct = local.respond(&first, &second).unwrap();
    let direction: Vec<f64> = (0..first.len()).map(|i| 1e-3 * (i as f64).sin()).collect();
    let zeros = vec![0.0; second.len()];
    let tangent = local.tangent(&direction, &zeros).unwrap();

    let (end, server) = serve(arm, WAIT);
    set_up(&end, "dual-arm", kind);
    end.request(MessageKind::Predict, 1, &first, &second, 0, 0.0)
        .unwrap();
    let (h, data) = response(&end);
    assert_eq!((h.round, h.nonce), (1, end.nonce()));
    assert_eq!(
        WireStatus::from_code(h.status).unwrap(),
        WireStatus::Converged
    );
    let seq = first.len();
    assert_eq!(data[..seq], direct.positions[..], "positions, bit for bit");
    assert_eq!(data[seq..2 * seq], direct.price[..], "prices, bit for bit");
    assert_eq!(
        data[2 * seq..2 * seq + direct.torques.len()],
        direct.torques[..]
    );
    assert_eq!(h.local_cost, direct.cost);

    end.request(MessageKind::Tangent, 2, &direction, &zeros, 0, 0.0)
        .unwrap();
    let (h, data) = response(&end);
    assert_eq!(h.round, 2);
    assert_eq!(data[..seq], tangent.positions[..], "tangent, bit for bit");

    // A stale round and a message of another session are dropped unanswered; the next
    // valid round is answered.
    end.request(MessageKind::Predict, 2, &first, &second, 0, 0.0)
        .unwrap();
    let (header, data) = {
        let mut d = Vec::new();
        codec::write_request(&mut d, &first, &second);
        let msg = ToNode::Predict(protocol::Prediction {
            nonce: end.nonce() ^ 1,
            round: 3,
            subsystem: codec::wire_id(arm),
            shape: protocol::Shape::new(2, (first.len() / 2) as u32),
            data: &d,
            stage: 0,
            step: 0,
            proximal_weight: 0.0,
        });
        (msg.header().unwrap(), d)
    };
    end.raw(header, data).unwrap();
    end.request(MessageKind::Simulate, 4, &first, &second, 0, 0.0)
        .unwrap();
    let (h, _) = response(&end);
    assert_eq!(
        h.round, 4,
        "rounds 2 (stale) and 3 (foreign nonce) were dropped"
    );

    end.shutdown("test over").unwrap();
    assert_eq!(
        server.join().unwrap().unwrap(),
        End::Shutdown("test over".into())
    );
}

#[test]
fn a_failed_computation_is_reported_and_ends_the_service() {
    let p = problem("dual-arm");
    let (mut first, second) = predictions(&p, Subsystem::Object, LocalKind::ObjectAware);
    first[7] = f64::NAN;
    let (end, server) = serve(Subsystem::Object, WAIT);
    set_up(&end, "dual-arm", LocalKind::ObjectAware);
    end.request(MessageKind::Predict, 1, &first, &second, 0, 0.0)
        .unwrap();
    let (h, _) = response(&end);
    assert_eq!(WireStatus::from_code(h.status).unwrap(), WireStatus::Failed);
    match server.join().unwrap() {
        Err(subsystem_node::Error::Round { round: 1, source }) => assert!(
            matches!(*source, subsystem_node::Error::NonFinite(_)),
            "{source}"
        ),
        other => panic!("expected the round's error, got {other:?}"),
    }
}

#[test]
fn a_closed_loop_request_in_an_open_loop_run_is_refused() {
    let p = problem("dual-arm");
    let (first, second) = predictions(&p, Subsystem::Arm(0), LocalKind::ObjectAware);
    let (end, server) = serve(Subsystem::Arm(0), WAIT);
    set_up(&end, "dual-arm", LocalKind::ObjectAware);
    end.request(MessageKind::Step, 1, &first, &second, 0, 0.0)
        .unwrap();
    let (h, _) = response(&end);
    assert_eq!(WireStatus::from_code(h.status).unwrap(), WireStatus::Failed);
    match server.join().unwrap() {
        Err(subsystem_node::Error::Round { round: 1, source }) => assert!(
            source
                .to_string()
                .contains("a closed-loop request for step 0 in an open-loop run"),
            "{source}"
        ),
        other => panic!("expected the round's error, got {other:?}"),
    }
}

#[test]
fn a_closed_loop_node_on_a_link_without_a_plant_stops_in_setup() {
    let (link, end) = pair(codec::wire_id(Subsystem::Object));
    let server = std::thread::spawn(move || Server::new(link, WAIT).serve());
    let toml = common::scenario("dual-arm").to_toml().unwrap();
    let mut settings = NodeSettings::for_kind(LocalKind::ObjectAware);
    settings.closed_loop = true;
    end.setup(&toml, &settings.encode()).unwrap();
    match server.join().unwrap() {
        Err(e) => assert!(
            e.to_string().contains("opening the plant's services"),
            "{e}"
        ),
        other => panic!("expected an error, got {other:?}"),
    }
}

#[test]
fn the_service_ends_on_a_signal_on_silence_and_on_a_setup_for_another_subsystem() {
    let (end, server) = serve(Subsystem::Object, WAIT);
    set_up(&end, "ring-3", LocalKind::ObjectAware);
    end.terminate().unwrap();
    assert_eq!(server.join().unwrap().unwrap(), End::Signal);

    let (_end, server) = serve(Subsystem::Object, Duration::from_millis(50));
    assert!(matches!(
        server.join().unwrap(),
        Err(subsystem_node::Error::CoordinatorGone(m)) if m.contains("waiting for Setup")
    ));

    // The coordinator's end is dropped: the link reads it as the coordinator's death.
    let (end, server) = serve(Subsystem::Arm(0), WAIT);
    drop(end);
    assert!(matches!(
        server.join().unwrap(),
        Err(subsystem_node::Error::CoordinatorGone(m)) if m.contains("died")
    ));

    // arm-3 does not exist in dual-arm: Setup is refused, naming the subsystem.
    let (end, server) = serve(Subsystem::Arm(2), WAIT);
    let toml = common::scenario("dual-arm").to_toml().unwrap();
    end.setup(
        &toml,
        &NodeSettings::for_kind(LocalKind::ObjectAware).encode(),
    )
    .unwrap();
    match server.join().unwrap() {
        Err(subsystem_node::Error::Setup(m)) => {
            assert!(m.contains("arm-3 is not part of scenario"), "{m}")
        }
        other => panic!("expected a Setup error, got {other:?}"),
    }
    assert_eq!(SubsystemId::Object, codec::wire_id(Subsystem::Object));
}
