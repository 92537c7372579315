//! gazepilot's policy training environment for Python: [`VecEnv`] stepped in Rust with the GIL
//! released, its observations written into numpy arrays the caller allocated once
//! (`gazepilot_env.GazepilotVectorEnv` wraps it as a gymnasium vector env).

use gazepilot::sim::runner::SimConfig;
use gazepilot::sim::training::{
    BatchMut, EnvConfig, VecEnv, ACTION_DIM, OCCUPANCY_CHANNELS, STATE_DIM,
};
use numpy::{
    PyReadonlyArray2, PyReadwriteArray1, PyReadwriteArray2, PyReadwriteArray3, PyReadwriteArray4,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

fn value_error(error: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{error:#}"))
}

/// The arrays one call fills: the attributes of the Python object passed in (the wrapper's
/// `_Buffers`), read by name.
#[derive(FromPyObject)]
struct Buffers<'py> {
    heatmap: PyReadwriteArray3<'py, f32>,
    depth: PyReadwriteArray3<'py, f32>,
    occupancy: PyReadwriteArray4<'py, f32>,
    state: PyReadwriteArray2<'py, f32>,
    reward: PyReadwriteArray1<'py, f32>,
    heatmap_reward: PyReadwriteArray1<'py, f32>,
    terminated: PyReadwriteArray1<'py, bool>,
    truncated: PyReadwriteArray1<'py, bool>,
    success: PyReadwriteArray1<'py, bool>,
    collided: PyReadwriteArray1<'py, bool>,
}

/// Runs `work` on the buffers' memory with the GIL released.
fn with_buffers(
    py: Python<'_>,
    mut buffers: Buffers<'_>,
    work: impl FnOnce(BatchMut<'_>) -> anyhow::Result<()> + Send,
) -> PyResult<()> {
    let out = BatchMut {
        heatmap: buffers.heatmap.as_slice_mut().map_err(value_error)?,
        depth: buffers.depth.as_slice_mut().map_err(value_error)?,
        occupancy: buffers.occupancy.as_slice_mut().map_err(value_error)?,
        state: buffers.state.as_slice_mut().map_err(value_error)?,
        reward: buffers.reward.as_slice_mut().map_err(value_error)?,
        heatmap_reward: buffers.heatmap_reward.as_slice_mut().map_err(value_error)?,
        terminated: buffers.terminated.as_slice_mut().map_err(value_error)?,
        truncated: buffers.truncated.as_slice_mut().map_err(value_error)?,
        success: buffers.success.as_slice_mut().map_err(value_error)?,
        collided: buffers.collided.as_slice_mut().map_err(value_error)?,
    };
    py.detach(move || work(out)).map_err(value_error)
}

/// `VecEnv(num_envs, seed=0, threads=1, episode_steps=150, world="random", autoreset=True,
/// end_on_collision=None, new_voxel=None, new_fixation_voxel=None,
/// occupancy_memory_frames=None, map=None, map_ray_stride=None, expert_heading_offset_deg=None,
/// information_gain=None, unknown_near=None, safety_filter=None)`; `None` keeps the env's default
/// (a collision does not end an episode, no exploration term, the embedded sim config's obstacle
/// memory and map: on, so the occupancy grid is cut from what the camera has seen and the expert
/// explores; its `[policy] safety_filter`: on, every action's velocity through the runtime's
/// braking and contact guard).
#[pyclass(name = "VecEnv", module = "gazepilot_env._native")]
struct PyVecEnv {
    // A pyclass must be shareable between threads; the reactive expert inside is not, so the
    // env sits in a mutex (taken with `get_mut`, which costs nothing: methods hold `&mut self`).
    inner: std::sync::Mutex<VecEnv>,
    camera_limits_deg: (f32, f32),
}

impl PyVecEnv {
    fn env(&mut self) -> &mut VecEnv {
        self.inner.get_mut().unwrap_or_else(|e| e.into_inner())
    }

    fn env_ref(&self) -> std::sync::MutexGuard<'_, VecEnv> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[pymethods]
impl PyVecEnv {
    #[new]
    #[pyo3(signature = (num_envs, seed=0, threads=1, episode_steps=150, world="random", autoreset=true, end_on_collision=None, new_voxel=None, new_fixation_voxel=None, occupancy_memory_frames=None, map=None, map_ray_stride=None, expert_heading_offset_deg=None, information_gain=None, unknown_near=None, safety_filter=None))]
    #[allow(clippy::too_many_arguments)] // Python's keyword arguments
    fn new(
        num_envs: usize,
        seed: u64,
        threads: usize,
        episode_steps: u32,
        world: &str,
        autoreset: bool,
        end_on_collision: Option<bool>,
        new_voxel: Option<f32>,
        new_fixation_voxel: Option<f32>,
        occupancy_memory_frames: Option<u32>,
        map: Option<bool>,
        map_ray_stride: Option<u32>,
        expert_heading_offset_deg: Option<f32>,
        information_gain: Option<f32>,
        unknown_near: Option<f32>,
        safety_filter: Option<bool>,
    ) -> PyResult<Self> {
        let mut sim = SimConfig::default_config().map_err(value_error)?;
        if let Some(enabled) = map {
            sim.perception.map.enabled = enabled;
        }
        if let Some(shield) = safety_filter {
            sim.policy.safety_filter = shield;
        }
        if let Some(offset) = expert_heading_offset_deg {
            // Validated with the sim config.
            sim.policy.reactive.max_heading_offset_deg = offset;
        }
        if let Some(stride) = map_ray_stride {
            // Validated with the sim config (1 to 16).
            sim.perception.map.ray_stride = stride;
        }
        if let Some(frames) = occupancy_memory_frames {
            // VecEnv::new validates the sim config, this bound included.
            sim.perception.occupancy.memory_frames = frames;
        }
        let defaults = EnvConfig::default();
        // VecEnv::new validates the weights too.
        let mut reward = defaults.reward;
        reward.new_voxel = new_voxel.unwrap_or(reward.new_voxel);
        reward.new_fixation_voxel = new_fixation_voxel.unwrap_or(reward.new_fixation_voxel);
        reward.information_gain = information_gain.unwrap_or(reward.information_gain);
        reward.unknown_near = unknown_near.unwrap_or(reward.unknown_near);
        let env = EnvConfig {
            world: world.to_string(),
            episode_steps,
            end_on_collision: end_on_collision.unwrap_or(defaults.end_on_collision),
            reward,
            ..defaults
        };
        let limits = sim.policy.limits;
        let inner = VecEnv::new(&sim, &env, num_envs, seed, threads)
            .map_err(value_error)?
            .with_autoreset(autoreset);
        Ok(Self {
            inner: std::sync::Mutex::new(inner),
            camera_limits_deg: (limits.camera_pitch_limit_deg, limits.camera_yaw_limit_deg),
        })
    }

    /// (pitch, yaw): the gimbal's range the env flies, degrees either way of centre (the sim
    /// config's `[policy.limits]`); the export records it so the runtime can refuse a model
    /// trained for another mechanism.
    #[getter]
    fn camera_limits_deg(&self) -> (f32, f32) {
        self.camera_limits_deg
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.env_ref().len()
    }

    /// (rows, columns) of the heatmap and the depth.
    #[getter]
    fn image_shape(&self) -> (usize, usize) {
        self.env_ref().shape().image
    }

    /// (cells forward, cells right) of the occupancy grid.
    #[getter]
    fn occupancy_shape(&self) -> (usize, usize) {
        self.env_ref().shape().occupancy
    }

    #[classattr]
    fn state_dim() -> usize {
        STATE_DIM
    }

    /// Layers of the occupancy observation: occupied, then explored.
    #[classattr]
    fn occupancy_channels() -> usize {
        OCCUPANCY_CHANNELS
    }

    #[classattr]
    fn action_dim() -> usize {
        ACTION_DIM
    }

    /// Starts a new episode everywhere, filling `buffers` (an object with the arrays
    /// `heatmap`, `depth`, `occupancy`, `state`, `reward`, `terminated`, `truncated`, `success`,
    /// `collided`).
    fn reset(&mut self, py: Python<'_>, buffers: Buffers<'_>) -> PyResult<()> {
        let inner = self.env();
        with_buffers(py, buffers, move |out| inner.reset(out))
    }

    /// One step of every environment; `actions` is (num_envs, 6) in [-1, 1].
    fn step(
        &mut self,
        py: Python<'_>,
        actions: PyReadonlyArray2<'_, f32>,
        buffers: Buffers<'_>,
    ) -> PyResult<()> {
        let inner = self.env();
        if actions.shape() != [inner.len(), ACTION_DIM] {
            return Err(PyValueError::new_err(format!(
                "actions have shape {:?}; expected ({}, {ACTION_DIM})",
                actions.shape(),
                inner.len()
            )));
        }
        let (actions, _) = actions.as_slice().map_err(value_error)?.as_chunks();
        with_buffers(py, buffers, move |out| inner.step(actions, out))
    }

    /// The reactive expert's actions for the current observations into `out` (num_envs, 6).
    fn expert_actions(
        &mut self,
        py: Python<'_>,
        mut out: PyReadwriteArray2<'_, f32>,
    ) -> PyResult<()> {
        let inner = self.env();
        if out.shape() != [inner.len(), ACTION_DIM] {
            return Err(PyValueError::new_err(format!(
                "room for {:?} values; expected ({}, {ACTION_DIM})",
                out.shape(),
                inner.len()
            )));
        }
        let (actions, _) = out.as_slice_mut().map_err(value_error)?.as_chunks_mut();
        py.detach(move || inner.expert_actions(actions))
            .map_err(value_error)
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyVecEnv>()
}
