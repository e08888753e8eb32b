//! A helper for the crash test: appends records to a recording as fast as it can, each stamped
//! with the wall-clock time (seconds since the Unix epoch) at which `append` returned, until it
//! is killed. Usage: `recording-writer DIR`.

use std::time::{SystemTime, UNIX_EPOCH};

use minav_core::recording::{EpisodeEnd, Frame, Record, RecordingMeta, RecordingWriter};
use minav_core::{Action, RgbImage, VelocityLimits};

fn main() {
    let dir = std::env::args().nth(1).expect("usage: recording-writer DIR");
    let dir = std::path::Path::new(&dir);
    let mut writer = if dir.join("meta.json").exists() {
        RecordingWriter::open_append(dir).expect("open for append").0
    } else {
        RecordingWriter::create(dir, &RecordingMeta::new("crash-test", "none", 5.0, VelocityLimits::default()))
            .expect("create")
    };
    let frame = Frame::Raw(RgbImage::filled(32, 24, [1, 2, 3]).expect("image"));
    for i in 0u64.. {
        let now = SystemTime::now().duration_since(UNIX_EPOCH).expect("clock").as_secs_f64();
        let record = Record {
            timestamp_s: now,
            episode: (i / 100) as u32,
            step: (i % 100) as u32,
            commanded: Action::ZERO,
            executed: Action::ZERO,
            pose: None,
            nearest_obstacle_m: None,
            measured: None,
            frame_captured_s: None,
            true_pose: None,
            end: EpisodeEnd::Continues,
            frame: frame.clone(),
        };
        writer.append(&record).expect("append");
        if i == 0 {
            println!("started");
        }
        std::thread::sleep(std::time::Duration::from_micros(200));
    }
}
