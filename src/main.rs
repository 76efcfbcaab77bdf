//! `qwengrasp`: the command line.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::{Parser, Subcommand};

use qwengrasp::grasp::output::{plan_json, plan_summary};
use qwengrasp::grasp::{GripperProfile, Pipeline, PlannerConfig};
use qwengrasp::scene::{PixelBox, Scene, graspnet, synth};

#[derive(Parser)]
#[command(
    name = "qwengrasp",
    version,
    about = "Language-driven robot grasping (Qwen-VL + REGNet-style planning)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Plan a grasp on the object inside a pixel box of a recorded scene.
    Plan {
        /// Scene folder (qwengrasp-scene/1).
        scene: PathBuf,
        /// Pixel box X1,Y1,X2,Y2 (x2/y2 exclusive).
        #[arg(long = "box", value_parser = PixelBox::parse)]
        bbox: PixelBox,
        /// Print the plan contract's JSON object instead of a summary.
        #[arg(long)]
        json: bool,
        /// How many of the best grasps to list.
        #[arg(long, default_value_t = 1)]
        top: usize,
        /// Gripper profile (TOML, see models/grippers/); default: the 80 mm parallel jaw.
        #[arg(long)]
        gripper: Option<PathBuf>,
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
    match cli.command {
        Command::Plan {
            scene,
            bbox,
            json,
            top,
            gripper,
        } => {
            let t0 = Instant::now();
            let gripper = match gripper {
                Some(p) => GripperProfile::load(&p)?,
                None => GripperProfile::default_parallel(),
            };
            let scene = Scene::load(&scene)?;
            bbox.validate(scene.camera().width, scene.camera().height)
                .map_err(|e| anyhow::anyhow!("--box: {e}"))?;
            let load_ms = t0.elapsed().as_secs_f64() * 1e3;
            let pipeline = Pipeline::geometric(PlannerConfig {
                gripper,
                top_k: top.max(5),
                ..PlannerConfig::default()
            });
            let mut outcome = pipeline.plan(&scene, bbox);
            outcome.timings_ms.insert(0, ("load", load_ms));
            let total_ms = t0.elapsed().as_secs_f64() * 1e3;
            let t_base_cam = scene.t_base_cam.as_ref();
            if json {
                let v = plan_json(
                    &outcome,
                    t_base_cam,
                    &pipeline.config.gripper.name,
                    top,
                    total_ms,
                );
                println!("{}", serde_json::to_string(&v)?);
            } else {
                print!("{}", plan_summary(&outcome, t_base_cam, top, total_ms));
            }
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
