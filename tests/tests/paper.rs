//! `pixelstage paper` (issue 17 items 1 and 2): the paper's experiments in its own
//! settings and the reproduction report; the predictive planner against the
//! paper's held display, on the servo its stability condition picks.

mod common;

use common::*;

#[test]
fn paper_writes_a_reproduction_report_with_a_verdict_per_experiment() {
    let _g = serial();
    let dir = scratch("paper");
    let out = dir.join("all");
    let o = pixelstage()
        .args(["paper", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let ex = j["experiments"].as_array().unwrap();
    let names: Vec<&str> = ex.iter().map(|e| e["name"].as_str().unwrap()).collect();
    for n in [
        "Table 3",
        "Fig. 13",
        "Figs. 31-35",
        "Fig. 36",
        "Figs. 15-22",
        "Figs. 25-26",
    ] {
        assert!(names.iter().any(|x| x.starts_with(n)), "{n}: {names:?}");
    }
    for e in ex {
        let v = e["verdict"].as_str().unwrap();
        assert!(
            ["reproduced", "in_kind", "not_reproducible", "not_run_here"].contains(&v),
            "{e}"
        );
        assert!(!e["reason"].as_str().unwrap().is_empty(), "{e}");
    }
    // The measured figures behind them: Table 3's closest definition and the
    // identification of Eq. 12.
    let t3 = &ex[0];
    assert!(t3["difference"].as_str().unwrap().contains("worst"), "{t3}");
    let worst = j["measured"]["table3"]["definitions"][0]["worst_pct"]
        .as_f64()
        .unwrap();
    assert!(worst > 0.0 && worst < 20.0, "{worst}");
    assert_eq!(
        t3["verdict"],
        if worst <= 10.0 {
            "reproduced"
        } else {
            "in_kind"
        }
    );
    let id = &j["measured"]["fig13"][0]["with_integrator"];
    assert!(
        id["max_coefficient_error_pct"].as_f64().unwrap() < 1.0,
        "{id}"
    );
    // Figs. 15-22: the smooth planner at least 10x better than the held display at
    // both delays, stable there, on a servo the condition chose; the project's PI
    // too slow for it (the planner diverges on it); the swept stability agrees
    // with the analytic prediction in nearly every run.
    let pl = &j["measured"]["planner"];
    for r in pl["held_over_smooth"].as_array().unwrap() {
        assert!(r.as_f64().unwrap() >= 10.0, "{pl}");
    }
    let table = pl["table"].as_array().unwrap();
    let smooth = table
        .iter()
        .find(|r| r["setting"].as_str().unwrap().contains("smooth"))
        .unwrap();
    for e in smooth["errors"].as_array().unwrap() {
        assert!(e["at_rest_rms_um"].as_f64().unwrap() < 5.0, "{e}");
    }
    let sweep = pl["sweep"].as_array().unwrap();
    let agree = sweep
        .iter()
        .flat_map(|r| [&r["smooth"], &r["instantaneous"], &r["consistent"]])
        .filter(|c| c["stable"] == c["predicted_stable"])
        .count();
    assert!(
        agree * 10 >= sweep.len() * 3 * 9,
        "{agree} of {}",
        3 * sweep.len()
    );
    for r in sweep {
        if r["servo"].as_str().unwrap().starts_with("PI") {
            assert_eq!(r["smooth"]["stable"], false, "{r}");
        } else {
            // The sign-consistent reading on every Smith predictor, as the
            // analysis has it (stable for any servo that converges).
            assert_eq!(r["consistent"]["stable"], true, "{r}");
        }
    }
    // The sign-consistent reading stable on the chosen servo at both delays.
    let consistent = table
        .iter()
        .find(|r| r["setting"].as_str().unwrap().contains("sign-consistent"))
        .unwrap();
    for e in consistent["errors"].as_array().unwrap() {
        assert!(e["at_rest_rms_um"].as_f64().unwrap() < 5.0, "{e}");
    }

    // Figs. 25-26 on Table 1's one-stripe line: every code reads 2 um commands at
    // 2 um per command within 1 % on both axes, R^2 above 0.999 from single frames
    // and 0.9999 from the mean of ten; the paper's bases, which cannot make 2 um
    // steps by mixing their states along the line, fall far short of that.
    let cmds = j["measured"]["commands"].as_array().unwrap();
    let one_stripe = |basis: &str| {
        cmds.iter()
            .find(|r| r["line_stripes"] == 1 && r["basis"] == basis)
            .unwrap()
    };
    let full = one_stripe("full");
    for a in 0..2 {
        let slope = full["single"][a][0].as_f64().unwrap();
        assert!((slope - 2.0).abs() < 0.02, "{full}");
        assert!(full["single"][a][1].as_f64().unwrap() > 0.999, "{full}");
        assert!(
            full["mean_of_10"][a][1].as_f64().unwrap() > 0.9999,
            "{full}"
        );
    }
    let paper = one_stripe("paper");
    assert!(paper["single"][1][1].as_f64().unwrap() < full["single"][1][1].as_f64().unwrap());

    // One self-contained page, a plot per experiment run.
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert_eq!(html.matches("src=\"data:image/png;base64,").count(), 8);
    assert!(!html.contains("not run by this command yet"));

    // --only: that experiment alone.
    let one = dir.join("one");
    let o = pixelstage()
        .args(["paper", "--only", "table 3", "--out"])
        .arg(&one)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(one.join("report.json")).unwrap()).unwrap();
    assert_eq!(j["experiments"].as_array().unwrap().len(), 1);
    assert!(!one.join("fig13").exists());
    let o = pixelstage()
        .args(["paper", "--only", "Fig. 99", "--out"])
        .arg(dir.join("none"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no experiment of that name"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
