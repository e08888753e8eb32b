//! A run directory read by the stages after training: the FQE ranking kept or fitted, the
//! best checkpoint, and a policy loaded only for the dataset it fits.

use std::ops::ControlFlow;
use std::path::PathBuf;

use minav_core::OfflineAgent;
use minav_rl::run::{Policy, RANKING, best_checkpoint, kept_ranking, rank_run};
use minav_rl::testing_data::line_dataset;
use minav_rl::train::{TrainConfig, train};
use minav_rl::{FqeConfig, Ranked, Ranking, Td3BcConfig};

fn tiny_train() -> TrainConfig {
    TrainConfig {
        steps: 20,
        batch_size: 32,
        checkpoint_every: 10,
        log_every: 10,
        seed: 3,
        agent: Td3BcConfig { hidden: 16, threads: 1, ..Td3BcConfig::default() },
        ..TrainConfig::default()
    }
}

fn tiny_fqe() -> FqeConfig {
    FqeConfig { hidden: 16, steps: 20, batch_size: 32, threads: 1, ..FqeConfig::default() }
}

#[test]
fn a_run_is_ranked_once_and_its_best_policy_loads_for_its_dataset_only() {
    let data = line_dataset(4, 30, 6);
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    // Nothing trained yet: no checkpoints, no ranking, each said with the path.
    let e = rank_run(&data, &run, &tiny_fqe(), None, false, &mut |_, _| {}).unwrap_err().to_string();
    assert!(e.contains("checkpoints"), "{e}");
    let e = format!("{:?}", best_checkpoint(&run).unwrap_err());
    assert!(e.contains("ranking.json") && e.contains("rank its checkpoints"), "{e}");

    train(&data, &run, &tiny_train(), &mut |_| ControlFlow::Continue(())).unwrap();
    let mut calls = Vec::new();
    let first = rank_run(&data, &run, &tiny_fqe(), None, false, &mut |done, total| calls.push((done, total))).unwrap();
    assert!(!first.kept && first.ranking.ranking.len() == 2);
    assert!(!calls.is_empty() && calls.iter().all(|&(d, t)| d <= t && t == 40), "{calls:?}");
    assert!(run.join(RANKING).is_file());
    // The same checkpoints and settings: kept; asked to refit: fitted again, to the same scores.
    let again = rank_run(&data, &run, &tiny_fqe(), None, false, &mut |_, _| panic!("no fit")).unwrap();
    assert!(again.kept && again.ranking == first.ranking);
    let refit = rank_run(&data, &run, &tiny_fqe(), None, true, &mut |_, _| {}).unwrap();
    assert!(!refit.kept && refit.ranking == first.ranking, "FQE is seeded");

    let best = best_checkpoint(&run).unwrap();
    assert_eq!(best, first.ranking.ranking[0].checkpoint);
    let policy = Policy::best_of(&run, &data.meta).unwrap();
    assert_eq!(policy.checkpoint, best);
    assert!(policy.agent.steps() == 10 || policy.agent.steps() == 20);

    // Another dataset (other frames, or another dimension) is refused by name, for ranking
    // and for driving.
    let other = line_dataset(4, 30, 8);
    let e = Policy::load(&best, &other.meta).unwrap_err().to_string();
    assert!(e.contains("dataset.json") && e.contains("d = 6") && e.contains("d = 8"), "{e}");
    let e = rank_run(&other, &run, &tiny_fqe(), None, false, &mut |_, _| {}).unwrap_err().to_string();
    assert!(e.contains("another dataset"), "{e}");

    // A ranking that ranks nothing, or is not a ranking.
    std::fs::write(run.join(RANKING), b"{ not json").unwrap();
    assert!(best_checkpoint(&run).unwrap_err().to_string().contains("ranking.json"));
}

#[test]
fn a_kept_ranking_is_reused_for_the_same_checkpoints_and_settings_only() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ranking.json");
    // Two checkpoint directories per run, the same bytes in both runs.
    let ckpts = |run: &str| -> Vec<PathBuf> {
        [2000u64, 4000]
            .iter()
            .map(|s| {
                let c = dir.path().join(format!("{run}/checkpoints/step-{s:07}"));
                std::fs::create_dir_all(&c).unwrap();
                std::fs::write(c.join("model.safetensors"), s.to_le_bytes()).unwrap();
                c
            })
            .collect()
    };
    let config = FqeConfig::default();
    let ranked = |c: &PathBuf, score| Ranked {
        checkpoint: c.clone(),
        policy_steps: 0,
        score,
        scores: vec![score],
        final_loss: 0.0,
        checkpoint_sha256: Some(minav_core::files::sha256_of_dir(c).unwrap()),
    };
    let old = ckpts("old");
    let ranking = Ranking {
        schema: "minav.ranking".into(),
        config,
        privileged_critic: false,
        ranking: vec![ranked(&old[1], 0.5), ranked(&old[0], 0.4)],
    };
    // Nothing there yet, or not a ranking: fit.
    assert!(kept_ranking(&path, &old, &config, false).unwrap().is_none());
    std::fs::write(&path, "{").unwrap();
    assert!(kept_ranking(&path, &old, &config, false).unwrap().is_none());
    minav_core::files::write_json(&path, &ranking).unwrap();
    assert_eq!(kept_ranking(&path, &old, &config, false).unwrap().as_ref(), Some(&ranking));
    // Other settings, another critic, another set of checkpoints: fit again.
    let other = FqeConfig { steps: config.steps + 1, ..config };
    assert!(kept_ranking(&path, &old, &other, false).unwrap().is_none());
    assert!(kept_ranking(&path, &old, &config, true).unwrap().is_none());
    assert!(kept_ranking(&path, &old[..1], &config, false).unwrap().is_none());
    // A moved run: the same ranking at the new paths, written back.
    let new = ckpts("new");
    let moved = kept_ranking(&path, &new, &config, false).unwrap().unwrap();
    assert_eq!(moved.ranking.iter().map(|r| &r.checkpoint).collect::<Vec<_>>(), [&new[1], &new[0]]);
    assert_eq!(moved.ranking.iter().map(|r| r.score).collect::<Vec<_>>(), [0.5, 0.4]);
    let on_disk: Ranking = minav_core::files::read_json(&path).unwrap();
    assert_eq!(on_disk, moved);
    // A checkpoint rewritten under its name, or a ranking that kept no contents: fit again.
    std::fs::write(new[0].join("model.safetensors"), b"other").unwrap();
    assert!(kept_ranking(&path, &new, &config, false).unwrap().is_none());
    let mut unkept = ranking.clone();
    unkept.ranking[0].checkpoint_sha256 = None;
    minav_core::files::write_json(&path, &unkept).unwrap();
    assert!(kept_ranking(&path, &old, &config, false).unwrap().is_none());
}
