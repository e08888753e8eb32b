//! Small synthetic datasets for examples and tests (not part of the stable API).

use minav_core::processed::{PROCESSED_SCHEMA, PROCESSED_VERSION, ProcessedDataset, ProcessedMeta};
use ndarray::{Array1, Array2};

/// Embedding of position `x` on a line of `n` points: a smooth bump code over `d` channels,
/// so nearby positions have similar embeddings and far ones nearly orthogonal.
pub fn line_embedding(x: f32, n: usize, d: usize) -> Vec<f32> {
    (0..d)
        .map(|j| {
            let c = j as f32 * (n as f32 - 1.0) / (d as f32 - 1.0).max(1.0);
            (-(x - c).powi(2) / 2.0).exp() + 0.05
        })
        .collect()
}

/// `episodes` random walks of `len` steps on a line of `n` points (positions 0..n-1), with the
/// action's vx the step taken (+-1 as +-1.0, and 0): a task whose optimal policy is known
/// (move towards the goal's position).
pub fn line_dataset(episodes: usize, len: usize, d: usize) -> ProcessedDataset {
    let n = 12;
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let total = episodes * len;
    let mut emb = Array2::zeros((total, d));
    let mut actions = Array2::zeros((total, 3));
    let mut poses = Array2::zeros((total, 3));
    for e in 0..episodes {
        let mut x = (next() % n as u64) as i64;
        for t in 0..len {
            let i = e * len + t;
            let row = line_embedding(x as f32, n, d);
            emb.row_mut(i).assign(&Array1::from(row));
            poses[[i, 0]] = x as f32;
            let step = (next() % 3) as i64 - 1;
            let moved = (x + step).clamp(0, n as i64 - 1);
            actions[[i, 0]] = (moved - x) as f32;
            x = moved;
        }
    }
    let mut truncations = vec![false; total];
    for e in 0..episodes {
        truncations[e * len + len - 1] = true;
    }
    ProcessedDataset {
        embeddings: emb,
        actions,
        episode_starts: (0..episodes).map(|e| e * len).collect(),
        terminals: vec![false; total],
        truncations,
        ssd: Array1::from_elem(total, 0.1),
        valid_goal: vec![true; total],
        timestamps: Array1::from_iter((0..total).map(|i| i as f64 * 0.2)),
        poses: Some(poses),
        meta: ProcessedMeta {
            schema: PROCESSED_SCHEMA.into(),
            version: PROCESSED_VERSION,
            library_version: minav_core::VERSION.into(),
            encoder: "line-bump".into(),
            dim: d,
            frames: total,
            episodes,
            goal_filter: "none".into(),
            ssd_threshold: 0.02,
            action_rate_hz: 5.0,
            actions: minav_core::processed::ActionSource::Executed,
            codec: None,
            encoder_spec: None,
            source: serde_json::Value::Null,
            config: serde_json::Value::Null,
        },
    }
}

/// Rolls a policy out on the line of 12 points: from `start`, move by the sign of vx (dead zone
/// 0.33) until the stacked view matches the goal (S >= 0.8) or 30 steps pass. Success means the
/// arrival was declared within one point of the goal.
pub fn line_rollout(act: &mut dyn FnMut(&[f32], &[f32]) -> f32, start: i64, goal: i64, d: usize) -> bool {
    let n = 12;
    let g = line_embedding(goal as f32, n, d);
    let mut stack = minav_core::FrameStack::new(4, d).expect("d >= 1");
    let mut x = start;
    for _ in 0..30 {
        stack.push(&line_embedding(x as f32, n, d)).expect("d values");
        let s = stack.state();
        if minav_core::similarity(&s, &g).expect("matching sizes") >= 0.8 {
            return (x - goal).abs() <= 1;
        }
        let v = act(&s, &g);
        let step = if v > 0.33 {
            1
        } else if v < -0.33 {
            -1
        } else {
            0
        };
        x = (x + step).clamp(0, n as i64 - 1);
    }
    false
}

/// 60 seeded (start, goal) pairs on the line at least 4 points apart, and how many of them
/// `agent` reaches and a seeded uniformly random policy reaches by [`line_rollout`]:
/// `(agent, random)`.
pub fn line_reach(agent: &dyn minav_core::OfflineAgent, d: usize) -> (usize, usize) {
    use rand::{RngExt, SeedableRng};
    let mut pr = rand::rngs::ChaCha8Rng::seed_from_u64(7);
    let mut pairs = vec![];
    while pairs.len() < 60 {
        let (s, g) = (pr.random_range(0..12i64), pr.random_range(0..12i64));
        if (s - g).abs() >= 4 {
            pairs.push((s, g));
        }
    }
    let mut act = |st: &[f32], gl: &[f32]| agent.act(st, gl).expect("line states and goals fit the agent").vx();
    let trained = pairs.iter().filter(|&&(s, g)| line_rollout(&mut act, s, g, d)).count();
    let mut rr = rand::rngs::ChaCha8Rng::seed_from_u64(8);
    let random =
        pairs.iter().filter(|&&(s, g)| line_rollout(&mut |_, _| rr.random_range(-1.0f32..1.0), s, g, d)).count();
    (trained, random)
}
