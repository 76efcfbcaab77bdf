//! The `bcap` backend: a DENSO RC8 controller (COBOTTA) over b-CAP (TCP, port 5007).
//!
//! * [`codec`]: VARIANT values and frames (pure).
//! * [`client`]: request/reply over TCP, interim replies skipped, every command logged.
//! * An in-process fake controller for tests and `examples/fake_bcap.rs` lives in
//!   `tests/common/fake_bcap.rs` (not in the library).
//! * [`BcapArm`]: the [`ArmBackend`].
//!
//! Sources: DENSORobot/orin_bcap `Python/bCAPClient/bcapclient.py` (MIT; frame layout,
//! VARIANT encoding, function ids and argument orders: `controller_connect(name,
//! provider, machine, option)`, `controller_getrobot(handle, name, option)`,
//! `robot_execute(handle, command, param)`, `robot_move(handle, comp, pose, option)`,
//! `robot_halt(handle, option)`, `robot_getvariable(handle, name, option)`,
//! `variable_putvalue(handle, value)`), and `shared/arm/protocols.md`.
//!
//! Choices (check them against the RC8 manuals before the first real run):
//!
//! * **Pose**: a string `"P(x, y, z, rx, ry, rz)"`: millimetres and degrees, six
//!   decimals, base frame, the figure left out (the controller picks it). The angles are
//!   roll-pitch-yaw about the fixed base axes: `R = Rz(rz) * Ry(ry) * Rx(rx)`
//!   (nalgebra's `euler_angles()`); UNVERIFIED against DENSO's definition. The pose is
//!   the plan's TCP (grasp frame G): the controller's active tool must be that TCP.
//! * **Tool**: `Robot_Change(robot, "ToolN")` (bcapclient.py `robot_change`, id 66;
//!   PacScript CHANGETOOL) before the first move, N from `[arm.bcap] tool`. Tool 0 is
//!   the flange: then flange poses are sent (the plan's TCP pose times the arm file's
//!   TCP-to-flange). Tool N > 0 must be the arm file's TCP: its definition is read with
//!   `Robot_Execute(robot, "GetToolDef", N)` (the RC8 provider's counterpart of the
//!   `SetToolDef` command) and a definition more than 1 mm / 0.5 degrees off the arm
//!   file's refuses the motion before anything moves; a controller that does not
//!   answer it is named on the step ("not reported by the controller").
//! * **Interpolation**: `comp` 1 (`MOVE P`, PTP) to the pre-grasp's joint solution of
//!   the reach check as a joint-type position `"J(j1, .., j6)"` in degrees (the arm file's
//!   joint angles, from Denso's ROS description, whose joint zeros are the
//!   controller's: ASSUMED), 2 (`MOVE L`, line) for the approach and the lift.
//! * **Gripper**: `Robot_Execute(robot, "HandMoveA", [width_mm (VT_R8), speed_pct
//!   (VT_I4)])` (a VT_VARIANT array): open to the gripper's maximum before the pre-grasp,
//!   close to the plan's width after the approach.
//! * **Speed**: `Robot_Execute(robot, "ExtSpeed", speed_pct as VT_R4)`; the speed is
//!   capped (`max_speed_pct`), a higher one is refused.
//! * **Dry run**: `Robot_GetVariable(robot, "@LOCK", "")` then
//!   `Variable_PutValue(var, true)` (machine lock) right after TakeArm, before the motor.
//! * **Halt**: the client matches replies by serial, so a `Robot_Halt(robot, "")` goes
//!   out on the same connection at once while the Robot_Move waits for its final reply;
//!   the move's reply is then ignored. If a controller serialises requests per
//!   connection, a second connection for the halt is the fallback (not built).
//! * After a halt or a failure nothing more is sent (no GiveArm): the next execute
//!   starts with TakeArm again.

pub mod client;
pub mod codec;
mod execute;

use execute::speed_of;
mod tool;

use std::sync::Mutex;
use std::time::Duration;

use nalgebra::Isometry3;
use tokio::sync::mpsc::UnboundedSender;
use tokio_util::sync::CancellationToken;

use super::link::ConnectionState;
pub use super::plan::pose_mm_deg;
use super::plan::{
    ArmPlanning, Delivery, GripperCommand, MotionPlan, PoseUnits, PreGraspMove, ToolSetting,
    WaypointOffsets,
};
use super::{ArmBackend, ArmError, ArmEvent, ArmMode, ArmModel, BoxFuture, WorkspaceBox};
pub use client::{BcapClient, BcapError, InFlight, SentCommand};
pub use codec::{DecodeError, Packet, Variant, func};
pub use tool::{joint_string, parse_tool_def};

/// Robot_Move interpolation: `MOVE P` (point to point).
pub const COMP_PTP: i32 = 1;
/// Robot_Move interpolation: `MOVE L` (straight line).
pub const COMP_LINE: i32 = 2;

/// Connection and safety settings.
#[derive(Debug, Clone, PartialEq)]
pub struct BcapSettings {
    /// `host:port`, port 5007 on a real RC8.
    pub addr: String,
    /// External speed, percent.
    pub speed_pct: f64,
    /// Speeds above this are refused.
    pub max_speed_pct: f64,
    /// Machine lock (`@LOCK` = true) before moving: the controller runs the motion
    /// without driving the motors.
    pub dry_run: bool,
    /// The watchdog sent with Service_Start (`WDT=<ms>`).
    pub wdt_ms: u32,
    /// Timeout of a call (connect, execute commands, halt).
    pub call_timeout: Duration,
    /// Timeout of a Robot_Move or HandMoveA (final reply).
    pub move_timeout: Duration,
    /// Jaw speed for HandMoveA, percent.
    pub hand_speed_pct: i32,
    /// The controller's tool number made active before moving (`[arm.bcap] tool`);
    /// 0 = the flange, and flange poses are sent.
    pub tool: u32,
}

impl BcapSettings {
    pub fn new(addr: &str) -> BcapSettings {
        BcapSettings {
            addr: addr.to_string(),
            speed_pct: 10.0,
            max_speed_pct: 25.0,
            dry_run: false,
            wdt_ms: 400,
            call_timeout: Duration::from_secs(5),
            move_timeout: Duration::from_secs(60),
            hand_speed_pct: 50,
            tool: 0,
        }
    }
}

/// What the controller said about itself.
#[derive(Debug, Clone, PartialEq)]
pub struct BcapIdentity {
    pub controller_handle: i32,
    pub robot_handle: i32,
    /// The robot variable `@TYPE_NAME` (after [`BcapArm::identify`]).
    pub type_name: Option<String>,
}

#[derive(Debug, Clone)]
struct Connection {
    client: std::sync::Arc<BcapClient>,
    controller: i32,
    robot: i32,
}

/// The `bcap` backend.
#[derive(Debug)]
pub struct BcapArm {
    settings: BcapSettings,
    planning: ArmPlanning,
    log_tx: Option<UnboundedSender<SentCommand>>,
    conn: Mutex<Option<Connection>>,
}

/// `"P(x, y, z, rx, ry, rz)"`, millimetres and degrees, six decimals.
pub fn pose_string(t: &Isometry3<f64>) -> String {
    let v = pose_mm_deg(t);
    format!(
        "P({:.6}, {:.6}, {:.6}, {:.6}, {:.6}, {:.6})",
        v[0], v[1], v[2], v[3], v[4], v[5]
    )
}

impl BcapArm {
    /// A COBOTTA (`models/arms/cobotta.toml`) with its workspace box.
    pub fn cobotta(settings: BcapSettings) -> anyhow::Result<BcapArm> {
        BcapArm::new(settings, ArmModel::builtin("cobotta")?)
    }

    /// Refuses a speed outside (0, max_speed_pct] or a cap above 100 %.
    pub fn new(settings: BcapSettings, model: ArmModel) -> anyhow::Result<BcapArm> {
        BcapArm::from_planning(settings, ArmPlanning::new(model))
    }

    /// [`BcapArm::new`] planning with `planning` (model, workspace, waypoints, IK).
    pub fn from_planning(settings: BcapSettings, planning: ArmPlanning) -> anyhow::Result<BcapArm> {
        speed_of(&settings).check().map_err(anyhow::Error::msg)?;
        Ok(BcapArm {
            planning,
            settings,
            log_tx: None,
            conn: Mutex::new(None),
        })
    }

    pub fn with_workspace(mut self, workspace: WorkspaceBox) -> BcapArm {
        self.planning.workspace = workspace;
        self
    }

    pub fn with_waypoints(mut self, offsets: WaypointOffsets) -> BcapArm {
        self.planning.offsets = offsets;
        self
    }

    /// Every command sent is also sent here (for the UI), from the next connect on.
    pub fn with_command_log(mut self, tx: UnboundedSender<SentCommand>) -> BcapArm {
        self.log_tx = Some(tx);
        self
    }

    pub fn settings(&self) -> &BcapSettings {
        &self.settings
    }

    pub fn model(&self) -> &ArmModel {
        &self.planning.model
    }

    pub fn workspace(&self) -> &WorkspaceBox {
        &self.planning.workspace
    }

    fn is_cobotta(&self) -> bool {
        self.planning
            .model
            .name
            .to_ascii_lowercase()
            .contains("cobotta")
    }

    fn connection(&self) -> Option<Connection> {
        let c = self.conn.lock().expect("bcap connection").clone()?;
        if c.client.closed().is_some() {
            return None;
        }
        Some(c)
    }

    pub fn is_connected(&self) -> bool {
        self.connection().is_some()
    }

    /// Never connected (or disconnected), open, or lost (the client says why).
    pub fn state(&self) -> ConnectionState {
        match self.conn.lock().expect("bcap connection").as_ref() {
            None => ConnectionState::NotConnected,
            Some(c) => match c.client.closed() {
                Some(why) => ConnectionState::Lost(why),
                None => ConnectionState::Open,
            },
        }
    }

    /// Every command sent on the current (or last) connection, in order.
    pub fn sent(&self) -> Vec<SentCommand> {
        self.conn
            .lock()
            .expect("bcap connection")
            .as_ref()
            .map(|c| c.client.sent())
            .unwrap_or_default()
    }

    /// Service_Start("WDT=<ms>"), Controller_Connect("", "CaoProv.DENSO.RC8",
    /// "localhost", ""), Controller_GetRobot(controller, "Arm", ""). Nothing else.
    pub async fn connect(&self) -> Result<BcapIdentity, ArmError> {
        let s = &self.settings;
        let fail = |e: BcapError| ArmError::Failed(format!("connect: {e}"));
        let client = BcapClient::connect(&s.addr, s.call_timeout, self.log_tx.clone())
            .await
            .map_err(fail)?;
        client
            .call(
                func::SERVICE_START,
                vec![Variant::Bstr(format!("WDT={}", s.wdt_ms))],
            )
            .await
            .map_err(fail)?;
        let controller = client
            .call_handle(
                func::CONTROLLER_CONNECT,
                vec![
                    Variant::str(""),
                    Variant::str("CaoProv.DENSO.RC8"),
                    Variant::str("localhost"),
                    Variant::str(""),
                ],
            )
            .await
            .map_err(fail)?;
        let robot = client
            .call_handle(
                func::CONTROLLER_GET_ROBOT,
                vec![
                    Variant::I4(controller),
                    Variant::str("Arm"),
                    Variant::str(""),
                ],
            )
            .await
            .map_err(fail)?;
        *self.conn.lock().expect("bcap connection") = Some(Connection {
            client: std::sync::Arc::new(client),
            controller,
            robot,
        });
        Ok(BcapIdentity {
            controller_handle: controller,
            robot_handle: robot,
            type_name: None,
        })
    }

    /// The handles and the robot's `@TYPE_NAME` (Robot_GetVariable, Variable_GetValue,
    /// Variable_Release).
    pub async fn identify(&self) -> Result<BcapIdentity, ArmError> {
        let c = self
            .connection()
            .ok_or_else(|| ArmError::Refused("not connected".into()))?;
        let fail = |e: BcapError| ArmError::Failed(format!("identify: {e}"));
        let var = c
            .client
            .call_handle(
                func::ROBOT_GET_VARIABLE,
                vec![
                    Variant::I4(c.robot),
                    Variant::str("@TYPE_NAME"),
                    Variant::str(""),
                ],
            )
            .await
            .map_err(fail)?;
        let value = c
            .client
            .call(func::VARIABLE_GET_VALUE, vec![Variant::I4(var)])
            .await
            .map_err(fail)?;
        c.client
            .call(func::VARIABLE_RELEASE, vec![Variant::I4(var)])
            .await
            .map_err(fail)?;
        Ok(BcapIdentity {
            controller_handle: c.controller,
            robot_handle: c.robot,
            type_name: value.first().map(|v| match v {
                Variant::Bstr(s) => s.clone(),
                other => other.to_string(),
            }),
        })
    }

    /// Robot_Release, Controller_Disconnect, Service_Stop; forgets the connection.
    pub async fn disconnect(&self) -> Result<(), ArmError> {
        let Some(c) = self.conn.lock().expect("bcap connection").take() else {
            return Ok(());
        };
        let fail = |e: BcapError| ArmError::Failed(format!("disconnect: {e}"));
        c.client
            .call(func::ROBOT_RELEASE, vec![Variant::I4(c.robot)])
            .await
            .map_err(fail)?;
        c.client
            .call(func::CONTROLLER_DISCONNECT, vec![Variant::I4(c.controller)])
            .await
            .map_err(fail)?;
        c.client
            .call(func::SERVICE_STOP, vec![])
            .await
            .map_err(fail)?;
        Ok(())
    }
}

impl ArmBackend for BcapArm {
    fn connection_state(&self) -> Result<(), crate::arm::link::LinkError> {
        self.state().into_result()
    }
    fn planning(&self) -> &ArmPlanning {
        &self.planning
    }

    fn delivery(&self) -> Delivery {
        Delivery {
            speed: speed_of(&self.settings),
            gripper: GripperCommand::HandMoveA {
                speed_pct: self.settings.hand_speed_pct,
            },
            poses: PoseUnits::BcapMmDeg,
            tool: match self.settings.tool {
                0 => ToolSetting::BcapFlange {
                    t_flange_tcp: self.planning.model.gripper.t_flange_tcp,
                },
                number => ToolSetting::BcapTool { number },
            },
            pre_grasp: PreGraspMove::Joints,
        }
    }

    fn name(&self) -> &str {
        "bcap"
    }

    fn mode(&self) -> ArmMode {
        ArmMode::Real
    }

    fn connect_and_identify<'a>(&'a self) -> BoxFuture<'a, Result<String, ArmError>> {
        Box::pin(async move {
            if !self.is_connected() {
                BcapArm::connect(self).await?;
            }
            let id = self.identify().await?;
            Ok(format!(
                "b-CAP controller at {} (controller handle {}, robot handle {}{}{})",
                self.settings.addr,
                id.controller_handle,
                id.robot_handle,
                id.type_name
                    .as_deref()
                    .map(|t| format!(", type {t}"))
                    .unwrap_or_default(),
                if self.settings.dry_run {
                    ", DRY RUN: machine lock"
                } else {
                    ""
                }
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
