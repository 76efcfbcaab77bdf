//! A small tf buffer: the transforms of `/tf` and `/tf_static`, and the camera's pose in
//! the base frame composed along the tree's chain between them (either direction along
//! each edge). A dynamic edge (an eye-in-hand camera on a moving arm) is taken at the
//! stamp nearest the colour image's.

use std::collections::{HashMap, VecDeque};

use nalgebra::Isometry3;

use super::messages::TfEdge;

/// How many stamps of one dynamic edge are kept.
const HISTORY: usize = 64;

/// One edge's transforms: (stamp ns, `t_parent_child`), oldest first; one entry, at
/// `i64::MIN`, for a static edge.
type Stamped = VecDeque<(i64, Isometry3<f64>)>;

#[derive(Debug, Default, Clone)]
pub struct TfBuffer {
    /// (parent, child) -> its transforms.
    edges: HashMap<(String, String), Stamped>,
}

/// A composed lookup: `t_target_source` and the frames walked, target first.
#[derive(Debug, Clone, PartialEq)]
pub struct Lookup {
    pub t_target_source: Isometry3<f64>,
    pub chain: Vec<String>,
    /// The largest |stamp - wanted| over the dynamic edges used, ns (0: static only).
    pub max_skew_ns: i64,
}

impl TfBuffer {
    pub fn add(&mut self, e: TfEdge, is_static: bool) {
        let h = self.edges.entry((e.parent, e.child)).or_default();
        if is_static {
            h.clear();
            // Static transforms hold at every time.
            h.push_back((i64::MIN, e.t_parent_child));
        } else {
            if h.front().is_some_and(|(s, _)| *s == i64::MIN) {
                // A frame published on both: the latched static entry stays.
                return;
            }
            h.push_back((e.stamp_ns, e.t_parent_child));
            if h.len() > HISTORY {
                h.pop_front();
            }
        }
    }

    /// The edge's transform nearest `at_ns`, and how far its stamp is from it.
    fn at(&self, parent: &str, child: &str, at_ns: i64) -> Option<(Isometry3<f64>, i64)> {
        let h = self.edges.get(&(parent.to_string(), child.to_string()))?;
        h.iter()
            .map(|(s, t)| {
                let skew = if *s == i64::MIN {
                    0
                } else {
                    (s - at_ns).saturating_abs()
                };
                (*t, skew)
            })
            .min_by_key(|(_, skew)| *skew)
    }

    /// `t_target_source` (points in `source` into `target`) along the tree at `at_ns`.
    pub fn lookup(&self, target: &str, source: &str, at_ns: i64) -> Option<Lookup> {
        if target == source {
            return Some(Lookup {
                t_target_source: Isometry3::identity(),
                chain: vec![target.to_string()],
                max_skew_ns: 0,
            });
        }
        // Breadth-first from the target: each reached frame with `t_target_frame`.
        let mut seen: HashMap<String, (Isometry3<f64>, Vec<String>, i64)> = HashMap::new();
        seen.insert(
            target.to_string(),
            (Isometry3::identity(), vec![target.to_string()], 0),
        );
        let mut queue = VecDeque::from([target.to_string()]);
        while let Some(f) = queue.pop_front() {
            let (t_target_f, chain, skew) = seen[&f].clone();
            for (parent, child) in self.edges.keys() {
                let (next, t_f_next, s) = if *parent == f {
                    let (t, s) = self.at(parent, child, at_ns)?;
                    (child, t, s)
                } else if *child == f {
                    let (t, s) = self.at(parent, child, at_ns)?;
                    (parent, t.inverse(), s)
                } else {
                    continue;
                };
                if seen.contains_key(next) {
                    continue;
                }
                let mut c = chain.clone();
                c.push(next.clone());
                seen.insert(next.clone(), (t_target_f * t_f_next, c, skew.max(s)));
                if next == source {
                    let (t, chain, max_skew_ns) = seen.remove(next)?;
                    return Some(Lookup {
                        t_target_source: t,
                        chain,
                        max_skew_ns,
                    });
                }
                queue.push_back(next.clone());
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn edge(p: &str, c: &str, stamp_ns: i64, t: Isometry3<f64>) -> TfEdge {
        TfEdge {
            parent: p.into(),
            child: c.into(),
            stamp_ns,
            t_parent_child: t,
        }
    }

    fn pose(x: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, 0.1, 0.2),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        )
    }

    /// The chain base -> a -> cam, with the second edge given the other way round
    /// (cam as the parent), composes to the product; a dynamic edge is taken nearest
    /// the wanted stamp.
    #[test]
    fn chains_compose_both_ways_and_take_the_nearest_stamp() {
        let mut tf = TfBuffer::default();
        let (a, b) = (pose(0.3, 0.4), pose(-0.1, 1.2));
        tf.add(edge("base", "a", 0, a), true);
        tf.add(edge("cam", "a", 0, b.inverse()), true);
        tf.add(edge("base", "other", 0, pose(9.0, 0.0)), true);
        let l = tf.lookup("base", "cam", 0).unwrap();
        assert!((l.t_target_source.to_homogeneous() - (a * b).to_homogeneous()).amax() < 1e-12);
        assert_eq!(l.chain, ["base", "a", "cam"]);
        assert!(tf.lookup("base", "nowhere", 0).is_none());
        // Dynamic edge: stamps 100 and 200 ns; 180 wants the second.
        let mut tf = TfBuffer::default();
        tf.add(edge("base", "cam", 100, pose(1.0, 0.0)), false);
        tf.add(edge("base", "cam", 200, pose(2.0, 0.0)), false);
        let l = tf.lookup("base", "cam", 180).unwrap();
        assert_eq!(l.t_target_source.translation.x, 2.0);
        assert_eq!(l.max_skew_ns, 20);
    }
}
