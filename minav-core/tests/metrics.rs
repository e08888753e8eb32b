//! Metrics on cases with known answers.

use minav_core::metrics::{
    BinSpec, EpisodeOutcome, average_ranks, completion_time_s, false_arrival_rate, histogram_entropy, mean_time_s,
    spearman, stl, success_rate, travel,
};
use ndarray::Array2;
use proptest::prelude::*;

#[test]
fn entropy_of_uniform_single_bin_and_joint_histograms() {
    // 4 bins, one sample in each: H = ln 4, normalised 1.
    let x = Array2::from_shape_vec((4, 1), vec![0.1, 0.3, 0.6, 0.9]).unwrap();
    let r = histogram_entropy(x.view(), &[BinSpec::new(0.0, 1.0, 4).unwrap()]).unwrap();
    assert!((r.entropy_nats - 4f64.ln()).abs() < 1e-12);
    assert!((r.normalized - 1.0).abs() < 1e-12);
    assert_eq!(r.occupied_bins, 4);
    // Everything in one bin: H = 0.
    let y = Array2::from_shape_vec((3, 1), vec![0.5, 0.51, 0.52]).unwrap();
    assert_eq!(histogram_entropy(y.view(), &[BinSpec::new(0.0, 1.0, 4).unwrap()]).unwrap().entropy_nats, 0.0);
    // Joint over 2 x 2 bins, samples on the diagonal only: H = ln 2 of max ln 4, normalised 0.5.
    let z = Array2::from_shape_vec((4, 2), vec![0.1, 0.1, 0.9, 0.9, 0.2, 0.2, 0.8, 0.8]).unwrap();
    let bins = [BinSpec::new(0.0, 1.0, 2).unwrap(), BinSpec::new(0.0, 1.0, 2).unwrap()];
    let j = histogram_entropy(z.view(), &bins).unwrap();
    assert!((j.normalized - 0.5).abs() < 1e-12, "{j:?}");
    assert_eq!(j.total_bins, 4.0);
    // Out-of-range values go to the edge bins.
    assert_eq!(BinSpec::new(0.0, 1.0, 4).unwrap().bin(-5.0), 0);
    assert_eq!(BinSpec::new(0.0, 1.0, 4).unwrap().bin(7.0), 3);
    assert_eq!(BinSpec::new(0.0, 1.0, 4).unwrap().bin(1.0), 3);
}

#[test]
fn entropy_rejects_bad_input() {
    let x = Array2::from_shape_vec((2, 1), vec![0.1, f64::NAN]).unwrap();
    assert!(histogram_entropy(x.view(), &[BinSpec { low: 0.0, high: 1.0, bins: 4 }]).is_err());
    let x = Array2::from_shape_vec((2, 1), vec![0.1, 0.2]).unwrap();
    assert!(histogram_entropy(x.view(), &[]).is_err());
    assert!(histogram_entropy(x.view(), &[BinSpec { low: 1.0, high: 0.0, bins: 4 }]).is_err());
    assert!(histogram_entropy(x.view(), &[BinSpec { low: 0.0, high: 1.0, bins: 0 }]).is_err());
    assert!(BinSpec::new(0.0, f64::INFINITY, 3).is_err());
}

#[test]
fn stl_success_and_false_arrivals_on_known_cases() {
    let e = |success, declared_arrival, time_s, shortest_time_s| EpisodeOutcome {
        success,
        declared_arrival,
        time_s,
        shortest_time_s,
    };
    let eps = [
        e(true, true, 20.0, 10.0),  // S T*/max(T, T*) = 0.5
        e(true, true, 8.0, 10.0),   // faster than T* (a loose T*): capped at 1
        e(false, true, 60.0, 5.0),  // false arrival: 0
        e(false, false, 60.0, 5.0), // timeout: 0
    ];
    assert!((stl(&eps) - (0.5 + 1.0) / 4.0).abs() < 1e-12);
    assert!((success_rate(&eps) - 0.5).abs() < 1e-12);
    assert!((false_arrival_rate(&eps) - 0.25).abs() < 1e-12);
    assert!((mean_time_s(&eps) - (20.0 + 8.0 + 60.0 + 60.0) / 4.0).abs() < 1e-12);
    assert_eq!(stl(&[]), 0.0);
    assert_eq!(completion_time_s(40, true, 300, 5.0), 8.0);
    assert_eq!(completion_time_s(40, false, 300, 5.0), 60.0);
}

/// Expected values from scipy 1.17.1 (numpy 2.4.6): `scipy.stats.spearmanr(x, y).statistic`.
#[test]
fn spearman_matches_scipy() {
    let cases: [(&[f64], &[f64], f64); 4] = [
        (&[1., 2., 3., 4., 5.], &[5., 6., 7., 8., 7.], 0.8207826816681233),
        (&[1., 2., 2., 3., 4., 4., 4., 5.], &[3., 1., 2., 2., 5., 4., 6., 6.], 0.7889568540593018),
        (&[0.1, 0.4, 0.35, 0.8, 0.2, 0.9], &[10., 30., 25., 70., 40., 50.], 0.7714285714285715),
        (&[1., 2., 3.], &[3., 2., 1.], -1.0),
    ];
    for (x, y, want) in cases {
        let got = spearman(x, y).unwrap().unwrap();
        assert!((got - want).abs() < 1e-12, "{x:?} {y:?}: {got} vs scipy {want}");
    }
    assert_eq!(spearman(&[1.0], &[2.0]).unwrap(), None);
    assert_eq!(spearman(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]).unwrap(), None);
    assert!(spearman(&[1.0, 2.0], &[1.0]).is_err());
    assert!(spearman(&[1.0, f64::NAN], &[1.0, 2.0]).is_err());
    assert_eq!(average_ranks(&[10.0, 20.0, 10.0, 30.0]), vec![1.5, 3.0, 1.5, 4.0]);
}

proptest! {
    /// Spearman is invariant under strictly increasing transforms and flips sign under negation.
    #[test]
    fn spearman_is_rank_based(pairs in proptest::collection::vec((-100.0f64..100.0, -100.0f64..100.0), 3..30)) {
        let (x, y): (Vec<f64>, Vec<f64>) = pairs.into_iter().unzip();
        if let Some(r) = spearman(&x, &y).unwrap() {
            prop_assert!((-1.0..=1.0).contains(&r));
            let x3: Vec<f64> = x.iter().map(|v| v.powi(3) + 2.0 * v).collect();
            prop_assert!((spearman(&x3, &y).unwrap().unwrap() - r).abs() < 1e-9);
            let neg: Vec<f64> = y.iter().map(|v| -v).collect();
            prop_assert!((spearman(&x, &neg).unwrap().unwrap() + r).abs() < 1e-9);
        }
        prop_assert!((spearman(&x, &x).unwrap().unwrap_or(1.0) - 1.0).abs() < 1e-12);
    }

    /// Normalised entropy always lies in [0, 1], within the sample limit, and counts every sample.
    #[test]
    fn entropy_is_normalised(rows in proptest::collection::vec((-2.0f64..2.0, -2.0f64..2.0), 1..200), b1 in 1usize..12, b2 in 1usize..12) {
        let n = rows.len();
        let flat: Vec<f64> = rows.into_iter().flat_map(|(a, b)| [a, b]).collect();
        let x = Array2::from_shape_vec((n, 2), flat).unwrap();
        let r = histogram_entropy(x.view(), &[BinSpec::new(-1.0, 1.0, b1).unwrap(), BinSpec::new(-1.0, 1.0, b2).unwrap()]).unwrap();
        prop_assert!((0.0..=1.0 + 1e-12).contains(&r.normalized));
        prop_assert!(r.entropy_nats <= (n as f64).ln() + 1e-9);
        prop_assert_eq!(r.samples, n as u64);
        // No histogram of n samples exceeds what n samples can reach.
        prop_assert!(r.normalized <= r.sample_limit() + 1e-12);
        prop_assert!((0.0..=1.0).contains(&r.sample_limit()));
    }
}

#[test]
fn the_sample_limit_is_reached_when_every_sample_has_a_bin_of_its_own() {
    // 10 samples in 10 distinct bins of 1,000: H = ln 10, and ln 10 / ln 1000 = 1/3 is the most
    // 10 samples can give.
    let x = Array2::from_shape_fn((10, 1), |(i, _)| i as f64 * 100.0 + 0.5);
    let r = histogram_entropy(x.view(), &[BinSpec::new(0.0, 1000.0, 1000).unwrap()]).unwrap();
    assert!((r.sample_limit() - 1.0 / 3.0).abs() < 1e-12);
    assert!((r.normalized - r.sample_limit()).abs() < 1e-12);
    // Half of them repeated: below the limit.
    let y = Array2::from_shape_fn((10, 1), |(i, _)| (i / 2) as f64 * 100.0 + 0.5);
    let r = histogram_entropy(y.view(), &[BinSpec::new(0.0, 1000.0, 1000).unwrap()]).unwrap();
    assert!(r.normalized < r.sample_limit() - 0.05);
    // More samples than bins: the limit is 1; one bin: 0.
    let z = Array2::from_shape_fn((40, 1), |(i, _)| (i % 4) as f64 / 4.0 + 0.1);
    let r = histogram_entropy(z.view(), &[BinSpec::new(0.0, 1.0, 4).unwrap()]).unwrap();
    assert_eq!(r.sample_limit(), 1.0);
    let r = histogram_entropy(z.view(), &[BinSpec::new(0.0, 1.0, 1).unwrap()]).unwrap();
    assert_eq!((r.normalized, r.sample_limit()), (0.0, 0.0));
}

#[test]
fn the_same_samples_give_the_same_entropy_bits() {
    // Many occupied bins, so a sum in hash-map order would differ from call to call.
    let samples = ndarray::Array2::from_shape_fn((5000, 2), |(i, j)| ((i * 7919 + j * 104_729) % 1000) as f64 / 1000.0);
    let bins = [BinSpec::new(0.0, 1.0, 60).unwrap(), BinSpec::new(0.0, 1.0, 60).unwrap()];
    let first = histogram_entropy(samples.view(), &bins).unwrap().entropy_nats.to_bits();
    for _ in 0..20 {
        assert_eq!(histogram_entropy(samples.view(), &bins).unwrap().entropy_nats.to_bits(), first);
    }
}

/// A straight drive at 0.2 m/s, 5 records a second: 10 s (50 records) apart is 2 m.
#[test]
fn travel_of_a_straight_drive_and_of_a_back_and_forth_one() {
    let straight: Vec<[f64; 2]> = (0..200).map(|i| [0.04 * f64::from(i), 1.0]).collect();
    let t: Vec<f64> = (0..200).map(|i| 0.2 * f64::from(i)).collect();
    let r = travel(&straight, &t, &[0], 50).unwrap();
    assert_eq!((r.lag, r.pairs), (50, 150));
    assert!((r.median_m - 2.0).abs() < 1e-9 && (r.mean_m - 2.0).abs() < 1e-9, "{r:?}");
    assert!((r.speed_m_s - 0.2).abs() < 1e-9, "{r:?}");
    // As fast, but turning back every record: it gets nowhere.
    let zigzag: Vec<[f64; 2]> = (0..200).map(|i| [0.04 * f64::from(i % 2), 1.0]).collect();
    let z = travel(&zigzag, &t, &[0], 50).unwrap();
    assert!(z.median_m < 1e-12 && (z.speed_m_s - 0.2).abs() < 1e-9, "{z:?}");
    // No pair spans two episodes (the second starts 10 m away), nor a step the speed.
    let mut two = straight.clone();
    for p in &mut two[100..] {
        p[0] += 10.0;
    }
    let r2 = travel(&two, &t, &[0, 100], 50).unwrap();
    assert_eq!(r2.pairs, 100);
    assert!((r2.median_m - 2.0).abs() < 1e-9 && (r2.speed_m_s - 0.2).abs() < 1e-9, "{r2:?}");
    // A step with no elapsed time (a repeated timestamp) adds neither its length nor time:
    // 198 steps of 0.04 m over 39.8 s.
    let mut repeated = t.clone();
    repeated[1] = repeated[0];
    let speed = travel(&straight, &repeated, &[0], 50).unwrap().speed_m_s;
    assert!((speed - 198.0 * 0.04 / 39.8).abs() < 1e-9, "{speed}");
}

#[test]
fn travel_refuses_what_it_cannot_measure() {
    let p = vec![[0.0, 0.0]; 10];
    let t: Vec<f64> = (0..10).map(f64::from).collect();
    let e = |r: minav_core::Result<_>| r.unwrap_err().to_string();
    assert!(e(travel(&p, &t[..9], &[0], 2)).contains("timestamps"));
    assert!(e(travel(&p, &t, &[1], 2)).contains("episode_starts"));
    assert!(e(travel(&p, &t, &[0, 5, 5], 2)).contains("episode_starts"));
    assert!(e(travel(&p, &t, &[0, 10], 2)).contains("episode_starts"));
    assert!(e(travel(&p, &t, &[0], 0)).contains("lag"));
    assert!(e(travel(&p, &t, &[0, 5], 5)).contains("no episode is longer than 5"));
    let mut bad = p.clone();
    bad[3][1] = f64::NAN;
    assert!(e(travel(&bad, &t, &[0], 2)).contains("positions"));
    assert!(travel(&p, &t, &[0, 5], 4).is_ok());
}

proptest! {
    /// The displacement over `lag` records is at most the path driven over them, so never
    /// more than the fastest step times the lag; the median lies within the displacements.
    #[test]
    fn travel_is_bounded_by_the_path(steps in proptest::collection::vec((-0.1f64..0.1, -0.1f64..0.1), 2..120), lag in 1usize..20) {
        let mut p = vec![[0.0, 0.0]];
        for (dx, dy) in &steps {
            let last = *p.last().unwrap();
            p.push([last[0] + dx, last[1] + dy]);
        }
        let t: Vec<f64> = (0..p.len()).map(|i| 0.2 * i as f64).collect();
        match travel(&p, &t, &[0], lag) {
            Ok(r) => {
                let fastest = steps.iter().map(|(dx, dy)| dx.hypot(*dy)).fold(0.0, f64::max);
                prop_assert!(r.mean_m <= fastest * lag as f64 + 1e-12 && r.median_m <= fastest * lag as f64 + 1e-12);
                prop_assert!(r.median_m >= 0.0 && r.speed_m_s <= fastest / 0.2 + 1e-9);
                prop_assert_eq!(r.pairs, p.len() - lag);
            }
            Err(_) => prop_assert!(lag >= p.len()),
        }
    }
}

/// A recording's coverage is over where the robot went: the true pose where a record carries
/// one beside drifting odometry, else the recorded pose.
#[test]
fn recording_coverage_follows_the_true_pose_where_there_is_one() {
    use minav_core::metrics::recording_coverage;
    use minav_core::recording::{EpisodeEnd, Frame, Record, RecordingMeta, RecordingWriter};
    use minav_core::{Action, Pose2, RgbImage, VelocityLimits};
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, truth: bool| {
        let path = dir.path().join(name);
        let meta = RecordingMeta::new("test", "none", 5.0, VelocityLimits::default());
        let mut w = RecordingWriter::create(&path, &meta).unwrap();
        for i in 0..100u32 {
            // Odometry that never left the corner; the truth crossed the 4 m room.
            let spread = Pose2::new(0.2 + f64::from(i % 10) * 0.4, 0.2 + f64::from(i / 10) * 0.4, 0.0);
            w.append(&Record {
                timestamp_s: f64::from(i) * 0.2,
                episode: 0,
                step: i,
                commanded: Action::ZERO,
                executed: Action::ZERO,
                pose: Some(Pose2::new(0.2, 0.2, 0.0)),
                nearest_obstacle_m: None,
                measured: None,
                frame_captured_s: None,
                true_pose: truth.then_some(spread),
                end: if i == 99 { EpisodeEnd::Truncated } else { EpisodeEnd::Continues },
                frame: Frame::Raw(RgbImage::filled(2, 2, [0, 0, 0]).unwrap()),
            })
            .unwrap();
        }
        w.finish().unwrap();
        recording_coverage(&path, (4.0, 4.0), 2.5).unwrap().state.occupied_bins
    };
    assert_eq!(write("odometry", false), 1, "all odometry in one bin");
    assert_eq!(write("truth", true), 100, "the true poses, one per bin");
}
