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
    // exponential per row and per column of its reach instead of one per pixel.
    let mut columns = Vec::new();
    for [px, py] in points {
        let x0 = ((px - reach).floor().max(0.0)) as usize;
        let x1 = ((px + reach).ceil().max(0.0) as usize).min(width);
        let y0 = ((py - reach).floor().max(0.0)) as usize;
        let y1 = ((py + reach).ceil().max(0.0) as usize).min(height);
        let x0 = x0.min(x1); // a point beyond the right edge
        columns.clear();
        columns.extend((x0..x1).map(|x| {
            let dx = x as f32 + 0.5 - px;
            (dx * dx * inv).exp()
        }));
        for y in y0..y1 {
            let dy = y as f32 + 0.5 - py;
            let row = (dy * dy * inv).exp();
            let pixels = &mut out[y * width + x0..y * width + x1];
            for (value, column) in pixels.iter_mut().zip(&columns) {
                *value += row * column;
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
