//! Fuzzes the recording reader: arbitrary bytes after a valid segment header (and, from the
//! first input byte, a choice of read options) must give records or a clean error, never a
//! panic, an abort or unbounded allocation.
//!
//! Run: `cd minav-core/fuzz && cargo fuzz run recording_reader -- -max_total_time=60`

#![no_main]

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use minav_core::recording::{ReadOptions, Record, RecordingMeta, RecordingReader, RecordingWriter, segment_name};
use minav_core::VelocityLimits;

fn dir() -> &'static std::path::Path {
    static DIR: OnceLock<std::path::PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("minav-fuzz-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let w = RecordingWriter::create(&d, &RecordingMeta::new("fuzz", "fuzz", 5.0, VelocityLimits::default())).unwrap();
        drop(w);
        d
    })
}

fuzz_target!(|data: &[u8]| {
    let _ = Record::decode_payload(data);
    let Some((&opt, rest)) = data.split_first() else { return };
    let seg = dir().join(segment_name(0));
    let mut bytes = std::fs::read(&seg).unwrap();
    bytes.truncate(16);
    bytes.extend_from_slice(rest);
    std::fs::write(&seg, &bytes).unwrap();
    let options = ReadOptions { skip_corrupt: opt & 1 == 1 };
    if let Ok(reader) = RecordingReader::open_with(dir(), options) {
        for r in reader.records() {
            if r.is_err() {
                break;
            }
        }
    }
});
