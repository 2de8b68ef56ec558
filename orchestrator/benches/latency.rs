//! Transport latency between two processes, one way, for frame-sized payloads:
//! iceoryx2 zero-copy with an event wake-up, iceoryx2 with spin-then-wait, and a
//! copying Unix-socket stream; with the machine idle and with a busy loop on every
//! core. The sender writes the payload, stamps CLOCK_MONOTONIC into the message's
//! header and sends; the receiver takes the time when the payload is readable in
//! its own address space and acknowledges with one byte, so the next message
//! leaves only then (no queueing). This is the raw floor of the frame channel.
//!
//! Run: `cargo bench -p pixelstage --bench latency` (results in
//! target/bench-latency/results.json, histograms as PNG).

use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use iceoryx2::prelude::*;
use pixelstage_interfaces::ipc;

const SIZES: [(usize, usize); 3] = [(640, 480), (1024, 768), (2048, 2048)];

fn rounds(size: usize) -> usize {
    if size > 2_000_000 {
        300
    } else {
        1500
    }
}

/// The benchmark's frame service: `[u8]` payloads with the send time as header.
fn frames(
    node: &Node<ipc::Svc>,
) -> anyhow::Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Svc, [u8], u64>,
> {
    Ok(node
        .service_builder(&ServiceName::new("lat/frames")?)
        .publish_subscribe::<[u8]>()
        .user_header::<u64>()
        .subscriber_max_buffer_size(2)
        .open_or_create()?)
}

/// The receiving side; prints the latencies (ns), one per line, to stdout.
fn receiver(transport: &str, size: usize, run: &str, sock: &str) -> anyhow::Result<()> {
    let n = rounds(size);
    let mut lat = Vec::with_capacity(n);
    match transport {
        "uds" => {
            let mut s = UnixStream::connect(sock)?;
            let mut buf = vec![0u8; size + 8];
            for _ in 0..n {
                s.read_exact(&mut buf)?;
                let t = pixelstage_interfaces::time::monotonic_ns();
                let sent = u64::from_le_bytes(buf[..8].try_into()?);
                lat.push(t - sent);
                s.write_all(&[1])?;
            }
        }
        _ => {
            let node = ipc::node(run, "latency-rx")?;
            let svc = frames(&node)?;
            let sub = svc.subscriber_builder().create()?;
            let ev = ipc::event(&node, "lat/frames-ev")?;
            let listener = ev.listener_builder().create()?;
            let ack = ipc::event(&node, "lat/ack-ev")?
                .notifier_builder()
                .create()?;
            let spin = transport == "ipc-spin";
            // Tell the sender we are attached.
            ack.notify()?;
            while lat.len() < n {
                let got = loop {
                    if let Some(s) = sub.receive()? {
                        break s;
                    }
                    if spin {
                        // Spin up to 200 us, then block on the event.
                        let t0 = pixelstage_interfaces::time::monotonic_ns();
                        let mut found = None;
                        while pixelstage_interfaces::time::monotonic_ns() - t0 < 200_000 {
                            if let Some(s) = sub.receive()? {
                                found = Some(s);
                                break;
                            }
                            std::hint::spin_loop();
                        }
                        if let Some(s) = found {
                            break s;
                        }
                    }
                    ipc::wait_event(&listener, Duration::from_millis(100))?;
                };
                let t = pixelstage_interfaces::time::monotonic_ns();
                // The payload is readable in place: touch its two ends.
                let p = got.payload();
                std::hint::black_box((p[0], p[p.len() - 1]));
                lat.push(t - *got.user_header());
                drop(got);
                ack.notify()?;
            }
        }
    }
    let mut out = std::io::stdout().lock();
    for v in lat {
        writeln!(out, "{v}")?;
    }
    Ok(())
}

/// The sending side: starts the receiver, sends `rounds` payloads, returns the
/// receiver's latencies (ns).
fn measure(transport: &str, size: usize, tag: &str) -> anyhow::Result<Vec<u64>> {
    let run = format!("lat{}{}", std::process::id(), tag);
    let sock = std::env::temp_dir().join(format!("{run}.sock"));
    let _ = std::fs::remove_file(&sock);
    let exe = std::env::current_exe()?;
    let spawn = || -> anyhow::Result<Child> {
        Ok(Command::new(&exe)
            .args([
                "--role",
                "receiver",
                transport,
                &size.to_string(),
                &run,
                sock.to_str().unwrap_or(""),
            ])
            .stdout(Stdio::piped())
            .spawn()?)
    };
    let n = rounds(size);
    let child = match transport {
        "uds" => {
            let l = UnixListener::bind(&sock)?;
            let child = spawn()?;
            let (mut s, _) = l.accept()?;
            let mut buf = vec![0u8; size + 8];
            let mut ack = [0u8; 1];
            for k in 0..n {
                // The payload is written, then stamped and sent.
                buf[8..].fill((k % 251) as u8);
                buf[..8]
                    .copy_from_slice(&pixelstage_interfaces::time::monotonic_ns().to_le_bytes());
                s.write_all(&buf)?;
                s.read_exact(&mut ack)?;
            }
            child
        }
        _ => {
            let node = ipc::node(&run, "latency-tx")?;
            let svc = frames(&node)?;
            let publisher = svc
                .publisher_builder()
                .initial_max_slice_len(size)
                .create()?;
            let wake = ipc::event(&node, "lat/frames-ev")?
                .notifier_builder()
                .create()?;
            let ack_ev = ipc::event(&node, "lat/ack-ev")?;
            let acks = ack_ev.listener_builder().create()?;
            let child = spawn()?;
            // Wait until the receiver is attached.
            let mut attached = 0;
            while attached == 0 {
                acks.timed_wait(|_| attached += 1, Duration::from_millis(100))?;
            }
            for k in 0..n {
                let loan = publisher.loan_slice_uninit(size)?;
                let fill = (k % 251) as u8;
                let mut sample = loan.write_from_fn(|_| fill);
                *sample.user_header_mut() = pixelstage_interfaces::time::monotonic_ns();
                sample.send()?;
                wake.notify()?;
                let mut got = 0;
                while got == 0 {
                    acks.timed_wait(|_| got += 1, Duration::from_millis(500))?;
                }
            }
            drop(publisher);
            child
        }
    };
    let out = child.wait_with_output()?;
    anyhow::ensure!(out.status.success(), "receiver failed: {:?}", out.status);
    let _ = std::fs::remove_file(&sock);
    let _ = ipc::remove_domain_if_empty(&run);
    Ok(String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.parse().ok())
        .collect())
}

fn burners() -> Vec<Child> {
    let exe = std::env::current_exe().expect("exe");
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    (0..cores)
        .filter_map(|_| Command::new(&exe).args(["--role", "burn"]).spawn().ok())
        .collect()
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    ipc::quiet_logs();
    if let Some(i) = args.iter().position(|a| a == "--role") {
        match args.get(i + 1).map(String::as_str) {
            Some("receiver") => {
                return receiver(
                    &args[i + 2],
                    args[i + 3].parse()?,
                    &args[i + 4],
                    &args[i + 5],
                )
            }
            Some("burn") => {
                // A busy loop until killed (at most a minute).
                let t0 = pixelstage_interfaces::time::monotonic_ns();
                while pixelstage_interfaces::time::monotonic_ns() - t0 < 60_000_000_000 {
                    std::hint::spin_loop();
                }
                return Ok(());
            }
            _ => {}
        }
    }
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-latency");
    std::fs::create_dir_all(&dir)?;
    let mut results = serde_json::Map::new();
    println!("one-way transport latency, us (p50 / p90 / p99 / p99.9 / max):");
    for load in ["idle", "busy loop on every core"] {
        let mut burn = if load == "idle" {
            Vec::new()
        } else {
            burners()
        };
        for (w, h) in SIZES {
            let size = w * h;
            let mut p50 = std::collections::BTreeMap::new();
            for transport in ["ipc-event", "ipc-spin", "uds"] {
                let tag = format!("{}{}{}", &transport[..3], w, load.len());
                let lat = measure(transport, size, &tag)?;
                let mut hist =
                    hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
                for v in &lat {
                    hist.saturating_record(*v);
                }
                let q = |p: f64| hist.value_at_quantile(p) as f64 * 1e-3;
                println!(
                    "  {load:<24} {w:>4}x{h:<4} {transport:<9} {:9.1} {:9.1} {:9.1} {:9.1} {:9.1}  ({} messages)",
                    q(0.5),
                    q(0.9),
                    q(0.99),
                    q(0.999),
                    hist.max() as f64 * 1e-3,
                    lat.len()
                );
                p50.insert(transport, q(0.5));
                results.insert(
                    format!("{load}/{w}x{h}/{transport}"),
                    serde_json::json!({
                        "p50_us": q(0.5), "p90_us": q(0.9), "p99_us": q(0.99),
                        "p999_us": q(0.999), "max_us": hist.max() as f64 * 1e-3, "n": lat.len(),
                    }),
                );
            }
            println!(
                "  {:<24} {w:>4}x{h:<4} Unix socket / iceoryx2 (event) at the median: {:.1}x",
                "",
                p50["uds"] / p50["ipc-event"]
            );
        }
        for b in &mut burn {
            let _ = b.kill();
            let _ = b.wait();
        }
    }
    std::fs::write(
        dir.join("results.json"),
        serde_json::to_string_pretty(&results)?,
    )?;
    println!("results in {}", dir.display());
    Ok(())
}
