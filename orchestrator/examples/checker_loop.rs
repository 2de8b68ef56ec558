use pixelstage_interfaces::launch::{Launch, PatternKind};
use pixelstage_vision::locate::fit::{refine_multistart, Model};
use pixelstage_vision::locate::frame::Frame;
use pixelstage_vision::locate::{locate_generic, ImageView, TargetLocator};
use pixelstage_vision::render::{Camera, Pose, Renderer};
use pixelstage_vision::scene::Scene;
fn main() {
    let mut l = Launch::parse(Launch::DEFAULT_TEXT, "sim").unwrap();
    l.display.pattern = PatternKind::Checker;
    let cam = Camera::from_launch(&l);
    let scene = Scene::from_launch(&l);
    let mut r = Renderer::new(cam);
    let mut model = Model::default();
    let (mut ep, mut ed, mut eg) = (vec![], vec![], vec![]);
    for i in 0..40 {
        let dx = i as f64 * 37.3 - 700.0; // display command, um
        let dy = i as f64 * -23.9 + 400.0;
        // stage so that the displayed corner sits near the principal point plus a bit
        let world = (3.1 * (i as f64).sin(), 2.7 * (i as f64).cos());
        let pose = Pose::placing((dx, dy), world, 0.0);
        let em = scene.emission(dx, dy);
        let img = r.render_vec(&em, &[pose], 100 + i);
        let (tu, tv) = cam.project(world.0, world.1);
        let view = ImageView::new(&img, cam.width, cam.height, cam.width).unwrap();
        let f = TargetLocator::new(PatternKind::Checker).locate(&view);
        if f.ok() {
            ep.push((f.x_px - tu).hypot(f.y_px - tv));
        }
        let (wx, wy) = cam.unproject(f.x_px, f.y_px);
        if f.ok() {
            let init = Pose {
                x_um: wx - dx,
                y_um: wy - dy,
                theta_rad: 0.0,
            };
            let rr = refine_multistart(&cam, &em, &view, init, &mut model);
            let (u, v) = cam.project(rr.pose.x_um + dx, rr.pose.y_um + dy);
            ed.push((u - tu).hypot(v - tv));
        }
        let fr = Frame::from_u8(&img, cam.width, cam.height, cam.width).unwrap();
        match pixelstage_vision::locate::detect::detect(&fr, PatternKind::Checker) {
            Ok(d) => {
                let e = (d.x - tu).hypot(d.y - tv);
                let (wx, wy) = cam.unproject(d.x, d.y);
                let init = Pose {
                    x_um: wx - dx,
                    y_um: wy - dy,
                    theta_rad: 0.0,
                };
                let rr = pixelstage_vision::locate::fit::refine(&cam, &em, &view, init, &mut model);
                let (u, v) = cam.project(rr.pose.x_um + dx, rr.pose.y_um + dy);
                println!(
                    "detect err {e:.3} px; display fit from it: err {:.5} chi2 {:.2}",
                    (u - tu).hypot(v - tv),
                    rr.chi2_per_px
                );
            }
            Err(e) => println!("detect {i}: {e:?}"),
        }
        match locate_generic(&fr, PatternKind::Checker) {
            Ok(g) => eg.push((g.x - tu).hypot(g.y - tv)),
            Err(_) => {}
        }
    }
    let st = |v: &Vec<f64>| {
        (
            v.len(),
            (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt(),
            v.iter().cloned().fold(0.0, f64::max),
        )
    };
    println!(
        "paper {:?}\ndisplay {:?}\ngeneric {:?}  (n, rms px, max px); 1 px = 22.4 um",
        st(&ep),
        st(&ed),
        st(&eg)
    );
}
