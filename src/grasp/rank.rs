//! How the Refine stage orders the grasps it scored: the hand-weighted sum of the
//! quality parts, or a logistic model fitted on simulated grasp outcomes
//! (`tools/fit_ranker.py`, the Dex-Net/GQ-CNN idea on this planner's own candidates).
//! Both read the same [`Quality`]; the fitted one's coefficients are data
//! (`models/ranker.json`), so a refit changes no code.

use serde::Deserialize;

use super::{Grasp, Quality};

/// Neighbour points between the pads are counted up to this many: beyond it a grasp
/// closes on a neighbour whatever the exact count.
pub const NEIGHBOUR_POINTS_CAP: usize = 50;

/// The fitted ranker's inputs, in the order of [`features`] (and of the file's `features`).
pub const FEATURE_NAMES: [&str; 11] = [
    "antipodal",
    "verticality",
    "centring",
    "coverage",
    "narrowness",
    "network",
    "learned",
    "log_contacts",
    "descent",
    "width_margin_m",
    "log_neighbour_points",
];

/// One grasp's inputs to the fitted ranker. `plan --json` lists them per grasp of `top`
/// (`features`), which is what the fitting script reads, so both sides use this vector.
pub fn features(q: &Quality, contacts: usize) -> [f64; 11] {
    [
        q.antipodal,
        q.verticality,
        q.centring,
        q.coverage,
        q.narrowness,
        q.network.unwrap_or(0.0),
        f64::from(u8::from(q.network.is_some())),
        (1.0 + contacts as f64).ln(),
        q.descent,
        q.width_margin_m,
        (1.0 + q.neighbour_points.min(NEIGHBOUR_POINTS_CAP) as f64).ln(),
    ]
}

/// Which rank a plan uses (`[grasp] ranker`, `--ranker`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RankerKind {
    /// The model in `models/ranker.json`, built into the binary.
    Fitted,
    /// The hand-set weights. The default: on the harness's evaluation seeds the fitted
    /// rank did not beat it (`docs/learned-planner.md`).
    #[default]
    Hand,
}

impl RankerKind {
    pub fn as_str(self) -> &'static str {
        match self {
            RankerKind::Fitted => "fitted",
            RankerKind::Hand => "hand",
        }
    }

    /// The ranker of this kind.
    pub fn ranker(self) -> Ranker {
        match self {
            RankerKind::Fitted => Ranker::Fitted(FittedRanker::builtin()),
            RankerKind::Hand => Ranker::Hand,
        }
    }
}

impl std::fmt::Display for RankerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for RankerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim() {
            "fitted" => Ok(RankerKind::Fitted),
            "hand" => Ok(RankerKind::Hand),
            other => Err(format!("ranker {other:?}: use fitted or hand")),
        }
    }
}

/// How the Refine stage orders its grasps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Ranker {
    /// By [`Ranker::hand_score`].
    Hand,
    /// The hand rank's first [`super::refine::RERANK_POOL`] collision-free grasps,
    /// re-ordered by the logistic model's estimate of the chance each lifts the target
    /// (their `score`). It ranks only the pool it was fitted on: ranking every candidate
    /// would reach grasps no fit saw executed.
    Fitted(&'static FittedRanker),
}

impl Default for Ranker {
    fn default() -> Self {
        RankerKind::default().ranker()
    }
}

impl Ranker {
    /// Share of a learned proposal's hand rank that is the network's confidence.
    pub const HAND_NETWORK_WEIGHT: f64 = 0.25;

    pub fn kind(&self) -> RankerKind {
        match self {
            Ranker::Hand => RankerKind::Hand,
            Ranker::Fitted(_) => RankerKind::Fitted,
        }
    }

    /// 0.30 antipodal + 0.20 verticality + 0.20 centring + 0.15 coverage + 0.15
    /// narrowness, in [0, 1]; a learned proposal's is blended with the network's
    /// confidence (weight [`Ranker::HAND_NETWORK_WEIGHT`]).
    pub fn hand_score(q: &Quality) -> f64 {
        let geometric = 0.30 * q.antipodal
            + 0.20 * q.verticality
            + 0.20 * q.centring
            + 0.15 * q.coverage
            + 0.15 * q.narrowness;
        match q.network {
            Some(c) => {
                let w = Self::HAND_NETWORK_WEIGHT;
                (1.0 - w) * geometric + w * c.clamp(0.0, 1.0)
            }
            None => geometric,
        }
    }

    /// The grasps (the hand rank's order, best first) in this ranker's order, each
    /// `score` this ranker's. Ties keep the hand rank's order.
    pub fn rerank(&self, mut grasps: Vec<Grasp>) -> Vec<Grasp> {
        if let Ranker::Fitted(m) = self {
            for g in &mut grasps {
                g.score = m.probability(&features(&g.quality, g.contacts));
            }
            grasps.sort_by(|a, b| b.score.total_cmp(&a.score));
        }
        grasps
    }
}

/// `models/ranker.json`: a logistic regression over standardised [`features`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct FittedRanker {
    /// `qwengrasp-ranker/1`.
    pub format: String,
    /// Must equal [`FEATURE_NAMES`], in order.
    pub features: Vec<String>,
    pub mean: Vec<f64>,
    pub scale: Vec<f64>,
    pub weights: Vec<f64>,
    pub bias: f64,
    /// How it was fitted (seeds, samples, cross-validated accuracy); not read here.
    #[serde(default)]
    pub fitted: serde_json::Value,
}

/// Why a ranker file cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RankerError {
    #[error("ranker file is not valid JSON for qwengrasp-ranker/1: {0}")]
    Parse(String),
    #[error("ranker file has format {0:?}; this build reads qwengrasp-ranker/1")]
    Format(String),
    #[error(
        "ranker file's features {found:?} differ from this build's {FEATURE_NAMES:?}: refit with tools/fit_ranker.py"
    )]
    Features { found: Vec<String> },
    #[error("ranker file: {0}")]
    Coefficients(&'static str),
}

/// The built-in fit.
const BUILTIN_JSON: &str = include_str!("../../models/ranker.json");

impl FittedRanker {
    /// Reads and checks a ranker file's text.
    pub fn parse(text: &str) -> Result<FittedRanker, RankerError> {
        let r: FittedRanker =
            serde_json::from_str(text).map_err(|e| RankerError::Parse(e.to_string()))?;
        if r.format != "qwengrasp-ranker/1" {
            return Err(RankerError::Format(r.format));
        }
        if r.features.iter().map(String::as_str).ne(FEATURE_NAMES) {
            return Err(RankerError::Features { found: r.features });
        }
        let n = FEATURE_NAMES.len();
        if r.mean.len() != n || r.scale.len() != n || r.weights.len() != n {
            return Err(RankerError::Coefficients(
                "mean, scale and weights need one number per feature",
            ));
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(&r.mean) || !finite(&r.weights) || !r.bias.is_finite() {
            return Err(RankerError::Coefficients(
                "a coefficient is not a finite number",
            ));
        }
        if !r.scale.iter().all(|s| s.is_finite() && *s > 0.0) {
            return Err(RankerError::Coefficients(
                "a scale is not a positive number",
            ));
        }
        Ok(r)
    }

    /// The fit built into the binary, parsed once. It is checked by a unit test, so a
    /// bad file fails the build's tests rather than a plan.
    pub fn builtin() -> &'static FittedRanker {
        static BUILTIN: std::sync::OnceLock<FittedRanker> = std::sync::OnceLock::new();
        BUILTIN.get_or_init(|| {
            FittedRanker::parse(BUILTIN_JSON)
                .unwrap_or_else(|e| panic!("models/ranker.json built into the binary: {e}"))
        })
    }

    /// The estimated chance of success, in (0, 1).
    pub fn probability(&self, x: &[f64; 11]) -> f64 {
        let z = self.bias
            + x.iter()
                .zip(&self.mean)
                .zip(&self.scale)
                .zip(&self.weights)
                .map(|(((x, m), s), w)| w * (x - m) / s)
                .sum::<f64>();
        1.0 / (1.0 + (-z).exp())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quality() -> Quality {
        Quality {
            antipodal: 1.0,
            verticality: 1.0,
            centring: 0.5,
            coverage: 0.5,
            narrowness: 0.5,
            network: None,
            descent: 1.0,
            width_margin_m: 0.02,
            neighbour_points: 0,
        }
    }

    #[test]
    fn the_builtin_fit_reads_and_ranks_in_the_open_interval() {
        let r = FittedRanker::builtin();
        let p = r.probability(&features(&quality(), 100));
        assert!(p > 0.0 && p < 1.0, "{p}");
        // A real fit: on executed grasps, and it tells grasps apart.
        assert!(
            r.fitted["grasps"].as_u64().unwrap_or(0) >= 1000,
            "{}",
            r.fitted
        );
        assert!(r.weights.iter().any(|w| w.abs() > 0.05), "{:?}", r.weights);
        let narrow = Quality {
            narrowness: 0.9,
            width_margin_m: 0.07,
            ..quality()
        };
        assert_ne!(r.probability(&features(&narrow, 100)), p);
    }

    #[test]
    fn the_hand_rank_is_the_weighted_sum_and_blends_the_network() {
        let q = quality();
        let s = Ranker::hand_score(&q);
        assert!(
            (s - (0.30 + 0.20 + 0.10 + 0.075 + 0.075)).abs() < 1e-12,
            "{s}"
        );
        let learned = Quality {
            network: Some(1.0),
            ..q
        };
        let s2 = Ranker::hand_score(&learned);
        assert!((s2 - (0.75 * s + 0.25)).abs() < 1e-12, "{s2}");
    }

    fn file(weights: &str) -> String {
        let names: Vec<String> = FEATURE_NAMES.iter().map(|n| format!("{n:?}")).collect();
        format!(
            r#"{{"format": "qwengrasp-ranker/1", "features": [{}],
                "mean": [0,0,0,0,0,0,0,0,0,0,0], "scale": [1,1,1,1,1,1,1,1,1,1,1],
                "weights": {weights}, "bias": 0.5}}"#,
            names.join(",")
        )
    }

    #[test]
    fn a_fitted_rank_is_the_logistic_of_the_standardised_features() {
        let r = FittedRanker::parse(&file("[1,0,0,0,0,0,0,0,0,0,-2]")).unwrap();
        let q = Quality {
            neighbour_points: 3,
            ..quality()
        };
        let z: f64 = 0.5 + 1.0 - 2.0 * 4f64.ln();
        let want = 1.0 / (1.0 + (-z).exp());
        assert!((r.probability(&features(&q, 10)) - want).abs() < 1e-12);
        // More neighbour points than the cap count as the cap.
        let many = Quality {
            neighbour_points: 10_000,
            ..quality()
        };
        let at_cap = Quality {
            neighbour_points: NEIGHBOUR_POINTS_CAP,
            ..quality()
        };
        assert_eq!(features(&many, 10), features(&at_cap, 10));
    }

    #[test]
    fn a_bad_ranker_file_is_named_not_used() {
        assert!(matches!(
            FittedRanker::parse("{"),
            Err(RankerError::Parse(_))
        ));
        let short = file("[1,0]");
        assert!(matches!(
            FittedRanker::parse(&short),
            Err(RankerError::Coefficients(_))
        ));
        let renamed = file("[1,0,0,0,0,0,0,0,0,0,0]").replace("\"antipodal\"", "\"grip\"");
        assert!(matches!(
            FittedRanker::parse(&renamed),
            Err(RankerError::Features { .. })
        ));
        let old = file("[1,0,0,0,0,0,0,0,0,0,0]").replace("ranker/1", "ranker/0");
        assert!(matches!(
            FittedRanker::parse(&old),
            Err(RankerError::Format(_))
        ));
        let zero = file("[1,0,0,0,0,0,0,0,0,0,0]").replace("\"scale\": [1,", "\"scale\": [0,");
        assert!(matches!(
            FittedRanker::parse(&zero),
            Err(RankerError::Coefficients(_))
        ));
    }
}
