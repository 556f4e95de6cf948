//! Everything that draws: a rasterizer over RGB and bit-mask canvases, a bitmap font,
//! colour maps, overlays of attention and masks on frames, and line plots. The scene
//! generator, the training curves and the explanation figures all draw with it.

pub mod canvas;
pub mod colormap;
pub mod font;
pub mod plot;

pub use canvas::{Canvas, MaskCanvas};
