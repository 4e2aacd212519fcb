//! Raw-byte fuzzing of every decoder, run by hand (a benchmark-style target, not a
//! criterion one): `cargo bench -p armada-protocol --bench fuzz_decoders -- [COUNT] [SEED]`
//! (default 1,000,000 inputs, seed 1). Prints the count and the inputs per second, and
//! exits non-zero with the input in hex if a decoder panicked. The inputs are those of
//! `tests/fuzz_support` (random bytes, and valid encodings mutated), which `cargo test`
//! runs 20,000 of.

#[path = "../tests/fuzz_support/mod.rs"]
mod fuzz_support;

use std::process::ExitCode;
use std::time::Instant;

fn main() -> ExitCode {
    // `cargo bench` passes `--bench`; numbers are ours.
    let numbers: Vec<u64> = std::env::args()
        .skip(1)
        .filter_map(|a| a.replace('_', "").parse().ok())
        .collect();
    let count = numbers.first().copied().unwrap_or(1_000_000);
    let seed = numbers.get(1).copied().unwrap_or(1);
    // A decoder's panic is reported once, with its input, not as a backtrace per input.
    std::panic::set_hook(Box::new(|_| {}));
    let t0 = Instant::now();
    match fuzz_support::run(count, seed) {
        Ok(outcome) => {
            let seconds = t0.elapsed().as_secs_f64();
            println!(
                "fuzz_decoders: {} inputs ({} mutated encodings, {} random), seed {seed}, no panic; {:.3} s, {:.0} inputs/s",
                outcome.inputs,
                outcome.mutated,
                outcome.inputs - outcome.mutated,
                seconds,
                outcome.inputs as f64 / seconds
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("fuzz_decoders: {e}");
            ExitCode::FAILURE
        }
    }
}
