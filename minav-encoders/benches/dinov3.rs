//! Bench binary: DINOv3 images per second at 224 x 224 (ViT-S/16 by default, `--large` for
//! ViT-L/16) on random weights, through the whole `Encoder::encode` path (preprocessing of
//! 640 x 480 frames included) and through the model alone. One JSON line per batch size,
//! median of the timed runs, with this process's CPU time over wall time so a shared machine
//! shows. `cargo bench -p minav-encoders --bench dinov3 -- [--large] [--batches 1,16] [--runs 5]
//! [--device cpu|burn-cpu|wgpu|cuda] [--dir MODEL_DIR]`; `--dir` loads a checkpoint directory
//! (bench/compare.sh passes PyTorch's random model) instead of drawing random weights here.
//!
//! `-- --memory N` instead writes an N-frame recording (160 x 120 JPEG frames), turns it into a
//! processed dataset with `process_recording` and the `tiny` fixture model at 224 x 224, and
//! prints the process's peak memory; run it for 3,600 and 36,000 frames to see it stay flat.

use std::collections::BTreeMap;
use std::time::Instant;

use minav_core::{Encoder, RgbImage};
use minav_encoders::dinov3::{Dinov3Config, HostTensor, expected_tensors};
use minav_encoders::{Dinov3Encoder, Dinov3Options};
use rand::{RngExt, SeedableRng};

fn arg<'a>(args: &'a [String], name: &str) -> Option<&'a str> {
    args.iter().position(|x| x == name).and_then(|i| args.get(i + 1)).map(String::as_str)
}

fn cpu_seconds() -> f64 {
    // utime + stime of this process, in clock ticks (100 Hz on Linux).
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let fields: Vec<&str> = stat.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
    (ticks(11) + ticks(12)) / 100.0
}

fn random_tensors(config: &Dinov3Config, seed: u64) -> BTreeMap<String, HostTensor> {
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(seed);
    expected_tensors(config)
        .into_iter()
        .map(|(key, shape, _)| {
            let n: usize = shape.iter().product();
            let fan_in = shape.get(1..).map_or(1, |s| s.iter().product::<usize>().max(1)) as f32;
            let scale = if key.ends_with("weight") && shape.len() > 1 { fan_in.sqrt().recip() } else { 0.1 };
            let data = (0..n).map(|_| (rng.random::<f32>() * 2.0 - 1.0) * scale * 1.7).collect();
            (key, HostTensor { shape, data })
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Peak resident memory of this process, MiB (Linux `VmHWM`).
fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn memory(frames: u32) {
    use minav_core::recording::{EpisodeEnd, Frame, Record, RecordingMeta, RecordingWriter};
    use minav_core::{Action, GoalFilterConfig, PixelGoalFilter, VelocityLimits};
    let dir = std::env::temp_dir().join(format!("minav-encode-memory-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (rec, out) = (dir.join("rec"), dir.join("processed"));
    let meta = RecordingMeta::new("bench", "none", 10.0, VelocityLimits::default());
    let mut w = RecordingWriter::create(&rec, &meta).expect("recording");
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(2);
    let episode_len = 1800;
    for i in 0..frames {
        let image = RgbImage::new(160, 120, (0..160 * 120 * 3).map(|_| rng.random::<u8>()).collect()).expect("frame");
        let end =
            if (i + 1) % episode_len == 0 || i + 1 == frames { EpisodeEnd::Truncated } else { EpisodeEnd::Continues };
        let a = Action::new(0.1, 0.0, 0.0).expect("action");
        w.append(&Record {
            timestamp_s: f64::from(i) * 0.1,
            episode: i / episode_len,
            step: i % episode_len,
            commanded: a,
            executed: a,
            pose: None,
            nearest_obstacle_m: None,
            measured: None,
            frame_captured_s: None,
            true_pose: None,
            end,
            frame: Frame::jpeg(&image, 90).expect("jpeg"),
        })
        .expect("append");
    }
    w.finish().expect("finish");
    let after_write = peak_rss_mib();
    let tiny = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/dinov3/tiny");
    let mut enc = Dinov3Encoder::from_dir(&tiny, Dinov3Options::default()).expect("tiny model");
    let filter = PixelGoalFilter::new(GoalFilterConfig::default()).expect("filter");
    let t0 = Instant::now();
    let ds = minav_core::process::process_recording(
        &rec,
        &mut enc,
        &filter,
        &out,
        &minav_core::process::ProcessConfig::default(),
        serde_json::Value::Null,
        &mut |_| std::ops::ControlFlow::Continue(()),
    )
    .expect("process")
    .dataset;
    println!(
        "{{\"what\":\"encode_memory\",\"frames\":{},\"dim\":{},\"encode_s\":{:.1},\"peak_rss_mib_after_write\":{after_write:.0},\"peak_rss_mib\":{:.0}}}",
        ds.len(),
        ds.dim(),
        t0.elapsed().as_secs_f64(),
        peak_rss_mib()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(n) = arg(&args, "--memory") {
        memory(n.parse().expect("--memory FRAMES"));
        return;
    }
    let large = args.iter().any(|a| a == "--large");
    let runs: usize = arg(&args, "--runs").and_then(|v| v.parse().ok()).unwrap_or(5);
    let default_batches = if large { "1,8" } else { "1,16" };
    let device: minav_encoders::ComputeDevice = arg(&args, "--device").unwrap_or("cpu").parse().expect("--device");
    let dir = arg(&args, "--dir").map(std::path::PathBuf::from);
    let batches: Vec<usize> =
        arg(&args, "--batches").unwrap_or(default_batches).split(',').filter_map(|b| b.parse().ok()).collect();
    let (name, config) =
        if large { ("vitl16", Dinov3Config::vit_large()) } else { ("vits16", Dinov3Config::vit_small()) };
    let max_batch = batches.iter().copied().max().unwrap_or(1);
    let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(1);
    let frames: Vec<RgbImage> = (0..max_batch)
        .map(|_| RgbImage::new(640, 480, (0..640 * 480 * 3).map(|_| rng.random::<u8>()).collect()).expect("frame"))
        .collect();
    for &batch in &batches {
        let options = Dinov3Options { batch_size: batch, device, ..Dinov3Options::default() };
        // A checkpoint directory loads the way a user's does (`from_dir`), so the peak memory
        // reported is that path's.
        let mut enc = match &dir {
            Some(dir) => Dinov3Encoder::from_dir(dir, options).expect("model"),
            None => Dinov3Encoder::from_tensors(config.clone(), random_tensors(&config, 0), "random".into(), options)
                .expect("model"),
        };
        let images = &frames[..batch];
        enc.encode(images).expect("warm-up");
        let (mut times, mut cpu) = (Vec::new(), Vec::new());
        for _ in 0..runs {
            let (t0, c0) = (Instant::now(), cpu_seconds());
            std::hint::black_box(enc.encode(images).expect("encode"));
            let dt = t0.elapsed().as_secs_f64();
            times.push(dt);
            cpu.push((cpu_seconds() - c0) / dt);
        }
        let t = median(times);
        println!(
            "{{\"impl\":\"minav-{device}\",\"model\":\"{name}\",\"batch\":{batch},\"runs\":{runs},\"s_per_batch\":{t:.4},\"img_per_s\":{:.2},\"cpu_per_wall\":{:.2},\"peak_rss_mib\":{:.0}}}",
            batch as f64 / t,
            median(cpu),
            peak_rss_mib()
        );
    }
}
