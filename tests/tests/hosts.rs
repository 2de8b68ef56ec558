//! Beyond one host (issue 15): a real `pixelstage agent` process reached over zenoh
//! on the loopback interface.

mod common;

use common::*;
use std::io::{BufRead, BufReader};
use std::process::{Child, Stdio};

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
    let mut c = pixelstage()
        .args(["agent", "--host", host, "--listen", endpoint])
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

#[test]
fn agents_that_answer_are_reached_by_name_before_anything_starts() {
    let dir = scratch("agent2");
    let vision = format!("tcp/127.0.0.1:{}", free_port());
    let crio = format!("tcp/127.0.0.1:{}", free_port());
    let a = agent("vision", &vision);
    let b = agent("cRIO", &crio);
    let e = refused(&dir, "agent2", &split(&vision, &crio));
    // Both answered, by the names and pids of the agents started here; the run is
    // refused until the agents can start processes and bridge channels.
    assert!(
        e.contains(&format!(
            "the agents of vision (pid {}), cRIO (pid {}) answered",
            a.id(),
            b.id()
        )) && e.contains("motion on cRIO, camera on vision, locator on vision")
            && e.contains("nothing was started"),
        "{e}"
    );
    for c in [a, b] {
        let (o, err) = c.stop(libc::SIGTERM);
        assert!(o.status.success(), "{err}");
        assert!(err.contains(": stopped"), "{err}");
    }
}
