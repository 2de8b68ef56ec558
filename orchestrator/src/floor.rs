//! The raw floor of the frame channel: one-way latency between two processes for a
//! frame-sized payload, over iceoryx2 zero-copy (the receiver blocked on an event,
//! or spinning up to 200 us first) and over a copying Unix stream socket. The
//! sender writes the payload, stamps CLOCK_MONOTONIC into the message's header and
//! sends; the receiver takes the time when the payload is readable in its own
//! address space and acknowledges with one byte, so messages never queue. The
//! receiver is `pixelstage-bench-helper floor-receiver`, started by [`measure`]. The `-paced`
//! variants send one message per 20 ms frame period, as the camera does, so the
//! receiver sleeps between messages the way the locator does.

use anyhow::Context as _;
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use iceoryx2::prelude::*;
use pixelstage_interfaces::ipc;

/// Size of the measurement sent back by the receiver (about a `Measurement`'s).
const MEAS_BYTES: usize = 96;

/// The measurements the receiver sends back (the chain's second hop).
fn measurements(
    node: &Node<ipc::Svc>,
) -> anyhow::Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        ipc::Svc,
        [u64; MEAS_BYTES / 8],
        (),
    >,
> {
    Ok(node
        .service_builder(&ServiceName::new("lat/meas")?)
        .publish_subscribe::<[u64; MEAS_BYTES / 8]>()
        .subscriber_max_buffer_size(2)
        .open_or_create()?)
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
pub fn receiver(
    transport: &str,
    size: usize,
    n: usize,
    run: &str,
    sock: &str,
) -> anyhow::Result<()> {
    let mut lat = Vec::with_capacity(n);
    match transport {
        "uds" | "uds-paced" => {
            let mut s = UnixStream::connect(sock)?;
            let mut buf = vec![0u8; size + 8];
            for _ in 0..n {
                s.read_exact(&mut buf)?;
                let t = pixelstage_interfaces::time::monotonic_ns();
                let sent = u64::from_le_bytes(buf[..8].try_into()?);
                lat.push(t - sent);
                // The measurement back to the sender (the next stage of the chain),
                // carrying the frame's stamp.
                let mut m = [0u8; MEAS_BYTES];
                m[..8].copy_from_slice(&buf[..8]);
                s.write_all(&m)?;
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
            let meas = measurements(&node)?.publisher_builder().create()?;
            let spin = transport.starts_with("ipc-spin");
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
                std::hint::black_box((p.first(), p.last()));
                let stamp = *got.user_header();
                lat.push(t - stamp);
                drop(got);
                // The measurement back to the sender, carrying the frame's stamp.
                let mut m = [0u64; MEAS_BYTES / 8];
                m[0] = stamp;
                meas.loan_uninit()?.write_payload(m).send()?;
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

/// The sending side: starts the receiver, sends `n` payloads; returns the receiver's
/// one-way latencies and the chain's (ns): frame sent to the receiver's measurement
/// of it received back here (two hops, the frame's and a 96-byte measurement's, as
/// camera -> locator -> motion).
pub fn measure(
    exe: &Path,
    transport: &str,
    size: usize,
    n: usize,
    tag: &str,
) -> anyhow::Result<(Vec<u64>, Vec<u64>)> {
    let run = format!("lat{}{}", std::process::id(), tag);
    let sock = std::env::temp_dir().join(format!("{run}.sock"));
    let _ = std::fs::remove_file(&sock);
    let spawn = || -> anyhow::Result<Child> {
        Ok(Command::new(helper(exe))
            .args([
                "floor-receiver",
                transport,
                &size.to_string(),
                &n.to_string(),
                &run,
                sock.to_str().unwrap_or(""),
            ])
            .stdout(Stdio::piped())
            .spawn()?)
    };
    // "-paced": one message per frame period (20 ms), as the camera sends them.
    let period = transport
        .ends_with("-paced")
        .then_some(Duration::from_millis(20));
    let mut chain = Vec::with_capacity(n);
    let child = match transport {
        "uds" | "uds-paced" => {
            let l = UnixListener::bind(&sock)?;
            let mut child = spawn()?;
            // Accept, unless the receiver dies first.
            l.set_nonblocking(true)?;
            let t0 = std::time::Instant::now();
            let mut s = loop {
                match l.accept() {
                    Ok((s, _)) => break s,
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        alive(&mut child, t0)?;
                        std::thread::sleep(Duration::from_millis(2));
                    }
                    Err(e) => return Err(e.into()),
                }
            };
            s.set_nonblocking(false)?;
            s.set_read_timeout(Some(Duration::from_secs(10)))?;
            let mut buf = vec![0u8; size + 8];
            let mut ack = [0u8; MEAS_BYTES];
            for k in 0..n {
                // The payload is written, then stamped and sent.
                buf[8..].fill((k % 251) as u8);
                buf[..8]
                    .copy_from_slice(&pixelstage_interfaces::time::monotonic_ns().to_le_bytes());
                s.write_all(&buf)?;
                s.read_exact(&mut ack)?;
                let t = pixelstage_interfaces::time::monotonic_ns();
                chain.push(t.saturating_sub(u64::from_le_bytes(ack[..8].try_into()?)));
                if let Some(p) = period {
                    std::thread::sleep(p);
                }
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
            let meas = measurements(&node)?.subscriber_builder().create()?;
            let mut child = spawn()?;
            // Wait until the receiver is attached.
            let mut attached = 0;
            let t0 = std::time::Instant::now();
            while attached == 0 {
                acks.timed_wait(|_| attached += 1, Duration::from_millis(100))?;
                alive(&mut child, t0)?;
            }
            for k in 0..n {
                let loan = publisher.loan_slice_uninit(size)?;
                let fill = (k % 251) as u8;
                let mut sample = loan.write_from_fn(|_| fill);
                *sample.user_header_mut() = pixelstage_interfaces::time::monotonic_ns();
                sample.send()?;
                wake.notify()?;
                let mut got = 0;
                let t0 = std::time::Instant::now();
                while got == 0 {
                    acks.timed_wait(|_| got += 1, Duration::from_millis(500))?;
                    if got == 0 {
                        alive(&mut child, t0)?;
                    }
                }
                let t = pixelstage_interfaces::time::monotonic_ns();
                while let Some(m) = meas.receive()? {
                    chain.push(t.saturating_sub(m[0]));
                }
                if let Some(p) = period {
                    // Paced like the camera: the receiver sleeps between messages.
                    std::thread::sleep(p);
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
    let one_way = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.parse().ok())
        .collect();
    Ok((one_way, chain))
}

/// An error if the receiver exited, or 10 s have passed since `t0`.
fn alive(child: &mut Child, t0: std::time::Instant) -> anyhow::Result<()> {
    if let Some(st) = child.try_wait()? {
        anyhow::bail!("the receiver exited ({st})");
    }
    anyhow::ensure!(
        t0.elapsed() < Duration::from_secs(10),
        "the receiver did not answer within 10 s"
    );
    Ok(())
}

/// The program of the bench's helper processes, beside the `pixelstage`
/// executable `exe`.
pub fn helper(exe: &Path) -> std::path::PathBuf {
    exe.with_file_name(HELPER)
}

/// The name of the bench's helper program (`orchestrator/src/bin`).
pub const HELPER: &str = "pixelstage-bench-helper";

/// A busy loop on every core: one `pixelstage-bench-helper burn` process per CPU
/// (killed on drop).
pub struct Burners(Vec<Child>);

impl Burners {
    /// Start them; an error naming the program if one cannot be started (a load
    /// that silently is not there would measure an idle machine).
    pub fn start(exe: &Path) -> anyhow::Result<Self> {
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        let program = helper(exe);
        let mut b = Burners(Vec::with_capacity(cores));
        for _ in 0..cores {
            let child = Command::new(&program)
                .arg("burn")
                .spawn()
                .with_context(|| format!("cannot start {} burn", program.display()))?;
            b.0.push(child);
        }
        Ok(b)
    }
}

impl Drop for Burners {
    fn drop(&mut self) {
        for b in &mut self.0 {
            let _ = b.kill();
            let _ = b.wait();
        }
    }
}

/// The busy loop of `pixelstage-bench-helper burn`: spins for at most `seconds`.
pub fn burn(seconds: f64) {
    let t0 = pixelstage_interfaces::time::monotonic_ns();
    while pixelstage_interfaces::time::monotonic_ns() - t0 < (seconds * 1e9) as u64 {
        std::hint::spin_loop();
    }
}
