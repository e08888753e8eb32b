//! A run's checkpoints driven in the simulator (`minav_robots::sim`): each checkpoint's
//! evaluation on the same seeded (start, goal photo) pairs, guided along the exploration's
//! routes when asked, kept on disk under everything it depends on so that a run started again
//! does not drive it again, and written up as a report with its charts.
//!
//! Built with the `sim` feature.
//!
//! ```no_run
//! # fn main() -> minav_core::Result<()> {
//! use std::path::Path;
//!
//! use minav_rl::sim::Evaluation;
//! use minav_robots::sim::eval::{EvalConfig, sample_pairs};
//! use minav_robots::sim::{SimConfig, SimRobot};
//!
//! let world = SimConfig::default();
//! let config = EvalConfig::default();
//! let pairs = sample_pairs(&SimRobot::new(world.clone())?, &config)?;
//! let arrival = minav_core::SimilarityArrival { delta_done: config.navigate.reward.delta_done };
//! // Each thread's encoder: the dataset's own, rebuilt from its directory.
//! let encoder = || minav_encoders::DatasetEncoder::open(Path::new("processed"))?.build();
//! let evaluation =
//!     Evaluation { world: &world, pairs: &pairs, config: &config, arrival: &arrival, routes: None, encoder: &encoder, threads: 0 };
//! // The checkpoints `select` ranked, best first.
//! let ranking: minav_rl::Ranking = minav_core::files::read_json(Path::new("run/ranking.json"))?;
//! let all = evaluation.run_ranking(&ranking, None, &|_, _| {})?;
//! println!("FQE's choice succeeds in {:.1}% of episodes", 100.0 * all.checkpoints[0].summary.success_rate);
//! # Ok(())
//! # }
//! ```

use std::path::Path;
use std::sync::Arc;

use minav_core::waypoints::{Guided, RouteMap};
use minav_core::{ArrivalTest, Encoder, Error, OfflineAgent, Result, RgbImage};
use minav_robots::sim::SimRobot;
use minav_robots::sim::eval::{
    DISTANCE_BAND_M, EpisodeReport, EvalConfig, EvalPair, EvalSummary, EvalWorker, by_distance, evaluate_parallel,
    render_map, report_markdown,
};
use serde::{Deserialize, Serialize};

use crate::fqe::{Ranked, Ranking};
use crate::plot::{LineChart, LineStyle, Series, render_lines, write_png};

/// `agent`, guided along the waypoints of `routes` when there are any ([`Guided`]).
pub fn guided(agent: Box<dyn OfflineAgent>, routes: Option<&Arc<RouteMap>>) -> Box<dyn OfflineAgent> {
    match routes {
        Some(map) => Box::new(Guided::new(agent, Arc::clone(map))),
        None => agent,
    }
}

/// Everything a checkpoint's evaluation drives besides the checkpoint: the world, the pairs,
/// the navigation and safety settings, the arrival test, the routes to guide along, and how to
/// build each evaluation thread's encoder (the dataset's own, seeing live images as the
/// evaluation's [`live_images`](EvalConfig::live_images) says).
pub struct Evaluation<'a> {
    /// The simulated world driven in.
    pub world: &'a minav_robots::sim::SimConfig,
    /// The (start, goal) pairs ([`sample_pairs`](minav_robots::sim::eval::sample_pairs)).
    pub pairs: &'a [EvalPair],
    /// Navigation, safety and episode settings.
    pub config: &'a EvalConfig,
    /// Declares arrival.
    pub arrival: &'a (dyn ArrivalTest + Sync),
    /// The exploration's routes ([`minav_core::localize::store::route_map`]): every policy is
    /// guided along them when given.
    pub routes: Option<Arc<RouteMap>>,
    /// Builds one evaluation thread's encoder.
    pub encoder: &'a (dyn Fn() -> Result<Box<dyn Encoder>> + Sync),
    /// Episodes driven at once (0: one per core); the episodes are the same at any count.
    pub threads: usize,
}

/// One checkpoint's evaluation within a ranking.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckpointResult {
    /// The checkpoint, as FQE ranked it.
    pub ranked: Ranked,
    /// What its episodes measured.
    pub summary: EvalSummary,
}

/// Every checkpoint of a ranking evaluated on the same pairs ([`Evaluation::run_ranking`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RankingEvaluation {
    /// In FQE's order, best first.
    pub checkpoints: Vec<CheckpointResult>,
    /// The episodes of FQE's choice, with their driven paths.
    pub chosen: Vec<EpisodeReport>,
    /// How many checkpoints' evaluations were read back from where they were kept.
    pub reused: usize,
}

impl RankingEvaluation {
    /// Spearman's rank correlation of FQE's scores with the success rates: how well FQE
    /// ranks; `None` when either is constant.
    ///
    /// # Errors
    ///
    /// [`minav_core::metrics::spearman`]'s (a non-finite score).
    pub fn spearman(&self) -> Result<Option<f64>> {
        let scores: Vec<f64> = self.checkpoints.iter().map(|c| c.ranked.score).collect();
        let success: Vec<f64> = self.checkpoints.iter().map(|c| c.summary.success_rate).collect();
        minav_core::metrics::spearman(&scores, &success)
    }

    /// The rows [`checkpoint_charts`] draws, in FQE's order (the choice is row 0).
    pub fn chart_rows(&self) -> Vec<CheckpointRow> {
        self.checkpoints
            .iter()
            .map(|c| CheckpointRow {
                steps: c.ranked.policy_steps,
                fqe_score: c.ranked.score,
                success_rate: c.summary.success_rate,
                false_arrival_rate: c.summary.false_arrival_rate,
            })
            .collect()
    }
}

impl Evaluation<'_> {
    /// Drives the policy in `checkpoint` from every pair, one fresh policy and encoder per
    /// thread, guided along [`routes`](Self::routes) when given; `progress(done, total)` after
    /// each episode.
    ///
    /// # Errors
    ///
    /// The checkpoint's load errors, the encoder's, and
    /// [`evaluate_parallel`]'s (a bad config, the simulator's).
    pub fn run(&self, checkpoint: &Path, progress: &(dyn Fn(usize, usize) + Sync)) -> Result<Vec<EpisodeReport>> {
        let make_worker = || -> Result<EvalWorker> {
            let agent = crate::checkpoint::load_agent(checkpoint, Some(1))?;
            Ok(((self.encoder)()?, guided(agent, self.routes.as_ref())))
        };
        evaluate_parallel(self.world, self.pairs, &make_worker, self.arrival, self.config, self.threads, progress)
    }

    /// Drives every checkpoint of `ranking` from the same pairs: FQE's choice for its
    /// episodes, all of them for FQE's rank correlation with true success. With `kept =
    /// Some((dir, key))`, each checkpoint's episodes are kept in `dir/NAME.json` under the
    /// checkpoint's content, this evaluation's world, pairs, settings and arrival test, and
    /// `key` (what only the caller knows: the encoder, how it sees live images, the content of
    /// an arrival head), and read back instead of driven while all of that is unchanged
    /// ([`kept_evaluation`]). `progress(done, total)` counts episodes over all checkpoints.
    ///
    /// # Errors
    ///
    /// [`run`](Self::run)'s, [`Error::Inconsistent`] for an empty ranking, and the kept files'
    /// write errors.
    pub fn run_ranking(
        &self,
        ranking: &Ranking,
        kept: Option<(&Path, &serde_json::Value)>,
        progress: &(dyn Fn(usize, usize) + Sync),
    ) -> Result<RankingEvaluation> {
        let n = self.pairs.len();
        let total = n * ranking.ranking.len();
        let of = kept.map(|(_, key)| {
            serde_json::json!({
                "world": self.world, "pairs": self.pairs, "eval": self.config, "arrival": self.arrival.describe(),
                "minav_version": env!("CARGO_PKG_VERSION"), "caller": key,
            })
        });
        let mut checkpoints = Vec::new();
        let mut chosen = None;
        let mut reused = 0;
        for (k, r) in ranking.ranking.iter().enumerate() {
            let drive = || self.run(&r.checkpoint, &|i, _| progress(k * n + i, total));
            let episodes = match kept.zip(of.as_ref()) {
                Some(((dir, _), of)) => {
                    let name =
                        r.checkpoint.file_name().map_or_else(|| format!("{k}"), |n| n.to_string_lossy().into_owned());
                    // The ranking holds each checkpoint's digest (computed by the fit, or checked
                    // when it was kept), so the checkpoint is not read again for its key.
                    let digest = match &r.checkpoint_sha256 {
                        Some(d) => d.clone(),
                        None => minav_core::files::sha256_of_dir(&r.checkpoint)?,
                    };
                    let key = serde_json::json!({"checkpoint": digest, "of": of});
                    let (episodes, was_kept) = kept_evaluation(&dir.join(format!("{name}.json")), &key, k == 0, drive)?;
                    reused += usize::from(was_kept);
                    episodes
                }
                None => drive()?,
            };
            progress((k + 1) * n, total);
            checkpoints.push(CheckpointResult { ranked: r.clone(), summary: EvalSummary::of(&episodes) });
            if k == 0 {
                chosen = Some(episodes);
            }
        }
        let chosen = chosen.ok_or_else(|| Error::Inconsistent {
            path: Default::default(),
            field: "ranking".into(),
            reason: "FQE ranked no checkpoints".into(),
        })?;
        Ok(RankingEvaluation { checkpoints, chosen, reused })
    }
}

/// A checkpoint's evaluation kept on disk ([`kept_evaluation`]): what it was made of, and its
/// episodes, with their driven paths or without.
#[derive(Debug, Serialize, Deserialize)]
struct KeptEvaluation {
    schema: String,
    key: serde_json::Value,
    paths: bool,
    episodes: Vec<EpisodeReport>,
}

const KEPT_EVALUATION_SCHEMA: &str = "minav.cached-evaluation";

/// The episodes `evaluate` returns, kept at `path` under `key` (everything the result depends
/// on) so that a run started again does not drive them again. A file at `path` with the same
/// key is read instead of calling `evaluate` (if `with_paths`, only one kept with its driven
/// paths); any other, or one that does not read, is replaced. Without `with_paths` the
/// episodes are kept without their paths (a few KB instead of MB), and returned without.
/// Returns the episodes and whether they were read from `path`.
///
/// # Errors
///
/// `evaluate`'s, and [`Error::Io`] if the file cannot be written.
pub fn kept_evaluation(
    path: &Path,
    key: &serde_json::Value,
    with_paths: bool,
    evaluate: impl FnOnce() -> Result<Vec<EpisodeReport>>,
) -> Result<(Vec<EpisodeReport>, bool)> {
    let kept = std::fs::read(path)
        .ok()
        .and_then(|b| serde_json::from_slice::<KeptEvaluation>(&b).ok())
        .filter(|c| c.schema == KEPT_EVALUATION_SCHEMA && c.key == *key && (c.paths || !with_paths));
    if let Some(c) = kept {
        return Ok((c.episodes, true));
    }
    let mut episodes = evaluate()?;
    if !with_paths {
        for e in &mut episodes {
            e.path = Vec::new();
        }
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let kept = KeptEvaluation { schema: KEPT_EVALUATION_SCHEMA.into(), key: key.clone(), paths: with_paths, episodes };
    minav_core::files::write_json(path, &kept)?;
    Ok((kept.episodes, false))
}

/// Writes an evaluation into `out`: `report.json` (schema, layout, success_rate,
/// false_arrival_rate, mean_time_s, stl, timeouts, by_distance (the metrics per metre of
/// shortest path, [`by_distance`]), eval, episodes, plus the keys of `extra`; its
/// `arrival_test`, if any, names the arrival test in `report.md`), `report.md` (the summary
/// and per-episode tables, then `extra_md`) and `map.png` (the layout with every driven path).
///
/// # Errors
///
/// [`Error::Io`] if a file cannot be written; [`by_distance`]'s for a non-finite distance.
pub fn write_report(
    out: &Path,
    sim: &SimRobot,
    title: &str,
    episodes: &[EpisodeReport],
    config: &EvalConfig,
    extra: serde_json::Value,
    extra_md: &str,
) -> Result<EvalSummary> {
    let summary = EvalSummary::of(episodes);
    let bands = by_distance(episodes, DISTANCE_BAND_M)?;
    // The arrival test, as the caller described it in `extra` (else the method's).
    let arrival = extra.get("arrival_test").and_then(|v| v.as_str()).map_or_else(
        || ArrivalTest::describe(&minav_core::SimilarityArrival { delta_done: config.navigate.reward.delta_done }),
        str::to_owned,
    );
    let mut report = serde_json::json!({
        "schema": "minav.report", "layout": sim.config().layout,
        "success_rate": summary.success_rate, "false_arrival_rate": summary.false_arrival_rate,
        "mean_time_s": summary.mean_time_s, "stl": summary.stl, "timeouts": summary.timeouts,
        "by_distance": bands, "eval": config, "episodes": episodes,
    });
    if let (Some(map), serde_json::Value::Object(more)) = (report.as_object_mut(), extra) {
        map.extend(more);
    }
    minav_core::files::write_json(&out.join("report.json"), &report)?;
    let md = report_markdown(title, &summary, &bands, episodes, config, &arrival) + extra_md;
    let md_path = out.join("report.md");
    std::fs::write(&md_path, md).map_err(|e| Error::io(&md_path, e))?;
    write_png(&out.join("map.png"), &render_map(sim, episodes, 40.0)?)?;
    Ok(summary)
}

/// One checkpoint's row for [`checkpoint_charts`]: its updates, FQE score, and the success
/// and false-arrival rates (fractions) its evaluation measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckpointRow {
    /// Policy updates at the checkpoint.
    pub steps: u64,
    /// FQE's score.
    pub fqe_score: f64,
    /// Success rate, 0 to 1.
    pub success_rate: f64,
    /// False-arrival rate, 0 to 1.
    pub false_arrival_rate: f64,
}

/// The size, in pixels, of the charts [`checkpoint_charts`] draws.
pub const CHART_SIZE: (u32, u32) = (800, 420);

/// Two charts of a run's checkpoints: success and false arrivals (%) against the updates with
/// FQE's choice (`chosen`, an index into `rows`) marked, and FQE's score against success (what
/// FQE's rank correlation measures). Returns the two images, in that order, [`CHART_SIZE`]
/// each.
///
/// # Errors
///
/// [`Error::Shape`] if `chosen` is not a row; the chart's own if a value is not finite (it
/// names the series).
pub fn checkpoint_charts(rows: &[CheckpointRow], chosen: usize) -> Result<[RgbImage; 2]> {
    let Some(choice) = rows.get(chosen) else {
        return Err(Error::shape("the chosen checkpoint", format!("a row of {}", rows.len()), format!("row {chosen}")));
    };
    let mut by_steps = rows.to_vec();
    by_steps.sort_by_key(|r| r.steps);
    let x: Vec<f64> = by_steps.iter().map(|r| r.steps as f64).collect();
    let percent = |f: fn(&CheckpointRow) -> f64| by_steps.iter().map(|r| 100.0 * f(r)).collect::<Vec<f64>>();
    let series = |name: &str, x: Vec<f64>, y: Vec<f64>, color, style| Series { name: name.into(), x, y, color, style };
    let (w, h) = CHART_SIZE;
    let over_steps = LineChart {
        title: "Checkpoints: success and false arrivals".into(),
        x_label: "updates".into(),
        y_label: "% of episodes".into(),
        x_range: None,
        y_range: None,
        series: vec![
            series("success", x.clone(), percent(|r| r.success_rate), [20, 90, 170], LineStyle::Solid),
            series("false arrivals", x, percent(|r| r.false_arrival_rate), [220, 60, 40], LineStyle::Dashed),
            series(
                "FQE choice",
                vec![choice.steps as f64],
                vec![100.0 * choice.success_rate],
                [0, 0, 0],
                LineStyle::Points,
            ),
        ],
    };
    let scatter = LineChart {
        title: "FQE score against success, per checkpoint".into(),
        x_label: "FQE score".into(),
        y_label: "success %".into(),
        x_range: None,
        y_range: None,
        series: vec![series(
            "checkpoint",
            rows.iter().map(|r| r.fqe_score).collect(),
            rows.iter().map(|r| 100.0 * r.success_rate).collect(),
            [20, 90, 170],
            LineStyle::Points,
        )],
    };
    Ok([render_lines(&over_steps, w, h)?, render_lines(&scatter, w, h)?])
}

#[cfg(test)]
mod tests {
    use super::*;
    use minav_core::Pose2;
    use minav_robots::sim::eval::Ending;

    #[test]
    fn checkpoint_charts_draw_two_figures_and_refuse_a_missing_choice_or_nan() {
        let row =
            |steps, fqe_score, success_rate| CheckpointRow { steps, fqe_score, success_rate, false_arrival_rate: 0.1 };
        let rows = [row(4000, 0.41, 0.05), row(2000, 0.40, 0.02), row(6000, 0.39, 0.04)];
        let [over_steps, scatter] = checkpoint_charts(&rows, 0).unwrap();
        assert_eq!((over_steps.width(), over_steps.height()), CHART_SIZE);
        assert_eq!((scatter.width(), scatter.height()), CHART_SIZE);
        // The choice is drawn: marking another checkpoint gives another image, and the scatter
        // does not depend on it.
        let [other, same] = checkpoint_charts(&rows, 2).unwrap();
        assert!(other != over_steps && same == scatter);
        let e = checkpoint_charts(&rows, 3).unwrap_err().to_string();
        assert!(e.contains("row 3") && e.contains("of 3"), "{e}");
        let e = checkpoint_charts(&[row(2000, f64::NAN, 0.1)], 0).unwrap_err().to_string();
        assert!(e.contains("checkpoint") && e.contains("NaN"), "{e}");
    }

    fn episodes(n: usize) -> Vec<EpisodeReport> {
        (0..n)
            .map(|i| EpisodeReport {
                pair: EvalPair {
                    start: Pose2::new(1.0, i as f64, 0.5),
                    goal: Pose2::new(2.0, 0.1, -0.25),
                    shortest_path_m: 1.0 + i as f64 / 3.0,
                },
                ending: if i % 2 == 0 { Ending::Success } else { Ending::Wandered },
                outcome: minav_core::metrics::EpisodeOutcome {
                    success: i % 2 == 0,
                    declared_arrival: i % 2 == 0,
                    time_s: 60.0 / (i + 1) as f64,
                    shortest_time_s: 1.0 / 3.0,
                },
                steps: 7 * i as u32,
                final_distance_m: 0.1 * i as f64,
                final_similarity: 0.8 + i as f32 / 7.0,
                path: (0..5).map(|k| Pose2::new(k as f64 / 3.0, 0.2, 0.1)).collect(),
            })
            .collect()
    }

    /// A kept evaluation is read back exactly, for the same key only; one kept without paths
    /// does not stand for one asked with them; a damaged file is driven again.
    #[test]
    fn evaluations_are_kept_under_their_key() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("evaluations/step-1.json");
        let key = serde_json::json!({"checkpoint": "aa", "eval": {"episodes": 3}});
        let calls = std::cell::Cell::new(0);
        let drive = || {
            calls.set(calls.get() + 1);
            Ok(episodes(3))
        };
        let (first, kept) = kept_evaluation(&path, &key, true, drive).unwrap();
        assert_eq!((first, kept, calls.get()), (episodes(3), false, 1));
        let (again, kept) = kept_evaluation(&path, &key, true, drive).unwrap();
        assert_eq!((again, kept, calls.get()), (episodes(3), true, 1), "floats round-trip exactly");
        // Kept with paths, it also stands for a request without.
        assert!(kept_evaluation(&path, &key, false, drive).unwrap().1);

        let other = serde_json::json!({"checkpoint": "ab", "eval": {"episodes": 3}});
        let (_, kept) = kept_evaluation(&path, &other, false, drive).unwrap();
        assert_eq!((kept, calls.get()), (false, 2));
        let (short, kept) = kept_evaluation(&path, &other, false, drive).unwrap();
        assert!(kept && short.iter().all(|e| e.path.is_empty()), "kept without paths");
        assert_eq!(short.len(), 3);
        let (full, kept) = kept_evaluation(&path, &other, true, drive).unwrap();
        assert_eq!((full, kept, calls.get()), (episodes(3), false, 3), "paths asked: driven again");

        std::fs::write(&path, b"{\"schema\": \"minav.cached-evaluation\", \"key\":").unwrap();
        let (_, kept) = kept_evaluation(&path, &other, true, drive).unwrap();
        assert_eq!((kept, calls.get()), (false, 4));
        // The evaluation's error is passed on, and nothing is kept.
        let failing = dir.path().join("failing.json");
        let err = kept_evaluation(&failing, &key, true, || Err(Error::Robot("simulator gone".into()))).unwrap_err();
        assert!(err.to_string().contains("simulator gone") && !failing.exists());
    }

    #[test]
    fn an_evaluation_report_holds_the_summary_the_bands_and_the_extra_keys() {
        use minav_robots::sim::eval::sample_pairs;
        let sim = SimRobot::new(minav_robots::sim::SimConfig::default()).unwrap();
        let config = EvalConfig { episodes: 6, ..EvalConfig::default() };
        let episodes: Vec<EpisodeReport> = sample_pairs(&sim, &config)
            .unwrap()
            .into_iter()
            .enumerate()
            .map(|(i, pair)| {
                let success = i % 2 == 0;
                EpisodeReport {
                    pair,
                    ending: if success { Ending::Success } else { Ending::FalseArrival },
                    outcome: minav_core::metrics::EpisodeOutcome {
                        success,
                        declared_arrival: true,
                        time_s: 10.0,
                        shortest_time_s: 5.0,
                    },
                    steps: 50,
                    final_distance_m: if success { 0.2 } else { 0.9 },
                    final_similarity: 0.9,
                    path: vec![pair.start, pair.goal],
                }
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let extra = serde_json::json!({ "fqe_spearman": 0.5 });
        let summary = write_report(dir.path(), &sim, "t", &episodes, &config, extra, "\nmore\n").unwrap();
        assert!((summary.success_rate - 0.5).abs() < 1e-12);
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).unwrap()).unwrap();
        for key in ["success_rate", "false_arrival_rate", "mean_time_s", "stl", "timeouts", "by_distance", "episodes"] {
            assert!(report.get(key).is_some(), "report.json lacks {key}");
        }
        assert_eq!(report["fqe_spearman"], 0.5);
        let bands = report["by_distance"].as_array().unwrap();
        let counted: u64 = bands.iter().map(|b| b["summary"]["episodes"].as_u64().unwrap()).sum();
        assert_eq!(counted, 6);
        let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
        assert!(md.contains("| shortest path (m) | episodes |") && md.ends_with("\nmore\n"), "{md}");
        assert!(dir.path().join("map.png").exists());
    }
}
