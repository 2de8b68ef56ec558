//! `pixelstage graph [--launch FILE] [--mermaid]`: the processes of a launch file,
//! the hosts they run on, and the channels between them, from the roles'
//! publications and subscriptions ([`crate::bridge::publishes`], `subscribes`).

use std::fmt::Write as _;

use pixelstage_interfaces::launch::{Launch, ProcessEntry};
use pixelstage_interfaces::names::Channel;

use crate::bridge::{publishes, subscribes};

/// The host a process runs on (`local` when the launch file names none).
fn host_of(p: &ProcessEntry) -> &str {
    p.host.as_deref().unwrap_or("local")
}

/// Each channel with its publishers and subscribers (process names), in
/// [`Channel::ALL`]'s order; channels nobody uses are left out.
pub fn channels(l: &Launch) -> Vec<(Channel, Vec<&ProcessEntry>, Vec<&ProcessEntry>)> {
    Channel::ALL
        .into_iter()
        .map(|c| {
            let by = |f: fn(pixelstage_interfaces::launch::Role) -> &'static [Channel]| {
                l.processes
                    .iter()
                    .filter(|p| f(p.role).contains(&c))
                    .collect::<Vec<_>>()
            };
            (c, by(publishes), by(subscribes))
        })
        .filter(|(_, p, s)| !p.is_empty() || !s.is_empty())
        .collect()
}

/// The graph as text: processes by host, then each channel, `publisher ->
/// subscribers`, marked where it crosses hosts.
pub fn text(l: &Launch) -> String {
    let mut out = String::new();
    let mut hosts: Vec<&str> = l.processes.iter().map(host_of).collect();
    hosts.sort_unstable();
    hosts.dedup();
    let _ = writeln!(out, "processes:");
    for h in &hosts {
        let _ = writeln!(out, "  host {h}:");
        for p in l.processes.iter().filter(|p| host_of(p) == *h) {
            let _ = writeln!(out, "    {} ({})", p.name, p.role.as_str());
        }
    }
    let _ = writeln!(out, "channels:");
    for (c, pubs, subs) in channels(l) {
        let names = |v: &[&ProcessEntry]| {
            if v.is_empty() {
                "(none)".to_string()
            } else {
                v.iter()
                    .map(|p| p.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        };
        let crosses = pubs
            .iter()
            .any(|p| subs.iter().any(|s| host_of(p) != host_of(s)));
        let _ = writeln!(
            out,
            "  {:<24} {} -> {}{}",
            c.path(),
            names(&pubs),
            names(&subs),
            if crosses { "  (crosses hosts)" } else { "" }
        );
    }
    out
}

/// A Mermaid identifier for a process name (letters, digits and `_` only).
fn id(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    format!("p_{s}")
}

/// The graph as a Mermaid flowchart: a subgraph per host, an edge per channel from
/// each publisher to each subscriber, labelled with the channel.
pub fn mermaid(l: &Launch) -> String {
    let mut out = String::from("flowchart LR\n");
    let mut hosts: Vec<&str> = l.processes.iter().map(host_of).collect();
    hosts.sort_unstable();
    hosts.dedup();
    for h in &hosts {
        let _ = writeln!(out, "  subgraph host_{}[\"host {h}\"]", id(h));
        for p in l.processes.iter().filter(|p| host_of(p) == *h) {
            let _ = writeln!(
                out,
                "    {}[\"{} ({})\"]",
                id(&p.name),
                p.name,
                p.role.as_str()
            );
        }
        let _ = writeln!(out, "  end");
    }
    for (c, pubs, subs) in channels(l) {
        for p in &pubs {
            for s in &subs {
                let _ = writeln!(
                    out,
                    "  {} -- \"{}\" --> {}",
                    id(&p.name),
                    c.path(),
                    id(&s.name)
                );
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_run_has_its_four_processes_and_seven_channels() {
        let l = Launch::parse(Launch::DEFAULT_TEXT, "sim.toml").unwrap();
        let t = text(&l);
        assert!(t.contains("  host local:\n    motion (motion)\n"), "{t}");
        assert!(
            t.contains("vision/frames            camera -> locator\n"),
            "{t}"
        );
        assert!(
            t.contains("supervisor/display       supervisor -> camera\n"),
            "{t}"
        );
        assert!(!t.contains("crosses hosts"), "{t}");
        assert_eq!(channels(&l).len(), 7);
        let m = mermaid(&l);
        assert!(m.starts_with("flowchart LR\n"), "{m}");
        assert!(
            m.contains("  p_camera -- \"vision/frames\" --> p_locator\n"),
            "{m}"
        );
        assert_eq!(m.matches(" --> ").count(), 8, "{m}");
    }

    #[test]
    fn the_papers_three_hosts_show_which_channels_cross() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/three-hosts.toml");
        let l = Launch::load(&path).unwrap();
        let t = text(&l);
        assert!(t.contains("host laptop:"), "{t}");
        let line = |c: &str| {
            t.lines()
                .find(|x| x.trim_start().starts_with(c))
                .unwrap()
                .to_string()
        };
        assert!(
            line("vision/measurement").ends_with("(crosses hosts)"),
            "{t}"
        );
        assert!(!line("vision/frames").contains("crosses"), "{t}");
        assert!(
            mermaid(&l).contains("subgraph host_p_crio"),
            "{}",
            mermaid(&l)
        );
    }
}
