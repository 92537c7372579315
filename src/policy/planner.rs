//! The local planner: where to head for on the way to the goal, from what the map holds.
//!
//! A potential field can hold the vehicle where the walls' pushes cancel the goal's pull (beside
//! an office door at commit 2ab92b2). Each step this searches the map's footprint at the
//! vehicle's height (0.2 m cells, unknown space passable, as a frontier planner treats it) for
//! the cheapest path toward the goal, and hands the navigator the point `lookahead` along it.
//! Paths keep `clearance` from occupied cells where they can: cells closer than that cost
//! [`SQUEEZE_TOLL`] times their length, so the path goes there only where nothing else leads on
//! (the vehicle itself may stand in such a cell), and the navigator's braking and contact guard
//! stay in charge of what the vehicle touches.

use nalgebra::{Vector2, Vector3};

use crate::perception::{Footprint, VoxelMap};
use crate::planning::{clearance_cells, CostField};

/// The planner's cell, metres (rounded to whole voxels): fine enough for a 1 m door, coarse
/// enough to search the 16 x 16 m window in well under a millisecond.
const CELL_M: f32 = 0.2;

/// The area searched beyond the map's window reaches this far around the goal, and at most
/// this far a side, around the vehicle (metres).
const GOAL_MARGIN_M: f32 = 2.0;
const MAX_AREA_M: f32 = 60.0;

/// A path keeps this much more than `clearance` from walls where there is room, and a move
/// costs up to [`OPEN_SPACE_WEIGHT`] times more for coming closer (as routes in `sim::world`).
const PREFERRED_EXTRA_M: f32 = 0.4;
const OPEN_SPACE_WEIGHT: f64 = 3.0;

/// The cost, per cell of length, of a cell closer than the clearance to an occupied one.
const SQUEEZE_TOLL: f64 = 50.0;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalPlanner {
    /// How far along the path the returned point lies (metres).
    pub lookahead_m: f32,
    /// Distance paths keep from occupied cells (metres).
    pub clearance_m: f32,
    /// Obstacles within this height of the vehicle's centre block its way.
    pub half_height_m: f32,
}

/// One step's plan (LOCAL_NED north, east).
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The point to head for.
    pub waypoint: Vector2<f32>,
    /// The path's cells' centres, from the vehicle's cell on.
    pub path: Vec<Vector2<f32>>,
}

impl LocalPlanner {
    /// The plan from `position` toward `goal` over `map`, or `None` when the vehicle is outside
    /// the map's window or no cell leads anywhere (walled in).
    pub fn plan(
        &self,
        map: &VoxelMap,
        position: &Vector3<f32>,
        goal: &Vector3<f32>,
    ) -> Option<Plan> {
        let mut footprint = planning_area(map, position.xy(), goal.xy())?;
        map.block_occupied(&mut footprint, position, self.half_height_m);
        let start = footprint.cell_of(position.xy())?;
        // The vehicle is where it is, and the goal where the mission puts it: neither cell
        // blocks (a voxel of a surface the goal lies beside may share the goal's cell).
        footprint.blocked[start] = false;
        let goal = goal.xy();
        let goal_cell = footprint.cell_of(goal);
        if let Some(k) = goal_cell {
            footprint.blocked[k] = false;
        }
        let free: Vec<bool> = footprint.blocked.iter().map(|b| !b).collect();
        let clearance = clearance_cells(&free, footprint.nx);
        let needed = (self.clearance_m / footprint.cell_m) as f64;
        let preferred = needed + (PREFERRED_EXTRA_M / footprint.cell_m) as f64;
        let field = search(&free, &clearance, footprint.nx, (needed, preferred), start);
        // The goal's cell if the search reached it; else (the goal beyond the area, or walled
        // off) the reached cell nearest to it, the cheaper of equally near ones: the vehicle
        // gets as close as it can and the way on may open as it sees more.
        let target = goal_cell.filter(|&k| field.cost(k).is_some()).or_else(|| {
            (0..footprint.blocked.len())
                .filter_map(|k| {
                    let cost = field.cost(k)?;
                    Some((k, (footprint.centre(k) - goal).norm(), cost))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1).then(a.2.total_cmp(&b.2)))
                .map(|(k, _, _)| k)
        })?;
        let path: Vec<Vector2<f32>> = field
            .path_to(target)?
            .into_iter()
            .map(|k| footprint.centre(k))
            .collect();
        let ends_at_goal = goal_cell == Some(target);
        let from = position.xy();
        // Heading straight for a point round a corner cuts it: the waypoint is the farthest
        // one the vehicle can fly straight to with the clearance the path keeps (or, squeezed
        // already, without coming closer than it is).
        let floor = needed.min(clearance[start]);
        let in_the_clear = |to: Vector2<f32>| {
            let samples = ((to - from).norm() / (footprint.cell_m / 2.0))
                .ceil()
                .max(1.0);
            (1..=samples as usize).all(|i| {
                let p = from + (to - from) * (i as f32 / samples);
                footprint.cell_of(p).is_some_and(|k| clearance[k] >= floor)
            })
        };
        let waypoint = along(
            &path,
            from,
            self.lookahead_m,
            goal,
            ends_at_goal,
            in_the_clear,
        );
        Some(Plan { waypoint, path })
    }
}

/// Dijkstra from `start` with the route costs: a cell nearer than `needed` cells to an occupied
/// one costs [`SQUEEZE_TOLL`] times its length; one nearer than `preferred`, up to
/// 1 + [`OPEN_SPACE_WEIGHT`] times.
fn search(
    free: &[bool],
    clearance: &[f64],
    nx: usize,
    (needed, preferred): (f64, f64),
    start: usize,
) -> CostField {
    let toll = |k: usize| {
        if clearance[k] < needed {
            SQUEEZE_TOLL
        } else {
            1.0 + OPEN_SPACE_WEIGHT * ((preferred - clearance[k]) / preferred).max(0.0)
        }
    };
    CostField::search(free, nx, start, toll, None)
}

/// The cells searched: the map's window and the goal with [`GOAL_MARGIN_M`] around it (space
/// beyond the window is unknown: passable), at most [`MAX_AREA_M`] a side; `None` when the
/// vehicle is outside the window.
fn planning_area(map: &VoxelMap, position: Vector2<f32>, goal: Vector2<f32>) -> Option<Footprint> {
    let (low, high) = map.window_ned_m();
    if position.x < low.x || position.y < low.y || position.x >= high.x || position.y >= high.y {
        return None;
    }
    let margin = Vector2::repeat(GOAL_MARGIN_M);
    let reach = Vector2::repeat(MAX_AREA_M / 2.0);
    let goal = goal.sup(&(position - reach)).inf(&(position + reach));
    let (low, high) = (low.inf(&(goal - margin)), high.sup(&(goal + margin)));
    // Cells on the voxel grid, so each voxel column falls in one cell.
    let cell = (CELL_M / map.resolution_m()).round().max(1.0) * map.resolution_m();
    let corner = (low / cell).map(f32::floor) * cell;
    let cells = ((high - corner) / cell).map(|v| v.ceil() as usize);
    Some(Footprint::new(corner, cell, cells.x, cells.y))
}

/// The point `lookahead` along `path` from `from` (the path's first cell holds `from`), or the
/// goal itself when the path ends at the goal's cell within reach; brought back along the path
/// to the last point `in_the_clear` says can be flown to straight (the path's second cell at
/// least).
fn along(
    path: &[Vector2<f32>],
    from: Vector2<f32>,
    lookahead: f32,
    goal: Vector2<f32>,
    ends_at_goal: bool,
    in_the_clear: impl Fn(Vector2<f32>) -> bool,
) -> Vector2<f32> {
    let mut left = lookahead;
    let mut at = from;
    let mut reachable = path.get(1).copied().unwrap_or(from);
    for &next in path.iter().skip(1) {
        let step = (next - at).norm();
        let point = match step >= left {
            true => at + (next - at) * (left / step),
            false => next,
        };
        if !in_the_clear(point) {
            return reachable;
        }
        reachable = point;
        if step >= left {
            return point;
        }
        left -= step;
        at = next;
    }
    if ends_at_goal && in_the_clear(goal) {
        goal
    } else {
        reachable
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::{MapConfig, PinholeIntrinsics};

    const CAMERA: PinholeIntrinsics = crate::perception::camera_model::TEST_96X54;

    fn empty_map(centre: &Vector3<f32>) -> VoxelMap {
        let config = MapConfig {
            enabled: true,
            extent_m: [12.0, 12.0, 4.0],
            ..MapConfig::default()
        };
        let mut map = VoxelMap::new(config, &CAMERA).unwrap();
        map.clear(centre);
        map
    }

    fn planner() -> LocalPlanner {
        LocalPlanner {
            lookahead_m: 1.5,
            clearance_m: 0.45,
            half_height_m: 0.5,
        }
    }

    #[test]
    fn in_open_space_it_heads_straight_for_the_goal() {
        let position = Vector3::new(0.0, 0.0, -1.5);
        let map = empty_map(&position);
        let plan = planner()
            .plan(&map, &position, &Vector3::new(4.0, 0.0, -1.5))
            .unwrap();
        assert!(
            (plan.waypoint - Vector2::new(1.5, 0.0)).norm() < 0.15,
            "{plan:?}"
        );
        // A goal beyond the window: the way toward it.
        let plan = planner()
            .plan(&map, &position, &Vector3::new(0.0, -30.0, -1.5))
            .unwrap();
        assert!(
            (plan.waypoint - Vector2::new(0.0, -1.5)).norm() < 0.15,
            "{plan:?}"
        );
    }

    #[test]
    fn a_wall_between_is_passed_through_its_door_with_room_to_spare() {
        let position = Vector3::new(0.0, 0.0, -1.5);
        let mut map = empty_map(&position);
        // A wall 2 m ahead across the whole window, a 1.2 m door centred 2 m to the right.
        let (door_low, door_high) = (1.4, 2.6);
        let mut wall = Vec::new();
        let mut east = -6.0f32;
        while east < 6.0 {
            if !(door_low..door_high).contains(&east) {
                for z in [-2.0f32, -1.5, -1.0] {
                    wall.push(Vector3::new(2.05, east + 0.05, z));
                }
            }
            east += 0.1;
        }
        map.mark_occupied(&wall);
        let goal = Vector3::new(5.0, 0.0, -1.5);
        let plan = planner().plan(&map, &position, &goal).unwrap();
        // The path crosses the wall's line inside the door, away from its jambs.
        let crossing = plan
            .path
            .windows(2)
            .find(|pair| pair[0].x < 2.05 && pair[1].x >= 2.05)
            .expect("the path crosses the wall");
        let east = crossing[1].y;
        assert!(east > door_low + 0.4 && east < door_high - 0.4, "{east}");
        // And the vehicle heads toward the door, not into the wall.
        assert!(plan.waypoint.y > 0.5, "{plan:?}");
    }

    #[test]
    fn round_a_corner_the_waypoint_stays_where_it_can_be_flown_to_straight() {
        // An L: 1 m north, then east. Straight lines that leave the L's inside (a jamb there)
        // are not clear.
        let path: Vec<Vector2<f32>> = (0..=5)
            .map(|i| Vector2::new(i as f32 * 0.2, 0.0))
            .chain((1..=5).map(|j| Vector2::new(1.0, j as f32 * 0.2)))
            .collect();
        let from = Vector2::zeros();
        let far = Vector2::new(9.0, 9.0);
        let open = along(&path, from, 1.5, far, false, |_| true);
        assert!((open - Vector2::new(1.0, 0.5)).norm() < 1e-4, "{open:?}");
        // Only points on the first leg can be reached straight: the corner is as far as it goes.
        let first_leg = |p: Vector2<f32>| p.y < 1e-4;
        let cornered = along(&path, from, 1.5, far, false, first_leg);
        assert!(
            (cornered - Vector2::new(1.0, 0.0)).norm() < 1e-4,
            "{cornered:?}"
        );
        // Nothing clear at all: the path's next cell still leads on.
        let blind = along(&path, from, 1.5, far, false, |_| false);
        assert_eq!(blind, path[1]);
        // A goal within reach at the path's end, and clear, is the waypoint itself.
        let goal = Vector2::new(1.0, 1.05);
        assert_eq!(along(&path, from, 5.0, goal, true, |_| true), goal);
    }

    #[test]
    fn a_goal_beside_a_surface_or_walled_off_still_draws_the_vehicle_on() {
        let position = Vector3::new(0.0, 0.0, -1.5);
        let goal = Vector3::new(4.0, 0.0, -1.5);
        // A voxel of a surface shares the goal's 0.2 m cell: the path still ends there.
        let mut map = empty_map(&position);
        map.mark_occupied(&[Vector3::new(4.05, 0.05, -1.5)]);
        let plan = planner().plan(&map, &position, &goal).unwrap();
        assert!(
            (plan.path.last().unwrap() - goal.xy()).norm() < 0.2,
            "{plan:?}"
        );
        // A goal inside a closed ring: the vehicle heads for the ring's nearest side.
        let mut map = empty_map(&position);
        let ring: Vec<Vector3<f32>> = (0..64)
            .map(|k| {
                let angle = k as f32 / 64.0 * std::f32::consts::TAU;
                Vector3::new(4.0 + 0.7 * angle.cos(), 0.7 * angle.sin(), -1.5)
            })
            .collect();
        map.mark_occupied(&ring);
        let plan = planner().plan(&map, &position, &goal).unwrap();
        assert!(
            (plan.waypoint - Vector2::new(1.5, 0.0)).norm() < 0.3,
            "{plan:?}"
        );
        let end = *plan.path.last().unwrap();
        assert!(end.x > 2.5 && end.x < 3.4, "{plan:?}");
    }

    #[test]
    fn walled_in_it_goes_as_near_as_it_can_and_outside_the_window_it_has_no_plan() {
        let position = Vector3::new(0.0, 0.0, -1.5);
        let mut map = empty_map(&position);
        // A closed box around the vehicle, 1 m out: no path leaves it, so the plan heads for
        // the box's side nearest the goal and no farther.
        let mut walls = Vec::new();
        for k in -10..=10 {
            let t = k as f32 * 0.1;
            walls.extend([
                Vector3::new(1.05, t, -1.5),
                Vector3::new(-1.05, t, -1.5),
                Vector3::new(t, 1.05, -1.5),
                Vector3::new(t, -1.05, -1.5),
            ]);
        }
        map.mark_occupied(&walls);
        let plan = planner()
            .plan(&map, &position, &Vector3::new(5.0, 0.0, -1.5))
            .unwrap();
        let inside = |p: &Vector2<f32>| p.x.abs() < 1.0 && p.y.abs() < 1.0;
        assert!(
            inside(&plan.waypoint) && plan.path.iter().all(inside),
            "{plan:?}"
        );
        let far = Vector3::new(100.0, 0.0, -1.5);
        assert_eq!(planner().plan(&map, &far, &position), None);
    }
}
