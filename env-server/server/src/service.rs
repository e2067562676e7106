//! The `osteodrill.v1.Osteodrill` handlers: validate, hand off to the simulation pool, map
//! the result. Simulation work (building, resetting, stepping a batch, encoding its
//! tensors) runs on the rayon pool, never on a tokio worker.

use osteodrill_sim::{AutoresetMode, ModelConfig, Seeds};
use std::pin::Pin;
use std::sync::Arc;
use tokio::sync::{mpsc, oneshot, watch};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use crate::convert;
use crate::error::{short_id, ServiceError};
use crate::proto::{self, osteodrill_server::Osteodrill};
use crate::sessions::{Owner, Session, SessionBatch, Sessions};

/// Inner steps of work per chunk of a Step (~1 ms on one core). A batch is stepped chunk by
/// chunk within one job on the pool; between chunks the job checks whether the step should
/// stop (its deadline, its client gone), whether another request's job is waiting for the
/// pool, and whether it has run for [`YIELD_AFTER`]: then it hands the rest of the step back,
/// to be queued behind the waiting jobs, so one heavy session delays another by about a
/// chunk. The time-based yield matters on a machine whose cores the clients share: a job
/// that never lets go keeps the I/O threads, and the next request, off the CPU.
pub const CHUNK_WORK: u64 = 1 << 16;

/// Longest a step's job runs before it hands the rest back to the pool's queue.
pub const YIELD_AFTER: std::time::Duration = std::time::Duration::from_millis(2);

/// When a step should stop between chunks: its deadline, or its client gone.
pub struct Stop {
    // (Debug by hand below: the closure has none.)
    deadline: Option<std::time::Instant>,
    gone: Box<dyn Fn() -> bool + Send + Sync>,
}

/// Set when a unary Step's future is dropped (its client went away), for its job to see.
struct DropFlag(Arc<std::sync::atomic::AtomicBool>);

impl Drop for DropFlag {
    fn drop(&mut self) {
        self.0.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

impl std::fmt::Debug for Stop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stop").field("deadline", &self.deadline).finish_non_exhaustive()
    }
}

impl Stop {
    /// A unary call: its deadline, and its future dropped (a client that went away).
    fn unary<T>(req: &Request<T>) -> (Self, DropFlag) {
        let flag = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let seen = flag.clone();
        (Self { deadline: deadline(req.metadata()), gone: Box::new(move || seen.load(std::sync::atomic::Ordering::Relaxed)) }, DropFlag(flag))
    }

    fn check(&self) -> Result<(), ServiceError> {
        if self.deadline.is_some_and(|d| std::time::Instant::now() >= d) {
            return Err(ServiceError::DeadlineExceeded("the call's deadline passed during the step".into()));
        }
        if (self.gone)() {
            return Err(ServiceError::Cancelled("the client went away during the step".into()));
        }
        Ok(())
    }
}

/// The deadline of a call from its `grpc-timeout` metadata (`<digits><unit>`, unit H M S m u n).
pub fn deadline(metadata: &tonic::metadata::MetadataMap) -> Option<std::time::Instant> {
    let v = metadata.get("grpc-timeout")?.to_str().ok()?;
    let (digits, unit) = v.split_at(v.len().checked_sub(1)?);
    let n: u64 = digits.parse().ok().filter(|_| digits.len() <= 8)?;
    let d = match unit {
        "H" => std::time::Duration::from_secs(n.saturating_mul(3600)),
        "M" => std::time::Duration::from_secs(n.saturating_mul(60)),
        "S" => std::time::Duration::from_secs(n),
        "m" => std::time::Duration::from_millis(n),
        "u" => std::time::Duration::from_micros(n),
        "n" => std::time::Duration::from_nanos(n),
        _ => return None,
    };
    std::time::Instant::now().checked_add(d)
}

/// Fewest envs in a chunk (the engine's smallest parallel task): a chunk of heavy envs
/// (10 000 inner steps each) stays near CHUNK_WORK rather than several times it.
const MIN_CHUNK_ENVS: usize = 8;

/// Where a job of a step got to.
enum Done {
    /// Every env stepped: the response (boxed: the other variants are a word).
    Response(Box<proto::StepResponse>),
    /// Handed back at this env to let waiting work run first.
    Yielded(usize),
    /// Stopped (deadline, client gone) with the batch partly stepped.
    Stopped,
}

/// What a step's jobs share.
#[derive(Clone)]
struct Run {
    n: usize,
    chunk: usize,
    same_step: bool,
    queued: Arc<std::sync::atomic::AtomicUsize>,
    stop: Arc<Stop>,
}

impl Run {
    /// Steps chunks from env `start` on, until the batch is done, another job waits for the
    /// pool, or the step should stop. A step of more than one chunk marks the batch `broken`
    /// at its first chunk and clears it with its last.
    fn chunks(&self, guard: &mut SessionBatch, actions: &[f32], mut start: usize) -> Done {
        let n = self.n;
        let began = std::time::Instant::now();
        loop {
            let end = (start + self.chunk).min(n);
            if start == 0 && end < n {
                guard.broken = Some(format!("a step of this session was stopped after some of its {n} envs (its deadline passed or its client went away)"));
            }
            guard.batch.step_range(actions, start..end);
            start = end;
            if start == n {
                guard.broken = None;
                return Done::Response(Box::new(convert::step_response(guard.batch.spec(), &guard.batch.view(), self.same_step)));
            }
            if self.stop.check().is_err() {
                return Done::Stopped;
            }
            if self.queued.load(std::sync::atomic::Ordering::Relaxed) > 0 || began.elapsed() >= YIELD_AFTER {
                return Done::Yielded(start);
            }
        }
    }
}

/// The caller, as the authentication interceptor put it into the request.
fn owner<T>(req: &Request<T>) -> Owner {
    req.extensions().get::<Owner>().copied().unwrap_or_default()
}

/// The service state shared by every handler.
#[derive(Debug, Clone)]
pub struct OsteodrillService {
    sessions: Arc<Sessions>,
    pool: Arc<rayon::ThreadPool>,
    shutdown: watch::Receiver<bool>,
    /// Jobs handed to the pool and not yet started: what a long step yields to.
    queued: Arc<std::sync::atomic::AtomicUsize>,
}

type Reply<T> = Result<Response<T>, Status>;

/// Resolves once the server is shutting down.
async fn until_down(mut rx: watch::Receiver<bool>) {
    let _ = rx.wait_for(|&down| down).await;
}

fn parse_config(doc: &str) -> Result<ModelConfig, ServiceError> {
    Ok(ModelConfig::from_toml(doc)?)
}

fn autoreset_mode(raw: i32) -> Result<AutoresetMode, ServiceError> {
    use proto::AutoresetMode as P;
    match P::try_from(raw) {
        Ok(P::Unspecified | P::NextStep) => Ok(AutoresetMode::NextStep),
        Ok(P::SameStep) => Ok(AutoresetMode::SameStep),
        Ok(P::Disabled) => Ok(AutoresetMode::Disabled),
        Err(_) => Err(ServiceError::invalid("autoreset_mode", format!("unknown value {raw}"))),
    }
}

impl OsteodrillService {
    pub fn new(sessions: Arc<Sessions>, pool: Arc<rayon::ThreadPool>, shutdown: watch::Receiver<bool>) -> Self {
        Self { sessions, pool, shutdown, queued: Arc::default() }
    }

    /// Runs `f` on the simulation pool and awaits its result.
    async fn on_pool<T: Send + 'static>(&self, f: impl FnOnce() -> Result<T, ServiceError> + Send + 'static) -> Result<T, ServiceError> {
        let (tx, rx) = oneshot::channel();
        let queued = self.queued.clone();
        queued.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        self.pool.spawn(move || {
            queued.fetch_sub(1, std::sync::atomic::Ordering::Relaxed);
            let _ = tx.send(f());
        });
        rx.await.map_err(|_| ServiceError::Internal("the simulation worker failed (see the server log)".into()))?
    }

    async fn create_session_inner(&self, req: proto::CreateSessionRequest, owner: Owner) -> Result<proto::CreateSessionResponse, ServiceError> {
        // The request's size was checked on its encoded bytes before decoding (wire_status).
        match req.protocol_version {
            0 => return Err(ServiceError::invalid("protocol_version", format!("required; this server speaks {}", proto::PROTOCOL_VERSION))),
            v if v < proto::PROTOCOL_VERSION => {
                return Err(ServiceError::FailedPrecondition(format!(
                    "the client speaks protocol {v} and this server speaks {}: upgrade the client (the osteodrill Python package)",
                    proto::PROTOCOL_VERSION
                )))
            }
            v if v > proto::PROTOCOL_VERSION => {
                return Err(ServiceError::FailedPrecondition(format!(
                    "the client speaks protocol {v} and this server speaks {}: upgrade osteodrill-server",
                    proto::PROTOCOL_VERSION
                )))
            }
            _ => {}
        }
        let num_envs = req.num_envs as usize;
        self.sessions.check_num_envs(num_envs)?;
        let mode = autoreset_mode(req.autoreset_mode)?;
        let config = parse_config(&req.config_toml)?;
        let effective = toml::to_string(&config).map_err(|e| ServiceError::Internal(format!("serialising the configuration: {e}")))?;
        let (task, seed) = (req.task, req.seed);
        // Memory and work are bounded from the configuration before anything is built.
        let cost = osteodrill_sim::batch_cost(&task, &config, num_envs)?;
        let reservation = self.sessions.admit(&cost, num_envs)?;
        let same_step = mode == AutoresetMode::SameStep;
        let (batch, response_bytes) = self
            .on_pool(move || {
                let batch = osteodrill_sim::make_batch(&task, &config, num_envs, seed, mode)?;
                // Every tensor of a step response has a fixed size: a fresh batch's is the size.
                let bytes = prost::Message::encoded_len(&convert::step_response(batch.spec(), &batch.view(), same_step));
                Ok((batch, bytes))
            })
            .await?;
        let session = self.sessions.insert(reservation, batch, effective, owner, cost);
        tracing::info!(session = %short_id(&session.id), task = session.spec.task, num_envs, seed, ?mode, memory_mb = cost.bytes >> 20, "session created");
        Ok(proto::CreateSessionResponse {
            session_id: session.id.clone(),
            spec: Some(convert::spec(&session.spec)),
            protocol_version: proto::PROTOCOL_VERSION,
            effective_config_toml: session.config_toml.clone(),
            estimated_memory_bytes: cost.bytes as u64,
            step_response_bytes: response_bytes as u64,
        })
    }

    async fn reset_inner(&self, req: proto::ResetRequest, owner: Owner) -> Result<proto::ResetResponse, ServiceError> {
        let session = self.sessions.get(&req.session_id, &owner)?;
        // Mask and seed counts are checked by the batch itself (SimError::Shape names them).
        let guard = session.batch.clone().lock_owned().await;
        let spec = session.spec.clone();
        self.on_pool(move || {
            let mut guard = guard;
            let seeds = match &req.seeding {
                None => Seeds::Continue,
                Some(proto::reset_request::Seeding::BaseSeed(s)) => Seeds::Base(*s),
                Some(proto::reset_request::Seeding::Seeds(s)) => Seeds::PerEnv(&s.values),
            };
            let mask = (!req.reset_mask.is_empty()).then_some(&req.reset_mask[..]);
            let full = mask.is_none_or(|m| m.iter().all(|&b| b));
            guard.batch.reset(seeds, mask)?;
            // A full reset makes a batch whose step was cut short consistent again.
            if full {
                guard.broken = None;
            }
            Ok(convert::reset_response(&spec, &guard.batch.view()))
        })
        .await
    }

    /// One Step: checked, decoded and stepped chunk by chunk in a job on the pool (see
    /// [`CHUNK_WORK`]); a job that yields to waiting work or stops hands back where it got
    /// to; the job that steps the last env encodes the response.
    async fn step_inner(&self, req: proto::StepRequest, owner: Owner, stop: Arc<Stop>) -> Result<proto::StepResponse, ServiceError> {
        let session: Arc<Session> = self.sessions.get(&req.session_id, &owner)?;
        let guard = session.batch.clone().lock_owned().await;
        if let Some(why) = &guard.broken {
            return Err(ServiceError::FailedPrecondition(format!("{why}: reset every env of the session (Reset without a mask) to go on")));
        }
        stop.check()?;
        let n = session.num_envs;
        let mut shape = vec![n as u32];
        shape.extend(convert::element_shape(&session.spec.action));
        let same_step = session.mode == AutoresetMode::SameStep;
        let chunk = ((CHUNK_WORK / session.cost.inner_steps_per_env_step.max(1)) as usize).max(MIN_CHUNK_ENVS);
        let run = Run { n, chunk, same_step, queued: self.queued.clone(), stop: stop.clone() };
        let (mut guard, actions, mut done) = self
            .on_pool({
                let run = run.clone();
                move || {
                    let mut guard = guard;
                    let actions = Arc::new(convert::decode_f32(req.actions.as_ref(), "actions", &shape)?);
                    guard.batch.validate_step(&actions)?;
                    let done = run.chunks(&mut guard, &actions, 0);
                    Ok((guard, actions, done))
                }
            })
            .await?;
        loop {
            match done {
                Done::Response(r) => return Ok(*r),
                // Stopping leaves `broken` set: the guard goes with the batch partly stepped.
                Done::Stopped => return Err(stop.check().err().unwrap_or_else(|| ServiceError::Cancelled("the step was stopped".into()))),
                Done::Yielded(start) => {
                    let (run, actions) = (run.clone(), actions.clone());
                    (guard, done) = self
                        .on_pool(move || {
                            let mut guard = guard;
                            let done = run.chunks(&mut guard, &actions, start);
                            Ok((guard, done))
                        })
                        .await?;
                }
            }
        }
    }

    async fn get_spec_inner(&self, req: proto::GetSpecRequest, owner: Owner) -> Result<proto::GetSpecResponse, ServiceError> {
        let spec = match req.target {
            Some(proto::get_spec_request::Target::SessionId(id)) => convert::spec(&self.sessions.get(&id, &owner)?.spec),
            Some(proto::get_spec_request::Target::Task(q)) => {
                let config = parse_config(&q.config_toml)?;
                let batch = self.on_pool(move || Ok(osteodrill_sim::make_batch(&q.task, &config, 1, 0, AutoresetMode::NextStep)?)).await?;
                convert::spec(batch.spec())
            }
            None => return Err(ServiceError::invalid("target", "give a session_id or a task")),
        };
        Ok(proto::GetSpecResponse { spec: Some(spec) })
    }
}

#[tonic::async_trait]
impl Osteodrill for OsteodrillService {
    async fn get_server_info(&self, _req: Request<proto::GetServerInfoRequest>) -> Reply<proto::GetServerInfoResponse> {
        Ok(Response::new(proto::GetServerInfoResponse {
            protocol_version: proto::PROTOCOL_VERSION,
            server_version: env!("CARGO_PKG_VERSION").into(),
            tasks: osteodrill_sim::TASKS.iter().map(|t| t.to_string()).collect(),
            limits: Some(self.sessions.limits().to_proto()),
        }))
    }

    async fn create_session(&self, req: Request<proto::CreateSessionRequest>) -> Reply<proto::CreateSessionResponse> {
        let who = owner(&req);
        Ok(Response::new(self.create_session_inner(req.into_inner(), who).await?))
    }

    async fn get_spec(&self, req: Request<proto::GetSpecRequest>) -> Reply<proto::GetSpecResponse> {
        let who = owner(&req);
        Ok(Response::new(self.get_spec_inner(req.into_inner(), who).await?))
    }

    async fn reset(&self, req: Request<proto::ResetRequest>) -> Reply<proto::ResetResponse> {
        let who = owner(&req);
        Ok(Response::new(self.reset_inner(req.into_inner(), who).await?))
    }

    async fn step(&self, req: Request<proto::StepRequest>) -> Reply<proto::StepResponse> {
        let who = owner(&req);
        let (stop, _dropped) = Stop::unary(&req);
        Ok(Response::new(self.step_inner(req.into_inner(), who, Arc::new(stop)).await?))
    }

    type StepStreamStream = Pin<Box<dyn Stream<Item = Result<proto::StepResponse, Status>> + Send>>;

    async fn step_stream(&self, req: Request<Streaming<proto::StepRequest>>) -> Reply<Self::StepStreamStream> {
        let who = owner(&req);
        let call_deadline = deadline(req.metadata());
        let mut inbound = req.into_inner();
        let this = self.clone();
        let down = until_down(self.shutdown.clone());
        let (tx, rx) = mpsc::channel(2);
        // The stream's deadline covers the whole call; a client gone closes the channel.
        let closed = tx.clone();
        let stop = Arc::new(Stop { deadline: call_deadline, gone: Box::new(move || closed.is_closed()) });
        tokio::spawn(async move {
            tokio::pin!(down);
            loop {
                let next = tokio::select! {
                    next = inbound.next() => next,
                    _ = &mut down => {
                        let _ = tx.send(Err(Status::unavailable("the server is shutting down"))).await;
                        break;
                    }
                };
                let Some(msg) = next else { break };
                let reply = match msg {
                    Ok(req) => this.step_inner(req, who, stop.clone()).await.map_err(Status::from),
                    Err(status) => Err(status),
                };
                let failed = reply.is_err();
                // An error ends the stream with its status; so does a client that went away.
                if tx.send(reply).await.is_err() || failed {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn close_session(&self, req: Request<proto::CloseSessionRequest>) -> Reply<proto::CloseSessionResponse> {
        let who = owner(&req);
        let session = self.sessions.remove(&req.into_inner().session_id, &who)?;
        tracing::info!(session = %short_id(&session.id), "session closed");
        Ok(Response::new(proto::CloseSessionResponse {}))
    }
}
