//! The batch engine: N environments of one task stepped in parallel into flat buffers.
//!
//! - **Seeding.** Env i has a seed s_i (s + i for a batch seeded s, or given per env) and an
//!   episode counter k; episode k draws everything from [`episode_rng`]`(s_i, k)`.
//!   Results therefore depend on (s, i, k) alone: bit-identical for any thread count, any
//!   split of the batch and any order of requests.
//! - **Autoreset** in Gymnasium's three modes ([`AutoresetMode`]).
//! - **Validation first.** A request is checked whole before anything is stepped, so an
//!   error leaves every env as it was.
//! - **No allocation per step.** Buffers are allocated once; environments reuse their own.
//! - **Lanes.** Envs are stepped [`LANES`] at a time, their haptic cycles side by side
//!   ([`step_lane`]), so that a core overlaps several envs' serial inner loops; each env's
//!   arithmetic is unchanged, so a lane gives the bits of its envs stepped one by one.

use rayon::prelude::*;

use crate::checks::{all_finite, count_at_most, same, Sentinel};
use crate::config::ModelConfig;
use crate::error::SimError;
use crate::physics::bone::Layer;
use crate::tasks::breakthrough::Breakthrough;
use crate::tasks::feed_control::FeedControl;
use crate::tasks::task::{
    episode_rng, step_lane, Env, EnvSpec, Space, StepInfo, Task, TaskVersion,
};

/// Names of the tasks [`make_batch`] knows.
pub const TASKS: [&str; 2] = ["FeedControl", "Breakthrough"];

/// Every version of `task` (one of [`TASKS`]), oldest first, runnable or retired.
pub fn task_versions(task: &str) -> Option<&'static [TaskVersion]> {
    match task {
        "FeedControl" => Some(&crate::tasks::feed_control::VERSIONS),
        "Breakthrough" => Some(&crate::tasks::breakthrough::VERSIONS),
        _ => None,
    }
}

/// Every runnable task version as `NAME-vN` (`FeedControl-v2`, …): the tasks in [`TASKS`]'
/// order, oldest version first within a task.
pub fn runnable_task_ids() -> Vec<String> {
    TASKS
        .iter()
        .flat_map(|t| crate::tasks::task::runnable_ids(t, task_versions(t).unwrap_or_default()))
        .collect()
}

/// A task and the version of it a batch runs, from `"FeedControl"` (its newest version) or
/// `"FeedControl-v2"`. Whether the version is runnable is the task's to say when it is built.
pub fn parse_task(id: &str) -> Result<(&'static str, u32), SimError> {
    let unknown = || SimError::UnknownTask(crate::error::cut(id, 64));
    let (name, version) = match id.rsplit_once("-v") {
        Some((name, v)) => (name, Some(v.parse::<u32>().map_err(|_| unknown())?)),
        None => (id, None),
    };
    let name = *TASKS.iter().find(|t| **t == name).ok_or_else(unknown)?;
    let newest = task_versions(name)
        .and_then(|v| v.last())
        .map_or(0, |v| v.version);
    Ok((name, version.unwrap_or(newest)))
}

/// The task named by `id` ([`parse_task`]) under `config`, handed to `f` as a concrete
/// [`Task`]: the one place that maps names and versions to task types.
fn with_task<R>(id: &str, config: &ModelConfig, f: impl TaskFn<R>) -> Result<R, SimError> {
    let physics = config.physics();
    let (name, version) = parse_task(id)?;
    Ok(match name {
        "FeedControl" => f.call(FeedControl::with_version(
            &physics,
            &config.feed_control,
            version,
        )?),
        _ => f.call(Breakthrough::with_version(
            &physics,
            &config.breakthrough,
            &config.detector,
            version,
        )?),
    })
}

/// A function generic over the task type (closures cannot be).
trait TaskFn<R> {
    fn call<T: Task>(self, task: T) -> R
    where
        T::Env: serde::Serialize + serde::de::DeserializeOwned + Clone;
}

/// A batch of the task named by `id` (`"FeedControl"`, `"FeedControl-v2"`). Validates
/// `config` first.
pub fn make_batch(
    id: &str,
    config: &ModelConfig,
    num_envs: usize,
    seed: u64,
    mode: AutoresetMode,
) -> Result<Box<dyn AnyBatch>, SimError> {
    config.validate()?;
    struct Make {
        num_envs: usize,
        seed: u64,
        mode: AutoresetMode,
    }
    impl TaskFn<Result<Box<dyn AnyBatch>, SimError>> for Make {
        fn call<T: Task>(self, task: T) -> Result<Box<dyn AnyBatch>, SimError>
        where
            T::Env: serde::Serialize + serde::de::DeserializeOwned + Clone,
        {
            Ok(Box::new(Batch::new(
                task,
                self.num_envs,
                self.seed,
                self.mode,
            )?))
        }
    }
    with_task(
        id,
        config,
        Make {
            num_envs,
            seed,
            mode,
        },
    )?
}

/// What a batch costs, known from its configuration before it is built: what the server
/// bounds before it does any work (`max_memory_bytes`, `max_step_work`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchCost {
    /// Bytes of one env's state: the env (physics core, bone, task memory) and the heap it
    /// owns. About 3.2 KB for FeedControl and 4.0 KB for Breakthrough at the defaults.
    pub env_state_bytes: usize,
    /// Bytes of the batch: every env's state, slot and outputs (observations, final
    /// observations, reward, flags, info, episode index), and the buffers of one step's
    /// response (its tensors and their encoding, twice the outputs).
    pub bytes: usize,
    /// Inner (`timing.dt_s`) steps of one env in one env-step: haptic cycles per decision
    /// period × substeps per cycle (100 at the defaults).
    pub inner_steps_per_env_step: u64,
    /// Inner steps of one step of the whole batch.
    pub step_work: u64,
}

/// The [`BatchCost`] of `num_envs` envs of the task named by `id` under `config` (validated first).
pub fn batch_cost(id: &str, config: &ModelConfig, num_envs: usize) -> Result<BatchCost, SimError> {
    config.validate()?;
    let physics = config.physics();
    struct Measure;
    impl TaskFn<(usize, usize)> for Measure {
        fn call<T: Task>(self, task: T) -> (usize, usize)
        where
            T::Env: serde::Serialize + serde::de::DeserializeOwned + Clone,
        {
            // One env made to be measured: its size and what it holds on the heap.
            let env = task.make_env();
            (
                task.spec().observation.flat_len(),
                std::mem::size_of::<T::Env>() + env.heap_bytes(),
            )
        }
    }
    let (obs_len, env_state_bytes) = with_task(id, config, Measure)?;
    // Outputs: observations and final observations (f32), reward, flags, info, episode index:
    // in the batch's buffers, and about as much again twice over while a step's (or a
    // reset's) response is made (its tensors, then their encoding).
    let outputs = 2 * obs_len * 4 + 4 + 4 + std::mem::size_of::<StepInfo>() + 8;
    let per_env = env_state_bytes + 3 * outputs + std::mem::size_of::<Slot<()>>();
    let inner = physics.timing.cycles_per_decision() as u64 * physics.timing.substeps() as u64;
    Ok(BatchCost {
        env_state_bytes,
        bytes: per_env.saturating_mul(num_envs),
        inner_steps_per_env_step: inner,
        step_work: inner.saturating_mul(num_envs as u64),
    })
}

/// What happens to an env whose episode ended (Gymnasium's `AutoresetMode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AutoresetMode {
    /// The step after the last one resets the env (its action is ignored) and returns the
    /// first observation with reward 0 and no termination.
    #[default]
    NextStep,
    /// The last step resets at once: `obs` holds the new episode's first observation, the
    /// terminal one is in `final_obs` with `final_mask` set; `terminated`/`truncated` and
    /// `info` are those of the terminal step.
    SameStep,
    /// Nothing is reset; stepping an ended env is an error until it is reset (reset mask).
    Disabled,
}

/// Which seeds a reset uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Seeds<'a> {
    /// Keep each env's seed and start its next episode (k + 1).
    Continue,
    /// Env i gets seed s + i (wrapping) and starts at episode 0 (Gymnasium's `reset(seed=int)`).
    Base(u64),
    /// Env i gets seed `seeds[i]` and starts at episode 0 (`reset(seed=[...])`).
    PerEnv(&'a [u64]),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
enum Status {
    Fresh,
    Running,
    Ended,
}

#[derive(Debug)]
struct Slot<E> {
    env: E,
    seed: u64,
    next_episode: u64,
    status: Status,
}

impl<E: Env> Slot<E> {
    fn start_episode(&mut self, obs: &mut [f32]) -> StepInfo {
        let k = self.next_episode;
        self.next_episode += 1;
        self.status = Status::Running;
        self.env.reset(episode_rng(self.seed, k), obs)
    }
}

/// One env's whole state as a snapshot carries it: the env (physics, bone, generators, task
/// memory), its seed, episode counter and autoreset phase, and its outputs of the last step.
#[derive(serde::Serialize, serde::Deserialize)]
struct EnvState<E> {
    env: E,
    seed: u64,
    next_episode: u64,
    status: Status,
    obs: Vec<f32>,
    final_obs: Vec<f32>,
    reward: f32,
    terminated: bool,
    truncated: bool,
    final_mask: bool,
    info: StepInfo,
    episode: u64,
}

/// Episodes an env's counter may have reached in a restored state (its `next_episode + 1`
/// never overflows).
const MAX_EPISODES: u64 = i64::MAX as u64;

/// Borrowed views of a batch's output buffers, env-major.
#[derive(Debug, Clone, Copy)]
pub struct BatchView<'a> {
    /// [num_envs × obs_len] observations.
    pub obs: &'a [f32],
    /// \[num_envs\] rewards of the last step.
    pub reward: &'a [f32],
    pub terminated: &'a [bool],
    pub truncated: &'a [bool],
    /// [num_envs × obs_len] terminal observations (same-step autoreset), valid where `final_mask`.
    pub final_obs: &'a [f32],
    pub final_mask: &'a [bool],
    /// \[num_envs\] ground truth of the last step.
    pub info: &'a [StepInfo],
    /// \[num_envs\] episode index k of each env's current episode.
    pub episode: &'a [u64],
}

/// N environments of one task.
#[derive(Debug)]
pub struct Batch<T: Task> {
    task: T,
    mode: AutoresetMode,
    slots: Vec<Slot<T::Env>>,
    obs_len: usize,
    act_len: usize,
    discrete: Option<u32>,
    obs: Vec<f32>,
    reward: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    final_obs: Vec<f32>,
    final_mask: Vec<bool>,
    info: Vec<StepInfo>,
    episode: Vec<u64>,
}

/// Envs per rayon task: fewer would spend more on scheduling than on stepping.
const MIN_ENVS_PER_TASK: usize = 8;

/// Envs whose haptic cycles run side by side ([`step_lane`], [`crate::physics::Rig::step_cycles`]):
/// enough independent chains to hide the latency of one env's serial inner loop.
pub const LANES: usize = 8;

impl<T: Task> Batch<T> {
    /// `num_envs` envs of `task`, env i seeded `seed + i`; call [`Batch::reset`] first.
    pub fn new(task: T, num_envs: usize, seed: u64, mode: AutoresetMode) -> Result<Self, SimError> {
        if num_envs == 0 {
            return Err(SimError::NoEnvs);
        }
        let obs_len = task.spec().observation.flat_len();
        let act_len = task.spec().action.flat_len();
        let discrete = match task.spec().action {
            Space::Discrete { n, .. } => Some(n),
            Space::Box { .. } => None,
        };
        let slots = (0..num_envs)
            .map(|i| Slot {
                env: task.make_env(),
                seed: seed.wrapping_add(i as u64),
                next_episode: 0,
                status: Status::Fresh,
            })
            .collect();
        Ok(Self {
            task,
            mode,
            slots,
            obs_len,
            act_len,
            discrete,
            obs: vec![0.0; num_envs * obs_len],
            reward: vec![0.0; num_envs],
            terminated: vec![false; num_envs],
            truncated: vec![false; num_envs],
            final_obs: vec![0.0; num_envs * obs_len],
            final_mask: vec![false; num_envs],
            info: vec![StepInfo::default(); num_envs],
            episode: vec![0; num_envs],
        })
    }

    pub fn spec(&self) -> &EnvSpec {
        self.task.spec()
    }
    pub fn num_envs(&self) -> usize {
        self.slots.len()
    }
    pub fn mode(&self) -> AutoresetMode {
        self.mode
    }

    pub fn view(&self) -> BatchView<'_> {
        BatchView {
            obs: &self.obs,
            reward: &self.reward,
            terminated: &self.terminated,
            truncated: &self.truncated,
            final_obs: &self.final_obs,
            final_mask: &self.final_mask,
            info: &self.info,
            episode: &self.episode,
        }
    }

    /// Starts a new episode in every env where `mask` is true (all if `None`). Envs outside
    /// the mask keep their state and observation; their step outputs are left as they were.
    pub fn reset(&mut self, seeds: Seeds<'_>, mask: Option<&[bool]>) -> Result<(), SimError> {
        let n = self.slots.len();
        if let Some(m) = mask {
            if m.len() != n {
                return Err(SimError::Shape {
                    field: "reset_mask",
                    expected: n,
                    got: m.len(),
                });
            }
        }
        if let Seeds::PerEnv(s) = seeds {
            if s.len() != n {
                return Err(SimError::Shape {
                    field: "seeds",
                    expected: n,
                    got: s.len(),
                });
            }
        }
        let obs_len = self.obs_len;
        (
            &mut self.slots,
            self.obs.par_chunks_mut(obs_len),
            &mut self.reward,
            &mut self.terminated,
            &mut self.truncated,
            &mut self.final_mask,
            &mut self.info,
            &mut self.episode,
        )
            .into_par_iter()
            .with_min_len(MIN_ENVS_PER_TASK)
            .enumerate()
            .for_each(
                |(i, (slot, obs, reward, term, trunc, fmask, info, episode))| {
                    if mask.is_some_and(|m| !m[i]) {
                        return;
                    }
                    match seeds {
                        Seeds::Continue => {}
                        Seeds::Base(s) => {
                            slot.seed = s.wrapping_add(i as u64);
                            slot.next_episode = 0;
                        }
                        Seeds::PerEnv(s) => {
                            slot.seed = s[i];
                            slot.next_episode = 0;
                        }
                    }
                    *episode = slot.next_episode;
                    *info = slot.start_episode(obs);
                    *reward = 0.0;
                    *term = false;
                    *trunc = false;
                    *fmask = false;
                },
            );
        Ok(())
    }

    /// Steps every env with its action (`actions` is [num_envs × act_len], env-major).
    pub fn step(&mut self, actions: &[f32]) -> Result<(), SimError> {
        self.validate_step(actions)?;
        self.step_range(actions, 0..self.slots.len());
        Ok(())
    }

    /// Steps the envs in `envs` with their actions (`actions` is the whole batch's, checked
    /// by [`Batch::validate_step`] first), in parallel on the current rayon pool. A step in
    /// chunks (`step_range` over consecutive ranges) is bit for bit the step of the whole
    /// batch: each env's step reads and writes only its own slot and outputs. The server steps
    /// large batches in chunks so that it can stop between them (a deadline, a client gone)
    /// and interleave other sessions' work.
    pub fn step_range(&mut self, actions: &[f32], envs: std::ops::Range<usize>) {
        let (obs_len, act_len, mode) = (self.obs_len, self.act_len, self.mode);
        let (a, b) = (envs.start, envs.end);
        (
            self.slots[a..b].par_chunks_mut(LANES),
            actions[a * act_len..b * act_len].par_chunks(LANES * act_len),
            self.obs[a * obs_len..b * obs_len].par_chunks_mut(LANES * obs_len),
            self.final_obs[a * obs_len..b * obs_len].par_chunks_mut(LANES * obs_len),
            self.reward[a..b].par_chunks_mut(LANES),
            self.terminated[a..b].par_chunks_mut(LANES),
            self.truncated[a..b].par_chunks_mut(LANES),
            self.final_mask[a..b].par_chunks_mut(LANES),
            self.info[a..b].par_chunks_mut(LANES),
            self.episode[a..b].par_chunks_mut(LANES),
        )
            .into_par_iter()
            .with_min_len(MIN_ENVS_PER_TASK.div_ceil(LANES))
            .for_each(
                |(slots, actions, obs, final_obs, reward, term, trunc, fmask, info, episode)| {
                    step_lane_of_slots(
                        mode,
                        obs_len,
                        act_len,
                        slots,
                        actions,
                        Outs {
                            obs,
                            final_obs,
                            reward,
                            term,
                            trunc,
                            fmask,
                            info,
                            episode,
                        },
                    )
                },
            );
    }

    /// [`Batch::step_range`] on the calling thread alone, touching no rayon pool (not even
    /// the global one a parallel iterator would start outside a pool), with the same
    /// results bit for bit: for a step too small to be worth handing to a pool.
    pub fn step_range_serial(&mut self, actions: &[f32], envs: std::ops::Range<usize>) {
        let (obs_len, act_len, mode) = (self.obs_len, self.act_len, self.mode);
        for a in envs.clone().step_by(LANES) {
            let b = (a + LANES).min(envs.end);
            let outs = Outs {
                obs: &mut self.obs[a * obs_len..b * obs_len],
                final_obs: &mut self.final_obs[a * obs_len..b * obs_len],
                reward: &mut self.reward[a..b],
                term: &mut self.terminated[a..b],
                trunc: &mut self.truncated[a..b],
                fmask: &mut self.final_mask[a..b],
                info: &mut self.info[a..b],
                episode: &mut self.episode[a..b],
            };
            step_lane_of_slots(
                mode,
                obs_len,
                act_len,
                &mut self.slots[a..b],
                &actions[a * act_len..b * act_len],
                outs,
            );
        }
    }

    /// The complete state of the envs at the indices `envs` (each once), as bytes that
    /// [`Batch::restore`] loads into a batch of the same task and configuration: restored, an
    /// env continues bit for bit as it would have (physics, bone, the noise generator, the task's
    /// memory, seed, episode counter, autoreset phase, and its last outputs). The bytes are
    /// postcard's encoding of the state, exact for every float; they carry no version or
    /// checksum of their own (the server wraps them in an envelope that does).
    pub fn snapshot(&self, envs: &[usize]) -> Result<Vec<u8>, SimError>
    where
        T::Env: serde::Serialize + Clone,
    {
        self.check_indices(envs)?;
        let (o, n) = (self.obs_len, envs.len());
        let states: Vec<EnvState<T::Env>> = envs
            .iter()
            .map(|&i| {
                let slot = &self.slots[i];
                EnvState {
                    env: slot.env.clone(),
                    seed: slot.seed,
                    next_episode: slot.next_episode,
                    status: slot.status,
                    obs: self.obs[i * o..(i + 1) * o].to_vec(),
                    final_obs: self.final_obs[i * o..(i + 1) * o].to_vec(),
                    reward: self.reward[i],
                    terminated: self.terminated[i],
                    truncated: self.truncated[i],
                    final_mask: self.final_mask[i],
                    info: self.info[i],
                    episode: self.episode[i],
                }
            })
            .collect();
        debug_assert_eq!(states.len(), n);
        postcard::to_allocvec(&states)
            .map_err(|e| SimError::State(format!("could not encode: {e}")))
    }

    /// Loads `state` (from [`Batch::snapshot`] of as many envs) into the envs at the indices
    /// `envs`, in order. The whole state is decoded and checked first: on an error no env has
    /// changed.
    ///
    /// Checked as strictly as a configuration, since whoever can seal a state can write any
    /// bytes into one (the server's snapshot key is shared by every server a user or a
    /// cluster starts): the count, the lengths and nothing left over; then each env against
    /// its episode's start, the env this batch's task makes and resets from the state's seed
    /// and episode ([`Env::adopt`]: what the configuration and the episode's draws fix must
    /// be theirs, the rest where the physics can take it, every float finite), its autoreset
    /// phase against this batch's mode, and its outputs finite. An env never reset is loaded
    /// as the task makes it. A refusal is [`SimError::State`] naming the snapshot's env and
    /// the field (`env 2: core.rig.x = -1 is outside […]`).
    pub fn restore(&mut self, envs: &[usize], state: &[u8]) -> Result<(), SimError>
    where
        T::Env: serde::de::DeserializeOwned,
    {
        self.check_indices(envs)?;
        let (states, rest): (Vec<EnvState<T::Env>>, &[u8]) = postcard::take_from_bytes(state)
            .map_err(|e| SimError::State(format!("not a state of this task: {e}")))?;
        if !rest.is_empty() {
            return Err(SimError::State(format!(
                "{} bytes left over after the envs' state",
                rest.len()
            )));
        }
        if states.len() != envs.len() {
            return Err(SimError::State(format!(
                "holds {} envs, {} were named to load it into",
                states.len(),
                envs.len()
            )));
        }
        let o = self.obs_len;
        if let Some(bad) = states
            .iter()
            .find(|s| s.obs.len() != o || s.final_obs.len() != o)
        {
            return Err(SimError::State(format!(
                "observations of {} values, this task's have {o}",
                bad.obs.len()
            )));
        }
        // Each env checked on its own (in parallel: a check resets an env and walks its
        // bone's cursors); the first refusal in the snapshot's order is the one reported.
        let (task, mode) = (&self.task, self.mode);
        let checked: Vec<Result<EnvState<T::Env>, String>> = states
            .into_par_iter()
            .map(|mut s| check_state(task, mode, o, &mut s).map(|()| s))
            .collect();
        let mut states = Vec::with_capacity(checked.len());
        for (k, (c, &i)) in checked.into_iter().zip(envs).enumerate() {
            match c {
                Ok(s) => states.push(s),
                Err(e) if i == k => return Err(SimError::State(format!("env {k}: {e}"))),
                Err(e) => {
                    return Err(SimError::State(format!(
                        "env {k} (to load into env {i}): {e}"
                    )))
                }
            }
        }
        for (&i, s) in envs.iter().zip(states) {
            self.slots[i] = Slot {
                env: s.env,
                seed: s.seed,
                next_episode: s.next_episode,
                status: s.status,
            };
            self.obs[i * o..(i + 1) * o].copy_from_slice(&s.obs);
            self.final_obs[i * o..(i + 1) * o].copy_from_slice(&s.final_obs);
            self.reward[i] = s.reward;
            self.terminated[i] = s.terminated;
            self.truncated[i] = s.truncated;
            self.final_mask[i] = s.final_mask;
            self.info[i] = s.info;
            self.episode[i] = s.episode;
        }
        Ok(())
    }

    /// Env indices in range, each once.
    fn check_indices(&self, envs: &[usize]) -> Result<(), SimError> {
        let n = self.slots.len();
        let mut seen = vec![false; n];
        for &i in envs {
            if i >= n {
                return Err(SimError::EnvIndex {
                    index: i,
                    num_envs: n,
                });
            }
            if std::mem::replace(&mut seen[i], true) {
                return Err(SimError::EnvNamedTwice { index: i });
            }
        }
        Ok(())
    }

    /// Swaps envs `i` and `j` whole — state, seed, episode counter and last outputs — so that
    /// a caller can keep the envs it still steps together (an env's results depend on its
    /// seed and episode alone, not on its index).
    pub fn swap_envs(&mut self, i: usize, j: usize) {
        if i == j {
            return;
        }
        let o = self.obs_len;
        self.slots.swap(i, j);
        for buf in [&mut self.obs, &mut self.final_obs] {
            let (lo, hi) = (i.min(j), i.max(j));
            let (a, b) = buf.split_at_mut(hi * o);
            a[lo * o..(lo + 1) * o].swap_with_slice(&mut b[..o]);
        }
        self.reward.swap(i, j);
        self.terminated.swap(i, j);
        self.truncated.swap(i, j);
        self.final_mask.swap(i, j);
        self.info.swap(i, j);
        self.episode.swap(i, j);
    }

    /// Checks a step's actions (count, finiteness, discrete values) and that every env can
    /// be stepped, before anything is changed.
    pub fn validate_step(&self, actions: &[f32]) -> Result<(), SimError> {
        let n = self.slots.len();
        if actions.len() != n * self.act_len {
            return Err(SimError::Shape {
                field: "actions",
                expected: n * self.act_len,
                got: actions.len(),
            });
        }
        for (env, slot) in self.slots.iter().enumerate() {
            match slot.status {
                Status::Fresh => return Err(SimError::NotReset { env }),
                Status::Ended if self.mode == AutoresetMode::Disabled => {
                    return Err(SimError::EpisodeEnded { env })
                }
                _ => {}
            }
        }
        for (i, &a) in actions.iter().enumerate() {
            let (env, index) = (i / self.act_len, i % self.act_len);
            if !a.is_finite() {
                return Err(SimError::NonFiniteAction {
                    env,
                    index,
                    value: a,
                });
            }
            if let Some(n) = self.discrete {
                if a < 0.0 || a >= n as f32 || a.fract() != 0.0 {
                    return Err(SimError::InvalidDiscreteAction { env, value: a, n });
                }
            }
        }
        Ok(())
    }
}

/// One env's decoded state checked ([`Batch::restore`]) and its env adopted, or
/// `Err("field.path: reason")`.
fn check_state<T: Task>(
    task: &T,
    mode: AutoresetMode,
    obs_len: usize,
    s: &mut EnvState<T::Env>,
) -> Result<(), String> {
    match s.status {
        Status::Fresh => {
            count_at_most(
                "next_episode",
                s.next_episode,
                0,
                "an env never reset has started no episode",
            )?;
            // Nothing of it is read before its first reset, which makes it whole.
            s.env = task.make_env();
        }
        Status::Running | Status::Ended => {
            if s.next_episode == 0 {
                return Err(format!(
                    "next_episode = 0 for an env {:?} (its reset started episode 0)",
                    s.status
                ));
            }
            count_at_most(
                "next_episode",
                s.next_episode,
                MAX_EPISODES,
                "episodes an env can count",
            )?;
            let mut start = task.make_env();
            let mut obs = vec![0.0; obs_len];
            start.reset(episode_rng(s.seed, s.next_episode - 1), &mut obs);
            s.env.adopt(&start, s.status == Status::Running)?;
        }
    }
    // The autoreset phase as this batch's mode leaves it.
    let ended = s.terminated || s.truncated;
    match mode {
        AutoresetMode::SameStep => {
            if s.status == Status::Ended {
                return Err(
                    "status = Ended, which same-step autoreset never leaves an env in".into(),
                );
            }
            if s.final_mask != ended {
                return Err(format!(
                    "final_mask = {} where the step {} (same-step autoreset)",
                    s.final_mask,
                    if ended { "ended" } else { "did not end" }
                ));
            }
        }
        AutoresetMode::NextStep | AutoresetMode::Disabled => {
            if s.final_mask {
                return Err("final_mask = true outside same-step autoreset".into());
            }
            if s.status != Status::Fresh && (s.status == Status::Ended) != ended {
                return Err(format!(
                    "status = {:?} where the last step {}",
                    s.status,
                    if ended {
                        "ended the episode"
                    } else {
                        "did not end it"
                    }
                ));
            }
        }
    }
    same("episode", &s.episode, &s.next_episode.saturating_sub(1))?;
    count_at_most(
        "info.layer",
        u64::from(s.info.layer),
        Layer::Critical as u64,
        "the layers",
    )?;
    /// The outputs of the env's last step, as the walk sees them.
    #[derive(serde::Serialize)]
    struct Outputs<'a> {
        obs: &'a [f32],
        final_obs: &'a [f32],
        reward: f32,
        info: &'a StepInfo,
    }
    all_finite(
        &Outputs {
            obs: &s.obs,
            final_obs: &s.final_obs,
            reward: s.reward,
            info: &s.info,
        },
        &[
            ("onset_time_s", Sentinel::Never),
            ("alarm_time_s", Sentinel::Never),
        ],
        &[],
    )
}

/// The outputs of up to [`LANES`] consecutive envs.
struct Outs<'a> {
    obs: &'a mut [f32],
    final_obs: &'a mut [f32],
    reward: &'a mut [f32],
    term: &'a mut [bool],
    trunc: &'a mut [bool],
    fmask: &'a mut [bool],
    info: &'a mut [StepInfo],
    episode: &'a mut [u64],
}

/// Steps up to [`LANES`] consecutive envs (`slots`, with their `actions`): a full lane of
/// running envs together ([`step_lane`]), otherwise one by one; an env that ended in
/// next-step mode restarts instead, and a same-step autoreset restarts at once.
fn step_lane_of_slots<E: Env>(
    mode: AutoresetMode,
    obs_len: usize,
    act_len: usize,
    slots: &mut [Slot<E>],
    actions: &[f32],
    out: Outs<'_>,
) {
    let Outs {
        obs,
        final_obs,
        reward,
        term,
        trunc,
        fmask,
        info,
        episode,
    } = out;
    // An env that ended in next-step mode restarts instead of stepping.
    let mut steps = [false; LANES];
    for (l, slot) in slots.iter_mut().enumerate() {
        fmask[l] = false;
        steps[l] = slot.status == Status::Running;
        if slot.status == Status::Ended {
            // Only reachable in next-step mode (validation refuses it when disabled).
            episode[l] = slot.next_episode;
            info[l] = slot.start_episode(&mut obs[l * obs_len..(l + 1) * obs_len]);
            (reward[l], term[l], trunc[l]) = (0.0, false, false);
        }
    }
    let mut stepped = [None; LANES];
    match <&mut [Slot<E>; LANES]>::try_from(&mut *slots) {
        Ok(lane) if steps.iter().all(|&s| s) => {
            let mut obs = obs.chunks_exact_mut(obs_len);
            let envs = lane.each_mut().map(|s| &mut s.env);
            let acts = std::array::from_fn(|l| &actions[l * act_len..(l + 1) * act_len]);
            let outs = std::array::from_fn(|_| obs.next().expect("a full lane"));
            stepped = step_lane(envs, acts, outs).map(Some);
        }
        // A short lane (the end of the range) or one with an env restarted: one by one.
        _ => {
            for (l, ((slot, action), obs)) in slots
                .iter_mut()
                .zip(actions.chunks_exact(act_len))
                .zip(obs.chunks_exact_mut(obs_len))
                .enumerate()
            {
                if steps[l] {
                    stepped[l] = Some(slot.env.step(action, obs));
                }
            }
        }
    }
    for (l, (slot, t)) in slots.iter_mut().zip(stepped).enumerate() {
        let Some(t) = t else { continue };
        let (obs, final_obs) = (
            &mut obs[l * obs_len..(l + 1) * obs_len],
            &mut final_obs[l * obs_len..(l + 1) * obs_len],
        );
        (reward[l], term[l], trunc[l], info[l]) = (t.reward, t.terminated, t.truncated, t.info);
        if t.terminated || t.truncated {
            if mode == AutoresetMode::SameStep {
                final_obs.copy_from_slice(obs);
                fmask[l] = true;
                episode[l] = slot.next_episode;
                slot.start_episode(obs);
            } else {
                slot.status = Status::Ended;
            }
        }
    }
}

/// A batch of any task, for callers that pick the task at run time (the server).
pub trait AnyBatch: Send {
    fn spec(&self) -> &EnvSpec;
    fn num_envs(&self) -> usize;
    fn mode(&self) -> AutoresetMode;
    fn reset(&mut self, seeds: Seeds<'_>, mask: Option<&[bool]>) -> Result<(), SimError>;
    fn step(&mut self, actions: &[f32]) -> Result<(), SimError>;
    fn validate_step(&self, actions: &[f32]) -> Result<(), SimError>;
    fn step_range(&mut self, actions: &[f32], envs: std::ops::Range<usize>);
    fn step_range_serial(&mut self, actions: &[f32], envs: std::ops::Range<usize>);
    fn view(&self) -> BatchView<'_>;
    /// [`Batch::swap_envs`].
    fn swap_envs(&mut self, i: usize, j: usize);
    /// [`Batch::snapshot`].
    fn snapshot(&self, envs: &[usize]) -> Result<Vec<u8>, SimError>;
    /// [`Batch::restore`].
    fn restore(&mut self, envs: &[usize], state: &[u8]) -> Result<(), SimError>;
}

impl<T: Task> AnyBatch for Batch<T>
where
    T::Env: serde::Serialize + serde::de::DeserializeOwned + Clone,
{
    fn spec(&self) -> &EnvSpec {
        Batch::spec(self)
    }
    fn num_envs(&self) -> usize {
        Batch::num_envs(self)
    }
    fn mode(&self) -> AutoresetMode {
        Batch::mode(self)
    }
    fn reset(&mut self, seeds: Seeds<'_>, mask: Option<&[bool]>) -> Result<(), SimError> {
        Batch::reset(self, seeds, mask)
    }
    fn step(&mut self, actions: &[f32]) -> Result<(), SimError> {
        Batch::step(self, actions)
    }
    fn validate_step(&self, actions: &[f32]) -> Result<(), SimError> {
        Batch::validate_step(self, actions)
    }
    fn step_range(&mut self, actions: &[f32], envs: std::ops::Range<usize>) {
        Batch::step_range(self, actions, envs)
    }
    fn step_range_serial(&mut self, actions: &[f32], envs: std::ops::Range<usize>) {
        Batch::step_range_serial(self, actions, envs)
    }
    fn view(&self) -> BatchView<'_> {
        Batch::view(self)
    }
    fn swap_envs(&mut self, i: usize, j: usize) {
        Batch::swap_envs(self, i, j)
    }
    fn snapshot(&self, envs: &[usize]) -> Result<Vec<u8>, SimError> {
        Batch::snapshot(self, envs)
    }
    fn restore(&mut self, envs: &[usize], state: &[u8]) -> Result<(), SimError> {
        Batch::restore(self, envs, state)
    }
}
