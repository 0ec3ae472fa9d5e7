//! `auditrl fleet`: audit missions of N robots, each with its own policy
//! instance and its own Zenoh session, with and without sharing (see
//! `mission.rs`). With several fleet sizes (`--robots 1,2,4,8`) it is a
//! scaling study.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use auditrl_agents::evaluation::EvalMode;
use auditrl_comms::RobotId;
use auditrl_env::{expand_list, load_map, GridMap, Trial};
use clap::Args;

use crate::fleet::controller::ControllerSpec;
use crate::fleet::mission::{run_with, MissionConfig, MissionReport};
use crate::fleet::processes::{run_processes, ProcessOptions};
use crate::report::kde::scored_points;
use crate::report::plots;

#[derive(Debug, Args)]
pub struct FleetArgs {
    /// Fleet sizes; several (e.g. 1,2,4,8) make a scaling study.
    #[arg(long, value_delimiter = ',', default_value = "3")]
    pub robots: Vec<usize>,
    /// The trained policy (a run or checkpoint directory); every robot
    /// loads its own instance.
    #[arg(long, required_unless_present = "baseline")]
    pub checkpoint: Option<PathBuf>,
    /// A heuristic drives every robot instead of a policy: random,
    /// coverage, wall-follow, corner, adaptive[:S] or bayes (with sharing, each robot
    /// sweeps its own territory first).
    #[arg(long, conflicts_with_all = ["checkpoint", "size_checkpoints"])]
    pub baseline: Option<String>,
    /// `N=DIR`: fleets of N robots use this checkpoint instead (e.g. a
    /// policy trained alone for 1 robot in a scaling study); repeatable.
    #[arg(long = "size-checkpoint", value_name = "N=DIR")]
    pub size_checkpoints: Vec<String>,
    /// Maps (names, `gen:` specs with seed ranges, files).
    #[arg(long, default_value = "paper-1,paper-2,paper-3,paper-4")]
    pub maps: String,
    /// Run only without sharing (by default both runs, side by side).
    #[arg(long, conflicts_with = "share_only")]
    pub no_share: bool,
    /// Run only with sharing (e.g. a scaling study of shared fleets).
    #[arg(long)]
    pub share_only: bool,
    /// End a mission once the fleet has sampled this share of the dirt.
    #[arg(long, default_value_t = 0.9)]
    pub recall: f64,
    /// Steps per robot (default: twice the map's free cells, or no step
    /// limit with a time budget).
    #[arg(long)]
    pub budget: Option<u32>,
    /// Mission seconds per robot (0.25 m/s, 5 s per sample, 1 s per stay).
    #[arg(long)]
    pub time_budget: Option<f64>,
    /// Sample actions from the policy instead of greedy + loop guard.
    #[arg(long)]
    pub sample: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Fault injection: `R@T` closes robot R's session at T seconds of its
    /// mission clock, as a crash would.
    #[arg(long)]
    pub lose: Option<String>,
    /// Run every robot as its own `auditrl agent` process (scaled real
    /// time; not reproducible to the bit, see `fleet/processes.rs`).
    #[arg(long, conflicts_with = "lose")]
    pub processes: bool,
    /// With --processes: mission seconds per wall second.
    #[arg(long, default_value_t = 20.0, requires = "processes")]
    pub speedup: f64,
    /// With --processes: `R@T` kills robot R's process (SIGKILL) once its
    /// clock passes T seconds.
    #[arg(long, requires = "processes")]
    pub kill: Option<String>,
    /// With --kill: restart the robot under the same id this many mission
    /// seconds later (it recovers the fleet's set and goes on).
    #[arg(long, requires = "kill")]
    pub restart_after: Option<f64>,
    #[arg(long, default_value = "runs/fleet")]
    pub out: PathBuf,
}

fn parse_robot_at(flag: &str, s: &str) -> anyhow::Result<(RobotId, f64)> {
    let (r, t) = s
        .split_once('@')
        .with_context(|| format!("--{flag} {s:?}: expected ROBOT@SECONDS"))?;
    Ok((
        r.parse()
            .with_context(|| format!("--{flag} {s:?}: robot"))?,
        t.parse()
            .with_context(|| format!("--{flag} {s:?}: seconds"))?,
    ))
}

/// Refuses flags that make no sense, by name.
fn check_flags(a: &FleetArgs, lose: Option<(RobotId, f64)>) -> anyhow::Result<()> {
    if let Some(&n) = a.robots.iter().find(|&&n| n == 0) {
        anyhow::bail!("--robots {n}: a fleet has at least one robot");
    }
    if !(a.recall > 0.0 && a.recall <= 1.0) {
        anyhow::bail!("--recall {}: a share of the dirt, in (0, 1]", a.recall);
    }
    if let Some(t) = a.time_budget {
        if !(t.is_finite() && t > 0.0) {
            anyhow::bail!("--time-budget {t}: a positive number of mission seconds");
        }
    }
    if a.budget == Some(0) {
        anyhow::bail!("--budget 0: a robot needs at least one step");
    }
    if let Some((r, _)) = lose {
        if let Some(&n) = a.robots.iter().find(|&&n| r as usize >= n) {
            anyhow::bail!("--lose {r}@...: a fleet of {n} has robots 0 to {}", n - 1);
        }
    }
    Ok(())
}

fn opt_s(v: Option<f64>) -> String {
    v.map_or("not reached".into(), |t| format!("{t:.0} s"))
}

/// The fleet totals of one mission, as table rows (metric, value).
fn totals(r: &MissionReport) -> Vec<(String, String)> {
    let mut rows = vec![
        ("robots".into(), r.robots.to_string()),
        (
            "dirt recall".into(),
            format!("{:.0} % of {} dirty cells", r.recall * 100.0, r.dirty_cells),
        ),
        ("time to 50 % recall".into(), opt_s(r.time_to_50)),
        ("time to 90 % recall".into(), opt_s(r.time_to_90)),
        ("samples".into(), r.samples.to_string()),
        (
            "samples per dirty cell found".into(),
            r.samples_per_find.map_or("-".into(), |x| format!("{x:.2}")),
        ),
        ("duplicate samples".into(), r.duplicates.to_string()),
        ("Type-I errors".into(), r.type_i.to_string()),
        ("Type-II errors".into(), r.type_ii.to_string()),
        ("collisions".into(), r.collisions.to_string()),
        (
            "path per robot (m)".into(),
            r.per_robot
                .iter()
                .map(|p| format!("{:.1}", p.trial.path_length_m))
                .collect::<Vec<_>>()
                .join(", "),
        ),
        (
            "robot time: driving / sampling / other (s, all robots)".into(),
            {
                let t = r.time_split();
                format!("{:.0} / {:.0} / {:.0}", t.driving, t.sampling, t.other)
            },
        ),
        (
            "samples vetoed (cell known sampled)".into(),
            r.per_robot
                .iter()
                .map(|p| p.vetoed_samples)
                .sum::<usize>()
                .to_string(),
        ),
        (
            "messages / bytes sent".into(),
            format!("{} / {}", r.messages_sent, r.bytes_sent),
        ),
        ("mission time".into(), format!("{:.0} s", r.end_time)),
        ("ended".into(), r.end_reason.clone()),
    ];
    for (robot, at, members) in &r.lost {
        let seen = if members.is_empty() {
            String::new()
        } else {
            format!("; the others then saw members {members:?}")
        };
        rows.push((format!("robot {robot} lost"), format!("at {at:.0} s{seen}")));
    }
    rows
}

fn comparison(runs: &[&MissionReport]) -> String {
    let mut s = String::from("| |");
    for r in runs {
        let _ = write!(s, " {} |", if r.share { "shared" } else { "not shared" });
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(runs.len()));
    s.push('\n');
    let tables: Vec<_> = runs.iter().map(|r| totals(r)).collect();
    for (i, (name, _)) in tables[0].iter().enumerate() {
        let _ = write!(s, "| {name} |");
        for t in &tables {
            let _ = write!(s, " {} |", t.get(i).map_or("", |x| x.1.as_str()));
        }
        s.push('\n');
    }
    s
}

pub fn run(a: FleetArgs) -> anyhow::Result<()> {
    missions(&a).map(|_| ())
}

/// Means over maps of the headline figures, shared against not shared, per
/// fleet size.
fn mean_comparison(all: &[MissionReport]) -> String {
    let mut s = String::from(
        "| robots | sharing | dirt recall | time to 50 % | duplicate samples | Type-I | Type-II | collisions | messages sent |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut sizes: Vec<usize> = all.iter().map(|r| r.robots).collect();
    sizes.sort_unstable();
    sizes.dedup();
    for n in sizes {
        for share in [true, false] {
            let runs: Vec<&MissionReport> = all
                .iter()
                .filter(|r| r.robots == n && r.share == share)
                .collect();
            if runs.is_empty() {
                continue;
            }
            let m = |f: &dyn Fn(&MissionReport) -> f64| {
                runs.iter().map(|r| f(r)).sum::<f64>() / runs.len() as f64
            };
            let t50: Vec<f64> = runs.iter().filter_map(|r| r.time_to_50).collect();
            let t50 = if t50.is_empty() {
                "not reached".to_string()
            } else {
                format!(
                    "{:.0} s ({}/{} maps)",
                    t50.iter().sum::<f64>() / t50.len() as f64,
                    t50.len(),
                    runs.len()
                )
            };
            let _ = writeln!(
                s,
                "| {n} | {} | {:.0} % | {t50} | {:.1} | {:.1} | {:.1} | {:.1} | {:.0} |",
                if share { "over Zenoh" } else { "none" },
                100.0 * m(&|r| r.recall),
                m(&|r| r.duplicates as f64),
                m(&|r| r.type_i as f64),
                m(&|r| r.type_ii as f64),
                m(&|r| r.collisions as f64),
                m(&|r| r.messages_sent as f64),
            );
        }
    }
    s
}

/// Runs every mission of `a`, writes the reports and returns them.
pub fn missions(a: &FleetArgs) -> anyhow::Result<Vec<MissionReport>> {
    let maps: Vec<(String, Arc<GridMap>)> = expand_list(&a.maps)?
        .into_iter()
        .map(|s| load_map(&s).map(|m| (s, Arc::new(m))))
        .collect::<Result<_, _>>()?;
    let plan = Plan::of(a)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    tracing::info!(
        seed = a.seed,
        robots = ?a.robots,
        code = crate::CODE,
        maps = a.maps,
        controller = plan.controller.label(),
        recall = a.recall,
        budget = ?a.budget,
        time_budget = ?a.time_budget,
        "fleet missions"
    );
    let mut report = plan.heading(a);
    let mut all: Vec<MissionReport> = Vec::new();
    for (spec, map) in &maps {
        for &n in &a.robots {
            let runs = (plan.shares.iter())
                .map(|&share| plan.run(a, spec, map, n, share))
                .collect::<anyhow::Result<Vec<_>>>()?;
            let refs: Vec<&MissionReport> = runs.iter().collect();
            let table = comparison(&refs);
            println!("{} robots on {}:\n\n{table}", n, map.name);
            let _ = writeln!(report, "## {} robots on {}\n\n{table}", n, map.name);
            let dir = a
                .out
                .join(format!("{}-robots{n}", map.name.replace([':', '/'], "_")));
            write_trials(&dir, map, n, &runs, &mut report)?;
            all.extend(runs);
        }
    }
    if a.robots.len() > 1 {
        let table = scaling_table(&all, &a.robots);
        println!("Scaling (mean over maps):\n\n{table}");
        let _ = writeln!(report, "## Scaling (mean over maps)\n\n{table}");
        scaling_plot(a, &all, plan.shares)?;
    }
    let means = mean_comparison(&all);
    println!("Mean over maps:\n\n{means}");
    let _ = writeln!(report, "## Mean over maps\n\n{means}");
    std::fs::write(a.out.join("fleet.md"), &report)?;
    std::fs::write(
        a.out.join("fleet.json"),
        serde_json::to_string_pretty(&all)?,
    )?;
    println!("report: {}", a.out.join("fleet.md").display());
    Ok(all)
}

/// What the flags ask of every mission: the controller (and the
/// checkpoints of particular fleet sizes), sharing, the fault to inject.
struct Plan {
    controller: ControllerSpec,
    mode: EvalMode,
    size_checkpoints: BTreeMap<usize, PathBuf>,
    shares: &'static [bool],
    lose: Option<(RobotId, f64)>,
    kill: Option<(RobotId, f64)>,
}

impl Plan {
    fn of(a: &FleetArgs) -> anyhow::Result<Self> {
        let lose = a
            .lose
            .as_deref()
            .map(|s| parse_robot_at("lose", s))
            .transpose()?;
        check_flags(a, lose)?;
        let mode = EvalMode::new(a.sample, !a.sample);
        let controller =
            ControllerSpec::from_flags(a.checkpoint.as_deref(), a.baseline.as_deref(), mode)?;
        let kill = a
            .kill
            .as_deref()
            .map(|s| parse_robot_at("kill", s))
            .transpose()?;
        let mut size_checkpoints = BTreeMap::new();
        for s in &a.size_checkpoints {
            let (n, dir) = s
                .split_once('=')
                .with_context(|| format!("--size-checkpoint {s:?}: expected N=DIR"))?;
            let n: usize = n
                .trim()
                .parse()
                .with_context(|| format!("--size-checkpoint {s:?}: N"))?;
            size_checkpoints.insert(n, PathBuf::from(dir));
        }
        let shares: &[bool] = match (a.no_share, a.share_only) {
            (true, _) => &[false],
            (_, true) => &[true],
            _ => &[true, false],
        };
        Ok(Self {
            controller,
            mode,
            size_checkpoints,
            shares,
            lose,
            kill,
        })
    }

    /// The controller of fleets of `n`: its `--size-checkpoint`, if any.
    fn controller_for(&self, n: usize) -> ControllerSpec {
        match (&self.controller, self.size_checkpoints.get(&n)) {
            (ControllerSpec::Learned { mode, .. }, Some(dir)) => ControllerSpec::Learned {
                checkpoint: dir.clone(),
                mode: *mode,
            },
            _ => self.controller.clone(),
        }
    }

    /// One mission: in process, or of robot processes (`--processes`).
    fn run(
        &self,
        a: &FleetArgs,
        spec: &str,
        map: &Arc<GridMap>,
        n: usize,
        share: bool,
    ) -> anyhow::Result<MissionReport> {
        if a.processes {
            let processes = ProcessOptions {
                controller: self.controller_for(n),
                speedup: a.speedup,
                recall: a.recall,
                budget: a.budget,
                time_budget: a.time_budget,
                seed: a.seed,
                sample_actions: a.sample,
                kill: self.kill,
                restart_after: a.restart_after,
                wall_limit: Duration::from_secs(1800),
            };
            return run_processes(map.clone(), spec, n, share, &processes)
                .with_context(|| format!("{n} robot processes on {}", map.name));
        }
        let cfg = MissionConfig {
            robots: n,
            share,
            recall_target: a.recall,
            budget: a.budget,
            time_budget: a.time_budget,
            seed: a.seed,
            lose: self.lose,
            ..MissionConfig::default()
        };
        run_with(map.clone(), &self.controller_for(n), &cfg)
            .with_context(|| format!("{n} robots on {}", map.name))
    }

    /// The report's first lines: what drives the robots, and to what end.
    fn heading(&self, a: &FleetArgs) -> String {
        let what = match &a.checkpoint {
            Some(c) => format!(
                "checkpoint `{}`, {} actions",
                c.display(),
                self.mode.label()
            ),
            None => format!("heuristic `{}`", self.controller.label()),
        };
        let mut report = format!(
            "# Fleet missions\n\n{what}, seed {}, recall target {:.0} %, time budget {}\n\n",
            a.seed,
            a.recall * 100.0,
            a.time_budget.map_or("none".into(), |t| format!("{t:.0} s")),
        );
        for (n, dir) in &self.size_checkpoints {
            let _ = writeln!(report, "{n} robots: checkpoint `{}`\n", dir.display());
        }
        report
    }
}

/// Every robot's trial table of `runs` (`n` robots on `map`, shared and
/// not) into the report and as CSV under `dir`, with the fleet's trial
/// maps and the dirt hot spots of the first run.
fn write_trials(
    dir: &std::path::Path,
    map: &GridMap,
    n: usize,
    runs: &[MissionReport],
    report: &mut String,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut panels: Vec<(String, Vec<(String, &Trial)>)> = Vec::new();
    for r in runs {
        let kind = if r.share { "shared" } else { "not-shared" };
        let _ = writeln!(report, "### Robot trial tables ({kind})\n");
        for p in &r.per_robot {
            let _ = writeln!(
                report,
                "Robot {}: {}\n\n{}",
                p.robot,
                p.trial.summary_line(),
                p.trial.to_markdown()
            );
            std::fs::write(
                dir.join(format!("trial-{kind}-robot{}.csv", p.robot)),
                p.trial.to_csv(),
            )?;
        }
        panels.push((
            format!("{n} robots, {}", kind.replace('-', " ")),
            r.per_robot
                .iter()
                .map(|p| (format!("robot {}", p.robot), &p.trial))
                .collect(),
        ));
    }
    let panel_refs: Vec<(Vec<(&str, &Trial)>, &str)> = panels
        .iter()
        .map(|(t, v)| {
            (
                v.iter().map(|(n, t)| (n.as_str(), *t)).collect(),
                t.as_str(),
            )
        })
        .collect();
    let panel_args: Vec<(&str, &[(&str, &Trial)])> =
        panel_refs.iter().map(|(v, t)| (*t, v.as_slice())).collect();
    plots::trial_maps(&dir.join("fleet.png"), map, &panel_args)?;
    // Dirt hot spots from every sample of the (first) run.
    let points = scored_points(runs[0].per_robot.iter().map(|p| &p.trial));
    plots::hotspots(
        &dir.join("hotspots.png"),
        &format!("Dirt hot spots, {n} robots on {}", map.name),
        map,
        &points,
        map.cell_size as f64,
    )?;
    Ok(())
}

/// `scaling.png`: the mean time to 90 % recall against the fleet size,
/// shared and not.
fn scaling_plot(a: &FleetArgs, all: &[MissionReport], shares: &[bool]) -> anyhow::Result<()> {
    let series: Vec<plots::Series> = [true, false]
        .into_iter()
        .filter(|s| shares.contains(s))
        .map(|share| {
            let pts = a
                .robots
                .iter()
                .filter_map(|&n| mean_time_to_90(all, n, share).map(|t| (n as f64, t)))
                .collect();
            plots::Series {
                name: if share { "shared" } else { "not shared" }.to_string(),
                points: pts,
                band: None,
            }
        })
        .collect();
    plots::line_chart(
        &a.out.join("scaling.png"),
        "Time to 90 % recall against fleet size",
        "robots",
        "seconds",
        &series,
    )
}

fn time_to_90_stats(all: &[MissionReport], n: usize, share: bool) -> (Option<f64>, usize, usize) {
    let runs: Vec<&MissionReport> = all
        .iter()
        .filter(|r| r.robots == n && r.share == share)
        .collect();
    let t: Vec<f64> = runs.iter().filter_map(|r| r.time_to_90).collect();
    let mean = (!t.is_empty()).then(|| t.iter().sum::<f64>() / t.len() as f64);
    (mean, t.len(), runs.len())
}

fn mean_time_to_90(all: &[MissionReport], n: usize, share: bool) -> Option<f64> {
    time_to_90_stats(all, n, share).0
}

/// `metric` (e.g. the time to 90 % recall) of `n` robots over that of one
/// robot, map by map (shared runs, maps where both have it): median, min,
/// max and how many maps. A ratio of means over different map sets would
/// flatter whichever fleet skipped the hard maps.
fn per_map_ratio(
    all: &[MissionReport],
    n: usize,
    metric: impl Fn(&MissionReport) -> Option<f64>,
) -> Option<(f64, f64, f64, usize)> {
    let alone = |map: &str| {
        all.iter()
            .find(|r| r.robots == 1 && r.share && r.map == map)
            .and_then(&metric)
    };
    crate::report::stats::ratio_spread(
        all.iter()
            .filter(|r| r.robots == n && r.share)
            .filter_map(|r| match (metric(r), alone(&r.map)) {
                (Some(t), Some(b)) if b > 0.0 => Some(t / b),
                _ => None,
            })
            .collect(),
    )
}

fn ratio_text(r: Option<(f64, f64, f64, usize)>) -> String {
    r.map_or("-".into(), |(median, lo, hi, k)| {
        format!("{median:.2}x (median; {lo:.2}-{hi:.2}, {k} maps)")
    })
}

fn scaling_table(all: &[MissionReport], sizes: &[usize]) -> String {
    let mut s = String::from(
        "| robots | time to 90 % (shared; maps reaching it) | vs 1 robot, map by map | robot time driving, vs 1 robot | duplicates (shared) | duplicates (not shared) | time to 90 % (not shared) |\n|---|---|---|---|---|---|---|\n",
    );
    for &n in sizes {
        let (t, reached, runs) = time_to_90_stats(all, n, true);
        let dups = |share: bool| -> String {
            let v: Vec<usize> = all
                .iter()
                .filter(|r| r.robots == n && r.share == share)
                .map(|r| r.duplicates)
                .collect();
            if v.is_empty() {
                "-".into()
            } else {
                format!("{:.1}", v.iter().sum::<usize>() as f64 / v.len() as f64)
            }
        };
        let ratio = ratio_text(per_map_ratio(all, n, |r| r.time_to_90));
        // Every robot's driving to the mission's end (the recall target,
        // unless a budget came first): where a fleet's extra time goes.
        let driving = ratio_text(per_map_ratio(all, n, |r| Some(r.time_split().driving)));
        // "-" where that run was not asked for (`--no-share`, `--share-only`).
        let shared = if runs == 0 {
            "-".into()
        } else {
            format!("{} ({reached}/{runs})", opt_s(t))
        };
        let not_shared = match time_to_90_stats(all, n, false) {
            (_, _, 0) => "-".into(),
            (t, _, _) => opt_s(t),
        };
        let _ = writeln!(
            s,
            "| {n} | {shared} | {ratio} | {driving} | {} | {} | {not_shared} |",
            dups(true),
            dups(false),
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fleet::mission::RobotReport;

    fn report(map: &str, robots: usize, t90: Option<f64>) -> MissionReport {
        MissionReport {
            map: map.into(),
            controller: "coverage".into(),
            robots,
            share: true,
            budget: Some(10),
            time_budget: None,
            samples_per_find: None,
            sample_times: Vec::new(),
            sample_cells: Vec::new(),
            dirty_cells: 1,
            recall_curve: Vec::new(),
            recall: 1.0,
            samples: 0,
            duplicates: 0,
            type_i: 0,
            type_ii: 0,
            collisions: 0,
            time_to_50: None,
            time_to_90: t90,
            end_time: 0.0,
            end_reason: String::new(),
            messages_sent: 0,
            bytes_sent: 0,
            per_robot: Vec::new(),
            lost: Vec::new(),
        }
    }

    #[test]
    fn the_scaling_ratio_is_taken_map_by_map_where_both_reached_it() {
        let all = vec![
            report("a", 1, Some(100.0)),
            report("a", 4, Some(20.0)),
            report("b", 1, Some(400.0)),
            report("b", 4, Some(40.0)),
            report("c", 1, None), // one robot never got there: left out
            report("c", 4, Some(1.0)),
            report("d", 1, Some(50.0)),
            report("d", 4, Some(15.0)),
        ];
        let (median, lo, hi, k) = per_map_ratio(&all, 4, |r| r.time_to_90).unwrap();
        assert_eq!(k, 3);
        assert!((lo - 0.1).abs() < 1e-12 && (hi - 0.3).abs() < 1e-12);
        assert!((median - 0.2).abs() < 1e-12);
        assert!(per_map_ratio(&all, 8, |r| r.time_to_90).is_none());
    }

    #[test]
    fn robot_time_splits_into_driving_sampling_and_the_rest() {
        let map = GridMap::parse("row", "#####\n#S..#\n#####\n").unwrap();
        let robot = |id: RobotId, path: f64, samples: usize, end: f64| {
            let mut trial = Trial::new(&map, &auditrl_env::EnvConfig::default());
            trial.path_length_m = path;
            trial.samples = samples;
            RobotReport {
                robot: id,
                trial,
                steps: 0,
                vetoed_samples: 0,
                heard_samples: 0,
                end_time: end,
                lost_at: None,
                messages_sent: 0,
                bytes_sent: 0,
                payloads_dropped: 0,
            }
        };
        // 0.25 m/s and 5 s a sample: 2 m and 3 samples are 8 s + 15 s.
        let mut r = report("row", 2, None);
        r.per_robot = vec![robot(0, 2.0, 3, 30.0), robot(1, 1.0, 1, 9.0)];
        let t = r.per_robot[0].time_split();
        assert_eq!((t.driving, t.sampling, t.other), (8.0, 15.0, 7.0));
        let t = r.time_split();
        assert_eq!((t.driving, t.sampling, t.other), (12.0, 20.0, 7.0));
    }
}
