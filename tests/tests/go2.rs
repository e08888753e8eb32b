//! The Go2 driver against a fake Go2: a second RustDDS participant (same host, loopback
//! discovery) with the real topic names, type names and CDR layouts. It answers sport and
//! videohub requests, integrates the last Move into its state (published in XCDR2, so the
//! driver's XCDR2 decoding is exercised), publishes range and cloud, and can fall silent.
//! Each test uses its own DDS domain so tests running in parallel never hear each other.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use minav_core::{Action, RgbImage, Robot};
use minav_robots::go2::cdr::CdrType;
use minav_robots::go2::dds::{Xcdr1, Xcdr2, participant, reader_qos, writer_qos};
use minav_robots::go2::msg::{
    Header, ImuState, PointCloud2, PointStamped, Request, Response, SportModeState, api, parse_move_parameter, topic,
};
use minav_robots::go2::{Go2Config, Go2Robot, RangeSource};
use minav_robots::safety::{SafetyConfig, SafetyLayer};
use rustdds::policy::{History, Reliability};
use rustdds::{QosPolicyBuilder, TopicKind};

#[derive(Debug)]
struct Control {
    silent: bool,
    range: bool,
    cloud: bool,
    front_m: f64,
    /// Status code answered to StandUp.
    stand_up_code: i32,
    /// Do not answer requests at all.
    no_replies: bool,
}

impl Default for Control {
    fn default() -> Self {
        Self { silent: false, range: true, cloud: false, front_m: 3.0, stand_up_code: 0, no_replies: false }
    }
}

struct FakeGo2 {
    requests: Arc<Mutex<Vec<(Instant, Request)>>>,
    control: Arc<Mutex<Control>>,
    quit: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    domain: u16,
}

fn jpeg() -> Vec<u8> {
    let mut img = RgbImage::filled(48, 32, [30, 160, 90]).unwrap();
    img.as_bytes_mut()[0] = 255;
    img.to_jpeg(90).unwrap()
}

impl FakeGo2 {
    fn start(domain: u16) -> Self {
        let requests: Arc<Mutex<Vec<(Instant, Request)>>> = Arc::default();
        let control: Arc<Mutex<Control>> = Arc::default();
        let quit = Arc::new(AtomicBool::new(false));
        let (seen, ctl, stop) = (requests.clone(), control.clone(), quit.clone());
        let thread = std::thread::spawn(move || {
            let dp = participant(domain, None).unwrap();
            let reliable_reader = QosPolicyBuilder::new()
                .reliability(Reliability::Reliable { max_blocking_time: rustdds::Duration::from_millis(100) })
                .history(History::KeepLast { depth: 64 })
                .build();
            let t = |name: &str, ty: &str| {
                dp.create_topic(name.into(), ty.into(), &reader_qos(1), TopicKind::NoKey).unwrap()
            };
            let publisher = dp.create_publisher(&writer_qos(8)).unwrap();
            let subscriber = dp.create_subscriber(&reliable_reader).unwrap();
            let mut sport_req = subscriber
                .create_datareader_no_key::<Request, Xcdr1<Request>>(
                    &t(topic::SPORT_REQUEST, Request::TYPE_NAME),
                    Some(reliable_reader.clone()),
                )
                .unwrap();
            let mut video_req = subscriber
                .create_datareader_no_key::<Request, Xcdr1<Request>>(
                    &t(topic::VIDEO_REQUEST, Request::TYPE_NAME),
                    Some(reliable_reader),
                )
                .unwrap();
            let sport_resp = publisher
                .create_datawriter_no_key::<Response, Xcdr1<Response>>(
                    &t(topic::SPORT_RESPONSE, Response::TYPE_NAME),
                    None,
                )
                .unwrap();
            let video_resp = publisher
                .create_datawriter_no_key::<Response, Xcdr2<Response>>(
                    &t(topic::VIDEO_RESPONSE, Response::TYPE_NAME),
                    None,
                )
                .unwrap();
            let state_w = publisher
                .create_datawriter_no_key::<SportModeState, Xcdr2<SportModeState>>(
                    &t(topic::SPORT_MODE_STATE, SportModeState::TYPE_NAME),
                    None,
                )
                .unwrap();
            let range_w = publisher
                .create_datawriter_no_key::<PointStamped, Xcdr1<PointStamped>>(
                    &t(topic::RANGE_INFO, PointStamped::TYPE_NAME),
                    None,
                )
                .unwrap();
            let cloud_w = publisher
                .create_datawriter_no_key::<PointCloud2, Xcdr2<PointCloud2>>(
                    &t(topic::CLOUD, PointCloud2::TYPE_NAME),
                    None,
                )
                .unwrap();
            let image = jpeg();
            let (mut x, mut y, mut yaw) = (0.0f64, 0.0f64, 0.0f64);
            let mut vel = [0.0f64; 3];
            let mut last_move = Instant::now();
            let mut last = Instant::now();
            let mut tick = 0u64;
            while !stop.load(Ordering::Relaxed) {
                let c = ctl.lock().unwrap();
                for (reader, video) in [(&mut sport_req, false), (&mut video_req, true)] {
                    while let Ok(Some(s)) = reader.take_next_sample() {
                        let r = s.into_value();
                        seen.lock().unwrap().push((Instant::now(), r.clone()));
                        if r.api_id == api::MOVE && !video {
                            vel = parse_move_parameter(&r.parameter).expect("Move parameter");
                            last_move = Instant::now();
                        }
                        if r.api_id == api::STOP_MOVE && !video {
                            vel = [0.0; 3];
                        }
                        if r.noreply || c.no_replies {
                            continue;
                        }
                        let code = if r.api_id == api::STAND_UP && !video { c.stand_up_code } else { 0 };
                        let resp = Response {
                            id: r.id,
                            api_id: r.api_id,
                            code,
                            data: "{}".into(),
                            binary: if video { image.clone() } else { vec![] },
                        };
                        if video {
                            video_resp.write(resp, None).unwrap()
                        } else {
                            sport_resp.write(resp, None).unwrap()
                        }
                    }
                }
                // The robot holds the last Move about 1 s.
                if last_move.elapsed() > Duration::from_secs(1) {
                    vel = [0.0; 3];
                }
                let dt = last.elapsed().as_secs_f64();
                last = Instant::now();
                x += (vel[0] * yaw.cos() - vel[1] * yaw.sin()) * dt;
                y += (vel[0] * yaw.sin() + vel[1] * yaw.cos()) * dt;
                yaw += vel[2] * dt;
                if !c.silent {
                    let state = SportModeState {
                        imu: ImuState { rpy: [0.0, 0.0, yaw as f32], ..ImuState::default() },
                        mode: 3,
                        position: [x as f32, y as f32, 0.3],
                        velocity: [vel[0] as f32, vel[1] as f32, 0.0],
                        yaw_speed: vel[2] as f32,
                        path_point: vec![Default::default(); 10],
                        ..SportModeState::default()
                    };
                    state_w.write(state, None).unwrap();
                    if tick.is_multiple_of(5) {
                        if c.range {
                            let p = PointStamped {
                                header: Header { frame_id: "utlidar".into(), ..Header::default() },
                                point: [c.front_m, 2.0, 2.0],
                            };
                            range_w.write(p, None).unwrap();
                        }
                        if c.cloud {
                            // A wall segment ahead at front_m, and the floor (ignored by the z band).
                            let mut pts: Vec<[f32; 3]> =
                                (-5..=5).map(|k| [c.front_m as f32, k as f32 * 0.02, 0.1]).collect();
                            pts.push([0.3, 0.0, -0.4]);
                            cloud_w.write(PointCloud2::from_points("utlidar_lidar", &pts), None).unwrap();
                        }
                    }
                }
                drop(c);
                tick += 1;
                std::thread::sleep(Duration::from_millis(20));
            }
        });
        Self { requests, control, quit, thread: Some(thread), domain }
    }

    /// A driver config for this fake: the defaults (0.5 s state timeout, 1 s range timeout,
    /// 0.25 s range age) on the fake's domain.
    fn config(&self) -> Go2Config {
        Go2Config { domain: self.domain, ..Go2Config::default() }
    }

    fn requests_since(&self, t: Instant) -> Vec<Request> {
        self.requests.lock().unwrap().iter().filter(|(at, _)| *at >= t).map(|(_, r)| r.clone()).collect()
    }

    fn moves_since(&self, t: Instant) -> Vec<(Instant, [f64; 3])> {
        self.requests
            .lock()
            .unwrap()
            .iter()
            .filter(|(at, r)| *at >= t && r.api_id == api::MOVE)
            .map(|(at, r)| (*at, parse_move_parameter(&r.parameter).unwrap()))
            .collect()
    }

    fn last_move(&self) -> Option<[f64; 3]> {
        self.moves_since(Instant::now() - Duration::from_secs(3600)).last().map(|m| m.1)
    }
}

impl Drop for FakeGo2 {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn sleep_s(s: f64) {
    std::thread::sleep(Duration::from_secs_f64(s));
}

/// Polls `done` every 20 ms until it holds or 10 s have passed; returns whether it held.
fn eventually(mut done: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if done() {
            return true;
        }
        sleep_s(0.02);
    }
    done()
}

#[test]
fn lifecycle_moves_odometry_and_camera() {
    let fake = FakeGo2::start(61);
    let mut robot = Go2Robot::open(fake.config(), None).unwrap();
    let t0 = Instant::now();
    robot.start().unwrap();
    let lifecycle: Vec<i64> =
        fake.requests_since(t0).iter().filter(|r| r.api_id != api::MOVE).map(|r| r.api_id).collect();
    assert_eq!(lifecycle, [api::STAND_UP, api::BALANCE_STAND]);
    let obs = robot.observe().unwrap();
    assert_eq!((obs.frame.width(), obs.frame.height()), (48, 32), "the JPEG from videohub, decoded");
    assert!(obs.frame.pixel(10, 10)[1] > 120);
    let t1 = Instant::now();
    for _ in 0..8 {
        robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap();
        sleep_s(0.2);
    }
    let moves = fake.moves_since(t1);
    let span = moves.last().unwrap().0.duration_since(moves[0].0).as_secs_f64();
    let rate = (moves.len() - 1) as f64 / span;
    assert!(rate >= 5.0, "{} Moves in {span:.2} s: {rate:.1} Hz", moves.len());
    let last = moves.last().unwrap().1;
    assert!((last[0] - 0.5).abs() < 0.01 && last[1] == 0.0 && last[2] == 0.0, "1.0 x the 0.5 m/s limit: {last:?}");
    let pose = robot.observe().unwrap().pose.unwrap();
    assert!(pose.x > 0.3 && pose.y.abs() < 0.01, "odometry follows: {pose:?}");
    assert_eq!(robot.decode_errors(), 0);
    let stats = robot.link_stats();
    assert!(stats.state.samples > 50 && stats.state.longest_gap_s < 0.5, "the state stream held: {stats:?}");
    assert_eq!((stats.sport_request_readers, stats.videohub_request_readers), (1, 1));
    assert!(fake.requests.lock().unwrap().iter().all(|(_, r)| r.lease_id == 0 && r.priority == 0));
    let t2 = Instant::now();
    robot.stop().unwrap();
    assert!(eventually(|| fake.requests_since(t2).iter().any(|r| r.api_id == api::STOP_MOVE)), "StopMove sent");
    assert!(eventually(|| fake.last_move() == Some([0.0; 3])), "the last Move is zero: {:?}", fake.last_move());
    let t3 = Instant::now();
    robot.shutdown().unwrap();
    let ids: Vec<i64> = fake.requests_since(t3).iter().filter(|r| r.api_id != api::MOVE).map(|r| r.api_id).collect();
    assert_eq!(ids, [api::STOP_MOVE, api::STAND_DOWN]);
}

#[test]
fn the_range_stop_engages() {
    let fake = FakeGo2::start(62);
    let mut safe = SafetyLayer::new(Go2Robot::open(fake.config(), None).unwrap(), SafetyConfig::default()).unwrap();
    let obs = safe.observe().unwrap();
    assert!((obs.nearest_obstacle_m.unwrap() - 2.0).abs() < 1e-6);
    assert_eq!(safe.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap().vx(), 1.0);
    fake.control.lock().unwrap().front_m = 0.25;
    assert!(
        eventually(|| safe.observe().unwrap().nearest_obstacle_m.is_some_and(|d| d < 0.3)),
        "the new range reached the driver"
    );
    let executed = safe.command(Action::new(1.0, 0.0, 0.5).unwrap()).unwrap();
    assert_eq!(executed.vx(), 0.0, "no translation towards the obstacle");
    assert_eq!(executed.wz(), 0.5, "rotation allowed");
    assert!(eventually(|| fake.last_move().is_some_and(|m| m[0] == 0.0)), "streamed: {:?}", fake.last_move());
    // range_info has no ray behind the head: backwards is unseen, so it is stopped too, while
    // sideways, where a ray sees 2 m, is allowed.
    assert_eq!(safe.command(Action::new(-0.5, 0.0, 0.0).unwrap()).unwrap().vx(), 0.0, "no retreat into the unseen");
    assert_eq!(safe.command(Action::new(0.0, 0.5, 0.0).unwrap()).unwrap().vy(), 0.5, "sideways allowed");
}

/// The driver checks every Move it streams, not only the actions the safety layer sees: a
/// command sent past the layer towards a near obstacle goes out without translation, and so does
/// one on a range reading older than the age limit, while rotation goes out.
#[test]
fn every_streamed_move_is_checked_against_the_freshest_range() {
    let fake = FakeGo2::start(69);
    fake.control.lock().unwrap().front_m = 0.25;
    let mut robot = Go2Robot::open(fake.config(), None).unwrap();
    robot.command(Action::new(1.0, 0.0, 0.5).unwrap()).unwrap();
    assert!(
        eventually(|| fake.last_move().is_some_and(|m| m[0] == 0.0 && m[2] > 0.0)),
        "towards the obstacle: {:?}",
        fake.last_move()
    );
    drop(robot);
    fake.control.lock().unwrap().front_m = 3.0;
    let config = Go2Config { range_max_age_s: 0.3, ..fake.config() };
    let mut robot = Go2Robot::open(config, None).unwrap();
    fake.control.lock().unwrap().range = false;
    sleep_s(0.5);
    let t = Instant::now();
    robot.command(Action::new(1.0, 0.0, 0.5).unwrap()).unwrap();
    assert!(
        eventually(|| fake.moves_since(t).last().is_some_and(|m| m.1[2] > 0.0)),
        "rotation goes out: {:?}",
        fake.last_move()
    );
    assert!(fake.moves_since(t).iter().all(|m| m.1[0] == 0.0), "translation on a stale range: {:?}", fake.last_move());
}

/// What the robot did is recorded beside what it was told: a collection on the fake Go2 carries
/// the velocity the robot reported in every record, and the recording's summary counts them.
#[test]
fn a_collection_records_the_velocity_the_robot_measured() {
    use minav_core::loops::{CollectConfig, collect_recording};
    let fake = FakeGo2::start(70);
    let mut robot = SafetyLayer::new(Go2Robot::open(fake.config(), None).unwrap(), SafetyConfig::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let config = CollectConfig { total_steps: 10, steps_per_episode: 10, ..CollectConfig::default() };
    let mut noise = minav_noise::NoiseKind::PinkUniform.build(minav_noise::DimRange::unit(3), 10).unwrap();
    let made = serde_json::json!({});
    collect_recording(&mut robot, &mut *noise, "pink", &rec, &config, 1, made, &mut |_| {
        std::ops::ControlFlow::Continue(())
    })
    .unwrap();
    let reader = minav_core::recording::RecordingReader::open(&rec).unwrap();
    let summary = reader.summary().unwrap();
    assert_eq!((summary.records, summary.with_measured), (10, 10));
    let moving = reader.records().map(|r| r.unwrap().measured.unwrap()).filter(|v| v[0] != 0.0).count();
    assert!(moving > 0, "the fake reports the velocity it integrates");
    // The Go2's image API says nothing of when a frame was captured.
    assert_eq!(summary.with_capture_time, 0);
}

/// The DDS peer falls silent mid-collection: a zero Move goes out within half a second of the
/// state timeout and only zero Moves after it, the collection ends with an error naming the
/// topic, and the recording keeps every step before it.
#[test]
fn a_peer_silent_mid_collection_is_stopped_and_its_recording_kept() {
    let fake = FakeGo2::start(71);
    let config = fake.config();
    let timeout = config.state_timeout_s;
    let robot = Go2Robot::open(config, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let collecting = minav_tests::collect_until_fault(robot, Go2Config::default_safety(), rec.clone());
    sleep_s(1.5);
    let t = Instant::now();
    fake.control.lock().unwrap().silent = true;
    let e = collecting.join().unwrap();
    assert!(e.contains("rt/sportmodestate") && e.contains("stopped"), "{e}");
    let moves = fake.moves_since(t);
    let first_zero = moves.iter().position(|(_, m)| *m == [0.0; 3]).expect("a zero Move after the silence");
    let after = moves[first_zero].0.duration_since(t).as_secs_f64();
    assert!(after <= timeout + 0.5, "the zero Move came {after:.2} s after the silence began");
    let detected = t + Duration::from_secs_f64(timeout);
    let late: Vec<_> =
        moves.iter().filter(|(at, m)| *at > detected + Duration::from_millis(100) && *m != [0.0; 3]).collect();
    assert!(late.is_empty(), "moving Moves after the silence was detected: {late:?}");
    assert!(minav_tests::readable_records(&rec) >= 3);
}

#[test]
fn the_cloud_stands_in_for_range_info() {
    let fake = FakeGo2::start(63);
    {
        let mut c = fake.control.lock().unwrap();
        c.range = false;
        c.cloud = true;
        c.front_m = 0.3;
    }
    let config = Go2Config { range_source: RangeSource::Auto, ..fake.config() };
    let mut safe = SafetyLayer::new(Go2Robot::open(config, None).unwrap(), SafetyConfig::default()).unwrap();
    let scan = safe.observe().unwrap().scan.unwrap();
    assert!((scan.nearest_within(0.0, 0.2) - 0.3).abs() < 0.01, "{}", scan.nearest_within(0.0, 0.2));
    assert_eq!(scan.nearest_within(std::f32::consts::PI, 1.0), f32::INFINITY, "the floor point is filtered out");
    assert_eq!(safe.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap().vx(), 0.0);
}

#[test]
fn silence_stops_and_reports() {
    let fake = FakeGo2::start(64);
    let config = fake.config();
    assert!(config.state_timeout_s < 0.8, "the silence below outlasts the state timeout");
    let mut robot = Go2Robot::open(config, None).unwrap();
    robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap();
    sleep_s(0.4);
    fake.control.lock().unwrap().silent = true;
    sleep_s(0.8);
    let t = Instant::now();
    let e = robot.observe().unwrap_err().to_string();
    assert!(e.contains("rt/sportmodestate") && e.contains("stopped"), "{e}");
    assert!(robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).is_err());
    assert!(eventually(|| !fake.moves_since(t).is_empty()), "a Move after the silence");
    let later = fake.moves_since(t);
    assert!(later.iter().all(|(_, m)| *m == [0.0; 3]), "only zero Moves after the silence: {later:?}");
}

#[test]
fn rpc_failures_are_reported() {
    let fake = FakeGo2::start(65);
    fake.control.lock().unwrap().stand_up_code = 4201;
    let mut robot = Go2Robot::open(fake.config(), None).unwrap();
    let e = robot.start().unwrap_err().to_string();
    assert!(e.contains("API 1004 failed with code 4201"), "{e}");
    fake.control.lock().unwrap().no_replies = true;
    let t = Instant::now();
    let e = robot.observe().unwrap_err().to_string();
    assert!(e.contains("videohub") && e.contains("no reply"), "{e}");
    assert!(t.elapsed() < Duration::from_secs(3));
}

#[test]
fn the_conformance_kit_passes() {
    let fake = FakeGo2::start(66);
    let mut robot = SafetyLayer::new(Go2Robot::open(fake.config(), None).unwrap(), SafetyConfig::default()).unwrap();
    minav_core::testing::check_robot(&mut robot, 10).unwrap();
}

#[test]
fn opening_without_a_robot_says_why() {
    let config = Go2Config { domain: 67, startup_timeout_s: 1.0, ..Go2Config::default() };
    let e = Go2Robot::open(config, None).unwrap_err().to_string();
    assert!(e.contains("rt/sportmodestate") && e.contains("domain 67"), "{e}");
    let e = Go2Robot::open(Go2Config { iface: Some("nosuchnic0".into()), ..Go2Config::default() }, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no network interface named nosuchnic0") && e.contains("lo"), "{e}");
    let e = Go2Robot::open(Go2Config { command_rate_hz: 2.0, ..Go2Config::default() }, None).unwrap_err().to_string();
    assert!(e.contains("command_rate_hz"), "{e}");
}

#[test]
fn a_named_interface_is_used() {
    // Loopback by name: the driver limits DDS to 127.0.0.1 and still finds the fake.
    let fake = FakeGo2::start(68);
    let config = Go2Config { iface: Some("lo".into()), ..fake.config() };
    let mut robot = Go2Robot::open(config, None).unwrap();
    robot.command(Action::new(0.5, 0.0, 0.0).unwrap()).unwrap();
    assert!(eventually(|| fake.last_move().is_some_and(|m| m[0] > 0.0)), "a forward Move reached the fake");
}
