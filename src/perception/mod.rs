//! Perception: what the policy sees, built from one depth frame and one attention heatmap.
//!
//! Pure code (no I/O, no threads): the camera thread hands in a Z16 depth frame, the attention
//! thread a GazeLNN heatmap in colour-image coordinates, and these stages turn them into the
//! policy's inputs at the observation resolution (96x54 by default):
//!
//! - [`depth`]: millimetres -> metres, robust downsampling, clipping and normalisation;
//! - [`registration`]: the colour-frame heatmap resampled into the depth frame through the
//!   intrinsics and the depth-to-colour extrinsics;
//! - [`occupancy`]: an ego-centric 2-D occupancy grid in the yaw-only vehicle frame;
//! - [`map`]: the volumetric map (free, occupied, unknown voxels) every frame is ray cast into;
//!   the occupancy grid is cut from it, so the policy avoids what the camera saw a second ago.
//!
//! Every stage allocates its buffers once, at construction, and writes into caller-owned outputs;
//! the per-frame path does not allocate. The frame conventions shared by all stages live in
//! [`frames`].

pub mod camera_model;
pub mod depth;
pub mod frames;
pub mod map;
pub mod occupancy;
pub mod registration;

use serde::{Deserialize, Serialize};

pub use camera_model::{CameraModelConfig, ExtrinsicsConfig, PinholeIntrinsics, RayTable};
pub use depth::{
    DepthConfig, DepthFrame, DepthImageRef, DepthProcessor, InvalidFill, PoolingMethod,
};
pub use frames::{BodyTilt, CameraAngles, MountConfig};
pub use map::{Footprint, MapConfig, MapCounts, VoxelMap, VoxelState};
pub use occupancy::{Obstacle, ObstacleMemory, OccupancyBuilder, OccupancyConfig, OccupancyGrid};
pub use registration::{HeatmapRef, HeatmapRegistrar};

pub use crate::bus::ConfigIssue;
use crate::bus::{Checker, Validate};

/// A frame or buffer that does not match what a stage was built for.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PerceptionError {
    #[error("{what}: got {got_width}x{got_height}, expected {expected_width}x{expected_height}")]
    FrameSize {
        what: &'static str,
        got_width: u32,
        got_height: u32,
        expected_width: u32,
        expected_height: u32,
    },
    #[error("{what}: buffer holds {got} values, expected {expected} (width x height)")]
    BufferLength {
        what: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("{what}: size {width}x{height} is empty")]
    EmptyFrame {
        what: &'static str,
        width: u32,
        height: u32,
    },
}

/// Everything the observation builder needs to know about the sensor head, as one config table.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PerceptionConfig {
    pub camera: CameraModelConfig,
    pub mount: MountConfig,
    pub depth: DepthConfig,
    pub occupancy: OccupancyConfig,
    pub map: MapConfig,
}

impl Validate for PerceptionConfig {
    /// Every table, and the constraints between them.
    fn check(&self, check: &mut Checker<'_>) {
        check.table("camera", &self.camera);
        check.table("mount", &self.mount);
        check.table("depth", &self.depth);
        check.table("occupancy", &self.occupancy);
        check.table("map", &self.map);
        let depth_camera = &self.camera.depth;
        for (key, side, camera_key, camera_side) in [
            (
                "output_width",
                self.depth.output_width,
                "width",
                depth_camera.width,
            ),
            (
                "output_height",
                self.depth.output_height,
                "height",
                depth_camera.height,
            ),
        ] {
            check.expect(
                side <= camera_side,
                &format!("depth.{key}"),
                side,
                format!("at most camera.depth.{camera_key} = {camera_side} (downsampling only)"),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_is_valid_and_round_trips_through_toml() {
        let config = PerceptionConfig::default();
        config.validate().unwrap();
        let text = toml::to_string(&config).unwrap();
        let back: PerceptionConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, config);
    }

    #[test]
    fn nested_error_names_the_full_key_path() {
        // Intrinsics are one calibration: a table must give all six values.
        let table = "[camera.depth]\nwidth = 848\nheight = 480\nfx = -3.0\nfy = 426.0\ncx = 424.0\ncy = 240.0\n";
        let config: PerceptionConfig = toml::from_str(table).unwrap();
        let err = config.validate().unwrap_err();
        assert_eq!(err[0].key, "camera.depth.fx");
        assert_eq!(err[0].value, "-3");
        assert!(err.to_string().contains("(0,"), "{err}");
    }

    #[test]
    fn partial_intrinsics_are_rejected() {
        let err = toml::from_str::<PerceptionConfig>("[camera.depth]\nfx = 400.0\n").unwrap_err();
        assert!(err.to_string().contains("missing field `width`"), "{err}");
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let err = toml::from_str::<PerceptionConfig>("[depth]\nmax_rnage_m = 5.0\n").unwrap_err();
        assert!(err.to_string().contains("max_rnage_m"), "{err}");
    }

    #[test]
    fn upsampling_the_depth_is_rejected() {
        let mut config = PerceptionConfig::default();
        config.depth.output_width = config.camera.depth.width + 1;
        assert_eq!(config.validate().unwrap_err()[0].key, "depth.output_width");
    }
}

/// A borrowed row-major grid of samples (a depth image, a heatmap), checked on creation to be
/// non-empty and exactly `width` x `height` long.
#[derive(Debug, Clone, Copy)]
pub struct GridRef<'a, T> {
    width: u32,
    height: u32,
    data: &'a [T],
}

impl<'a, T> GridRef<'a, T> {
    fn checked(
        what: &'static str,
        width: u32,
        height: u32,
        data: &'a [T],
    ) -> Result<Self, PerceptionError> {
        let expected = width as usize * height as usize;
        if expected == 0 {
            return Err(PerceptionError::EmptyFrame {
                what,
                width,
                height,
            });
        }
        if data.len() != expected {
            return Err(PerceptionError::BufferLength {
                what,
                got: data.len(),
                expected,
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    pub fn data(&self) -> &'a [T] {
        self.data
    }
}
