//! Step throughput through the wire against the in-process batch, in one run.
//!
//! `cargo bench -p osteodrill-server --bench wire`, then `python3 scripts/bench_table.py`
//! for the table of env-steps/s and ratios. The server runs in this process on its own
//! rayon pool (as many threads as cores), on a loopback port; the client is tonic, one call
//! in flight (a lock-step loop, as an RL library drives it). FeedControl, same-step autoreset.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use osteodrill_server::proto::{self, osteodrill_client::OsteodrillClient, DataType};
use osteodrill_server::{serve, ServeConfig};
use osteodrill_sim::tasks::feed_control::FeedControlParams;
use osteodrill_sim::{AutoresetMode, Batch, FeedControl, PhysicsParams, Seeds};
use std::time::{Duration, Instant};
use tokio::runtime::Runtime;
use tokio::sync::mpsc;
use tonic::transport::Channel;

const SIZES: [usize; 4] = [1, 64, 1024, 16384];

fn actions(n: usize) -> Vec<f32> {
    [-0.2f32, 0.0].iter().copied().cycle().take(2 * n).collect()
}

fn request(id: &str, n: usize) -> proto::StepRequest {
    let data = actions(n).iter().flat_map(|v| v.to_le_bytes()).collect();
    proto::StepRequest {
        session_id: id.into(),
        actions: Some(proto::Tensor {
            dtype: DataType::Float32 as i32,
            shape: vec![n as u32, 2],
            data,
        }),
    }
}

fn start_server(rt: &Runtime) -> String {
    let listener = rt
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .unwrap();
    let addr = listener.local_addr().unwrap();
    rt.spawn(serve(
        listener,
        ServeConfig::default(),
        std::future::pending(),
    ));
    format!("http://{addr}")
}

async fn open(c: &mut OsteodrillClient<Channel>, n: usize) -> String {
    let req = proto::CreateSessionRequest {
        protocol_version: 1,
        task: "FeedControl".into(),
        num_envs: n as u32,
        seed: 0,
        autoreset_mode: proto::AutoresetMode::SameStep as i32,
        config_toml: String::new(),
        data_plane: 0,
    };
    let id = c.create_session(req).await.unwrap().into_inner().session_id;
    let reset = proto::ResetRequest {
        session_id: id.clone(),
        seeding: Some(proto::reset_request::Seeding::BaseSeed(0)),
        reset_mask: vec![],
    };
    c.reset(reset).await.unwrap();
    id
}

fn wire(c: &mut Criterion) {
    let rt = Runtime::new().unwrap();
    let url = start_server(&rt);
    let mut client = rt.block_on(async {
        loop {
            if let Ok(c) = OsteodrillClient::connect(url.clone()).await {
                return c.max_decoding_message_size(256 << 20);
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    });
    let mut group = c.benchmark_group("wire_step");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_secs(1));
    for &n in &SIZES {
        group.throughput(Throughput::Elements(n as u64));

        let mut batch = Batch::new(
            FeedControl::new(&PhysicsParams::default(), &FeedControlParams::default()),
            n,
            0,
            AutoresetMode::SameStep,
        )
        .unwrap();
        batch.reset(Seeds::Base(0), None).unwrap();
        let a = actions(n);
        group.bench_with_input(BenchmarkId::new("in_process", n), &n, |b, _| {
            b.iter(|| batch.step(&a).unwrap())
        });

        let id = rt.block_on(open(&mut client, n));
        let req = request(&id, n);
        group.bench_with_input(BenchmarkId::new("unary", n), &n, |b, _| {
            b.iter(|| rt.block_on(client.step(req.clone())).unwrap())
        });

        // One open stream; each iteration sends a request and waits for its response.
        let (tx, rx) = mpsc::channel(1);
        let mut responses = rt
            .block_on(client.step_stream(tokio_stream::wrappers::ReceiverStream::new(rx)))
            .unwrap()
            .into_inner();
        group.bench_with_input(BenchmarkId::new("stream", n), &n, |b, _| {
            b.iter_custom(|iters| {
                rt.block_on(async {
                    let start = Instant::now();
                    for _ in 0..iters {
                        tx.send(req.clone()).await.unwrap();
                        responses.message().await.unwrap().unwrap();
                    }
                    start.elapsed()
                })
            })
        });
        drop(tx);
        rt.block_on(client.close_session(proto::CloseSessionRequest { session_id: id }))
            .unwrap();
    }
    group.finish();
}

criterion_group!(benches, wire);
criterion_main!(benches);
