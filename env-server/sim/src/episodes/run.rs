//! [`EpisodeRun`]: seeds driven to the end of their episodes by a built-in actor.

use super::actors::{np_maximum, Actor, ActorKind};
use crate::config::ModelConfig;
use crate::engine::{make_batch, AnyBatch, AutoresetMode, Seeds};
use crate::error::SimError;
use crate::tasks::task::StepInfo;

/// One episode, summed up as `osteodrill.eval.evaluation.episodes` sums up the steps it
/// receives: the same fields, the same arithmetic, the same bits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeRecord {
    /// Its seed: the episode is episode 0 of this seed.
    pub seed: u64,
    /// Sum of its float32 rewards, added in float64 step by step.
    pub episode_return: f64,
    /// Steps it took.
    pub length: u64,
    pub terminated: bool,
    pub truncated: bool,
    /// Ground truth of its last step.
    pub info: StepInfo,
    /// Largest `info.thrust_n` over its steps (the reset's not counted; 0 if none is larger), N.
    pub peak_thrust_n: f64,
    /// Largest `info.temperature_c` over its steps (the same way), °C.
    pub peak_temperature_c: f64,
    /// `info.time_s` at its first step with breakthrough complete; NaN if it never was, s.
    pub time_to_breakthrough_s: f64,
}

/// The sums of the episode running in a slot.
#[derive(Debug, Clone, Copy)]
struct Running {
    /// Its index in the run's seeds.
    item: usize,
    episode_return: f64,
    length: u64,
    peak_thrust_n: f64,
    peak_temperature_c: f64,
    time_to_breakthrough_s: f64,
}

impl Running {
    fn new(item: usize) -> Self {
        Self {
            item,
            episode_return: 0.0,
            length: 0,
            peak_thrust_n: 0.0,
            peak_temperature_c: 0.0,
            time_to_breakthrough_s: f64::NAN,
        }
    }
}

/// Episode 0 of each of a list of seeds, run to its end by a built-in actor on a batch of
/// `width` slots (autoreset disabled): a slot whose episode ended takes the next seed, or,
/// with none left, is swapped behind the running ones and stops stepping — the running envs
/// stay together, so that each step is one call over whole lanes. Each record depends on its
/// seed alone (every episode draws from its own seed's stream, the actor's memory of a slot
/// is reset with it), so the records are the same for any width, thread count or split into
/// [`EpisodeRun::advance`] calls. Resumable: a server advances it a slice at a time between
/// other sessions' work.
pub struct EpisodeRun {
    batch: Box<dyn AnyBatch>,
    actor: Box<dyn Actor>,
    seeds: Vec<u64>,
    /// Next seed to start.
    next: usize,
    /// The sums of each slot's episode; slots `..active` are running.
    slots: Vec<Running>,
    active: usize,
    slot_seed: Vec<u64>,
    refill: Vec<bool>,
    finished: Vec<bool>,
    actions: Vec<f32>,
    /// The ended episodes' records with their index in `seeds`, in the order they ended: the
    /// memory grows with the episodes run, not with the seeds asked for (a call stopped at its
    /// deadline holds only what it ran).
    records: Vec<(usize, EpisodeRecord)>,
    env_steps: u64,
}

impl std::fmt::Debug for EpisodeRun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeRun")
            .field("seeds", &self.seeds.len())
            .field("next", &self.next)
            .field("active", &self.active)
            .field("env_steps", &self.env_steps)
            .finish_non_exhaustive()
    }
}

impl EpisodeRun {
    /// A run of `seeds` on `task` (a name, or `NAME-vN` for one of its versions) under `config`, `width` envs at a time (at most the
    /// seeds'; at least 1). Validates the configuration and the actor's task first.
    pub fn new(
        task: &str,
        config: &ModelConfig,
        seeds: Vec<u64>,
        actor: ActorKind,
        width: usize,
    ) -> Result<Self, SimError> {
        let width = width.clamp(1, seeds.len().max(1));
        let mut actor = actor.make(crate::engine::parse_task(task)?.0, width)?;
        let mut batch = make_batch(task, config, width, 0, AutoresetMode::Disabled)?;
        let slot_seed: Vec<u64> = (0..width)
            .map(|i| seeds.get(i).copied().unwrap_or(0))
            .collect();
        batch.reset(Seeds::PerEnv(&slot_seed), None)?;
        let active = width.min(seeds.len());
        for i in 0..active {
            actor.reset(i);
        }
        let act_len = batch.spec().action.flat_len();
        Ok(Self {
            actor,
            next: active,
            records: Vec::new(),
            seeds,
            slots: (0..width).map(Running::new).collect(),
            active,
            slot_seed,
            refill: vec![false; width],
            finished: vec![false; width],
            actions: vec![0.0; width * act_len],
            batch,
            env_steps: 0,
        })
    }

    /// Whether every episode has ended.
    pub fn is_done(&self) -> bool {
        self.active == 0
    }

    /// Env-steps taken so far (ended slots take none).
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// Steps every running slot once, then again while `keep_going()` says so and episodes
    /// remain. Returns [`EpisodeRun::is_done`].
    pub fn advance(&mut self, mut keep_going: impl FnMut() -> bool) -> bool {
        let spec = self.batch.spec();
        let (obs_len, act_len) = (spec.observation.flat_len(), spec.action.flat_len());
        while self.active > 0 {
            let n = self.active;
            let view = self.batch.view();
            for i in 0..n {
                self.actor.act(
                    i,
                    &view.obs[i * obs_len..(i + 1) * obs_len],
                    &mut self.actions[i * act_len..(i + 1) * act_len],
                );
            }
            self.batch.step_range(&self.actions, 0..n);
            self.env_steps += n as u64;
            let view = self.batch.view();
            self.refill.fill(false);
            self.finished.fill(false);
            for (i, r) in self.slots[..n].iter_mut().enumerate() {
                let info = &view.info[i];
                r.episode_return += view.reward[i] as f64;
                r.length += 1;
                r.peak_thrust_n = np_maximum(r.peak_thrust_n, info.thrust_n);
                r.peak_temperature_c = np_maximum(r.peak_temperature_c, info.temperature_c);
                if r.time_to_breakthrough_s.is_nan() && info.breakthrough_complete {
                    r.time_to_breakthrough_s = info.time_s;
                }
                if !(view.terminated[i] || view.truncated[i]) {
                    continue;
                }
                self.records.push((
                    r.item,
                    EpisodeRecord {
                        seed: self.slot_seed[i],
                        episode_return: r.episode_return,
                        length: r.length,
                        terminated: view.terminated[i],
                        truncated: view.truncated[i],
                        info: *info,
                        peak_thrust_n: r.peak_thrust_n,
                        peak_temperature_c: r.peak_temperature_c,
                        time_to_breakthrough_s: r.time_to_breakthrough_s,
                    },
                ));
                if self.next < self.seeds.len() {
                    *r = Running::new(self.next);
                    self.slot_seed[i] = self.seeds[self.next];
                    self.refill[i] = true;
                    self.next += 1;
                } else {
                    self.finished[i] = true;
                }
            }
            if self.refill[..n].iter().any(|&r| r) {
                self.batch
                    .reset(Seeds::PerEnv(&self.slot_seed), Some(&self.refill))
                    .expect("the seeds and mask are the batch's size");
                for i in (0..n).filter(|&i| self.refill[i]) {
                    self.actor.reset(i);
                }
            }
            // Finished slots behind the running ones, from the back: every slot behind `i`
            // has been placed already, so the last running one is running.
            for i in (0..n).rev().filter(|&i| self.finished[i]) {
                self.active -= 1;
                let last = self.active;
                self.batch.swap_envs(i, last);
                self.actor.swap(i, last);
                self.slots.swap(i, last);
                self.slot_seed.swap(i, last);
            }
            if !keep_going() {
                break;
            }
        }
        self.is_done()
    }

    /// Every record, in the seeds' order, once the run is done (a panic before).
    pub fn into_records(self) -> Vec<EpisodeRecord> {
        assert!(self.is_done(), "records of a run still going");
        let mut records = self.records;
        // Each index once (a slot takes each seed's index once): the order is the seeds'.
        records.sort_unstable_by_key(|&(item, _)| item);
        records.into_iter().map(|(_, r)| r).collect()
    }
}

/// Every record of `seeds` (in their order), run `width` envs at a time.
pub fn run_episodes(
    task: &str,
    config: &ModelConfig,
    seeds: Vec<u64>,
    actor: ActorKind,
    width: usize,
) -> Result<Vec<EpisodeRecord>, SimError> {
    let mut run = EpisodeRun::new(task, config, seeds, actor, width)?;
    run.advance(|| true);
    Ok(run.into_records())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(toml: &str) -> ModelConfig {
        toml::from_str(toml).unwrap()
    }

    #[test]
    fn records_depend_on_the_seeds_alone_and_ended_slots_do_not_step() {
        let cfg = config("[bone]\nsite = \"humerus\"\n");
        let seeds: Vec<u64> = vec![7, 3, 11, 3, 40, 5, 9];
        let one = run_episodes(
            "FeedControl",
            &cfg,
            seeds.clone(),
            ActorKind::ForceLimited,
            1,
        )
        .unwrap();
        for width in [3, 8, 100] {
            let mut run = EpisodeRun::new(
                "FeedControl",
                &cfg,
                seeds.clone(),
                ActorKind::ForceLimited,
                width,
            )
            .unwrap();
            // Advanced a step at a time: the same as in one go.
            while !run.advance(|| false) {}
            let env_steps = run.env_steps();
            let records = run.into_records();
            assert_eq!(records, one, "width {width}");
            // Each episode's steps and no more: a slot past its last seed stops.
            let lengths: u64 = records.iter().map(|r| r.length).sum();
            assert_eq!(env_steps, lengths, "width {width}");
        }
        // The same seed twice is the same episode; the seeds are reported in their order.
        assert_eq!(one[1], one[3]);
        assert_eq!(one.iter().map(|r| r.seed).collect::<Vec<_>>(), seeds);
        for r in &one {
            assert!(r.terminated || r.truncated);
            assert!(r.length >= 1 && r.peak_thrust_n >= r.info.thrust_n);
            // A success has completed breakthrough, at a time before the episode's end.
            if r.info.success {
                assert!(r.time_to_breakthrough_s <= r.info.time_s);
            }
        }
    }

    #[test]
    fn the_hand_runs_breakthrough_and_its_detector_decides_the_stop() {
        let seeds: Vec<u64> = (0..6).collect();
        let none = run_episodes(
            "Breakthrough",
            &config("[detector]\nkind = \"none\"\n"),
            seeds.clone(),
            ActorKind::Hand,
            4,
        )
        .unwrap();
        let kalman = run_episodes(
            "Breakthrough",
            &config("[detector]\nkind = \"kalman\"\n"),
            seeds,
            ActorKind::Hand,
            4,
        )
        .unwrap();
        // The hand alone never alarms; the Kalman detector alarms on some bone.
        assert!(none.iter().all(|r| r.info.alarm_time_s.is_infinite()));
        assert!(kalman.iter().any(|r| r.info.alarm_time_s.is_finite()));
        assert!(EpisodeRun::new(
            "FeedControl",
            &ModelConfig::default(),
            vec![1],
            ActorKind::Hand,
            1
        )
        .is_err());
        // No seeds: done at once, no records.
        let empty = EpisodeRun::new(
            "Breakthrough",
            &ModelConfig::default(),
            vec![],
            ActorKind::Hand,
            8,
        )
        .unwrap();
        assert!(empty.is_done() && empty.into_records().is_empty());
    }
}
