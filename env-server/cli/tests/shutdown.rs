//! A graceful stop finishes what is in flight: a Step running when SIGTERM arrives gets its
//! answer, and the server then exits 0 within its grace period.

mod support;

use osteodrill_server::proto::{self, osteodrill_client::OsteodrillClient};
use std::time::{Duration, Instant};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_step_in_flight_at_sigterm_gets_its_answer() {
    let (mut child, addr) = support::serve(&["--threads", "1", "--max-step-work", "100000000"]);
    let mut c = OsteodrillClient::connect(format!("http://{addr}"))
        .await
        .unwrap()
        .max_decoding_message_size(256 << 20);
    // 16 384 envs × 3000 inner steps (a 0.3 s decision period): 49 M inner steps, one to
    // two seconds on one thread (inside --max-step-work and the 5 s grace).
    let n = 16384u32;
    let id = c
        .create_session(proto::CreateSessionRequest {
            protocol_version: 1,
            task: "FeedControl".into(),
            num_envs: n,
            seed: 0,
            autoreset_mode: proto::AutoresetMode::NextStep as i32,
            config_toml: "[timing]\ndecision_period_s = 0.3\n".into(),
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
            data: actions,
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
    let pid = child.0.id();
    let status = tokio::task::spawn_blocking(move || support::terminate(&mut child.0));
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
