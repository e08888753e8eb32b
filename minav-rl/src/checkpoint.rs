//! TD3+BC checkpoints: `model.safetensors` in PyTorch layout plus `agent.json`.
//!
//! `model.safetensors` holds every network as `nn.Sequential` state-dict keys (`actor.0.weight`
//! `[out, in]`, `actor.0.bias`, `actor.2.weight`, ...; likewise `actor_target`, `critic1`,
//! `critic2`, `critic1_target`, `critic2_target`), the normaliser (`normalizer.mean`,
//! `normalizer.std`) and Adam's moments (`optim.actor.exp_avg.0.weight`, ...), all f32. A PyTorch
//! user loads the actor with `nn.Sequential(Linear, ReLU, Linear, ReLU, Linear, Tanh)` and the
//! `actor.` keys. `agent.json` holds the config, the dimension and the step counters, so that
//! loading and continuing gives the same result as never stopping.

use std::collections::BTreeMap;
use std::path::Path;

use minav_core::{Error, Result};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::nn::{Adam, Mlp};
use crate::normalizer::Normalizer;
use crate::td3bc::{Td3Bc, Td3BcConfig};

/// The `schema` of `agent.json`.
pub const AGENT_SCHEMA: &str = "minav.td3bc";
/// The checkpoint format version.
pub const AGENT_VERSION: u32 = 1;

/// `agent.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentMeta {
    /// [`AGENT_SCHEMA`].
    pub schema: String,
    /// [`AGENT_VERSION`].
    pub version: u32,
    /// The minav-rl version that wrote it.
    pub library_version: String,
    /// Embedding dimension d.
    pub dim: usize,
    /// The agent's configuration.
    pub config: Td3BcConfig,
    /// Updates applied.
    pub total_it: u64,
    /// Adam steps of the actor, critic 1 and critic 2.
    pub adam_steps: [u64; 3],
}

fn opts(agent: &Td3Bc) -> [(&'static str, &Adam, &Mlp); 3] {
    let s = agent.state();
    [
        ("actor", &s.actor_opt, &s.actor),
        ("critic1", &s.critic1_opt, &s.critic1),
        ("critic2", &s.critic2_opt, &s.critic2),
    ]
}

/// Every tensor of the checkpoint: name, values, shape.
fn tensors(agent: &Td3Bc) -> Vec<(String, Vec<f32>, Vec<usize>)> {
    let mut out = Vec::new();
    for (prefix, net) in agent.state().nets() {
        for (name, v, shape) in net.named() {
            out.push((format!("{prefix}.{name}"), v.clone(), shape));
        }
    }
    for (prefix, opt, net) in opts(agent) {
        for (k, (name, _, shape)) in net.named().into_iter().enumerate() {
            out.push((format!("optim.{prefix}.exp_avg.{name}"), opt.exp_avg[k].clone(), shape.clone()));
            out.push((format!("optim.{prefix}.exp_avg_sq.{name}"), opt.exp_avg_sq[k].clone(), shape));
        }
    }
    let n = agent.normalizer();
    out.push(("normalizer.mean".into(), n.mean.clone(), vec![n.dim()]));
    out.push(("normalizer.std".into(), n.std.clone(), vec![n.dim()]));
    out
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let tmp = path.with_extension("tmp");
    let mut f = std::fs::File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
    f.write_all(bytes).and_then(|()| f.sync_all()).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// Writes `agent` into `dir` (created if missing).
///
/// # Errors
///
/// [`Error::Io`] naming the file.
pub fn save(agent: &Td3Bc, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let all = tensors(agent);
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> =
        all.into_iter().map(|(n, v, s)| (n, v.iter().flat_map(|x| x.to_le_bytes()).collect(), s)).collect();
    let views: BTreeMap<String, TensorView<'_>> = bytes
        .iter()
        .map(|(n, b, s)| (n.clone(), TensorView::new(Dtype::F32, s.clone(), b).expect("sizes agree by construction")))
        .collect();
    let model = dir.join("model.safetensors");
    let data = safetensors::tensor::serialize(views, None)
        .map_err(|e| Error::Io { path: model.clone(), source: std::io::Error::other(e) })?;
    write_atomic(&model, &data)?;
    let s = agent.state();
    let meta = AgentMeta {
        schema: AGENT_SCHEMA.into(),
        version: AGENT_VERSION,
        library_version: env!("CARGO_PKG_VERSION").into(),
        dim: agent.dim(),
        config: *agent.config(),
        total_it: s.total_it,
        adam_steps: [s.actor_opt.step, s.critic1_opt.step, s.critic2_opt.step],
    };
    let json_path = dir.join("agent.json");
    let mut text =
        serde_json::to_vec_pretty(&meta).map_err(|source| Error::Json { path: json_path.clone(), source })?;
    text.push(b'\n');
    write_atomic(&json_path, &text)
}

/// Reads a checkpoint written by [`save`]. `threads` overrides the saved thread count (a
/// machine setting, not part of the model).
///
/// # Errors
///
/// [`Error::Io`] for a missing file, [`Error::Json`] or [`Error::Schema`] for a bad `agent.json`,
/// [`Error::Corrupt`] for an unreadable safetensors file, and [`Error::Shape`] naming any tensor
/// that is missing, extra, of another dtype or of another shape (with both shapes).
pub fn load(dir: &Path, threads: Option<usize>) -> Result<Td3Bc> {
    let json_path = dir.join("agent.json");
    let text = std::fs::read(&json_path).map_err(|e| Error::io(&json_path, e))?;
    let meta: AgentMeta =
        serde_json::from_slice(&text).map_err(|source| Error::Json { path: json_path.clone(), source })?;
    if meta.schema != AGENT_SCHEMA || meta.version != AGENT_VERSION {
        return Err(Error::Schema {
            path: json_path,
            found: format!("{} v{}", meta.schema, meta.version),
            expected: format!("{AGENT_SCHEMA} v{AGENT_VERSION}"),
        });
    }
    let mut config = meta.config;
    if let Some(t) = threads {
        config.threads = t;
    }
    let mut agent = Td3Bc::new(config, Normalizer::identity(meta.dim))?;
    let model = dir.join("model.safetensors");
    let bytes = std::fs::read(&model).map_err(|e| Error::io(&model, e))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| Error::Corrupt {
        path: model.clone(),
        offset: 0,
        reason: format!("not a readable safetensors file: {e}"),
    })?;
    let expected = tensors(&agent);
    let mut values: BTreeMap<String, Vec<f32>> = BTreeMap::new();
    for (name, _, shape) in &expected {
        let view = st.tensor(name).map_err(|_| {
            Error::shape(format!("{} tensor `{name}`", model.display()), format!("{shape:?}"), "missing")
        })?;
        if view.dtype() != Dtype::F32 || view.shape() != shape.as_slice() {
            return Err(Error::shape(
                format!("{} tensor `{name}`", model.display()),
                format!("F32 {shape:?}"),
                format!("{:?} {:?}", view.dtype(), view.shape()),
            ));
        }
        let v: Vec<f32> = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(Error::Corrupt {
                path: model.clone(),
                offset: 0,
                reason: format!("tensor `{name}` holds a non-finite value at index {i}"),
            });
        }
        values.insert(name.clone(), v);
    }
    let known: std::collections::BTreeSet<&str> = expected.iter().map(|(n, _, _)| n.as_str()).collect();
    if let Some(extra) = st.names().into_iter().find(|n| !known.contains(n)) {
        return Err(Error::shape(
            format!("{} tensor `{extra}`", model.display()),
            "absent (not part of a TD3+BC checkpoint)",
            "present",
        ));
    }
    let normalizer = Normalizer { mean: values["normalizer.mean"].clone(), std: values["normalizer.std"].clone() };
    let mut state = agent.state().clone();
    for (prefix, net) in state.nets_mut() {
        let names: Vec<String> = net.named().into_iter().map(|(n, _, _)| n).collect();
        for (p, name) in net.params_mut().into_iter().zip(names) {
            *p = values[&format!("{prefix}.{name}")].clone();
        }
    }
    for (prefix, opt, net, step) in [
        ("actor", &mut state.actor_opt, &state.actor, meta.adam_steps[0]),
        ("critic1", &mut state.critic1_opt, &state.critic1, meta.adam_steps[1]),
        ("critic2", &mut state.critic2_opt, &state.critic2, meta.adam_steps[2]),
    ] {
        for (k, (name, _, _)) in net.named().into_iter().enumerate() {
            opt.exp_avg[k] = values[&format!("optim.{prefix}.exp_avg.{name}")].clone();
            opt.exp_avg_sq[k] = values[&format!("optim.{prefix}.exp_avg_sq.{name}")].clone();
        }
        opt.step = step;
    }
    state.total_it = meta.total_it;
    agent = Td3Bc::from_parts(config, normalizer, state);
    Ok(agent)
}
