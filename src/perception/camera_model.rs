//! Pinhole cameras and the rigid transform from the depth camera to the colour camera.
//!
//! Pixel convention: integer pixel coordinates are pixel centres, so an image of width `w` spans
//! `[-0.5, w - 0.5]`. Camera (optical) frame: x right, y down, z forward along the optical axis,
//! as librealsense and OpenCV use it.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::bus::{Checker, Validate};

/// Largest image side accepted from a config: far above any D455 mode, low enough to catch typos.
const MAX_IMAGE_SIDE: u32 = 8192;

/// Pinhole intrinsics of one stream at one resolution (no distortion: the D455 streams are
/// rectified, and its colour stream's distortion is small enough to ignore at 96x54).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PinholeIntrinsics {
    pub width: u32,
    pub height: u32,
    /// Focal lengths in pixels.
    pub fx: f32,
    pub fy: f32,
    /// Principal point in pixels (pixel-centre convention).
    pub cx: f32,
    pub cy: f32,
}

impl PinholeIntrinsics {
    /// Typical D455 depth stream at 848x480 (about 87 x 58 degrees). Typical only: every unit is
    /// calibrated at the factory, so take the real values from the device (`rs-enumerate-devices -c`).
    pub const D455_DEPTH_848X480: Self = Self {
        width: 848,
        height: 480,
        fx: 426.0,
        fy: 426.0,
        cx: 423.5,
        cy: 239.5,
    };

    /// Typical D455 colour stream at 1280x720 (about 90 x 65 degrees). Typical only, as above.
    pub const D455_COLOUR_1280X720: Self = Self {
        width: 1280,
        height: 720,
        fx: 640.0,
        fy: 640.0,
        cx: 639.5,
        cy: 359.5,
    };

    /// The same camera seen at another resolution (the image resampled over the same field of
    /// view). With pixel centres at integers, `u' = (u + 0.5) * s - 0.5`.
    pub fn scaled_to(&self, width: u32, height: u32) -> Self {
        let sx = width as f32 / self.width as f32;
        let sy = height as f32 / self.height as f32;
        Self {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
        }
    }

    /// Pixel of a point in this camera's frame; `None` behind or on the camera plane.
    pub fn project(&self, point: &Point3<f32>) -> Option<(f32, f32)> {
        if point.z <= f32::EPSILON {
            return None;
        }
        Some((
            self.fx * point.x / point.z + self.cx,
            self.fy * point.y / point.z + self.cy,
        ))
    }

    /// The ray through pixel `(u, v)`, scaled so that its z is 1 (multiply by a depth to get the point).
    pub fn ray(&self, u: f32, v: f32) -> Vector3<f32> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// The point at depth `z` (along the optical axis, as Z16 depth is measured) through pixel `(u, v)`.
    pub fn back_project(&self, u: f32, v: f32, z: f32) -> Point3<f32> {
        Point3::from(self.ray(u, v) * z)
    }

    /// Full horizontal field of view in radians.
    pub fn horizontal_fov_rad(&self) -> f32 {
        2.0 * (self.width as f32 / (2.0 * self.fx)).atan()
    }
}

impl Validate for PinholeIntrinsics {
    fn check(&self, check: &mut Checker<'_>) {
        let sides_ok = check.range("width", self.width, 1, MAX_IMAGE_SIDE)
            & check.range("height", self.height, 1, MAX_IMAGE_SIDE);
        if sides_ok {
            let max_focal = 100.0 * self.width.max(self.height) as f32;
            check.positive("fx", self.fx, max_focal);
            check.positive("fy", self.fy, max_focal);
            check.range("cx", self.cx, -0.5, self.width as f32 - 0.5);
            check.range("cy", self.cy, -0.5, self.height as f32 - 0.5);
        }
    }
}

/// A rigid transform as calibration tools print it: `p_to = rotation * p_from + translation`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExtrinsicsConfig {
    /// Row-major 3x3 rotation matrix. librealsense's `rs2_extrinsics.rotation` is column-major:
    /// transpose it when copying from code (rs-enumerate-devices prints the matrix itself).
    pub rotation: [[f32; 3]; 3],
    pub translation_m: [f32; 3],
}

impl ExtrinsicsConfig {
    pub const IDENTITY: Self = Self {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation_m: [0.0; 3],
    };

    /// Typical D455 depth (left imager) to colour: the colour sensor sits about 59 mm to the
    /// left of the depth origin, hence x = -0.059 m in the colour frame. Calibrate per unit.
    pub const D455_DEPTH_TO_COLOUR: Self = Self {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation_m: [-0.059, 0.0, 0.0],
    };

    fn matrix(&self) -> Matrix3<f32> {
        Matrix3::from_row_slice(self.rotation.as_flattened())
    }

    /// The transform as an isometry (the matrix re-orthonormalised, which `validate` bounds).
    pub fn to_isometry(&self) -> Isometry3<f32> {
        let rotation = Rotation3::from_matrix(&self.matrix());
        Isometry3::from_parts(self.translation_m.into(), rotation.into())
    }
}

impl Validate for ExtrinsicsConfig {
    fn check(&self, check: &mut Checker<'_>) {
        let m = self.matrix();
        let orthogonality_error = (m * m.transpose() - Matrix3::identity()).abs().max();
        let determinant = m.determinant();
        check.expect(
            orthogonality_error.is_finite() && orthogonality_error <= 1e-3 && determinant > 0.0,
            "rotation",
            format!(
                "{:?} (|R R^T - I| = {orthogonality_error:.2e}, det = {determinant:.4})",
                self.rotation
            ),
            "a proper rotation matrix (R R^T = I within 1e-3, det = +1)",
        );
        for (axis, value) in self.translation_m.into_iter().enumerate() {
            check.range(&format!("translation_m[{axis}]"), value, -1.0, 1.0);
        }
    }
}

/// The D455's two streams and the transform between them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraModelConfig {
    /// Depth stream intrinsics at the resolution the camera delivers.
    pub depth: PinholeIntrinsics,
    /// Colour stream intrinsics at the resolution GazeLNN sees (its heatmap covers this image).
    pub colour: PinholeIntrinsics,
    /// Maps points from the depth camera frame into the colour camera frame.
    pub depth_to_colour: ExtrinsicsConfig,
}

impl Default for CameraModelConfig {
    fn default() -> Self {
        Self {
            depth: PinholeIntrinsics::D455_DEPTH_848X480,
            colour: PinholeIntrinsics::D455_COLOUR_1280X720,
            depth_to_colour: ExtrinsicsConfig::D455_DEPTH_TO_COLOUR,
        }
    }
}

impl Validate for CameraModelConfig {
    fn check(&self, check: &mut Checker<'_>) {
        check.table("depth", &self.depth);
        check.table("colour", &self.colour);
        check.table("depth_to_colour", &self.depth_to_colour);
    }
}

/// The z = 1 ray of every pixel of one camera, computed once so per-frame work is a multiply.
#[derive(Debug, Clone, PartialEq)]
pub struct RayTable {
    width: u32,
    height: u32,
    rays: Vec<Vector3<f32>>,
}

impl RayTable {
    pub fn new(intrinsics: &PinholeIntrinsics) -> Self {
        let rays = (0..intrinsics.height)
            .flat_map(|v| (0..intrinsics.width).map(move |u| intrinsics.ray(u as f32, v as f32)))
            .collect();
        Self {
            width: intrinsics.width,
            height: intrinsics.height,
            rays,
        }
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// Rays in row-major order (index = v * width + u).
    pub fn rays(&self) -> &[Vector3<f32>] {
        &self.rays
    }
}

/// A 96x54 frame with a 90-degree horizontal view and its centre in the middle: the
/// observation-sized camera the unit tests build frames, maps and grids for.
#[cfg(test)]
pub(crate) const TEST_96X54: PinholeIntrinsics = PinholeIntrinsics {
    width: 96,
    height: 54,
    fx: 48.0,
    fy: 48.0,
    cx: 47.5,
    cy: 26.5,
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaling_keeps_the_field_of_view_and_the_centre() {
        let depth = PinholeIntrinsics::D455_DEPTH_848X480;
        let small = depth.scaled_to(96, 54);
        assert!((small.horizontal_fov_rad() - depth.horizontal_fov_rad()).abs() < 1e-6);
        // 426 * 96 / 848 = 48.2264...
        assert!((small.fx - 48.226_414).abs() < 1e-4, "{}", small.fx);
        // The image centre (423.5 of 0..847) stays the centre (47.5 of 0..95).
        assert!(
            (small.cx - 47.5).abs() < 1e-4 && (small.cy - 26.5).abs() < 1e-4,
            "{small:?}"
        );
        // A point projects to the same relative place at both resolutions.
        let p = Point3::new(0.3, -0.2, 2.0);
        let (u, v) = depth.project(&p).unwrap();
        let (us, vs) = small.project(&p).unwrap();
        assert!(((u + 0.5) / 848.0 - (us + 0.5) / 96.0).abs() < 1e-5);
        assert!(((v + 0.5) / 480.0 - (vs + 0.5) / 54.0).abs() < 1e-5);
    }

    #[test]
    fn back_projection_inverts_projection() {
        let cam = PinholeIntrinsics::D455_COLOUR_1280X720;
        let p = cam.back_project(100.0, 600.0, 3.5);
        assert!((p.z - 3.5).abs() < 1e-6);
        let (u, v) = cam.project(&p).unwrap();
        assert!((u - 100.0).abs() < 1e-3 && (v - 600.0).abs() < 1e-3);
        assert!(cam.project(&Point3::new(1.0, 1.0, -1.0)).is_none());
    }

    #[test]
    fn d455_defaults_have_the_datasheet_fields_of_view() {
        let depth_fov = PinholeIntrinsics::D455_DEPTH_848X480
            .horizontal_fov_rad()
            .to_degrees();
        let colour_fov = PinholeIntrinsics::D455_COLOUR_1280X720
            .horizontal_fov_rad()
            .to_degrees();
        // Datasheet: depth 87 +- 3 degrees, colour 90 degrees horizontally.
        assert!((depth_fov - 87.0).abs() <= 3.0, "{depth_fov}");
        assert!((colour_fov - 90.0).abs() < 1.0, "{colour_fov}");
    }

    #[test]
    fn intrinsics_validation_names_key_and_range() {
        let mut cam = PinholeIntrinsics::D455_DEPTH_848X480;
        cam.cx = 900.0;
        let err = cam.validate().unwrap_err();
        assert_eq!((err[0].key.as_str(), err[0].value.as_str()), ("cx", "900"));
        assert!(err[0].allowed.contains("847.5"), "{}", err[0].allowed);
        cam = PinholeIntrinsics::D455_DEPTH_848X480;
        cam.fy = f32::NAN;
        assert_eq!(cam.validate().unwrap_err()[0].key, "fy");
        cam = PinholeIntrinsics::D455_DEPTH_848X480;
        cam.height = 0;
        assert_eq!(cam.validate().unwrap_err()[0].key, "height");
    }

    #[test]
    fn extrinsics_reject_non_rotations_and_apply_translation() {
        let mut ext = ExtrinsicsConfig::IDENTITY;
        ext.rotation[0][0] = 2.0;
        assert_eq!(ext.validate().unwrap_err()[0].key, "rotation");
        // A reflection is orthogonal but not a rotation.
        ext = ExtrinsicsConfig::IDENTITY;
        ext.rotation[2][2] = -1.0;
        assert_eq!(ext.validate().unwrap_err()[0].key, "rotation");

        // 90 degrees about z (row-major): x -> y.
        let ext = ExtrinsicsConfig {
            rotation: [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
            translation_m: [0.1, 0.0, 0.0],
        };
        ext.validate().unwrap();
        let p = ext.to_isometry() * Point3::new(1.0, 0.0, 0.0);
        assert!((p - Point3::new(0.1, 1.0, 0.0)).norm() < 1e-6, "{p}");
    }

    #[test]
    fn ray_table_matches_intrinsics() {
        let cam = PinholeIntrinsics {
            width: 4,
            height: 3,
            fx: 2.0,
            fy: 4.0,
            cx: 1.5,
            cy: 1.0,
        };
        let table = RayTable::new(&cam);
        assert_eq!(table.rays().len(), 12);
        // Pixel (u=3, v=2): ((3 - 1.5) / 2, (2 - 1) / 4, 1).
        assert_eq!(table.rays()[2 * 4 + 3], Vector3::new(0.75, 0.25, 1.0));
    }
}
