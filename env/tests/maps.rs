//! Map format, built-in maps, the generator and bad input.

use auditrl_env::action::ActionSet;
use auditrl_env::audit_env::check_reachable;
use auditrl_env::{load_map, Cell, GenSpec, GridMap, MapError};

#[test]
fn paper_maps_are_seven_by_seven_and_reachable_with_the_paper_actions() {
    for name in ["paper-1", "paper-2", "paper-3", "paper-4"] {
        let m = load_map(name).unwrap();
        assert_eq!((m.rows(), m.cols()), (7, 7), "{name}");
        assert_eq!(m.start(), Cell::new(1, 1), "{name}");
        assert_eq!(m.name, name);
        // Outer walls.
        for c in m.cells() {
            let edge = c.row == 0 || c.col == 0 || c.row == 6 || c.col == 6;
            if edge {
                assert!(m.is_obstacle(c), "{name} {c}");
            }
        }
        // Interior obstacles exist.
        assert!(m.free_cells().count() < 25, "{name}");
        check_reachable(&m, ActionSet::Paper).unwrap();
        // Dirt sits next to walls and obstacles: every dirty cell touches one.
        let dirty: Vec<_> = m.dirty_cells(0.0).collect();
        assert!(
            dirty.len() >= 5,
            "{name}: reward cap 10 needs 5 dirty cells"
        );
        for c in dirty {
            assert!(
                m.obstacle_neighbours(c) > 0,
                "{name}: dirty {c} is in the open"
            );
        }
    }
}

#[test]
fn map_text_round_trips() {
    for name in ["paper-1", "paper-2", "paper-3", "paper-4"] {
        let m = load_map(name).unwrap();
        let again = GridMap::parse(name, &m.to_text()).unwrap();
        assert_eq!(m, again, "{name}");
    }
}

#[test]
fn dirt_characters_read_as_levels() {
    let m = GridMap::parse("t", "S19*\n....\n").unwrap();
    assert_eq!(m.dirt(Cell::new(0, 0)), 0.0);
    assert_eq!(m.dirt(Cell::new(0, 1)), 0.1);
    assert_eq!(m.dirt(Cell::new(0, 2)), 0.9);
    assert_eq!(m.dirt(Cell::new(0, 3)), 1.0);
    assert_eq!(m.cell_centre(Cell::new(0, 3)), (3.5, 1.5));
}

fn parse_err(text: &str) -> String {
    GridMap::parse("bad.map", text).unwrap_err().to_string()
}

#[test]
fn rows_of_unequal_length_name_line_and_column() {
    let e = parse_err("; comment\nS..\n..\n");
    assert!(e.starts_with("bad.map:3:3:"), "{e}");
    assert!(e.contains("2 cells") && e.contains("has 3"), "{e}");
}

#[test]
fn unknown_character_names_line_and_column() {
    let e = parse_err("S..\n.x.\n");
    assert!(e.starts_with("bad.map:2:2:"), "{e}");
    assert!(e.contains("'x'"), "{e}");
}

#[test]
fn missing_or_second_start_is_refused() {
    assert!(parse_err("...\n...\n").contains("no start"));
    let e = parse_err("S..\n..S\n");
    assert!(
        e.starts_with("bad.map:2:3:") && e.contains("second start"),
        "{e}"
    );
}

#[test]
fn empty_map_is_refused() {
    assert!(parse_err("; only a comment\n").contains("no rows"));
}

#[test]
fn no_free_cell_and_start_on_obstacle_are_refused() {
    let e = GridMap::new("m", 1, 2, vec![true, true], vec![0.0; 2], Cell::new(0, 0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no free cell"), "{e}");
    let e = GridMap::new("m", 1, 2, vec![true, false], vec![0.0; 2], Cell::new(0, 0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("on an obstacle"), "{e}");
}

#[test]
fn dirt_outside_unit_interval_is_refused() {
    let e = GridMap::new("m", 1, 2, vec![false; 2], vec![0.0, 1.5], Cell::new(0, 0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("1.5") && e.contains("outside [0, 1]"), "{e}");
    let e = GridMap::new(
        "m",
        1,
        2,
        vec![false; 2],
        vec![0.0, f32::NAN],
        Cell::new(0, 0),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("outside [0, 1]"), "{e}");
}

#[test]
fn unreachable_cells_are_refused() {
    let e = parse_err("S#.\n.#.\n");
    assert!(e.contains("cannot be reached"), "{e}");
    // Reachable by compass moves but not by the paper's (no west move).
    let m = GridMap::parse("west.map", ".S\n..\n").unwrap();
    let e = check_reachable(&m, ActionSet::Paper)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("paper action set") && e.contains("compass"),
        "{e}"
    );
    check_reachable(&m, ActionSet::Compass).unwrap();
}

#[test]
fn unknown_map_name_and_missing_file_are_clear() {
    let e = load_map("paper-9").unwrap_err().to_string();
    assert!(e.contains("paper-9") && e.contains("paper-1"), "{e}");
    let e = GridMap::load(std::path::Path::new("/no/such/file.map"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/no/such/file.map"), "{e}");
}

#[test]
fn map_files_load_from_a_path() {
    let dir = std::env::temp_dir().join(format!("auditrl-maps-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("room.map");
    std::fs::write(&p, "; a room\n#####\n#S.3#\n#####\n").unwrap();
    let m = load_map(p.to_str().unwrap()).unwrap();
    assert_eq!(m.name, "room");
    assert_eq!(m.dirt(Cell::new(1, 3)), 0.3);
    std::fs::write(&p, "#####\n#S.3#\n####\n").unwrap();
    let e = load_map(p.to_str().unwrap()).unwrap_err().to_string();
    assert!(e.contains("room.map:3:"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn generator_is_deterministic_and_seed_dependent() {
    for layout in ["open", "rooms", "corridors"] {
        for dirt in ["near-obstacles", "clusters", "uniform"] {
            let spec = format!("gen:20x15:{dirt}:{layout}:seed=7");
            let a = load_map(&spec).unwrap();
            let b = load_map(&spec).unwrap();
            assert_eq!(a, b, "{spec}");
            let c = load_map(&spec.replace("seed=7", "seed=8")).unwrap();
            assert_ne!(a, c, "{spec}");
            assert_eq!((a.rows(), a.cols()), (15, 20));
        }
    }
}

#[test]
fn generated_maps_are_connected_walled_and_round_trip() {
    for seed in 0..30 {
        for layout in ["open", "rooms", "corridors"] {
            let spec = format!("gen:12x10:clusters:{layout}:seed={seed}");
            let m = load_map(&spec).unwrap();
            // validate() checks every free cell is reachable from the start.
            m.validate().unwrap();
            check_reachable(&m, ActionSet::Compass).unwrap();
            assert_eq!(m.start(), Cell::new(1, 1));
            for c in m.cells() {
                if c.row == 0 || c.col == 0 || c.row == 9 || c.col == 11 {
                    assert!(m.is_obstacle(c), "{spec}: edge {c} open");
                }
            }
            assert!(
                m.free_cells().count() >= 10,
                "{spec}: too little free space"
            );
            let again = GridMap::parse(&spec, &m.to_text()).unwrap();
            assert_eq!(m.obstacles(), again.obstacles(), "{spec}");
            assert_eq!(m.dirt_levels(), again.dirt_levels(), "{spec}");
        }
    }
}

#[test]
fn rooms_layout_makes_rooms_and_dirt_models_differ() {
    let open = load_map("gen:20x20:open:obstacles=0:seed=1").unwrap();
    let rooms = load_map("gen:20x20:rooms:obstacles=0:seed=1").unwrap();
    assert_eq!(open.free_cells().count(), 18 * 18);
    assert!(rooms.free_cells().count() < 18 * 18 - 20);
    let near = load_map("gen:20x20:near-obstacles:seed=3").unwrap();
    // Near-obstacle dirt: a dirty cell is far more often next to an obstacle.
    let dirty: Vec<_> = near.dirty_cells(0.0).collect();
    let touching = dirty
        .iter()
        .filter(|&&c| near.obstacle_neighbours(c) > 0)
        .count();
    assert!(
        touching * 10 >= dirty.len() * 8,
        "{touching}/{}",
        dirty.len()
    );
}

#[test]
fn generator_spec_errors_name_the_part() {
    for (spec, needle) in [
        ("gen:20", "WxH"),
        ("gen:2x20", "3 to"),
        ("gen:20x20:sparkly", "sparkly"),
        ("gen:20x20:seed=x", "seed"),
        ("gen:20x20:obstacles=0.9", "obstacles"),
        ("gen:20x20:clusters:dirt=0", "(0, 1]"),
        ("gen:20x20:clusters:dirt=1.5", "(0, 1]"),
        ("gen:20x20:clusters:dirt=-0.1", "(0, 1]"),
        ("gen:20x20:clusters:dirt=lots", "dirt density"),
        ("gen:20x20:clusters:dirt-seed=1.5", "dirt-seed"),
        ("suite:heldout-v0", "heldout-v1"),
    ] {
        let e = load_map(spec).unwrap_err();
        assert!(matches!(e, MapError::Spec { .. }), "{spec}");
        assert!(e.to_string().contains(needle), "{spec}: {e}");
    }
    let s = GenSpec::parse("gen:20x20:clusters:seed=7").unwrap();
    assert_eq!(GenSpec::parse(&s.spec()).unwrap(), s);
}

#[test]
fn a_dirt_seed_draws_other_dirt_on_the_same_layout() {
    let name = "gen:16x16:floor:rooms:seed=4:dirt=0.1";
    let base = load_map(name).unwrap();
    let dirty = |m: &GridMap| m.dirty_cells(0.0).collect::<Vec<_>>();
    let mut draws = Vec::new();
    for m in 0..3 {
        let spec = format!("{name}:dirt-seed={m}");
        let map = load_map(&spec).unwrap();
        assert_eq!(map.name, spec, "the name keeps the dirt's seed");
        assert_eq!(map.obstacles(), base.obstacles(), "{spec}: same layout");
        assert_eq!(
            (map.start(), map.rows(), map.cols()),
            (base.start(), base.rows(), base.cols())
        );
        assert!((dirty_share(&map) - 0.1).abs() <= 0.05, "{spec}");
        assert_eq!(map, load_map(&spec).unwrap(), "{spec}: same spec, same map");
        draws.push(dirty(&map));
    }
    assert!(
        draws.iter().all(|d| *d != dirty(&base)) && draws[0] != draws[1] && draws[1] != draws[2]
    );
    let s = GenSpec::parse(&format!("{name}:dirt-seed=2")).unwrap();
    assert_eq!(GenSpec::parse(&s.spec()).unwrap(), s);
}

#[test]
fn seed_ranges_expand_to_one_map_per_seed() {
    let specs = auditrl_env::expand_spec("gen:10x10:clusters:seed=3..6").unwrap();
    assert_eq!(
        specs,
        vec![
            "gen:10x10:clusters:seed=3",
            "gen:10x10:clusters:seed=4",
            "gen:10x10:clusters:seed=5"
        ]
    );
    let maps = auditrl_env::load_maps("paper-1, gen:8x8:seed=0..2").unwrap();
    assert_eq!(maps.len(), 3);
    assert_ne!(maps[1], maps[2]);
    assert!(auditrl_env::expand_spec("gen:8x8:seed=5..2").is_err());
    // A dirt-seed range too: every layout under every draw of its dirt.
    let specs = auditrl_env::expand_spec("gen:8x8:floor:seed=1..3:dirt-seed=0..2").unwrap();
    assert_eq!(
        specs,
        vec![
            "gen:8x8:floor:seed=1:dirt-seed=0",
            "gen:8x8:floor:seed=1:dirt-seed=1",
            "gen:8x8:floor:seed=2:dirt-seed=0",
            "gen:8x8:floor:seed=2:dirt-seed=1"
        ]
    );
    let e = auditrl_env::expand_spec("gen:8x8:dirt-seed=3..3").unwrap_err();
    assert!(e.to_string().contains("dirt-seed range"), "{e}");
    assert!(auditrl_env::expand_spec("gen:8x8:seed=0..1000:dirt-seed=0..1000").is_err());
    assert_eq!(
        auditrl_env::expand_spec("paper-2").unwrap(),
        vec!["paper-2"]
    );
}

/// Share of a map's free cells that are dirty.
fn dirty_share(map: &GridMap) -> f64 {
    map.dirty_cells(0.0).count() as f64 / map.free_cells().count() as f64
}

#[test]
fn a_dirt_density_gives_that_share_of_dirty_cells_for_every_model() {
    for model in auditrl_env::dirt::DIRT_MODELS {
        for layout in ["open", "rooms", "corridors"] {
            for d in [0.05, 0.12, 0.3, 0.6] {
                for seed in 0..20 {
                    let spec = format!("gen:16x12:{model}:{layout}:dirt={d}:seed={seed}");
                    let map = load_map(&spec).unwrap();
                    let share = dirty_share(&map);
                    assert!((share - d).abs() <= 0.05, "{spec}: dirty share {share:.3}");
                    assert_eq!(map.dirt(map.start()), 0.0, "{spec}: start is clean");
                    let s = GenSpec::parse(&spec).unwrap();
                    assert_eq!(GenSpec::parse(&s.spec()).unwrap(), s, "{spec}");
                }
            }
        }
    }
}

#[test]
fn the_floor_model_is_mostly_clean_with_dirt_along_walls() {
    let (mut edge, mut edge_dirty, mut inner, mut inner_dirty) = (0, 0, 0, 0);
    for seed in 0..20 {
        let map = load_map(&format!("gen:20x20:floor:seed={seed}")).unwrap();
        let share = dirty_share(&map);
        let d = auditrl_env::dirt::FLOOR_DEFAULT_DENSITY as f64;
        assert!((share - d).abs() <= 0.05, "seed {seed}: {share}");
        for c in map.free_cells() {
            let dirty = map.dirt(c) > 0.0;
            if map.obstacle_neighbours(c) > 0 {
                edge += 1;
                edge_dirty += dirty as usize;
            } else {
                inner += 1;
                inner_dirty += dirty as usize;
            }
        }
    }
    let (e, i) = (
        edge_dirty as f64 / edge as f64,
        inner_dirty as f64 / inner as f64,
    );
    assert!(e > 2.0 * i, "dirt by walls {e:.3}, in the open {i:.3}");
}

#[test]
fn a_map_without_a_density_is_drawn_as_before() {
    // Specs written before densities existed name the same maps: these
    // texts were printed by the generator before `dirt=` was added.
    let before = [
        "; gen:8x8:clusters:open:seed=3\n########\n#S..464#\n#..2696#\n###.464#\n##...2.#\n#......#\n#...#..#\n########\n",
        "; gen:8x8:near-obstacles:rooms:seed=1\n########\n#S758#8#\n#...5#.#\n#7...55#\n#7....6#\n#5.4#9##\n#957948#\n########\n",
        "; gen:8x8:uniform:open:seed=2\n########\n#S3..9.#\n#426...#\n###4...#\n#58....#\n#...1..#\n#.#.#.5#\n########\n",
    ];
    for text in before {
        let spec = text.lines().next().unwrap().trim_start_matches("; ");
        assert_eq!(load_map(spec).unwrap().to_text(), text, "{spec}");
    }
    let map = load_map("gen:20x20:clusters:seed=100").unwrap();
    let with = load_map("gen:20x20:clusters:seed=100:dirt=0.1").unwrap();
    assert_eq!(
        map.obstacles(),
        with.obstacles(),
        "density changes dirt only"
    );
}

#[test]
fn the_held_out_suite_expands_loads_and_is_recognised() {
    let specs = auditrl_env::expand_spec("suite:heldout-v1").unwrap();
    assert_eq!(specs.len(), 49);
    let maps = auditrl_env::load_maps("suite:heldout-v1").unwrap();
    assert_eq!(maps.len(), 49);
    for s in &specs {
        assert_eq!(
            auditrl_env::suite::held_out_in(s),
            Some("heldout-v1"),
            "{s}"
        );
    }
    // Written another way, still held out; a training seed is not.
    assert!(auditrl_env::suite::held_out_in("gen:20x20:open:floor:seed=9001:dirt=0.15").is_some());
    assert!(auditrl_env::suite::held_out_in("gen:20x20:floor:open:dirt=0.15:seed=3").is_none());
    assert!(auditrl_env::suite::held_out_in("paper-1").is_none());
    // A held-out floor plan under other dirt is still held out: the layout
    // is drawn before the dirt, whatever its model, density or seed.
    let plan = "gen:20x20:floor:open:dirt=0.15:seed=9001";
    for other in [
        format!("{plan}:dirt-seed=3"),
        "gen:20x20:uniform:open:seed=9001".into(),
        "gen:20x20:clusters:open:dirt=0.5:seed=9001:dirt-seed=0".into(),
    ] {
        assert_eq!(
            auditrl_env::suite::held_out_in(&other),
            Some("heldout-v1"),
            "{other}"
        );
        let (a, b) = (load_map(plan).unwrap(), load_map(&other).unwrap());
        assert_eq!(a.obstacles(), b.obstacles(), "{other}: one floor plan");
    }
    // The uniform rooms' floor plans are held out under a floor's dirt too;
    // a layout the suite does not have at that size is not.
    assert!(auditrl_env::suite::held_out_in("gen:20x20:floor:rooms:seed=9001").is_some());
    assert!(auditrl_env::suite::held_out_in("gen:20x20:floor:corridors:seed=9001").is_none());
    // The SLAM map's floor plan is held out whatever its dirt or cell size.
    let office = concat!(env!("CARGO_MANIFEST_DIR"), "/maps/ros/office.yaml");
    assert!(auditrl_env::suite::held_out_in(office).is_some());
    assert!(auditrl_env::suite::held_out_in(&format!("{office}@0.25:uniform")).is_some());
    let m = load_map(&format!("{office}:floor:dirt=0.15:seed=9000")).unwrap();
    assert!((dirty_share(&m) - 0.15).abs() <= 0.05);
    let e = load_map(&format!("{office}:sparkly"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("sparkly") && e.contains("floor"), "{e}");
    let e = load_map(&format!("{office}:dirt=2"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("(0, 1]"), "{e}");
}
