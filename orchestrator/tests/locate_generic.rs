//! The generic locator on frames this project's camera model did not render: the
//! foreign set (another renderer, `tests/data/frames-foreign/`), the independent
//! renderer's frames (pillbox and Gaussian PSFs, gradients, vignetting, 8 and 16
//! bits), noise-free frames for the bias, and frames with nothing, too little or
//! too much in them.

use pixelstage::locate_eval::{
    foreign_dir, load_truth, score_folder, score_synth, summarise, synth_frames, Summary,
};
use pixelstage_interfaces::launch::PatternKind;
use pixelstage_interfaces::msg::status;
use pixelstage_vision::locate::frame::Frame;
use pixelstage_vision::locate::locate_generic;
use pixelstage_vision::synth::{self, Noise, Synth};

const PATTERNS: [PatternKind; 2] = [PatternKind::Crosshair, PatternKind::Checker];

fn check(set: &str, s: &Summary, max_ratio: f64) {
    assert_eq!(s.located, s.total, "{set}: {s:?}");
    assert!(
        s.ratio <= max_ratio,
        "{set}: RMS / CRLB {:.3}: {s:?}",
        s.ratio
    );
    // The bound each fit reports, from its own model and noise estimate, against
    // the true one (1.02-1.07 in the locate bench).
    assert!(
        (0.9..=1.12).contains(&s.own_bound_ratio),
        "{set}: own bound / true {:.3}: {s:?}",
        s.own_bound_ratio
    );
}

#[test]
fn every_foreign_frame_is_located_at_the_cramer_rao_bound() {
    let rows = score_folder(&foreign_dir()).expect("the foreign frames and truth.json");
    assert_eq!(rows.len(), 48);
    for r in &rows {
        assert!(r.err.is_some(), "{}: {}", r.name, r.status);
    }
    for p in PATTERNS {
        let s = summarise(&rows, p);
        check(&format!("foreign {p:?}"), &s, 1.2);
        // The fit's own bound for each frame agrees with the truth's to a few %.
        assert!(
            (0.95..1.12).contains(&s.own_bound_ratio),
            "{p:?}: own bound / true bound {:.3}",
            s.own_bound_ratio
        );
    }
    // Rotation too: within 3 x its bound (0.0002-0.0003 deg) on every frame.
    for r in &rows {
        assert!(
            r.theta_err_deg.abs() < 0.002,
            "{}: {}",
            r.name,
            r.theta_err_deg
        );
    }
}

#[test]
fn the_generic_fit_takes_few_passes_on_every_foreign_frame() {
    // Evaluations of the model over its region, a deterministic count: before the
    // fit stopped on the Gauss-Newton step they were 9.4 a frame on average, and a
    // frame whose last step the sums could not resolve took over twenty; with the
    // Gauss-Newton step taken unconfirmed only within sqrt(0.1 tol) and 2e-3 of chi2
    // an entry, 6.9 (6.5 since).
    let dir = foreign_dir();
    let truth = load_truth(&dir).expect("truth.json");
    let mut evals = Vec::new();
    for t in &truth {
        let f = pixelstage_vision::png::read_frame(&dir.join(&t.file)).expect("frame");
        let d = pixelstage_vision::locate::detect::detect(&f, t.pattern).expect("detected");
        let g = pixelstage_vision::locate::generic::fit(&f, &d);
        assert!(g.converged, "{}: {g:?}", t.file);
        assert!(
            g.iterations <= 12,
            "{}: {} evaluations",
            t.file,
            g.iterations
        );
        evals.push(g.iterations as f64);
    }
    let mean = evals.iter().sum::<f64>() / evals.len() as f64;
    assert!(mean <= 6.7, "{mean:.2} evaluations a frame");
}

#[test]
fn frames_of_an_independent_renderer_are_located_at_its_bound() {
    // Seeds apart from the bench's (1000..): frames the bench never reported.
    for p in PATTERNS {
        let frames = synth_frames(p, 12, 7000, 288, 216);
        let rows = score_synth(&frames);
        check(&format!("independent {p:?}"), &summarise(&rows, p), 1.2);
    }
}

/// A clean scene: centre near the middle plus `phase`, rotation `deg`.
fn clean(pattern: PatternKind, phase: (f64, f64), deg: f64, pillbox: bool) -> Synth {
    let s = 256.0;
    Synth {
        pattern,
        width: 320,
        height: 240,
        cx: 160.0 + phase.0,
        cy: 120.0 + phase.1,
        theta: deg.to_radians(),
        line_w: [5.0, 7.0],
        half_len: None,
        dots: None,
        levels: match pattern {
            PatternKind::Crosshair => [20.0 * s, 200.0 * s, 0.0, 0.0, 0.0],
            PatternKind::Checker => [40.0 * s, 210.0 * s, 180.0 * s, 25.0 * s, 0.0],
        },
        // The defocused PSF keeps a little Gaussian: a pure disc's hard rim is
        // aliased on the renderer's 4 x 4 grid (a bias of the renderer's own, which
        // moves with its grid: +1.9e-4 px at 8 x 8, -4.5e-4 at 4 x 4).
        psf_sigma: if pillbox { 0.4 } else { 1.0 },
        psf_radius: if pillbox { 1.6 } else { 0.0 },
        gradient: (0.05, -0.04),
        vignetting: 0.1,
        supersample: 4,
    }
}

#[test]
fn noise_free_frames_have_no_bias_beyond_a_tenth_of_the_bound() {
    // 16-bit, no noise: only rounding to 1/65535 of full scale is left. The bound is
    // that of the same frame with 2 DN (8-bit scale) of read noise.
    let quiet = Noise {
        read_dn: 0.0,
        shot_dn2_per_dn: 0.0,
        bits: 16,
    };
    let noisy = Noise {
        read_dn: 2.0 * 256.0,
        ..quiet
    };
    for p in PATTERNS {
        let angles: &[f64] = match p {
            PatternKind::Crosshair => &[0.0, 7.0, -12.0],
            PatternKind::Checker => &[0.0, 17.0, -30.0],
        };
        for &deg in angles {
            for pillbox in [false, true] {
                // The bound barely moves with the phase: once per angle and PSF.
                let b = synth::crlb(&clean(p, (0.0, 0.0), deg, pillbox), noisy);
                for phase in [(0.0, 0.0), (0.25, 0.5), (0.5, 0.75), (0.75, 0.25)] {
                    let s = clean(p, phase, deg, pillbox);
                    let f = s.expose(&s.ideal(), quiet, 1);
                    let g = locate_generic(&f, p).unwrap_or_else(|e| panic!("{s:?}: {e:?}"));
                    let (bx, by) = ((g.x - s.cx) / b[0], (g.y - s.cy) / b[1]);
                    assert!(
                        bx.abs() < 0.1 && by.abs() < 0.1,
                        "{p:?} {deg} deg phase {phase:?} pillbox {pillbox}: bias ({bx:.3}, {by:.3}) x CRLB"
                    );
                }
            }
        }
    }
}

/// Locate and return the error, px.
fn error_of(s: &Synth, noise: Noise, seed: u64) -> f64 {
    let f = s.expose(&s.ideal(), noise, seed);
    match locate_generic(&f, s.pattern) {
        Ok(g) => (g.x - s.cx).hypot(g.y - s.cy),
        Err(e) => panic!("{s:?}: {e:?}"),
    }
}

#[test]
fn detection_holds_at_the_ends_of_every_range() {
    let noise8 = Noise {
        read_dn: 2.0,
        shot_dn2_per_dn: 0.02,
        bits: 8,
    };
    let base = |p| Synth {
        levels: match p {
            PatternKind::Crosshair => [25.0, 190.0, 0.0, 0.0, 0.0],
            PatternKind::Checker => [50.0, 200.0, 170.0, 30.0, 12.0],
        },
        gradient: (0.0, 0.0),
        vignetting: 0.0,
        ..clean(p, (0.37, 0.61), 0.0, false)
    };
    let mut cases: Vec<(&str, Synth)> = Vec::new();
    let c = PatternKind::Crosshair;
    let k = PatternKind::Checker;
    cases.push((
        "thin line, heavy blur",
        Synth {
            line_w: [2.0, 2.0],
            psf_sigma: 3.0,
            ..base(c)
        },
    ));
    cases.push((
        "wide line, sharp",
        Synth {
            line_w: [15.0, 15.0],
            psf_sigma: 0.5,
            ..base(c)
        },
    ));
    cases.push((
        "dark lines on a bright ground",
        Synth {
            levels: [200.0, 30.0, 0.0, 0.0, 0.0],
            ..base(c)
        },
    ));
    cases.push((
        "finite arms and marks",
        Synth {
            half_len: Some(80.0),
            dots: Some((50.0, 3.0)),
            ..base(c)
        },
    ));
    cases.push((
        "defocus (pillbox 3 px)",
        Synth {
            psf_sigma: 0.0,
            psf_radius: 3.0,
            ..base(c)
        },
    ));
    cases.push((
        "30 % vignetting and a gradient",
        Synth {
            vignetting: 0.3,
            gradient: (0.15, -0.1),
            ..base(c)
        },
    ));
    cases.push((
        "rotated 40 deg",
        Synth {
            theta: 40f64.to_radians(),
            ..base(c)
        },
    ));
    cases.push((
        "checker at 30 deg",
        Synth {
            theta: (-30f64).to_radians(),
            ..base(k)
        },
    ));
    cases.push((
        "checker at 44 deg",
        Synth {
            theta: 44f64.to_radians(),
            ..base(k)
        },
    ));
    cases.push((
        "finite checker on a dark ground",
        Synth {
            half_len: Some(70.0),
            ..base(k)
        },
    ));
    cases.push((
        "checker, heavy blur",
        Synth {
            psf_sigma: 3.0,
            ..base(k)
        },
    ));
    cases.push((
        "checker, defocus and vignetting",
        Synth {
            psf_sigma: 0.0,
            psf_radius: 2.5,
            vignetting: 0.3,
            ..base(k)
        },
    ));
    for (what, s) in &cases {
        let e = error_of(s, noise8, 3);
        assert!(e < 0.03, "{what}: error {e:.4} px");
    }
    // 16 bits, near full scale.
    let s = Synth {
        levels: [1000.0, 64000.0, 0.0, 0.0, 0.0],
        ..base(c)
    };
    let e = error_of(
        &s,
        Noise {
            read_dn: 300.0,
            shot_dn2_per_dn: 2.0,
            bits: 16,
        },
        4,
    );
    assert!(e < 0.01, "16-bit: {e}");
}

fn frame_of(s: &Synth, noise: Noise) -> Frame {
    s.expose(&s.ideal(), noise, 9)
}

#[test]
fn nothing_faint_double_or_tiny_frames_get_their_status_and_reason() {
    let noise = Noise {
        read_dn: 2.0,
        shot_dn2_per_dn: 0.0,
        bits: 8,
    };
    let c = PatternKind::Crosshair;
    // A uniform frame with a gradient: nothing.
    let blank = Synth {
        levels: [60.0, 60.0, 0.0, 0.0, 0.0],
        vignetting: 0.3,
        ..clean(c, (0.0, 0.0), 0.0, false)
    };
    for p in PATTERNS {
        let (st, why) = locate_generic(&frame_of(&blank, noise), p).unwrap_err();
        assert_eq!(st, status::NOT_FOUND, "{p:?}: {why}");
        assert!(why.len() > 10);
    }
    // A crosshair 5 DN above a 2 DN noise: seen, but under 3x the noise.
    let faint = Synth {
        levels: [60.0, 65.0, 0.0, 0.0, 0.0],
        ..clean(c, (0.0, 0.0), 0.0, false)
    };
    let (st, why) = locate_generic(&frame_of(&faint, noise), c).unwrap_err();
    assert_eq!(st, status::LOW_CONTRAST, "{why}");
    assert!(why.contains("contrast"), "{why}");
    // 1.5 DN: below what the binned gradients can see, the frame looks empty.
    let fainter = Synth {
        levels: [60.0, 61.5, 0.0, 0.0, 0.0],
        ..faint.clone()
    };
    let (st, why) = locate_generic(&frame_of(&fainter, noise), c).unwrap_err();
    assert_eq!(st, status::NOT_FOUND, "{why}");
    // A checker asked for in a crosshair's frame: no X-junction there.
    let cross = Synth {
        levels: [20.0, 200.0, 0.0, 0.0, 0.0],
        ..clean(c, (0.3, 0.2), 4.0, false)
    };
    let r = locate_generic(&frame_of(&cross, noise), PatternKind::Checker);
    assert!(r.is_err(), "a crosshair is not a checker: {r:?}");
    // Two crosshairs of equal strength: ambiguous; one much stronger: that one.
    let two = |weak: f64| {
        let a = Synth {
            levels: [20.0, 200.0, 0.0, 0.0, 0.0],
            ..clean(c, (0.0, 0.0), 5.0, false)
        };
        let b = Synth {
            cx: 70.0,
            cy: 60.0,
            theta: (-20f64).to_radians(),
            ..a.clone()
        };
        let (ma, mb) = (a.ideal(), b.ideal());
        let bg = a.ideal().iter().copied().fold(f64::MAX, f64::min);
        let mu: Vec<f64> = ma
            .iter()
            .zip(&mb)
            .map(|(x, y)| x + weak * (y - bg))
            .collect();
        (a.clone(), a.expose(&mu, noise, 5))
    };
    let (_, f) = two(1.0);
    let (st, why) = locate_generic(&f, c).unwrap_err();
    assert_eq!(st, status::AMBIGUOUS, "{why}");
    let (a, f) = two(0.2);
    let g = locate_generic(&f, c).expect("the stronger of two");
    assert!((g.x - a.cx).hypot(g.y - a.cy) < 0.05, "{g:?}");
    // 1 x 1 and 16 x 16 frames, and extremes of 16 bits: a status, no panic.
    for (w, h) in [(1, 1), (16, 16), (1, 500)] {
        let f = Frame::from_u8(&vec![7u8; w * h], w, h, w).unwrap();
        let (st, why) = locate_generic(&f, c).unwrap_err();
        assert_eq!(st, status::NOT_FOUND, "{w}x{h}: {why}");
    }
    for v in [0u16, 65535] {
        let f = Frame::from_u16(vec![v; 200 * 150], 200, 150).unwrap();
        let (st, _) = locate_generic(&f, c).unwrap_err();
        assert_eq!(st, status::NOT_FOUND);
    }
    // Alternating 0 / 65535 pixels: all gradient, no lines.
    let px: Vec<u16> = (0..200 * 150)
        .map(|i| if (i + i / 200) % 2 == 0 { 0 } else { 65535 })
        .collect();
    let f = Frame::from_u16(px, 200, 150).unwrap();
    for p in PATTERNS {
        assert!(locate_generic(&f, p).is_err());
    }
}
