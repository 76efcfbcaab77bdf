//! The commands' bodies: each gets its flags and the config with those flags laid over
//! it (see [`super::Overrides`]), and runs.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;

use crate::cli::args::{AskArgs, CaptureArgs, PlanArgs};
use crate::cli::output::print_out;
use crate::config::AppConfig;
use crate::grasp::GripperProfile;
use crate::grasp::output::plan_summary;
use crate::scene::{Scene, graspnet, synth};
use crate::session::ask;
use crate::session::{ArmContext, propose};
use crate::viz::{PlanDrawing, RerunSink, Viz};
use crate::vlm::prompts::Prompts;
use crate::vlm::verdict::{Verdict, VerdictBody};

/// `plan`: the best grasps on the object inside a pixel box. `t0` is when the command
/// started, so that the plan's `load` timing counts the config file too.
pub fn plan(a: PlanArgs, cfg: AppConfig, t0: Instant) -> anyhow::Result<()> {
    let PlanArgs {
        scene,
        bbox,
        json,
        top,
        gripper,
        rerun,
        ..
    } = a;
    let viz = Viz::open(&rerun.or_off(), crate::viz::session_rrd_path)?;
    // The arm and gripper models are read on a second thread while this one decodes the
    // depth image (0.3 to 0.4 ms of a plan); their errors still come first.
    let read_arm = || -> anyhow::Result<ArmContext> {
        let gripper = gripper.as_deref().map(GripperProfile::load).transpose()?;
        ArmContext::from_config(&cfg, gripper)
    };
    let (ctx, scene) = std::thread::scope(|s| {
        let reader = std::thread::Builder::new()
            .name("read-arm".into())
            .spawn_scoped(s, read_arm);
        let scene = Scene::load(&scene);
        let ctx = match reader {
            Ok(h) => h.join().unwrap_or_else(|_| {
                Err(anyhow::anyhow!("reading the arm and gripper models failed"))
            }),
            // No second thread to be had: read them here.
            Err(_) => read_arm(),
        };
        (ctx, scene)
    });
    let ctx = ctx?;
    let scene = scene?;
    bbox.validate(scene.camera().width, scene.camera().height)
        .map_err(|e| anyhow::anyhow!("--box: {e}"))?;
    let load_ms = t0.elapsed().as_secs_f64() * 1e3;
    let mut proposal = propose(&scene, bbox, &ctx, top).map_err(anyhow::Error::msg)?;
    proposal.outcome.timings_ms.insert(0, ("load", load_ms));
    let total_ms = t0.elapsed().as_secs_f64() * 1e3;
    let text = if json {
        serde_json::to_string(&proposal.json(top, total_ms))? + "\n"
    } else {
        let known = proposal.known_base();
        plan_summary(
            &proposal.outcome,
            known.as_ref().map(|b| &b.t_base_cam),
            top,
            total_ms,
        ) + &proposal.arm_summary()
            + "\n"
    };
    // A closed stdout does not stop the recording: it is written, then reported.
    let printed = print_out(&text);
    if viz.is_on() {
        let verdict = Verdict {
            body: VerdictBody::Grasp {
                target: Some("box".into()),
                box_px: bbox,
            },
            reply: format!("plan --box {},{},{},{}", bbox.x1, bbox.y1, bbox.x2, bbox.y2),
            note: None,
        };
        let drawing = PlanDrawing::of(&scene, &proposal.outcome, &proposal.gripper, proposal.base);
        log_headless(
            viz,
            scene,
            None,
            &verdict.reply.clone(),
            &verdict,
            Some(drawing),
        )?;
    }
    printed
}

/// `ask`: one instruction on a scene to the model (or the offline grounder); prints its
/// verdict and, for a grasp, the plan.
pub fn ask(a: AskArgs, cfg: AppConfig) -> anyhow::Result<()> {
    let AskArgs {
        scene,
        instruction,
        json,
        stream,
        rerun,
        ..
    } = a;
    let arm = ArmContext::from_config(&cfg, None)?;
    let viz = Viz::open(&rerun.or_off(), crate::viz::session_rrd_path)?;
    let prompts = Prompts::find(cfg.prompts_dir.as_deref())?;
    let scene = Scene::load(&scene)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let out = rt.block_on(ask::ask(
        &scene,
        &instruction,
        &cfg.vlm,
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
    let text = if json {
        serde_json::to_string(&out.to_json())? + "\n"
    } else {
        ask_summary(&out)
    };
    let printed = print_out(&text);
    if viz.is_on() {
        let drawing = out
            .proposal
            .as_ref()
            .map(|p| PlanDrawing::of(&scene, &p.outcome, &p.gripper, p.base));
        log_headless(
            viz,
            scene,
            out.marks.clone(),
            &instruction,
            &out.verdict,
            drawing,
        )?;
    }
    printed
}

/// `arm check`: connects to the configured arm and reports who answered; moves nothing.
pub fn arm_check(cfg: AppConfig) -> anyhow::Result<()> {
    let backend = crate::arm::connect::open(&cfg.arm)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let who = rt
        .block_on(backend.connect_and_identify())
        .map_err(|e| anyhow::anyhow!("{}: {e}", cfg.arm.url))?;
    print_out(&format!("{}: {who}\nnothing was moved\n", cfg.arm.url))
}

/// `import graspnet`: one GraspNet-1Billion frame as a scene folder.
pub fn import_graspnet(src: &Path, out: &Path) -> anyhow::Result<()> {
    graspnet::import(src, out)?;
    let s = Scene::load(out)
        .with_context(|| format!("re-reading the imported scene {}", out.display()))?;
    print_out(&format!(
        "imported {} -> {} ({}x{})\n",
        src.display(),
        out.display(),
        s.camera().width,
        s.camera().height
    ))
}

/// `capture`: one frame of the configured camera as the scene folder `out`, read back
/// before it is put in place (nothing is left behind on a failure).
pub fn capture(a: CaptureArgs, cfg: AppConfig) -> anyhow::Result<()> {
    // The camera is looked up in the arm's base frame (the arm is built, not connected).
    let arm = crate::arm::connect::open(&cfg.arm)?;
    let camera = cfg
        .camera
        .camera(&arm.model().base_frame)
        .map_err(anyhow::Error::msg)?
        .ok_or_else(|| {
            anyhow::anyhow!(
                "no camera: pass --camera rosbridge://HOST[:PORT] or set [camera] url in the config"
            )
        })?;
    let viz = Viz::open(&a.rerun.or_off(), crate::viz::session_rrd_path)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let frame = rt.block_on(camera.capture()).map_err(anyhow::Error::msg)?;
    let scene = crate::camera::write_frame(&frame, &a.out).map_err(anyhow::Error::msg)?;
    let c = scene.camera();
    let mut text = format!(
        "captured {} -> {} ({}x{}, colour {}, depth {} {:+.1} ms from it, camera_to_base {})\n",
        camera.url,
        a.out.display(),
        c.width,
        c.height,
        frame.color_encoding,
        frame.depth_encoding,
        frame.depth_offset_ns as f64 / 1e6,
        if scene.t_base_cam.is_some() {
            "from tf"
        } else {
            "none"
        }
    );
    for n in &frame.notes {
        text.push_str(&format!("  note: {n}\n"));
    }
    // Printed before the recording is closed, but a closed stdout still lets it close.
    let printed = print_out(&text);
    if viz.is_on() {
        let color = scene.load_color()?;
        viz.scene(0, Arc::new(scene), Arc::new(color));
        let label = viz.label().to_string();
        if !viz.close(Duration::from_secs(10)) {
            eprintln!("qwengrasp: the Rerun log ({label}) did not finish within 10 s");
        }
    }
    printed
}

/// `synth`: the synthetic fixture scenes, one folder per preset.
pub fn synth(out: &Path) -> anyhow::Result<()> {
    let dirs = synth::write_presets(out)?;
    let text: String = dirs.iter().map(|d| format!("{}\n", d.display())).collect();
    print_out(&text)
}

/// Without a command: the operator's terminal on a folder of scenes. `rerun` is the
/// `--rerun` flag, which wins over config `[tui] rerun`.
pub fn tui(
    scenes_dir: Option<PathBuf>,
    rerun: Option<RerunSink>,
    config: AppConfig,
) -> anyhow::Result<()> {
    config.grasp.check().map_err(anyhow::Error::msg)?;
    let rerun = rerun.unwrap_or_else(|| config.tui.rerun.clone());
    let prompts = Prompts::find(config.prompts_dir.as_deref())?;
    let scenes_dir = match scenes_dir {
        Some(d) => d,
        None => crate::shipped::default_scenes_dir()?.0,
    };
    crate::tui::run::run(crate::tui::run::TuiOptions {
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
    marks: Option<Arc<crate::objects::FoundObjects>>,
    instruction: &str,
    verdict: &Verdict,
    drawing: Option<PlanDrawing>,
) -> anyhow::Result<()> {
    let color = scene.load_color()?;
    viz.scene(0, Arc::new(scene), Arc::new(color));
    if let Some(m) = marks {
        viz.marks(m);
    }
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
    if let Some(m) = &out.marks {
        s += "  marks (the frame has no labels):\n";
        for o in &m.objects {
            let b = o.box_px;
            s += &format!(
                "    {} {} {:?}, {:.0} x {:.0} mm, {:.0} mm high, box [{}, {}, {}, {}] px\n",
                o.mark,
                o.colour,
                o.shape,
                o.size_m[0] * 1e3,
                o.size_m[1] * 1e3,
                o.height_m * 1e3,
                b.x1,
                b.y1,
                b.x2,
                b.y2
            );
        }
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
