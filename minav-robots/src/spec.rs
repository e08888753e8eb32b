//! A robot as data: which robot, with its driver's settings, opened by [`RobotSpec::open`].
//!
//! Written as TOML or JSON with a `robot` tag beside the driver's own fields, so that a robot
//! is one table in a config file:
//!
//! ```
//! use minav_robots::spec::RobotSpec;
//!
//! let spec: RobotSpec = toml::from_str("robot = \"sim\"\nlayout = \"standard\"\nseed = 3\n").unwrap();
//! let RobotSpec::Sim(sim) = &spec else { unreachable!() };
//! assert_eq!((sim.layout.as_str(), sim.seed), ("standard", 3));
//! let mut robot = spec.open().unwrap();
//! assert_eq!(robot.observe().unwrap().frame.width(), sim.camera.width);
//! ```

use minav_core::{Result, Robot};
use serde::{Deserialize, Serialize};

use crate::safety::SafetyConfig;
use crate::sim::{SimConfig, SimRobot};

/// Which robot, with its driver's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "robot", rename_all = "lowercase")]
#[non_exhaustive]
pub enum RobotSpec {
    /// The built-in simulator ([`SimRobot`]).
    Sim(SimConfig),
    /// A Unitree Go2 over DDS ([`Go2Robot`](crate::go2::Go2Robot), feature `go2`), its front
    /// camera over the robot's video topic.
    #[cfg(feature = "go2")]
    Go2(crate::go2::Go2Config),
    /// An AgileX Limo ([`LimoRobot`](crate::limo::LimoRobot), feature `limo`) with its colour
    /// camera as a V4L2 MJPEG device.
    #[cfg(feature = "limo")]
    Limo(LimoSpec),
}

/// A Limo: the driver's settings and the camera it sees through.
#[cfg(feature = "limo")]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimoSpec {
    /// The driver's settings ([`LimoConfig`](crate::limo::LimoConfig)); its `lidar_port` must
    /// be set, or the safety layer has nothing to stop before.
    #[serde(default)]
    pub driver: crate::limo::LimoConfig,
    /// The colour camera's V4L2 device, e.g. `/dev/video0`.
    pub camera: String,
    /// The MJPEG capture size asked of the camera, `[width, height]`. Default 640x480.
    #[serde(default = "default_capture")]
    pub capture: [u32; 2],
}

#[cfg(feature = "limo")]
fn default_capture() -> [u32; 2] {
    [640, 480]
}

impl RobotSpec {
    /// `"sim"`, `"go2"` or `"limo"`, as the tag is written.
    pub fn kind(&self) -> &'static str {
        match self {
            RobotSpec::Sim(_) => "sim",
            #[cfg(feature = "go2")]
            RobotSpec::Go2(_) => "go2",
            #[cfg(feature = "limo")]
            RobotSpec::Limo(_) => "limo",
        }
    }

    /// The obstacle stop for this robot: the simulator's [`SafetyConfig::default`], or the one
    /// in the driver's config (which streams every command through it), by default sized from
    /// the robot's footprint and sensor mounting (`Go2Config::default_safety`,
    /// `LimoConfig::default_safety`).
    pub fn safety(&self) -> SafetyConfig {
        match self {
            RobotSpec::Sim(_) => SafetyConfig::default(),
            #[cfg(feature = "go2")]
            RobotSpec::Go2(config) => config.safety,
            #[cfg(feature = "limo")]
            RobotSpec::Limo(spec) => spec.driver.safety,
        }
    }

    /// The spec with `safety` as its obstacle stop (the driver's, for a hardware robot; the
    /// simulator has none of its own: put it behind a [`SafetyLayer`](crate::safety::SafetyLayer)
    /// with the same config).
    #[must_use]
    #[cfg_attr(not(any(feature = "go2", feature = "limo")), allow(unused_variables))]
    pub fn with_safety(mut self, safety: SafetyConfig) -> Self {
        match &mut self {
            RobotSpec::Sim(_) => {}
            #[cfg(feature = "go2")]
            RobotSpec::Go2(config) => config.safety = safety,
            #[cfg(feature = "limo")]
            RobotSpec::Limo(spec) => spec.driver.safety = safety,
        }
        self
    }

    /// Opens the robot. A hardware driver waits for its robot's first state (its startup
    /// timeout) before it returns. Put the robot behind a
    /// [`SafetyLayer`](crate::safety::SafetyLayer) before commanding it.
    ///
    /// # Errors
    ///
    /// The simulator's config errors (a layout that does not parse); the driver's errors (no
    /// robot on the wire, a port that cannot be opened); [`Error::InvalidConfig`](minav_core::Error::InvalidConfig) for a Limo
    /// without its LiDAR port, or with a camera where V4L2 capture is not built (other than
    /// 64-bit Linux).
    pub fn open(&self) -> Result<Box<dyn Robot>> {
        match self {
            RobotSpec::Sim(config) => Ok(Box::new(SimRobot::new(config.clone())?)),
            #[cfg(feature = "go2")]
            RobotSpec::Go2(config) => Ok(Box::new(crate::go2::Go2Robot::open(config.clone(), None)?)),
            #[cfg(feature = "limo")]
            RobotSpec::Limo(spec) => {
                if spec.driver.lidar_port.is_none() {
                    return Err(minav_core::Error::config(
                        "driver.lidar_port",
                        "none",
                        "the Limo needs its LiDAR's serial port (e.g. /dev/ydlidar): without it the safety layer cannot \
                         stop before obstacles",
                    ));
                }
                let camera = open_camera(&spec.camera, spec.capture)?;
                Ok(Box::new(crate::limo::LimoRobot::open(spec.driver.clone(), camera)?))
            }
        }
    }
}

#[cfg(all(feature = "limo", target_os = "linux", target_pointer_width = "64"))]
fn open_camera(device: &str, [width, height]: [u32; 2]) -> Result<Box<dyn crate::camera::FrameSource>> {
    Ok(Box::new(crate::v4l2::V4l2Camera::open(device, width, height)?))
}

#[cfg(all(feature = "limo", not(all(target_os = "linux", target_pointer_width = "64"))))]
fn open_camera(device: &str, _: [u32; 2]) -> Result<Box<dyn crate::camera::FrameSource>> {
    Err(minav_core::Error::config("camera", device, "V4L2 capture is built only for 64-bit Linux"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sim_spec_reads_back_from_its_toml_and_opens() {
        let spec = RobotSpec::Sim(SimConfig { layout: "complex".into(), seed: 4, ..SimConfig::default() });
        let text = toml::to_string(&spec).unwrap();
        assert!(text.starts_with("robot = \"sim\""), "{text}");
        assert_eq!(toml::from_str::<RobotSpec>(&text).unwrap(), spec);
        assert_eq!(spec.kind(), "sim");
        assert_eq!(spec.open().unwrap().name(), "sim:complex");
        let e = toml::from_str::<RobotSpec>("robot = \"roomba\"\n").unwrap_err().to_string();
        assert!(e.contains("roomba"), "{e}");
        let e = toml::from_str::<RobotSpec>("robot = \"sim\"\nlayuot = \"simple\"\n").unwrap_err().to_string();
        assert!(e.contains("layuot"), "{e}");
    }

    #[cfg(feature = "limo")]
    #[test]
    fn a_limo_without_its_lidar_is_refused_before_any_port_is_opened() {
        let spec: RobotSpec = toml::from_str("robot = \"limo\"\ncamera = \"/dev/video-none\"\n").unwrap();
        assert_eq!(spec.kind(), "limo");
        let e = spec.open().err().unwrap().to_string();
        assert!(e.contains("lidar_port") && e.contains("safety layer"), "{e}");
    }

    #[cfg(feature = "go2")]
    #[test]
    fn a_go2_spec_is_the_drivers_config() {
        let spec: RobotSpec = toml::from_str("robot = \"go2\"\ndomain = 3\n").unwrap();
        let RobotSpec::Go2(config) = &spec else { panic!("{spec:?}") };
        assert_eq!(config.domain, 3);
        assert_eq!(spec.kind(), "go2");
    }
}
