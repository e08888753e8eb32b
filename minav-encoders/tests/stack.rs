//! The encoder a dataset was made with, built again from the dataset alone: the base from the
//! spec its meta records (or its identity, for a dataset that recorded none), the codec round
//! trip, the fit and the lookup, checked against the dataset's identity.

use std::ops::ControlFlow;
use std::path::Path;

use minav_core::localize::{LocalizeConfig, store};
use minav_core::processed::{ENCODER_PROJECTION, FrameCodec, ProcessedDataset, ProcessedMeta};
use minav_core::recording::{EpisodeEnd, Frame, Record, RecordingMeta, RecordingReader, RecordingWriter};
use minav_core::{Action, Encoder, GoalFilterConfig, PixelGoalFilter, Pose2, RgbImage, VelocityLimits};
use minav_encoders::stack::{DatasetEncoder, EncoderSpec, fit_encoder, load_fit};
use minav_encoders::{HistogramEncoder, HistogramEncoderConfig, PixelEncoder, PixelEncoderConfig, WhiteningConfig};
use proptest::prelude::*;

/// A view that changes smoothly with the pose: stripes whose phase follows x, y and yaw.
fn view(p: &Pose2) -> RgbImage {
    let (w, h) = (24u32, 16u32);
    let mut px = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        for x in 0..w {
            let t = f64::from(x) / 4.0 + p.yaw * 3.0;
            px.push((127.0 + 120.0 * (t + p.x).sin()) as u8);
            px.push((127.0 + 120.0 * (f64::from(y) / 3.0 + p.y).cos()) as u8);
            px.push((127.0 + 120.0 * (t * 0.5 - p.y + p.x).sin()) as u8);
        }
    }
    RgbImage::new(w, h, px).unwrap()
}

/// 240 records along a slow loop, stored as JPEG at quality 90, in two episodes.
fn recording(dir: &Path) {
    let meta = RecordingMeta::new("test-loop", "none", 5.0, VelocityLimits::default());
    let mut w = RecordingWriter::create(dir, &meta).unwrap();
    for i in 0..240u32 {
        let a = f64::from(i) / 240.0 * std::f64::consts::TAU;
        let pose = Pose2::new(2.0 + 1.5 * a.cos(), 2.0 + 1.5 * a.sin(), a + 1.57);
        w.append(&Record {
            timestamp_s: f64::from(i) / 5.0,
            episode: i / 120,
            step: i % 120,
            commanded: Action::ZERO,
            executed: Action::ZERO,
            pose: Some(pose),
            nearest_obstacle_m: None,
            measured: None,
            frame_captured_s: None,
            true_pose: None,
            end: if i % 120 == 119 { EpisodeEnd::Truncated } else { EpisodeEnd::Continues },
            frame: Frame::jpeg(&view(&pose), 90).unwrap(),
        })
        .unwrap();
    }
    w.finish().unwrap();
}

fn process(rec: &Path, encoder: &mut dyn Encoder, out: &Path) -> ProcessedDataset {
    let filter = PixelGoalFilter::new(GoalFilterConfig::default()).unwrap();
    minav_core::process::process_recording(
        rec,
        encoder,
        &filter,
        out,
        &Default::default(),
        serde_json::Value::Null,
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap()
    .dataset
}

fn pixels() -> Box<dyn Encoder> {
    Box::new(PixelEncoder::new(PixelEncoderConfig { width: 6, height: 4, color: true }).unwrap())
}

fn stored_frames(rec: &Path) -> (Vec<RgbImage>, Vec<Pose2>) {
    let (records, _) = RecordingReader::open(rec).unwrap().read_all().unwrap();
    records.iter().map(|r| (r.frame.decode().unwrap(), r.pose.unwrap())).unzip()
}

#[test]
fn a_processed_and_a_localized_dataset_rebuild_their_encoders_from_their_directories() {
    let dir = tempfile::tempdir().unwrap();
    let (rec, processed, localized) = (dir.path().join("rec"), dir.path().join("processed"), dir.path().join("loc"));
    recording(&rec);
    let whiten = WhiteningConfig { components: 12, eps_rel: 0.1 };
    let mut encoder = fit_encoder(pixels(), &rec, &processed, 60, Some(&whiten)).unwrap();
    let base = process(&rec, &mut *encoder, &processed);
    assert!(processed.join(ENCODER_PROJECTION).exists());
    // The meta records the base's spec and the codec.
    let spec = EncoderSpec::of_dataset(&base.meta).unwrap().unwrap();
    assert_eq!(spec, EncoderSpec::Pixel(PixelEncoderConfig { width: 6, height: 4, color: true }));
    assert_eq!(base.meta.codec, Some(FrameCodec::Jpeg { quality: Some(90) }));

    // Rebuilt from the directory, seeing images as they come: the dataset's own embeddings of
    // its frames, exactly. Seeing them through the codec (the default): the identity is kept.
    let (frames, poses) = stored_frames(&rec);
    let mut plain = DatasetEncoder::open(&processed).unwrap().seeing(None).build().unwrap();
    assert_eq!(plain.encode(&frames[..40]).unwrap(), base.embeddings.slice(ndarray::s![..40, ..]));
    let opened = DatasetEncoder::open(&processed).unwrap();
    assert_eq!(opened.live_codec(), Some(FrameCodec::Jpeg { quality: Some(90) }));
    assert!(!opened.is_localized());
    let live = opened.build().unwrap();
    assert_eq!((live.identity(), live.dim()), (base.meta.encoder.clone(), 12));

    // Localized in itself: the directory alone rebuilds the lookup, which places a recorded
    // frame near where it was recorded.
    let config = LocalizeConfig { neighbours: 3, exclude_records: 10, ..Default::default() };
    let made = store::localize_into(&base, &processed, &localized, &config).unwrap();
    assert!(!made.kept && made.dataset.meta.encoder_spec == base.meta.encoder_spec);
    let opened = DatasetEncoder::open(&localized).unwrap();
    assert!(opened.is_localized());
    let mut lookup = opened.build_localized().unwrap();
    assert_eq!(lookup.identity(), made.dataset.meta.encoder);
    for i in [5, 130, 200] {
        let got = lookup.locate(std::slice::from_ref(&frames[i])).unwrap()[0];
        let off = (got.x - poses[i].x).hypot(got.y - poses[i].y);
        assert!(off < 0.3, "frame {i}: located {off:.3} m from where it was recorded");
    }
    let mut boxed = DatasetEncoder::open(&localized).unwrap().build().unwrap();
    assert_eq!(boxed.dim(), made.dataset.dim());
    assert!(boxed.encode(&frames[..3]).unwrap().iter().all(|v| v.is_finite()));
    // The same base and config: kept.
    let again = store::localize_into(&base, &processed, &localized, &config).unwrap();
    assert!(again.kept && again.dataset.embeddings == made.dataset.embeddings);

    // Routes need the localized dataset; the base has no places to read.
    let routes = store::route_map(&localized, &Default::default()).unwrap();
    assert!(!routes.is_empty());
    let e = store::route_map(&processed, &Default::default()).unwrap_err().to_string();
    assert!(e.contains("localized dataset") && e.contains("localizer.json"), "{e}");
    // A map of another encoder's embeddings is refused by name.
    let e = store::open(pixels(), &localized).err().unwrap().to_string();
    assert!(e.contains("localizer_map.npy") && e.contains("whitened12-"), "{e}");
}

#[test]
fn a_dataset_without_a_spec_is_rebuilt_from_its_identity_or_refused_with_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    let (rec, processed) = (dir.path().join("rec"), dir.path().join("processed"));
    recording(&rec);
    let hist = HistogramEncoderConfig { strips: 2, hue_bins: 8, value_bins: 2, ..Default::default() };
    let mut encoder = fit_encoder(Box::new(HistogramEncoder::new(hist).unwrap()), &rec, &processed, 30, None).unwrap();
    let ds = process(&rec, &mut *encoder, &processed);
    assert!(ds.meta.encoder.starts_with("centered-"), "{}", ds.meta.encoder);
    // Written before meta.json recorded the spec: the identity names a weight-free encoder.
    let mut meta = ProcessedMeta::read(&processed).unwrap();
    meta.encoder_spec = None;
    minav_core::files::write_json(&processed.join("meta.json"), &meta).unwrap();
    let mut rebuilt = DatasetEncoder::open(&processed).unwrap().seeing(None).build().unwrap();
    let (frames, _) = stored_frames(&rec);
    assert_eq!(rebuilt.encode(&frames[..20]).unwrap(), ds.embeddings.slice(ndarray::s![..20, ..]));

    // Another grid than the dataset's: refused, naming both.
    let other = EncoderSpec::Histogram(HistogramEncoderConfig { strips: 3, ..hist });
    let e = DatasetEncoder::open(&processed).unwrap().with_spec(other).build().err().unwrap().to_string();
    assert!(e.contains(&meta.encoder) && e.contains("hist-3x8x2") && e.contains("meta.json"), "{e}");
    // A weight-free encoder takes no weights.
    let e = DatasetEncoder::open(&processed).unwrap().with_weights(Path::new("w.safetensors")).unwrap_err();
    assert!(e.to_string().contains("weight-free"), "{e}");
    // An encoder the dataset cannot name: pass it in, or be told to.
    meta.encoder = "my-encoder-v1".into();
    minav_core::files::write_json(&processed.join("meta.json"), &meta).unwrap();
    let e = DatasetEncoder::open(&processed).unwrap().build().err().unwrap().to_string();
    assert!(e.contains("my-encoder-v1") && e.contains("with_base"), "{e}");
    // Its fit still comes from the directory: a base passed in that the saved fit does not
    // fit is refused naming the fit's file, and one that does is checked against the identity.
    let e = DatasetEncoder::open(&processed).unwrap().with_base(pixels()).build().err().unwrap().to_string();
    assert!(
        e.contains("my-encoder-v1") && e.contains("encoder_mean.npy") && e.contains("pixel-6x4-rgb (d = 72)"),
        "{e}"
    );
    let same = Box::new(HistogramEncoder::new(hist).unwrap());
    let e = DatasetEncoder::open(&processed).unwrap().with_base(same).build().err().unwrap().to_string();
    assert!(e.contains("my-encoder-v1") && e.contains("centered-"), "{e}");
    // Not a dataset at all.
    let e = DatasetEncoder::open(&dir.path().join("nope")).unwrap_err().to_string();
    assert!(e.contains("nope") && e.contains("meta.json"), "{e}");
}

#[test]
fn a_fit_is_saved_once_and_a_different_one_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (rec, processed) = (dir.path().join("rec"), dir.path().join("processed"));
    recording(&rec);
    let whiten = WhiteningConfig { components: 10, eps_rel: 0.1 };
    let mut fitted = fit_encoder(pixels(), &rec, &processed, 50, Some(&whiten)).unwrap();
    // Fitted again on other frames: the saved fit is reused.
    let mut again = fit_encoder(pixels(), &rec, &processed, 7, Some(&whiten)).unwrap();
    let mut loaded = load_fit(pixels(), &processed).unwrap();
    let (frames, _) = stored_frames(&rec);
    let want = fitted.encode(&frames[..5]).unwrap();
    assert_eq!(again.encode(&frames[..5]).unwrap(), want);
    assert_eq!(loaded.encode(&frames[..5]).unwrap(), want);
    for (other, what) in [(None, "without whitening"), (Some(WhiteningConfig { components: 8, ..whiten }), "8")] {
        let e = fit_encoder(pixels(), &rec, &processed, 50, other.as_ref()).err().unwrap().to_string();
        assert!(e.contains("whitened onto 10") && e.contains(what), "{e}");
    }
    // No fit saved: the encoder as it is.
    let bare = load_fit(pixels(), dir.path()).unwrap();
    assert_eq!(bare.identity(), pixels().identity());
}

proptest! {
    /// Every weight-free encoder's spec survives JSON, and its identity alone names it again.
    #[test]
    fn weight_free_specs_round_trip_through_json_and_identity(
        strips in 1u32..8, bands in 1u32..4, hue_bins in 1u32..32, value_bins in 1u32..6, floor_line in 0u32..20,
        width in 1u32..24, height in 1u32..24, color in any::<bool>(),
    ) {
        let hist = HistogramEncoderConfig { strips, bands, hue_bins, value_bins, floor_line };
        let pixel = PixelEncoderConfig { width, height, color };
        let encoders: [Box<dyn Encoder>; 2] =
            [Box::new(HistogramEncoder::new(hist).unwrap()), Box::new(PixelEncoder::new(pixel).unwrap())];
        for (encoder, spec) in encoders.iter().zip([EncoderSpec::Histogram(hist), EncoderSpec::Pixel(pixel)]) {
            let json = encoder.spec().unwrap();
            prop_assert_eq!(EncoderSpec::from_json(&json).unwrap(), spec.clone());
            prop_assert_eq!(EncoderSpec::from_identity(&encoder.identity()), Some(spec.clone()));
            let inside = format!("centered-0123abcd-{}", encoder.identity());
            prop_assert_eq!(EncoderSpec::from_identity(&inside), Some(spec.clone()));
            let built = spec.build().unwrap();
            prop_assert_eq!((built.identity(), built.dim()), (encoder.identity(), encoder.dim()));
            prop_assert!(!spec.needs_weights() && !spec.gives_patches());
        }
    }

    /// Identities of encoders that need weights, or of no encoder, name none.
    #[test]
    fn other_identities_name_no_spec(text in "[a-z0-9x-]{0,24}") {
        if let Some(spec) = EncoderSpec::from_identity(&text) {
            let built = spec.build();
            // Whatever parses must be a weight-free encoder's own identity (or invalid values).
            if let Ok(b) = built {
                prop_assert!(text.ends_with(&b.identity()), "{} from {}", b.identity(), text);
            }
        }
        prop_assert_eq!(EncoderSpec::from_identity("dinov3-d384-l12-224x224-0123456789abcdef"), None);
    }
}

/// A DINOv3 dataset's encoder rebuilt on another device keeps the dataset's identity and its
/// embeddings (to float rounding); a weight-free spec has no device to change.
#[test]
fn a_dinov3_dataset_encodes_on_another_device_as_itself() {
    use minav_encoders::{ComputeDevice, Dinov3Options, PreprocessConfig};
    let dir = tempfile::tempdir().unwrap();
    let (rec, processed) = (dir.path().join("rec"), dir.path().join("processed"));
    recording(&rec);
    let tiny = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/dinov3/tiny");
    let options = Dinov3Options {
        preprocess: PreprocessConfig { height: 32, width: 32, ..Default::default() },
        batch_size: 16,
        device: ComputeDevice::Cpu,
    };
    let spec =
        EncoderSpec::Dinov3 { config: tiny.join("config.json"), weights: tiny.join("model.safetensors"), options };
    let base = process(&rec, &mut *spec.build().unwrap(), &processed);
    let opened = DatasetEncoder::open(&processed).unwrap().seeing(None).on_device(ComputeDevice::BurnCpu);
    assert_eq!(opened.spec().unwrap().device(), ComputeDevice::BurnCpu);
    let mut on_burn = opened.build().unwrap();
    assert_eq!(on_burn.identity(), base.meta.encoder);
    let (frames, _) = stored_frames(&rec);
    let got = on_burn.encode(&frames[..20]).unwrap();
    let gap =
        got.iter().zip(base.embeddings.slice(ndarray::s![..20, ..])).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(gap < 1e-4, "embeddings on burn-cpu differ from the dataset's by {gap}");
    let pixel = EncoderSpec::Pixel(PixelEncoderConfig { width: 6, height: 4, color: true });
    assert_eq!(pixel.clone().on_device(ComputeDevice::Wgpu), pixel);
    assert_eq!(pixel.device(), ComputeDevice::Cpu);
}
