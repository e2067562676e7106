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
use crate::error::ServiceError;
use crate::proto::{self, osteodrill_server::Osteodrill};
use crate::sessions::{Session, Sessions};

/// The service state shared by every handler.
#[derive(Debug, Clone)]
pub struct OsteodrillService {
    sessions: Arc<Sessions>,
    pool: Arc<rayon::ThreadPool>,
    shutdown: watch::Receiver<bool>,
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
        Self { sessions, pool, shutdown }
    }

    /// Runs `f` on the simulation pool and awaits its result.
    async fn on_pool<T: Send + 'static>(&self, f: impl FnOnce() -> Result<T, ServiceError> + Send + 'static) -> Result<T, ServiceError> {
        let (tx, rx) = oneshot::channel();
        self.pool.spawn(move || {
            let _ = tx.send(f());
        });
        rx.await.map_err(|_| ServiceError::Internal("the simulation worker failed (see the server log)".into()))?
    }

    /// Refuses a request larger than `max_request_bytes` (tonic's own decoding cap sits
    /// above it, so that the client gets RESOURCE_EXHAUSTED naming the limit).
    fn check_size(&self, message: &impl prost::Message) -> Result<(), ServiceError> {
        let (len, max) = (message.encoded_len(), self.sessions.limits().max_request_bytes);
        if len > max {
            return Err(ServiceError::ResourceExhausted { limit: "max_request_bytes", reason: format!("the request is {len} bytes, the limit is {max}") });
        }
        Ok(())
    }

    async fn create_session_inner(&self, req: proto::CreateSessionRequest) -> Result<proto::CreateSessionResponse, ServiceError> {
        self.check_size(&req)?;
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
        let batch = self.on_pool(move || Ok(osteodrill_sim::make_batch(&task, &config, num_envs, seed, mode)?)).await?;
        let session = self.sessions.insert(batch, effective)?;
        tracing::info!(session = %session.id, task = session.spec.task, num_envs, seed, ?mode, "session created");
        Ok(proto::CreateSessionResponse {
            session_id: session.id.clone(),
            spec: Some(convert::spec(&session.spec)),
            protocol_version: proto::PROTOCOL_VERSION,
            effective_config_toml: session.config_toml.clone(),
        })
    }

    async fn reset_inner(&self, req: proto::ResetRequest) -> Result<proto::ResetResponse, ServiceError> {
        self.check_size(&req)?;
        let session = self.sessions.get(&req.session_id)?;
        // Mask and seed counts are checked by the batch itself (SimError::Shape names them).
        let batch = session.batch.clone().lock_owned().await;
        let spec = session.spec.clone();
        self.on_pool(move || {
            let mut batch = batch;
            let seeds = match &req.seeding {
                None => Seeds::Continue,
                Some(proto::reset_request::Seeding::BaseSeed(s)) => Seeds::Base(*s),
                Some(proto::reset_request::Seeding::Seeds(s)) => Seeds::PerEnv(&s.values),
            };
            let mask = (!req.reset_mask.is_empty()).then_some(&req.reset_mask[..]);
            batch.reset(seeds, mask)?;
            Ok(convert::reset_response(&spec, &batch.view()))
        })
        .await
    }

    async fn step_inner(&self, req: proto::StepRequest) -> Result<proto::StepResponse, ServiceError> {
        self.check_size(&req)?;
        let session: Arc<Session> = self.sessions.get(&req.session_id)?;
        let batch = session.batch.clone().lock_owned().await;
        let mut shape = vec![session.num_envs as u32];
        shape.extend(convert::element_shape(&session.spec.action));
        let same_step = session.mode == AutoresetMode::SameStep;
        self.on_pool(move || {
            let mut batch = batch;
            let actions = convert::decode_f32(req.actions.as_ref(), "actions", &shape)?;
            batch.step(&actions)?;
            Ok(convert::step_response(batch.spec(), &batch.view(), same_step))
        })
        .await
    }

    async fn get_spec_inner(&self, req: proto::GetSpecRequest) -> Result<proto::GetSpecResponse, ServiceError> {
        let spec = match req.target {
            Some(proto::get_spec_request::Target::SessionId(id)) => convert::spec(&self.sessions.get(&id)?.spec),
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
        Ok(Response::new(self.create_session_inner(req.into_inner()).await?))
    }

    async fn get_spec(&self, req: Request<proto::GetSpecRequest>) -> Reply<proto::GetSpecResponse> {
        Ok(Response::new(self.get_spec_inner(req.into_inner()).await?))
    }

    async fn reset(&self, req: Request<proto::ResetRequest>) -> Reply<proto::ResetResponse> {
        Ok(Response::new(self.reset_inner(req.into_inner()).await?))
    }

    async fn step(&self, req: Request<proto::StepRequest>) -> Reply<proto::StepResponse> {
        Ok(Response::new(self.step_inner(req.into_inner()).await?))
    }

    type StepStreamStream = Pin<Box<dyn Stream<Item = Result<proto::StepResponse, Status>> + Send>>;

    async fn step_stream(&self, req: Request<Streaming<proto::StepRequest>>) -> Reply<Self::StepStreamStream> {
        let mut inbound = req.into_inner();
        let this = self.clone();
        let down = until_down(self.shutdown.clone());
        let (tx, rx) = mpsc::channel(2);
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
                    Ok(req) => this.step_inner(req).await.map_err(Status::from),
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
        let session = self.sessions.remove(&req.into_inner().session_id)?;
        tracing::info!(session = %session.id, "session closed");
        Ok(Response::new(proto::CloseSessionResponse {}))
    }
}
