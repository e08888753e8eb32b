//! The first-person camera: a column ray caster over the grid with a distinct procedural texture
//! on every wall face, a shaded floor and ceiling, and optional per-frame lighting noise.

use minav_core::{Pose2, RgbImage};

use super::geometry::{Face, Grid};

/// Texels per side of a face texture.
const TEX: usize = 32;

/// splitmix64: a fast, well-mixed hash of one u64.
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn hsv(h: f64, s: f64, v: f64) -> [f64; 3] {
    let h = h.rem_euclid(1.0) * 6.0;
    let i = h.floor();
    let f = h - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match i as u8 {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

/// The texture of one face: a pattern chosen by hash, in two hash-chosen colours.
fn face_texture(hash: u64) -> Vec<u8> {
    let h = |k: u64| mix64(hash ^ k.wrapping_mul(0xA24B_AED4_963E_E407));
    let unit = |k: u64| (h(k) >> 11) as f64 / (1u64 << 53) as f64;
    let hue = unit(1);
    let a = hsv(hue, 0.45 + 0.5 * unit(2), 0.55 + 0.4 * unit(3));
    let b = hsv(hue + 0.25 + 0.5 * unit(4), 0.3 + 0.6 * unit(5), 0.25 + 0.5 * unit(6));
    let pattern = h(7) % 6;
    let freq = 2.0 + (h(8) % 5) as f64;
    let phase = unit(9);
    let mut out = vec![0u8; TEX * TEX * 3];
    for v in 0..TEX {
        for u in 0..TEX {
            let (fu, fv) = ((u as f64 + 0.5) / TEX as f64, (v as f64 + 0.5) / TEX as f64);
            let on = match pattern {
                0 => {
                    // bricks
                    let row = (fv * freq).floor();
                    let shift = if row as i64 % 2 == 0 { 0.0 } else { 0.5 };
                    let bu = (fu * freq * 0.5 + shift + phase).fract();
                    let bv = (fv * freq).fract();
                    bu < 0.08 || bv < 0.12
                }
                1 => (fu * freq + phase).fract() < 0.5,
                2 => (fv * freq + phase).fract() < 0.4,
                3 => ((fu * freq).floor() + (fv * freq).floor()) as i64 % 2 == 0,
                4 => {
                    let (cu, cv) = ((fu * freq + phase).fract() - 0.5, (fv * freq).fract() - 0.5);
                    cu * cu + cv * cv < 0.09
                }
                _ => ((fu + fv) * freq + phase).fract() < 0.5,
            };
            let c = if on { b } else { a };
            let i = (v * TEX + u) * 3;
            for k in 0..3 {
                out[i + k] = (c[k] * 255.0).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}

/// Camera intrinsics.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Image width, pixels. Default 224.
    pub width: u32,
    /// Image height, pixels. Default 224.
    pub height: u32,
    /// Horizontal field of view, degrees. Default 90.
    pub hfov_deg: f64,
    /// Camera height above the floor, metres. Default 0.5 (walls are one cell high).
    pub height_m: f64,
    /// Standard deviation of a per-frame brightness factor (1 + N(0, sigma^2)). Default 0.
    pub lighting_noise: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self { width: 224, height: 224, hfov_deg: 90.0, height_m: 0.5, lighting_noise: 0.0 }
    }
}

/// Renders first-person views of a grid.
#[derive(Debug, Clone)]
pub struct Renderer {
    config: CameraConfig,
    /// Per column: the ray's angle relative to the heading, and cos of it (fisheye correction).
    columns: Vec<(f64, f64)>,
    focal_px: f64,
    /// Texture index per (cell, face), `u32::MAX` for none.
    face_index: Vec<u32>,
    textures: Vec<Vec<u8>>,
    cols: usize,
    /// Per image row, the floor/ceiling colour.
    background: Vec<[u8; 3]>,
    /// The floor and ceiling as a whole image at gain 1, copied at the start of each frame.
    background_image: Vec<u8>,
}

impl Renderer {
    /// A renderer for `grid`, with textures from `world_seed`.
    pub fn new(grid: &Grid, config: CameraConfig, world_seed: u64) -> Self {
        let (w, h) = (config.width as usize, config.height as usize);
        let focal_px = (w as f64 / 2.0) / (config.hfov_deg.to_radians() / 2.0).tan();
        let columns = (0..w)
            .map(|i| {
                let a = ((w as f64 / 2.0 - (i as f64 + 0.5)) / focal_px).atan();
                (a, a.cos())
            })
            .collect();
        let l = grid.layout();
        let mut face_index = vec![u32::MAX; l.rows() * l.cols() * 4];
        let mut textures = Vec::new();
        for r in 0..l.rows() {
            for c in 0..l.cols() {
                if !l.is_wall(r, c) {
                    continue;
                }
                for (face, (dr, dc)) in
                    [(Face::North, (-1i64, 0i64)), (Face::East, (0, 1)), (Face::South, (1, 0)), (Face::West, (0, -1))]
                {
                    if !l.is_wall_i(r as i64 + dr, c as i64 + dc) {
                        let key = world_seed ^ mix64(((r as u64) << 40) ^ ((c as u64) << 8) ^ face as u64);
                        face_index[(r * l.cols() + c) * 4 + face as usize] = textures.len() as u32;
                        textures.push(face_texture(mix64(key)));
                    }
                }
            }
        }
        let background: Vec<[u8; 3]> = (0..h)
            .map(|y| {
                let t = (y as f64 + 0.5) / h as f64;
                if t < 0.5 {
                    let k = 1.0 - 0.5 * (t / 0.5);
                    [(170.0 + 60.0 * k) as u8, (175.0 + 55.0 * k) as u8, (185.0 + 50.0 * k) as u8]
                } else {
                    let k = (t - 0.5) / 0.5;
                    [(60.0 + 70.0 * k) as u8, (55.0 + 55.0 * k) as u8, (50.0 + 40.0 * k) as u8]
                }
            })
            .collect();
        let background_image = background.iter().flat_map(|c| c.repeat(w)).collect();
        Self { config, columns, focal_px, face_index, textures, cols: l.cols(), background, background_image }
    }

    /// The camera configuration.
    pub fn config(&self) -> &CameraConfig {
        &self.config
    }

    /// Renders the view from `pose` into `out` (resized if needed), with brightness `gain`.
    pub fn render_into(&self, grid: &Grid, pose: &Pose2, gain: f64, out: &mut RgbImage) {
        let (w, h) = (self.config.width as usize, self.config.height as usize);
        if (out.width() as usize, out.height() as usize) != (w, h) {
            *out = RgbImage::filled(w as u32, h as u32, [0, 0, 0]).expect("camera size is validated");
        }
        let gain_q = (gain.clamp(0.0, 4.0) * 256.0) as u32;
        let buf = out.as_bytes_mut();
        if gain_q == 256 {
            buf.copy_from_slice(&self.background_image);
        } else {
            for (y, c) in self.background.iter().enumerate() {
                let px = [scale(c[0], gain_q), scale(c[1], gain_q), scale(c[2], gain_q)];
                for p in buf[y * w * 3..(y + 1) * w * 3].chunks_exact_mut(3) {
                    p.copy_from_slice(&px);
                }
            }
        }
        let max_range = 1e3;
        let wall_m = grid.cell_m();
        let cam_h = self.config.height_m.min(wall_m);
        let half = h as f64 / 2.0;
        let mut column = [0u8; TEX * 3];
        for (x, &(rel, cos_rel)) in self.columns.iter().enumerate() {
            let Some(hit) = grid.raycast(pose.x, pose.y, pose.yaw + rel, max_range) else { continue };
            let tex = self.face_index[(hit.cell.0 * self.cols + hit.cell.1) * 4 + hit.face as usize];
            if tex == u32::MAX {
                continue;
            }
            let d = (hit.distance * cos_rel).max(1e-3);
            let top = half - self.focal_px * (wall_m - cam_h) / d;
            let bottom = half + self.focal_px * cam_h / d;
            let span = bottom - top;
            let (y0, y1) = (top.max(0.0).floor() as usize, (bottom.min(h as f64)).ceil().min(h as f64) as usize);
            let shade = 1.0 / (1.0 + 0.12 * hit.distance)
                * if matches!(hit.face, Face::East | Face::West) { 0.85 } else { 1.0 };
            let shade_q = (shade * gain.clamp(0.0, 4.0) * 256.0) as u32;
            // The shaded texture column this screen column shows.
            let texture = &self.textures[tex as usize];
            let tu = ((hit.u * TEX as f64) as usize).min(TEX - 1);
            for (tv, px) in column.chunks_exact_mut(3).enumerate() {
                let t = (tv * TEX + tu) * 3;
                px[0] = scale(texture[t], shade_q);
                px[1] = scale(texture[t + 1], shade_q);
                px[2] = scale(texture[t + 2], shade_q);
            }
            // Texel row in 16.16 fixed point, stepped per pixel row.
            let step = (TEX as f64 / span * 65536.0) as i64;
            let mut tv_q = ((y0 as f64 + 0.5 - top) * (TEX as f64 / span) * 65536.0) as i64;
            for y in y0..y1 {
                let tv = ((tv_q >> 16).clamp(0, TEX as i64 - 1)) as usize;
                let o = (y * w + x) * 3;
                buf[o..o + 3].copy_from_slice(&column[tv * 3..tv * 3 + 3]);
                tv_q += step;
            }
        }
    }
}

#[inline]
fn scale(v: u8, q: u32) -> u8 {
    ((u32::from(v) * q) >> 8).min(255) as u8
}
