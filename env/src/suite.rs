//! Held-out map suites: named, versioned sets of maps that nothing is
//! trained or tuned on, so that a figure measured on them is a result. A
//! suite is a map spec too: `--maps suite:heldout-v1` (alone or in a list).
//!
//! A suite never changes once published; a new composition is a new
//! version. Generated maps of `heldout-v1` use seeds 9000-9999 only: keep
//! training and tuning sets off that range. `train` warns when it trains on
//! a map of a suite (the example SLAM map's floor plan is one: a policy for
//! deployment there may train on it, but it is then no longer held out for
//! that policy, and `study` refuses it).

use crate::error::MapError;
use crate::generate::GenSpec;

/// The example SLAM map with a floor's dirt, as `heldout-v1` holds it (by
/// absolute path: a suite must not depend on the working directory).
const OFFICE_FLOOR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/maps/ros/office.yaml:floor:dirt=0.15:seed=9000"
);

/// `heldout-v1`: 49 maps of three sizes (12x12, 16x16, 20x20), three
/// layouts, four dirt models at
/// densities 0.1-0.2 (mostly clean floors, where choosing matters), and the
/// example SLAM map with a floor's dirt (density 0.15).
const HELDOUT_V1: &[&str] = &[
    "gen:12x12:floor:open:dirt=0.1:seed=9000..9008",
    "gen:16x16:floor:rooms:dirt=0.1:seed=9000..9008",
    "gen:20x20:floor:open:dirt=0.15:seed=9000..9008",
    "gen:20x20:clusters:open:dirt=0.15:seed=9000..9008",
    "gen:16x16:near-obstacles:corridors:dirt=0.2:seed=9000..9008",
    "gen:20x20:uniform:rooms:dirt=0.1:seed=9000..9008",
    OFFICE_FLOOR,
];

/// The suites by name.
pub const SUITES: &[(&str, &[&str])] = &[("heldout-v1", HELDOUT_V1)];

/// The map specs of suite `name` (seed ranges not yet expanded).
pub fn suite(name: &str) -> Result<&'static [&'static str], MapError> {
    SUITES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, specs)| *specs)
        .ok_or_else(|| {
            MapError::spec(
                &format!("suite:{name}"),
                format!(
                    "no held-out suite {name:?}; known: {}",
                    SUITES
                        .iter()
                        .map(|(n, _)| *n)
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )
        })
}

/// The suite that holds map `spec` (one map, seed ranges expanded), if any.
pub fn held_out_in(spec: &str) -> Option<&'static str> {
    SUITES.iter().find_map(|(name, specs)| {
        specs
            .iter()
            .flat_map(|s| crate::catalog::expand_spec(s).unwrap_or_default())
            .any(|s| same_map(&s, spec))
            .then_some(*name)
    })
}

/// Two specs of one map: one floor plan, whatever its dirt. Generated
/// maps with the same size, layout, seed and obstacles
/// ([`GenSpec::floor_plan`]: another dirt model, density or `dirt-seed`
/// draws other dirt on the same rooms), or the same ROS map file (whatever
/// dirt or cell size). A policy trained on a floor plan has seen it.
pub fn same_map(a: &str, b: &str) -> bool {
    match (GenSpec::parse(a), GenSpec::parse(b)) {
        (Ok(x), Ok(y)) => x.floor_plan() == y.floor_plan(),
        // One of them is no generator spec: the same text, or one file.
        _ => a == b || (!a.starts_with("gen:") && same_file(a, b)),
    }
}

/// Two specs of the same ROS map file (with or without `@CELL` or dirt
/// options: its floor plan is held out whatever its dirt).
fn same_file(a: &str, b: &str) -> bool {
    let strip = |s: &str| {
        let end = [".yaml", ".yml"]
            .iter()
            .filter_map(|ext| s.find(ext).map(|i| i + ext.len()))
            .min()
            .unwrap_or(s.len());
        s[..end].to_string()
    };
    match (
        std::fs::canonicalize(strip(a)),
        std::fs::canonicalize(strip(b)),
    ) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    }
}
