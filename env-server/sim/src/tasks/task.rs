//! What the batch engine needs from a task, the spaces a task declares, the ground truth
//! every step reports, and the drilling core both tasks share.
//!
//! As in EnvPool, an environment implements only `reset` and `step`; seeding, autoreset and
//! batching live in [`crate::engine`], once.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::borrow::Cow;
use std::sync::Arc;

use crate::checks::{count_at_most, same, within, within_field, Checked};
use crate::physics::bone::{Bone, Layer};
use crate::physics::params::{PhysicsParams, SensorChannel};
use crate::physics::rig::{CycleSample, Reach, Rig, RigInput};

/// The random stream of one episode (see [`episode_rng`]).
pub type EpisodeRng = ChaCha8Rng;

// Here beside `EpisodeRng` rather than in the engine, which seeds every episode with it:
// the drilling core below needs it too, and the tasks layer may not import the engine.
/// The random stream of episode `episode` of an env seeded `seed`: ChaCha8 keyed by the pair
/// (and a domain tag), so it depends on nothing else.
pub fn episode_rng(seed: u64, episode: u64) -> EpisodeRng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&episode.to_le_bytes());
    key[16..24].copy_from_slice(b"osteodrl");
    EpisodeRng::from_seed(key)
}

/// One named element of an observation or action vector, with its unit and bounds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FieldSpec {
    /// Static for most fields; built for the elements of a windowed observation whose length
    /// follows the configuration.
    pub name: Cow<'static, str>,
    pub unit: &'static str,
    pub low: f32,
    pub high: f32,
    pub doc: &'static str,
}

impl FieldSpec {
    pub fn new(
        name: &'static str,
        unit: &'static str,
        (low, high): (f32, f32),
        doc: &'static str,
    ) -> Self {
        Self {
            name: Cow::Borrowed(name),
            unit,
            low,
            high,
            doc,
        }
    }

    /// The same field under another (built) name.
    pub fn renamed(&self, name: String) -> Self {
        Self {
            name: Cow::Owned(name),
            ..self.clone()
        }
    }
}

/// An observation or action space, Gymnasium style.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum Space {
    /// A float32 box of `shape`; bounds are per element, row-major. For a windowed
    /// observation of shape [cycles, signals], `fields` names the signals (the last axis).
    Box {
        shape: Vec<usize>,
        low: Vec<f32>,
        high: Vec<f32>,
        fields: Vec<FieldSpec>,
    },
    /// One integer in 0..n, carried as a float32 on the wire.
    Discrete { n: u32, names: Vec<&'static str> },
}

impl Space {
    /// Box from one row of fields repeated `rows` times (rows = 1: a plain vector).
    pub fn boxed(fields: Vec<FieldSpec>, rows: usize) -> Self {
        let shape = if rows == 1 {
            vec![fields.len()]
        } else {
            vec![rows, fields.len()]
        };
        let low = (0..rows)
            .flat_map(|_| fields.iter().map(|f| f.low))
            .collect();
        let high = (0..rows)
            .flat_map(|_| fields.iter().map(|f| f.high))
            .collect();
        Space::Box {
            shape,
            low,
            high,
            fields,
        }
    }

    /// Number of float32 values one element of this space takes.
    pub fn flat_len(&self) -> usize {
        match self {
            Space::Box { shape, .. } => shape.iter().product(),
            Space::Discrete { .. } => 1,
        }
    }
}

/// One version of a task: what it changed, and whether it can still be made. A released
/// version stays runnable with its own behaviour (pinned by its golden trajectory) until it
/// is retired, and a retired one says why (docs/reference/versions.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct TaskVersion {
    pub version: u32,
    /// What the version changed from the one before, in a sentence.
    pub change: &'static str,
    /// `None` while runnable; why it was retired otherwise.
    pub retired: Option<&'static str>,
}

impl TaskVersion {
    pub fn runnable(&self) -> bool {
        self.retired.is_none()
    }
}

/// The runnable ones of `task`'s `versions` as `NAME-vN` (`FeedControl-v2`), oldest first.
pub fn runnable_ids<'a>(
    task: &'a str,
    versions: &'a [TaskVersion],
) -> impl Iterator<Item = String> + 'a {
    versions
        .iter()
        .filter(|v| v.runnable())
        .map(move |v| format!("{task}-v{}", v.version))
}

/// `version` of `task` if it is one of `versions` and runnable: an unknown version names the
/// runnable ones, a retired one says why.
pub fn check_version(
    task: &'static str,
    versions: &[TaskVersion],
    version: u32,
) -> Result<(), crate::error::SimError> {
    match versions.iter().find(|v| v.version == version) {
        Some(TaskVersion { retired: None, .. }) => Ok(()),
        found => Err(crate::error::SimError::TaskVersion {
            task,
            version,
            retired: found.and_then(|v| v.retired),
            runnable: runnable_ids(task, versions).collect::<Vec<_>>().join(", "),
        }),
    }
}

/// Everything a client needs to build its spaces: it never copies them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EnvSpec {
    /// Task name, e.g. "FeedControl".
    pub task: &'static str,
    /// Environment version: bumped whenever the physics moves a golden trajectory.
    pub version: u32,
    pub observation: Space,
    pub action: Space,
    /// Decision period, s.
    pub decision_period_s: f64,
    /// Steps after which an episode is truncated.
    pub max_episode_steps: u32,
    /// The ground-truth fields reported with every step ([`StepInfo`]).
    pub info_fields: Vec<FieldSpec>,
}

/// Ground truth reported with every step (never part of the observation).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, serde::Deserialize)]
pub struct StepInfo {
    /// Layer under the apex ([`Layer`] as u8).
    pub layer: u8,
    /// Apex past the far-cortex exit.
    pub breakthrough_onset: bool,
    /// Full diameter past the exit (apex ≥ exit + cone height).
    pub breakthrough_complete: bool,
    /// Apex reached the critical structure.
    pub injury: bool,
    /// Thermal necrosis (time above threshold or CEM43 dose over its limit).
    pub necrosis: bool,
    /// The task's success condition held at this step.
    pub success: bool,
    /// A premature stop: Breakthrough, the stop came before breakthrough onset; FeedControl, the
    /// drill was held stopped in the exit cone, past onset but before completion.
    pub false_alarm: bool,
    /// Depth past breakthrough completion, m (0 before it).
    pub overshoot_m: f64,
    /// Apex depth, m.
    pub depth_m: f64,
    /// True thrust at the end of the step, N.
    pub thrust_n: f64,
    /// True cutting torque at the end of the step, N·m.
    pub torque_nm: f64,
    /// Bone temperature, °C.
    pub temperature_c: f64,
    /// CEM43 dose, min.
    pub cem43_min: f64,
    /// Episode time, s.
    pub time_s: f64,
    /// Depth of the far-cortex exit of this episode's bone, m.
    pub exit_depth_m: f64,
    /// When the apex first passed the far-cortex exit (breakthrough onset), s; +∞ before (never yet: an infinitely late time, so that equal states compare equal).
    pub onset_time_s: f64,
    /// Breakthrough task: when the stop was decided (agent or built-in detector), s; +∞ if none.
    pub alarm_time_s: f64,
}

impl StepInfo {
    /// Names, units and ranges of the fields, in the order of the struct.
    pub fn fields() -> Vec<FieldSpec> {
        let f = |name, unit, low, high, doc| FieldSpec::new(name, unit, (low, high), doc);
        vec![
            f("layer", "", 0.0, 6.0, "layer under the apex: 0 air, 1 soft_near, 2 near_cortex, 3 medulla, 4 far_cortex, 5 soft_far, 6 critical"),
            f("breakthrough_onset", "", 0.0, 1.0, "apex past the far-cortex exit"),
            f("breakthrough_complete", "", 0.0, 1.0, "apex at least one cone height past the exit"),
            f("injury", "", 0.0, 1.0, "apex reached the critical structure"),
            f("necrosis", "", 0.0, 1.0, "thermal necrosis"),
            f("success", "", 0.0, 1.0, "the task's success condition"),
            f("false_alarm", "", 0.0, 1.0, "premature stop: before onset (Breakthrough), before completion (FeedControl)"),
            f("overshoot_m", "m", 0.0, f32::INFINITY, "depth past breakthrough completion"),
            f("depth_m", "m", f32::NEG_INFINITY, f32::INFINITY, "apex depth"),
            f("thrust_n", "N", 0.0, f32::INFINITY, "true thrust"),
            f("torque_nm", "N·m", 0.0, f32::INFINITY, "true cutting torque"),
            f("temperature_c", "°C", f32::NEG_INFINITY, f32::INFINITY, "lumped bone temperature"),
            f("cem43_min", "min", 0.0, f32::INFINITY, "CEM43 thermal dose"),
            f("time_s", "s", 0.0, f32::INFINITY, "episode time"),
            f("exit_depth_m", "m", 0.0, f32::INFINITY, "depth of the far-cortex exit"),
            f("onset_time_s", "s", 0.0, f32::INFINITY, "time of breakthrough onset (+inf before it)"),
            f("alarm_time_s", "s", 0.0, f32::INFINITY, "time the stop was decided (+inf if none)"),
        ]
    }
}

/// What one step returns besides the observation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Transition {
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
    pub info: StepInfo,
}

/// One environment. `obs` is this env's slice of the batch's observation buffer.
///
/// A step (one decision period) is told in phases, so that the engine can run the haptic
/// cycles of several envs together ([`step_lane`]): [`Env::begin_step`] with the action, then
/// for each of the step's [`Env::cycles_per_step`] cycles [`Env::cycle_input`], the cycle of the
/// env's [`Drilling`] core, and [`Env::after_cycle`] with its sample; then [`Env::end_step`].
/// [`Env::step`] is that sequence for one env alone.
pub trait Env: Send {
    /// Starts an episode that draws everything from `rng`; writes the first observation.
    fn reset(&mut self, rng: EpisodeRng, obs: &mut [f32]) -> StepInfo;
    /// Haptic cycles in one step: the same for every env of a task.
    fn cycles_per_step(&self) -> usize;
    /// Starts a step. `action` is validated (finite; discrete values are whole).
    fn begin_step(&mut self, action: &[f32]);
    /// The rig's input for the next cycle of the step.
    fn cycle_input(&mut self) -> RigInput;
    /// After cycle `k` of the step (0-based): its sample is the core's `rig.last()`.
    fn after_cycle(&mut self, k: usize, obs: &mut [f32]);
    /// Ends the step: writes the observation and says what the step gave.
    fn end_step(&mut self, obs: &mut [f32]) -> Transition;
    /// The drilling core the cycles advance.
    fn core(&mut self) -> &mut Drilling;
    /// Heap bytes the env owns besides its own size (buffers whose length follows the
    /// configuration). For [`crate::engine::batch_cost`].
    fn heap_bytes(&self) -> usize {
        0
    }
    /// Loads a restored env (one from a snapshot) against `start`: this env's episode as
    /// the task makes it and resets it from the env's seed and episode. What the session's
    /// configuration and the episode's draws fix (the physics, the task's tables, the timing,
    /// the bone's profile, the hand) must be `start`'s and is then `start`'s (its shared
    /// constants included); the rest, the dynamic state, must be one the physics can reach,
    /// every float finite. `live`: the episode is still running (it has not ended).
    /// `Err("field.path: reason")` names what is wrong; the env is to be dropped then.
    fn adopt(&mut self, start: &Self, live: bool) -> Checked
    where
        Self: Sized;
    /// Advances one decision period.
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Transition
    where
        Self: Sized,
    {
        let [t] = step_lane([self], [action], [obs]);
        t
    }
}

/// A task: its spec, and a factory for its environments.
pub trait Task: Send + Sync + 'static {
    type Env: Env;
    fn spec(&self) -> &EnvSpec;
    fn make_env(&self) -> Self::Env;
}

/// The drilling core both tasks share: the rig, the bone, the sensor noise and the
/// bookkeeping of ground truth.
///
/// The physics and the rig's constants are shared (`Arc`) by every env a task makes (its
/// envs are clones of one core): they are a kilobyte and a half that 1024 envs would otherwise
/// each carry through the cache. A snapshot (serde) writes the physics by value; a core read
/// back from one holds placeholder rig constants until [`Drilling::adopt`] gives it its
/// batch's (nothing is derived from a snapshot's physics: it is compared with the session's).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Drilling {
    pub physics: Arc<PhysicsParams>,
    pub rig: Rig,
    pub bone: Bone,
    /// Sensor noise, seeded from the episode's stream at reset. PCG rather than ChaCha
    /// because it runs five draws per haptic cycle, where ChaCha's cost showed in the profile.
    pub noise: NoiseRng,
    pub steps: u32,
    /// Time of breakthrough onset, s (+inf before it).
    pub onset_time_s: f64,
}

/// What a restored core is checked against besides its episode's start ([`Drilling::adopt`]).
#[derive(Debug)]
pub struct Episode {
    /// The episode has not ended.
    pub live: bool,
    /// Steps after which it is truncated, and haptic cycles per step.
    pub max_steps: u32,
    pub cycles: usize,
    /// The largest feed input of the episode ([`crate::physics::rig::Reach::max_feed`]).
    pub max_feed: f64,
}

/// The generator of sensor noise within an episode.
pub type NoiseRng = rand_pcg::Pcg64Mcg;

impl Drilling {
    pub fn new(physics: &PhysicsParams) -> Self {
        Self {
            physics: Arc::new(*physics),
            rig: Rig::new(physics),
            bone: Bone::new(&physics.bit),
            noise: NoiseRng::new(0),
            steps: 0,
            onset_time_s: f64::INFINITY,
        }
    }

    /// New bone from the episode's stream, rig at rest; gives back the stream after the
    /// bone's and the noise's draws, for the task's own.
    pub fn reset(&mut self, mut rng: EpisodeRng) -> EpisodeRng {
        self.bone
            .generate(&self.physics.bone, &self.physics.bit, &mut rng);
        self.noise = NoiseRng::new(rng.random());
        self.rig.reset();
        self.steps = 0;
        self.onset_time_s = f64::INFINITY;
        rng
    }

    /// Loads a restored core against `start`, its episode's start ([`Env::adopt`]): the
    /// physics must be the session's, the bone the episode's ([`Bone::adopt`]), the rig where
    /// `e.cycles` × its steps of cycles can take it ([`Rig::adopt`]); the step count under the
    /// time limit (an episode that has not ended is short of it), the onset time set exactly
    /// when the apex is past the exit, and no later than now.
    pub fn adopt(&mut self, start: &Drilling, e: &Episode) -> Checked {
        same("physics", &*self.physics, &*start.physics)?;
        self.physics = Arc::clone(&start.physics);
        // A zero-step limit truncates at the first step.
        let limit = e.max_steps.max(1);
        let most = if e.live { limit - 1 } else { limit };
        count_at_most(
            "steps",
            u64::from(self.steps),
            u64::from(most),
            if e.live {
                "an episode still running is short of its time limit"
            } else {
                "the time limit in steps"
            },
        )?;
        let reach = Reach {
            bone: &start.bone,
            cycles: u64::from(self.steps) * e.cycles as u64,
            max_feed: e.max_feed,
            decision_s: start.physics.timing.decision_period_s,
        };
        within_field("rig", self.rig.adopt(&start.rig, &reach))?;
        within_field(
            "bone",
            self.bone.adopt(&start.bone, self.rig.last().depth_m),
        )?;
        let s = self.rig.last();
        if s.depth_m >= self.bone.exit_depth_m() {
            within("onset_time_s", self.onset_time_s, 0.0, s.t_s)
                .map_err(|e| format!("{e} (the apex is past the exit)"))?;
        } else if self.onset_time_s != f64::INFINITY {
            return Err(format!(
                "onset_time_s = {} with the apex short of the exit (+inf, not yet)",
                self.onset_time_s
            ));
        }
        Ok(())
    }

    /// One haptic cycle.
    #[inline]
    pub fn cycle(&mut self, input: &RigInput) -> &CycleSample {
        Self::cycles([(&mut *self, input)]);
        self.rig.last()
    }

    /// One haptic cycle of `L` cores together ([`Rig::step_cycles`]); each one's sample is
    /// then its `rig.last()`.
    #[inline]
    pub fn cycles<const L: usize>(mut cores: [(&mut Drilling, &RigInput); L]) {
        Rig::step_cycles(cores.each_mut().map(|(d, input)| {
            let d = &mut **d;
            (&mut d.rig, &mut d.bone, *input, &mut d.noise)
        }));
        for (d, _) in cores.iter_mut() {
            let s = d.rig.last();
            if d.onset_time_s.is_infinite() && s.depth_m >= d.bone.exit_depth_m() {
                d.onset_time_s = s.t_s;
            }
        }
    }

    /// Ground truth for the rig's current state.
    pub fn truth(&self) -> StepInfo {
        let s = self.rig.last();
        let th = &self.physics.thermal;
        let completion = self.bone.completion_depth_m();
        StepInfo {
            layer: s.layer,
            breakthrough_onset: s.depth_m >= self.bone.exit_depth_m(),
            breakthrough_complete: s.depth_m >= completion,
            injury: s.layer == Layer::Critical as u8,
            necrosis: s.time_above_threshold_s >= th.necrosis_time_s
                || s.cem43_min >= th.necrosis_cem43_min,
            success: false,
            false_alarm: false,
            overshoot_m: (s.depth_m - completion).max(0.0),
            depth_m: s.depth_m,
            thrust_n: s.thrust_n,
            torque_nm: s.torque_nm,
            temperature_c: s.temperature_c,
            cem43_min: s.cem43_min,
            time_s: s.t_s,
            exit_depth_m: self.bone.exit_depth_m(),
            onset_time_s: self.onset_time_s,
            alarm_time_s: f64::INFINITY,
        }
    }
}

/// A sensor's range as f32 observation bounds.
pub(crate) fn bounds(ch: &SensorChannel) -> (f32, f32) {
    (ch.min as f32, ch.max as f32)
}

/// Inner steps (substeps × envs) a lane runs between two yields of its thread
/// (`sched_yield`), cycle boundaries rounded up. A thread waiting for a core, such as a
/// server's I/O thread with a light session's request, then gets it within that much work
/// (~0.05 ms) instead of at the end of the lane's step (up to 10⁴ inner steps × 8 envs, about
/// a millisecond) or of the running thread's time slice (~3 ms under EEVDF). A yield is a
/// system call of about a microsecond and returns at once when nothing waits; at the default
/// timing a lane's whole step is below this, and never yields. It changes no result.
pub const YIELD_WORK: usize = 4096;

/// Haptic cycles a lane of `envs` envs at `substeps` inner steps a cycle runs between yields:
/// the fewest that make [`YIELD_WORK`].
pub fn cycles_per_yield(substeps: usize, envs: usize) -> usize {
    YIELD_WORK.div_ceil((substeps * envs).max(1))
}

/// One step of `L` envs together, their haptic cycles run side by side
/// ([`Drilling::cycles`]). Each env goes through the phases of [`Env`] in the order
/// [`Env::step`] takes them alone, and no env reads another's state, so the result is bit for
/// bit that of `L` separate steps. A long step yields the thread between cycles
/// ([`YIELD_WORK`]).
pub fn step_lane<E: Env, const L: usize>(
    mut envs: [&mut E; L],
    actions: [&[f32]; L],
    mut obs: [&mut [f32]; L],
) -> [Transition; L] {
    let cycles = envs[0].cycles_per_step();
    let cycles_per_yield = cycles_per_yield(envs[0].core().physics.timing.substeps(), L);
    for (env, action) in envs.iter_mut().zip(actions) {
        env.begin_step(action);
    }
    for k in 0..cycles {
        let inputs: [RigInput; L] = std::array::from_fn(|l| envs[l].cycle_input());
        // Array `map` runs in order, so the iterator pairs env l with input l.
        let mut input = inputs.iter();
        Drilling::cycles(
            envs.each_mut()
                .map(|env| (env.core(), input.next().expect("one input per env"))),
        );
        for (env, obs) in envs.iter_mut().zip(obs.iter_mut()) {
            env.after_cycle(k, obs);
        }
        if (k + 1) % cycles_per_yield == 0 && k + 1 < cycles {
            std::thread::yield_now();
        }
    }
    std::array::from_fn(|l| envs[l].end_step(obs[l]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::params::TimingParams;

    /// Envs of a lane (the engine's `LANES`; the engine imports this module, not the reverse).
    const LANE: usize = 8;

    #[test]
    fn a_lane_yields_after_about_yield_work_and_never_at_the_default_timing() {
        // Default: 10 substeps × 8 envs = 80 inner steps a cycle, 10 cycles: 800 in the whole
        // step, below 4096, so the lane runs its step without a yield.
        let t = TimingParams::default();
        assert_eq!((t.substeps(), t.cycles_per_decision()), (10, 10));
        assert!(cycles_per_yield(t.substeps(), LANE) > t.cycles_per_decision());
        // The heaviest cycle, 1000 substeps × 8 envs = 8000 ≥ 4096: a yield after every cycle.
        assert_eq!(cycles_per_yield(1000, LANE), 1);
        // 100 substeps × 8 = 800 a cycle: ⌈4096 / 800⌉ = 6 cycles, 4800 inner steps.
        assert_eq!(cycles_per_yield(100, LANE), 6);
        // One env alone (the serial path) at 100 substeps: ⌈4096 / 100⌉ = 41 cycles.
        assert_eq!(cycles_per_yield(100, 1), 41);
    }
}
