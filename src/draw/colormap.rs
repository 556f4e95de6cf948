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
    let gx = ((x + 0.5) / w as f32 * grid_w as f32 - 0.5).clamp(0.0, (grid_w - 1) as f32);
    let gy = ((y + 0.5) / h as f32 * grid_h as f32 - 0.5).clamp(0.0, (grid_h - 1) as f32);
    let (x0, y0) = (gx.floor() as usize, gy.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(grid_w - 1), (y0 + 1).min(grid_h - 1));
    let (tx, ty) = (gx - x0 as f32, gy - y0 as f32);
    let at = |r: usize, c: usize| map[r * grid_w + c];
    (at(y0, x0) * (1.0 - tx) + at(y0, x1) * tx) * (1.0 - ty) + (at(y1, x0) * (1.0 - tx) + at(y1, x1) * tx) * ty
}

/// The frame blended with one attention map (scaled so its peak is 1).
pub fn overlay(frame: &RgbImage, map: &[f32], grid_h: usize, grid_w: usize) -> RgbImage {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let peak = map.iter().cloned().fold(f32::MIN_POSITIVE, f32::max);
    RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let a = sample(map, grid_h, grid_w, x as f32, y as f32, w, h) / peak;
        let c = heat(a);
        let p = frame.get_pixel(x, y).0;
        let mix = 0.55 * a.sqrt();
        image::Rgb([0, 1, 2].map(|k| {
            ((p[k] as f32 / 255.0) * (1.0 - mix) + c[k] * mix).clamp(0.0, 1.0).mul_add(255.0, 0.0).round() as u8
        }))
    })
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
