//! Pure geometry of the simulated world: axis-aligned boxes and vertical cylinders, their ray
//! intersections and point distances. All coordinates are world NED metres (see [`crate::sim`]).

use nalgebra::Vector3;

/// Rays start this far in front of their origin so that a surface the origin lies on is not hit.
pub const RAY_EPSILON: f64 = 1e-9;

/// A ray `origin + t * dir`. `dir` need not be unit length; `t` is then measured in units of
/// `dir` (the renderer uses this to get the optical-axis depth directly).
#[derive(Debug, Clone, Copy)]
pub struct Ray {
    pub origin: Vector3<f64>,
    pub dir: Vector3<f64>,
    /// Component-wise reciprocal of `dir` (infinite where a component is zero).
    pub inv_dir: Vector3<f64>,
}

impl Ray {
    pub fn new(origin: Vector3<f64>, dir: Vector3<f64>) -> Self {
        Self {
            origin,
            dir,
            inv_dir: Vector3::new(1.0 / dir.x, 1.0 / dir.y, 1.0 / dir.z),
        }
    }

    pub fn at(&self, t: f64) -> Vector3<f64> {
        self.origin + self.dir * t
    }
}

/// The nearest intersection of a ray with a shape: ray parameter and outward unit normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub t: f64,
    pub normal: Vector3<f64>,
}

/// An axis-aligned box, `min` <= `max` component-wise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

impl Aabb {
    /// A box from two opposite corners in any order.
    pub fn from_corners(a: Vector3<f64>, b: Vector3<f64>) -> Self {
        Self {
            min: a.inf(&b),
            max: a.sup(&b),
        }
    }

    /// Slab test. Returns the entry hit with `RAY_EPSILON < t < t_max`; a ray starting inside
    /// the box sees nothing of it (a camera inside an obstacle is already a collision).
    pub fn intersect(&self, ray: &Ray, t_max: f64) -> Option<Hit> {
        let (t, axis) = self.entry(ray, t_max)?;
        let mut normal = Vector3::zeros();
        normal[axis] = -ray.dir[axis].signum();
        Some(Hit { t, normal })
    }

    /// The `t` of [`intersect`](Self::intersect) without its normal (the depth renderer's
    /// hot path).
    #[inline]
    pub fn entry_t(&self, ray: &Ray, t_max: f64) -> Option<f64> {
        self.entry(ray, t_max).map(|(t, _)| t)
    }

    /// The entry `t` and the axis of the face it enters through.
    #[inline(always)]
    fn entry(&self, ray: &Ray, t_max: f64) -> Option<(f64, usize)> {
        let mut span = Span {
            enter: f64::NEG_INFINITY,
            exit: f64::INFINITY,
            axis: 0,
        };
        // The axes written out: a loop over them kept its bounds checks and NaN-aware minima.
        span.clip(0, ray.origin.x, ray.inv_dir.x, self.min.x, self.max.x)?;
        span.clip(1, ray.origin.y, ray.inv_dir.y, self.min.y, self.max.y)?;
        span.clip(2, ray.origin.z, ray.inv_dir.z, self.min.z, self.max.z)?;
        if span.enter > span.exit || span.enter <= RAY_EPSILON || span.enter >= t_max {
            return None;
        }
        Some((span.enter, span.axis))
    }

    /// Euclidean distance from `p` to the box (0 inside).
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        let d = (self.min - p).sup(&(p - self.max)).sup(&Vector3::zeros());
        d.norm()
    }
}

/// The part of a ray inside the slabs clipped so far, and the axis of the slab it enters last.
struct Span {
    enter: f64,
    exit: f64,
    axis: usize,
}

impl Span {
    /// Clips to the slab `min..=max` of `axis`, for a ray from `o` with reciprocal direction
    /// `inv` along it; `None` when the ray runs parallel to the slab outside it.
    #[inline(always)]
    fn clip(&mut self, axis: usize, o: f64, inv: f64, min: f64, max: f64) -> Option<()> {
        if inv.is_infinite() {
            // Parallel to this slab: inside it or never.
            return (min <= o && o <= max).then_some(());
        }
        // The near face by the direction's sign (the same values as the smaller and the larger
        // of the two faces' t: multiplying by inv keeps their order).
        let (near_face, far_face) = if inv > 0.0 { (min, max) } else { (max, min) };
        let near = (near_face - o) * inv;
        let far = (far_face - o) * inv;
        if near > self.enter {
            self.enter = near;
            self.axis = axis;
        }
        if far < self.exit {
            self.exit = far;
        }
        Some(())
    }
}

/// A vertical (z-axis) cylinder: circle of `radius` around (`cx`, `cy`), spanning
/// `z_top <= z <= z_bottom` (NED: the top has the smaller z).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cylinder {
    pub cx: f64,
    pub cy: f64,
    pub radius: f64,
    pub z_top: f64,
    pub z_bottom: f64,
}

impl Cylinder {
    /// Nearest hit on the side or the caps with `RAY_EPSILON < t < t_max`.
    pub fn intersect(&self, ray: &Ray, t_max: f64) -> Option<Hit> {
        let (t, cap) = self.entry(ray, t_max)?;
        let normal = match cap {
            Some(nz) => Vector3::new(0.0, 0.0, nz),
            None => {
                let (ox, oy) = (ray.origin.x - self.cx, ray.origin.y - self.cy);
                Vector3::new(ox + t * ray.dir.x, oy + t * ray.dir.y, 0.0) / self.radius
            }
        };
        Some(Hit { t, normal })
    }

    /// The `t` of [`intersect`](Self::intersect) without its normal.
    #[inline]
    pub fn entry_t(&self, ray: &Ray, t_max: f64) -> Option<f64> {
        self.entry(ray, t_max).map(|(t, _)| t)
    }

    /// The nearest entry `t`, and the cap's normal z if it is a cap (`None`: the side).
    #[inline(always)]
    fn entry(&self, ray: &Ray, t_max: f64) -> Option<(f64, Option<f64>)> {
        let mut best: Option<(f64, Option<f64>)> = None;
        let ox = ray.origin.x - self.cx;
        let oy = ray.origin.y - self.cy;
        let (dx, dy) = (ray.dir.x, ray.dir.y);
        let a = dx * dx + dy * dy;
        if a > 1e-18 {
            let b = 2.0 * (ox * dx + oy * dy);
            let c = ox * ox + oy * oy - self.radius * self.radius;
            let disc = b * b - 4.0 * a * c;
            if disc >= 0.0 {
                // Only the entry root: from inside the cylinder nothing is visible.
                let t = (-b - disc.sqrt()) / (2.0 * a);
                if t > RAY_EPSILON && t < t_max {
                    let z = ray.origin.z + t * ray.dir.z;
                    if z >= self.z_top && z <= self.z_bottom {
                        best = Some((t, None));
                    }
                }
            }
        }
        if ray.dir.z != 0.0 {
            for (z_cap, nz) in [(self.z_top, -1.0), (self.z_bottom, 1.0)] {
                // A cap is seen only from its outer side.
                if (ray.origin.z - z_cap) * nz <= 0.0 {
                    continue;
                }
                let t = (z_cap - ray.origin.z) * ray.inv_dir.z;
                let limit = best.map_or(t_max, |(t, _)| t);
                if t > RAY_EPSILON && t < limit {
                    let px = ox + t * dx;
                    let py = oy + t * dy;
                    if px * px + py * py <= self.radius * self.radius {
                        best = Some((t, Some(nz)));
                    }
                }
            }
        }
        best
    }

    /// Euclidean distance from `p` to the solid cylinder (0 inside).
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        let radial = ((p.x - self.cx).hypot(p.y - self.cy) - self.radius).max(0.0);
        let vertical = (self.z_top - p.z).max(p.z - self.z_bottom).max(0.0);
        radial.hypot(vertical)
    }
}

/// A solid the world is made of.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Box(Aabb),
    Cylinder(Cylinder),
}

impl Shape {
    pub fn intersect(&self, ray: &Ray, t_max: f64) -> Option<Hit> {
        match self {
            Shape::Box(b) => b.intersect(ray, t_max),
            Shape::Cylinder(c) => c.intersect(ray, t_max),
        }
    }

    /// The `t` of [`intersect`](Self::intersect) without its normal.
    #[inline]
    pub fn entry_t(&self, ray: &Ray, t_max: f64) -> Option<f64> {
        match self {
            Shape::Box(b) => b.entry_t(ray, t_max),
            Shape::Cylinder(c) => c.entry_t(ray, t_max),
        }
    }

    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        match self {
            Shape::Box(b) => b.distance(p),
            Shape::Cylinder(c) => c.distance(p),
        }
    }

    /// The bounding box (used for the renderer's culling and the top-down map).
    pub fn bounds(&self) -> Aabb {
        match self {
            Shape::Box(b) => *b,
            Shape::Cylinder(c) => Aabb {
                min: Vector3::new(c.cx - c.radius, c.cy - c.radius, c.z_top),
                max: Vector3::new(c.cx + c.radius, c.cy + c.radius, c.z_bottom),
            },
        }
    }

    /// Whether (x, y) is farther than `margin` from the shape's footprint in the horizontal
    /// plane, compared squared (world generation asks it of every cell and object).
    pub fn footprint_clear_of(&self, x: f64, y: f64, margin: f64) -> bool {
        match self {
            Shape::Box(b) => {
                let dx = (b.min.x - x).max(x - b.max.x).max(0.0);
                let dy = (b.min.y - y).max(y - b.max.y).max(0.0);
                dx * dx + dy * dy > margin * margin
            }
            Shape::Cylinder(c) => {
                let reach = c.radius + margin;
                (x - c.cx).powi(2) + (y - c.cy).powi(2) > reach * reach
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_box() -> Aabb {
        Aabb::from_corners(Vector3::new(1.0, -1.0, -1.0), Vector3::new(3.0, 1.0, 1.0))
    }

    #[test]
    fn ray_box_front_face_hit_distance_and_normal() {
        let ray = Ray::new(Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0));
        let hit = unit_box().intersect(&ray, f64::INFINITY).expect("hit");
        assert!((hit.t - 1.0).abs() < 1e-12);
        assert_eq!(hit.normal, Vector3::new(-1.0, 0.0, 0.0));
    }

    #[test]
    fn ray_box_oblique_hit_and_unnormalised_direction() {
        // Direction of length 2: t is measured in units of the direction.
        let ray = Ray::new(Vector3::new(0.0, 0.0, 0.0), Vector3::new(2.0, 1.0, 0.0));
        let hit = unit_box().intersect(&ray, f64::INFINITY).expect("hit");
        assert!((hit.t - 0.5).abs() < 1e-12);
        let p = ray.at(hit.t);
        assert!((p.x - 1.0).abs() < 1e-12 && (p.y - 0.5).abs() < 1e-12);
        // From above-left it enters through the y = -1 face.
        let ray = Ray::new(Vector3::new(2.0, -3.0, 0.0), Vector3::new(0.0, 1.0, 0.0));
        let hit = unit_box().intersect(&ray, f64::INFINITY).expect("hit");
        assert!((hit.t - 2.0).abs() < 1e-12);
        assert_eq!(hit.normal, Vector3::new(0.0, -1.0, 0.0));
    }

    #[test]
    fn ray_box_misses_behind_outside_and_beyond_t_max() {
        let b = unit_box();
        let away = Ray::new(Vector3::zeros(), Vector3::new(-1.0, 0.0, 0.0));
        assert!(b.intersect(&away, f64::INFINITY).is_none());
        let beside = Ray::new(Vector3::new(0.0, 1.5, 0.0), Vector3::new(1.0, 0.0, 0.0));
        assert!(b.intersect(&beside, f64::INFINITY).is_none());
        let toward = Ray::new(Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0));
        assert!(b.intersect(&toward, 0.99).is_none());
        let inside = Ray::new(Vector3::new(2.0, 0.0, 0.0), Vector3::new(1.0, 0.0, 0.0));
        assert!(b.intersect(&inside, f64::INFINITY).is_none());
    }

    #[test]
    fn ray_cylinder_side_and_cap_hits() {
        let c = Cylinder {
            cx: 5.0,
            cy: 0.0,
            radius: 0.5,
            z_top: -2.0,
            z_bottom: 0.0,
        };
        let ray = Ray::new(Vector3::new(0.0, 0.0, -1.0), Vector3::new(1.0, 0.0, 0.0));
        let hit = c.intersect(&ray, f64::INFINITY).expect("side hit");
        assert!((hit.t - 4.5).abs() < 1e-12);
        assert!((hit.normal - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        // A grazing offset ray: hits where x^2 + 0.3^2 = 0.5^2 before the axis.
        let ray = Ray::new(Vector3::new(0.0, 0.3, -1.0), Vector3::new(1.0, 0.0, 0.0));
        let hit = c.intersect(&ray, f64::INFINITY).expect("offset hit");
        assert!((hit.t - (5.0 - 0.4)).abs() < 1e-12);
        // Straight down onto the top cap.
        let ray = Ray::new(Vector3::new(5.1, 0.1, -5.0), Vector3::new(0.0, 0.0, 1.0));
        let hit = c.intersect(&ray, f64::INFINITY).expect("cap hit");
        assert!((hit.t - 3.0).abs() < 1e-12);
        assert_eq!(hit.normal, Vector3::new(0.0, 0.0, -1.0));
        // Over the top: misses.
        let ray = Ray::new(Vector3::new(0.0, 0.0, -2.5), Vector3::new(1.0, 0.0, 0.0));
        assert!(c.intersect(&ray, f64::INFINITY).is_none());
        // Passing beside: misses.
        let ray = Ray::new(Vector3::new(0.0, 0.6, -1.0), Vector3::new(1.0, 0.0, 0.0));
        assert!(c.intersect(&ray, f64::INFINITY).is_none());
    }

    #[test]
    fn distances_to_box_and_cylinder() {
        let b = unit_box();
        assert_eq!(b.distance(&Vector3::new(2.0, 0.0, 0.0)), 0.0);
        assert!((b.distance(&Vector3::new(0.0, 0.0, 0.0)) - 1.0).abs() < 1e-12);
        assert!((b.distance(&Vector3::new(4.0, 2.0, 0.0)) - 2f64.sqrt()).abs() < 1e-12);
        let c = Cylinder {
            cx: 0.0,
            cy: 0.0,
            radius: 1.0,
            z_top: -1.0,
            z_bottom: 0.0,
        };
        assert!((c.distance(&Vector3::new(3.0, 0.0, -0.5)) - 2.0).abs() < 1e-12);
        assert!((c.distance(&Vector3::new(0.0, 0.0, -4.0)) - 3.0).abs() < 1e-12);
        assert_eq!(c.distance(&Vector3::new(0.5, 0.0, -0.5)), 0.0);
        let s = Shape::Cylinder(c);
        assert!(s.footprint_clear_of(0.0, 2.5, 1.49));
        assert!(!s.footprint_clear_of(0.0, 2.5, 1.51));
        assert!(
            !s.footprint_clear_of(0.0, 0.5, 0.0),
            "inside is never clear"
        );
        let b = Shape::Box(b);
        // (4, 2) is 1 m beyond x = 3 and 1 m beyond y = 1: sqrt(2) from the box's corner.
        assert!(b.footprint_clear_of(4.0, 2.0, 1.41));
        assert!(!b.footprint_clear_of(4.0, 2.0, 1.42));
    }
}
