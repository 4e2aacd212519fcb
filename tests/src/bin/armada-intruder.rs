//! `armada-intruder`: a third process that tries to take part in a live run, for the
//! isolation test only. It opens the run's services of one subsystem the way anyone on the
//! machine could (iceoryx2 directly, with the run's config and the protocol's service
//! names and message types) and on each of the four channels tries to
//!
//! - create a publisher and, if it gets one, send a forged message;
//! - create a subscriber (to read what the run sends, such as the nonce in `Setup`);
//! - create a notifier and send the wake-up and the dead-notifier events.
//!
//! Prints one line per attempt: `<channel>: publisher refused: <iceoryx2 error>`,
//! `<channel>: publisher created; sent a forged message`, and so on. Exits 0 once every
//! attempt was made, 1 if a service could not even be opened.
//!
//! `armada-intruder <run id> <subsystem>`

use std::fmt::Debug;
use std::process::ExitCode;

use anyhow::{anyhow, Context, Result};
use clap::Parser;
use iceoryx2::prelude::*;
use protocol::SubsystemId;
use protocol::{run_config, service_name, Channel, PredictionHeader, ResponseHeader, RunId};

/// Tries to publish into, read from and wake up a live run (tests only).
#[derive(Debug, Parser)]
#[command(name = "armada-intruder", version, about)]
struct Cli {
    /// The run to intrude on.
    run: RunId,
    /// The subsystem whose channels it tries.
    subsystem: SubsystemId,
}

type Svc = ipc::Service;

/// The events armada's receivers act on: 1 after every message, 2 for a dead notifier
/// (`protocol::ipc`).
const EVENTS: [EventId; 2] = [EventId::new(1), EventId::new(2)];

fn attack<T, H>(node: &Node<Svc>, cli: &Cli, channel: Channel) -> Result<()>
where
    T: Debug + Copy + Default + ZeroCopySend + 'static,
    H: Debug + Copy + Default + ZeroCopySend + 'static,
{
    let name = service_name(&cli.run, channel, &cli.subsystem);
    let iox = ServiceName::new(&name).map_err(|e| anyhow!("service name {name}: {e:?}"))?;
    let service = node
        .service_builder(&iox)
        .publish_subscribe::<[T]>()
        .user_header::<H>()
        .open()
        .map_err(|e| anyhow!("{channel}: cannot open {name}: {e:?}"))?;
    match service
        .publisher_builder()
        .initial_max_slice_len(16)
        .create()
    {
        Ok(publisher) => {
            let sample = publisher
                .loan_slice_uninit(16)
                .map_err(|e| anyhow!("{channel}: loan: {e:?}"))?;
            let sample = sample.write_from_fn(|_| T::default());
            sample
                .send()
                .map_err(|e| anyhow!("{channel}: send: {e:?}"))?;
            println!("{channel}: publisher created; sent a forged message");
        }
        Err(e) => println!("{channel}: publisher refused: {e:?}"),
    }
    match service.subscriber_builder().create() {
        Ok(_) => println!("{channel}: subscriber created"),
        Err(e) => println!("{channel}: subscriber refused: {e:?}"),
    }
    let event = node
        .service_builder(&iox)
        .event()
        .open()
        .map_err(|e| anyhow!("{channel}: cannot open the event service {name}: {e:?}"))?;
    match event.notifier_builder().create() {
        Ok(notifier) => {
            for id in EVENTS {
                notifier
                    .notify_with_custom_event_id(id)
                    .map_err(|e| anyhow!("{channel}: notify: {e:?}"))?;
            }
            println!("{channel}: notifier created; sent the wake-up and dead-notifier events");
        }
        Err(e) => println!("{channel}: notifier refused: {e:?}"),
    }
    Ok(())
}

fn run(cli: &Cli) -> Result<()> {
    let node = NodeBuilder::new()
        .name(&NodeName::new("intruder").map_err(|e| anyhow!("node name: {e:?}"))?)
        .config(&run_config(&cli.run))
        .create::<Svc>()
        .map_err(|e| anyhow!("create node: {e:?}"))
        .with_context(|| format!("joining run {}", cli.run))?;
    attack::<f64, PredictionHeader>(&node, cli, Channel::CoordinatorToNode)?;
    attack::<f64, ResponseHeader>(&node, cli, Channel::NodeToCoordinator)?;
    attack::<u8, ()>(&node, cli, Channel::ControlToNode)?;
    attack::<u8, ()>(&node, cli, Channel::ControlToCoordinator)?;
    Ok(())
}

fn main() -> ExitCode {
    match run(&Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("armada-intruder: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
