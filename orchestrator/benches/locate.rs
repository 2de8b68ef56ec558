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
        let frames = synth_frames(p, n, 1000, 320, 240);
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
