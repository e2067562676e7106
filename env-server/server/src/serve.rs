//! Running the service: the simulation pool, health, reflection, the reaper, and graceful
//! shutdown.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::watch;

use crate::auth::Auth;
use crate::connections::{self, ConnLimits};
use crate::error::short_id;
use crate::proto::{self, osteodrill_server::OsteodrillServer};
use crate::service::OsteodrillService;
use crate::sessions::{Limits, Sessions};
use crate::wire_status::WireStatusLayer;

/// A PEM certificate chain and its private key, for TLS.
#[derive(Debug, Clone)]
pub struct TlsFiles {
    pub cert_pem: Vec<u8>,
    pub key_pem: Vec<u8>,
}

/// How to run the server.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    /// Simulation threads (the rayon pool). Results do not depend on it.
    pub threads: usize,
    pub limits: Limits,
    pub connections: ConnLimits,
    /// Bearer tokens (none: every client is the same anonymous owner).
    pub auth: Auth,
    /// Serve TLS with this certificate (none: plaintext).
    pub tls: Option<TlsFiles>,
    /// Offer gRPC server reflection (v1 and v1alpha).
    pub reflection: bool,
    /// After a shutdown signal, how long open streams get before the server stops anyway.
    pub shutdown_grace: Duration,
    /// Steps of at most this many inner steps run inline on a tokio worker
    /// ([`crate::service::INLINE_STEP_WORK`], the default; at most `CHUNK_WORK`).
    pub inline_step_work: u64,
}

impl Default for ServeConfig {
    fn default() -> Self {
        Self {
            threads: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
            limits: Limits::default(),
            connections: ConnLimits::default(),
            auth: Auth::open(),
            tls: None,
            reflection: true,
            shutdown_grace: Duration::from_secs(5),
            inline_step_work: crate::service::INLINE_STEP_WORK,
        }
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
    let down_rx_conns = down_rx.clone();
    let service = OsteodrillService::new(sessions.clone(), pool, down_rx, config.inline_step_work);

    let (reporter, health) = tonic_health::server::health_reporter();
    reporter.set_serving::<OsteodrillServer<OsteodrillService>>().await;
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let limits = config.limits;
    // tonic checks the encoded size against max_request_bytes before decoding anything; the
    // wire layer turns its OUT_OF_RANGE into RESOURCE_EXHAUSTED naming the limit.
    let svc = OsteodrillServer::new(service).max_decoding_message_size(limits.max_request_bytes).max_encoding_message_size(limits.max_response_bytes);
    let svc = tonic::service::interceptor::InterceptedService::new(svc, config.auth.clone().interceptor());

    let reaper = {
        let sessions = sessions.clone();
        let every = (limits.session_lease / 4).clamp(Duration::from_millis(50), Duration::from_secs(30));
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(every);
            loop {
                tick.tick().await;
                for id in sessions.reap() {
                    tracing::info!(session = %short_id(&id), "session reaped after its lease");
                }
            }
        })
    };

    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let mut builder = tonic::transport::Server::builder()
        // Pings find a peer that stopped answering (20 s to answer one sent after 60 s quiet).
        .http2_keepalive_interval(Some(Duration::from_secs(60)))
        .http2_keepalive_timeout(Some(Duration::from_secs(20)))
        .max_concurrent_streams(Some(256));
    if let Some(tls) = &config.tls {
        let identity = tonic::transport::Identity::from_pem(&tls.cert_pem, &tls.key_pem);
        builder = builder.tls_config(tonic::transport::ServerTlsConfig::new().identity(identity))?;
    }
    let router = builder
        .layer(WireStatusLayer { max_request_bytes: limits.max_request_bytes })
        .add_service(health)
        .add_optional_service(config.reflection.then(|| reflection().build_v1()).transpose()?)
        .add_optional_service(config.reflection.then(|| reflection().build_v1alpha()).transpose()?)
        .add_service(svc);
    let incoming = connections::incoming(listener, config.connections, down_rx_conns);
    let server = tokio::spawn(router.serve_with_incoming_shutdown(incoming, async {
        let _ = stop_rx.await;
    }));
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
