//! `qwengrasp`: the command line.

use std::path::PathBuf;
use std::process::ExitCode;
use std::str::FromStr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::{Parser, Subcommand};

use qwengrasp::ask;
use qwengrasp::config::AppConfig;
use qwengrasp::grasp::output::plan_summary;
use qwengrasp::grasp::{GripperProfile, PlannerKind};
use qwengrasp::scene::{PixelBox, Scene, graspnet, synth};
use qwengrasp::session::{ArmContext, propose};
use qwengrasp::viz::{PlanDrawing, RerunSink, Viz};
use qwengrasp::vlm::prompts::Prompts;
use qwengrasp::vlm::verdict::{Verdict, VerdictBody};
use qwengrasp::vlm::{Dialect, Generation};

/// Where the shipped files come from (the end of `--help`).
const FILES_HELP: &str = "\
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
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Without a command: open the operator's terminal on a folder of scenes (default:
    /// $QWENGRASP_SCENES, DATA/scenes, else the built-in fixture scenes; see below).
    scenes_dir: Option<PathBuf>,
    #[command(flatten)]
    tui: TuiArgs,
}

/// Options of the terminal UI (over the config file).
#[derive(clap::Args)]
struct TuiArgs {
    /// Config file (default: $QWENGRASP_CONFIG, then $XDG_CONFIG_HOME/qwengrasp/config.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Model server (see `ask --help`); none = the offline grounder.
    #[arg(long)]
    endpoint: Option<String>,
    /// Model name as the server knows it (e.g. Qwen/Qwen2.5-VL-7B-Instruct).
    #[arg(long)]
    model: Option<String>,
    /// How to talk to the server.
    #[arg(long, value_enum)]
    dialect: Option<Dialect>,
    /// Use the offline grounder even if an endpoint is configured.
    #[arg(long)]
    offline: bool,
    /// Colour theme: dark, light, high-contrast.
    #[arg(long)]
    theme: Option<String>,
    /// Folder of theme files NAME.toml (over config [tui] themes_dir; default: see below).
    #[arg(long)]
    themes_dir: Option<PathBuf>,
    /// Folder of prompt files (over config prompts_dir; default: see below).
    #[arg(long)]
    prompts_dir: Option<PathBuf>,
    /// Arm model: a built-in name (ur5e, cobotta; see below) or a path to a .toml file.
    #[arg(long)]
    arm_model: Option<String>,
    /// The arm: sim, bcap://HOST[:PORT], urscript://HOST[:PORT], rosbridge://HOST[:PORT].
    #[arg(long)]
    arm: Option<String>,
    /// Workspace box X0,X1,Y0,Y1,Z0,Z1 (metres, base frame; negative numbers welcome):
    /// nothing is sent outside it.
    #[arg(long, allow_hyphen_values = true, value_parser = parse_workspace)]
    workspace: Option<String>,
    /// Rerun log: auto (a viewer on 127.0.0.1:9876, else the session's .rrd in the
    /// state folder), off, spawn, connect[=URL], save=FILE.rrd. Default: config [tui] rerun.
    #[arg(long, value_parser = RerunSink::from_str)]
    rerun: Option<RerunSink>,
    /// Grasp planner: geometric or cgn (the learned network; set up once with
    /// tools/setup_cgn.sh). Default: config [grasp] planner, else geometric.
    #[arg(long, value_parser = PlannerKind::from_str)]
    planner: Option<PlannerKind>,
}

#[derive(Subcommand)]
enum Command {
    /// Plan a grasp on the object inside a pixel box of a recorded scene.
    #[command(after_help = FILES_HELP)]
    Plan {
        /// Scene folder (qwengrasp-scene/1).
        scene: PathBuf,
        /// Pixel box X1,Y1,X2,Y2 (x2/y2 exclusive).
        #[arg(long = "box", allow_hyphen_values = true, value_parser = PixelBox::parse)]
        bbox: PixelBox,
        /// Print the plan contract's JSON object instead of a summary.
        #[arg(long)]
        json: bool,
        /// How many of the best grasps to list.
        #[arg(long, default_value_t = 1)]
        top: usize,
        /// Gripper profile (TOML, see models/grippers/*.toml); default: the gripper of the
        /// configured arm ([arm] model; the UR5e's 80 mm parallel jaw unless set).
        #[arg(long)]
        gripper: Option<PathBuf>,
        /// Grasp planner: geometric or cgn (the learned network; set up once with
        /// tools/setup_cgn.sh). Default: config [grasp] planner, else geometric.
        #[arg(long, value_parser = PlannerKind::from_str)]
        planner: Option<PlannerKind>,
        /// Config file (default: $QWENGRASP_CONFIG, then
        /// $XDG_CONFIG_HOME/qwengrasp/config.toml): [grasp], and [arm] for the gripper,
        /// the calibration and the reach check (the arm is never connected).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Log the scene, box and grasps to Rerun: off, spawn, connect[=URL],
        /// save=FILE.rrd, auto.
        #[arg(long, default_value = "off", value_parser = RerunSink::from_str)]
        rerun: RerunSink,
    },
    /// Ask the vision-language model (or the offline grounder) about one instruction on
    /// a scene: prints its verdict, box and, for a grasp, the plan.
    #[command(after_help = FILES_HELP)]
    Ask {
        /// Scene folder (qwengrasp-scene/1).
        scene: PathBuf,
        /// What the operator typed.
        instruction: String,
        /// Print one JSON object (kind, target, box, candidates, reply, backend, model,
        /// latency_ms, plan).
        #[arg(long)]
        json: bool,
        /// Model server: the OpenAI dialect's base URL with /v1
        /// (http://127.0.0.1:8000/v1), Ollama's root (http://127.0.0.1:11434), or
        /// DashScope's API root.
        #[arg(long)]
        endpoint: Option<String>,
        /// Model name as the server knows it (e.g. Qwen/Qwen2.5-VL-7B-Instruct).
        #[arg(long)]
        model: Option<String>,
        #[arg(long, value_enum)]
        dialect: Option<Dialect>,
        /// Name of the environment variable that holds the API key.
        #[arg(long)]
        api_key_env: Option<String>,
        /// Qwen-VL generation, when the model name does not tell it.
        #[arg(long, value_enum)]
        generation: Option<Generation>,
        /// Use the offline keyword grounder even if an endpoint is configured.
        #[arg(long)]
        offline: bool,
        /// Config file (default: $QWENGRASP_CONFIG, then
        /// $XDG_CONFIG_HOME/qwengrasp/config.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Grasp planner: geometric or cgn (the learned network; set up once with
        /// tools/setup_cgn.sh). Default: config [grasp] planner, else geometric.
        #[arg(long, value_parser = PlannerKind::from_str)]
        planner: Option<PlannerKind>,
        /// Print the model's text to stderr as it streams in.
        #[arg(long)]
        stream: bool,
        /// Folder of prompt files (over config prompts_dir; default: see below).
        #[arg(long)]
        prompts_dir: Option<PathBuf>,
        /// Log the scene, verdict and grasps to Rerun: off, spawn, connect[=URL],
        /// save=FILE.rrd, auto.
        #[arg(long, default_value = "off", value_parser = RerunSink::from_str)]
        rerun: RerunSink,
    },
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
    /// Render the synthetic fixture scenes (primitives on a table) into a folder.
    Synth {
        /// Output folder; one scene folder per preset is written inside.
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum ArmCommand {
    /// Connect to the arm, report the controller's identity and state; moves nothing.
    Check {
        /// sim, bcap://HOST[:PORT], urscript://HOST[:PORT], rosbridge://HOST[:PORT].
        #[arg(long)]
        arm: Option<String>,
        /// Arm model: a built-in name (ur5e, cobotta; see `qwengrasp --help`) or a path
        /// to a .toml file.
        #[arg(long)]
        arm_model: Option<String>,
        /// Workspace box X0,X1,Y0,Y1,Z0,Z1 (metres, base frame; negative numbers welcome).
        #[arg(long, allow_hyphen_values = true, value_parser = parse_workspace)]
        workspace: Option<String>,
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

/// `--workspace`: checked as a box at parse time (a clear error), kept as its text.
fn parse_workspace(s: &str) -> Result<String, String> {
    s.parse::<qwengrasp::arm::WorkspaceBox>()?;
    Ok(s.to_string())
}

#[derive(Subcommand)]
enum ImportKind {
    /// A GraspNet-1Billion frame: color/rgb PNG, depth PNG and meta.mat.
    Graspnet { src: PathBuf, out: PathBuf },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("qwengrasp: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let Some(command) = cli.command else {
        return open_tui(cli.scenes_dir, cli.tui);
    };
    match command {
        Command::Plan {
            scene,
            bbox,
            json,
            top,
            gripper,
            planner,
            config,
            rerun,
        } => {
            let t0 = Instant::now();
            let mut cfg = AppConfig::load(config.as_deref())?;
            if let Some(p) = planner {
                cfg.grasp.planner = p;
            }
            let viz = Viz::open(&rerun, qwengrasp::viz::session_rrd_path)?;
            let gripper = gripper.map(|p| GripperProfile::load(&p)).transpose()?;
            let ctx = ArmContext::from_config(&cfg, gripper)?;
            let scene = Scene::load(&scene)?;
            bbox.validate(scene.camera().width, scene.camera().height)
                .map_err(|e| anyhow::anyhow!("--box: {e}"))?;
            let load_ms = t0.elapsed().as_secs_f64() * 1e3;
            let mut proposal = propose(&scene, bbox, &ctx, top).map_err(anyhow::Error::msg)?;
            proposal.outcome.timings_ms.insert(0, ("load", load_ms));
            let total_ms = t0.elapsed().as_secs_f64() * 1e3;
            if json {
                println!("{}", serde_json::to_string(&proposal.json(top, total_ms))?);
            } else {
                let known = proposal.base.filter(|b| !b.source.is_assumed());
                print!(
                    "{}",
                    plan_summary(
                        &proposal.outcome,
                        known.as_ref().map(|b| &b.t_base_cam),
                        top,
                        total_ms
                    )
                );
                println!("{}", proposal.arm_summary());
            }
            if viz.is_on() {
                let verdict = Verdict {
                    body: VerdictBody::Grasp {
                        target: Some("box".into()),
                        box_px: bbox,
                    },
                    reply: format!("plan --box {},{},{},{}", bbox.x1, bbox.y1, bbox.x2, bbox.y2),
                    note: None,
                };
                let drawing = PlanDrawing::of(&scene, &proposal.outcome, &proposal.gripper);
                log_headless(viz, scene, &verdict.reply.clone(), &verdict, Some(drawing))?;
            }
            Ok(())
        }
        Command::Ask {
            scene,
            instruction,
            json,
            endpoint,
            model,
            dialect,
            api_key_env,
            generation,
            offline,
            config,
            planner,
            stream,
            prompts_dir,
            rerun,
        } => {
            let mut cfg = AppConfig::load(config.as_deref())?;
            if let Some(p) = planner {
                cfg.grasp.planner = p;
            }
            let arm = ArmContext::from_config(&cfg, None)?;
            let viz = Viz::open(&rerun, qwengrasp::viz::session_rrd_path)?;
            let mut settings = cfg.vlm;
            if endpoint.is_some() {
                settings.endpoint = endpoint;
            }
            if let Some(m) = model {
                settings.model = m;
            }
            if let Some(d) = dialect {
                settings.dialect = d;
            }
            if api_key_env.is_some() {
                settings.api_key_env = api_key_env;
            }
            if generation.is_some() {
                settings.generation = generation;
            }
            if offline {
                settings.endpoint = None;
            }
            let prompts = Prompts::find(prompts_dir.or(cfg.prompts_dir).as_deref())?;
            let scene = Scene::load(&scene)?;
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?;
            let out = rt.block_on(ask::ask(
                &scene,
                &instruction,
                &settings,
                &prompts,
                &arm,
                |piece| {
                    if stream {
                        eprint!("{piece}");
                    }
                },
            ))?;
            if stream && out.raw_text.is_some() {
                eprintln!();
            }
            if json {
                println!("{}", serde_json::to_string(&out.to_json())?);
            } else {
                print!("{}", ask_summary(&out));
            }
            if viz.is_on() {
                let drawing = out
                    .proposal
                    .as_ref()
                    .map(|p| PlanDrawing::of(&scene, &p.outcome, &p.gripper));
                log_headless(viz, scene, &instruction, &out.verdict, drawing)?;
            }
            Ok(())
        }
        Command::Arm {
            kind:
                ArmCommand::Check {
                    arm,
                    arm_model,
                    workspace,
                    config,
                },
        } => {
            let mut cfg = AppConfig::load(config.as_deref())?;
            if let Some(u) = arm {
                cfg.arm.url = u;
            }
            if let Some(m) = arm_model {
                cfg.arm.model = m;
            }
            if workspace.is_some() {
                cfg.arm.workspace = workspace;
            }
            let backend = qwengrasp::arm::connect::open(&cfg.arm)?;
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?;
            let who = rt
                .block_on(backend.connect_and_identify())
                .map_err(|e| anyhow::anyhow!("{}: {e}", cfg.arm.url))?;
            println!("{}: {who}", cfg.arm.url);
            println!("nothing was moved");
            Ok(())
        }
        Command::Import {
            kind: ImportKind::Graspnet { src, out },
        } => {
            graspnet::import(&src, &out)?;
            let s = Scene::load(&out)
                .with_context(|| format!("re-reading the imported scene {}", out.display()))?;
            println!(
                "imported {} -> {} ({}x{})",
                src.display(),
                out.display(),
                s.camera().width,
                s.camera().height
            );
            Ok(())
        }
        Command::Synth { out } => {
            for dir in synth::write_presets(&out)? {
                println!("{}", dir.display());
            }
            Ok(())
        }
    }
}

fn open_tui(scenes_dir: Option<PathBuf>, a: TuiArgs) -> anyhow::Result<()> {
    let mut config = AppConfig::load(a.config.as_deref())?;
    if a.endpoint.is_some() {
        config.vlm.endpoint = a.endpoint;
    }
    if let Some(m) = a.model {
        config.vlm.model = m;
    }
    if let Some(d) = a.dialect {
        config.vlm.dialect = d;
    }
    if a.offline {
        config.vlm.endpoint = None;
    }
    if let Some(t) = a.theme {
        config.tui.theme = t;
    }
    if a.themes_dir.is_some() {
        config.tui.themes_dir = a.themes_dir;
    }
    if a.prompts_dir.is_some() {
        config.prompts_dir = a.prompts_dir;
    }
    if let Some(m) = a.arm_model {
        config.arm.model = m;
    }
    if let Some(u) = a.arm {
        config.arm.url = u;
    }
    if a.workspace.is_some() {
        config.arm.workspace = a.workspace;
    }
    if let Some(p) = a.planner {
        config.grasp.planner = p;
    }
    config.grasp.check().map_err(anyhow::Error::msg)?;
    let rerun = match a.rerun {
        Some(r) => r,
        None => RerunSink::from_str(&config.tui.rerun)
            .map_err(|e| anyhow::anyhow!("config [tui] rerun: {e}"))?,
    };
    let prompts = Prompts::find(config.prompts_dir.as_deref())?;
    let scenes_dir = match scenes_dir {
        Some(d) => d,
        None => qwengrasp::shipped::default_scenes_dir()?.0,
    };
    qwengrasp::tui::run::run(qwengrasp::tui::run::TuiOptions {
        scenes_dir,
        config,
        prompts,
        transcript: true,
        rerun,
    })
}

/// One turn of a headless command to the Rerun log, then the log closed (its file
/// complete) before the process exits.
fn log_headless(
    viz: Viz,
    scene: Scene,
    instruction: &str,
    verdict: &Verdict,
    drawing: Option<PlanDrawing>,
) -> anyhow::Result<()> {
    let color = scene.load_color()?;
    viz.scene(0, Arc::new(scene), Arc::new(color));
    viz.turn(1, instruction);
    viz.verdict(1, verdict);
    if let Some(d) = drawing {
        viz.plan(1, d);
    }
    let label = viz.label().to_string();
    if !viz.close(Duration::from_secs(10)) {
        eprintln!(
            "qwengrasp: the Rerun log ({label}) did not finish within 10 s; some of it may be missing"
        );
    }
    Ok(())
}

/// The readable form of an `ask`.
fn ask_summary(out: &ask::AskOutcome) -> String {
    let v = &out.verdict;
    let mut s = format!("{}  {}\n", v.kind().as_str().to_uppercase(), v.reply);
    if let Some(t) = v.target() {
        s += &format!("  target: {t}\n");
    }
    if let Some(b) = v.box_px() {
        s += &format!("  box: [{}, {}, {}, {}] px\n", b.x1, b.y1, b.x2, b.y2);
    }
    for (i, b) in v.candidates().iter().enumerate() {
        if v.box_px() != Some(*b) {
            s += &format!(
                "  candidate {}: [{}, {}, {}, {}] px\n",
                i + 1,
                b.x1,
                b.y1,
                b.x2,
                b.y2
            );
        }
    }
    if let Some(n) = &v.note {
        s += &format!("  note: {n}\n");
    }
    if let Some(p) = &out.plan {
        match p.get("grasp").filter(|g| !g.is_null()) {
            Some(g) => {
                s += &format!(
                    "  plan: grasp, score {:.2}, width {:.1} mm\n",
                    g["score"].as_f64().unwrap_or(f64::NAN),
                    g["width"].as_f64().unwrap_or(f64::NAN) * 1e3
                )
            }
            None => {
                s += &format!(
                    "  plan: no grasp: {}\n",
                    p["reason"].as_str().unwrap_or("?")
                )
            }
        }
    }
    s += &format!(
        "  {} / {}, {:.0} ms\n",
        out.backend, out.model, out.latency_ms
    );
    s
}
