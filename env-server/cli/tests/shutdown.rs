//! A graceful stop finishes what is in flight: a Step running when SIGTERM arrives gets its
//! answer, and the server then exits 0 within its grace period.

mod support;

use osteodrill_server::proto::{self, osteodrill_client::OsteodrillClient};
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_step_in_flight_at_sigterm_gets_its_answer() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_osteodrill-server"))
        .args(["serve", "--addr", "127.0.0.1:0", "--threads", "1"])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line.trim().rsplit(' ').next().unwrap().to_string();
    let mut c = OsteodrillClient::connect(format!("http://{addr}"))
        .await
        .unwrap()
        .max_decoding_message_size(256 << 20);
    // 8192 envs × 1000 inner steps (a 0.1 s decision period): 8.2 M inner steps, about a
    // second on one thread, inside the default max_step_work (26.2 M) and the 5 s grace.
    let n = 8192u32;
    let id = c
        .create_session(proto::CreateSessionRequest {
            protocol_version: 1,
            task: "FeedControl".into(),
            num_envs: n,
            seed: 0,
            autoreset_mode: proto::AutoresetMode::NextStep as i32,
            config_toml: "[timing]\ndecision_period_s = 0.1\n".into(),
            data_plane: 0,
        })
        .await
        .unwrap()
        .into_inner()
        .session_id;
    c.reset(proto::ResetRequest {
        session_id: id.clone(),
        ..Default::default()
    })
    .await
    .unwrap();
    let actions: Vec<u8> = [-0.2f32, 0.0]
        .repeat(n as usize)
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let step = proto::StepRequest {
        session_id: id,
        actions: Some(proto::Tensor {
            dtype: proto::DataType::Float32 as i32,
            shape: vec![n, 2],
            data: actions.into(),
        }),
    };
    let mut stepping = c.clone();
    let started = Instant::now();
    let answer = tokio::spawn(async move { stepping.step(step).await });
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(
        !answer.is_finished(),
        "the step ended before SIGTERM: make it heavier"
    );
    let pid = child.id();
    let status = tokio::task::spawn_blocking(move || support::terminate(&mut child));
    let reply = answer.await.unwrap();
    let took = started.elapsed();
    let reply = reply.unwrap_or_else(|s| panic!("the step in flight at SIGTERM ended {s:?}"));
    assert_eq!(
        reply.into_inner().reward.unwrap().shape,
        vec![n],
        "pid {pid}"
    );
    let status = status.await.unwrap();
    assert!(status.success(), "{status:?}");
    assert!(took < Duration::from_secs(5), "{took:?}");
}
