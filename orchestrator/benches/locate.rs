//! The generic locator's figures (issue 11), in one run. Run: `cargo bench -p
//! pixelstage --bench locate`.

use pixelstage::locate_eval::{foreign_dir, score_folder, score_synth, summarise, synth_frames};
use pixelstage_interfaces::launch::PatternKind;

fn main() {
    let dir = foreign_dir();
    let rows = score_folder(&dir).expect("foreign frames");
    for p in [PatternKind::Crosshair, PatternKind::Checker] {
        let s = summarise(&rows, p);
        println!("foreign {p:?}: {s:?}");
    }
    for p in [PatternKind::Crosshair, PatternKind::Checker] {
        let mut d: Vec<f64> = rows
            .iter()
            .filter(|r| r.pattern == p)
            .map(|r| r.detect_us)
            .collect();
        let mut f: Vec<f64> = rows
            .iter()
            .filter(|r| r.pattern == p)
            .map(|r| r.fit_us)
            .collect();
        d.sort_by(f64::total_cmp);
        f.sort_by(f64::total_cmp);
        println!(
            "{p:?}: detect median {:.0} us, fit median {:.0} us",
            d[d.len() / 2],
            f[f.len() / 2]
        );
    }
    for r in &rows {
        if r.err.is_none() {
            println!("  {}: {}", r.name, r.status);
        }
    }
    let n: usize = std::env::var("N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(12);
    for p in [PatternKind::Crosshair, PatternKind::Checker] {
        let seed0: u64 = std::env::var("SEED0")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(1000);
        let frames = synth_frames(p, n, seed0, 320, 240);
        let rows = score_synth(&frames);
        let s = summarise(&rows, p);
        println!("synth {p:?}: {s:?}");
        for (r, f) in rows.iter().zip(&frames) {
            println!(
                "  {} {:?} crlb {:.5} err/crlb {:?} chi2 {:.2} psf {:.2}/{:.2} bits {} status {}",
                r.name,
                f.scene.half_len.is_some(),
                r.crlb[0].hypot(r.crlb[1]),
                r.err.map(|e| [e[0] / r.crlb[0], e[1] / r.crlb[1]]),
                r.chi2,
                f.scene.psf_sigma,
                f.scene.psf_radius,
                f.noise.bits,
                r.status
            );
        }
    }
}
