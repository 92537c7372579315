//! The fixation heatmap: a sum of isotropic Gaussians, one per fixation, scaled to peak 1.

/// Renders Gaussians of `sigma` pixels at `points` (x, y in the map's pixels, pixel centres at
/// +0.5) into `out` (row-major `width` x `height`), then scales the result to peak 1.
pub fn render_heatmap(
    points: impl IntoIterator<Item = [f32; 2]>,
    width: usize,
    height: usize,
    sigma: f32,
    out: &mut [f32],
) {
    assert_eq!(out.len(), width * height, "heatmap buffer size");
    out.fill(0.0);
    let inv = -1.0 / (2.0 * sigma * sigma);
    // Beyond 4 sigma a Gaussian adds less than 3.4e-4 of its peak: skip those pixels.
    let reach = (4.0 * sigma).ceil();
    // The Gaussian is separable: a column factor times a row factor, so a point costs one
    // exponential per row and per column of its reach instead of one per pixel. The column
    // factors go in chunks on the stack, so that rendering allocates nothing.
    const CHUNK: usize = 64;
    for [px, py] in points {
        let x0 = ((px - reach).floor().max(0.0)) as usize;
        let x1 = ((px + reach).ceil().max(0.0) as usize).min(width);
        let y0 = ((py - reach).floor().max(0.0)) as usize;
        let y1 = ((py + reach).ceil().max(0.0) as usize).min(height);
        for start in (x0..x1).step_by(CHUNK) {
            let end = (start + CHUNK).min(x1);
            let mut columns = [0.0f32; CHUNK];
            for (factor, x) in columns.iter_mut().zip(start..end) {
                let dx = x as f32 + 0.5 - px;
                *factor = (dx * dx * inv).exp();
            }
            for y in y0..y1 {
                let dy = y as f32 + 0.5 - py;
                let row = (dy * dy * inv).exp();
                let pixels = &mut out[y * width + start..y * width + end];
                for (value, column) in pixels.iter_mut().zip(&columns) {
                    *value += row * column;
                }
            }
        }
    }
    let peak = out.iter().copied().fold(0.0f32, f32::max);
    if peak > 0.0 {
        out.iter_mut().for_each(|v| *v /= peak);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_single_fixation_peaks_at_its_pixel() {
        let mut map = vec![0.0; 96 * 54];
        render_heatmap([[40.5, 20.5]], 96, 54, 3.0, &mut map);
        let best = map
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0;
        assert_eq!((best % 96, best / 96), (40, 20));
        assert!((map[best] - 1.0).abs() < 1e-6);
        // One sigma away the value is exp(-1/2).
        assert!((map[20 * 96 + 43] - (-0.5f32).exp()).abs() < 1e-5);
    }

    #[test]
    fn a_gaussian_wider_than_a_chunk_is_the_direct_sum() {
        // sigma 30 px reaches 120 px each side: two chunks of column factors and a partial one.
        let (w, h, sigma) = (200, 20, 30.0f32);
        let mut map = vec![0.0; w * h];
        render_heatmap([[97.3, 9.5]], w, h, sigma, &mut map);
        let direct: Vec<f32> = (0..w * h)
            .map(|i| {
                let (dx, dy) = ((i % w) as f32 + 0.5 - 97.3, (i / w) as f32 + 0.5 - 9.5);
                (-(dx * dx + dy * dy) / (2.0 * sigma * sigma)).exp()
            })
            .collect();
        // Scaled to peak 1, as the map is.
        let peak = direct.iter().copied().fold(0.0f32, f32::max);
        for (i, (&value, &direct)) in map.iter().zip(&direct).enumerate() {
            let expected = direct / peak;
            assert!(
                (value - expected).abs() < 1e-6,
                "pixel {i}: {value} vs {expected}"
            );
        }
    }

    #[test]
    fn overlapping_fixations_add_up_before_scaling() {
        let mut map = vec![0.0; 20 * 10];
        render_heatmap([[5.5, 5.5], [5.5, 5.5], [15.5, 5.5]], 20, 10, 1.0, &mut map);
        let (twice, once) = (map[5 * 20 + 5], map[5 * 20 + 15]);
        assert!(
            (twice - 1.0).abs() < 1e-6 && (once - 0.5).abs() < 1e-3,
            "{twice} {once}"
        );
    }

    #[test]
    fn no_fixations_or_outside_points_leave_zeros() {
        let mut map = vec![1.0; 4 * 4];
        render_heatmap(std::iter::empty(), 4, 4, 1.0, &mut map);
        assert!(map.iter().all(|v| *v == 0.0));
        for outside in [[-100.0, -100.0], [100.0, 2.0], [2.0, 100.0], [100.0, 100.0]] {
            render_heatmap([outside], 4, 4, 1.0, &mut map);
            assert!(map.iter().all(|v| *v == 0.0), "{outside:?}");
        }
    }
}
