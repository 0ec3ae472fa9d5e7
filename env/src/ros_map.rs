//! SLAM maps as ROS `map_server` writes them (`map.yaml` + a PGM image),
//! read with Nav2's semantics, and reduced to the policy's grid.
//!
//! Nav2 (`nav2_map_server`, `map_io`):
//! - `image`: the image path, relative to the YAML file's folder;
//! - `resolution`: metres per pixel;
//! - `origin: [x, y, yaw]`: the pose of the image's lower-left pixel in the
//!   map frame;
//! - `negate`: 0 or 1; a pixel's shade is `value / maxval`, its occupancy
//!   `1 - shade` (white is free), or `shade` when negated;
//! - `occupied_thresh`, `free_thresh`: occupancy `> occupied_thresh` is
//!   occupied, `< free_thresh` free (strict), anything between unknown
//!   (`mode: trinary`, the default; `scale` gives the same three classes
//!   here, since the policy's grid has no costs; `raw` is refused);
//! - image row 0 is the top of the map (the grid's last row).
//!
//! The YAML read is the flat subset map_server writes: `key: value` lines,
//! `#` comments, quoted or bare scalars, and a `[x, y, yaw]` list.
//!
//! Reduction: a grid cell of `cell_size` metres covers a block of pixels; it
//! is an obstacle if any of its pixels is occupied or unknown (or lies
//! outside the image), so the policy never plans through what the SLAM map
//! did not see as free. Free cells the start cannot reach (4-connected) are
//! walled, as the generator does. Dirt comes from a dirt model or a dirt
//! layer (a PGM of the same size as the map image: 0 clean, maxval dirtiest,
//! averaged per cell).

use std::path::{Path, PathBuf};

use nalgebra::{Isometry2, Point2, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::dirt::DirtModel;
use crate::error::MapError;
use crate::map::{Cell, GridMap};

/// A pixel's class.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Occupancy {
    Free,
    Occupied,
    Unknown,
}

/// The fields of a `map.yaml`.
#[derive(Debug, Clone, PartialEq)]
pub struct MapYaml {
    /// The image path, resolved against the YAML file's folder.
    pub image: PathBuf,
    pub resolution: f64,
    pub origin: [f64; 3],
    pub negate: bool,
    pub occupied_thresh: f64,
    pub free_thresh: f64,
}

/// An occupancy grid as map_server publishes it: row 0 at the bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    pub width: usize,
    pub height: usize,
    pub resolution: f64,
    /// The pose of cell (0, 0)'s lower-left corner in the map frame.
    pub origin: Isometry2<f64>,
    /// `width * height`, row 0 = the bottom row of the map.
    pub data: Vec<Occupancy>,
}

/// Where a policy grid lies in the map frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapFrame {
    /// The pose of the grid's lower-left corner (its last row's left edge).
    pub origin: Isometry2<f64>,
    pub cell_size: f64,
    pub rows: usize,
    pub cols: usize,
}

impl MapFrame {
    /// The frame of a plain grid map: its lower-left corner at the origin,
    /// x east, y north (so `pose_of` agrees with `GridMap::cell_centre`).
    pub fn of_grid(map: &GridMap) -> Self {
        Self {
            origin: Isometry2::identity(),
            cell_size: map.cell_size as f64,
            rows: map.rows(),
            cols: map.cols(),
        }
    }

    /// A map-frame position in the grid's own frame (lower-left corner at
    /// 0, 0), where trial tables and plots draw.
    pub fn to_grid(&self, x: f64, y: f64) -> (f64, f64) {
        let p = self.origin.inverse_transform_point(&Point2::new(x, y));
        (p.x, p.y)
    }

    /// The cell under a metric position of the map frame, if on the grid.
    pub fn cell_of(&self, pose: &Isometry2<f64>) -> Option<Cell> {
        let local = self
            .origin
            .inverse_transform_point(&Point2::from(pose.translation.vector));
        let (c, r_from_bottom) = (
            (local.x / self.cell_size).floor(),
            (local.y / self.cell_size).floor(),
        );
        if c < 0.0 || r_from_bottom < 0.0 {
            return None;
        }
        let (c, rb) = (c as usize, r_from_bottom as usize);
        if c >= self.cols || rb >= self.rows {
            return None;
        }
        Some(Cell::new((self.rows - 1 - rb) as u16, c as u16))
    }

    /// The pose at a cell's centre, heading `yaw` (map frame).
    pub fn pose_of(&self, cell: Cell, yaw: f64) -> Isometry2<f64> {
        let local = Point2::new(
            (cell.col as f64 + 0.5) * self.cell_size,
            ((self.rows - 1 - cell.row as usize) as f64 + 0.5) * self.cell_size,
        );
        let p = self.origin * local;
        Isometry2::new(Vector2::new(p.x, p.y), self.origin.rotation.angle() + yaw)
    }
}

fn parse_err(path: &Path, line: usize, column: usize, message: impl Into<String>) -> MapError {
    MapError::parse(&path.display().to_string(), line, column, message)
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> MapError {
    MapError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Reads a `map.yaml`. Errors name the file, the line and the field.
pub fn read_map_yaml(path: &Path) -> Result<MapYaml, MapError> {
    let text = std::fs::read_to_string(path).map_err(|e| io_err(path, e))?;
    let mut image = None;
    let mut resolution = None;
    let mut origin = None;
    let mut negate = false;
    let mut occupied_thresh = 0.65;
    let mut free_thresh = 0.196;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("");
        if line.trim().is_empty() {
            continue;
        }
        let Some((key, value)) = line.split_once(':') else {
            return Err(parse_err(path, i + 1, 1, "expected `key: value`"));
        };
        let key = key.trim();
        let f = YamlField {
            path,
            line: i + 1,
            column: raw.find(value.trim()).map_or(1, |c| c + 1),
            key,
            value: value.trim().trim_matches(|c| c == '"' || c == '\''),
        };
        match key {
            "image" => image = Some(f.value.to_string()),
            "resolution" => resolution = Some(f.positive()?),
            "origin" => origin = Some(f.origin()?),
            "negate" => negate = f.flag()?,
            "occupied_thresh" => occupied_thresh = f.number()?,
            "free_thresh" => free_thresh = f.number()?,
            "mode" => f.mode()?,
            _ => {} // other fields of map_server's format are not needed here
        }
    }
    let missing = |field: &str| MapError::Invalid {
        map: path.display().to_string(),
        message: format!("field `{field}` is missing"),
    };
    if !(0.0..=1.0).contains(&free_thresh)
        || !(0.0..=1.0).contains(&occupied_thresh)
        || free_thresh >= occupied_thresh
    {
        return Err(MapError::Invalid {
            map: path.display().to_string(),
            message: format!(
                "fields `free_thresh` ({free_thresh}) and `occupied_thresh` ({occupied_thresh}): \
                 need 0 <= free_thresh < occupied_thresh <= 1"
            ),
        });
    }
    let image = image.ok_or_else(|| missing("image"))?;
    let image = match Path::new(&image) {
        p if p.is_absolute() => p.to_path_buf(),
        p => path.parent().unwrap_or(Path::new(".")).join(p),
    };
    Ok(MapYaml {
        image,
        resolution: resolution.ok_or_else(|| missing("resolution"))?,
        origin: origin.ok_or_else(|| missing("origin"))?,
        negate,
        occupied_thresh,
        free_thresh,
    })
}

/// One `key: value` line of a map YAML, where it stands for the errors.
struct YamlField<'a> {
    path: &'a Path,
    line: usize,
    column: usize,
    key: &'a str,
    value: &'a str,
}

impl YamlField<'_> {
    fn error(&self, message: impl Into<String>) -> MapError {
        let message = format!("field `{}`: {}", self.key, message.into());
        parse_err(self.path, self.line, self.column, message)
    }

    fn number(&self) -> Result<f64, MapError> {
        (self.value.parse::<f64>().ok())
            .filter(|v| v.is_finite())
            .ok_or_else(|| self.error(format!("expected a number, got {:?}", self.value)))
    }

    fn positive(&self) -> Result<f64, MapError> {
        let v = self.number()?;
        if v <= 0.0 {
            return Err(self.error("must be positive"));
        }
        Ok(v)
    }

    /// `[x, y, yaw]`.
    fn origin(&self) -> Result<[f64; 3], MapError> {
        let parts: Option<Vec<f64>> = (self.value.strip_prefix('['))
            .and_then(|v| v.strip_suffix(']'))
            .and_then(|inner| {
                (inner.split(','))
                    .map(|p| p.trim().parse::<f64>().ok().filter(|x| x.is_finite()))
                    .collect()
            })
            .filter(|v: &Vec<f64>| v.len() == 3);
        let parts = parts.ok_or_else(|| self.error("expected [x, y, yaw]"))?;
        Ok([parts[0], parts[1], parts[2]])
    }

    /// `0`/`1` (or `false`/`true`).
    fn flag(&self) -> Result<bool, MapError> {
        match self.value {
            "0" | "false" => Ok(false),
            "1" | "true" => Ok(true),
            v => Err(self.error(format!("expected 0 or 1, got {v:?}"))),
        }
    }

    fn mode(&self) -> Result<(), MapError> {
        match self.value {
            "trinary" | "scale" => Ok(()),
            v => Err(self.error(format!("{v:?} is not supported (trinary or scale)"))),
        }
    }
}

/// A greyscale PGM (P2 or P5, maxval up to 65535): (width, height, maxval,
/// pixels row-major with row 0 at the top).
pub fn read_pgm(path: &Path) -> Result<(usize, usize, u16, Vec<u16>), MapError> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    let bad = |m: String| MapError::Invalid {
        map: path.display().to_string(),
        message: format!("PGM: {m}"),
    };
    let (fields, pos) = pgm_header(&bytes).ok_or_else(|| bad("the header ends early".into()))?;
    let binary = match fields[0].as_str() {
        "P5" => true,
        "P2" => false,
        m => {
            return Err(bad(format!(
                "magic {m:?}: only greyscale P5 and P2 are read"
            )))
        }
    };
    let num = |s: &str, what: &str| -> Result<usize, MapError> {
        s.parse::<usize>()
            .ok()
            .filter(|&v| v > 0)
            .ok_or_else(|| bad(format!("{what} {s:?} is not a positive integer")))
    };
    let (w, h) = (num(&fields[1], "width")?, num(&fields[2], "height")?);
    let maxval = num(&fields[3], "maxval")?;
    if maxval > 65535 {
        return Err(bad(format!("maxval {maxval} is above 65535")));
    }
    if w.checked_mul(h).is_none_or(|n| n > 100_000_000) {
        return Err(bad(format!("{w} x {h} pixels is too large")));
    }
    let data = &bytes[pos.min(bytes.len())..];
    let pixels = if binary {
        pgm_binary_pixels(data, w, h, maxval)
    } else {
        pgm_text_pixels(data, w, h)
    }
    .map_err(bad)?;
    if let Some(p) = pixels.iter().find(|&&p| p as usize > maxval) {
        return Err(bad(format!("pixel value {p} above maxval {maxval}")));
    }
    Ok((w, h, maxval as u16, pixels))
}

/// The header's four fields (magic, width, height, maxval), separated by
/// whitespace and comments, and where the pixels start (after one
/// whitespace byte); `None` if the file ends first.
fn pgm_header(bytes: &[u8]) -> Option<(Vec<String>, usize)> {
    let mut pos = 0;
    let mut fields = Vec::new();
    while fields.len() < 4 {
        while pos < bytes.len() && (bytes[pos].is_ascii_whitespace() || bytes[pos] == b'#') {
            if bytes[pos] == b'#' {
                while pos < bytes.len() && bytes[pos] != b'\n' {
                    pos += 1;
                }
            } else {
                pos += 1;
            }
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() && bytes[pos] != b'#' {
            pos += 1;
        }
        if start == pos {
            return None;
        }
        fields.push(String::from_utf8_lossy(&bytes[start..pos]).into_owned());
    }
    Some((fields, pos + 1))
}

/// P5's pixels: a byte each below maxval 256, else two, big-endian.
fn pgm_binary_pixels(data: &[u8], w: usize, h: usize, maxval: usize) -> Result<Vec<u16>, String> {
    let n = w * h;
    let per = if maxval < 256 { 1 } else { 2 };
    if data.len() < n * per {
        return Err(format!("{} pixel bytes for {w} x {h}", data.len()));
    }
    Ok(if per == 1 {
        data[..n].iter().map(|&b| b as u16).collect()
    } else {
        data[..2 * n]
            .chunks_exact(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect()
    })
}

/// P2's pixels: numbers separated by whitespace.
fn pgm_text_pixels(data: &[u8], w: usize, h: usize) -> Result<Vec<u16>, String> {
    let n = w * h;
    let v: Vec<u16> = String::from_utf8_lossy(data)
        .split_ascii_whitespace()
        .take(n)
        .map(|t| t.parse::<u16>())
        .collect::<Result<_, _>>()
        .map_err(|_| "a pixel value is not a number".to_string())?;
    if v.len() < n {
        return Err(format!("{} pixel values for {w} x {h}", v.len()));
    }
    Ok(v)
}

/// Loads `map.yaml` and its image as map_server would.
pub fn load_occupancy(yaml: &Path) -> Result<OccupancyGrid, MapError> {
    let meta = read_map_yaml(yaml)?;
    let (width, height, maxval, pixels) = read_pgm(&meta.image)?;
    let mut data = vec![Occupancy::Unknown; width * height];
    for y in 0..height {
        for x in 0..width {
            let shade = pixels[y * width + x] as f64 / maxval as f64;
            let occ = if meta.negate { shade } else { 1.0 - shade };
            let class = if occ > meta.occupied_thresh {
                Occupancy::Occupied
            } else if occ < meta.free_thresh {
                Occupancy::Free
            } else {
                Occupancy::Unknown
            };
            // Image row 0 is the top; grid row 0 is the bottom.
            data[width * (height - y - 1) + x] = class;
        }
    }
    let [ox, oy, oyaw] = meta.origin;
    Ok(OccupancyGrid {
        width,
        height,
        resolution: meta.resolution,
        origin: Isometry2::new(Vector2::new(ox, oy), oyaw),
        data,
    })
}

/// Where dirt comes from for a SLAM map.
#[derive(Debug, Clone)]
pub enum DirtSource {
    /// A dirt model, seeded, at a density (`None`: the model's own).
    Model(DirtModel, u64, Option<f32>),
    /// A PGM of the map image's size: 0 clean, maxval dirtiest.
    Layer(PathBuf),
}

impl OccupancyGrid {
    /// Reduces the grid to `cell_size`-metre cells (see the module docs).
    /// `start`: the robot's start in the map frame (default: the free cell
    /// nearest the grid's lower-left corner, row-major from the bottom).
    pub fn to_grid_map(
        &self,
        name: &str,
        cell_size: f64,
        start: Option<&Isometry2<f64>>,
        dirt: &DirtSource,
    ) -> Result<(GridMap, MapFrame), MapError> {
        if !(cell_size.is_finite() && cell_size >= self.resolution) {
            return Err(MapError::invalid(
                name,
                format!(
                    "cell size {cell_size} m must be at least the map's resolution {} m",
                    self.resolution
                ),
            ));
        }
        let px = cell_size / self.resolution; // pixels per cell side
        let cols = ((self.width as f64) / px).ceil() as usize;
        let rows = ((self.height as f64) / px).ceil() as usize;
        let frame = MapFrame {
            origin: self.origin,
            cell_size,
            rows,
            cols,
        };
        let mut obstacle = self.obstacles(&frame, px);
        let start_cell = start_cell(name, &frame, &obstacle, start)?;
        wall_unreachable(&mut obstacle, start_cell, rows, cols);
        let levels = match dirt {
            DirtSource::Layer(path) => self.dirt_layer(name, path, &frame, px, &obstacle)?,
            _ => vec![0.0f32; rows * cols],
        };
        let mut map = GridMap::new(name, rows, cols, obstacle, levels, start_cell)?;
        map.cell_size = cell_size as f32;
        if let DirtSource::Model(model, seed, density) = dirt {
            model.apply_at(&mut map, *density, &mut ChaCha8Rng::seed_from_u64(*seed));
        }
        Ok((map, frame))
    }

    /// Row-major obstacle flags of the grid: a cell is free only when every
    /// pixel of its block is free (a block past the image's edge is not).
    fn obstacles(&self, frame: &MapFrame, px: f64) -> Vec<bool> {
        let (rows, cols) = (frame.rows, frame.cols);
        let mut obstacle = vec![true; rows * cols];
        for rb in 0..rows {
            for c in 0..cols {
                let (x0, x1, y0, y1) = block(px, rb, c);
                let inside = x1 <= self.width && y1 <= self.height;
                let all_free = inside
                    && (y0..y1).all(|y| {
                        (x0..x1).all(|x| self.data[y * self.width + x] == Occupancy::Free)
                    });
                obstacle[(rows - 1 - rb) * cols + c] = !all_free;
            }
        }
        obstacle
    }

    /// Each free cell's dirt: the mean of its block's pixels in the layer
    /// (a PGM of the map's size), rounded to tenths.
    fn dirt_layer(
        &self,
        name: &str,
        path: &Path,
        frame: &MapFrame,
        px: f64,
        obstacle: &[bool],
    ) -> Result<Vec<f32>, MapError> {
        let (w, h, maxval, pixels) = read_pgm(path)?;
        if (w, h) != (self.width, self.height) {
            return Err(MapError::invalid(
                name,
                format!(
                    "dirt layer {} is {w} x {h}, the map {} x {}",
                    path.display(),
                    self.width,
                    self.height
                ),
            ));
        }
        let (rows, cols) = (frame.rows, frame.cols);
        let mut levels = vec![0.0f32; rows * cols];
        for rb in 0..rows {
            for c in 0..cols {
                let i = (rows - 1 - rb) * cols + c;
                if obstacle[i] {
                    continue;
                }
                let (x0, x1, y0, y1) = block(px, rb, c);
                let mut sum = 0.0;
                for y in y0..y1 {
                    for x in x0..x1 {
                        // The layer is an image: its row 0 is the top.
                        sum += pixels[(h - 1 - y) * w + x] as f64 / maxval as f64;
                    }
                }
                let mean = sum / ((y1 - y0) * (x1 - x0)) as f64;
                levels[i] = ((mean * 10.0).round() / 10.0) as f32;
            }
        }
        Ok(levels)
    }
}

/// The pixel block (x0, x1, y0, y1) of the cell in grid column `c`, row
/// `rb` counted from the bottom, at `px` pixels a cell side.
fn block(px: f64, rb: usize, c: usize) -> (usize, usize, usize, usize) {
    let x0 = (c as f64 * px).floor() as usize;
    let x1 = (((c + 1) as f64 * px).ceil() as usize).max(x0 + 1);
    let y0 = (rb as f64 * px).floor() as usize;
    let y1 = (((rb + 1) as f64 * px).ceil() as usize).max(y0 + 1);
    (x0, x1, y0, y1)
}

/// The start: the free cell under `start`, or without one the first free
/// cell from the top row down.
fn start_cell(
    name: &str,
    frame: &MapFrame,
    obstacle: &[bool],
    start: Option<&Isometry2<f64>>,
) -> Result<Cell, MapError> {
    let (rows, cols) = (frame.rows, frame.cols);
    let Some(p) = start else {
        return (0..rows)
            .rev()
            .flat_map(|r| (0..cols).map(move |c| (r, c)))
            .find(|&(r, c)| !obstacle[r * cols + c])
            .map(|(r, c)| Cell::new(r as u16, c as u16))
            .ok_or_else(|| MapError::invalid(name, "no free cell at this cell size"));
    };
    let (x, y) = (p.translation.x, p.translation.y);
    let c = frame
        .cell_of(p)
        .ok_or_else(|| MapError::invalid(name, format!("start ({x:.2}, {y:.2}) is off the map")))?;
    if obstacle[c.row as usize * cols + c.col as usize] {
        let message = format!("start ({x:.2}, {y:.2}) is not in a free cell");
        return Err(MapError::invalid(name, message));
    }
    Ok(c)
}

/// Walls every cell the start cannot reach by 4-neighbour moves.
fn wall_unreachable(obstacle: &mut [bool], start: Cell, rows: usize, cols: usize) {
    let mut seen = vec![false; rows * cols];
    let mut stack = vec![start];
    seen[start.row as usize * cols + start.col as usize] = true;
    while let Some(c) = stack.pop() {
        for (dr, dc) in [(-1i32, 0i32), (1, 0), (0, -1), (0, 1)] {
            let (r, cc) = (c.row as i32 + dr, c.col as i32 + dc);
            if r < 0 || cc < 0 || r >= rows as i32 || cc >= cols as i32 {
                continue;
            }
            let i = r as usize * cols + cc as usize;
            if !obstacle[i] && !seen[i] {
                seen[i] = true;
                stack.push(Cell::new(r as u16, cc as u16));
            }
        }
    }
    for (o, s) in obstacle.iter_mut().zip(&seen) {
        *o = *o || !*s;
    }
}
