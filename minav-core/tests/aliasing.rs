//! The alias probe on constructed cases with known counts, its errors, and invariants over
//! random datasets.

use minav_core::Error;
use minav_core::aliasing::{AliasProbeConfig, alias_probe};
use ndarray::Array2;
use proptest::prelude::*;

fn rows(n: usize, w: usize, v: Vec<f32>) -> Array2<f32> {
    Array2::from_shape_vec((n, w), v).unwrap()
}

#[test]
fn counts_near_hits_far_aliases_and_the_profile_on_a_constructed_case() {
    // Goal f0 at the origin. f1 is 0.2 m ahead and looks alike (near hit); f2 is 3 m away and
    // looks the same (a far alias); f3 is 3 m away, turned round, and looks different.
    let emb = rows(4, 2, vec![1.0, 0.0, 1.0, 0.1, 2.0, 0.0, 0.0, 1.0]);
    let poses = rows(4, 3, vec![0.0, 0.0, 0.0, 0.2, 0.0, 0.0, 3.0, 0.0, 0.0, 3.0, 0.0, 3.0]);
    let r = alias_probe(emb.view(), poses.view(), &[0], &AliasProbeConfig::default()).unwrap();
    assert_eq!((r.goals, r.frames), (1, 4));
    assert_eq!((r.near_pairs, r.near_match_rate), (1, 1.0));
    assert_eq!((r.far_pairs, r.far_match_rate), (2, 0.5));
    assert_eq!(r.aliased_goal_rate, 1.0);
    assert_eq!(r.match_precision, Some(0.5));
    // Profile: f1 in the first bin, f2 in the seventh (3 m / 0.5 m), f3 faces away: not counted.
    assert_eq!(r.profile.len(), 12);
    assert_eq!(r.profile[0].pairs, 1);
    assert!((r.profile[0].mean_similarity - 1.0 / 1.01f64.sqrt()).abs() < 1e-6, "{:?}", r.profile[0]);
    assert_eq!((r.profile[6].pairs, r.profile[6].match_rate), (1, 1.0));
    assert_eq!(r.profile.iter().map(|b| b.pairs).sum::<u64>(), 2);
    assert!(r.profile[11].to_m.is_infinite());

    // A stricter threshold drops the near hit (cos 0.995) but not the exact alias.
    let strict = AliasProbeConfig { threshold: 0.999, ..AliasProbeConfig::default() };
    let r = alias_probe(emb.view(), poses.view(), &[0], &strict).unwrap();
    assert_eq!((r.near_match_rate, r.far_match_rate, r.match_precision), (0.0, 0.5, Some(0.0)));
}

#[test]
fn distinct_places_have_no_aliases_and_nothing_matched_has_no_precision() {
    // Ten places 1.5 m apart on a line, each with its own one-hot embedding.
    let n = 10;
    let mut emb = Array2::zeros((n, n));
    let mut poses = Array2::zeros((n, 3));
    for i in 0..n {
        emb[[i, i]] = 1.0;
        poses[[i, 0]] = 1.5 * i as f32;
    }
    let all: Vec<usize> = (0..n).collect();
    let r = alias_probe(emb.view(), poses.view(), &all, &AliasProbeConfig::default()).unwrap();
    assert_eq!(r.goals, n);
    assert_eq!((r.far_match_rate, r.aliased_goal_rate), (0.0, 0.0));
    assert_eq!(r.far_pairs, (n * (n - 1)) as u64);
    assert_eq!((r.near_pairs, r.match_precision), (0, None));
    // Zero rows have no direction: they match nothing.
    let zeros = Array2::zeros((n, 4));
    let r = alias_probe(zeros.view(), poses.view(), &all, &AliasProbeConfig::default()).unwrap();
    assert_eq!((r.far_match_rate, r.match_precision), (0.0, None));
}

#[test]
fn names_bad_input() {
    let emb = rows(2, 2, vec![1.0, 0.0, 0.0, 1.0]);
    let poses = rows(2, 3, vec![0.0; 6]);
    let cfg = AliasProbeConfig::default();
    let short = rows(1, 3, vec![0.0; 3]);
    assert!(matches!(alias_probe(emb.view(), short.view(), &[0], &cfg), Err(Error::Shape { .. })));
    let narrow = rows(2, 2, vec![0.0; 4]);
    assert!(matches!(alias_probe(emb.view(), narrow.view(), &[0], &cfg), Err(Error::Shape { .. })));
    assert!(matches!(alias_probe(emb.view(), poses.view(), &[2], &cfg), Err(Error::Shape { .. })));
    assert!(matches!(alias_probe(emb.view(), poses.view(), &[], &cfg), Err(Error::InvalidConfig { .. })));
    let nan = rows(2, 2, vec![1.0, f32::NAN, 0.0, 1.0]);
    let e = alias_probe(nan.view(), poses.view(), &[0], &cfg).unwrap_err();
    assert!(matches!(&e, Error::NonFinite { index: 1, .. }), "{e}");
    assert!(e.to_string().contains("embeddings"), "{e}");
    for bad in [
        AliasProbeConfig { goals: 0, ..cfg },
        AliasProbeConfig { threshold: 1.5, ..cfg },
        AliasProbeConfig { threshold: f32::NAN, ..cfg },
        AliasProbeConfig { far_m: 0.1, ..cfg },
        AliasProbeConfig { near_rad: -1.0, ..cfg },
        AliasProbeConfig { profile_bin_m: 0.0, ..cfg },
        AliasProbeConfig { profile_bins: 0, ..cfg },
    ] {
        assert!(
            matches!(alias_probe(emb.view(), poses.view(), &[0], &bad), Err(Error::InvalidConfig { .. })),
            "{bad:?}"
        );
    }
}

fn dataset() -> impl Strategy<Value = (Array2<f32>, Array2<f32>)> {
    (3usize..40, 1usize..6).prop_flat_map(|(n, d)| {
        (
            proptest::collection::vec(-1.0f32..1.0, n * d).prop_map(move |v| rows(n, d, v)),
            proptest::collection::vec(-4.0f32..4.0, n * 3).prop_map(move |v| rows(n, 3, v)),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Rates are fractions, the profile counts every pair facing the goal once, the same seed
    /// gives the same report, and scaling an embedding (which keeps its direction) changes nothing.
    #[test]
    fn rates_are_fractions_deterministic_and_scale_free(
        (emb, poses) in dataset(), goals in 1usize..10, seed in 0u64..1000, scale in 0.1f32..10.0,
    ) {
        let n = emb.nrows();
        let cfg = AliasProbeConfig { goals, seed, threshold: 0.5, ..AliasProbeConfig::default() };
        let all: Vec<usize> = (0..n).collect();
        let r = alias_probe(emb.view(), poses.view(), &all, &cfg).unwrap();
        prop_assert_eq!(r.goals, goals.min(n));
        for v in [r.near_match_rate, r.far_match_rate, r.aliased_goal_rate, r.match_precision.unwrap_or(0.0)] {
            prop_assert!((0.0..=1.0).contains(&v), "{:?}", r);
        }
        let counted: u64 = r.profile.iter().map(|b| b.pairs).sum();
        prop_assert!(counted <= (r.goals * (n - 1)) as u64);
        prop_assert!(r.near_pairs + r.far_pairs <= (r.goals * (n - 1)) as u64);
        for b in &r.profile {
            prop_assert!(b.mean_similarity.abs() <= 1.0 + 1e-6 && (0.0..=1.0).contains(&b.match_rate), "{:?}", b);
        }
        prop_assert_eq!(&alias_probe(emb.view(), poses.view(), &all, &cfg).unwrap(), &r);
        let scaled = emb.mapv(|v| v * scale);
        let s = alias_probe(scaled.view(), poses.view(), &all, &cfg).unwrap();
        prop_assert_eq!((s.near_pairs, s.far_pairs, s.goals), (r.near_pairs, r.far_pairs, r.goals));
        prop_assert_eq!((s.near_match_rate, s.far_match_rate), (r.near_match_rate, r.far_match_rate));
        for (a, b) in s.profile.iter().zip(&r.profile) {
            prop_assert!((a.mean_similarity - b.mean_similarity).abs() < 1e-5, "{:?} {:?}", a, b);
        }
    }

    /// Every frame alike: everything near matches, everything far is an alias, and the precision
    /// is the share of frames within the near radius.
    #[test]
    fn identical_frames_alias_everywhere((_, poses) in dataset()) {
        let n = poses.nrows();
        let emb = Array2::from_elem((n, 3), 0.5f32);
        let cfg = AliasProbeConfig { goals: 1, ..AliasProbeConfig::default() };
        let r = alias_probe(emb.view(), poses.view(), &[0], &cfg).unwrap();
        let dist = |i: usize| (poses[[i, 0]] - poses[[0, 0]]).hypot(poses[[i, 1]] - poses[[0, 1]]) as f64;
        let near = (1..n).filter(|&i| dist(i) <= cfg.near_m).count();
        prop_assert_eq!(r.match_precision, Some(near as f64 / (n - 1) as f64));
        prop_assert!(r.far_pairs == 0 || r.far_match_rate == 1.0);
        prop_assert!(r.near_pairs == 0 || r.near_match_rate == 1.0);
        prop_assert_eq!(r.aliased_goal_rate, if r.far_pairs > 0 { 1.0 } else { 0.0 });
    }
}
