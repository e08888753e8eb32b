//! The hindsight sampler's mixture, offsets and validity rules, and batch assembly's stacks.

use minav_core::testing::check_goal_sampler;
use minav_core::{DatasetIndex, GoalRole, GoalSampler, RewardConfig};
use minav_rl::sampler::geometric;
use minav_rl::testing_data::line_dataset;
use minav_rl::{BatchSampler, FutureOffset, GoalMixture, HindsightConfig, HindsightGoalSampler};
use proptest::prelude::*;
use rand::SeedableRng;

fn rng(seed: u64) -> rand::rngs::ChaCha8Rng {
    rand::rngs::ChaCha8Rng::seed_from_u64(seed)
}

#[test]
fn passes_the_conformance_kit() {
    let s = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let mut mask = vec![true; 300];
    for i in (0..300).step_by(7) {
        mask[i] = false;
    }
    let idx = DatasetIndex::new(300, vec![0, 100, 180], mask).unwrap();
    check_goal_sampler(&s, &idx, 2000).unwrap();
}

/// 40,000 draws: each strategy's share within 0.01 of its probability (about 4 standard errors),
/// and the mean future offset within 2% of its expectation.
#[test]
fn mixture_proportions_and_mean_offset_match_the_config() {
    let cfg = HindsightConfig {
        critic: GoalMixture { current: 0.2, future: 0.5, random: 0.3, offset: FutureOffset::Geometric },
        gamma: 0.95,
        ..HindsightConfig::default()
    };
    let s = HindsightGoalSampler::new(cfg).unwrap();
    // Episode 0 is frames 0..1000; a million more frames make random goals (almost) never land
    // in it, so every goal's strategy can be told from where it lands.
    let (len0, n) = (1000, 1_001_000);
    let idx = DatasetIndex::all_valid(n, vec![0, len0]).unwrap();
    let mut r = rng(1);
    let (mut next, mut future, mut random) = (0usize, Vec::new(), 0usize);
    let draws = 40_000;
    for k in 0..draws {
        let i = k % 500;
        let g = s.sample_goal(i, GoalRole::Critic, &idx, &mut r).unwrap();
        if g == i + 1 {
            next += 1;
        } else if g > i + 1 && g < len0 {
            future.push((g - i) as f64);
        } else {
            random += 1;
        }
    }
    let p = 1.0 - cfg.gamma;
    let share = |c: usize| c as f64 / draws as f64;
    // A future draw lands on i + 1 when k = 1, with probability p.
    assert!(
        (share(next) - (cfg.critic.current + cfg.critic.future * p)).abs() < 0.01,
        "next-frame share {}",
        share(next)
    );
    assert!((share(future.len()) - cfg.critic.future * (1.0 - p)).abs() < 0.01, "future share {}", share(future.len()));
    assert!((share(random) - cfg.critic.random).abs() < 0.01, "random share {}", share(random));
    // Geometric offsets are memoryless: E[k | k >= 2] = 1 + 1/p.
    let mean = future.iter().sum::<f64>() / future.len() as f64;
    assert!((mean / (1.0 + 1.0 / p) - 1.0).abs() < 0.02, "mean offset {mean} vs {}", 1.0 + 1.0 / p);
    let mut r = rng(2);
    let direct: f64 = (0..200_000).map(|_| geometric(&mut r, p) as f64).sum::<f64>() / 200_000.0;
    assert!((direct * p - 1.0).abs() < 0.02, "E[k] = {direct}, expected {}", 1.0 / p);
}

/// Uniform offsets (OGBench's actor goals): 40,000 draws from frame i of a 1,000-frame
/// episode spread evenly over (i, 999]: every tenth of that range gets its share within 0.01,
/// and goals reach the episode's end, which geometric offsets at gamma = 0.99 rarely do.
#[test]
fn uniform_future_offsets_cover_the_rest_of_the_trajectory() {
    let defaults = HindsightConfig::default();
    assert_eq!(defaults.actor.offset, FutureOffset::Geometric);
    assert_eq!(defaults.critic.offset, FutureOffset::Geometric);
    let actor = GoalMixture { offset: FutureOffset::Uniform, ..defaults.actor };
    let s = HindsightGoalSampler::new(HindsightConfig { actor, ..defaults }).unwrap();
    let idx = DatasetIndex::all_valid(2000, vec![0, 1000]).unwrap();
    let mut r = rng(3);
    let i = 200;
    let draws = 40_000;
    let mut tenths = [0usize; 10];
    for _ in 0..draws {
        let g = s.sample_goal(i, GoalRole::Actor, &idx, &mut r).unwrap();
        assert!(g > i && g < 1000, "goal {g}");
        tenths[(g - i - 1) * 10 / (999 - i)] += 1;
    }
    for (t, c) in tenths.iter().enumerate() {
        assert!((*c as f64 / draws as f64 - 0.1).abs() < 0.01, "tenth {t} got {c} of {draws}");
    }
    // Critic goals from the same frame: geometric offsets (mean 100) almost never reach the last
    // tenth (0.99^720 < 0.1%); random goals land there 0.3 x 80 / 2000 = 1.2% of the time.
    let far =
        (0..draws).filter(|_| (920..1000).contains(&s.sample_goal(i, GoalRole::Critic, &idx, &mut r).unwrap())).count();
    assert!((far as f64 / draws as f64) < 0.02, "{far} critic goals in the last tenth");
}

#[test]
fn old_configs_without_an_offset_read_as_geometric() {
    let m: GoalMixture = serde_json::from_str(r#"{"current": 0.0, "future": 1.0, "random": 0.0}"#).unwrap();
    assert_eq!(m.offset, FutureOffset::Geometric);
    let m: GoalMixture =
        serde_json::from_str(r#"{"current": 0.0, "future": 1.0, "random": 0.0, "offset": "uniform"}"#).unwrap();
    assert_eq!(m.offset, FutureOffset::Uniform);
}

#[test]
fn bad_mixtures_are_rejected() {
    let bad = HindsightConfig {
        critic: GoalMixture { current: 0.5, future: 0.5, random: 0.5, offset: FutureOffset::Geometric },
        ..HindsightConfig::default()
    };
    assert!(HindsightGoalSampler::new(bad).unwrap_err().to_string().contains("critic"));
    assert!(HindsightGoalSampler::new(HindsightConfig { gamma: 1.0, ..HindsightConfig::default() }).is_err());
}

proptest! {
    /// Future goals stay in the transition's episode, after it; every goal is valid; an
    /// invalid future frame moves to a valid one of the same trajectory when there is one.
    #[test]
    fn goals_are_valid_and_future_goals_stay_in_the_episode(
        lens in proptest::collection::vec(2usize..40, 1..6),
        invalid in proptest::collection::vec(any::<bool>(), 240),
        seed in any::<u64>(),
        uniform in any::<bool>(),
    ) {
        let offset = if uniform { FutureOffset::Uniform } else { FutureOffset::Geometric };
        let mut starts = vec![];
        let mut n = 0;
        for l in &lens { starts.push(n); n += l; }
        let mut mask: Vec<bool> = (0..n).map(|i| !invalid[i % invalid.len()]).collect();
        mask[n - 1] = true; // at least one valid goal
        let idx = DatasetIndex::new(n, starts, mask).unwrap();
        let future_only = HindsightGoalSampler::new(HindsightConfig { actor: GoalMixture { current: 0.0, future: 1.0, random: 0.0, offset }, ..HindsightConfig::default() }).unwrap();
        let mut r = rng(seed);
        for i in idx.transitions() {
            let g = future_only.sample_goal(i, GoalRole::Actor, &idx, &mut r).unwrap();
            prop_assert!(idx.is_valid_goal(g));
            let ep = idx.episode_bounds(i);
            let has_valid_after = (i + 1..ep.end).any(|k| idx.is_valid_goal(k));
            if has_valid_after {
                prop_assert!(g > i && g < ep.end, "transition {} in {:?} got {}", i, ep, g);
            }
        }
    }

    /// Stacks in a batch are made of the transition's own episode, padded at its start.
    #[test]
    fn stacks_never_cross_episode_boundaries(seed in any::<u64>()) {
        let data = line_dataset(5, 7, 6);
        let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
        let bs = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
        let d = data.dim();
        let mut r = rng(seed);
        for &t in bs.transitions() {
            let s = bs.state(t);
            let start = bs.index().episode_bounds(t).start;
            for (j, frame) in s.chunks_exact(d).enumerate() {
                let k = (t + 1 + j).saturating_sub(4).max(start);
                let want = data.embeddings.row(k).to_vec();
                prop_assert_eq!(frame, &want[..]);
            }
        }
        let b = bs.sample(32, &mut r).unwrap();
        prop_assert!(b.validate().is_ok());
        for row in 0..b.len() {
            // r = 1 exactly when the next state matches the critic goal (S >= 0.8).
            let s2: Vec<f32> = b.next_states.row(row).to_vec();
            let g: Vec<f32> = b.goals.row(row).to_vec();
            let sim = minav_core::similarity(&s2, &g).unwrap();
            prop_assert_eq!(b.rewards[row] == 1.0, sim >= 0.8);
            prop_assert_eq!(b.terminated[row], b.rewards[row]);
        }
    }
}
