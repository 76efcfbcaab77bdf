//! `qwengrasp`: the command line. Parses, loads the config with the command's flags
//! laid over it ([`Overrides`]), and hands both to the command (`qwengrasp::cli`). An
//! error is one line on stderr, each cause said once; a closed stdout ends quietly.

use std::process::ExitCode;
use std::time::Instant;

use clap::Parser;

/// mimalloc instead of glibc's malloc: glibc serves every buffer over 128 KB (depth
/// image, voxel sums, grids) with a fresh mapping, zero-filled page by page on first
/// touch and unmapped on free, in a process that lives 15 ms. Version 2 of mimalloc
/// (the crate's `v2` feature): a plan touches 7 or 8 of its 2 MB transparent huge pages,
/// against 13 in v3's arena, and every one is zeroed by the kernel on first touch
/// (about 0.2 ms each here).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use qwengrasp::cli::{
    ArmCommand, Cli, Command, ImportKind, Overrides, commands, error_text, load_config, output,
};

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of stdout went away (`| head`): it took what it wanted, and the
        // command finished the rest (the recording) before it came back here.
        Err(e) if output::is_stdout_closed(&e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("qwengrasp: {}", error_text::one_line(&e));
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    // Before anything is read, so that the planner's helper threads are up by its first
    // parallel loop.
    qwengrasp::cloud::par::start_helpers();
    let Some(command) = cli.command else {
        let config = load_config(cli.tui.config.config.as_deref(), &Overrides::from(&cli.tui))?;
        return commands::tui(cli.scenes_dir, cli.tui.rerun.rerun, config);
    };
    match command {
        Command::Plan(a) => {
            // The plan's `load` timing starts before the config file is read.
            let t0 = Instant::now();
            let config = load_config(a.config.config.as_deref(), &Overrides::from(&a))?;
            commands::plan(a, config, t0)
        }
        Command::Ask(a) => {
            let config = load_config(a.config.config.as_deref(), &Overrides::from(&a))?;
            commands::ask(a, config)
        }
        Command::Arm {
            kind: ArmCommand::Check(a),
        } => {
            let config = load_config(a.config.config.as_deref(), &Overrides::from(&a))?;
            commands::arm_check(config)
        }
        Command::Import {
            kind: ImportKind::Graspnet { src, out },
        } => commands::import_graspnet(&src, &out),
        Command::Capture(a) => {
            let config = load_config(a.config.config.as_deref(), &Overrides::from(&a))?;
            commands::capture(a, config)
        }
        Command::Synth { out } => commands::synth(&out),
    }
}
