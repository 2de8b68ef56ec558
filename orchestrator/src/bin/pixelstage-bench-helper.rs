//! The helper processes of `pixelstage bench latency`, apart from the production
//! binary: `floor-receiver` (the receiving side of the transport floor) and `burn`
//! (a busy loop, the CPU load). `pixelstage bench latency` starts this program from
//! beside the `pixelstage` executable.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(name = "pixelstage-bench-helper", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Helper,
}

#[derive(Debug, Subcommand)]
enum Helper {
    /// The receiving side of the transport floor.
    FloorReceiver {
        transport: String,
        size: usize,
        n: usize,
        run: String,
        sock: String,
    },
    /// A busy loop for at most SECONDS.
    Burn {
        #[arg(default_value_t = 600.0)]
        seconds: f64,
    },
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Helper::FloorReceiver {
            transport,
            size,
            n,
            run,
            sock,
        } => {
            pixelstage_interfaces::ipc::quiet_logs();
            match pixelstage::floor::receiver(&transport, size, n, &run, &sock) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Helper::Burn { seconds } => {
            pixelstage::floor::burn(seconds);
            ExitCode::SUCCESS
        }
    }
}
