use pixelstage_interfaces::launch::PatternKind;
use pixelstage_vision::locate::locate_generic;
use pixelstage_vision::synth::random_scene;
fn main() {
    let n: u64 = std::env::args()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or(100);
    let (w, h): (usize, usize) = (640, 480);
    for p in [PatternKind::Crosshair, PatternKind::Checker] {
        let mut bad = 0;
        let mut worst: f64 = 0.0;
        for seed in 0..n {
            let (mut s, noise) = random_scene(p, w, h, 50_000 + seed);
            if std::env::var("WIDE").is_ok() {
                s.theta = ((seed as f64 * 7.3) % 90.0 - 45.0).to_radians();
                if seed % 3 == 0 {
                    s.line_w = [2.0, 2.0];
                    s.psf_sigma = 3.0;
                    s.psf_radius = 0.0;
                }
                if seed % 3 == 1 {
                    s.line_w = [15.0, 15.0];
                    s.psf_sigma = 0.5;
                    s.psf_radius = 0.0;
                }
                s.vignetting = 0.3;
            }
            let mu = s.ideal();
            let f = s.expose(&mu, noise, seed);
            match locate_generic(&f, p) {
                Ok(g) => {
                    let e = (g.x - s.cx).hypot(g.y - s.cy);
                    worst = worst.max(e);
                    if e > 0.05 {
                        bad += 1;
                        println!(
                            "{p:?} seed {seed}: err {e:.4} chi2 {:.2} {:?}",
                            g.chi2_per_px, s
                        );
                    }
                }
                Err((st, why)) => {
                    bad += 1;
                    println!("{p:?} seed {seed}: status {st} {why} {:?}", s);
                }
            }
        }
        println!("{p:?}: {bad} bad of {n}, worst ok error {worst:.4} px");
    }
}
