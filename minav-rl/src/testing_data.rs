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
            source: serde_json::Value::Null,
            config: serde_json::Value::Null,
        },
    }
}
