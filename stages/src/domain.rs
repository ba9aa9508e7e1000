//! The hemisphere viewpoint grid and the five camera actions.
//!
//! Viewpoints lie on a hemisphere of radius `r` centred on the object:
//! `p = c + r·[cos e·cos a, cos e·sin a, sin e]`, with elevation rows every 9° from 0° to 90°
//! (11 rows) and azimuth columns every 18° (20 distinct columns, 0°..342°). At the pole
//! (e = 90°) all azimuths give the same position, but the cell keeps its azimuth so that
//! moving down again returns to the column it came from.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Number of elevation rows (0°, 9°, ..., 90°).
pub const ELEVATION_ROWS: usize = 11;
/// Number of distinct azimuth columns (0°, 18°, ..., 342°).
pub const AZIMUTH_COLUMNS: usize = 20;
/// Elevation step between rows, degrees.
pub const ELEVATION_STEP_DEG: f64 = 9.0;
/// Azimuth step between columns, degrees.
pub const AZIMUTH_STEP_DEG: f64 = 18.0;

/// One viewpoint cell of the grid: elevation row and azimuth column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Cell {
    /// Elevation row, 0 (horizon) ..= 10 (pole).
    pub row: u8,
    /// Azimuth column, 0 ..= 19.
    pub col: u8,
}

impl Cell {
    /// Row 0, column 0: a viewpoint on the horizon.
    pub const ORIGIN: Cell = Cell { row: 0, col: 0 };

    /// A cell, or `None` when the row or column is off the grid.
    pub fn new(row: usize, col: usize) -> Option<Self> {
        (row < ELEVATION_ROWS && col < AZIMUTH_COLUMNS).then_some(Cell {
            row: row as u8,
            col: col as u8,
        })
    }

    /// Elevation of the cell, degrees.
    pub fn elevation_deg(self) -> f64 {
        f64::from(self.row) * ELEVATION_STEP_DEG
    }

    /// Azimuth of the cell, degrees in `[0, 360)`.
    pub fn azimuth_deg(self) -> f64 {
        f64::from(self.col) * AZIMUTH_STEP_DEG
    }

    /// Index of the cell in row-major order, `row * 20 + col`.
    pub fn index(self) -> usize {
        usize::from(self.row) * AZIMUTH_COLUMNS + usize::from(self.col)
    }

    /// The cell with the given row-major index, or `None` when out of range.
    pub fn from_index(index: usize) -> Option<Self> {
        Cell::new(index / AZIMUTH_COLUMNS, index % AZIMUTH_COLUMNS)
    }

    /// The cell reached by `action`: azimuth wraps around, elevation clamps at 0° and 90°.
    pub fn apply(self, action: Action) -> Cell {
        let (row, col) = (self.row, self.col);
        let cols = AZIMUTH_COLUMNS as u8;
        match action {
            Action::Stay => self,
            Action::Up => Cell {
                row: (row + 1).min(ELEVATION_ROWS as u8 - 1),
                col,
            },
            Action::Down => Cell {
                row: row.saturating_sub(1),
                col,
            },
            Action::Left => Cell {
                row,
                col: (col + cols - 1) % cols,
            },
            Action::Right => Cell {
                row,
                col: (col + 1) % cols,
            },
        }
    }

    /// Whether two cells are the same physical viewpoint (all pole cells coincide).
    pub fn same_viewpoint(self, other: Cell) -> bool {
        let pole = ELEVATION_ROWS as u8 - 1;
        self == other || (self.row == pole && other.row == pole)
    }
}

impl std::fmt::Display for Cell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "(e {:.0}°, a {:.0}°)",
            self.elevation_deg(),
            self.azimuth_deg()
        )
    }
}

/// One of the five admissible camera moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Action {
    /// Stay at the current viewpoint.
    Stay,
    /// One elevation row up (towards the pole).
    Up,
    /// One elevation row down (towards the horizon).
    Down,
    /// One azimuth column back (−18°).
    Left,
    /// One azimuth column on (+18°).
    Right,
}

impl Action {
    /// All five actions, in a fixed order (ties between actions break in this order).
    pub const ALL: [Action; 5] = [
        Action::Stay,
        Action::Up,
        Action::Down,
        Action::Left,
        Action::Right,
    ];

    /// A stable small integer for the action (its position in [`Action::ALL`]).
    pub fn code(self) -> u8 {
        match self {
            Action::Stay => 0,
            Action::Up => 1,
            Action::Down => 2,
            Action::Left => 3,
            Action::Right => 4,
        }
    }

    /// The action with the given [`Action::code`].
    pub fn from_code(code: u8) -> Option<Action> {
        Action::ALL.get(usize::from(code)).copied()
    }
}

/// The hemisphere grid: radius and centre (the object's position).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Hemisphere {
    /// Radius, metres (or the scenario's unit). Always positive and finite.
    pub radius: f64,
    /// Centre of the hemisphere: the object, in the world/base frame.
    pub centre: Vector3<f64>,
}

impl Hemisphere {
    /// A hemisphere; `None` unless the radius is positive and everything is finite.
    pub fn new(radius: f64, centre: Vector3<f64>) -> Option<Self> {
        (radius.is_finite() && radius > 0.0 && centre.iter().all(|v| v.is_finite()))
            .then_some(Hemisphere { radius, centre })
    }

    /// Position of a cell relative to the centre (what the reward basis takes).
    pub fn relative_position(&self, cell: Cell) -> Vector3<f64> {
        let e = cell.elevation_deg().to_radians();
        let a = cell.azimuth_deg().to_radians();
        Vector3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin()) * self.radius
    }

    /// Absolute position of a cell in the world frame.
    pub fn position(&self, cell: Cell) -> Vector3<f64> {
        self.centre + self.relative_position(cell)
    }

    /// Unit vector from the viewpoint towards the centre: the camera's look-at direction.
    pub fn look_direction(&self, cell: Cell) -> Vector3<f64> {
        -self.relative_position(cell) / self.radius
    }

    /// The grid cell nearest to a world position (by angle as seen from the centre).
    ///
    /// Positions under the horizon snap to row 0; the centre itself maps to the pole.
    pub fn nearest_cell(&self, position: &Vector3<f64>) -> Cell {
        let d = position - self.centre;
        let horizontal = d.x.hypot(d.y);
        let e = d.z.atan2(horizontal).to_degrees().clamp(0.0, 90.0);
        let a = d.y.atan2(d.x).to_degrees().rem_euclid(360.0);
        let row = (e / ELEVATION_STEP_DEG).round() as usize;
        let col = ((a / AZIMUTH_STEP_DEG).round() as usize) % AZIMUTH_COLUMNS;
        Cell {
            row: row.min(ELEVATION_ROWS - 1) as u8,
            col: col as u8,
        }
    }

    /// The cell at the given elevation and azimuth in degrees (nearest grid cell).
    pub fn cell_at_degrees(&self, elevation_deg: f64, azimuth_deg: f64) -> Cell {
        let e = elevation_deg.to_radians();
        let a = azimuth_deg.to_radians();
        let p = self.centre + Vector3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin());
        self.nearest_cell(&p)
    }

    /// Every cell of the grid, row-major (220 cells, of which the 20 pole cells coincide).
    pub fn cells(&self) -> impl Iterator<Item = Cell> {
        (0..ELEVATION_ROWS * AZIMUTH_COLUMNS).filter_map(Cell::from_index)
    }

    /// The distinct viewpoints: every cell below the pole, plus one pole cell (201 in all).
    pub fn distinct_cells(&self) -> impl Iterator<Item = Cell> {
        self.cells()
            .filter(|c| usize::from(c.row) < ELEVATION_ROWS - 1 || c.col == 0)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn s1() -> Hemisphere {
        Hemisphere::new(3.0, Vector3::zeros()).unwrap()
    }

    #[test]
    fn the_paper_start_is_a_grid_cell() {
        let p = s1().position(s1().cell_at_degrees(45.0, 198.0));
        assert!(
            (p - Vector3::new(-2.0175, -0.6555, 2.1213)).norm() < 1e-3,
            "{p}"
        );
    }

    #[test]
    fn the_paper_target_is_a_grid_cell() {
        let p = s1().position(s1().cell_at_degrees(36.0, 36.0));
        assert!(
            (p - Vector3::new(1.9635, 1.4266, 1.7634)).norm() < 1e-3,
            "{p}"
        );
    }

    #[test]
    fn the_nearest_cell_of_the_paper_start_position_is_the_start() {
        let h = s1();
        assert_eq!(
            h.nearest_cell(&Vector3::new(-2.0175, -0.6555, 2.1213)),
            h.cell_at_degrees(45.0, 198.0)
        );
    }

    #[test]
    fn actions_wrap_the_azimuth() {
        let c = Cell::new(0, 0).unwrap();
        assert_eq!(c.apply(Action::Left), Cell::new(0, 19).unwrap());
        assert_eq!(Cell::new(0, 19).unwrap().apply(Action::Right), c);
    }

    #[test]
    fn actions_clamp_the_elevation() {
        let bottom = Cell::new(0, 0).unwrap();
        assert_eq!(bottom.apply(Action::Down), bottom);
        let top = Cell::new(10, 3).unwrap();
        assert_eq!(top.apply(Action::Up), top);
        assert_eq!(top.apply(Action::Down), Cell::new(9, 3).unwrap());
    }

    #[test]
    fn stay_stays() {
        let c = Cell::new(4, 7).unwrap();
        assert_eq!(c.apply(Action::Stay), c);
    }

    #[test]
    fn grid_counts() {
        let h = s1();
        assert_eq!(h.cells().count(), 220);
        assert_eq!(h.distinct_cells().count(), 201);
    }

    #[test]
    fn look_direction_points_at_centre() {
        let h = Hemisphere::new(0.375, Vector3::new(0.0, -0.3, 0.0)).unwrap();
        for cell in h.cells() {
            let p = h.position(cell);
            let hit = p + h.look_direction(cell) * h.radius;
            assert!((hit - h.centre).norm() < 1e-12);
        }
    }

    #[test]
    fn bad_hemispheres_are_refused() {
        assert!(Hemisphere::new(0.0, Vector3::zeros()).is_none());
        assert!(Hemisphere::new(-1.0, Vector3::zeros()).is_none());
        assert!(Hemisphere::new(f64::NAN, Vector3::zeros()).is_none());
        assert!(Hemisphere::new(1.0, Vector3::new(f64::INFINITY, 0.0, 0.0)).is_none());
    }

    proptest! {
        #[test]
        fn cell_position_round_trip(index in 0usize..220, r in 0.1f64..10.0, cx in -1.0f64..1.0) {
            let h = Hemisphere::new(r, Vector3::new(cx, -cx, 0.5)).unwrap();
            let cell = Cell::from_index(index).unwrap();
            let back = h.nearest_cell(&h.position(cell));
            prop_assert!(back.same_viewpoint(cell), "{cell} -> {back}");
            prop_assert!((h.relative_position(cell).norm() - r).abs() < 1e-9);
        }

        #[test]
        fn actions_stay_on_grid(index in 0usize..220, code in 0u8..5) {
            let cell = Cell::from_index(index).unwrap();
            let next = cell.apply(Action::from_code(code).unwrap());
            prop_assert!(Cell::new(next.row as usize, next.col as usize).is_some());
            let dr = (i32::from(next.row) - i32::from(cell.row)).abs();
            let dc = (i32::from(next.col) - i32::from(cell.col)).rem_euclid(20).min((i32::from(cell.col) - i32::from(next.col)).rem_euclid(20));
            prop_assert!(dr + dc <= 1);
        }
    }
}
