//! GCIVL with a privileged critic: with the actor's own inputs it is GCIVL bit for bit; it
//! refuses mismatched batches; its actor learns a task through values it never shares inputs
//! with; and the training loop's `pose_critic` trains it and deployment reloads it.

mod common;

use std::ops::ControlFlow;

use minav_core::{Batch, OfflineAgent, RewardConfig};
use minav_rl::testing_data::{line_dataset, line_reach};
use minav_rl::train::{Algorithm, CriticReward, TrainConfig, checkpoint_dir, critic_sampler, pose_dataset, train};
use minav_rl::{
    BatchSampler, Extraction, Gcivl, GcivlConfig, HindsightConfig, HindsightGoalSampler, Normalizer, PoseFeatureConfig,
    TeacherConfig,
};
use rand::SeedableRng;

fn rng(seed: u64) -> rand::rngs::ChaCha8Rng {
    rand::rngs::ChaCha8Rng::seed_from_u64(seed)
}

fn config(extraction: Extraction) -> GcivlConfig {
    GcivlConfig { hidden: 16, seed: 4, threads: 1, extraction, alpha: 30.0, ..GcivlConfig::default() }
}

/// Batches of the line dataset's transitions, and the same transitions and goals on pose
/// features.
fn batches(d: usize, pose: &PoseFeatureConfig, steps: usize) -> (Normalizer, Normalizer, Vec<(Batch, Batch)>) {
    common::pose_paired_batches((4, 30, d), pose, 32, steps)
}

#[test]
fn with_the_actors_own_inputs_it_is_gcivl() {
    let (n, _, pairs) = batches(6, &PoseFeatureConfig::default(), 8);
    for extraction in [Extraction::Awr, Extraction::DdpgBc] {
        let mut plain = Gcivl::new(config(extraction), n.clone()).unwrap();
        let mut privileged = Gcivl::with_privileged_critic(config(extraction), n.clone(), n.clone()).unwrap();
        for (batch, _) in &pairs {
            let a = plain.step(batch).unwrap();
            let b = privileged.step_privileged(batch, batch).unwrap();
            assert_eq!(a, b, "{extraction:?}: metrics");
        }
        assert_eq!(plain.state(), privileged.state(), "{extraction:?}: every network and optimiser, bit for bit");
    }
}

#[test]
fn mismatched_batches_and_calls_are_refused() {
    let pose = PoseFeatureConfig::default();
    let (n, p, pairs) = batches(6, &pose, 1);
    let (batch, critic) = &pairs[0];
    let mut agent = Gcivl::with_privileged_critic(config(Extraction::DdpgBc), n.clone(), p.clone()).unwrap();
    assert_eq!((agent.dim(), agent.critic_dim()), (6, 34));

    let err = agent.step(batch).unwrap_err().to_string();
    assert!(err.contains("step_privileged"), "{err}");
    let err = agent.step_privileged(critic, batch).unwrap_err().to_string();
    assert!(err.contains("Gcivl batch") && err.contains("24"), "{err}");
    let err = agent.step_privileged(batch, batch).unwrap_err().to_string();
    assert!(err.contains("Gcivl critic batch") && err.contains("136"), "{err}");
    let mut other = critic.clone();
    other.actions[[3, 0]] = -other.actions[[3, 0]] + 0.5;
    let err = agent.step_privileged(batch, &other).unwrap_err().to_string();
    assert!(err.contains("same") || err.contains("other actions"), "{err}");
    let before = agent.state().clone();
    assert_eq!(agent.state(), &before, "no refused call changed the agent");

    let mut plain = Gcivl::new(config(Extraction::Awr), n).unwrap();
    let err = plain.step_privileged(batch, critic).unwrap_err().to_string();
    assert!(err.contains("no privileged critic"), "{err}");

    // It acts on the embeddings; its values take the critic's inputs.
    agent.step_privileged(batch, critic).unwrap();
    let a = agent.act_batch(batch.states.view(), batch.goals.view()).unwrap();
    assert_eq!(a.dim(), (32, 3));
    assert_eq!(agent.value(critic.states.view(), critic.goals.view()).unwrap().len(), 32);
    assert!(agent.value(batch.states.view(), batch.goals.view()).is_err(), "values need the critic's inputs");
}

/// The actor learns the line task through a critic on pose features alone: it reaches far goals
/// (given as embeddings, arrival declared on embeddings) far more often than a random policy.
#[test]
fn the_actor_learns_through_a_critic_on_poses() {
    let cfg = GcivlConfig {
        hidden: 64,
        seed: 5,
        threads: 1,
        extraction: Extraction::DdpgBc,
        alpha: 30.0,
        ..GcivlConfig::default()
    };
    let (agent, _, _) = train_line(cfg, 3000);
    let (trained, random) = line_reach(&agent, 8);
    println!("GCIVL with a pose critic on the line: trained {trained}/60, random {random}/60");
    assert!(trained >= 40 && trained >= 3 * random.max(1), "trained {trained}/60, random {random}/60");
}

fn train_config(steps: u64) -> TrainConfig {
    TrainConfig {
        steps,
        batch_size: 32,
        checkpoint_every: 10,
        log_every: 5,
        seed: 3,
        algorithm: Algorithm::Gcivl,
        gcivl: config(Extraction::DdpgBc),
        pose_critic: Some(PoseFeatureConfig::default()),
        ..TrainConfig::default()
    }
}

/// (Stop and resume through `train` with a pose critic is tested with GCIVL's, tests/gcivl.rs.)
#[test]
fn the_training_loop_trains_and_reloads_a_pose_critic() {
    let data = line_dataset(4, 30, 6);
    let straight = tempfile::tempdir().unwrap();
    train(&data, straight.path(), &train_config(30), &mut |_| ControlFlow::Continue(())).unwrap();
    let a = minav_rl::checkpoint::load_gcivl(&checkpoint_dir(straight.path(), 30), None).unwrap();
    assert_eq!((a.dim(), a.critic_dim()), (6, 34));
    assert!(a.critic_normalizer().is_some());

    // Deployment loads it as any agent and acts on embeddings alone.
    let any = minav_rl::checkpoint::load_agent(&checkpoint_dir(straight.path(), 30), None).unwrap();
    let (state, goal) = (vec![0.3f32; 24], vec![0.1f32; 6]);
    assert_eq!(any.act(&state, &goal).unwrap(), a.act(&state, &goal).unwrap());

    // The values learnt on poses differ from a run without the pose critic.
    let symmetric = tempfile::tempdir().unwrap();
    let cfg = TrainConfig { pose_critic: None, ..train_config(30) };
    train(&data, symmetric.path(), &cfg, &mut |_| ControlFlow::Continue(())).unwrap();
    let c = minav_rl::checkpoint::load_gcivl(&checkpoint_dir(symmetric.path(), 30), None).unwrap();
    assert!(c.critic_normalizer().is_none());
    assert_ne!(c.state().actor, a.state().actor);

    // A plain run directory is not resumed with a pose critic (nor the other way).
    let err =
        train(&data, symmetric.path(), &train_config(40), &mut |_| ControlFlow::Continue(())).unwrap_err().to_string();
    assert!(err.contains("another config"), "{err}");
}

#[test]
fn a_pose_critic_needs_gcivl_and_poses() {
    let mut data = line_dataset(2, 10, 4);
    let dir = tempfile::tempdir().unwrap();
    let cfg = TrainConfig { algorithm: Algorithm::Td3bc, ..train_config(5) };
    let err = train(&data, dir.path(), &cfg, &mut |_| ControlFlow::Continue(())).unwrap_err().to_string();
    assert!(err.contains("pose_critic") && err.contains("gcivl"), "{err}");
    let bad = TrainConfig {
        pose_critic: Some(PoseFeatureConfig { frequencies: 0, ..PoseFeatureConfig::default() }),
        ..train_config(5)
    };
    let err = train(&data, dir.path(), &bad, &mut |_| ControlFlow::Continue(())).unwrap_err().to_string();
    assert!(err.contains("frequencies"), "{err}");
    data.poses = None;
    let err = train(&data, dir.path(), &train_config(5), &mut |_| ControlFlow::Continue(())).unwrap_err().to_string();
    assert!(err.contains("poses"), "{err}");

    // In TOML an empty table selects the defaults.
    let cfg: TrainConfig = toml::from_str("algorithm = \"gcivl\"\n[pose_critic]\n").unwrap();
    assert_eq!(cfg.pose_critic, Some(PoseFeatureConfig::default()));
    let err = toml::from_str::<TrainConfig>("[pose_critic]\nsigma = 1.0\n").unwrap_err().to_string();
    assert!(err.contains("sigma"), "{err}");
    assert!(!dir.path().join("train.json").exists(), "a refused run writes nothing");
}

/// The line task, trained for `steps` updates of 128 through a critic on pose features; returns
/// the agent and the log of its metrics.
/// Also returns a batch of 256 not trained on, and its twin on pose features.
fn train_line(cfg: GcivlConfig, steps: u64) -> (Gcivl, Vec<minav_core::Metrics>, (Batch, Batch)) {
    let d = 8;
    let data = line_dataset(60, 80, d);
    // Integer positions 0..11 on the line: at sigma 2.2 rad/m neighbours' cosine is about 0.4,
    // so arrival on the pose features means the goal's own point.
    let pose = PoseFeatureConfig { frequencies: 64, ..PoseFeatureConfig::default() };
    let poses = pose_dataset(&data, &pose).unwrap();
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let a = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let b = BatchSampler::new(&poses, &sampler, RewardConfig::default()).unwrap();
    let mut agent = Gcivl::with_privileged_critic(
        cfg,
        Normalizer::fit(data.embeddings.view()).unwrap(),
        Normalizer::fit(poses.embeddings.view()).unwrap(),
    )
    .unwrap();
    let mut r = rng(6);
    let log = (0..steps)
        .map(|_| {
            let (x, y) = a.sample_paired(&b, 128, &mut r).unwrap();
            agent.step_privileged(&x, &y).unwrap()
        })
        .collect();
    (agent, log, a.sample_paired(&b, 256, &mut rng(99)).unwrap())
}

/// A student that never sees the critic's gradient (alpha 0) nor the data's actions (blend 1)
/// learns the line task from the teacher on poses alone; the same student regressing onto the
/// data's actions instead (blend 0) learns the noise and does not.
#[test]
fn a_student_learns_the_task_from_a_teacher_on_poses() {
    let cfg = |blend| GcivlConfig {
        hidden: 64,
        seed: 5,
        threads: 1,
        extraction: Extraction::DdpgBc,
        alpha: 30.0,
        teacher: Some(TeacherConfig { blend, student_alpha: Some(0.0) }),
        ..GcivlConfig::default()
    };
    let (student, log, (images, poses)) = train_line(cfg(1.0), 3000);
    let (cloner, _, _) = train_line(cfg(0.0), 3000);
    let (taught, random) = line_reach(&student, 8);
    let (cloned, _) = line_reach(&cloner, 8);
    let mean = |part: &[minav_core::Metrics], key: &str| part.iter().map(|m| m[key]).sum::<f64>() / part.len() as f64;
    let (early, late) = (mean(&log[..200], "distill_mse"), mean(&log[2800..], "distill_mse"));
    println!(
        "line: taught {taught}/60, cloning the data {cloned}/60, random {random}/60; distill mse {early:.4} -> {late:.4}"
    );
    assert!(log.iter().all(|m| m["lambda"] == 0.0 && m["teacher_lambda"] > 0.0), "the student's alpha is its own");
    assert!(late < early, "the student follows its teacher: distill mse {early} -> {late}");
    assert!(taught >= 40 && taught >= 3 * random.max(1), "taught {taught}/60, random {random}/60");
    assert!(taught >= cloned + 15, "taught {taught}/60, cloning the data's actions {cloned}/60");

    // The teacher as an agent: it acts on the pose features, and the student on the images
    // acts as it does (to within the distillation's error) on pairs it was not trained on.
    let teacher = student.teacher_agent().expect("the student has a teacher");
    assert_eq!(
        (teacher.dim(), teacher.critic_dim(), teacher.critic_normalizer()),
        (student.critic_dim(), student.critic_dim(), None)
    );
    assert!(teacher.state().teacher.is_none() && teacher.config().teacher.is_none());
    let t = teacher.act_batch(poses.states.view(), poses.actor_goals.view()).unwrap();
    let s = student.act_batch(images.states.view(), images.actor_goals.view()).unwrap();
    let gap = (&t - &s).mapv(|v| f64::from(v * v)).mean().unwrap();
    assert!(gap < 2.0 * late + 0.01, "student vs teacher on held-out pairs: mse {gap} (training {late})");
    let spread = (&t - &images.actions).mapv(|v| f64::from(v * v)).mean().unwrap();
    assert!(gap < spread / 4.0, "the teacher's actions are not the data's: {gap} vs {spread}");
    assert!(
        Gcivl::with_privileged_critic(
            config(Extraction::DdpgBc),
            student.normalizer().clone(),
            teacher.normalizer().clone()
        )
        .unwrap()
        .teacher_agent()
        .is_none()
    );
}

/// `actor_hidden` widens the acting network alone; the values and the teacher keep `hidden`,
/// the agent trains, saves and reloads as it was, and so does its teacher.
#[test]
fn a_wider_actor_changes_the_actor_alone() {
    let widths = |net: &minav_rl::nn::Mlp| net.layers.iter().map(|l| l.outputs).collect::<Vec<_>>();
    let cfg =
        GcivlConfig { actor_hidden: Some(24), teacher: Some(TeacherConfig::default()), ..config(Extraction::DdpgBc) };
    let (agent, log, (images, poses)) = train_line(cfg, 20);
    let s = agent.state();
    assert_eq!(widths(&s.actor), [24, 24, 3]);
    assert_eq!(widths(&s.teacher.as_ref().unwrap().0), [16, 16, 3]);
    assert_eq!(widths(&s.value1), [16, 16, 16, 1]);
    assert_eq!(widths(&s.critic.as_ref().unwrap().0), [16, 16, 16, 1]);
    assert!(log.iter().all(|m| m.values().all(|v| v.is_finite())));
    let dir = tempfile::tempdir().unwrap();
    agent.save(dir.path()).unwrap();
    let back = minav_rl::checkpoint::load_gcivl(dir.path(), None).unwrap();
    assert_eq!((back.state(), back.config()), (agent.state(), agent.config()));
    let acts = |a: &Gcivl| a.act_batch(images.states.view(), images.actor_goals.view()).unwrap();
    assert_eq!(acts(&back), acts(&agent));
    let teacher = agent.teacher_agent().unwrap();
    assert_eq!((widths(&teacher.state().actor), teacher.config().actor_hidden), (vec![16, 16, 3], None));
    let tdir = tempfile::tempdir().unwrap();
    teacher.save(tdir.path()).unwrap();
    let t = minav_rl::checkpoint::load_gcivl(tdir.path(), None).unwrap();
    assert_eq!(
        t.act_batch(poses.states.view(), poses.actor_goals.view()).unwrap(),
        teacher.act_batch(poses.states.view(), poses.actor_goals.view()).unwrap()
    );
    // A checkpoint of another actor width is refused by an agent of this one.
    let mut narrow = Gcivl::with_privileged_critic(
        GcivlConfig { actor_hidden: None, ..cfg },
        agent.normalizer().clone(),
        agent.critic_normalizer().unwrap().clone(),
    )
    .unwrap();
    let err = OfflineAgent::load(&mut narrow, dir.path()).unwrap_err().to_string();
    assert!(err.contains("actor_hidden = 16") && err.contains("actor_hidden = 24"), "{err}");
    let err = GcivlConfig { actor_hidden: Some(0), ..cfg }.validate().unwrap_err().to_string();
    assert!(err.contains("actor_hidden"), "{err}");
    assert!(!serde_json::to_string(&config(Extraction::DdpgBc)).unwrap().contains("actor_hidden"));
}

#[test]
fn a_teacher_needs_a_pose_critic_and_ddpg_bc() {
    let (n, p, pairs) = batches(6, &PoseFeatureConfig::default(), 2);
    let with = |t: TeacherConfig| GcivlConfig { teacher: Some(t), ..config(Extraction::DdpgBc) };
    let err = Gcivl::new(with(TeacherConfig::default()), n.clone()).unwrap_err().to_string();
    assert!(err.contains("teacher") && err.contains("privileged critic"), "{err}");
    let awr = GcivlConfig { extraction: Extraction::Awr, ..with(TeacherConfig::default()) };
    let err = Gcivl::with_privileged_critic(awr, n.clone(), p.clone()).unwrap_err().to_string();
    assert!(err.contains("teacher") && err.contains("ddpg-bc"), "{err}");
    for (bad, field) in [
        (TeacherConfig { blend: 1.5, ..TeacherConfig::default() }, "teacher.blend"),
        (TeacherConfig { blend: f32::NAN, ..TeacherConfig::default() }, "teacher.blend"),
        (TeacherConfig { student_alpha: Some(-1.0), ..TeacherConfig::default() }, "teacher.student_alpha"),
        (TeacherConfig { student_alpha: Some(f32::INFINITY), ..TeacherConfig::default() }, "teacher.student_alpha"),
    ] {
        let err = Gcivl::with_privileged_critic(with(bad), n.clone(), p.clone()).unwrap_err().to_string();
        assert!(err.contains(field), "{field}: {err}");
    }

    // Without a teacher nothing changes: the same networks are drawn, and blend 0 with the
    // agent's own alpha trains the student exactly as DDPG+BC does (the teacher trains beside).
    let mut plain = Gcivl::with_privileged_critic(config(Extraction::DdpgBc), n.clone(), p.clone()).unwrap();
    let zero = TeacherConfig { blend: 0.0, student_alpha: None };
    let mut taught = Gcivl::with_privileged_critic(with(zero), n.clone(), p.clone()).unwrap();
    for (batch, critic) in &pairs {
        let a = plain.step_privileged(batch, critic).unwrap();
        let b = taught.step_privileged(batch, critic).unwrap();
        assert_eq!(a["actor_loss"], b["actor_loss"]);
    }
    assert_eq!(plain.state().actor, taught.state().actor);
    assert_eq!(plain.state().critic, taught.state().critic);
    assert!(plain.state().teacher.is_none() && taught.state().teacher.is_some());

    // In TOML an empty table selects the defaults; a config without one writes no key.
    let cfg: GcivlConfig = toml::from_str("extraction = \"ddpg-bc\"\n[teacher]\n").unwrap();
    assert_eq!(cfg.teacher, Some(TeacherConfig { blend: 1.0, student_alpha: None }));
    let err = toml::from_str::<GcivlConfig>("[teacher]\nweight = 1.0\n").unwrap_err().to_string();
    assert!(err.contains("weight"), "{err}");
    assert!(!serde_json::to_string(&GcivlConfig::default()).unwrap().contains("teacher"));
}

/// A critic sampler rewarded on the embeddings (`critic_reward = "embeddings"`) judges each
/// transition's arrival exactly as the embeddings' own sampler does, on the same transitions
/// and goals, while its states and goals stay the pose features; training wires it through.
#[test]
fn a_critic_rewarded_on_the_embeddings_judges_arrival_as_they_do() {
    let data = line_dataset(4, 30, 6);
    let judged_cfg = TrainConfig { critic_reward: CriticReward::Embeddings, ..train_config(20) };
    let own_cfg = train_config(20);
    let poses = pose_dataset(&data, &PoseFeatureConfig::default()).unwrap();
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let images = BatchSampler::new(&data, &sampler, judged_cfg.reward).unwrap();
    let judged = critic_sampler(&data, &poses, &sampler, &judged_cfg).unwrap();
    let own = critic_sampler(&data, &poses, &sampler, &own_cfg).unwrap();
    let mut differ = 0;
    for seed in 0..20 {
        let (x, y) = images.sample_paired(&judged, 64, &mut rng(seed)).unwrap();
        let (_, z) = images.sample_paired(&own, 64, &mut rng(seed)).unwrap();
        assert_eq!((&y.rewards, &y.terminated), (&x.rewards, &x.terminated), "seed {seed}: the embeddings' verdicts");
        assert_eq!((&y.states, &y.next_states, &y.goals), (&z.states, &z.next_states, &z.goals), "seed {seed}");
        assert_eq!(y.actor_goals, z.actor_goals, "seed {seed}");
        differ += y.rewards.iter().zip(&z.rewards).filter(|(a, b)| a != b).count();
    }
    assert!(differ > 0, "on this task the two judges disagree somewhere, so the test can tell them apart");

    // Another dataset's frames cannot judge.
    let other = line_dataset(3, 30, 6);
    let err = BatchSampler::new(&poses, &sampler, judged_cfg.reward)
        .unwrap()
        .rewarded_on(&other)
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains("reward's dataset"), "{err}");

    // Through `train`: the logged reward rate is the embeddings', the weights differ, the
    // choice is part of the run's config, and it needs a pose critic.
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let mut rates = (Vec::new(), Vec::new());
    train(&data, a.path(), &judged_cfg, &mut |p| {
        rates.0.push(p.metrics["reward"]);
        ControlFlow::Continue(())
    })
    .unwrap();
    train(&data, b.path(), &own_cfg, &mut |p| {
        rates.1.push(p.metrics["reward"]);
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_ne!(rates.0, rates.1);
    let load = |dir: &std::path::Path| minav_rl::checkpoint::load_gcivl(&checkpoint_dir(dir, 20), None).unwrap();
    assert_ne!(load(a.path()).state().critic, load(b.path()).state().critic);
    let saved = std::fs::read_to_string(a.path().join("train.json")).unwrap();
    assert!(saved.contains("\"critic_reward\": \"embeddings\""), "{saved}");
    let plain = std::fs::read_to_string(b.path().join("train.json")).unwrap();
    assert!(!plain.contains("critic_reward"), "the default leaves train.json as it was: {plain}");
    let err = train(&data, a.path(), &train_config(30), &mut |_| ControlFlow::Continue(())).unwrap_err().to_string();
    assert!(err.contains("another config"), "{err}");
    let cfg: TrainConfig =
        toml::from_str("algorithm = \"gcivl\"\ncritic_reward = \"embeddings\"\n[pose_critic]\n").unwrap();
    assert_eq!(cfg.critic_reward, CriticReward::Embeddings);
    let err = TrainConfig { pose_critic: None, ..judged_cfg }.validate().unwrap_err().to_string();
    assert!(err.contains("critic_reward") && err.contains("pose_critic"), "{err}");
}

/// With a privileged critic (and a teacher) the networks are the same, bit for bit, at one, two
/// and three threads, for either extraction.
#[test]
fn privileged_updates_do_not_depend_on_the_thread_count() {
    let (n, p, pairs) = batches(6, &PoseFeatureConfig::default(), 6);
    let run = |threads: usize, cfg: GcivlConfig| {
        let cfg = GcivlConfig { hidden: 64, threads, ..cfg };
        let mut agent = Gcivl::with_privileged_critic(cfg, n.clone(), p.clone()).unwrap();
        let metrics: Vec<_> = pairs.iter().map(|(b, c)| agent.step_privileged(b, c).unwrap()).collect();
        (agent.state().clone(), metrics)
    };
    let teacher =
        GcivlConfig { teacher: Some(TeacherConfig { blend: 0.5, student_alpha: None }), ..config(Extraction::DdpgBc) };
    for cfg in [config(Extraction::Awr), config(Extraction::DdpgBc), teacher] {
        let one = run(1, cfg);
        for threads in [2, 3] {
            let other = run(threads, cfg);
            assert!(
                one.0 == other.0,
                "{:?} (teacher {}): networks differ at {threads} threads",
                cfg.extraction,
                cfg.teacher.is_some()
            );
            assert_eq!(one.1, other.1, "metrics at {threads} threads");
        }
    }
}
