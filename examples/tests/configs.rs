//! The config files in `examples/configs/` load through the stages' own loaders, pass their
//! checks, and say what their headers say (the quickstart's recipes are checked by the
//! quickstart's own tests, where its config type lives).

use std::path::{Path, PathBuf};

use minav_core::loops::{NavigateConfig, Peak, Unstick};
use minav_robots::safety::SafetyConfig;
use minav_robots::sim::eval::EvalConfig;

fn config(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("configs").join(name)
}

fn evaluate_best() -> EvalConfig {
    let cfg: EvalConfig = minav_examples::load_config(Some(&config("evaluate-best.toml"))).unwrap();
    cfg.validate().unwrap();
    cfg
}

#[test]
fn evaluate_best_sets_the_four_behaviours_at_0_93_on_seed_3s_pairs() {
    let cfg = evaluate_best();
    assert_eq!((cfg.seed, cfg.episodes), (3, 200));
    assert_eq!(cfg.live_images, minav_robots::sim::eval::LiveImages::AsTaken, "measured as rendered");
    assert_eq!(cfg.safety.slide_distance_m, 0.4);
    let n = &cfg.navigate;
    assert_eq!(n.reward.delta_done, 0.93);
    assert_eq!(n.turn_to_match.map(|t| t.near), Some(0.7));
    assert_eq!(n.peak, Some(Peak::default()));
    assert_eq!(n.return_to_best.map(|r| r.near), Some(0.7));
    assert_eq!(n.unstick, Some(Unstick::default()));
    // The rest is evaluate's default.
    let defaults = EvalConfig::default();
    assert_eq!((n.max_steps, cfg.success_radius_m, cfg.max_path_m), (300, 0.5, defaults.max_path_m));
}

#[test]
fn navigate_best_is_evaluate_bests_navigate_table() {
    let nav: NavigateConfig = minav_examples::load_config(Some(&config("navigate-best.toml"))).unwrap();
    nav.validate().unwrap();
    assert_eq!(nav, evaluate_best().navigate);
}

#[test]
fn safety_slide_is_evaluate_bests_safety_table() {
    let safety: SafetyConfig = minav_examples::load_config(Some(&config("safety-slide.toml"))).unwrap();
    safety.validate().unwrap();
    assert_eq!(safety.slide_distance_m, 0.4);
    assert_eq!(safety, evaluate_best().safety);
}

/// A file added to `configs/` without a test here (or in the quickstart's) fails this one.
#[test]
fn every_committed_config_is_checked() {
    let mut names: Vec<String> = std::fs::read_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "evaluate-best.toml",
            "evaluate-quickstart.toml",
            "navigate-best.toml",
            "quickstart-1h-td3bc.toml",
            "quickstart-mean-lookup.toml",
            "quickstart-teacher.toml",
            "recipe-8h-localized.toml",
            "recipe-8h.toml",
            "safety-slide.toml"
        ]
    );
}
