//! Encodes images with DINOv3 (or an ONNX model) and writes the embeddings as a `[N, d]` f32
//! `.npy` in input order, and optionally the patch tokens as `[N, P, d]`. Images are read one
//! batch at a time, so memory stays bounded however many are given.
//!
//! ```text
//! cargo run --release -p minav-examples --example encode -- --config config.json \
//!     --weights model.safetensors --size 224x224 --out emb.npy [--patches patches.npy] IMAGE...
//! ```

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;
use ndarray::{Array2, Array3, Axis, s};
use ndarray_npy::WriteNpyExt;

#[derive(Parser, Debug)]
#[command(about = "Encode images into DINOv3 embeddings (.npy)")]
struct Args {
    /// The DINOv3 checkpoint's config.json.
    #[arg(long, required_unless_present = "onnx")]
    config: Option<PathBuf>,
    /// The DINOv3 checkpoint's model.safetensors.
    #[arg(long, required_unless_present = "onnx")]
    weights: Option<PathBuf>,
    /// Use this ONNX model instead of a DINOv3 checkpoint.
    #[arg(long, conflicts_with_all = ["config", "weights"])]
    onnx: Option<PathBuf>,
    /// With --onnx and --patches: the output holding the tokens (e.g. last_hidden_state).
    #[arg(long)]
    onnx_patches_output: Option<String>,
    /// Model input size HxW.
    #[arg(long, default_value = "224x224")]
    size: String,
    /// Where DINOv3 runs: cpu (native), burn-cpu, wgpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    device: minav_core::ComputeDevice,
    /// Images per forward pass.
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// Output `.npy` for the `[N, d]` embeddings.
    #[arg(long)]
    out: PathBuf,
    /// Also write the `[N, P, d]` patch tokens (after the final norm) here.
    #[arg(long)]
    patches: Option<PathBuf>,
    /// PNG or JPEG images.
    #[arg(required = true)]
    images: Vec<PathBuf>,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    for p in [Some(&args.out), args.patches.as_ref()].into_iter().flatten() {
        if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty())
            && !dir.is_dir()
        {
            bail!("output directory {} does not exist", dir.display());
        }
    }
    // The same construction as the pipeline stages (`process`), from this example's flags.
    let encoder_args = minav_examples::EncoderArgs {
        encoder: Some(if args.onnx.is_some() { "onnx" } else { "dinov3" }.into()),
        dinov3_dir: None,
        dinov3_config: args.config.clone(),
        dinov3_weights: args.weights.clone(),
        onnx_model: args.onnx.clone(),
        onnx_patches_output: args.onnx_patches_output.clone(),
        size: args.size.clone(),
        device: Some(args.device),
        batch: args.batch,
        ..minav_examples::EncoderArgs::default()
    };
    let (mut encoder, _) = encoder_args.build()?;
    let n = args.images.len();
    let d = encoder.dim();
    let mut embeddings = Array2::<f32>::zeros((n, d));
    let mut patches: Option<Array3<f32>> = None;
    let mut progress = minav_examples::Progress::new("encode", n as u64);
    let batch = encoder.preferred_batch_size().max(1);
    for (k, paths) in args.images.chunks(batch).enumerate() {
        let images = paths.iter().map(|p| minav_examples::read_image(p)).collect::<Result<Vec<_>>>()?;
        let start = k * batch;
        let rows = start..start + images.len();
        if args.patches.is_some() {
            let out = encoder.encode_with_patches(&images).context("encoding")?;
            let Some(p) = out.patches else {
                bail!("encoder {} gives no patch tokens for --patches", encoder.identity())
            };
            let all = patches.get_or_insert_with(|| Array3::zeros((n, p.len_of(Axis(1)), p.len_of(Axis(2)))));
            all.slice_mut(s![rows.clone(), .., ..]).assign(&p);
            embeddings.slice_mut(s![rows, ..]).assign(&out.embeddings);
        } else {
            embeddings.slice_mut(s![rows, ..]).assign(&encoder.encode(&images).context("encoding")?);
        }
        progress.update((start + images.len()) as u64);
    }
    progress.finish();
    let write =
        |path: &PathBuf, f: &dyn Fn(std::io::BufWriter<std::fs::File>) -> Result<(), ndarray_npy::WriteNpyError>| {
            let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
            f(std::io::BufWriter::new(file)).with_context(|| format!("writing {}", path.display()))
        };
    write(&args.out, &|w| embeddings.write_npy(w))?;
    println!("wrote {}: [{n}, {d}] embeddings from {}", args.out.display(), encoder.identity());
    if let (Some(path), Some(p)) = (&args.patches, &patches) {
        write(path, &|w| p.write_npy(w))?;
        println!("wrote {}: {:?} patch tokens", path.display(), p.dim());
    }
    Ok(())
}
