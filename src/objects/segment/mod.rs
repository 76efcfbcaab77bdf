//! Cells to regions: flood fills over the grid, creases regrown, segments joined into
//! objects, and what an object's outline borders.

use nalgebra::Point3;

use super::colour::lab_gap;
use super::{FindSettings, Ring};
use valley::{Extent, parted_by_valley};

mod valley;

/// The [`Ring`] of region `members`.
pub(super) fn ring_of(
    gw: u32,
    gh: u32,
    members: &[usize],
    grid: &[Option<Point3<f64>>],
    above: &[Option<f64>],
    on_table: impl Fn(usize) -> bool,
) -> Ring {
    let inside: std::collections::HashSet<usize> = members.iter().copied().collect();
    let mut seen = std::collections::HashSet::new();
    let (mut table, mut objects, mut unknown, mut edge) = (0.0, 0.0, 0.0, 0.0);
    for &i in members {
        for j in neighbours(gw, gh, i) {
            if j == usize::MAX {
                edge += 1.0;
            } else if !inside.contains(&j) && seen.insert(j) {
                if above[j].is_some() {
                    objects += 1.0;
                } else if grid[j].is_some() && on_table(j) {
                    table += 1.0;
                } else {
                    unknown += 1.0;
                }
            }
        }
    }
    let n = f64::max(table + objects + unknown + edge, 1.0);
    Ring {
        table: table / n,
        objects: objects / n,
        unknown: unknown / n,
        edge: edge / n,
    }
}

/// What is known of each grid cell, for joining segments.
pub(super) struct Cells<'a> {
    /// CIELAB.
    pub lab: &'a [[f64; 3]],
    /// The area the cell's point stands for, facing the camera, square metres (0
    /// without depth).
    pub area_m2: &'a [f64],
    /// At a crease (a valley where touching objects meet).
    pub crease: &'a [bool],
    /// At the table's height but not of its colour (a flat part: a can opener's
    /// metal body).
    pub flat: &'a [bool],
    /// The cell's depth, metres (`None`: no reading).
    pub z_m: &'a [Option<f64>],
    /// How many cells a bridge under an occluder may span, per metre of depth
    /// (`bridge_max_m * fx / stride`: a length on the table seen from depth z is
    /// this times 1/z cells).
    pub bridge_cells_m: f64,
    /// Height above the plane of the cells above it, metres.
    pub height_m: &'a [Option<f64>],
}

/// The border two segments share, in cells.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord)]
pub(super) struct Border {
    /// Neighbours of continuous depth.
    joined: u32,
    /// Of those, at a crease.
    creased: u32,
    /// Neighbours within `near_step_m` in depth (the joined ones too).
    near: u32,
    /// Bridges under an occluder ([`occlusion_bridges`]).
    bridged: u32,
    /// Both touch one flat part ([`flat_parts`]).
    flat_linked: bool,
    /// Over the depth-continuous neighbours, the sum of the lower one's height above
    /// the plane, micrometres (the border's mean height, for [`valley`]).
    floor_um: u64,
}

/// Joins segments into objects. Segments touch where neighbouring cells are depth
/// continuous, or near in depth across one cell that is not above the plane. Touching
/// segments of one colour are one object (a fold of one object is a crease too: a
/// teddy's arm, a brick's studs); touching segments of different
/// colours are one object only when no crease parts them and one of them is small
/// (a label, a lid). Segments that touch nowhere but are bridged under an occluder
/// ([`occlusion_bridges`]) are one object when their colours are alike, and so are
/// segments that touch one flat part ([`flat_parts`]; its cells are then the
/// object's too). A segment
/// still smaller than `split_min_m2` then joins the touching neighbour it shares the
/// longest border with.
pub(super) fn merge_segments(
    (gw, gh): (u32, u32),
    segments: Vec<Vec<usize>>,
    cells: &Cells<'_>,
    depth_joined: impl Fn(usize, usize) -> bool,
    near: impl Fn(usize, usize) -> bool,
    s: &FindSettings,
) -> Vec<Vec<usize>> {
    let Cells {
        lab,
        area_m2,
        crease,
        height_m,
        ..
    } = *cells;
    let height = |i: usize| height_m[i].unwrap_or(0.0);
    let n = segments.len();
    let mut label = vec![usize::MAX; lab.len()];
    for (k, m) in segments.iter().enumerate() {
        for &i in m {
            label[i] = k;
        }
    }
    // Shared borders per pair of segments: (depth-continuous cells, of them at a
    // crease, cells within `near` in depth: one object's top and side seen across
    // its silhouette). Segments one cell apart, the cell between them not above the
    // plane but near both in depth, border as near neighbours do: where a part meets
    // another it can stand lower than `min_height_m` (a mallet's thin handle at its
    // head).
    let mut border: std::collections::HashMap<(usize, usize), Border> = Default::default();
    for i in 0..lab.len() {
        let a = label[i];
        if a == usize::MAX {
            continue;
        }
        for (d, j) in neighbours(gw, gh, i).into_iter().enumerate() {
            if j == usize::MAX {
                continue;
            }
            if label[j] == usize::MAX {
                // Across the cell between: the one beyond it in the same direction.
                let k = neighbours(gw, gh, j)[d];
                if k == usize::MAX || k < i {
                    continue;
                }
                let b = label[k];
                if b != usize::MAX && b != a && near(i, j) && near(j, k) {
                    border.entry((a.min(b), a.max(b))).or_default().near += 1;
                }
                continue;
            }
            let b = label[j];
            if j < i || b == a {
                continue;
            }
            let joined = depth_joined(i, j);
            if !joined && !near(i, j) {
                continue;
            }
            let e = border.entry((a.min(b), a.max(b))).or_default();
            if joined {
                e.joined += 1;
                e.creased += u32::from(crease[i] || crease[j]);
                e.floor_um += (height(i).min(height(j)).max(0.0) * 1e6).round() as u64;
            }
            e.near += 1;
        }
    }
    for (pair, n) in occlusion_bridges((gw, gh), &label, cells, s) {
        border.entry(pair).or_default().bridged = n;
    }
    let flat = flat_parts((gw, gh), &label, cells, s);
    for part in &flat {
        for (x, &a) in part.touches.iter().enumerate() {
            for &b in &part.touches[x + 1..] {
                border.entry((a, b)).or_default().flat_linked = true;
            }
        }
    }
    // Running colour sums and sizes of the merged sets.
    let mut parent: Vec<usize> = (0..n).collect();
    let mut sum: Vec<[f64; 3]> = segments
        .iter()
        .map(|m| {
            m.iter().fold([0.0; 3], |acc, &i| {
                [acc[0] + lab[i][0], acc[1] + lab[i][1], acc[2] + lab[i][2]]
            })
        })
        .collect();
    let mut size: Vec<usize> = segments.iter().map(Vec::len).collect();
    let mut area: Vec<f64> = segments
        .iter()
        .map(|m| m.iter().map(|&i| area_m2[i]).sum())
        .collect();
    let mut extent: Vec<Extent> = segments.iter().map(|m| Extent::of(m, gw, height)).collect();
    fn find(parent: &mut [usize], mut k: usize) -> usize {
        while parent[k] != k {
            parent[k] = parent[parent[k]];
            k = parent[k];
        }
        k
    }
    let colour_gap = |sum: &[[f64; 3]], size: &[usize], a: usize, b: usize| {
        lab_gap(
            sum[a].map(|x| x / size[a] as f64),
            sum[b].map(|x| x / size[b] as f64),
        )
    };
    let small = |m2: f64| m2 < s.split_min_m2;
    let mut pairs: Vec<((usize, usize), Border)> = border.into_iter().collect();
    pairs.sort_unstable();
    // Passes until nothing joins: one colour first, then small parts without a crease.
    loop {
        let mut joined = false;
        let mut order: Vec<(f64, (usize, usize), Border)> = pairs
            .iter()
            .filter_map(|&((a, b), border)| {
                let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
                (ra != rb).then(|| (colour_gap(&sum, &size, ra, rb), (a, b), border))
            })
            .collect();
        order.sort_by(|x, y| x.0.total_cmp(&y.0));
        for (_, (a, b), border) in order {
            let Border {
                joined: cells,
                creased,
                near: near_cells,
                bridged,
                flat_linked,
                ..
            } = border;
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            if ra == rb {
                continue;
            }
            let gap = colour_gap(&sum, &size, ra, rb);
            // Two large parts of one colour meeting in a valley are two objects: their
            // border summed over all their segments, as joined so far.
            let mut valley = || {
                let mut shared = Border::default();
                for &((x, y), b) in &pairs {
                    let (rx, ry) = (find(&mut parent, x), find(&mut parent, y));
                    if (rx, ry) == (ra, rb) || (rx, ry) == (rb, ra) {
                        shared.joined += b.joined;
                        shared.creased += b.creased;
                        shared.floor_um += b.floor_um;
                    }
                }
                parted_by_valley(&shared, &extent[ra], &extent[rb], s)
            };
            let same_colour = gap < s.merge_colour
                && (cells >= 2 || (near_cells >= 2 && gap < s.near_colour))
                && !(area[ra].min(area[rb]) >= s.valley_min_m2 && valley());
            let part = creased * 2 < cells && (small(area[ra]) || small(area[rb]));
            let under = near_cells == 0 && bridged >= s.bridge_min_cells && gap < s.bridge_colour;
            if same_colour || part || under || flat_linked {
                parent[rb] = ra;
                let add = sum[rb];
                for (x, y) in sum[ra].iter_mut().zip(add) {
                    *x += y;
                }
                size[ra] += size[rb];
                area[ra] += area[rb];
                let e = extent[rb];
                extent[ra].join(&e);
                joined = true;
            }
        }
        if !joined {
            break;
        }
    }
    // Small leftovers join the neighbour they share the longest border with.
    let mut shared: std::collections::HashMap<(usize, usize), u32> = Default::default();
    for &(
        (a, b),
        Border {
            joined: cells,
            near,
            ..
        },
    ) in &pairs
    {
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        // Parts seen only across an occluder do not touch.
        if ra != rb && near > 0 {
            *shared.entry((ra, rb)).or_default() += cells;
            *shared.entry((rb, ra)).or_default() += cells;
        }
    }
    let mut best: std::collections::HashMap<usize, (u32, usize)> = Default::default();
    for (&(a, b), &cells) in &shared {
        if small(area[a]) && !small(area[b]) {
            let e = best.entry(a).or_insert((0, b));
            if cells > e.0 || (cells == e.0 && b < e.1) {
                *e = (cells, b);
            }
        }
    }
    for (a, (_, b)) in best {
        parent[a] = b;
    }
    let mut by_root: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for (k, m) in segments.into_iter().enumerate() {
        let r = find(&mut parent, k);
        by_root.entry(r).or_default().extend(m);
    }
    // A flat part is its objects' too (their box and mask reach over it).
    for part in flat {
        if let Some(&k) = part.touches.first().filter(|_| part.touches.len() >= 2) {
            let r = find(&mut parent, k);
            by_root.entry(r).or_default().extend(part.cells);
        }
    }
    by_root.into_values().collect()
}

/// Bridges under occluders: from a cell of segment `a`, straight across cells that
/// stand nearer the camera than it (something lying across the object), to a cell of
/// another segment at about its depth and colour: the two are one object's parts
/// seen either side of what lies on it (a tube under a clamp). Counted per pair.
fn occlusion_bridges(
    (gw, gh): (u32, u32),
    label: &[usize],
    cells: &Cells<'_>,
    s: &FindSettings,
) -> std::collections::HashMap<(usize, usize), u32> {
    let mut out: std::collections::HashMap<(usize, usize), u32> = Default::default();
    for i in 0..label.len() {
        let a = label[i];
        let Some(zi) = cells.z_m[i].filter(|_| a != usize::MAX) else {
            continue;
        };
        let max_cells = (cells.bridge_cells_m / zi).ceil() as usize;
        for d in 0..4 {
            let mut j = neighbours(gw, gh, i)[d];
            if j == usize::MAX || label[j] == a {
                continue;
            }
            // Across: cells nearer than `zi` (the occluder), cells of no reading and
            // the ramp at its edges (mixed pixels), to the first cell at about `zi`
            // after at least two nearer ones; a cell far below ends it (a gap).
            let (mut nearer, mut steps, mut landing) = (0usize, 0usize, None);
            while j != usize::MAX && steps <= max_cells {
                match cells.z_m[j] {
                    Some(zj) if zj < zi - s.occluder_step_m => nearer += 1,
                    Some(zj) if (zj - zi).abs() < s.bridge_depth_m && nearer >= 2 => {
                        landing = Some(j);
                        break;
                    }
                    Some(zj) if zj > zi + s.bridge_depth_m => break,
                    _ => {}
                }
                steps += 1;
                j = neighbours(gw, gh, j)[d];
            }
            let Some(k) = landing.filter(|_| nearer * 2 >= steps) else {
                continue;
            };
            let b = label[k];
            if b != usize::MAX && b != a && lab_gap(cells.lab[i], cells.lab[k]) < s.colour_edge {
                *out.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
    }
    out
}

/// A 4-connected set of `cells.flat` cells that no segment holds, and the segments it
/// touches (by two cells or more; sorted).
struct FlatPart {
    cells: Vec<usize>,
    touches: Vec<usize>,
}

/// The flat parts of at least `flat_min_m2` that touch two segments or more: the
/// segments are one object's raised parts joined by a part the depth camera reads as
/// the table.
fn flat_parts(
    (gw, gh): (u32, u32),
    label: &[usize],
    cells: &Cells<'_>,
    s: &FindSettings,
) -> Vec<FlatPart> {
    let free = |i: usize| cells.flat[i] && label[i] == usize::MAX;
    let mut seen = vec![false; label.len()];
    let mut out = Vec::new();
    for start in 0..label.len() {
        if seen[start] || !free(start) {
            continue;
        }
        seen[start] = true;
        let (mut stack, mut members) = (vec![start], Vec::new());
        let mut touch: std::collections::BTreeMap<usize, u32> = Default::default();
        while let Some(i) = stack.pop() {
            members.push(i);
            for j in neighbours(gw, gh, i) {
                if j == usize::MAX {
                    continue;
                }
                if label[j] != usize::MAX {
                    *touch.entry(label[j]).or_default() += 1;
                } else if !seen[j] && free(j) {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        let area_m2: f64 = members.iter().map(|&i| cells.area_m2[i]).sum();
        let touches: Vec<usize> = touch
            .into_iter()
            .filter(|&(_, n)| n >= 2)
            .map(|(k, _)| k)
            .collect();
        if area_m2 >= s.flat_min_m2 && touches.len() >= 2 {
            out.push(FlatPart {
                cells: members,
                touches,
            });
        }
    }
    out
}

/// Grows `regions` into the cells above the plane that none holds (creases, small
/// colour parts left out of a split), each cell to the region it is reached from
/// first in breadth-first order over depth-continuous neighbours.
pub(super) fn regrow(
    gw: u32,
    gh: u32,
    above: &[Option<f64>],
    regions: Vec<Vec<usize>>,
    joined: impl Fn(usize, usize) -> bool,
) -> Vec<Vec<usize>> {
    let mut label = vec![usize::MAX; above.len()];
    let mut queue = std::collections::VecDeque::new();
    for (k, m) in regions.iter().enumerate() {
        for &i in m {
            label[i] = k;
            queue.push_back(i);
        }
    }
    let mut out = regions;
    while let Some(i) = queue.pop_front() {
        for j in neighbours(gw, gh, i) {
            if j != usize::MAX && label[j] == usize::MAX && above[j].is_some() && joined(i, j) {
                label[j] = label[i];
                out[label[i]].push(j);
                queue.push_back(j);
            }
        }
    }
    out
}

/// The 4-neighbours of grid cell `i` (`usize::MAX` off the grid).
pub(super) fn neighbours(gw: u32, gh: u32, i: usize) -> [usize; 4] {
    let (gu, gv) = ((i as u32) % gw, (i as u32) / gw);
    let mut near = [usize::MAX; 4];
    if gu > 0 {
        near[0] = i - 1;
    }
    if gu + 1 < gw {
        near[1] = i + 1;
    }
    if gv > 0 {
        near[2] = i - gw as usize;
    }
    if gv + 1 < gh {
        near[3] = i + gw as usize;
    }
    near
}

/// The 4-connected regions of the cells `above` the plane, neighbours joined where
/// `joined(i, j)`.
pub(super) fn flood(
    gw: u32,
    gh: u32,
    above: &[Option<f64>],
    joined: impl Fn(usize, usize) -> bool,
) -> Vec<Vec<usize>> {
    let mut label = vec![usize::MAX; above.len()];
    let mut regions: Vec<Vec<usize>> = Vec::new();
    for start in 0..above.len() {
        if above[start].is_none() || label[start] != usize::MAX {
            continue;
        }
        let id = regions.len();
        let mut stack = vec![start];
        let mut members = Vec::new();
        label[start] = id;
        while let Some(i) = stack.pop() {
            members.push(i);
            for j in neighbours(gw, gh, i) {
                if j != usize::MAX && label[j] == usize::MAX && above[j].is_some() && joined(i, j) {
                    label[j] = id;
                    stack.push(j);
                }
            }
        }
        regions.push(members);
    }
    regions
}

#[cfg(test)]
mod tests;
