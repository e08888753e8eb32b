//! The ONNX encoder against the burn DINOv3 encoder on the `tiny` fixture exported to ONNX
//! (`tools/export_dinov3_onnx.py`). onnxruntime is found as `find_onnxruntime` documents
//! (`scripts/test` installs the `onnxruntime` wheel into a cache and sets `ORT_DYLIB_PATH`);
//! without it this test fails with instructions rather than skipping.
#![cfg(feature = "onnx")]

use std::path::{Path, PathBuf};

use minav_core::{Encoder, RgbImage};
use minav_encoders::{Dinov3Encoder, Dinov3Options, OnnxConfig, OnnxEncoder, PreprocessConfig};

fn tiny() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/dinov3/tiny")
}

fn frames() -> Vec<RgbImage> {
    (0..5u32)
        .map(|i| {
            let data = (0..96 * 80 * 3).map(|k| ((k as u32 * (7 + i) + i * 31) % 251) as u8).collect();
            RgbImage::new(96, 80, data).unwrap()
        })
        .collect()
}

fn config() -> OnnxConfig {
    OnnxConfig {
        model: tiny().join("model.onnx"),
        patches_output: Some("last_hidden_state".into()),
        preprocess: PreprocessConfig { height: 64, width: 64, ..Default::default() },
        batch_size: 2,
        ..Default::default()
    }
}

#[test]
fn onnx_encoder_matches_the_burn_encoder() {
    let mut onnx = OnnxEncoder::new(config()).unwrap();
    assert_eq!(onnx.dim(), 32);
    let options = Dinov3Options { preprocess: config().preprocess, batch_size: 3, ..Default::default() };
    let mut burn = Dinov3Encoder::from_dir(&tiny(), options).unwrap();
    let images = frames();
    let a = onnx.encode_with_patches(&images).unwrap();
    let b = burn.encode_with_patches(&images).unwrap();
    assert_eq!(a.embeddings.dim(), (5, 32));
    let close = |x: f32, y: f32| (x - y).abs() <= 1e-4 + 1e-4 * y.abs();
    assert!(a.embeddings.iter().zip(b.embeddings.iter()).all(|(x, y)| close(*x, *y)));
    let (pa, pb) = (a.patches.unwrap(), b.patches.unwrap());
    assert_eq!(pa.dim(), (5, 16, 32));
    assert_eq!(pa.dim(), pb.dim());
    let worst = pa.iter().zip(pb.iter()).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    eprintln!("onnx vs burn: max |diff| of patch tokens {worst:.2e}");
    assert!(pa.iter().zip(pb.iter()).all(|(x, y)| close(*x, *y)));
    assert!(onnx.identity().starts_with("onnx-64x64-"));
}

#[test]
fn onnx_errors_name_what_is_wrong() {
    let e = OnnxEncoder::new(OnnxConfig { output: Some("nope".into()), ..config() }).unwrap_err().to_string();
    assert!(e.contains("nope") && e.contains("pooler_output"), "{e}");
    let e = OnnxEncoder::new(OnnxConfig { model: "/nonexistent/m.onnx".into(), ..config() }).unwrap_err().to_string();
    assert!(e.contains("/nonexistent/m.onnx"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, b"not a model").unwrap();
    let e = OnnxEncoder::new(OnnxConfig { model: junk.clone(), ..config() }).unwrap_err().to_string();
    assert!(e.contains("junk.onnx"), "{e}");
    // The graph has a fixed 64x64 input: another size is an onnxruntime error, not a panic.
    let wrong = OnnxConfig { preprocess: PreprocessConfig { height: 32, width: 32, ..Default::default() }, ..config() };
    assert!(OnnxEncoder::new(wrong).is_err());
}
