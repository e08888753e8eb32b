//! The parameter-free 2-D axial RoPE tables of DINOv3 (the patch grid's rotary position
//! embedding, as the reference implementation computes it).

/// `(cos, sin)` tables, each `[grid_h * grid_w, head_dim]` row-major, for a patch grid.
///
/// Token `p = row * grid_w + col` gets the patch-centre coordinates
/// `(2 (row + 0.5) / grid_h - 1, 2 (col + 0.5) / grid_w - 1)`; the angles are
/// `2 pi coord inv_freq[j]` with `inv_freq[j] = theta^(-4 j / head_dim)`, laid out as
/// `[y angles | x angles]` and tiled twice, in f32 as transformers computes them.
///
/// # Panics
/// If `head_dim` is not a positive multiple of 4.
pub fn rope_tables(grid_h: usize, grid_w: usize, head_dim: usize, theta: f64) -> (Vec<f32>, Vec<f32>) {
    assert!(head_dim > 0 && head_dim.is_multiple_of(4), "head_dim {head_dim} must be a positive multiple of 4");
    let quarter = head_dim / 4;
    let theta = theta as f32;
    let step = 4.0 / head_dim as f32;
    let inv_freq: Vec<f32> = (0..quarter).map(|j| 1.0 / theta.powf(j as f32 * step)).collect();
    let coord = |i: usize, n: usize| 2.0 * ((i as f32 + 0.5) / n as f32) - 1.0;
    let two_pi = std::f32::consts::TAU;
    let n = grid_h * grid_w;
    let (mut cos, mut sin) = (vec![0.0f32; n * head_dim], vec![0.0f32; n * head_dim]);
    for r in 0..grid_h {
        for c in 0..grid_w {
            let p = r * grid_w + c;
            let (cy, cx) = (two_pi * coord(r, grid_h), two_pi * coord(c, grid_w));
            for (j, f) in inv_freq.iter().enumerate() {
                for (axis_offset, a) in [(0, cy * f), (quarter, cx * f)] {
                    let (s, co) = f64::from(a).sin_cos();
                    for tile in [0, head_dim / 2] {
                        cos[p * head_dim + tile + axis_offset + j] = co as f32;
                        sin[p * head_dim + tile + axis_offset + j] = s as f32;
                    }
                }
            }
        }
    }
    (cos, sin)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_are_tiled_and_symmetric_about_the_centre() {
        let (cos, sin) = rope_tables(3, 4, 8, 100.0);
        assert_eq!(cos.len(), 12 * 8);
        for p in 0..12 {
            let row = &cos[p * 8..p * 8 + 8];
            assert_eq!(row[..4], row[4..]);
            // Frequency 0 is 1: the angle is 2 pi coord.
            let r = p / 4;
            let cy = 2.0 * ((r as f32 + 0.5) / 3.0) - 1.0;
            assert!((sin[p * 8] - (std::f32::consts::TAU * cy).sin()).abs() < 1e-6);
        }
        // The middle row of an odd grid has y coordinate 0.
        assert!((cos[4 * 8] - 1.0).abs() < 1e-7 && sin[4 * 8].abs() < 1e-7);
    }
}
