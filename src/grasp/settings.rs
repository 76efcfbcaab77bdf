//! The `[grasp]` section of the config.

use serde::{Deserialize, Serialize};

/// The `[grasp]` section: which planner runs, and what the cell knows about its table.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraspSettings {
    /// `geometric`, `cgn` (the learned network; needs `tools/setup_cgn.sh`) or `both`.
    /// Unset: [`GraspSettings::planner`] picks `both` when the network is set up
    /// (its manifest is in [`GraspSettings::cgn_dir`]), else `geometric`.
    pub planner: Option<super::PlannerKind>,
    /// How Refine orders the grasps: `hand` (default; the hand weights) or `fitted` (the
    /// hand rank's first eight re-ordered by the model in `models/ranker.json`, fitted
    /// on simulated outcomes).
    pub ranker: super::rank::RankerKind,
    /// Folder of the exported network (default: `$QWENGRASP_CGN_DIR`, else `models/cgn`).
    pub cgn_dir: Option<std::path::PathBuf>,
    /// `support_plane_z_base`: the table's height in the base frame, metres. Set, the
    /// depth scale is estimated from the fitted table against it and corrected before
    /// planning ([`super::depth_scale`]); unset (the default), depth is used as read.
    #[serde(rename = "support_plane_z_base")]
    pub support_plane_z_base_m: Option<SupportPlaneHeight>,
}

/// A support plane height in metres (base frame): finite and within 10 m of the base,
/// checked when the config is read.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "f64", into = "f64")]
pub struct SupportPlaneHeight(f64);

impl SupportPlaneHeight {
    /// Farther from the base than this is a unit mistake (millimetres for metres).
    pub const MAX_ABS_M: f64 = 10.0;

    pub fn metres(self) -> f64 {
        self.0
    }
}

impl TryFrom<f64> for SupportPlaneHeight {
    type Error = String;
    fn try_from(z_m: f64) -> Result<Self, String> {
        if z_m.is_finite() && z_m.abs() <= Self::MAX_ABS_M {
            Ok(SupportPlaneHeight(z_m))
        } else {
            Err(format!(
                "support_plane_z_base = {z_m}: give the table's height in metres in the base frame (a number within {} m of the base)",
                Self::MAX_ABS_M
            ))
        }
    }
}

impl From<SupportPlaneHeight> for f64 {
    fn from(h: SupportPlaneHeight) -> f64 {
        h.0
    }
}

impl GraspSettings {
    /// The table's height in the base frame, metres, when the cell knows it.
    pub fn support_plane_z_base_m(&self) -> Option<f64> {
        self.support_plane_z_base_m.map(SupportPlaneHeight::metres)
    }

    /// The planner that runs: the one set, else `both` when tools/setup_cgn.sh has
    /// exported the network (its manifest `cgn.json` is in [`GraspSettings::cgn_dir`];
    /// over the held-out harness seeds `both` lifts more targets than the geometric
    /// planner alone, docs/learned-planner.md), else `geometric`. The source tree's
    /// `models/cgn` always exists (it holds a README), so the folder alone says nothing.
    /// An export that is there but broken is said by [`GraspSettings::check`], not
    /// passed over.
    pub fn planner(&self) -> super::PlannerKind {
        self.planner.unwrap_or_else(|| {
            if self.cgn_dir().join(super::cgn::MANIFEST_FILE).is_file() {
                super::PlannerKind::Both
            } else {
                super::PlannerKind::Geometric
            }
        })
    }

    /// These settings with the planner decided ([`GraspSettings::planner`]), so every
    /// later reader (the pipeline, the card, the JSON) sees the one value.
    pub fn with_planner_decided(mut self) -> Self {
        self.planner = Some(self.planner());
        self
    }

    /// The exported network's folder.
    pub fn cgn_dir(&self) -> std::path::PathBuf {
        self.cgn_dir
            .clone()
            .unwrap_or_else(super::cgn::network::default_dir)
    }

    /// For `cgn` and `both`: checks the exported model is there (cheap, no session), so a missing
    /// setup is said once, up front, naming the setup command.
    pub fn check(&self) -> Result<(), super::cgn::CgnError> {
        match self.planner() {
            super::PlannerKind::Geometric => Ok(()),
            super::PlannerKind::Cgn | super::PlannerKind::Both => {
                super::cgn::CgnModel::locate(&self.cgn_dir()).map(|_| ())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::PlannerKind;
    use crate::grasp::cgn::CgnError;

    #[test]
    fn the_grasp_section_reads_and_refuses_unknown_planners() {
        let grasp: GraspSettings =
            toml::from_str("planner = \"cgn\"\ncgn_dir = \"/tmp/m\"\n").unwrap();
        assert_eq!(grasp.planner(), PlannerKind::Cgn);
        assert_eq!(grasp.cgn_dir(), std::path::PathBuf::from("/tmp/m"));
        assert_eq!(GraspSettings::default().planner, None);
        assert!(toml::from_str::<GraspSettings>("planner = \"regnet\"\n").is_err());
        assert!("cgn".parse::<PlannerKind>().is_ok());
        assert!("CGN ".parse::<PlannerKind>().is_err());
        // No model there: one line naming the setup command.
        let missing = GraspSettings {
            planner: Some(PlannerKind::Cgn),
            cgn_dir: Some("/nonexistent/cgn".into()),
            ..GraspSettings::default()
        };
        let e = missing.check().unwrap_err();
        assert!(matches!(e, CgnError::NotSetUp { .. }), "{e:?}");
        let e = e.to_string();
        assert!(e.contains("tools/setup_cgn.sh") && !e.contains('\n'), "{e}");
        // Unset, without the folder: the geometric planner, nothing to check.
        let unset = GraspSettings {
            cgn_dir: Some("/nonexistent/cgn".into()),
            ..GraspSettings::default()
        };
        assert_eq!(unset.planner(), PlannerKind::Geometric);
        assert!(unset.check().is_ok());
        assert_eq!(
            unset.clone().with_planner_decided().planner,
            Some(PlannerKind::Geometric)
        );
        // Unset, a folder without the manifest (the source tree's models/cgn before
        // setup): still geometric.
        let empty = tempfile::tempdir().unwrap();
        let unset = GraspSettings {
            cgn_dir: Some(empty.path().to_path_buf()),
            ..GraspSettings::default()
        };
        assert_eq!(unset.planner(), PlannerKind::Geometric);
        // With a manifest: both planners; one that is not a model is said.
        std::fs::write(empty.path().join(crate::grasp::cgn::MANIFEST_FILE), "{}").unwrap();
        assert_eq!(unset.planner(), PlannerKind::Both);
        let e = unset.check().unwrap_err();
        assert!(matches!(e, CgnError::NotSetUp { .. }), "{e:?}");
        // Set, the folder does not matter.
        let set = GraspSettings {
            planner: Some(PlannerKind::Geometric),
            ..unset
        };
        assert_eq!(set.planner(), PlannerKind::Geometric);
        assert!(set.check().is_ok());
    }

    #[test]
    fn the_support_plane_height_reads_as_metres_and_refuses_nonsense() {
        assert_eq!(GraspSettings::default().support_plane_z_base_m(), None);
        // An integer is metres too (the harness's `support_plane_z_base = 0`).
        for (text, want) in [
            ("support_plane_z_base = 0\n", 0.0),
            ("support_plane_z_base = -0.025\n", -0.025),
            ("support_plane_z_base = 0.7\n", 0.7),
        ] {
            let g: GraspSettings = toml::from_str(text).unwrap();
            assert_eq!(g.support_plane_z_base_m(), Some(want), "{text}");
        }
        for text in [
            "support_plane_z_base = 700\n",
            "support_plane_z_base = nan\n",
            "support_plane_z_base = inf\n",
        ] {
            let e = toml::from_str::<GraspSettings>(text)
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("support_plane_z_base") && e.contains("metres"),
                "{e}"
            );
        }
        assert!(toml::from_str::<GraspSettings>("support_plane_z_base = \"0\"\n").is_err());
        assert!(toml::from_str::<GraspSettings>("support_plane_z = 0\n").is_err());
    }
}
