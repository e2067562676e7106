//! `serve --uds PATH`: the same service over a Unix-domain socket. The socket is its owner's
//! alone (0600, in a private directory), gone when the server stops, and everything the TCP
//! server applies (tokens, health, limits) applies there too.

mod support;

use osteodrill_server::proto::{self, osteodrill_client::OsteodrillClient, DataType};
use std::os::unix::fs::{DirBuilderExt, FileTypeExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command};

use tonic::transport::{Channel, Endpoint};

/// A private scratch directory (0700), removed when dropped.
struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("osteodrill-uds-test-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::DirBuilder::new().mode(0o700).create(&dir).unwrap();
        Scratch(dir)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn command(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_osteodrill-server"));
    c.arg("serve").args(args).env("RUST_LOG", "warn");
    c
}

use support::start;

fn terminate(mut child: Child) -> std::process::ExitStatus {
    support::terminate(&mut child)
}

async fn channel(path: &Path) -> Channel {
    let path = path.to_path_buf();
    // The URI is a placeholder: the connector dials the socket.
    Endpoint::try_from("http://[::]:0")
        .unwrap()
        .connect_with_connector(tower::service_fn(move |_: tonic::transport::Uri| {
            let path = path.clone();
            async move {
                Ok::<_, std::io::Error>(hyper_util::rt::TokioIo::new(
                    tokio::net::UnixStream::connect(path).await?,
                ))
            }
        }))
        .await
        .expect("connecting to the socket")
}

/// Creates, resets and steps a 3-env FeedControl session; its observations.
async fn steps(c: &mut OsteodrillClient<Channel>) -> Result<Vec<Vec<u8>>, tonic::Status> {
    let req = proto::CreateSessionRequest {
        protocol_version: 1,
        task: "FeedControl".into(),
        num_envs: 3,
        seed: 9,
        autoreset_mode: proto::AutoresetMode::SameStep as i32,
        config_toml: String::new(),
        data_plane: 0,
    };
    let id = c.create_session(req).await?.into_inner().session_id;
    c.reset(proto::ResetRequest {
        session_id: id.clone(),
        seeding: Some(proto::reset_request::Seeding::BaseSeed(9)),
        reset_mask: vec![],
    })
    .await?;
    let mut out = Vec::new();
    for t in 0..20 {
        let actions: Vec<f32> = (0..3)
            .flat_map(|i| [-0.3 + 0.01 * (i + t) as f32, 0.0])
            .collect();
        let data = actions.iter().flat_map(|v| v.to_le_bytes()).collect();
        let req = proto::StepRequest {
            session_id: id.clone(),
            actions: Some(proto::Tensor {
                dtype: DataType::Float32 as i32,
                shape: vec![3, 2],
                data,
            }),
        };
        out.push(c.step(req).await?.into_inner().obs.unwrap().data);
    }
    Ok(out)
}

#[tokio::test]
async fn a_socket_server_steps_like_the_tcp_one_and_its_socket_is_private_and_removed() {
    let dir = Scratch::new("serve");
    let sock = dir.0.join("osteodrill.sock");
    let (child, addr) = start(&["--uds", sock.to_str().unwrap(), "--threads", "1"]);
    assert_eq!(addr, format!("unix:{}", sock.display()));
    let meta = std::fs::symlink_metadata(&sock).unwrap();
    assert!(meta.file_type().is_socket());
    assert_eq!(
        meta.permissions().mode() & 0o777,
        0o600,
        "the socket must be its owner's alone"
    );

    let mut c = OsteodrillClient::new(channel(&sock).await);
    let over_socket = steps(&mut c).await.unwrap();
    let info = c
        .get_server_info(proto::GetServerInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(info.limits.unwrap().max_sessions, 64);
    // Health, as on TCP.
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel(&sock).await);
    let status = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: "osteodrill.v1.Osteodrill".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .status;
    assert_eq!(
        status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );

    let (tcp, tcp_addr) = start(&["--addr", "127.0.0.1:0", "--threads", "2"]);
    let mut t = OsteodrillClient::connect(format!("http://{tcp_addr}"))
        .await
        .unwrap();
    assert_eq!(
        steps(&mut t).await.unwrap(),
        over_socket,
        "the transport must not change a bit"
    );
    drop(t);
    assert!(terminate(tcp).success());

    drop(c);
    drop(health);
    assert!(terminate(child).success());
    assert!(
        !sock.exists(),
        "the socket file must be removed when the server stops"
    );
}

#[tokio::test]
async fn tokens_are_required_over_the_socket_too() {
    let dir = Scratch::new("tokens");
    let sock = dir.0.join("s.sock");
    let token = "uds-token-0123456789abcdef";
    std::fs::write(dir.0.join("tokens"), format!("{token}\n")).unwrap();
    let (child, _) = start(&[
        "--uds",
        sock.to_str().unwrap(),
        "--auth-token-file",
        dir.0.join("tokens").to_str().unwrap(),
    ]);
    let mut anonymous = OsteodrillClient::new(channel(&sock).await);
    let status = steps(&mut anonymous).await.unwrap_err();
    assert_eq!(status.code(), tonic::Code::Unauthenticated, "{status:?}");
    let bearer: tonic::metadata::MetadataValue<_> = format!("Bearer {token}").parse().unwrap();
    let mut known = OsteodrillClient::with_interceptor(
        channel(&sock).await,
        move |mut req: tonic::Request<()>| {
            req.metadata_mut().insert("authorization", bearer.clone());
            Ok(req)
        },
    );
    let req = proto::CreateSessionRequest {
        protocol_version: 1,
        task: "FeedControl".into(),
        num_envs: 1,
        ..Default::default()
    };
    known
        .create_session(req)
        .await
        .expect("a known token is served");
    drop((anonymous, known));
    assert!(terminate(child).success());
}

#[test]
fn a_socket_in_a_shared_directory_or_on_a_live_one_is_refused_and_a_stale_one_replaced() {
    let dir = Scratch::new("refuse");
    // A directory others may enter: refused, naming the flag and the mode.
    let open = dir.0.join("open");
    std::fs::DirBuilder::new()
        .mode(0o755)
        .create(&open)
        .unwrap();
    std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = command(&["--uds", open.join("s.sock").to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--uds") && err.contains("0755"),
        "{err}"
    );
    // A missing directory is created private.
    let fresh = dir.0.join("fresh").join("s.sock");
    let (child, _) = start(&["--uds", fresh.to_str().unwrap()]);
    assert_eq!(
        std::fs::metadata(fresh.parent().unwrap())
            .unwrap()
            .permissions()
            .mode()
            & 0o777,
        0o700
    );
    // A second server on a live socket is refused and leaves it alone.
    let out = command(&["--uds", fresh.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        !out.status.success()
            && String::from_utf8_lossy(&out.stderr).contains("listening there already")
    );
    assert!(fresh.exists());
    // A server killed outright leaves its socket; the next one replaces it.
    let mut child = child;
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(fresh.exists());
    let (again, _) = start(&["--uds", fresh.to_str().unwrap()]);
    assert!(terminate(again).success());
    assert!(!fresh.exists());
    // Anything else at the path is not touched.
    let file = dir.0.join("file");
    std::fs::write(&file, "keep").unwrap();
    let out = command(&["--uds", file.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("not a socket"));
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep");
}
