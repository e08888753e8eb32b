//! The EAI YDLIDAR X2L stream (EAI's X2 development manual): one-way, 115200 baud, little-endian
//! packets, assembled into revolutions and turned into a body-frame [`Scan`].
//!
//! ```text
//! 0-1: AA 55  2: CT (bit 0: start of a revolution)  3: LSN (samples)  4-5: FSA  6-7: LSA
//! 8-9: CS (XOR of the 16-bit words PH, FSA, every sample, LSN<<8|CT, LSA)  10..: LSN x u16
//! ```
//!
//! A sample is distance x 4 in mm (0: no return); angles are `(FSA >> 1) / 64` degrees,
//! interpolated between FSA and LSA, plus the triangulation correction
//! `atan(21.8 (155.3 - d) / (155.3 d))`. Pure codec: no I/O here.

use minav_core::Scan;
use serde::{Deserialize, Serialize};

/// The packet header bytes.
pub const HEADER: [u8; 2] = [0xAA, 0x55];
/// Bytes before the samples.
pub const HEADER_LEN: usize = 10;

/// One X2L packet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Packet {
    /// The CT byte: bit 0 set on the first packet of a revolution (then `ct >> 1` is the scan
    /// frequency x 10).
    pub ct: u8,
    /// Start angle field.
    pub fsa: u16,
    /// End angle field.
    pub lsa: u16,
    /// Samples (distance x 4, mm).
    pub samples: Vec<u16>,
}

/// The check code of a packet's fields.
pub fn check_code(ct: u8, fsa: u16, lsa: u16, samples: &[u16]) -> u16 {
    let lsn = samples.len() as u16;
    samples.iter().fold(0x55AA ^ fsa ^ lsa ^ ((lsn << 8) | u16::from(ct)), |c, &s| c ^ s)
}

/// The angle field for `deg` degrees (bit 0 set, as the device writes it).
pub fn angle_field(deg: f64) -> u16 {
    (((deg.rem_euclid(360.0) * 64.0).round() as u32 % (360 * 64)) as u16) << 1 | 1
}

fn field_deg(field: u16) -> f64 {
    f64::from(field >> 1) / 64.0
}

impl Packet {
    /// True when this packet starts a revolution.
    pub fn is_start(&self) -> bool {
        self.ct & 1 == 1
    }

    /// The wire bytes, with a correct check code. At most 255 samples.
    pub fn encode(&self) -> Vec<u8> {
        assert!(self.samples.len() <= 255, "an X2L packet holds at most 255 samples");
        let mut out = Vec::with_capacity(HEADER_LEN + 2 * self.samples.len());
        out.extend_from_slice(&HEADER);
        out.push(self.ct);
        out.push(self.samples.len() as u8);
        out.extend_from_slice(&self.fsa.to_le_bytes());
        out.extend_from_slice(&self.lsa.to_le_bytes());
        out.extend_from_slice(&check_code(self.ct, self.fsa, self.lsa, &self.samples).to_le_bytes());
        for s in &self.samples {
            out.extend_from_slice(&s.to_le_bytes());
        }
        out
    }

    /// The samples as (raw angle in degrees [0, 360), distance in mm; 0 = no return).
    pub fn points(&self) -> Vec<(f64, f64)> {
        let n = self.samples.len();
        let start = field_deg(self.fsa);
        let mut diff = field_deg(self.lsa) - start;
        if diff < 0.0 {
            diff += 360.0;
        }
        self.samples
            .iter()
            .enumerate()
            .map(|(i, &s)| {
                let d = f64::from(s) / 4.0;
                let mut a = if n > 1 { start + diff * i as f64 / (n - 1) as f64 } else { start };
                if d > 0.0 {
                    a += (21.8 * (155.3 - d) / (155.3 * d)).atan().to_degrees();
                }
                (a.rem_euclid(360.0), d)
            })
            .collect()
    }
}

/// The most samples a packet may announce by default. The X2L sends a few dozen per packet;
/// the bound matters because the check code is an XOR: a false header whose announced length
/// spans a whole valid packet (whose words XOR to zero) plus zeros passes it. Rejecting long
/// announcements removes most such cases, and the decoder never waits on a false header for
/// more than this many samples.
pub const DEFAULT_MAX_SAMPLES: usize = 80;

/// A streaming packet decoder that resynchronises after garbage and bad check codes.
#[derive(Debug, Clone)]
pub struct PacketDecoder {
    buf: Vec<u8>,
    bad_checks: u64,
    max_samples: usize,
}

impl Default for PacketDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl PacketDecoder {
    /// An empty decoder accepting up to [`DEFAULT_MAX_SAMPLES`] samples per packet.
    pub fn new() -> Self {
        Self::with_max_samples(DEFAULT_MAX_SAMPLES)
    }

    /// An empty decoder accepting up to `max_samples` (at most 255) samples per packet.
    pub fn with_max_samples(max_samples: usize) -> Self {
        Self { buf: Vec::new(), bad_checks: 0, max_samples: max_samples.clamp(1, 255) }
    }

    /// Packets dropped for a bad check code so far.
    pub fn bad_checks(&self) -> u64 {
        self.bad_checks
    }

    /// Feeds bytes; appends every complete, valid packet to `out` in order.
    pub fn push(&mut self, bytes: &[u8], out: &mut Vec<Packet>) {
        self.buf.extend_from_slice(bytes);
        let mut i = 0;
        while i + 1 < self.buf.len() {
            if self.buf[i] != HEADER[0] || self.buf[i + 1] != HEADER[1] {
                i += 1;
                continue;
            }
            if i + HEADER_LEN > self.buf.len() {
                break;
            }
            let b = &self.buf[i..];
            let lsn = usize::from(b[3]);
            if lsn == 0 || lsn > self.max_samples {
                i += 1;
                continue;
            }
            let total = HEADER_LEN + 2 * lsn;
            if b.len() < total {
                break;
            }
            let u16_at = |k: usize| u16::from_le_bytes([b[k], b[k + 1]]);
            let (ct, fsa, lsa, cs) = (b[2], u16_at(4), u16_at(6), u16_at(8));
            let samples: Vec<u16> = (0..lsn).map(|k| u16_at(HEADER_LEN + 2 * k)).collect();
            if check_code(ct, fsa, lsa, &samples) != cs {
                self.bad_checks += 1;
                i += 1;
                continue;
            }
            out.push(Packet { ct, fsa, lsa, samples });
            i += total;
        }
        self.buf.drain(..i);
    }
}

/// How the LiDAR sits on the robot: the SDK's `reversion` (add 180 degrees) and `inverted`
/// (mirror) flags, then an offset. The Limo's defaults (reversion and inverted, offset 0) put
/// the robot's front at raw 180 degrees; that is DERIVED from the Limo launch files and
/// UNCONFIRMED on hardware, so check it by placing an object in front of the robot and use
/// `offset_deg` to correct it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LidarMounting {
    /// Add 180 degrees to the raw angle. Default true.
    pub reversion: bool,
    /// Mirror the angle (theta to 360 - theta) after the reversion. Default true.
    pub inverted: bool,
    /// Added last, degrees, counter-clockwise. Default 0.
    pub offset_deg: f64,
    /// Returns nearer than this are dropped (the robot's own body), metres. Default 0.05.
    pub range_min_m: f64,
    /// Returns farther than this are dropped, metres. Default 12.
    pub range_max_m: f64,
    /// Angular bins of the output scan. Default 360 (1 degree).
    pub bins: usize,
}

impl Default for LidarMounting {
    fn default() -> Self {
        Self { reversion: true, inverted: true, offset_deg: 0.0, range_min_m: 0.05, range_max_m: 12.0, bins: 360 }
    }
}

impl LidarMounting {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`minav_core::Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> minav_core::Result<()> {
        use minav_core::Error;
        if !self.offset_deg.is_finite() {
            return Err(Error::config("offset_deg", self.offset_deg, "must be finite"));
        }
        if !(self.range_min_m.is_finite() && self.range_min_m >= 0.0) {
            return Err(Error::config("range_min_m", self.range_min_m, "must be finite and >= 0"));
        }
        if !(self.range_max_m.is_finite() && self.range_max_m > self.range_min_m) {
            return Err(Error::config("range_max_m", self.range_max_m, "must be > range_min_m"));
        }
        if !(8..=3600).contains(&self.bins) {
            return Err(Error::config("bins", self.bins, "must be in 8..=3600"));
        }
        Ok(())
    }

    /// The body-frame angle (radians, counter-clockwise from the front, in (-pi, pi]) of a raw
    /// angle in degrees.
    pub fn body_angle_rad(&self, raw_deg: f64) -> f64 {
        let mut a = raw_deg;
        if self.reversion {
            a += 180.0;
        }
        if self.inverted {
            a = 360.0 - a;
        }
        minav_core::types::wrap_angle((a + self.offset_deg).to_radians())
    }

    /// A revolution's points (raw degrees, mm) as a body-frame scan: each bin holds its nearest
    /// valid return, `INFINITY` where there was none.
    pub fn scan(&self, points: &[(f64, f64)]) -> Scan {
        let n = self.bins;
        let inc = std::f64::consts::TAU / n as f64;
        let angle_min = -std::f64::consts::PI + inc / 2.0;
        let mut ranges = vec![f32::INFINITY; n];
        for &(raw, mm) in points {
            let r = mm / 1000.0;
            if !(r >= self.range_min_m && r <= self.range_max_m) {
                continue;
            }
            let a = self.body_angle_rad(raw);
            let k = (((a - angle_min) / inc).round() as i64).rem_euclid(n as i64) as usize;
            ranges[k] = ranges[k].min(r as f32);
        }
        Scan { angle_min_rad: angle_min as f32, angle_increment_rad: inc as f32, ranges_m: ranges }
    }
}

/// Collects packets into revolutions: a revolution ends where the next start packet begins
/// (or after `max_points`, so a stream without start packets still yields scans).
#[derive(Debug, Clone)]
pub struct Revolutions {
    points: Vec<(f64, f64)>,
    started: bool,
    max_points: usize,
}

impl Default for Revolutions {
    fn default() -> Self {
        Self { points: Vec::new(), started: false, max_points: 2000 }
    }
}

impl Revolutions {
    /// Empty.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a packet; returns the finished revolution's points when this packet ends one.
    /// Points before the first start packet are dropped (a partial revolution).
    pub fn push(&mut self, p: &Packet) -> Option<Vec<(f64, f64)>> {
        let mut done = None;
        if p.is_start() {
            if self.started && !self.points.is_empty() {
                done = Some(std::mem::take(&mut self.points));
            }
            self.points.clear();
            self.started = true;
        }
        if self.started {
            self.points.extend(p.points());
            if self.points.len() >= self.max_points {
                done = Some(std::mem::take(&mut self.points));
            }
        }
        done
    }
}

/// Packets for one revolution of a fake X2L: a start packet, then packets of up to 40
/// samples, each sample `distance_mm(raw_deg)` (0 for no return) at its raw angle.
pub fn revolution_packets(samples: usize, scan_hz: f64, distance_mm: impl Fn(f64) -> f64) -> Vec<Packet> {
    let mut out = vec![Packet {
        ct: (((scan_hz * 10.0).round() as u8) << 1) | 1,
        fsa: angle_field(0.0),
        lsa: angle_field(0.0),
        samples: vec![0],
    }];
    let step = 360.0 / samples as f64;
    let mut i = 0;
    while i < samples {
        let n = 40.min(samples - i);
        let a0 = i as f64 * step;
        let a1 = (i + n - 1) as f64 * step;
        // The device's FSA/LSA are the corrected angles minus the correction; a fake uses the
        // uncorrected grid and writes distances whose correction it ignores: the decoded angle
        // is then within the correction (< 2 degrees beyond 0.5 m) of the intended one.
        let samples =
            (0..n).map(|k| (distance_mm(a0 + k as f64 * step) * 4.0).round().clamp(0.0, 65535.0) as u16).collect();
        out.push(Packet { ct: 0, fsa: angle_field(a0), lsa: angle_field(a1), samples });
        i += n;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn golden_zero_packet() {
        // The worked example of the X2 development manual.
        let bytes = [0xAA, 0x55, 0x01, 0x01, 0x53, 0xAE, 0x53, 0xAE, 0xAB, 0x54, 0x00, 0x00];
        let mut d = PacketDecoder::new();
        let mut out = Vec::new();
        d.push(&bytes, &mut out);
        assert_eq!(out.len(), 1);
        let p = &out[0];
        assert!(p.is_start());
        assert_eq!(check_code(p.ct, p.fsa, p.lsa, &p.samples), 0x54AB);
        assert_eq!(p.encode(), bytes);
        let (a, d_mm) = p.points()[0];
        assert!((a - f64::from(0xAE53u16 >> 1) / 64.0).abs() < 1e-12 && d_mm == 0.0);
    }

    #[test]
    fn angles_interpolate_and_correct() {
        let p = Packet { ct: 0, fsa: angle_field(350.0), lsa: angle_field(10.0), samples: vec![4000, 0, 4000] };
        let pts = p.points();
        // Wraps through 0: 350, 0, 10 plus the correction for 1000 mm (negative, ~-1.05 deg).
        let corr = (21.8 * (155.3 - 1000.0) / (155.3 * 1000.0f64)).atan().to_degrees();
        assert!((pts[0].0 - (350.0 + corr)).abs() < 0.02, "{pts:?}");
        assert!(pts[1].0.abs() < 0.02 || (pts[1].0 - 360.0).abs() < 0.02, "no correction without a return");
        assert!((pts[2].0 - (10.0 + corr)).abs() < 0.02);
        assert_eq!(pts[0].1, 1000.0);
    }

    #[test]
    fn the_front_is_raw_180_by_default() {
        let m = LidarMounting::default();
        assert!(m.body_angle_rad(180.0).abs() < 1e-12);
        // Mirrored: raw 90 is body -90 (right) after reversion and inversion.
        assert!((m.body_angle_rad(90.0) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let shifted = LidarMounting { offset_deg: 90.0, ..m };
        assert!((shifted.body_angle_rad(180.0) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // An object at raw 180 (front) at 0.3 m, the rest at 3 m.
        let packets = revolution_packets(500, 6.0, |a| if (a - 180.0).abs() < 10.0 { 300.0 } else { 3000.0 });
        let mut rev = Revolutions::new();
        let mut scans = Vec::new();
        for p in packets.iter().chain(packets.iter()) {
            if let Some(points) = rev.push(p) {
                scans.push(m.scan(&points));
            }
        }
        assert_eq!(scans.len(), 1, "one complete revolution between two start packets");
        let s = &scans[0];
        assert!((s.nearest_within(0.0, 0.2) - 0.3).abs() < 0.01, "{}", s.nearest_within(0.0, 0.2));
        assert!((s.nearest_within(std::f32::consts::PI, 0.5) - 3.0).abs() < 0.01);
    }

    #[test]
    fn resync_and_bad_checks() {
        let good = Packet { ct: 0, fsa: angle_field(10.0), lsa: angle_field(20.0), samples: vec![1000, 2000, 0x55AA] }
            .encode();
        let mut bad = good.clone();
        bad[11] ^= 0x40;
        let mut stream = vec![0xAA, 0x00, 0x55];
        stream.extend(&bad);
        stream.extend(&good);
        stream.extend([0xAA, 0x55, 0x00]);
        stream.extend(&good);
        let mut d = PacketDecoder::new();
        let mut out = Vec::new();
        for b in &stream {
            d.push(std::slice::from_ref(b), &mut out);
        }
        // The false headers (inside the corrupted packet's samples, and the stray `AA 55 00`)
        // announce more than the maximum and are skipped at once.
        assert_eq!(out.len(), 2, "{out:?}");
        assert!(d.bad_checks() >= 1);
    }

    fn packet() -> impl Strategy<Value = Packet> {
        (any::<u8>(), any::<u16>(), any::<u16>(), proptest::collection::vec(any::<u16>(), 1..=DEFAULT_MAX_SAMPLES))
            .prop_map(|(ct, fsa, lsa, samples)| Packet { ct, fsa, lsa, samples })
    }

    proptest! {
        #[test]
        fn decode_encode_is_identity(packets in proptest::collection::vec(packet(), 1..10), chunk in 1usize..50) {
            let bytes: Vec<u8> = packets.iter().flat_map(Packet::encode).collect();
            let mut d = PacketDecoder::new();
            let mut out = Vec::new();
            for c in bytes.chunks(chunk) {
                d.push(c, &mut out);
            }
            prop_assert_eq!(out, packets);
        }

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..1024)) {
            let mut d = PacketDecoder::new();
            let mut out = Vec::new();
            d.push(&bytes, &mut out);
            let mut rev = Revolutions::new();
            let m = LidarMounting::default();
            for p in &out {
                if let Some(points) = rev.push(p) {
                    let s = m.scan(&points);
                    prop_assert!(s.ranges_m.iter().all(|r| *r > 0.0));
                }
            }
        }
    }
}
