//! What the binaries read of the machine they run on, from `/proc` (Linux; `None`
//! elsewhere): the memory a new run may use. The numerical core and the guard's
//! arithmetic ([`crate::resources`]) never read the machine themselves.

use subsystem_node::scenario::Scenario;

use crate::coordination::CoordinationOptions;
use crate::resources::{check, estimate, human, Placement, RunEstimate};

/// The resource guard as the binaries run it, before any work: estimates the run (see
/// [`crate::resources`]), logs the estimate, and refuses it against this machine's
/// available memory and `max_processes`.
pub fn guard(
    scenario: &Scenario,
    options: &CoordinationOptions,
    placement: Placement,
    max_processes: usize,
) -> crate::Result<RunEstimate> {
    let run = estimate(scenario, options, placement);
    let available = available_memory();
    tracing::debug!(
        scenario = %scenario.name,
        ?placement,
        estimate = %human(run.at_once),
        available = %available.map_or_else(|| "unknown".into(), |a| human(a as f64)),
        "memory estimate"
    );
    check(&run, available, max_processes)?;
    Ok(run)
}

/// `MemAvailable` of `/proc/meminfo` in bytes: the kernel's estimate of the memory a new
/// workload can get without swapping. `None` where it cannot be read.
pub fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    meminfo_available(&text)
}

/// The `MemAvailable:` line of a `/proc/meminfo` text, in bytes.
pub fn meminfo_available(text: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let mut words = line.split_whitespace().skip(1);
    let value: u64 = words.next()?.parse().ok()?;
    match words.next() {
        Some("kB") => value.checked_mul(1024),
        None => Some(value),
        Some(_) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_mem_available_in_bytes() {
        let text = "MemTotal:       24683768 kB\nMemFree:         7659980 kB\nMemAvailable:   24077432 kB\n";
        assert_eq!(meminfo_available(text), Some(24_077_432 * 1024));
        assert_eq!(meminfo_available("MemTotal: 5 kB\n"), None);
        assert_eq!(meminfo_available("MemAvailable: lots kB\n"), None);
    }
}
