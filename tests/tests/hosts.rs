//! Beyond one host (issue 15): a real `pixelstage agent` process reached over zenoh
//! on the loopback interface.

mod common;

use common::*;
use std::io::{BufRead, BufReader};
use std::process::{Child, Stdio};
use std::time::Duration;

/// A TCP port free on the loopback interface a moment ago.
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a loopback port");
    l.local_addr().unwrap().port()
}

/// A running agent, killed if the test ends without stopping it (so that a failed
/// assertion leaves no process behind).
struct Agent(Option<Child>);

impl Agent {
    fn id(&self) -> u32 {
        self.0.as_ref().map_or(0, Child::id)
    }

    /// Send `sig` and wait for it to end: its exit status and output.
    fn stop(mut self, sig: i32) -> (std::process::Output, String) {
        let c = self.0.take().unwrap();
        // SAFETY: a plain kill(2) of our own child.
        unsafe { libc::kill(c.id() as i32, sig) };
        finish(c)
    }
}

impl Drop for Agent {
    fn drop(&mut self) {
        if let Some(c) = &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Start an agent for `host` listening on `endpoint`; returns once it says it is up.
fn agent(host: &str, endpoint: &str) -> Agent {
    agent_with(host, endpoint, &[])
}

/// [`agent`] with environment variables `env`.
fn agent_with(host: &str, endpoint: &str, env: &[(&str, &str)]) -> Agent {
    let mut c = pixelstage()
        .args(["agent", "--host", host, "--listen", endpoint])
        .envs(env.iter().copied())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start pixelstage agent");
    let mut line = String::new();
    BufReader::new(c.stderr.as_mut().unwrap())
        .read_line(&mut line)
        .unwrap();
    let a = Agent(Some(c));
    assert!(
        line.contains(&format!("host {host}, listening on")),
        "{line}"
    );
    a
}

/// The default launch file with the camera and the locator on host `vision` and
/// the motion process on host `cRIO`, and those hosts' entries.
fn split(vision: &str, crio: &str) -> String {
    launch_text(&[
        (
            "name = \"camera\"\nrole = \"camera\"",
            "name = \"camera\"\nrole = \"camera\"\nhost = \"vision\"",
        ),
        (
            "name = \"locator\"\nrole = \"locator\"",
            "name = \"locator\"\nrole = \"locator\"\nhost = \"vision\"",
        ),
        (
            "name = \"motion\"\nrole = \"motion\"",
            "name = \"motion\"\nrole = \"motion\"\nhost = \"cRIO\"",
        ),
    ]) + &format!(
        "\n[[host]]\nname = \"vision\"\nlisten = \"{vision}\"\n\n[[host]]\nname = \"cRIO\"\nconnect = \"{crio}\"\n"
    )
}

/// Run `text` as a launch file in `dir` under run id `tag`, expecting it refused
/// with nothing written and nothing left running: its stderr.
fn refused(dir: &std::path::Path, tag: &str, text: &str) -> String {
    let f = write_launch(dir, "split.toml", text);
    let out = dir.join("out");
    let id = run_id(tag);
    let o = run(&[
        "--run-id",
        &id,
        "--launch",
        f.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(!out.exists(), "nothing is written for a refused run");
    assert!(processes_of_run(&id).is_empty(), "processes left");
    assert!(shm_files_of_run(&id).is_empty(), "shared memory left");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn an_agent_that_does_not_answer_is_named_with_its_endpoint_and_nothing_starts() {
    let dir = scratch("agent1");
    let vision = format!("tcp/127.0.0.1:{}", free_port());
    let crio = format!("tcp/127.0.0.1:{}", free_port());
    let mut a = agent("vision", &vision);
    // vision's agent is up, cRIO's is not.
    let e = refused(&dir, "agent1", &split(&vision, &crio));
    assert!(
        e.contains(&format!(
            "no pixelstage agent answered within 3 s: host cRIO at {crio}"
        )) && !e.contains("host vision at")
            && e.contains("nothing was started"),
        "{e}"
    );
    // The agent is still serving, and stops on SIGINT.
    assert!(
        a.0.as_mut().unwrap().try_wait().unwrap().is_none(),
        "the agent died"
    );
    let (o, err) = a.stop(libc::SIGINT);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("host vision: stopped"), "{err}");
}

/// The default launch file split over three hosts as the paper split it (laptop:
/// supervisor; vision: camera and locator; crio: motion), each host's agent
/// listening on a free loopback port, run for `duration` s; and the same launch on
/// one host.
fn three_hosts(duration: &str) -> (String, String) {
    let edits = [
        ("duration_s = 10.0", duration),
        (
            "name = \"supervisor\"\nrole = \"supervisor\"",
            "name = \"supervisor\"\nrole = \"supervisor\"\nhost = \"laptop\"",
        ),
        (
            "name = \"camera\"\nrole = \"camera\"",
            "name = \"camera\"\nrole = \"camera\"\nhost = \"vision\"",
        ),
        (
            "name = \"locator\"\nrole = \"locator\"",
            "name = \"locator\"\nrole = \"locator\"\nhost = \"vision\"",
        ),
        (
            "name = \"motion\"\nrole = \"motion\"",
            "name = \"motion\"\nrole = \"motion\"\nhost = \"crio\"",
        ),
    ];
    let mut split = launch_text(&edits);
    for h in ["laptop", "vision", "crio"] {
        split += &format!(
            "\n[[host]]\nname = \"{h}\"\nlisten = \"tcp/127.0.0.1:{}\"\n",
            free_port()
        );
    }
    (split, launch_text(&edits[..1]))
}

/// Nothing of run `id` is left: no process in any of its domains, no file.
fn nothing_left_of(id: &str) {
    for d in [
        id.to_string(),
        format!("{id}-laptop"),
        format!("{id}-vision"),
        format!("{id}-crio"),
    ] {
        assert!(
            wait_until(Duration::from_secs(5), || processes_of_run(&d).is_empty()),
            "processes of domain {d} left: {:?}",
            processes_of_run(&d)
        );
        assert!(
            wait_until(Duration::from_secs(5), || shm_files_of_run(&d).is_empty()),
            "files of domain {d} left: {:?}",
            shm_files_of_run(&d)
        );
    }
}

/// `pixelstage run --spawn-agents` of `text` in `dir` (run id `id`): its output.
fn spawned(dir: &std::path::Path, id: &str, text: &str, extra: &[&str]) -> std::process::Output {
    let f = write_launch(dir, &format!("{id}.toml"), text);
    let out = dir.join(id);
    let mut args = vec![
        "--run-id",
        id,
        "--launch",
        f.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--spawn-agents",
    ];
    args.extend_from_slice(extra);
    run(&args)
}

/// `split` over its hosts (`--spawn-agents`, run id `id`) and `one` on one host, in
/// `dir`: their traces (over hosts, on one host).
fn traces_over_hosts_and_on_one(
    dir: &std::path::Path,
    id: &str,
    split: &str,
    one: &str,
) -> (Vec<u8>, Vec<u8>) {
    let o = spawned(dir, id, split, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let local = dir.join("one");
    let f = write_launch(dir, "one.toml", one);
    let o1 = run(&[
        "--launch",
        f.to_str().unwrap(),
        "--out",
        local.to_str().unwrap(),
    ]);
    assert!(
        o1.status.success(),
        "{}",
        String::from_utf8_lossy(&o1.stderr)
    );
    (
        std::fs::read(dir.join(id).join("trace.csv")).unwrap(),
        std::fs::read(local.join("trace.csv")).unwrap(),
    )
}

#[test]
fn three_hosts_in_lockstep_give_byte_for_byte_the_trace_of_one_host() {
    let _s = serial();
    let dir = scratch("three-lockstep");
    let (split, one) = three_hosts("duration_s = 2.0");
    let id = run_id("hostsls");
    let (a, b) = traces_over_hosts_and_on_one(&dir, &id, &split, &one);
    assert!(a.len() > 100_000, "a trace of {} bytes", a.len());
    assert!(
        a == b,
        "the trace over three hosts differs from the one on one host"
    );
    // Each host's processes ran under its own agent, in its own iceoryx2 domain.
    let logs = dir.join(&id).join("logs");
    for h in ["laptop", "vision", "crio"] {
        let log = std::fs::read_to_string(logs.join(format!("agent-{h}.log"))).unwrap();
        assert!(log.contains(&format!("host {h}, listening on")), "{log}");
        assert!(log.contains(&format!("host {h}: stopped")), "{log}");
    }
    let s = summary(&dir.join(&id));
    assert_eq!(s["status"], "completed", "{s}");
    nothing_left_of(&id);
}

#[test]
fn frames_asked_to_cross_hosts_do_and_the_trace_stays_the_one_of_one_host() {
    let _s = serial();
    let dir = scratch("three-frames");
    let (split, one) = three_hosts("duration_s = 1.0");
    assert!(split.contains("frames_cross_hosts = false"));
    let split = split
        .replacen(
            "name = \"locator\"\nrole = \"locator\"\nhost = \"vision\"",
            "name = \"locator\"\nrole = \"locator\"\nhost = \"crio\"",
            1,
        )
        .replacen("frames_cross_hosts = false", "frames_cross_hosts = true", 1);
    let id = run_id("hostsfr");
    let (a, b) = traces_over_hosts_and_on_one(&dir, &id, &split, &one);
    assert!(
        a == b,
        "the trace with frames crossing hosts differs from one host's"
    );
    // The locator on crio located the frames made on vision.
    let s = summary(&dir.join(&id));
    assert!(s["measurements_received"].as_u64().unwrap() >= 40, "{s}");
    nothing_left_of(&id);
}

#[test]
fn three_hosts_in_realtime_track_the_square_on_their_own_clocks() {
    let _s = serial();
    let dir = scratch("three-realtime");
    let (split, _) = three_hosts("duration_s = 3.0");
    let id = run_id("hostsrt");
    let o = spawned(&dir, &id, &split, &["--clock", "realtime"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&dir.join(&id));
    assert_eq!(s["status"], "completed", "{s}");
    // Frames every 20 ms, measured on vision, reach motion on crio over zenoh.
    let received = s["measurements_received"].as_u64().unwrap_or(0);
    assert!(
        received >= 100,
        "{received} measurements reached motion: {s}"
    );
    let rms = s["tracking_error_um"]["radial"]["rms_um"].as_f64().unwrap();
    assert!(rms.is_finite() && rms < 10.0, "tracking RMS {rms} um: {s}");
    nothing_left_of(&id);
}

/// A 60 s run of the split launch file (agents at `vision` and `crio`) under run id
/// `tag` with `extra` arguments, once camera and locator run under vision's agent
/// in vision's domain: the run id, its output folder and the orchestrator.
fn start_split(
    dir: &std::path::Path,
    tag: &str,
    vision: &str,
    crio: &str,
    extra: &[&str],
) -> (String, std::path::PathBuf, Child) {
    let f = write_launch(dir, "split.toml", &split(vision, crio));
    let id = run_id(tag);
    let out = dir.join("out");
    let c = pixelstage()
        .args(["run", "--quiet", "--run-id", &id, "--duration", "60"])
        .args(extra)
        .args(["--launch", f.to_str().unwrap()])
        .args(["--out", out.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    assert!(
        wait_until(Duration::from_secs(20), || {
            processes_of_run(&format!("{id}-vision")).len() == 2
        }),
        "the run did not start"
    );
    (id, out, c)
}

/// Two agents (vision, cRIO) started here, and [`start_split`] through them.
fn split_run(tag: &str) -> (Agent, Agent, String, std::path::PathBuf, Child) {
    let dir = scratch(tag);
    let vision = format!("tcp/127.0.0.1:{}", free_port());
    let crio = format!("tcp/127.0.0.1:{}", free_port());
    let a = agent("vision", &vision);
    let b = agent("cRIO", &crio);
    let (id, out, c) = start_split(&dir, tag, &vision, &crio, &[]);
    (a, b, id, out, c)
}

#[test]
fn agents_started_elsewhere_run_their_processes_and_stop_them_on_ctrl_c() {
    let _s = serial();
    let (a, b, id, out, c) = split_run("agent2");
    std::thread::sleep(Duration::from_secs(2));
    let motion = processes_of_run(&format!("{id}-cRIO"));
    assert_eq!(motion.len(), 1, "motion on cRIO");
    // `status` at the orchestrator lists the other hosts' processes by the
    // heartbeats their bridges forward.
    let st = pixelstage()
        .args(["status", "--run-id", &id, "--json"])
        .output()
        .unwrap();
    let st: serde_json::Value = serde_json::from_slice(&st.stdout).unwrap();
    let procs = st.to_string();
    assert!(
        procs.contains("\"motion-0\"") && procs.contains(&format!("\"pid\":{}", motion[0])),
        "{procs}"
    );
    assert!(procs.contains("\"remote\""), "{procs}");
    // SAFETY: a plain kill(2) of our own child.
    unsafe { libc::kill(c.id() as i32, libc::SIGINT) };
    let (o, text) = finish(c);
    assert_eq!(o.status.code(), Some(130), "{text}");
    let s = summary(&out);
    assert_eq!(s["status"], "interrupted", "{s}");
    // Motion's telemetry, from cRIO, reached the trace at the hub.
    let rows = std::fs::read_to_string(out.join("trace.csv"))
        .unwrap()
        .lines()
        .count();
    assert!(rows > 500, "{rows} rows in the trace");
    for d in [id.clone(), format!("{id}-vision"), format!("{id}-cRIO")] {
        assert!(
            wait_until(Duration::from_secs(5), || processes_of_run(&d).is_empty()),
            "processes of {d} left"
        );
        assert!(shm_files_of_run(&d).is_empty(), "files of {d} left");
    }
    // The agents serve on, and stop on SIGTERM.
    for c in [a, b] {
        let (o, err) = c.stop(libc::SIGTERM);
        assert!(o.status.success(), "{err}");
        assert!(err.contains(": stopped"), "{err}");
    }
}

#[test]
fn an_orchestrator_killed_outright_leaves_nothing_running_at_the_agents() {
    let _s = serial();
    let (a, b, id, _, mut c) = split_run("agent3");
    c.kill().unwrap();
    c.wait().unwrap();
    // Its liveliness token went with its session: each agent stops the run.
    for d in [format!("{id}-vision"), format!("{id}-cRIO")] {
        assert!(
            wait_until(Duration::from_secs(15), || processes_of_run(&d).is_empty()),
            "processes of {d} left after the orchestrator was killed"
        );
        assert!(
            wait_until(Duration::from_secs(5), || shm_files_of_run(&d).is_empty()),
            "files of {d} left"
        );
    }
    for c in [a, b] {
        let (o, err) = c.stop(libc::SIGTERM);
        assert!(o.status.success(), "{err}");
        assert!(err.contains("is gone; stopped its"), "{err}");
    }
    // The orchestrator's own domain held only its nodes, now dead: they clean up.
    assert!(pixelstage_interfaces::ipc::remove_domain_if_empty(&id).unwrap());
    assert!(
        shm_files_of_run(&id).is_empty(),
        "{:?}",
        shm_files_of_run(&id)
    );
}

#[test]
fn an_agent_of_another_version_and_routes_that_cannot_be_are_refused_before_anything_starts() {
    let dir = scratch("agent4");
    let vision = format!("tcp/127.0.0.1:{}", free_port());
    let crio = format!("tcp/127.0.0.1:{}", free_port());
    let old = agent_with("vision", &vision, &[("PIXELSTAGE_AGENT_VERSION", "0.0.1")]);
    let b = agent("cRIO", &crio);
    let e = refused(&dir, "agent4", &split(&vision, &crio));
    assert!(
        e.contains(&format!(
            "host vision: its agent (pid {}) runs pixelstage 0.0.1",
            old.id()
        )) && e.contains("nothing was started"),
        "{e}"
    );
    drop(old);
    drop(b);
    // Frames that would cross hosts: the locator away from the camera.
    let text = split(&vision, &crio).replacen(
        "name = \"locator\"\nrole = \"locator\"\nhost = \"vision\"",
        "name = \"locator\"\nrole = \"locator\"\nhost = \"cRIO\"",
        1,
    );
    let e = refused(&dir, "agent5", &text);
    assert!(
        e.contains("the frames are made on host vision but would be read on [\"cRIO\"]: frames do not cross hosts unless [run] frames_cross_hosts = true"),
        "{e}"
    );
    // A standby on another host.
    let text = split(&vision, &crio)
        + "\n[[standby]]\nname = \"locator2\"\nrole = \"locator\"\nhost = \"vision\"\n";
    let e = refused(&dir, "agent6", &text);
    assert!(
        e.contains("[[standby]] \"locator2\": a standby on another host cannot be swapped in yet"),
        "{e}"
    );
}

/// A network namespace joined to this one by a veth pair: a second "machine" with
/// a link that can be cut.
struct Netns {
    name: String,
    veth: String,
    /// Our address on the pair, and the namespace's.
    here: String,
    there: String,
}

fn ip(args: &[&str]) -> bool {
    std::process::Command::new("ip")
        .args(args)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

impl Netns {
    /// The namespace, or None where this test may not create one (not root, no
    /// `ip`).
    fn create(tag: &str) -> Option<Netns> {
        let n = std::process::id() % 250 + 1;
        let name = format!("pxs{tag}{n}");
        let veth = format!("pxv{tag}{n}");
        let peer = format!("pxp{tag}{n}");
        let (here, there) = (format!("10.231.{n}.1"), format!("10.231.{n}.2"));
        if !ip(&["netns", "add", &name]) {
            return None;
        }
        let ns = Netns {
            name,
            veth,
            here,
            there,
        };
        let ok = ip(&[
            "link", "add", &ns.veth, "type", "veth", "peer", "name", &peer,
        ]) && ip(&["link", "set", &peer, "netns", &ns.name])
            && ip(&["addr", "add", &format!("{}/30", ns.here), "dev", &ns.veth])
            && ip(&["link", "set", &ns.veth, "up"])
            && ip(&[
                "netns",
                "exec",
                &ns.name,
                "ip",
                "addr",
                "add",
                &format!("{}/30", ns.there),
                "dev",
                &peer,
            ])
            && ip(&["netns", "exec", &ns.name, "ip", "link", "set", &peer, "up"])
            && ip(&["netns", "exec", &ns.name, "ip", "link", "set", "lo", "up"]);
        ok.then_some(ns)
    }

    /// Cut the link.
    fn cut(&self) {
        assert!(
            ip(&["link", "set", &self.veth, "down"]),
            "cannot cut the link"
        );
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        ip(&["link", "del", &self.veth]);
        ip(&["netns", "del", &self.name]);
    }
}

#[test]
fn a_link_cut_mid_run_is_named_the_stage_holds_and_the_record_is_kept() {
    let _s = serial();
    let Some(ns) = Netns::create("cut") else {
        eprintln!("skipped: cannot create a network namespace here (needs root and `ip`)");
        return;
    };
    let dir = scratch("linkcut");
    let vision = format!("tcp/{}:{}", ns.there, free_port());
    // cRIO's agent here on every interface: the orchestrator reaches it on the
    // loopback, vision's agent over the pair.
    let port = free_port();
    let crio = format!("tcp/127.0.0.1:{port}");
    // vision's agent in the namespace: only the veth pair reaches it.
    let mut c = std::process::Command::new("ip")
        .args([
            "netns",
            "exec",
            &ns.name,
            env!("CARGO_BIN_EXE_pixelstage-under-test"),
        ])
        .args(["agent", "--host", "vision", "--listen", &vision])
        .env_remove("RUST_LOG")
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(c.stderr.as_mut().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.contains("host vision, listening on"), "{line}");
    let a = Agent(Some(c));
    let b = agent("cRIO", &format!("tcp/0.0.0.0:{port}"));
    let (id, out, run) = start_split(&dir, "linkcut", &vision, &crio, &["--clock", "realtime"]);
    std::thread::sleep(Duration::from_secs(4));
    ns.cut();
    let cut = std::time::Instant::now();
    let (o, text) = finish(run);
    let took = cut.elapsed();
    assert_eq!(o.status.code(), Some(1), "{text}");
    assert!(text.contains("the link to host vision was lost"), "{text}");
    // Named within the lease (2 s); stopped within 20 s: zenoh's TCP links close
    // with a 10 s SO_LINGER, which can hold the messages to the other hosts (the
    // stop) up behind the dead one (docs/deploy.md).
    assert!(took < Duration::from_secs(20), "it took {took:?} to stop");
    // The summary names the cause; what was recorded is there.
    let s = summary(&out);
    assert_eq!(s["status"], "failed", "{s}");
    assert!(
        s["cause"]
            .as_str()
            .unwrap_or("")
            .contains("the link to host vision was lost"),
        "{s}"
    );
    assert_eq!(s["telemetry_dropped"], 0, "{s}");
    let rows = std::fs::read_to_string(out.join("trace.csv"))
        .unwrap()
        .lines()
        .count();
    assert!(rows > 3000, "{rows} rows in the trace");
    // Motion, on cRIO, lost its measurements with the link and held the stage.
    let motion = std::fs::read_to_string(out.join("logs").join("motion.log")).unwrap();
    assert!(
        motion.contains("holding position on the encoders"),
        "{motion}"
    );
    // Nothing runs on either host; vision's agent stopped its processes itself.
    for d in [id.clone(), format!("{id}-vision"), format!("{id}-cRIO")] {
        assert!(
            wait_until(Duration::from_secs(10), || processes_of_run(&d).is_empty()),
            "processes of {d} left"
        );
    }
    let (_, err) = a.stop(libc::SIGTERM);
    assert!(
        err.contains(&format!(
            "the orchestrator of run {id} is gone; stopped its 2"
        )),
        "{err}"
    );
    let (o, err) = b.stop(libc::SIGTERM);
    assert!(o.status.success(), "{err}");
}

/// The `ExecStart` of a systemd unit in deploy/systemd, with `%i` as `instance` and
/// each `${VAR}` as its `Environment=` default: the arguments after the program.
fn exec_start(unit: &str, instance: &str) -> Vec<String> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../deploy/systemd")
        .join(unit);
    let text = std::fs::read_to_string(&path).unwrap();
    let mut env = std::collections::HashMap::new();
    for l in text.lines() {
        if let Some((k, v)) = l
            .strip_prefix("Environment=")
            .and_then(|e| e.split_once('='))
        {
            env.insert(format!("${{{k}}}"), v.to_string());
        }
    }
    let line = text
        .lines()
        .find_map(|l| l.strip_prefix("ExecStart="))
        .unwrap();
    let mut args: Vec<String> = line
        .split_whitespace()
        .map(|a| {
            env.get(a)
                .cloned()
                .unwrap_or_else(|| a.replace("%i", instance))
        })
        .collect();
    assert_eq!(args.remove(0), "/usr/local/bin/pixelstage", "{unit}");
    args
}

#[test]
fn the_systemd_units_start_what_they_name() {
    // The agent's unit, as systemd would run it (on a free port instead of 7447),
    // stopped by its KillSignal.
    let mut args = exec_start("pixelstage-agent@.service", "vision");
    assert_eq!(args[..3], ["agent", "--host", "vision"]);
    let port = format!("tcp/127.0.0.1:{}", free_port());
    *args.last_mut().unwrap() = port.clone();
    let mut c = pixelstage()
        .args(&args)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(c.stderr.as_mut().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(
        line.contains(&format!("host vision, listening on [\"{port}\"]")),
        "{line}"
    );
    let (o, err) = Agent(Some(c)).stop(libc::SIGTERM);
    assert!(o.status.success(), "{err}");
    // The orchestrator's: `run` with the flags it gives, on a launch file that
    // `check` accepts.
    let args = exec_start("pixelstage-orchestrator.service", "");
    assert_eq!(args[0], "run");
    let help = pixelstage().args(["run", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    for flag in args.iter().filter(|a| a.starts_with("--")) {
        assert!(help.contains(flag.as_str()), "run has no {flag}");
    }
    let deploy =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/three-hosts.toml");
    let o = pixelstage().arg("check").arg(&deploy).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_host_on_another_clock_gets_its_offset_estimated_within_half_the_round_trip() {
    let _s = serial();
    let dir = scratch("clock");
    let vision = format!("tcp/127.0.0.1:{}", free_port());
    let crio = format!("tcp/127.0.0.1:{}", free_port());
    // vision's agent pretends another boot: its CLOCK_MONOTONIC is then estimated
    // from round trips, not taken as ours. The true offset here is 0.
    let a = agent_with(
        "vision",
        &vision,
        &[("PIXELSTAGE_AGENT_BOOT_ID", "another-machine")],
    );
    let b = agent("cRIO", &crio);
    let f = write_launch(&dir, "split.toml", &split(&vision, &crio));
    let out = dir.join("out");
    let o = run(&[
        "--run-id",
        &run_id("clock"),
        "--launch",
        f.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--clock",
        "realtime",
        "--duration",
        "3",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&out);
    let hosts = s["hosts"].as_array().unwrap();
    let of = |name: &str| hosts.iter().find(|h| h["name"] == name).unwrap().clone();
    let (v, c) = (of("vision"), of("cRIO"));
    let rtt = v["clock_round_trip_ns"].as_i64().unwrap();
    let off = v["clock_offset_ns"].as_i64().unwrap();
    assert!(rtt > 0, "{v}");
    assert!(
        off.abs() <= rtt / 2 + 1,
        "offset {off} ns from a {rtt} ns round trip: {v}"
    );
    assert_eq!(c["clock_round_trip_ns"], 0, "cRIO shares our boot: {c}");
    assert_eq!(c["clock_offset_ns"], 0, "{c}");
    // With the epoch moved by the estimate, the loop ran: measurements from vision
    // reached motion on cRIO in time.
    assert!(s["measurements_received"].as_u64().unwrap() >= 100, "{s}");
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("hosts: vision (agent pid"), "{text}");
    drop((a, b));
}
