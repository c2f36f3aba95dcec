//! `hardline._native`: the envs of `hardline-envs` inside the Python process, and env-server
//! served from it. The Python package (`client/python/hardline/backend.py`) wraps `VecEnv` in
//! Gymnasium's classes; a trajectory is the one the same seed gives over gRPC (the server runs
//! these very envs), which the package's tests check.
//!
//! The vector path allocates nothing per step on this side and creates no Python object: the
//! caller passes its NumPy arrays and `VecEnv.step` writes every field into them, with the
//! GIL released while the envs step.

use hardline_envs::{Batch, EnvError, EnvSpec, LocalVecEnv, QueryVecEnv, Registry, VecEnv as _};
use numpy::{
    PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray2, PyReadwriteArray1,
    PyReadwriteArray2, PyUntypedArrayMethods,
};
use prost::Message;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::PyBytes;
use serde_json::Value;

pyo3::create_exception!(
    _native,
    NativeError,
    PyException,
    "A refused call: args are (code, message), code as gRPC names it (INVALID_ARGUMENT, ...)."
);

/// The most instances one in-process VecEnv holds (the server's default per-handle limit).
const MAX_INSTANCES: usize = 4096;

/// Candidate actions per `cost` call, as the server's Cost call allows.
const MAX_CANDIDATES: usize = 4096;

/// The largest render side, as the server's Render call allows.
const MAX_RENDER_SIDE: u32 = 4096;

fn refused(code: &str, message: impl Into<String>) -> PyErr {
    NativeError::new_err((code.to_string(), message.into()))
}

fn env_error(e: EnvError) -> PyErr {
    let api = hardline_server::error::ApiError::from(e);
    refused(api.code.name(), api.message)
}

fn invalid(message: impl Into<String>) -> PyErr {
    refused("INVALID_ARGUMENT", message)
}

/// A contiguous array's values, or a refusal naming `what`.
fn slice_mut<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(
    a: &'a mut numpy::PyReadwriteArray<'_, T, D>,
    what: &str,
    len: usize,
) -> PyResult<&'a mut [T]> {
    let s = a
        .as_slice_mut()
        .map_err(|_| invalid(format!("{what} must be a C-contiguous array")))?;
    if s.len() != len {
        return Err(invalid(format!(
            "{what} holds {} values, expected {len}",
            s.len()
        )));
    }
    Ok(s)
}

/// Two arrays of rows (costs and infos of candidate actions).
type Rows<'py, T> = (Bound<'py, PyArray2<T>>, Bound<'py, PyArray2<T>>);

/// `num_envs` instances of one env with one config, stepped together with same-step autoreset
/// (the Rust `LocalVecEnv`).
#[pyclass(unsendable, module = "hardline._native")]
struct VecEnv {
    env: LocalVecEnv,
    spec: EnvSpec,
    batch: Batch,
}

#[pymethods]
impl VecEnv {
    /// `config_json` is the env's config as JSON (`{}` or `null` for its defaults);
    /// `num_envs` in 1..=4096.
    #[new]
    fn new(env_id: &str, config_json: &str, num_envs: usize) -> PyResult<Self> {
        if !(1..=MAX_INSTANCES).contains(&num_envs) {
            return Err(invalid(format!(
                "num_envs must be in 1..={MAX_INSTANCES}, got {num_envs}"
            )));
        }
        let config: Value = serde_json::from_str(config_json)
            .map_err(|e| invalid(format!("config is not JSON: {e}")))?;
        let env = Registry::builtin()
            .make_vec(env_id, &config, num_envs)
            .map_err(env_error)?;
        let spec = env.spec().clone();
        Ok(Self {
            batch: Batch::new(&spec, num_envs),
            spec,
            env,
        })
    }

    /// The spec as the protocol's `EnvSpec` message (serialized), so Python reads it with the
    /// same code as a server's.
    fn spec<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        PyBytes::new(
            py,
            &hardline_server::convert::spec_to_pb(&self.spec).encode_to_vec(),
        )
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.batch.num_envs
    }

    /// Starts an episode on every instance (instance i seeded `seed + i`) and writes the first
    /// observations and infos into `obs` [n, obs_dim] and `info` [n, num_info].
    #[pyo3(signature = (seed, obs, info))]
    fn reset(
        &mut self,
        py: Python<'_>,
        seed: Option<u64>,
        mut obs: PyReadwriteArray2<'_, f32>,
        mut info: PyReadwriteArray2<'_, f32>,
    ) -> PyResult<()> {
        let b = &mut self.batch;
        let (n, o, k) = (b.num_envs, b.obs_dim, b.num_info);
        let obs = slice_mut(&mut obs, "obs", n * o)?;
        let info = slice_mut(&mut info, "info", n * k)?;
        let env = &mut self.env;
        py.detach(|| env.reset(seed, b)).map_err(env_error)?;
        obs.copy_from_slice(&b.obs);
        info.copy_from_slice(&b.info);
        Ok(())
    }

    /// Steps every instance with `actions` [n, action_dim] (a Discrete action is its index as
    /// a float) and writes the step into the arrays given; returns how many episodes ended
    /// (their rows have `has_final` set and `final_obs` / `final_info` filled; the others'
    /// final rows are left as they were).
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        py: Python<'_>,
        actions: PyReadonlyArray2<'_, f32>,
        mut obs: PyReadwriteArray2<'_, f32>,
        mut rewards: PyReadwriteArray1<'_, f32>,
        mut costs: PyReadwriteArray2<'_, f32>,
        mut terminated: PyReadwriteArray1<'_, bool>,
        mut truncated: PyReadwriteArray1<'_, bool>,
        mut info: PyReadwriteArray2<'_, f32>,
        mut has_final: PyReadwriteArray1<'_, bool>,
        mut final_obs: PyReadwriteArray2<'_, f32>,
        mut final_info: PyReadwriteArray2<'_, f32>,
    ) -> PyResult<usize> {
        let b = &mut self.batch;
        let (n, o, c, k) = (b.num_envs, b.obs_dim, b.num_costs, b.num_info);
        let a = self.spec.action_dim();
        let actions = actions
            .as_slice()
            .map_err(|_| invalid("actions must be a C-contiguous float32 array"))?;
        if actions.len() != n * a {
            return Err(refused(
                "INVALID_ARGUMENT",
                format!(
                    "invalid action: expected {} values ({n} instances × {a}), got {}",
                    n * a,
                    actions.len()
                ),
            ));
        }
        let outputs = (
            slice_mut(&mut obs, "obs", n * o)?,
            slice_mut(&mut rewards, "rewards", n)?,
            slice_mut(&mut costs, "costs", n * c)?,
            slice_mut(&mut terminated, "terminated", n)?,
            slice_mut(&mut truncated, "truncated", n)?,
            slice_mut(&mut info, "info", n * k)?,
            slice_mut(&mut has_final, "has_final", n)?,
            slice_mut(&mut final_obs, "final_obs", n * o)?,
            slice_mut(&mut final_info, "final_info", n * k)?,
        );
        let env = &mut self.env;
        py.detach(|| env.step(actions, b)).map_err(env_error)?;
        let (obs, rewards, costs, terminated, truncated, info, has_final, final_obs, final_info) =
            outputs;
        obs.copy_from_slice(&b.obs);
        rewards.copy_from_slice(&b.rewards);
        costs.copy_from_slice(&b.costs);
        terminated.copy_from_slice(&b.terminated);
        truncated.copy_from_slice(&b.truncated);
        info.copy_from_slice(&b.info);
        has_final.copy_from_slice(&b.has_final);
        let mut ended = 0;
        for i in (0..n).filter(|&i| b.has_final[i]) {
            final_obs[i * o..(i + 1) * o].copy_from_slice(b.final_obs_row(i));
            final_info[i * k..(i + 1) * k].copy_from_slice(b.final_info_row(i));
            ended += 1;
        }
        Ok(ended)
    }

    /// The costs [m, num_costs] and infos [m, num_info] that each of the candidate actions
    /// [m, action_dim] (m in 1..=4096) would incur on instance `index` now; nothing changes.
    fn cost<'py>(
        &mut self,
        py: Python<'py>,
        index: usize,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Rows<'py, f32>> {
        let i = self.check_index(index)?;
        let (a, c, k) = (
            self.spec.action_dim(),
            self.spec.num_costs(),
            self.spec.num_info(),
        );
        let rows = actions
            .as_slice()
            .map_err(|_| invalid("actions must be a C-contiguous float32 array"))?;
        let m = rows.len() / a.max(1);
        if m == 0 || m > MAX_CANDIDATES || rows.len() != m * a {
            return Err(invalid(format!(
                "candidate actions must be 1..={MAX_CANDIDATES} rows of {a} values, got {} values",
                rows.len()
            )));
        }
        let (mut costs, mut infos) = (vec![0.0f32; m * c], vec![0.0f32; m * k]);
        let env = &mut self.env.envs_mut()[i];
        for (j, row) in rows.chunks_exact(a).enumerate() {
            env.cost(
                row,
                &mut costs[j * c..(j + 1) * c],
                &mut infos[j * k..(j + 1) * k],
            )
            .map_err(env_error)?;
        }
        Ok((
            PyArray1::from_vec(py, costs).reshape([m, c])?,
            PyArray1::from_vec(py, infos).reshape([m, k])?,
        ))
    }

    /// The complete state of instance `index` (random stream included).
    fn snapshot<'py>(&mut self, py: Python<'py>, index: usize) -> PyResult<Bound<'py, PyBytes>> {
        let i = self.check_index(index)?;
        Ok(PyBytes::new(py, &self.env.envs_mut()[i].snapshot()))
    }

    /// Returns instance `index` to a state taken by `snapshot` (of this env id and config).
    fn restore(&mut self, index: usize, snapshot: &[u8]) -> PyResult<()> {
        let i = self.check_index(index)?;
        self.env.envs_mut()[i].restore(snapshot).map_err(env_error)
    }

    /// A top-down RGBA picture of instance `index`, [height, width, 4] uint8; sides in
    /// 1..=4096.
    fn render<'py>(
        &mut self,
        py: Python<'py>,
        index: usize,
        width: u32,
        height: u32,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let i = self.check_index(index)?;
        for side in [width, height] {
            if !(1..=MAX_RENDER_SIDE).contains(&side) {
                return Err(invalid(format!(
                    "render sides must be in 1..={MAX_RENDER_SIDE}, got {width}×{height}"
                )));
            }
        }
        let image = self.env.envs_mut()[i]
            .render(width, height)
            .map_err(env_error)?;
        let (w, h) = (image.width as usize, image.height as usize);
        PyArray1::from_vec(py, image.rgba).reshape([h, w, 4])
    }

    /// The rewards of N (achieved, desired) goal pairs, [N, goal_dim] each (HER's
    /// `compute_reward`); non-goal envs refuse.
    fn compute_reward<'py>(
        &mut self,
        py: Python<'py>,
        achieved: PyReadonlyArray2<'py, f32>,
        desired: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let (a, d) = (
            achieved
                .as_slice()
                .map_err(|_| invalid("achieved goals must be C-contiguous"))?,
            desired
                .as_slice()
                .map_err(|_| invalid("desired goals must be C-contiguous"))?,
        );
        let rows = achieved.shape()[0];
        let mut out = vec![0.0f32; rows];
        self.env.compute_reward(a, d, &mut out).map_err(env_error)?;
        Ok(PyArray1::from_vec(py, out))
    }
}

impl VecEnv {
    fn check_index(&self, index: usize) -> PyResult<usize> {
        if index >= self.batch.num_envs {
            return Err(invalid(format!(
                "index {index} is out of range for {} instances",
                self.batch.num_envs
            )));
        }
        Ok(index)
    }
}

/// Serves env-server with these command-line arguments (the first is the program's name, as
/// in `argv`) until SIGINT or SIGTERM; the GIL is released meanwhile.
#[pyfunction]
fn serve(py: Python<'_>, argv: Vec<String>) -> PyResult<()> {
    py.detach(|| hardline_server::cli::run_from(argv))
        .map_err(|e| refused("INVALID_ARGUMENT", format!("{e:#}")))
}

/// Every registered env id, in the registry's order.
#[pyfunction]
fn env_ids() -> Vec<String> {
    Registry::builtin()
        .entries()
        .iter()
        .map(|e| e.id.to_string())
        .collect()
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VecEnv>()?;
    m.add_function(wrap_pyfunction!(serve, m)?)?;
    m.add_function(wrap_pyfunction!(env_ids, m)?)?;
    m.add("NativeError", m.py().get_type::<NativeError>())?;
    Ok(())
}
