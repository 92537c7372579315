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

/// One candidate: the object's index and a lower bound of the optical-axis depth at which a ray
/// of the frame can meet it (the renderer's rays have a forward component of 1, so their t is
/// that depth).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub object: u32,
    pub nearest: f64,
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
                };
                self.in_frame.push((candidate, bounds));
            }
        }
        // Nearest first, so that a ray can stop at the first candidate beyond its hit.
        self.in_frame.sort_by(|(a, _), (b, _)| {
            a.nearest
                .total_cmp(&b.nearest)
                .then(a.object.cmp(&b.object))
        });
        self.candidates.clear();
        self.starts.clear();
        for ty in 0..tiles_y {
            let rows = [ty * TILE_PX, ((ty + 1) * TILE_PX).min(height)];
            for tx in 0..self.tiles_x {
                let columns = [tx * TILE_PX, ((tx + 1) * TILE_PX).min(width)];
                let tile = Frustum::new(view, columns, rows);
                self.starts.push(self.candidates.len());
                for (candidate, bounds) in &self.in_frame {
                    if tile.may_contain(bounds) {
                        self.candidates.push(*candidate);
                    }
                }
            }
        }
        self.starts.push(self.candidates.len());
    }

    /// The candidates of the tile holding pixel (u, v), nearest first.
    pub fn at(&self, u: usize, v: usize) -> &[Candidate] {
        let tile = (v / TILE_PX) * self.tiles_x + u / TILE_PX;
        &self.candidates[self.starts[tile]..self.starts[tile + 1]]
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
