//! `pixelstage paper [--out DIR] [--only NAME]`: the paper's experiments in its
//! own settings, each measured here, with a reproduction report (report.html and
//! report.json): per table or figure, the paper's value, ours, the difference, our
//! plot beside a description of the paper's, the command, and a verdict. Lockstep
//! and in-process simulations only, so the report is the same on every machine.
//!
//! Covered so far: Table 3 (Figs. 27-28) under every definition of rise and
//! settling ([`table3`]), Fig. 13 / Eq. 12 (offline identification of a recorded
//! run, [`crate::identify`]), Figs. 15-22 (the predictive planner and its
//! stability boundary, [`planner`]), Fig. 30 ([`fig30`]), Figs. 31-35 and Fig. 36
//! ([`msp`]). The others are
//! listed in the report as not yet run by this command, with where the project
//! measures them today.

pub mod commands;
pub mod fig30;
pub mod msp;
pub mod planner;
pub mod table3;

use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _, Result};
use serde::Serialize;

/// How close a reproduction came.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The paper's figures within their stated or a 10 % tolerance.
    Reproduced,
    /// The same behaviour, numbers apart (or the paper gives none).
    InKind,
    /// Cannot be reproduced (the reason says why).
    NotReproducible,
    /// Not yet run by `pixelstage paper`.
    NotRunHere,
}

impl Verdict {
    fn text(self) -> &'static str {
        match self {
            Verdict::Reproduced => "reproduced",
            Verdict::InKind => "reproduced in kind",
            Verdict::NotReproducible => "not reproducible",
            Verdict::NotRunHere => "not run by this command yet",
        }
    }
}

/// One table or figure of the paper.
#[derive(Debug, Clone, Serialize)]
pub struct Experiment {
    /// As the paper names it ("Table 3", "Fig. 36").
    pub name: String,
    pub paper: String,
    pub ours: String,
    pub difference: String,
    pub verdict: Verdict,
    pub reason: String,
    /// Our plot.
    pub plot: Option<PathBuf>,
    /// What the paper's plot shows.
    pub described: String,
    pub command: String,
}

/// What one group of experiments measured.
#[derive(Debug, Clone)]
pub struct Section {
    /// The full tables, as markdown.
    pub markdown: String,
    pub json: serde_json::Value,
    pub experiments: Vec<Experiment>,
}

/// `pixelstage paper`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct PaperArgs {
    /// Output folder; default: out/paper.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Only the experiments whose name contains this ("Table 3", "Fig. 36",
    /// "Fig. 13"); default: all.
    #[arg(long)]
    pub only: Option<String>,
}

fn wanted(only: Option<&str>, name: &str) -> bool {
    only.is_none_or(|o| name.to_lowercase().contains(&o.to_lowercase()))
}

/// Fig. 13 / Eq. 12: a PRBS identification run (lockstep, through the full
/// system) identified offline.
fn fig13(dir: &Path) -> Result<Section> {
    let run = dir.join("run");
    let exe = std::env::current_exe().context("the pixelstage executable")?;
    let o = std::process::Command::new(exe)
        .args(["run", "--quiet", "--launch", "identify", "--out"])
        .arg(&run)
        .output()
        .context("start pixelstage run")?;
    if !o.status.success() {
        bail!(
            "the identification run failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let args = crate::identify::IdentifyArgs {
        run_dir: run.clone(),
        axis: "x".into(),
        out: Some(dir.to_path_buf()),
        quantize_nm: None,
    };
    let (res, _) = crate::identify::identify(&args)?;
    let x = res.first().context("no axis identified")?;
    let w = &x.with_integrator;
    let err = w.max_coefficient_error_pct.unwrap_or(f64::NAN);
    let experiment = Experiment {
        name: "Fig. 13 / Eq. 12 (offline identification)".into(),
        paper: "Eq. 12: b = 1.3445e-6, 4.7939e-6, 1.06079e-6; a = -2.6119, 2.23397, -0.622284 (poles 1.01367, 0.95626, 0.64198)".into(),
        ours: format!(
            "b = {:.5e}, {:.5e}, {:.5e}; a = {:.6}, {:.6}, {:.6}; poles {}; kv {:.4} mm/s/V, tau_m {:.2} ms, tau_e {:.3} ms; simulated output fit {:.2} %",
            w.b[0],
            w.b[1],
            w.b[2],
            w.a[0],
            w.a[1],
            w.a[2],
            w.poles
                .iter()
                .map(|p| format!("{:.5}", p[0].hypot(p[1])))
                .collect::<Vec<_>>()
                .join(", "),
            w.kv_mm_s_per_v.unwrap_or(f64::NAN),
            w.tau_mech_ms.unwrap_or(f64::NAN),
            w.tau_elec_ms.unwrap_or(f64::NAN),
            w.simulated_fit_pct
        ),
        difference: {
            use pixelstage_motion::model::{AxisModel, EQ12_DEN};
            let a_at_1 = 1.0 + EQ12_DEN.iter().sum::<f64>();
            let top = AxisModel::eq12_printed()
                .poles()
                .iter()
                .map(|z| z.norm())
                .fold(0.0, f64::max);
            format!(
                "the simulated plant (Eq. 12 corrected) recovered within {err:.3} %; the printed denominator is {a_at_1:.3e} at z = 1 (0 for an integrator), which puts its pole at {top:.5}"
            )
        },
        verdict: Verdict::InKind,
        reason: "the prototype's recorded response is not published, so the identification runs on the simulated plant, which it recovers; the printed pole outside the unit circle is the fourth decimal of a0 (docs/identification.md)".into(),
        plot: Some(dir.join("identify.png")),
        described: "Fig. 13: the prototype's measured output (dotted) and the identified model's simulated output (solid)".into(),
        command: "pixelstage run --launch identify && pixelstage identify out/latest".into(),
    };
    Ok(Section {
        markdown: crate::identify::describe(&res),
        json: serde_json::to_value(&res)?,
        experiments: vec![experiment],
    })
}

/// A bench's results: `section`'s tables printed and written to
/// `root`/results.md, its figures to results.json.
pub fn write_bench(root: &Path, section: &Section) -> Result<()> {
    print!("{}", section.markdown);
    std::fs::write(root.join("results.md"), &section.markdown)?;
    std::fs::write(
        root.join("results.json"),
        serde_json::to_string_pretty(&section.json)?,
    )?;
    Ok(())
}

/// Run the experiments asked for; writes DIR/report.html, report.json and
/// report.md, and returns the experiments and the folder.
pub fn paper(args: &PaperArgs) -> Result<(Vec<Experiment>, PathBuf)> {
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out/paper"));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let only = args.only.as_deref();
    type Runner = fn(&Path) -> Result<Section>;
    let groups: [(&str, &[&str], Runner); 6] = [
        ("table3", &["Table 3", "Figs. 27-28"], table3::run),
        ("fig13", &["Fig. 13", "Eq. 12"], fig13),
        ("fig30", &["Fig. 30"], fig30::run),
        ("msp", &["Figs. 31-35", "Fig. 36"], msp::run),
        ("planner", &["Figs. 15-22"], planner::run),
        ("commands", &["Figs. 25-26"], commands::run),
    ];
    let mut experiments = Vec::new();
    let mut json = serde_json::Map::new();
    let mut md = String::from("# The paper's experiments, reproduced (`pixelstage paper`)\n\n");
    let chosen: Vec<_> = groups
        .iter()
        .filter(|(_, names, _)| names.iter().any(|n| wanted(only, n)))
        .collect();
    for (k, (key, names, run)) in chosen.iter().enumerate() {
        eprintln!("paper: {} of {}: {}", k + 1, chosen.len(), names.join(", "));
        let s = run(&out.join(key)).with_context(|| names.join(", "))?;
        md += &s.markdown;
        md += "\n";
        json.insert((*key).into(), s.json);
        experiments.extend(s.experiments.into_iter().filter(|e| wanted(only, &e.name)));
    }
    // The summary table first (docs/paper.md is this table).
    let mut summary = String::from(
        "| experiment | paper | ours | difference | verdict | command |\n|---|---|---|---|---|---|\n",
    );
    let cell = |t: &str| t.replace('|', "/").replace('\n', " ");
    for e in &experiments {
        summary += &format!(
            "| {} | {} | {} | {} | {} | `{}` |\n",
            cell(&e.name),
            cell(&e.paper),
            cell(&e.ours),
            cell(&e.difference),
            e.verdict.text(),
            cell(&e.command)
        );
    }
    let md = md.replacen("\n\n", &format!("\n\n{summary}\n"), 1);
    if experiments.is_empty() {
        bail!(
            "--only {:?}: no experiment of that name (Table 3, Fig. 13, Figs. 15-22, Figs. 25-26, Fig. 30, Figs. 31-35, Fig. 36)",
            only.unwrap_or("")
        );
    }
    crate::record::write_atomic(&out.join("report.md"), &md)?;
    crate::record::write_atomic(
        &out.join("report.json"),
        &serde_json::to_string_pretty(&serde_json::json!({
            "experiments": experiments,
            "measured": json,
        }))?,
    )?;
    crate::record::write_atomic(&out.join("report.html"), &html(&experiments)?)?;
    Ok((experiments, out))
}

fn html(experiments: &[Experiment]) -> Result<String> {
    use crate::report_html::{data_uri, esc};
    let mut h = String::from(
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>pixelstage: the paper's experiments</title>\
         <style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse}\
         td,th{border:1px solid #ccc;padding:4px 8px;vertical-align:top}img{max-width:100%}\
         .reproduced{color:#070}.in_kind{color:#a60}.not_reproducible,.not_run_here{color:#a00}</style></head><body>\
         <h1>The paper's experiments, reproduced</h1><p>Made by <code>pixelstage paper</code>: lockstep and in-process simulations, the same on every machine.</p>\
         <table><tr><th>experiment</th><th>paper</th><th>ours</th><th>difference</th><th>verdict</th></tr>",
    );
    let class = |v: Verdict| match v {
        Verdict::Reproduced => "reproduced",
        Verdict::InKind => "in_kind",
        Verdict::NotReproducible => "not_reproducible",
        Verdict::NotRunHere => "not_run_here",
    };
    for e in experiments {
        h += &format!(
            "<tr><td><a href=\"#{}\">{}</a></td><td>{}</td><td>{}</td><td>{}</td><td class=\"{}\">{}</td></tr>",
            esc(&e.name).replace(' ', "-"),
            esc(&e.name),
            esc(&e.paper),
            esc(&e.ours),
            esc(&e.difference),
            class(e.verdict),
            e.verdict.text()
        );
    }
    h += "</table>";
    for e in experiments {
        h += &format!(
            "<h2 id=\"{}\">{}</h2><p><b>Verdict:</b> <span class=\"{}\">{}</span>: {}</p><p><b>Command:</b> <code>{}</code></p>",
            esc(&e.name).replace(' ', "-"),
            esc(&e.name),
            class(e.verdict),
            e.verdict.text(),
            esc(&e.reason),
            esc(&e.command)
        );
        if let Some(p) = &e.plot {
            let png = std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?;
            h += &format!(
                "<table><tr><th>ours</th><th>the paper's</th></tr><tr><td><img src=\"{}\" alt=\"{}\"></td><td>{}</td></tr></table>",
                data_uri(&png),
                esc(&e.name),
                esc(&e.described)
            );
        }
    }
    h += "</body></html>\n";
    Ok(h)
}
