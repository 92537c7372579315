//! Which objects each tile of a rendered frame can show: every object's bounding box tested
//! against the view frustum of each 8x8-pixel tile, so that a pixel's ray is tested against the
//! few objects its tile can see, nearest first, instead of walking the world.
//!
//! The test is conservative: a box is left out only when it lies wholly outside one of the
//! tile's planes, so every object a pixel ray of the tile can hit is in the tile's list.

use nalgebra::Vector3;

use super::geometry::Aabb;
use super::world::World;

/// Tile side in pixels.
pub const TILE_PX: usize = 8;

/// One candidate: the object's index, a lower bound of the optical-axis depth at which a ray
/// of its tile can meet it (the renderer's rays have a forward component of 1, so their t is
/// that depth), and its rank, which breaks ties between equally near hits: the lower wins, as
/// the first of them would in the frame's nearest-first order (ranks start at 1; the floor and
/// the ceiling, 0, win every tie).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub object: u32,
    pub nearest: f64,
    pub rank: u32,
}

/// The camera's frame for one image: position and orthonormal axes, and the ray offsets of the
/// pixel edges (`column_edges[u]` is the left edge of column u, times 1 / fx; rows likewise).
pub struct View<'a> {
    pub origin: Vector3<f64>,
    pub right: Vector3<f64>,
    pub down: Vector3<f64>,
    pub forward: Vector3<f64>,
    pub column_edges: &'a [f64],
    pub row_edges: &'a [f64],
}

/// The candidates of every tile, rebuilt for each frame into buffers kept between frames.
#[derive(Debug, Clone, Default)]
pub struct TileLists {
    candidates: Vec<Candidate>,
    /// Where each tile's run of `candidates` starts (one more entry than tiles).
    starts: Vec<usize>,
    /// The objects in the whole image's frustum with their bounds, the tiles' starting point.
    in_frame: Vec<(Candidate, Aabb)>,
    tiles_x: usize,
}

impl TileLists {
    /// Fills the lists for `world` seen through `view`.
    pub fn build(&mut self, world: &World, view: &View<'_>) {
        let (width, height) = (view.column_edges.len() - 1, view.row_edges.len() - 1);
        self.tiles_x = width.div_ceil(TILE_PX);
        let tiles_y = height.div_ceil(TILE_PX);
        let whole = Frustum::new(view, [0, width], [0, height]);
        self.in_frame.clear();
        for (index, object) in world.objects.iter().enumerate() {
            let bounds = object.shape.bounds();
            if whole.may_contain(&bounds) {
                let candidate = Candidate {
                    object: index as u32,
                    nearest: whole.nearest_depth(&bounds),
                    rank: 0,
                };
                self.in_frame.push((candidate, bounds));
            }
        }
        // The frame's nearest-first order gives the ranks.
        self.in_frame.sort_by(|(a, _), (b, _)| {
            a.nearest
                .total_cmp(&b.nearest)
                .then(a.object.cmp(&b.object))
        });
        for (rank, (candidate, _)) in self.in_frame.iter_mut().enumerate() {
            candidate.rank = rank as u32 + 1;
        }
        self.candidates.clear();
        self.starts.clear();
        for ty in 0..tiles_y {
            let rows = [ty * TILE_PX, ((ty + 1) * TILE_PX).min(height)];
            for tx in 0..self.tiles_x {
                let columns = [tx * TILE_PX, ((tx + 1) * TILE_PX).min(width)];
                let tile = Frustum::new(view, columns, rows);
                let directions = DirectionRange::of(view, columns, rows);
                let start = self.candidates.len();
                self.starts.push(start);
                for (candidate, bounds) in &self.in_frame {
                    // An infinite bound: no ray of the tile points towards the box at all.
                    let entry = directions.entry_bound(&view.origin, bounds);
                    if entry.is_finite() && tile.may_contain(bounds) {
                        self.candidates.push(Candidate {
                            nearest: candidate.nearest.max(entry),
                            ..*candidate
                        });
                    }
                }
                // Nearest first within the tile, so that a ray can stop at the first candidate
                // beyond its hit: an object that the frame's order puts first (a wall beside
                // the camera) may lie far behind what this tile's rays meet.
                self.candidates[start..]
                    .sort_by(|a, b| a.nearest.total_cmp(&b.nearest).then(a.rank.cmp(&b.rank)));
            }
        }
        self.starts.push(self.candidates.len());
    }

    /// The candidates of tile (tx, ty) (pixels `TILE_PX * tx ..` and `TILE_PX * ty ..`),
    /// nearest first.
    pub fn tile(&self, tx: usize, ty: usize) -> &[Candidate] {
        let tile = ty * self.tiles_x + tx;
        &self.candidates[self.starts[tile]..self.starts[tile + 1]]
    }
}

/// The range of each world component of the ray directions through a pixel rectangle (the
/// directions are `forward + a right + b down` with a and b between the rectangle's edges, so
/// each component is extreme at a corner).
struct DirectionRange {
    low: Vector3<f64>,
    high: Vector3<f64>,
}

impl DirectionRange {
    /// Widening of the range: the renderer sums the same terms in another order.
    const SLACK: f64 = 1e-12;

    fn of(view: &View<'_>, columns: [usize; 2], rows: [usize; 2]) -> Self {
        let (a0, a1) = (view.column_edges[columns[0]], view.column_edges[columns[1]]);
        let (b0, b1) = (view.row_edges[rows[0]], view.row_edges[rows[1]]);
        let (mut low, mut high) = (view.forward, view.forward);
        for k in 0..3 {
            let (ra, rb) = (view.right[k] * a0, view.right[k] * a1);
            let (da, db) = (view.down[k] * b0, view.down[k] * b1);
            low[k] += ra.min(rb) + da.min(db) - Self::SLACK;
            high[k] += ra.max(rb) + da.max(db) + Self::SLACK;
        }
        Self { low, high }
    }

    /// A lower bound of the t at which any of these rays from `origin` enters `bounds`: on
    /// each axis where the origin lies outside the box's slab, the slab's near face is reached
    /// no sooner than along the direction with the largest component towards it (infinite when
    /// none points towards it). Shrunk a little, so that rounding never makes it exceed a hit.
    fn entry_bound(&self, origin: &Vector3<f64>, bounds: &Aabb) -> f64 {
        let mut bound: f64 = 0.0;
        for k in 0..3 {
            let axis = if origin[k] < bounds.min[k] {
                let towards = self.high[k];
                if towards > 0.0 {
                    (bounds.min[k] - origin[k]) / towards
                } else {
                    f64::INFINITY
                }
            } else if origin[k] > bounds.max[k] {
                let towards = self.low[k];
                if towards < 0.0 {
                    (bounds.max[k] - origin[k]) / towards
                } else {
                    f64::INFINITY
                }
            } else {
                0.0
            };
            bound = bound.max(axis);
        }
        bound * (1.0 - 1e-9) - 1e-9
    }
}

/// A pixel rectangle's view frustum: four planes through the camera and the image plane's
/// forward half-space, each as a normal that points inside.
struct Frustum {
    origin: Vector3<f64>,
    forward: Vector3<f64>,
    planes: [Vector3<f64>; 5],
}

impl Frustum {
    fn new(view: &View<'_>, columns: [usize; 2], rows: [usize; 2]) -> Self {
        let (a0, a1) = (view.column_edges[columns[0]], view.column_edges[columns[1]]);
        let (b0, b1) = (view.row_edges[rows[0]], view.row_edges[rows[1]]);
        let f = view.forward;
        // A point x right, y down, z forward of the camera is inside when a0 <= x / z <= a1
        // and b0 <= y / z <= b1, i.e. x - a0 z >= 0, a1 z - x >= 0, and so on.
        Self {
            origin: view.origin,
            forward: f,
            planes: [
                view.right - f * a0,
                f * a1 - view.right,
                view.down - f * b0,
                f * b1 - view.down,
                f,
            ],
        }
    }

    /// False only when the box lies wholly outside one plane.
    fn may_contain(&self, bounds: &Aabb) -> bool {
        // A millimetre of slack: rounding must never cull a box that a pixel ray grazes.
        self.planes
            .iter()
            .all(|n| farthest_along(n, bounds, &self.origin) >= -1e-3 * n.norm())
    }

    /// The smallest optical-axis depth of the box's corners (negative when it reaches behind
    /// the camera): no ray of the frustum meets the box closer than this.
    fn nearest_depth(&self, bounds: &Aabb) -> f64 {
        -farthest_along(&-self.forward, bounds, &self.origin)
    }
}

/// The largest `n . (corner - origin)` over the box's corners.
fn farthest_along(n: &Vector3<f64>, bounds: &Aabb, origin: &Vector3<f64>) -> f64 {
    (0..3)
        .map(|i| {
            let (lo, hi) = (bounds.min[i] - origin[i], bounds.max[i] - origin[i]);
            (n[i] * lo).max(n[i] * hi)
        })
        .sum()
}
