//! Where a hardware driver's camera frames come from.
//!
//! A driver asks its [`FrameSource`] for the latest frame on every
//! [`observe`](minav_core::Robot::observe). The Limo's colour camera is a V4L2 device streaming
//! MJPEG (`v4l2::V4l2Camera` on 64-bit Linux, feature `limo`); the Go2 serves JPEG over its videohub
//! RPC. [`JpegFrames`] stands in for either in tests, and users can plug in any source of
//! their own (a GStreamer pipeline, a ROS bridge) by implementing the trait.

use minav_core::{Error, Result, RgbImage};

/// A camera: the latest frame, decoded to RGB.
pub trait FrameSource: Send {
    /// The newest frame.
    ///
    /// # Errors
    ///
    /// [`Error::Robot`] when the camera is gone or its data cannot be decoded.
    fn next_frame(&mut self) -> Result<RgbImage>;

    /// A short description for errors and metadata (a device path, "fake").
    fn describe(&self) -> String;

    /// When the device captured the frame [`next_frame`](Self::next_frame) last returned, on
    /// the process's monotonic clock ([`minav_core::clock::monotonic_s`]), if it says. Default:
    /// unknown.
    fn captured_s(&self) -> Option<f64> {
        None
    }
}

impl<F: FrameSource + ?Sized> FrameSource for Box<F> {
    fn next_frame(&mut self) -> Result<RgbImage> {
        (**self).next_frame()
    }

    fn captured_s(&self) -> Option<f64> {
        (**self).captured_s()
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
}

/// Decodes one JPEG or MJPEG frame from `source`, naming it in the error. UVC cameras'
/// MJPEG frames usually omit the Huffman tables (they use the standard ones); those are
/// inserted before decoding ([`with_standard_huffman_tables`]).
pub fn decode_jpeg(bytes: &[u8], source: &str) -> Result<RgbImage> {
    let full = with_standard_huffman_tables(bytes);
    RgbImage::from_jpeg(&full)
        .map_err(|e| Error::Robot(format!("camera {source}: undecodable frame ({} bytes): {e}", bytes.len())))
}

/// The standard Huffman tables of the JPEG spec (ITU T.81 Annex K.3) as one DHT segment:
/// (class and id, 16 code-length counts, values) for DC luminance, AC luminance, DC
/// chrominance and AC chrominance.
fn standard_dht() -> Vec<u8> {
    const DC_BITS_LUMA: [u8; 16] = [0, 1, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0];
    const DC_BITS_CHROMA: [u8; 16] = [0, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0];
    const DC_VALUES: [u8; 12] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11];
    const AC_BITS_LUMA: [u8; 16] = [0, 2, 1, 3, 3, 2, 4, 3, 5, 5, 4, 4, 0, 0, 1, 0x7d];
    const AC_BITS_CHROMA: [u8; 16] = [0, 2, 1, 2, 4, 4, 3, 4, 7, 5, 4, 4, 0, 1, 2, 0x77];
    const AC_VALUES_LUMA: [u8; 162] = [
        0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51, 0x61, 0x07, 0x22, 0x71,
        0x14, 0x32, 0x81, 0x91, 0xa1, 0x08, 0x23, 0x42, 0xb1, 0xc1, 0x15, 0x52, 0xd1, 0xf0, 0x24, 0x33, 0x62, 0x72,
        0x82, 0x09, 0x0a, 0x16, 0x17, 0x18, 0x19, 0x1a, 0x25, 0x26, 0x27, 0x28, 0x29, 0x2a, 0x34, 0x35, 0x36, 0x37,
        0x38, 0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59,
        0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x83,
        0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3,
        0xa4, 0xa5, 0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3,
        0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda, 0xe1, 0xe2,
        0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf1, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa,
    ];
    const AC_VALUES_CHROMA: [u8; 162] = [
        0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51, 0x07, 0x61, 0x71, 0x13, 0x22,
        0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xa1, 0xb1, 0xc1, 0x09, 0x23, 0x33, 0x52, 0xf0, 0x15, 0x62, 0x72, 0xd1,
        0x0a, 0x16, 0x24, 0x34, 0xe1, 0x25, 0xf1, 0x17, 0x18, 0x19, 0x1a, 0x26, 0x27, 0x28, 0x29, 0x2a, 0x35, 0x36,
        0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58,
        0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a,
        0x82, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a,
        0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba,
        0xc2, 0xc3, 0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda,
        0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa,
    ];
    let tables: [(u8, &[u8; 16], &[u8]); 4] = [
        (0x00, &DC_BITS_LUMA, &DC_VALUES),
        (0x10, &AC_BITS_LUMA, &AC_VALUES_LUMA),
        (0x01, &DC_BITS_CHROMA, &DC_VALUES),
        (0x11, &AC_BITS_CHROMA, &AC_VALUES_CHROMA),
    ];
    let mut body = Vec::new();
    for (class_id, bits, values) in tables {
        body.push(class_id);
        body.extend_from_slice(bits);
        body.extend_from_slice(values);
    }
    let mut seg = vec![0xFF, 0xC4];
    seg.extend_from_slice(&((body.len() + 2) as u16).to_be_bytes());
    seg.extend(body);
    seg
}

/// `jpeg` with the standard Huffman tables inserted before its start of scan when it defines
/// none (an MJPEG frame); otherwise (or if the markers cannot be walked) unchanged.
pub fn with_standard_huffman_tables(jpeg: &[u8]) -> std::borrow::Cow<'_, [u8]> {
    if jpeg.len() < 4 || jpeg[..2] != [0xFF, 0xD8] {
        return jpeg.into();
    }
    let mut i = 2;
    while i + 4 <= jpeg.len() && jpeg[i] == 0xFF {
        match jpeg[i + 1] {
            0xC4 => return jpeg.into(),
            0xDA => {
                let mut out = Vec::with_capacity(jpeg.len() + 432);
                out.extend_from_slice(&jpeg[..i]);
                out.extend(standard_dht());
                out.extend_from_slice(&jpeg[i..]);
                return out.into();
            }
            _ => i += 2 + usize::from(u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]])),
        }
    }
    jpeg.into()
}

/// Cycles through fixed JPEG frames: a stand-in camera for tests and fakes.
#[derive(Debug, Clone)]
pub struct JpegFrames {
    frames: Vec<Vec<u8>>,
    next: usize,
}

impl JpegFrames {
    /// A source that returns `frames` in turn, forever.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] for an empty list.
    pub fn new(frames: Vec<Vec<u8>>) -> Result<Self> {
        if frames.is_empty() {
            return Err(Error::config("frames", 0, "a JPEG frame source needs at least one frame"));
        }
        Ok(Self { frames, next: 0 })
    }

    /// One solid-colour frame, encoded as JPEG.
    ///
    /// # Errors
    ///
    /// As [`RgbImage::filled`] and [`RgbImage::to_jpeg`].
    pub fn solid(width: u32, height: u32, rgb: [u8; 3]) -> Result<Self> {
        Self::new(vec![RgbImage::filled(width, height, rgb)?.to_jpeg(90)?])
    }
}

impl FrameSource for JpegFrames {
    fn next_frame(&mut self) -> Result<RgbImage> {
        let bytes = &self.frames[self.next % self.frames.len()];
        self.next += 1;
        decode_jpeg(bytes, "fake")
    }

    fn describe(&self) -> String {
        "fake JPEG frames".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fake_frames_cycle_and_bad_bytes_are_named() {
        let mut f = JpegFrames::solid(16, 8, [200, 10, 10]).unwrap();
        let img = f.next_frame().unwrap();
        assert_eq!((img.width(), img.height()), (16, 8));
        assert!(img.pixel(3, 3)[0] > 150);
        let mut bad = JpegFrames::new(vec![vec![0xFF, 0xD8, 0x00]]).unwrap();
        let e = bad.next_frame().unwrap_err().to_string();
        assert!(e.contains("camera fake") && e.contains("3 bytes"), "{e}");
        assert!(JpegFrames::new(vec![]).is_err());
    }
}

#[cfg(test)]
mod mjpeg_tests {
    use super::*;

    /// Removes the DHT (define Huffman table) segments, as UVC cameras' MJPEG frames omit them.
    fn strip_huffman_tables(jpeg: &[u8]) -> Vec<u8> {
        let mut out = jpeg[..2].to_vec();
        let mut i = 2;
        while i + 4 <= jpeg.len() && jpeg[i] == 0xFF && jpeg[i + 1] != 0xDA {
            let len = usize::from(u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]));
            if jpeg[i + 1] != 0xC4 {
                out.extend_from_slice(&jpeg[i..i + 2 + len]);
            }
            i += 2 + len;
        }
        out.extend_from_slice(&jpeg[i..]);
        out
    }

    #[test]
    fn mjpeg_frames_without_huffman_tables_decode() {
        let mut img = RgbImage::filled(32, 16, [40, 200, 90]).unwrap();
        img.as_bytes_mut()[..48].fill(250);
        let jpeg = img.to_jpeg(90).unwrap();
        let mjpeg = strip_huffman_tables(&jpeg);
        assert!(mjpeg.len() < jpeg.len() && !mjpeg.windows(2).any(|w| w == [0xFF, 0xC4]), "tables removed");
        let a = decode_jpeg(&jpeg, "test").unwrap();
        let b = decode_jpeg(&mjpeg, "test").unwrap();
        assert_eq!(a.as_bytes(), b.as_bytes(), "the standard tables the encoder used are filled in");
    }

    proptest::proptest! {
        #[test]
        fn any_bytes_are_handled_without_panic(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..300)) {
            let mut b = bytes.clone();
            if b.len() >= 2 {
                b[0] = 0xFF;
                b[1] = 0xD8;
            }
            let _ = decode_jpeg(&b, "fuzz");
            let _ = decode_jpeg(&bytes, "fuzz");
        }
    }
}
