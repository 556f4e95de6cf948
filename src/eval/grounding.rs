//! Attention grounding on data with reason masks: does a reason's attention fall on the
//! part of the image that makes the reason true?
//!
//! The attention map of a reason is the mean of the maps of its words. Each of the
//! h × w cells covers a block of the mask image; a cell's share of a mask is the fraction
//! of its pixels inside it.
//! - mass: Σ_cells attention(cell) · share(cell), the share of the attention inside the mask;
//! - pointing: the cell with the most attention overlaps the mask (at this grid's
//!   resolution a cell is the smallest place attention can point to).

/// A reason's mask at its own resolution.
pub struct Mask<'a> {
    pub bits: &'a [u8],
    pub width: usize,
    pub height: usize,
    pub bit: usize,
}

impl Mask<'_> {
    /// The fraction of each of the grid's cells inside the mask, row-major.
    pub fn cell_shares(&self, grid_h: usize, grid_w: usize) -> Vec<f64> {
        let mut shares = vec![0.0; grid_h * grid_w];
        for gy in 0..grid_h {
            let (y0, y1) = (gy * self.height / grid_h, (gy + 1) * self.height / grid_h);
            for gx in 0..grid_w {
                let (x0, x1) = (gx * self.width / grid_w, (gx + 1) * self.width / grid_w);
                let mut inside = 0usize;
                for y in y0..y1 {
                    for x in x0..x1 {
                        inside += ((self.bits[y * self.width + x] >> self.bit) & 1) as usize;
                    }
                }
                shares[gy * grid_w + gx] = inside as f64 / ((y1 - y0) * (x1 - x0)).max(1) as f64;
            }
        }
        shares
    }
    pub fn is_empty(&self) -> bool {
        self.bits.iter().all(|b| (b >> self.bit) & 1 == 0)
    }
}

/// (mass inside the mask, whether the peak cell overlaps it) for one attention map.
pub fn ground(attention: &[f32], grid_h: usize, grid_w: usize, mask: &Mask<'_>) -> (f64, bool) {
    let shares = mask.cell_shares(grid_h, grid_w);
    let total: f64 = attention.iter().map(|&a| a as f64).sum::<f64>().max(f64::MIN_POSITIVE);
    let mass = attention.iter().zip(&shares).map(|(&a, s)| a as f64 * s).sum::<f64>() / total;
    let peak = attention.iter().enumerate().fold(0, |best, (i, &a)| if a > attention[best] { i } else { best });
    (mass, shares[peak] > 0.0)
}

/// The mean of several words' maps.
pub fn mean_map(maps: &[&[f32]]) -> Vec<f32> {
    let n = maps.len().max(1) as f32;
    let mut out = vec![0.0; maps.first().map_or(0, |m| m.len())];
    for m in maps {
        for (o, &v) in out.iter_mut().zip(*m) {
            *o += v / n;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attention_on_the_mask_is_grounded() {
        // A 4×6 mask whose left column block (x < 2) is set; a 2×3 grid: cells 0 and 3 are inside.
        let bits: Vec<u8> = (0..24).map(|i| if i % 6 < 2 { 1 } else { 0 }).collect();
        let mask = Mask { bits: &bits, width: 6, height: 4, bit: 0 };
        assert_eq!(mask.cell_shares(2, 3), vec![1.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        let on = [0.5, 0.1, 0.0, 0.3, 0.1, 0.0];
        let (mass, hit) = ground(&on, 2, 3, &mask);
        assert!((mass - 0.8).abs() < 1e-6 && hit);
        let off = [0.0, 0.6, 0.0, 0.1, 0.3, 0.0];
        let (mass, hit) = ground(&off, 2, 3, &mask);
        assert!((mass - 0.1).abs() < 1e-6 && !hit);
    }
}
