//! The Go2 driver against a fake Go2 on CycloneDDS 0.10, the DDS the robot and Unitree's SDKs
//! run: `tests/peers/fake_go2_cyclonedds.py` on the Python binding, with the robot's topics and
//! the types of Unitree's Python SDK, every entity at CycloneDDS's default QoS. The driver runs
//! with its default limits (0.5 s state timeout, 1 s range timeout, 0.25 s range age): these
//! tests fail if the stream from a CycloneDDS peer stalls past them.
//!
//! The peer runs on the Python named by `MINAV_CYCLONEDDS_PYTHON`, which `scripts/test` sets up
//! (the `cyclonedds` binding built against Debian's `cyclonedds-dev`).

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use minav_core::{Action, RgbImage, Robot};
use minav_robots::go2::msg::{api, parse_move_parameter};
use minav_robots::go2::{Go2Config, Go2Robot};

/// A request the peer received: when (seconds since it started), the API, the parameter.
#[derive(Debug, Clone)]
struct Seen {
    api_id: i64,
    parameter: String,
    at: Instant,
}

struct CyclonePeer {
    child: Child,
    stdin: ChildStdin,
    seen: Arc<Mutex<Vec<Seen>>>,
    domain: u16,
    _dir: tempfile::TempDir,
}

fn python() -> String {
    std::env::var("MINAV_CYCLONEDDS_PYTHON").unwrap_or_else(|_| {
        panic!(
            "MINAV_CYCLONEDDS_PYTHON is not set: run the tests with scripts/test, which installs \
             CycloneDDS's Python binding, or set it to a Python that can `import cyclonedds`"
        )
    })
}

impl CyclonePeer {
    fn start(domain: u16) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let jpeg = dir.path().join("frame.jpg");
        std::fs::write(&jpeg, RgbImage::filled(48, 32, [30, 160, 90]).unwrap().to_jpeg(90).unwrap()).unwrap();
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/peers/fake_go2_cyclonedds.py");
        let mut child = Command::new(python())
            .args([script, "--domain", &domain.to_string(), "--jpeg"])
            .arg(&jpeg)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("starting the CycloneDDS peer");
        let stdin = child.stdin.take().unwrap();
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let first = lines.next().expect("the peer's first line").unwrap();
        assert!(first.contains("\"ready\""), "the peer did not start: {first}");
        let seen: Arc<Mutex<Vec<Seen>>> = Arc::default();
        let sink = seen.clone();
        std::thread::spawn(move || {
            for line in lines.map_while(Result::ok) {
                let v: serde_json::Value = serde_json::from_str(&line).expect("a JSON line from the peer");
                sink.lock().unwrap().push(Seen {
                    api_id: v["api_id"].as_i64().unwrap(),
                    parameter: v["parameter"].as_str().unwrap().to_string(),
                    at: Instant::now(),
                });
            }
        });
        Self { child, stdin, seen, domain, _dir: dir }
    }

    fn say(&mut self, command: &str) {
        writeln!(self.stdin, "{command}").unwrap();
        self.stdin.flush().unwrap();
    }

    fn moves_since(&self, t: Instant) -> Vec<(Instant, [f64; 3])> {
        let seen = self.seen.lock().unwrap();
        seen.iter()
            .filter(|s| s.at >= t && s.api_id == api::MOVE)
            .map(|s| (s.at, parse_move_parameter(&s.parameter).unwrap()))
            .collect()
    }

    fn calls_since(&self, t: Instant) -> Vec<i64> {
        let seen = self.seen.lock().unwrap();
        seen.iter().filter(|s| s.at >= t && s.api_id != api::MOVE).map(|s| s.api_id).collect()
    }
}

impl Drop for CyclonePeer {
    fn drop(&mut self) {
        let _ = writeln!(self.stdin, "quit");
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn defaults(domain: u16) -> Go2Config {
    Go2Config { domain, ..Go2Config::default() }
}

/// Drives for `seconds` with the default limits: every 50 ms a command and, every 200 ms, an
/// observation; returns the first error, if any, with the time it came.
fn drive(robot: &mut Go2Robot, seconds: f64) -> Result<(), String> {
    let t0 = Instant::now();
    let mut k = 0u64;
    while t0.elapsed().as_secs_f64() < seconds {
        let a = Action::new(0.5 * (k as f32 * 0.05).sin(), 0.0, 0.3).unwrap();
        let at = t0.elapsed().as_secs_f64();
        robot.command(a).map_err(|e| format!("command at {at:.2} s: {e}"))?;
        if k.is_multiple_of(4) {
            robot.observe().map_err(|e| format!("observe at {at:.2} s: {e}"))?;
        }
        k += 1;
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}

/// Opens the driver with the default limits five times in a row and drives each for 6 s:
/// every open returns, no command or observation fails, and the state never arrives with a gap
/// over the 0.5 s timeout (nor the range over its 1 s).
#[test]
fn the_stream_from_a_cyclonedds_peer_holds_with_the_default_limits() {
    let peer = CyclonePeer::start(81);
    let config = defaults(peer.domain);
    let mut failures = Vec::new();
    for run in 0..5 {
        let t_open = Instant::now();
        let mut robot = match Go2Robot::open(config.clone(), None) {
            Ok(r) => r,
            Err(e) => {
                failures.push(format!("run {run}: open: {e}"));
                continue;
            }
        };
        let opened = t_open.elapsed().as_secs_f64();
        let t_drive = Instant::now();
        if let Err(e) = drive(&mut robot, 6.0) {
            failures.push(format!("run {run} (opened in {opened:.2} s): {e}"));
        }
        let stats = robot.link_stats();
        let moves = peer.moves_since(t_drive);
        eprintln!(
            "run {run}: opened in {opened:.2} s; {} states, longest gap {:.3} s; {} ranges, longest gap {:.3} s; {} Moves",
            stats.state.samples,
            stats.state.longest_gap_s,
            stats.range_info.samples,
            stats.range_info.longest_gap_s,
            moves.len()
        );
        if stats.state.longest_gap_s > config.state_timeout_s || stats.range_info.longest_gap_s > config.range_timeout_s
        {
            failures.push(format!("run {run}: a stall: {stats:?}"));
        }
        if stats.decode_errors != 0 {
            failures.push(format!("run {run}: {} samples did not decode", stats.decode_errors));
        }
        // 20 Hz of Moves over 6 s, each within the 0.5 m/s and 1.0 rad/s limits.
        if moves.len() < 100 || moves.iter().any(|(_, m)| m[0].abs() > 0.5 || m[1] != 0.0 || m[2].abs() > 1.0) {
            failures.push(format!("run {run}: {} Moves, the last {:?}", moves.len(), moves.last()));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// The lifecycle calls, the camera over videohub and a silent peer, with the default limits:
/// StandUp and BalanceStand on start, a decoded frame per observation, StopMove and StandDown on
/// shutdown; when the peer falls silent the driver reports it within the state timeout and
/// sends only zero Moves after.
#[test]
fn lifecycle_camera_and_silence_against_a_cyclonedds_peer() {
    let mut peer = CyclonePeer::start(82);
    let config = defaults(peer.domain);
    let mut robot = Go2Robot::open(config.clone(), None).unwrap();
    let t0 = Instant::now();
    robot.start().unwrap();
    assert_eq!(peer.calls_since(t0), [api::STAND_UP, api::BALANCE_STAND]);
    for _ in 0..5 {
        let obs = robot.observe().unwrap();
        assert_eq!((obs.frame.width(), obs.frame.height()), (48, 32), "the JPEG from videohub, decoded");
        assert!(obs.pose.is_some() && obs.nearest_obstacle_m.is_some_and(|d| (d - 2.0).abs() < 1e-6));
    }
    let t1 = Instant::now();
    robot.shutdown().unwrap();
    let calls: Vec<i64> = peer.calls_since(t1).into_iter().filter(|c| *c != api::GET_IMAGE_SAMPLE).collect();
    assert_eq!(calls, [api::STOP_MOVE, api::STAND_DOWN]);
    drop(robot);

    let mut robot = Go2Robot::open(config.clone(), None).unwrap();
    robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    peer.say("silent");
    let t_silent = Instant::now();
    let reported = loop {
        match robot.command(Action::new(1.0, 0.0, 0.0).unwrap()) {
            Err(e) => break (t_silent.elapsed().as_secs_f64(), e.to_string()),
            Ok(_) => std::thread::sleep(Duration::from_millis(20)),
        }
        assert!(t_silent.elapsed() < Duration::from_secs(5), "the silence went unnoticed");
    };
    assert!(reported.1.contains("rt/sportmodestate") && reported.1.contains("stopped"), "{}", reported.1);
    assert!(reported.0 <= config.state_timeout_s + 0.25, "reported {:.2} s after the silence began", reported.0);
    std::thread::sleep(Duration::from_millis(300));
    let detected = t_silent + Duration::from_secs_f64(config.state_timeout_s + 0.1);
    let late: Vec<_> = peer.moves_since(detected).into_iter().filter(|(_, m)| *m != [0.0; 3]).collect();
    assert!(late.is_empty(), "moving Moves after the silence was detected: {late:?}");
    assert!(peer.moves_since(t_silent).iter().any(|(_, m)| *m == [0.0; 3]), "a zero Move after the silence");
}
