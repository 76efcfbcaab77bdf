//! The clap definitions of every command and flag: the command line's surface, in the
//! library so that tests can parse argument lists without running the binary.

use std::path::PathBuf;
use std::str::FromStr;

use clap::{Parser, Subcommand};

use crate::grasp::PlannerKind;
use crate::grasp::rank::RankerKind;
use crate::scene::PixelBox;
use crate::viz::RerunSink;
use crate::vlm::{Dialect, Generation};

/// Where the shipped files come from (the end of `--help`).
pub const FILES_HELP: &str = "\
Files: the prompts, themes, arm and gripper descriptions and the default scenes are built
into the binary; a folder of yours replaces them, looked up in this order (DATA =
$XDG_DATA_HOME/qwengrasp, default ~/.local/share/qwengrasp; a DATA folder counts only
when it exists):
  prompts    --prompts-dir, config prompts_dir, $QWENGRASP_PROMPTS, DATA/prompts
  themes     --themes-dir, config [tui] themes_dir, $QWENGRASP_THEMES, DATA/themes
  arms       --arm-model FILE.toml, else by name: $QWENGRASP_ARMS/NAME.toml, DATA/arms/NAME.toml
  grippers   by name (an arm file's gripper.profile): $QWENGRASP_GRIPPERS/NAME.toml,
             DATA/grippers/NAME.toml
  scenes     SCENES_DIR, $QWENGRASP_SCENES, DATA/scenes; the built-in scenes are written
             to $XDG_CACHE_HOME/qwengrasp (default ~/.cache/qwengrasp)
  cgn model  (not built in) $QWENGRASP_CGN_DIR, DATA/cgn, the source tree's models/cgn
             (made by tools/setup_cgn.sh)";

#[derive(Parser)]
#[command(
    name = "qwengrasp",
    version,
    about = "Language-driven robot grasping (Qwen-VL + REGNet-style planning)",
    after_help = FILES_HELP
)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    /// Without a command: open the operator's terminal on a folder of scenes (default:
    /// $QWENGRASP_SCENES, DATA/scenes, else the built-in fixture scenes; see below).
    pub scenes_dir: Option<PathBuf>,
    #[command(flatten)]
    pub tui: TuiArgs,
}

/// The config file, which every command but `import` and `synth` reads.
#[derive(clap::Args)]
pub struct ConfigArg {
    /// Config file (default: $QWENGRASP_CONFIG, then
    /// $XDG_CONFIG_HOME/qwengrasp/config.toml). Every flag wins over it.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// The model server (over config `[vlm]` and `prompts_dir`): the terminal and `ask`.
#[derive(clap::Args)]
pub struct ModelArgs {
    /// Model server: the OpenAI dialect's base URL with /v1
    /// (http://127.0.0.1:8000/v1), Ollama's root (http://127.0.0.1:11434), or
    /// DashScope's API root. None (and none configured): the offline grounder.
    #[arg(long)]
    pub endpoint: Option<String>,
    /// Model name as the server knows it (e.g. Qwen/Qwen2.5-VL-7B-Instruct).
    #[arg(long)]
    pub model: Option<String>,
    /// How to talk to the server.
    #[arg(long, value_enum)]
    pub dialect: Option<Dialect>,
    /// Name of the environment variable that holds the API key (the key itself is
    /// never a flag).
    #[arg(long)]
    pub api_key_env: Option<String>,
    /// Qwen-VL generation, when the model name does not tell it.
    #[arg(long, value_enum)]
    pub generation: Option<Generation>,
    /// Use the offline grounder even if an endpoint is configured.
    #[arg(long)]
    pub offline: bool,
    /// Folder of prompt files (over config prompts_dir; default: see below).
    #[arg(long)]
    pub prompts_dir: Option<PathBuf>,
}

/// The grasp planner (over config `[grasp] planner`): the terminal, `plan` and `ask`.
#[derive(clap::Args)]
pub struct PlannerArg {
    /// Grasp planner: geometric, cgn (the learned network; set up once with
    /// tools/setup_cgn.sh) or both (both planners' proposals ranked together). Default:
    /// config [grasp] planner, else both when the network is set up, else geometric.
    #[arg(long, value_parser = PlannerKind::from_str)]
    pub planner: Option<PlannerKind>,
    /// How the grasps are ranked: hand (the hand weights) or fitted (the hand rank's
    /// first eight re-ordered by the model fitted on simulated outcomes,
    /// models/ranker.json). Default: config [grasp] ranker, else hand.
    #[arg(long, value_parser = RankerKind::from_str)]
    pub ranker: Option<RankerKind>,
}

/// The arm (over config `[arm]`): the terminal and `arm check`.
#[derive(clap::Args)]
pub struct ArmArgs {
    /// The arm: sim, bcap://HOST[:PORT], urscript://HOST[:PORT], rosbridge://HOST[:PORT].
    #[arg(long)]
    pub arm: Option<String>,
    /// Arm model: a built-in name (ur5e, cobotta; see below) or a path to a .toml file.
    #[arg(long)]
    pub arm_model: Option<String>,
    /// Workspace box X0,X1,Y0,Y1,Z0,Z1 (metres, base frame; negative numbers welcome):
    /// nothing is sent outside it.
    #[arg(long, allow_hyphen_values = true, value_parser = parse_workspace)]
    pub workspace: Option<crate::arm::WorkspaceBox>,
}

/// The cell's camera (over config `[camera] url`): the terminal and `capture`.
#[derive(clap::Args)]
pub struct CameraArg {
    /// The cell's camera, rosbridge://HOST[:PORT]; topics, frames and the timeout come
    /// from config [camera]. The terminal adds a "live" entry to the scene list
    /// (/capture or Ctrl+R takes a frame).
    #[arg(long, value_parser = parse_camera)]
    pub camera: Option<String>,
}

/// The Rerun log: every command that plans or captures.
#[derive(clap::Args)]
pub struct RerunArg {
    /// Rerun log: auto (a viewer on 127.0.0.1:9876, else the session's .rrd in the
    /// state folder), off, spawn, connect[=URL], save=FILE.rrd. Default: off, except
    /// the terminal's, which is config [tui] rerun (auto unless set).
    #[arg(long, value_parser = RerunSink::from_str)]
    pub rerun: Option<RerunSink>,
}

impl RerunArg {
    /// The sink of `plan`, `ask` and `capture`: off unless given.
    pub fn or_off(&self) -> RerunSink {
        self.rerun.clone().unwrap_or(RerunSink::Off)
    }
}

/// Options of the terminal UI (over the config file).
#[derive(clap::Args)]
pub struct TuiArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub planner: PlannerArg,
    #[command(flatten)]
    pub arm: ArmArgs,
    #[command(flatten)]
    pub camera: CameraArg,
    #[command(flatten)]
    pub rerun: RerunArg,
    /// Colour theme: dark, light, high-contrast.
    #[arg(long)]
    pub theme: Option<String>,
    /// Folder of theme files NAME.toml (over config [tui] themes_dir; default: see below).
    #[arg(long)]
    pub themes_dir: Option<PathBuf>,
}

#[derive(Subcommand)]
pub enum Command {
    /// Plan a grasp on the object inside a pixel box of a recorded scene.
    #[command(after_help = FILES_HELP)]
    Plan(PlanArgs),
    /// Ask the vision-language model (or the offline grounder) about one instruction on
    /// a scene: prints its verdict, box and, for a grasp, the plan.
    #[command(after_help = FILES_HELP)]
    Ask(AskArgs),
    /// Arm tools.
    Arm {
        #[command(subcommand)]
        kind: ArmCommand,
    },
    /// Import recordings of other layouts as scenes.
    Import {
        #[command(subcommand)]
        kind: ImportKind,
    },
    /// Take one RGB-D frame from the cell's camera (rosbridge) and write it as a scene
    /// folder, for `plan`, `ask` and data sets.
    Capture(CaptureArgs),
    /// Render the synthetic fixture scenes (primitives on a table) into a folder.
    Synth {
        /// Output folder; one scene folder per preset is written inside.
        out: PathBuf,
    },
}

// The flags of `plan` (its help text is the variant's doc comment above).
#[derive(clap::Args)]
pub struct PlanArgs {
    /// Scene folder (qwengrasp-scene/1).
    pub scene: PathBuf,
    /// Pixel box X1,Y1,X2,Y2 (x2/y2 exclusive).
    #[arg(long = "box", allow_hyphen_values = true, value_parser = PixelBox::parse)]
    pub bbox: PixelBox,
    /// Print the plan contract's JSON object instead of a summary.
    #[arg(long)]
    pub json: bool,
    /// How many of the best grasps to list.
    #[arg(long, default_value_t = 1)]
    pub top: usize,
    /// Gripper profile (TOML, see models/grippers/*.toml); default: the gripper of the
    /// configured arm ([arm] model; the UR5e's 80 mm parallel jaw unless set).
    #[arg(long)]
    pub gripper: Option<PathBuf>,
    #[command(flatten)]
    pub planner: PlannerArg,
    // [grasp], and [arm] for the gripper, the calibration and the reach check (the arm
    // is never connected).
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub rerun: RerunArg,
}

// The flags of `ask` (its help text is the variant's doc comment above).
#[derive(clap::Args)]
pub struct AskArgs {
    /// Scene folder (qwengrasp-scene/1).
    pub scene: PathBuf,
    /// What the operator typed.
    pub instruction: String,
    /// Print one JSON object (kind, target, box, candidates, reply, backend, model,
    /// latency_ms, plan).
    #[arg(long)]
    pub json: bool,
    /// Print the model's text to stderr as it streams in.
    #[arg(long)]
    pub stream: bool,
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub planner: PlannerArg,
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub rerun: RerunArg,
}

// The flags of `capture` (its help text is the variant's doc comment above).
#[derive(clap::Args)]
pub struct CaptureArgs {
    /// The scene folder to write (must not exist).
    pub out: PathBuf,
    #[command(flatten)]
    pub camera: CameraArg,
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub rerun: RerunArg,
}

/// `--camera`: checked at parse time (a clear error), kept as written.
fn parse_camera(s: &str) -> Result<String, String> {
    s.parse::<crate::camera::CameraUrl>()?;
    Ok(s.trim().to_string())
}

#[derive(Subcommand)]
pub enum ArmCommand {
    /// Connect to the arm, report the controller's identity and state; moves nothing.
    Check(ArmCheckArgs),
}

// The flags of `arm check` (its help text is the variant's doc comment above).
#[derive(clap::Args)]
pub struct ArmCheckArgs {
    #[command(flatten)]
    pub arm: ArmArgs,
    #[command(flatten)]
    pub config: ConfigArg,
}

/// `--workspace`: read as a box at parse time (a clear error).
fn parse_workspace(s: &str) -> Result<crate::arm::WorkspaceBox, String> {
    s.parse::<crate::arm::WorkspaceBox>()
}

#[derive(Subcommand)]
pub enum ImportKind {
    /// A GraspNet-1Billion frame: color/rgb PNG, depth PNG and meta.mat.
    Graspnet { src: PathBuf, out: PathBuf },
}
