//! The conformance kit catches broken implementations (so passing it means something).

use std::cell::Cell;
use std::path::Path;

use minav_core::testing::{check_agent, check_encoder, check_goal_sampler, check_noise, check_robot};
use minav_core::{
    Action, Batch, DatasetIndex, Encoder, GoalRole, GoalSampler, Metrics, NoiseProcess, Observation, OfflineAgent,
    Result, RgbImage, Robot, VelocityLimits,
};
use ndarray::{Array1, Array2};
use rand::{Rng, RngExt};

struct Noise {
    bound: f32,
    leak: Option<&'static std::thread::LocalKey<Cell<u32>>>,
}

thread_local!(static COUNTER: Cell<u32> = const { Cell::new(0) });

impl NoiseProcess for Noise {
    fn dims(&self) -> usize {
        2
    }
    fn sample(&mut self, rng: &mut dyn Rng, out: &mut [f32]) -> Result<()> {
        if out.len() != 2 {
            return Err(minav_core::Error::shape("out", 2, out.len()));
        }
        let shift = self.leak.map_or(0.0, |c| {
            c.with(|v| v.set(v.get() + 1));
            c.with(|v| v.get()) as f32 * 1e-6
        });
        for o in out.iter_mut() {
            *o = (rng.random_range(-1.0f32..1.0) * self.bound + shift).clamp(-1.5, 1.5);
        }
        Ok(())
    }
}

#[test]
fn noise_kit_catches_out_of_bounds_and_hidden_state() {
    assert!(check_noise(&mut || Box::new(Noise { bound: 1.0, leak: None }), 200).is_ok());
    let v = check_noise(&mut || Box::new(Noise { bound: 1.4, leak: None }), 200).unwrap_err();
    assert_eq!(v.check, "sample in bounds");
    let v = check_noise(&mut || Box::new(Noise { bound: 0.5, leak: Some(&COUNTER) }), 200).unwrap_err();
    assert_eq!(v.check, "determinism");
}

/// Normalises by the batch mean: results depend on the batch, which the kit must reject.
struct BatchNorm;

impl Encoder for BatchNorm {
    fn dim(&self) -> usize {
        1
    }
    fn identity(&self) -> String {
        "batchnorm".into()
    }
    fn encode(&mut self, images: &[RgbImage]) -> Result<Array2<f32>> {
        let vals: Vec<f32> = images.iter().map(|i| f32::from(i.pixel(0, 0)[0])).collect();
        let mean = vals.iter().sum::<f32>() / vals.len().max(1) as f32;
        Ok(Array2::from_shape_fn((images.len(), 1), |(i, _)| vals[i] - mean + 1.0))
    }
}

#[test]
fn encoder_kit_catches_batch_dependence() {
    let imgs = vec![RgbImage::filled(2, 2, [10, 0, 0]).unwrap(), RgbImage::filled(2, 2, [90, 0, 0]).unwrap()];
    let v = check_encoder(&mut BatchNorm, &imgs).unwrap_err();
    assert_eq!(v.check, "batch independence");
}

struct Invalid;

impl GoalSampler for Invalid {
    fn sample_goal(&self, _index: usize, _role: GoalRole, _data: &DatasetIndex, _rng: &mut dyn Rng) -> Result<usize> {
        Ok(0)
    }
}

#[test]
fn goal_sampler_kit_catches_invalid_goals() {
    let mut mask = vec![true; 10];
    mask[0] = false;
    let idx = DatasetIndex::new(10, vec![0, 5], mask).unwrap();
    assert_eq!(check_goal_sampler(&Invalid, &idx, 50).unwrap_err().check, "valid goal");
}

/// An agent that forgets its step count on load.
struct Forgetful {
    steps: u64,
    bias: f32,
}

impl OfflineAgent for Forgetful {
    fn update(&mut self, _b: &Batch, _rng: &mut dyn Rng) -> Result<Metrics> {
        self.steps += 1;
        self.bias = (self.bias + 0.1).min(0.9);
        Ok(Metrics::from([("loss".to_string(), 1.0)]))
    }
    fn act(&self, state: &[f32], goal: &[f32]) -> Result<Action> {
        if state.len() != 4 || goal.len() != 1 || state.iter().any(|v| !v.is_finite()) {
            return Err(minav_core::Error::shape("input", 4, state.len()));
        }
        Action::new(self.bias, 0.0, 0.0)
    }
    fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| minav_core::Error::io(dir, e))
    }
    fn load(&mut self, _dir: &Path) -> Result<()> {
        Ok(())
    }
    fn steps(&self) -> u64 {
        self.steps
    }
}

#[test]
fn agent_kit_catches_a_lossy_save() {
    let b = 3;
    let batch = Batch {
        states: Array2::ones((b, 4)),
        actions: Array2::zeros((b, 3)),
        rewards: Array1::zeros(b),
        next_states: Array2::ones((b, 4)),
        terminated: Array1::zeros(b),
        goals: Array2::ones((b, 1)),
        actor_goals: Array2::ones((b, 1)),
    };
    let v = check_agent(&mut || Box::new(Forgetful { steps: 0, bias: 0.0 }), &batch, 3).unwrap_err();
    assert_eq!(v.check, "save/load steps");
}

/// A robot whose observation timestamps run backwards while its clock runs forwards.
struct Backwards {
    t: f64,
}

impl Robot for Backwards {
    fn observe(&mut self) -> Result<Observation> {
        Ok(Observation::new(100.0 - self.t, RgbImage::filled(2, 2, [0, 0, 0])?))
    }
    fn command(&mut self, a: Action) -> Result<Action> {
        Ok(a)
    }
    fn stop(&mut self) -> Result<()> {
        Ok(())
    }
    fn limits(&self) -> VelocityLimits {
        VelocityLimits::default()
    }
    fn now_s(&self) -> f64 {
        self.t
    }
    fn wait_until(&mut self, t: f64) -> Result<()> {
        self.t = self.t.max(t);
        Ok(())
    }
}

#[test]
fn robot_kit_catches_time_going_backwards() {
    assert_eq!(check_robot(&mut Backwards { t: 0.0 }, 5).unwrap_err().check, "monotonic time");
}
