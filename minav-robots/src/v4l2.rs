//! A minimal V4L2 capture for MJPEG cameras (the Limo's Orbbec Dabai colour stream is a UVC
//! device delivering MJPEG): memory-mapped streaming through the kernel's
//! ioctls, newest frame first. Linux on 64-bit targets (the Jetson Nano, laptops), feature
//! `limo`.
//!
//! The structure layouts are those of `linux/videodev2.h` on LP64; their sizes and the ioctl
//! numbers are checked in the tests against the kernel's published values.
#![allow(unsafe_code)]

use std::ffi::CString;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};

use minav_core::{Error, Result, RgbImage};

use crate::camera::{FrameSource, decode_jpeg};

const BUF_TYPE_VIDEO_CAPTURE: u32 = 1;
const MEMORY_MMAP: u32 = 1;
const FIELD_NONE: u32 = 1;
const CAP_VIDEO_CAPTURE: u32 = 0x0000_0001;
const CAP_STREAMING: u32 = 0x0400_0000;
const CAP_DEVICE_CAPS: u32 = 0x8000_0000;

/// The fourcc of Motion-JPEG.
pub const MJPG: u32 = u32::from_le_bytes(*b"MJPG");

#[repr(C)]
#[derive(Clone, Copy)]
struct Capability {
    driver: [u8; 16],
    card: [u8; 32],
    bus_info: [u8; 32],
    version: u32,
    capabilities: u32,
    device_caps: u32,
    reserved: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy)]
struct PixFormat {
    width: u32,
    height: u32,
    pixelformat: u32,
    field: u32,
    bytesperline: u32,
    sizeimage: u32,
    colorspace: u32,
    priv_: u32,
    flags: u32,
    ycbcr_enc: u32,
    quantization: u32,
    xfer_func: u32,
}

#[repr(C)]
#[derive(Clone, Copy)]
union FormatUnion {
    pix: PixFormat,
    raw: [u8; 200],
    // The kernel union holds pointers (v4l2_window): 8-byte alignment.
    _align: [u64; 25],
}

#[repr(C)]
#[derive(Clone, Copy)]
struct Format {
    type_: u32,
    fmt: FormatUnion,
}

#[repr(C)]
#[derive(Clone, Copy, Default)]
struct RequestBuffers {
    count: u32,
    type_: u32,
    memory: u32,
    capabilities: u32,
    flags: u8,
    reserved: [u8; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Default)]
struct Timecode {
    type_: u32,
    flags: u32,
    frames: u8,
    seconds: u8,
    minutes: u8,
    hours: u8,
    userbits: [u8; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Default)]
struct Buffer {
    index: u32,
    type_: u32,
    bytesused: u32,
    flags: u32,
    field: u32,
    timestamp: [i64; 2],
    timecode: Timecode,
    sequence: u32,
    memory: u32,
    offset: u64,
    length: u32,
    reserved2: u32,
    request_fd: u32,
}

const fn ioc(dir: u64, nr: u64, size: usize) -> u64 {
    (dir << 30) | ((size as u64) << 16) | ((b'V' as u64) << 8) | nr
}

const VIDIOC_QUERYCAP: u64 = ioc(2, 0, size_of::<Capability>());
const VIDIOC_S_FMT: u64 = ioc(3, 5, size_of::<Format>());
const VIDIOC_REQBUFS: u64 = ioc(3, 8, size_of::<RequestBuffers>());
const VIDIOC_QUERYBUF: u64 = ioc(3, 9, size_of::<Buffer>());
const VIDIOC_QBUF: u64 = ioc(3, 15, size_of::<Buffer>());
const VIDIOC_DQBUF: u64 = ioc(3, 17, size_of::<Buffer>());
const VIDIOC_STREAMON: u64 = ioc(1, 18, size_of::<i32>());
const VIDIOC_STREAMOFF: u64 = ioc(1, 19, size_of::<i32>());

fn xioctl<T>(fd: i32, request: u64, arg: &mut T) -> std::io::Result<()> {
    loop {
        // SAFETY: `arg` is a live, exclusively borrowed `#[repr(C)]` value of the size encoded in
        // `request` (the sizes are checked in the tests), so the kernel reads and writes only it.
        let r = unsafe { libc::ioctl(fd, request as _, arg as *mut T) };
        if r != -1 {
            return Ok(());
        }
        let e = std::io::Error::last_os_error();
        if e.kind() != std::io::ErrorKind::Interrupted {
            return Err(e);
        }
    }
}

struct Mapping {
    ptr: *mut libc::c_void,
    len: usize,
}

// SAFETY: the mapping is owned by one `V4l2Camera` and only read through `&mut self`.
unsafe impl Send for Mapping {}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: `ptr`/`len` came from a successful mmap and are unmapped once.
        unsafe { libc::munmap(self.ptr, self.len) };
    }
}

/// A V4L2 camera streaming MJPEG, as a [`FrameSource`]: each frame is the newest one the
/// driver has (older queued frames are dropped, so the policy never sees a stale view).
pub struct V4l2Camera {
    path: String,
    fd: OwnedFd,
    buffers: Vec<Mapping>,
    width: u32,
    height: u32,
    timeout_ms: i32,
    captured_s: Option<f64>,
}

/// The buffer flag saying its timestamp is on `CLOCK_MONOTONIC`.
const BUF_FLAG_TIMESTAMP_MONOTONIC: u32 = 0x2000;

/// A buffer's capture time on the process's monotonic clock, from its `CLOCK_MONOTONIC`
/// timestamp (`[seconds, microseconds]`) and the same clock read at `now_raw_s`, now being
/// `now_s` on the process's clock; `None` for a timestamp in the future or over 10 s old.
fn capture_time_s(timestamp: [i64; 2], now_raw_s: f64, now_s: f64) -> Option<f64> {
    let age = now_raw_s - (timestamp[0] as f64 + timestamp[1] as f64 * 1e-6);
    (0.0..10.0).contains(&age).then_some(now_s - age)
}

impl std::fmt::Debug for V4l2Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4l2Camera")
            .field("path", &self.path)
            .field("width", &self.width)
            .field("height", &self.height)
            .finish()
    }
}

impl V4l2Camera {
    /// Opens `path` (`/dev/video0`), asks for MJPEG at `width` x `height` (the driver may pick
    /// the nearest size it has; see [`size`](Self::size)) and starts streaming into 4 buffers.
    ///
    /// # Errors
    ///
    /// [`Error::Robot`] naming the device: cannot open, not a capture device, no streaming, no
    /// MJPEG, or a failed buffer setup.
    pub fn open(path: &str, width: u32, height: u32) -> Result<Self> {
        let err = |what: &str, e: std::io::Error| Error::Robot(format!("camera {path}: {what}: {e}"));
        let c = CString::new(path).map_err(|_| Error::Robot(format!("camera {path}: the path holds a NUL byte")))?;
        // SAFETY: `c` is a valid NUL-terminated string; the returned fd is checked.
        let raw = unsafe { libc::open(c.as_ptr(), libc::O_RDWR | libc::O_NONBLOCK | libc::O_CLOEXEC) };
        if raw < 0 {
            return Err(err("cannot open", std::io::Error::last_os_error()));
        }
        // SAFETY: `raw` is a freshly opened descriptor owned by nobody else.
        let fd = unsafe { OwnedFd::from_raw_fd(raw) };
        let f = fd.as_raw_fd();
        // SAFETY: all-zero is a valid value of these plain-old-data structs.
        let mut cap: Capability = unsafe { std::mem::zeroed() };
        xioctl(f, VIDIOC_QUERYCAP, &mut cap).map_err(|e| err("VIDIOC_QUERYCAP failed (not a V4L2 device?)", e))?;
        let caps = if cap.capabilities & CAP_DEVICE_CAPS != 0 { cap.device_caps } else { cap.capabilities };
        if caps & CAP_VIDEO_CAPTURE == 0 || caps & CAP_STREAMING == 0 {
            return Err(Error::Robot(format!(
                "camera {path}: not a streaming video capture device (capabilities {caps:#010x}); the colour stream of a depth camera is usually another /dev/videoN"
            )));
        }
        // SAFETY: as above.
        let mut fmt: Format = unsafe { std::mem::zeroed() };
        fmt.type_ = BUF_TYPE_VIDEO_CAPTURE;
        fmt.fmt.pix =
            PixFormat { width, height, pixelformat: MJPG, field: FIELD_NONE, ..unsafe { std::mem::zeroed() } };
        xioctl(f, VIDIOC_S_FMT, &mut fmt).map_err(|e| err("VIDIOC_S_FMT (MJPEG) failed", e))?;
        // SAFETY: the kernel filled the `pix` member for a capture format.
        let pix = unsafe { fmt.fmt.pix };
        if pix.pixelformat != MJPG {
            let got = String::from_utf8_lossy(&pix.pixelformat.to_le_bytes()).into_owned();
            return Err(Error::Robot(format!("camera {path}: delivers {got}, not MJPEG")));
        }
        let mut req =
            RequestBuffers { count: 4, type_: BUF_TYPE_VIDEO_CAPTURE, memory: MEMORY_MMAP, ..Default::default() };
        xioctl(f, VIDIOC_REQBUFS, &mut req).map_err(|e| err("VIDIOC_REQBUFS failed", e))?;
        if req.count == 0 {
            return Err(Error::Robot(format!("camera {path}: the driver granted no capture buffers")));
        }
        let mut buffers = Vec::new();
        for index in 0..req.count {
            let mut b = Buffer { index, type_: BUF_TYPE_VIDEO_CAPTURE, memory: MEMORY_MMAP, ..Default::default() };
            xioctl(f, VIDIOC_QUERYBUF, &mut b).map_err(|e| err("VIDIOC_QUERYBUF failed", e))?;
            // SAFETY: mapping the buffer the driver described, shared and read-only; checked.
            let ptr = unsafe {
                libc::mmap(
                    std::ptr::null_mut(),
                    b.length as usize,
                    libc::PROT_READ,
                    libc::MAP_SHARED,
                    f,
                    (b.offset as u32) as libc::off_t,
                )
            };
            if ptr == libc::MAP_FAILED {
                return Err(err("mmap of a capture buffer failed", std::io::Error::last_os_error()));
            }
            buffers.push(Mapping { ptr, len: b.length as usize });
            xioctl(f, VIDIOC_QBUF, &mut b).map_err(|e| err("VIDIOC_QBUF failed", e))?;
        }
        let mut t = BUF_TYPE_VIDEO_CAPTURE as i32;
        xioctl(f, VIDIOC_STREAMON, &mut t).map_err(|e| err("VIDIOC_STREAMON failed", e))?;
        Ok(Self {
            path: path.into(),
            fd,
            buffers,
            width: pix.width,
            height: pix.height,
            timeout_ms: 2000,
            captured_s: None,
        })
    }

    /// The size the driver chose.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn dequeue(&mut self) -> std::io::Result<Option<Buffer>> {
        let mut b = Buffer { type_: BUF_TYPE_VIDEO_CAPTURE, memory: MEMORY_MMAP, ..Default::default() };
        match xioctl(self.fd.as_raw_fd(), VIDIOC_DQBUF, &mut b) {
            Ok(()) => Ok(Some(b)),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => Ok(None),
            Err(e) => Err(e),
        }
    }
}

impl FrameSource for V4l2Camera {
    fn next_frame(&mut self) -> Result<RgbImage> {
        let path = self.path.clone();
        let err = |what: &str, e: std::io::Error| Error::Robot(format!("camera {path}: {what}: {e}"));
        let mut pfd = libc::pollfd { fd: self.fd.as_raw_fd(), events: libc::POLLIN, revents: 0 };
        // SAFETY: one valid pollfd.
        let n = unsafe { libc::poll(&mut pfd, 1, self.timeout_ms) };
        if n < 0 {
            return Err(err("poll failed", std::io::Error::last_os_error()));
        }
        if n == 0 {
            return Err(Error::Robot(format!("camera {path}: no frame within {} ms (unplugged?)", self.timeout_ms)));
        }
        // Take every ready frame, keep the newest, give the others back.
        let mut newest: Option<Buffer> = None;
        while let Some(b) = self.dequeue().map_err(|e| err("VIDIOC_DQBUF failed (unplugged?)", e))? {
            if let Some(mut old) = newest.replace(b) {
                xioctl(self.fd.as_raw_fd(), VIDIOC_QBUF, &mut old).map_err(|e| err("VIDIOC_QBUF failed", e))?;
            }
        }
        let Some(mut b) = newest else {
            return Err(Error::Robot(format!("camera {path}: poll reported a frame but none could be dequeued")));
        };
        self.captured_s = if b.flags & BUF_FLAG_TIMESTAMP_MONOTONIC != 0 {
            let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
            // SAFETY: one valid timespec to write.
            let ok = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) } == 0;
            let raw = ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9;
            ok.then(|| capture_time_s(b.timestamp, raw, minav_core::clock::monotonic_s())).flatten()
        } else {
            None
        };
        let m = &self.buffers[b.index as usize % self.buffers.len()];
        let used = (b.bytesused as usize).min(m.len);
        // SAFETY: the mapping is `m.len` bytes long and stays mapped while `self` lives; the
        // driver does not write a dequeued buffer until it is queued again below.
        let bytes = unsafe { std::slice::from_raw_parts(m.ptr as *const u8, used) }.to_vec();
        xioctl(self.fd.as_raw_fd(), VIDIOC_QBUF, &mut b).map_err(|e| err("VIDIOC_QBUF failed", e))?;
        decode_jpeg(&bytes, &self.path)
    }

    fn describe(&self) -> String {
        format!("V4L2 {} ({}x{} MJPEG)", self.path, self.width, self.height)
    }

    fn captured_s(&self) -> Option<f64> {
        self.captured_s
    }
}

impl Drop for V4l2Camera {
    fn drop(&mut self) {
        let mut t = BUF_TYPE_VIDEO_CAPTURE as i32;
        let _ = xioctl(self.fd.as_raw_fd(), VIDIOC_STREAMOFF, &mut t);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_buffer_timestamp_becomes_a_capture_time_on_the_process_clock() {
        // Captured 40 ms before the raw clock read 100.0 s; the process clock then read 3.0 s.
        let t = capture_time_s([99, 960_000], 100.0, 3.0).unwrap();
        assert!((t - 2.96).abs() < 1e-9, "{t}");
        assert_eq!(capture_time_s([101, 0], 100.0, 3.0), None, "in the future");
        assert_eq!(capture_time_s([80, 0], 100.0, 3.0), None, "20 s old");
    }

    #[test]
    fn layouts_and_ioctl_numbers_match_the_kernel() {
        // sizeof in linux/videodev2.h on x86_64 and aarch64.
        assert_eq!(size_of::<Capability>(), 104);
        assert_eq!(size_of::<Format>(), 208);
        assert_eq!(size_of::<RequestBuffers>(), 20);
        assert_eq!(size_of::<Buffer>(), 88);
        // The request numbers as the kernel headers expand them on these targets.
        assert_eq!(VIDIOC_QUERYCAP, 0x8068_5600);
        assert_eq!(VIDIOC_S_FMT, 0xc0d0_5605);
        assert_eq!(VIDIOC_REQBUFS, 0xc014_5608);
        assert_eq!(VIDIOC_QUERYBUF, 0xc058_5609);
        assert_eq!(VIDIOC_QBUF, 0xc058_560f);
        assert_eq!(VIDIOC_DQBUF, 0xc058_5611);
        assert_eq!(VIDIOC_STREAMON, 0x4004_5612);
        assert_eq!(VIDIOC_STREAMOFF, 0x4004_5613);
        assert_eq!(std::mem::offset_of!(Buffer, timestamp), 24);
        assert_eq!(std::mem::offset_of!(Buffer, offset), 64);
        assert_eq!(MJPG, 0x4750_4a4d);
    }

    #[test]
    fn a_missing_or_wrong_device_is_named() {
        let e = V4l2Camera::open("/dev/video-does-not-exist", 640, 480).unwrap_err().to_string();
        assert!(e.contains("camera /dev/video-does-not-exist: cannot open"), "{e}");
        let e = V4l2Camera::open("/dev/null", 640, 480).unwrap_err().to_string();
        assert!(e.contains("camera /dev/null") && e.contains("not a V4L2 device"), "{e}");
    }
}
