//! `pixelstage agent`: the process on each machine of a multi-host launch file that
//! the orchestrator reaches over zenoh (issue 15).
//!
//! The agent opens a zenoh peer session (no multicast scouting: it is found only at
//! the endpoints named) and answers queries on `pixelstage/agent/HOST/VERB`. What
//! it answers today is `ping`: its host name, pid, version and how many processes
//! it runs. The orchestrator pings every host a launch file puts a process on
//! before it starts anything ([`reach`]), so that an agent that is not there is an
//! error naming the host and its endpoint within [`REACH_TIMEOUT`], with nothing
//! started anywhere. Starting and stopping a host's processes, and the bridge of the
//! channels that cross hosts, are the next steps of issue 15.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Prefix of every agent key.
pub const KEY_PREFIX: &str = "pixelstage/agent";

/// How long the orchestrator waits for every agent's answer.
pub const REACH_TIMEOUT: Duration = Duration::from_secs(3);

/// The endpoint an agent listens on when given none.
pub const DEFAULT_LISTEN: &str = "tcp/0.0.0.0:7447";

/// The key of `verb` at host `host`.
pub fn key(host: &str, verb: &str) -> String {
    format!("{KEY_PREFIX}/{host}/{verb}")
}

/// An agent's answer to `ping`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Hello {
    /// The host it serves.
    pub host: String,
    /// Its process id.
    pub pid: u32,
    /// The pixelstage version it runs.
    pub version: String,
    /// Processes it has started and that still run.
    pub running: usize,
}

/// A zenoh peer session listening on `listen` and connecting to `connect`, with
/// multicast scouting off.
pub fn session(listen: &[String], connect: &[String]) -> Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow::anyhow!("zenoh configuration {k} = {v}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(&mut c, "listen/endpoints", serde_json::to_string(listen)?)?;
    set(&mut c, "connect/endpoints", serde_json::to_string(connect)?)?;
    zenoh::open(c).wait().map_err(|e| {
        anyhow::anyhow!("cannot open a zenoh session (listen {listen:?}, connect {connect:?}): {e}")
    })
}

/// `pixelstage agent`: serve host `host` until SIGINT or SIGTERM.
pub fn serve(host: &str, listen: Option<String>, connect: Option<String>) -> Result<()> {
    if !pixelstage_interfaces::launch::valid_name(host) {
        bail!("--host {host:?}: must be 1-32 letters, digits, '-' or '_'");
    }
    for (flag, e) in [("--listen", &listen), ("--connect", &connect)] {
        if let Some(e) = e {
            pixelstage_interfaces::launch::check_endpoint(e)
                .map_err(|m| anyhow::anyhow!("{flag} {e:?}: {m}"))?;
        }
    }
    let listen: Vec<String> = match (&listen, &connect) {
        (Some(l), _) => vec![l.clone()],
        (None, Some(_)) => Vec::new(),
        (None, None) => vec![DEFAULT_LISTEN.to_string()],
    };
    let connect: Vec<String> = connect.into_iter().collect();
    let s = session(&listen, &connect)?;
    let q = s
        .declare_queryable(format!("{KEY_PREFIX}/{host}/*"))
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare the agent's queryable: {e}"))?;
    eprintln!(
        "pixelstage agent: host {host}, listening on {listen:?}, connecting to {connect:?}, pid {}",
        std::process::id()
    );
    while !pixelstage_node::termination_requested() {
        let query = match q.recv_timeout(Duration::from_millis(200)) {
            Ok(Some(query)) => query,
            Ok(None) => continue,
            Err(e) => bail!("the agent's queryable closed: {e}"),
        };
        let verb = query.key_expr().as_str().rsplit('/').next().unwrap_or("");
        let reply = match verb {
            "ping" => serde_json::to_string(&Hello {
                host: host.to_string(),
                pid: std::process::id(),
                version: env!("CARGO_PKG_VERSION").to_string(),
                running: 0,
            })?,
            other => {
                let msg =
                    format!("host {host}: unknown request {other:?} (this agent answers ping)");
                if let Err(e) = query.reply_err(msg).wait() {
                    tracing::warn!("cannot answer {other:?}: {e}");
                }
                continue;
            }
        };
        if let Err(e) = query.reply(query.key_expr().clone(), reply).wait() {
            tracing::warn!("cannot answer {verb:?}: {e}");
        }
    }
    eprintln!("pixelstage agent: host {host}: stopped");
    Ok(())
}

/// Ping the agent of every `(host, endpoint)` within [`REACH_TIMEOUT`] in all:
/// their answers, in the order given, or an error naming every host that did not
/// answer and its endpoint.
pub fn reach(hosts: &[(String, String)]) -> Result<Vec<Hello>> {
    let connect: Vec<String> = hosts.iter().map(|(_, e)| e.clone()).collect();
    let s = session(&[], &connect)?;
    let deadline = Instant::now() + REACH_TIMEOUT;
    let mut hello: Vec<Option<Hello>> = vec![None; hosts.len()];
    // Connections are made in the background: ask again until each has answered.
    while Instant::now() < deadline && hello.iter().any(Option::is_none) {
        for (i, (h, _)) in hosts.iter().enumerate() {
            if hello[i].is_some() {
                continue;
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let replies = s
                .get(key(h, "ping"))
                .timeout(left.min(Duration::from_millis(500)))
                .wait()
                .map_err(|e| anyhow::anyhow!("cannot ask host {h}: {e}"))?;
            while let Ok(r) = replies.recv() {
                if let Ok(sample) = r.result() {
                    let body = sample.payload().to_bytes();
                    let got: Hello = serde_json::from_slice(&body).with_context(|| {
                        format!("host {h}: the agent's answer is not a ping reply")
                    })?;
                    if got.host != *h {
                        bail!("host {h}: the agent there serves {:?}", got.host);
                    }
                    hello[i] = Some(got);
                    break;
                }
            }
        }
        if hello.iter().any(Option::is_none) {
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    let missing: Vec<String> = hosts
        .iter()
        .zip(&hello)
        .filter(|(_, h)| h.is_none())
        .map(|((h, e), _)| format!("host {h} at {e}"))
        .collect();
    if !missing.is_empty() {
        bail!(
            "no pixelstage agent answered within {} s: {} (start `pixelstage agent --host NAME --listen ENDPOINT` there, or correct the [[host]] endpoint); nothing was started",
            REACH_TIMEOUT.as_secs(),
            missing.join(", ")
        );
    }
    Ok(hello.into_iter().flatten().collect())
}
