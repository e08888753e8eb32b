//! The example programs as a user runs them. The stages run one by one with a recipe give what
//! the quickstart gives with it: the same recording, datasets, checkpoints, ranking and
//! evaluated episodes, byte for byte (each stage records how it was made in its own
//! `meta.json`, so those are not compared); `capture_goal` takes the camera's view.
//!
//! The test runs the example binaries that `cargo test` builds beside it
//! (`target/<profile>/examples/`).

use std::path::{Path, PathBuf};
use std::process::Command;

/// The quickstart's evaluation as `evaluate` is given it: its safety layer, fewer episodes.
const EVAL: &str = "episodes = 6\n[safety]\nslide_distance_m = 0.4\n";

fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let profile = exe.parent().and_then(Path::parent).unwrap();
    let path = profile.join("examples").join(name);
    assert!(path.exists(), "{} is missing: `cargo test` builds it (or `cargo build --examples`)", path.display());
    path
}

/// Runs the example `name` and returns what it printed on stdout.
fn run(name: &str, args: &[&dyn AsRef<std::ffi::OsStr>]) -> String {
    let out = Command::new(example(name)).args(args.iter().map(|a| a.as_ref())).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "{name} failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    stdout
}

/// Every file under `dir` but the `meta.json`s, by path relative to it, with its bytes.
fn files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut found = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                todo.push(path);
            } else if path.file_name().unwrap() != "meta.json" {
                found.push((path.strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(&path).unwrap()));
            }
        }
    }
    found.sort();
    found
}

fn same_files(a: &Path, b: &Path) {
    let (fa, fb) = (files(a), files(b));
    let names = |f: &[(PathBuf, Vec<u8>)]| f.iter().map(|(p, _)| p.clone()).collect::<Vec<_>>();
    assert_eq!(names(&fa), names(&fb), "{} and {} hold different files", a.display(), b.display());
    for ((path, x), (_, y)) in fa.iter().zip(&fb) {
        assert!(x == y, "{} differs between {} and {}", path.display(), a.display(), b.display());
    }
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn the_stages_one_by_one_give_the_quickstarts_data_checkpoints_and_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let recipe = dir.path().join("recipe.toml");
    std::fs::write(&recipe, minav_tests::SMALL_RECIPE).unwrap();
    let eval = dir.path().join("eval.toml");
    std::fs::write(&eval, EVAL).unwrap();
    let (q, s) = (dir.path().join("quickstart"), dir.path().join("stages"));
    let quickstart_eval = dir.path().join("quickstart-eval.toml");
    std::fs::write(&quickstart_eval, format!("[eval]\n{}", EVAL.replace("[safety]", "[eval.safety]"))).unwrap();
    run("quickstart", &[&"--recipe", &recipe, &"--config", &quickstart_eval, &"--eval-threads", &"2", &"--out", &q]);

    let r: [&dyn AsRef<std::ffi::OsStr>; 2] = [&"--recipe", &recipe];
    let (rec, processed, localized, runs) =
        (s.join("recording"), s.join("processed"), s.join("localized"), s.join("run"));
    let said = run("collect", &[r[0], r[1], &"--camera", &"64x64", &"--out", &rec]);
    // The simulator's collection says how much of the layout's free space it visited.
    let cells = minav_robots::sim::Layout::builtin("simple").unwrap().free_cells().len();
    assert!(said.contains(&format!("free space visited, of {cells} cells: ")), "{said}");
    run("process", &[r[0], r[1], &"--recording", &rec, &"--out", &processed]);
    run("localize", &[r[0], r[1], &"--data", &processed, &"--out", &localized]);
    run("train", &[r[0], r[1], &"--data", &localized, &"--out", &runs]);
    run("select", &[r[0], r[1], &"--data", &localized, &"--run", &runs]);
    let evaluated = s.join("eval");
    run("evaluate", &[r[0], r[1], &"--data", &localized, &"--run", &runs, &"--config", &eval, &"--out", &evaluated]);

    same_files(&q.join("recording"), &rec);
    same_files(&q.join("processed"), &processed);
    same_files(&q.join("localized"), &localized);
    same_files(&q.join("run/checkpoints"), &runs.join("checkpoints"));
    let scores = |run: &Path| {
        let ranking = json(&run.join("ranking.json"));
        ranking["ranking"].as_array().unwrap().iter().map(|c| c["scores"].clone()).collect::<Vec<_>>()
    };
    assert_eq!(scores(&q.join("run")), scores(&runs), "FQE's scores");
    let (a, b) = (json(&q.join("report.json")), json(&evaluated.join("report.json")));
    assert_eq!(a["episodes"].as_array().unwrap().len(), 6);
    let (ea, eb) = (a["episodes"].as_array().unwrap(), b["episodes"].as_array().unwrap());
    for (i, (x, y)) in ea.iter().zip(eb).enumerate() {
        assert!(
            x == y,
            "episode {i} differs: {} after {} steps, against {} after {}",
            x["ending"],
            x["steps"],
            y["ending"],
            y["steps"]
        );
    }
    assert_eq!(ea.len(), eb.len());
    for key in ["success_rate", "false_arrival_rate", "mean_time_s", "stl", "eval"] {
        assert_eq!(a[key], b[key], "report.json {key}");
    }
}

/// `capture_goal` writes each photo at the camera's size with the pose it was taken at, which
/// `navigate` takes as its goal.
#[test]
fn a_captured_goal_is_the_cameras_view_with_its_pose() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("goals");
    run("capture_goal", &[&"--camera", &"24x32", &"--start", &"2.5,1.5,0.5", &"--out", &out]);
    let image = minav_examples::read_image(&out.join("goal-0.png")).unwrap();
    assert_eq!((image.width(), image.height()), (32, 24));
    let about = json(&out.join("goal-0.json"));
    assert_eq!((about["schema"].as_str(), about["robot"].as_str()), (Some("minav.goal"), Some("sim:simple")));
    assert_eq!(about["pose"], serde_json::json!({"x": 2.5, "y": 1.5, "yaw": 0.5}));
    let sim = minav_robots::sim::SimConfig {
        camera: minav_robots::sim::CameraConfig { width: 32, height: 24, ..Default::default() },
        seed: 1,
        ..Default::default()
    };
    let rendered = minav_robots::sim::SimRobot::new(sim).unwrap().render(&minav_core::Pose2::new(2.5, 1.5, 0.5));
    assert!(rendered == image, "the photo is the camera's view at that pose");
}

/// A simulator recording made with drifting odometry: `localize` corrects its poses first (the
/// corrected ones beside the recorded ones, the localized dataset holding them); with
/// `--pose-graph off` the localized dataset holds the poses as recorded.
#[test]
fn localize_corrects_drifting_odometry_before_the_lookup() {
    use ndarray::Array2;
    let dir = tempfile::tempdir().unwrap();
    let recipe = dir.path().join("recipe.toml");
    // Closures from 100 records apart, in a 600-record recording.
    std::fs::write(&recipe, minav_tests::SMALL_RECIPE).unwrap();
    let path = |name: &str| dir.path().join(name);
    let (rec, processed) = (path("recording"), path("processed"));
    let r: [&dyn AsRef<std::ffi::OsStr>; 2] = [&"--recipe", &recipe];
    run("collect", &[r[0], r[1], &"--camera", &"64x64", &"--odometry", &"harsh", &"--out", &rec]);
    run("process", &[r[0], r[1], &"--recording", &rec, &"--out", &processed]);
    run("localize", &[r[0], r[1], &"--data", &processed, &"--out", &path("corrected")]);
    run("localize", &[r[0], r[1], &"--data", &processed, &"--out", &path("raw"), &"--pose-graph", &"off"]);
    let npy = |p: PathBuf| -> Array2<f32> { ndarray_npy::read_npy(p).unwrap() };
    let (recorded, corrected) = (npy(processed.join("poses.npy")), npy(processed.join("poses-corrected.npy")));
    assert!(processed.join("pose-graph.json").exists());
    assert_ne!(recorded, corrected, "the drifting poses were corrected");
    assert_eq!(npy(path("corrected").join("poses.npy")), corrected);
    assert_eq!(npy(path("raw").join("poses.npy")), recorded);
}
