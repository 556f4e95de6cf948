//! Reason masks: where in a frame each reason is grounded, and the attention targets the
//! decoder is supervised with.
//!
//! Layout (what `ria generate` writes, and what a user with region labels writes for
//! BDD-OIA): beside the frames, `DIR/masks/<stem>.png` for the frame
//! `DIR/lastframe/data/<stem>.jpg`, an 8-bit grayscale PNG of any size (it is mapped onto
//! the frame proportionally; the frame's own size is best). Bit r of a pixel (value
//! `1 << r`) is set where reason r of the paper's six is grounded, in their canonical
//! order:
//!
//! | bit | value | reason |
//! | --- | --- | --- |
//! | 0 | 1 | obstacles on the left lane |
//! | 1 | 2 | no lane on the left |
//! | 2 | 4 | solid line on the left |
//! | 3 | 8 | obstacles on the right lane |
//! | 4 | 16 | no lane on the right |
//! | 5 | 32 | solid line on the right |
//!
//! A frame without a mask file, or a reason whose bit is set nowhere, has no mask for
//! that reason: it is left out of grounding figures and of attention supervision. With
//! the 21-reason set the same six bits mark the same six reasons (BDD-OIA's indices
//! 15–20); the other fifteen have no masks.
//!
//! Grid cells: the encoder's h × w feature map is laid over the mask proportionally,
//! cell (i, j) covering rows ⌊i·H/h⌋ … ⌊(i+1)·H/h⌋ and columns likewise; a cell's *share*
//! of a mask is the fraction of its pixels inside it ("pooled by area").

use super::reasons::{ReasonSet, SIX_IN_BDD_OIA};
use crate::error::{Error, Result};
use crate::tensor::Tensor;
use std::path::Path;

/// A frame's reason masks at their own resolution.
#[derive(Clone, Debug, PartialEq)]
pub struct ReasonMasks {
    /// [height, width], bit r for the r-th of the six reasons.
    pub bits: Vec<u8>,
    pub width: usize,
    pub height: usize,
}

/// The mask bit of reason `r` of `set`, if that reason has masks.
pub fn mask_bit(set: ReasonSet, r: usize) -> Option<usize> {
    match set {
        ReasonSet::Six => (r < 6).then_some(r),
        ReasonSet::TwentyOne => SIX_IN_BDD_OIA.iter().position(|&i| i == r),
    }
}

/// An image's pixel format as a person names it ("16-bit grayscale", "8-bit RGB").
fn color_in_words(c: image::ColorType) -> String {
    use image::ColorType::*;
    let (bits, what) = match c {
        L8 => (8, "grayscale"),
        La8 => (8, "grayscale with alpha"),
        Rgb8 => (8, "RGB"),
        Rgba8 => (8, "RGBA"),
        L16 => (16, "grayscale"),
        La16 => (16, "grayscale with alpha"),
        Rgb16 => (16, "RGB"),
        Rgba16 => (16, "RGBA"),
        Rgb32F => (32, "floating-point RGB"),
        Rgba32F => (32, "floating-point RGBA"),
        _ => return "in a pixel format of its own".into(),
    };
    format!("{bits}-bit {what}")
}

impl ReasonMasks {
    /// Reads a mask file; anything but an 8-bit grayscale PNG is refused (a 16-bit or
    /// colour image converted to gray would not keep its bits).
    pub fn load(path: &Path) -> Result<ReasonMasks> {
        let bytes = std::fs::read(path).map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
        Self::decode(&bytes, &path.display().to_string())
    }

    /// [`ReasonMasks::load`] on bytes held in memory (`name` names them in errors): what
    /// the reason-mask fuzz target drives.
    pub fn decode(bytes: &[u8], name: &str) -> Result<ReasonMasks> {
        let img = crate::data::image::decode_any(bytes, name)?;
        let image::DynamicImage::ImageLuma8(gray) = img else {
            return Err(Error::new(format!(
                "{name}: a reason mask must be an 8-bit grayscale PNG (bit r for reason r), this one is {}",
                color_in_words(img.color())
            )));
        };
        let (width, height) = (gray.width() as usize, gray.height() as usize);
        Ok(ReasonMasks { bits: gray.into_raw(), width, height })
    }

    /// Whether any pixel has `bit` set.
    pub fn has(&self, bit: usize) -> bool {
        self.bits.iter().any(|b| (b >> bit) & 1 == 1)
    }

    /// The fraction of each of the grid's cells inside the mask of `bit`, row-major [h·w].
    pub fn cell_shares(&self, bit: usize, grid_h: usize, grid_w: usize) -> Vec<f64> {
        let mut shares = vec![0.0; grid_h * grid_w];
        for gy in 0..grid_h {
            let (y0, y1) = (gy * self.height / grid_h, (gy + 1) * self.height / grid_h);
            for gx in 0..grid_w {
                let (x0, x1) = (gx * self.width / grid_w, (gx + 1) * self.width / grid_w);
                let mut inside = 0usize;
                for y in y0..y1 {
                    for x in x0..x1 {
                        inside += ((self.bits[y * self.width + x] >> bit) & 1) as usize;
                    }
                }
                shares[gy * grid_w + gx] = inside as f64 / ((y1 - y0) * (x1 - x0)).max(1) as f64;
            }
        }
        shares
    }

    /// The attention targets β of every reason of `set`: [R, h·w], each row the reason's
    /// cell shares normalized to sum to 1, or zeros where the reason has no mask.
    pub fn targets(&self, set: ReasonSet, reasons: usize, grid_h: usize, grid_w: usize) -> Vec<f32> {
        let cells = grid_h * grid_w;
        let mut out = vec![0.0f32; reasons * cells];
        for (r, row) in out.chunks_exact_mut(cells).enumerate() {
            let Some(bit) = mask_bit(set, r) else { continue };
            let shares = self.cell_shares(bit, grid_h, grid_w);
            let total: f64 = shares.iter().sum();
            if total > 0.0 {
                for (t, s) in row.iter_mut().zip(&shares) {
                    *t = (s / total) as f32;
                }
            }
        }
        out
    }
}

/// The targets [B, R, h·w] of a batch of frames (`None`: a frame without masks, zeros).
pub fn batch_targets(
    masks: &[Option<&ReasonMasks>],
    set: ReasonSet,
    reasons: usize,
    grid: (usize, usize),
) -> Tensor<f32> {
    let cells = grid.0 * grid.1;
    let mut data = Vec::with_capacity(masks.len() * reasons * cells);
    for m in masks {
        match m {
            Some(m) => data.extend(m.targets(set, reasons, grid.0, grid.1)),
            None => data.resize(data.len() + reasons * cells, 0.0),
        }
    }
    Tensor::from_vec([masks.len(), reasons, cells], data)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A mask in another pixel format is refused in words a person uses.
    #[test]
    fn a_mask_of_another_pixel_format_is_named_in_words() {
        let encode = |img: image::DynamicImage| {
            let mut bytes = std::io::Cursor::new(Vec::new());
            img.write_to(&mut bytes, image::ImageFormat::Png).unwrap();
            bytes.into_inner()
        };
        for (img, words) in [
            (image::DynamicImage::new_rgb8(4, 3), "this one is 8-bit RGB"),
            (image::DynamicImage::new_luma16(4, 3), "this one is 16-bit grayscale"),
            (image::DynamicImage::new_rgba8(4, 3), "this one is 8-bit RGBA"),
        ] {
            let err = ReasonMasks::decode(&encode(img), "m.png").unwrap_err().to_string();
            assert!(err.contains("m.png") && err.contains(words), "{err}");
        }
        assert!(ReasonMasks::decode(&encode(image::DynamicImage::new_luma8(4, 3)), "m.png").is_ok());
    }

    #[test]
    fn targets_pool_each_reason_by_area_and_sum_to_one() {
        // A 4×6 mask: bit 0 on the left two columns, bit 2 on one pixel of the top-right cell.
        let mut bits: Vec<u8> = (0..24).map(|i| if i % 6 < 2 { 1 } else { 0 }).collect();
        bits[5] |= 4;
        let m = ReasonMasks { bits, width: 6, height: 4 };
        assert_eq!(m.cell_shares(0, 2, 3), vec![1.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
        let t = m.targets(ReasonSet::Six, 6, 2, 3);
        assert_eq!(&t[0..6], &[0.5, 0.0, 0.0, 0.5, 0.0, 0.0]);
        assert!(t[6..12].iter().all(|&v| v == 0.0), "reason 1 has no mask: no target");
        assert_eq!(&t[12..18], &[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
        // The 21-reason set finds the same masks at BDD-OIA's indices 15 and 17.
        let t21 = m.targets(ReasonSet::TwentyOne, 21, 2, 3);
        assert_eq!(&t21[15 * 6..16 * 6], &t[0..6]);
        assert_eq!(&t21[17 * 6..18 * 6], &t[12..18]);
        assert!(t21[..15 * 6].iter().all(|&v| v == 0.0));
    }
}
