//! TD3+BC and GCIVL checkpoints: `model.safetensors` in PyTorch layout plus `agent.json`.
//!
//! `model.safetensors` holds every network as `nn.Sequential` state-dict keys (`actor.0.weight`
//! `[out, in]`, `actor.0.bias`, `actor.2.weight`, ...; likewise `actor_target`, `critic1`,
//! `critic2`, `critic1_target`, `critic2_target`), the normaliser (`normalizer.mean`,
//! `normalizer.std`) and Adam's moments (`optim.actor.exp_avg.0.weight`, ...), all f32. A PyTorch
//! user loads the actor with `nn.Sequential(Linear, ReLU, Linear, ReLU, Linear, Tanh)` and the
//! `actor.` keys. `agent.json` holds the config, the dimension and the step counters, so that
//! loading and continuing gives the same result as never stopping.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use minav_core::files::{write_atomic, write_json};
use minav_core::{Error, OfflineAgent, Result};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::gcivl::{Gcivl, GcivlConfig};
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
    named_tensors(agent.state().nets(), opts(agent), agent.normalizer())
}

/// Writes named f32 tensors to `dir/model.safetensors` and `meta` to `dir/agent.json`
/// (`dir` created if missing; each file written atomically).
fn write_checkpoint(dir: &Path, all: Vec<(String, Vec<f32>, Vec<usize>)>, meta: &impl Serialize) -> Result<()> {
    write_tensors(dir, all)?;
    write_json(&dir.join("agent.json"), meta)
}

/// Writes named f32 tensors to `dir/model.safetensors` atomically (`dir` created if missing).
pub(crate) fn write_tensors(dir: &Path, all: Vec<(String, Vec<f32>, Vec<usize>)>) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> =
        all.into_iter().map(|(n, v, s)| (n, v.iter().flat_map(|x| x.to_le_bytes()).collect(), s)).collect();
    let views: BTreeMap<String, TensorView<'_>> = bytes
        .iter()
        .map(|(n, b, s)| (n.clone(), TensorView::new(Dtype::F32, s.clone(), b).expect("sizes agree by construction")))
        .collect();
    let model = dir.join("model.safetensors");
    let data = safetensors::tensor::serialize(views, None)
        .map_err(|e| Error::Io { path: model.clone(), source: std::io::Error::other(e) })?;
    write_atomic(&model, &data)
}

/// The `schema` field of `dir/agent.json`.
fn read_schema(dir: &Path) -> Result<(PathBuf, Vec<u8>, String)> {
    let json_path = dir.join("agent.json");
    let text = std::fs::read(&json_path).map_err(|e| Error::io(&json_path, e))?;
    let value: serde_json::Value =
        serde_json::from_slice(&text).map_err(|reason| Error::Json { path: json_path.clone(), reason })?;
    let schema = value.get("schema").and_then(|s| s.as_str()).unwrap_or("(none)").to_owned();
    Ok((json_path, text, schema))
}

/// `dir/agent.json`, which must have schema `schema` and version [`AGENT_VERSION`].
fn read_meta<M: serde::de::DeserializeOwned>(
    dir: &Path,
    schema: &str,
    version: impl Fn(&M) -> (String, u32),
) -> Result<M> {
    let (json_path, text, found) = read_schema(dir)?;
    if found != schema {
        return Err(Error::Schema { path: json_path, found, expected: format!("{schema} v{AGENT_VERSION}") });
    }
    let meta: M = serde_json::from_slice(&text).map_err(|reason| Error::Json { path: json_path.clone(), reason })?;
    let (s, v) = version(&meta);
    if v != AGENT_VERSION {
        return Err(Error::Schema {
            path: json_path,
            found: format!("{s} v{v}"),
            expected: format!("{schema} v{AGENT_VERSION}"),
        });
    }
    Ok(meta)
}

/// Reads `dir/model.safetensors`, which must hold exactly the tensors `expected` (name, shape),
/// f32 and finite. `what` names the checkpoint kind in errors.
pub(crate) fn read_tensors(
    dir: &Path,
    expected: &[(String, Vec<f32>, Vec<usize>)],
    what: &str,
) -> Result<BTreeMap<String, Vec<f32>>> {
    let model = dir.join("model.safetensors");
    let bytes = std::fs::read(&model).map_err(|e| Error::io(&model, e))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| Error::Corrupt {
        path: model.clone(),
        offset: 0,
        reason: format!("not a readable safetensors file: {e}"),
    })?;
    let mut values: BTreeMap<String, Vec<f32>> = BTreeMap::new();
    for (name, _, shape) in expected {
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
            format!("absent (not part of a {what} checkpoint)"),
            "present",
        ));
    }
    Ok(values)
}

/// Every tensor of networks, their optimisers and a normaliser, in checkpoint naming.
pub(crate) fn named_tensors<'a>(
    nets: impl IntoIterator<Item = (&'static str, &'a Mlp)>,
    opts: impl IntoIterator<Item = (&'static str, &'a Adam, &'a Mlp)>,
    n: &Normalizer,
) -> Vec<(String, Vec<f32>, Vec<usize>)> {
    let mut out = Vec::new();
    for (prefix, net) in nets {
        for (name, v, shape) in net.named() {
            out.push((format!("{prefix}.{name}"), v.clone(), shape));
        }
    }
    for (prefix, opt, net) in opts {
        for (k, (name, _, shape)) in net.named().into_iter().enumerate() {
            out.push((format!("optim.{prefix}.exp_avg.{name}"), opt.exp_avg[k].clone(), shape.clone()));
            out.push((format!("optim.{prefix}.exp_avg_sq.{name}"), opt.exp_avg_sq[k].clone(), shape));
        }
    }
    out.push(("normalizer.mean".into(), n.mean.clone(), vec![n.dim()]));
    out.push(("normalizer.std".into(), n.std.clone(), vec![n.dim()]));
    out
}

/// Copies loaded values into networks and optimisers named as by [`named_tensors`].
pub(crate) fn restore<'a>(
    values: &BTreeMap<String, Vec<f32>>,
    nets: impl IntoIterator<Item = (&'static str, &'a mut Mlp)>,
) {
    for (prefix, net) in nets {
        let names: Vec<String> = net.named().into_iter().map(|(n, _, _)| n).collect();
        for (p, name) in net.params_mut().into_iter().zip(names) {
            *p = values[&format!("{prefix}.{name}")].clone();
        }
    }
}

fn restore_opt(values: &BTreeMap<String, Vec<f32>>, prefix: &str, opt: &mut Adam, net: &Mlp, step: u64) {
    for (k, (name, _, _)) in net.named().into_iter().enumerate() {
        opt.exp_avg[k] = values[&format!("optim.{prefix}.exp_avg.{name}")].clone();
        opt.exp_avg_sq[k] = values[&format!("optim.{prefix}.exp_avg_sq.{name}")].clone();
    }
    opt.step = step;
}

pub(crate) fn normalizer_of(values: &BTreeMap<String, Vec<f32>>) -> Normalizer {
    Normalizer { mean: values["normalizer.mean"].clone(), std: values["normalizer.std"].clone() }
}

/// An agent of dimension and width `ours` may load a checkpoint of `theirs` only if they match;
/// the error names the checkpoint and both.
pub(crate) fn check_fits(dir: &Path, ours: (usize, usize), theirs: (usize, usize)) -> Result<()> {
    if ours != theirs {
        return Err(Error::shape(
            format!("checkpoint {}", dir.display()),
            format!("d = {}, hidden = {}", ours.0, ours.1),
            format!("d = {}, hidden = {}", theirs.0, theirs.1),
        ));
    }
    Ok(())
}

/// Writes `agent` into `dir` (created if missing).
///
/// # Errors
///
/// [`Error::Io`] naming the file.
pub fn save(agent: &Td3Bc, dir: &Path) -> Result<()> {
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
    write_checkpoint(dir, tensors(agent), &meta)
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
    let meta: AgentMeta = read_meta(dir, AGENT_SCHEMA, |m: &AgentMeta| (m.schema.clone(), m.version))?;
    let mut config = meta.config;
    if let Some(t) = threads {
        config.threads = t;
    }
    let agent = Td3Bc::new(config, Normalizer::identity(meta.dim))?;
    let values = read_tensors(dir, &tensors(&agent), "TD3+BC")?;
    let mut state = agent.state().clone();
    restore(&values, state.nets_mut());
    for (prefix, opt, net, step) in [
        ("actor", &mut state.actor_opt, &state.actor, meta.adam_steps[0]),
        ("critic1", &mut state.critic1_opt, &state.critic1, meta.adam_steps[1]),
        ("critic2", &mut state.critic2_opt, &state.critic2, meta.adam_steps[2]),
    ] {
        restore_opt(&values, prefix, opt, net, step);
    }
    state.total_it = meta.total_it;
    Ok(Td3Bc::from_parts(config, normalizer_of(&values), state))
}

/// The `schema` of a GCIVL checkpoint's `agent.json`.
pub const GCIVL_SCHEMA: &str = "minav.gcivl";

/// `agent.json` of a [`Gcivl`] checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GcivlMeta {
    /// [`GCIVL_SCHEMA`].
    pub schema: String,
    /// [`AGENT_VERSION`].
    pub version: u32,
    /// The minav-rl version that wrote it.
    pub library_version: String,
    /// Embedding dimension d.
    pub dim: usize,
    /// The privileged critic's input dimension, if its values learn on other inputs than the
    /// actor's ([`Gcivl::with_privileged_critic`]; its normaliser is `critic_normalizer.*`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub critic_dim: Option<usize>,
    /// The agent's configuration.
    pub config: GcivlConfig,
    /// Updates applied.
    pub total_it: u64,
    /// Adam steps of the actor, value 1, value 2 and (DDPG+BC) the critic.
    pub adam_steps: Vec<u64>,
}

/// Writes a [`Gcivl`] agent into `dir`: `model.safetensors` with `actor.*`, `value1.*`,
/// `value2.*`, `value1_target.*`, `value2_target.*` (and `critic.*` with DDPG+BC), Adam moments
/// and the normaliser (and a privileged critic's `critic_normalizer.*`), in the same PyTorch
/// layout as TD3+BC's, and `agent.json` ([`GcivlMeta`]).
///
/// # Errors
///
/// [`Error::Io`] naming the file.
pub fn save_gcivl(agent: &Gcivl, dir: &Path) -> Result<()> {
    let s = agent.state();
    let meta = GcivlMeta {
        schema: GCIVL_SCHEMA.into(),
        version: AGENT_VERSION,
        library_version: env!("CARGO_PKG_VERSION").into(),
        dim: agent.dim(),
        critic_dim: agent.critic_normalizer().map(Normalizer::dim),
        config: *agent.config(),
        total_it: s.total_it,
        adam_steps: s.opts().iter().map(|(_, o, _)| o.step).collect(),
    };
    write_checkpoint(dir, gcivl_tensors(agent), &meta)
}

/// Every tensor of a GCIVL checkpoint.
fn gcivl_tensors(agent: &Gcivl) -> Vec<(String, Vec<f32>, Vec<usize>)> {
    let s = agent.state();
    let mut all = named_tensors(s.nets(), s.opts(), agent.normalizer());
    if let Some(n) = agent.critic_normalizer() {
        all.push((CRITIC_NORMALIZER_MEAN.into(), n.mean.clone(), vec![n.dim()]));
        all.push((CRITIC_NORMALIZER_STD.into(), n.std.clone(), vec![n.dim()]));
    }
    all
}

const CRITIC_NORMALIZER_MEAN: &str = "critic_normalizer.mean";
const CRITIC_NORMALIZER_STD: &str = "critic_normalizer.std";

/// Reads a checkpoint written by [`save_gcivl`]; errors as [`load`].
///
/// # Errors
///
/// As [`load`].
pub fn load_gcivl(dir: &Path, threads: Option<usize>) -> Result<Gcivl> {
    let meta: GcivlMeta = read_meta(dir, GCIVL_SCHEMA, |m: &GcivlMeta| (m.schema.clone(), m.version))?;
    let mut config = meta.config;
    if let Some(t) = threads {
        config.threads = t;
    }
    let fresh = match meta.critic_dim {
        None => Gcivl::new(config, Normalizer::identity(meta.dim))?,
        Some(p) => Gcivl::with_privileged_critic(config, Normalizer::identity(meta.dim), Normalizer::identity(p))?,
    };
    let s = fresh.state();
    let values = read_tensors(dir, &gcivl_tensors(&fresh), "GCIVL")?;
    let mut state = s.clone();
    if meta.adam_steps.len() != state.opts().len() {
        return Err(Error::shape(
            format!("{} adam_steps", dir.join("agent.json").display()),
            state.opts().len(),
            meta.adam_steps.len(),
        ));
    }
    restore(&values, state.nets_mut());
    for ((prefix, opt, net), step) in state.opts_mut().into_iter().zip(meta.adam_steps) {
        restore_opt(&values, prefix, opt, net, step);
    }
    state.total_it = meta.total_it;
    let critic_normalizer = meta.critic_dim.map(|_| Normalizer {
        mean: values[CRITIC_NORMALIZER_MEAN].clone(),
        std: values[CRITIC_NORMALIZER_STD].clone(),
    });
    Ok(Gcivl::from_parts(config, normalizer_of(&values), critic_normalizer, state))
}

/// Reads any checkpoint this crate writes (TD3+BC or GCIVL, told apart by `agent.json`'s
/// `schema`) as an [`OfflineAgent`].
///
/// # Errors
///
/// [`Error::Schema`] for an unknown schema; otherwise as [`load`].
pub fn load_agent(dir: &Path, threads: Option<usize>) -> Result<Box<dyn OfflineAgent>> {
    let (json_path, _, schema) = read_schema(dir)?;
    match schema.as_str() {
        AGENT_SCHEMA => Ok(Box::new(load(dir, threads)?)),
        GCIVL_SCHEMA => Ok(Box::new(load_gcivl(dir, threads)?)),
        _ => {
            Err(Error::Schema { path: json_path, found: schema, expected: format!("{AGENT_SCHEMA} or {GCIVL_SCHEMA}") })
        }
    }
}
