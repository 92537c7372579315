//! Scanpath similarity metrics of Fahimi & Bruce (2021), as tSPM-Net and the GazeLNN paper report
//! them.
//!
//! Conventions shared by every metric:
//! - Coordinates are in the evaluated image's pixels (0-based; the grid metrics clamp anything
//!   outside `0..W` x `0..H` onto the border cells).
//! - The first argument `a` is the **reference** scanpath (ground truth), the second `b` the
//!   **compared** one (the prediction). Only [`tde`] depends on the order.
//! - Distances are Euclidean in pixels. Lower is better for every metric except ScanMatch.
//! - The free functions return `NaN` when either scanpath is empty (no value is defined);
//!   [`score_pair`] turns that into an error instead.

use serde::Serialize;

/// One fixation: position in pixels and duration in milliseconds (`NaN` when unknown, as for a
/// model's predictions; ScanMatch's temporal binning then counts it once).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fixation {
    pub x: f64,
    pub y: f64,
    pub duration_ms: f64,
}

impl Fixation {
    pub fn new(x: f64, y: f64, duration_ms: f64) -> Self {
        Self { x, y, duration_ms }
    }

    /// A fixation without a known duration.
    pub fn at(x: f64, y: f64) -> Self {
        Self::new(x, y, f64::NAN)
    }

    fn point(&self) -> [f64; 2] {
        [self.x, self.y]
    }
}

/// The metrics, in the order of the paper's table and of the JSON output.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Metric {
    ScanMatch,
    Levenshtein,
    Hausdorff,
    Frechet,
    Dtw,
    FastDtw,
    Tde,
}

impl Metric {
    pub const ALL: [Metric; 7] = [
        Metric::ScanMatch,
        Metric::Levenshtein,
        Metric::Hausdorff,
        Metric::Frechet,
        Metric::Dtw,
        Metric::FastDtw,
        Metric::Tde,
    ];

    /// Each metric's JSON key and table column title, in the order of [`Metric::ALL`].
    const NAMES: [(&'static str, &'static str); 7] = [
        ("scanmatch", "ScanMatch"),
        ("levenshtein", "Levenshtein"),
        ("hausdorff", "Hausdorff"),
        ("frechet", "Fréchet"),
        ("dtw", "DTW"),
        ("fastdtw", "FastDTW"),
        ("tde", "TDE"),
    ];

    /// The key used in JSON output.
    pub fn key(self) -> &'static str {
        Self::NAMES[self as usize].0
    }

    /// The column title used in tables.
    pub fn label(self) -> &'static str {
        Self::NAMES[self as usize].1
    }

    pub fn higher_is_better(self) -> bool {
        matches!(self, Metric::ScanMatch)
    }
}

/// Parameters of every metric. [`MetricConfig::new`] gives the paper's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MetricConfig {
    /// Image width in pixels (the grid's extent).
    pub width: f64,
    /// Image height in pixels.
    pub height: f64,
    /// Grid columns for Levenshtein and ScanMatch (12).
    pub grid_cols: u32,
    /// Grid rows (8).
    pub grid_rows: u32,
    /// ScanMatch substitution threshold in grid cells (3.5).
    pub scanmatch_threshold: f64,
    /// ScanMatch gap value (0).
    pub scanmatch_gap: f64,
    /// ScanMatch temporal bin in ms; `None` (the default) gives one symbol per fixation.
    pub scanmatch_bin_ms: Option<f64>,
    /// TDE embedding length (3).
    pub tde_k: usize,
    /// FastDTW radius (1).
    pub fastdtw_radius: usize,
}

impl MetricConfig {
    pub fn new(width: f64, height: f64) -> Self {
        Self {
            width,
            height,
            grid_cols: 12,
            grid_rows: 8,
            scanmatch_threshold: 3.5,
            scanmatch_gap: 0.0,
            scanmatch_bin_ms: None,
            tde_k: 3,
            fastdtw_radius: 1,
        }
    }
}

/// All metrics of one pair; field order is the JSON order of `gazepilot metrics`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Scores {
    pub levenshtein: u32,
    pub scanmatch: f64,
    pub hausdorff: f64,
    pub frechet: f64,
    pub dtw: f64,
    pub fastdtw: f64,
    pub tde: f64,
}

impl Scores {
    pub fn get(&self, metric: Metric) -> f64 {
        match metric {
            Metric::ScanMatch => self.scanmatch,
            Metric::Levenshtein => f64::from(self.levenshtein),
            Metric::Hausdorff => self.hausdorff,
            Metric::Frechet => self.frechet,
            Metric::Dtw => self.dtw,
            Metric::FastDtw => self.fastdtw,
            Metric::Tde => self.tde,
        }
    }
}

/// Why a pair cannot be scored.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MetricError {
    #[error("the {which} scanpath is empty; every metric needs at least one fixation")]
    Empty { which: &'static str },
    #[error("the {which} scanpath's fixation {index} has a non-finite position ({x}, {y})")]
    NonFinite {
        which: &'static str,
        index: usize,
        x: f64,
        y: f64,
    },
    #[error("image size {width} x {height} must be positive and finite")]
    BadImageSize { width: f64, height: f64 },
}

fn validate(which: &'static str, path: &[Fixation]) -> Result<(), MetricError> {
    if path.is_empty() {
        return Err(MetricError::Empty { which });
    }
    match path
        .iter()
        .position(|f| !f.x.is_finite() || !f.y.is_finite())
    {
        Some(index) => Err(MetricError::NonFinite {
            which,
            index,
            x: path[index].x,
            y: path[index].y,
        }),
        None => Ok(()),
    }
}

/// Scores `b` (compared) against `a` (reference) with every metric.
pub fn score_pair(
    a: &[Fixation],
    b: &[Fixation],
    cfg: &MetricConfig,
) -> Result<Scores, MetricError> {
    if !(cfg.width > 0.0 && cfg.height > 0.0 && cfg.width.is_finite() && cfg.height.is_finite()) {
        return Err(MetricError::BadImageSize {
            width: cfg.width,
            height: cfg.height,
        });
    }
    validate("reference (a)", a)?;
    validate("compared (b)", b)?;
    let pa: Vec<[f64; 2]> = a.iter().map(Fixation::point).collect();
    let pb: Vec<[f64; 2]> = b.iter().map(Fixation::point).collect();
    let plain_a = grid_sequence(a, cfg, None);
    let plain_b = grid_sequence(b, cfg, None);
    let scanmatch = match cfg.scanmatch_bin_ms {
        None => scanmatch(&plain_a, &plain_b, cfg),
        Some(bin) => scanmatch(
            &grid_sequence(a, cfg, Some(bin)),
            &grid_sequence(b, cfg, Some(bin)),
            cfg,
        ),
    };
    Ok(Scores {
        levenshtein: levenshtein(&plain_a, &plain_b) as u32,
        scanmatch,
        hausdorff: hausdorff(&pa, &pb),
        frechet: frechet(&pa, &pb),
        dtw: dtw(&pa, &pb),
        fastdtw: fastdtw(&pa, &pb, cfg.fastdtw_radius),
        tde: tde(&pa, &pb, cfg.tde_k),
    })
}

/// The grid cell of a coordinate: `floor(v * bins / extent)`, clamped to `0..bins`.
fn grid_index(v: f64, extent: f64, bins: u32) -> u32 {
    let cell = (v * f64::from(bins) / extent).floor();
    if cell.is_nan() || cell < 0.0 {
        0
    } else {
        (cell as u32).min(bins - 1)
    }
}

/// Turns fixations into grid symbols `row * cols + col` with column `floor(x * cols / W)` and
/// row `floor(y * rows / H)`, one symbol per fixation. With `bin_ms`, each fixation is repeated
/// `round(duration / bin)` times (ties to even, as ScanMatch/GazeParser round), so fixations
/// shorter than half a bin vanish; a fixation of unknown duration counts once.
pub fn grid_sequence(path: &[Fixation], cfg: &MetricConfig, bin_ms: Option<f64>) -> Vec<u16> {
    let cols = cfg.grid_cols.max(1);
    let rows = cfg.grid_rows.max(1);
    let mut out = Vec::with_capacity(path.len());
    for f in path {
        let symbol = grid_index(f.y, cfg.height, rows) * cols + grid_index(f.x, cfg.width, cols);
        let repeats = match bin_ms {
            Some(bin) if bin > 0.0 && f.duration_ms.is_finite() => {
                (f.duration_ms / bin).round_ties_even().max(0.0) as usize
            }
            _ => 1,
        };
        out.extend(std::iter::repeat_n(symbol as u16, repeats));
    }
    out
}

/// Levenshtein (edit) distance between two symbol strings: insertions, deletions and
/// substitutions all cost 1. Symmetric; 0 exactly when the strings are equal; at most
/// `max(n, m)`.
pub fn levenshtein(a: &[u16], b: &[u16]) -> usize {
    // One row of the classic DP table at a time.
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, &sa) in a.iter().enumerate() {
        let mut diagonal = row[0];
        row[0] = i + 1;
        for (j, &sb) in b.iter().enumerate() {
            let substitute = diagonal + usize::from(sa != sb);
            diagonal = row[j + 1];
            row[j + 1] = substitute.min(row[j] + 1).min(diagonal + 1);
        }
    }
    row[b.len()]
}

/// ScanMatch (Cristino et al. 2010) without temporal binning unless the symbols were binned:
/// Needleman-Wunsch with substitution score `threshold - d` (d = Euclidean distance between the
/// two symbols' grid cells, in cells) and a constant gap value; the score is the largest value in
/// the alignment matrix divided by `threshold * max(n, m)`. 1 means identical; with gap 0 it is
/// never below 0. Symmetric. Two empty sequences score 1, one empty sequence 0.
pub fn scanmatch(a: &[u16], b: &[u16], cfg: &MetricConfig) -> f64 {
    if a.is_empty() || b.is_empty() {
        return if a.len() == b.len() { 1.0 } else { 0.0 };
    }
    let cols = cfg.grid_cols.max(1);
    let threshold = cfg.scanmatch_threshold;
    let gap = cfg.scanmatch_gap;
    let substitution = |sa: u16, sb: u16| {
        let (ra, ca) = (u32::from(sa) / cols, u32::from(sa) % cols);
        let (rb, cb) = (u32::from(sb) / cols, u32::from(sb) % cols);
        let dr = f64::from(ra) - f64::from(rb);
        let dc = f64::from(ca) - f64::from(cb);
        threshold - (dr * dr + dc * dc).sqrt()
    };
    // F[i][j] over the (n+1) x (m+1) matrix; borders hold the accumulated gap (ScanMatch's
    // MATLAB and GazeParser use gap * (i + 1), irrelevant for gap 0 but kept for fidelity).
    let m = b.len();
    let mut previous: Vec<f64> = (0..=m).map(|j| gap * (j as f64 + 1.0)).collect();
    let mut current = vec![0.0; m + 1];
    let mut best = previous.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    for (i, &sa) in a.iter().enumerate() {
        current[0] = gap * (i as f64 + 2.0);
        best = best.max(current[0]);
        for (j, &sb) in b.iter().enumerate() {
            let matched = previous[j] + substitution(sa, sb);
            let deleted = previous[j + 1] + gap;
            let inserted = current[j] + gap;
            current[j + 1] = matched.max(inserted).max(deleted);
            best = best.max(current[j + 1]);
        }
        std::mem::swap(&mut previous, &mut current);
    }
    best / (threshold * a.len().max(b.len()) as f64)
}

fn distance(p: [f64; 2], q: [f64; 2]) -> f64 {
    (p[0] - q[0]).hypot(p[1] - q[1])
}

/// The largest distance from a point of `from` to its nearest point of `to`.
pub fn directed_hausdorff(from: &[[f64; 2]], to: &[[f64; 2]]) -> f64 {
    if from.is_empty() || to.is_empty() {
        return f64::NAN;
    }
    from.iter()
        .map(|&p| {
            to.iter()
                .map(|&q| distance(p, q))
                .fold(f64::INFINITY, f64::min)
        })
        .fold(0.0, f64::max)
}

/// Symmetric Hausdorff distance: `max(h(a, b), h(b, a))`, as scipy's `directed_hausdorff` both
/// ways.
pub fn hausdorff(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    directed_hausdorff(a, b).max(directed_hausdorff(b, a))
}

/// Discrete Fréchet distance (Eiter & Mannila 1994): the shortest leash over monotone couplings
/// of the two fixation sequences. Symmetric; at least the Hausdorff distance.
pub fn frechet(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    if a.is_empty() || b.is_empty() {
        return f64::NAN;
    }
    let m = b.len();
    let mut previous = vec![f64::INFINITY; m];
    let mut current = vec![0.0; m];
    for (i, &p) in a.iter().enumerate() {
        for (j, &q) in b.iter().enumerate() {
            let d = distance(p, q);
            let reach = match (i, j) {
                (0, 0) => 0.0,
                (0, _) => current[j - 1],
                (_, 0) => previous[0],
                _ => previous[j].min(previous[j - 1]).min(current[j - 1]),
            };
            current[j] = reach.max(d);
        }
        std::mem::swap(&mut previous, &mut current);
    }
    previous[m - 1]
}

/// Exact dynamic time warping: the smallest sum of Euclidean distances along a monotone,
/// continuous warping path from (0, 0) to (n-1, m-1) (steps (1,0), (0,1), (1,1)). Symmetric.
pub fn dtw(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    if a.is_empty() || b.is_empty() {
        return f64::NAN;
    }
    let m = b.len();
    let mut previous = vec![f64::INFINITY; m + 1];
    let mut current = vec![f64::INFINITY; m + 1];
    previous[0] = 0.0;
    for &p in a {
        current[0] = f64::INFINITY;
        for (j, &q) in b.iter().enumerate() {
            current[j + 1] = distance(p, q) + previous[j].min(previous[j + 1]).min(current[j]);
        }
        std::mem::swap(&mut previous, &mut current);
    }
    previous[m]
}

/// FastDTW (Salvador & Chan 2007) with Euclidean point distance, a faithful port of the PyPI
/// `fastdtw` 0.3.4 package (including its tie-breaking: up, then left, then diagonal), so values
/// match it exactly. Coarsens by averaging pairs (dropping an odd last point), solves exactly
/// once a side is shorter than `radius + 2`, and refines inside the projected path widened by
/// `radius`. Always at least the exact [`dtw`]; equal to it for short scanpaths.
pub fn fastdtw(a: &[[f64; 2]], b: &[[f64; 2]], radius: usize) -> f64 {
    if a.is_empty() || b.is_empty() {
        return f64::NAN;
    }
    fastdtw_recursive(a, b, radius).0
}

fn fastdtw_recursive(a: &[[f64; 2]], b: &[[f64; 2]], radius: usize) -> (f64, Vec<(usize, usize)>) {
    let min_size = radius + 2;
    if a.len() < min_size || b.len() < min_size {
        return windowed_dtw(a, b, None);
    }
    let half = |x: &[[f64; 2]]| -> Vec<[f64; 2]> {
        x.chunks_exact(2)
            .map(|w| [(w[0][0] + w[1][0]) / 2.0, (w[0][1] + w[1][1]) / 2.0])
            .collect()
    };
    let (_, coarse_path) = fastdtw_recursive(&half(a), &half(b), radius);
    let window = expand_window(&coarse_path, a.len(), b.len(), radius);
    windowed_dtw(a, b, Some(&window))
}

/// The coarse path widened by `radius` and projected onto the finer grid, as row-major cells;
/// each row keeps the first contiguous run at or after the previous row's start (fastdtw's rule).
fn expand_window(
    path: &[(usize, usize)],
    n: usize,
    m: usize,
    radius: usize,
) -> Vec<(usize, usize)> {
    let r = radius as i64;
    let mut marked = vec![false; n * m];
    for &(i, j) in path {
        for di in -r..=r {
            for dj in -r..=r {
                let (ci, cj) = (i as i64 + di, j as i64 + dj);
                if ci < 0 || cj < 0 {
                    continue;
                }
                for (fi, fj) in [
                    (2 * ci, 2 * cj),
                    (2 * ci, 2 * cj + 1),
                    (2 * ci + 1, 2 * cj),
                    (2 * ci + 1, 2 * cj + 1),
                ] {
                    if (fi as usize) < n && (fj as usize) < m {
                        marked[fi as usize * m + fj as usize] = true;
                    }
                }
            }
        }
    }
    let mut window = Vec::new();
    let mut start = 0;
    for i in 0..n {
        let mut new_start = None;
        for j in start..m {
            if marked[i * m + j] {
                window.push((i, j));
                new_start.get_or_insert(j);
            } else if new_start.is_some() {
                break;
            }
        }
        start = new_start.unwrap_or(start);
    }
    window
}

/// DTW restricted to `window` (all cells when `None`), returning the cost and the warping path.
fn windowed_dtw(
    a: &[[f64; 2]],
    b: &[[f64; 2]],
    window: Option<&[(usize, usize)]>,
) -> (f64, Vec<(usize, usize)>) {
    let (n, m) = (a.len(), b.len());
    let stride = m + 1;
    // cost[(i, j)] and the predecessor of cell (i, j) in 1-based DP coordinates.
    let mut cost = vec![f64::INFINITY; (n + 1) * stride];
    let mut parent = vec![(0usize, 0usize); (n + 1) * stride];
    cost[0] = 0.0;
    let mut visit = |i: usize, j: usize| {
        let (i, j) = (i + 1, j + 1);
        let d = distance(a[i - 1], b[j - 1]);
        // Candidates in fastdtw's order; `<` keeps the first of equal costs like Python's min.
        let mut best = (cost[(i - 1) * stride + j], (i - 1, j));
        for candidate in [
            (cost[i * stride + j - 1], (i, j - 1)),
            (cost[(i - 1) * stride + j - 1], (i - 1, j - 1)),
        ] {
            if candidate.0 < best.0 {
                best = candidate;
            }
        }
        cost[i * stride + j] = best.0 + d;
        parent[i * stride + j] = best.1;
    };
    match window {
        Some(cells) => cells.iter().for_each(|&(i, j)| visit(i, j)),
        None => (0..n).for_each(|i| (0..m).for_each(|j| visit(i, j))),
    }
    let mut path = Vec::with_capacity(n + m);
    let (mut i, mut j) = (n, m);
    while i != 0 || j != 0 {
        path.push((i - 1, j - 1));
        (i, j) = parent[i * stride + j];
        if path.len() > n + m {
            break; // unreachable for a connected window; guards against a malformed one
        }
    }
    path.reverse();
    (cost[n * stride + m], path)
}

/// Time-delay embedding distance (Wang et al. 2011, as in Fahimi & Bruce 2021): for each window
/// of `k` consecutive fixations of `b` (the compared scanpath), the smallest distance to any
/// window of `k` fixations of `a` (the reference), where the distance of two windows is the
/// Frobenius norm of their difference divided by `k`; the result is the mean over `b`'s windows.
/// **Asymmetric**: `tde(a, b)` asks how well `a` explains each piece of `b`. When a scanpath has
/// fewer than `k` fixations, `k` shrinks to the shorter length.
pub fn tde(a: &[[f64; 2]], b: &[[f64; 2]], k: usize) -> f64 {
    if a.is_empty() || b.is_empty() {
        return f64::NAN;
    }
    let k = k.max(1).min(a.len()).min(b.len());
    let window_distance = |wa: &[[f64; 2]], wb: &[[f64; 2]]| {
        let squared: f64 = wa
            .iter()
            .zip(wb)
            .map(|(p, q)| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2))
            .sum();
        squared.sqrt() / k as f64
    };
    let windows_b = b.windows(k);
    let count = windows_b.len();
    let total: f64 = windows_b
        .map(|wb| {
            a.windows(k)
                .map(|wa| window_distance(wa, wb))
                .fold(f64::INFINITY, f64::min)
        })
        .sum();
    total / count as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn metrics_are_listed_in_declaration_order_with_their_names() {
        for (index, metric) in Metric::ALL.into_iter().enumerate() {
            assert_eq!(metric as usize, index);
        }
        assert_eq!(Metric::Frechet.key(), "frechet");
        assert_eq!(Metric::Frechet.label(), "Fréchet");
    }

    fn pts(v: &[(f64, f64)]) -> Vec<[f64; 2]> {
        v.iter().map(|&(x, y)| [x, y]).collect()
    }

    fn fix(v: &[(f64, f64)]) -> Vec<Fixation> {
        v.iter().map(|&(x, y)| Fixation::new(x, y, 200.0)).collect()
    }

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-9, "{a} != {b}");
    }

    #[test]
    fn grid_symbols_follow_floor_convention_and_clamp() {
        let cfg = MetricConfig::new(120.0, 80.0); // 10 px per cell both ways
        let path = fix(&[
            (0.0, 0.0),
            (9.99, 9.99),
            (10.0, 0.0),
            (119.9, 79.9),
            (500.0, -3.0),
        ]);
        assert_eq!(grid_sequence(&path, &cfg, None), vec![0, 0, 1, 95, 11]);
    }

    #[test]
    fn temporal_binning_repeats_by_rounded_duration() {
        let cfg = MetricConfig::new(120.0, 80.0);
        let path = vec![
            Fixation::new(5.0, 5.0, 250.0),  // 2.5 bins -> 2 (ties to even)
            Fixation::new(15.0, 5.0, 40.0),  // 0.4 bins -> vanishes
            Fixation::new(25.0, 5.0, 310.0), // 3.1 bins -> 3
            Fixation::at(35.0, 5.0),         // unknown duration -> once
        ];
        assert_eq!(
            grid_sequence(&path, &cfg, Some(100.0)),
            vec![0, 0, 2, 2, 2, 3]
        );
    }

    #[test]
    fn levenshtein_hand_cases() {
        assert_eq!(levenshtein(&[1, 2, 3], &[1, 2, 3]), 0);
        assert_eq!(levenshtein(&[1, 2, 3], &[1, 5, 3]), 1);
        assert_eq!(levenshtein(&[1, 2, 3], &[2, 3]), 1);
        assert_eq!(levenshtein(&[], &[4, 4]), 2);
        // kitten -> sitting is 3.
        let kitten: Vec<u16> = "kitten".bytes().map(u16::from).collect();
        let sitting: Vec<u16> = "sitting".bytes().map(u16::from).collect();
        assert_eq!(levenshtein(&kitten, &sitting), 3);
    }

    #[test]
    fn scanmatch_hand_cases() {
        let cfg = MetricConfig::new(120.0, 80.0);
        close(scanmatch(&[0, 13, 40], &[0, 13, 40], &cfg), 1.0);
        // One cell apart horizontally: each match scores 3.5 - 1 = 2.5.
        // Aligning 0-1 and 1-2 (2.5 + 2.5) beats gapping around the exact 1-1 match (3.5).
        close(scanmatch(&[0, 1], &[1, 2], &cfg), 5.0 / 7.0);
        // Far apart cells give negative substitutions; gap 0 keeps the score at 0.
        close(scanmatch(&[0], &[95], &cfg), 0.0);
        // Different lengths normalise by the longer: [5] inside [5, 90, 90].
        close(scanmatch(&[5], &[5, 90, 90], &cfg), 3.5 / (3.5 * 3.0));
    }

    #[test]
    fn distance_metrics_hand_cases() {
        let a = pts(&[(0.0, 0.0), (10.0, 0.0)]);
        let b = pts(&[(0.0, 3.0), (10.0, 4.0), (20.0, 4.0)]);
        // Hausdorff: b's (20,4) is sqrt(116) from (10,0).
        close(hausdorff(&a, &b), 116f64.sqrt());
        close(directed_hausdorff(&a, &b), 4.0);
        // Fréchet: couplings must end at (10,0)-(20,4) = sqrt(116).
        close(frechet(&a, &b), 116f64.sqrt());
        // DTW: 3 + 4 + sqrt(116).
        close(dtw(&a, &b), 7.0 + 116f64.sqrt());
        // Short sequences: FastDTW solves exactly.
        close(fastdtw(&a, &b, 1), dtw(&a, &b));
        // Fréchet on a classic pair where it differs from Hausdorff.
        let p = pts(&[(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)]);
        let q = pts(&[(2.0, 0.0), (1.0, 0.0), (0.0, 0.0)]);
        close(hausdorff(&p, &q), 0.0);
        close(frechet(&p, &q), 2.0);
    }

    #[test]
    fn tde_hand_case_and_asymmetry() {
        let a = pts(&[(0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (9.0, 9.0)]);
        let b = pts(&[(0.0, 0.0), (0.0, 0.0), (3.0, 4.0)]);
        // b has one 3-window; a's best window is the all-zero one: ||(3,4)|| / 3 = 5/3.
        close(tde(&a, &b, 3), 5.0 / 3.0);
        // Reversed: a's two windows, each against b's only window.
        let w1 = 25f64.sqrt() / 3.0;
        let w2 = ((3f64 - 9.0).powi(2) + (4f64 - 9.0).powi(2) + 0.0).sqrt() / 3.0;
        close(tde(&b, &a, 3), (w1 + w2) / 2.0);
        // Too short for k: k shrinks to the shorter length.
        close(tde(&pts(&[(0.0, 0.0)]), &b, 3), (0.0 + 0.0 + 5.0) / 3.0);
    }

    #[test]
    fn fastdtw_matches_exact_dtw_on_a_monotone_pair_and_bounds_it() {
        let a: Vec<[f64; 2]> = (0..16).map(|i| [i as f64 * 10.0, 0.0]).collect();
        let b: Vec<[f64; 2]> = (0..16).map(|i| [i as f64 * 10.0, 5.0]).collect();
        close(fastdtw(&a, &b, 1), 16.0 * 5.0);
        close(dtw(&a, &b), 16.0 * 5.0);
    }

    #[test]
    fn score_pair_rejects_bad_input() {
        let cfg = MetricConfig::new(800.0, 600.0);
        let ok = fix(&[(1.0, 1.0)]);
        assert_eq!(
            score_pair(&[], &ok, &cfg),
            Err(MetricError::Empty {
                which: "reference (a)"
            })
        );
        let bad = vec![Fixation::new(1.0, f64::NAN, 1.0)];
        assert!(matches!(
            score_pair(&ok, &bad, &cfg),
            Err(MetricError::NonFinite {
                which: "compared (b)",
                index: 0,
                ..
            })
        ));
        assert!(score_pair(&ok, &ok, &MetricConfig::new(0.0, 600.0)).is_err());
    }

    fn scanpath() -> impl Strategy<Value = Vec<Fixation>> {
        prop::collection::vec((0.0..800.0f64, 0.0..600.0f64, 50.0..600.0f64), 1..14).prop_map(|v| {
            v.into_iter()
                .map(|(x, y, d)| Fixation::new(x, y, d))
                .collect()
        })
    }

    proptest! {
        #[test]
        fn self_comparison_is_perfect(a in scanpath(), bin in prop::option::of(20.0..200.0f64)) {
            let mut cfg = MetricConfig::new(800.0, 600.0);
            cfg.scanmatch_bin_ms = bin;
            let s = score_pair(&a, &a, &cfg).unwrap();
            prop_assert_eq!(s.levenshtein, 0);
            prop_assert!((s.scanmatch - 1.0).abs() < 1e-12);
            prop_assert_eq!(s.hausdorff, 0.0);
            prop_assert_eq!(s.frechet, 0.0);
            prop_assert_eq!(s.dtw, 0.0);
            prop_assert_eq!(s.fastdtw, 0.0);
            prop_assert_eq!(s.tde, 0.0);
        }

        #[test]
        fn symmetric_metrics_are_symmetric(a in scanpath(), b in scanpath()) {
            let cfg = MetricConfig::new(800.0, 600.0);
            let ab = score_pair(&a, &b, &cfg).unwrap();
            let ba = score_pair(&b, &a, &cfg).unwrap();
            prop_assert_eq!(ab.levenshtein, ba.levenshtein);
            prop_assert!((ab.scanmatch - ba.scanmatch).abs() < 1e-12);
            prop_assert_eq!(ab.hausdorff, ba.hausdorff);
            prop_assert!((ab.frechet - ba.frechet).abs() < 1e-9);
            prop_assert!((ab.dtw - ba.dtw).abs() < 1e-9);
        }

        #[test]
        fn bounds_hold(a in scanpath(), b in scanpath()) {
            let cfg = MetricConfig::new(800.0, 600.0);
            let s = score_pair(&a, &b, &cfg).unwrap();
            let diagonal = 1000.0;
            prop_assert!((0.0..=1.0 + 1e-12).contains(&s.scanmatch));
            prop_assert!(s.levenshtein as usize <= a.len().max(b.len()));
            prop_assert!(s.levenshtein as usize >= a.len().abs_diff(b.len()));
            prop_assert!(s.hausdorff <= diagonal);
            // Every coupling contains the Hausdorff pairs; DTW sums at least the Fréchet leash.
            prop_assert!(s.frechet + 1e-9 >= s.hausdorff);
            prop_assert!(s.dtw + 1e-9 >= s.frechet);
            prop_assert!(s.fastdtw + 1e-9 >= s.dtw);
            prop_assert!(s.tde >= 0.0 && s.tde <= diagonal);
        }
    }
}
