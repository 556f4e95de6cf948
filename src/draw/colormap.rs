//! Attention over a frame: a colour ramp, a bilinear upsampling of an h × w map to the
//! frame, the blend of the two, and a mask's outline.

use image::RgbImage;

/// A blue → green → yellow → red colour ramp for values in [0, 1].
pub fn heat(v: f32) -> [f32; 3] {
    let v = v.clamp(0.0, 1.0);
    let stops = [[0.0, 0.0, 0.5], [0.0, 0.4, 1.0], [0.0, 0.9, 0.4], [1.0, 0.9, 0.0], [1.0, 0.1, 0.0]];
    let x = v * (stops.len() - 1) as f32;
    let i = (x as usize).min(stops.len() - 2);
    let t = x - i as f32;
    [0, 1, 2].map(|c| stops[i][c] * (1.0 - t) + stops[i + 1][c] * t)
}

/// The map (grid_h × grid_w, row-major) at pixel (x, y) of a w × h image, bilinear
/// between cell centres.
pub fn sample(map: &[f32], grid_h: usize, grid_w: usize, x: f32, y: f32, w: usize, h: usize) -> f32 {
    bilinear(map, grid_w, Between::of(x, w, grid_w), Between::of(y, h, grid_h))
}

/// Where pixel coordinate v of a side of n pixels falls between the centres of a side
/// of g cells: the cell below, the one above and the weight of the one above.
#[derive(Clone, Copy, Debug)]
struct Between {
    lo: usize,
    hi: usize,
    t: f32,
}

impl Between {
    fn of(v: f32, n: usize, g: usize) -> Self {
        let at = ((v + 0.5) / n as f32 * g as f32 - 0.5).clamp(0.0, (g - 1) as f32);
        let lo = at as usize; // at ≥ 0: its floor
        Between { lo, hi: (lo + 1).min(g - 1), t: at - lo as f32 }
    }
}

fn bilinear(map: &[f32], grid_w: usize, x: Between, y: Between) -> f32 {
    let at = |r: usize, c: usize| map[r * grid_w + c];
    (at(y.lo, x.lo) * (1.0 - x.t) + at(y.lo, x.hi) * x.t) * (1.0 - y.t)
        + (at(y.hi, x.lo) * (1.0 - x.t) + at(y.hi, x.hi) * x.t) * y.t
}

/// The frame blended with one attention map (scaled so its peak is 1): each pixel
/// (1 − m)·frame + m·heat(a), m = 0.55·√a, a the map there over its peak. The columns'
/// places between the cells are found once per frame, not once per pixel.
pub fn overlay(frame: &RgbImage, map: &[f32], grid_h: usize, grid_w: usize) -> RgbImage {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let peak = map.iter().cloned().fold(f32::MIN_POSITIVE, f32::max);
    let cols: Vec<Between> = (0..w).map(|x| Between::of(x as f32, w, grid_w)).collect();
    let mut out = Vec::with_capacity(3 * w * h);
    for (y, row) in frame.as_raw()[..3 * w * h].chunks_exact(3 * w.max(1)).enumerate() {
        let by = Between::of(y as f32, h, grid_h);
        for (p, &bx) in row.chunks_exact(3).zip(&cols) {
            let a = bilinear(map, grid_w, bx, by) / peak;
            let c = heat(a);
            let mix = 0.55 * a.sqrt();
            for k in 0..3 {
                out.push(super::canvas::to_byte(((p[k] as f32 / 255.0) * (1.0 - mix) + c[k] * mix).clamp(0.0, 1.0)));
            }
        }
    }
    RgbImage::from_raw(w as u32, h as u32, out).expect("w × h pixels")
}

/// Draws over `img` the outline of a mask given at its own resolution (`inside(x, y)`
/// over `mask_w` × `mask_h`, mapped proportionally): the pixels inside with a neighbour
/// outside.
pub fn outline(
    img: &mut RgbImage,
    mask_w: usize,
    mask_h: usize,
    inside: impl Fn(usize, usize) -> bool,
    color: [u8; 3],
) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let at = |x: isize, y: isize| {
        x >= 0
            && y >= 0
            && (x as usize) < w
            && (y as usize) < h
            && inside(x as usize * mask_w / w, y as usize * mask_h / h)
    };
    for y in 0..h as isize {
        for x in 0..w as isize {
            if at(x, y) && !(at(x - 1, y) && at(x + 1, y) && at(x, y - 1) && at(x, y + 1)) {
                img.put_pixel(x as u32, y as u32, image::Rgb(color));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::canvas::to_byte;
    use super::*;
    use crate::rng::Rng;

    /// The overlay pixel by pixel as its formula reads, the bilinear sample written out at
    /// each pixel and libm's rounding: the reference the row-wise overlay must match byte
    /// for byte.
    fn overlay_reference(frame: &RgbImage, map: &[f32], grid_h: usize, grid_w: usize) -> RgbImage {
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        let peak = map.iter().cloned().fold(f32::MIN_POSITIVE, f32::max);
        RgbImage::from_fn(w as u32, h as u32, |x, y| {
            let gx = ((x as f32 + 0.5) / w as f32 * grid_w as f32 - 0.5).clamp(0.0, (grid_w - 1) as f32);
            let gy = ((y as f32 + 0.5) / h as f32 * grid_h as f32 - 0.5).clamp(0.0, (grid_h - 1) as f32);
            let (x0, y0) = (gx.floor() as usize, gy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(grid_w - 1), (y0 + 1).min(grid_h - 1));
            let (tx, ty) = (gx - x0 as f32, gy - y0 as f32);
            let at = |r: usize, c: usize| map[r * grid_w + c];
            let v = (at(y0, x0) * (1.0 - tx) + at(y0, x1) * tx) * (1.0 - ty)
                + (at(y1, x0) * (1.0 - tx) + at(y1, x1) * tx) * ty;
            let a = v / peak;
            let c = heat(a);
            let p = frame.get_pixel(x, y).0;
            let mix = 0.55 * a.sqrt();
            image::Rgb([0, 1, 2].map(|k| {
                ((p[k] as f32 / 255.0) * (1.0 - mix) + c[k] * mix).clamp(0.0, 1.0).mul_add(255.0, 0.0).round() as u8
            }))
        })
    }

    #[test]
    fn the_overlay_is_its_formula_byte_for_byte() {
        let mut rng = Rng::new(5);
        for (w, h, gh, gw) in [(320, 180, 6, 10), (224, 128, 4, 7), (97, 61, 3, 5), (1, 1, 1, 1), (5, 3, 6, 10)] {
            let frame = RgbImage::from_fn(w, h, |_, _| image::Rgb([0, 1, 2].map(|_| (rng.next_f64() * 256.0) as u8)));
            let mut map: Vec<f32> = (0..gh * gw).map(|_| rng.next_f64() as f32).collect();
            map[0] = 0.0;
            assert_eq!(
                overlay(&frame, &map, gh, gw),
                overlay_reference(&frame, &map, gh, gw),
                "{w}×{h} over {gh}×{gw}"
            );
            let flat = vec![0.0; gh * gw];
            assert_eq!(overlay(&frame, &flat, gh, gw), overlay_reference(&frame, &flat, gh, gw), "a map of zeros");
        }
    }

    /// Every f32 in [0, 1] whose ·255 lies within 64 ulps of a half-way point, and a
    /// sweep of the rest: the byte is libm's rounding of the product.
    #[test]
    fn bytes_round_as_libm_does() {
        let libm = |v: f32| v.mul_add(255.0, 0.0).round() as u8;
        for k in 0..=255u32 {
            let half = (k as f32 + 0.5) / 255.0;
            let mut v = half;
            for _ in 0..64 {
                v = f32::from_bits(v.to_bits() - 1);
            }
            for _ in 0..128 {
                if (0.0..=1.0).contains(&v) {
                    assert_eq!(to_byte(v), libm(v), "{v:e}");
                }
                v = f32::from_bits(v.to_bits() + 1);
            }
        }
        for i in 0..=1_000_000u32 {
            let v = i as f32 / 1e6;
            assert_eq!(to_byte(v), libm(v), "{v:e}");
        }
        assert_eq!((to_byte(0.0), to_byte(-0.0), to_byte(1.0), to_byte(f32::NAN)), (0, 0, 255, 0));
    }
}
