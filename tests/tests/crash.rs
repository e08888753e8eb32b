//! A writer killed with SIGKILL mid-stream loses nothing older than one second: the reader
//! recovers every such record, reports the torn tail if there is one, and the recording can be
//! appended to again.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use minav_core::recording::{RecordingReader, RecordingWriter};

fn unix_now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_secs_f64()
}

fn run_and_kill(dir: &std::path::Path, run_for: Duration) -> f64 {
    let mut child = Command::new(env!("CARGO_BIN_EXE_recording-writer"))
        .arg(dir)
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn the writer");
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "started");
    std::thread::sleep(run_for);
    let killed_at = unix_now();
    let rc = unsafe_kill(child.id());
    assert_eq!(rc, 0, "kill failed");
    let status = child.wait().unwrap();
    assert!(!status.success(), "the writer must have died from the signal");
    killed_at
}

#[allow(unsafe_code)]
fn unsafe_kill(pid: u32) -> i32 {
    // SAFETY: kill(2) with a pid we spawned and SIGKILL has no memory-safety preconditions.
    unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) }
}

#[test]
fn sigkill_loses_nothing_older_than_a_second_and_appending_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let killed_at = run_and_kill(dir.path(), Duration::from_millis(1500));

    let (records, report) = RecordingReader::open(dir.path()).unwrap().read_all().unwrap();
    assert!(records.len() > 100, "the writer should have appended many records, got {}", records.len());
    // Records are stamped when appended; everything appended more than a second before the kill
    // must be there, in order, with no gap.
    let old = records.iter().filter(|r| r.timestamp_s < killed_at - 1.0).count();
    assert!(old > 0);
    for w in records.windows(2) {
        assert!(w[1].timestamp_s >= w[0].timestamp_s);
        let (a, b) = (
            u64::from(w[0].episode) * 100 + u64::from(w[0].step),
            u64::from(w[1].episode) * 100 + u64::from(w[1].step),
        );
        assert_eq!(b, a + 1, "no record may be missing in the middle");
    }
    let last = records.last().unwrap().timestamp_s;
    assert!(last > killed_at - 1.0, "records up to the last second survive: last at {last}, kill at {killed_at}");
    if let Some(tail) = &report.torn_tail {
        assert!(tail.bytes > 0);
    }

    // Append again (a second run), then kill again: both runs' records read back.
    let n1 = records.len();
    let (w, recovery) = RecordingWriter::open_append(dir.path()).unwrap();
    assert_eq!(recovery.records as usize, n1);
    drop(w);
    run_and_kill(dir.path(), Duration::from_millis(300));
    let (records2, _) = RecordingReader::open(dir.path()).unwrap().read_all().unwrap();
    assert!(records2.len() > n1, "the second run appended: {} vs {n1}", records2.len());
    assert_eq!(&records2[..n1], &records[..]);
}
