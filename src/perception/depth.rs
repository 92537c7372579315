//! Z16 depth (unsigned 16-bit, millimetres by default, 0 = no measurement) to the policy's depth
//! observation: a small grid in metres, clipped to the useful range and normalised to [0, 1].
//!
//! Downsampling: each output cell covers a block of about 8.8 x 8.9 input pixels (848x480 ->
//! 96x54). An average would blend a near pole with the wall behind it into a depth where nothing
//! is, and would count holes as zeros; a median would drop any obstacle covering less than half a
//! block. For obstacle avoidance the safe summary is the nearest surface, so the default is a
//! *low percentile* of the block's valid pixels: with the 5th percentile a pole covering a few
//! pixels survives, while the D455's isolated speckle and flying pixels at depth edges (a handful
//! of pixels at most) no longer become phantom obstacles as they would under plain min-pooling.
//! `min` is available for callers that prefer the most conservative reading.

use serde::{Deserialize, Serialize};

use super::{ConfigIssue, GridRef, PerceptionError};
use crate::bus::{Checker, ConfigIssues, Validate};

/// Largest output side accepted from a config.
const MAX_OUTPUT_SIDE: u32 = 1024;

/// A borrowed Z16 depth frame, row-major.
pub type DepthImageRef<'a> = GridRef<'a, u16>;

impl<'a> DepthImageRef<'a> {
    pub fn new(width: u32, height: u32, data: &'a [u16]) -> Result<Self, PerceptionError> {
        Self::checked("depth image", width, height, data)
    }
}

/// How a block of depth pixels becomes one cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoolingMethod {
    /// The nearest valid pixel: never misses a thin obstacle, but one speckle is an obstacle.
    Min,
    /// The `percentile`-th percentile of the valid pixels (see the module docs).
    LowPercentile,
}

/// What a cell without enough valid pixels reports in the depth observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InvalidFill {
    /// The maximum range: holes read as open space (the D455's holes are mostly sky, glare and
    /// surfaces beyond its range). Such cells never enter the occupancy grid either way.
    Far,
    /// The minimum range: holes read as close obstacles (too close to measure).
    Near,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthConfig {
    /// Observation size (cells); the policy expects 96x54.
    pub output_width: u32,
    pub output_height: u32,
    /// Depths are clipped to `[min_range_m, max_range_m]` and normalised over that interval.
    pub min_range_m: f32,
    pub max_range_m: f32,
    /// Metres per Z16 unit (the D455 default depth unit is 1 mm).
    pub depth_unit_m: f32,
    pub pooling: PoolingMethod,
    /// Percentile for `low_percentile`, in [0, 100].
    pub percentile: f32,
    /// A cell needs at least this fraction of its block's pixels valid (non-zero) to count as a
    /// measurement; fewer is treated as a hole (guards against a lone speckle in an empty block).
    pub min_valid_fraction: f32,
    pub invalid_fill: InvalidFill,
}

impl Default for DepthConfig {
    fn default() -> Self {
        Self {
            output_width: 96,
            output_height: 54,
            min_range_m: 0.4,
            max_range_m: 8.0,
            depth_unit_m: 0.001,
            pooling: PoolingMethod::LowPercentile,
            percentile: 5.0,
            min_valid_fraction: 0.1,
            invalid_fill: InvalidFill::Far,
        }
    }
}

impl Validate for DepthConfig {
    fn check(&self, check: &mut Checker<'_>) {
        check.range("output_width", self.output_width, 1, MAX_OUTPUT_SIDE);
        check.range("output_height", self.output_height, 1, MAX_OUTPUT_SIDE);
        check.positive("min_range_m", self.min_range_m, 100.0);
        let min = self.min_range_m;
        check.above(
            "max_range_m",
            self.max_range_m,
            Some("min_range_m"),
            min,
            100.0,
        );
        check.positive("depth_unit_m", self.depth_unit_m, 0.01);
        check.range("percentile", self.percentile, 0.0, 100.0);
        check.positive("min_valid_fraction", self.min_valid_fraction, 1.0);
    }
}

/// The depth observation: row-major grids of `width x height` cells.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthFrame {
    width: u32,
    height: u32,
    min_range_m: f32,
    max_range_m: f32,
    /// Depth in metres, clipped to the range; holes hold the configured fill.
    pub metres: Vec<f32>,
    /// `(metres - min) / (max - min)`, in [0, 1].
    pub normalised: Vec<f32>,
    /// True where the cell measured a surface within the maximum range (an obstacle candidate).
    pub hit: Vec<bool>,
}

impl DepthFrame {
    pub fn new(width: u32, height: u32, min_range_m: f32, max_range_m: f32) -> Self {
        let cells = width as usize * height as usize;
        Self {
            width,
            height,
            min_range_m,
            max_range_m,
            metres: vec![max_range_m; cells],
            normalised: vec![1.0; cells],
            hit: vec![false; cells],
        }
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }
}

/// Turns full-resolution Z16 frames into [`DepthFrame`]s; all buffers are allocated in `new`.
#[derive(Debug, Clone)]
pub struct DepthProcessor {
    config: DepthConfig,
    input_width: u32,
    input_height: u32,
    /// Block boundaries: output column `j` covers input columns `column_bounds[j]..column_bounds[j + 1]`.
    column_bounds: Vec<usize>,
    row_bounds: Vec<usize>,
    /// Valid pixels of the current block, for the percentile.
    scratch: Vec<u16>,
}

impl DepthProcessor {
    /// A processor for `input_width x input_height` frames (the depth stream's resolution).
    pub fn new(
        config: DepthConfig,
        input_width: u32,
        input_height: u32,
    ) -> Result<Self, ConfigIssues> {
        config.validate()?;
        if config.output_width > input_width || config.output_height > input_height {
            return Err(ConfigIssue::expected(
                "output_width x output_height",
                format!("{}x{}", config.output_width, config.output_height),
                format!("at most the input size {input_width}x{input_height} (downsampling only)"),
            )
            .into());
        }
        let bounds = |input: u32, output: u32| -> Vec<usize> {
            (0..=output as usize)
                .map(|j| j * input as usize / output as usize)
                .collect()
        };
        let column_bounds = bounds(input_width, config.output_width);
        let row_bounds = bounds(input_height, config.output_height);
        let widest = column_bounds
            .windows(2)
            .map(|w| w[1] - w[0])
            .max()
            .unwrap_or(0);
        let tallest = row_bounds
            .windows(2)
            .map(|w| w[1] - w[0])
            .max()
            .unwrap_or(0);
        Ok(Self {
            config,
            input_width,
            input_height,
            column_bounds,
            row_bounds,
            scratch: Vec::with_capacity(widest * tallest),
        })
    }

    pub fn config(&self) -> &DepthConfig {
        &self.config
    }

    /// An output frame of the right size, to be reused for every call to [`Self::process`].
    pub fn new_frame(&self) -> DepthFrame {
        DepthFrame::new(
            self.config.output_width,
            self.config.output_height,
            self.config.min_range_m,
            self.config.max_range_m,
        )
    }

    /// Downsamples, clips and normalises one frame into `out` (no allocation).
    pub fn process(
        &mut self,
        image: DepthImageRef<'_>,
        out: &mut DepthFrame,
    ) -> Result<(), PerceptionError> {
        if (image.width, image.height) != (self.input_width, self.input_height) {
            return Err(PerceptionError::FrameSize {
                what: "depth image",
                got_width: image.width,
                got_height: image.height,
                expected_width: self.input_width,
                expected_height: self.input_height,
            });
        }
        let (out_w, out_h) = (self.config.output_width, self.config.output_height);
        if (out.width, out.height) != (out_w, out_h) || out.metres.len() != (out_w * out_h) as usize
        {
            return Err(PerceptionError::FrameSize {
                what: "depth output frame",
                got_width: out.width,
                got_height: out.height,
                expected_width: out_w,
                expected_height: out_h,
            });
        }
        let DepthConfig {
            min_range_m,
            max_range_m,
            depth_unit_m,
            ..
        } = self.config;
        out.min_range_m = min_range_m;
        out.max_range_m = max_range_m;
        let fill = match self.config.invalid_fill {
            InvalidFill::Far => max_range_m,
            InvalidFill::Near => min_range_m,
        };
        let span = max_range_m - min_range_m;
        // A pooled value (None: no valid return) as metres and whether it is a hit.
        let convert = |raw: Option<u16>| match raw {
            Some(raw) => {
                let metres = raw as f32 * depth_unit_m;
                (
                    metres.clamp(min_range_m, max_range_m),
                    metres <= max_range_m,
                )
            }
            None => (fill, false),
        };
        let cells = out
            .metres
            .iter_mut()
            .zip(out.normalised.iter_mut())
            .zip(out.hit.iter_mut());
        let write = |((metres, normalised), hit): ((&mut f32, &mut f32), &mut bool),
                     raw: Option<u16>| {
            (*metres, *hit) = convert(raw);
            *normalised = (*metres - min_range_m) / span;
        };
        if (out_w, out_h) == (self.input_width, self.input_height) {
            // One pixel a block (the training env renders at the output size): its pooled
            // value is the pixel when it is valid, whatever the pooling.
            for (cell, &raw) in cells.zip(image.data) {
                write(cell, (raw != 0).then_some(raw));
            }
            return Ok(());
        }
        let stride = self.input_width as usize;
        let columns = &self.column_bounds;
        let blocks = self.row_bounds.windows(2).flat_map(|rows| {
            columns.windows(2).map(move |columns| BlockRect {
                rows: rows[0]..rows[1],
                columns: columns[0]..columns[1],
            })
        });
        // Row-major, as the cells are.
        for (cell, block) in cells.zip(blocks) {
            let raw = pool_block(&self.config, &mut self.scratch, image.data, stride, block);
            write(cell, raw);
        }
        Ok(())
    }
}

/// The block's pooled raw value, or `None` when too few of its pixels are valid.
fn pool_block(
    config: &DepthConfig,
    scratch: &mut Vec<u16>,
    data: &[u16],
    stride: usize,
    block: BlockRect,
) -> Option<u16> {
    let pixels = block.rows.len() * block.columns.len();
    let needed = ((config.min_valid_fraction * pixels as f32).ceil() as usize).max(1);
    let rows = block
        .rows
        .clone()
        .map(|row| &data[row * stride + block.columns.start..row * stride + block.columns.end]);
    match config.pooling {
        PoolingMethod::Min => {
            let (count, min) = rows
                .flatten()
                .filter(|&&raw| raw != 0)
                .fold((0usize, u16::MAX), |(count, min), &raw| {
                    (count + 1, min.min(raw))
                });
            (count >= needed).then_some(min)
        }
        PoolingMethod::LowPercentile => {
            let max_rank = percentile_rank(config.percentile, pixels);
            if max_rank < SMALL_RANK_LIMIT {
                // Low percentiles need only the few smallest values: keep them sorted; most
                // pixels are rejected with one comparison (measured 1.3x faster than selecting).
                let keep = max_rank + 1;
                let mut smallest = [u16::MAX; SMALL_RANK_LIMIT];
                let (mut kept, mut count) = (0usize, 0usize);
                for &raw in rows.flatten().filter(|&&raw| raw != 0) {
                    count += 1;
                    if kept == keep && raw >= smallest[keep - 1] {
                        continue;
                    }
                    let position = smallest[..kept].partition_point(|&value| value <= raw);
                    let end = kept.min(keep - 1);
                    smallest.copy_within(position..end, position + 1);
                    smallest[position] = raw;
                    kept = (kept + 1).min(keep);
                }
                // The rank for `count` valid pixels is at most `max_rank`, so it was kept.
                (count >= needed).then(|| smallest[percentile_rank(config.percentile, count)])
            } else {
                scratch.clear();
                // Capacity is the largest block, so this never reallocates.
                scratch.extend(rows.flatten().filter(|&&raw| raw != 0));
                if scratch.len() < needed {
                    return None;
                }
                let rank = percentile_rank(config.percentile, scratch.len());
                let (_, value, _) = scratch.select_nth_unstable(rank);
                Some(*value)
            }
        }
    }
}

/// Ranks below this use the small sorted buffer in `pool_block`, larger ones a selection.
const SMALL_RANK_LIMIT: usize = 16;

/// Index of the `percentile`-th percentile among `count` (>= 1) sorted values (nearest rank);
/// never decreases as `count` grows.
fn percentile_rank(percentile: f32, count: usize) -> usize {
    let last = count.saturating_sub(1);
    ((percentile / 100.0 * last as f32).round() as usize).min(last)
}

struct BlockRect {
    rows: std::ops::Range<usize>,
    columns: std::ops::Range<usize>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_metres(frame: &DepthFrame, expected: &[f32]) {
        let close = frame
            .metres
            .iter()
            .zip(expected)
            .all(|(a, b)| (a - b).abs() < 1e-6);
        assert!(
            close && frame.metres.len() == expected.len(),
            "{:?} != {expected:?}",
            frame.metres
        );
    }

    fn config(pooling: PoolingMethod) -> DepthConfig {
        DepthConfig {
            output_width: 2,
            output_height: 1,
            min_range_m: 0.5,
            max_range_m: 4.5,
            pooling,
            percentile: 25.0,
            min_valid_fraction: 0.5,
            ..DepthConfig::default()
        }
    }

    /// A 4x2 frame pooled into two 2x2 blocks.
    fn run(config: DepthConfig, pixels: [u16; 8]) -> DepthFrame {
        let mut processor = DepthProcessor::new(config, 4, 2).unwrap();
        let mut frame = processor.new_frame();
        processor
            .process(DepthImageRef::new(4, 2, &pixels).unwrap(), &mut frame)
            .unwrap();
        frame
    }

    #[test]
    fn at_the_input_size_each_pixel_is_its_own_block() {
        let pixels = [1000, 0, 9000, 300, 2500, 2500, 0, 4500];
        for pooling in [PoolingMethod::Min, PoolingMethod::LowPercentile] {
            let config = DepthConfig {
                output_width: 4,
                output_height: 2,
                invalid_fill: InvalidFill::Far,
                ..config(pooling)
            };
            let frame = run(config, pixels);
            // Holes take the far fill; out of range clamps, and past the far limit is no hit.
            assert_metres(&frame, &[1.0, 4.5, 4.5, 0.5, 2.5, 2.5, 4.5, 4.5]);
            let hits = [true, false, false, true, true, true, false, true];
            assert_eq!(frame.hit, hits);
        }
    }

    #[test]
    fn min_pooling_takes_the_nearest_valid_pixel_and_normalises() {
        // Left block: 1000, 3000, 2000, 0 (hole ignored). Right block: 2500 x 4.
        let frame = run(
            config(PoolingMethod::Min),
            [1000, 3000, 2500, 2500, 2000, 0, 2500, 2500],
        );
        assert_metres(&frame, &[1.0, 2.5]);
        // (1.0 - 0.5) / 4 and (2.5 - 0.5) / 4.
        assert_eq!(frame.normalised, vec![0.125, 0.5]);
        assert_eq!(frame.hit, vec![true, true]);
    }

    #[test]
    fn low_percentile_rejects_a_single_speckle() {
        // Right block: one speckle at 0.6 m among 3 m. Rank round(0.25 * 3) = 1 -> 3 m.
        let pixels = [2000, 2000, 600, 3000, 2000, 2000, 3000, 3000];
        let frame = run(config(PoolingMethod::LowPercentile), pixels);
        assert_metres(&frame, &[2.0, 3.0]);
        assert_metres(&run(config(PoolingMethod::Min), pixels), &[2.0, 0.6]);
    }

    #[test]
    fn percentile_matches_a_full_sort_on_random_blocks() {
        // 848x480 -> 96x54 blocks of 72 to 81 pixels with random holes; percentiles on both
        // sides of the small-rank path.
        let mut state = 0x2545_f491u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state
        };
        let pixels: Vec<u16> = (0..848 * 480)
            .map(|_| match next() % 10 {
                0..=2 => 0,
                _ => 400 + (next() % 9000) as u16,
            })
            .collect();
        let image = DepthImageRef::new(848, 480, &pixels).unwrap();
        for percentile in [0.0, 5.0, 17.0, 50.0, 100.0] {
            let cfg = DepthConfig {
                percentile,
                max_range_m: 20.0,
                ..DepthConfig::default()
            };
            let mut processor = DepthProcessor::new(cfg, 848, 480).unwrap();
            let mut frame = processor.new_frame();
            processor.process(image, &mut frame).unwrap();
            for (cell, &metres) in frame.metres.iter().enumerate() {
                let (row, column) = (cell / 96, cell % 96);
                let mut block: Vec<u16> = (row * 480 / 54..(row + 1) * 480 / 54)
                    .flat_map(|v| (column * 848 / 96..(column + 1) * 848 / 96).map(move |u| (u, v)))
                    .map(|(u, v)| pixels[v * 848 + u])
                    .filter(|&raw| raw != 0)
                    .collect();
                block.sort_unstable();
                let rank = (percentile / 100.0 * (block.len() - 1) as f32).round() as usize;
                let expected = (block[rank] as f32 * 0.001).clamp(0.4, 20.0);
                assert_eq!(metres, expected, "percentile {percentile}, cell {cell}");
            }
        }
    }

    #[test]
    fn holes_and_out_of_range_values_follow_the_config() {
        // Left block: 1 valid pixel of 4 (< 50%) -> hole. Right block: 6 m, beyond the 4.5 m range.
        let pixels = [0, 0, 6000, 6000, 0, 1000, 6000, 6000];
        let far = run(config(PoolingMethod::Min), pixels);
        assert_metres(&far, &[4.5, 4.5]);
        assert_eq!(far.normalised, vec![1.0, 1.0]);
        assert_eq!(far.hit, vec![false, false]);
        let near = run(
            DepthConfig {
                invalid_fill: InvalidFill::Near,
                ..config(PoolingMethod::Min)
            },
            pixels,
        );
        assert_metres(&near, &[0.5, 4.5]);
        assert_eq!(near.hit, vec![false, false]);
        // Closer than the minimum range is clipped but still an obstacle.
        let close = run(config(PoolingMethod::Min), [100; 8]);
        assert_eq!((close.metres[0], close.hit[0]), (0.5, true));
    }

    #[test]
    fn uneven_blocks_cover_every_input_pixel() {
        // 848 -> 96 is not an integer ratio: a near pixel in the last column must still show up.
        let cfg = DepthConfig {
            pooling: PoolingMethod::Min,
            min_valid_fraction: 0.01,
            ..DepthConfig::default()
        };
        let mut processor = DepthProcessor::new(cfg, 848, 480).unwrap();
        let mut pixels = vec![5000u16; 848 * 480];
        pixels[479 * 848 + 847] = 1000;
        let mut frame = processor.new_frame();
        processor
            .process(DepthImageRef::new(848, 480, &pixels).unwrap(), &mut frame)
            .unwrap();
        assert_eq!(frame.metres[96 * 54 - 1], 1.0);
        assert_eq!(frame.metres.iter().filter(|&&m| m == 1.0).count(), 1);
    }

    #[test]
    fn wrong_sizes_are_errors_not_panics() {
        assert!(matches!(
            DepthImageRef::new(4, 2, &[0; 7]),
            Err(PerceptionError::BufferLength {
                got: 7,
                expected: 8,
                ..
            })
        ));
        let mut processor = DepthProcessor::new(config(PoolingMethod::Min), 4, 2).unwrap();
        let mut frame = processor.new_frame();
        let err = processor
            .process(DepthImageRef::new(2, 4, &[0; 8]).unwrap(), &mut frame)
            .unwrap_err();
        assert!(err.to_string().contains("got 2x4, expected 4x2"), "{err}");
        let mut small = DepthFrame::new(1, 1, 0.5, 4.5);
        assert!(processor
            .process(DepthImageRef::new(4, 2, &[0; 8]).unwrap(), &mut small)
            .is_err());
    }

    #[test]
    fn config_validation_names_the_key() {
        let bad = DepthConfig {
            max_range_m: 0.2,
            ..DepthConfig::default()
        };
        let err = bad.validate().unwrap_err();
        assert_eq!(err[0].key, "max_range_m");
        assert!(
            err[0].allowed.contains("min_range_m = 0.4"),
            "{}",
            err[0].allowed
        );
        let bad = DepthConfig {
            percentile: 120.0,
            ..DepthConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err()[0].key, "percentile");
        assert!(DepthProcessor::new(DepthConfig::default(), 64, 48).is_err());
    }
}
