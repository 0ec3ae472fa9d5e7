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
    // A ROS map_server map: `map.yaml`, or `map.yaml@CELL` for cells of
    // CELL metres (default 0.5); dirt from the near-obstacles model.
    let (file, cell) = match spec.rsplit_once('@') {
        Some((f, c)) if f.ends_with(".yaml") || f.ends_with(".yml") => {
            let cell = c
                .parse::<f64>()
                .map_err(|_| MapError::spec(spec, format!("cell size {c:?} is not a number")))?;
            (f, cell)
        }
        _ => (spec, 0.5),
    };
    if file.ends_with(".yaml") || file.ends_with(".yml") {
        let path = Path::new(file);
        let name = path
            .file_stem()
            .map_or(file.into(), |s| s.to_string_lossy());
        let grid = crate::ros_map::load_occupancy(path)?;
        let dirt = match dirt_layer {
            Some(layer) => crate::ros_map::DirtSource::Layer(layer.to_path_buf()),
            None => crate::ros_map::DirtSource::Model(crate::dirt::DirtModel::NearObstacles, 0),
        };
        return grid.to_grid_map(&name, cell, None, &dirt);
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

/// Expands a seed range in a generator spec, `gen:10x10:seed=100..120`,
/// into one spec per seed (the end excluded); any other spec is itself.
pub fn expand_spec(spec: &str) -> Result<Vec<String>, MapError> {
    if !spec.starts_with("gen:") {
        return Ok(vec![spec.to_string()]);
    }
    let parts: Vec<&str> = spec.split(':').collect();
    let Some(i) = parts
        .iter()
        .position(|p| p.starts_with("seed=") && p.contains(".."))
    else {
        return Ok(vec![spec.to_string()]);
    };
    let range = &parts[i]["seed=".len()..];
    let (a, b) = range
        .split_once("..")
        .and_then(|(a, b)| Some((a.parse::<u64>().ok()?, b.parse::<u64>().ok()?)))
        .filter(|(a, b)| a < b && b - a <= 100_000)
        .ok_or_else(|| {
            MapError::spec(spec, format!("seed range {range:?} is not A..B with A < B"))
        })?;
    Ok((a..b)
        .map(|seed| {
            let mut p = parts.clone();
            let s = format!("seed={seed}");
            p[i] = &s;
            p.join(":")
        })
        .collect())
}

/// Resolves a comma-separated list of maps, e.g. `paper-1,paper-2` or
/// `gen:10x10:clusters:seed=0..20`.
pub fn load_maps(list: &str) -> Result<Vec<GridMap>, MapError> {
    let mut maps = Vec::new();
    for spec in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        for one in expand_spec(spec)? {
            maps.push(load_map(&one)?);
        }
    }
    Ok(maps)
}
