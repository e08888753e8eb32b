//! Where a hardware driver's camera frames come from.
//!
//! A driver asks its [`FrameSource`] for the latest frame on every
//! [`observe`](minav_core::Robot::observe). The Limo's colour camera is a V4L2 device streaming
//! MJPEG; the Go2 serves JPEG over its videohub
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
}

impl<F: FrameSource + ?Sized> FrameSource for Box<F> {
    fn next_frame(&mut self) -> Result<RgbImage> {
        (**self).next_frame()
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
}

/// Decodes one JPEG (or MJPEG frame, which is a JPEG without Huffman tables: zune-jpeg fills
/// in the standard ones) from `source`, naming it in the error.
pub fn decode_jpeg(bytes: &[u8], source: &str) -> Result<RgbImage> {
    RgbImage::from_jpeg(bytes)
        .map_err(|e| Error::Robot(format!("camera {source}: undecodable frame ({} bytes): {e}", bytes.len())))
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
