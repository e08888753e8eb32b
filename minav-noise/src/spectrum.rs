//! The frequency-domain mathematics of coloured noise, as plain functions.
//!
//! The construction follows `colorednoise.powerlaw_psd_gaussian` (felixpatzelt/colorednoise
//! v2.2.0, Timmer & König 1995): for a sequence of n samples the real FFT has n/2 + 1 bins at
//! f_k = k/n; each bin gets the amplitude s(f_k) = f_k^(-beta/2), with every bin below the cutoff
//! f_min (at least 1/n, so always the DC bin) set to the first bin at or above it. Real and
//! imaginary parts are independent N(0, s_k^2); the DC bin (and the Nyquist bin of an even n) is
//! real with its part scaled by sqrt(2). The inverse real FFT then gives a Gaussian sequence
//! whose power spectral density goes as 1/f^beta.
//!
//! Where minav departs from the reference: the reference divides by
//! sigma = 2 sqrt(sum of the s_k^2, Nyquist halved, DC left out) / n, which leaves the per-sample
//! variance above 1 (1.07 at beta = 1, n = 1000). minav divides by the **exact** marginal standard
//! deviation ([`exact_marginal_std`]), so every sample is exactly N(0, 1) and, after the normal
//! CDF, uniform (to the 6e-8 accuracy of [`normal_cdf_fast`]). [`reference_sigma`] is kept for
//! comparison.

/// The amplitude s_k of each of the `n / 2 + 1` real-FFT bins for exponent `beta` and cutoff
/// `fmin` (raised to 1/n when smaller).
///
/// # Panics
///
/// If `n < 2`.
pub fn amplitude_scale(n: usize, beta: f64, fmin: f64) -> Vec<f64> {
    assert!(n >= 2, "a sequence needs at least 2 samples");
    let bins = n / 2 + 1;
    let fmin = fmin.max(1.0 / n as f64);
    let f: Vec<f64> = (0..bins).map(|k| k as f64 / n as f64).collect();
    // The first bin at or above the cutoff (there always is one: the last bin is 0.5 >= fmin).
    let ix = f.iter().position(|&v| v >= fmin).unwrap_or(bins - 1);
    f.iter().enumerate().map(|(k, &fk)| if k < ix { f[ix] } else { fk }).map(|fk| fk.powf(-beta / 2.0)).collect()
}

/// The exact standard deviation of every sample of the unnormalised inverse real FFT (no 1/n
/// factor) of the spectrum described in the module docs:
/// sqrt(2 s_0^2 + 4 sum_{0<k<n/2} s_k^2 + [n even] 2 s_{n/2}^2).
pub fn exact_marginal_std(scale: &[f64], n: usize) -> f64 {
    let even = n.is_multiple_of(2);
    let last = scale.len() - 1;
    let mut var = 2.0 * scale[0] * scale[0];
    for (k, &s) in scale.iter().enumerate().skip(1) {
        var += if even && k == last { 2.0 * s * s } else { 4.0 * s * s };
    }
    var.sqrt()
}

/// The reference library's normaliser sigma = 2 sqrt(sum w^2) / n, with w = s[1..] and the last
/// entry halved for even n (it is relative to the 1/n-normalised inverse FFT).
pub fn reference_sigma(scale: &[f64], n: usize) -> f64 {
    let mut w: Vec<f64> = scale[1..].to_vec();
    if n.is_multiple_of(2)
        && let Some(last) = w.last_mut()
    {
        *last /= 2.0;
    }
    2.0 * w.iter().map(|v| v * v).sum::<f64>().sqrt() / n as f64
}

/// The per-sample variance the reference library's output has: exact variance / sigma^2.
pub fn reference_marginal_variance(scale: &[f64], n: usize) -> f64 {
    let exact = exact_marginal_std(scale, n) / n as f64;
    (exact / reference_sigma(scale, n)).powi(2)
}

/// The standard normal CDF, Phi(x) = erfc(-x / sqrt 2) / 2, accurate in both tails.
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * libm::erfc(-x * std::f64::consts::FRAC_1_SQRT_2)
}

/// The standard normal CDF through a Chebyshev fit of erfc with fractional error below 1.2e-7
/// everywhere (Numerical Recipes, 3rd ed., the compact `erfcc` form), written without branches
/// or library calls so that loops over it vectorise. Its absolute error in Phi is below 6e-8,
/// under the resolution of the f32 samples it feeds; the tests check it against [`normal_cdf`]
/// on a dense grid. Used by [`normal_cdf_slice`].
#[inline(always)]
pub fn normal_cdf_fast(x: f64) -> f64 {
    let z = (x * std::f64::consts::FRAC_1_SQRT_2).abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98 + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let half_erfc = 0.5 * t * exp_nonpositive(poly);
    // Phi(x) = erfc(-x / sqrt 2) / 2 = 1 - erfc(|x| / sqrt 2) / 2 for x >= 0.
    if x >= 0.0 { 1.0 - half_erfc } else { half_erfc }
}

/// exp(p) for p <= 1 (clamped to exp(-700) below -700), relative error below 3e-10 (far below
/// the 1.2e-7 of the erfc fit it serves): Cody-Waite reduction by ln 2 and a degree-8 Taylor
/// polynomial, in 64-bit lanes without branches, calls or float-to-int conversions.
#[inline(always)]
fn exp_nonpositive(p: f64) -> f64 {
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    // Adding 1.5 * 2^52 rounds to an integer k, which then sits in the low mantissa bits.
    const ROUND: f64 = 6_755_399_441_055_744.0;
    let p = p.clamp(-700.0, 1.0);
    let shifted = p * std::f64::consts::LOG2_E + ROUND;
    let k = shifted - ROUND;
    let r = (p - k * LN2_HI) - k * LN2_LO;
    let mut e = 1.0 / 40_320.0;
    for c in [1.0 / 5040.0, 1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
        e = e * r + c;
    }
    let k_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    e * f64::from_bits(k_bits.wrapping_add(1023) << 52)
}

/// `out[i] = Phi(x[i])` ([`normal_cdf_fast`]) for a whole slice, compiled for the widest SIMD
/// the CPU offers (pulp's runtime dispatch; no fused multiply-adds are introduced, so the
/// result is the same on every x86-64 CPU).
pub fn normal_cdf_slice(x: &[f64], out: &mut [f64]) {
    /// The loop as a `WithSimd` operation: `with_simd` is inlined into pulp's target-feature
    /// function, so the loop is compiled for AVX2 (or wider) where the CPU has it.
    struct Cdf<'a> {
        x: &'a [f64],
        out: &'a mut [f64],
    }
    impl pulp::WithSimd for Cdf<'_> {
        type Output = ();
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _simd: S) {
            for (o, &v) in self.out.iter_mut().zip(self.x) {
                *o = normal_cdf_fast(v);
            }
        }
    }
    pulp::Arch::new().dispatch(Cdf { x, out });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reference implementation's exact marginal variance of its output,
    /// verified there with numpy: beta 1, n 16: 1.20; n 100: 1.11; n 1000: 1.07; beta 2, n 100:
    /// 1.31; beta 1, n 100, fmin 0.05: 1.03.
    #[test]
    fn reference_variance_matches_the_spec_table() {
        let cases = [
            (1.0, 16, 0.0, 1.20),
            (1.0, 100, 0.0, 1.11),
            (1.0, 1000, 0.0, 1.07),
            (2.0, 100, 0.0, 1.31),
            (1.0, 100, 0.05, 1.03),
        ];
        for (beta, n, fmin, want) in cases {
            let got = reference_marginal_variance(&amplitude_scale(n, beta, fmin), n);
            assert!((got - want).abs() < 0.006, "beta {beta} n {n} fmin {fmin}: {got} vs {want}");
        }
    }

    #[test]
    fn white_spectrum_is_flat_and_cutoff_flattens_low_bins() {
        assert!(amplitude_scale(64, 0.0, 0.0).iter().all(|&s| (s - 1.0).abs() < 1e-12));
        let s = amplitude_scale(100, 1.0, 0.05);
        // Bins below f = 0.05 (k < 5) take the value at k = 5.
        for k in 0..5 {
            assert_eq!(s[k], s[5]);
        }
        assert!(s[6] < s[5]);
        // fmin = 0 still flattens the DC bin to the 1/n bin.
        let s = amplitude_scale(8, 1.0, 0.0);
        assert_eq!(s[0], s[1]);
    }

    #[test]
    fn fast_exp_is_accurate() {
        for i in 0..=70_000 {
            let p = -f64::from(i) * 0.01;
            let (fast, exact) = (exp_nonpositive(p), p.exp());
            assert!((fast - exact).abs() <= 3e-10 * exact + 1e-300, "exp({p}): {fast} vs {exact}");
        }
    }

    #[test]
    fn fast_cdf_is_within_6e_8_of_the_exact_one() {
        let xs: Vec<f64> = (-400_000..=400_000)
            .map(|i| f64::from(i) * 2e-5)
            .chain([-40.0, -12.0, 12.0, 40.0, 1e300, -1e300])
            .collect();
        let mut fast = vec![0.0; xs.len()];
        normal_cdf_slice(&xs, &mut fast);
        let worst = xs.iter().zip(&fast).map(|(&x, &f)| (f - normal_cdf(x)).abs()).fold(0.0, f64::max);
        assert!(worst < 6e-8, "max abs error {worst:e}");
        assert!(fast.iter().all(|v| (0.0..=1.0).contains(v)));
    }

    #[test]
    fn normal_cdf_reference_values() {
        // Values from scipy.special.ndtr (scipy 1.17.1).
        for (x, want) in
            [(0.0, 0.5), (1.0, 0.8413447460685429), (-1.96, 0.024997895148220435), (-8.0, 6.22096057427174e-16)]
        {
            assert!((normal_cdf(x) - want).abs() <= 1e-15 + 1e-12 * want, "{x}: {} vs {want}", normal_cdf(x));
        }
    }
}
