//! ROS map_server maps on hand-made PGMs: Nav2's thresholds (strict),
//! negate, flipped rows, origin and the reduction to the policy grid.

use std::f64::consts::FRAC_PI_2;
use std::path::{Path, PathBuf};

use auditrl_env::ros_map::{
    load_occupancy, read_map_yaml, DirtSource, MapFrame, Occupancy, OccupancyGrid,
};
use auditrl_env::{Cell, DirtModel};
use nalgebra::{Isometry2, Vector2};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("auditrl-rosmap-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("img")).unwrap();
    d
}

/// Writes `img/map.pgm` (P2, rows top first) and `map.yaml`.
fn write_map(d: &Path, maxval: u16, rows: &[&[u16]], yaml_extra: &str) -> PathBuf {
    let (w, h) = (rows[0].len(), rows.len());
    let mut pgm = format!("P2\n# made by hand\n{w} {h}\n{maxval}\n");
    for r in rows {
        pgm += &r
            .iter()
            .map(|v| v.to_string())
            .collect::<Vec<_>>()
            .join(" ");
        pgm += "\n";
    }
    std::fs::write(d.join("img/map.pgm"), pgm).unwrap();
    let yaml = d.join("map.yaml");
    std::fs::write(
        &yaml,
        format!("image: img/map.pgm\nresolution: 0.5\norigin: [2.0, 3.0, 0.0]\n{yaml_extra}"),
    )
    .unwrap();
    yaml
}

use Occupancy::{Free as F, Occupied as O, Unknown as U};

#[test]
fn thresholds_are_strict_and_negate_flips_the_shade() {
    let d = dir("thresh");
    // maxval 4: shades 0, .25, .5, .75, 1 are exact in binary.
    let yaml = write_map(
        &d,
        4,
        &[&[0, 1, 2, 3, 4]],
        "negate: 0\noccupied_thresh: 0.75\nfree_thresh: 0.25\n",
    );
    let g = load_occupancy(&yaml).unwrap();
    // occupancy = 1 - shade: 1 (occupied), .75 (= thresh: unknown), .5,
    // .25 (= free thresh: unknown), 0 (free).
    assert_eq!(g.data, vec![O, U, U, U, F]);
    std::fs::write(
        &yaml,
        "image: img/map.pgm\nresolution: 0.5\norigin: [2.0, 3.0, 0.0]\nnegate: 1\noccupied_thresh: 0.7\nfree_thresh: 0.3\n",
    )
    .unwrap();
    let g = load_occupancy(&yaml).unwrap();
    assert_eq!(g.data, vec![F, F, U, O, O]);
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn image_row_zero_is_the_top_and_the_origin_is_the_lower_left_pixel() {
    let d = dir("rows");
    // Top row black (occupied), bottom row white (free); default thresholds.
    let yaml = write_map(&d, 255, &[&[0, 0, 0], &[255, 255, 255]], "");
    let g = load_occupancy(&yaml).unwrap();
    assert_eq!((g.width, g.height), (3, 2));
    assert_eq!(
        &g.data[..3],
        &[F, F, F],
        "grid row 0 is the image's last row"
    );
    assert_eq!(&g.data[3..], &[O, O, O]);
    assert_eq!(g.origin.translation.vector, Vector2::new(2.0, 3.0));

    // Reduced at the resolution: the free row is the grid's last (south) row.
    let (map, frame) = g
        .to_grid_map(
            "rows",
            0.5,
            None,
            &DirtSource::Model(DirtModel::Uniform, 1, None),
        )
        .unwrap();
    assert_eq!((map.rows(), map.cols()), (2, 3));
    assert!(map.is_obstacle(Cell::new(0, 0)) && !map.is_obstacle(Cell::new(1, 2)));
    assert_eq!(map.start(), Cell::new(1, 0));
    // The lower-left pixel's lower-left corner is the origin.
    let at = |x: f64, y: f64| frame.cell_of(&Isometry2::new(Vector2::new(x, y), 0.0));
    assert_eq!(at(2.01, 3.01), Some(Cell::new(1, 0)));
    assert_eq!(at(3.49, 3.99), Some(Cell::new(0, 2)));
    assert_eq!(at(1.99, 3.1), None);
    assert_eq!(at(2.1, 4.01), None);
    let p = frame.pose_of(Cell::new(1, 2), 0.3);
    assert!((p.translation.vector - Vector2::new(3.25, 3.25)).norm() < 1e-12);
    assert!((p.rotation.angle() - 0.3).abs() < 1e-12);
    assert_eq!(frame.cell_of(&p), Some(Cell::new(1, 2)));
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn a_rotated_origin_maps_poses_both_ways() {
    let frame = MapFrame {
        origin: Isometry2::new(Vector2::new(1.0, 1.0), FRAC_PI_2),
        cell_size: 1.0,
        rows: 2,
        cols: 3,
    };
    // Grid x runs along the map frame's y.
    let p = frame.pose_of(Cell::new(1, 0), 0.0);
    assert!((p.translation.vector - Vector2::new(0.5, 1.5)).norm() < 1e-12);
    for r in 0..2 {
        for c in 0..3 {
            let cell = Cell::new(r, c);
            assert_eq!(frame.cell_of(&frame.pose_of(cell, 1.0)), Some(cell));
        }
    }
}

#[test]
fn a_cell_is_an_obstacle_if_any_pixel_is_not_free_and_pockets_are_walled() {
    let d = dir("reduce");
    let w = 255;
    // 6 x 4 pixels, cells of 2 x 2 pixels: 3 x 2 cells. One unknown pixel
    // (128) spoils the top-middle cell; the top-right cell is free but cut
    // off from the rest by it and by the occupied bottom-right cell.
    let yaml = write_map(
        &d,
        255,
        &[
            &[w, w, 128, w, w, w],
            &[w, w, w, w, w, w],
            &[w, w, w, w, 0, w],
            &[w, w, w, w, w, w],
        ],
        "",
    );
    let g: OccupancyGrid = load_occupancy(&yaml).unwrap();
    let layer = d.join("dirt.pgm");
    // Dirt layer: the bottom-left cell's four pixels average 0.5.
    std::fs::write(
        &layer,
        "P2\n6 4\n10\n0 0 0 0 0 0\n0 0 0 0 0 0\n10 0 0 0 0 0\n10 0 0 0 0 0\n",
    )
    .unwrap();
    let (map, _) = g
        .to_grid_map("reduce", 1.0, None, &DirtSource::Layer(layer))
        .unwrap();
    assert_eq!((map.rows(), map.cols()), (2, 3));
    let grid: Vec<bool> = map.cells().map(|c| map.is_obstacle(c)).collect();
    assert_eq!(grid, vec![false, true, true, false, false, true]);
    assert_eq!(map.dirt(Cell::new(1, 0)), 0.5);
    assert_eq!(map.cell_size, 1.0);
    // A start in an obstacle cell, or off the map, is refused.
    let e = g
        .to_grid_map(
            "reduce",
            1.0,
            Some(&Isometry2::new(Vector2::new(3.5, 4.5), 0.0)),
            &DirtSource::Model(DirtModel::Uniform, 0, None),
        )
        .unwrap_err();
    assert!(e.to_string().contains("not in a free cell"), "{e}");
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn malformed_yaml_and_pgm_name_the_file_and_the_field() {
    let d = dir("bad");
    let yaml = write_map(&d, 255, &[&[255]], "");
    let cases = [
        (
            "image: img/map.pgm\norigin: [0, 0, 0]\n",
            "field `resolution` is missing",
        ),
        (
            "image: img/map.pgm\nresolution: fast\norigin: [0, 0, 0]\n",
            "map.yaml:2:13: field `resolution`",
        ),
        (
            "image: img/map.pgm\nresolution: 0.05\norigin: [0, 0]\n",
            "map.yaml:3:9: field `origin`",
        ),
        (
            "image: img/map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: maybe\n",
            "field `negate`",
        ),
        (
            "image: img/map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nmode: raw\n",
            "field `mode`",
        ),
        (
            "image: img/map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nfree_thresh: 0.9\n",
            "free_thresh",
        ),
        ("just text\n", "map.yaml:1:1: expected `key: value`"),
    ];
    for (text, want) in cases {
        std::fs::write(&yaml, text).unwrap();
        let e = read_map_yaml(&yaml).unwrap_err().to_string();
        assert!(e.contains(want), "{text:?}: {e}");
    }
    std::fs::write(
        &yaml,
        "image: img/map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n",
    )
    .unwrap();
    for (pgm, want) in [
        ("P2\n3 2\n255\n1 2 3\n", "3 pixel values for 3 x 2"),
        ("P6\n1 1\n255\n", "only greyscale"),
        ("P2\n1 1\n", "header ends early"),
        ("P2\n1 1\n10\n11\n", "above maxval"),
        ("P5\n2 2\n255\nab", "2 pixel bytes for 2 x 2"),
        ("P5\n2 2\n300\nabcdef", "6 pixel bytes for 2 x 2"),
        ("P5\n0 2\n255\n", "width \"0\" is not a positive integer"),
        ("P5\n2 2\n70000\n", "maxval 70000 is above 65535"),
    ] {
        std::fs::write(d.join("img/map.pgm"), pgm).unwrap();
        let e = load_occupancy(&yaml).unwrap_err().to_string();
        assert!(e.contains("map.pgm") && e.contains(want), "{pgm:?}: {e}");
    }
    std::fs::remove_file(d.join("img/map.pgm")).unwrap();
    let e = load_occupancy(&yaml).unwrap_err().to_string();
    assert!(e.contains("map.pgm"), "{e}");
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn binary_pgm_reads_like_ascii() {
    let d = dir("p5");
    let yaml = write_map(&d, 255, &[&[0, 255], &[255, 0]], "");
    let ascii = load_occupancy(&yaml).unwrap();
    let mut p5 = b"P5\n2 2\n255\n".to_vec();
    p5.extend_from_slice(&[0, 255, 255, 0]);
    std::fs::write(d.join("img/map.pgm"), p5).unwrap();
    assert_eq!(load_occupancy(&yaml).unwrap(), ascii);
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn the_shipped_example_loads_as_a_valid_grid() {
    let yaml = concat!(env!("CARGO_MANIFEST_DIR"), "/maps/ros/office.yaml");
    let g = load_occupancy(Path::new(yaml)).unwrap();
    assert_eq!((g.width, g.height, g.resolution), (120, 80, 0.05));
    // map_server's grey 205 (occupancy 0.196) is unknown, not free: the
    // comparison with free_thresh 0.196 is strict.
    assert_eq!(g.data[(80 - 10) * 120 + 105], Occupancy::Unknown);
    let m = auditrl_env::load_map(yaml).unwrap();
    assert_eq!((m.rows(), m.cols(), m.cell_size), (8, 12, 0.5));
    assert!(
        m.is_obstacle(Cell::new(1, 10)),
        "the unseen corner is not free"
    );
    let fine = auditrl_env::load_map(&format!("{yaml}@0.25")).unwrap();
    assert_eq!((fine.rows(), fine.cols()), (16, 24));
    assert!(auditrl_env::load_map(&format!("{yaml}@big")).is_err());
}

#[test]
fn a_map_spec_with_its_frame_and_a_dirt_layer() {
    let yaml = concat!(env!("CARGO_MANIFEST_DIR"), "/maps/ros/office.yaml");
    // The frame of office.yaml: origin (-1, -2); a cell centre and back.
    let (m, frame) = auditrl_env::load_map_framed(yaml, None).unwrap();
    let p = frame.pose_of(Cell::new(7, 0), 0.0);
    assert!((p.translation.x - -0.75).abs() < 1e-9 && (p.translation.y - -1.75).abs() < 1e-9);
    assert_eq!(frame.cell_of(&p), Some(Cell::new(7, 0)));
    assert_eq!(frame.to_grid(-0.75, -1.75), (0.25, 0.25));
    // A dirt layer: the left half dirtiest, the right half clean.
    let d = dir("layer");
    let mut pgm = String::from("P2\n120 80\n255\n");
    for _ in 0..80 {
        let row: Vec<&str> = (0..120).map(|x| if x < 60 { "255" } else { "0" }).collect();
        pgm += &row.join(" ");
        pgm += "\n";
    }
    let layer = d.join("dirt.pgm");
    std::fs::write(&layer, pgm).unwrap();
    let (dirty, _) = auditrl_env::load_map_framed(yaml, Some(&layer)).unwrap();
    for c in dirty.free_cells() {
        let want = if c.col < 6 { 1.0 } else { 0.0 };
        assert_eq!(dirty.dirt(c), want, "{c}");
    }
    assert_eq!(dirty.free_cells().count(), m.free_cells().count());
    // A grid map has its own dirt: a layer is refused, by name.
    let e = auditrl_env::load_map_framed("paper-1", Some(&layer)).unwrap_err();
    assert!(e.to_string().contains("goes with a ROS map"), "{e}");
    // Plain maps: the grid's lower-left corner is the origin.
    let (p1, f1) = auditrl_env::load_map_framed("paper-1", None).unwrap();
    let c = Cell::new(1, 2);
    let (x, y) = p1.cell_centre(c);
    let q = f1.pose_of(c, 0.0);
    assert_eq!((q.translation.x as f32, q.translation.y as f32), (x, y));
    let _ = std::fs::remove_dir_all(d);
}
