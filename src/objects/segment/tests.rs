//! Unit tests of joining segments into objects.

use super::*;

/// A 10x4 grid: a red part (the left six columns) and a blue part (the right
/// four) touching, with no crease. Whether the blue part is a label of the red
/// object or an object of its own is decided by the area it covers, not by its
/// cell count: the same cells seen from nearer (a quarter of the area each) join.
#[test]
fn a_small_part_of_another_colour_joins_by_area_not_by_cells() {
    let (gw, gh) = (10u32, 4u32);
    let n = (gw * gh) as usize;
    let lab: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            if i as u32 % gw < 6 {
                [50.0, 60.0, 40.0]
            } else {
                [50.0, 10.0, -60.0]
            }
        })
        .collect();
    let crease = vec![false; n];
    let segments = || -> Vec<Vec<usize>> {
        let (red, blue): (Vec<usize>, Vec<usize>) = (0..n).partition(|&i| i as u32 % gw < 6);
        vec![red, blue]
    };
    let s = FindSettings::default();
    let regions = |cell_m2: f64| {
        let area_m2 = vec![cell_m2; n];
        let cells = Cells {
            lab: &lab,
            area_m2: &area_m2,
            crease: &crease,
            flat: &vec![false; crease.len()],
            z_m: &vec![None; n],
            bridge_cells_m: 0.0,
            height_m: &vec![None; lab.len()],
        };
        merge_segments((gw, gh), segments(), &cells, |_, _| true, |_, _| true, &s).len()
    };
    // 16 blue cells of 1 cm2 each: 16 cm2, over the 10 cm2 of an object's own.
    assert_eq!(regions(1e-4), 2);
    // The same 16 cells at a quarter of the area: 4 cm2, a label.
    assert_eq!(regions(0.25e-4), 1);
}

/// A 12x3 grid: a red part (columns 0-5) and a small pale part (columns 7-11, a
/// thin handle) with column 6 between them not above the plane (the joint stands
/// lower than `min_height_m`) but near both in depth. The small part joins across
/// it; with the cell between them far in depth (a gap to the table below) it stays
/// its own.
#[test]
fn a_small_part_one_cell_away_joins_when_the_cell_between_is_near() {
    let (gw, gh) = (12u32, 3u32);
    let n = (gw * gh) as usize;
    let col = |i: usize| i as u32 % gw;
    let lab: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            if col(i) < 6 {
                [50.0, 60.0, 40.0]
            } else {
                [85.0, -20.0, 60.0]
            }
        })
        .collect();
    let crease = vec![false; n];
    // 0.6 cm2 a cell: the head's 18 cells are an object (10.8 cm2), the handle's
    // 15 a part (9 cm2).
    let area_m2 = vec![0.6e-4; n];
    let cells = Cells {
        lab: &lab,
        area_m2: &area_m2,
        crease: &crease,
        flat: &vec![false; crease.len()],
        z_m: &vec![None; n],
        bridge_cells_m: 0.0,
        height_m: &vec![None; lab.len()],
    };
    let (head, handle): (Vec<usize>, Vec<usize>) =
        (0..n).filter(|&i| col(i) != 6).partition(|&i| col(i) < 6);
    let s = FindSettings::default();
    let regions = |gap_near: bool| {
        let near = |i: usize, j: usize| gap_near || (col(i) != 6 && col(j) != 6);
        merge_segments(
            (gw, gh),
            vec![head.clone(), handle.clone()],
            &cells,
            |_, _| false,
            near,
            &s,
        )
        .len()
    };
    assert_eq!(regions(true), 1);
    assert_eq!(regions(false), 2);
}

/// A 14x4 grid: one dark object's two parts (columns 0-4 and 9-13, 0.70 m away)
/// either side of a pale one lying across it (columns 5-8, 4 cm nearer). The
/// parts touch nowhere but are one object seen under the occluder; with the middle
/// farther instead (a gap down to the table) they stay two.
#[test]
fn parts_either_side_of_an_occluder_are_one_object() {
    let (gw, gh) = (14u32, 4u32);
    let n = (gw * gh) as usize;
    let col = |i: usize| i as u32 % gw;
    let middle = |i: usize| (5..9).contains(&col(i));
    let lab: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            if middle(i) {
                [85.0, 0.0, 5.0]
            } else {
                [25.0, 2.0, 2.0]
            }
        })
        .collect();
    let crease = vec![false; n];
    let area_m2 = vec![1e-4; n];
    let s = FindSettings::default();
    let regions = |middle_z: f64| {
        let z_m: Vec<Option<f64>> = (0..n)
            .map(|i| Some(if middle(i) { middle_z } else { 0.70 }))
            .collect();
        let cells = Cells {
            lab: &lab,
            area_m2: &area_m2,
            crease: &crease,
            flat: &vec![false; crease.len()],
            z_m: &z_m,
            bridge_cells_m: s.bridge_max_m * 525.0 / 2.0,
            height_m: &vec![None; lab.len()],
        };
        let z = |i: usize| z_m[i].unwrap();
        let segments = vec![
            (0..n).filter(|&i| col(i) < 5).collect(),
            (0..n).filter(|&i| middle(i)).collect(),
            (0..n).filter(|&i| col(i) > 8).collect(),
        ];
        merge_segments(
            (gw, gh),
            segments,
            &cells,
            |i, j| (z(i) - z(j)).abs() < 0.006,
            |i, j| (z(i) - z(j)).abs() < s.near_step_m,
            &s,
        )
        .len()
    };
    assert_eq!(regions(0.66), 2);
    assert_eq!(regions(0.74), 3);
}

/// A 14x4 grid: two dark raised parts (columns 0-3 and 10-13) with a light part
/// between them that the depth reads as the table (a can opener's handles and
/// its metal body). Flat and large enough, the body joins them into one region
/// that holds its cells too; not flat (the table's colour), or too small, it
/// leaves two.
#[test]
fn a_flat_part_joins_the_raised_parts_it_touches() {
    let (gw, gh) = (14u32, 4u32);
    let n = (gw * gh) as usize;
    let col = |i: usize| i as u32 % gw;
    let lab = vec![[30.0, 2.0, 2.0]; n];
    let crease = vec![false; n];
    let z_m = vec![Some(0.7); n];
    let s = FindSettings::default();
    let regions = |is_flat: bool, cell_m2: f64| {
        let flat: Vec<bool> = (0..n)
            .map(|i| is_flat && (4..10).contains(&col(i)))
            .collect();
        let area_m2 = vec![cell_m2; n];
        let cells = Cells {
            lab: &lab,
            area_m2: &area_m2,
            crease: &crease,
            flat: &flat,
            z_m: &z_m,
            bridge_cells_m: 0.0,
            height_m: &vec![None; lab.len()],
        };
        let segments = vec![
            (0..n).filter(|&i| col(i) < 4).collect(),
            (0..n).filter(|&i| col(i) > 9).collect(),
        ];
        let mut out: Vec<usize> =
            merge_segments((gw, gh), segments, &cells, |_, _| false, |_, _| false, &s)
                .iter()
                .map(Vec::len)
                .collect();
        out.sort_unstable();
        out
    };
    // 24 flat cells of 1e-4 m2: 24 cm2, over `flat_min_m2`.
    assert_eq!(regions(true, 1e-4), vec![n]);
    assert_eq!(regions(false, 1e-4), vec![16, 16]);
    assert_eq!(regions(true, 1e-5), vec![16, 16]);
}
