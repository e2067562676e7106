//! Open sessions, their limits, and the reaping of idle ones.

use osteodrill_sim::{AnyBatch, AutoresetMode};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};
use tokio::sync::Mutex;

use crate::error::ServiceError;
use crate::proto;

/// Limits a server enforces (the wire's `Limits`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub max_sessions: usize,
    pub max_envs_per_session: usize,
    pub max_total_envs: usize,
    pub max_request_bytes: usize,
    pub max_response_bytes: usize,
    pub session_lease: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_sessions: 64,
            // 16384 Breakthrough envs: ~4.7 MB of observations per step (plus as much again of
            // final observations in same-step mode), ~0.6 GB of bone profiles and ~50 MB of felt
            // profiles (3.2 KB per env).
            max_envs_per_session: 16384,
            max_total_envs: 65536,
            // The largest legal request (16384 × 2 float32 actions) is 128 KiB.
            max_request_bytes: 4 << 20,
            // The largest legal response is ~16 MB (16384 Breakthrough envs, same-step).
            max_response_bytes: 64 << 20,
            session_lease: Duration::from_secs(600),
        }
    }
}

impl Limits {
    pub fn to_proto(&self) -> proto::Limits {
        proto::Limits {
            max_sessions: self.max_sessions as u32,
            max_envs_per_session: self.max_envs_per_session as u32,
            max_total_envs: self.max_total_envs as u64,
            max_request_bytes: self.max_request_bytes as u64,
            max_response_bytes: self.max_response_bytes as u64,
            session_lease_s: self.session_lease.as_secs_f64(),
        }
    }
}

/// One open session: a batch behind an async mutex, so that concurrent steps of one session
/// are served one at a time, in arrival order (tokio's mutex is fair).
pub struct Session {
    pub id: String,
    pub num_envs: usize,
    pub mode: AutoresetMode,
    pub spec: osteodrill_sim::EnvSpec,
    pub config_toml: String,
    pub batch: Arc<Mutex<Box<dyn AnyBatch>>>,
    last_used_ms: AtomicU64,
}

impl std::fmt::Debug for Session {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Session").field("id", &self.id).field("num_envs", &self.num_envs).field("task", &self.spec.task).finish()
    }
}

/// The open sessions.
#[derive(Debug)]
pub struct Sessions {
    limits: Limits,
    epoch: Instant,
    map: RwLock<HashMap<String, Arc<Session>>>,
}

impl Sessions {
    pub fn new(limits: Limits) -> Self {
        Self { limits, epoch: Instant::now(), map: RwLock::new(HashMap::new()) }
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    fn now_ms(&self) -> u64 {
        self.epoch.elapsed().as_millis() as u64
    }

    /// Checks `num_envs` against the per-session limit (before any batch is built).
    pub fn check_num_envs(&self, num_envs: usize) -> Result<(), ServiceError> {
        if num_envs == 0 {
            return Err(ServiceError::invalid("num_envs", "must be at least 1"));
        }
        if num_envs > self.limits.max_envs_per_session {
            return Err(ServiceError::invalid("num_envs", format!("{num_envs} is above this server's max_envs_per_session = {}", self.limits.max_envs_per_session)));
        }
        Ok(())
    }

    /// Registers a new session under a fresh unguessable id, within the limits.
    pub fn insert(&self, batch: Box<dyn AnyBatch>, config_toml: String) -> Result<Arc<Session>, ServiceError> {
        // 128 bits from the thread-local CSPRNG (ChaCha12 seeded by the OS).
        let id = format!("{:032x}", rand::random::<u128>());
        let session = Arc::new(Session {
            id: id.clone(),
            num_envs: batch.num_envs(),
            mode: batch.mode(),
            spec: batch.spec().clone(),
            config_toml,
            batch: Arc::new(Mutex::new(batch)),
            last_used_ms: AtomicU64::new(self.now_ms()),
        });
        let mut map = self.map.write().expect("session map lock");
        if map.len() >= self.limits.max_sessions {
            return Err(ServiceError::ResourceExhausted { limit: "max_sessions", reason: format!("{} sessions are open, the limit is {}", map.len(), self.limits.max_sessions) });
        }
        let total: usize = map.values().map(|s| s.num_envs).sum();
        if total + session.num_envs > self.limits.max_total_envs {
            return Err(ServiceError::ResourceExhausted {
                limit: "max_total_envs",
                reason: format!("{total} envs are open and {} more would pass the limit of {}", session.num_envs, self.limits.max_total_envs),
            });
        }
        map.insert(id, session.clone());
        Ok(session)
    }

    /// The session `id`, marked as used now.
    pub fn get(&self, id: &str) -> Result<Arc<Session>, ServiceError> {
        let session = self.map.read().expect("session map lock").get(id).cloned().ok_or_else(|| ServiceError::SessionNotFound(id.to_string()))?;
        session.last_used_ms.store(self.now_ms(), Ordering::Relaxed);
        Ok(session)
    }

    pub fn remove(&self, id: &str) -> Result<Arc<Session>, ServiceError> {
        self.map.write().expect("session map lock").remove(id).ok_or_else(|| ServiceError::SessionNotFound(id.to_string()))
    }

    pub fn len(&self) -> usize {
        self.map.read().expect("session map lock").len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Closes sessions idle for longer than the lease and not busy; returns their ids.
    pub fn reap(&self) -> Vec<String> {
        let now = self.now_ms();
        let lease = self.limits.session_lease.as_millis() as u64;
        let mut map = self.map.write().expect("session map lock");
        let idle: Vec<String> = map
            .values()
            .filter(|s| now.saturating_sub(s.last_used_ms.load(Ordering::Relaxed)) > lease && s.batch.try_lock().is_ok())
            .map(|s| s.id.clone())
            .collect();
        for id in &idle {
            map.remove(id);
        }
        idle
    }
}
