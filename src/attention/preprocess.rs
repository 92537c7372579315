//! Frame preprocessing: resize to the network's input with the same antialiased triangle
//! (bilinear) filter the recipe trains with (PIL's `Image.BILINEAR`), ImageNet-normalise, and
//! write planar CHW floats straight into the input tensor. Filter tables and the intermediate
//! buffer are kept and rebuilt only when the frame size changes, so a camera stream allocates
//! nothing per frame.

/// Taps of a separable 1-D resampling filter: output `i` reads `len[i]` inputs from `start[i]`.
#[derive(Debug, Default)]
struct Taps {
    start: Vec<usize>,
    len: Vec<usize>,
    /// `stride` weights per output, normalised to sum 1.
    weights: Vec<f32>,
    stride: usize,
}

impl Taps {
    fn new(input: usize, output: usize) -> Self {
        let scale = input as f64 / output as f64;
        let filter_scale = scale.max(1.0);
        let support = filter_scale; // the triangle filter's support is 1 input pixel, widened
        let stride = (support * 2.0).ceil() as usize + 2;
        let mut taps = Taps {
            start: Vec::with_capacity(output),
            len: Vec::with_capacity(output),
            weights: vec![0.0; output * stride],
            stride,
        };
        for i in 0..output {
            let centre = (i as f64 + 0.5) * scale;
            let lo = ((centre - support + 0.5).floor().max(0.0)) as usize;
            let hi = ((centre + support + 0.5).floor() as usize).min(input);
            let row = &mut taps.weights[i * stride..(i + 1) * stride];
            let mut total = 0.0;
            for (k, j) in (lo..hi).take(stride).enumerate() {
                let x = (j as f64 - centre + 0.5) / filter_scale;
                let w = (1.0 - x.abs()).max(0.0);
                row[k] = w as f32;
                total += w;
            }
            let len = (hi - lo).min(stride);
            if total > 0.0 {
                row[..len].iter_mut().for_each(|w| *w /= total as f32);
            } else {
                row[0] = 1.0; // a degenerate 1-px source: copy it
            }
            taps.start.push(lo.min(input - 1));
            taps.len.push(len.max(1));
        }
        taps
    }

    fn weights(&self, i: usize) -> &[f32] {
        &self.weights[i * self.stride..i * self.stride + self.len[i]]
    }
}

/// Resizes interleaved RGB8 frames to the network input and normalises them.
#[derive(Debug)]
pub struct Resampler {
    out_w: usize,
    out_h: usize,
    /// Per-channel `1 / (255 * std)` and `mean / std`, so normalising is one multiply-subtract.
    scale: [f32; 3],
    offset: [f32; 3],
    source: (usize, usize),
    horizontal: Taps,
    vertical: Taps,
    /// Horizontal pass result: source rows x output columns x 3.
    rows: Vec<f32>,
}

impl Resampler {
    pub fn new(out_w: usize, out_h: usize, mean: [f32; 3], std: [f32; 3]) -> Self {
        Self {
            out_w,
            out_h,
            scale: std.map(|s| 1.0 / (255.0 * s)),
            offset: [mean[0] / std[0], mean[1] / std[1], mean[2] / std[2]],
            source: (0, 0),
            horizontal: Taps::default(),
            vertical: Taps::default(),
            rows: Vec::new(),
        }
    }

    /// `rgb`: interleaved RGB8, `width` x `height`; `out`: planar [3, out_h, out_w].
    pub fn resample_into(&mut self, rgb: &[u8], width: usize, height: usize, out: &mut [f32]) {
        assert_eq!(rgb.len(), width * height * 3, "RGB8 buffer size");
        assert_eq!(out.len(), 3 * self.out_w * self.out_h, "output tensor size");
        if self.source != (width, height) {
            self.horizontal = Taps::new(width, self.out_w);
            self.vertical = Taps::new(height, self.out_h);
            self.rows = vec![0.0; height * self.out_w * 3];
            self.source = (width, height);
        }
        for y in 0..height {
            let src = &rgb[y * width * 3..(y + 1) * width * 3];
            let dst = &mut self.rows[y * self.out_w * 3..(y + 1) * self.out_w * 3];
            for x in 0..self.out_w {
                let start = self.horizontal.start[x];
                let mut acc = [0.0f32; 3];
                for (k, w) in self.horizontal.weights(x).iter().enumerate() {
                    let p = &src[(start + k) * 3..(start + k) * 3 + 3];
                    acc[0] += w * p[0] as f32;
                    acc[1] += w * p[1] as f32;
                    acc[2] += w * p[2] as f32;
                }
                dst[x * 3..x * 3 + 3].copy_from_slice(&acc);
            }
        }
        let plane = self.out_w * self.out_h;
        for y in 0..self.out_h {
            let start = self.vertical.start[y];
            let weights = self.vertical.weights(y);
            for x in 0..self.out_w {
                let mut acc = [0.0f32; 3];
                for (k, w) in weights.iter().enumerate() {
                    let p = &self.rows[((start + k) * self.out_w + x) * 3..][..3];
                    acc[0] += w * p[0];
                    acc[1] += w * p[1];
                    acc[2] += w * p[2];
                }
                for c in 0..3 {
                    out[c * plane + y * self.out_w + x] = acc[c] * self.scale[c] - self.offset[c];
                }
            }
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
}
