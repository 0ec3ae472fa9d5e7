//! A sweep's write-up (`auditrl sweep`, `sweep merge`): its finished runs'
//! results read back, `results.csv` (long format), `summary.md` (IQM, mean,
//! median and optimality gap with 95 % stratified bootstrap intervals;
//! probability of improvement), performance profiles and sample-efficiency
//! curves.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use auditrl_agents::checkpoint::write_atomic;
use auditrl_agents::evaluation::TrialSummary;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::report::plots::{line_chart, Series};
use crate::report::stats;

/// A finished run.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunResult {
    pub algo: String,
    pub seed: u64,
    /// The settings every run of the sweep shares (the sweep's settings hash); a
    /// resume or merge refuses results of other settings.
    #[serde(default)]
    pub settings_hash: String,
    pub env_steps: u64,
    /// The reward cap of the env (to normalise returns).
    pub max_reward: f64,
    /// (env steps, mean training episode reward) per update.
    pub curve: Vec<(f64, f64)>,
    /// Per map: the evaluation summary.
    pub per_map: BTreeMap<String, TrialSummaryRecord>,
}

/// The figures of `TrialSummary` kept in a result. A figure without a
/// denominator (precision with no sample) is NaN, written as JSON null.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TrialSummaryRecord {
    pub trials: usize,
    #[serde(with = "nan_as_null")]
    pub reward: f64,
    #[serde(with = "nan_as_null")]
    pub accuracy: f64,
    #[serde(with = "nan_as_null")]
    pub recall: f64,
    #[serde(with = "nan_as_null")]
    pub precision: f64,
    #[serde(with = "nan_as_null")]
    pub type_i: f64,
    #[serde(with = "nan_as_null")]
    pub type_ii: f64,
}

/// f64 with NaN as JSON null (JSON has no NaN).
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

impl From<TrialSummary> for TrialSummaryRecord {
    fn from(t: TrialSummary) -> Self {
        Self {
            trials: t.trials,
            reward: t.reward,
            accuracy: t.accuracy,
            recall: t.recall,
            precision: t.precision,
            type_i: t.type_i,
            type_ii: t.type_ii,
        }
    }
}

/// Reads a finished run's result.json.
pub fn read_result(p: &Path) -> anyhow::Result<RunResult> {
    let text =
        std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: malformed result", p.display()))
}

/// Every finished run under `dirs` (their `runs/*/result.json`), by
/// (algorithm, seed); refused when two were made with other settings.
fn read_all(dirs: &[PathBuf]) -> anyhow::Result<BTreeMap<(String, u64), RunResult>> {
    let mut results = BTreeMap::new();
    let mut first: Option<(PathBuf, String)> = None;
    for d in dirs {
        let runs = d.join("runs");
        let entries =
            std::fs::read_dir(&runs).with_context(|| format!("cannot read {}", runs.display()))?;
        for e in entries {
            let p = e?.path().join("result.json");
            if !p.is_file() {
                continue;
            }
            let r = read_result(&p)?;
            // Every result of one summary has the settings of the first.
            let first = first.get_or_insert_with(|| (p.clone(), r.settings_hash.clone()));
            if r.settings_hash != first.1 {
                anyhow::bail!(
                    "{} ({}) and {} ({}) were made with different settings: merge only shards of one sweep",
                    first.0.display(),
                    first.1,
                    p.display(),
                    r.settings_hash
                );
            }
            results.insert((r.algo.clone(), r.seed), r);
        }
    }
    if results.is_empty() {
        let names: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
        anyhow::bail!("no finished runs under {}", names.join(", "));
    }
    Ok(results)
}

/// Reads every result.json under `dirs`, then writes summary.md,
/// results.csv and the plots into `out`, and prints the summary.
pub fn summarise(out: &Path, dirs: &[PathBuf], reps: usize) -> anyhow::Result<()> {
    let results = read_all(dirs)?;
    write_atomic(&out.join("results.csv"), results_csv(&results).as_bytes())?;
    let runs = Runs(&results);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let md = summary_md(&runs, reps, &mut rng);
    write_atomic(&out.join("summary.md"), md.as_bytes())?;
    let profiles = profiles(&runs, reps, &mut rng);
    let (tau, share) = ("normalised return tau", "fraction of runs with score > tau");
    plot(
        out,
        "profiles.png",
        "Performance profiles",
        tau,
        share,
        &profiles,
    );
    let curves = curves(&runs, reps, &mut rng);
    if !curves.is_empty() {
        let title = "Sample efficiency (IQM over seeds, 95 % CI)";
        plot(
            out,
            "curves.png",
            title,
            "env steps",
            "normalised training return",
            &curves,
        );
    }
    print!("{md}");
    println!("\nsweep reports in {}", out.display());
    Ok(())
}

/// A plot that cannot be drawn is logged; the tables stand without it.
fn plot(out: &Path, file: &str, title: &str, x: &str, y: &str, series: &[Series]) {
    if let Err(e) = line_chart(&out.join(file), title, x, y, series) {
        tracing::warn!("{file}: {e:#}");
    }
}

/// `results.csv`, long format: every run's training curve, then its
/// figures per map.
fn results_csv(results: &BTreeMap<(String, u64), RunResult>) -> String {
    let mut csv = String::from("algo,seed,map,metric,env_steps,value\n");
    for r in results.values() {
        for (x, y) in &r.curve {
            let _ = writeln!(csv, "{},{},train,train_reward,{},{}", r.algo, r.seed, x, y);
        }
        for (map, s) in &r.per_map {
            for (metric, v) in [
                ("reward", s.reward),
                ("accuracy", s.accuracy),
                ("recall", s.recall),
                ("precision", s.precision),
                ("type_i", s.type_i),
                ("type_ii", s.type_ii),
            ] {
                let (algo, seed, steps) = (&r.algo, r.seed, r.env_steps);
                let _ = writeln!(csv, "{algo},{seed},{map},{metric},{steps},{v}");
            }
        }
    }
    csv
}

/// A figure of a run on one map (the run's reward cap to normalise).
type Score = dyn Fn(&TrialSummaryRecord, f64) -> f64;

/// The runs of a sweep as score matrices: per algorithm, runs (seeds) x
/// tasks (maps).
struct Runs<'a>(&'a BTreeMap<(String, u64), RunResult>);

impl Runs<'_> {
    fn algos(&self) -> Vec<String> {
        let mut algos: Vec<String> = self.0.keys().map(|k| k.0.clone()).collect();
        algos.dedup();
        algos
    }

    fn matrix(&self, algo: &str, f: &Score) -> Vec<Vec<f64>> {
        (self.0.values())
            .filter(|r| r.algo == algo)
            .map(|r| r.per_map.values().map(|s| f(s, r.max_reward)).collect())
            .collect()
    }
}

/// The normalised return: mean episode reward over the reward cap.
fn normalised_return(s: &TrialSummaryRecord, cap: f64) -> f64 {
    s.reward / cap
}

fn summary_md(runs: &Runs, reps: usize, rng: &mut ChaCha8Rng) -> String {
    let algos = runs.algos();
    let mut md = format!(
        "# Sweep summary\n\n{} runs; scores per (seed, map) from sampled evaluation; 95 % stratified bootstrap CIs ({reps} resamples); return = mean episode reward / reward cap.\n",
        runs.0.len()
    );
    let figures: [(&str, &Score); 3] = [
        ("Normalised return", &normalised_return),
        ("Decision accuracy", &|s, _| s.accuracy),
        ("Dirt recall", &|s, _| s.recall),
    ];
    for (title, f) in figures {
        md.push_str(&format!("\n## {title}\n\n| algorithm | runs | IQM | mean | median | optimality gap |\n|---|---|---|---|---|---|\n"));
        for algo in &algos {
            let m = runs.matrix(algo, f);
            let cells: Vec<String> = ["iqm", "mean", "median", "optimality_gap"]
                .iter()
                .map(|name| {
                    let e = stats::bootstrap(&m, |v| stats::aggregate(name, v, 1.0), reps, rng);
                    format!("{:.3} [{:.3}, {:.3}]", e.value, e.lo, e.hi)
                })
                .collect();
            let _ = writeln!(md, "| {algo} | {} | {} |", m.len(), cells.join(" | "));
        }
    }
    md.push_str("\n## Probability of improvement, P(row > column), normalised return\n\n|  |");
    for algo in &algos {
        let _ = write!(md, " {algo} |");
    }
    md.push_str("\n|---|");
    md.push_str(&"---|".repeat(algos.len()));
    md.push('\n');
    let returns: Vec<Vec<Vec<f64>>> = (algos.iter())
        .map(|a| runs.matrix(a, &normalised_return))
        .collect();
    for (i, x) in algos.iter().enumerate() {
        let _ = write!(md, "| {x} |");
        for j in 0..algos.len() {
            if i == j {
                md.push_str(" - |");
                continue;
            }
            let (mx, my) = (&returns[i], &returns[j]);
            let e = stats::probability_of_improvement_ci(mx, my, reps.min(5_000), rng);
            let _ = write!(md, " {:.2} [{:.2}, {:.2}] |", e.value, e.lo, e.hi);
        }
        md.push('\n');
    }
    md
}

/// Performance profiles of the normalised return, with bands.
fn profiles(runs: &Runs, reps: usize, rng: &mut ChaCha8Rng) -> Vec<Series> {
    let taus: Vec<f64> = (0..=24).map(|i| -1.0 + i as f64 * 0.1).collect();
    (runs.algos().into_iter())
        .map(|algo| {
            let m = runs.matrix(&algo, &normalised_return);
            let prof = stats::performance_profile(&m, &taus, reps.min(2_000), rng);
            Series {
                name: algo,
                points: prof.iter().map(|(t, e)| (*t, e.value)).collect(),
                band: Some(prof.iter().map(|(t, e)| (*t, e.lo, e.hi)).collect()),
            }
        })
        .collect()
}

/// Sample-efficiency curves: IQM over seeds of the normalised training
/// reward, on a common grid of env steps (runs report at different steps,
/// and updates in which no episode ended report nothing).
fn curves(runs: &Runs, reps: usize, rng: &mut ChaCha8Rng) -> Vec<Series> {
    const BINS: usize = 60;
    let mut curves = Vec::new();
    for algo in runs.algos() {
        let of_algo: Vec<&RunResult> = (runs.0.values())
            .filter(|r| r.algo == algo && !r.curve.is_empty())
            .collect();
        let end = (of_algo.iter())
            .map(|r| r.curve.last().map_or(0.0, |p| p.0))
            .fold(f64::INFINITY, f64::min);
        if of_algo.is_empty() || !end.is_finite() || end <= 0.0 {
            continue;
        }
        let binned: Vec<Vec<f64>> = of_algo.iter().map(|r| binned_curve(r, end, BINS)).collect();
        let (mut points, mut band) = (Vec::new(), Vec::new());
        for j in 0..BINS {
            let col: Vec<Vec<f64>> = binned.iter().map(|b| vec![b[j]]).collect();
            let e = stats::bootstrap(&col, stats::iqm, reps.min(2_000), rng);
            let x = end * (j + 1) as f64 / BINS as f64;
            points.push((x, e.value));
            band.push((x, e.lo, e.hi));
        }
        let band = Some(band);
        curves.push(Series {
            name: algo,
            points,
            band,
        });
    }
    curves
}

/// A run's normalised training reward in `bins` equal bins of env steps
/// up to `end`: the mean of its points in a bin, else its last value.
fn binned_curve(r: &RunResult, end: f64, bins: usize) -> Vec<f64> {
    let mut last = r.curve[0].1 / r.max_reward;
    (1..=bins)
        .map(|j| {
            let (lo, hi) = (
                end * (j - 1) as f64 / bins as f64,
                end * j as f64 / bins as f64,
            );
            let inside: Vec<f64> = (r.curve.iter())
                .filter(|p| p.0 > lo && p.0 <= hi)
                .map(|p| p.1 / r.max_reward)
                .collect();
            if !inside.is_empty() {
                last = inside.iter().sum::<f64>() / inside.len() as f64;
            }
            last
        })
        .collect()
}
