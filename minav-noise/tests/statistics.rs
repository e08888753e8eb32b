//! Statistical properties of the noise processes. Every test uses fixed seeds, so each one
//! passes or fails the same way on every run; the significance levels are stated where used.

use minav_core::NoiseProcess;
use minav_core::testing::check_noise;
use minav_noise::spectrum::normal_cdf;
use minav_noise::{
    ColoredNoise, ColoredNoiseConfig, DimRange, Marginal, NoiseKind, OrnsteinUhlenbeck, OrnsteinUhlenbeckConfig,
};
use proptest::prelude::*;
use rand::SeedableRng;

fn rng(seed: u64) -> rand::rngs::ChaCha8Rng {
    rand::rngs::ChaCha8Rng::seed_from_u64(seed)
}

/// One dimension's samples over `steps` steps, resetting every `reset_every` steps.
fn series(noise: &mut dyn NoiseProcess, seed: u64, steps: usize, dim: usize) -> Vec<f32> {
    let mut r = rng(seed);
    let mut out = vec![0f32; noise.dims()];
    noise.reset(&mut r).unwrap();
    (0..steps)
        .map(|_| {
            noise.sample(&mut r, &mut out).unwrap();
            out[dim]
        })
        .collect()
}

fn ranges() -> Vec<DimRange> {
    vec![DimRange { low: -1.0, high: 1.0 }, DimRange { low: -0.3, high: 0.7 }, DimRange { low: 2.0, high: 2.5 }]
}

#[test]
fn every_kind_passes_the_conformance_kit() {
    for kind in NoiseKind::ALL {
        for seq_len in [2, 17, 256] {
            check_noise(&mut || kind.build(ranges(), seq_len).unwrap(), 600)
                .unwrap_or_else(|v| panic!("{kind} seq_len {seq_len}: {v}"));
        }
    }
}

/// The Kolmogorov-Smirnov statistic of `samples` against the CDF `cdf`.
fn ks_statistic(mut samples: Vec<f64>, cdf: impl Fn(f64) -> f64) -> f64 {
    samples.sort_by(f64::total_cmp);
    let n = samples.len() as f64;
    samples.iter().enumerate().fold(0.0f64, |d, (i, &x)| {
        let f = cdf(x);
        d.max((f - i as f64 / n).abs()).max(((i + 1) as f64 / n - f).abs())
    })
}

/// The asymptotic KS critical value at significance `alpha`: sqrt(-ln(alpha / 2) / 2) / sqrt(n).
fn ks_critical(n: usize, alpha: f64) -> f64 {
    (-(alpha / 2.0).ln() / 2.0).sqrt() / (n as f64).sqrt()
}

/// Values at position `pos` of `sequences` independent sequences: independent and, if the
/// normalisation is exact, exactly U(low, high).
fn one_sample_per_sequence(kind: NoiseKind, seq_len: usize, sequences: usize, seed: u64) -> [Vec<f64>; 3] {
    let mut noise = kind.build(ranges(), seq_len).unwrap();
    let mut r = rng(seed);
    let mut out = [0f32; 3];
    let mut per_dim = [vec![], vec![], vec![]];
    for s in 0..sequences {
        noise.reset(&mut r).unwrap();
        for _ in 0..=s % seq_len {
            noise.sample(&mut r, &mut out).unwrap();
        }
        for (d, v) in per_dim.iter_mut().zip(out) {
            d.push(f64::from(v));
        }
    }
    per_dim
}

/// KS at significance 0.001 over 20,000 independent draws per dimension, for seq_len 16 (where
/// the reference library's normaliser leaves the variance at 1.20) and 256, for both uniform
/// kinds, on three seeds. Also shows the test has power: the reference normaliser's variance
/// (std x 1.095) fails it.
#[test]
fn uniform_marginals_pass_kolmogorov_smirnov() {
    let n = 20_000;
    let crit = ks_critical(n, 0.001);
    for kind in [NoiseKind::PinkUniform, NoiseKind::WhiteUniform] {
        for seq_len in [16, 256] {
            for seed in [1, 2, 3] {
                let draws = one_sample_per_sequence(kind, seq_len, n, seed);
                for (dim, (r, x)) in ranges().into_iter().zip(draws).enumerate() {
                    let (lo, hi) = (f64::from(r.low), f64::from(r.high));
                    let d = ks_statistic(x.clone(), |v| ((v - lo) / (hi - lo)).clamp(0.0, 1.0));
                    assert!(d < crit, "{kind} seq_len {seq_len} seed {seed} dim {dim}: D = {d:.4} >= {crit:.4}");
                }
            }
        }
    }
    // Power: the same draws, as the reference library would scale them (its per-sample std is
    // sqrt(1.20) at n = 16), are rejected.
    let [x, _, _] = one_sample_per_sequence(NoiseKind::PinkUniform, 16, n, 1);
    let inflated: Vec<f64> = x
        .iter()
        .map(|&u| {
            let z = inverse_normal_cdf((u + 1.0) / 2.0);
            normal_cdf(z * 1.20f64.sqrt()) * 2.0 - 1.0
        })
        .collect();
    let d = ks_statistic(inflated, |v| ((v + 1.0) / 2.0).clamp(0.0, 1.0));
    assert!(d > crit, "the KS test should reject variance 1.2: D = {d:.4}");
}

/// Inverse of the normal CDF by bisection (test helper).
fn inverse_normal_cdf(p: f64) -> f64 {
    let (mut lo, mut hi) = (-40.0f64, 40.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if normal_cdf(mid) < p { lo = mid } else { hi = mid }
    }
    0.5 * (lo + hi)
}

/// The mean periodogram of `reps` sequences of length n from `noise` (dimension 0).
fn mean_periodogram(noise: &mut dyn NoiseProcess, n: usize, reps: usize, seed: u64) -> Vec<f64> {
    let mut planner = realfft::RealFftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(n);
    let mut spectrum = fft.make_output_vec();
    let mut acc = vec![0.0; n / 2 + 1];
    let mut r = rng(seed);
    let mut out = vec![0f32; noise.dims()];
    for _ in 0..reps {
        noise.reset(&mut r).unwrap();
        let mut x: Vec<f64> = (0..n)
            .map(|_| {
                noise.sample(&mut r, &mut out).unwrap();
                f64::from(out[0])
            })
            .collect();
        let mean = x.iter().sum::<f64>() / n as f64;
        x.iter_mut().for_each(|v| *v -= mean);
        fft.process(&mut x, &mut spectrum).unwrap();
        for (a, c) in acc.iter_mut().zip(&spectrum) {
            *a += c.norm_sqr() / reps as f64;
        }
    }
    acc
}

/// The least-squares slope of log P against log f over bins `lo..hi`.
fn log_log_slope(p: &[f64], n: usize, lo: usize, hi: usize) -> f64 {
    let pts: Vec<(f64, f64)> = (lo..hi).map(|k| ((k as f64 / n as f64).ln(), p[k].ln())).collect();
    let m = pts.len() as f64;
    let (mx, my) = (pts.iter().map(|p| p.0).sum::<f64>() / m, pts.iter().map(|p| p.1).sum::<f64>() / m);
    let sxy: f64 = pts.iter().map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = pts.iter().map(|(x, _)| (x - mx).powi(2)).sum();
    sxy / sxx
}

/// Fitted over bins 2 to n/4 of the mean periodogram of 300 sequences of 1024 samples:
/// Gaussian marginals (unclipped) within 0.05 of -beta for beta 0, 1, 2; uniform marginals (the
/// normal CDF bends the spectrum slightly) within 0.15 for beta 0 and 1.
#[test]
fn psd_slope_is_minus_beta() {
    let n = 1024;
    let wide = vec![DimRange { low: -1000.0, high: 1000.0 }];
    for beta in [0.0, 1.0, 2.0] {
        let cfg = ColoredNoiseConfig {
            beta,
            seq_len: n,
            fmin: 0.0,
            marginal: Marginal::Gaussian { sigma: 0.001 },
            ranges: wide.clone(),
        };
        let mut noise = ColoredNoise::new(cfg).unwrap();
        let slope = log_log_slope(&mean_periodogram(&mut noise, n, 300, 4), n, 2, n / 4);
        assert!((slope + beta).abs() < 0.05, "Gaussian beta {beta}: slope {slope:.3}");
    }
    for beta in [0.0, 1.0] {
        let cfg = ColoredNoiseConfig { beta, seq_len: n, ..ColoredNoiseConfig::default() };
        let mut noise = ColoredNoise::new(cfg).unwrap();
        let slope = log_log_slope(&mean_periodogram(&mut noise, n, 300, 5), n, 2, n / 4);
        assert!((slope + beta).abs() < 0.15, "uniform beta {beta}: slope {slope:.3}");
    }
}

fn lag1_autocorrelation(x: &[f32]) -> f64 {
    let n = x.len() as f64;
    let mean = x.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
    let var: f64 = x.iter().map(|&v| (f64::from(v) - mean).powi(2)).sum();
    let cov: f64 = x.windows(2).map(|w| (f64::from(w[0]) - mean) * (f64::from(w[1]) - mean)).sum();
    cov / var
}

#[test]
fn lag1_autocorrelation_orders_white_below_pink_below_red() {
    let mut rho = vec![];
    for beta in [0.0, 1.0, 2.0] {
        let mut noise =
            ColoredNoise::new(ColoredNoiseConfig { beta, seq_len: 4096, ..ColoredNoiseConfig::default() }).unwrap();
        rho.push(lag1_autocorrelation(&series(&mut noise, 8, 4096 * 8, 0)));
    }
    assert!(rho[0].abs() < 0.02, "white lag-1 autocorrelation {:.3}", rho[0]);
    assert!(rho[1] > 0.3, "pink lag-1 autocorrelation {:.3}", rho[1]);
    assert!(rho[0] < rho[1] && rho[1] < rho[2], "{rho:?}");
    // A cutoff at Nyquist makes pink noise white.
    let mut flat =
        ColoredNoise::new(ColoredNoiseConfig { fmin: 0.5, seq_len: 4096, ..ColoredNoiseConfig::default() }).unwrap();
    assert!(lag1_autocorrelation(&series(&mut flat, 8, 4096 * 4, 0)).abs() < 0.03);
}

#[test]
fn seeds_resets_and_sequence_ends() {
    let make = || ColoredNoise::new(ColoredNoiseConfig { seq_len: 64, ..ColoredNoiseConfig::default() }).unwrap();
    let (mut a, mut b) = (make(), make());
    assert_eq!(series(&mut a, 1, 300, 0), series(&mut b, 1, 300, 0), "same seed, same samples");
    assert_ne!(series(&mut a, 1, 300, 0), series(&mut b, 2, 300, 0), "different seeds differ");

    // reset starts a fresh sequence; running past the end starts a fresh one too.
    let mut n = make();
    let mut r = rng(3);
    let mut out = [0f32; 3];
    let mut take = |n: &mut ColoredNoise, r: &mut rand::rngs::ChaCha8Rng, k: usize| -> Vec<f32> {
        (0..k)
            .map(|_| {
                n.sample(r, &mut out).unwrap();
                out[0]
            })
            .collect()
    };
    n.reset(&mut r).unwrap();
    let first = take(&mut n, &mut r, 64);
    let second = take(&mut n, &mut r, 64); // past the end: a fresh sequence
    n.reset(&mut r).unwrap();
    let third = take(&mut n, &mut r, 10);
    assert_ne!(first, second);
    assert_ne!(&first[..10], &third[..]);
    assert_ne!(&second[..10], &third[..]);
    // A process used without a reset draws its first sequence on demand.
    let mut lazy = make();
    assert!(take(&mut lazy, &mut rng(4), 100).iter().all(|v| v.abs() <= 1.0));
}

#[test]
fn bad_configs_name_the_field() {
    let base = ColoredNoiseConfig::default();
    let cases = [
        (ColoredNoiseConfig { beta: -1.0, ..base.clone() }, "beta"),
        (ColoredNoiseConfig { beta: f64::NAN, ..base.clone() }, "beta"),
        (ColoredNoiseConfig { seq_len: 1, ..base.clone() }, "seq_len"),
        (ColoredNoiseConfig { fmin: 0.6, ..base.clone() }, "fmin"),
        (ColoredNoiseConfig { marginal: Marginal::Gaussian { sigma: 0.0 }, ..base.clone() }, "sigma"),
        (ColoredNoiseConfig { ranges: vec![], ..base.clone() }, "ranges"),
        (ColoredNoiseConfig { ranges: vec![DimRange { low: 1.0, high: -1.0 }], ..base.clone() }, "ranges"),
    ];
    for (cfg, field) in cases {
        let err = ColoredNoise::new(cfg).unwrap_err().to_string();
        assert!(err.contains(field), "{err} should name {field}");
    }
    assert!(OrnsteinUhlenbeck::new(OrnsteinUhlenbeckConfig { theta: 0.0, ..Default::default() }).is_err());
    assert!(OrnsteinUhlenbeck::new(OrnsteinUhlenbeckConfig { dt: 200.0, ..Default::default() }).is_err());
    // Unknown config keys are rejected too.
    assert!(serde_json::from_str::<ColoredNoiseConfig>(r#"{"beta": 1, "colour": "pink"}"#).is_err());
    let parsed: ColoredNoiseConfig =
        serde_json::from_str(r#"{"beta": 2, "marginal": {"gaussian": {"sigma": 0.3}}}"#).unwrap();
    assert_eq!(parsed.marginal, Marginal::Gaussian { sigma: 0.3 });
    assert_eq!(parsed.seq_len, 2048);
}

#[test]
fn kinds_parse_by_name() {
    for kind in NoiseKind::ALL {
        assert_eq!(kind.as_str().parse::<NoiseKind>().unwrap(), kind);
    }
    let err = "purple".parse::<NoiseKind>().unwrap_err().to_string();
    assert!(err.contains("pink-uniform") && err.contains("purple"), "{err}");
}

/// The OU amplitude formula against 4,000 simulated paths (the sample std has a relative
/// standard error of about 1.1%; the tolerance is 5%).
#[test]
fn ou_amplitude_matches_its_documented_formula() {
    let cfg = OrnsteinUhlenbeckConfig { ranges: vec![DimRange { low: -100.0, high: 100.0 }], ..Default::default() };
    let mut ou = OrnsteinUhlenbeck::new(cfg.clone()).unwrap();
    let mut r = rng(6);
    let mut at = [vec![], vec![]];
    let mut out = [0f32];
    for _ in 0..4000 {
        ou.reset(&mut r).unwrap();
        for k in 1..=100u32 {
            ou.sample(&mut r, &mut out).unwrap();
            if k == 10 {
                at[0].push(f64::from(out[0]) / 100.0);
            }
            if k == 100 {
                at[1].push(f64::from(out[0]) / 100.0);
            }
        }
    }
    for (x, k) in at.iter().zip([10u32, 100]) {
        let std = (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt();
        let want = cfg.std_after(k);
        assert!((std / want - 1.0).abs() < 0.05, "k {k}: simulated {std:.4}, formula {want:.4}");
    }
    assert!((cfg.stationary_std() - 0.3651).abs() < 1e-3);
    assert!((cfg.std_after(1000) - 0.356).abs() < 5e-3);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]
    /// Every sample of every kind stays inside its range, for any ranges, lengths and seeds.
    #[test]
    fn samples_stay_in_range(
        kind in proptest::sample::select(NoiseKind::ALL.to_vec()),
        lows in proptest::collection::vec(-5.0f32..5.0, 1..5),
        widths in proptest::collection::vec(0.01f32..4.0, 5),
        seq_len in 2usize..300,
        seed in any::<u64>(),
    ) {
        let ranges: Vec<DimRange> = lows.iter().zip(&widths).map(|(&low, &w)| DimRange { low, high: low + w }).collect();
        let mut noise = kind.build(ranges.clone(), seq_len).unwrap();
        let mut r = rng(seed);
        let mut out = vec![0f32; ranges.len()];
        noise.reset(&mut r).unwrap();
        for _ in 0..700 {
            noise.sample(&mut r, &mut out).unwrap();
            for (v, rg) in out.iter().zip(&ranges) {
                prop_assert!(v.is_finite() && *v >= rg.low && *v <= rg.high, "{} outside {:?}", v, rg);
            }
        }
    }

    /// Beta anywhere in [0, 3] with any cutoff gives finite, in-range, seed-reproducible samples.
    #[test]
    fn any_colour_is_reproducible(beta in 0.0f64..3.0, fmin in 0.0f64..0.5, seed in any::<u64>()) {
        let cfg = ColoredNoiseConfig { beta, fmin, seq_len: 128, ..ColoredNoiseConfig::default() };
        let (mut a, mut b) = (ColoredNoise::new(cfg.clone()).unwrap(), ColoredNoise::new(cfg).unwrap());
        let x = series(&mut a, seed, 300, 1);
        prop_assert_eq!(&x, &series(&mut b, seed, 300, 1));
        prop_assert!(x.iter().all(|v| v.abs() <= 1.0));
    }
}
