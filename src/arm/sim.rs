//! The simulated arm: checks grasps with the arm model's IK and "executes" a plan by
//! waiting out each step's duration (from the joint velocity limits), reporting every
//! step, stoppable at once.

use std::sync::Mutex;
use std::time::Duration;

use nalgebra::Isometry3;
use tokio::sync::mpsc::UnboundedSender;
use tokio_util::sync::CancellationToken;

use super::plan::{
    ArmPlanning, Delivery, GripperCommand, MotionPlan, MotionSpeed, PoseUnits, PreGraspMove,
    ToolSetting, WaypointOffsets,
};
use super::{ArmBackend, ArmError, ArmEvent, ArmMode, ArmModel, BoxFuture, WorkspaceBox};

/// What the simulated arm is doing between calls.
#[derive(Debug, Clone, PartialEq)]
pub struct SimState {
    /// Current joint angles, radians.
    pub q_rad: Vec<f64>,
    /// Current jaw gap, metres.
    pub opening_m: f64,
}

/// The `sim` backend.
#[derive(Debug)]
pub struct SimArm {
    planning: ArmPlanning,
    speed_fraction: f64,
    time_scale: f64,
    state: Mutex<SimState>,
}

impl SimArm {
    /// A simulated `model` at its home pose with the gripper open, the model's workspace
    /// box, half speed, real time.
    pub fn new(model: ArmModel) -> SimArm {
        SimArm::from_planning(ArmPlanning::new(model))
    }

    /// A simulated arm planning with `planning` (model, workspace, waypoints, IK), at the
    /// model's home pose with the gripper open, half speed, real time.
    pub fn from_planning(planning: ArmPlanning) -> SimArm {
        let state = SimState {
            q_rad: planning.model.home_rad.clone(),
            opening_m: planning.model.gripper.max_opening_m,
        };
        SimArm {
            planning,
            speed_fraction: 0.5,
            time_scale: 1.0,
            state: Mutex::new(state),
        }
    }

    /// The simulated arm standing at `q_rad` (its joints before the first motion).
    pub fn with_joints(self, q_rad: Vec<f64>) -> SimArm {
        self.state.lock().expect("sim state").q_rad = q_rad;
        self
    }

    pub fn with_workspace(mut self, workspace: WorkspaceBox) -> SimArm {
        self.planning.workspace = workspace;
        self
    }

    /// Fraction of the joint (and jaw) velocity limits to move at, clamped to [0.01, 1].
    pub fn with_speed_fraction(mut self, fraction: f64) -> SimArm {
        self.speed_fraction = if fraction.is_finite() {
            fraction.clamp(0.01, 1.0)
        } else {
            1.0
        };
        self
    }

    /// Wall-clock seconds per simulated second (1 = real time, 0 = no waiting; tests use
    /// small values).
    pub fn with_time_scale(mut self, scale: f64) -> SimArm {
        self.time_scale = if scale.is_finite() {
            scale.max(0.0)
        } else {
            1.0
        };
        self
    }

    pub fn with_waypoints(mut self, offsets: WaypointOffsets) -> SimArm {
        self.planning.offsets = offsets;
        self
    }

    pub fn model(&self) -> &ArmModel {
        &self.planning.model
    }

    pub fn workspace(&self) -> &WorkspaceBox {
        &self.planning.workspace
    }

    /// The current simulated joints and jaw gap.
    pub fn state(&self) -> SimState {
        self.state.lock().expect("sim state").clone()
    }

    /// Simulated seconds for a joint move at the configured speed fraction.
    pub fn move_duration_s(&self, from_rad: &[f64], to_rad: &[f64]) -> f64 {
        from_rad
            .iter()
            .zip(to_rad)
            .zip(&self.planning.model.joints)
            .map(|((a, b), j)| (b - a).abs() / (j.velocity_rad_s * self.speed_fraction))
            .fold(0.0, f64::max)
    }

    /// Simulated seconds to change the jaw gap.
    pub fn gripper_duration_s(&self, from_m: f64, to_m: f64) -> f64 {
        (to_m - from_m).abs() / (self.planning.model.gripper.speed_m_s * self.speed_fraction)
    }

    /// The shared checks, then the joints: within the limits and reaching each pose.
    fn validate_joints(&self, plan: &MotionPlan) -> Result<(), String> {
        ArmBackend::validate(self, plan).map_err(|e| e.to_string())?;
        let model = &self.planning.model;
        for (w, t, q) in plan.waypoints() {
            if !model.within_limits(q) {
                return Err(format!("{w}: joints {q:?} outside the limits"));
            }
            let (dp, dr) = super::kinematics::pose_error(t, &model.fk_tcp(q));
            if dp.norm() > 2e-3 || dr.norm() > 2f64.to_radians() {
                return Err(format!(
                    "{w}: joints do not reach the pose ({:.1} mm, {:.1} deg off)",
                    dp.norm() * 1e3,
                    dr.norm().to_degrees()
                ));
            }
        }
        Ok(())
    }

    async fn run(
        &self,
        plan: MotionPlan,
        events: UnboundedSender<ArmEvent>,
        halt: CancellationToken,
    ) -> Result<(), ArmError> {
        if let Err(e) = self.validate_joints(&plan) {
            let _ = events.send(ArmEvent::Failed(e.clone()));
            return Err(ArmError::InvalidPlan(e));
        }
        let start = self.state();
        if let Err(e) = super::plan::check_move_to_pre_grasp(&plan, &self.planning, &start.q_rad) {
            let _ = events.send(ArmEvent::Failed(e.to_string()));
            return Err(e);
        }
        let preopen = plan.open_width_m;
        struct Step<'p> {
            name: &'static str,
            q: &'p [f64],
            t: &'p Isometry3<f64>,
            opening_m: f64,
        }
        let steps = [
            Step {
                name: "pre-grasp",
                q: &plan.q_pre_grasp_rad,
                t: &plan.pre_grasp,
                opening_m: preopen,
            },
            Step {
                name: "approach",
                q: &plan.q_grasp_rad,
                t: &plan.grasp,
                opening_m: preopen,
            },
            Step {
                name: "close",
                q: &plan.q_grasp_rad,
                t: &plan.grasp,
                opening_m: plan.width_m,
            },
            Step {
                name: "lift",
                q: &plan.q_lift_rad,
                t: &plan.lift,
                opening_m: plan.width_m,
            },
        ];
        let total = steps.len();
        let mut q_from = start.q_rad.clone();
        let mut open_from = start.opening_m;
        for (index, s) in steps.iter().enumerate() {
            if halt.is_cancelled() {
                let _ = events.send(ArmEvent::Halted);
                return Err(ArmError::Halted);
            }
            let dur_s = self
                .move_duration_s(&q_from, s.q)
                .max(self.gripper_duration_s(open_from, s.opening_m));
            let p = s.t.translation.vector;
            let q_deg: Vec<String> =
                s.q.iter()
                    .map(|v| format!("{:.1}", v.to_degrees()))
                    .collect();
            let detail = format!(
                "q = [{}] deg, tcp = ({:.3}, {:.3}, {:.3}) m, gap {:.1} mm, {:.2} s",
                q_deg.join(", "),
                p.x,
                p.y,
                p.z,
                s.opening_m * 1e3,
                dur_s
            );
            let _ = events.send(ArmEvent::Step {
                index,
                total,
                name: s.name.to_string(),
                detail,
                q_rad: Some(s.q.to_vec()),
            });
            let wall = Duration::from_secs_f64((dur_s * self.time_scale).min(3600.0));
            let began = tokio::time::Instant::now();
            tokio::select! {
                biased;
                _ = halt.cancelled() => {
                    // Stop where the interpolated motion is now.
                    let f = if wall.is_zero() { 1.0 } else {
                        (began.elapsed().as_secs_f64() / wall.as_secs_f64()).clamp(0.0, 1.0)
                    };
                    let mut st = self.state.lock().expect("sim state");
                    st.q_rad = q_from.iter().zip(s.q).map(|(a, b)| a + (b - a) * f).collect();
                    st.opening_m = open_from + (s.opening_m - open_from) * f;
                    drop(st);
                    let _ = events.send(ArmEvent::Halted);
                    return Err(ArmError::Halted);
                }
                _ = tokio::time::sleep(wall) => {}
            }
            q_from = s.q.to_vec();
            open_from = s.opening_m;
            let mut st = self.state.lock().expect("sim state");
            st.q_rad = q_from.clone();
            st.opening_m = open_from;
        }
        let _ = events.send(ArmEvent::Done);
        Ok(())
    }
}

impl ArmBackend for SimArm {
    fn planning(&self) -> &ArmPlanning {
        &self.planning
    }

    fn delivery(&self) -> Delivery {
        Delivery {
            speed: MotionSpeed::SimJointFraction {
                fraction: self.speed_fraction,
            },
            gripper: GripperCommand::Sim,
            poses: PoseUnits::Metres,
            tool: ToolSetting::Sim,
            pre_grasp: PreGraspMove::Joints,
        }
    }

    fn name(&self) -> &str {
        "sim"
    }

    fn mode(&self) -> ArmMode {
        ArmMode::Sim
    }

    fn connect_and_identify<'a>(&'a self) -> BoxFuture<'a, Result<String, ArmError>> {
        Box::pin(async move {
            Ok(format!(
                "simulated {} ({} joints), workspace box {} m, speed {:.0}% of its joint limits",
                self.planning.model.name,
                self.planning.model.dof(),
                self.planning.workspace,
                self.speed_fraction * 100.0
            ))
        })
    }

    fn execute<'a>(
        &'a self,
        plan: MotionPlan,
        events: UnboundedSender<ArmEvent>,
        halt: CancellationToken,
    ) -> BoxFuture<'a, Result<(), ArmError>> {
        Box::pin(self.run(plan, events, halt))
    }
}
