//! Pictures people would rather look at than read: heatmap overlays and numbered scanpaths.

mod font;

use image::{Rgb, RgbImage};

/// A perceptually ordered colour ramp (dark blue -> cyan -> yellow -> red) for value in [0, 1].
pub fn ramp(value: f32) -> Rgb<u8> {
    const STOPS: [[f32; 3]; 5] = [
        [0.05, 0.03, 0.35],
        [0.0, 0.45, 0.85],
        [0.1, 0.85, 0.75],
        [0.98, 0.9, 0.15],
        [0.9, 0.1, 0.05],
    ];
    let v = value.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let i = (v.floor() as usize).min(STOPS.len() - 2);
    let t = v - i as f32;
    let c = |k: usize| ((STOPS[i][k] * (1.0 - t) + STOPS[i + 1][k] * t) * 255.0) as u8;
    Rgb([c(0), c(1), c(2)])
}

/// Blends a heatmap (row-major, `map_w` x `map_h`, values in [0, 1]) over the image, weighting
/// the colour by the value so that unattended regions stay readable.
pub fn overlay_heatmap(image: &mut RgbImage, map: &[f32], map_w: usize, map_h: usize) {
    let (w, h) = image.dimensions();
    for (x, y, px) in image.enumerate_pixels_mut() {
        let mx = (x as usize * map_w / w as usize).min(map_w - 1);
        let my = (y as usize * map_h / h as usize).min(map_h - 1);
        let v = map[my * map_w + mx];
        let alpha = 0.65 * v.clamp(0.0, 1.0);
        let c = ramp(v);
        for k in 0..3 {
            px.0[k] = (px.0[k] as f32 * (1.0 - alpha) + c.0[k] as f32 * alpha) as u8;
        }
    }
}

/// Draws the scanpath: lines between consecutive fixations, then a disc with its 1-based number.
pub fn draw_scanpath(image: &mut RgbImage, fixations: &[[f32; 2]]) {
    let radius = (image.width().min(image.height()) as f32 / 40.0).max(6.0);
    for pair in fixations.windows(2) {
        draw_line(
            image,
            pair[0],
            pair[1],
            Rgb([255, 255, 255]),
            (radius / 5.0).max(1.5),
        );
    }
    for (i, &centre) in fixations.iter().enumerate() {
        fill_disc(image, centre, radius + 1.5, Rgb([255, 255, 255]));
        fill_disc(image, centre, radius, Rgb([200, 20, 60]));
        let scale = ((radius * 1.2) / font::HEIGHT as f32).max(1.0) as u32;
        font::draw_number(image, i + 1, centre, scale, Rgb([255, 255, 255]));
    }
}

fn fill_disc(image: &mut RgbImage, [cx, cy]: [f32; 2], r: f32, colour: Rgb<u8>) {
    let (w, h) = image.dimensions();
    let (x0, x1) = (
        (cx - r).floor().max(0.0) as u32,
        ((cx + r).ceil() as u32).min(w),
    );
    let (y0, y1) = (
        (cy - r).floor().max(0.0) as u32,
        ((cy + r).ceil() as u32).min(h),
    );
    for y in y0..y1 {
        for x in x0..x1 {
            let (dx, dy) = (x as f32 + 0.5 - cx, y as f32 + 0.5 - cy);
            if dx * dx + dy * dy <= r * r {
                image.put_pixel(x, y, colour);
            }
        }
    }
}

/// A thick line as a row of discs: simple, and thick lines are what shows on a photo.
pub fn draw_line(image: &mut RgbImage, a: [f32; 2], b: [f32; 2], colour: Rgb<u8>, width: f32) {
    let len = ((b[0] - a[0]).hypot(b[1] - a[1])).max(1.0);
    let steps = (len / (width * 0.5).max(0.5)).ceil() as usize;
    for s in 0..=steps {
        let t = s as f32 / steps as f32;
        let p = [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t];
        fill_disc(image, p, width / 2.0, colour);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_runs_from_dark_to_red() {
        let (lo, hi) = (ramp(0.0), ramp(1.0));
        assert!(lo.0[2] > lo.0[0] && hi.0[0] > hi.0[2]);
        assert_eq!(ramp(-3.0), lo);
        assert_eq!(ramp(7.0), hi);
    }

    #[test]
    fn scanpath_marks_land_on_the_fixations() {
        let mut img = RgbImage::from_pixel(200, 100, Rgb([0, 0, 0]));
        draw_scanpath(&mut img, &[[20.0, 20.0], [180.0, 80.0]]);
        assert_ne!(
            *img.get_pixel(100, 50),
            Rgb([0, 0, 0]),
            "the connecting line"
        );
        assert_eq!(
            *img.get_pixel(100, 10),
            Rgb([0, 0, 0]),
            "away from the path"
        );
        let disc = *img.get_pixel(20 + 5, 20);
        assert!(disc == Rgb([200, 20, 60]) || disc == Rgb([255, 255, 255]));
    }

    #[test]
    fn overlay_tints_only_where_the_map_is_high() {
        let mut img = RgbImage::from_pixel(4, 2, Rgb([100, 100, 100]));
        overlay_heatmap(&mut img, &[0.0, 1.0], 2, 1);
        assert_eq!(*img.get_pixel(0, 0), Rgb([100, 100, 100]));
        assert_ne!(*img.get_pixel(3, 1), Rgb([100, 100, 100]));
    }
}
