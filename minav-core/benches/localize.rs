//! Bench binary: the time to look one view up in a map (`minav_core::localize`): a
//! `Localizer`'s lookup (one pass over the map per query, its norms computed once) averaging
//! `--k` neighbours, the same reading its pose off a linear fit over `--k-linear` neighbours
//! (the default `LocalizeConfig`), and the two
//! free functions `nearest_indices` (the same pass, norms computed per call) and
//! `nearest_indices_batched` (a matrix product), side by side on the same map and queries in
//! one run; a stream of views along a path looked up one by one with `locate` and with
//! `locate_next` (which remembers the lookups before: the same estimates); and the JPEG round
//! trip a live view goes through first (`JpegRoundTrip` at quality
//! 90) on images of 64x64 and 224x224.
//!
//! Prints one JSON line per (map size, way, batch): the median of 7 timed runs, in
//! milliseconds per query. `cargo bench -p minav-core --bench localize -- --dim 64 --k 5 --k-linear 64`
//! (maps of 18,000 and 144,000 frames: the quickstart's hour and the recipe's 8 h).

use std::time::Instant;

use minav_core::localize::{Localizer, LookupMemory, PoseFit, nearest_indices, nearest_indices_batched};
use ndarray::Array2;
use rand::{RngExt, SeedableRng};

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn main() {
    let dim = arg("--dim", 64);
    let k = arg("--k", 5);
    let k_linear = arg("--k-linear", 64);
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(1);
    for frames in [18_000usize, 144_000] {
        let map = Array2::from_shape_fn((frames, dim), |_| rng.random_range(-1.0f32..1.0));
        let poses = Array2::from_shape_fn((frames, 3), |_| rng.random_range(-1.0f32..1.0));
        let localizer = Localizer::new(map.clone(), poses.view(), k).expect("a valid map");
        let linear = Localizer::new(map.clone(), poses.view(), k_linear)
            .and_then(|l| l.with_fit(PoseFit::Linear, 0.01))
            .expect("a valid map");
        for batch in [1usize, 256] {
            let queries = Array2::from_shape_fn((batch, dim), |_| rng.random_range(-1.0f32..1.0));
            let mut first: Option<Vec<Vec<usize>>> = None;
            for way in ["localizer", "linear", "pass", "product"] {
                let run = || match way {
                    "localizer" | "linear" => {
                        let l = if way == "linear" { &linear } else { &localizer };
                        std::hint::black_box(l.locate(queries.view()).expect("valid queries"));
                        Vec::new()
                    }
                    "pass" => nearest_indices(map.view(), queries.view(), k, |_, _| false),
                    _ => nearest_indices_batched(map.view(), queries.view(), k, |_, _| false),
                };
                let got = run();
                // Random maps have no near ties: the two free functions must agree.
                if !matches!(way, "localizer" | "linear") {
                    assert_eq!(first.get_or_insert_with(|| got.clone()), &got, "the two ways disagree");
                }
                let reps = (200_000 / frames / batch).max(1);
                let mut ms = Vec::new();
                for _ in 0..7 {
                    let t = Instant::now();
                    for _ in 0..reps {
                        std::hint::black_box(run());
                    }
                    ms.push(t.elapsed().as_secs_f64() * 1e3 / (reps * batch) as f64);
                }
                ms.sort_by(f64::total_cmp);
                println!(
                    "{{\"frames\":{frames},\"dim\":{dim},\"k\":{},\"batch\":{batch},\"way\":\"{way}\",\"ms_per_query\":{:.4},\"min\":{:.4},\"max\":{:.4}}}",
                    if way == "linear" { k_linear } else { k },
                    ms[3],
                    ms[0],
                    ms[6]
                );
            }
        }
    }
    // A robot's views one step apart: a map of frames along a winding path through the
    // feature space (noisy), and 1,000 views along it between the frames (noisy too), looked
    // up one by one. Random maps, as above, have no such structure for a memory to use.
    let frames = 72_000;
    let path = |t: f32, j: usize| (t * (0.5 + 0.173 * j as f32)).sin() * 2.0 + (t * 0.031 * (j + 3) as f32).cos();
    let map = Array2::from_shape_fn((frames, dim), |(i, j)| path(i as f32 * 0.01, j) + rng.random_range(-0.3f32..0.3));
    let poses = Array2::from_shape_fn((frames, 3), |_| rng.random_range(-1.0f32..1.0));
    let linear = Localizer::new(map, poses.view(), k_linear)
        .and_then(|l| l.with_fit(PoseFit::Linear, 0.01))
        .expect("a valid map");
    let views: Vec<Vec<f32>> = (0..1000)
        .map(|s| (0..dim).map(|j| path(100.0 + s as f32 * 0.0137, j) + rng.random_range(-0.3f32..0.3)).collect())
        .collect();
    let want: Vec<_> = views
        .iter()
        .map(|v| linear.locate(ndarray::ArrayView2::from_shape((1, v.len()), v).expect("one row")).expect("valid")[0])
        .collect();
    let mut memory = LookupMemory::default();
    for (v, w) in views.iter().zip(&want) {
        assert_eq!(&linear.locate_next(v, &mut memory).expect("valid"), w, "locate_next gives locate's estimates");
    }
    let (full, pruned) = memory.lookups();
    for way in ["locate", "locate_next"] {
        let mut ms = Vec::new();
        for _ in 0..7 {
            let mut memory = LookupMemory::default();
            let t = Instant::now();
            for v in &views {
                let p = match way {
                    "locate" => linear
                        .locate(ndarray::ArrayView2::from_shape((1, v.len()), v).expect("one row"))
                        .expect("valid")[0],
                    _ => linear.locate_next(v, &mut memory).expect("valid"),
                };
                std::hint::black_box(p);
            }
            ms.push(t.elapsed().as_secs_f64() * 1e3 / views.len() as f64);
        }
        ms.sort_by(f64::total_cmp);
        println!(
            "{{\"frames\":{frames},\"dim\":{dim},\"k\":{k_linear},\"stream\":{},\"way\":\"{way}\",\"over_the_whole_map\":{full},\"over_part\":{pruned},\"ms_per_query\":{:.4},\"min\":{:.4},\"max\":{:.4}}}",
            views.len(),
            ms[3],
            ms[0],
            ms[6]
        );
    }
    // What a live view adds to its lookup when it goes through the recording's codec first
    // (`JpegRoundTrip`, quality 90): one JPEG encode and decode.
    for side in [64u32, 224] {
        let bytes: Vec<u8> = (0..side * side * 3).map(|_| rng.random_range(0..=255u8)).collect();
        let image = minav_core::RgbImage::new(side, side, bytes).expect("a valid image");
        let reps = (2_000_000 / (side * side) as usize).max(1);
        let mut ms = Vec::new();
        for _ in 0..7 {
            let t = Instant::now();
            for _ in 0..reps {
                let jpeg = image.to_jpeg(90).expect("encodes");
                std::hint::black_box(minav_core::RgbImage::from_jpeg(&jpeg).expect("decodes"));
            }
            ms.push(t.elapsed().as_secs_f64() * 1e3 / reps as f64);
        }
        ms.sort_by(f64::total_cmp);
        println!(
            "{{\"image\":\"{side}x{side}\",\"way\":\"jpeg-90-round-trip\",\"ms_per_image\":{:.4},\"min\":{:.4},\"max\":{:.4}}}",
            ms[3], ms[0], ms[6]
        );
    }
}
