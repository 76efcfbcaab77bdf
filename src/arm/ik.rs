//! Numerical inverse kinematics: Levenberg-Marquardt with error-dependent damping
//! (Sugihara 2011) on position + orientation, joint limits enforced by clamping after
//! every step, from a fixed list of deterministic seeds.

use std::f64::consts::PI;

use nalgebra::allocator::Allocator;
use nalgebra::{Const, DefaultAllocator, Dim, Dyn, Isometry3, OVector, U1, U6, Vector6};

use super::ArmModel;
use super::kinematics::pose_error;

/// IK settings. The defaults: success below 1 mm and 1 degree.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    /// Accept a solution whose TCP is closer than this to the target, metres.
    pub position_tol_m: f64,
    /// ... and whose orientation differs by less than this, radians.
    pub orientation_tol_rad: f64,
    /// Iterations per seed.
    pub max_iterations: usize,
    /// How many seeds to try at most (the list of [`ArmModel::ik_seeds`]).
    pub max_seeds: usize,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            position_tol_m: 1e-3,
            orientation_tol_rad: 1f64.to_radians(),
            max_iterations: 80,
            max_seeds: 32,
        }
    }
}

/// A joint solution.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    /// Joint angles, radians, within the limits.
    pub q_rad: Vec<f64>,
    pub position_error_m: f64,
    pub orientation_error_rad: f64,
    /// Iterations used, over all seeds tried.
    pub iterations: usize,
}

/// Why IK found nothing, with the best attempt's residual.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{reason} (best: {:.1} mm, {:.2} deg)", best_position_error_m * 1e3, best_orientation_error_rad.to_degrees())]
pub struct IkFailure {
    pub reason: String,
    pub best_position_error_m: f64,
    pub best_orientation_error_rad: f64,
    /// The target is farther than the arm can possibly reach (no IK was run).
    pub beyond_reach: bool,
}

/// Orientation errors are weighted as this many metres per radian, so 1 degree weighs
/// like 3.5 mm.
const ROT_WEIGHT_M: f64 = 0.2;

impl ArmModel {
    /// Upper bound of the distance from the base origin to the TCP: the sum of every
    /// fixed translation along the chain (triangle inequality).
    pub fn reach_bound_m(&self) -> f64 {
        self.joints
            .iter()
            .map(|j| {
                j.t_parent_joint.translation.vector.norm() + j.t_post.translation.vector.norm()
            })
            .sum::<f64>()
            + self.t_last_flange.translation.vector.norm()
            + self.gripper.t_flange_tcp.translation.vector.norm()
    }

    /// The deterministic IK seeds for a target: the home pose with the first joint turned
    /// toward the target, the plain home pose, then that yaw-aligned home pose with fixed
    /// quasi-random seeds (golden-ratio sequence), alternately within +-0.6 rad of that
    /// pose and anywhere in the limits, clamped. The same target gives the same seeds.
    pub fn ik_seeds(&self, t_base_tcp: &Isometry3<f64>, count: usize) -> Vec<Vec<f64>> {
        let home = self.home_rad.clone();
        let mut aligned = home.clone();
        if let Some(j0) = self.joints.first() {
            let w = j0.t_parent_joint.rotation * j0.axis.into_inner();
            if w.z.abs() > 0.9 {
                let h = self.fk_tcp(&home).translation.vector;
                let t = t_base_tcp.translation.vector;
                if t.xy().norm() > 1e-6 && h.xy().norm() > 1e-6 {
                    let d = t.y.atan2(t.x) - h.y.atan2(h.x);
                    let d = d.sin().atan2(d.cos()) * w.z.signum();
                    aligned[0] = home[0] + d;
                }
            }
        }
        self.clamp(&mut aligned);
        let mut seeds = vec![aligned.clone(), home];
        const PHI: f64 = 0.618_033_988_749_894_9;
        let mut k = 1usize;
        while seeds.len() < count {
            let mut s = aligned.clone();
            for (i, (v, j)) in s.iter_mut().zip(&self.joints).enumerate() {
                // A fixed low-discrepancy value in [0, 1) per (seed, joint).
                let u = ((k * (i + 1)) as f64 * PHI + 0.5 * i as f64 * PHI).fract();
                if k % 2 == 1 {
                    // Near the yaw-aligned home pose (the first joint kept).
                    if i > 0 {
                        *v += (u - 0.5) * 1.2;
                    }
                } else {
                    // Anywhere in the limits (ranges wider than 2 pi are cut to +-pi
                    // around home).
                    let lo = j.lower_rad.max(*v - PI);
                    let hi = j.upper_rad.min(*v + PI);
                    *v = lo + u * (hi - lo);
                }
            }
            self.clamp(&mut s);
            seeds.push(s);
            k += 1;
        }
        seeds.truncate(count);
        seeds
    }

    /// Solves for `t_base_tcp`, trying `first_seed` (if any) and then
    /// [`ArmModel::ik_seeds`]; the first seed that converges wins.
    pub fn solve_ik(
        &self,
        t_base_tcp: &Isometry3<f64>,
        first_seed: Option<&[f64]>,
        opts: &IkOptions,
    ) -> Result<IkSolution, IkFailure> {
        let dist = t_base_tcp.translation.vector.norm();
        let bound = self.reach_bound_m();
        if dist > bound {
            return Err(IkFailure {
                reason: format!(
                    "target {:.3} m from the base, beyond the arm's {:.3} m reach",
                    dist, bound
                ),
                best_position_error_m: dist - bound,
                best_orientation_error_rad: 0.0,
                beyond_reach: true,
            });
        }
        let mut seeds = Vec::with_capacity(opts.max_seeds + 1);
        if let Some(s) = first_seed {
            let mut s = s.to_vec();
            s.resize(self.dof(), 0.0);
            self.clamp(&mut s);
            seeds.push(s);
        }
        seeds.extend(self.ik_seeds(t_base_tcp, opts.max_seeds));
        let mut best = (f64::INFINITY, f64::INFINITY);
        let mut iterations = 0;
        for seed in seeds {
            let (q, ep, er, it) = self.lm_from(t_base_tcp, &seed, opts);
            iterations += it;
            if ep < opts.position_tol_m && er < opts.orientation_tol_rad {
                return Ok(IkSolution {
                    q_rad: q,
                    position_error_m: ep,
                    orientation_error_rad: er,
                    iterations,
                });
            }
            if ep + ROT_WEIGHT_M * er < best.0 + ROT_WEIGHT_M * best.1 {
                best = (ep, er);
            }
        }
        Err(IkFailure {
            reason: "no joint solution within the limits".into(),
            best_position_error_m: best.0,
            best_orientation_error_rad: best.1,
            beyond_reach: false,
        })
    }

    /// The joints at `to` reached along the straight line from `from` (where the arm is
    /// at `q_from`), the way a linear move goes: the pose stepped at most 1 cm and 3
    /// degrees at a time, each step one LM run from the step before (no other seeds),
    /// so the solution stays on the branch the arm is on. `Err` where a step does not
    /// converge within the limits, or a joint turns more than 15 degrees in one step
    /// (a singularity, or a jump to another branch).
    pub fn solve_straight(
        &self,
        from: &Isometry3<f64>,
        q_from: &[f64],
        to: &Isometry3<f64>,
        opts: &IkOptions,
    ) -> Result<IkSolution, IkFailure> {
        const STEP_M: f64 = 0.01;
        const STEP_RAD: f64 = 3.0 * std::f64::consts::PI / 180.0;
        const MAX_JOINT_STEP_RAD: f64 = 15.0 * std::f64::consts::PI / 180.0;
        let (dp, dr) = pose_error(to, from);
        let steps = ((dp.norm() / STEP_M).ceil())
            .max((dr.norm() / STEP_RAD).ceil())
            .max(1.0) as usize;
        let mut q = q_from.to_vec();
        let mut iterations = 0;
        let (mut ep, mut er) = (0.0, 0.0);
        for k in 1..=steps {
            let pose = from.lerp_slerp(to, k as f64 / steps as f64);
            let (q_next, p_err, r_err, it) = self.lm_from(&pose, &q, opts);
            iterations += it;
            let fail = |reason: String| IkFailure {
                reason,
                best_position_error_m: p_err,
                best_orientation_error_rad: r_err,
                beyond_reach: false,
            };
            if p_err >= opts.position_tol_m || r_err >= opts.orientation_tol_rad {
                return Err(fail(format!(
                    "the straight move stops {:.0} % of the way: no joint solution within the limits",
                    100.0 * (k - 1) as f64 / steps as f64
                )));
            }
            let turn = q
                .iter()
                .zip(&q_next)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            if turn > MAX_JOINT_STEP_RAD {
                return Err(fail(format!(
                    "the straight move passes a singularity {:.0} % of the way (a joint turns {:.0} degrees in one step of at most 1 cm and 3 degrees)",
                    100.0 * (k - 1) as f64 / steps as f64,
                    turn.to_degrees()
                )));
            }
            q = q_next;
            (ep, er) = (p_err, r_err);
        }
        Ok(IkSolution {
            q_rad: q,
            position_error_m: ep,
            orientation_error_rad: er,
            iterations,
        })
    }

    /// One LM run; returns (q, position error, orientation error, iterations). Six
    /// joints (the built-in arms) run on stack matrices: an unreachable target costs
    /// every seed's full run, and heap matrices made most of that cost.
    fn lm_from(
        &self,
        target: &Isometry3<f64>,
        q: &[f64],
        opts: &IkOptions,
    ) -> (Vec<f64>, f64, f64, usize) {
        match self.dof() {
            6 => self.lm_in(target, q, opts, Const::<6>),
            n => self.lm_in(target, q, opts, Dyn(n)),
        }
    }

    fn lm_in<D: Dim>(
        &self,
        target: &Isometry3<f64>,
        q0: &[f64],
        opts: &IkOptions,
        n: D,
    ) -> (Vec<f64>, f64, f64, usize)
    where
        DefaultAllocator: Allocator<U6, D> + Allocator<D, U6> + Allocator<D, D> + Allocator<D>,
    {
        let dof = n.value();
        let w = Vector6::new(1.0, 1.0, 1.0, ROT_WEIGHT_M, ROT_WEIGHT_M, ROT_WEIGHT_M);
        let mut q =
            OVector::<f64, D>::from_fn_generic(n, U1, |i, _| q0.get(i).copied().unwrap_or(0.0));
        let (tcp, mut jac) = self.tcp_jacobian(&q, n);
        let mut err = weighted_error(target, &tcp, &w);
        let mut e2 = err.norm_squared();
        // Converge well past the acceptance tolerance (cheap near the solution).
        let tight = (0.01 * opts.position_tol_m).powi(2);
        let mut lambda_bias = 1e-4;
        let mut it = 0;
        let mut stalled = 0;
        while it < opts.max_iterations && e2 > tight {
            it += 1;
            let mut jw = jac.clone();
            for r in 0..6 {
                for c in 0..dof {
                    jw[(r, c)] *= w[r];
                }
            }
            let damp = 0.5 * e2 + lambda_bias;
            // Projected step: a joint at a limit that the step pushes further out is
            // locked (its column removed) and the step solved again.
            let mut locked = OVector::<bool, D>::from_element_generic(n, U1, false);
            let mut dq = OVector::<f64, D>::zeros_generic(n, U1);
            for _pass in 0..3 {
                for (c, l) in locked.iter().enumerate() {
                    if *l {
                        jw.column_mut(c).fill(0.0);
                    }
                }
                let jt = jw.transpose();
                let mut a = &jt * &jw;
                for i in 0..dof {
                    a[(i, i)] += damp;
                }
                let g = &jt * err;
                let Some(ch) = a.cholesky() else { break };
                dq = ch.solve(&g);
                let mut more = false;
                for (i, j) in self.joints.iter().enumerate() {
                    let out = (q[i] <= j.lower_rad + 1e-12 && dq[i] < 0.0)
                        || (q[i] >= j.upper_rad - 1e-12 && dq[i] > 0.0);
                    if out && !locked[i] {
                        locked[i] = true;
                        more = true;
                    }
                }
                if !more {
                    break;
                }
                for (i, l) in locked.iter().enumerate() {
                    if *l {
                        dq[i] = 0.0;
                    }
                }
            }
            let m = dq.amax();
            if m > 0.5 {
                dq *= 0.5 / m;
            }
            let mut q_new = &q + &dq;
            self.clamp(q_new.as_mut_slice());
            let (tcp_new, jac_new) = self.tcp_jacobian(&q_new, n);
            let err_new = weighted_error(target, &tcp_new, &w);
            let e2_new = err_new.norm_squared();
            if e2_new < e2 {
                stalled = if e2 - e2_new < 1e-4 * e2 {
                    stalled + 1
                } else {
                    0
                };
                q = q_new;
                jac = jac_new;
                err = err_new;
                e2 = e2_new;
                lambda_bias = (lambda_bias * 0.5).max(1e-7);
            } else {
                // Rejected: damp harder.
                lambda_bias *= 10.0;
                stalled += 1;
            }
            if stalled > 10 {
                break;
            }
        }
        let q: Vec<f64> = q.iter().copied().collect();
        let (dp, dr) = pose_error(target, &self.fk_tcp(&q));
        (q, dp.norm(), dr.norm(), it)
    }
}

fn weighted_error(target: &Isometry3<f64>, tcp: &Isometry3<f64>, w: &Vector6<f64>) -> Vector6<f64> {
    let (dp, dr) = pose_error(target, tcp);
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z).component_mul(w)
}
