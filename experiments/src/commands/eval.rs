//! `auditrl eval`: a trained policy's trials on maps, with the paper's trial
//! tables and a summary (mean reward, decision accuracy, Type-I and Type-II
//! errors, recall, precision, path length, time).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context as _;
use auditrl_agents::baselines::Baseline;
use auditrl_agents::evaluation::{run_baseline, run_trial, EvalMode, TrialSummary};
use auditrl_agents::policy::Policy;
use auditrl_env::{load_map, EnvConfig, Trial};
use clap::Args;

use crate::report::plots::trial_map;

#[derive(Debug, Args, Clone)]
pub struct EvalArgs {
    /// A checkpoint directory or a run directory (its latest checkpoint).
    #[arg(long, required_unless_present = "baseline")]
    pub checkpoint: Option<PathBuf>,
    /// Evaluate a heuristic instead of a trained policy: random, coverage
    /// (sweep and sample every cell), wall-follow (sample cells next to
    /// obstacles), corner (corners first, then the cells by a wall, then
    /// the rest), adaptive[:S] (probe, then expand around dirt) or bayes
    /// (the most expected dirt per second, by counts of what was found);
    /// needs --maps.
    #[arg(long, conflicts_with = "checkpoint", requires = "maps")]
    pub baseline: Option<String>,
    /// With --baseline: a TOML file of env settings (default: the paper's).
    #[arg(long)]
    pub env_config: Option<PathBuf>,
    /// Comma-separated maps; default: the maps the policy trained on.
    #[arg(long)]
    pub maps: Option<String>,
    /// Episodes per map.
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Act greedily (argmax pi, the paper's Algorithm 2), with the loop guard.
    #[arg(long, conflicts_with = "sample")]
    pub greedy: bool,
    /// Act by sampling pi(a|s) (the default).
    #[arg(long)]
    pub sample: bool,
    /// With --greedy: no loop guard (exactly Algorithm 2; may loop until the step limit).
    #[arg(long)]
    pub no_loop_guard: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where to write the reports (default: RUN/eval-<mode>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print every trial table, not only the first per map.
    #[arg(long)]
    pub all_tables: bool,
}

pub struct EvalResult {
    /// `sampled`, `greedy`, `greedy+guard` or a baseline's name.
    pub label: String,
    pub per_map: Vec<(String, Vec<Trial>)>,
}

impl EvalResult {
    pub fn summary(&self) -> TrialSummary {
        let all: Vec<&Trial> = self.per_map.iter().flat_map(|(_, t)| t).collect();
        TrialSummary::of(&all)
    }
}

pub fn evaluate(a: &EvalArgs) -> anyhow::Result<EvalResult> {
    anyhow::ensure!(
        a.episodes >= 1,
        "--episodes 0: an evaluation runs at least one episode per map"
    );
    if let Some(name) = &a.baseline {
        let baseline = Baseline::by_name(name)?;
        let env_config = match &a.env_config {
            Some(p) => crate::config::read_toml::<EnvConfig>(p)?,
            None => EnvConfig::default(),
        };
        env_config.validate()?;
        let mut per_map = Vec::new();
        for spec in auditrl_env::expand_list(a.maps.as_deref().unwrap_or_default())? {
            let map = Arc::new(load_map(&spec)?);
            let trials = (0..a.episodes)
                .map(|ep| {
                    run_baseline(
                        baseline,
                        map.clone(),
                        env_config,
                        a.seed.wrapping_add(ep as u64),
                    )
                })
                .collect::<Result<Vec<_>, _>>()
                .with_context(|| format!("baseline {name} on {spec}"))?;
            per_map.push((spec, trials));
        }
        return Ok(EvalResult {
            label: baseline.name(),
            per_map,
        });
    }
    let checkpoint = a
        .checkpoint
        .as_ref()
        .expect("clap requires --checkpoint without --baseline");
    let policy = Policy::load(checkpoint)?;
    let mode = EvalMode::new(!a.greedy, !a.no_loop_guard);
    let maps = match &a.maps {
        Some(m) => auditrl_env::expand_list(m)?,
        None => {
            let mut v = Vec::new();
            for spec in &policy.config.train.maps {
                v.extend(auditrl_env::expand_spec(spec)?);
            }
            v
        }
    };
    let env_config = *policy.env_config();
    let mut per_map = Vec::new();
    for spec in &maps {
        let map = Arc::new(load_map(spec)?);
        let mut trials = Vec::new();
        for ep in 0..a.episodes {
            let seed = a.seed.wrapping_add(ep as u64);
            let (trial, _) = run_trial(&policy, map.clone(), env_config, mode, seed)
                .with_context(|| format!("trial on {spec}"))?;
            trials.push(trial);
        }
        per_map.push((spec.clone(), trials));
    }
    Ok(EvalResult {
        label: mode.label().into(),
        per_map,
    })
}

/// The header of a summary table (see `summary_row`).
pub const SUMMARY_HEADER: &str = "| policy / map | trials | mean reward | decision accuracy | Type-I | Type-II | recall | precision | samples | collisions | path (m) | time (s) |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n";

/// One row of a summary table.
pub fn summary_row(name: &str, t: &TrialSummary) -> String {
    format!(
        "| {name} | {} | {:.2} | {} | {:.1} | {:.1} | {} | {} | {:.1} | {:.1} | {:.1} | {:.0} |\n",
        t.trials,
        t.reward,
        pct(t.accuracy),
        t.type_i,
        t.type_ii,
        pct(t.recall),
        pct(t.precision),
        t.samples,
        t.collisions,
        t.path_m,
        t.time_s
    )
}

/// The summary table, one row per map and one for all.
pub fn summary_table(r: &EvalResult) -> String {
    let mut s = String::from(SUMMARY_HEADER);
    for (name, trials) in &r.per_map {
        let refs: Vec<&Trial> = trials.iter().collect();
        s.push_str(&summary_row(name, &TrialSummary::of(&refs)));
    }
    if r.per_map.len() > 1 {
        s.push_str(&summary_row("**all**", &r.summary()));
    }
    s
}

/// A map spec as a file-name part (`gen:10x10:seed=3` -> `gen_10x10_seed_3`).
fn file_stem(spec: &str) -> String {
    spec.replace([':', '/', '='], "_")
}

fn pct(v: f64) -> String {
    if v.is_finite() {
        format!("{:.1} %", 100.0 * v)
    } else {
        "n/a".into()
    }
}

pub fn run(a: EvalArgs) -> anyhow::Result<()> {
    let r = evaluate(&a)?;
    let run_dir = match &a.checkpoint {
        Some(ck) => auditrl_agents::checkpoint::resolve(ck)?
            .parent()
            .and_then(|p| p.parent())
            .map(|p| p.to_path_buf())
            .unwrap_or_else(|| ck.clone()),
        None => PathBuf::from("runs"),
    };
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| run_dir.join(format!("eval-{}", r.label)));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    tracing::info!(code = crate::CODE, checkpoint = ?a.checkpoint, baseline = ?a.baseline, mode = %r.label, seed = a.seed, episodes = a.episodes, out = %out.display(), "eval");
    let what = match (&a.checkpoint, &a.baseline) {
        (Some(ck), _) => format!("checkpoint {}", ck.display()),
        (None, Some(b)) => format!("baseline {b}"),
        _ => String::new(),
    };
    let mut report = format!("# Evaluation ({}), {what}\n\n", r.label);
    for (name, trials) in &r.per_map {
        let file = file_stem(name);
        for (i, t) in trials.iter().enumerate() {
            if i == 0 || a.all_tables {
                println!("\n## {name}, trial {i} ({})\n", r.label);
                print!("{}", t.to_markdown());
                report.push_str(&format!("## {name}, trial {i}\n\n{}\n", t.to_markdown()));
            }
            std::fs::write(out.join(format!("trial-{file}-{i}.csv")), t.to_csv())?;
        }
        let map = load_map(name)?;
        let png = out.join(format!("trial-{file}.png"));
        if let Err(e) = trial_map(
            &png,
            &format!("{name}: trial 0 ({})", r.label),
            &map,
            &[("robot", &trials[0])],
        ) {
            tracing::warn!("cannot draw {}: {e:#}", png.display());
        }
    }
    let table = summary_table(&r);
    println!(
        "\n## Summary ({}, {} episodes per map)\n\n{table}",
        r.label, a.episodes
    );
    report.push_str(&format!("## Summary\n\n{table}"));
    std::fs::write(out.join("summary.md"), report)?;
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&r.summary())?,
    )?;
    // One trial.png for the run: the first map's first trial, already drawn.
    if let Some((name, _)) = r.per_map.first() {
        let first = out.join(format!("trial-{}.png", file_stem(name)));
        if first.is_file() {
            std::fs::copy(&first, out.join("trial.png"))?;
        }
    }
    println!("reports in {}", out.display());
    Ok(())
}
