//! Baseline scanpaths to put beside a model: the centre-only scanpath and the classic Itti-Koch
//! saliency model with winner-take-all and inhibition of return (Itti, Koch & Niebur 1998), in
//! plain Rust. (The human inter-observer baseline needs the dataset and lives in the runner.)

use super::runner::ScanpathSource;
use anyhow::Result;
use image::RgbImage;
use std::path::Path;

/// Every fixation at the image centre `(W/2, H/2)`: what a model that learned only the centre
/// bias would predict.
#[derive(Clone, Debug)]
pub struct CenterBaseline {
    pub fixations: usize,
}

impl Default for CenterBaseline {
    fn default() -> Self {
        Self { fixations: 8 }
    }
}

impl ScanpathSource for CenterBaseline {
    fn name(&self) -> String {
        "Centre".to_string()
    }

    fn predict(&mut self, _image_path: &Path, width: u32, height: u32) -> Result<Vec<[f32; 2]>> {
        Ok(vec![
            [width as f32 / 2.0, height as f32 / 2.0];
            self.fixations
        ])
    }
}

/// Settings of the Itti-Koch model.
#[derive(Clone, Debug)]
pub struct IttiKochConfig {
    /// Fixations to produce.
    pub fixations: usize,
    /// The longer side of the working image; the saliency map is 16x smaller (level 4).
    pub working_size: u32,
    /// Inhibition-of-return disk radius as a fraction of the image's shorter side (Itti et al.
    /// fix the focus of attention to one sixth of it).
    pub ior_radius_fraction: f32,
}

impl Default for IttiKochConfig {
    fn default() -> Self {
        Self {
            fixations: 8,
            working_size: 512,
            ior_radius_fraction: 1.0 / 6.0,
        }
    }
}

/// The Itti-Koch baseline: intensity, colour-opponency and Gabor-orientation centre-surround
/// feature maps over a 9-level Gaussian pyramid (centres c in {2, 3, 4}, surrounds c + {3, 4}),
/// Itti's map normalisation N(.), conspicuity maps summed at level 4, then winner-take-all with
/// inhibition of return (the winner's disk is zeroed) for each fixation.
#[derive(Clone, Debug, Default)]
pub struct IttiKoch {
    pub config: IttiKochConfig,
}

impl ScanpathSource for IttiKoch {
    fn name(&self) -> String {
        "Itti-Koch".to_string()
    }

    fn predict(&mut self, image_path: &Path, width: u32, height: u32) -> Result<Vec<[f32; 2]>> {
        let rgb = super::dataset::read_stimulus(image_path)?;
        Ok(itti_koch_scanpath(&rgb, width, height, &self.config))
    }
}

/// A single-channel float map.
#[derive(Clone, Debug, PartialEq)]
pub struct Map {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Map {
    fn zeros(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    fn zip_with(&self, other: &Map, f: impl Fn(f32, f32) -> f32) -> Map {
        debug_assert_eq!((self.width, self.height), (other.width, other.height));
        Map {
            width: self.width,
            height: self.height,
            data: self
                .data
                .iter()
                .zip(&other.data)
                .map(|(&a, &b)| f(a, b))
                .collect(),
        }
    }

    fn add_assign(&mut self, other: &Map) {
        self.data
            .iter_mut()
            .zip(&other.data)
            .for_each(|(a, b)| *a += b);
    }

    /// Bilinear resampling (pixel centres aligned).
    pub fn resized(&self, width: usize, height: usize) -> Map {
        if (width, height) == (self.width, self.height) {
            return self.clone();
        }
        let mut out = Map::zeros(width, height);
        let sx = self.width as f32 / width as f32;
        let sy = self.height as f32 / height as f32;
        for y in 0..height {
            let fy = ((y as f32 + 0.5) * sy - 0.5).clamp(0.0, (self.height - 1) as f32);
            let (y0, ty) = (fy.floor() as usize, fy.fract());
            let y1 = (y0 + 1).min(self.height - 1);
            for x in 0..width {
                let fx = ((x as f32 + 0.5) * sx - 0.5).clamp(0.0, (self.width - 1) as f32);
                let (x0, tx) = (fx.floor() as usize, fx.fract());
                let x1 = (x0 + 1).min(self.width - 1);
                let top = self.at(x0, y0) * (1.0 - tx) + self.at(x1, y0) * tx;
                let bottom = self.at(x0, y1) * (1.0 - tx) + self.at(x1, y1) * tx;
                out.data[y * width + x] = top * (1.0 - ty) + bottom * ty;
            }
        }
        out
    }
}

/// Full 2-D convolution with clamped borders (the Gabor kernels, and the binomial one as a row
/// then a column).
fn convolve(map: &Map, kernel: &Map) -> Map {
    let (w, h) = (map.width, map.height);
    let (rx, ry) = (kernel.width / 2, kernel.height / 2);
    let mut out = Map::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for ky in 0..kernel.height {
                let sy = (y + ky).saturating_sub(ry).min(h - 1);
                for kx in 0..kernel.width {
                    let sx = (x + kx).saturating_sub(rx).min(w - 1);
                    acc += kernel.at(kx, ky) * map.at(sx, sy);
                }
            }
            out.data[y * w + x] = acc;
        }
    }
    out
}

const BINOMIAL5: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];
const LEVELS: usize = 9;

/// A 9-level Gaussian pyramid: blur with the 5-tap binomial filter, keep every other sample.
fn gaussian_pyramid(base: Map) -> Vec<Map> {
    let row = Map {
        width: 5,
        height: 1,
        data: BINOMIAL5.to_vec(),
    };
    let column = Map {
        width: 1,
        height: 5,
        data: BINOMIAL5.to_vec(),
    };
    let mut levels = vec![base];
    while levels.len() < LEVELS {
        let prev = levels.last().expect("the pyramid starts with its base");
        let blurred = convolve(&convolve(prev, &row), &column);
        let (w, h) = ((prev.width / 2).max(1), (prev.height / 2).max(1));
        let mut next = Map::zeros(w, h);
        for y in 0..h {
            for x in 0..w {
                next.data[y * w + x] =
                    blurred.at((2 * x).min(prev.width - 1), (2 * y).min(prev.height - 1));
            }
        }
        levels.push(next);
    }
    levels
}

/// A zero-mean Gabor kernel (7x7, wavelength 4 px, sigma 1.5 px) at angle `theta`.
fn gabor_kernel(theta: f32) -> Map {
    let size = 7;
    let (sigma, wavelength) = (1.5f32, 4.0f32);
    let mut k = Map::zeros(size, size);
    let r = (size / 2) as f32;
    for y in 0..size {
        for x in 0..size {
            let (dx, dy) = (x as f32 - r, y as f32 - r);
            let along = dx * theta.cos() + dy * theta.sin();
            let envelope = (-(dx * dx + dy * dy) / (2.0 * sigma * sigma)).exp();
            k.data[y * size + x] = envelope * (std::f32::consts::TAU * along / wavelength).cos();
        }
    }
    let mean = k.data.iter().sum::<f32>() / k.data.len() as f32;
    k.data.iter_mut().for_each(|v| *v -= mean);
    k
}

/// Itti's N(.): rescale to [0, 1], then multiply by (1 - m)^2 where m is the mean of the local
/// maxima other than the global one, promoting maps with one strong peak over maps with many.
fn normalize(map: &Map) -> Map {
    let (lo, hi) = map
        .data
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    if (hi - lo).is_nan() || hi - lo <= 1e-12 {
        return Map::zeros(map.width, map.height);
    }
    let scaled: Vec<f32> = map.data.iter().map(|v| (v - lo) / (hi - lo)).collect();
    let (w, h) = (map.width, map.height);
    let (mut sum, mut count, mut skipped_global) = (0.0f64, 0usize, false);
    for y in 0..h {
        for x in 0..w {
            let v = scaled[y * w + x];
            if v <= 0.0 {
                continue;
            }
            let is_max = (y.saturating_sub(1)..(y + 2).min(h))
                .all(|ny| (x.saturating_sub(1)..(x + 2).min(w)).all(|nx| scaled[ny * w + nx] <= v));
            if !is_max {
                continue;
            }
            if v >= 1.0 && !skipped_global {
                skipped_global = true;
            } else {
                sum += f64::from(v);
                count += 1;
            }
        }
    }
    let mean_other = if count == 0 {
        0.0
    } else {
        (sum / count as f64) as f32
    };
    let weight = (1.0 - mean_other).powi(2);
    Map {
        width: w,
        height: h,
        data: scaled.into_iter().map(|v| v * weight).collect(),
    }
}

/// The centre-surround pairs (c, s) of Itti et al.
const CENTRE_SURROUND: [(usize, usize); 6] = [(2, 5), (2, 6), (3, 6), (3, 7), (4, 7), (4, 8)];
const SALIENCY_LEVEL: usize = 4;

/// |centre - surround| with the surround upsampled to the centre's scale.
fn across_scale_difference(centre: &Map, surround: &Map) -> Map {
    centre.zip_with(&surround.resized(centre.width, centre.height), |c, s| {
        (c - s).abs()
    })
}

/// The Itti-Koch saliency map of an image at pyramid level 4 of the working image.
pub fn saliency_map(rgb: &RgbImage, working_size: u32) -> Map {
    let (w0, h0) = (rgb.width().max(1), rgb.height().max(1));
    let scale = working_size.max(32) as f32 / w0.max(h0) as f32;
    let (ww, wh) = (
        ((w0 as f32 * scale).round() as u32).max(16),
        ((h0 as f32 * scale).round() as u32).max(16),
    );
    let work = image::imageops::resize(rgb, ww, wh, image::imageops::FilterType::Triangle);
    let (w, h) = (ww as usize, wh as usize);
    let mut channels = [(); 5].map(|_| Map::zeros(w, h)); // I, R, G, B, Y
    let intensity_max = work
        .pixels()
        .map(|p| (p[0] as f32 + p[1] as f32 + p[2] as f32) / (3.0 * 255.0))
        .fold(0.0f32, f32::max);
    for (i, p) in work.pixels().enumerate() {
        let [r, g, b] = [p[0], p[1], p[2]].map(|v| f32::from(v) / 255.0);
        let intensity = (r + g + b) / 3.0;
        channels[0].data[i] = intensity;
        // Hue is normalised by intensity where the image is bright enough to have one.
        if intensity > intensity_max / 10.0 && intensity > 0.0 {
            let (r, g, b) = (r / intensity, g / intensity, b / intensity);
            channels[1].data[i] = (r - (g + b) / 2.0).max(0.0);
            channels[2].data[i] = (g - (r + b) / 2.0).max(0.0);
            channels[3].data[i] = (b - (r + g) / 2.0).max(0.0);
            channels[4].data[i] = ((r + g) / 2.0 - (r - g).abs() / 2.0 - b).max(0.0);
        }
    }
    let [i_pyr, r_pyr, g_pyr, b_pyr, y_pyr] = channels.map(gaussian_pyramid);
    let target = &i_pyr[SALIENCY_LEVEL];
    let (tw, th) = (target.width, target.height);

    let mut intensity = Map::zeros(tw, th);
    let mut colour = Map::zeros(tw, th);
    for &(c, s) in &CENTRE_SURROUND {
        intensity
            .add_assign(&normalize(&across_scale_difference(&i_pyr[c], &i_pyr[s])).resized(tw, th));
        let rg_c = r_pyr[c].zip_with(&g_pyr[c], |r, g| r - g);
        let gr_s = g_pyr[s].zip_with(&r_pyr[s], |g, r| g - r);
        let by_c = b_pyr[c].zip_with(&y_pyr[c], |b, y| b - y);
        let yb_s = y_pyr[s].zip_with(&b_pyr[s], |y, b| y - b);
        colour.add_assign(&normalize(&across_scale_difference(&rg_c, &gr_s)).resized(tw, th));
        colour.add_assign(&normalize(&across_scale_difference(&by_c, &yb_s)).resized(tw, th));
    }
    let mut orientation = Map::zeros(tw, th);
    for step in 0..4 {
        let kernel = gabor_kernel(step as f32 * std::f32::consts::FRAC_PI_4);
        let oriented: Vec<Map> = (0..LEVELS)
            .map(|level| {
                if level < 2 {
                    Map::zeros(1, 1) // unused: centres start at level 2
                } else {
                    let mut m = convolve(&i_pyr[level], &kernel);
                    m.data.iter_mut().for_each(|v| *v = v.abs());
                    m
                }
            })
            .collect();
        let mut per_angle = Map::zeros(tw, th);
        for &(c, s) in &CENTRE_SURROUND {
            per_angle.add_assign(
                &normalize(&across_scale_difference(&oriented[c], &oriented[s])).resized(tw, th),
            );
        }
        orientation.add_assign(&normalize(&per_angle));
    }
    let mut saliency = normalize(&intensity);
    saliency.add_assign(&normalize(&colour));
    saliency.add_assign(&normalize(&orientation));
    saliency.data.iter_mut().for_each(|v| *v /= 3.0);
    saliency
}

/// Winner-take-all with inhibition of return on a saliency map: the most salient point becomes
/// the next fixation, then a disk of `ior_radius` image pixels around it is zeroed. The map is
/// upsampled 4x first so fixations are not confined to the coarse level-4 grid. Returns
/// fixations in a `width` x `height` image's pixels.
pub fn winner_take_all(
    saliency: &Map,
    width: u32,
    height: u32,
    fixations: usize,
    ior_radius: f32,
) -> Vec<[f32; 2]> {
    let mut map = saliency.resized(saliency.width * 4, saliency.height * 4);
    let sx = width as f32 / map.width as f32;
    let sy = height as f32 / map.height as f32;
    let mut out = Vec::with_capacity(fixations);
    for _ in 0..fixations {
        let best = crate::attention::argmax(&map.data);
        let (mx, my) = (best % map.width, best / map.width);
        let (fx, fy) = ((mx as f32 + 0.5) * sx, (my as f32 + 0.5) * sy);
        out.push([fx, fy]);
        for y in 0..map.height {
            for x in 0..map.width {
                let (dx, dy) = ((x as f32 + 0.5) * sx - fx, (y as f32 + 0.5) * sy - fy);
                if dx * dx + dy * dy <= ior_radius * ior_radius {
                    map.data[y * map.width + x] = f32::NEG_INFINITY;
                }
            }
        }
    }
    out
}

/// The Itti-Koch scanpath of an image, in a `width` x `height` frame (the dataset's declared
/// size, which may differ from the file's).
pub fn itti_koch_scanpath(
    rgb: &RgbImage,
    width: u32,
    height: u32,
    cfg: &IttiKochConfig,
) -> Vec<[f32; 2]> {
    let saliency = saliency_map(rgb, cfg.working_size);
    let radius = cfg.ior_radius_fraction * width.min(height) as f32;
    winner_take_all(&saliency, width, height, cfg.fixations, radius)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_baseline_is_the_centre() {
        let path = CenterBaseline::default()
            .predict(Path::new("unused"), 800, 600)
            .unwrap();
        assert_eq!(path, vec![[400.0, 300.0]; 8]);
    }

    #[test]
    fn normalisation_prefers_a_single_peak() {
        let mut one = Map::zeros(9, 9);
        one.data[4 * 9 + 4] = 1.0;
        let mut many = Map::zeros(9, 9);
        for (x, y) in [(1, 1), (4, 4), (7, 7), (1, 7)] {
            many.data[y * 9 + x] = 1.0;
        }
        let (n1, n2) = (normalize(&one), normalize(&many));
        assert!((n1.data.iter().cloned().fold(0.0, f32::max) - 1.0).abs() < 1e-6);
        assert!(n2.data.iter().cloned().fold(0.0, f32::max) < 1e-6);
        assert_eq!(normalize(&Map::zeros(3, 3)), Map::zeros(3, 3));
    }

    #[test]
    fn itti_koch_finds_a_bright_red_square_first_and_inhibits_it() {
        let mut img = RgbImage::from_pixel(320, 240, image::Rgb([90, 90, 90]));
        for y in 150..180 {
            for x in 230..260 {
                img.put_pixel(x, y, image::Rgb([255, 0, 0]));
            }
        }
        let cfg = IttiKochConfig::default();
        let path = itti_koch_scanpath(&img, 640, 480, &cfg);
        assert_eq!(path.len(), 8);
        // The square's centre is (245, 165) in the file, (490, 330) in the 640x480 frame.
        let [x, y] = path[0];
        assert!(
            (x - 490.0).abs() < 40.0 && (y - 330.0).abs() < 40.0,
            "first fixation {x},{y}"
        );
        // Inhibition of return moves every later fixation out of the first one's disk.
        let radius = 480.0 / 6.0;
        for p in &path[1..] {
            assert!(
                (p[0] - x).hypot(p[1] - y) > radius,
                "{p:?} inside the inhibited disk"
            );
        }
        assert!(path
            .iter()
            .all(|p| (0.0..640.0).contains(&p[0]) && (0.0..480.0).contains(&p[1])));
    }

    #[test]
    fn pyramid_has_nine_levels_down_to_one_pixel() {
        let levels = gaussian_pyramid(Map::zeros(512, 384));
        assert_eq!(levels.len(), 9);
        assert_eq!((levels[4].width, levels[4].height), (32, 24));
        assert_eq!((levels[8].width, levels[8].height), (2, 1));
    }
}
