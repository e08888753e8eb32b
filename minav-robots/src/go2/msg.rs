//! The Go2's DDS messages, in the member order of Unitree's IDL (`unitree_sdk2`).

use super::cdr::{CdrType, DecodeError, Reader, Writer};

/// Sport service API ids (`unitree_sdk2`'s `sport_api.hpp`).
pub mod api {
    /// Damp: motors go limp (the emergency stop of the lifecycle).
    pub const DAMP: i64 = 1001;
    /// BalanceStand.
    pub const BALANCE_STAND: i64 = 1002;
    /// StopMove: stop walking, keep standing.
    pub const STOP_MOVE: i64 = 1003;
    /// StandUp.
    pub const STAND_UP: i64 = 1004;
    /// StandDown.
    pub const STAND_DOWN: i64 = 1005;
    /// RecoveryStand.
    pub const RECOVERY_STAND: i64 = 1006;
    /// Move `{"x":vx,"y":vy,"z":vyaw}`, sent without reply.
    pub const MOVE: i64 = 1008;
    /// Videohub GetImageSample: a JPEG in the response's `binary`.
    pub const GET_IMAGE_SAMPLE: i64 = 1001;
}

/// Topic names (Unitree's SDKs and ROS 2 topic lists).
pub mod topic {
    /// Sport requests, host to robot.
    pub const SPORT_REQUEST: &str = "rt/api/sport/request";
    /// Sport responses.
    pub const SPORT_RESPONSE: &str = "rt/api/sport/response";
    /// Videohub (front camera) requests.
    pub const VIDEO_REQUEST: &str = "rt/api/videohub/request";
    /// Videohub responses.
    pub const VIDEO_RESPONSE: &str = "rt/api/videohub/response";
    /// High-rate sport mode state.
    pub const SPORT_MODE_STATE: &str = "rt/sportmodestate";
    /// Obstacle distances front/left/right as a `PointStamped_`.
    pub const RANGE_INFO: &str = "rt/utlidar/range_info";
    /// The LiDAR point cloud.
    pub const CLOUD: &str = "rt/utlidar/cloud";
}

/// `unitree_api::msg::dds_::Request_`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Request {
    /// `header.identity.id`: unique per request, echoed in the response.
    pub id: i64,
    /// `header.identity.api_id`.
    pub api_id: i64,
    /// `header.lease.id` (0: leases off).
    pub lease_id: i64,
    /// `header.policy.priority`.
    pub priority: i32,
    /// `header.policy.noreply`: true for fire-and-forget calls (Move).
    pub noreply: bool,
    /// JSON parameters.
    pub parameter: String,
    /// Binary parameters.
    pub binary: Vec<u8>,
}

impl Request {
    /// A Move request (no reply) for body velocities vx, vy (m/s) and vyaw (rad/s).
    pub fn move_velocity(id: i64, vx: f64, vy: f64, vyaw: f64) -> Self {
        Self { id, api_id: api::MOVE, noreply: true, parameter: move_parameter(vx, vy, vyaw), ..Self::default() }
    }

    /// A call that expects a reply, with `{}` as its parameter.
    pub fn call(id: i64, api_id: i64) -> Self {
        Self { id, api_id, parameter: "{}".into(), ..Self::default() }
    }
}

/// The JSON parameter of Move: `{"x":vx,"y":vy,"z":vyaw}` with shortest round-trip decimals
/// (a whole number keeps its `.0`, so `0.5, 0, 0` gives `{"x":0.5,"y":0.0,"z":0.0}`).
pub fn move_parameter(vx: f64, vy: f64, vyaw: f64) -> String {
    format!("{{\"x\":{vx:?},\"y\":{vy:?},\"z\":{vyaw:?}}}")
}

/// Parses a Move parameter back into (x, y, z); `None` if it is not one.
pub fn parse_move_parameter(p: &str) -> Option<[f64; 3]> {
    let v: serde_json::Value = serde_json::from_str(p).ok()?;
    Some([v.get("x")?.as_f64()?, v.get("y")?.as_f64()?, v.get("z")?.as_f64()?])
}

impl CdrType for Request {
    const TYPE_NAME: &'static str = "unitree_api::msg::dds_::Request_";

    fn write(&self, w: &mut Writer) {
        w.i64(self.id);
        w.i64(self.api_id);
        w.i64(self.lease_id);
        w.i32(self.priority);
        w.bool(self.noreply);
        w.string(&self.parameter);
        w.bytes(&self.binary);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            id: r.i64()?,
            api_id: r.i64()?,
            lease_id: r.i64()?,
            priority: r.i32()?,
            noreply: r.bool()?,
            parameter: r.string()?,
            binary: r.bytes()?,
        })
    }
}

/// `unitree_api::msg::dds_::Response_`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Response {
    /// `header.identity.id` of the request answered.
    pub id: i64,
    /// `header.identity.api_id` of the request answered.
    pub api_id: i64,
    /// `header.status.code`: 0 is OK.
    pub code: i32,
    /// JSON payload.
    pub data: String,
    /// Binary payload (a JPEG for GetImageSample).
    pub binary: Vec<u8>,
}

impl CdrType for Response {
    const TYPE_NAME: &'static str = "unitree_api::msg::dds_::Response_";

    fn write(&self, w: &mut Writer) {
        w.i64(self.id);
        w.i64(self.api_id);
        w.i32(self.code);
        w.string(&self.data);
        w.bytes(&self.binary);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Self { id: r.i64()?, api_id: r.i64()?, code: r.i32()?, data: r.string()?, binary: r.bytes()? })
    }
}

/// `unitree_go::msg::dds_::IMUState_`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuState {
    /// Orientation quaternion (w, x, y, z).
    pub quaternion: [f32; 4],
    /// Angular velocity, rad/s.
    pub gyroscope: [f32; 3],
    /// Acceleration, m/s².
    pub accelerometer: [f32; 3],
    /// Roll, pitch, yaw, rad.
    pub rpy: [f32; 3],
    /// Temperature.
    pub temperature: u8,
}

/// `unitree_go::msg::dds_::PathPoint_`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PathPoint {
    /// t_from_start, x, y, yaw, vx, vy, vyaw.
    pub values: [f32; 7],
}

/// `unitree_go::msg::dds_::SportModeState_`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SportModeState {
    /// `stamp.sec`.
    pub stamp_sec: i32,
    /// `stamp.nanosec`.
    pub stamp_nanosec: u32,
    /// Error code.
    pub error_code: u32,
    /// The IMU.
    pub imu: ImuState,
    /// Mode (0 idle, 1 balanceStand, 3 locomotion, 7 damping, ...).
    pub mode: u8,
    /// Progress.
    pub progress: f32,
    /// Gait type.
    pub gait_type: u8,
    /// Foot raise height.
    pub foot_raise_height: f32,
    /// Odometry position x, y, z, m.
    pub position: [f32; 3],
    /// Body height.
    pub body_height: f32,
    /// Velocity (units UNCONFIRMED, m/s).
    pub velocity: [f32; 3],
    /// Yaw rate (UNCONFIRMED, rad/s).
    pub yaw_speed: f32,
    /// Obstacle ranges (meaning UNCONFIRMED).
    pub range_obstacle: [f32; 4],
    /// Foot forces.
    pub foot_force: [i16; 4],
    /// Foot positions in the body frame.
    pub foot_position_body: [f32; 12],
    /// Foot speeds in the body frame.
    pub foot_speed_body: [f32; 12],
    /// The planned path: 10 points, or none when the sender's IDL lacks the member (ROS 2).
    pub path_point: Vec<PathPoint>,
}

impl SportModeState {
    /// The heading, rad (`imu.rpy[2]`).
    pub fn yaw(&self) -> f64 {
        f64::from(self.imu.rpy[2])
    }
}

impl CdrType for SportModeState {
    const TYPE_NAME: &'static str = "unitree_go::msg::dds_::SportModeState_";

    fn write(&self, w: &mut Writer) {
        w.i32(self.stamp_sec);
        w.u32(self.stamp_nanosec);
        w.u32(self.error_code);
        let imu = &self.imu;
        for v in imu.quaternion.iter().chain(&imu.gyroscope).chain(&imu.accelerometer).chain(&imu.rpy) {
            w.f32(*v);
        }
        w.u8(imu.temperature);
        w.u8(self.mode);
        w.f32(self.progress);
        w.u8(self.gait_type);
        w.f32(self.foot_raise_height);
        self.position.iter().for_each(|v| w.f32(*v));
        w.f32(self.body_height);
        self.velocity.iter().for_each(|v| w.f32(*v));
        w.f32(self.yaw_speed);
        self.range_obstacle.iter().for_each(|v| w.f32(*v));
        self.foot_force.iter().for_each(|v| w.i16(*v));
        self.foot_position_body.iter().chain(&self.foot_speed_body).for_each(|v| w.f32(*v));
        if self.path_point.len() == 10 {
            let d = w.begin_delimited();
            for p in &self.path_point {
                p.values.iter().for_each(|v| w.f32(*v));
            }
            w.end_delimited(d);
        }
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        let stamp_sec = r.i32()?;
        let stamp_nanosec = r.u32()?;
        let error_code = r.u32()?;
        let imu = ImuState {
            quaternion: r.f32s()?,
            gyroscope: r.f32s()?,
            accelerometer: r.f32s()?,
            rpy: r.f32s()?,
            temperature: r.u8()?,
        };
        let mode = r.u8()?;
        let progress = r.f32()?;
        let gait_type = r.u8()?;
        let foot_raise_height = r.f32()?;
        let position = r.f32s()?;
        let body_height = r.f32()?;
        let velocity = r.f32s()?;
        let yaw_speed = r.f32()?;
        let range_obstacle = r.f32s()?;
        let mut foot_force = [0i16; 4];
        for f in &mut foot_force {
            *f = r.i16()?;
        }
        let foot_position_body = r.f32s()?;
        let foot_speed_body = r.f32s()?;
        // ROS 2's SportModeState omits path_point: accept its absence.
        let path_point = if r.is_empty() {
            Vec::new()
        } else {
            let d = r.begin_delimited()?;
            let mut points = Vec::with_capacity(10);
            for _ in 0..10 {
                points.push(PathPoint { values: r.f32s()? });
            }
            r.end_delimited(d)?;
            points
        };
        Ok(Self {
            stamp_sec,
            stamp_nanosec,
            error_code,
            imu,
            mode,
            progress,
            gait_type,
            foot_raise_height,
            position,
            body_height,
            velocity,
            yaw_speed,
            range_obstacle,
            foot_force,
            foot_position_body,
            foot_speed_body,
            path_point,
        })
    }
}

/// `std_msgs::msg::dds_::Header_`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Header {
    /// `stamp.sec`.
    pub sec: i32,
    /// `stamp.nanosec`.
    pub nanosec: u32,
    /// The frame.
    pub frame_id: String,
}

impl Header {
    fn write(&self, w: &mut Writer) {
        w.i32(self.sec);
        w.u32(self.nanosec);
        w.string(&self.frame_id);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Self { sec: r.i32()?, nanosec: r.u32()?, frame_id: r.string()? })
    }
}

/// `geometry_msgs::msg::dds_::PointStamped_`; on `rt/utlidar/range_info` x, y, z are the
/// obstacle distances front, left and right in metres.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointStamped {
    /// The header.
    pub header: Header,
    /// x, y, z.
    pub point: [f64; 3],
}

impl CdrType for PointStamped {
    const TYPE_NAME: &'static str = "geometry_msgs::msg::dds_::PointStamped_";

    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        self.point.iter().for_each(|v| w.f64(*v));
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Self { header: Header::read(r)?, point: [r.f64()?, r.f64()?, r.f64()?] })
    }
}

/// `sensor_msgs::msg::dds_::PointField_`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct PointField {
    /// Field name (`x`, `y`, `z`, `intensity`, ...).
    pub name: String,
    /// Byte offset within a point.
    pub offset: u32,
    /// Data type (7 FLOAT32, 8 FLOAT64, ...).
    pub datatype: u8,
    /// Element count.
    pub count: u32,
}

/// PointField datatype FLOAT32.
pub const FLOAT32: u8 = 7;
/// PointField datatype FLOAT64.
pub const FLOAT64: u8 = 8;

/// `sensor_msgs::msg::dds_::PointCloud2_`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct PointCloud2 {
    /// The header.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// The point layout.
    pub fields: Vec<PointField>,
    /// Byte order of `data`.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The points.
    pub data: Vec<u8>,
    /// No invalid points.
    pub is_dense: bool,
}

impl CdrType for PointCloud2 {
    const TYPE_NAME: &'static str = "sensor_msgs::msg::dds_::PointCloud2_";

    fn write(&self, w: &mut Writer) {
        self.header.write(w);
        w.u32(self.height);
        w.u32(self.width);
        let d = w.begin_delimited();
        w.u32(self.fields.len() as u32);
        for f in &self.fields {
            w.string(&f.name);
            w.u32(f.offset);
            w.u8(f.datatype);
            w.u32(f.count);
        }
        w.end_delimited(d);
        w.bool(self.is_bigendian);
        w.u32(self.point_step);
        w.u32(self.row_step);
        w.bytes(&self.data);
        w.bool(self.is_dense);
    }

    fn read(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        let header = Header::read(r)?;
        let height = r.u32()?;
        let width = r.u32()?;
        let d = r.begin_delimited()?;
        let n = r.length(13)?;
        let mut fields = Vec::with_capacity(n);
        for _ in 0..n {
            fields.push(PointField { name: r.string()?, offset: r.u32()?, datatype: r.u8()?, count: r.u32()? });
        }
        r.end_delimited(d)?;
        Ok(Self {
            header,
            height,
            width,
            fields,
            is_bigendian: r.bool()?,
            point_step: r.u32()?,
            row_step: r.u32()?,
            data: r.bytes()?,
            is_dense: r.bool()?,
        })
    }
}

impl PointCloud2 {
    /// A cloud of (x, y, z) FLOAT32 points, little-endian, one row.
    pub fn from_points(frame_id: &str, points: &[[f32; 3]]) -> Self {
        let fields = ["x", "y", "z"]
            .iter()
            .enumerate()
            .map(|(i, n)| PointField { name: (*n).into(), offset: 4 * i as u32, datatype: FLOAT32, count: 1 })
            .collect();
        let data = points.iter().flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes())).collect();
        Self {
            header: Header { frame_id: frame_id.into(), ..Header::default() },
            height: 1,
            width: points.len() as u32,
            fields,
            point_step: 12,
            row_step: 12 * points.len() as u32,
            data,
            is_dense: true,
            ..Self::default()
        }
    }

    /// The (x, y, z) of every point, read through the `fields` list (FLOAT32 or FLOAT64, either
    /// byte order); points with a non-finite coordinate are skipped.
    ///
    /// # Errors
    ///
    /// A description when `x`, `y` or `z` is missing, of another type, or outside the point,
    /// or when `data` is shorter than `height * row_step`.
    pub fn xyz(&self) -> Result<Vec<[f64; 3]>, String> {
        let mut at = [(0usize, 0u8); 3];
        for (k, name) in ["x", "y", "z"].iter().enumerate() {
            let f = self.fields.iter().find(|f| f.name == *name).ok_or_else(|| format!("no `{name}` field"))?;
            let size = match f.datatype {
                FLOAT32 => 4,
                FLOAT64 => 8,
                other => return Err(format!("field `{name}` has datatype {other}, not FLOAT32 or FLOAT64")),
            };
            if f.offset as usize + size > self.point_step as usize {
                return Err(format!(
                    "field `{name}` at offset {} does not fit a {}-byte point",
                    f.offset, self.point_step
                ));
            }
            at[k] = (f.offset as usize, f.datatype);
        }
        let (step, row) = (self.point_step as usize, self.row_step as usize);
        let (w, h) = (self.width as usize, self.height as usize);
        if step == 0 || row < w.saturating_mul(step) || self.data.len() < h.saturating_mul(row) {
            return Err(format!(
                "{} data bytes do not hold {h} rows of {w} points ({step} bytes each, {row} per row)",
                self.data.len()
            ));
        }
        let read = |b: &[u8], (off, t): (usize, u8)| -> f64 {
            if t == FLOAT32 {
                let a: [u8; 4] = b[off..off + 4].try_into().expect("4");
                f64::from(if self.is_bigendian { f32::from_be_bytes(a) } else { f32::from_le_bytes(a) })
            } else {
                let a: [u8; 8] = b[off..off + 8].try_into().expect("8");
                if self.is_bigendian { f64::from_be_bytes(a) } else { f64::from_le_bytes(a) }
            }
        };
        if w == 0 || h == 0 {
            return Ok(Vec::new());
        }
        let mut out = Vec::with_capacity(w * h);
        for r in 0..h {
            for c in 0..w {
                let p = &self.data[r * row + c * step..r * row + (c + 1) * step];
                let xyz = [read(p, at[0]), read(p, at[1]), read(p, at[2])];
                if xyz.iter().all(|v| v.is_finite()) {
                    out.push(xyz);
                }
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::super::cdr::{ENCODINGS, Encoding};
    use super::*;
    use proptest::prelude::*;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace().map(|b| u8::from_str_radix(b, 16).unwrap()).collect()
    }

    #[test]
    fn golden_move_request() {
        // Move id=1, x=0.5, noreply, XCDR1 little-endian, as the Python SDK sends it.
        let r = Request::move_velocity(1, 0.5, 0.0, 0.0);
        assert_eq!(r.parameter, r#"{"x":0.5,"y":0.0,"z":0.0}"#);
        let expected = hex(
            "01 00 00 00 00 00 00 00  f0 03 00 00 00 00 00 00  00 00 00 00 00 00 00 00  00 00 00 00 01 00 00 00
             1a 00 00 00 7b 22 78 22 3a 30 2e 35 2c 22 79 22 3a 30 2e 30 2c 22 7a 22 3a 30 2e 30 7d 00  00 00  00 00 00 00",
        );
        assert_eq!(expected.len(), 68);
        assert_eq!(r.to_payload(Encoding::Xcdr1Le), expected);
        let wire = r.to_wire(Encoding::Xcdr1Le);
        assert_eq!(wire[..4], [0x00, 0x01, 0x00, 0x00]);
        assert_eq!(Request::from_wire(&wire).unwrap(), r);
        // Request_ is laid out the same in XCDR2 (no 8-byte members, no DHEADER).
        assert_eq!(r.to_payload(Encoding::Xcdr2Le), expected);
        assert_eq!(parse_move_parameter(r#"{"x": 0.25, "y": -0.1, "z": 1}"#), Some([0.25, -0.1, 1.0]));
        assert_eq!(parse_move_parameter("{}"), None);
    }

    #[test]
    fn sport_mode_state_offsets() {
        // The IDL's byte offsets: yaw at 60, position at 80, velocity at 96, path_point at 232,
        // 512 bytes in all (XCDR1); XCDR2 adds the DHEADER before path_point.
        let s = SportModeState {
            imu: ImuState { rpy: [0.0, 0.0, 1.25], ..ImuState::default() },
            mode: 3,
            position: [1.5, -2.0, 0.3],
            velocity: [0.4, 0.0, 0.0],
            foot_force: [1, 2, 3, 4],
            path_point: vec![PathPoint { values: [7.0; 7] }; 10],
            ..SportModeState::default()
        };
        let b = s.to_payload(Encoding::Xcdr1Le);
        assert_eq!(b.len(), 512);
        let f32_at = |b: &[u8], i: usize| f32::from_le_bytes(b[i..i + 4].try_into().unwrap());
        assert_eq!(f32_at(&b, 60), 1.25);
        assert_eq!(b[65], 3);
        assert_eq!(f32_at(&b, 80), 1.5);
        assert_eq!(f32_at(&b, 84), -2.0);
        assert_eq!(f32_at(&b, 96), 0.4);
        assert_eq!(i16::from_le_bytes([b[128], b[129]]), 1);
        assert_eq!(f32_at(&b, 232), 7.0);
        let b2 = s.to_payload(Encoding::Xcdr2Le);
        assert_eq!(b2.len(), 516);
        assert_eq!(b2[..232], b[..232]);
        assert_eq!(u32::from_le_bytes(b2[232..236].try_into().unwrap()), 280);
        // The ROS 2 variant (no path_point) and trailing bytes decode.
        let short = SportModeState { path_point: vec![], ..s.clone() };
        assert_eq!(short.to_payload(Encoding::Xcdr1Le).len(), 232);
        assert_eq!(SportModeState::from_payload(&b[..232], Encoding::Xcdr1Le).unwrap(), short);
        let mut long = b.clone();
        long.extend([0xAB; 9]);
        assert_eq!(SportModeState::from_payload(&long, Encoding::Xcdr1Le).unwrap(), s);
        assert!((s.yaw() - 1.25).abs() < 1e-9);
    }

    #[test]
    fn eight_byte_members_align_differently() {
        let p = PointStamped { header: Header { sec: 1, nanosec: 2, frame_id: "a".into() }, point: [0.5, 1.0, 2.0] };
        // "a": 4 + 4 + 4 + 2 = 14 header bytes, 16 before the doubles in both encodings.
        // "abcde": 18 header bytes; XCDR1 aligns the doubles to 24, XCDR2 only to 20.
        let p2 = PointStamped { header: Header { frame_id: "abcde".into(), ..p.header.clone() }, point: p.point };
        assert_eq!(p2.to_payload(Encoding::Xcdr1Le).len(), 24 + 24);
        assert_eq!(p2.to_payload(Encoding::Xcdr2Le).len(), 20 + 24);
        for enc in ENCODINGS {
            assert_eq!(PointStamped::from_payload(&p.to_payload(enc), enc).unwrap(), p);
            assert_eq!(PointStamped::from_payload(&p2.to_payload(enc), enc).unwrap(), p2);
        }
        // Decoding XCDR2 bytes as XCDR1 reads the wrong place: the encapsulation matters.
        let wrong = PointStamped::from_payload(&p2.to_payload(Encoding::Xcdr2Le), Encoding::Xcdr1Le);
        assert!(wrong.map_or(true, |w| w != p2));
    }

    #[test]
    fn cloud_fields_are_parsed_from_the_message() {
        let c = PointCloud2::from_points("utlidar_lidar", &[[1.0, 0.0, 0.1], [0.5, 0.5, f32::NAN], [2.0, -1.0, 0.0]]);
        assert_eq!(c.xyz().unwrap(), vec![[1.0, 0.0, f64::from(0.1f32)], [2.0, -1.0, 0.0]]);
        // Another layout: intensity first, doubles, big-endian.
        let mut data = Vec::new();
        data.extend(9.0f32.to_be_bytes());
        [3.0f64, 4.0, 5.0].iter().for_each(|v| data.extend(v.to_be_bytes()));
        let fields = [("intensity", 0, FLOAT32), ("x", 4, FLOAT64), ("y", 12, FLOAT64), ("z", 20, FLOAT64)]
            .iter()
            .map(|(n, o, t)| PointField { name: (*n).into(), offset: *o, datatype: *t, count: 1 })
            .collect();
        let c2 = PointCloud2 {
            height: 1,
            width: 1,
            fields,
            is_bigendian: true,
            point_step: 28,
            row_step: 28,
            data,
            ..PointCloud2::default()
        };
        assert_eq!(c2.xyz().unwrap(), vec![[3.0, 4.0, 5.0]]);
        let no_z = PointCloud2 { fields: c2.fields[..3].to_vec(), ..c2.clone() };
        assert_eq!(no_z.xyz().unwrap_err(), "no `z` field");
        let short = PointCloud2 { data: vec![0; 10], ..c2 };
        assert!(short.xyz().unwrap_err().contains("do not hold"));
        for enc in ENCODINGS {
            assert_eq!(PointCloud2::from_payload(&c.to_payload(enc), enc).unwrap(), c);
        }
        // XCDR2 puts a DHEADER before the fields sequence: 4 bytes more.
        assert_eq!(c.to_payload(Encoding::Xcdr2Le).len(), c.to_payload(Encoding::Xcdr1Le).len() + 4);
    }

    #[test]
    fn bad_inputs_are_named() {
        let e = Request::from_wire(&[0x00, 0x01, 0x00]).unwrap_err().to_string();
        assert!(e.contains("Request_") && e.contains("shorter"), "{e}");
        let e = Request::from_wire(&[0x00, 0x03, 0x00, 0x00, 1]).unwrap_err().to_string();
        assert!(e.contains("unsupported encapsulation 00 03"), "{e}");
        let mut b = Request::call(7, 1002).to_payload(Encoding::Xcdr1Le);
        b.truncate(30);
        let e = Request::from_payload(&b, Encoding::Xcdr1Le).unwrap_err();
        assert_eq!(e.offset, 29);
        // A sequence length larger than the input is refused before allocating.
        let mut c = PointCloud2::from_points("f", &[]).to_payload(Encoding::Xcdr1Le);
        c[24..28].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(PointCloud2::from_payload(&c, Encoding::Xcdr1Le).is_err());
    }

    fn request() -> impl Strategy<Value = Request> {
        (
            any::<i64>(),
            any::<i64>(),
            any::<i64>(),
            any::<i32>(),
            any::<bool>(),
            ".{0,40}",
            proptest::collection::vec(any::<u8>(), 0..64),
        )
            .prop_map(|(id, api_id, lease_id, priority, noreply, parameter, binary)| Request {
                id,
                api_id,
                lease_id,
                priority,
                noreply,
                parameter,
                binary,
            })
    }

    fn response() -> impl Strategy<Value = Response> {
        (any::<i64>(), any::<i64>(), any::<i32>(), ".{0,40}", proptest::collection::vec(any::<u8>(), 0..64))
            .prop_map(|(id, api_id, code, data, binary)| Response { id, api_id, code, data, binary })
    }

    fn floats<const N: usize>() -> impl Strategy<Value = [f32; N]> {
        proptest::collection::vec(-1e6f32..1e6, N).prop_map(|v| v.try_into().unwrap())
    }

    fn state() -> impl Strategy<Value = SportModeState> {
        (
            floats::<13>(),
            any::<[u8; 3]>(),
            floats::<14>(),
            any::<[i16; 4]>(),
            floats::<24>(),
            any::<bool>(),
            any::<(i32, u32, u32)>(),
        )
            .prop_map(|(imu, bytes, f, foot_force, feet, with_path, (sec, nsec, err))| SportModeState {
                stamp_sec: sec,
                stamp_nanosec: nsec,
                error_code: err,
                imu: ImuState {
                    quaternion: imu[0..4].try_into().unwrap(),
                    gyroscope: imu[4..7].try_into().unwrap(),
                    accelerometer: imu[7..10].try_into().unwrap(),
                    rpy: imu[10..13].try_into().unwrap(),
                    temperature: bytes[0],
                },
                mode: bytes[1],
                progress: f[0],
                gait_type: bytes[2],
                foot_raise_height: f[1],
                position: f[2..5].try_into().unwrap(),
                body_height: f[5],
                velocity: f[6..9].try_into().unwrap(),
                yaw_speed: f[9],
                range_obstacle: f[10..14].try_into().unwrap(),
                foot_force,
                foot_position_body: feet[..12].try_into().unwrap(),
                foot_speed_body: feet[12..].try_into().unwrap(),
                path_point: if with_path {
                    (0..10).map(|k| PathPoint { values: [k as f32; 7] }).collect()
                } else {
                    vec![]
                },
            })
    }

    fn point_stamped() -> impl Strategy<Value = PointStamped> {
        (any::<i32>(), any::<u32>(), "[a-z_]{0,12}", proptest::array::uniform3(-1e9f64..1e9)).prop_map(
            |(sec, nanosec, frame_id, point)| PointStamped { header: Header { sec, nanosec, frame_id }, point },
        )
    }

    fn cloud() -> impl Strategy<Value = PointCloud2> {
        ("[a-z_]{0,12}", proptest::collection::vec(proptest::array::uniform3(-50f32..50.0), 0..30))
            .prop_map(|(frame, pts)| PointCloud2::from_points(&frame, &pts))
    }

    fn encoding() -> impl Strategy<Value = Encoding> {
        proptest::sample::select(ENCODINGS.to_vec())
    }

    proptest! {
        #[test]
        fn decode_encode_is_identity(req in request(), resp in response(), s in state(), p in point_stamped(), c in cloud(), enc in encoding()) {
            prop_assert_eq!(Request::from_wire(&req.to_wire(enc)).unwrap(), req);
            prop_assert_eq!(Response::from_wire(&resp.to_wire(enc)).unwrap(), resp);
            prop_assert_eq!(SportModeState::from_wire(&s.to_wire(enc)).unwrap(), s);
            prop_assert_eq!(PointStamped::from_wire(&p.to_wire(enc)).unwrap(), p);
            let back = PointCloud2::from_wire(&c.to_wire(enc)).unwrap();
            prop_assert_eq!(back.xyz().unwrap(), c.xyz().unwrap());
            prop_assert_eq!(back, c);
        }

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..700)) {
            let _ = Request::from_wire(&bytes);
            let _ = Response::from_wire(&bytes);
            let _ = SportModeState::from_wire(&bytes);
            let _ = PointStamped::from_wire(&bytes);
            if let Ok(c) = PointCloud2::from_wire(&bytes) {
                let _ = c.xyz();
            }
            for enc in ENCODINGS {
                let _ = SportModeState::from_payload(&bytes, enc);
                if let Ok(c) = PointCloud2::from_payload(&bytes, enc) {
                    let _ = c.xyz();
                }
            }
        }
    }
}
