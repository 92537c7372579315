//! A mission's route and the waypoint a planner hands the policy along it.
//!
//! The policies are local: like a drone's mission planner, the simulator plans a collision-free
//! route from start to goal and gives the policy, as its goal, the route point a little ahead of
//! the vehicle. `gazepilot sim` and the training env both fly through this, so a learned policy
//! trains on the goals it is flown with.

use nalgebra::Vector3;

use super::world::{World, DEFAULT_VEHICLE_RADIUS, FLIGHT_Z, ROUTE_CELL_M};

/// Clearance added to the vehicle radius when planning (doors leave little).
const MARGIN_M: f64 = 0.0;
/// The policy is given the first route point at least this far ahead.
pub const LOOKAHEAD_M: f64 = 2.0;
/// How many route points ahead of the last one the vehicle may have overtaken.
const SEARCH_WINDOW: usize = 60;

/// A route from start to goal (horizontal cell centres) and how far along it the vehicle is.
#[derive(Debug, Clone)]
pub struct Route {
    points: Vec<[f64; 2]>,
    /// `remaining_m[i]`: the route's length from point `i` to its end.
    remaining_m: Vec<f64>,
    /// The route point nearest the vehicle, never moving backwards.
    index: usize,
}

impl Route {
    /// The collision-free route from `world.start` to `world.goal` for a vehicle of `radius`,
    /// or `None` when there is none.
    pub fn plan(world: &World, radius: f64) -> Option<Self> {
        let planned = !world.route.is_empty()
            && radius + MARGIN_M == DEFAULT_VEHICLE_RADIUS
            && world.start.z == FLIGHT_Z;
        let points = match planned {
            true => world.route.clone(),
            false => world.free_path(radius + MARGIN_M, world.start.z, ROUTE_CELL_M)?,
        };
        Some(Self::through(points))
    }

    fn through(points: Vec<[f64; 2]>) -> Self {
        let mut remaining_m = vec![0.0; points.len()];
        for i in (0..points.len().saturating_sub(1)).rev() {
            remaining_m[i] = remaining_m[i + 1] + apart(points[i], points[i + 1]);
        }
        Self {
            points,
            remaining_m,
            index: 0,
        }
    }

    /// The point to fly at from `position`: advances to the route point nearest the vehicle
    /// (never backwards), then looks [`LOOKAHEAD_M`] ahead; `goal` itself at the end of the
    /// route. The waypoint has the goal's height.
    pub fn waypoint(&mut self, position: Vector3<f64>, goal: Vector3<f64>) -> Vector3<f32> {
        self.advance(position);
        let here = [position.x, position.y];
        match self.points[self.index..]
            .iter()
            .find(|&&q| apart(q, here) >= LOOKAHEAD_M)
        {
            Some(q) => Vector3::new(q[0], q[1], goal.z).cast::<f32>(),
            None => goal.cast::<f32>(),
        }
    }

    /// The horizontal distance still to fly: to the nearest route point, then along the route.
    pub fn remaining_m(&mut self, position: Vector3<f64>) -> f64 {
        self.advance(position);
        match self.points.get(self.index) {
            Some(&q) => apart(q, [position.x, position.y]) + self.remaining_m[self.index],
            None => 0.0,
        }
    }

    /// The same route the other way, from its start (a patrol turning round).
    pub fn reverse(&mut self) {
        self.points.reverse();
        *self = Self::through(std::mem::take(&mut self.points));
    }

    fn advance(&mut self, position: Vector3<f64>) {
        let here = [position.x, position.y];
        let distance = |k: usize| apart(self.points[k], here);
        // Search a window ahead so a route doubling back past the vehicle is not skipped.
        let window = (self.index..self.points.len()).take(SEARCH_WINDOW);
        if let Some(nearest) = window.min_by(|&a, &b| distance(a).total_cmp(&distance(b))) {
            self.index = nearest;
        }
    }
}

/// The distance between two horizontal points.
fn apart(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An L: 3 m east along y = 0, then 3 m north along x = 3, points every 0.5 m.
    fn ell() -> Route {
        let mut points: Vec<[f64; 2]> = (0..=6).map(|i| [0.0, 0.5 * i as f64]).collect();
        points.extend((1..=6).map(|i| [0.5 * i as f64, 3.0]));
        Route::through(points)
    }

    #[test]
    fn the_waypoint_is_the_first_route_point_the_lookahead_away() {
        let mut route = ell();
        let goal = Vector3::new(3.0, 3.0, -1.5);
        let w = route.waypoint(Vector3::new(0.0, 0.0, -1.5), goal);
        assert_eq!(w, Vector3::new(0.0, 2.0, -1.5));
        // Round the corner: (2, 3) is 1.96 m away, (2.5, 3) the first point 2 m away.
        let w = route.waypoint(Vector3::new(0.1, 2.5, -1.5), goal);
        assert_eq!(w, Vector3::new(2.5, 3.0, -1.5));
        // Within the lookahead of the end: the goal itself.
        let w = route.waypoint(Vector3::new(2.0, 3.0, -1.5), goal);
        assert_eq!(w, goal.cast::<f32>());
    }

    #[test]
    fn progress_never_runs_backwards_and_the_remaining_length_follows_the_route() {
        let mut route = ell();
        assert!((route.remaining_m(Vector3::new(0.0, 0.0, -1.5)) - 6.0).abs() < 1e-9);
        // Off the route by 0.2 m at its corner: 0.2 m to it, then 3 m along it.
        let at_corner = route.remaining_m(Vector3::new(-0.2, 3.0, -1.5));
        assert!((at_corner - 3.2).abs() < 1e-9, "{at_corner}");
        // Back at the start, the route point reached is kept: the way back to it counts.
        let back = route.remaining_m(Vector3::new(0.0, 0.0, -1.5));
        assert!((back - 6.0).abs() < 1e-9, "{back}");
        assert_eq!(route.index, 6);
    }

    #[test]
    fn a_generated_worlds_route_is_planned_once_and_other_vehicles_plan_their_own() {
        let world = World::generate("office", 3).unwrap();
        let planned = world
            .free_path(DEFAULT_VEHICLE_RADIUS, FLIGHT_Z, ROUTE_CELL_M)
            .unwrap();
        assert_eq!(world.route, planned);
        let route = Route::plan(&world, DEFAULT_VEHICLE_RADIUS).unwrap();
        assert_eq!(route.points, planned);
        let mut by_hand = world.clone();
        by_hand.route.clear();
        let route = Route::plan(&by_hand, DEFAULT_VEHICLE_RADIUS).unwrap();
        assert_eq!(route.points, planned);
        // A vehicle 1.2 m across does not fit the office's 1.3 m doors on the planner's cells.
        assert!(Route::plan(&world, 0.6).is_none());
    }

    #[test]
    fn a_reversed_route_runs_from_the_goal() {
        let mut route = ell();
        route.remaining_m(Vector3::new(3.0, 3.0, -1.5));
        route.reverse();
        let start = Vector3::new(0.0, 0.0, -1.5);
        let w = route.waypoint(Vector3::new(3.0, 3.0, -1.5), start);
        assert_eq!(w, Vector3::new(1.0, 3.0, -1.5));
        assert!((route.remaining_m(Vector3::new(3.0, 3.0, -1.5)) - 6.0).abs() < 1e-9);
    }
}
