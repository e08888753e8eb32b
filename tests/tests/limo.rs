//! The Limo driver against a fake Limo on pseudo-terminal pairs: the fake parses the real
//! 14-byte frames, requires the enable frame before it moves, echoes commands as motion state,
//! reports system state and yaw, and a second pty streams X2L LiDAR packets.

use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use minav_core::{Action, Robot};
use minav_robots::camera::JpegFrames;
use minav_robots::limo::lidar::{LidarMounting, revolution_packets};
use minav_robots::limo::protocol::{Euler, FrameDecoder, Message, Motion, MotionMode, SystemState};
use minav_robots::limo::{LimoConfig, LimoRobot};
use minav_robots::safety::{SafetyConfig, SafetyLayer};
use serialport::{SerialPort, TTYPort};

#[derive(Debug, Default)]
struct Seen {
    /// Every frame from the driver, with its arrival time.
    frames: Vec<(Instant, Message)>,
    /// Motion commands that arrived before any enable frame.
    before_enable: usize,
    enabled: bool,
    mecanum_announced: bool,
}

#[derive(Debug)]
struct Control {
    mode: MotionMode,
    error_code: u16,
    silent: bool,
    garbage: bool,
    front_mm: f64,
    lidar_silent: bool,
}

struct FakeLimo {
    seen: Arc<Mutex<Seen>>,
    control: Arc<Mutex<Control>>,
    quit: Arc<AtomicBool>,
    chassis_path: String,
    lidar_path: String,
    threads: Vec<std::thread::JoinHandle<()>>,
    // The slave ends stay open so the masters keep working before the driver opens them.
    _slaves: Vec<TTYPort>,
}

impl FakeLimo {
    fn start(mode: MotionMode) -> Self {
        let (mut chassis, chassis_slave) = TTYPort::pair().expect("pty pair");
        let (mut lidar, lidar_slave) = TTYPort::pair().expect("pty pair");
        chassis.set_timeout(Duration::from_millis(5)).unwrap();
        let seen: Arc<Mutex<Seen>> = Arc::default();
        let control = Arc::new(Mutex::new(Control {
            mode,
            error_code: 0,
            silent: false,
            garbage: false,
            front_mm: 3000.0,
            lidar_silent: false,
        }));
        let quit = Arc::new(AtomicBool::new(false));
        let mut threads = Vec::new();
        {
            let (seen, control, quit) = (seen.clone(), control.clone(), quit.clone());
            threads.push(std::thread::spawn(move || {
                let mut decoder = FrameDecoder::new();
                let mut frames = Vec::new();
                let mut buf = [0u8; 256];
                let mut last = Motion::default();
                let mut yaw_cdeg = 0.0f64;
                let mut next_tx = Instant::now();
                while !quit.load(Ordering::Relaxed) {
                    if let Ok(n) = chassis.read(&mut buf)
                        && n > 0
                    {
                        frames.clear();
                        decoder.push(&buf[..n], &mut frames);
                        let mut s = seen.lock().unwrap();
                        for f in &frames {
                            let m = Message::from_frame(f);
                            match m {
                                Message::ControlMode { mecanum } => {
                                    s.enabled = true;
                                    s.mecanum_announced |= mecanum;
                                }
                                Message::MotionCommand(c) if s.enabled => last = c,
                                Message::MotionCommand(_) => s.before_enable += 1,
                                _ => {}
                            }
                            s.frames.push((Instant::now(), m));
                        }
                    }
                    if Instant::now() < next_tx {
                        continue;
                    }
                    next_tx += Duration::from_millis(20);
                    let c = control.lock().unwrap();
                    if c.silent {
                        continue;
                    }
                    // The state reports the inner wheel angle back in the 0x221 convention.
                    let inner = f64::from(last.steering) * 1.64;
                    let steering = if inner > 0.0 { inner / 2.47 } else { inner / 1.64 };
                    let state = Motion { steering: steering.round() as i16, ..last };
                    yaw_cdeg += f64::from(last.angular) / 1000.0 * 0.02 * 180.0 / std::f64::consts::PI * 100.0;
                    let mut out = Vec::new();
                    if c.garbage {
                        out.extend([0x55, 0x0E, 0x02, 0x21, 1, 2, 3]);
                        let mut bad = Message::MotionState(state).to_frame().encode();
                        bad[13] ^= 0xFF;
                        out.extend(bad);
                        out.extend([0x00, 0x55, 0x55]);
                    }
                    let system = SystemState {
                        vehicle_state: 0,
                        control_mode: 1,
                        battery_dv: 121,
                        error_code: c.error_code,
                        motion_mode: c.mode.to_byte(),
                    };
                    for m in [
                        Message::SystemState(system),
                        Message::MotionState(state),
                        Message::Euler(Euler { yaw: yaw_cdeg.round() as i16, pitch: 0, roll: 0 }),
                    ] {
                        out.extend(m.to_frame().encode());
                    }
                    drop(c);
                    if chassis.write_all(&out).is_err() {
                        return;
                    }
                }
            }));
        }
        {
            let (control, quit) = (control.clone(), quit.clone());
            threads.push(std::thread::spawn(move || {
                while !quit.load(Ordering::Relaxed) {
                    let (front, silent) = {
                        let c = control.lock().unwrap();
                        (c.front_mm, c.lidar_silent)
                    };
                    if silent {
                        std::thread::sleep(Duration::from_millis(20));
                        continue;
                    }
                    // An object 20 degrees wide at raw 180 degrees (the robot's front).
                    let packets =
                        revolution_packets(500, 6.0, |a| if (a - 180.0).abs() < 10.0 { front } else { 3000.0 });
                    let bytes: Vec<u8> = packets.iter().flat_map(|p| p.encode()).collect();
                    if lidar.write_all(&bytes).is_err() {
                        return;
                    }
                    std::thread::sleep(Duration::from_millis(166));
                }
            }));
        }
        Self {
            chassis_path: chassis_slave.name().unwrap(),
            lidar_path: lidar_slave.name().unwrap(),
            seen,
            control,
            quit,
            threads,
            _slaves: vec![chassis_slave, lidar_slave],
        }
    }

    /// The driver's config for this fake. The feedback and LiDAR watchdogs get 3 s instead of
    /// 0.5 and 1 s: these tests are not about them, and on a loaded machine (CI beside training
    /// runs) the fake's threads have been descheduled for 0.68 s, long enough for the default
    /// watchdog to stop the robot mid-test. `silence_from_the_base_stops_and_reports` sets the
    /// default timeout back and tests the watchdog itself.
    fn config(&self, lidar: bool) -> LimoConfig {
        LimoConfig {
            port: self.chassis_path.clone(),
            lidar_port: lidar.then(|| self.lidar_path.clone()),
            lidar: LidarMounting::default(),
            feedback_timeout_s: 3.0,
            lidar_timeout_s: 3.0,
            // Without the LiDAR the driver lets no translation through unless told to (a base
            // on a stand, as here); the fake's revolutions are slower than the default age limit.
            lidar_max_age_s: 3.0,
            safety: minav_robots::safety::SafetyConfig { drive_without_ranges: !lidar, ..LimoConfig::default_safety() },
            ..Default::default()
        }
    }

    fn commands_since(&self, t: Instant) -> Vec<(Instant, Motion)> {
        let s = self.seen.lock().unwrap();
        s.frames
            .iter()
            .filter_map(|(at, m)| match m {
                Message::MotionCommand(c) if *at >= t => Some((*at, *c)),
                _ => None,
            })
            .collect()
    }

    fn last_command(&self) -> Option<Motion> {
        self.commands_since(Instant::now() - Duration::from_secs(3600)).last().map(|(_, c)| *c)
    }

    fn vanish(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            t.join().unwrap();
        }
    }
}

impl Drop for FakeLimo {
    fn drop(&mut self) {
        self.vanish();
    }
}

fn camera() -> Box<JpegFrames> {
    Box::new(JpegFrames::solid(32, 24, [90, 120, 200]).unwrap())
}

fn sleep_s(s: f64) {
    std::thread::sleep(Duration::from_secs_f64(s));
}

/// Without a LiDAR and without the explicit override, no streamed command translates; rotation
/// still goes out.
#[test]
fn without_a_lidar_the_stream_carries_no_translation_unless_overridden() {
    let fake = FakeLimo::start(MotionMode::Differential);
    let config = LimoConfig { safety: LimoConfig::default_safety(), ..fake.config(false) };
    let mut robot = LimoRobot::open(config, camera()).unwrap();
    let t0 = Instant::now();
    for _ in 0..3 {
        robot.command(Action::new(1.0, 0.0, 0.5).unwrap()).unwrap();
        sleep_s(0.2);
    }
    let cmds = fake.commands_since(t0);
    assert!(cmds.len() > 10, "{} commands", cmds.len());
    assert!(cmds.iter().all(|(_, m)| m.linear == 0 && m.lateral == 0), "translation went out: {:?}", cmds.last());
    assert!(cmds.last().unwrap().1.angular > 0, "rotation goes out: {:?}", cmds.last());
}

#[test]
fn enables_before_moving_streams_commands_and_integrates_odometry() {
    let fake = FakeLimo::start(MotionMode::Differential);
    let mut robot = LimoRobot::open(fake.config(false), camera()).unwrap();
    assert_eq!(robot.mode(), MotionMode::Differential);
    {
        let s = fake.seen.lock().unwrap();
        assert!(
            matches!(s.frames.first(), Some((_, Message::ControlMode { mecanum: false }))),
            "{:?}",
            s.frames.first()
        );
        assert_eq!(s.before_enable, 0);
    }
    let executed = robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap();
    assert_eq!(executed.to_array(), [1.0, 0.0, 0.0]);
    sleep_s(0.5);
    let t0 = Instant::now();
    // Keep commanding at the action rate, as the navigate loop would.
    for _ in 0..5 {
        robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap();
        sleep_s(0.2);
    }
    let cmds = fake.commands_since(t0);
    let span = cmds.last().unwrap().0.duration_since(cmds[0].0).as_secs_f64();
    let rate = (cmds.len() - 1) as f64 / span;
    assert!(rate >= 20.0, "{} commands in {span:.2} s: {rate:.1} Hz", cmds.len());
    // 1.0 x 0.5 m/s limit, after the streamer's ramp and smoothing.
    let last = cmds.last().unwrap().1;
    assert!((last.linear - 500).abs() <= 2 && (last.angular, last.lateral, last.steering) == (0, 0, 0), "{last:?}");
    let obs = robot.observe().unwrap();
    let pose = obs.pose.unwrap();
    assert!(pose.x > 0.3 && pose.x < 0.7 && pose.y.abs() < 0.01, "{pose:?}");
    let v = obs.velocity.expect("the base's motion state");
    assert!((f64::from(v[0]) - 0.5).abs() < 0.01 && v[1] == 0.0, "the measured velocity: {v:?}");
    assert_eq!((obs.frame.width(), obs.frame.height()), (32, 24));
    let status = robot.status();
    assert!((status.system.unwrap().battery_v() - 12.1).abs() < 1e-9);
    assert_eq!(status.chassis.bad_checksums, 0);
    robot.stop().unwrap();
    sleep_s(0.1);
    assert_eq!(fake.last_command().unwrap(), Motion::default());
    drop(robot);
    assert_eq!(fake.last_command().unwrap(), Motion::default(), "dropping the driver leaves a zero command");
    assert_eq!(fake.seen.lock().unwrap().before_enable, 0);
}

#[test]
fn every_motion_mode_maps_and_parses() {
    for mode in [MotionMode::Differential, MotionMode::Mecanum, MotionMode::Ackermann] {
        let fake = FakeLimo::start(mode);
        let mut robot = LimoRobot::open(fake.config(false), camera()).unwrap();
        assert_eq!(robot.mode(), mode, "the reported mode is used");
        let executed = robot.command(Action::new(0.8, 0.6, 0.4).unwrap()).unwrap();
        sleep_s(1.2);
        robot.command(Action::new(0.8, 0.6, 0.4).unwrap()).unwrap();
        sleep_s(0.3);
        let c = fake.last_command().unwrap();
        let status = robot.status();
        let m = status.motion.unwrap();
        match mode {
            MotionMode::Differential => {
                assert!((c.linear - 400).abs() <= 3 && (c.angular - 400).abs() <= 3, "{c:?}");
                assert_eq!((c.lateral, c.steering), (0, 0));
                assert_eq!(executed.vy(), 0.0, "lateral velocity is reported as not executed");
                assert!(status.reduced_commands >= 1);
                assert!(!fake.seen.lock().unwrap().mecanum_announced);
            }
            MotionMode::Mecanum => {
                assert!(
                    (c.linear - 400).abs() <= 3 && (c.lateral - 300).abs() <= 3 && (c.angular - 400).abs() <= 3,
                    "{c:?}"
                );
                assert_eq!(executed.to_array(), [0.8, 0.6, 0.4]);
                assert!(fake.seen.lock().unwrap().mecanum_announced, "mecanum announced with 0x421");
                assert!((m.lateral_mps() - 0.3).abs() < 0.01);
            }
            MotionMode::Ackermann => {
                assert_eq!((c.angular, c.lateral), (0, 0));
                assert!(c.steering > 0, "left turn: {c:?}");
                // The state's steering converts back to the commanded inner angle.
                let inner = f64::from(c.steering) / 1000.0 * 1.64;
                assert!((m.reported_inner_angle_rad() - inner).abs() < 0.01, "{m:?} vs {inner}");
                assert_eq!(executed.vy(), 0.0);
                assert!(executed.wz() > 0.0);
            }
        }
        assert!((m.linear_mps() - 0.4).abs() < 0.01, "{m:?}");
        let pose = robot.observe().unwrap().pose.unwrap();
        assert!(pose.x > 0.1, "{mode:?}: {pose:?}");
    }
}

#[test]
fn forced_mode_overrides_the_report() {
    let fake = FakeLimo::start(MotionMode::Differential);
    let config = LimoConfig { motion_mode: Some(MotionMode::Mecanum), ..fake.config(false) };
    let robot = LimoRobot::open(config, camera()).unwrap();
    assert_eq!(robot.mode(), MotionMode::Mecanum);
    let s = fake.seen.lock().unwrap();
    assert!(matches!(s.frames.first(), Some((_, Message::ControlMode { mecanum: true }))));
}

#[test]
fn resynchronises_after_garbage_and_bad_checksums() {
    let fake = FakeLimo::start(MotionMode::Differential);
    let mut robot = LimoRobot::open(fake.config(false), camera()).unwrap();
    fake.control.lock().unwrap().garbage = true;
    robot.command(Action::new(0.5, 0.0, 0.5).unwrap()).unwrap();
    sleep_s(0.6);
    robot.command(Action::new(0.5, 0.0, 0.5).unwrap()).unwrap();
    sleep_s(0.4);
    let obs = robot.observe().expect("garbage on the line is survived");
    let status = robot.status();
    assert!(status.chassis.bad_checksums >= 5, "{:?}", status.chassis);
    assert!(status.chassis.skipped_bytes > 0);
    let m = status.motion.unwrap();
    assert!((m.linear_mps() - 0.25).abs() < 0.01, "feedback still parsed: {m:?}");
    assert!(obs.pose.unwrap().yaw > 0.05, "yaw from 0x323 follows the turn");
}

#[test]
fn the_lidar_front_sector_stops_translation() {
    let fake = FakeLimo::start(MotionMode::Differential);
    let robot = LimoRobot::open(fake.config(true), camera()).unwrap();
    let mut safe = SafetyLayer::new(robot, SafetyConfig::default()).unwrap();
    let obs = safe.observe().unwrap();
    let scan = obs.scan.unwrap();
    assert!((scan.nearest_within(0.0, 0.5) - 3.0).abs() < 0.05, "{}", scan.nearest_within(0.0, 0.5));
    assert_eq!(safe.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap().vx(), 1.0, "free ahead");
    fake.control.lock().unwrap().front_mm = 250.0;
    sleep_s(0.5);
    let obs = safe.observe().unwrap();
    assert!((obs.scan.unwrap().nearest_within(0.0, 0.3) - 0.25).abs() < 0.02);
    let executed = safe.command(Action::new(1.0, 0.0, 0.3).unwrap()).unwrap();
    assert_eq!(executed.vx(), 0.0, "translation towards the obstacle is stopped");
    assert!(executed.wz() > 0.0, "rotation stays allowed");
    sleep_s(0.3);
    assert_eq!(fake.last_command().unwrap().linear, 0, "the base received the stop");
    let back = safe.command(Action::new(-0.5, 0.0, 0.0).unwrap()).unwrap();
    assert_eq!(back.vx(), -0.5, "retreat stays allowed");
}

#[test]
fn silence_from_the_base_stops_and_reports() {
    let fake = FakeLimo::start(MotionMode::Differential);
    let config = LimoConfig { feedback_timeout_s: LimoConfig::default().feedback_timeout_s, ..fake.config(false) };
    assert!(config.feedback_timeout_s < 0.8, "the silence below outlasts the watchdog");
    let mut robot = LimoRobot::open(config, camera()).unwrap();
    robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap();
    sleep_s(0.3);
    fake.control.lock().unwrap().silent = true;
    sleep_s(0.8);
    let t = Instant::now();
    let e = robot.observe().unwrap_err().to_string();
    assert!(e.contains("no valid frame") && e.contains(&fake.chassis_path), "{e}");
    assert!(robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).is_err(), "commands are refused while silent");
    sleep_s(0.3);
    let later = fake.commands_since(t);
    assert!(!later.is_empty() && later.iter().all(|(_, c)| c.linear == 0), "only zeros after the silence: {later:?}");
    assert_eq!(fake.last_command().unwrap(), Motion::default());
}

#[test]
fn a_fault_bit_stops_the_base() {
    let fake = FakeLimo::start(MotionMode::Differential);
    let mut robot = LimoRobot::open(fake.config(false), camera()).unwrap();
    robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap();
    fake.control.lock().unwrap().error_code = 0x0008;
    sleep_s(0.3);
    let e = robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap_err().to_string();
    assert!(e.contains("motor driver 1 error"), "{e}");
    sleep_s(0.1);
    assert_eq!(fake.last_command().unwrap(), Motion::default());
}

#[test]
fn a_vanished_port_is_reported_without_panic() {
    let mut fake = FakeLimo::start(MotionMode::Differential);
    let mut robot = LimoRobot::open(fake.config(true), camera()).unwrap();
    robot.command(Action::new(0.5, 0.0, 0.0).unwrap()).unwrap();
    let path = fake.chassis_path.clone();
    fake.vanish();
    drop(fake);
    sleep_s(0.8);
    let e = robot.observe().unwrap_err().to_string();
    eprintln!("vanished: {e}");
    assert!(e.contains(&format!("Limo chassis port {path}")) && e.contains("stopped"), "{e}");
    assert!(robot.command(Action::new(0.5, 0.0, 0.0).unwrap()).is_err());
    assert!(robot.stop().is_err() || robot.stop().is_ok(), "stop may fail on a gone port but must not panic");
    drop(robot);
}

#[test]
fn opening_without_a_base_names_the_port() {
    let (_master, slave) = TTYPort::pair().unwrap();
    let config = LimoConfig { port: slave.name().unwrap(), startup_timeout_s: 0.3, ..Default::default() };
    let e = LimoRobot::open(config, camera()).unwrap_err().to_string();
    assert!(e.contains("no system state") && e.contains(&slave.name().unwrap()), "{e}");
    let e = LimoRobot::open(LimoConfig { port: "/dev/does-not-exist".into(), ..Default::default() }, camera())
        .unwrap_err()
        .to_string();
    assert!(e.contains("cannot open the Limo chassis port /dev/does-not-exist"), "{e}");
    let e =
        LimoRobot::open(LimoConfig { command_rate_hz: 10.0, ..Default::default() }, camera()).unwrap_err().to_string();
    assert!(e.contains("command_rate_hz"), "{e}");
}

#[test]
fn the_conformance_kit_passes() {
    let fake = FakeLimo::start(MotionMode::Mecanum);
    let mut robot =
        SafetyLayer::new(LimoRobot::open(fake.config(true), camera()).unwrap(), SafetyConfig::default()).unwrap();
    minav_core::testing::check_robot(&mut robot, 12).unwrap();
}

/// Collects on the fake behind the safety layer (pink noise, 5 Hz) until `fault`, injected
/// after a second, ends it with an error; returns the error, when the fault came, and the
/// recording's directory.
fn collect_until_fault(
    fake: &mut FakeLimo,
    config: LimoConfig,
    fault: impl FnOnce(&mut FakeLimo),
) -> (String, Instant, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let safety = config.safety;
    let robot = LimoRobot::open(config, camera()).unwrap();
    let collecting = minav_tests::collect_until_fault(robot, safety, dir.path().join("rec"));
    sleep_s(1.0);
    let t = Instant::now();
    fault(fake);
    let e = collecting.join().unwrap();
    (e, t, dir)
}

/// The recording a failed collection leaves: readable to its last complete record.
fn readable_records(dir: &tempfile::TempDir) -> u64 {
    minav_tests::readable_records(&dir.path().join("rec"))
}

/// The chassis falls silent mid-collection: a zero command goes out within half a second of
/// the feedback timeout, the collection ends with an error naming the port, and the recording
/// keeps every step before it.
#[test]
fn a_base_silent_mid_collection_is_stopped_and_its_recording_kept() {
    let mut fake = FakeLimo::start(MotionMode::Mecanum);
    let timeout = LimoConfig::default().feedback_timeout_s;
    let config = LimoConfig { feedback_timeout_s: timeout, ..fake.config(true) };
    let (e, t, dir) = collect_until_fault(&mut fake, config, |f| f.control.lock().unwrap().silent = true);
    assert!(e.contains("no valid frame") && e.contains(&fake.chassis_path), "{e}");
    let zero = fake.commands_since(t).into_iter().find(|(_, c)| *c == Motion::default());
    let after = zero.expect("a zero command after the silence").0.duration_since(t).as_secs_f64();
    assert!(after <= timeout + 0.5, "the zero command came {after:.2} s after the silence began");
    assert!(readable_records(&dir) >= 3);
}

/// The LiDAR stops mid-collection: translation stops within half a second (its readings age
/// past the limit), the collection ends with an error naming the LiDAR's port at its timeout,
/// and the recording keeps every step before it.
#[test]
fn a_lidar_that_stops_mid_collection_stops_translation_within_half_a_second() {
    let mut fake = FakeLimo::start(MotionMode::Mecanum);
    let config = LimoConfig { lidar_timeout_s: 1.0, lidar_max_age_s: 0.3, ..fake.config(true) };
    let (e, t, dir) = collect_until_fault(&mut fake, config, |f| f.control.lock().unwrap().lidar_silent = true);
    assert!(e.contains("LiDAR") && e.contains(&fake.lidar_path), "{e}");
    let still = fake.commands_since(t).into_iter().find(|(_, c)| c.linear == 0 && c.lateral == 0);
    let after = still.expect("a command without translation").0.duration_since(t).as_secs_f64();
    assert!(after <= 0.5, "translation stopped {after:.2} s after the LiDAR did");
    assert!(readable_records(&dir) >= 3);
}

/// The chassis port vanishes mid-collection: the collection ends within half a second with an
/// error naming the port, and the recording keeps every step before it.
#[test]
fn a_port_that_vanishes_mid_collection_ends_it_with_the_recording_kept() {
    let mut fake = FakeLimo::start(MotionMode::Mecanum);
    let path = fake.chassis_path.clone();
    let config = fake.config(true);
    let (e, t, dir) = collect_until_fault(&mut fake, config, FakeLimo::vanish);
    let after = t.elapsed().as_secs_f64();
    assert!(e.contains(&path), "{e}");
    // Half a second, plus the action period (0.2 s) the collection waits between steps.
    assert!(after <= 0.5 + 0.2, "ended {after:.2} s after the port vanished");
    assert!(readable_records(&dir) >= 3);
}

/// A camera that stops: the robot is halted at once (a zero command within half a second) and
/// the observation's error names the camera.
#[test]
fn a_camera_that_stops_halts_the_base() {
    struct Dying(u32);
    impl minav_robots::camera::FrameSource for Dying {
        fn next_frame(&mut self) -> minav_core::Result<minav_core::RgbImage> {
            self.0 = self.0.saturating_sub(1);
            if self.0 == 0 {
                return Err(minav_core::Error::Robot("camera /dev/video-fake: no frame within 2000 ms".into()));
            }
            minav_core::RgbImage::filled(8, 8, [10, 20, 30])
        }
        fn describe(&self) -> String {
            "fake".into()
        }
    }
    let fake = FakeLimo::start(MotionMode::Mecanum);
    let mut robot = LimoRobot::open(fake.config(true), Box::new(Dying(3))).unwrap();
    robot.observe().unwrap();
    robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap();
    sleep_s(0.3);
    robot.observe().unwrap();
    let t = Instant::now();
    let e = robot.observe().unwrap_err().to_string();
    assert!(e.contains("/dev/video-fake"), "{e}");
    sleep_s(0.5);
    let zero = fake.commands_since(t).into_iter().find(|(_, c)| *c == Motion::default());
    let after = zero.expect("a zero command after the camera stopped").0.duration_since(t).as_secs_f64();
    assert!(after <= 0.5, "the zero command came {after:.2} s after the camera stopped");
}

/// A panic in the thread that drives the robot (a policy's bug) unwinds through the driver,
/// which sends a zero command on the way out.
#[test]
fn a_panic_in_the_driving_thread_stops_the_base() {
    let fake = FakeLimo::start(MotionMode::Mecanum);
    let config = fake.config(true);
    let panicked_at: Arc<Mutex<Option<Instant>>> = Arc::default();
    let at = panicked_at.clone();
    let driving = std::thread::spawn(move || {
        let mut robot =
            SafetyLayer::new(LimoRobot::open(config, camera()).unwrap(), LimoConfig::default_safety()).unwrap();
        robot.observe().unwrap();
        robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap();
        sleep_s(0.3);
        *at.lock().unwrap() = Some(Instant::now());
        panic!("the policy failed");
    });
    assert!(driving.join().is_err(), "the thread panicked");
    let t = panicked_at.lock().unwrap().expect("it got as far as the panic");
    let moving = fake.commands_since(t - Duration::from_millis(100)).iter().any(|(at, c)| *at < t && c.linear > 0);
    assert!(moving, "it was moving when it panicked");
    let zero = fake.commands_since(t).into_iter().find(|(_, c)| *c == Motion::default());
    let after = zero.expect("a zero command on the way out").0.duration_since(t).as_secs_f64();
    assert!(after <= 0.5, "the zero command came {after:.2} s after the panic");
    assert_eq!(fake.last_command().unwrap(), Motion::default());
}
