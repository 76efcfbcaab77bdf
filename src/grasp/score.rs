//! Score stage (REGNet's Score Network): per-point graspability in [0, 1].

use super::SceneCloud;

/// Scores every point of the planning cloud.
pub trait ScoreStage: Send + Sync {
    fn name(&self) -> &str;
    fn score(&self, cloud: &SceneCloud) -> Vec<f64>;
}

/// Geometric graspability: points clearly above the support plane score high; the
/// table and points barely above it (where fingers would hit the table) score 0.
#[derive(Debug, Clone, Copy)]
pub struct GeometricScore {
    /// Below this height above the plane a point counts as table, metres.
    pub table_margin_m: f64,
    /// Height over which the score ramps from 0 to 1, metres.
    pub ramp_m: f64,
}

impl Default for GeometricScore {
    fn default() -> Self {
        GeometricScore {
            table_margin_m: super::TABLE_MARGIN_M,
            ramp_m: 0.01,
        }
    }
}

impl ScoreStage for GeometricScore {
    fn name(&self) -> &str {
        "geometric"
    }

    fn score(&self, cloud: &SceneCloud) -> Vec<f64> {
        cloud
            .height_m
            .iter()
            .map(|&h| ((h - self.table_margin_m) / self.ramp_m).clamp(0.0, 1.0))
            .collect()
    }
}
