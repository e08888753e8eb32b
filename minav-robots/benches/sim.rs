//! Bench binary: rendered frames per second at 224 x 224 and 96 x 96, LiDAR scans per second
//! and physics steps per second, on one thread. Prints one JSON line per measurement (the median
//! of 7 runs). `cargo bench -p minav-robots --bench sim`.

use std::time::Instant;

use minav_core::{Action, Pose2, RgbImage, Robot};
use minav_robots::sim::{CameraConfig, SimConfig, SimRobot};
use rand::SeedableRng;

fn median_rate(mut f: impl FnMut() -> usize) -> (f64, f64, f64) {
    f();
    let mut rates: Vec<f64> = (0..7)
        .map(|_| {
            let t = Instant::now();
            let n = f();
            n as f64 / t.elapsed().as_secs_f64()
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    (rates[3], rates[0], rates[6])
}

fn main() {
    for layout in ["simple", "complex"] {
        for size in [224u32, 96] {
            let cfg = SimConfig {
                layout: layout.into(),
                camera: CameraConfig { width: size, height: size, ..Default::default() },
                ..Default::default()
            };
            let sim = SimRobot::new(cfg).expect("valid sim");
            let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(1);
            let poses: Vec<Pose2> = (0..256).map(|_| sim.random_free_pose(&mut rng, 0.0)).collect();
            let mut img = RgbImage::filled(size, size, [0, 0, 0]).expect("size");
            let (med, lo, hi) = median_rate(|| {
                for p in &poses {
                    sim.render_into(p, &mut img);
                }
                poses.len()
            });
            println!(
                "{{\"what\":\"render\",\"layout\":\"{layout}\",\"size\":{size},\"per_s\":{med:.0},\"min\":{lo:.0},\"max\":{hi:.0}}}"
            );
        }
        let mut sim = SimRobot::new(SimConfig { layout: layout.into(), ..Default::default() }).expect("valid sim");
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(2);
        let poses: Vec<Pose2> = (0..256).map(|_| sim.random_free_pose(&mut rng, 0.0)).collect();
        let (med, lo, hi) = median_rate(|| {
            for p in &poses {
                std::hint::black_box(sim.scan_at(p));
            }
            poses.len()
        });
        println!(
            "{{\"what\":\"lidar\",\"layout\":\"{layout}\",\"rays\":180,\"per_s\":{med:.0},\"min\":{lo:.0},\"max\":{hi:.0}}}"
        );
        sim.command(Action::new(0.8, 0.3, 0.5).expect("valid")).expect("command");
        let (med, lo, hi) = median_rate(|| {
            let t = sim.now_s();
            sim.wait_until(t + 200.0).expect("step");
            10_000
        });
        println!(
            "{{\"what\":\"physics_steps\",\"layout\":\"{layout}\",\"per_s\":{med:.0},\"min\":{lo:.0},\"max\":{hi:.0}}}"
        );
    }
}
