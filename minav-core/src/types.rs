//! The shared value types: actions, velocity limits, poses, images and observations.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// A normalised body-frame velocity command, each component in [-1, 1].
///
/// `vx` is forward, `vy` is to the left and `wz` is counter-clockwise yaw rate, each a
/// fraction of the robot's [`VelocityLimits`]. The constructor rejects NaN, infinities and
/// values outside [-1, 1], so a value of this type is always safe to scale and send.
///
/// ```
/// use minav_core::Action;
/// let a = Action::new(0.5, 0.0, -1.0)?;
/// assert_eq!(a.to_array(), [0.5, 0.0, -1.0]);
/// assert!(Action::new(f32::NAN, 0.0, 0.0).is_err());
/// assert!(Action::new(1.5, 0.0, 0.0).is_err());
/// # Ok::<(), minav_core::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Action {
    vx: f32,
    vy: f32,
    wz: f32,
}

impl Action {
    /// The zero action: stand still.
    pub const ZERO: Action = Action { vx: 0.0, vy: 0.0, wz: 0.0 };

    /// A validated action.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidAction`] naming the first component that is not finite or not in [-1, 1].
    pub fn new(vx: f32, vy: f32, wz: f32) -> Result<Self> {
        for (component, value) in [("vx", vx), ("vy", vy), ("wz", wz)] {
            if !value.is_finite() || !(-1.0..=1.0).contains(&value) {
                return Err(Error::InvalidAction { component, value });
            }
        }
        Ok(Self { vx, vy, wz })
    }

    /// A validated action from `[vx, vy, wz]`.
    ///
    /// # Errors
    ///
    /// As [`Action::new`].
    pub fn from_array(a: [f32; 3]) -> Result<Self> {
        Self::new(a[0], a[1], a[2])
    }

    /// Clamps finite components into [-1, 1].
    ///
    /// # Errors
    ///
    /// [`Error::InvalidAction`] if any component is NaN or infinite: those are never guessed.
    pub fn clamped(vx: f32, vy: f32, wz: f32) -> Result<Self> {
        for (component, value) in [("vx", vx), ("vy", vy), ("wz", wz)] {
            if !value.is_finite() {
                return Err(Error::InvalidAction { component, value });
            }
        }
        Ok(Self { vx: vx.clamp(-1.0, 1.0), vy: vy.clamp(-1.0, 1.0), wz: wz.clamp(-1.0, 1.0) })
    }

    /// Forward component, in [-1, 1].
    pub fn vx(&self) -> f32 {
        self.vx
    }

    /// Leftward component, in [-1, 1].
    pub fn vy(&self) -> f32 {
        self.vy
    }

    /// Yaw-rate component (counter-clockwise positive), in [-1, 1].
    pub fn wz(&self) -> f32 {
        self.wz
    }

    /// `[vx, vy, wz]`.
    pub fn to_array(&self) -> [f32; 3] {
        [self.vx, self.vy, self.wz]
    }

    /// Scales the normalised action by `limits` into SI units (m/s, m/s, rad/s).
    pub fn to_velocity(&self, limits: &VelocityLimits) -> [f64; 3] {
        [f64::from(self.vx) * limits.vx_mps, f64::from(self.vy) * limits.vy_mps, f64::from(self.wz) * limits.wz_radps]
    }

    /// True when every component is exactly zero.
    pub fn is_zero(&self) -> bool {
        self.vx == 0.0 && self.vy == 0.0 && self.wz == 0.0
    }
}

impl<'de> Deserialize<'de> for Action {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Raw {
            vx: f32,
            vy: f32,
            wz: f32,
        }
        let raw = Raw::deserialize(d)?;
        Action::new(raw.vx, raw.vy, raw.wz).map_err(serde::de::Error::custom)
    }
}

impl TryFrom<[f32; 3]> for Action {
    type Error = Error;
    fn try_from(a: [f32; 3]) -> Result<Self> {
        Self::from_array(a)
    }
}

/// A robot's top speeds: what an [`Action`] component of 1 means.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VelocityLimits {
    /// Top forward/backward speed, m/s.
    pub vx_mps: f64,
    /// Top sideways speed, m/s (0 for a robot that cannot strafe).
    pub vy_mps: f64,
    /// Top yaw rate, rad/s.
    pub wz_radps: f64,
}

impl Default for VelocityLimits {
    /// 0.5 m/s, 0.5 m/s, 1.0 rad/s: the simulator's defaults.
    fn default() -> Self {
        Self { vx_mps: 0.5, vy_mps: 0.5, wz_radps: 1.0 }
    }
}

impl VelocityLimits {
    /// Validated limits.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] if a limit is negative or not finite, or if `vx_mps` or
    /// `wz_radps` is zero.
    pub fn new(vx_mps: f64, vy_mps: f64, wz_radps: f64) -> Result<Self> {
        let limits = Self { vx_mps, vy_mps, wz_radps };
        limits.validate()?;
        Ok(limits)
    }

    /// Checks the limits as [`VelocityLimits::new`] does.
    ///
    /// # Errors
    ///
    /// As [`VelocityLimits::new`].
    pub fn validate(&self) -> Result<()> {
        for (field, v) in [("vx_mps", self.vx_mps), ("vy_mps", self.vy_mps), ("wz_radps", self.wz_radps)] {
            if !v.is_finite() || v < 0.0 {
                return Err(Error::config(field, v, "must be finite and >= 0"));
            }
        }
        if self.vx_mps == 0.0 {
            return Err(Error::config("vx_mps", self.vx_mps, "must be > 0"));
        }
        if self.wz_radps == 0.0 {
            return Err(Error::config("wz_radps", self.wz_radps, "must be > 0"));
        }
        Ok(())
    }

    /// The top planar speed, m/s: the speed used for the best possible time T* = length / speed.
    pub fn top_speed_mps(&self) -> f64 {
        self.vx_mps.max(self.vy_mps)
    }
}

/// A planar pose: position in metres and heading (yaw) in radians, counter-clockwise from +x.
///
/// Converts to and from [`nalgebra::Isometry2`] for composition and inversion.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose2 {
    /// x, metres.
    pub x: f64,
    /// y, metres.
    pub y: f64,
    /// Heading, radians, wrapped to (-pi, pi] by the constructors.
    pub yaw: f64,
}

impl Pose2 {
    /// A pose with its yaw wrapped to (-pi, pi].
    pub fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self { x, y, yaw: wrap_angle(yaw) }
    }

    /// The same pose as a nalgebra isometry.
    pub fn to_isometry(&self) -> nalgebra::Isometry2<f64> {
        nalgebra::Isometry2::new(nalgebra::Vector2::new(self.x, self.y), self.yaw)
    }

    /// The pose of a nalgebra isometry.
    pub fn from_isometry(iso: &nalgebra::Isometry2<f64>) -> Self {
        Self::new(iso.translation.x, iso.translation.y, iso.rotation.angle())
    }

    /// `self * other`: `other` expressed in this pose's frame, moved to the world frame.
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        Self::from_isometry(&(self.to_isometry() * other.to_isometry()))
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Pose2 {
        Self::from_isometry(&self.to_isometry().inverse())
    }

    /// Euclidean distance between the positions, metres.
    pub fn distance(&self, other: &Pose2) -> f64 {
        (self.x - other.x).hypot(self.y - other.y)
    }

    /// True when x, y and yaw are all finite.
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.yaw.is_finite()
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    if !a.is_finite() {
        return a;
    }
    let mut r = a.rem_euclid(TAU);
    if r > PI {
        r -= TAU;
    }
    r
}

/// An 8-bit RGB image, rows top to bottom, pixels left to right, channels R, G, B.
#[derive(Clone, PartialEq, Eq)]
pub struct RgbImage {
    width: u32,
    height: u32,
    data: Vec<u8>,
}

impl std::fmt::Debug for RgbImage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "RgbImage({}x{})", self.width, self.height)
    }
}

impl RgbImage {
    /// An image from packed RGB bytes.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] if `data.len() != width * height * 3` or a side is zero.
    pub fn new(width: u32, height: u32, data: Vec<u8>) -> Result<Self> {
        let expected = width as usize * height as usize * 3;
        if width == 0 || height == 0 || data.len() != expected {
            return Err(Error::shape(
                "RgbImage data",
                format!("{width}x{height}x3 = {expected} bytes, both sides > 0"),
                format!("{} bytes", data.len()),
            ));
        }
        Ok(Self { width, height, data })
    }

    /// An image of one colour.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] if a side is zero.
    pub fn filled(width: u32, height: u32, rgb: [u8; 3]) -> Result<Self> {
        let data = rgb.iter().copied().cycle().take(width as usize * height as usize * 3).collect();
        Self::new(width, height, data)
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The packed RGB bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.data
    }

    /// The packed RGB bytes, mutably (the size cannot change).
    pub fn as_bytes_mut(&mut self) -> &mut [u8] {
        &mut self.data
    }

    /// Consumes the image, returning its bytes.
    pub fn into_bytes(self) -> Vec<u8> {
        self.data
    }

    /// The pixel at column `x`, row `y`.
    ///
    /// # Panics
    ///
    /// If the pixel is outside the image.
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        assert!(x < self.width && y < self.height, "pixel ({x}, {y}) outside {}x{}", self.width, self.height);
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Encodes the image as a baseline JPEG at `quality` (1 to 100). Deterministic: the same
    /// image and quality always give the same bytes.
    ///
    /// # Errors
    ///
    /// [`Error::Image`] if the image is larger than 65,535 pixels on a side.
    pub fn to_jpeg(&self, quality: u8) -> Result<Vec<u8>> {
        let (w, h) = (u16::try_from(self.width), u16::try_from(self.height));
        let (Ok(w), Ok(h)) = (w, h) else {
            return Err(Error::Image(format!("{}x{} is too large for JPEG", self.width, self.height)));
        };
        let mut out = Vec::with_capacity(self.data.len() / 8);
        let encoder = jpeg_encoder::Encoder::new(&mut out, quality.clamp(1, 100));
        encoder
            .encode(&self.data, w, h, jpeg_encoder::ColorType::Rgb)
            .map_err(|e| Error::Image(format!("JPEG encoding failed: {e}")))?;
        Ok(out)
    }

    /// Decodes a JPEG (baseline or progressive, any colour space) into RGB.
    ///
    /// # Errors
    ///
    /// [`Error::Image`] if the bytes are not a decodable JPEG.
    pub fn from_jpeg(bytes: &[u8]) -> Result<Self> {
        use zune_jpeg::zune_core::{bytestream::ZCursor, colorspace::ColorSpace, options::DecoderOptions};
        let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
        let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
        let data = decoder.decode().map_err(|e| Error::Image(format!("JPEG decoding failed: {e:?}")))?;
        let (w, h) = decoder.dimensions().ok_or_else(|| Error::Image("JPEG decoding gave no dimensions".into()))?;
        Self::new(w as u32, h as u32, data).map_err(|e| Error::Image(format!("JPEG decoded to a bad buffer: {e}")))
    }
}

/// A planar range scan in the robot's body frame (like ROS `sensor_msgs/LaserScan`): ray `i`
/// points at `angle_min_rad + i * angle_increment_rad`, counter-clockwise from the robot's front,
/// and `ranges_m[i]` is the distance from the sensor (at the robot's centre) to the first
/// obstacle, or `f32::INFINITY` where nothing was seen within range.
#[derive(Debug, Clone, PartialEq)]
pub struct Scan {
    /// The angle of the first ray, radians.
    pub angle_min_rad: f32,
    /// The angle between consecutive rays, radians.
    pub angle_increment_rad: f32,
    /// One distance per ray, metres.
    pub ranges_m: Vec<f32>,
}

impl Scan {
    /// The body-frame angle of ray `i`, radians.
    pub fn angle(&self, i: usize) -> f32 {
        self.angle_min_rad + i as f32 * self.angle_increment_rad
    }

    /// The nearest distance over all rays (`INFINITY` for an empty scan), ignoring NaN.
    pub fn nearest(&self) -> f32 {
        self.ranges_m.iter().copied().filter(|r| !r.is_nan()).fold(f32::INFINITY, f32::min)
    }

    /// The nearest distance among rays within `half_width_rad` of `bearing_rad` (body frame).
    pub fn nearest_within(&self, bearing_rad: f32, half_width_rad: f32) -> f32 {
        let mut best = f32::INFINITY;
        for (i, &r) in self.ranges_m.iter().enumerate() {
            let d = wrap_angle(f64::from(self.angle(i) - bearing_rad)).abs() as f32;
            if d <= half_width_rad && !r.is_nan() {
                best = best.min(r);
            }
        }
        best
    }

    /// True if some ray within `half_width_rad` of `bearing_rad` holds a reading (not NaN):
    /// the scan says something about that direction, even if only that it is clear.
    pub fn covers(&self, bearing_rad: f32, half_width_rad: f32) -> bool {
        self.ranges_m.iter().enumerate().any(|(i, r)| {
            !r.is_nan() && wrap_angle(f64::from(self.angle(i) - bearing_rad)).abs() as f32 <= half_width_rad
        })
    }
}

/// What a robot reports at one instant. Build one with [`Observation::new`] and set what the
/// robot knows (`Observation { pose: Some(p), ..Observation::new(t, frame) }`), so that fields
/// added later keep their "unknown" default.
#[derive(Debug, Clone)]
pub struct Observation {
    /// The robot's clock, seconds (simulated time in the simulator).
    pub timestamp_s: f64,
    /// The latest camera frame.
    pub frame: RgbImage,
    /// The odometry pose, if the robot has one.
    pub pose: Option<Pose2>,
    /// The nearest obstacle distance in metres (LiDAR or range sensor), if known.
    pub nearest_obstacle_m: Option<f32>,
    /// The range scan, if the robot has one (the safety layer then stops only translation
    /// towards obstacles, not away from them).
    pub scan: Option<Scan>,
    /// The body velocity the robot measured (v_x, v_y in m/s, omega_z in rad/s), if it reports
    /// one: what it did, beside the action it was given.
    pub velocity: Option<[f32; 3]>,
    /// When the camera captured `frame`, on the robot's clock (as `timestamp_s`), if the device
    /// says.
    pub frame_captured_s: Option<f64>,
    /// The true pose, where a simulator knows it and `pose` (its odometry) differs from it:
    /// recorded for measuring the odometry's error, never for learning or acting.
    pub true_pose: Option<Pose2>,
}

impl Observation {
    /// `frame` at `timestamp_s`, with everything else unknown.
    pub fn new(timestamp_s: f64, frame: RgbImage) -> Self {
        Self {
            timestamp_s,
            frame,
            pose: None,
            nearest_obstacle_m: None,
            scan: None,
            velocity: None,
            frame_captured_s: None,
            true_pose: None,
        }
    }
}
