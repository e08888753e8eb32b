//! The Go2 driver over DDS (feature `go2`).

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicI64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use minav_core::clock::monotonic_s;
use minav_core::{Action, Error, Observation, Pose2, Result, RgbImage, Robot, Scan, VelocityLimits};
use rustdds::no_key::DataWriter;
use rustdds::{DataWriterStatus, DomainParticipant, StatusEvented, TopicKind};
use serde::{Deserialize, Serialize};

use super::cdr::CdrType;
use super::dds::{Xcdr1, participant, reader_qos, writer_qos};
use super::msg::{PointCloud2, PointStamped, Request, Response, SportModeState, api, topic};
use crate::camera::{FrameSource, decode_jpeg};
use crate::safety::{CommandGuard, SafetyConfig, stop_distance_for};
use crate::streamer::{DriverStream, StreamerConfig, StreamerThread};

/// Where the driver takes the obstacle range for the safety layer from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RangeSource {
    /// `rt/utlidar/range_info` while it arrives, else the front sector of `rt/utlidar/cloud`.
    Auto,
    /// Only `rt/utlidar/range_info`.
    RangeInfo,
    /// Only `rt/utlidar/cloud`.
    Cloud,
    /// No range (no obstacle stop: only on a test stand).
    None,
}

/// How the LiDAR cloud becomes a body-frame scan. The cloud's frame (`utlidar_lidar`) relative
/// to the body is UNCONFIRMED: check with an object in front of the robot and set `yaw_offset_deg`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CloudSector {
    /// Added to each point's bearing, degrees. Default 0.
    pub yaw_offset_deg: f64,
    /// Points below this height (cloud frame, m) are ignored (the floor). Default -0.2.
    pub z_min_m: f64,
    /// Points above this height are ignored. Default 0.5.
    pub z_max_m: f64,
    /// Points nearer than this (the robot itself) are ignored, m. Default 0.1.
    pub range_min_m: f64,
    /// Angular bins of the scan. Default 72 (5 degrees).
    pub bins: usize,
}

impl Default for CloudSector {
    fn default() -> Self {
        Self { yaw_offset_deg: 0.0, z_min_m: -0.2, z_max_m: 0.5, range_min_m: 0.1, bins: 72 }
    }
}

impl CloudSector {
    /// The scan of a cloud's points: each bin holds its nearest planar distance.
    pub fn scan(&self, points: &[[f64; 3]]) -> Scan {
        let n = self.bins.max(1);
        let inc = std::f64::consts::TAU / n as f64;
        let angle_min = -std::f64::consts::PI + inc / 2.0;
        let mut ranges = vec![f32::INFINITY; n];
        for p in points {
            let r = p[0].hypot(p[1]);
            if p[2] < self.z_min_m || p[2] > self.z_max_m || r < self.range_min_m {
                continue;
            }
            let a = minav_core::types::wrap_angle(p[1].atan2(p[0]) + self.yaw_offset_deg.to_radians());
            let k = (((a - angle_min) / inc).round() as i64).rem_euclid(n as i64) as usize;
            ranges[k] = ranges[k].min(r as f32);
        }
        Scan { angle_min_rad: angle_min as f32, angle_increment_rad: inc as f32, ranges_m: ranges }
    }
}

/// The scan `rt/utlidar/range_info` stands for: three rays, right (-90 degrees), front and left
/// (+90), from its z, x and y. A reading that is not finite or is negative is no reading (the
/// ray's direction then counts as unseen, so translation that way is stopped); a reading of 0
/// is no reading too, unless `zero_is_clear` (what 0 means on the robot is not documented:
/// check it before setting `range_info_zero_is_clear`).
pub fn range_info_scan(p: &PointStamped, zero_is_clear: bool) -> Scan {
    let r = |v: f64| match v {
        v if v.is_finite() && v > 0.0 => v as f32,
        0.0 if zero_is_clear => f32::INFINITY,
        _ => f32::NAN,
    };
    Scan {
        angle_min_rad: -std::f32::consts::FRAC_PI_2,
        angle_increment_rad: std::f32::consts::FRAC_PI_2,
        ranges_m: vec![r(p.point[2]), r(p.point[0]), r(p.point[1])],
    }
}

/// Everything the Go2 driver needs. Defaults: domain 0 on every interface, conservative limits
/// (0.5 m/s, 0.5 m/s sideways, 1.0 rad/s), Move at 20 Hz, the front camera over videohub.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Go2Config {
    /// The network interface wired to the robot (the laptop at 192.168.123.99/24), or none
    /// for all interfaces.
    pub iface: Option<String>,
    /// The DDS domain. Default 0 (every Unitree example).
    pub domain: u16,
    /// The velocities an action component of 1 stands for.
    pub limits: VelocityLimits,
    /// Move requests per second (at least 5; the robot holds the last Move about 1 s).
    /// Default 20.
    pub command_rate_hz: f64,
    /// Actions per second the streamer ramps between. Default 5.
    pub action_rate_hz: f64,
    /// How long a request waits for its reply. Default 1 s (the Python SDK's).
    pub request_timeout_s: f64,
    /// With no `rt/sportmodestate` for this long the driver stops and reports. Default 0.5 s.
    pub state_timeout_s: f64,
    /// With no range for this long the driver stops and reports. Default 1 s.
    pub range_timeout_s: f64,
    /// A range reading older than this no longer lets translation through: every command the
    /// driver streams is checked against the freshest reading ([`CommandGuard`]). Default
    /// 0.25 s (the LiDAR's topics arrive at 10-15 Hz).
    pub range_max_age_s: f64,
    /// The obstacle stop every streamed command is checked against (and the safety layer's
    /// default for this robot): [`Go2Config::default_safety`].
    pub safety: SafetyConfig,
    /// How long opening waits for a steady state stream (DDS discovery takes up to a few
    /// seconds). Default 10 s.
    pub startup_timeout_s: f64,
    /// Where the obstacle range comes from. Default auto.
    pub range_source: RangeSource,
    /// Take a `range_info` reading of 0 as "nothing in range" instead of "no reading". Default
    /// false: a 0 ray stops translation its way. Set it once a test on the robot (open space
    /// ahead, `inspect` or the driver's observation) has shown that 0 means clear.
    pub range_info_zero_is_clear: bool,
    /// How the cloud becomes a scan.
    pub cloud: CloudSector,
    /// Send StandUp then BalanceStand on [`Robot::start`], StopMove then StandDown on
    /// [`Robot::shutdown`]. Default true.
    pub lifecycle: bool,
}

impl Default for Go2Config {
    fn default() -> Self {
        Self {
            iface: None,
            domain: 0,
            limits: VelocityLimits { vx_mps: 0.5, vy_mps: 0.5, wz_radps: 1.0 },
            command_rate_hz: 20.0,
            action_rate_hz: 5.0,
            request_timeout_s: 1.0,
            state_timeout_s: 0.5,
            range_timeout_s: 1.0,
            range_max_age_s: 0.25,
            safety: Self::default_safety(),
            startup_timeout_s: 10.0,
            range_source: RangeSource::Auto,
            range_info_zero_is_clear: false,
            cloud: CloudSector::default(),
            lifecycle: true,
        }
    }
}

impl Go2Config {
    /// The Go2's obstacle stop: the ranges come from the LiDAR in its head, about 5 cm behind
    /// the body's front edge, so the stop distance ([`stop_distance_for`]) is that, plus 0.15 m
    /// covered at the default 0.5 m/s while a reading ages to the 0.25 s limit and one 20 Hz
    /// command goes out, plus 0.125 m of braking at 1 m/s^2, plus a 0.1 m margin: 0.425 m from
    /// the sensor. Behind the head the rays of `range_info` do not look, so backwards motion is
    /// stopped unless the cloud covers it.
    pub fn default_safety() -> SafetyConfig {
        SafetyConfig { stop_distance_m: stop_distance_for(0.05, 0.5, 0.25 + 0.05, 1.0, 0.1), ..SafetyConfig::default() }
    }

    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        self.limits.validate()?;
        if !(self.command_rate_hz.is_finite() && self.command_rate_hz >= 5.0) {
            return Err(Error::config(
                "command_rate_hz",
                self.command_rate_hz,
                "must be >= 5 (the robot drops a Move after about 1 s)",
            ));
        }
        for (field, v) in [
            ("request_timeout_s", self.request_timeout_s),
            ("state_timeout_s", self.state_timeout_s),
            ("range_timeout_s", self.range_timeout_s),
            ("range_max_age_s", self.range_max_age_s),
            ("startup_timeout_s", self.startup_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::config(field, v, "must be finite and > 0"));
            }
        }
        self.safety.validate()?;
        if !(1..=3600).contains(&self.cloud.bins) {
            return Err(Error::config("cloud.bins", self.cloud.bins, "must be in 1..=3600"));
        }
        self.streamer().validate()
    }

    fn streamer(&self) -> StreamerConfig {
        StreamerConfig {
            action_rate_hz: self.action_rate_hz,
            command_rate_hz: self.command_rate_hz,
            ..Default::default()
        }
    }
}

/// How one topic's samples have arrived since the driver opened ([`Go2Robot::link_stats`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StreamStats {
    /// Samples received.
    pub samples: u64,
    /// The longest time between two consecutive samples, s (0 before the second).
    pub longest_gap_s: f64,
    /// When the last sample arrived (the driver's monotonic clock, s).
    pub last_s: Option<f64>,
    /// When the current unbroken run began: the first sample after a gap longer than the
    /// topic's timeout, or the first sample of all.
    pub steady_since_s: Option<f64>,
}

impl StreamStats {
    /// Counts a sample that arrived at `now`; a gap over `timeout_s` starts a new run.
    pub fn record(&mut self, now: f64, timeout_s: f64) {
        match self.last_s {
            Some(last) => {
                let gap = now - last;
                self.longest_gap_s = self.longest_gap_s.max(gap);
                if gap > timeout_s {
                    self.steady_since_s = Some(now);
                }
            }
            None => self.steady_since_s = Some(now),
        }
        self.samples += 1;
        self.last_s = Some(now);
    }

    /// Whether samples have arrived with no gap over `timeout_s` for at least `span_s` up to
    /// `now`, the last one within `timeout_s`.
    pub fn steady_for(&self, span_s: f64, timeout_s: f64, now: f64) -> bool {
        match (self.last_s, self.steady_since_s) {
            (Some(last), Some(since)) => now - last <= timeout_s && now - since >= span_s,
            _ => false,
        }
    }
}

/// How the robot's topics have arrived since the driver opened: a link check for bring-up.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LinkStats {
    /// `rt/sportmodestate`.
    pub state: StreamStats,
    /// `rt/utlidar/range_info`.
    pub range_info: StreamStats,
    /// `rt/utlidar/cloud`.
    pub cloud: StreamStats,
    /// Samples of any topic that could not be decoded.
    pub decode_errors: u64,
    /// The readers of `rt/api/sport/request` matched now (the robot's sport service: 1).
    pub sport_request_readers: i32,
    /// The readers of `rt/api/videohub/request` matched now (the robot's camera service: 1).
    pub videohub_request_readers: i32,
}

#[derive(Default)]
struct State {
    sport: Option<(SportModeState, f64)>,
    range: Option<(PointStamped, f64)>,
    cloud: Option<(Scan, f64)>,
    cloud_error: Option<String>,
    responses: HashMap<i64, Response>,
    stats: LinkStats,
}

struct Shared {
    state: Mutex<State>,
    replies: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

fn health(s: &State, config: &Go2Config, now: f64) -> Result<()> {
    health_reason(s, config, now).map_err(Error::Robot)
}

/// Why the driver must stop now, if it must: the state or the range is missing or stale.
fn health_reason(s: &State, config: &Go2Config, now: f64) -> std::result::Result<(), String> {
    match &s.sport {
        Some((_, t)) if now - t <= config.state_timeout_s => {}
        Some((_, t)) => {
            return Err(format!(
                "Go2: no {} for {:.2} s (timeout {} s); stopped",
                topic::SPORT_MODE_STATE,
                now - t,
                config.state_timeout_s
            ));
        }
        None => return Err(format!("Go2: no {} received yet", topic::SPORT_MODE_STATE)),
    }
    if config.range_source != RangeSource::None && fresh_range(s, config, now).is_none() {
        return Err(format!(
            "Go2: no obstacle range ({}) for over {} s; stopped{}",
            match config.range_source {
                RangeSource::RangeInfo => topic::RANGE_INFO.to_string(),
                RangeSource::Cloud => topic::CLOUD.to_string(),
                _ => format!("{} or {}", topic::RANGE_INFO, topic::CLOUD),
            },
            config.range_timeout_s,
            s.cloud_error.as_ref().map(|e| format!(" (last cloud: {e})")).unwrap_or_default()
        ));
    }
    Ok(())
}

/// Whether opening may return: the state (and the range, unless there is none) healthy, and the
/// state arriving with no gap over its timeout for one whole timeout.
fn steady(s: &State, config: &Go2Config, now: f64) -> std::result::Result<(), String> {
    health_reason(s, config, now)?;
    let (span, timeout) = (config.state_timeout_s, config.state_timeout_s);
    if !s.stats.state.steady_for(span, timeout, now) {
        return Err(format!(
            "Go2: {} not yet steady ({} samples, the longest gap {:.2} s against the {} s timeout)",
            topic::SPORT_MODE_STATE,
            s.stats.state.samples,
            s.stats.state.longest_gap_s,
            config.state_timeout_s
        ));
    }
    Ok(())
}

/// The range reading in use: which source, borrowed from the state, and when it arrived.
enum Range<'a> {
    Info(&'a PointStamped, f64),
    Cloud(&'a Scan, f64),
}

impl Range<'_> {
    fn scan(self, zero_is_clear: bool) -> Scan {
        match self {
            Range::Info(p, _) => range_info_scan(p, zero_is_clear),
            Range::Cloud(c, _) => c.clone(),
        }
    }

    fn received_s(&self) -> f64 {
        match self {
            Range::Info(_, t) | Range::Cloud(_, t) => *t,
        }
    }
}

/// The fresh range reading of the configured source, if any (nothing is copied, so the health
/// check that runs before every command costs no allocation).
fn fresh_range<'a>(s: &'a State, config: &Go2Config, now: f64) -> Option<Range<'a>> {
    let fresh = |t: f64| now - t <= config.range_timeout_s;
    let info = || s.range.as_ref().filter(|(_, t)| fresh(*t)).map(|(p, t)| Range::Info(p, *t));
    let cloud = || s.cloud.as_ref().filter(|(_, t)| fresh(*t)).map(|(c, t)| Range::Cloud(c, *t));
    match config.range_source {
        RangeSource::Auto => info().or_else(cloud),
        RangeSource::RangeInfo => info(),
        RangeSource::Cloud => cloud(),
        RangeSource::None => None,
    }
}

/// The DDS side of the driver. Fields drop in order: the writers before the participant they
/// belong to, so each can tell discovery it is gone.
struct Link {
    sport: Mutex<DataWriter<Request, Xcdr1<Request>>>,
    video: Mutex<DataWriter<Request, Xcdr1<Request>>>,
    /// The readers each request writer has matched: sport, videohub.
    matched: Mutex<[i32; 2]>,
    shared: Arc<Shared>,
    next_id: AtomicI64,
    timeout_s: f64,
    participant: DomainParticipant,
}

impl Link {
    fn send(&self, writer: &Mutex<DataWriter<Request, Xcdr1<Request>>>, r: Request) -> Result<()> {
        let what = format!("API {}", r.api_id);
        writer
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .write(r, None)
            .map_err(|e| Error::Robot(format!("Go2: cannot send {what}: {e:?}")))
    }

    /// The readers of the sport and videohub requests matched now, from the writers' status
    /// events.
    fn matched_readers(&self) -> [i32; 2] {
        let mut matched = self.matched.lock().unwrap_or_else(|p| p.into_inner());
        for (k, writer) in [&self.sport, &self.video].into_iter().enumerate() {
            let w = writer.lock().unwrap_or_else(|p| p.into_inner());
            while let Some(status) = w.try_recv_status() {
                if let DataWriterStatus::PublicationMatched { current, .. } = status {
                    matched[k] = current.count();
                }
            }
        }
        *matched
    }

    fn id(&self) -> i64 {
        self.next_id.fetch_add(1, Ordering::Relaxed)
    }

    fn send_move(&self, v: [f64; 3]) -> Result<()> {
        self.send(&self.sport, Request::move_velocity(self.id(), v[0], v[1], v[2]))
    }

    /// A request with reply: waits for the response with the same id and checks its api id
    /// and status code.
    fn call(&self, service: &str, api_id: i64, parameter: &str) -> Result<Response> {
        let id = self.id();
        let writer = if service == "videohub" { &self.video } else { &self.sport };
        self.send(writer, Request { parameter: parameter.into(), ..Request::call(id, api_id) })?;
        let deadline = monotonic_s() + self.timeout_s;
        let mut s = self.shared.lock();
        loop {
            if let Some(r) = s.responses.remove(&id) {
                if r.api_id != api_id {
                    return Err(Error::Robot(format!(
                        "Go2 {service}: the reply to request {id} is for API {}, not {api_id}",
                        r.api_id
                    )));
                }
                if r.code != 0 {
                    return Err(Error::Robot(format!("Go2 {service}: API {api_id} failed with code {}", r.code)));
                }
                return Ok(r);
            }
            let left = deadline - monotonic_s();
            if left <= 0.0 {
                return Err(Error::Robot(format!(
                    "Go2 {service}: no reply to API {api_id} within {} s (code 3104, timeout)",
                    self.timeout_s
                )));
            }
            s = self.shared.replies.wait_timeout(s, Duration::from_secs_f64(left)).unwrap_or_else(|p| p.into_inner()).0;
        }
    }
}

/// The Go2's front camera through the videohub GetImageSample request.
struct VideoHub(Arc<Link>);

impl FrameSource for VideoHub {
    fn next_frame(&mut self) -> Result<RgbImage> {
        let r = self.0.call("videohub", api::GET_IMAGE_SAMPLE, "")?;
        decode_jpeg(&r.binary, "Go2 videohub")
    }

    fn describe(&self) -> String {
        "Go2 front camera (videohub)".into()
    }
}

/// A Unitree Go2 over DDS, implementing [`Robot`].
///
/// Opening joins the domain, subscribes to the sport state, the range topics and the
/// responses, and returns once the stream is steady: the state has arrived with no gap over
/// `state_timeout_s` for one whole `state_timeout_s`, and a range is fresh (unless the range
/// source is none). [`Go2Robot::link_stats`] tells how the topics have arrived since.
/// Motion is a stream of Move requests (API 1008, no reply) at `command_rate_hz` from a
/// [`StreamerThread`]; [`Robot::stop`] sends a zero Move and StopMove (1003).
///
/// When the state or range stops arriving for longer than its timeout the driver sends a zero
/// Move, refuses further motion and reports an error; it never replays an old command. Wrap it
/// in [`SafetyLayer`](crate::safety::SafetyLayer): the observation's scan is the three
/// `range_info` rays (or the cloud's front sector), so the layer's obstacle stop engages.
pub struct Go2Robot {
    config: Go2Config,
    link: Arc<Link>,
    camera: Box<dyn FrameSource>,
    stream: DriverStream,
    quit: Arc<AtomicBool>,
    receiver: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for Go2Robot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Go2Robot")
            .field("domain", &self.config.domain)
            .field("iface", &self.config.iface)
            .finish_non_exhaustive()
    }
}

fn dds_err(what: &str) -> impl Fn(rustdds::dds::CreateError) -> Error + '_ {
    move |e| Error::Robot(format!("Go2: cannot create {what}: {e:?}"))
}

impl Go2Robot {
    /// Joins the robot's DDS domain and waits for its state. `camera`: `None` uses the front
    /// camera over videohub; pass any [`FrameSource`] to use another.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] for a bad config; [`Error::Robot`] for an unknown interface,
    /// a DDS failure, or no state (or range) within `startup_timeout_s`.
    pub fn open(config: Go2Config, camera: Option<Box<dyn FrameSource>>) -> Result<Self> {
        config.validate()?;
        let dp = participant(config.domain, config.iface.as_deref())?;
        let topic_of = |name: &str, type_name: &str| {
            dp.create_topic(name.into(), type_name.into(), &reader_qos(1), TopicKind::NoKey).map_err(dds_err(name))
        };
        let t_sport_req = topic_of(topic::SPORT_REQUEST, Request::TYPE_NAME)?;
        let t_video_req = topic_of(topic::VIDEO_REQUEST, Request::TYPE_NAME)?;
        let t_sport_resp = topic_of(topic::SPORT_RESPONSE, Response::TYPE_NAME)?;
        let t_video_resp = topic_of(topic::VIDEO_RESPONSE, Response::TYPE_NAME)?;
        let t_state = topic_of(topic::SPORT_MODE_STATE, SportModeState::TYPE_NAME)?;
        let t_range = topic_of(topic::RANGE_INFO, PointStamped::TYPE_NAME)?;
        let t_cloud = topic_of(topic::CLOUD, PointCloud2::TYPE_NAME)?;
        let publisher = dp.create_publisher(&writer_qos(8)).map_err(dds_err("a publisher"))?;
        let subscriber = dp.create_subscriber(&reader_qos(1)).map_err(dds_err("a subscriber"))?;
        let sport = publisher
            .create_datawriter_no_key::<Request, Xcdr1<Request>>(&t_sport_req, Some(writer_qos(8)))
            .map_err(dds_err(topic::SPORT_REQUEST))?;
        let video = publisher
            .create_datawriter_no_key::<Request, Xcdr1<Request>>(&t_video_req, Some(writer_qos(8)))
            .map_err(dds_err(topic::VIDEO_REQUEST))?;
        let mut r_sport_resp = subscriber
            .create_datareader_no_key::<Response, Xcdr1<Response>>(&t_sport_resp, Some(reader_qos(32)))
            .map_err(dds_err(topic::SPORT_RESPONSE))?;
        let mut r_video_resp = subscriber
            .create_datareader_no_key::<Response, Xcdr1<Response>>(&t_video_resp, Some(reader_qos(4)))
            .map_err(dds_err(topic::VIDEO_RESPONSE))?;
        let mut r_state = subscriber
            .create_datareader_no_key::<SportModeState, Xcdr1<SportModeState>>(&t_state, Some(reader_qos(1)))
            .map_err(dds_err(topic::SPORT_MODE_STATE))?;
        let mut r_range = subscriber
            .create_datareader_no_key::<PointStamped, Xcdr1<PointStamped>>(&t_range, Some(reader_qos(1)))
            .map_err(dds_err(topic::RANGE_INFO))?;
        let mut r_cloud = subscriber
            .create_datareader_no_key::<PointCloud2, Xcdr1<PointCloud2>>(&t_cloud, Some(reader_qos(1)))
            .map_err(dds_err(topic::CLOUD))?;

        let shared = Arc::new(Shared { state: Mutex::new(State::default()), replies: Condvar::new() });
        let quit = Arc::new(AtomicBool::new(false));
        let (rx_shared, rx_quit, sector) = (shared.clone(), quit.clone(), config.cloud);
        let (state_timeout, range_timeout) = (config.state_timeout_s, config.range_timeout_s);
        let receiver = std::thread::Builder::new()
            .name("minav-go2-receiver".into())
            .spawn(move || {
                while !rx_quit.load(Ordering::Relaxed) {
                    let mut got_reply = false;
                    let mut errors = 0u64;
                    let now = monotonic_s();
                    let mut s = rx_shared.lock();
                    loop {
                        match r_state.take_next_sample() {
                            Ok(Some(x)) => {
                                s.sport = Some((x.into_value(), now));
                                s.stats.state.record(now, state_timeout);
                            }
                            Ok(None) => break,
                            Err(_) => errors += 1,
                        }
                    }
                    loop {
                        match r_range.take_next_sample() {
                            Ok(Some(x)) => {
                                s.range = Some((x.into_value(), now));
                                s.stats.range_info.record(now, range_timeout);
                            }
                            Ok(None) => break,
                            Err(_) => errors += 1,
                        }
                    }
                    loop {
                        match r_cloud.take_next_sample() {
                            Ok(Some(x)) => {
                                s.stats.cloud.record(now, range_timeout);
                                match x.into_value().xyz() {
                                    Ok(points) => s.cloud = Some((sector.scan(&points), now)),
                                    Err(e) => s.cloud_error = Some(e),
                                }
                            }
                            Ok(None) => break,
                            Err(_) => errors += 1,
                        }
                    }
                    for reader in [&mut r_sport_resp, &mut r_video_resp] {
                        loop {
                            match reader.take_next_sample() {
                                Ok(Some(x)) => {
                                    let r = x.into_value();
                                    s.responses.insert(r.id, r);
                                    got_reply = true;
                                }
                                Ok(None) => break,
                                Err(_) => errors += 1,
                            }
                        }
                    }
                    // Replies nobody waits for any more (timed out) must not pile up.
                    if s.responses.len() > 256 {
                        s.responses.clear();
                    }
                    s.stats.decode_errors += errors;
                    drop(s);
                    if got_reply {
                        rx_shared.replies.notify_all();
                    }
                    std::thread::sleep(Duration::from_millis(2));
                }
            })
            .map_err(|e| Error::Robot(format!("cannot start the Go2 receiver thread: {e}")))?;
        let start_id =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(1, |d| d.as_nanos() as i64);
        let link = Arc::new(Link {
            sport: Mutex::new(sport),
            video: Mutex::new(video),
            matched: Mutex::new([0; 2]),
            shared: shared.clone(),
            next_id: AtomicI64::new(start_id),
            timeout_s: config.request_timeout_s,
            participant: dp,
        });
        let needs_videohub = camera.is_none();
        let camera = camera.unwrap_or_else(|| Box::new(VideoHub(link.clone())));
        let zero_link = link.clone();
        let stream = DriverStream::new("Go2", move || zero_link.send_move([0.0; 3]));
        let mut robot =
            Self { config: config.clone(), link: link.clone(), camera, stream, quit, receiver: Some(receiver) };

        // Wait until the state stream is steady. The lock is taken for the check alone: held
        // across the sleep, it would keep the receiver from storing what arrives.
        let deadline = monotonic_s() + config.startup_timeout_s;
        loop {
            let now = monotonic_s();
            let status = steady(&shared.lock(), &config, now).and_then(|()| {
                // A request written before the robot's service has matched the writer is lost.
                let [sport_readers, video_readers] = link.matched_readers();
                match (sport_readers, video_readers) {
                    (0, _) => Err(format!("Go2: the sport service has not matched {} yet", topic::SPORT_REQUEST)),
                    (_, 0) if needs_videohub => {
                        Err(format!("Go2: the camera service has not matched {} yet", topic::VIDEO_REQUEST))
                    }
                    _ => Ok(()),
                }
            });
            let Err(e) = status else { break };
            if now > deadline {
                return Err(Error::Robot(format!(
                    "{e} (waited {} s on DDS domain {}{}: is the robot on, and the laptop's NIC at 192.168.123.99/24?)",
                    config.startup_timeout_s,
                    config.domain,
                    config.iface.as_deref().map(|i| format!(", interface {i}")).unwrap_or_default()
                )));
            }
            std::thread::sleep(Duration::from_millis(20));
        }

        let (sink_link, sink_config) = (link, config.clone());
        let limits = config.limits;
        let guard = CommandGuard {
            config: config.safety,
            limits,
            max_range_age_s: config.range_max_age_s,
            has_ranges: config.range_source != RangeSource::None,
        };
        robot.stream.start(StreamerThread::spawn(config.streamer(), move |cmd| {
            if cmd == [0.0; 3] {
                return sink_link.send_move([0.0; 3]);
            }
            let cmd = {
                let (s, now) = (sink_link.shared.lock(), monotonic_s());
                if let Err(e) = health(&s, &sink_config, now) {
                    drop(s);
                    let _ = sink_link.send_move([0.0; 3]);
                    return Err(e);
                }
                let reading = fresh_range(&s, &sink_config, now).map(|r| {
                    let age = now - r.received_s();
                    (r.scan(sink_config.range_info_zero_is_clear), age)
                });
                guard.check(cmd, reading.as_ref().map(|(scan, age)| (scan, *age)))
            };
            sink_link.send_move([cmd[0] * limits.vx_mps, cmd[1] * limits.vy_mps, cmd[2] * limits.wz_radps])
        })?);
        Ok(robot)
    }

    /// Samples that could not be decoded so far.
    pub fn decode_errors(&self) -> u64 {
        self.link.shared.lock().stats.decode_errors
    }

    /// How the state and range topics have arrived since opening: samples, the longest gap
    /// between two, and when the last came. On a robot, the first check of the link.
    pub fn link_stats(&self) -> LinkStats {
        let [sport_request_readers, videohub_request_readers] = self.link.matched_readers();
        LinkStats { sport_request_readers, videohub_request_readers, ..self.link.shared.lock().stats }
    }

    /// The latest sport mode state.
    pub fn sport_state(&self) -> Option<SportModeState> {
        self.link.shared.lock().sport.as_ref().map(|(s, _)| s.clone())
    }

    /// Damp (API 1001): the motors go limp and the robot sinks to the ground. The last resort.
    ///
    /// # Errors
    ///
    /// [`Error::Robot`] if the robot does not confirm.
    pub fn damp(&mut self) -> Result<()> {
        self.stream.halt();
        self.link.call("sport", api::DAMP, "{}").map(|_| ())
    }

    /// Any sport API call with a reply (for the calls this driver does not wrap).
    ///
    /// # Errors
    ///
    /// [`Error::Robot`] on timeout or a non-zero status code.
    pub fn call(&self, api_id: i64, parameter: &str) -> Result<Response> {
        self.link.call("sport", api_id, parameter)
    }

    /// The DDS participant (to add topics of your own).
    pub fn participant(&self) -> &DomainParticipant {
        &self.link.participant
    }

    fn check(&mut self) -> Result<()> {
        self.stream.check(health(&self.link.shared.lock(), &self.config, monotonic_s()))
    }
}

impl Robot for Go2Robot {
    fn observe(&mut self) -> Result<Observation> {
        self.check()?;
        let frame = self.stream.frame(&mut *self.camera)?;
        let now = monotonic_s();
        let s = self.link.shared.lock();
        let (sport, _) = s.sport.as_ref().expect("checked by health");
        let pose = Pose2::new(f64::from(sport.position[0]), f64::from(sport.position[1]), sport.yaw());
        let scan = fresh_range(&s, &self.config, now).map(|r| r.scan(self.config.range_info_zero_is_clear));
        // `velocity` and `yaw_speed` as the robot reports them (m/s and rad/s in the body frame,
        // as Unitree documents for the Go1's HighState).
        let velocity = [sport.velocity[0], sport.velocity[1], sport.yaw_speed];
        Ok(Observation {
            pose: pose.is_finite().then_some(pose),
            nearest_obstacle_m: scan.as_ref().map(Scan::nearest),
            scan,
            velocity: velocity.iter().all(|v| v.is_finite()).then_some(velocity),
            ..Observation::new(self.now_s(), frame)
        })
    }

    fn command(&mut self, action: Action) -> Result<Action> {
        self.check()?;
        self.stream.set_target(action)?;
        Ok(action)
    }

    fn stop(&mut self) -> Result<()> {
        self.stream.stop()?;
        // StopMove without waiting for its reply: a stop must not block the control loop.
        let id = self.link.id();
        self.link.send(&self.link.sport, Request { noreply: true, ..Request::call(id, api::STOP_MOVE) })
    }

    fn start(&mut self) -> Result<()> {
        if self.config.lifecycle {
            self.link.call("sport", api::STAND_UP, "{}")?;
            self.link.call("sport", api::BALANCE_STAND, "{}")?;
        }
        Ok(())
    }

    fn shutdown(&mut self) -> Result<()> {
        self.stream.halt();
        if self.config.lifecycle {
            self.link.call("sport", api::STOP_MOVE, "{}")?;
            self.link.call("sport", api::STAND_DOWN, "{}")?;
        }
        Ok(())
    }

    fn limits(&self) -> VelocityLimits {
        self.config.limits
    }

    fn name(&self) -> String {
        "go2".into()
    }
}

impl Drop for Go2Robot {
    fn drop(&mut self) {
        self.stream.shutdown();
        self.quit.store(true, Ordering::Relaxed);
        if let Some(h) = self.receiver.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::go2::msg::Header;

    fn point(point: [f64; 3]) -> PointStamped {
        PointStamped { header: Header { sec: 0, nanosec: 0, frame_id: String::new() }, point }
    }

    /// A run is steady once it has lasted the span with no gap over the timeout; a longer gap
    /// starts a new run, and the longest gap is kept.
    #[test]
    fn a_stream_is_steady_after_an_unbroken_span() {
        let mut st = StreamStats::default();
        assert!(!st.steady_for(0.5, 0.5, 0.0));
        for k in 0..10 {
            st.record(k as f64 * 0.1, 0.5);
        }
        assert_eq!(st.samples, 10);
        assert!((st.longest_gap_s - 0.1).abs() < 1e-9);
        assert!(st.steady_for(0.5, 0.5, 0.9), "0.9 s unbroken");
        assert!(!st.steady_for(0.5, 0.5, 1.5), "the last sample is 0.6 s old");
        st.record(2.0, 0.5);
        assert_eq!(st.steady_since_s, Some(2.0), "a 1.1 s gap starts a new run");
        assert!((st.longest_gap_s - 1.1).abs() < 1e-9);
        assert!(!st.steady_for(0.5, 0.5, 2.1));
        st.record(2.3, 0.5);
        st.record(2.6, 0.5);
        assert!(st.steady_for(0.5, 0.5, 2.6));
    }

    /// `range_info`'s rays are right, front and left; a 0 is no reading unless configured to
    /// mean clear, and a direction without a reading stops translation that way.
    #[test]
    fn a_zero_range_is_no_reading_unless_it_is_known_to_mean_clear() {
        let scan = range_info_scan(&point([0.0, 2.0, 1.5]), false);
        assert_eq!(scan.ranges_m[0], 1.5);
        assert_eq!(scan.ranges_m[2], 2.0);
        assert!(scan.ranges_m[1].is_nan(), "{scan:?}");
        let (limits, safety) =
            (VelocityLimits { vx_mps: 0.5, vy_mps: 0.5, wz_radps: 1.0 }, Go2Config::default_safety());
        let forward = Action::new(1.0, 0.0, 0.0).unwrap();
        let checked = crate::safety::safe_action(forward, Some(&scan), None, &limits, &safety);
        assert_eq!(checked, Action::ZERO, "forward is unseen");
        let clear = range_info_scan(&point([0.0, 2.0, 1.5]), true);
        assert_eq!(clear.ranges_m[1], f32::INFINITY);
        assert_eq!(crate::safety::safe_action(forward, Some(&clear), None, &limits, &safety), forward);
        assert!(range_info_scan(&point([f64::NAN, -1.0, 1.0]), true).ranges_m[1..].iter().all(|r| r.is_nan()));
    }
}
