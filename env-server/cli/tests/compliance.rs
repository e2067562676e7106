//! A compliance suite for `osteodrill.v1` servers, in the spirit of dm_env_rpc's: every test
//! talks to a server only through the wire contract.
//!
//! By default each test starts this crate's `osteodrill-server serve` on an ephemeral
//! loopback port. Set `OSTEODRILL_COMPLIANCE_ADDR=host:port` to run the tests that need no
//! particular server flags against another implementation; the rest (limits, reaping,
//! thread counts, shutdown) start their own server with the flags they need.

mod support;

use osteodrill_server::proto::{self, osteodrill_client::OsteodrillClient, DataType};
use osteodrill_sim::tasks::feed_control::FeedControlParams;
use osteodrill_sim::{AutoresetMode, Batch, FeedControl, PhysicsParams, Seeds};
use std::process::{Child, Command};
use std::time::{Duration, Instant};
use tonic::transport::Channel;
use tonic::Code;
use tonic_types::StatusExt;

// ---------------------------------------------------------------- harness

/// A server process started for one test, killed when dropped.
struct Server {
    child: Option<Child>,
    addr: String,
}

impl Server {
    fn start(args: &[&str]) -> Self {
        let (child, addr) = support::start(&[&["--addr", "127.0.0.1:0"], args].concat());
        Server {
            child: Some(child),
            addr,
        }
    }

    /// The server under test: an external one if OSTEODRILL_COMPLIANCE_ADDR is set.
    fn any() -> Self {
        match std::env::var("OSTEODRILL_COMPLIANCE_ADDR") {
            Ok(addr) => Server { child: None, addr },
            Err(_) => Server::start(&[]),
        }
    }

    async fn client(&self) -> OsteodrillClient<Channel> {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            match OsteodrillClient::connect(format!("http://{}", self.addr)).await {
                Ok(c) => return c.max_decoding_message_size(256 << 20),
                Err(e) if Instant::now() < deadline => {
                    let _ = e;
                    tokio::time::sleep(Duration::from_millis(20)).await
                }
                Err(e) => panic!("connecting to {}: {e}", self.addr),
            }
        }
    }

    fn terminate(&mut self) -> std::process::ExitStatus {
        support::terminate(&mut self.child.take().expect("a server this test started"))
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn create(
    task: &str,
    num_envs: u32,
    seed: u64,
    mode: proto::AutoresetMode,
    config: &str,
) -> proto::CreateSessionRequest {
    proto::CreateSessionRequest {
        protocol_version: 1,
        task: task.into(),
        num_envs,
        seed,
        autoreset_mode: mode as i32,
        config_toml: config.into(),
        data_plane: 0,
    }
}

fn f32_tensor(shape: Vec<u32>, values: &[f32]) -> proto::Tensor {
    proto::Tensor {
        dtype: DataType::Float32 as i32,
        shape,
        data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
    }
}

fn f32s(t: &Option<proto::Tensor>) -> Vec<f32> {
    let t = t.as_ref().expect("tensor");
    assert_eq!(t.dtype, DataType::Float32 as i32);
    t.data
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

fn bools(t: &Option<proto::Tensor>) -> Vec<bool> {
    let t = t.as_ref().expect("tensor");
    assert_eq!(t.dtype, DataType::Bool as i32);
    t.data.iter().map(|&b| b != 0).collect()
}

fn info_f64(info: &std::collections::HashMap<String, proto::Tensor>, name: &str) -> Vec<f64> {
    let t = &info[name];
    assert_eq!(t.dtype, DataType::Float64 as i32, "{name}");
    t.data
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

/// The FeedControl actions of the determinism tests: env-specific and time-varying.
fn feed_actions(n: usize, t: usize) -> Vec<f32> {
    (0..n)
        .flat_map(|i| [-0.3 + 0.2 * ((i * 7 + t) as f32 * 0.01).sin(), 0.0])
        .collect()
}

async fn session(c: &mut OsteodrillClient<Channel>, req: proto::CreateSessionRequest) -> String {
    c.create_session(req)
        .await
        .expect("create_session")
        .into_inner()
        .session_id
}

async fn reset(
    c: &mut OsteodrillClient<Channel>,
    id: &str,
    base_seed: u64,
) -> proto::ResetResponse {
    let req = proto::ResetRequest {
        session_id: id.into(),
        seeding: Some(proto::reset_request::Seeding::BaseSeed(base_seed)),
        reset_mask: vec![],
    };
    c.reset(req).await.expect("reset").into_inner()
}

async fn step(
    c: &mut OsteodrillClient<Channel>,
    id: &str,
    shape: Vec<u32>,
    actions: &[f32],
) -> Result<proto::StepResponse, tonic::Status> {
    c.step(proto::StepRequest {
        session_id: id.into(),
        actions: Some(f32_tensor(shape, actions)),
    })
    .await
    .map(|r| r.into_inner())
}

/// (obs, reward, depth) over `steps` FeedControl steps of a fresh session, through the wire.
async fn feed_trajectory(
    c: &mut OsteodrillClient<Channel>,
    n: u32,
    seed: u64,
    steps: usize,
) -> Vec<(Vec<f32>, Vec<f32>, Vec<f64>)> {
    let id = session(
        c,
        create("FeedControl", n, seed, proto::AutoresetMode::SameStep, ""),
    )
    .await;
    reset(c, &id, seed).await;
    let mut out = Vec::new();
    for t in 0..steps {
        let r = step(c, &id, vec![n, 2], &feed_actions(n as usize, t))
            .await
            .unwrap();
        out.push((f32s(&r.obs), f32s(&r.reward), info_f64(&r.info, "depth_m")));
    }
    out
}

/// The same trajectory from the in-process batch.
fn feed_trajectory_in_process(
    n: usize,
    seed: u64,
    steps: usize,
) -> Vec<(Vec<f32>, Vec<f32>, Vec<f64>)> {
    let mut b = Batch::new(
        FeedControl::new(&PhysicsParams::default(), &FeedControlParams::default()),
        n,
        seed,
        AutoresetMode::SameStep,
    )
    .unwrap();
    b.reset(Seeds::Base(seed), None).unwrap();
    (0..steps)
        .map(|t| {
            b.step(&feed_actions(n, t)).unwrap();
            let v = b.view();
            (
                v.obs.to_vec(),
                v.reward.to_vec(),
                v.info.iter().map(|i| i.depth_m).collect(),
            )
        })
        .collect()
}

/// Asserts the status code and that the message (or a BadRequest violation) names `needle`.
fn assert_status(result: Result<impl std::fmt::Debug, tonic::Status>, code: Code, needle: &str) {
    let status = result.expect_err("the server accepted a bad request");
    assert_eq!(status.code(), code, "{status:?}");
    let fields: Vec<String> = status
        .get_details_bad_request()
        .map(|b| b.field_violations.into_iter().map(|v| v.field).collect())
        .unwrap_or_default();
    assert!(
        status.message().contains(needle) || fields.iter().any(|f| f.contains(needle)),
        "{needle:?} not in {:?} / {fields:?}",
        status.message()
    );
}

// ---------------------------------------------------------------- the suite

#[tokio::test]
async fn server_info_lists_tasks_and_limits() {
    let server = Server::any();
    let info = server
        .client()
        .await
        .get_server_info(proto::GetServerInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(info.protocol_version, 1);
    assert!(
        info.tasks.contains(&"FeedControl".to_string())
            && info.tasks.contains(&"Breakthrough".to_string())
    );
    let limits = info.limits.unwrap();
    assert!(
        limits.max_envs_per_session >= 1
            && limits.max_sessions >= 1
            && limits.session_lease_s > 0.0
    );
}

#[tokio::test]
async fn every_listed_task_version_runs_as_itself_and_a_retired_one_is_refused() {
    let server = Server::any();
    let mut c = server.client().await;
    let info = c
        .get_server_info(proto::GetServerInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    // Every task's newest version is listed, and each listed id makes a session of it.
    for task in &info.tasks {
        assert!(info
            .task_versions
            .iter()
            .any(|id| id.starts_with(&format!("{task}-v"))));
    }
    for id in &info.task_versions {
        let (task, version) = id.rsplit_once("-v").unwrap();
        let spec = c
            .create_session(create(id, 1, 0, proto::AutoresetMode::NextStep, ""))
            .await
            .unwrap()
            .into_inner()
            .spec
            .unwrap();
        assert_eq!(
            (spec.task.as_str(), spec.version),
            (task, version.parse().unwrap()),
            "{id}"
        );
    }
    // A version that is not listed: INVALID_ARGUMENT naming `task`.
    for id in ["FeedControl-v1", "Breakthrough-v99", "FeedControl-vX"] {
        assert!(!info.task_versions.contains(&id.to_string()));
        assert_status(
            c.create_session(create(id, 1, 0, proto::AutoresetMode::NextStep, ""))
                .await,
            Code::InvalidArgument,
            "task",
        );
    }
}

#[tokio::test]
async fn the_listed_configuration_tables_are_the_ones_a_session_takes() {
    let server = Server::any();
    let mut c = server.client().await;
    let info = c
        .get_server_info(proto::GetServerInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    let names: Vec<&str> = info.config_tables.iter().map(|t| t.name.as_str()).collect();
    for known in [
        "timing",
        "finger",
        "bone",
        "bone.cortical",
        "detector.kalman",
    ] {
        assert!(names.contains(&known), "{known} not in {names:?}");
    }
    let mut seen = std::collections::HashSet::new();
    for table in &info.config_tables {
        assert!(seen.insert(&table.name), "{} listed twice", table.name);
        assert!(!table.fields.is_empty(), "{} has no fields", table.name);
        // A sub-table is a field of its parent.
        if let Some((parent, child)) = table.name.rsplit_once('.') {
            let parent = info
                .config_tables
                .iter()
                .find(|t| t.name == parent)
                .unwrap();
            assert!(parent.fields.iter().any(|f| f == child), "{}", table.name);
        }
        // The table is taken as it is listed; a field it does not list is refused, named.
        let id = c
            .create_session(create(
                "FeedControl",
                1,
                0,
                proto::AutoresetMode::NextStep,
                &format!("[{}]\n", table.name),
            ))
            .await
            .unwrap_or_else(|e| panic!("[{}]: {e:?}", table.name))
            .into_inner()
            .session_id;
        c.close_session(proto::CloseSessionRequest { session_id: id })
            .await
            .unwrap();
        assert_status(
            c.create_session(create(
                "FeedControl",
                1,
                0,
                proto::AutoresetMode::NextStep,
                &format!("[{}]\nnot_a_field = 1\n", table.name),
            ))
            .await,
            Code::InvalidArgument,
            "not_a_field",
        );
    }
    // A table it does not list is refused.
    assert_status(
        c.create_session(create(
            "FeedControl",
            1,
            0,
            proto::AutoresetMode::NextStep,
            "[not_a_table]\n",
        ))
        .await,
        Code::InvalidArgument,
        "not_a_table",
    );
}

#[tokio::test]
async fn spec_describes_both_tasks() {
    let server = Server::any();
    let mut c = server.client().await;
    let created = c
        .create_session(create(
            "Breakthrough",
            3,
            0,
            proto::AutoresetMode::NextStep,
            "",
        ))
        .await
        .unwrap()
        .into_inner();
    let spec = created.spec.unwrap();
    let Some(proto::space::Kind::Box(obs)) = spec.observation.unwrap().kind else {
        panic!("observation is a Box")
    };
    // Breakthrough-v5: the 10-cycle window of 5 signals over their full scales, then 21
    // remembered features; every element named.
    assert_eq!(spec.version, 5, "Breakthrough-v5");
    assert_eq!(obs.shape, vec![71]);
    assert_eq!((obs.low.len(), obs.fields.len()), (71, 71));
    let names: Vec<&str> = obs.fields.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(
        names[..5],
        [
            "window[0].thrust",
            "window[0].torque",
            "window[0].omega",
            "window[0].current",
            "window[0].depth"
        ]
    );
    assert_eq!(
        (names[45], names[50], names[70]),
        ("window[9].thrust", "thrust_lp", "stopped")
    );
    assert_eq!(
        (obs.fields[0].unit.as_str(), obs.low[0], obs.high[0]),
        ("1", -0.1, 1.0),
        "thrust over its 500 N full scale"
    );
    let Some(proto::space::Kind::Discrete(act)) = spec.action.unwrap().kind else {
        panic!("action is Discrete")
    };
    assert_eq!(act.n, 2);
    assert!(spec
        .info_fields
        .iter()
        .any(|f| f.name == "overshoot_m" && f.unit == "m" && f.dtype == DataType::Float64 as i32));
    assert!(created.effective_config_toml.contains("[slave]"));
    // The spec of a task, without a session, with an override.
    let q = proto::GetSpecRequest {
        target: Some(proto::get_spec_request::Target::Task(proto::TaskQuery {
            task: "FeedControl".into(),
            config_toml: "[feed_control]\ntime_limit_s = 5.0\n".into(),
        })),
    };
    let spec = c.get_spec(q).await.unwrap().into_inner().spec.unwrap();
    assert_eq!(spec.max_episode_steps, 500);
    assert_eq!(spec.version, 3, "FeedControl-v3");
    let Some(proto::space::Kind::Box(obs)) = spec.observation.unwrap().kind else {
        panic!()
    };
    assert_eq!(obs.shape, vec![22]);
    assert_eq!(obs.high[8], 5.0, "time_s bound follows the time limit");
    let by_id = c
        .get_spec(proto::GetSpecRequest {
            target: Some(proto::get_spec_request::Target::SessionId(
                created.session_id,
            )),
        })
        .await
        .unwrap();
    assert_eq!(by_id.into_inner().spec.unwrap().task, "Breakthrough");
}

#[tokio::test]
async fn a_whole_episode_over_the_wire() {
    let server = Server::any();
    let mut c = server.client().await;
    let n = 4u32;
    let id = session(
        &mut c,
        create("Breakthrough", n, 9, proto::AutoresetMode::SameStep, ""),
    )
    .await;
    let first = reset(&mut c, &id, 9).await;
    assert_eq!(first.obs.as_ref().unwrap().shape, vec![n, 71]);
    // Env i stops after 10·i steps; all stops before breakthrough: four false alarms.
    let mut ended = vec![false; n as usize];
    for t in 0..2000 {
        let actions: Vec<f32> = (0..n as usize)
            .map(|i| ((t >= 10 * i) as u8) as f32)
            .collect();
        let r = step(&mut c, &id, vec![n], &actions).await.unwrap();
        let (term, fmask) = (bools(&r.terminated), bools(&r.final_mask));
        let rewards = f32s(&r.reward);
        let false_alarm = bools(&Some(r.info["false_alarm"].clone()));
        for i in 0..n as usize {
            if term[i] && !ended[i] {
                ended[i] = true;
                assert!(fmask[i] && false_alarm[i]);
                assert_eq!(rewards[i], -20.0);
            }
        }
        if ended.iter().all(|&e| e) {
            break;
        }
    }
    assert!(ended.iter().all(|&e| e), "{ended:?}");
    c.close_session(proto::CloseSessionRequest {
        session_id: id.clone(),
    })
    .await
    .unwrap();
    // The id is quoted cut to its first characters (a request's values are never echoed in full).
    assert_status(
        step(&mut c, &id, vec![n], &[0.0; 4]).await,
        Code::NotFound,
        &id[..8],
    );
}

/// RunEpisodes' records are what a client stepping the same episodes sums up: a
/// Breakthrough session of the same seeds, autoreset disabled, stepped with action 0 (the
/// hand) until each episode ends, its float32 rewards added in float64.
#[tokio::test]
async fn run_episodes_equals_the_stepped_episodes() {
    let server = Server::any();
    let mut c = server.client().await;
    let config = "[detector]\nkind = \"kalman\"\n[bone]\nsite = \"tibia\"\n";
    let seeds: Vec<u64> = vec![4, 17, 2, 17, u64::MAX];
    let n = seeds.len();
    let id = session(
        &mut c,
        create("Breakthrough", 1, 0, proto::AutoresetMode::Disabled, config),
    )
    .await;
    let run = c
        .run_episodes(proto::RunEpisodesRequest {
            session_id: id.clone(),
            seeds: seeds.clone(),
            actor: proto::Actor::Hand as i32,
        })
        .await
        .expect("run_episodes")
        .into_inner();
    let stepped = session(
        &mut c,
        create(
            "Breakthrough",
            n as u32,
            0,
            proto::AutoresetMode::Disabled,
            config,
        ),
    )
    .await;
    c.reset(proto::ResetRequest {
        session_id: stepped.clone(),
        seeding: Some(proto::reset_request::Seeding::Seeds(proto::SeedList {
            values: seeds.clone(),
        })),
        reset_mask: vec![],
    })
    .await
    .unwrap();
    let (mut ret, mut length) = (vec![0.0f64; n], vec![0u64; n]);
    let mut last_time = vec![f64::NAN; n];
    let mut ended = vec![false; n];
    while !ended.iter().all(|&e| e) {
        // An ended env is reset into an unrecorded episode so that the batch can step on.
        let mask: Vec<bool> = ended.clone();
        if mask.iter().any(|&m| m) {
            c.reset(proto::ResetRequest {
                session_id: stepped.clone(),
                seeding: None,
                reset_mask: mask,
            })
            .await
            .unwrap();
        }
        let r = step(&mut c, &stepped, vec![n as u32], &vec![0.0; n])
            .await
            .unwrap();
        let (reward, term, trunc) = (f32s(&r.reward), bools(&r.terminated), bools(&r.truncated));
        let time = info_f64(&r.info, "time_s");
        for i in 0..n {
            if ended[i] {
                continue;
            }
            ret[i] += reward[i] as f64;
            length[i] += 1;
            if term[i] || trunc[i] {
                ended[i] = true;
                last_time[i] = time[i];
            }
        }
    }
    let u64s = |t: &Option<proto::Tensor>| -> Vec<u64> {
        t.as_ref()
            .unwrap()
            .data
            .chunks_exact(8)
            .map(|b| u64::from_le_bytes(b.try_into().unwrap()))
            .collect()
    };
    assert_eq!(u64s(&run.seed), seeds);
    assert_eq!(u64s(&run.length), length);
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(u64s(&run.episode_return), bits(&ret));
    assert_eq!(bits(&info_f64(&run.info, "time_s")), bits(&last_time));
    assert_eq!(run.env_steps, length.iter().sum::<u64>());
    // The session the episodes ran on was not stepped: a Step of it is still refused before
    // its first Reset.
    assert_status(
        step(&mut c, &id, vec![1], &[0.0]).await,
        Code::FailedPrecondition,
        "before its first reset",
    );
}

#[tokio::test]
async fn through_the_server_equals_in_process_bit_for_bit() {
    let server = Server::any();
    let mut c = server.client().await;
    let wire = feed_trajectory(&mut c, 6, 21, 200).await;
    assert_eq!(wire, feed_trajectory_in_process(6, 21, 200));
}

#[tokio::test]
async fn a_one_env_session_is_env_0_of_a_large_one_bit_for_bit() {
    // A small session's step runs inline on the I/O thread, a large one's on the pool (at
    // this server's defaults): env 0 must not tell them apart.
    let server = Server::any();
    let mut c = server.client().await;
    let one = feed_trajectory(&mut c, 1, 21, 150).await;
    let many = feed_trajectory(&mut c, 128, 21, 150).await;
    for (t, (a, b)) in one.iter().zip(&many).enumerate() {
        assert_eq!(
            (&a.0[..], a.1[0], a.2[0]),
            (&b.0[..a.0.len()], b.1[0], b.2[0]),
            "step {t}"
        );
    }
}

#[tokio::test]
async fn stream_equals_unary() {
    let server = Server::any();
    let mut c = server.client().await;
    let (n, steps) = (5u32, 100usize);
    let id = session(
        &mut c,
        create("FeedControl", n, 3, proto::AutoresetMode::SameStep, ""),
    )
    .await;
    reset(&mut c, &id, 3).await;
    let requests: Vec<proto::StepRequest> = (0..steps)
        .map(|t| proto::StepRequest {
            session_id: id.clone(),
            actions: Some(f32_tensor(vec![n, 2], &feed_actions(n as usize, t))),
        })
        .collect();
    let mut stream = c
        .step_stream(tokio_stream::iter(requests))
        .await
        .unwrap()
        .into_inner();
    let mut streamed = Vec::new();
    while let Some(r) = stream.message().await.unwrap() {
        streamed.push(f32s(&r.obs));
    }
    assert_eq!(streamed.len(), steps);
    let unary: Vec<Vec<f32>> = feed_trajectory(&mut c, n, 3, steps)
        .await
        .into_iter()
        .map(|t| t.0)
        .collect();
    assert_eq!(streamed, unary);
}

#[tokio::test]
async fn bad_input_gets_a_specific_status_and_others_are_still_served() {
    let server = Server::any();
    let mut c = server.client().await;
    // A healthy session stepping between every bad request.
    let good = session(
        &mut c,
        create("FeedControl", 2, 0, proto::AutoresetMode::SameStep, ""),
    )
    .await;
    reset(&mut c, &good, 0).await;
    let mut t = 0;
    let mut healthy = |c: &mut OsteodrillClient<Channel>| {
        t += 1;
        let (good, t) = (good.clone(), t);
        let mut c = c.clone();
        async move {
            step(&mut c, &good, vec![2, 2], &feed_actions(2, t))
                .await
                .expect("the healthy session still steps")
        }
    };

    let id = session(
        &mut c,
        create("FeedControl", 3, 0, proto::AutoresetMode::SameStep, ""),
    )
    .await;
    assert_status(
        step(&mut c, &id, vec![3, 2], &[0.0; 6]).await,
        Code::FailedPrecondition,
        "before its first reset",
    );
    healthy(&mut c).await;
    reset(&mut c, &id, 0).await;
    assert_status(
        step(&mut c, &id, vec![2, 2], &[0.0; 4]).await,
        Code::InvalidArgument,
        "actions",
    );
    assert_status(
        step(&mut c, &id, vec![3, 3], &[0.0; 9]).await,
        Code::InvalidArgument,
        "shape",
    );
    let f64_actions = proto::Tensor {
        dtype: DataType::Float64 as i32,
        shape: vec![3, 2],
        data: vec![0; 48],
    };
    assert_status(
        c.step(proto::StepRequest {
            session_id: id.clone(),
            actions: Some(f64_actions),
        })
        .await,
        Code::InvalidArgument,
        "DATA_TYPE_FLOAT32",
    );
    assert_status(
        step(
            &mut c,
            &id,
            vec![3, 2],
            &[0.0, 0.0, f32::NAN, 0.0, 0.0, 0.0],
        )
        .await,
        Code::InvalidArgument,
        "not finite",
    );
    assert_status(
        step(
            &mut c,
            &id,
            vec![3, 2],
            &[0.0, 0.0, 0.0, f32::INFINITY, 0.0, 0.0],
        )
        .await,
        Code::InvalidArgument,
        "actions",
    );
    assert_status(
        c.step(proto::StepRequest {
            session_id: id.clone(),
            actions: None,
        })
        .await,
        Code::InvalidArgument,
        "actions",
    );
    healthy(&mut c).await;
    let bt = session(
        &mut c,
        create("Breakthrough", 1, 0, proto::AutoresetMode::SameStep, ""),
    )
    .await;
    reset(&mut c, &bt, 0).await;
    assert_status(
        step(&mut c, &bt, vec![1], &[0.5]).await,
        Code::InvalidArgument,
        "discrete",
    );

    assert_status(
        c.create_session(create(
            "FeedControl",
            1,
            0,
            proto::AutoresetMode::SameStep,
            "[slave]\ncurrent_limit = 3.0\n",
        ))
        .await,
        Code::InvalidArgument,
        "current_limit",
    );
    assert_status(
        c.create_session(create(
            "FeedControl",
            1,
            0,
            proto::AutoresetMode::SameStep,
            "[slave]\ncurrent_limit_a = -3.0\n",
        ))
        .await,
        Code::InvalidArgument,
        "slave.current_limit_a",
    );
    assert_status(
        c.create_session(create(
            "FeedControl",
            1,
            0,
            proto::AutoresetMode::SameStep,
            "[slave\n",
        ))
        .await,
        Code::InvalidArgument,
        "config_toml",
    );
    assert_status(
        c.create_session(create("Drilling", 1, 0, proto::AutoresetMode::SameStep, ""))
            .await,
        Code::InvalidArgument,
        "task",
    );
    assert_status(
        c.create_session(create(
            "FeedControl",
            0,
            0,
            proto::AutoresetMode::SameStep,
            "",
        ))
        .await,
        Code::InvalidArgument,
        "num_envs",
    );
    assert_status(
        c.create_session(create(
            "FeedControl",
            1_000_000,
            0,
            proto::AutoresetMode::SameStep,
            "",
        ))
        .await,
        Code::InvalidArgument,
        "num_envs",
    );
    let mut wrong_version = create("FeedControl", 1, 0, proto::AutoresetMode::SameStep, "");
    wrong_version.protocol_version = 2;
    assert_status(
        c.create_session(wrong_version.clone()).await,
        Code::FailedPrecondition,
        "upgrade osteodrill-server",
    );
    wrong_version.protocol_version = 0;
    assert_status(
        c.create_session(wrong_version).await,
        Code::InvalidArgument,
        "protocol_version",
    );
    healthy(&mut c).await;

    assert_status(
        step(&mut c, "0123456789abcdef", vec![1, 2], &[0.0; 2]).await,
        Code::NotFound,
        "not found",
    );
    let mask = proto::ResetRequest {
        session_id: id.clone(),
        seeding: None,
        reset_mask: vec![true],
    };
    assert_status(c.reset(mask).await, Code::InvalidArgument, "reset_mask");
    let seeds = proto::ResetRequest {
        session_id: id.clone(),
        seeding: Some(proto::reset_request::Seeding::Seeds(proto::SeedList {
            values: vec![1, 2],
        })),
        reset_mask: vec![],
    };
    assert_status(c.reset(seeds).await, Code::InvalidArgument, "seeds");
    c.close_session(proto::CloseSessionRequest {
        session_id: id.clone(),
    })
    .await
    .unwrap();
    assert_status(
        step(&mut c, &id, vec![3, 2], &[0.0; 6]).await,
        Code::NotFound,
        "not found",
    );
    assert_status(
        c.close_session(proto::CloseSessionRequest { session_id: id })
            .await,
        Code::NotFound,
        "not found",
    );
    healthy(&mut c).await;
}

#[tokio::test]
async fn disabled_autoreset_refuses_ended_envs_until_reset() {
    let server = Server::any();
    let mut c = server.client().await;
    let id = session(
        &mut c,
        create("Breakthrough", 1, 0, proto::AutoresetMode::Disabled, ""),
    )
    .await;
    reset(&mut c, &id, 0).await;
    loop {
        let r = step(&mut c, &id, vec![1], &[1.0]).await.unwrap();
        if bools(&r.terminated)[0] {
            break;
        }
    }
    assert_status(
        step(&mut c, &id, vec![1], &[0.0]).await,
        Code::FailedPrecondition,
        "reset",
    );
    let r = c
        .reset(proto::ResetRequest {
            session_id: id.clone(),
            seeding: None,
            reset_mask: vec![true],
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.episode.unwrap().data, 1u64.to_le_bytes());
    step(&mut c, &id, vec![1], &[0.0]).await.unwrap();
}

#[tokio::test]
async fn concurrent_clients_and_sessions() {
    let server = Server::any();
    let mut handles = Vec::new();
    for k in 0..4u64 {
        let mut c = server.client().await;
        handles.push(tokio::spawn(async move {
            (k, feed_trajectory(&mut c, 3, 100 + k, 80).await)
        }));
    }
    for h in handles {
        let (k, wire) = h.await.unwrap();
        assert_eq!(
            wire,
            feed_trajectory_in_process(3, 100 + k, 80),
            "client {k}"
        );
    }
}

#[tokio::test]
async fn two_clients_stepping_one_session_are_served_in_turn() {
    let server = Server::any();
    let mut c = server.client().await;
    let n = 2u32;
    let id = session(
        &mut c,
        create("FeedControl", n, 5, proto::AutoresetMode::SameStep, ""),
    )
    .await;
    reset(&mut c, &id, 5).await;
    // Constant actions, so the order between the clients does not matter; what matters is
    // that every step is applied exactly once, whole.
    let action: Vec<f32> = vec![-0.2, 0.0, -0.2, 0.0];
    let mut tasks = Vec::new();
    for _ in 0..2 {
        let (mut c, id, action) = (c.clone(), id.clone(), action.clone());
        tasks.push(tokio::spawn(async move {
            for _ in 0..60 {
                step(&mut c, &id, vec![n, 2], &action).await.unwrap();
            }
        }));
    }
    for t in tasks {
        t.await.unwrap();
    }
    let last = step(&mut c, &id, vec![n, 2], &action).await.unwrap();
    let mut b = Batch::new(
        FeedControl::new(&PhysicsParams::default(), &FeedControlParams::default()),
        n as usize,
        5,
        AutoresetMode::SameStep,
    )
    .unwrap();
    b.reset(Seeds::Base(5), None).unwrap();
    for _ in 0..121 {
        b.step(&action).unwrap();
    }
    assert_eq!(f32s(&last.obs), b.view().obs);
}

#[tokio::test]
async fn health_reports_serving_and_reflection_lists_the_service() {
    let server = Server::any();
    let channel = Channel::from_shared(format!("http://{}", server.addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
    let status = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: "osteodrill.v1.Osteodrill".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        status.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );

    use tonic_reflection::pb::v1::{
        server_reflection_client::ServerReflectionClient,
        server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
        ServerReflectionRequest,
    };
    let mut refl = ServerReflectionClient::new(channel.clone());
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut resp = refl
        .server_reflection_info(tokio_stream::iter(vec![req]))
        .await
        .unwrap()
        .into_inner();
    let Some(MessageResponse::ListServicesResponse(list)) =
        resp.message().await.unwrap().unwrap().message_response
    else {
        panic!("no service list")
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    assert!(
        names.contains(&"osteodrill.v1.Osteodrill".to_string())
            && names.contains(&"grpc.health.v1.Health".to_string()),
        "{names:?}"
    );

    use tonic_reflection::pb::v1alpha as alpha;
    let mut refl = alpha::server_reflection_client::ServerReflectionClient::new(channel);
    let req = alpha::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(
            alpha::server_reflection_request::MessageRequest::FileContainingSymbol(
                "osteodrill.v1.Osteodrill".into(),
            ),
        ),
    };
    let mut resp = refl
        .server_reflection_info(tokio_stream::iter(vec![req]))
        .await
        .unwrap()
        .into_inner();
    let got = resp.message().await.unwrap().unwrap().message_response;
    assert!(
        matches!(got, Some(alpha::server_reflection_response::MessageResponse::FileDescriptorResponse(f)) if !f.file_descriptor_proto.is_empty())
    );
}

// ------------------------------------------------- tests that start their own server

#[tokio::test]
async fn same_results_with_one_and_two_threads() {
    let (one, two) = (
        Server::start(&["--threads", "1"]),
        Server::start(&["--threads", "2"]),
    );
    let a = feed_trajectory(&mut one.client().await, 9, 77, 150).await;
    let b = feed_trajectory(&mut two.client().await, 9, 77, 150).await;
    assert_eq!(a, b);
}

#[tokio::test]
async fn inline_and_pooled_steps_are_the_same_bits() {
    let (inline, pooled) = (
        Server::start(&["--inline-step-work", "65536"]),
        Server::start(&["--inline-step-work", "0"]),
    );
    let (mut a, mut b) = (inline.client().await, pooled.client().await);
    for n in [1, 9] {
        assert_eq!(
            feed_trajectory(&mut a, n, 3, 120).await,
            feed_trajectory(&mut b, n, 3, 120).await,
            "{n} envs"
        );
    }
    // Past a chunk's work a step would be held on an I/O thread too long to stop in time.
    let refused = Command::new(env!("CARGO_BIN_EXE_osteodrill-server"))
        .args(["serve", "--inline-step-work", "65537"])
        .output()
        .unwrap();
    assert!(
        !refused.status.success()
            && String::from_utf8_lossy(&refused.stderr).contains("--inline-step-work")
    );
}

#[tokio::test]
async fn limits_are_resource_exhausted_naming_the_limit() {
    let server = Server::start(&[
        "--max-sessions",
        "2",
        "--max-total-envs",
        "10",
        "--max-request-bytes",
        "2000",
    ]);
    let mut c = server.client().await;
    let a = session(
        &mut c,
        create("FeedControl", 6, 0, proto::AutoresetMode::SameStep, ""),
    )
    .await;
    assert_status(
        c.create_session(create(
            "FeedControl",
            6,
            0,
            proto::AutoresetMode::SameStep,
            "",
        ))
        .await,
        Code::ResourceExhausted,
        "max_total_envs",
    );
    let _b = session(
        &mut c,
        create("FeedControl", 4, 0, proto::AutoresetMode::SameStep, ""),
    )
    .await;
    assert_status(
        c.create_session(create(
            "FeedControl",
            1,
            0,
            proto::AutoresetMode::SameStep,
            "",
        ))
        .await,
        Code::ResourceExhausted,
        "max_sessions",
    );
    // An oversize request: 6 envs × 2 actions is 48 bytes; 600 floats of padding is not.
    reset(&mut c, &a, 0).await;
    let big = proto::StepRequest {
        session_id: a.clone(),
        actions: Some(f32_tensor(vec![6, 100], &[0.0; 600])),
    };
    assert_status(
        c.step(big).await,
        Code::ResourceExhausted,
        "max_request_bytes",
    );
    // Closing frees room.
    c.close_session(proto::CloseSessionRequest { session_id: a })
        .await
        .unwrap();
    session(
        &mut c,
        create("FeedControl", 6, 0, proto::AutoresetMode::SameStep, ""),
    )
    .await;
}

#[tokio::test]
async fn idle_sessions_are_reaped_after_the_lease() {
    let server = Server::start(&["--lease-s", "0.3"]);
    let mut c = server.client().await;
    let busy = session(
        &mut c,
        create("FeedControl", 1, 0, proto::AutoresetMode::SameStep, ""),
    )
    .await;
    let idle = session(
        &mut c,
        create("FeedControl", 1, 0, proto::AutoresetMode::SameStep, ""),
    )
    .await;
    reset(&mut c, &busy, 0).await;
    for t in 0..30 {
        // Used every 50 ms: never idle for the 0.3 s lease.
        step(&mut c, &busy, vec![1, 2], &feed_actions(1, t))
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_status(
        step(&mut c, &idle, vec![1, 2], &[0.0; 2]).await,
        Code::NotFound,
        "not found",
    );
    step(&mut c, &busy, vec![1, 2], &[0.0; 2]).await.unwrap();
}

#[tokio::test]
async fn shutdown_while_a_client_is_stepping() {
    let mut server = Server::start(&[]);
    let mut c = server.client().await;
    let id = session(
        &mut c,
        create("FeedControl", 64, 0, proto::AutoresetMode::SameStep, ""),
    )
    .await;
    reset(&mut c, &id, 0).await;
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut stream = c
        .step_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    let request = proto::StepRequest {
        session_id: id.clone(),
        actions: Some(f32_tensor(vec![64, 2], &feed_actions(64, 0))),
    };
    // A lock-step loop; the server is told to stop partway through.
    let mut served = 0;
    let mut outcome = None;
    for k in 0..10_000 {
        if k == 20 {
            let status = tokio::task::spawn_blocking(move || server.terminate())
                .await
                .unwrap();
            assert!(status.success(), "server exit status {status}");
            break;
        }
        tx.send(request.clone()).await.unwrap();
        match stream.message().await {
            Ok(Some(_)) => served += 1,
            Ok(None) => break,
            Err(s) => {
                outcome = Some(s);
                break;
            }
        }
    }
    assert_eq!(served, 20);
    // After the server is gone the stream ends promptly: UNAVAILABLE from the server or a
    // closed connection, never a hang.
    let end = tokio::time::timeout(Duration::from_secs(5), stream.message())
        .await
        .expect("the stream ended");
    match (outcome, end) {
        (Some(s), _) | (None, Err(s)) => assert!(
            matches!(
                s.code(),
                Code::Unavailable | Code::Unknown | Code::Cancelled
            ),
            "{s:?}"
        ),
        (None, Ok(None)) => {}
        (None, Ok(Some(_))) => panic!("a step was served after shutdown"),
    }
    drop(tx);
}

// ---------------------------------------------------------------- snapshot and restore

async fn snapshot(
    c: &mut OsteodrillClient<Channel>,
    id: &str,
    env_ids: Vec<u32>,
) -> Result<proto::SnapshotResponse, tonic::Status> {
    c.snapshot(proto::SnapshotRequest {
        session_id: id.into(),
        env_ids,
    })
    .await
    .map(|r| r.into_inner())
}

async fn restore(
    c: &mut OsteodrillClient<Channel>,
    id: &str,
    state: Vec<u8>,
    env_ids: Vec<u32>,
) -> Result<proto::RestoreResponse, tonic::Status> {
    c.restore(proto::RestoreRequest {
        protocol_version: 1,
        session_id: id.into(),
        state,
        env_ids,
    })
    .await
    .map(|r| r.into_inner())
}

/// Everything a step returns, as bytes (the info map in name order).
fn step_bytes(r: &proto::StepResponse) -> Vec<u8> {
    let mut out = Vec::new();
    for t in [
        &r.obs,
        &r.reward,
        &r.terminated,
        &r.truncated,
        &r.final_obs,
        &r.final_mask,
        &r.episode,
    ] {
        out.extend(t.as_ref().map(|t| t.data.clone()).unwrap_or_default());
    }
    let mut names: Vec<_> = r.info.keys().collect();
    names.sort();
    for n in names {
        out.extend(&r.info[n].data);
    }
    out
}

#[tokio::test]
async fn a_restored_session_continues_bit_for_bit_in_another_server_process() {
    // Same-step FeedControl whose episodes end every 0.3 s (30 steps): cut at step 45, after
    // an autoreset; the rest continues in a new session of another server with the same key.
    let dir = std::env::temp_dir().join(format!("osteodrill-snapkey-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key = dir.join("key");
    std::fs::write(&key, b"a snapshot key of this test, 32+ bytes").unwrap();
    let key = key.to_str().unwrap();
    let (a, b) = (
        Server::start(&["--snapshot-key-file", key]),
        Server::start(&["--snapshot-key-file", key, "--threads", "1"]),
    );
    let (mut ca, mut cb) = (a.client().await, b.client().await);
    let n = 5u32;
    let cfg = "[feed_control]\ntime_limit_s = 0.3\n";
    let id = session(
        &mut ca,
        create("FeedControl", n, 3, proto::AutoresetMode::SameStep, cfg),
    )
    .await;
    reset(&mut ca, &id, 3).await;
    for t in 0..45 {
        step(&mut ca, &id, vec![n, 2], &feed_actions(n as usize, t))
            .await
            .unwrap();
    }
    let snap = snapshot(&mut ca, &id, vec![]).await.unwrap();
    assert_eq!(snap.num_envs, n);
    let restored = restore(&mut cb, "", snap.state.clone(), vec![])
        .await
        .unwrap();
    assert_eq!(restored.num_envs, n);
    assert_ne!(restored.session_id, id);
    for t in 45..100 {
        let want = step(&mut ca, &id, vec![n, 2], &feed_actions(n as usize, t))
            .await
            .unwrap();
        let got = step(
            &mut cb,
            &restored.session_id,
            vec![n, 2],
            &feed_actions(n as usize, t),
        )
        .await
        .unwrap();
        assert_eq!(step_bytes(&got), step_bytes(&want), "step {t}");
    }
    // Loaded back into the first session's envs 3 and 1 from a snapshot of the second's 0 and 2.
    let part = snapshot(&mut cb, &restored.session_id, vec![0, 2])
        .await
        .unwrap();
    assert_eq!(part.num_envs, 2);
    let back = restore(&mut ca, &id, part.state, vec![3, 1]).await.unwrap();
    assert_eq!(back.session_id, id);
    let obs = f32s(&back.outputs.unwrap().obs);
    let whole = snapshot(&mut cb, &restored.session_id, vec![])
        .await
        .unwrap()
        .state;
    let theirs = restore(&mut cb, &restored.session_id, whole, vec![])
        .await
        .unwrap();
    let theirs = f32s(&theirs.outputs.unwrap().obs);
    let o = 22;
    assert_eq!(&obs[3 * o..4 * o], &theirs[..o]);
    assert_eq!(&obs[o..2 * o], &theirs[2 * o..3 * o]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn bad_snapshots_are_invalid_argument_naming_what_is_wrong() {
    let server = Server::start(&[]);
    let other = Server::start(&[]);
    let mut c = server.client().await;
    let id = session(
        &mut c,
        create("Breakthrough", 3, 1, proto::AutoresetMode::NextStep, ""),
    )
    .await;
    reset(&mut c, &id, 1).await;
    let good = snapshot(&mut c, &id, vec![]).await.unwrap().state;
    let mut flipped = good.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 1;
    let feed = session(
        &mut c,
        create("FeedControl", 3, 1, proto::AutoresetMode::NextStep, ""),
    )
    .await;
    let other_cfg = session(
        &mut c,
        create(
            "Breakthrough",
            3,
            1,
            proto::AutoresetMode::NextStep,
            "[sensors]\nnoise_scale = 2.0\n",
        ),
    )
    .await;
    let from_other = {
        let mut o = other.client().await;
        let oid = session(
            &mut o,
            create("Breakthrough", 3, 1, proto::AutoresetMode::NextStep, ""),
        )
        .await;
        reset(&mut o, &oid, 1).await;
        snapshot(&mut o, &oid, vec![]).await.unwrap().state
    };
    let cases: Vec<(&str, Vec<u8>, Vec<u32>, &str)> = vec![
        (
            "",
            b"garbage, not a snapshot".to_vec(),
            vec![],
            "no ODSNAP magic",
        ),
        ("", vec![], vec![], "no ODSNAP magic"),
        ("", good[..good.len() - 40].to_vec(), vec![], "cut short"),
        ("", good[..30].to_vec(), vec![], "cut short"),
        ("", flipped, vec![], "checksum does not match"),
        ("", from_other, vec![], "another snapshot key"),
        ("", good.clone(), vec![0, 1, 2], "only with a session_id"),
        (
            &feed,
            good.clone(),
            vec![],
            "another configuration or autoreset mode",
        ),
        (
            &other_cfg,
            good.clone(),
            vec![],
            "another configuration or autoreset mode",
        ),
        (
            &id,
            good.clone(),
            vec![0, 1],
            "2 envs named, the snapshot holds 3",
        ),
        (&id, good.clone(), vec![0, 1, 9], "9 is out of range"),
        (
            &id,
            good.clone(),
            vec![0, 1, 1],
            "env_ids: 1 is named twice",
        ),
    ];
    for (sid, state, ids, says) in cases {
        assert_status(
            restore(&mut c, sid, state, ids).await,
            Code::InvalidArgument,
            says,
        );
    }
    assert_status(
        snapshot(&mut c, &id, vec![5]).await,
        Code::InvalidArgument,
        "env_ids",
    );
    assert_status(
        snapshot(&mut c, "nope", vec![]).await,
        Code::NotFound,
        "not found",
    );
    // Nothing was loaded, and the session still restores its own snapshot.
    assert_eq!(snapshot(&mut c, &id, vec![]).await.unwrap().state, good);
    restore(&mut c, &id, good, vec![]).await.unwrap();
}

#[tokio::test]
async fn a_forged_snapshot_is_refused_naming_the_env_and_field_and_the_server_goes_on() {
    // Issue 49 item 1: a holder of the snapshot key seals a 4-env FeedControl state (seed 13,
    // reset, 3 steps) whose timing gives dt_s = 0, whose bone walks toward cell 2^62, or
    // whose env steps 10^6 cycles a step. Restored into a new session, each wedged a tokio
    // worker on the next step (health and GetServerInfo timed out). Now each is refused.
    let dir = std::env::temp_dir().join(format!("osteodrill-forged-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key_file = dir.join("key");
    let key_bytes = b"the forged-snapshot test's key, 32+ bytes";
    std::fs::write(&key_file, key_bytes).unwrap();
    let server = Server::start(&["--snapshot-key-file", key_file.to_str().unwrap()]);
    let key = osteodrill_server::snapshot::SnapshotKey::from_bytes(key_bytes).unwrap();
    let mut c = server.client().await;
    let n = 4u32;
    let id = session(
        &mut c,
        create("FeedControl", n, 13, proto::AutoresetMode::NextStep, ""),
    )
    .await;
    reset(&mut c, &id, 13).await;
    for t in 0..3 {
        step(&mut c, &id, vec![n, 2], &feed_actions(n as usize, t))
            .await
            .unwrap();
    }
    let sealed = snapshot(&mut c, &id, vec![]).await.unwrap().state;
    let (header, payload) = osteodrill_server::snapshot::open(&key, &sealed).unwrap();
    let forge = |edit: &dyn Fn(&mut Vec<u8>)| {
        let mut p = payload.to_vec();
        edit(&mut p);
        osteodrill_server::snapshot::seal(&key, &header, &p)
    };
    let put = |p: &mut Vec<u8>, at: usize, v: f64| p[at..at + 8].copy_from_slice(&v.to_le_bytes());
    // dt_s is env 0's first value (after the envs' count); the profile follows cell_m's bits.
    assert_eq!(&payload[1..9], &1e-4f64.to_le_bytes());
    let cell = osteodrill_sim::ModelConfig::default().bone.cell_m;
    let profile = [cell.to_le_bytes(), (1.0 / cell).to_le_bytes()].concat();
    let at = payload
        .windows(16)
        .position(|w| w == profile)
        .expect("the bone's profile");
    let params = postcard_feed_params();
    let steps_at = payload
        .windows(params.len())
        .position(|w| w == params)
        .expect("the task's table")
        + params.len();
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (
            forge(&|p| put(p, 1, 0.0)),
            "state: env 0: core.physics.timing.dt_s = 0 where",
        ),
        (
            forge(&|p| {
                put(p, at + 8, 1e30);
                // n_cells' varint (2^62 is nine bytes of 7 bits) in place of the genuine one.
                let old = p[at + 16..].iter().position(|b| b & 0x80 == 0).unwrap() + 1;
                let mut v = vec![0x80u8; 8];
                v.push(0x40);
                p.splice(at + 16..at + 16 + old, v);
            }),
            "state: env 0: core.bone.profile.inv_cell = 1e30 where",
        ),
        (
            forge(&|p| {
                // max_steps (3000: two bytes), then cycles (10: one byte) as 10^6.
                assert_eq!(p[steps_at + 2], 10);
                p.splice(steps_at + 2..steps_at + 3, [0xc0, 0x84, 0x3d]);
            }),
            "state: env 0: cycles = 1000000 where",
        ),
    ];
    for (state, says) in cases {
        let t = Instant::now();
        assert_status(
            tokio::time::timeout(Duration::from_secs(10), restore(&mut c, "", state, vec![]))
                .await
                .expect("Restore answers"),
            Code::InvalidArgument,
            says,
        );
        assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
    }
    // The server goes on: its health, its info, the session and its genuine snapshot.
    let channel = Channel::from_shared(format!("http://{}", server.addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let status = tokio::time::timeout(
        Duration::from_secs(5),
        health.check(tonic_health::pb::HealthCheckRequest {
            service: "osteodrill.v1.Osteodrill".into(),
        }),
    )
    .await
    .expect("health answers")
    .unwrap()
    .into_inner();
    assert_eq!(
        status.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
    tokio::time::timeout(
        Duration::from_secs(5),
        c.get_server_info(proto::GetServerInfoRequest {}),
    )
    .await
    .expect("GetServerInfo answers")
    .unwrap();
    let restored = restore(&mut c, "", sealed, vec![]).await.unwrap();
    step(
        &mut c,
        &restored.session_id,
        vec![n, 2],
        &feed_actions(n as usize, 3),
    )
    .await
    .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// The default `[feed_control]` table as a FeedControl env's state holds it (postcard:
/// 16 little-endian f64s, in the table's order).
fn postcard_feed_params() -> Vec<u8> {
    let p = FeedControlParams::default();
    [
        p.time_limit_s,
        p.safe_thrust_n,
        p.overshoot_tolerance_m,
        p.stop_speed_m_s,
        p.stop_hold_s,
        p.progress_per_m,
        p.overshoot_per_m,
        p.thrust_penalty_per_s,
        p.heat_penalty_per_s,
        p.dose_penalty,
        p.time_penalty_per_s,
        p.completion_bonus,
        p.success_bonus,
        p.premature_stop_penalty,
        p.injury_penalty,
        p.necrosis_penalty,
    ]
    .iter()
    .flat_map(|v| v.to_le_bytes())
    .collect()
}

#[tokio::test]
async fn env_ids_named_twice_and_a_snapshot_too_large_for_the_session_name_the_right_field() {
    // Issue 49 item 6: both answered "state: env 0 is named twice", and an 8-env snapshot
    // restored into a 4-env session without env_ids "env_ids: 4 is out of range" (none was sent).
    let server = Server::any();
    let mut c = server.client().await;
    let four = session(
        &mut c,
        create("FeedControl", 4, 1, proto::AutoresetMode::NextStep, ""),
    )
    .await;
    reset(&mut c, &four, 1).await;
    let eight = session(
        &mut c,
        create("FeedControl", 8, 1, proto::AutoresetMode::NextStep, ""),
    )
    .await;
    reset(&mut c, &eight, 1).await;
    assert_status(
        snapshot(&mut c, &four, vec![0, 0]).await,
        Code::InvalidArgument,
        "env_ids: 0 is named twice",
    );
    let whole = snapshot(&mut c, &four, vec![]).await.unwrap().state;
    assert_status(
        restore(&mut c, &four, whole, vec![0, 0, 1, 2]).await,
        Code::InvalidArgument,
        "env_ids: 0 is named twice",
    );
    let big = snapshot(&mut c, &eight, vec![]).await.unwrap().state;
    let status = restore(&mut c, &four, big, vec![]).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(
        status
            .message()
            .starts_with("state: holds 8 envs, this session has 4"),
        "{}",
        status.message()
    );
}

// ---------------------------------------------------------------- the shared-memory plane

/// A client of a session's shared-memory plane (`CreateSessionResponse.shared_memory`): the
/// handshake (the session id, then the region's fd over the socket), then per step the
/// actions written at their offset, one byte out, one byte back, and the header and outputs
/// read at theirs. The region is read and written as a file, as the server does.
struct Plane {
    sock: std::os::unix::net::UnixStream,
    region: std::fs::File,
    offsets: std::collections::HashMap<String, u64>,
    spec: proto::Spec,
    n: usize,
}

/// Bytes of one element of a wire dtype.
fn element_bytes(dtype: i32) -> usize {
    match DataType::try_from(dtype).expect("a known dtype") {
        DataType::Float32 => 4,
        DataType::Float64 | DataType::Uint64 => 8,
        DataType::Uint8 | DataType::Bool => 1,
        DataType::Unspecified => panic!("an unspecified dtype"),
    }
}

impl Plane {
    fn open(resp: &proto::CreateSessionResponse, n: usize) -> Plane {
        use rustix::net::{RecvAncillaryBuffer, RecvAncillaryMessage, RecvFlags};
        use std::io::Write;
        use std::os::linux::net::SocketAddrExt;
        let shm = resp.shared_memory.as_ref().expect("a shared-memory plane");
        let name = shm
            .socket_path
            .strip_prefix('@')
            .expect("an abstract socket");
        let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let mut sock = std::os::unix::net::UnixStream::connect_addr(&addr).unwrap();
        sock.write_all(format!("{}\n", resp.session_id).as_bytes())
            .unwrap();
        let mut space = [std::mem::MaybeUninit::uninit(); rustix::cmsg_space!(ScmRights(1))];
        let mut control = RecvAncillaryBuffer::new(&mut space);
        let mut byte = [0u8; 1];
        rustix::net::recvmsg(
            &sock,
            &mut [std::io::IoSliceMut::new(&mut byte)],
            &mut control,
            RecvFlags::empty(),
        )
        .unwrap();
        let fd = control
            .drain()
            .find_map(|m| match m {
                RecvAncillaryMessage::ScmRights(mut fds) => fds.next(),
                _ => None,
            })
            .expect("the region's fd");
        Plane {
            sock,
            region: std::fs::File::from(fd),
            offsets: shm.offsets.clone(),
            spec: resp.spec.clone().expect("a spec"),
            n,
        }
    }

    /// A tensor of `shape` and `dtype` read at the offset of `name`; None if the region has none.
    fn tensor(&self, name: &str, dtype: DataType, shape: Vec<u32>) -> Option<proto::Tensor> {
        use std::os::unix::fs::FileExt;
        let at = *self.offsets.get(name)?;
        let mut data =
            vec![0u8; shape.iter().product::<u32>() as usize * element_bytes(dtype as i32)];
        self.region.read_exact_at(&mut data, at).unwrap();
        Some(proto::Tensor {
            dtype: dtype as i32,
            shape,
            data,
        })
    }

    /// One step: the StepResponse the plane's outputs make, or (gRPC code, message).
    fn step(&mut self, actions: &[f32]) -> Result<proto::StepResponse, (i32, String)> {
        use std::io::{Read, Write};
        use std::os::unix::fs::FileExt;
        let bytes: Vec<u8> = actions.iter().flat_map(|a| a.to_le_bytes()).collect();
        self.region
            .write_all_at(&bytes, self.offsets["actions"])
            .unwrap();
        self.sock.write_all(&[1]).unwrap();
        self.sock.read_exact(&mut [0u8; 1]).unwrap();
        let mut header = [0u8; 16];
        self.region.read_exact_at(&mut header, 0).unwrap();
        let code = u32::from_le_bytes(header[8..12].try_into().unwrap());
        if code != 0 {
            let len = u32::from_le_bytes(header[12..16].try_into().unwrap()) as usize;
            let mut msg = vec![0u8; len];
            self.region.read_exact_at(&mut msg, 16).unwrap();
            return Err((code as i32, String::from_utf8(msg).unwrap()));
        }
        let n = self.n as u32;
        let obs_shape: Vec<u32> = match self.spec.observation.as_ref().and_then(|s| s.kind.as_ref())
        {
            Some(proto::space::Kind::Box(b)) => {
                std::iter::once(n).chain(b.shape.iter().copied()).collect()
            }
            other => panic!("a box observation, not {other:?}"),
        };
        Ok(proto::StepResponse {
            obs: self.tensor("obs", DataType::Float32, obs_shape.clone()),
            reward: self.tensor("reward", DataType::Float32, vec![n]),
            terminated: self.tensor("terminated", DataType::Bool, vec![n]),
            truncated: self.tensor("truncated", DataType::Bool, vec![n]),
            final_obs: self.tensor("final_obs", DataType::Float32, obs_shape),
            final_mask: self.tensor("final_mask", DataType::Bool, vec![n]),
            info: self
                .spec
                .info_fields
                .iter()
                .map(|f| {
                    let dtype = DataType::try_from(f.dtype).unwrap();
                    (
                        f.name.clone(),
                        self.tensor(&format!("info/{}", f.name), dtype, vec![n])
                            .unwrap(),
                    )
                })
                .collect(),
            episode: self.tensor("episode", DataType::Uint64, vec![n]),
        })
    }
}

#[tokio::test]
async fn a_session_over_shared_memory_answers_as_step_does() {
    // Two sessions alike, one stepped by Step and one through its plane, with the same
    // actions: every response byte for byte (episodes end every 0.3 s, so autoresets are
    // among them), the same errors for bad actions and for ended envs in disabled mode, and
    // each goes on after an error as the other does.
    let server = Server::start(&["--shared-memory"]);
    let mut c = server.client().await;
    use proto::AutoresetMode as M;
    for (task, mode) in [
        ("FeedControl", M::NextStep),
        ("FeedControl", M::SameStep),
        ("FeedControl", M::Disabled),
        ("Breakthrough", M::NextStep),
        ("Breakthrough", M::SameStep),
    ] {
        let n = 3usize;
        let table = if task == "FeedControl" {
            "feed_control"
        } else {
            "breakthrough"
        };
        let mut req = create(
            task,
            n as u32,
            11,
            mode,
            &format!("[{table}]\ntime_limit_s = 0.3\n"),
        );
        let by_step = session(&mut c, req.clone()).await;
        req.data_plane = proto::DataPlane::SharedMemory as i32;
        let resp = c
            .create_session(req)
            .await
            .expect("a plane session")
            .into_inner();
        let mut plane = Plane::open(&resp, n);
        reset(&mut c, &by_step, 11).await;
        reset(&mut c, &resp.session_id, 11).await;
        let (mut answered, mut refused) = (0, 0);
        for t in 0..70 {
            let (shape, mut actions) = if task == "FeedControl" {
                (vec![n as u32, 2], feed_actions(n, t))
            } else {
                (
                    vec![n as u32],
                    (0..n)
                        .map(|i| ((t + 7 * i) % 40 == 39) as u8 as f32)
                        .collect(),
                )
            };
            if t == 5 {
                actions[0] = f32::NAN;
            }
            let want = step(&mut c, &by_step, shape, &actions).await;
            let got = plane.step(&actions);
            match (want, got) {
                (Ok(w), Ok(g)) => {
                    assert_eq!(step_bytes(&w), step_bytes(&g), "{task} {mode:?} step {t}");
                    answered += 1;
                }
                (Err(w), Err((code, msg))) => {
                    assert_eq!(
                        (w.code() as i32, w.message()),
                        (code, msg.as_str()),
                        "{task} {mode:?} step {t}"
                    );
                    refused += 1;
                }
                (w, g) => panic!("{task} {mode:?} step {t}: Step gave {w:?}, the plane {g:?}"),
            }
        }
        assert!(
            answered >= 29 && refused >= 1,
            "{task} {mode:?}: {answered} answered, {refused} refused"
        );
    }
}
