//! Frame preprocessing: resize to the network's input with the antialiased triangle (bilinear)
//! convolution the recipe trains with (Pillow's `Image.resize(size, Image.BILINEAR)`, to 8-bit
//! pixels as Pillow does), ImageNet-normalise, and write planar CHW floats straight into the
//! input tensor. The resize is fast_image_resize's (SIMD on x86-64 and aarch64, after Pillow's
//! algorithm); its buffers and the output image are kept, so a camera stream allocates nothing
//! per frame once its size is known.

use fast_image_resize::images::{Image, ImageRef};
use fast_image_resize::{FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer};

/// Resizes interleaved RGB8 frames to the network input and normalises them.
pub struct Resampler {
    /// Per-channel `1 / (255 * std)` and `mean / std`, so normalising is one multiply-subtract.
    scale: [f32; 3],
    offset: [f32; 3],
    resizer: Resizer,
    options: ResizeOptions,
    /// The resized frame, interleaved RGB8 at the network's input size.
    resized: Image<'static>,
}

impl std::fmt::Debug for Resampler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Resampler")
            .field("out", &(self.resized.width(), self.resized.height()))
            .field("scale", &self.scale)
            .field("offset", &self.offset)
            .finish_non_exhaustive()
    }
}

impl Resampler {
    pub fn new(out_w: usize, out_h: usize, mean: [f32; 3], std: [f32; 3]) -> Self {
        Self {
            scale: std.map(|s| 1.0 / (255.0 * s)),
            offset: [mean[0] / std[0], mean[1] / std[1], mean[2] / std[2]],
            resizer: Resizer::new(),
            options: ResizeOptions::new().resize_alg(ResizeAlg::Convolution(FilterType::Bilinear)),
            resized: Image::new(out_w as u32, out_h as u32, PixelType::U8x3),
        }
    }

    /// `rgb`: interleaved RGB8, `width` x `height` (neither 0); `out`: planar [3, out_h, out_w].
    pub fn resample_into(&mut self, rgb: &[u8], width: usize, height: usize, out: &mut [f32]) {
        assert!(width > 0 && height > 0, "an empty frame ({width}x{height})");
        assert_eq!(rgb.len(), width * height * 3, "RGB8 buffer size");
        let plane = (self.resized.width() * self.resized.height()) as usize;
        assert_eq!(out.len(), 3 * plane, "output tensor size");
        let source = ImageRef::new(width as u32, height as u32, rgb, PixelType::U8x3)
            .expect("the buffer size is checked above");
        self.resizer
            .resize(&source, &mut self.resized, &self.options)
            .expect("both images are non-empty RGB8");
        let (red, rest) = out.split_at_mut(plane);
        let (green, blue) = rest.split_at_mut(plane);
        let [sr, sg, sb] = self.scale;
        let [or, og, ob] = self.offset;
        for (i, pixel) in self.resized.buffer().chunks_exact(3).enumerate() {
            red[i] = pixel[0] as f32 * sr - or;
            green[i] = pixel[1] as f32 * sg - og;
            blue[i] = pixel[2] as f32 * sb - ob;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
    const STD: [f32; 3] = [0.229, 0.224, 0.225];

    #[test]
    fn a_flat_frame_normalises_to_the_imagenet_value() {
        let mut r = Resampler::new(8, 4, MEAN, STD);
        let rgb: Vec<u8> = [200u8, 100, 50].repeat(20 * 10);
        let mut out = vec![0.0; 3 * 8 * 4];
        r.resample_into(&rgb, 20, 10, &mut out);
        for (c, v) in [200.0f32, 100.0, 50.0].iter().enumerate() {
            let expected = (v / 255.0 - MEAN[c]) / STD[c];
            assert!(out[c * 32..(c + 1) * 32]
                .iter()
                .all(|o| (o - expected).abs() < 1e-5));
        }
    }

    #[test]
    fn downscaling_by_two_averages_pixel_pairs() {
        // With an exact 2x reduction the triangle filter spans the two source pixels plus
        // quarter-weight neighbours; a left-dark/right-bright frame keeps that split.
        let (w, h) = (8, 2);
        let mut rgb = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in w / 2..w {
                rgb[(y * w + x) * 3..(y * w + x) * 3 + 3].fill(255);
            }
        }
        let mut r = Resampler::new(4, 1, [0.0; 3], [1.0 / 255.0; 3]);
        let mut out = vec![0.0; 3 * 4];
        r.resample_into(&rgb, w, h, &mut out);
        // out is in raw 0..255 units here (std = 1/255, mean 0).
        assert!(out[0] < 1e-3, "{out:?}");
        assert!(out[3] > 254.0, "{out:?}");
        assert!(out[1] > 0.0 && out[1] < 128.0 && out[2] > 127.0, "{out:?}");
    }

    #[test]
    fn upscaling_and_odd_sizes_stay_within_the_source_range() {
        let mut r = Resampler::new(7, 5, [0.0; 3], [1.0 / 255.0; 3]);
        let rgb: Vec<u8> = (0..3 * 3 * 2).map(|i| (i * 14) as u8).collect();
        let mut out = vec![0.0; 3 * 7 * 5];
        r.resample_into(&rgb, 3, 2, &mut out);
        assert!(out.iter().all(|v| (0.0..=255.0).contains(v)));
        // A second, different frame size rebuilds the tables instead of reusing stale ones.
        let rgb = vec![9u8; 3]; // a 1x1 frame
        r.resample_into(&rgb, 1, 1, &mut out);
        assert!(out.iter().all(|v| (v - 9.0).abs() < 1e-3));
    }

    /// The frame tests/fixtures/pil-resize/make.py resizes with Pillow.
    fn pil_source() -> (Vec<u8>, usize, usize) {
        let (w, h) = (61, 37);
        let rgb = (0..w * h * 3).map(|i| ((i * 7919) % 251) as u8).collect();
        (rgb, w, h)
    }

    #[test]
    fn frames_resize_as_pillow_resizes_them_for_training() {
        let (rgb, w, h) = pil_source();
        for (ow, oh, pil) in [
            (
                19,
                13,
                &include_bytes!("../../tests/fixtures/pil-resize/19x13.rgb")[..],
            ),
            (
                8,
                5,
                &include_bytes!("../../tests/fixtures/pil-resize/8x5.rgb")[..],
            ),
            (
                90,
                50,
                &include_bytes!("../../tests/fixtures/pil-resize/90x50.rgb")[..],
            ),
        ] {
            let mut r = Resampler::new(ow, oh, [0.0; 3], [1.0 / 255.0; 3]);
            let mut out = vec![0.0; 3 * ow * oh];
            r.resample_into(&rgb, w, h, &mut out);
            let plane = ow * oh;
            let worst = (0..plane * 3)
                .map(|i| (out[(i % 3) * plane + i / 3] - pil[i] as f32).abs())
                .fold(0.0f32, f32::max);
            assert!(worst <= 1.0, "{ow}x{oh}: {worst} levels from Pillow's");
        }
    }
}
