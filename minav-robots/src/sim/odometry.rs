//! How a robot's own odometry errs, for the simulator: [`OdometryModel`] and the [`Odometer`]
//! that integrates it.
//!
//! A real robot's pose comes from its odometry (legged state estimation on a Go2, wheel encoders
//! and an IMU on a Limo), which drifts with the distance walked: a scale error of distance and
//! of turning fixed for a run (a leg or tyre calibration that is slightly off), a gyro-like
//! heading bias and random walk, and slip when the robot pushes against a wall (legs keep
//! stepping, wheels keep turning, and the odometry counts it). The model applies all four to the
//! true motion; what it does not model (vision, resets) a real robot's estimator may add.
//!
//! The presets are calibrated to a closed loop: 120 m driven around a 30 m square at 0.3 m/s,
//! where the end pose's distance from the start, averaged over seeds, is the figure each preset
//! names (`tests` in this module checks it):
//!
//! | preset | imitates | loop error (120 m) |
//! |---|---|---|
//! | `exact` | the simulator's truth | 0 |
//! | `go2` | legged odometry with an IMU (a Go2 EDU's careful proprioceptive estimator closes a 120 m loop about 2.2 m off: arXiv 2602.17393) | about 2.2 m |
//! | `limo` | skid-steer wheel odometry (tyre radius and turning errors of a few percent, wheels slipping at walls) | about 5 m |
//! | `harsh` | twice every error of `go2` | about 4.3 m |

use minav_core::{Error, Pose2, Result};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// The odometry error model. All zero ([`OdometryModel::exact`], the default) is the truth.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OdometryModel {
    /// Standard deviation of the distance scale error, drawn once per run: odometry counts
    /// `1 + e` times each distance moved.
    pub distance_scale_sd: f64,
    /// Standard deviation of the turning scale error, drawn once per run.
    pub turn_scale_sd: f64,
    /// Standard deviation of the heading bias, rad/s, drawn once per run (a gyro's
    /// uncompensated bias): the heading turns by it every second, moving or not.
    pub heading_bias_sd_radps: f64,
    /// Heading random walk, rad per square-root second.
    pub heading_walk_rad_per_sqrt_s: f64,
    /// The fraction of a commanded move that a wall blocked which odometry counts anyway (legs
    /// or wheels slipping): 0 counts only what moved, 1 all that was commanded.
    pub wall_slip: f64,
}

impl OdometryModel {
    /// The preset names, for errors and `--help`.
    pub const PRESETS: [&'static str; 4] = ["exact", "go2", "limo", "harsh"];

    /// The truth.
    pub fn exact() -> Self {
        Self::default()
    }

    /// Legged odometry with an IMU, about 2.2 m off after a 120 m loop (see the module docs).
    pub fn go2() -> Self {
        Self {
            distance_scale_sd: 0.02,
            turn_scale_sd: 0.01,
            heading_bias_sd_radps: 0.000_25,
            heading_walk_rad_per_sqrt_s: 0.001,
            wall_slip: 0.5,
        }
    }

    /// Skid-steer wheel odometry, about 5 m off after a 120 m loop.
    pub fn limo() -> Self {
        Self {
            distance_scale_sd: 0.03,
            turn_scale_sd: 0.05,
            heading_bias_sd_radps: 0.0,
            heading_walk_rad_per_sqrt_s: 0.000_5,
            wall_slip: 0.8,
        }
    }

    /// Twice every error of [`go2`](Self::go2) (slip capped at 1).
    pub fn harsh() -> Self {
        let g = Self::go2();
        Self {
            distance_scale_sd: 2.0 * g.distance_scale_sd,
            turn_scale_sd: 2.0 * g.turn_scale_sd,
            heading_bias_sd_radps: 2.0 * g.heading_bias_sd_radps,
            heading_walk_rad_per_sqrt_s: 2.0 * g.heading_walk_rad_per_sqrt_s,
            wall_slip: (2.0 * g.wall_slip).min(1.0),
        }
    }

    /// The preset called `name` ([`PRESETS`](Self::PRESETS)).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] (`odometry`) naming the presets for any other name.
    pub fn named(name: &str) -> Result<Self> {
        match name {
            "exact" => Ok(Self::exact()),
            "go2" => Ok(Self::go2()),
            "limo" => Ok(Self::limo()),
            "harsh" => Ok(Self::harsh()),
            other => Err(Error::config(
                "odometry",
                other,
                format!("expected a preset ({}) or a TOML file of OdometryModel fields", Self::PRESETS.join(", ")),
            )),
        }
    }

    /// A preset name, or a TOML file of the model's fields (as `--odometry` takes them).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the presets for a name that is none of them and no file;
    /// the file's read or parse error, naming it; [`validate`](Self::validate)'s.
    pub fn from_arg(arg: &str) -> Result<Self> {
        let path = std::path::Path::new(arg);
        let model = if Self::PRESETS.contains(&arg) || !path.exists() {
            Self::named(arg)?
        } else {
            let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
            toml::from_str(&text).map_err(|e| Error::config("odometry", arg, e.to_string()))?
        };
        model.validate()?;
        Ok(model)
    }

    /// True when odometry is the truth.
    pub fn is_exact(&self) -> bool {
        *self == Self::exact()
    }

    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first field that is negative or not finite, or a
    /// scale or slip of 1 or more.
    pub fn validate(&self) -> Result<()> {
        for (field, v, below) in [
            ("odometry.distance_scale_sd", self.distance_scale_sd, 0.5),
            ("odometry.turn_scale_sd", self.turn_scale_sd, 0.5),
            ("odometry.heading_bias_sd_radps", self.heading_bias_sd_radps, 1.0),
            ("odometry.heading_walk_rad_per_sqrt_s", self.heading_walk_rad_per_sqrt_s, 1.0),
            ("odometry.wall_slip", self.wall_slip, 1.0 + f64::EPSILON),
        ] {
            if !(v.is_finite() && v >= 0.0 && v < below) {
                return Err(Error::config(field, v, format!("must be finite, >= 0 and below {below}")));
            }
        }
        Ok(())
    }
}

/// One run's odometry: the model's per-run errors, drawn from a seed, and the pose integrated
/// from the true motion.
#[derive(Debug)]
pub struct Odometer {
    model: OdometryModel,
    distance_scale: f64,
    turn_scale: f64,
    bias_radps: f64,
    pose: Pose2,
    rng: rand::rngs::ChaCha8Rng,
}

impl Odometer {
    /// An odometer at `start` whose per-run errors and random walk are drawn from `seed`.
    pub fn new(model: OdometryModel, start: Pose2, seed: u64) -> Self {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed);
        let mut normal = || -> f64 { StandardNormal.sample(&mut rng) };
        let (distance_scale, turn_scale, bias_radps) = if model.is_exact() {
            (1.0, 1.0, 0.0)
        } else {
            let d = 1.0 + model.distance_scale_sd * normal();
            let t = 1.0 + model.turn_scale_sd * normal();
            (d, t, model.heading_bias_sd_radps * normal())
        };
        Self { model, distance_scale, turn_scale, bias_radps, pose: start, rng }
    }

    /// The odometry pose.
    pub fn pose(&self) -> Pose2 {
        self.pose
    }

    /// This run's drawn errors: (distance scale, turning scale, heading bias rad/s).
    pub fn drawn(&self) -> (f64, f64, f64) {
        (self.distance_scale, self.turn_scale, self.bias_radps)
    }

    /// Puts the odometry at `pose` (a teleport; the per-run errors stay).
    pub fn reset(&mut self, pose: Pose2) {
        self.pose = pose;
    }

    /// One step of `dt` seconds: `moved` is the true body-frame displacement `[x, y, yaw]`
    /// (as the robot's own sensors see it, after any per-step noise), `blocked` the body-frame
    /// part of the commanded move `[x, y]` that a wall stopped.
    pub fn step(&mut self, moved: [f64; 3], blocked: [f64; 2], dt: f64) {
        let mut d = moved;
        if !self.model.is_exact() {
            let slip = self.model.wall_slip;
            d[0] = (d[0] + slip * blocked[0]) * self.distance_scale;
            d[1] = (d[1] + slip * blocked[1]) * self.distance_scale;
            let walk: f64 = StandardNormal.sample(&mut self.rng);
            d[2] = d[2] * self.turn_scale
                + self.bias_radps * dt
                + self.model.heading_walk_rad_per_sqrt_s * dt.max(0.0).sqrt() * walk;
        }
        self.pose = integrate(self.pose, d);
    }
}

/// `pose` moved by the body-frame displacement `d = [x, y, yaw]`, on the mid-step heading.
pub fn integrate(pose: Pose2, d: [f64; 3]) -> Pose2 {
    let mid = pose.yaw + 0.5 * d[2];
    let (s, c) = mid.sin_cos();
    Pose2::new(pose.x + d[0] * c - d[1] * s, pose.y + d[0] * s + d[1] * c, pose.yaw + d[2])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The end pose's distance from the start after 120 m around a 30 m square at 0.3 m/s
    /// (turning at 0.5 rad/s, 20 Hz), in free space.
    fn loop_error(model: OdometryModel, seed: u64) -> f64 {
        let start = Pose2::new(0.0, 0.0, 0.0);
        let mut odo = Odometer::new(model, start, seed);
        let dt = 0.05;
        for _ in 0..4 {
            for _ in 0..(30.0f64 / (0.3 * dt)).round() as usize {
                odo.step([0.3 * dt, 0.0, 0.0], [0.0, 0.0], dt);
            }
            let n = (std::f64::consts::FRAC_PI_2 / (0.5 * dt)).round();
            for _ in 0..n as usize {
                odo.step([0.0, 0.0, std::f64::consts::FRAC_PI_2 / n], [0.0, 0.0], dt);
            }
        }
        let p = odo.pose();
        p.x.hypot(p.y)
    }

    fn mean_loop_error(model: OdometryModel) -> f64 {
        (0..200).map(|s| loop_error(model, s)).sum::<f64>() / 200.0
    }

    #[test]
    fn presets_close_the_loop_as_far_off_as_they_say() {
        assert!(loop_error(OdometryModel::exact(), 3) < 1e-9, "exact odometry closes the loop");
        let go2 = mean_loop_error(OdometryModel::go2());
        assert!((1.7..2.7).contains(&go2), "go2: {go2:.2} m off after 120 m");
        let harsh = mean_loop_error(OdometryModel::harsh());
        assert!((1.7..2.3).contains(&(harsh / go2)), "harsh {harsh:.2} m is about twice go2's {go2:.2} m");
        let limo = mean_loop_error(OdometryModel::limo());
        assert!((4.0..6.5).contains(&limo), "limo: {limo:.2} m off after 120 m");
    }

    #[test]
    fn the_same_seed_drifts_the_same_and_another_does_not() {
        let m = OdometryModel::go2();
        assert_eq!(loop_error(m, 7).to_bits(), loop_error(m, 7).to_bits());
        assert_ne!(loop_error(m, 7).to_bits(), loop_error(m, 8).to_bits());
    }

    #[test]
    fn slip_counts_the_blocked_part_of_a_move() {
        let start = Pose2::new(1.0, 1.0, 0.0);
        let model = OdometryModel { wall_slip: 0.5, ..OdometryModel::exact() };
        let mut odo = Odometer::new(model, start, 0);
        // Pushing against a wall: nothing moved, 0.1 m commanded.
        odo.step([0.0, 0.0, 0.0], [0.1, 0.0], 0.05);
        let (scale, _, _) = odo.drawn();
        assert!((odo.pose().x - (1.0 + 0.05 * scale)).abs() < 1e-12, "{:?}", odo.pose());
        // Exact odometry counts only what moved.
        let mut exact = Odometer::new(OdometryModel::exact(), start, 0);
        exact.step([0.0, 0.0, 0.0], [0.1, 0.0], 0.05);
        assert_eq!(exact.pose(), start);
    }

    #[test]
    fn a_model_is_read_from_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("odometry.toml");
        std::fs::write(&path, "distance_scale_sd = 0.05\nwall_slip = 1.0\n").unwrap();
        let m = OdometryModel::from_arg(path.to_str().unwrap()).unwrap();
        assert_eq!(m, OdometryModel { distance_scale_sd: 0.05, wall_slip: 1.0, ..OdometryModel::exact() });
        std::fs::write(&path, "distance_scale = 0.05\n").unwrap();
        let e = OdometryModel::from_arg(path.to_str().unwrap()).unwrap_err().to_string();
        assert!(e.contains("distance_scale"), "{e}");
        assert_eq!(OdometryModel::from_arg("go2").unwrap(), OdometryModel::go2());
    }

    #[test]
    fn presets_are_named_and_bad_fields_are_refused() {
        for name in OdometryModel::PRESETS {
            OdometryModel::named(name).unwrap().validate().unwrap();
        }
        let e = OdometryModel::named("spot").unwrap_err().to_string();
        assert!(e.contains("go2") && e.contains("harsh"), "{e}");
        let bad = OdometryModel { wall_slip: 1.5, ..OdometryModel::go2() };
        assert!(bad.validate().unwrap_err().to_string().contains("wall_slip"));
        let bad = OdometryModel { heading_walk_rad_per_sqrt_s: f64::NAN, ..OdometryModel::go2() };
        assert!(bad.validate().unwrap_err().to_string().contains("heading_walk"));
    }
}
