//! Bad checkpoints give errors that name the file, the key and both shapes; nothing panics.

use std::path::{Path, PathBuf};

use minav_encoders::dinov3::{Dinov3Config, load_tensors};
use minav_encoders::{ComputeDevice, Dinov3Encoder, Dinov3Options, PreprocessConfig};
use proptest::prelude::*;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};

fn tiny() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/dinov3/tiny")
}

type Tensors = Vec<(String, Vec<usize>, Vec<u8>)>;

fn tiny_tensors() -> Tensors {
    let bytes = std::fs::read(tiny().join("model.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    st.tensors().into_iter().map(|(k, v)| (k, v.shape().to_vec(), v.data().to_vec())).collect()
}

fn write(dir: &Path, tensors: &Tensors) -> PathBuf {
    let views = tensors.iter().map(|(k, s, b)| (k.clone(), TensorView::new(Dtype::F32, s.clone(), b).unwrap()));
    let path = dir.join("model.safetensors");
    std::fs::write(&path, safetensors::serialize(views, None).unwrap()).unwrap();
    std::fs::copy(tiny().join("config.json"), dir.join("config.json")).unwrap();
    path
}

fn load_error(tensors: &Tensors) -> String {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), tensors);
    Dinov3Encoder::from_dir(dir.path(), Dinov3Options::default()).unwrap_err().to_string()
}

#[test]
fn a_missing_tensor_is_named_with_its_shape() {
    let mut t = tiny_tensors();
    t.retain(|(k, _, _)| k != "layer.1.mlp.up_proj.bias");
    let e = load_error(&t);
    assert!(e.contains("layer.1.mlp.up_proj.bias") && e.contains("missing") && e.contains("[64]"), "{e}");
}

#[test]
fn an_extra_tensor_is_named() {
    let mut t = tiny_tensors();
    t.push(("layer.0.attention.k_proj.bias".into(), vec![32], vec![0; 128]));
    let e = load_error(&t);
    assert!(e.contains("layer.0.attention.k_proj.bias") && e.contains("unexpected"), "{e}");
    let mut t = tiny_tensors();
    t.push(("layer.2.norm1.weight".into(), vec![32], vec![0; 128]));
    assert!(load_error(&t).contains("layer.2.norm1.weight"));
}

#[test]
fn a_misshapen_tensor_names_the_key_and_both_shapes() {
    let mut t = tiny_tensors();
    let entry = t.iter_mut().find(|(k, _, _)| k == "layer.0.attention.q_proj.weight").unwrap();
    entry.1 = vec![16, 64];
    let e = load_error(&t);
    assert!(e.contains("layer.0.attention.q_proj.weight") && e.contains("[32, 32]") && e.contains("[16, 64]"), "{e}");
}

#[test]
fn a_tensor_stored_under_both_prefixes_is_an_error() {
    let mut t = tiny_tensors();
    let dup = t.iter().find(|(k, _, _)| k == "layer.0.norm1.bias").unwrap().clone();
    t.push(("model.layer.0.norm1.bias".into(), dup.1, dup.2));
    assert!(load_error(&t).contains("stored twice"));
}

#[test]
fn non_finite_weights_are_rejected() {
    let mut t = tiny_tensors();
    let entry = t.iter_mut().find(|(k, _, _)| k == "norm.weight").unwrap();
    entry.2[8..12].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = load_error(&t);
    assert!(e.contains("norm.weight") && e.contains("index 2"), "{e}");
}

#[test]
fn missing_files_and_bad_options_are_clear() {
    let e = Dinov3Encoder::from_dir(Path::new("/nonexistent/dinov3"), Dinov3Options::default()).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/dinov3/config.json"), "{e}");
    let small = Dinov3Options {
        preprocess: PreprocessConfig { height: 8, width: 64, ..Default::default() },
        ..Default::default()
    };
    assert!(Dinov3Encoder::from_dir(&tiny(), small).unwrap_err().to_string().contains("16x16"));
    let zero = Dinov3Options { batch_size: 0, ..Default::default() };
    assert!(Dinov3Encoder::from_dir(&tiny(), zero).is_err());
}

#[test]
fn wrong_input_lengths_and_nan_pixels_are_errors() {
    for device in [ComputeDevice::Cpu, ComputeDevice::BurnCpu] {
        let mut enc = Dinov3Encoder::from_dir(&tiny(), Dinov3Options { device, ..Default::default() }).unwrap();
        assert!(enc.forward(&[0.0; 10], 1, 16, 16).unwrap_err().to_string().contains("pixel_values"));
        assert!(enc.forward(&[0.0; 3 * 8 * 8], 1, 8, 8).is_err());
        let mut px = vec![0.0; 3 * 16 * 16];
        px[7] = f32::NAN;
        assert!(enc.forward(&px, 1, 16, 16).unwrap_err().to_string().contains("index 7"));
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// Truncated or bit-flipped checkpoints never panic: they load (a flip inside a value) or
    /// give an error.
    #[test]
    fn damaged_checkpoints_never_panic(cut in 0usize..171_768, flip in 0usize..171_768, bit in 0u8..8) {
        let bytes = std::fs::read(tiny().join("model.safetensors")).unwrap();
        let config = Dinov3Config::from_file(&tiny().join("config.json")).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.safetensors");
        std::fs::write(&path, &bytes[..cut.min(bytes.len())]).unwrap();
        prop_assert!(load_tensors(&path, &config).is_err());
        let mut flipped = bytes.clone();
        let i = flip % flipped.len();
        flipped[i] ^= 1 << bit;
        std::fs::write(&path, &flipped).unwrap();
        let _ = load_tensors(&path, &config);
    }
}
