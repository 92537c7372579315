//! A top-down map of a world and a flight: north (+x) up, east (+y) right.
//!
//! Colours: walls dark grey, obstacles mid grey (light grey when they are below the flight
//! band, such as desks), posters and coloured objects in their own colour, voxels seen in
//! blue, fixation-grid voxels in orange, the trajectory in navy with the camera's heading as
//! thin cyan ticks, the start as a green disc and the goal as a red ring. A 1 m scale bar sits
//! in the bottom-left corner.

use std::path::Path;

use image::{Rgb as Pixel, RgbImage};
use nalgebra::Vector3;

use super::texture::Rgb;
use super::voxels::VoxelGrid;
use super::world::{SurfaceKind, World, FLIGHT_Z};
use super::SimError;

/// What to draw over the world.
#[derive(Debug, Clone, Copy, Default)]
pub struct TopDownLayers<'a> {
    /// Vehicle positions, in time order.
    pub trajectory: &'a [Vector3<f64>],
    /// (camera position, camera yaw) samples, drawn as heading ticks.
    pub camera_headings: &'a [(Vector3<f64>, f64)],
    pub seen: Option<&'a VoxelGrid>,
    pub fixation: Option<&'a VoxelGrid>,
}

const MARGIN_PX: i64 = 12;
const BACKGROUND: Rgb = [236, 236, 232];
const WALL: Rgb = [55, 55, 60];
const OBSTACLE: Rgb = [110, 110, 115];
const LOW_OBSTACLE: Rgb = [185, 185, 185];
const SEEN: Rgb = [70, 130, 230];
const FIXATION: Rgb = [255, 140, 0];
const TRAJECTORY: Rgb = [20, 30, 110];
const HEADING: Rgb = [0, 190, 210];
const START: Rgb = [20, 170, 60];
const GOAL: Rgb = [220, 30, 30];

struct Canvas {
    image: RgbImage,
    scale: f64,
    x_max: f64,
    y_min: f64,
}

impl Canvas {
    /// Pixel column and row of world (x, y).
    fn to_px(&self, x: f64, y: f64) -> (i64, i64) {
        (
            ((y - self.y_min) * self.scale).round() as i64 + MARGIN_PX,
            ((self.x_max - x) * self.scale).round() as i64 + MARGIN_PX,
        )
    }

    fn put(&mut self, col: i64, row: i64, c: Rgb, alpha: f64) {
        if col < 0
            || row < 0
            || col >= i64::from(self.image.width())
            || row >= i64::from(self.image.height())
        {
            return;
        }
        let p = self.image.get_pixel_mut(col as u32, row as u32);
        for (channel, &target) in p.0.iter_mut().zip(c.iter()) {
            *channel =
                (f64::from(*channel) * (1.0 - alpha) + f64::from(target) * alpha).round() as u8;
        }
    }

    /// Fills the world rectangle `[x0, y0, x1, y1]`, at least `min_px` pixels across.
    fn fill_rect(&mut self, rect: [f64; 4], c: Rgb, alpha: f64, min_px: i64) {
        let [x0, y0, x1, y1] = rect;
        let (c0, r1) = self.to_px(x0, y0);
        let (c1, r0) = self.to_px(x1, y1);
        let widen = |lo: i64, hi: i64| {
            if hi - lo < min_px {
                let mid = (lo + hi) / 2;
                (mid - min_px / 2, mid - min_px / 2 + min_px)
            } else {
                (lo, hi)
            }
        };
        let (c0, c1) = widen(c0, c1);
        let (r0, r1) = widen(r0, r1);
        for row in r0..r1.max(r0 + 1) {
            for col in c0..c1.max(c0 + 1) {
                self.put(col, row, c, alpha);
            }
        }
    }

    fn disc(&mut self, col: i64, row: i64, radius: i64, c: Rgb) {
        self.ring(col, row, radius, radius, c);
    }

    fn ring(&mut self, col: i64, row: i64, radius: i64, width: i64, c: Rgb) {
        let (inner, outer) = ((radius - width).pow(2), radius * radius);
        for dr in -radius..=radius {
            for dc in -radius..=radius {
                let d = dr * dr + dc * dc;
                if d <= outer && d >= inner {
                    self.put(col + dc, row + dr, c, 1.0);
                }
            }
        }
    }

    fn line(&mut self, a: (i64, i64), b: (i64, i64), radius: i64, c: Rgb) {
        let steps = (b.0 - a.0).abs().max((b.1 - a.1).abs()).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let col = a.0 + ((b.0 - a.0) as f64 * t).round() as i64;
            let row = a.1 + ((b.1 - a.1) as f64 * t).round() as i64;
            if radius == 0 {
                self.put(col, row, c, 1.0);
            } else {
                self.disc(col, row, radius, c);
            }
        }
    }
}

/// Draws the map at `px_per_m` pixels a metre (clamped so the image stays under 2000 px).
pub fn render_topdown(world: &World, layers: &TopDownLayers, px_per_m: f64) -> RgbImage {
    let b = &world.bounds;
    // Include the outer walls just outside the bounds.
    let (x_min, x_max) = (b.min.x - 0.3, b.max.x + 0.3);
    let (y_min, y_max) = (b.min.y - 0.3, b.max.y + 0.3);
    let longest = (x_max - x_min).max(y_max - y_min).max(1e-3);
    let scale = px_per_m.clamp(1.0, 1900.0 / longest);
    let width = ((y_max - y_min) * scale).ceil() as u32 + 2 * MARGIN_PX as u32;
    let height = ((x_max - x_min) * scale).ceil() as u32 + 2 * MARGIN_PX as u32;
    let mut canvas = Canvas {
        image: RgbImage::from_pixel(width, height, Pixel(BACKGROUND)),
        scale,
        x_max,
        y_min,
    };

    // Low objects first so that tall ones and walls cover them.
    let band = (FLIGHT_Z - 0.5, FLIGHT_Z + 0.5);
    let mut order: Vec<usize> = (0..world.objects.len()).collect();
    order.sort_by_key(|&i| match world.objects[i].kind {
        SurfaceKind::Wall => 2,
        SurfaceKind::Poster => 3,
        _ => {
            if world.objects[i].shape.bounds().min.z > band.1 {
                0
            } else {
                1
            }
        }
    });
    for i in order {
        let object = &world.objects[i];
        let ob = object.shape.bounds();
        let low = ob.min.z > band.1;
        let color = match object.kind {
            SurfaceKind::Wall => WALL,
            SurfaceKind::Poster | SurfaceKind::Salient => object.material.dominant_color(),
            _ if low => LOW_OBSTACLE,
            _ => OBSTACLE,
        };
        match object.shape {
            super::geometry::Shape::Cylinder(c) => {
                let (col, row) = canvas.to_px(c.cx, c.cy);
                let r = (c.radius * scale).round().max(1.0) as i64;
                canvas.disc(col, row, r, color);
            }
            super::geometry::Shape::Box(_) => {
                let min_px = if object.kind == SurfaceKind::Poster {
                    4
                } else {
                    1
                };
                canvas.fill_rect([ob.min.x, ob.min.y, ob.max.x, ob.max.y], color, 1.0, min_px);
            }
        }
    }

    // Voxel columns: a column is drawn once, whatever the number of voxels above each other.
    for (grid, color, alpha) in [(layers.seen, SEEN, 0.55), (layers.fixation, FIXATION, 0.9)] {
        let Some(grid) = grid else { continue };
        let mut columns: Vec<[i32; 2]> = grid.iter().map(|(i, _)| [i[0], i[1]]).collect();
        columns.sort_unstable();
        columns.dedup();
        let s = grid.voxel_size();
        for [i, j] in columns {
            let (x0, y0) = (f64::from(i) * s, f64::from(j) * s);
            canvas.fill_rect([x0, y0, x0 + s, y0 + s], color, alpha, 1);
        }
    }

    let tick = (0.6 * scale).round() as i64;
    for (position, yaw) in layers.camera_headings {
        let a = canvas.to_px(position.x, position.y);
        let b = canvas.to_px(
            position.x + yaw.cos() * tick as f64 / scale,
            position.y + yaw.sin() * tick as f64 / scale,
        );
        canvas.line(a, b, 0, HEADING);
    }
    for pair in layers.trajectory.windows(2) {
        let a = canvas.to_px(pair[0].x, pair[0].y);
        let b = canvas.to_px(pair[1].x, pair[1].y);
        canvas.line(a, b, 1, TRAJECTORY);
    }
    let marker = (0.35 * scale).round().max(3.0) as i64;
    let (sc, sr) = canvas.to_px(world.start.x, world.start.y);
    canvas.disc(sc, sr, marker, START);
    let (gc, gr) = canvas.to_px(world.goal.x, world.goal.y);
    canvas.ring(gc, gr, marker + 2, 3, GOAL);
    canvas.disc(gc, gr, 2, GOAL);

    // 1 m scale bar.
    let bar_row = i64::from(height) - MARGIN_PX / 2;
    let bar = scale.round() as i64;
    canvas.line(
        (MARGIN_PX, bar_row),
        (MARGIN_PX + bar, bar_row),
        1,
        [0, 0, 0],
    );
    canvas.image
}

/// Draws the map and writes it as PNG.
pub fn save_topdown(
    path: &Path,
    world: &World,
    layers: &TopDownLayers,
    px_per_m: f64,
) -> Result<(), SimError> {
    render_topdown(world, layers, px_per_m)
        .save(path)
        .map_err(|source| SimError::Image {
            path: path.to_path_buf(),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::WorldBuilder;

    #[test]
    fn map_shows_walls_trajectory_voxels_start_and_goal() {
        let mut builder = WorldBuilder::room(0.0, 0.0, 10.0, 4.0, 3.0);
        builder.start = Vector3::new(1.0, 1.0, FLIGHT_Z);
        builder.goal = Vector3::new(9.0, 3.0, FLIGHT_Z);
        let world = builder.finish("room", 0);
        let mut seen = VoxelGrid::new(0.2).unwrap();
        seen.add_point(&Vector3::new(5.1, 0.1, -1.0));
        let mut fixation = VoxelGrid::new(0.2).unwrap();
        fixation.add_point(&Vector3::new(5.1, 3.9, -1.0));
        let trajectory = [Vector3::new(1.0, 2.0, -1.5), Vector3::new(9.0, 2.0, -1.5)];
        let layers = TopDownLayers {
            trajectory: &trajectory,
            camera_headings: &[],
            seen: Some(&seen),
            fixation: Some(&fixation),
        };
        let scale = 20.0;
        let img = render_topdown(&world, &layers, scale);
        let at = |x: f64, y: f64| {
            let col = ((y + 0.3) * scale).round() as u32 + MARGIN_PX as u32;
            let row = ((10.3 - x) * scale).round() as u32 + MARGIN_PX as u32;
            img.get_pixel(col, row).0
        };
        assert_eq!(at(5.0, -0.1), WALL);
        assert_eq!(at(5.0, 2.0), TRAJECTORY);
        assert_eq!(at(1.0, 1.0), START);
        assert_eq!(at(3.0, 3.0), BACKGROUND);
        let blue = at(5.1, 0.1);
        assert!(blue[2] > blue[0] + 50, "seen voxel drawn blue: {blue:?}");
        let orange = at(5.1, 3.9);
        assert!(
            orange[0] > orange[2] + 100,
            "fixation voxel drawn orange: {orange:?}"
        );
        // North is up: the goal (x = 9) is above the start (x = 1).
        assert!(img.height() > img.width());
    }
}
