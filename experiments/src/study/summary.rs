//! The study's write-up: `summary.md` (rliable statistics over seeds x
//! maps: IQM with 95 % stratified bootstrap intervals, probability of
//! improvement of every controller against every other, IQM ratios of each
//! learned configuration to each heuristic, one robot's recall and those
//! probabilities by map family, times to 50 % and 90 % recall, learned
//! fleets against heuristic fleets, per-map scaling ratios, and each
//! layout's ratios across draws of its dirt where the maps have them) and
//! recall-over-time plots with bands.

use std::fmt::Write as _;
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{MissionRecord, StudyPlan};
use crate::report::plots::{self, Series};
use crate::report::stats::{self, Estimate};

/// Bootstrap resamples per interval.
const REPS: usize = 2000;

/// The missions of one (controller, fleet size, sharing) cell.
struct Cell<'a> {
    records: Vec<&'a MissionRecord>,
}

impl<'a> Cell<'a> {
    fn of(all: &'a [MissionRecord], controller: &str, robots: usize, share: bool) -> Self {
        Self {
            records: all
                .iter()
                .filter(|r| {
                    r.key.controller == controller && r.key.robots == robots && r.key.share == share
                })
                .collect(),
        }
    }

    /// A seeds x maps matrix of `f` (NaN where a mission is missing).
    fn matrix(&self, plan: &StudyPlan, f: impl Fn(&MissionRecord) -> f64) -> Vec<Vec<f64>> {
        let mut m = vec![vec![f64::NAN; plan.maps.len()]; plan.seeds];
        for r in &self.records {
            m[r.key.seed][r.key.map] = f(r);
        }
        m
    }

    /// Recall at the budget, seeds x maps.
    fn recall(&self, plan: &StudyPlan) -> Vec<Vec<f64>> {
        self.matrix(plan, |r| r.recall_at(plan.budget * r.t_cov))
    }

    /// Per map, every seed's time to `level` of the dirt (None: not
    /// reached).
    fn runs_by_map(&self, plan: &StudyPlan, level: Recall) -> Vec<Vec<Option<f64>>> {
        self.by_map(plan, |r| level.time(r))
    }

    /// Per map, every seed's `f`.
    fn by_map(
        &self,
        plan: &StudyPlan,
        f: impl Fn(&MissionRecord) -> Option<f64>,
    ) -> Vec<Vec<Option<f64>>> {
        (0..plan.maps.len())
            .map(|m| {
                let on_map = self.records.iter().filter(|r| r.key.map == m);
                on_map.map(|r| f(r)).collect()
            })
            .collect()
    }

    /// Per map, the median over seeds of the samples taken by the time 90 %
    /// of the dirt was found (None: fewer than half the seeds reached it).
    fn samples_to_90(&self, plan: &StudyPlan) -> Vec<Option<f64>> {
        let samples = |r: &MissionRecord| Some(r.samples_at(r.time_to_90?).0 as f64);
        self.by_map(plan, samples)
            .iter()
            .map(|runs| median_reached(runs))
            .collect()
    }
}

/// The two shares of the dirt whose times the summary reports: 50 % (how
/// soon a fleet finds the first half, where choosing where to sample shows)
/// and 90 % (how soon the audit is nearly done).
#[derive(Clone, Copy)]
enum Recall {
    Half,
    Ninety,
}

impl Recall {
    fn time(self, r: &MissionRecord) -> Option<f64> {
        match self {
            Recall::Half => r.time_to_50,
            Recall::Ninety => r.time_to_90,
        }
    }

    fn label(self) -> &'static str {
        match self {
            Recall::Half => "50 %",
            Recall::Ninety => "90 %",
        }
    }
}

/// "median s (reached/of)", or "not reached (0/of)".
fn median_time_text(times: &[f64], of: usize) -> String {
    if times.is_empty() {
        format!("not reached (0/{of})")
    } else {
        format!("{:.0} s ({}/{of})", stats::median(times), times.len())
    }
}

/// The median over seeds of the time to a share of the dirt of the seeds
/// that reached it; None where fewer than half of them did.
fn median_reached(runs: &[Option<f64>]) -> Option<f64> {
    let reached: Vec<f64> = runs.iter().flatten().copied().collect();
    (!runs.is_empty() && 2 * reached.len() >= runs.len()).then(|| stats::median(&reached))
}

fn est(e: Estimate, scale: f64, digits: usize) -> String {
    if e.value.is_nan() {
        return "-".into();
    }
    format!(
        "{:.d$} [{:.d$}, {:.d$}]",
        e.value * scale,
        e.lo * scale,
        e.hi * scale,
        d = digits
    )
}

/// A ratio taken map by map where both sides exist: "median x (min-max,
/// maps)".
fn spread_text(maps: &[MapScaling], ratio: impl Fn(&MapScaling) -> Option<f64>) -> String {
    ratios_text(maps.iter().filter_map(ratio).collect())
}

/// Ratios taken map by map: "median x (min-max, maps)".
fn ratios_text(ratios: Vec<f64>) -> String {
    stats::ratio_spread(ratios).map_or("-".into(), |(m, lo, hi, k)| {
        format!("{m:.2}x ({lo:.2}-{hi:.2}, {k} maps)")
    })
}

/// A fleet's ratio to the same controller alone, map by map: "median x
/// [95 % CI] (min-max, maps)". The interval is a stratified bootstrap as
/// rliable's: each resample draws every map's seeds again, on both sides,
/// and takes the median over maps of the ratios of their medians.
fn vs_alone_text(maps: &[MapScaling], rng: &mut ChaCha8Rng) -> String {
    let ratios = maps.iter().filter_map(MapScaling::vs_alone).collect();
    let Some((median, min, max, k)) = stats::ratio_spread(ratios) else {
        return "-".into();
    };
    let (mut buf, mut ratios) = (Vec::new(), Vec::with_capacity(maps.len()));
    let mut medians: Vec<f64> = (0..REPS)
        .filter_map(|_| {
            ratios.clear();
            for [fleet, alone] in maps.iter().map(|m| &m.runs) {
                let fleet = resampled_median(fleet, rng, &mut buf);
                let alone = resampled_median(alone, rng, &mut buf).filter(|&a| a > 0.0);
                if let (Some(f), Some(a)) = (fleet, alone) {
                    ratios.push(f / a);
                }
            }
            (!ratios.is_empty()).then(|| stats::median(&ratios))
        })
        .collect();
    let (lo, hi) = stats::percentile_interval(&mut medians);
    format!("{median:.3}x [{lo:.3}, {hi:.3}] ({min:.2}-{max:.2}, {k} maps)")
}

/// [`median_reached`] of `runs` drawn again with replacement.
fn resampled_median(
    runs: &[Option<f64>],
    rng: &mut ChaCha8Rng,
    buf: &mut Vec<Option<f64>>,
) -> Option<f64> {
    buf.clear();
    buf.extend((0..runs.len()).map(|_| runs[rng.random_range(0..runs.len())]));
    median_reached(buf)
}

/// IQM(x) / IQM(y) with a 95 % interval, both sides resampled per map.
fn iqm_ratio(x: &[Vec<f64>], y: &[Vec<f64>], rng: &mut ChaCha8Rng) -> Estimate {
    let flat = |m: &[Vec<f64>]| m.iter().flatten().copied().collect::<Vec<_>>();
    let value = stats::iqm(&flat(x)) / stats::iqm(&flat(y));
    let both: Vec<Vec<f64>> = x.iter().chain(y).cloned().collect();
    let n = x.len();
    // Resample the rows of x and of y apart (each is its own runs).
    let mut ratios: Vec<f64> = (0..REPS)
        .map(|_| {
            let a = stats::resample_rows(&both[..n], rng);
            let b = stats::resample_rows(&both[n..], rng);
            stats::iqm(&a) / stats::iqm(&b)
        })
        .filter(|v| v.is_finite())
        .collect();
    let (lo, hi) = stats::percentile_interval(&mut ratios);
    Estimate { value, lo, hi }
}

/// Writes `summary.md` and the plots into `out`; returns the summary.
pub fn write(out: &Path, plan: &StudyPlan, all: &[MissionRecord]) -> anyhow::Result<String> {
    let mut rng = ChaCha8Rng::seed_from_u64(plan.seed ^ 0x57ad);
    let mut s = header(plan, all);
    one_robot(&mut s, plan, all, &mut rng);
    by_family(&mut s, plan, all);
    sample_kinds(&mut s, plan, all);
    let scalings = Scalings::of(plan, all);
    fleets(&mut s, plan, all, &scalings, &mut rng);
    learned_fleets(&mut s, plan, all, &scalings);
    fleets_by_family(&mut s, plan, &scalings);
    dirt_draws(&mut s, plan, all, &scalings);
    per_map(&mut s, plan, &scalings);
    auditrl_agents::checkpoint::write_atomic(
        &out.join("per-map.csv"),
        per_map_csv(plan, &scalings).as_bytes(),
    )?;
    for &n in &plan.robots {
        let file = format!("recall-{n}-robots.png");
        recall_plot(&out.join(&file), plan, all, n)?;
        let _ = writeln!(s, "![recall over time, {n} robots]({file})\n");
    }
    auditrl_agents::checkpoint::write_atomic(&out.join("summary.md"), s.as_bytes())?;
    Ok(s)
}

fn header(plan: &StudyPlan, all: &[MissionRecord]) -> String {
    let mut s = String::from("# Audit study\n\n");
    let _ = writeln!(
        s,
        "Maps `{}` ({} maps), {} seeds per controller, robots {:?}, budget {:.3} x T_cov, \
         missions to {:.2} x T_cov; learned controllers {}; plan hash `{}`; {} missions; code `{}`.\n",
        plan.maps_spec,
        plan.maps.len(),
        plan.seeds,
        plan.robots,
        plan.budget,
        plan.horizon,
        if plan.sample {
            "sample pi(a|s)"
        } else {
            "act greedily with the loop guard"
        },
        plan.hash(),
        all.len(),
        plan.code
    );
    if plan.code != crate::CODE {
        let _ = writeln!(s, "This summary was written by code `{}`.\n", crate::CODE);
    }
    s.push_str(
        "T_cov is the mission time one coverage robot needs to sample every free cell of \
         the map (0.25 m/s, 5 s per sample). Intervals are 95 % stratified bootstrap \
         intervals over seeds x maps (rliable).\n\n",
    );
    for (name, dirs) in &plan.learned {
        let _ = writeln!(
            s,
            "- learned `{name}`: {}",
            dirs.iter()
                .map(|d| format!("`{}`", d.display()))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    s.push('\n');
    s
}

fn one_robot(s: &mut String, plan: &StudyPlan, all: &[MissionRecord], rng: &mut ChaCha8Rng) {
    let _ = writeln!(
        s,
        "## One robot: recall at the budget ({:.3} x T_cov)\n\n\
         | controller | recall, IQM [95 % CI] | mean | samples per dirty cell found | samples per minute | Type-I errors per mission | time to 50 % recall, median (missions reaching it) | time to 90 % recall, median (missions reaching it) |\n|---|---|---|---|---|---|---|---|",
        plan.budget
    );
    let names = plan.controllers();
    let cells: Vec<Cell> = names.iter().map(|c| Cell::of(all, c, 1, true)).collect();
    let mats: Vec<Vec<Vec<f64>>> = cells.iter().map(|cell| cell.recall(plan)).collect();
    for ((c, cell), m) in names.iter().zip(&cells).zip(&mats) {
        one_robot_row(s, plan, c, cell, m, rng);
    }
    s.push('\n');
    learned_vs_heuristics(s, plan, all, rng);
    improvement_matrix(s, &names, &mats);
    hindsight(s, &plan.heuristics, &names, &mats);
}

/// One controller's row of the one-robot table: recall (`m`, its seeds x
/// maps matrix), and what the missions spent on it by the budget.
fn one_robot_row(
    s: &mut String,
    plan: &StudyPlan,
    c: &str,
    cell: &Cell,
    m: &[Vec<f64>],
    rng: &mut ChaCha8Rng,
) {
    let flat: Vec<f64> = m.iter().flatten().copied().collect();
    let (mut samples, mut clean, mut finds, mut seconds) = (0usize, 0usize, 0f64, 0f64);
    for r in &cell.records {
        let budget = plan.budget * r.t_cov;
        let (n, cl) = r.samples_at(budget);
        samples += n;
        clean += cl;
        finds += r.recall_at(budget) * r.dirty_cells as f64;
        seconds += budget;
    }
    let missions = cell.records.len();
    let times = |level: Recall| {
        let t: Vec<f64> = cell.records.iter().filter_map(|r| level.time(r)).collect();
        median_time_text(&t, missions)
    };
    let _ = writeln!(
        s,
        "| {c} | {} | {:.1} % | {} | {:.2} | {:.1} | {} | {} |",
        est(stats::bootstrap(m, stats::iqm, REPS, rng), 100.0, 1),
        100.0 * stats::mean(&flat),
        if finds > 0.0 {
            format!("{:.2}", samples as f64 / finds)
        } else {
            "-".into()
        },
        60.0 * samples as f64 / seconds.max(1.0),
        clean as f64 / missions.max(1) as f64,
        times(Recall::Half),
        times(Recall::Ninety),
    );
}

/// P(row > column) for every pair of controllers, one robot.
fn improvement_matrix(s: &mut String, names: &[String], mats: &[Vec<Vec<f64>>]) {
    s.push_str(
        "### Probability of improvement, P(row > column), one robot, recall at the budget\n\n| |",
    );
    for c in names {
        let _ = write!(s, " {c} |");
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(names.len()));
    s.push('\n');
    for (i, c) in names.iter().enumerate() {
        let _ = write!(s, "| {c} |");
        for j in 0..names.len() {
            if i == j {
                s.push_str(" - |");
            } else {
                let p = stats::probability_of_improvement(&mats[i], &mats[j]);
                let _ = write!(s, " {p:.2} |");
            }
        }
        s.push('\n');
    }
    s.push('\n');
}

/// Each learned configuration against each heuristic, one robot: the IQM
/// ratio with its interval, P(learned > heuristic) and the wins, ties and
/// losses of its pairs.
fn learned_vs_heuristics(
    s: &mut String,
    plan: &StudyPlan,
    all: &[MissionRecord],
    rng: &mut ChaCha8Rng,
) {
    if plan.learned.is_empty() || plan.heuristics.is_empty() {
        return;
    }
    s.push_str(
        "### Learned against each heuristic (one robot, recall at the budget)\n\n\
         | learned | heuristic | IQM ratio [95 % CI] | P(learned > heuristic) [95 % CI] | wins / ties / losses |\n|---|---|---|---|---|\n",
    );
    for (l, _) in &plan.learned {
        let x = Cell::of(all, l, 1, true).recall(plan);
        for h in &plan.heuristics {
            let y = Cell::of(all, h, 1, true).recall(plan);
            let o = stats::outcomes(&x, &y);
            let _ = writeln!(
                s,
                "| {l} | {h} | {} | {} | {:.2} / {:.2} / {:.2} |",
                est(iqm_ratio(&x, &y, rng), 1.0, 2),
                est(
                    stats::probability_of_improvement_ci(&x, &y, REPS, rng),
                    1.0,
                    2
                ),
                o.wins,
                o.ties,
                o.losses
            );
        }
    }
    s.push('\n');
}

/// How high a probability of improvement over each heuristic goes when,
/// on every mission (seed, map), the best of all the other controllers is
/// picked after the fact: a ceiling for what choosing among them could
/// reach, so a target such as P >= 0.9 can be read against it.
fn hindsight(s: &mut String, heuristics: &[String], names: &[String], mats: &[Vec<Vec<f64>>]) {
    if names.len() < 3 || heuristics.is_empty() {
        return;
    }
    s.push_str(
        "### In hindsight: P(the best of all other controllers, mission by mission > heuristic)\n\n\
         | heuristic | P(best of the others > heuristic) | P(best of the other heuristics > heuristic) |\n|---|---|---|\n",
    );
    let best_of = |keep: &dyn Fn(usize) -> bool| -> Option<Vec<Vec<f64>>> {
        let mut picked = mats.iter().enumerate().filter(|(i, _)| keep(*i));
        let mut best = picked.next()?.1.clone();
        for (_, m) in picked {
            for (b, row) in best.iter_mut().zip(m) {
                for (x, &y) in b.iter_mut().zip(row) {
                    *x = x.max(y);
                }
            }
        }
        Some(best)
    };
    let p_text = |best: Option<Vec<Vec<f64>>>, y: &[Vec<f64>]| {
        best.map_or("-".into(), |b| {
            format!("{:.2}", stats::probability_of_improvement(&b, y))
        })
    };
    let is_heuristic = |i: usize| heuristics.contains(&names[i]);
    for h in heuristics {
        let Some(j) = names.iter().position(|c| c == h) else {
            continue;
        };
        let all = p_text(best_of(&|i| i != j), &mats[j]);
        let rules = p_text(best_of(&|i| i != j && is_heuristic(i)), &mats[j]);
        let _ = writeln!(s, "| {h} | {all} | {rules} |");
    }
    s.push('\n');
}

/// A map's family: its spec without the seeds (the seeds of one generator
/// spec, or of one map file's dirt, are draws of one task).
fn family(map: &str) -> String {
    without(map, &["seed=", "dirt-seed="])
}

/// `map`'s spec without its parts that start with any of `prefixes`.
fn without(map: &str, prefixes: &[&str]) -> String {
    map.split(':')
        .filter(|part| !prefixes.iter().any(|p| part.starts_with(p)))
        .collect::<Vec<_>>()
        .join(":")
}

/// The columns (maps) of a seeds x maps matrix that `keep` holds.
fn columns(m: &[Vec<f64>], keep: &[usize]) -> Vec<Vec<f64>> {
    m.iter()
        .map(|row| keep.iter().map(|&j| row[j]).collect())
        .collect()
}

/// One robot's recall at the budget by map family: where a learned policy
/// leads and where a sweep is as good (over all maps, a family where no
/// rule can know where dirt is caps every P(learned > heuristic)).
/// The plan's maps by family, in the order the families first appear.
fn families(plan: &StudyPlan) -> Vec<(String, Vec<usize>)> {
    groups(&plan.maps, (0..plan.maps.len()).collect(), family)
}

/// The maps of `of` (indices into `maps`) grouped by `key`, in order of
/// first appearance.
fn groups(maps: &[String], of: Vec<usize>, key: fn(&str) -> String) -> Vec<(String, Vec<usize>)> {
    let mut groups: Vec<(String, Vec<usize>)> = Vec::new();
    for j in of {
        let k = key(&maps[j]);
        match groups.iter_mut().find(|(g, _)| *g == k) {
            Some((_, maps)) => maps.push(j),
            None => groups.push((k, vec![j])),
        }
    }
    groups
}

/// A map's layout: its spec without the dirt's own seed (`dirt-seed=`).
fn layout(map: &str) -> String {
    without(map, &["dirt-seed="])
}

fn by_family(s: &mut String, plan: &StudyPlan, all: &[MissionRecord]) {
    let names = plan.controllers();
    let families = families(plan);
    let mats: Vec<Vec<Vec<f64>>> = names
        .iter()
        .map(|c| Cell::of(all, c, 1, true).recall(plan))
        .collect();
    let pairs: Vec<(usize, usize)> = (0..plan.learned.len())
        .flat_map(|l| (plan.learned.len()..names.len()).map(move |h| (l, h)))
        .collect();
    s.push_str("### By map family (one robot, mean recall at the budget, %)\n\n| family | maps |");
    for c in &names {
        let _ = write!(s, " {c} |");
    }
    for &(l, h) in &pairs {
        let _ = write!(s, " P({} > {}) |", names[l], names[h]);
    }
    s.push_str("\n|---|---|");
    s.push_str(&"---|".repeat(names.len() + pairs.len()));
    s.push('\n');
    for (f, maps) in &families {
        let sub: Vec<Vec<Vec<f64>>> = mats.iter().map(|m| columns(m, maps)).collect();
        let _ = write!(s, "| {f} | {} |", maps.len());
        for m in &sub {
            let flat: Vec<f64> = m.iter().flatten().copied().collect();
            match stats::mean(&flat) {
                m if m.is_nan() => s.push_str(" - |"),
                m => {
                    let _ = write!(s, " {:.0} |", 100.0 * m);
                }
            }
        }
        for &(l, h) in &pairs {
            let p = stats::probability_of_improvement(&sub[l], &sub[h]);
            let _ = write!(s, " {p:.2} |");
        }
        s.push('\n');
    }
    s.push('\n');
}

/// Where one robot's samples went by the budget, by map family: the
/// shares on open floor, by a wall and in corners (the cells the target
/// rules tell apart), so a learned policy reads beside the rule it acts
/// most like (a sweep takes every kind as it comes; `corner` corners
/// first). Records without the kinds (before session 40) are left out,
/// and a study of none of them has no such table.
fn sample_kinds(s: &mut String, plan: &StudyPlan, all: &[MissionRecord]) {
    if all.iter().all(|r| r.sample_kinds.is_empty()) {
        return;
    }
    let names = plan.controllers();
    s.push_str(
        "### Where the samples went (one robot, by the budget: % on open floor / by a wall / in corners)\n\n| family |",
    );
    for c in &names {
        let _ = write!(s, " {c} |");
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(names.len()));
    s.push('\n');
    let cells: Vec<Cell> = names.iter().map(|c| Cell::of(all, c, 1, true)).collect();
    for (f, maps) in &families(plan) {
        let _ = write!(s, "| {f} |");
        for cell in &cells {
            let mut n = [0usize; 3];
            for r in &cell.records {
                if maps.contains(&r.key.map) {
                    let k = r.kinds_at(plan.budget * r.t_cov);
                    (0..3).for_each(|i| n[i] += k[i]);
                }
            }
            let total = n.iter().sum::<usize>();
            if total == 0 {
                s.push_str(" - |");
                continue;
            }
            let pc = |i: usize| 100.0 * n[i] as f64 / total as f64;
            let _ = write!(s, " {:.0} / {:.0} / {:.0} |", pc(0), pc(1), pc(2));
        }
        s.push('\n');
    }
    s.push('\n');
}

fn fleets(
    s: &mut String,
    plan: &StudyPlan,
    all: &[MissionRecord],
    scalings: &Scalings,
    rng: &mut ChaCha8Rng,
) {
    let sizes: Vec<usize> = plan.robots.iter().copied().filter(|&n| n > 1).collect();
    if sizes.is_empty() {
        return;
    }
    // Its own stream, so the recall intervals are those the summary had
    // before the ratios had intervals.
    let mut ratio_rng = ChaCha8Rng::seed_from_u64(plan.seed ^ 0x5ca1e);
    s.push_str(
        "## Fleets\n\nTimes to 50 % and 90 % recall are the median over seeds on each map, then over the \
         maps that reached them. Time to 90 % recall is compared map by map (the median over seeds on each map, \
         maps where both reached it), not as a ratio of means over different map sets; against the \
         same controller alone, the median over maps with its 95 % stratified bootstrap interval \
         (every map's seeds drawn again, on both sides), then the smallest and largest ratio.\n\n\
         | robots | controller | sharing | recall at the budget, IQM [95 % CI] | time to 50 %, median over maps (maps reaching it) | time to 90 %, median over maps (maps reaching it) | against the same controller alone, median [95 % CI] (min-max, maps) | against the coverage fleet of the same size | duplicate samples per mission |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for &n in &sizes {
        for c in plan.controllers() {
            for share in [true, false] {
                let Some(maps) = scalings.get(&c, n, share) else {
                    continue;
                };
                let cell = Cell::of(all, &c, n, share);
                let reached = |level: Recall| {
                    let t: Vec<f64> = maps.iter().filter_map(|m| m.time(level)).collect();
                    if t.is_empty() {
                        "not reached".to_string()
                    } else {
                        median_time_text(&t, plan.maps.len())
                    }
                };
                let vs_coverage = if plan.heuristics.iter().any(|h| h == "coverage") {
                    spread_text(maps, MapScaling::vs_coverage)
                } else {
                    "-".into()
                };
                let dups = cell.records.iter().map(|r| r.duplicates).sum::<usize>() as f64
                    / cell.records.len() as f64;
                let _ = writeln!(
                    s,
                    "| {n} | {c} | {} | {} | {} | {} | {} | {vs_coverage} | {dups:.1} |",
                    if share { "over Zenoh" } else { "none" },
                    est(
                        stats::bootstrap(&cell.recall(plan), stats::iqm, REPS, rng),
                        100.0,
                        1
                    ),
                    reached(Recall::Half),
                    reached(Recall::Ninety),
                    vs_alone_text(maps, &mut ratio_rng),
                );
            }
        }
    }
    s.push('\n');
}

/// Each learned fleet against each heuristic fleet of its size, both
/// sharing, on the same missions, by the time to 90 % recall and then to
/// 50 %: P(the learned fleet sooner) over seeds x maps (a fleet that never
/// gets there is the slower; two that never do tie), and the ratio of
/// their times map by map. The fleet table's medians over maps say which
/// is faster on the median map; this says how often.
fn learned_fleets(s: &mut String, plan: &StudyPlan, all: &[MissionRecord], scalings: &Scalings) {
    let sizes: Vec<usize> = plan.robots.iter().copied().filter(|&n| n > 1).collect();
    if sizes.is_empty() || plan.learned.is_empty() || plan.heuristics.is_empty() {
        return;
    }
    // Each table its own stream, so the figures above do not move with
    // them, nor the 90 % table with the 50 % one after it.
    for (level, stream) in [(Recall::Ninety, 0xf1ee7), (Recall::Half, 0xf1ee5)] {
        let mut rng = ChaCha8Rng::seed_from_u64(plan.seed ^ stream);
        let _ = write!(
            s,
            "### Learned fleets against each heuristic fleet (sharing, time to {} recall)\n\n\
             | robots | learned | heuristic | P(learned sooner) [95 % CI] | wins / ties / losses | learned's time against the heuristic's, median (min-max, maps) |\n|---|---|---|---|---|---|\n",
            level.label()
        );
        // Sooner is better; never is the slowest.
        let speed = |r: &MissionRecord| -level.time(r).unwrap_or(f64::INFINITY);
        for &n in &sizes {
            // Each heuristic fleet's speeds once per size, for every learned one.
            let ys: Vec<_> = plan
                .heuristics
                .iter()
                .map(|h| Cell::of(all, h, n, true).matrix(plan, speed))
                .collect();
            for (l, _) in &plan.learned {
                let x = Cell::of(all, l, n, true).matrix(plan, speed);
                for (h, y) in plan.heuristics.iter().zip(&ys) {
                    learned_fleet_row(s, scalings, (l, h, n), level, [&x, y], &mut rng);
                }
            }
        }
        s.push('\n');
    }
}

/// One row of [`learned_fleets`]: learned `l` against heuristic `h` in
/// fleets of `n`, by the time to `level` of the dirt; `x` and `y` are
/// their speeds (seeds x maps).
fn learned_fleet_row(
    s: &mut String,
    scalings: &Scalings,
    (l, h, n): (&str, &str, usize),
    level: Recall,
    [x, y]: [&[Vec<f64>]; 2],
    rng: &mut ChaCha8Rng,
) {
    let o = stats::outcomes(x, y);
    let p = stats::probability_of_improvement_ci(x, y, REPS, rng);
    let ratio = match (scalings.get(l, n, true), scalings.get(h, n, true)) {
        (Some(a), Some(b)) => ratios_text(
            (a.iter().zip(b))
                .filter_map(|(a, b)| Some(a.time(level)? / b.time(level).filter(|&t| t > 0.0)?))
                .collect(),
        ),
        _ => "-".into(),
    };
    let _ = writeln!(
        s,
        "| {n} | {l} | {h} | {} | {:.2} / {:.2} / {:.2} | {ratio} |",
        est(p, 1.0, 2),
        o.wins,
        o.ties,
        o.losses
    );
}

/// Each fleet size's time to 90 % recall by map family, sharing: the
/// median over the family's maps of each map's median over seeds, and how
/// many of its maps got there (where not all did). Where a lone robot's
/// lead by the budget does not carry into a fleet shows here.
fn fleets_by_family(s: &mut String, plan: &StudyPlan, scalings: &Scalings) {
    let names = plan.controllers();
    let families = families(plan);
    for &n in plan.robots.iter().filter(|&&n| n > 1) {
        let _ = write!(
            s,
            "### By map family, {n} robots sharing: time to 90 % recall, median over maps (s)\n\n| family | maps |"
        );
        for c in &names {
            let _ = write!(s, " {c} |");
        }
        let _ = write!(s, "\n|---|---|{}\n", "---|".repeat(names.len()));
        for (f, maps) in &families {
            let _ = write!(s, "| {f} | {} |", maps.len());
            for c in &names {
                let Some(per_map) = scalings.get(c, n, true) else {
                    s.push_str(" - |");
                    continue;
                };
                let reached: Vec<f64> = maps.iter().filter_map(|&m| per_map[m].t90).collect();
                match reached.len() {
                    0 => s.push_str(" - |"),
                    k if k == maps.len() => {
                        let _ = write!(s, " {:.0} |", stats::median(&reached));
                    }
                    k => {
                        let _ = write!(s, " {:.0} ({k}) |", stats::median(&reached));
                    }
                }
            }
            s.push('\n');
        }
        s.push('\n');
    }
}

/// Each family's layouts, each the indices of its maps (its draws of
/// dirt); none unless some layout has two draws or more.
fn layouts_by_family(plan: &StudyPlan) -> Option<Vec<(String, Vec<Vec<usize>>)>> {
    let families: Vec<(String, Vec<Vec<usize>>)> = (families(plan).into_iter())
        .map(|(f, maps)| {
            (
                f,
                groups(&plan.maps, maps, layout)
                    .into_iter()
                    .map(|(_, m)| m)
                    .collect(),
            )
        })
        .collect();
    let drawn = families
        .iter()
        .flat_map(|(_, l)| l)
        .any(|draws| draws.len() > 1);
    drawn.then_some(families)
}

/// How far one layout's scaling ratio moves with the draw of its dirt
/// alone, for plans whose maps repeat a layout under `dirt-seed=` draws: a
/// split that does not know the dirt meets a per-map target on every map
/// only where it meets it in every draw. The mark, 1.2/n, is the
/// benchmark's 0.30x for four robots; where the fleet needs 1.2x one
/// robot's samples, even robots that never walked more than one would miss
/// it.
fn dirt_draws(s: &mut String, plan: &StudyPlan, all: &[MissionRecord], scalings: &Scalings) {
    let Some(families) = layouts_by_family(plan) else {
        return;
    };
    for &n in plan.robots.iter().filter(|&&n| n > 1) {
        let mark = 1.2 / n as f64;
        let _ = write!(
            s,
            "### Per layout across the draws of its dirt, {n} robots sharing: time to 90 % recall against the same controller alone\n\n\
             Each layout's maps differ only in their dirt (`dirt-seed=`): how far a split that does not know the dirt moves with it alone. The mark: {mark:.2}x (1.2 times 1/{n}).\n\n\
             | controller | family | layouts | maps | median | layouts at most {mark:.2}x in every draw | above it in every draw | one layout's range over its draws: median (largest) | maps where {n} robots took 1.2x one robot's samples or more |\n\
             |---|---|---|---|---|---|---|---|---|\n"
        );
        for c in plan.controllers() {
            let Some(per_map) = scalings.get(&c, n, true) else {
                continue;
            };
            let fleet = Cell::of(all, &c, n, true).samples_to_90(plan);
            let alone = Cell::of(all, &c, 1, true).samples_to_90(plan);
            let more = |m: usize| fleet[m].zip(alone[m]).is_some_and(|(f, a)| f >= 1.2 * a);
            for (f, layouts) in &families {
                let ratios: Vec<Vec<f64>> = (layouts.iter())
                    .map(|draws| {
                        draws
                            .iter()
                            .filter_map(|&m| per_map[m].vs_alone())
                            .collect()
                    })
                    .filter(|r: &Vec<f64>| !r.is_empty())
                    .collect();
                let more = layouts.iter().flatten().filter(|&&m| more(m)).count();
                let row = draws_row(&ratios, mark);
                let _ = writeln!(s, "| {c} | {f} | {} |{row} {more} |", layouts.len());
            }
        }
        s.push('\n');
    }
}

/// One family's figures, from each of its layouts' ratios over its draws.
fn draws_row(ratios: &[Vec<f64>], mark: f64) -> String {
    let all: Vec<f64> = ratios.iter().flatten().copied().collect();
    if all.is_empty() {
        return " 0 | - | - | - | - |".into();
    }
    let low = |r: &Vec<f64>| r.iter().copied().fold(f64::INFINITY, f64::min);
    let high = |r: &Vec<f64>| r.iter().copied().fold(0.0, f64::max);
    let below = ratios.iter().filter(|r| high(r) <= mark).count();
    let above = ratios.iter().filter(|r| low(r) > mark).count();
    let ranges: Vec<f64> = ratios.iter().map(|r| high(r) - low(r)).collect();
    let widest = ranges.iter().copied().fold(0.0, f64::max);
    format!(
        " {} | {:.3}x | {below} | {above} | {:.3} ({widest:.3}) |",
        all.len(),
        stats::median(&all),
        stats::median(&ranges)
    )
}

/// A fleet's time to 90 % recall on one map against the same controller
/// alone and against the coverage fleet of its size, and its time to 50 %
/// (medians over seeds).
struct MapScaling {
    t90: Option<f64>,
    t50: Option<f64>,
    alone: Option<f64>,
    coverage: Option<f64>,
    /// Every seed's time, for the bootstrap: the fleet's, the same
    /// controller's alone.
    runs: [Vec<Option<f64>>; 2],
}

impl MapScaling {
    /// Per map, for `controller` in fleets of `n` (sharing or not).
    fn of(
        plan: &StudyPlan,
        all: &[MissionRecord],
        controller: &str,
        n: usize,
        share: bool,
    ) -> Vec<Self> {
        let fleet = Cell::of(all, controller, n, share);
        let t50 = fleet.runs_by_map(plan, Recall::Half);
        let t90 = fleet.runs_by_map(plan, Recall::Ninety);
        let alone = Cell::of(all, controller, 1, true).runs_by_map(plan, Recall::Ninety);
        let coverage = Cell::of(all, "coverage", n, share).runs_by_map(plan, Recall::Ninety);
        t90.into_iter()
            .zip(alone)
            .zip(&coverage)
            .zip(&t50)
            .map(|(((t90, alone), coverage), t50)| Self {
                t90: median_reached(&t90),
                t50: median_reached(t50),
                alone: median_reached(&alone),
                coverage: median_reached(coverage),
                runs: [t90, alone],
            })
            .collect()
    }

    /// The fleet's time to `level` of the dirt.
    fn time(&self, level: Recall) -> Option<f64> {
        match level {
            Recall::Half => self.t50,
            Recall::Ninety => self.t90,
        }
    }

    fn vs_alone(&self) -> Option<f64> {
        Some(self.t90? / self.alone.filter(|&a| a > 0.0)?)
    }

    fn vs_coverage(&self) -> Option<f64> {
        Some(self.t90? / self.coverage.filter(|&c| c > 0.0)?)
    }
}

/// Every fleet's per-map figures (each fleet size above 1, controller and
/// sharing that has missions), computed once for the fleet table, the
/// per-map tables and `per-map.csv`, in that order.
struct Scalings(Vec<((String, usize, bool), Vec<MapScaling>)>);

impl Scalings {
    fn of(plan: &StudyPlan, all: &[MissionRecord]) -> Self {
        let mut cells = Vec::new();
        for &n in plan.robots.iter().filter(|&&n| n > 1) {
            for c in plan.controllers() {
                for share in [true, false] {
                    if !Cell::of(all, &c, n, share).records.is_empty() {
                        let maps = MapScaling::of(plan, all, &c, n, share);
                        cells.push(((c.clone(), n, share), maps));
                    }
                }
            }
        }
        Self(cells)
    }

    /// The fleet's per-map figures; none if it ran no mission.
    fn get(&self, controller: &str, n: usize, share: bool) -> Option<&[MapScaling]> {
        self.0
            .iter()
            .find(|((c, m, sh), _)| c == controller && *m == n && *sh == share)
            .map(|(_, maps)| maps.as_slice())
    }
}

/// The per-map scaling ratios the fleet table summarises: for each fleet
/// size, every map's time to 90 % recall against the same controller alone
/// (shared fleets; `per-map.csv` has every figure).
fn per_map(s: &mut String, plan: &StudyPlan, scalings: &Scalings) {
    let names = plan.controllers();
    for &n in plan.robots.iter().filter(|&&n| n > 1) {
        let _ = write!(
            s,
            "### Per map, {n} robots sharing: time to 90 % recall against the same controller alone\n\n\
             The median over seeds on each map, each side (`-`: fewer than half the seeds reached 90 %).\n\n| map |"
        );
        for c in &names {
            let _ = write!(s, " {c} |");
        }
        let _ = write!(s, "\n|---|{}\n", "---|".repeat(names.len()));
        let cols: Vec<Option<&[MapScaling]>> =
            names.iter().map(|c| scalings.get(c, n, true)).collect();
        for (m, map) in plan.maps.iter().enumerate() {
            let _ = write!(s, "| {map} |");
            for col in &cols {
                match col.and_then(|maps| maps[m].vs_alone()) {
                    Some(r) => {
                        let _ = write!(s, " {r:.2}x |");
                    }
                    None => s.push_str(" - |"),
                }
            }
            s.push('\n');
        }
        s.push('\n');
    }
}

/// `per-map.csv`: one row per (map, controller, fleet size, sharing) of
/// every fleet: times to 90 % recall (medians over seeds, empty where
/// fewer than half reached it), the two ratios, and the fleet's time to
/// 50 % (last, so that the columns before keep their places).
fn per_map_csv(plan: &StudyPlan, scalings: &Scalings) -> String {
    let opt = |v: Option<f64>, d: usize| v.map_or(String::new(), |v| format!("{v:.d$}"));
    let mut s = String::from(
        "map,controller,robots,sharing,time_to_90_s,alone_time_to_90_s,vs_alone,coverage_fleet_time_to_90_s,vs_coverage_fleet,time_to_50_s\n",
    );
    for ((c, n, share), maps) in &scalings.0 {
        for (map, m) in plan.maps.iter().zip(maps) {
            let _ = writeln!(
                s,
                "{},{},{n},{share},{},{},{},{},{},{}",
                csv_field(map),
                csv_field(c),
                opt(m.t90, 1),
                opt(m.alone, 1),
                opt(m.vs_alone(), 4),
                opt(m.coverage, 1),
                opt(m.vs_coverage(), 4),
                opt(m.t50, 1)
            );
        }
    }
    s
}

/// A CSV field quoted (RFC 4180): a map's path or a configuration's name
/// may hold a comma or a quote.
fn csv_field(text: &str) -> String {
    format!("\"{}\"", text.replace('"', "\"\""))
}

/// Fleet recall against mission time (in units of T_cov): per controller
/// (shared, for fleets), the median over seeds x maps with the 25-75 %
/// band.
fn recall_plot(
    path: &Path,
    plan: &StudyPlan,
    all: &[MissionRecord],
    robots: usize,
) -> anyhow::Result<()> {
    let steps = 60;
    let series: Vec<Series> = plan
        .controllers()
        .iter()
        .filter_map(|c| {
            let cell = Cell::of(all, c, robots, true);
            if cell.records.is_empty() {
                return None;
            }
            let mut points = Vec::new();
            let mut band = Vec::new();
            for i in 0..=steps {
                let x = plan.horizon * i as f64 / steps as f64;
                let mut v: Vec<f64> = cell
                    .records
                    .iter()
                    .map(|r| r.recall_at(x * r.t_cov))
                    .collect();
                v.sort_by(f64::total_cmp);
                let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
                points.push((x, q(0.5)));
                band.push((x, q(0.25), q(0.75)));
            }
            Some(Series {
                name: c.clone(),
                points,
                band: Some(band),
            })
        })
        .collect();
    plots::line_chart(
        path,
        &format!(
            "Dirt recall, {robots} robot{} (median, 25-75 %)",
            if robots == 1 { "" } else { "s, sharing" }
        ),
        "mission time / T_cov",
        "recall",
        &series,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_fields_are_quoted_with_their_quotes_doubled() {
        assert_eq!(csv_field("gen:8x8:floor"), "\"gen:8x8:floor\"");
        assert_eq!(csv_field("maps/a,\"b\".yaml"), "\"maps/a,\"\"b\"\".yaml\"");
    }

    #[test]
    fn the_hindsight_ceiling_takes_the_best_other_controller_on_each_mission() {
        // Two maps, two seeds: the learned policy beats `a` on map 0 only,
        // `b` beats it on map 1 only, so the best of them beats it on both.
        let names: Vec<String> = ["learned", "a", "b"].map(String::from).into();
        let learned = vec![vec![0.6, 0.1], vec![0.6, 0.1]];
        let a = vec![vec![0.5, 0.5], vec![0.5, 0.5]];
        let b = vec![vec![0.2, 0.9], vec![0.2, 0.9]];
        let mut s = String::new();
        hindsight(&mut s, &names[1..], &names, &[learned, a, b]);
        assert!(s.contains("| a | 1.00 | 0.50 |"), "{s}");
        // Against b: map 0 is won (by either), map 1 by neither.
        assert!(s.contains("| b | 0.50 | 0.50 |"), "{s}");
    }

    #[test]
    fn a_family_is_a_spec_without_its_seed() {
        let f = family("gen:12x12:floor:open:seed=9001:dirt=0.1");
        assert_eq!(f, "gen:12x12:floor:open:dirt=0.1");
        assert_eq!(family("gen:12x12:floor:open:seed=9002:dirt=0.1"), f);
        assert_eq!(
            family("gen:12x12:floor:open:seed=3:dirt=0.1:dirt-seed=4"),
            f
        );
        assert_eq!(family("maps/office.yaml"), "maps/office.yaml");
        assert_eq!(
            family("maps/office.yaml:floor:dirt=0.15:seed=9000"),
            "maps/office.yaml:floor:dirt=0.15"
        );
        let m = vec![vec![1.0, 2.0, 3.0], vec![4.0, 5.0, 6.0]];
        assert_eq!(columns(&m, &[0, 2]), vec![vec![1.0, 3.0], vec![4.0, 6.0]]);
    }

    fn scaling(fleet: &[Option<f64>], alone: &[Option<f64>]) -> MapScaling {
        MapScaling {
            t90: median_reached(fleet),
            t50: None,
            alone: median_reached(alone),
            coverage: None,
            runs: [fleet.to_vec(), alone.to_vec()],
        }
    }

    #[test]
    fn a_fleet_ratio_has_the_interval_its_seeds_allow() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        // Every seed alike: nothing to resample, the interval is the point.
        let same = [scaling(&[Some(100.0); 3], &[Some(400.0); 3])];
        assert_eq!(
            vs_alone_text(&same, &mut rng),
            "0.250x [0.250, 0.250] (0.25-0.25, 1 maps)"
        );
        // Seeds that differ: the interval holds the point and is no wider
        // than the ratios a resample can make; a map where fewer than half
        // the seeds reached 90 % has no ratio.
        let maps = [
            scaling(&[Some(100.0), Some(140.0), Some(120.0)], &[Some(400.0); 3]),
            scaling(&[Some(90.0); 2], &[Some(300.0), Some(360.0)]),
            scaling(&[None, None, Some(50.0)], &[Some(100.0); 3]),
        ];
        let text = vs_alone_text(&maps, &mut rng);
        let (point, rest) = text.split_once("x [").unwrap();
        let (lo, rest) = rest.split_once(", ").unwrap();
        let (hi, spread) = rest.split_once("] ").unwrap();
        let [point, lo, hi]: [f64; 3] = [point, lo, hi].map(|v| v.parse().unwrap());
        assert!(
            0.25 <= lo && lo <= point && point <= hi && hi <= 0.35,
            "{text}"
        );
        assert_eq!(spread, "(0.27-0.30, 2 maps)", "{text}");
        let none = [scaling(&[None, None, Some(50.0)], &[Some(100.0); 3])];
        assert_eq!(vs_alone_text(&none, &mut rng), "-");
    }

    /// A plan of one learned configuration `l` beside `heuristics`, in
    /// missions of 1 and 4 robots.
    fn plan(maps: &[&str], heuristics: &[&str], seeds: usize) -> StudyPlan {
        StudyPlan {
            maps_spec: String::new(),
            maps: maps.iter().map(|m| m.to_string()).collect(),
            learned: vec![("l".into(), Vec::new())],
            checkpoints: Vec::new(),
            heuristics: heuristics.iter().map(|h| h.to_string()).collect(),
            robots: vec![1, 4],
            seeds,
            budget: 1.0 / 3.0,
            horizon: 1.5,
            sample: false,
            seed: 0,
            env: auditrl_env::EnvConfig::default(),
            code: String::new(),
        }
    }

    fn mission(
        controller: &str,
        robots: usize,
        map: usize,
        seed: usize,
        t90: Option<f64>,
    ) -> MissionRecord {
        let key = super::super::MissionKey {
            controller: controller.into(),
            robots,
            share: true,
            map,
            seed,
        };
        MissionRecord {
            key,
            map: format!("m{map}"),
            plan_hash: String::new(),
            t_cov: 1000.0,
            dirty_cells: 10,
            recall_curve: Vec::new(),
            sample_times: Vec::new(),
            sample_kinds: Vec::new(),
            duplicates: 0,
            collisions: 0,
            time_to_50: None,
            time_to_90: t90,
        }
    }

    #[test]
    fn learned_fleets_are_set_against_each_heuristic_fleet_map_by_map() {
        let plan = plan(&["m0", "m1", "m2"], &["h"], 2);
        // Map 0: the learned fleet is sooner; map 1: level; map 2: the
        // learned fleet never gets there, the heuristic's seed 1 does.
        let times = [
            (
                "l",
                [
                    [Some(100.0), Some(100.0)],
                    [Some(200.0), Some(200.0)],
                    [None, None],
                ],
            ),
            (
                "h",
                [
                    [Some(200.0), Some(200.0)],
                    [Some(200.0), Some(200.0)],
                    [None, Some(300.0)],
                ],
            ),
        ];
        let mut all = Vec::new();
        for (c, maps) in times {
            for (m, seeds) in maps.iter().enumerate() {
                for (k, &t) in seeds.iter().enumerate() {
                    all.push(mission(c, 4, m, k, t));
                }
            }
        }
        let mut s = String::new();
        learned_fleets(&mut s, &plan, &all, &Scalings::of(&plan, &all));
        // P = (1 + 0.5 + (2 ties + 2 losses of 4 pairs) 0.25) / 3 = 0.58;
        // ties (0 + 1 + 0.5) / 3, losses (0 + 0 + 0.5) / 3. Map 2 has no
        // ratio: the learned fleet's median time is none.
        assert!(
            s.contains("| 4 | l | h | 0.58 [")
                && s.contains("| 0.33 / 0.50 / 0.17 | 0.75x (0.50-1.00, 2 maps) |"),
            "{s}"
        );
    }

    #[test]
    fn learned_fleets_are_set_against_heuristic_fleets_by_the_time_to_half_the_dirt_too() {
        let plan = plan(&["m0", "m1"], &["h"], 1);
        // Level by 90 %; by 50 % the learned fleet is sooner on map 0 (100
        // s against 200 s) and later on map 1 (300 s against 150 s).
        let mut all = Vec::new();
        for (c, t50) in [("l", [100.0, 300.0]), ("h", [200.0, 150.0])] {
            for (m, t) in t50.into_iter().enumerate() {
                let mut r = mission(c, 4, m, 0, Some(400.0));
                r.time_to_50 = Some(t);
                all.push(r);
            }
        }
        let scalings = Scalings::of(&plan, &all);
        let mut s = String::new();
        learned_fleets(&mut s, &plan, &all, &scalings);
        let (ninety, half) = s.split_once("time to 50 % recall)").unwrap();
        assert!(
            ninety.contains("| 4 | l | h | 0.50 [") && ninety.contains("1.00x (1.00-1.00, 2 maps)"),
            "{s}"
        );
        assert!(
            half.contains("| 4 | l | h | 0.50 [")
                && half.contains("| 0.50 / 0.00 / 0.50 | 1.25x (0.50-2.00, 2 maps) |"),
            "{s}"
        );
        // The fleet table gives both times, medians over maps.
        let mut s = String::new();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        fleets(&mut s, &plan, &all, &scalings, &mut rng);
        let row = s
            .lines()
            .find(|l| l.starts_with("| 4 | l | over Zenoh |"))
            .unwrap();
        assert!(row.contains("| 200 s (2/2) | 400 s (2/2) |"), "{s}");
    }

    #[test]
    fn fleet_times_are_told_by_family() {
        let plan = plan(&["gen:a:seed=1", "gen:a:seed=2", "gen:b:seed=1"], &[], 1);
        let all: Vec<MissionRecord> = [Some(100.0), Some(200.0), None]
            .into_iter()
            .enumerate()
            .map(|(m, t)| mission("l", 4, m, 0, t))
            .collect();
        let mut s = String::new();
        fleets_by_family(&mut s, &plan, &Scalings::of(&plan, &all));
        assert!(s.contains("| gen:a | 2 | 150 |"), "{s}");
        // No map of family b reached 90 %.
        assert!(s.contains("| gen:b | 1 | - |"), "{s}");
    }

    #[test]
    fn a_layouts_draws_of_dirt_are_told_apart_from_its_family() {
        let maps = ["gen:a:seed=1", "gen:a:seed=2"]
            .map(|l| [0, 1].map(|d| format!("{l}:dirt-seed={d}")))
            .concat();
        let names: Vec<&str> = maps.iter().map(String::as_str).collect();
        let drawn = plan(&names, &[], 1);
        // Alone 1000 s everywhere (10 samples); four robots: layout 1 at
        // 0.25x and 0.28x, layout 2 at 0.29x and 0.35x, the last with 13
        // samples (1.3x one robot's).
        let samples = |n: usize, t: f64| (0..n).map(|k| (t * k as f64 / n as f64, false)).collect();
        let mut all = Vec::new();
        for (m, (t, n)) in [(250.0, 10), (280.0, 10), (290.0, 10), (350.0, 13)]
            .into_iter()
            .enumerate()
        {
            let mut alone = mission("l", 1, m, 0, Some(1000.0));
            alone.sample_times = samples(10, 1000.0);
            let mut fleet = mission("l", 4, m, 0, Some(t));
            fleet.sample_times = samples(n, t);
            all.extend([alone, fleet]);
        }
        let mut s = String::new();
        dirt_draws(&mut s, &drawn, &all, &Scalings::of(&drawn, &all));
        let row = "| l | gen:a | 2 | 4 | 0.285x | 1 | 0 | 0.045 (0.060) | 1 |";
        assert!(s.contains("The mark: 0.30x") && s.contains(row), "{s}");
        // Without draws of one layout, nothing is written.
        let plan = plan(
            &[
                "gen:a:seed=1",
                "gen:a:seed=2",
                "gen:a:seed=3",
                "gen:a:seed=4",
            ],
            &[],
            1,
        );
        let mut s = String::new();
        dirt_draws(&mut s, &plan, &all, &Scalings::of(&plan, &all));
        assert!(s.is_empty(), "{s}");
    }

    #[test]
    fn where_the_samples_went_counts_each_kind_by_the_budget() {
        // t_cov 1000 s, budget a third: samples at 100-400 s count, the one
        // at 500 s does not; a record without kinds (an older study) adds
        // nothing.
        let plan = plan(&["gen:a:seed=1", "gen:a:seed=2"], &["h"], 1);
        let mut l = mission("l", 1, 0, 0, None);
        l.sample_times = [100.0, 200.0, 300.0, 320.0, 500.0]
            .map(|t| (t, false))
            .to_vec();
        l.sample_kinds = vec![2, 2, 1, 0, 0];
        let mut old = mission("l", 1, 1, 0, None);
        old.sample_times = vec![(100.0, true)];
        let mut h = mission("h", 1, 0, 0, None);
        h.sample_times = vec![(100.0, false)];
        let mut s = String::new();
        sample_kinds(&mut s, &plan, &[l, old, h.clone()]);
        assert!(s.contains("| gen:a | 25 / 25 / 50 | - |"), "{s}");
        let mut s = String::new();
        sample_kinds(&mut s, &plan, &[h.clone()]);
        assert!(s.is_empty(), "no record has kinds: no table, {s}");
        h.sample_kinds = vec![0];
        sample_kinds(&mut s, &plan, &[h]);
        assert!(s.contains("| gen:a | - | 100 / 0 / 0 |"), "{s}");
    }
}
