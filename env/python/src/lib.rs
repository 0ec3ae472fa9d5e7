//! `auditrl._auditrl`: the native core of the Python package. The
//! Gymnasium and PettingZoo classes (`python/auditrl/`) wrap these:
//!
//! - [`Env`]: one robot (`auditrl::AuditEnv`);
//! - [`VecCore`]: N envs, or N fleets of robots, stepped in one call, whose
//!   observations, rewards and flags are numpy views of the Rust buffers
//!   (no copy per step; the next step overwrites them).
//!
//! Every error the CLI names (bad map, unknown config field, action out of
//! range) is raised as a `ValueError` with the CLI's message.

use std::sync::Arc;

use auditrl_env::{load_map, load_maps, ActionSet, AuditEnv, EnvConfig, ObservationLayout, VecEnv};
use numpy::ndarray::{ArrayView1, ArrayView2};
use numpy::{PyArray1, PyArray2, PyReadonlyArray1};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// The env config from, in this order: the defaults, a TOML file (as
/// `--env-config`), a JSON object of the same fields, then the action set
/// and observation layout (as `--action-set`, `--observation`).
fn resolve_config(
    config_file: Option<&str>,
    config_json: Option<&str>,
    action_set: Option<&str>,
    observation: Option<&str>,
) -> PyResult<EnvConfig> {
    let mut c = match config_file {
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| value_error(format!("{p}: {e}")))?;
            toml::from_str::<EnvConfig>(&text).map_err(|e| value_error(format!("{p}: {e}")))?
        }
        None => EnvConfig::default(),
    };
    if let Some(j) = config_json {
        // Fields given here lay over the file's: merge as JSON objects.
        let mut base = serde_json::to_value(c).map_err(value_error)?;
        let over: serde_json::Value =
            serde_json::from_str(j).map_err(|e| value_error(format!("config: {e}")))?;
        merge(&mut base, over);
        c = serde_json::from_value(base).map_err(|e| value_error(format!("config: {e}")))?;
    }
    if let Some(s) = action_set {
        c.action_set = ActionSet::parse(s).map_err(value_error)?;
    }
    if let Some(s) = observation {
        c.observation = s.parse::<ObservationLayout>().map_err(value_error)?;
    }
    c.validate().map_err(value_error)?;
    Ok(c)
}

/// `over`'s fields written into `base`, tables merged field by field.
fn merge(base: &mut serde_json::Value, over: serde_json::Value) {
    match (base, over) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) if slot.is_object() && v.is_object() => merge(slot, v),
                    _ => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, o) => *b = o,
    }
}

/// What `Env.step` returns: observation, reward, terminated, truncated,
/// info (JSON).
type StepResult<'py> = (Bound<'py, PyArray1<f32>>, f32, bool, bool, String);

/// One robot on one map.
#[pyclass(module = "auditrl._auditrl")]
struct Env {
    env: AuditEnv,
    mask: Vec<bool>,
}

#[pymethods]
impl Env {
    #[new]
    #[pyo3(signature = (map, config_file=None, config_json=None, action_set=None, observation=None))]
    fn new(
        map: &str,
        config_file: Option<&str>,
        config_json: Option<&str>,
        action_set: Option<&str>,
        observation: Option<&str>,
    ) -> PyResult<Self> {
        let config = resolve_config(config_file, config_json, action_set, observation)?;
        let map = Arc::new(load_map(map).map_err(value_error)?);
        let env = AuditEnv::new(map, config).map_err(value_error)?;
        let mask = vec![true; env.num_actions()];
        Ok(Self { env, mask })
    }

    /// Starts an episode (seeded, or continuing the sensor's random stream
    /// when `seed` is None); returns its first observation.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_slice(py, self.env.reset(seed))
    }

    /// One step: (observation, reward, terminated, truncated, info as the
    /// JSON `auditrl env step` prints).
    fn step<'py>(&mut self, py: Python<'py>, action: i64) -> PyResult<StepResult<'py>> {
        let a = usize::try_from(action).map_err(|_| {
            value_error(format!(
                "action {action} is out of range (0 to {})",
                self.env.num_actions() - 1
            ))
        })?;
        let t = self.env.step(a).map_err(value_error)?;
        let info = serde_json::to_string(&t.info).map_err(value_error)?;
        Ok((
            PyArray1::from_slice(py, t.obs),
            t.reward,
            t.terminated,
            t.truncated,
            info,
        ))
    }

    /// The actions allowed now (all, unless the config masks actions).
    fn action_masks<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyArray1<bool>> {
        self.env.core().action_mask(&mut self.mask);
        PyArray1::from_slice(py, &self.mask)
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }
    #[getter]
    fn num_actions(&self) -> usize {
        self.env.num_actions()
    }
    /// The robot's cell, (row, col).
    #[getter]
    fn position(&self) -> (u16, u16) {
        let c = self.env.position();
        (c.row, c.col)
    }
    /// The resolved env config, as JSON.
    #[getter]
    fn config_json(&self) -> PyResult<String> {
        serde_json::to_string(self.env.config()).map_err(value_error)
    }
    #[getter]
    fn map_name(&self) -> String {
        self.env.map().name.clone()
    }
    /// The map as `auditrl env show` prints its grid.
    fn render_text(&self) -> String {
        let map = self.env.map();
        let here = self.env.position();
        let mut s = String::new();
        for r in 0..map.rows() {
            for c in 0..map.cols() {
                let cell = auditrl_env::Cell::new(r as u16, c as u16);
                s.push(if cell == here {
                    'R'
                } else {
                    map.cell_char(cell)
                });
            }
            s.push('\n');
        }
        s
    }
}

/// N envs (or N fleets of `robots` robots) stepped in one call.
#[pyclass(module = "auditrl._auditrl")]
struct VecCore {
    env: VecEnv,
    actions: Vec<usize>,
    masks: Vec<bool>,
    /// Envs whose episode ended in the last step.
    ended: Vec<bool>,
    infos: InfoColumns,
}

/// The last step's info of every env, one column per field: Gymnasium's
/// vector infos (`final_info["reward"][i]` ...), filled in place.
#[derive(Default)]
struct InfoColumns {
    /// `(name, values)`; nested fields as `parent.child`.
    f32s: Vec<(&'static str, Vec<f32>)>,
    i64s: Vec<(&'static str, Vec<i64>)>,
    bools: Vec<(&'static str, Vec<bool>)>,
}

impl InfoColumns {
    fn new(n: usize) -> Self {
        let f = |names: &[&'static str]| names.iter().map(|&k| (k, vec![0.0; n])).collect();
        let i = |names: &[&'static str]| names.iter().map(|&k| (k, vec![0; n])).collect();
        let b = |names: &[&'static str]| names.iter().map(|&k| (k, vec![false; n])).collect();
        Self {
            f32s: f(&[
                "score",
                "seconds",
                "reward",
                "episode_reward",
                "terms.dirt",
                "terms.unique",
                "terms.collision",
                "terms.clean_sample",
            ]),
            i64s: i(&[
                "step",
                "from.row",
                "from.col",
                "waypoint.row",
                "waypoint.col",
                "action.movement",
            ]),
            bools: b(&[
                "action.sample",
                "collided",
                "unique",
                "truly_dirty",
                "terminated",
                "truncated",
            ]),
        }
    }

    /// Env `i`'s columns from its step info (score NaN when it did not sample).
    fn set(&mut self, i: usize, x: &auditrl_env::StepInfo) {
        let f = [
            x.score.unwrap_or(f32::NAN),
            x.seconds,
            x.reward,
            x.episode_reward,
            x.terms.dirt,
            x.terms.unique,
            x.terms.collision,
            x.terms.clean_sample,
        ];
        for ((_, col), v) in self.f32s.iter_mut().zip(f) {
            col[i] = v;
        }
        let n = [
            x.step as i64,
            x.from.row as i64,
            x.from.col as i64,
            x.waypoint.row as i64,
            x.waypoint.col as i64,
            x.action.movement as i64,
        ];
        for ((_, col), v) in self.i64s.iter_mut().zip(n) {
            col[i] = v;
        }
        let b = [
            x.action.sample,
            x.collided,
            x.unique,
            x.truly_dirty,
            x.terminated,
            x.truncated,
        ];
        for ((_, col), v) in self.bools.iter_mut().zip(b) {
            col[i] = v;
        }
    }
}

#[pymethods]
impl VecCore {
    #[new]
    #[pyo3(signature = (maps, num_envs, robots=1, config_file=None, config_json=None, action_set=None, observation=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        maps: &str,
        num_envs: usize,
        robots: usize,
        config_file: Option<&str>,
        config_json: Option<&str>,
        action_set: Option<&str>,
        observation: Option<&str>,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(value_error("num_envs: needs 1 or more"));
        }
        let config = resolve_config(config_file, config_json, action_set, observation)?;
        let maps: Vec<_> = load_maps(maps)
            .map_err(value_error)?
            .into_iter()
            .map(Arc::new)
            .collect();
        if maps.is_empty() {
            return Err(value_error("maps: no map named"));
        }
        let env = VecEnv::new_fleet(&maps, num_envs, robots, config).map_err(value_error)?;
        let n = env.num_envs();
        let na = env.num_actions();
        Ok(Self {
            env,
            actions: vec![0; n],
            masks: vec![true; n * na],
            ended: vec![false; n],
            infos: InfoColumns::new(n),
        })
    }

    /// Resets every env; env i's sensor is seeded from (seed, i).
    fn reset(&mut self, seed: u64) {
        self.env.reset(seed);
        self.ended.fill(false);
    }

    /// Steps every env with its action (an int64 array, one per env);
    /// returns how many envs ended an episode (and were reset).
    fn step(&mut self, actions: PyReadonlyArray1<i64>) -> PyResult<usize> {
        let a = actions.as_slice().map_err(value_error)?;
        let n = self.actions.len();
        if a.len() != n {
            return Err(value_error(format!(
                "actions: {} actions for {n} envs",
                a.len()
            )));
        }
        for (i, (slot, &v)) in self.actions.iter_mut().zip(a).enumerate() {
            *slot = usize::try_from(v).map_err(|_| {
                value_error(format!(
                    "env {i}: action {v} is out of range (0 to {})",
                    self.env.num_actions() - 1
                ))
            })?;
        }
        self.env.step(&self.actions).map_err(value_error)?;
        let mut done = 0;
        for i in 0..n {
            let e = self.env.terminated()[i] || self.env.truncated()[i];
            self.ended[i] = e;
            if e {
                done += 1;
                if let Some(info) = &self.env.infos()[i] {
                    self.infos.set(i, info);
                }
            }
        }
        Ok(done)
    }

    /// `num_envs x obs_dim` view of the observations (updated in place).
    fn observations<'py>(slf: Bound<'py, Self>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        rows_view(slf, VecEnv::observations)
    }

    /// `num_envs x obs_dim` view of the observations each env ended its
    /// last episode on (the rows of envs that just ended are meaningful).
    fn final_observations<'py>(slf: Bound<'py, Self>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        rows_view(slf, VecEnv::final_observations)
    }

    fn rewards<'py>(slf: Bound<'py, Self>) -> Bound<'py, PyArray1<f32>> {
        let s = slf.borrow().env.rewards().as_ptr_range();
        view1(slf.into_any(), s)
    }
    fn terminated<'py>(slf: Bound<'py, Self>) -> Bound<'py, PyArray1<bool>> {
        let s = slf.borrow().env.terminated().as_ptr_range();
        view1(slf.into_any(), s)
    }
    fn truncated<'py>(slf: Bound<'py, Self>) -> Bound<'py, PyArray1<bool>> {
        let s = slf.borrow().env.truncated().as_ptr_range();
        view1(slf.into_any(), s)
    }

    /// Which envs ended an episode in the last step (a view).
    fn ended<'py>(slf: Bound<'py, Self>) -> Bound<'py, PyArray1<bool>> {
        let s = slf.borrow().ended.as_ptr_range();
        view1(slf.into_any(), s)
    }

    /// The final step's info of the envs that just ended, one view per
    /// field (`name -> array`, nested fields as `parent.child`; rows of
    /// other envs hold older values): read with `ended()`.
    fn info_columns<'py>(slf: Bound<'py, Self>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        let py = slf.py();
        let d = pyo3::types::PyDict::new(py);
        let me = slf.borrow();
        for (k, v) in &me.infos.f32s {
            d.set_item(*k, view1(slf.clone().into_any(), v.as_ptr_range()))?;
        }
        for (k, v) in &me.infos.i64s {
            d.set_item(*k, view1(slf.clone().into_any(), v.as_ptr_range()))?;
        }
        for (k, v) in &me.infos.bools {
            d.set_item(*k, view1(slf.clone().into_any(), v.as_ptr_range()))?;
        }
        Ok(d)
    }

    /// The allowed actions of every env, `num_envs x num_actions` (a view,
    /// refreshed by each call).
    fn action_masks<'py>(slf: Bound<'py, Self>) -> PyResult<Bound<'py, PyArray2<bool>>> {
        let (n, na, ptr) = {
            let mut me = slf.borrow_mut();
            let me = &mut *me;
            me.env.action_masks(&mut me.masks);
            (me.env.num_envs(), me.env.num_actions(), me.masks.as_ptr())
        };
        let view = unsafe { ArrayView2::from_shape_ptr((n, na), ptr) };
        // SAFETY: `masks` is allocated once and never resized; the array
        // keeps `slf` alive.
        Ok(unsafe { PyArray2::borrow_from_array(&view, slf.into_any()) })
    }

    /// The last step's info of env `i` as JSON (None before its first step).
    fn info(&self, i: usize) -> PyResult<Option<String>> {
        match self.env.infos().get(i) {
            None => Err(value_error(format!(
                "env {i}: there are {} envs",
                self.env.num_envs()
            ))),
            Some(None) => Ok(None),
            Some(Some(info)) => serde_json::to_string(info).map(Some).map_err(value_error),
        }
    }

    /// Each env's cell, (row, col).
    fn positions(&self) -> Vec<(u16, u16)> {
        self.env
            .envs()
            .iter()
            .map(|e| (e.position().row, e.position().col))
            .collect()
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.env.num_envs()
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }
    #[getter]
    fn num_actions(&self) -> usize {
        self.env.num_actions()
    }
    #[getter]
    fn robots(&self) -> usize {
        self.env.robots()
    }
}

/// A `num_envs x obs_dim` view of the buffer `rows` picks of the VecEnv.
fn rows_view<'py>(
    slf: Bound<'py, VecCore>,
    rows: fn(&VecEnv) -> &[f32],
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let (n, d, ptr) = {
        let me = slf.borrow();
        (me.env.num_envs(), me.env.obs_dim(), rows(&me.env).as_ptr())
    };
    view2(slf.into_any(), ptr, n, d)
}

/// A 2-d f32 view of `n x d` floats at `ptr`, owned by `owner`.
fn view2<'py>(
    owner: Bound<'py, PyAny>,
    ptr: *const f32,
    n: usize,
    d: usize,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    // SAFETY: the buffer (a VecEnv's, allocated once and never resized)
    // lives as long as `owner`, which the array keeps alive.
    let view = unsafe { ArrayView2::from_shape_ptr((n, d), ptr) };
    Ok(unsafe { PyArray2::borrow_from_array(&view, owner) })
}

/// A 1-d view of the elements in `range`, owned by `owner`.
fn view1<'py, T: numpy::Element>(
    owner: Bound<'py, PyAny>,
    range: std::ops::Range<*const T>,
) -> Bound<'py, PyArray1<T>> {
    // SAFETY: as for `view2`.
    let len = unsafe { range.end.offset_from(range.start) } as usize;
    let view = unsafe { ArrayView1::from_shape_ptr(len, range.start) };
    unsafe { PyArray1::borrow_from_array(&view, owner) }
}

/// A map with its dirt and its metric frame (as `deploy` and `sim-robot`
/// read it): what a robot bridge in Python needs to emulate a robot.
#[pyclass(module = "auditrl._auditrl")]
struct Map {
    map: auditrl_env::GridMap,
    frame: auditrl_env::ros_map::MapFrame,
}

#[pymethods]
impl Map {
    #[new]
    fn new(spec: &str) -> PyResult<Self> {
        let (map, frame) = auditrl_env::load_map_framed(spec, None).map_err(value_error)?;
        Ok(Self { map, frame })
    }
    #[getter]
    fn rows(&self) -> usize {
        self.map.rows()
    }
    #[getter]
    fn cols(&self) -> usize {
        self.map.cols()
    }
    #[getter]
    fn cell_size(&self) -> f64 {
        self.frame.cell_size
    }
    /// Refuses a cell off the map, by name.
    fn check(&self, row: u16, col: u16) -> PyResult<(u16, u16)> {
        if self.map.contains(auditrl_env::Cell::new(row, col)) {
            Ok((row, col))
        } else {
            Err(value_error(format!(
                "cell (row {row}, col {col}) is off the {} x {} map",
                self.map.rows(),
                self.map.cols()
            )))
        }
    }
    /// The cell's dirt level in [0, 1] (0 for a clean cell).
    fn dirt(&self, row: u16, col: u16) -> PyResult<f32> {
        Ok(self.map.dirt(on(self.check(row, col)?)))
    }
    fn is_obstacle(&self, row: u16, col: u16) -> PyResult<bool> {
        Ok(self.map.is_obstacle(on(self.check(row, col)?)))
    }
    /// The cell (row, col) under a map-frame position (metres), or None
    /// off the grid.
    fn cell_of(&self, x: f64, y: f64) -> Option<(u16, u16)> {
        let pose = nalgebra::Isometry2::new(nalgebra::Vector2::new(x, y), 0.0);
        self.frame.cell_of(&pose).map(|c| (c.row, c.col))
    }
    /// A cell's centre in the map frame, (x, y) in metres.
    fn centre(&self, row: u16, col: u16) -> PyResult<(f64, f64)> {
        let p = self.frame.pose_of(on(self.check(row, col)?), 0.0);
        Ok((p.translation.x, p.translation.y))
    }
    /// The start cell, (row, col).
    fn start(&self) -> (u16, u16) {
        (self.map.start().row, self.map.start().col)
    }
    /// A* from `start` to `goal` (cells), 8-connected when `diagonal`: the
    /// cells of the path, both ends included, or None if unreachable.
    #[pyo3(signature = (start, goal, diagonal=true))]
    fn path(
        &self,
        start: (u16, u16),
        goal: (u16, u16),
        diagonal: bool,
    ) -> PyResult<Option<Vec<(u16, u16)>>> {
        let (a, b) = (
            on(self.check(start.0, start.1)?),
            on(self.check(goal.0, goal.1)?),
        );
        Ok(auditrl_env::path::astar(&self.map, a, b, diagonal)
            .map(|p| p.into_iter().map(|c| (c.row, c.col)).collect()))
    }
}

fn on((row, col): (u16, u16)) -> auditrl_env::Cell {
    auditrl_env::Cell::new(row, col)
}

#[pymodule]
fn _auditrl(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Env>()?;
    m.add_class::<Map>()?;
    m.add_class::<VecCore>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
