//! The shared value types.

use minav_core::{Action, Pose2, RgbImage, VelocityLimits};
use proptest::prelude::*;

#[test]
fn actions_reject_nan_infinity_and_out_of_range() {
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1.0001, -1.5] {
        assert!(Action::new(bad, 0.0, 0.0).is_err(), "{bad}");
        assert!(Action::new(0.0, bad, 0.0).is_err(), "{bad}");
        assert!(Action::new(0.0, 0.0, bad).is_err(), "{bad}");
    }
    let err = Action::new(0.0, 2.0, 0.0).unwrap_err().to_string();
    assert!(err.contains("vy") && err.contains('2'), "{err}");
    assert!(Action::clamped(f32::NAN, 0.0, 0.0).is_err());
    assert_eq!(Action::clamped(3.0, -3.0, 0.5).unwrap().to_array(), [1.0, -1.0, 0.5]);
    // Deserialising validates too.
    assert!(serde_json::from_str::<Action>(r#"{"vx": 1.5, "vy": 0, "wz": 0}"#).is_err());
    let a: Action = serde_json::from_str(r#"{"vx": 0.5, "vy": 0, "wz": -1}"#).unwrap();
    assert_eq!(a.to_velocity(&VelocityLimits::default()), [0.25, 0.0, -1.0]);
}

#[test]
fn limits_are_validated() {
    assert!(VelocityLimits::new(0.5, 0.0, 1.0).is_ok());
    assert!(VelocityLimits::new(0.0, 0.5, 1.0).is_err());
    assert!(VelocityLimits::new(0.5, -0.1, 1.0).is_err());
    assert!(VelocityLimits::new(0.5, 0.5, f64::NAN).is_err());
}

#[test]
fn images_check_their_size_and_survive_jpeg() {
    assert!(RgbImage::new(4, 4, vec![0; 47]).is_err());
    assert!(RgbImage::new(0, 4, vec![]).is_err());
    let mut data = Vec::new();
    for y in 0..32u32 {
        for x in 0..48u32 {
            data.extend_from_slice(&[(x * 5) as u8, (y * 7) as u8, 128]);
        }
    }
    let img = RgbImage::new(48, 32, data).unwrap();
    let jpeg = img.to_jpeg(95).unwrap();
    assert_eq!(jpeg, img.to_jpeg(95).unwrap(), "JPEG encoding must be deterministic");
    let back = RgbImage::from_jpeg(&jpeg).unwrap();
    assert_eq!((back.width(), back.height()), (48, 32));
    let max_err = img.as_bytes().iter().zip(back.as_bytes()).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
    assert!(max_err < 24, "JPEG at quality 95 drifted by {max_err}");
    assert!(RgbImage::from_jpeg(b"not a jpeg").is_err());
    // A truncated JPEG either fails cleanly or decodes to the stored size (zune pads short scans).
    if let Ok(short) = RgbImage::from_jpeg(&jpeg[..jpeg.len() / 3]) {
        assert_eq!((short.width(), short.height()), (48, 32));
    }
}

proptest! {
    #[test]
    fn pose_compose_with_inverse_is_identity(x in -50.0f64..50.0, y in -50.0f64..50.0, yaw in -10.0f64..10.0) {
        let p = Pose2::new(x, y, yaw);
        prop_assert!(p.yaw > -std::f64::consts::PI - 1e-12 && p.yaw <= std::f64::consts::PI + 1e-12);
        let id = p.compose(&p.inverse());
        prop_assert!(id.x.abs() < 1e-9 && id.y.abs() < 1e-9 && id.yaw.abs() < 1e-9);
        let iso = Pose2::from_isometry(&p.to_isometry());
        prop_assert!((iso.x - p.x).abs() < 1e-12 && (iso.y - p.y).abs() < 1e-12);
    }

    #[test]
    fn damaged_jpegs_never_panic_the_decoder(flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8), cut in any::<usize>()) {
        let img = RgbImage::filled(24, 16, [10, 200, 90]).unwrap();
        let mut jpeg = img.to_jpeg(80).unwrap();
        for (at, v) in flips {
            let n = jpeg.len();
            jpeg[at % n] ^= v;
        }
        let n = jpeg.len();
        jpeg.truncate(1 + cut % n);
        let _ = RgbImage::from_jpeg(&jpeg);
    }

    #[test]
    fn random_bytes_never_panic_the_jpeg_decoder(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = RgbImage::from_jpeg(&bytes);
    }
}
