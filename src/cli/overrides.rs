//! The command line's flags laid over the loaded config: one [`Overrides`] per command,
//! applied in one place, so that every command gives the same precedence (flag > config
//! file > default) and no command sets a config field by hand.

use std::path::PathBuf;

use crate::cli::args::{
    ArmArgs, ArmCheckArgs, AskArgs, CameraArg, CaptureArgs, ModelArgs, PlanArgs, PlannerArg,
    TuiArgs,
};
use crate::config::AppConfig;
use crate::grasp::PlannerKind;
use crate::grasp::rank::RankerKind;
use crate::vlm::{Dialect, Generation};

/// The config fields a command's flags may set; `None` (or `false`) leaves the config's
/// value. A command fills only the fields it has flags for.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    /// `--endpoint`: `[vlm] endpoint`.
    pub endpoint: Option<String>,
    /// `--model`: `[vlm] model`.
    pub model: Option<String>,
    /// `--dialect`: `[vlm] dialect`.
    pub dialect: Option<Dialect>,
    /// `--api-key-env`: `[vlm] api_key_env`.
    pub api_key_env: Option<String>,
    /// `--generation`: `[vlm] generation`.
    pub generation: Option<Generation>,
    /// `--offline`: clears `[vlm] endpoint`, after `--endpoint` (so it wins over it).
    pub offline: bool,
    /// `--planner`: `[grasp] planner`.
    pub planner: Option<PlannerKind>,
    /// `--ranker`: `[grasp] ranker`.
    pub ranker: Option<RankerKind>,
    /// `--arm`: `[arm] url`.
    pub arm: Option<String>,
    /// `--arm-model`: `[arm] model`.
    pub arm_model: Option<String>,
    /// `--workspace`: `[arm] workspace`.
    pub workspace: Option<crate::arm::WorkspaceBox>,
    /// `--theme`: `[tui] theme`.
    pub theme: Option<String>,
    /// `--themes-dir`: `[tui] themes_dir`.
    pub themes_dir: Option<PathBuf>,
    /// `--prompts-dir`: `prompts_dir`.
    pub prompts_dir: Option<PathBuf>,
    /// `--camera`: `[camera] url`.
    pub camera: Option<String>,
}

impl Overrides {
    /// Lays the flags that were given over `config`.
    pub fn apply(&self, config: &mut AppConfig) {
        let vlm = &mut config.vlm;
        if let Some(e) = &self.endpoint {
            vlm.endpoint = Some(e.clone());
        }
        if let Some(m) = &self.model {
            vlm.model = m.clone();
        }
        if let Some(d) = self.dialect {
            vlm.dialect = d;
        }
        if let Some(k) = &self.api_key_env {
            vlm.api_key_env = Some(k.clone());
        }
        if let Some(g) = self.generation {
            vlm.generation = Some(g);
        }
        if self.offline {
            vlm.endpoint = None;
        }
        if let Some(p) = self.planner {
            config.grasp.planner = Some(p);
        }
        if let Some(r) = self.ranker {
            config.grasp.ranker = r;
        }
        let arm = &mut config.arm;
        if let Some(u) = &self.arm {
            arm.url = u.clone();
        }
        if let Some(m) = &self.arm_model {
            arm.model = m.clone();
        }
        if let Some(w) = self.workspace {
            arm.workspace = Some(w);
        }
        if let Some(t) = &self.theme {
            config.tui.theme = t.clone();
        }
        if let Some(d) = &self.themes_dir {
            config.tui.themes_dir = Some(d.clone());
        }
        if let Some(d) = &self.prompts_dir {
            config.prompts_dir = Some(d.clone());
        }
        if let Some(c) = &self.camera {
            config.camera.url = c.clone();
        }
    }
}

impl Overrides {
    fn with_model(mut self, m: &ModelArgs) -> Self {
        self.endpoint = m.endpoint.clone();
        self.model = m.model.clone();
        self.dialect = m.dialect;
        self.api_key_env = m.api_key_env.clone();
        self.generation = m.generation;
        self.offline = m.offline;
        self.prompts_dir = m.prompts_dir.clone();
        self
    }

    fn with_planner(mut self, p: &PlannerArg) -> Self {
        self.planner = p.planner;
        self.ranker = p.ranker;
        self
    }

    fn with_arm(mut self, a: &ArmArgs) -> Self {
        self.arm = a.arm.clone();
        self.arm_model = a.arm_model.clone();
        self.workspace = a.workspace;
        self
    }

    fn with_camera(mut self, c: &CameraArg) -> Self {
        self.camera = c.camera.clone();
        self
    }
}

impl From<&TuiArgs> for Overrides {
    fn from(a: &TuiArgs) -> Self {
        Overrides {
            theme: a.theme.clone(),
            themes_dir: a.themes_dir.clone(),
            ..Overrides::default()
        }
        .with_model(&a.model)
        .with_planner(&a.planner)
        .with_arm(&a.arm)
        .with_camera(&a.camera)
    }
}

impl From<&CaptureArgs> for Overrides {
    fn from(a: &CaptureArgs) -> Self {
        Overrides::default().with_camera(&a.camera)
    }
}

impl From<&PlanArgs> for Overrides {
    fn from(a: &PlanArgs) -> Self {
        Overrides::default().with_planner(&a.planner)
    }
}

impl From<&AskArgs> for Overrides {
    fn from(a: &AskArgs) -> Self {
        Overrides::default()
            .with_model(&a.model)
            .with_planner(&a.planner)
    }
}

impl From<&ArmCheckArgs> for Overrides {
    fn from(a: &ArmCheckArgs) -> Self {
        Overrides::default().with_arm(&a.arm)
    }
}

#[cfg(test)]
mod tests {
    use clap::{CommandFactory, Parser};

    use super::*;
    use crate::cli::args::{ArmCommand, Cli, Command};

    /// A config file that sets every field the flags can set, each to a value no flag
    /// in these tests uses.
    fn file_config() -> AppConfig {
        toml::from_str(
            r#"
            prompts_dir = "/cfg/prompts"
            [vlm]
            endpoint = "http://cfg:8000/v1"
            model = "cfg-model"
            dialect = "openai"
            api_key_env = "CFG_KEY"
            generation = "qwen2-vl"
            [tui]
            theme = "light"
            themes_dir = "/cfg/themes"
            [arm]
            url = "bcap://cfg"
            model = "cobotta"
            workspace = "0,1,0,1,0,1"
            [grasp]
            planner = "cgn"
            [camera]
            url = "rosbridge://cfg"
            "#,
        )
        .unwrap()
    }

    fn parse(args: &[&str]) -> Cli {
        Cli::try_parse_from(std::iter::once("qwengrasp").chain(args.iter().copied()))
            .unwrap_or_else(|e| panic!("{args:?}: {e}"))
    }

    fn applied(o: Overrides) -> AppConfig {
        let mut config = file_config();
        o.apply(&mut config);
        config
    }

    #[test]
    fn clap_finds_the_definitions_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn no_flags_leave_the_config_file_and_defaults() {
        assert_eq!(applied(Overrides::default()), file_config());
        let mut config = AppConfig::default();
        Overrides::from(&parse(&[]).tui).apply(&mut config);
        assert_eq!(config, AppConfig::default());
    }

    #[test]
    fn the_terminal_flags_win_over_the_config_file() {
        let cli = parse(&[
            "--endpoint",
            "http://flag:11434",
            "--model",
            "flag-model",
            "--dialect",
            "ollama",
            "--theme",
            "high-contrast",
            "--themes-dir",
            "/flag/themes",
            "--prompts-dir",
            "/flag/prompts",
            "--arm-model",
            "ur5e",
            "--arm",
            "sim",
            "--workspace",
            "-0.5,0.5,-0.5,0.5,0,0.6",
            "--planner",
            "geometric",
            "scenes",
        ]);
        assert!(cli.command.is_none());
        assert_eq!(cli.scenes_dir, Some(PathBuf::from("scenes")));
        let c = applied(Overrides::from(&cli.tui));
        assert_eq!(c.vlm.endpoint.as_deref(), Some("http://flag:11434"));
        assert_eq!(c.vlm.model, "flag-model");
        assert_eq!(c.vlm.dialect, Dialect::Ollama);
        assert_eq!(c.tui.theme, "high-contrast");
        assert_eq!(c.tui.themes_dir, Some(PathBuf::from("/flag/themes")));
        assert_eq!(c.prompts_dir, Some(PathBuf::from("/flag/prompts")));
        assert_eq!(c.arm.model, "ur5e");
        assert_eq!(c.arm.url, "sim");
        assert_eq!(
            c.arm.workspace,
            Some("-0.5,0.5,-0.5,0.5,0,0.6".parse().unwrap())
        );
        assert_eq!(c.grasp.planner, Some(PlannerKind::Geometric));
        // Flags the terminal did not get: the config file's values stay.
        assert_eq!(c.vlm.api_key_env.as_deref(), Some("CFG_KEY"));
        assert_eq!(c.vlm.generation, Some(Generation::Qwen2Vl));
    }

    #[test]
    fn the_terminal_takes_the_model_flags_of_ask() {
        let cli = parse(&["--api-key-env", "FLAG_KEY", "--generation", "qwen3-vl"]);
        let c = applied(Overrides::from(&cli.tui));
        assert_eq!(c.vlm.api_key_env.as_deref(), Some("FLAG_KEY"));
        assert_eq!(c.vlm.generation, Some(Generation::Qwen3Vl));
    }

    /// A flag that several commands take is declared once: the same long name has the
    /// same help on every command (the help texts cannot drift apart).
    #[test]
    fn a_shared_flag_reads_the_same_on_every_command() {
        use std::collections::BTreeMap;
        let mut seen: BTreeMap<String, (String, String)> = BTreeMap::new();
        let mut commands = vec![(String::from("qwengrasp"), Cli::command())];
        let mut shared = 0;
        while let Some((path, cmd)) = commands.pop() {
            for arg in cmd.get_arguments() {
                let Some(long) = arg.get_long() else { continue };
                // `--json` prints each command's own object, and says which.
                if long == "json" {
                    continue;
                }
                let help = arg.get_long_help().or(arg.get_help());
                let help = help.map(|h| h.to_string()).unwrap_or_default();
                match seen.get(long) {
                    Some((first, h)) => {
                        shared += 1;
                        assert_eq!(h, &help, "--{long}: {first} and {path} differ");
                    }
                    None => {
                        seen.insert(long.to_string(), (path.clone(), help));
                    }
                }
            }
            for sub in cmd.get_subcommands() {
                commands.push((format!("{path} {}", sub.get_name()), sub.clone()));
            }
        }
        // --config (4 more), --endpoint..--prompts-dir (7 on ask), --planner (2),
        // --arm, --arm-model, --workspace (arm check), --camera (capture), --rerun (3).
        assert!(shared >= 20, "{shared} shared flags: {seen:?}");
    }

    #[test]
    fn offline_beats_endpoint_for_the_terminal_and_ask() {
        let tui = parse(&["--endpoint", "http://flag/v1", "--offline"]);
        assert_eq!(applied(Overrides::from(&tui.tui)).vlm.endpoint, None);
        let ask = parse(&[
            "ask",
            "s",
            "pick",
            "--offline",
            "--endpoint",
            "http://flag/v1",
        ]);
        let Some(Command::Ask(a)) = ask.command else {
            panic!("not ask")
        };
        assert_eq!(applied(Overrides::from(&a)).vlm.endpoint, None);
    }

    #[test]
    fn ask_flags_win_over_the_config_file() {
        let cli = parse(&[
            "ask",
            "scene",
            "pick up the mug",
            "--endpoint",
            "https://dashscope.aliyuncs.com",
            "--model",
            "qwen3-vl-plus",
            "--dialect",
            "dashscope",
            "--api-key-env",
            "FLAG_KEY",
            "--generation",
            "qwen3-vl",
            "--planner",
            "geometric",
            "--prompts-dir",
            "/flag/prompts",
        ]);
        let Some(Command::Ask(a)) = cli.command else {
            panic!("not ask")
        };
        assert_eq!(a.instruction, "pick up the mug");
        let c = applied(Overrides::from(&a));
        assert_eq!(
            c.vlm.endpoint.as_deref(),
            Some("https://dashscope.aliyuncs.com")
        );
        assert_eq!(c.vlm.model, "qwen3-vl-plus");
        assert_eq!(c.vlm.dialect, Dialect::DashScope);
        assert_eq!(c.vlm.api_key_env.as_deref(), Some("FLAG_KEY"));
        assert_eq!(c.vlm.generation, Some(Generation::Qwen3Vl));
        assert_eq!(c.grasp.planner, Some(PlannerKind::Geometric));
        assert_eq!(c.prompts_dir, Some(PathBuf::from("/flag/prompts")));
        // ask has no arm or theme flags.
        assert_eq!(c.arm, file_config().arm);
        assert_eq!(c.tui, file_config().tui);
    }

    #[test]
    fn plan_sets_only_the_planner() {
        let cli = parse(&[
            "plan",
            "scene",
            "--box",
            "1,2,30,40",
            "--planner",
            "geometric",
        ]);
        let Some(Command::Plan(a)) = cli.command else {
            panic!("not plan")
        };
        let c = applied(Overrides::from(&a));
        let mut want = file_config();
        want.grasp.planner = Some(PlannerKind::Geometric);
        assert_eq!(c, want);
        let cli = parse(&["plan", "scene", "--box", "1,2,30,40"]);
        let Some(Command::Plan(a)) = cli.command else {
            panic!("not plan")
        };
        assert_eq!(applied(Overrides::from(&a)), file_config());
    }

    #[test]
    fn arm_check_flags_win_over_the_config_file() {
        let cli = parse(&[
            "arm",
            "check",
            "--arm",
            "urscript://10.0.0.2",
            "--arm-model",
            "ur5e",
            "--workspace",
            "-1,1,-1,1,-0.1,1",
        ]);
        let Some(Command::Arm {
            kind: ArmCommand::Check(a),
        }) = cli.command
        else {
            panic!("not arm check")
        };
        let c = applied(Overrides::from(&a));
        assert_eq!(c.arm.url, "urscript://10.0.0.2");
        assert_eq!(c.arm.model, "ur5e");
        assert_eq!(c.arm.workspace, Some("-1,1,-1,1,-0.1,1".parse().unwrap()));
        assert_eq!(c.vlm, file_config().vlm);
        let cli = parse(&["arm", "check", "--arm", "sim"]);
        let Some(Command::Arm {
            kind: ArmCommand::Check(a),
        }) = cli.command
        else {
            panic!("not arm check")
        };
        let c = applied(Overrides::from(&a));
        assert_eq!(
            (c.arm.url.as_str(), c.arm.model.as_str()),
            ("sim", "cobotta")
        );
    }

    /// `--camera` on the terminal and on `capture` sets `[camera] url`, nothing else;
    /// a URL that is not rosbridge://HOST[:PORT] is refused at parse time.
    #[test]
    fn camera_flags_win_over_the_config_file() {
        let cli = parse(&["--camera", "rosbridge://flag:9191"]);
        let c = applied(Overrides::from(&cli.tui));
        let mut want = file_config();
        want.camera.url = "rosbridge://flag:9191".into();
        assert_eq!(c, want);
        let cli = parse(&["capture", "--camera", "rosbridge://flag:9191", "/tmp/out"]);
        let Some(Command::Capture(a)) = cli.command else {
            panic!("not capture")
        };
        assert_eq!(a.out, PathBuf::from("/tmp/out"));
        assert_eq!(applied(Overrides::from(&a)), want);
        let cli = parse(&["capture", "/tmp/out"]);
        let Some(Command::Capture(a)) = cli.command else {
            panic!("not capture")
        };
        assert_eq!(applied(Overrides::from(&a)), file_config());
        let e = Cli::try_parse_from(["qwengrasp", "capture", "--camera", "http://x", "o"])
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("unknown scheme 'http'"), "{e}");
    }

    #[test]
    fn a_bad_workspace_is_refused_at_parse_time() {
        assert!(Cli::try_parse_from(["qwengrasp", "arm", "check", "--workspace", "1,2"]).is_err());
    }
}
