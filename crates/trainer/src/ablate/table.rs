//! The ablation's report: one row per variant, path and seed; the rows aggregated over
//! seeds (mean and spread); the paper's orderings tested against the seed spread; and the
//! markdown tables.
//!
//! The spread of a variant's metric is its range over the seeds, `max - min`. An ordering
//! of the paper (e.g. `Ours` before `Ours-GC`) counts as reproduced on a metric only when
//! the gap between the two means, in the paper's direction, exceeds the larger of the two
//! spreads; with fewer than two seeds no ordering is decided.

use serde::{Deserialize, Serialize};

use super::{HeldoutSpec, TrainedVariant};
use crate::eval::EvalSummary;

/// One row of a table: a variant's evaluation by one path at one seed, or a reference.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AblationRow {
    /// The variant's table name (or the reference's method name).
    pub variant: String,
    /// `training` or `test-time` for a variant, `reference` for a reference row.
    pub path: String,
    /// The training seed (`None` for a reference row).
    #[serde(default)]
    pub seed: Option<u64>,
    /// The scores.
    pub summary: EvalSummary,
}

/// One evaluation set's tables.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AblationTable {
    /// The set's name.
    pub dataset: String,
    /// How its pairs were chosen.
    pub protocol: String,
    /// Pairs.
    pub pairs: usize,
    /// Rows: variants (training path), variants (test-time path), references; each
    /// variant once per seed.
    pub rows: Vec<AblationRow>,
    /// Notes on merged references.
    pub notes: Vec<String>,
}

/// The training of one variant at one seed.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainedRun {
    /// The variant's table name.
    pub variant: String,
    /// The training seed.
    pub seed: u64,
    /// Its training.
    pub trained: TrainedVariant,
}

/// Everything `OUT/ablation.json` holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AblationReport {
    /// Format tag.
    pub schema: String,
    /// Training steps per variant (the equal-time row has its own, in `training`).
    pub steps: usize,
    /// Anchor warm-up steps.
    pub warmup: usize,
    /// The training seeds.
    pub seeds: Vec<u64>,
    /// The held-out set (rendered from the base configuration's seed for every seed).
    pub heldout: HeldoutSpec,
    /// Per variant and seed its training.
    pub training: Vec<TrainedRun>,
    /// The tables.
    pub tables: Vec<AblationTable>,
}

/// A column of the tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    /// Percent of rotation errors within the threshold at this index (5, 10, 45 deg).
    RotationAccuracy(usize),
    /// Mean rotation error (deg).
    RotationMean,
    /// Median rotation error (deg).
    RotationMedian,
    /// Percent of translation errors within the threshold at this index (5, 10, 25 cm).
    TranslationAccuracy(usize),
    /// Mean translation error (cm).
    TranslationMean,
    /// Median translation error (cm).
    TranslationMedian,
}

/// The columns of the tables, in order.
pub const COLUMNS: [(Metric, &str); 10] = [
    (Metric::RotationAccuracy(0), "R 5°"),
    (Metric::RotationAccuracy(1), "R 10°"),
    (Metric::RotationAccuracy(2), "R 45°"),
    (Metric::RotationMean, "R mean"),
    (Metric::RotationMedian, "R med"),
    (Metric::TranslationAccuracy(0), "t 5 cm"),
    (Metric::TranslationAccuracy(1), "t 10 cm"),
    (Metric::TranslationAccuracy(2), "t 25 cm"),
    (Metric::TranslationMean, "t mean"),
    (Metric::TranslationMedian, "t med"),
];

/// The metrics an ordering is decided on: the paper's error columns and the tightest
/// accuracy of each.
pub const DECIDING: [(Metric, &str); 6] = [
    (Metric::RotationAccuracy(0), "R 5°"),
    (Metric::RotationMean, "R mean"),
    (Metric::RotationMedian, "R med"),
    (Metric::TranslationAccuracy(0), "t 5 cm"),
    (Metric::TranslationMean, "t mean"),
    (Metric::TranslationMedian, "t med"),
];

impl Metric {
    /// Whether a larger value is better (the accuracies).
    pub fn higher_is_better(self) -> bool {
        matches!(
            self,
            Metric::RotationAccuracy(_) | Metric::TranslationAccuracy(_)
        )
    }

    /// The metric of `summary` (NaN where an accuracy threshold is missing).
    pub fn of(self, summary: &EvalSummary) -> f64 {
        let (r, t) = (&summary.pose.rotation_deg, &summary.pose.translation_cm);
        let accuracy = |s: &anchorreg_geometry::metrics::ErrorSummary, k: usize| {
            s.accuracy.get(k).map_or(f64::NAN, |a| a.percent)
        };
        match self {
            Metric::RotationAccuracy(k) => accuracy(r, k),
            Metric::RotationMean => r.mean,
            Metric::RotationMedian => r.median,
            Metric::TranslationAccuracy(k) => accuracy(t, k),
            Metric::TranslationMean => t.mean,
            Metric::TranslationMedian => t.median,
        }
    }
}

/// A metric over the seeds of one variant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SeedStats {
    /// Seeds.
    pub count: usize,
    /// Mean over the seeds.
    pub mean: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

impl SeedStats {
    /// The stats of `values` (one per seed).
    pub fn of(values: &[f64]) -> Self {
        let count = values.len();
        let mean = values.iter().sum::<f64>() / count.max(1) as f64;
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Self {
            count,
            mean,
            min,
            max,
        }
    }

    /// The range over the seeds, `max - min` (0 for one seed).
    pub fn spread(&self) -> f64 {
        if self.count < 2 {
            0.0
        } else {
            self.max - self.min
        }
    }
}

/// A variant's rows (one path) aggregated over its seeds.
#[derive(Debug, Clone)]
pub struct AggregatedRow {
    /// The variant's table name.
    pub variant: String,
    /// The path.
    pub path: String,
    /// The seeds aggregated (empty for a reference row).
    pub seeds: Vec<u64>,
    /// Failed pairs over all seeds.
    pub failures: usize,
    /// One entry per [`COLUMNS`] column.
    pub stats: Vec<SeedStats>,
}

impl AggregatedRow {
    /// The stats of `metric`.
    pub fn stat(&self, metric: Metric) -> SeedStats {
        let k = COLUMNS
            .iter()
            .position(|(m, _)| *m == metric)
            .unwrap_or_default();
        self.stats[k]
    }
}

/// The rows of `table` grouped by variant and path (in the order of first appearance),
/// each aggregated over its seeds.
pub fn aggregate(table: &AblationTable) -> Vec<AggregatedRow> {
    let mut groups: Vec<(String, String, Vec<&AblationRow>)> = Vec::new();
    for row in &table.rows {
        match groups
            .iter_mut()
            .find(|(v, p, _)| *v == row.variant && *p == row.path)
        {
            Some((_, _, rows)) => rows.push(row),
            None => groups.push((row.variant.clone(), row.path.clone(), vec![row])),
        }
    }
    groups
        .into_iter()
        .map(|(variant, path, rows)| AggregatedRow {
            variant,
            path,
            seeds: rows.iter().filter_map(|r| r.seed).collect(),
            failures: rows.iter().map(|r| r.summary.failures).sum(),
            stats: COLUMNS
                .iter()
                .map(|(m, _)| {
                    SeedStats::of(&rows.iter().map(|r| m.of(&r.summary)).collect::<Vec<_>>())
                })
                .collect(),
        })
        .collect()
}

/// An ordering the paper reports: `better` (by `better_path`) ahead of `worse` (by
/// `worse_path`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PaperOrdering {
    /// The row the paper finds better.
    pub better: &'static str,
    /// Its path.
    pub better_path: &'static str,
    /// The row the paper finds worse.
    pub worse: &'static str,
    /// Its path.
    pub worse_path: &'static str,
}

const fn on_path(better: &'static str, worse: &'static str, path: &'static str) -> PaperOrdering {
    PaperOrdering {
        better,
        better_path: path,
        worse,
        worse_path: path,
    }
}

/// `better` on `ours_path` ahead of a SyncMatch row, which has only the training-time path.
const fn against_syncmatch(
    better: &'static str,
    ours_path: &'static str,
    worse: &'static str,
) -> PaperOrdering {
    PaperOrdering {
        better,
        better_path: ours_path,
        worse,
        worse_path: "training",
    }
}

/// The row of Ours under the Kabsch-update reading of the pose update, and its removals.
const KR: &str = "Ours (Kabsch retraction)";
const KR_DE: &str = "Ours (Kabsch retraction)-DE";
const KR_SC: &str = "Ours (Kabsch retraction)-SC";
const KR_GC: &str = "Ours (Kabsch retraction)-GC";

/// The orderings of the paper's ablation table (Table "Registration Ablation And Addition
/// Analysis"): the full method ahead of every removal, GC's removal costing most, then
/// SC's, on the training-time path (where SC, GC and PE act) and on the test-time path
/// (where the variants differ only by the features they trained); Ours ahead of SyncMatch
/// (by either of Ours' paths against SyncMatch's only one, and against SyncMatch trained
/// for the same wall-clock time); each addition ahead of SyncM, and DE+SC ahead of GC.
/// Then the same for Ours under the Kabsch-update reading of the pose update (the presets'
/// default) and its removals; Ours-PE, which has no GRU update, stands for its PE row.
pub const PAPER_ORDERINGS: [PaperOrdering; 37] = [
    on_path("Ours", "Ours-DE", "training"),
    on_path("Ours", "Ours-SC", "training"),
    on_path("Ours", "Ours-GC", "training"),
    on_path("Ours", "Ours-PE", "training"),
    on_path("Ours-SC", "Ours-GC", "training"),
    on_path("Ours-DE", "Ours-SC", "training"),
    on_path("Ours-PE", "Ours-SC", "training"),
    on_path("Ours", "Ours-DE", "test-time"),
    on_path("Ours", "Ours-SC", "test-time"),
    on_path("Ours", "Ours-GC", "test-time"),
    on_path("Ours", "Ours-PE", "test-time"),
    on_path("Ours-SC", "Ours-GC", "test-time"),
    on_path("Ours-DE", "Ours-SC", "test-time"),
    on_path("Ours-PE", "Ours-SC", "test-time"),
    against_syncmatch("Ours", "training", "SyncM"),
    against_syncmatch("Ours", "test-time", "SyncM"),
    against_syncmatch("Ours", "training", super::SYNCM_EQUAL_TIME.name),
    against_syncmatch("Ours", "test-time", super::SYNCM_EQUAL_TIME.name),
    on_path("SyncM+PE", "SyncM", "training"),
    on_path("SyncM+GC", "SyncM", "training"),
    on_path("SyncM+DE+SC", "SyncM", "training"),
    on_path("SyncM+DE+SC", "SyncM+GC", "training"),
    on_path("SyncM+GC", "SyncM+PE", "training"),
    on_path(KR, KR_DE, "training"),
    on_path(KR, KR_SC, "training"),
    on_path(KR, KR_GC, "training"),
    on_path(KR, "Ours-PE", "training"),
    on_path(KR_SC, KR_GC, "training"),
    on_path(KR, KR_DE, "test-time"),
    on_path(KR, KR_SC, "test-time"),
    on_path(KR, KR_GC, "test-time"),
    on_path(KR, "Ours-PE", "test-time"),
    on_path(KR_SC, KR_GC, "test-time"),
    against_syncmatch(KR, "training", "SyncM"),
    against_syncmatch(KR, "test-time", "SyncM"),
    against_syncmatch(KR, "training", super::SYNCM_EQUAL_TIME.name),
    against_syncmatch(KR, "test-time", super::SYNCM_EQUAL_TIME.name),
];

/// One metric of a [`Comparison`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MetricGap {
    /// The gap between the two means in the paper's direction (positive: as the paper).
    pub gap: f64,
    /// The larger of the two rows' seed spreads.
    pub spread: f64,
}

impl MetricGap {
    /// Whether the gap, in the paper's direction, exceeds the seed spread.
    pub fn reproduced(&self) -> bool {
        self.gap > 0.0 && self.gap > self.spread
    }
}

/// A paper ordering measured on one evaluation set.
#[derive(Debug, Clone)]
pub struct Comparison {
    /// The ordering.
    pub ordering: PaperOrdering,
    /// The set.
    pub dataset: String,
    /// Seeds of the two rows (the smaller count).
    pub seeds: usize,
    /// One entry per [`DECIDING`] metric.
    pub gaps: Vec<MetricGap>,
}

/// The paper's orderings measured on every set of `report` where both rows are there with
/// at least two seeds each.
pub fn comparisons(report: &AblationReport) -> Vec<Comparison> {
    let mut out = Vec::new();
    for table in &report.tables {
        let rows = aggregate(table);
        let find = |name: &str, path: &str| {
            rows.iter()
                .find(|r| r.variant == name && r.path == path && r.seeds.len() >= 2)
        };
        for o in PAPER_ORDERINGS {
            let (Some(better), Some(worse)) =
                (find(o.better, o.better_path), find(o.worse, o.worse_path))
            else {
                continue;
            };
            let gaps = DECIDING
                .iter()
                .map(|(m, _)| {
                    let (b, w) = (better.stat(*m), worse.stat(*m));
                    let difference = b.mean - w.mean;
                    MetricGap {
                        gap: if m.higher_is_better() {
                            difference
                        } else {
                            -difference
                        },
                        spread: b.spread().max(w.spread()),
                    }
                })
                .collect();
            out.push(Comparison {
                ordering: o,
                dataset: table.dataset.clone(),
                seeds: better.seeds.len().min(worse.seeds.len()),
                gaps,
            });
        }
    }
    out
}

fn cell(stats: &SeedStats, metric: Metric) -> String {
    if stats.mean.is_nan() {
        return "-".into();
    }
    let digits = if metric.higher_is_better() { 1 } else { 2 };
    if stats.count < 2 {
        format!("{:.*}", digits, stats.mean)
    } else {
        format!(
            "{:.*} ±{:.*}",
            digits,
            stats.mean,
            digits,
            stats.spread() / 2.0
        )
    }
}

/// The tables in the paper's ablation layout: rotation accuracy at 5/10/45 degrees, mean
/// and median error; translation accuracy at 5/10/25 cm, mean and median; one table per
/// evaluation set, the variants by the training-time path, then the Ours variants by the
/// test-time path, then the reference rows. A cell with two or more seeds is the mean
/// over the seeds ± half their range. Then the paper's orderings against the seed
/// spread, and the training cost per run.
pub fn markdown(report: &AblationReport) -> String {
    let seeds = report
        .seeds
        .iter()
        .map(u64::to_string)
        .collect::<Vec<_>>()
        .join(", ");
    let mut out = format!(
        "Ablation: {} training steps per variant (anchor warm-up {}), seeds {seeds}; a cell \
         with two or more seeds is the mean over them ± half their range.\n",
        report.steps, report.warmup
    );
    let header = COLUMNS.map(|(_, name)| name).join(" | ");
    for table in &report.tables {
        out.push_str(&format!(
            "\n### {} ({}, {} pairs)\n\n| variant | path | seeds | fail | {header} |\n|{}\n",
            table.dataset,
            table.protocol,
            table.pairs,
            "---|".repeat(4 + COLUMNS.len())
        ));
        for row in aggregate(table) {
            let cells = COLUMNS
                .iter()
                .zip(&row.stats)
                .map(|((m, _), s)| cell(s, *m))
                .collect::<Vec<_>>()
                .join(" | ");
            let seeds = if row.seeds.is_empty() {
                "-".to_string()
            } else {
                row.seeds.len().to_string()
            };
            out.push_str(&format!(
                "| {} | {} | {seeds} | {} | {cells} |\n",
                row.variant, row.path, row.failures
            ));
        }
        for note in &table.notes {
            out.push_str(&format!("\n{note}"));
        }
        if !table.notes.is_empty() {
            out.push('\n');
        }
    }
    let measured = comparisons(report);
    if !measured.is_empty() {
        let header = DECIDING.map(|(_, name)| name).join(" | ");
        out.push_str(&format!(
            "\n### The paper's orderings against the seed spread\n\nEach cell: the gap between \
             the means in the paper's direction / the larger seed range of the two rows; \
             `yes` where the gap exceeds the range.\n\n| paper: better | worse | set | seeds \
             | {header} | reproduced on |\n|{}\n",
            "---|".repeat(5 + DECIDING.len())
        ));
        for c in &measured {
            let cells = c
                .gaps
                .iter()
                .zip(DECIDING)
                .map(|(g, (m, _))| {
                    let digits = if m.higher_is_better() { 1 } else { 2 };
                    format!(
                        "{:+.*} / {:.*}{}",
                        digits,
                        g.gap,
                        digits,
                        g.spread,
                        if g.reproduced() { " yes" } else { "" }
                    )
                })
                .collect::<Vec<_>>()
                .join(" | ");
            let reproduced = c.gaps.iter().filter(|g| g.reproduced()).count();
            out.push_str(&format!(
                "| {} ({}) | {} ({}) | {} | {} | {cells} | {reproduced} of {} |\n",
                c.ordering.better,
                c.ordering.better_path,
                c.ordering.worse,
                c.ordering.worse_path,
                c.dataset,
                c.seeds,
                c.gaps.len()
            ));
        }
    }
    if !report.training.is_empty() {
        out.push_str(
            "\n| variant | seed | steps | skipped | training s |\n|---|---|---|---|---|\n",
        );
        for run in &report.training {
            let t = &run.trained;
            out.push_str(&format!(
                "| {} | {} | {} | {} | {:.0} |\n",
                run.variant, run.seed, t.steps, t.skipped, t.train_seconds
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use anchorreg_geometry::metrics::{ErrorSummary, PoseSummary};

    fn summary(rotation_mean: f64, translation_mean: f64) -> EvalSummary {
        let errors = |mean: f64| ErrorSummary {
            count: 10,
            mean,
            median: mean,
            accuracy: Vec::new(),
        };
        EvalSummary {
            method: "m".into(),
            pairs: 10,
            pose: PoseSummary {
                rotation_deg: errors(rotation_mean),
                translation_cm: errors(translation_mean),
            },
            chamfer_m: None,
            inliers_3d_percent: None,
            inliers_2d_percent: None,
            seconds_per_pair: 0.0,
            failures: 0,
            failed_pairs: Vec::new(),
            refined_pairs: None,
        }
    }

    fn row(variant: &str, seed: u64, r: f64, t: f64) -> AblationRow {
        AblationRow {
            variant: variant.into(),
            path: "training".into(),
            seed: Some(seed),
            summary: summary(r, t),
        }
    }

    fn report(rows: Vec<AblationRow>) -> AblationReport {
        AblationReport {
            schema: "test".into(),
            steps: 1,
            warmup: 0,
            seeds: vec![0, 1],
            heldout: HeldoutSpec {
                scenes: 1,
                frames: 2,
                gap: 1,
            },
            training: Vec::new(),
            tables: vec![AblationTable {
                dataset: "set".into(),
                protocol: "p".into(),
                pairs: 10,
                rows,
                notes: Vec::new(),
            }],
        }
    }

    #[test]
    fn rows_aggregate_per_variant_and_path_into_mean_and_range() {
        let table = &report(vec![
            row("Ours", 0, 1.0, 4.0),
            row("Ours-GC", 0, 3.0, 9.0),
            row("Ours", 1, 2.0, 6.0),
        ])
        .tables[0];
        let rows = aggregate(table);
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].seeds, [0, 1]);
        let r = rows[0].stat(Metric::RotationMean);
        approx::assert_relative_eq!(r.mean, 1.5);
        approx::assert_relative_eq!(r.spread(), 1.0);
        assert_eq!(rows[1].stat(Metric::TranslationMean).spread(), 0.0);
        assert!(rows[1].stat(Metric::RotationAccuracy(0)).mean.is_nan());
    }

    #[test]
    fn an_ordering_counts_only_where_the_gap_exceeds_the_seed_spread() {
        // Ours' rotation (1.0, 1.2) against Ours-GC's (2.0, 2.4): gap 1.1 over spread 0.4.
        // Translation (4, 8) against (5, 5): gap 1 in the paper's direction, spread 4.
        let measured = comparisons(&report(vec![
            row("Ours", 0, 1.0, 4.0),
            row("Ours", 1, 1.2, 8.0),
            row("Ours-GC", 0, 2.0, 5.0),
            row("Ours-GC", 1, 2.4, 5.0),
            row("Ours-SC", 0, 0.5, 5.0),
        ]));
        // Ours-SC has one seed: no ordering with it is decided.
        assert_eq!(measured.len(), 1);
        let c = &measured[0];
        assert_eq!((c.ordering.better, c.ordering.worse), ("Ours", "Ours-GC"));
        let gap = |name: &str| c.gaps[DECIDING.iter().position(|(_, n)| *n == name).unwrap()];
        approx::assert_relative_eq!(gap("R mean").gap, 1.1, epsilon = 1e-12);
        approx::assert_relative_eq!(gap("R mean").spread, 0.4, epsilon = 1e-12);
        assert!(gap("R mean").reproduced());
        approx::assert_relative_eq!(gap("t mean").gap, -1.0, epsilon = 1e-12);
        assert!(!gap("t mean").reproduced());
        let md = markdown(&report(vec![
            row("Ours", 0, 1.0, 4.0),
            row("Ours", 1, 1.2, 8.0),
            row("Ours-GC", 0, 2.0, 5.0),
            row("Ours-GC", 1, 2.4, 5.0),
        ]));
        assert!(md.contains("| Ours | training | 2 | 0 |"), "{md}");
        assert!(md.contains("1.10 ±0.10"), "{md}");
        assert!(md.contains("+1.10 / 0.40 yes"), "{md}");
    }
}
