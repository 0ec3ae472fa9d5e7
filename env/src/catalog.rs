//! Where a command's map comes from: a built-in name (`paper-1` ...
//! `paper-4`), a generator spec (`gen:20x20:clusters:seed=7`) or a path to a
//! map file.

use std::path::Path;

use crate::error::MapError;
use crate::generate::GenSpec;
use crate::map::GridMap;
use crate::ros_map::MapFrame;

/// The built-in maps: the paper's four training environments (Figs. 4-7).
pub const BUILTIN: [(&str, &str); 4] = [
    ("paper-1", include_str!("../maps/paper-1.map")),
    ("paper-2", include_str!("../maps/paper-2.map")),
    ("paper-3", include_str!("../maps/paper-3.map")),
    ("paper-4", include_str!("../maps/paper-4.map")),
];

/// Resolves a map by name, generator spec or path.
pub fn load_map(spec: &str) -> Result<GridMap, MapError> {
    load_map_framed(spec, None).map(|(map, _)| map)
}

/// [`load_map`], with where the grid lies in the metric map frame: a ROS
/// map's frame from its `map.yaml` origin; for every other map the grid's
/// lower-left corner is the origin (x east, y north). `dirt_layer`: a PGM
/// of a ROS map's image size giving its dirt (0 clean, maxval dirtiest)
/// instead of the near-obstacles dirt model.
pub fn load_map_framed(
    spec: &str,
    dirt_layer: Option<&Path>,
) -> Result<(GridMap, MapFrame), MapError> {
    let with_grid_frame = |map: GridMap| {
        let frame = MapFrame::of_grid(&map);
        (map, frame)
    };
    if let Some(layer) = dirt_layer {
        if !(spec.contains(".yaml") || spec.contains(".yml")) {
            return Err(MapError::spec(
                spec,
                format!(
                    "a dirt layer ({}) goes with a ROS map (FILE.yaml); this map has its own dirt",
                    layer.display()
                ),
            ));
        }
    }
    if let Some((name, text)) = BUILTIN.iter().find(|(n, _)| *n == spec) {
        return GridMap::parse(name, text).map(with_grid_frame);
    }
    if spec.starts_with("gen:") {
        return GenSpec::parse(spec)?.generate().map(with_grid_frame);
    }
    if let Some(name) = spec.strip_prefix("suite:") {
        let n = expand_spec(&format!("suite:{name}"))?.len();
        return Err(MapError::spec(
            spec,
            format!("a suite is {n} maps; give it where a list of maps is taken (--maps)"),
        ));
    }
    if let Some(end) = [".yaml", ".yml"]
        .iter()
        .filter_map(|ext| spec.find(ext).map(|i| i + ext.len()))
        .min()
    {
        return load_ros_map(spec, end, dirt_layer);
    }

    let path = Path::new(spec);
    if path.exists() {
        return GridMap::load(path).map(with_grid_frame);
    }
    Err(MapError::spec(
        spec,
        format!(
            "not a built-in map ({}), not a generator spec (gen:WxH[:DIRT][:LAYOUT][:seed=N]), \
             not a ROS map (FILE.yaml[@CELL_METRES]), and no file by that name",
            BUILTIN.map(|(n, _)| n).join(", ")
        ),
    ))
}

/// A ROS map_server map: `map.yaml`, or `map.yaml@CELL` for cells of
/// CELL metres (default 0.5), then optionally `:DIRT`, `:dirt=D`,
/// `:seed=N` for its dirt model (default near-obstacles, seed 0), or a
/// dirt layer instead; `end` is where the file's name ends in `spec`.
fn load_ros_map(
    spec: &str,
    end: usize,
    dirt_layer: Option<&Path>,
) -> Result<(GridMap, MapFrame), MapError> {
    let (file, rest) = spec.split_at(end);
    let (cell, opts) = match rest.split_once(':') {
        Some((c, o)) => (c, Some(o)),
        None => (rest, None),
    };
    let cell = match cell.strip_prefix('@') {
        Some(c) => c
            .parse::<f64>()
            .map_err(|_| MapError::spec(spec, format!("cell size {c:?} is not a number")))?,
        None if cell.is_empty() => 0.5,
        None => {
            return Err(MapError::spec(
                spec,
                format!("{cell:?} after the file: expected @CELL or :DIRT"),
            ))
        }
    };
    let path = Path::new(file);
    let mut name = path
        .file_stem()
        .map_or(file.into(), |s| s.to_string_lossy())
        .into_owned();
    let grid = crate::ros_map::load_occupancy(path)?;
    let dirt = match (dirt_layer, opts) {
        (Some(layer), None) => crate::ros_map::DirtSource::Layer(layer.to_path_buf()),
        (Some(_), Some(o)) => {
            return Err(MapError::spec(
                spec,
                format!("dirt options {o:?} and a dirt layer: give one"),
            ))
        }
        (None, o) => {
            if let Some(o) = o {
                name = format!("{name}:{o}");
            }
            ros_dirt_model(spec, o.unwrap_or_default())?
        }
    };
    grid.to_grid_map(&name, cell, None, &dirt)
}

/// The dirt model of a ROS map from its spec's options
/// (`floor:dirt=0.15:seed=3`; empty: near-obstacles, seed 0).
fn ros_dirt_model(spec: &str, opts: &str) -> Result<crate::ros_map::DirtSource, MapError> {
    let (mut model, mut seed, mut density) = (crate::dirt::DirtModel::NearObstacles, 0, None);
    for part in opts.split(':').filter(|p| !p.is_empty()) {
        if let Some(v) = part.strip_prefix("seed=") {
            seed = v
                .parse()
                .map_err(|_| MapError::spec(spec, format!("seed {v:?} is not a whole number")))?;
        } else if part.starts_with("dirt=") {
            // The generator's own parse and check of a density.
            density = GenSpec::parse(&format!("gen:3x3:{part}"))
                .map_err(|e| match e {
                    MapError::Spec { message, .. } => MapError::spec(spec, message),
                    other => other,
                })?
                .density;
        } else if let Some(m) = crate::dirt::DirtModel::parse(part) {
            model = m;
        } else {
            return Err(MapError::spec(
                spec,
                format!(
                    "unknown part {part:?}; expected a dirt model ({}), dirt=D or seed=N",
                    crate::dirt::DIRT_MODELS.join(", ")
                ),
            ));
        }
    }
    Ok(crate::ros_map::DirtSource::Model(model, seed, density))
}

/// The parts of a generator spec that take a range `A..B`.
const RANGED: [&str; 2] = ["seed=", "dirt-seed="];

/// Expands the seed ranges of a generator spec, `gen:10x10:seed=100..120`
/// (and `dirt-seed=A..B`, each layout under each draw of its dirt), into
/// one spec per seed (the end excluded), and a held-out suite,
/// `suite:NAME`, into its maps; any other spec is itself.
pub fn expand_spec(spec: &str) -> Result<Vec<String>, MapError> {
    if let Some(name) = spec.strip_prefix("suite:") {
        let mut all = Vec::new();
        for s in crate::suite::suite(name)? {
            all.extend(expand_spec(s)?);
        }
        return Ok(all);
    }
    if !spec.starts_with("gen:") {
        return Ok(vec![spec.to_string()]);
    }
    let parts: Vec<&str> = spec.split(':').collect();
    let ranged = |p: &&str| p.contains("..") && RANGED.iter().any(|k| p.starts_with(k));
    let Some(i) = parts.iter().position(ranged) else {
        return Ok(vec![spec.to_string()]);
    };
    let (key, range) = parts[i].split_at(parts[i].find('=').expect("a ranged part has =") + 1);
    let (a, b) = range
        .split_once("..")
        .and_then(|(a, b)| Some((a.parse::<u64>().ok()?, b.parse::<u64>().ok()?)))
        .filter(|(a, b)| a < b && b - a <= 100_000)
        .ok_or_else(|| {
            let what = key.trim_end_matches('=');
            MapError::spec(
                spec,
                format!("{what} range {range:?} is not A..B with A < B"),
            )
        })?;
    let mut all = Vec::new();
    for seed in a..b {
        let mut p = parts.clone();
        let s = format!("{key}{seed}");
        p[i] = &s;
        all.extend(expand_spec(&p.join(":"))?);
        if all.len() > 100_000 {
            return Err(MapError::spec(spec, "names more than 100,000 maps"));
        }
    }
    Ok(all)
}

/// A comma-separated list of map specs, e.g. `paper-1,paper-2` or
/// `gen:10x10:clusters:seed=0..20,suite:heldout-v1`, each expanded by
/// [`expand_spec`]; empty items are skipped.
pub fn expand_list(list: &str) -> Result<Vec<String>, MapError> {
    let mut all = Vec::new();
    for spec in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        all.extend(expand_spec(spec)?);
    }
    Ok(all)
}

/// Resolves a comma-separated list of maps ([`expand_list`]).
pub fn load_maps(list: &str) -> Result<Vec<GridMap>, MapError> {
    expand_list(list)?.iter().map(|s| load_map(s)).collect()
}
