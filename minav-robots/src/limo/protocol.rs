//! The Limo chassis serial protocol (AgileX's `limo_ros` driver): 14-byte frames, big-endian fields.
//!
//! ```text
//! 0: 0x55  1: 0x0E (length)  2-3: id (BE)  4-11: data[0..8]  12: count  13: sum(data) & 0xFF
//! ```
//!
//! Header, length, id and count are not part of the checksum; the count is stored on receive
//! and sent as 0. [`FrameDecoder`] resynchronises after garbage: it scans for 0x55, requires
//! the length byte, and on a bad checksum drops only that 0x55 and scans on, so a 0x55 inside
//! a payload never swallows the next good frame.
//!
//! Pure codec: no I/O here. The serial driver (feature `limo`) is `LimoRobot` in the parent module.

use std::f64::consts::PI;

/// Bytes in one frame.
pub const FRAME_LEN: usize = 14;
/// The start byte.
pub const START: u8 = 0x55;
/// The length byte (always 14).
pub const LENGTH: u8 = 0x0E;

/// Host to base: motion command.
pub const ID_MOTION_COMMAND: u16 = 0x111;
/// Base to host: system state (status, battery, errors, motion mode).
pub const ID_SYSTEM_STATE: u16 = 0x211;
/// Base to host: motion state (measured velocities and steering).
pub const ID_MOTION_STATE: u16 = 0x221;
/// Base to host: wheel odometry (units UNCONFIRMED, probably mm).
pub const ID_WHEEL_ODOMETRY: u16 = 0x311;
/// Base to host: accelerometer, int16 / 100.
pub const ID_ACCEL: u16 = 0x321;
/// Base to host: gyroscope, int16 / 100 deg/s.
pub const ID_GYRO: u16 = 0x322;
/// Base to host: Euler angles yaw, pitch, roll, int16 / 100 deg.
pub const ID_EULER: u16 = 0x323;
/// Host to base: control mode config (enables commanded control, optionally mecanum).
pub const ID_CONTROL_MODE: u16 = 0x421;

/// The Limo's wheelbase, metres (Ackermann geometry).
pub const WHEELBASE_M: f64 = 0.2;
/// The Limo's track width, metres (Ackermann geometry).
pub const TRACK_M: f64 = 0.172;
/// The largest inner wheel angle, radians (28 degrees, pylimo's `max_inner_angle`).
pub const MAX_INNER_ANGLE_RAD: f64 = 0.48869;
/// The command's steering field is the inner wheel angle divided by this.
pub const STEERING_COMMAND_DIVISOR: f64 = 1.64;

/// One 14-byte frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    /// The message id.
    pub id: u16,
    /// The eight data bytes.
    pub data: [u8; 8],
    /// The count byte (stored on receive, sent as 0 by the host).
    pub count: u8,
}

/// The checksum of eight data bytes: their sum modulo 256.
pub fn checksum(data: &[u8; 8]) -> u8 {
    data.iter().fold(0u8, |s, &b| s.wrapping_add(b))
}

impl Frame {
    /// A frame with count 0.
    pub fn new(id: u16, data: [u8; 8]) -> Self {
        Self { id, data, count: 0 }
    }

    /// The frame's wire bytes.
    pub fn encode(&self) -> [u8; FRAME_LEN] {
        let mut out = [0u8; FRAME_LEN];
        out[0] = START;
        out[1] = LENGTH;
        out[2..4].copy_from_slice(&self.id.to_be_bytes());
        out[4..12].copy_from_slice(&self.data);
        out[12] = self.count;
        out[13] = checksum(&self.data);
        out
    }

    fn i16_at(&self, i: usize) -> i16 {
        i16::from_be_bytes([self.data[i], self.data[i + 1]])
    }

    fn u16_at(&self, i: usize) -> u16 {
        u16::from_be_bytes([self.data[i], self.data[i + 1]])
    }
}

/// What a [`FrameDecoder`] has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Good frames returned.
    pub frames: u64,
    /// Candidate frames dropped for a bad checksum.
    pub bad_checksums: u64,
    /// Bytes skipped while looking for a frame start.
    pub skipped_bytes: u64,
}

/// A streaming frame decoder that resynchronises after garbage.
#[derive(Debug, Clone, Default)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    stats: DecoderStats,
}

impl FrameDecoder {
    /// An empty decoder.
    pub fn new() -> Self {
        Self::default()
    }

    /// What the decoder has seen so far.
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Feeds bytes; appends every complete, valid frame to `out` in order.
    pub fn push(&mut self, bytes: &[u8], out: &mut Vec<Frame>) {
        self.buf.extend_from_slice(bytes);
        let mut i = 0;
        while i < self.buf.len() {
            if self.buf[i] != START {
                i += 1;
                self.stats.skipped_bytes += 1;
                continue;
            }
            if i + 1 < self.buf.len() && self.buf[i + 1] != LENGTH {
                i += 1;
                self.stats.skipped_bytes += 1;
                continue;
            }
            if i + FRAME_LEN > self.buf.len() {
                break;
            }
            let f = &self.buf[i..i + FRAME_LEN];
            let data: [u8; 8] = f[4..12].try_into().expect("eight bytes");
            if checksum(&data) != f[13] {
                self.stats.bad_checksums += 1;
                self.stats.skipped_bytes += 1;
                i += 1;
                continue;
            }
            out.push(Frame { id: u16::from_be_bytes([f[2], f[3]]), data, count: f[12] });
            self.stats.frames += 1;
            i += FRAME_LEN;
        }
        self.buf.drain(..i);
    }
}

/// The chassis's motion mode, as reported in the system state (data byte 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MotionMode {
    /// Four-wheel differential (also the tracked configuration): lateral velocity is ignored.
    Differential,
    /// Ackermann steering: no turning on the spot; yaw rate comes from steering.
    Ackermann,
    /// Mecanum wheels: lateral velocity is used.
    Mecanum,
}

impl MotionMode {
    /// The mode for a reported byte (0x00, 0x01, 0x02), `None` for anything else (0xFF is
    /// "unknown").
    pub fn from_byte(b: u8) -> Option<Self> {
        match b {
            0x00 => Some(Self::Differential),
            0x01 => Some(Self::Ackermann),
            0x02 => Some(Self::Mecanum),
            _ => None,
        }
    }

    /// The reported byte for this mode.
    pub fn to_byte(self) -> u8 {
        match self {
            Self::Differential => 0x00,
            Self::Ackermann => 0x01,
            Self::Mecanum => 0x02,
        }
    }
}

/// The four int16 fields of a motion command (0x111) or motion state (0x221), in thousandths
/// of their SI unit: linear m/s, angular rad/s, lateral m/s, steering (see [`Self::steering`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Motion {
    /// Linear velocity, mm/s.
    pub linear: i16,
    /// Angular velocity, mrad/s.
    pub angular: i16,
    /// Lateral velocity, mm/s.
    pub lateral: i16,
    /// Steering field, thousandths (command: inner wheel angle / 1.64 in rad).
    pub steering: i16,
}

fn milli(v: f64) -> i16 {
    // Truncation towards zero as the C++ driver's cast; saturating for out-of-range values.
    (v * 1000.0).trunc().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
}

impl Motion {
    /// From SI values (m/s, rad/s, m/s, steering field), each times 1000 and truncated.
    pub fn from_si(linear_mps: f64, angular_radps: f64, lateral_mps: f64, steering: f64) -> Self {
        Self {
            linear: milli(linear_mps),
            angular: milli(angular_radps),
            lateral: milli(lateral_mps),
            steering: milli(steering),
        }
    }

    /// Linear velocity, m/s.
    pub fn linear_mps(&self) -> f64 {
        f64::from(self.linear) / 1000.0
    }

    /// Angular velocity, rad/s.
    pub fn angular_radps(&self) -> f64 {
        f64::from(self.angular) / 1000.0
    }

    /// Lateral velocity, m/s.
    pub fn lateral_mps(&self) -> f64 {
        f64::from(self.lateral) / 1000.0
    }

    /// The steering field / 1000.
    pub fn steering(&self) -> f64 {
        f64::from(self.steering) / 1000.0
    }

    /// The inner wheel angle a motion *state* reports, rad: positive readings times 2.47,
    /// others times 1.64 (as the reference driver).
    pub fn reported_inner_angle_rad(&self) -> f64 {
        let s = self.steering();
        if s > 0.0 { s * 2.47 } else { s * 1.64 }
    }

    fn data(&self) -> [u8; 8] {
        let mut d = [0u8; 8];
        for (k, v) in [self.linear, self.angular, self.lateral, self.steering].into_iter().enumerate() {
            d[2 * k..2 * k + 2].copy_from_slice(&v.to_be_bytes());
        }
        d
    }

    fn from_frame(f: &Frame) -> Self {
        Self { linear: f.i16_at(0), angular: f.i16_at(2), lateral: f.i16_at(4), steering: f.i16_at(6) }
    }
}

/// The system state (0x211).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SystemState {
    /// Vehicle state byte.
    pub vehicle_state: u8,
    /// Control mode byte (value meanings UNCONFIRMED).
    pub control_mode: u8,
    /// Battery voltage in 0.1 V.
    pub battery_dv: u16,
    /// Error bits (see [`SystemState::errors`]).
    pub error_code: u16,
    /// Motion mode byte (see [`MotionMode::from_byte`]).
    pub motion_mode: u8,
}

/// The error bits of [`SystemState::error_code`] and their meanings.
pub const ERROR_BITS: [(u16, &str); 8] = [
    (0x0001, "low battery (error)"),
    (0x0002, "low battery (warning)"),
    (0x0004, "remote control lost"),
    (0x0008, "motor driver 1 error"),
    (0x0010, "motor driver 2 error"),
    (0x0020, "motor driver 3 error"),
    (0x0040, "motor driver 4 error"),
    (0x0100, "drive status error"),
];

/// The error bits that stop the driver by default: low battery (error), the four motor
/// drivers and the drive status. The low-battery warning and "remote control lost" (set on a
/// base used without its remote, UNCONFIRMED) are reported but do not stop it.
pub const DEFAULT_FAULT_MASK: u16 = 0x0001 | 0x0008 | 0x0010 | 0x0020 | 0x0040 | 0x0100;

impl SystemState {
    /// Battery voltage, volts.
    pub fn battery_v(&self) -> f64 {
        f64::from(self.battery_dv) / 10.0
    }

    /// The meanings of the set error bits (unknown bits as hex).
    pub fn errors(&self) -> Vec<String> {
        let mut out: Vec<String> =
            ERROR_BITS.iter().filter(|(b, _)| self.error_code & b != 0).map(|(_, s)| (*s).to_string()).collect();
        let known = ERROR_BITS.iter().fold(0, |m, (b, _)| m | b);
        if self.error_code & !known != 0 {
            out.push(format!("unknown error bits {:#06x}", self.error_code & !known));
        }
        out
    }

    /// True when an error bit in `mask` is set (see [`DEFAULT_FAULT_MASK`]).
    pub fn is_fault(&self, mask: u16) -> bool {
        self.error_code & mask != 0
    }

    /// The reported motion mode, if known.
    pub fn mode(&self) -> Option<MotionMode> {
        MotionMode::from_byte(self.motion_mode)
    }
}

/// Euler angles (0x323) in hundredths of a degree.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Euler {
    /// Yaw, 0.01 degree.
    pub yaw: i16,
    /// Pitch, 0.01 degree.
    pub pitch: i16,
    /// Roll, 0.01 degree.
    pub roll: i16,
}

impl Euler {
    /// Yaw in radians.
    pub fn yaw_rad(&self) -> f64 {
        f64::from(self.yaw) / 100.0 * PI / 180.0
    }
}

/// A decoded chassis message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    /// 0x111, host to base.
    MotionCommand(Motion),
    /// 0x421, host to base: enable commanded control (and mecanum when `mecanum`).
    ControlMode {
        /// Announce the mecanum configuration (data byte 2 = 1).
        mecanum: bool,
    },
    /// 0x211.
    SystemState(SystemState),
    /// 0x221.
    MotionState(Motion),
    /// 0x311: left and right wheel odometry (int32, units UNCONFIRMED).
    WheelOdometry {
        /// Left wheel.
        left: i32,
        /// Right wheel.
        right: i32,
    },
    /// 0x321: accelerometer x, y, z in 0.01 units.
    Accel([i16; 3]),
    /// 0x322: gyroscope x, y, z in 0.01 deg/s.
    Gyro([i16; 3]),
    /// 0x323.
    Euler(Euler),
    /// Any other id (kept, not interpreted).
    Other(Frame),
}

fn three(f: &Frame) -> [i16; 3] {
    [f.i16_at(0), f.i16_at(2), f.i16_at(4)]
}

fn three_data(v: [i16; 3]) -> [u8; 8] {
    let mut d = [0u8; 8];
    for (k, x) in v.into_iter().enumerate() {
        d[2 * k..2 * k + 2].copy_from_slice(&x.to_be_bytes());
    }
    d
}

impl Message {
    /// Interprets a frame by its id. Unknown ids, and control-mode frames that are not the two
    /// documented payloads, come back as [`Message::Other`].
    pub fn from_frame(f: &Frame) -> Self {
        match f.id {
            ID_MOTION_COMMAND => Self::MotionCommand(Motion::from_frame(f)),
            ID_MOTION_STATE => Self::MotionState(Motion::from_frame(f)),
            ID_CONTROL_MODE if f.data[0] == 1 && f.data[1] == 0 && f.data[3..] == [0; 5] && f.data[2] <= 1 => {
                Self::ControlMode { mecanum: f.data[2] == 1 }
            }
            ID_SYSTEM_STATE if f.data[7] == 0 => Self::SystemState(SystemState {
                vehicle_state: f.data[0],
                control_mode: f.data[1],
                battery_dv: f.u16_at(2),
                error_code: f.u16_at(4),
                motion_mode: f.data[6],
            }),
            ID_WHEEL_ODOMETRY => Self::WheelOdometry {
                left: i32::from_be_bytes(f.data[0..4].try_into().expect("4")),
                right: i32::from_be_bytes(f.data[4..8].try_into().expect("4")),
            },
            ID_ACCEL if f.data[6..] == [0, 0] => Self::Accel(three(f)),
            ID_GYRO if f.data[6..] == [0, 0] => Self::Gyro(three(f)),
            ID_EULER if f.data[6..] == [0, 0] => {
                let [yaw, pitch, roll] = three(f);
                Self::Euler(Euler { yaw, pitch, roll })
            }
            _ => Self::Other(*f),
        }
    }

    /// The frame for this message (count 0, except [`Message::Other`], kept as is).
    pub fn to_frame(&self) -> Frame {
        match *self {
            Self::MotionCommand(m) => Frame::new(ID_MOTION_COMMAND, m.data()),
            Self::MotionState(m) => Frame::new(ID_MOTION_STATE, m.data()),
            Self::ControlMode { mecanum } => Frame::new(ID_CONTROL_MODE, [1, 0, u8::from(mecanum), 0, 0, 0, 0, 0]),
            Self::SystemState(s) => {
                let [b0, b1] = s.battery_dv.to_be_bytes();
                let [e0, e1] = s.error_code.to_be_bytes();
                Frame::new(ID_SYSTEM_STATE, [s.vehicle_state, s.control_mode, b0, b1, e0, e1, s.motion_mode, 0])
            }
            Self::WheelOdometry { left, right } => {
                let mut d = [0u8; 8];
                d[..4].copy_from_slice(&left.to_be_bytes());
                d[4..].copy_from_slice(&right.to_be_bytes());
                Frame::new(ID_WHEEL_ODOMETRY, d)
            }
            Self::Accel(v) => Frame::new(ID_ACCEL, three_data(v)),
            Self::Gyro(v) => Frame::new(ID_GYRO, three_data(v)),
            Self::Euler(e) => Frame::new(ID_EULER, three_data([e.yaw, e.pitch, e.roll])),
            Self::Other(f) => f,
        }
    }
}

/// A body-frame velocity request mapped to what a motion mode can do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mapped {
    /// The command to send.
    pub command: Motion,
    /// The body velocity (vx m/s, vy m/s, wz rad/s) the command stands for.
    pub executed: [f64; 3],
    /// True when part of the request could not be executed in this mode (lateral velocity on
    /// a differential or Ackermann base, turning on the spot with Ackermann, a turn tighter
    /// than the steering allows).
    pub reduced: bool,
}

/// The inner wheel angle (signed, rad, clamped to [`MAX_INNER_ANGLE_RAD`]) for a turn of
/// yaw rate `wz` at speed `vx` on the Limo's Ackermann geometry; 0 for straight motion.
/// Positive turns left (counter-clockwise).
pub fn ackermann_inner_angle(vx: f64, wz: f64) -> f64 {
    if vx == 0.0 || wz == 0.0 {
        return 0.0;
    }
    // Radius of the centre of the rear axle; the inner wheel runs half a track closer.
    let r = (vx / wz).abs();
    let inner = r - TRACK_M / 2.0;
    let angle = if inner <= 0.0 { MAX_INNER_ANGLE_RAD } else { (WHEELBASE_M / inner).atan().min(MAX_INNER_ANGLE_RAD) };
    // Left turn when wz and vx have the same sign (forward-left or reverse-right).
    angle * (wz * vx).signum()
}

/// The yaw rate a given inner wheel angle gives at speed `vx` (inverse of
/// [`ackermann_inner_angle`] within the clamp).
pub fn ackermann_yaw_rate(vx: f64, inner_angle: f64) -> f64 {
    if inner_angle == 0.0 {
        return 0.0;
    }
    let r = WHEELBASE_M / inner_angle.abs().tan() + TRACK_M / 2.0;
    vx / r * inner_angle.signum()
}

/// Maps a body velocity (m/s, m/s, rad/s) to a command for `mode` (as AgileX's `limo_ros` driver maps it,
/// the reference driver's `twistCmdCallback`): differential sends (vx, wz, 0, 0); mecanum
/// (vx, wz, vy, 0); Ackermann (vx, 0, 0, inner angle / 1.64).
pub fn map_velocity(mode: MotionMode, vx: f64, vy: f64, wz: f64) -> Mapped {
    match mode {
        MotionMode::Differential => {
            let command = Motion::from_si(vx, wz, 0.0, 0.0);
            Mapped { executed: [command.linear_mps(), 0.0, command.angular_radps()], command, reduced: vy != 0.0 }
        }
        MotionMode::Mecanum => {
            let command = Motion::from_si(vx, wz, vy, 0.0);
            Mapped {
                executed: [command.linear_mps(), command.lateral_mps(), command.angular_radps()],
                command,
                reduced: false,
            }
        }
        MotionMode::Ackermann => {
            let inner = ackermann_inner_angle(vx, wz);
            let command = Motion::from_si(vx, 0.0, 0.0, inner / STEERING_COMMAND_DIVISOR);
            let v = command.linear_mps();
            let w = ackermann_yaw_rate(v, inner);
            let reduced = vy != 0.0 || (w - wz).abs() > 1e-3;
            Mapped { executed: [v, 0.0, w], command, reduced }
        }
    }
}

/// Dead reckoning from the chassis's motion state and (when present) its yaw.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Odometry {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// Heading, rad.
    pub yaw: f64,
    yaw_offset: Option<f64>,
}

impl Odometry {
    /// Integrates body velocity (vx, vy) over `dt` seconds. With `imu_yaw` the heading is the
    /// IMU's (relative to its first reading, so odometry starts at yaw 0); without, `wz` is
    /// integrated.
    pub fn update(&mut self, vx: f64, vy: f64, wz: f64, imu_yaw: Option<f64>, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let yaw = match imu_yaw {
            Some(y) => {
                let offset = *self.yaw_offset.get_or_insert(y);
                minav_core::types::wrap_angle(y - offset)
            }
            None => minav_core::types::wrap_angle(self.yaw + wz * dt),
        };
        // Midpoint heading over the interval.
        let mid = self.yaw + minav_core::types::wrap_angle(yaw - self.yaw) / 2.0;
        self.x += (vx * mid.cos() - vy * mid.sin()) * dt;
        self.y += (vx * mid.sin() + vy * mid.cos()) * dt;
        self.yaw = yaw;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace().map(|b| u8::from_str_radix(b, 16).unwrap()).collect()
    }

    #[test]
    fn golden_frames() {
        // As AgileX's `limo_ros` driver encodes it.
        assert_eq!(
            Message::ControlMode { mecanum: false }.to_frame().encode().to_vec(),
            hex("55 0E 04 21 01 00 00 00 00 00 00 00 00 01")
        );
        assert_eq!(Message::ControlMode { mecanum: true }.to_frame().encode()[4..8], [1, 0, 1, 0]);
        let fwd = Message::MotionCommand(Motion::from_si(0.2, 0.0, 0.0, 0.0)).to_frame().encode();
        assert_eq!(fwd.to_vec(), hex("55 0E 01 11 00 C8 00 00 00 00 00 00 00 C8"));
        let back = Message::MotionCommand(Motion::from_si(-0.2, 0.0, 0.0, 0.0)).to_frame().encode();
        assert_eq!(back.to_vec(), hex("55 0E 01 11 FF 38 00 00 00 00 00 00 00 37"));
        let mut d = FrameDecoder::new();
        let mut out = Vec::new();
        d.push(&back, &mut out);
        assert_eq!(Message::from_frame(&out[0]), Message::MotionCommand(Motion { linear: -200, ..Default::default() }));
    }

    #[test]
    fn feedback_fields() {
        // 0x211: state 1, mode byte 0, 12.3 V, remote lost + motor 2, mecanum.
        let f = Frame::new(ID_SYSTEM_STATE, [1, 0, 0x00, 0x7B, 0x00, 0x14, 0x02, 0]);
        let Message::SystemState(s) = Message::from_frame(&f) else { panic!() };
        assert!((s.battery_v() - 12.3).abs() < 1e-12);
        assert_eq!(s.errors(), ["remote control lost", "motor driver 2 error"]);
        assert!(s.is_fault(DEFAULT_FAULT_MASK), "motor driver 2");
        assert_eq!(s.mode(), Some(MotionMode::Mecanum));
        assert!(!SystemState { error_code: 0x0006, ..s }.is_fault(DEFAULT_FAULT_MASK), "warnings alone are no fault");
        // 0x323: yaw -90.00 deg.
        let f = Frame::new(ID_EULER, three_data([-9000, 0, 0]));
        let Message::Euler(e) = Message::from_frame(&f) else { panic!() };
        assert!((e.yaw_rad() + PI / 2.0).abs() < 1e-12);
        // 0x221 steering: positive x2.47, negative x1.64.
        let m = Motion { steering: 100, ..Default::default() };
        assert!((m.reported_inner_angle_rad() - 0.247).abs() < 1e-12);
        assert!((Motion { steering: -100, ..m }.reported_inner_angle_rad() + 0.164).abs() < 1e-12);
    }

    #[test]
    fn resynchronises_after_garbage_and_bad_checksums() {
        let good = Message::MotionState(Motion::from_si(0.3, -0.5, 0.0, 0.0)).to_frame().encode();
        let mut bad = good;
        bad[13] ^= 1;
        // A 0x55 0x0E pair inside a payload: a frame whose data starts with 55 0E.
        let tricky = Frame::new(ID_EULER, [0x55, 0x0E, 0, 0, 0, 0, 0, 0]).encode();
        let mut stream = vec![0x00, 0x55, 0x13, 0xFF];
        stream.extend_from_slice(&bad);
        stream.extend_from_slice(&good[..5]);
        stream.extend_from_slice(&good);
        stream.extend_from_slice(&tricky);
        stream.extend_from_slice(&good);
        let mut d = FrameDecoder::new();
        let mut out = Vec::new();
        // Byte by byte, so every split point is exercised.
        for b in &stream {
            d.push(std::slice::from_ref(b), &mut out);
        }
        let ids: Vec<u16> = out.iter().map(|f| f.id).collect();
        assert_eq!(ids, [ID_MOTION_STATE, ID_EULER, ID_MOTION_STATE]);
        assert!(d.stats().bad_checksums >= 1);
    }

    #[test]
    fn mode_mapping() {
        let diff = map_velocity(MotionMode::Differential, 0.3, 0.2, 0.5);
        assert_eq!(diff.command, Motion { linear: 300, angular: 500, lateral: 0, steering: 0 });
        assert!(diff.reduced && diff.executed[1] == 0.0);
        let mec = map_velocity(MotionMode::Mecanum, 0.3, 0.2, 0.5);
        assert_eq!(mec.command, Motion { linear: 300, angular: 500, lateral: 200, steering: 0 });
        assert!(!mec.reduced);
        // Ackermann: a gentle left turn is reproduced; turning on the spot is not possible.
        let ack = map_velocity(MotionMode::Ackermann, 0.4, 0.0, 0.4);
        assert_eq!((ack.command.angular, ack.command.lateral), (0, 0));
        assert!(ack.command.steering > 0);
        assert!((ack.executed[2] - 0.4).abs() < 0.01, "{ack:?}");
        let spot = map_velocity(MotionMode::Ackermann, 0.0, 0.0, 1.0);
        assert_eq!(spot.executed, [0.0, 0.0, 0.0]);
        assert!(spot.reduced);
        // A turn tighter than 28 degrees is clamped.
        let tight = map_velocity(MotionMode::Ackermann, 0.2, 0.0, 2.0);
        assert!(
            (f64::from(tight.command.steering) / 1000.0 * STEERING_COMMAND_DIVISOR - MAX_INNER_ANGLE_RAD).abs() < 2e-3
        );
        assert!(tight.executed[2] < 2.0 && tight.reduced);
        // Reversing while turning right is a left steer: the rear swings the same way.
        assert!(map_velocity(MotionMode::Ackermann, -0.3, 0.0, -0.3).command.steering > 0);
        assert!(map_velocity(MotionMode::Ackermann, -0.3, 0.0, 0.3).executed[2] > 0.0);
    }

    #[test]
    fn odometry_integrates_in_the_world_frame() {
        let mut o = Odometry::default();
        // Forward 1 s at 0.5 m/s with the IMU at 90 deg (its first reading is the origin).
        o.update(0.5, 0.0, 0.0, Some(PI / 2.0), 1.0);
        assert!((o.x - 0.5).abs() < 1e-12 && o.yaw.abs() < 1e-12);
        // Turn to +90 deg relative, then drive: motion along +y.
        o.update(0.0, 0.0, 0.0, Some(PI), 0.1);
        o.update(0.5, 0.0, 0.0, Some(PI), 1.0);
        assert!((o.y - 0.5).abs() < 1e-9 && (o.x - 0.5).abs() < 1e-9, "{o:?}");
        let mut w = Odometry::default();
        for _ in 0..100 {
            w.update(0.0, 0.0, 1.0, None, 0.01);
        }
        assert!((w.yaw - 1.0).abs() < 1e-9);
    }

    fn message() -> impl Strategy<Value = Message> {
        let motion = (any::<i16>(), any::<i16>(), any::<i16>(), any::<i16>())
            .prop_map(|(linear, angular, lateral, steering)| Motion { linear, angular, lateral, steering });
        prop_oneof![
            motion.clone().prop_map(Message::MotionCommand),
            motion.prop_map(Message::MotionState),
            any::<bool>().prop_map(|mecanum| Message::ControlMode { mecanum }),
            (any::<u8>(), any::<u8>(), any::<u16>(), any::<u16>(), any::<u8>()).prop_map(|(a, b, c, d, e)| {
                Message::SystemState(SystemState {
                    vehicle_state: a,
                    control_mode: b,
                    battery_dv: c,
                    error_code: d,
                    motion_mode: e,
                })
            }),
            (any::<i32>(), any::<i32>()).prop_map(|(left, right)| Message::WheelOdometry { left, right }),
            any::<[i16; 3]>().prop_map(Message::Accel),
            any::<[i16; 3]>().prop_map(Message::Gyro),
            any::<[i16; 3]>().prop_map(|[yaw, pitch, roll]| Message::Euler(Euler { yaw, pitch, roll })),
        ]
    }

    proptest! {
        #[test]
        fn decode_encode_is_identity(msgs in proptest::collection::vec(message(), 1..20), splits in any::<u64>()) {
            let bytes: Vec<u8> = msgs.iter().flat_map(|m| m.to_frame().encode()).collect();
            let mut d = FrameDecoder::new();
            let mut out = Vec::new();
            // Feed in pseudo-random chunk sizes.
            let mut i = 0;
            let mut s = splits;
            while i < bytes.len() {
                let n = 1 + (s % 17) as usize;
                s = s.rotate_left(5) ^ 0x9e37_79b9;
                let end = (i + n).min(bytes.len());
                d.push(&bytes[i..end], &mut out);
                i = end;
            }
            let back: Vec<Message> = out.iter().map(Message::from_frame).collect();
            prop_assert_eq!(back, msgs);
            prop_assert_eq!(d.stats().bad_checksums, 0);
        }

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
            let mut d = FrameDecoder::new();
            let mut out = Vec::new();
            d.push(&bytes, &mut out);
            for f in &out {
                let _ = Message::from_frame(f);
                prop_assert_eq!(checksum(&f.data), f.encode()[13]);
            }
        }

        #[test]
        fn good_frames_survive_surrounding_garbage(garbage in proptest::collection::vec(any::<u8>().prop_filter("no start byte", |b| *b != START), 0..40), m in message()) {
            let mut bytes = garbage.clone();
            bytes.extend_from_slice(&m.to_frame().encode());
            bytes.extend_from_slice(&garbage);
            let mut d = FrameDecoder::new();
            let mut out = Vec::new();
            d.push(&bytes, &mut out);
            prop_assert_eq!(out.len(), 1);
            prop_assert_eq!(Message::from_frame(&out[0]), m);
        }
    }
}
