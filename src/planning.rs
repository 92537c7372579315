//! Search on 2-D grids of free and blocked cells, shared by the simulator's route finder
//! (`sim::world`) and the navigator's local planner (`policy::planner`).
//!
//! Cells are indexed row-major, `k = j * nx + i`; moves are 8-connected and a diagonal move may
//! not cut a blocked corner.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Each cell's distance (cells, chamfer) to the nearest blocked cell or the grid's edge.
pub fn clearance_cells(free: &[bool], nx: usize) -> Vec<f64> {
    let ny = free.len() / nx;
    let diagonal = std::f64::consts::SQRT_2;
    let mut d: Vec<f64> = (0..free.len())
        .map(|k| {
            let (i, j) = (k % nx, k / nx);
            match free[k] {
                true => 1.0 + i.min(j).min(nx - 1 - i).min(ny - 1 - j) as f64,
                false => 0.0,
            }
        })
        .collect();
    // Two passes: each cell takes the nearer of its distance and its already-visited
    // neighbours' plus the step, first from the top-left, then from the bottom-right.
    let before = [
        (-1, 0, 1.0),
        (0, -1, 1.0),
        (-1, -1, diagonal),
        (1, -1, diagonal),
    ];
    let after = before.map(|(di, dj, step)| (-di, -dj, step));
    let mut relax = |i: usize, j: usize, neighbours: &[(isize, isize, f64)]| {
        for &(di, dj, step) in neighbours {
            let (ni, nj) = (i as isize + di, j as isize + dj);
            if ni >= 0 && nj >= 0 && (ni as usize) < nx && (nj as usize) < ny {
                let through = d[nj as usize * nx + ni as usize] + step;
                d[j * nx + i] = d[j * nx + i].min(through);
            }
        }
    };
    for k in 0..free.len() {
        relax(k % nx, k / nx, &before);
    }
    for k in (0..free.len()).rev() {
        relax(k % nx, k / nx, &after);
    }
    d
}

/// The free 8-neighbours of cell `k` and the length of the move there, in cells.
fn free_neighbours(free: &[bool], nx: usize, k: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
    let ny = free.len() / nx;
    let (ci, cj) = ((k % nx) as isize, (k / nx) as isize);
    let at = move |i: isize, j: isize| {
        (i >= 0 && j >= 0 && (i as usize) < nx && (j as usize) < ny)
            .then(|| j as usize * nx + i as usize)
            .filter(|&n| free[n])
    };
    [
        (1, 0),
        (-1, 0),
        (0, 1),
        (0, -1),
        (1, 1),
        (1, -1),
        (-1, 1),
        (-1, -1),
    ]
    .into_iter()
    .filter_map(move |(di, dj): (isize, isize)| {
        let n = at(ci + di, cj + dj)?;
        let diagonal = di != 0 && dj != 0;
        if diagonal && (at(ci + di, cj).is_none() || at(ci, cj + dj).is_none()) {
            return None;
        }
        Some((
            n,
            if diagonal {
                std::f64::consts::SQRT_2
            } else {
                1.0
            },
        ))
    })
}

/// What Dijkstra's search from one cell found: the cost of the cheapest path to every cell it
/// reached and the cell each came from.
#[derive(Debug, Clone)]
pub struct CostField {
    start: usize,
    /// In micro-cells, so the search's heap orders integers; `u64::MAX` where not reached.
    cost: Vec<u64>,
    parent: Vec<usize>,
}

impl CostField {
    /// Searches the free cells from `start`: a move costs its length times `toll` of the cell
    /// it enters (at least 1). Stops once `stop_at` is settled, or when everything reachable is.
    pub fn search(
        free: &[bool],
        nx: usize,
        start: usize,
        toll: impl Fn(usize) -> f64,
        stop_at: Option<usize>,
    ) -> Self {
        let mut cost = vec![u64::MAX; free.len()];
        let mut parent = vec![usize::MAX; free.len()];
        let mut heap = BinaryHeap::from([Reverse((0u64, start))]);
        cost[start] = 0;
        parent[start] = start;
        while let Some(Reverse((c, k))) = heap.pop() {
            if Some(k) == stop_at {
                break;
            }
            if c > cost[k] {
                continue;
            }
            for (n, length) in free_neighbours(free, nx, k) {
                let next = c + (length * toll(n) * 1e6) as u64;
                if next < cost[n] {
                    cost[n] = next;
                    parent[n] = k;
                    heap.push(Reverse((next, n)));
                }
            }
        }
        Self {
            start,
            cost,
            parent,
        }
    }

    /// The cost of the cheapest path to `k` (cells, tolls included), `None` where not reached.
    pub fn cost(&self, k: usize) -> Option<f64> {
        (self.cost[k] != u64::MAX).then(|| self.cost[k] as f64 * 1e-6)
    }

    /// The cheapest path from the start to `k` (both included), `None` where not reached.
    pub fn path_to(&self, k: usize) -> Option<Vec<usize>> {
        self.cost(k)?;
        let mut path = vec![k];
        while *path.last().expect("not empty") != self.start {
            path.push(self.parent[*path.last().expect("not empty")]);
        }
        path.reverse();
        Some(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clearance_counts_cells_to_the_nearest_blocked_one_or_the_edge() {
        // 7 x 5 cells, one blocked in the middle.
        let mut free = vec![true; 35];
        free[2 * 7 + 3] = false;
        let d = clearance_cells(&free, 7);
        assert_eq!(d[2 * 7 + 3], 0.0);
        assert_eq!(d[2 * 7 + 4], 1.0);
        assert!((d[7 + 4] - std::f64::consts::SQRT_2).abs() < 1e-12);
        // A corner cell is one cell from the edge.
        assert_eq!(d[0], 1.0);
    }

    #[test]
    fn the_cheapest_path_goes_around_a_wall_through_its_gap() {
        // 9 x 5 cells; a wall down column 4 with a gap in the bottom row.
        let nx = 9;
        let mut free = vec![true; 45];
        for j in 0..4 {
            free[j * nx + 4] = false;
        }
        let (start, goal) = (2 * nx, 2 * nx + 8);
        let field = CostField::search(&free, nx, start, |_| 1.0, None);
        let path = field.path_to(goal).unwrap();
        assert_eq!((path[0], *path.last().unwrap()), (start, goal));
        assert!(path.contains(&(4 * nx + 4)), "through the gap: {path:?}");
        for pair in path.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            let (di, dj) = ((a % nx).abs_diff(b % nx), (a / nx).abs_diff(b / nx));
            assert!(di <= 1 && dj <= 1 && free[b], "{a} -> {b}");
        }
        // Around the wall: 2 diagonal moves down, 4 along the gap's row (the corner may not be
        // cut), 2 diagonal moves up.
        let expected = 4.0 * std::f64::consts::SQRT_2 + 4.0;
        assert!((field.cost(goal).unwrap() - expected).abs() < 1e-5);
        // A cell the wall encloses is never reached.
        let mut closed = free.clone();
        closed[4 * nx + 4] = false;
        let field = CostField::search(&closed, nx, start, |_| 1.0, None);
        assert_eq!(field.path_to(goal), None);
        assert_eq!(field.cost(goal), None);
    }

    #[test]
    fn tolls_bend_the_path_and_stopping_early_keeps_it() {
        // An open 7 x 3 grid; the middle row costs 10 times more in its middle cells.
        let nx = 7;
        let free = vec![true; 21];
        let toll = |k: usize| {
            if k / nx == 1 && (2..5).contains(&(k % nx)) {
                10.0
            } else {
                1.0
            }
        };
        let (start, goal) = (nx, nx + 6);
        let full = CostField::search(&free, nx, start, toll, None);
        let early = CostField::search(&free, nx, start, toll, Some(goal));
        let path = full.path_to(goal).unwrap();
        assert!(path.iter().all(|&k| toll(k) == 1.0), "{path:?}");
        assert_eq!(early.path_to(goal), Some(path));
    }
}
