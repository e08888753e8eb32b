//! Parity of the burn DINOv3 port and the preprocessing with Hugging Face transformers, on the
//! committed fixtures of `tools/make_dinov3_fixtures.py` (see `testdata/README.md`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use minav_core::{Encoder, RgbImage};
use minav_encoders::dinov3::{Dinov3Config, load_tensors, rope_tables};
use minav_encoders::{ComputeDevice, Dinov3Encoder, Dinov3Options, PreprocessConfig, Preprocessor};
use safetensors::SafeTensors;

/// The tolerance of an f32 port against the reference: atol = rtol = 1e-4.
const TOL: f32 = 1e-4;

fn testdata() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata")
}

struct Cases {
    tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

impl Cases {
    fn read(path: &Path) -> Self {
        let bytes = std::fs::read(path).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let tensors = st
            .tensors()
            .into_iter()
            .map(|(k, v)| {
                let data = v.data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
                (k, (v.shape().to_vec(), data))
            })
            .collect();
        Self { tensors }
    }

    fn get(&self, key: &str) -> &(Vec<usize>, Vec<f32>) {
        self.tensors.get(key).unwrap_or_else(|| panic!("fixture has no {key}"))
    }

    fn case_names(&self) -> Vec<String> {
        self.tensors.keys().filter_map(|k| k.strip_suffix(".pixel_values").map(str::to_string)).collect()
    }
}

#[track_caller]
fn assert_close(what: &str, got: &[f32], want: &[f32], tol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let mut worst = (0.0f32, 0usize);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let excess = (g - w).abs() - tol * w.abs();
        if excess > worst.0 {
            worst = (excess, i);
        }
    }
    assert!(
        worst.0 <= tol,
        "{what}: index {} got {} want {} (|diff| - rtol|want| = {:.3e} > {tol:e})",
        worst.1,
        got[worst.1],
        want[worst.1],
        worst.0
    );
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Both CPU implementations (minav's native forward pass and burn's, the one GPUs run), and
/// the GPU backends this build has (`.ci/run` runs the `wgpu` build on a software Vulkan device).
fn devices() -> Vec<ComputeDevice> {
    let mut out = vec![ComputeDevice::Cpu, ComputeDevice::BurnCpu];
    if cfg!(feature = "wgpu") {
        out.push(ComputeDevice::Wgpu);
    }
    if cfg!(feature = "cuda") {
        out.push(ComputeDevice::Cuda(0));
    }
    out
}

fn check_model(name: &str) {
    for device in devices() {
        check_model_on(name, device);
    }
}

fn check_model_on(name: &str, device: ComputeDevice) {
    let dir = testdata().join("dinov3").join(name);
    let mut enc = Dinov3Encoder::from_dir(&dir, Dinov3Options { device, ..Default::default() }).unwrap();
    let cases = Cases::read(&dir.join("cases.safetensors"));
    let names = cases.case_names();
    assert!(!names.is_empty());
    let hd = enc.config().head_dim();
    let (p, theta) = (enc.config().patch_size, enc.config().rope_theta);
    for case in names {
        let (shape, px) = cases.get(&format!("{case}.pixel_values"));
        let (b, h, w) = (shape[0], shape[2], shape[3]);
        let (cos, sin) = rope_tables(h / p, w / p, hd, theta);
        assert_close(&format!("{name}/{case} rope cos"), &cos, &cases.get(&format!("{case}.rope_cos")).1, 1e-6);
        assert_close(&format!("{name}/{case} rope sin"), &sin, &cases.get(&format!("{case}.rope_sin")).1, 1e-6);
        let out = enc.forward(px, b, h, w).unwrap();
        let (want_shape, want) = cases.get(&format!("{case}.last_hidden_state"));
        assert_eq!(vec![out.batch, out.tokens, out.dim], *want_shape, "{name}/{case} shape");
        assert_close(&format!("{name}/{case} on {device}: last_hidden_state"), &out.last_hidden_state, want, TOL);
        let pooler: Vec<f32> =
            out.last_hidden_state.chunks_exact(out.tokens * out.dim).flat_map(|t| t[..out.dim].to_vec()).collect();
        assert_close(
            &format!("{name}/{case} pooler_output"),
            &pooler,
            &cases.get(&format!("{case}.pooler_output")).1,
            TOL,
        );
        eprintln!("{name}/{case} on {device}: max |diff| {:.2e}", max_abs_diff(&out.last_hidden_state, want));
    }
}

#[test]
fn tiny_mlp_model_matches_transformers() {
    check_model("tiny");
}

#[test]
fn tiny_swiglu_model_matches_transformers() {
    check_model("tiny_gated");
}

#[test]
fn deep_narrow_model_with_the_vit_l_inventory_matches_transformers() {
    let dir = testdata().join("dinov3/deep24");
    let config = Dinov3Config::from_file(&dir.join("config.json")).unwrap();
    assert_eq!(load_tensors(&dir.join("model.safetensors"), &config).unwrap().len(), 415);
    check_model("deep24");
}

#[test]
fn prefixed_keys_one_register_and_three_heads_match_transformers() {
    check_model("prefixed");
}

fn read_png(path: &Path) -> RgbImage {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    RgbImage::new(info.width, info.height, buf).unwrap()
}

/// Every (image, size) case: downscaling, upscaling and mixed, square and not.
fn preprocess_cases() -> Vec<(String, RgbImage, u32, u32)> {
    let dir = testdata().join("preprocess");
    let cases = Cases::read(&dir.join("expected.safetensors"));
    cases
        .tensors
        .iter()
        .filter(|(k, _)| !k.ends_with("tiny_pooler"))
        .map(|(k, (shape, _))| {
            let image = read_png(&dir.join(format!("{}.png", k.split('.').next().unwrap())));
            (k.clone(), image, shape[2] as u32, shape[3] as u32)
        })
        .collect()
}

/// Tolerance of the preprocessing parity (measured max |diff| 1.2e-6): we compute the resize
/// taps in f32 as ATen does and accumulate them in the same order.
const PREPROCESS_TOL: f32 = 5e-6;

#[test]
fn preprocessing_matches_the_transformers_image_processor() {
    let cases = Cases::read(&testdata().join("preprocess/expected.safetensors"));
    let all = preprocess_cases();
    assert_eq!(all.len(), 4);
    for (key, image, height, width) in all {
        let mut p = Preprocessor::new(PreprocessConfig { height, width, ..Default::default() }).unwrap();
        let got = p.process_batch(std::slice::from_ref(&image)).unwrap();
        let want = &cases.get(&key).1;
        let diff = max_abs_diff(&got, want);
        eprintln!("{key}: {}x{} -> {height}x{width}: max |diff| {diff:.2e}", image.width(), image.height());
        assert!(diff <= PREPROCESS_TOL, "{key}: max |diff| {diff:e} > {PREPROCESS_TOL:e}");
    }
}

#[test]
fn the_encoder_matches_processor_then_model_end_to_end() {
    let cases = Cases::read(&testdata().join("preprocess/expected.safetensors"));
    for ((key, image, height, width), device) in preprocess_cases().into_iter().zip(devices().into_iter().cycle()) {
        let options = Dinov3Options {
            preprocess: PreprocessConfig { height, width, ..Default::default() },
            device,
            ..Default::default()
        };
        let mut enc = Dinov3Encoder::from_dir(&testdata().join("dinov3/tiny"), options).unwrap();
        let batch = [image.clone(), image.clone(), image];
        let got = enc.encode_with_patches(&batch).unwrap();
        let want = &cases.get(&format!("{key}.tiny_pooler")).1;
        for row in got.embeddings.rows() {
            assert_close(&format!("{key} embedding"), row.as_slice().unwrap(), want, TOL);
        }
        let patches = got.patches.unwrap();
        assert_eq!(patches.dim(), (3, (height / 16 * (width / 16)) as usize, 32));
    }
}

#[test]
fn dinov3_passes_the_encoder_conformance_kit() {
    let options = Dinov3Options {
        preprocess: PreprocessConfig { height: 48, width: 64, ..Default::default() },
        batch_size: 2,
        ..Default::default()
    };
    for (name, device) in
        [("tiny", ComputeDevice::Cpu), ("tiny_gated", ComputeDevice::BurnCpu), ("prefixed", *devices().last().unwrap())]
    {
        let options = Dinov3Options { device, ..options };
        let mut enc = Dinov3Encoder::from_dir(&testdata().join("dinov3").join(name), options).unwrap();
        let images: Vec<RgbImage> = (0..5u32)
            .map(|i| {
                let data = (0..50 * 40 * 3).map(|k| ((k as u32 * (3 + i)) % 256) as u8).collect();
                RgbImage::new(50, 40, data).unwrap()
            })
            .collect();
        minav_core::testing::check_encoder(&mut enc, &images).unwrap_or_else(|v| panic!("{name}: {v}"));
    }
}

/// Reading a checkpoint tensor by tensor finds what parsing the whole file in memory finds, and
/// the file's hash, for every fixture (plain and `model.`-prefixed keys).
#[test]
fn streamed_checkpoint_equals_the_in_memory_parse() {
    use minav_encoders::dinov3::{parse_tensors, read_checkpoint};
    use sha2::Digest;
    for name in ["tiny", "tiny_gated", "deep24", "prefixed"] {
        let dir = testdata().join("dinov3").join(name);
        let config = Dinov3Config::from_file(&dir.join("config.json")).unwrap();
        let path = dir.join("model.safetensors");
        let bytes = std::fs::read(&path).unwrap();
        let streamed = read_checkpoint(&path, &config).unwrap();
        assert_eq!(streamed.tensors, parse_tensors(&bytes, &path, &config).unwrap(), "{name}");
        let sha: String = sha2::Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(streamed.sha256, sha, "{name}");
    }
}
