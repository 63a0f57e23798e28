//! A multi-host run on one machine: two replay shards, a learner and remote
//! actors, each "host" a Linux network namespace of its own, joined by veth
//! links to a bridge in a fifth namespace (10.213.0.0/24, which exists only
//! inside those namespaces). Every service listens on its host's address with
//! TLS and a bearer token, as it would across machines.
//!
//! Scripted actors on the actor host publish over `Insert` to the shard each
//! is routed to (δt 0.02 → shard 0, δt 0.01 → shard 1); the learner samples
//! both shards; learned-policy actors then follow the learner's versions
//! (one episode per version) and publish their episodes to their shards.
//! Checked: batches came from both shards, every shard holds only its routed
//! tables plus the online episodes, and the actors' policy versions advance.
//!
//! Needs root (`ip netns`); skipped with a message otherwise (CI runs as root).
//! The namespaces are deleted at the end, pass or fail, after the processes
//! in them are stopped.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::Context;
use stride_proto::metric_lines::{EpisodeRecord, TrainRecord, read_records};
use stride_tests::{ChildGuard, stride_bin, unique_prefix, wait_for_file};

/// The hosts, each a namespace with one address on the bridge.
const HOSTS: [(&str, &str); 4] =
    [("shard0", "10.213.0.2"), ("shard1", "10.213.0.3"), ("learner", "10.213.0.4"), ("actors", "10.213.0.5")];

fn is_root() -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("Uid:")).map(|l| l.split_whitespace().nth(1) == Some("0")))
        .unwrap_or(false)
}

fn ip(args: &[&str]) -> anyhow::Result<()> {
    let out = Command::new("ip").args(args).output().context("running ip (iproute2)")?;
    anyhow::ensure!(out.status.success(), "ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
    Ok(())
}

/// The namespaces of one test run; deleted on drop.
struct Network {
    bridge: String,
    hosts: Vec<String>,
}

impl Network {
    fn create(tag: &str) -> anyhow::Result<Self> {
        let bridge = format!("stride-{tag}-br");
        let mut network = Self { bridge: bridge.clone(), hosts: Vec::new() };
        ip(&["netns", "add", &bridge])?;
        ip(&["-n", &bridge, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", &bridge, "link", "set", "br0", "up"])?;
        for (i, (host, addr)) in HOSTS.iter().enumerate() {
            let ns = format!("stride-{tag}-{host}");
            ip(&["netns", "add", &ns])?;
            network.hosts.push(ns.clone());
            let veth = format!("v{i}");
            ip(&["-n", &bridge, "link", "add", &veth, "type", "veth", "peer", "name", "eth0", "netns", &ns])?;
            ip(&["-n", &bridge, "link", "set", &veth, "master", "br0"])?;
            ip(&["-n", &bridge, "link", "set", &veth, "up"])?;
            ip(&["-n", &ns, "addr", "add", &format!("{addr}/24"), "dev", "eth0"])?;
            ip(&["-n", &ns, "link", "set", "eth0", "up"])?;
            ip(&["-n", &ns, "link", "set", "lo", "up"])?;
        }
        Ok(network)
    }

    fn ns(&self, host: &str) -> &str {
        let i = HOSTS.iter().position(|(h, _)| *h == host).expect("a known host");
        &self.hosts[i]
    }
}

impl Drop for Network {
    fn drop(&mut self) {
        for ns in self.hosts.iter().chain([&self.bridge]) {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// `stride <args>` inside namespace `ns`.
fn spawn_in(ns: &str, name: &str, args: &[&str], dir: &Path) -> anyhow::Result<ChildGuard> {
    let stride = stride_bin();
    let mut all = vec!["netns", "exec", ns, stride.to_str().context("utf-8 binary path")?];
    all.extend_from_slice(args);
    ChildGuard::spawn_program(name, Path::new("ip"), &all, &dir.join(format!("{name}.log")))
}

/// A service (`replay` or `learner` args) inside `ns`, once it serves on `listen`.
fn serve_in(ns: &str, name: &str, args: &[&str], listen: &str, dir: &Path) -> anyhow::Result<ChildGuard> {
    let ready = dir.join(format!("{name}.addr"));
    let mut all = args.to_vec();
    let ready_arg = ready.to_str().context("utf-8 path")?.to_owned();
    all.extend(["--listen", listen, "--ready-file", &ready_arg]);
    let mut guard = spawn_in(ns, name, &all, dir)?;
    wait_for_file(&ready, &mut guard, Duration::from_secs(30))?;
    Ok(guard)
}

/// Files every host reads: the certificate (also the CA: self-signed, its
/// SANs the hosts' addresses) and the bearer token.
struct Credentials {
    cert: PathBuf,
    key: PathBuf,
    token: PathBuf,
}

fn credentials(dir: &Path) -> anyhow::Result<Credentials> {
    let sans: Vec<String> = HOSTS.iter().map(|(_, addr)| (*addr).to_owned()).collect();
    let rcgen::CertifiedKey { cert, signing_key } = rcgen::generate_simple_self_signed(sans)?;
    let c = Credentials { cert: dir.join("cert.pem"), key: dir.join("key.pem"), token: dir.join("token") };
    std::fs::write(&c.cert, cert.pem())?;
    std::fs::write(&c.key, signing_key.serialize_pem())?;
    std::fs::write(&c.token, "multi-host-test-token")?;
    Ok(c)
}

fn path(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

/// `stride info` of `shard_url` with the token (reads need it), run on the actors' host.
fn shard_info(network: &Network, shard_url: &str, c: &Credentials) -> anyhow::Result<String> {
    let stride = stride_bin();
    let out = Command::new("ip")
        .args(["netns", "exec", network.ns("actors"), path(&stride), "info", "--addr", shard_url, "--tls-ca"])
        .arg(&c.cert)
        .arg("--token-file")
        .arg(&c.token)
        .output()?;
    anyhow::ensure!(out.status.success(), "stride info {shard_url}: {}", String::from_utf8_lossy(&out.stderr));
    Ok(String::from_utf8(out.stdout)?)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shards_learner_and_remote_actors_on_separate_hosts() -> anyhow::Result<()> {
    if !is_root() {
        eprintln!("skipped: the multi-host test needs root to create network namespaces (CI runs as root)");
        return Ok(());
    }
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let tag = format!("{:x}", std::process::id() & 0xffff);
        // Declared first so it is dropped last, after every process in it.
        let network = Network::create(&tag)?;
        let c = credentials(dir.path())?;
        let shard_urls: Vec<String> = HOSTS[..2].iter().map(|(_, a)| format!("https://{a}:50051")).collect();
        let learner_url = format!("https://{}:50052", HOSTS[2].1);

        let mut shards = Vec::new();
        for (i, (host, addr)) in HOSTS[..2].iter().enumerate() {
            let prefix = unique_prefix(host);
            let record = dir.path().join(format!("{host}-data"));
            let args = [
                "replay",
                "--service-prefix",
                &prefix,
                "--no-shm",
                "--min-size",
                "64",
                "--record-dir",
                path(&record),
                "--tls-cert",
                path(&c.cert),
                "--tls-key",
                path(&c.key),
                "--token-file",
                path(&c.token),
            ];
            shards.push(serve_in(network.ns(host), &format!("shard{i}"), &args, &format!("{addr}:50051"), dir.path())?);
        }

        // Scripted remote actors, each routed to its shard.
        let routes = [(1u32, "0.02", 0usize), (2, "0.01", 1)];
        let mut scripted = Vec::new();
        for &(id, dt, shard) in &routes {
            let (id_arg, seed) = (id.to_string(), (20 + id).to_string());
            let args = [
                "actor",
                "--actor-id",
                &id_arg,
                "--dt",
                dt,
                "--seed",
                &seed,
                "--episodes",
                "1",
                "--replay",
                &shard_urls[shard],
                "--token-file",
                path(&c.token),
                "--tls-ca",
                path(&c.cert),
            ];
            scripted.push(spawn_in(network.ns("actors"), &format!("actor-{id}"), &args, dir.path())?);
        }
        for actor in &mut scripted {
            assert!(actor.wait(Duration::from_secs(120))?.success(), "{}", actor.log());
        }

        // The learner on its own host samples both shards.
        let learner_config = dir.path().join("learner.toml");
        let train_metrics = dir.path().join("train.jsonl");
        std::fs::write(
            &learner_config,
            format!(
                "replay = [\"{}\", \"{}\"]\nhidden = [16, 16]\nbatch_size = 64\nupdates = 1000000\n\
                 publish_every = 40\nmetrics_every = 40\nparallel_critics = false\nseed = 1\n\
                 tls_ca = \"{cert}\"\ntls_cert = \"{cert}\"\ntls_key = \"{key}\"\ntoken_file = \"{token}\"\n\
                 replay_token_file = \"{token}\"\nmetrics_path = \"{}\"\n",
                shard_urls[0],
                shard_urls[1],
                train_metrics.display(),
                cert = c.cert.display(),
                key = c.key.display(),
                token = c.token.display(),
            ),
        )?;
        let listen = format!("{}:50052", HOSTS[2].1);
        let mut learner = serve_in(
            network.ns("learner"),
            "learner",
            &["learner", "--config", path(&learner_config)],
            &listen,
            dir.path(),
        )?;

        // Learned-policy remote actors: one episode per version, published to their shards.
        let mut online = Vec::new();
        for &(id, dt, shard) in &routes {
            let id = id + 2;
            let config = dir.path().join(format!("actor-{id}.toml"));
            let episodes = dir.path().join(format!("actor-{id}.jsonl"));
            std::fs::write(
                &config,
                format!(
                    "actor_id = {id}\nseed = {id}\nepisodes = 3\nreplay = \"{}\"\ntoken_file = \"{}\"\n\
                     tls_ca = \"{}\"\nmetrics_path = \"{}\"\n[env]\ndt = {dt}\n\
                     [policy]\nkind = \"learned\"\nlearner = \"{learner_url}\"\nepisodes_per_version = 1\n",
                    shard_urls[shard],
                    c.token.display(),
                    c.cert.display(),
                    episodes.display()
                ),
            )?;
            let actor = spawn_in(
                network.ns("actors"),
                &format!("actor-{id}"),
                &["actor", "--config", path(&config)],
                dir.path(),
            )?;
            online.push((actor, episodes));
        }
        for (actor, episodes) in &mut online {
            assert!(actor.wait(Duration::from_secs(180))?.success(), "{}\nlearner:\n{}", actor.log(), learner.log());
            let versions: Vec<u64> =
                read_records::<EpisodeRecord>(episodes)?.into_iter().filter_map(|e| e.policy_version).collect();
            assert_eq!(versions.len(), 3, "{versions:?}");
            assert!(versions.windows(2).all(|w| w[0] < w[1]), "policy versions advance: {versions:?}");
        }

        // Batches came from both shards.
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let last = read_records::<TrainRecord>(&train_metrics).ok().and_then(|r| r.last().cloned());
            if let Some(last) = &last
                && last.rows_by_shard.len() == 2
                && last.rows_by_shard.iter().all(|&r| r > 0)
            {
                break;
            }
            anyhow::ensure!(Instant::now() < deadline, "rows by shard {last:?}; learner:\n{}", learner.log());
            tokio::time::sleep(Duration::from_millis(100)).await;
        }

        // Each shard holds its routed table: the scripted and the online actor's episodes.
        for (i, url) in shard_urls.iter().enumerate() {
            let shown = shard_info(&network, url, &c)?;
            eprintln!("shard {i} ({url}):\n{shown}");
            let (dt, other) = if i == 0 { ("0.02", "0.01") } else { ("0.01", "0.02") };
            let table = shown.lines().find(|l| l.starts_with("pendulum") && l.split_whitespace().nth(1) == Some(dt));
            let episodes: Option<u64> = table.and_then(|l| l.split_whitespace().nth(3)).and_then(|v| v.parse().ok());
            assert_eq!(episodes, Some(4), "shard {i}: 1 scripted + 3 online episodes at δt {dt}:\n{shown}");
            assert!(
                !shown.lines().any(|l| l.starts_with("pendulum") && l.split_whitespace().nth(1) == Some(other)),
                "shard {i} holds only its routed δt:\n{shown}"
            );
        }

        learner.stop_cleanly()?;
        for shard in &mut shards {
            shard.stop_cleanly()?;
        }
        drop(network);
        Ok(())
    })
    .await
}
