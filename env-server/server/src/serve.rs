//! Running the service: the simulation pool, health, reflection, the reaper, and graceful
//! shutdown.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::watch;

use crate::proto::{self, osteodrill_server::OsteodrillServer};
use crate::service::OsteodrillService;
use crate::sessions::{Limits, Sessions};

/// How to run the server.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Simulation threads (the rayon pool). Results do not depend on it.
    pub threads: usize,
    pub limits: Limits,
    /// After a shutdown signal, how long open streams get before the server stops anyway.
    pub shutdown_grace: Duration,
}

impl Default for ServeConfig {
    fn default() -> Self {
        Self { threads: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1), limits: Limits::default(), shutdown_grace: Duration::from_secs(5) }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("building the simulation pool: {0}")]
    Pool(#[from] rayon::ThreadPoolBuildError),
    #[error("building reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error("serving: {0}")]
    Transport(#[from] tonic::transport::Error),
}

/// Serves on `listener` until `shutdown` completes, then stops gracefully: new calls are
/// refused, in-flight calls finish, open streams end with UNAVAILABLE, and after
/// `shutdown_grace` whatever is left is dropped.
pub async fn serve(listener: TcpListener, config: ServeConfig, shutdown: impl Future<Output = ()> + Send + 'static) -> Result<(), ServeError> {
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(config.threads)
            .thread_name(|i| format!("osteodrill-sim-{i}"))
            // A panic in one request must not take the server down: log it; the request's
            // caller gets INTERNAL when its result channel closes.
            .panic_handler(|p| {
                let msg = p.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| p.downcast_ref::<String>().cloned()).unwrap_or_default();
                tracing::error!(panic = %msg, "simulation task panicked");
            })
            .build()?,
    );
    let sessions = Arc::new(Sessions::new(config.limits));
    let (down_tx, down_rx) = watch::channel(false);
    let service = OsteodrillService::new(sessions.clone(), pool, down_rx);

    let (reporter, health) = tonic_health::server::health_reporter();
    reporter.set_serving::<OsteodrillServer<OsteodrillService>>().await;
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let limits = config.limits;
    // tonic's own decoding cap sits above max_request_bytes so that the service can answer
    // RESOURCE_EXHAUSTED naming the limit; beyond the cap tonic refuses with OUT_OF_RANGE.
    let svc = OsteodrillServer::new(service).max_decoding_message_size(limits.max_request_bytes.saturating_mul(4)).max_encoding_message_size(limits.max_response_bytes);

    let reaper = {
        let sessions = sessions.clone();
        let every = (limits.session_lease / 4).clamp(Duration::from_millis(50), Duration::from_secs(30));
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(every);
            loop {
                tick.tick().await;
                for id in sessions.reap() {
                    tracing::info!(session = %id, "session reaped after its lease");
                }
            }
        })
    };

    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(health)
            .add_service(reflection().build_v1()?)
            .add_service(reflection().build_v1alpha()?)
            .add_service(svc)
                        // TCP_NODELAY: lock-step clients send small messages and wait for the answer;
            // Nagle's algorithm with delayed ACKs would add ~40 ms to every round trip.
            .serve_with_incoming_shutdown(tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true)), async {
                let _ = stop_rx.await;
            }),
    );
    shutdown.await;
    tracing::info!("shutting down");
    reporter.set_not_serving::<OsteodrillServer<OsteodrillService>>().await;
    let _ = down_tx.send(true);
    let _ = stop_tx.send(());
    reaper.abort();
    match tokio::time::timeout(config.shutdown_grace, server).await {
        Ok(joined) => joined.expect("server task")?,
        Err(_) => tracing::warn!(grace = ?config.shutdown_grace, "connections still open after the grace period; stopping anyway"),
    }
    tracing::info!(open_sessions = sessions.len(), "stopped");
    Ok(())
}
