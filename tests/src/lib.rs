//! Harness for the multi-process tests: the real `stride` binary, unique
//! iceoryx2 names per test, children killed on drop (pass or fail), readiness
//! by ready file and gRPC health, never by sleeping.
//!
//! # Layout
//! - [`stride_bin`] — the built `stride` executable.
//! - [`unique_prefix`] — an iceoryx2 service prefix no other test uses.
//! - [`ChildGuard`] — a child process (`stride`, or any program such as a Python
//!   actor) that is SIGTERMed, then killed, on drop.
//! - [`start_service`], [`start_service_on`], [`wait_for_file`], [`connect_replay`] — start and readiness.
//! - [`services_with_prefix`] — iceoryx2 services left under a prefix.
//! - [`scrape_metrics`], [`metric`] — a Prometheus `/metrics` body and one value of it.
//! - [`cleanup_dead_nodes`] — what `kill -9`ed iceoryx2 processes left behind.
//! - [`children_of`], [`zombie_children_of`] — the child processes of a
//!   process (orphan and reaping checks).
//! - [`within`], [`ASYNC_TEST_TIMEOUT`] — the overall time limit of an async test.
//! - [`recorded_steps`] — every step in a recording, counted, from the MCAP files alone.
//! - [`python_module`] — `python -m …` in a directory, failing with its output
//!   (the Python code's pytest, ruff and mypy).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use iceoryx2::prelude::*;
use stride_proto::pb::replay_service_client::ReplayServiceClient;
use stride_proto::tonic::transport::Channel;

/// The overall limit of each async test: generous for two busy cores, so that
/// only a hang reaches it.
pub const ASYNC_TEST_TIMEOUT: Duration = Duration::from_secs(420);

/// Runs an async test body with an overall time limit: a test that hangs fails
/// (naming the limit) and drops its children, instead of blocking the suite.
pub async fn within<T>(
    limit: Duration,
    body: impl std::future::Future<Output = anyhow::Result<T>>,
) -> anyhow::Result<T> {
    match tokio::time::timeout(limit, body).await {
        Ok(result) => result,
        Err(_) => bail!("the test did not finish within {limit:?}"),
    }
}

/// The `stride` binary built by `cargo test --workspace` (the deploy package's
/// integration tests make cargo build it); `STRIDE_BIN` overrides.
pub fn stride_bin() -> PathBuf {
    if let Some(path) = std::env::var_os("STRIDE_BIN") {
        return PathBuf::from(path);
    }
    // target/<profile>/deps/<test-exe> → target/<profile>/stride
    let exe = std::env::current_exe().expect("test executable path");
    let profile_dir = exe.parent().and_then(Path::parent).expect("target/<profile>");
    let bin = profile_dir.join("stride");
    assert!(
        bin.exists(),
        "{} not found: run the tests with `cargo test --workspace` (it builds the stride binary) or set STRIDE_BIN",
        bin.display()
    );
    bin
}

/// Runs `python -m <args>` in `dir` with `env` added (no bytecode files
/// written); fails with its exit status and output.
pub fn python_module(python: &Path, dir: &Path, args: &[&str], env: &[(&str, &std::ffi::OsStr)]) -> anyhow::Result<()> {
    let out = Command::new(python)
        .arg("-m")
        .args(args)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .envs(env.iter().copied())
        .current_dir(dir)
        .output()
        .with_context(|| format!("running {}", python.display()))?;
    anyhow::ensure!(
        out.status.success(),
        "python -m {} failed ({}):\n{}\n{}",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(())
}

/// An iceoryx2 prefix unique to this process and call.
pub fn unique_prefix(test: &str) -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let nanos =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.subsec_nanos()).unwrap_or(0);
    format!("stride-test/{test}-{}-{}-{nanos}", std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed))
}

/// A child that cannot outlive its test.
#[derive(Debug)]
pub struct ChildGuard {
    name: String,
    child: Option<Child>,
    log: PathBuf,
}

impl ChildGuard {
    /// Starts `stride <args>` with output in `log`.
    pub fn spawn(name: &str, args: &[&str], log: &Path) -> anyhow::Result<Self> {
        Self::spawn_program(name, &stride_bin(), args, log)
    }

    /// Starts `program <args>` (e.g. a Python actor) with output in `log`.
    pub fn spawn_program(name: &str, program: &Path, args: &[&str], log: &Path) -> anyhow::Result<Self> {
        let out = std::fs::File::create(log)?;
        let child = Command::new(program)
            .args(args)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(out.try_clone()?)
            .stderr(out)
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        Ok(Self { name: name.into(), child: Some(child), log: log.into() })
    }

    /// Process id (while running).
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// Its log so far (for failure messages).
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Waits for a normal exit within `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> anyhow::Result<ExitStatus> {
        let deadline = Instant::now() + timeout;
        let child = self.child.as_mut().context("already reaped")?;
        loop {
            if let Some(status) = child.try_wait()? {
                self.child = None;
                return Ok(status);
            }
            if Instant::now() > deadline {
                bail!("{} did not exit within {timeout:?}; log:\n{}", self.name, self.log());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// `kill -9`, then reap it.
    pub fn kill9(&mut self) -> anyhow::Result<ExitStatus> {
        let child = self.child.as_mut().context("already reaped")?;
        // On Unix `Child::kill` is SIGKILL.
        child.kill()?;
        let status = child.wait()?;
        self.child = None;
        Ok(status)
    }

    /// SIGTERM, then wait for the exit.
    pub fn terminate(&mut self, timeout: Duration) -> anyhow::Result<ExitStatus> {
        if let Some(child) = &self.child {
            Command::new("kill").arg("-TERM").arg(child.id().to_string()).status()?;
        }
        self.wait(timeout)
    }

    /// SIGTERM, and fail (with its log) unless it exits cleanly within 20 s:
    /// shutdown on a signal is part of every service's contract.
    pub fn stop_cleanly(&mut self) -> anyhow::Result<()> {
        let status = self.terminate(Duration::from_secs(20))?;
        anyhow::ensure!(status.success(), "{} exited with {status} on SIGTERM; log:\n{}", self.name, self.log());
        Ok(())
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = Command::new("kill").arg("-TERM").arg(child.id().to_string()).status();
            let deadline = Instant::now() + Duration::from_secs(5);
            while Instant::now() < deadline {
                if let Ok(Some(_)) = child.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Waits until `path` exists and returns its content; fails early if `guard` exits.
pub fn wait_for_file(path: &Path, guard: &mut ChildGuard, timeout: Duration) -> anyhow::Result<String> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Ok(text) = std::fs::read_to_string(path) {
            return Ok(text.trim().to_owned());
        }
        if let Some(child) = guard.child.as_mut()
            && let Some(status) = child.try_wait()?
        {
            guard.child = None;
            bail!("{} exited ({status}) before writing {}; log:\n{}", guard.name, path.display(), guard.log());
        }
        if Instant::now() > deadline {
            bail!("{} not written within {timeout:?}", path.display());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Starts `stride <args…> --listen 127.0.0.1:0 --ready-file <dir>/<name>.addr`
/// (a replay or a learner) and waits until it serves; returns it and its address.
pub fn start_service(name: &str, dir: &Path, args: &[&str]) -> anyhow::Result<(ChildGuard, String)> {
    start_service_on(name, dir, args, "127.0.0.1:0")
}

/// [`start_service`] on a given `listen` address (e.g. the same port again
/// after a restart).
pub fn start_service_on(name: &str, dir: &Path, args: &[&str], listen: &str) -> anyhow::Result<(ChildGuard, String)> {
    let ready = dir.join(format!("{name}.addr"));
    let ready_arg = ready.to_str().context("utf-8 temp path")?.to_owned();
    let mut all: Vec<&str> = args.to_vec();
    all.extend(["--listen", listen, "--ready-file", &ready_arg]);
    let mut guard = ChildGuard::spawn(name, &all, &dir.join(format!("{name}.log")))?;
    let addr = wait_for_file(&ready, &mut guard, Duration::from_secs(30))?;
    Ok((guard, addr))
}

/// The replay client the tests use.
pub type ReplayClient = ReplayServiceClient<Channel>;

/// A replay client once the health service reports SERVING.
pub async fn connect_replay(addr: &str) -> anyhow::Result<ReplayClient> {
    let url = format!("http://{addr}");
    let channel = Channel::from_shared(url.clone())?.connect().await.with_context(|| format!("connecting {url}"))?;
    let mut health = stride_service::tonic_health::pb::health_client::HealthClient::new(channel.clone());
    let status = health
        .check(stride_service::tonic_health::pb::HealthCheckRequest { service: "stride.v1.ReplayService".into() })
        .await?
        .into_inner()
        .status;
    anyhow::ensure!(status == stride_service::tonic_health::pb::health_check_response::ServingStatus::Serving as i32);
    Ok(ReplayServiceClient::new(channel).max_decoding_message_size(stride_proto::MAX_MESSAGE_BYTES))
}

/// Removes the iceoryx2 resources of dead nodes (processes killed with
/// `kill -9`), so a test that kills one leaves nothing in `/dev/shm`.
pub fn cleanup_dead_nodes() {
    let node = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<ipc::Service>();
    if let Ok(node) = node {
        let _ = node.try_cleanup_dead_nodes();
    }
}

/// Names of iceoryx2 services whose name starts with `prefix`.
pub fn services_with_prefix(prefix: &str) -> Vec<String> {
    let mut names = Vec::new();
    let _ = ipc::Service::list(Config::global_config(), |service| {
        let name = service.static_details.name().as_str().to_owned();
        if name.starts_with(prefix) {
            names.push(name);
        }
        CallbackProgression::Continue
    });
    names
}

/// The pids of processes whose parent is `parent`.
pub fn children_of(parent: u32) -> Vec<u32> {
    children_in_state(parent, |_| true)
}

/// The pids of exited, unreaped children of `parent` (state `Z`).
pub fn zombie_children_of(parent: u32) -> Vec<u32> {
    children_in_state(parent, |state| state == "Z")
}

fn children_in_state(parent: u32, keep: impl Fn(&str) -> bool) -> Vec<u32> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let stat = std::fs::read_to_string(entry.path().join("stat")).unwrap_or_default();
        // Fields after the command name: state, ppid, …
        let mut fields = stat.rsplit(')').next().unwrap_or_default().split_whitespace();
        let state = fields.next().unwrap_or_default();
        let ppid = fields.next().and_then(|p| p.parse().ok());
        if ppid == Some(parent) && keep(state) {
            out.push(pid);
        }
    }
    out
}

/// (actor, episode, step) of every step recorded in the MCAP segments of `dir`,
/// with how often each occurs, read with the `mcap` library alone (a killed
/// replay's last segment ends mid-record: whole messages only).
pub fn recorded_steps(dir: &Path) -> anyhow::Result<std::collections::BTreeMap<(u32, u64, u64), u32>> {
    let mut steps = std::collections::BTreeMap::new();
    for entry in std::fs::read_dir(dir)? {
        let bytes = std::fs::read(entry?.path())?;
        for message in mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())? {
            let Ok(message) = message else { break };
            let chunk: stride_proto::pb::Chunk = prost::Message::decode(message.data.as_ref())?;
            for i in 0..u64::from(chunk.step_count) {
                *steps.entry((chunk.actor_id, chunk.episode_id, chunk.first_step + i)).or_insert(0) += 1;
            }
        }
    }
    Ok(steps)
}

/// `GET /metrics` from `addr` over a plain TCP connection (blocking); the body.
pub fn scrape_metrics(addr: &str) -> anyhow::Result<String> {
    use std::io::{Read as _, Write as _};
    let mut stream = std::net::TcpStream::connect(addr)?;
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    stream.write_all(format!("GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").as_bytes())?;
    let mut response = String::new();
    stream.read_to_string(&mut response)?;
    anyhow::ensure!(response.starts_with("HTTP/1.1 200"), "status: {}", response.lines().next().unwrap_or(""));
    anyhow::ensure!(response.to_lowercase().contains("content-type: application/openmetrics-text"), "{response}");
    Ok(response.split("\r\n\r\n").nth(1).unwrap_or_default().to_owned())
}

/// The value of the first line of a `/metrics` body that starts with `series`.
pub fn metric(body: &str, series: &str) -> Option<f64> {
    body.lines().find(|l| l.starts_with(series)).and_then(|l| l.rsplit(' ').next()).and_then(|v| v.parse().ok())
}
