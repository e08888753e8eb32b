//! The burn GCIVL (on burn's `flex` CPU backend, and on wgpu with this crate's `wgpu` feature:
//! `.ci/run` runs it on a software Vulkan device) against the faer CPU path: AWR and DDPG+BC,
//! with a privileged critic and a teacher, step for step to float rounding, and checkpoints
//! that are the CPU path's files.

mod common;

use common::burn_devices as devices;
use minav_core::{Batch, OfflineAgent};
use minav_rl::{BurnGcivl, Extraction, Gcivl, GcivlConfig, Normalizer, TeacherConfig};

/// Relative closeness with an absolute floor.
fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

/// Pairs of batches: the line dataset's transitions and the same ones on pose features.
fn batches(d: usize, steps: usize) -> (Normalizer, Normalizer, Vec<(Batch, Batch)>) {
    common::pose_paired_batches((6, 60, d), &minav_rl::PoseFeatureConfig::default(), 64, steps)
}

/// The largest difference between two agents' parameters.
fn weight_gap(a: &Gcivl, b: &Gcivl) -> f32 {
    let mut worst = 0.0f32;
    for ((name, x), (_, y)) in a.state().nets().into_iter().zip(b.state().nets()) {
        for ((_, u, _), (_, v, _)) in x.named().into_iter().zip(y.named()) {
            assert_eq!(u.len(), v.len(), "{name}");
            worst = u.iter().zip(v.iter()).map(|(p, q)| (p - q).abs()).fold(worst, f32::max);
        }
    }
    worst
}

/// Runs `steps` updates on the CPU and on each burn device from the same start, comparing every
/// metric at every step and the weights at the end.
fn follows_the_cpu_path(label: &str, mut cpu: Gcivl, privileged: bool) {
    let (_, _, pairs) = batches(cpu.dim(), 30);
    let start = cpu.clone();
    let mut cpu_metrics = Vec::new();
    for (batch, critic) in &pairs {
        cpu_metrics.push(if privileged { cpu.step_privileged(batch, critic) } else { cpu.step(batch) }.unwrap());
    }
    for (name, device) in devices() {
        // Moving to the device and back is the identity.
        assert_eq!(BurnGcivl::from_cpu(&start, &device).to_cpu().unwrap().state(), start.state(), "{label} on {name}");
        let mut gpu = BurnGcivl::from_cpu(&start, &device);
        for (k, ((batch, critic), want)) in pairs.iter().zip(&cpu_metrics).enumerate() {
            let got = if privileged { gpu.step_privileged(batch, critic) } else { gpu.step(batch) }.unwrap();
            assert_eq!(got.keys().collect::<Vec<_>>(), want.keys().collect::<Vec<_>>(), "{label} on {name}: metrics");
            for (key, w) in want {
                assert!(close(got[key], *w, 2e-3), "{label} on {name}, step {k}: {key} {} vs the CPU's {w}", got[key]);
            }
        }
        let back = gpu.to_cpu().unwrap();
        assert_eq!(back.steps(), pairs.len() as u64);
        let gap = weight_gap(&back, &cpu);
        assert!(gap < 1e-4, "{label} on {name}: weights after {} updates differ by {gap}", pairs.len());
        eprintln!("{label} on {name}: largest weight difference from the CPU path {gap:e}");
        // Actions agree, and a checkpoint saved from the device is the CPU path's.
        let (batch, _) = &pairs[0];
        let a_gpu = gpu.act_batch(batch.states.view(), batch.actor_goals.view()).unwrap();
        let a_cpu = cpu.act_batch(batch.states.view(), batch.actor_goals.view()).unwrap();
        let worst = a_cpu.iter().zip(&a_gpu).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-3, "{label} on {name}: actions differ by {worst}");
        let dir = tempfile::tempdir().unwrap();
        gpu.save(dir.path()).unwrap();
        let loaded = minav_rl::checkpoint::load_gcivl(dir.path(), Some(1)).unwrap();
        assert_eq!(loaded.state(), back.state(), "{label} on {name}: the saved checkpoint");
        let mut reloaded = BurnGcivl::from_cpu(&start, &device);
        reloaded.load(dir.path()).unwrap();
        assert_eq!(reloaded.to_cpu().unwrap().state(), back.state(), "{label} on {name}: loaded on the device");
    }
}

fn config(extraction: Extraction) -> GcivlConfig {
    GcivlConfig { hidden: 32, seed: 5, threads: 1, extraction, alpha: 30.0, ..GcivlConfig::default() }
}

#[test]
fn awr_follows_the_cpu_path() {
    let (n, _, _) = batches(8, 0);
    follows_the_cpu_path("AWR", Gcivl::new(config(Extraction::Awr), n).unwrap(), false);
}

#[test]
fn ddpg_bc_with_a_privileged_critic_follows_the_cpu_path() {
    let (n, p, _) = batches(8, 0);
    let agent = Gcivl::with_privileged_critic(config(Extraction::DdpgBc), n, p).unwrap();
    follows_the_cpu_path("DDPG+BC, privileged", agent, true);
}

#[test]
fn awr_with_a_privileged_critic_follows_the_cpu_path() {
    let (n, p, _) = batches(8, 0);
    let agent = Gcivl::with_privileged_critic(config(Extraction::Awr), n, p).unwrap();
    follows_the_cpu_path("AWR, privileged", agent, true);
}

#[test]
fn a_teacher_follows_the_cpu_path() {
    let (n, p, _) = batches(8, 0);
    let teacher = TeacherConfig { blend: 0.5, ..TeacherConfig::default() };
    let cfg = GcivlConfig { teacher: Some(teacher), ..config(Extraction::DdpgBc) };
    follows_the_cpu_path("teacher", Gcivl::with_privileged_critic(cfg, n, p).unwrap(), true);
}

#[test]
fn bad_inputs_are_refused_as_on_the_cpu() {
    let (n, p, pairs) = batches(8, 1);
    let (batch, critic) = &pairs[0];
    let (_, device) = devices().remove(0);
    let mut plain = BurnGcivl::from_cpu(&Gcivl::new(config(Extraction::Awr), n.clone()).unwrap(), &device);
    let err = plain.step_privileged(batch, critic).unwrap_err().to_string();
    assert!(err.contains("no privileged critic"), "{err}");
    let mut privileged =
        BurnGcivl::from_cpu(&Gcivl::with_privileged_critic(config(Extraction::DdpgBc), n, p).unwrap(), &device);
    assert!(privileged.step(batch).unwrap_err().to_string().contains("step_privileged"));
    let err = privileged.step_privileged(batch, batch).unwrap_err().to_string();
    assert!(err.contains("critic batch"), "{err}");
    let mut state = batch.states.row(0).to_vec();
    state[3] = f32::NAN;
    let err = plain.act(&state, batch.actor_goals.row(0).as_slice().unwrap()).unwrap_err().to_string();
    assert!(err.contains("states") && err.contains('3'), "{err}");
    assert!(plain.act(&state[1..], batch.actor_goals.row(0).as_slice().unwrap()).is_err());
}
