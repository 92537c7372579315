//! Registers the GazeLNN fixation heatmap, computed on the colour image, into the depth frame.
//!
//! The colour and depth cameras sit a few centimetres apart with different fields of view, so
//! the same pixel index does not see the same thing in both. For every depth cell we take its
//! measured depth, back-project it to a 3-D point, move that point into the colour camera with
//! the depth-to-colour extrinsics, project it with the colour intrinsics (scaled to the heatmap's
//! size) and sample the heatmap there. The parallax this corrects is `fx * baseline / depth`:
//! at 96x54 (fx about 48) and the D455's 59 mm, about 2.8 cells at 1 m and 0.7 cells at 4 m.

use nalgebra::{Isometry3, Point3, Vector3};

use super::camera_model::{PinholeIntrinsics, RayTable};
use super::depth::DepthFrame;
use super::{GridRef, PerceptionError};

/// A borrowed heatmap covering the whole colour image, row-major, at any resolution.
pub type HeatmapRef<'a> = GridRef<'a, f32>;

impl<'a> HeatmapRef<'a> {
    pub fn new(width: u32, height: u32, data: &'a [f32]) -> Result<Self, PerceptionError> {
        Self::checked("heatmap", width, height, data)
    }

    /// Bilinear sample at `(u, v)` in pixel-centre coordinates; 0 outside the image, and
    /// non-finite heatmap values count as 0 so one bad value cannot poison the observation.
    pub fn sample(&self, u: f32, v: f32) -> f32 {
        let (w, h) = (self.width as f32, self.height as f32);
        if !(u >= -0.5 && u <= w - 0.5 && v >= -0.5 && v <= h - 0.5) {
            return 0.0;
        }
        // Within half a pixel of the border the nearest row/column is repeated.
        let u = u.clamp(0.0, w - 1.0);
        let v = v.clamp(0.0, h - 1.0);
        // Non-negative after the clamp, so truncation is the floor (and cheaper).
        let (u0, v0) = (u as usize, v as usize);
        let u1 = (u0 + 1).min(self.width as usize - 1);
        let v1 = (v0 + 1).min(self.height as usize - 1);
        let (fu, fv) = (u - u0 as f32, v - v0 as f32);
        let stride = self.width as usize;
        let at = |x: usize, y: usize| {
            let value = self.data[y * stride + x];
            if value.is_finite() {
                value
            } else {
                0.0
            }
        };
        let top = at(u0, v0) * (1.0 - fu) + at(u1, v0) * fu;
        let bottom = at(u0, v1) * (1.0 - fu) + at(u1, v1) * fu;
        top * (1.0 - fv) + bottom * fv
    }
}

/// Resamples colour-frame heatmaps into the depth frame at the observation resolution.
#[derive(Debug, Clone)]
pub struct HeatmapRegistrar {
    colour: PinholeIntrinsics,
    translation: Vector3<f32>,
    /// Each depth cell's z = 1 ray already rotated into the colour frame, so a cell costs a
    /// multiply-add, a division and a bilinear sample per frame.
    rays_in_colour: Vec<Vector3<f32>>,
    /// The depth camera at the output size, and whether the colour camera sits exactly where it
    /// does (the simulator's camera): a heatmap at the same intrinsics is then copied.
    depth: PinholeIntrinsics,
    coincident: bool,
}

impl HeatmapRegistrar {
    /// `depth` are the depth camera's intrinsics at the observation resolution (the output size),
    /// `colour` the colour camera's at any resolution (they are rescaled to each heatmap).
    pub fn new(
        depth: &PinholeIntrinsics,
        colour: &PinholeIntrinsics,
        depth_to_colour: &Isometry3<f32>,
    ) -> Self {
        let rotation = depth_to_colour.rotation;
        let rays_in_colour = RayTable::new(depth)
            .rays()
            .iter()
            .map(|ray| rotation * ray)
            .collect();
        Self {
            colour: *colour,
            translation: depth_to_colour.translation.vector,
            rays_in_colour,
            depth: *depth,
            coincident: *depth_to_colour == Isometry3::identity(),
        }
    }

    /// Writes the heatmap seen from each depth cell into `out` (row-major, the depth frame's size).
    /// Each cell uses its depth in metres as the frame holds it (holes at the fill depth, where
    /// parallax is small anyway); cells that land outside the colour image get 0.
    pub fn register(
        &self,
        depth: &DepthFrame,
        heatmap: HeatmapRef<'_>,
        out: &mut [f32],
    ) -> Result<(), PerceptionError> {
        if (depth.width(), depth.height()) != (self.depth.width, self.depth.height) {
            return Err(PerceptionError::FrameSize {
                what: "depth frame for heatmap registration",
                got_width: depth.width(),
                got_height: depth.height(),
                expected_width: self.depth.width,
                expected_height: self.depth.height,
            });
        }
        let cells = self.rays_in_colour.len();
        if out.len() != cells || depth.metres.len() != cells {
            return Err(PerceptionError::BufferLength {
                what: "registered heatmap",
                got: out.len().min(depth.metres.len()),
                expected: cells,
            });
        }
        let colour = self.colour.scaled_to(heatmap.width(), heatmap.height());
        if self.coincident && colour == self.depth {
            // Each cell sees its own pixel: the projection would only add rounding.
            for (value, &heat) in out.iter_mut().zip(heatmap.data()) {
                *value = if heat.is_finite() { heat } else { 0.0 };
            }
            return Ok(());
        }
        for ((value, ray), &z) in out.iter_mut().zip(&self.rays_in_colour).zip(&depth.metres) {
            let point = Point3::from(ray * z + self.translation);
            *value = match colour.project(&point) {
                Some((u, v)) => heatmap.sample(u, v),
                None => 0.0,
            };
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    const OBS: PinholeIntrinsics = crate::perception::camera_model::TEST_96X54;

    fn uniform_depth(metres: f32) -> DepthFrame {
        let mut frame = DepthFrame::new(96, 54, 0.4, 8.0);
        frame.metres.fill(metres);
        frame
    }

    /// A Gaussian blob centred at `(cu, cv)` in a `w x h` map.
    fn blob(w: u32, h: u32, cu: f32, cv: f32, sigma: f32) -> Vec<f32> {
        (0..h)
            .flat_map(|v| (0..w).map(move |u| (u, v)))
            .map(|(u, v)| {
                (-((u as f32 - cu).powi(2) + (v as f32 - cv).powi(2)) / (2.0 * sigma * sigma)).exp()
            })
            .collect()
    }

    /// Registers a `size` heatmap onto the observation with every depth pixel at `metres`.
    fn register_at(
        registrar: &HeatmapRegistrar,
        metres: f32,
        size: (u32, u32),
        heat: &[f32],
        out: &mut [f32],
    ) {
        registrar
            .register(
                &uniform_depth(metres),
                HeatmapRef::new(size.0, size.1, heat).unwrap(),
                out,
            )
            .unwrap();
    }

    fn peak(map: &[f32], width: usize) -> (usize, usize) {
        let index = map
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0;
        (index % width, index / width)
    }

    #[test]
    fn identity_extrinsics_and_same_intrinsics_give_the_same_heatmap() {
        let heat: Vec<f32> = (0..96 * 54)
            .map(|i| ((i * 37) % 101) as f32 / 100.0)
            .collect();
        let registrar = HeatmapRegistrar::new(&OBS, &OBS, &Isometry3::identity());
        let mut out = vec![0.0; 96 * 54];
        register_at(&registrar, 3.0, (96, 54), &heat, &mut out);
        assert_eq!(out, heat, "one camera: the heatmap as it is");
        // A rotation of a hair's breadth goes through the projection, and lands on the same
        // pixels within the rounding.
        let tilted = Isometry3::rotation(Vector3::new(0.0, 1e-6, 0.0));
        let registrar = HeatmapRegistrar::new(&OBS, &OBS, &tilted);
        register_at(&registrar, 3.0, (96, 54), &heat, &mut out);
        let worst = out
            .iter()
            .zip(&heat)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(worst < 1e-4, "largest difference {worst}");
    }

    #[test]
    fn a_colour_camera_offset_shifts_the_peak_by_the_parallax() {
        // Colour camera 0.25 m to the right of the depth camera: p_colour = p_depth - (0.25, 0, 0).
        // At 2 m the shift is fx * 0.25 / 2 = 6 cells: what the colour camera sees at column 50
        // the depth camera sees at column 56.
        let extrinsics = Isometry3::from(Translation3::new(-0.25, 0.0, 0.0));
        let registrar = HeatmapRegistrar::new(&OBS, &OBS, &extrinsics);
        let heat = blob(96, 54, 50.0, 20.0, 2.0);
        let mut out = vec![0.0; 96 * 54];
        register_at(&registrar, 2.0, (96, 54), &heat, &mut out);
        assert_eq!(peak(&out, 96), (56, 20));
        // Four times as far, a quarter of the shift (1.5 cells: the peak straddles 51 and 52).
        register_at(&registrar, 8.0, (96, 54), &heat, &mut out);
        assert!(
            (out[20 * 96 + 51] - out[20 * 96 + 52]).abs() < 1e-4
                && out[20 * 96 + 51] > out[20 * 96 + 50]
        );
    }

    #[test]
    fn heatmap_resolution_is_independent_of_the_observation_resolution() {
        // The same blob at 4x the resolution (in colour-image coordinates) registers to the same place.
        let colour = OBS.scaled_to(384, 216);
        let registrar = HeatmapRegistrar::new(&OBS, &colour, &Isometry3::identity());
        let fine = blob(
            384,
            216,
            (30.0 + 0.5) * 4.0 - 0.5,
            (40.0 + 0.5) * 4.0 - 0.5,
            8.0,
        );
        let mut out = vec![0.0; 96 * 54];
        register_at(&registrar, 2.0, (384, 216), &fine, &mut out);
        assert_eq!(peak(&out, 96), (30, 40));
    }

    #[test]
    fn cells_outside_the_colour_view_are_zero_and_nan_is_dropped() {
        // A colour camera with half the field of view sees only the central half of the depth frame.
        let narrow = PinholeIntrinsics {
            fx: 96.0,
            fy: 96.0,
            ..OBS
        };
        let registrar = HeatmapRegistrar::new(&OBS, &narrow, &Isometry3::identity());
        let mut heat = vec![1.0; 96 * 54];
        heat[0] = f32::NAN;
        let mut out = vec![0.5; 96 * 54];
        register_at(&registrar, 2.0, (96, 54), &heat, &mut out);
        assert_eq!(
            out[27 * 96],
            0.0,
            "left edge of the depth frame is outside the colour image"
        );
        assert_eq!(out[27 * 96 + 48], 1.0);
        assert!(out.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn size_mismatches_are_errors() {
        let registrar = HeatmapRegistrar::new(&OBS, &OBS, &Isometry3::identity());
        let heat = vec![0.0; 12];
        let mut out = vec![0.0; 96 * 54];
        let wrong_depth = DepthFrame::new(48, 27, 0.4, 8.0);
        assert!(registrar
            .register(
                &wrong_depth,
                HeatmapRef::new(4, 3, &heat).unwrap(),
                &mut out
            )
            .is_err());
        let mut short = vec![0.0; 10];
        assert!(registrar
            .register(
                &uniform_depth(1.0),
                HeatmapRef::new(4, 3, &heat).unwrap(),
                &mut short
            )
            .is_err());
        assert!(HeatmapRef::new(4, 4, &heat).is_err());
    }
}
