//! The `[grasp]` section of the config.

use serde::{Deserialize, Serialize};

/// The `[grasp]` section: which planner runs.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraspSettings {
    /// `geometric` (default) or `cgn` (the learned network; needs `tools/setup_cgn.sh`).
    pub planner: super::PlannerKind,
    /// Folder of the exported network (default: `$QWENGRASP_CGN_DIR`, else `models/cgn`).
    pub cgn_dir: Option<std::path::PathBuf>,
}

impl GraspSettings {
    /// The exported network's folder.
    pub fn cgn_dir(&self) -> std::path::PathBuf {
        self.cgn_dir
            .clone()
            .unwrap_or_else(super::cgn::network::default_dir)
    }

    /// For `cgn`: checks the exported model is there (cheap, no session), so a missing
    /// setup is said once, up front, naming the setup command.
    pub fn check(&self) -> Result<(), String> {
        match self.planner {
            super::PlannerKind::Geometric => Ok(()),
            super::PlannerKind::Cgn => super::cgn::CgnModel::locate(&self.cgn_dir()).map(|_| ()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::PlannerKind;

    #[test]
    fn the_grasp_section_reads_and_refuses_unknown_planners() {
        let grasp: GraspSettings =
            toml::from_str("planner = \"cgn\"\ncgn_dir = \"/tmp/m\"\n").unwrap();
        assert_eq!(grasp.planner, PlannerKind::Cgn);
        assert_eq!(grasp.cgn_dir(), std::path::PathBuf::from("/tmp/m"));
        assert_eq!(GraspSettings::default().planner, PlannerKind::Geometric);
        assert!(toml::from_str::<GraspSettings>("planner = \"regnet\"\n").is_err());
        assert!("cgn".parse::<PlannerKind>().is_ok());
        assert!("CGN ".parse::<PlannerKind>().is_err());
        // No model there: one line naming the setup command.
        let missing = GraspSettings {
            planner: PlannerKind::Cgn,
            cgn_dir: Some("/nonexistent/cgn".into()),
        };
        let e = missing.check().unwrap_err();
        assert!(e.contains("tools/setup_cgn.sh") && !e.contains('\n'), "{e}");
        assert!(GraspSettings::default().check().is_ok());
    }
}
