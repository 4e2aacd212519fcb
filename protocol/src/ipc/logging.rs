//! iceoryx2's own log, one short line per message, through `tracing` (target `iceoryx2`).
//!
//! iceoryx2 logs every message with its origin, often a `Debug` dump of a whole builder
//! and its config (about 6 kB in one line). Here the origin shrinks to its type name and
//! the line names the process (`process = arm-1`, `coordinator`, else the executable).
//!
//! iceoryx2's warnings are about what it recovers from itself, above all a dead node found
//! in a service it opens; the liveness scan reports such a death once per run, so they
//! come at debug level, its informational messages too. Its errors stay errors. Its
//! failures reach the caller as errors of the call, with context.

use std::fmt::{self, Write};
use std::sync::{Once, OnceLock};

use iceoryx2::prelude::{set_log_level, set_logger, LogLevel};
use iceoryx2_log::Log;

/// The process named in every line: its iceoryx2 node name once it has one.
static PROCESS: OnceLock<String> = OnceLock::new();
static EXECUTABLE: OnceLock<String> = OnceLock::new();
static INSTALL: Once = Once::new();
static BRIDGE: Bridge = Bridge;

/// Longest origin kept (its type name is what is left).
const ORIGIN_CHARS: usize = 80;
/// Longest message kept.
const MESSAGE_CHARS: usize = 300;

/// Sends iceoryx2's log through [`Bridge`] (before iceoryx2's first message, else its own
/// logger stays) and names the process `name` if given (the first name given stays).
pub(super) fn install(name: Option<&str>) {
    if let Some(name) = name {
        let _ = PROCESS.set(name.to_owned());
    }
    INSTALL.call_once(|| {
        if set_logger(&BRIDGE) {
            // iceoryx2 formats only what passes its own level: only what `tracing` shows.
            set_log_level(
                if tracing::enabled!(target: "iceoryx2", tracing::Level::TRACE) {
                    LogLevel::Trace
                } else if tracing::enabled!(target: "iceoryx2", tracing::Level::DEBUG) {
                    LogLevel::Info
                } else {
                    LogLevel::Error
                },
            );
        }
    });
}

fn process() -> &'static str {
    match PROCESS.get() {
        Some(name) => name,
        None => EXECUTABLE.get_or_init(|| {
            std::env::current_exe()
                .ok()
                .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
                .unwrap_or_default()
        }),
    }
}

/// A writer that keeps the first `limit` characters and stops the formatting there.
struct Capped {
    text: String,
    limit: usize,
}

impl Write for Capped {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for c in s.chars() {
            if self.text.len() >= self.limit {
                self.text.push('…');
                return Err(fmt::Error);
            }
            self.text.push(c);
        }
        Ok(())
    }
}

fn capped(args: fmt::Arguments<'_>, limit: usize) -> String {
    let mut w = Capped {
        text: String::new(),
        limit,
    };
    // An error only says that the text was cut.
    let _ = w.write_fmt(args);
    w.text
}

/// The type (or function) name an origin starts with: `BuilderWithServiceType { ... }`
/// gives `BuilderWithServiceType`.
fn origin_name(origin: fmt::Arguments<'_>) -> String {
    let text = capped(origin, ORIGIN_CHARS);
    let end = text.find([' ', '{', '(']).unwrap_or(text.len());
    text[..end].to_owned()
}

/// iceoryx2's logger: each message as one short `tracing` event.
#[derive(Debug)]
struct Bridge;

impl Log for Bridge {
    fn log(&self, level: LogLevel, origin: fmt::Arguments<'_>, message: fmt::Arguments<'_>) {
        // The fields are formatted only if `tracing` shows the event.
        match level {
            LogLevel::Trace | LogLevel::Debug => tracing::trace!(
                target: "iceoryx2",
                process = process(),
                origin = %origin_name(origin),
                "{}",
                capped(message, MESSAGE_CHARS)
            ),
            LogLevel::Info | LogLevel::Warn => tracing::debug!(
                target: "iceoryx2",
                process = process(),
                origin = %origin_name(origin),
                "{}",
                capped(message, MESSAGE_CHARS)
            ),
            LogLevel::Error | LogLevel::Fatal => tracing::error!(
                target: "iceoryx2",
                process = process(),
                origin = %origin_name(origin),
                "{}",
                capped(message, MESSAGE_CHARS)
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug)]
    #[allow(dead_code)]
    struct BuilderWithServiceType {
        config: Vec<u64>,
    }

    #[test]
    fn an_origin_dump_shrinks_to_its_type_name() {
        let big = BuilderWithServiceType {
            config: (0..2000).collect(),
        };
        assert_eq!(
            origin_name(format_args!("{big:?}")),
            "BuilderWithServiceType"
        );
        assert_eq!(origin_name(format_args!("Node::list()")), "Node::list");
    }

    #[test]
    fn a_long_message_is_cut() {
        let long = "x".repeat(10 * MESSAGE_CHARS);
        let cut = capped(format_args!("{long}"), MESSAGE_CHARS);
        assert_eq!(cut.chars().count(), MESSAGE_CHARS + 1);
        assert!(cut.ends_with('…'));
        assert_eq!(capped(format_args!("short"), MESSAGE_CHARS), "short");
    }
}
