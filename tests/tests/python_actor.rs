//! Python actors (`actor/python`, `stride_actor`) against the real replay
//! process: Meta-World door-open, FrankaKitchen and Gymnasium's `Pendulum-v1`
//! over iceoryx2
//! and over gRPC `Insert`, recorded to MCAP and read back with `mcap` + `prost`
//! only; every actor's chunks counted by sequence (none lost, none twice); δt
//! tags compared with the simulator's own timestep; recorded door-open steps
//! re-simulated in a fresh `metaworld` env; bad input from Python refused with
//! its reason and nothing of it stored; the numpy forward pass and the ONNX
//! export (under onnxruntime) compared with `Act`.
//!
//! The Python side runs in the project's venv (`actor/python/setup_venv.sh`,
//! created on first use; `STRIDE_PYTHON` overrides).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use anyhow::{Context, ensure};
use prost::Message as _;
use stride_proto::pb::{self, Chunk};
use stride_tests::{
    ASYNC_TEST_TIMEOUT, ChildGuard, connect_replay, recorded_steps, services_with_prefix, start_service, unique_prefix,
    within,
};

fn python() -> PathBuf {
    stride_actor::python::interpreter().expect("the Python actors' venv (actor/python/setup_venv.sh)")
}

/// Runs a Python script of `actor/python` to completion; its stdout.
fn run_python(args: &[&str]) -> anyhow::Result<String> {
    let out = Command::new(python()).args(args).current_dir(stride_actor::python::package_dir()).output()?;
    ensure!(
        out.status.success(),
        "python {args:?} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(String::from_utf8(out.stdout)?)
}

/// Every chunk of every MCAP segment in `dir`, in file order.
fn recorded_chunks(dir: &Path) -> anyhow::Result<Vec<Chunk>> {
    let mut files: Vec<_> = std::fs::read_dir(dir)?.filter_map(|e| e.ok().map(|e| e.path())).collect();
    files.sort();
    let mut chunks = Vec::new();
    for file in files.iter().filter(|f| f.extension().is_some_and(|e| e == "mcap")) {
        let bytes = std::fs::read(file)?;
        for message in mcap::MessageStream::new(&bytes)? {
            chunks.push(Chunk::decode(message?.data.as_ref())?);
        }
    }
    Ok(chunks)
}

/// A Python actor process.
struct PyActor {
    id: u32,
    env: &'static str,
    frame_skip: u32,
    episodes: u32,
    seconds: f64,
    policy: &'static str,
    /// `--service-prefix P` (iceoryx2) or `--replay ADDR` (Insert), and any
    /// further flags (TLS, token).
    target: Vec<String>,
}

impl PyActor {
    fn spawn(&self, dir: &Path) -> anyhow::Result<ChildGuard> {
        let args = [
            "-m".to_string(),
            "stride_actor".into(),
            "--actor-id".into(),
            self.id.to_string(),
            "--env".into(),
            self.env.into(),
            "--frame-skip".into(),
            self.frame_skip.to_string(),
            "--seed".into(),
            (1000 + self.id).to_string(),
            "--episodes".into(),
            self.episodes.to_string(),
            "--episode-seconds".into(),
            self.seconds.to_string(),
            "--policy".into(),
            self.policy.into(),
            "--noise-std".into(),
            "0.1".into(),
            "--episodes-out".into(),
            dir.join(format!("actor-{}.jsonl", self.id)).to_str().context("utf-8 path")?.into(),
        ];
        let args: Vec<&str> = args.iter().chain(&self.target).map(String::as_str).collect();
        ChildGuard::spawn_program(
            &format!("python actor {}", self.id),
            &python(),
            &args,
            &dir.join(format!("actor-{}.log", self.id)),
        )
    }
}

#[test]
fn episode_steps_hold_at_every_frame_skip_and_a_fixed_task_freezes_the_door() {
    let out = run_python(&["tests/episode_length_and_task.py"]).expect("episode length and task variant");
    assert_eq!(out.trim(), "ok");
}

#[test]
fn generated_grpc_stubs_match_the_protos() {
    run_python(&["generate_stubs.py", "--check"]).expect("committed stubs are current");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_actors_over_iceoryx2_and_insert_lose_nothing_and_tag_the_simulators_dt() {
    // The venv and the extension first (minutes on a fresh clone), outside the test's deadlines.
    python();
    within(ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let data = dir.path().join("data");
        let prefix = unique_prefix("python-actors");
        let (mut replay, addr) =
            start_service("replay", dir.path(), &["replay", "--service-prefix", &prefix, "--record-dir", data.to_str().unwrap()])?;
        let shm = vec!["--service-prefix".to_string(), prefix.clone()];
        let grpc = vec!["--replay".to_string(), format!("http://{addr}")];
        let actors = [
            PyActor { id: 1, env: "door-open", frame_skip: 5, episodes: 3, seconds: 1.0, policy: "scripted", target: shm.clone() },
            PyActor { id: 2, env: "door-open", frame_skip: 10, episodes: 3, seconds: 1.0, policy: "scripted", target: grpc.clone() },
            PyActor { id: 3, env: "Pendulum-v1", frame_skip: 2, episodes: 2, seconds: 5.0, policy: "random", target: shm.clone() },
            PyActor { id: 4, env: "Pendulum-v1", frame_skip: 1, episodes: 2, seconds: 5.0, policy: "random", target: grpc.clone() },
            // FrankaKitchen at the paper's frame skips: the script's first sub-task, the
            // microwave, is done after about 4.5 s.
            PyActor { id: 5, env: "kitchen", frame_skip: 30, episodes: 1, seconds: 6.0, policy: "scripted", target: shm.clone() },
            PyActor { id: 6, env: "kitchen", frame_skip: 40, episodes: 1, seconds: 6.0, policy: "scripted", target: grpc },
        ];
        let mut running: Vec<ChildGuard> = actors.iter().map(|a| a.spawn(dir.path())).collect::<anyhow::Result<_>>()?;
        for (actor, guard) in actors.iter().zip(&mut running) {
            let status = guard.wait(Duration::from_secs(240))?;
            ensure!(status.success(), "actor {} exited {status}:\n{}", actor.id, guard.log());
        }
        let mut client = connect_replay(&addr).await?;
        let info = client.info(pb::InfoRequest {}).await?.into_inner();
        ensure!(info.duplicate_chunks == 0 && info.rejected.is_empty(), "clean ingest: {info:?}");
        let status = replay.terminate(Duration::from_secs(20))?;
        ensure!(status.success(), "replay exit {status}");
        ensure!(services_with_prefix(&prefix).is_empty(), "iceoryx2 services of the test are gone");

        let chunks = recorded_chunks(&data)?;
        let mut by_actor: BTreeMap<u32, Vec<&Chunk>> = BTreeMap::new();
        for chunk in &chunks {
            by_actor.entry(chunk.actor_id).or_default().push(chunk);
        }
        for actor in &actors {
            let got = by_actor.get(&actor.id).with_context(|| format!("actor {} recorded", actor.id))?;
            let mut sequences: Vec<u64> = got.iter().map(|c| c.sequence).collect();
            sequences.sort_unstable();
            let expected: Vec<u64> = (0..sequences.len() as u64).collect();
            ensure!(sequences == expected, "actor {}: every sequence once, none missing: {sequences:?}", actor.id);
            // δt from the simulator itself (MuJoCo's model.opt.timestep, Gym's dt), not from stride_actor.
            let sim_dt: f64 = run_python(&["tests/sim_dt.py", actor.env, &actor.frame_skip.to_string()])?.trim().parse()?;
            ensure!(got.iter().all(|c| c.dt == sim_dt), "actor {}: δt {} vs simulator {sim_dt}", actor.id, got[0].dt);
            // The Rust actors' rule, which the Python actors must share.
            let steps = stride_actor::TimeLimit::new(stride_actor::EpisodeLength::Seconds(actor.seconds), sim_dt)?.max_steps();
            let ends: Vec<&&Chunk> = got.iter().filter(|c| c.truncated).collect();
            ensure!(ends.len() == actor.episodes as usize, "actor {}: {} episodes ended", actor.id, ends.len());
            let per_episode: HashMap<u64, u64> = got.iter().fold(HashMap::new(), |mut m, c| {
                *m.entry(c.episode_id).or_default() += u64::from(c.step_count);
                m
            });
            ensure!(per_episode.values().all(|&s| s == steps), "actor {}: {steps} steps per episode: {per_episode:?}", actor.id);
            let lines = std::fs::read_to_string(dir.path().join(format!("actor-{}.jsonl", actor.id)))?;
            let episodes: Vec<stride_proto::metric_lines::EpisodeRecord> =
                lines.lines().filter_map(|l| stride_proto::metric_lines::parse_line(l).transpose()).collect::<Result<_, _>>()?;
            ensure!(episodes.len() == actor.episodes as usize && episodes.iter().all(|e| e.steps == steps && e.dt == sim_dt));
            if actor.env != "Pendulum-v1" {
                ensure!(episodes.iter().all(|e| e.max_success.is_some() && e.success.is_some()), "success in the lines");
            }
            if actor.env == "kitchen" {
                ensure!(episodes.iter().all(|e| e.max_success == Some(1.0)), "the script opens the microwave");
            }
        }

        // The door-open steps recorded equal a fresh simulation of the same seed and
        // actions: actor 1 came over iceoryx2, actor 2 over Insert.
        for (actor, frame_skip) in [(1u32, 5u32), (2, 10)] {
            let episodes: Vec<serde_json::Value> = (0..3u64)
                .map(|episode| {
                    let mut parts: Vec<&&Chunk> = by_actor[&actor].iter().filter(|c| c.episode_id == episode).collect();
                    parts.sort_by_key(|c| c.first_step);
                    let rows = |v: &[f32], w: u32| v.chunks(w as usize).map(<[f32]>::to_vec).collect::<Vec<_>>();
                    let obs: Vec<Vec<f32>> = parts.iter().flat_map(|c| rows(&c.obs, c.obs_dim)).collect();
                    let act: Vec<Vec<f32>> = parts.iter().flat_map(|c| rows(&c.act, c.act_dim)).collect();
                    let reward: Vec<f32> = parts.iter().flat_map(|c| c.reward.clone()).collect();
                    let final_obs = parts.last().map(|c| c.final_obs.clone()).unwrap_or_default();
                    serde_json::json!({"episode": episode, "obs": obs, "act": act, "reward": reward, "final_obs": final_obs})
                })
                .collect();
            let spec = serde_json::json!({
                "seed": 1000 + actor, "frame_skip": frame_skip, "episode_seconds": 1.0, "episodes": episodes
            });
            let spec_path = dir.path().join(format!("door-open-replay-{actor}.json"));
            std::fs::write(&spec_path, spec.to_string())?;
            let report = run_python(&["tests/replay_door_open.py", spec_path.to_str().context("utf-8")?])?;
            let report: serde_json::Value = serde_json::from_str(report.trim())?;
            ensure!(
                report["max_obs_diff"] == 0.0 && report["max_reward_diff"] == 0.0,
                "actor {actor}: bit-identical re-simulation: {report}"
            );
        }
        Ok(())
    })
    .await
    .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_chunks_from_python_are_refused_with_their_reason_and_not_stored() {
    within(ASYNC_TEST_TIMEOUT, async {
        for over in ["iceoryx2", "insert"] {
            let dir = tempfile::tempdir()?;
            let data = dir.path().join("data");
            let prefix = unique_prefix("python-bad-input");
            let (mut replay, addr) = start_service(
                "replay",
                dir.path(),
                &["replay", "--service-prefix", &prefix, "--record-dir", data.to_str().unwrap()],
            )?;
            let target = if over == "iceoryx2" {
                ["--service-prefix".to_string(), prefix.clone()]
            } else {
                ["--replay".to_string(), format!("http://{addr}")]
            };
            run_python(&["tests/send_bad_chunks.py", &target[0], &target[1]])?;
            let mut client = connect_replay(&addr).await?;
            let info = client.info(pb::InfoRequest {}).await?.into_inner();
            let reasons: BTreeMap<String, u64> = info.rejected.iter().map(|r| (r.reason.clone(), r.count)).collect();
            ensure!(reasons.get("obs:non_finite") == Some(&1), "{over}: NaN observation refused by name: {reasons:?}");
            ensure!(reasons.values().sum::<u64>() == 2, "{over}: the wrong-width action refused too: {reasons:?}");
            ensure!(info.accepted_chunks == 2, "{over}: the two good chunks around them stored: {info:?}");
            replay.terminate(Duration::from_secs(20))?;
            let stored = recorded_chunks(&data)?;
            ensure!(stored.len() == 2 && stored.iter().all(|c| c.obs.iter().all(|v| v.is_finite()) && c.act_dim == 1));
            ensure!(replay.log().contains("obs"), "{over}: the replay logs the refusal");
        }
        Ok(())
    })
    .await
    .unwrap();
}

/// A Python actor's learned actions (the Rust forward pass through
/// `stride_actor._native.LearnedPolicy`: obs, δt and the file crossing the
/// binding) and the ONNX export (a graph Python builds from the weights) both
/// equal the learner's `Act` on the same observations.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_python_binding_and_the_onnx_export_equal_act() {
    use rand::SeedableRng;
    use std::sync::Arc;
    use stride_learner::policy_service::{PolicyGrpc, PolicyHub};
    use stride_policy::linear::Init;
    use stride_policy::mlp::Mlp;
    use stride_policy::tanh_gaussian::TanhGaussianHead;
    use stride_policy::weights::{DtFeature, PolicyWeights};
    use stride_proto::pb::policy_service_client::PolicyServiceClient;
    use stride_proto::pb::policy_service_server::PolicyServiceServer;

    within(ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        // Door-open's shapes (obs 39, act 4), without and with δt conditioning.
        for (dt_values, dt) in [(None, 0.0125), (Some(vec![0.0025, 0.005, 0.0125, 0.025]), 0.005)] {
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(7);
            let inputs = 39 + usize::from(dt_values.is_some());
            let mut net = Mlp::new(&[inputs, 64, 64, 8], Init::LecunNormal, Init::LecunNormal, &mut rng);
            // Biases away from zero so every ReLU matters.
            for layer in &mut net.layers {
                layer.b.iter_mut().enumerate().for_each(|(i, b)| *b = 0.05 * ((i % 7) as f32 - 3.0));
            }
            let weights = PolicyWeights {
                net,
                head: TanhGaussianHead::new(4),
                obs_dim: 39,
                dt: dt_values.as_deref().map(DtFeature::new),
                action_scale: 1.0,
                version: 3,
                step: 1200,
            };
            let path = dir.path().join("policy.safetensors");
            std::fs::write(&path, weights.to_safetensors()?)?;
            let hub = Arc::new(PolicyHub::default());
            hub.publish(weights)?;
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
            let addr = listener.local_addr()?;
            // The learner's weight RPCs need the token (as a deployed learner's do).
            let token_path = dir.path().join("token");
            std::fs::write(&token_path, "a-token-for-the-export-test")?;
            let token = stride_service::auth::BearerToken::from_file(&token_path)?;
            let server = tokio::spawn(
                stride_proto::tonic::transport::Server::builder()
                    .add_service(PolicyServiceServer::new(PolicyGrpc::with_token(hub, Some(token.clone()))))
                    .serve_with_incoming(stride_proto::tonic::transport::server::TcpIncoming::from(listener)),
            );
            let mut client = PolicyServiceClient::connect(format!("http://{addr}")).await?;
            let obs: Vec<f32> = (0..5 * 39).map(|i| ((i as f32) * 0.37).sin()).collect();
            let mut request = stride_proto::tonic::Request::new(pb::ActRequest {
                obs: obs.clone(),
                dt,
                deterministic: true,
                seed: None,
            });
            token.attach(&mut request);
            let act = client.act(request).await?.into_inner();
            // The export of the learner's latest version (GetPolicy, with the token) is
            // the export of its file; without the token there is none.
            let (from_file, from_learner) = (dir.path().join("file.onnx"), dir.path().join("learner.onnx"));
            let utf8 = |p: &Path| p.to_str().context("utf-8 path").map(str::to_owned);
            let learner_url = format!("http://{addr}");
            let (policy_arg, from_file_arg, from_learner_arg, token_arg) =
                (utf8(&path)?, utf8(&from_file)?, utf8(&from_learner)?, utf8(&token_path)?);
            let export = |args: Vec<String>| {
                let python = python();
                async move {
                    tokio::task::spawn_blocking(move || {
                        let args: Vec<&str> = args.iter().map(String::as_str).collect();
                        let out = Command::new(python)
                            .args(["-m", "stride_actor.onnx_export"])
                            .args(&args)
                            .current_dir(stride_actor::python::package_dir())
                            .output()?;
                        anyhow::Ok(out)
                    })
                    .await?
                }
            };
            let file_export = export(vec![policy_arg, from_file_arg]).await?;
            ensure!(file_export.status.success(), "{}", String::from_utf8_lossy(&file_export.stderr));
            let learner_export = export(vec![
                from_learner_arg.clone(),
                "--learner".into(),
                learner_url.clone(),
                "--token-file".into(),
                token_arg,
            ])
            .await?;
            ensure!(learner_export.status.success(), "{}", String::from_utf8_lossy(&learner_export.stderr));
            ensure!(std::fs::read(&from_file)? == std::fs::read(&from_learner)?, "the two exports differ");
            let refused = export(vec![from_learner_arg, "--learner".into(), learner_url]).await?;
            ensure!(!refused.status.success(), "an export without the token must fail");
            ensure!(String::from_utf8_lossy(&refused.stderr).contains("UNAUTHENTICATED"));
            server.abort();
            let rows: Vec<Vec<f32>> = obs.chunks(39).map(<[f32]>::to_vec).collect();
            let spec = dir.path().join("obs.json");
            std::fs::write(&spec, serde_json::json!({"obs": rows, "dt": dt}).to_string())?;
            // The numpy forward pass, and the ONNX export under onnxruntime.
            for script in ["tests/policy_actions.py", "tests/onnx_actions.py"] {
                let out = run_python(&[script, path.to_str().context("utf-8")?, spec.to_str().context("utf-8")?])?;
                let theirs: serde_json::Value = serde_json::from_str(out.trim())?;
                let theirs: Vec<f32> = theirs["action"]
                    .as_array()
                    .context("action rows")?
                    .iter()
                    .flat_map(|r| r.as_array().cloned().unwrap_or_default())
                    .map(|v| v.as_f64().unwrap_or(f64::NAN) as f32)
                    .collect();
                ensure!(
                    theirs.len() == act.action.len(),
                    "{script}: {} actions vs {} from Act",
                    theirs.len(),
                    act.action.len()
                );
                let worst = theirs.iter().zip(&act.action).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
                ensure!(worst <= 1e-5, "{script} and Act differ by {worst} (δt-conditioned: {})", dt_values.is_some());
            }
        }
        Ok(())
    })
    .await
    .unwrap();
}

/// Door-open actors at frame skips 5 and 10 for a spec or run config: 1-s
/// episodes, `episodes` each, noisy scripted behaviour.
fn door_open_actors(table: &str, episodes: u32) -> String {
    [(0u32, 5u32), (1, 10)]
        .iter()
        .map(|(id, fs)| {
            format!(
                "[[{table}]]\nactor_id = {id}\nseed = {}\nepisodes = {episodes}\nenv = {{ episode_seconds = 1.0 }}\n\
                 python = {{ gym_id = \"door-open\", frame_skip = {fs}, noise_std = 1.0, epsilon = 0.2 }}\n\n",
                30 + id
            )
        })
        .collect()
}

#[test]
fn stride_run_takes_python_actors_from_its_config() -> anyhow::Result<()> {
    // The venv and the extension first (minutes on a fresh clone), outside the test's deadlines.
    python();
    let tmp = tempfile::tempdir()?;
    let run_dir = tmp.path().join("run");
    let config = format!(
        "run_dir = \"{}\"\n[replay]\nlisten = \"127.0.0.1:0\"\nmin_size = 64\n[replay.record]\ndir = \"data\"\n\n{}\
         [learner]\nhidden = [16, 16]\nbatch_size = 64\nupdates = 200\npublish_every = 100\nmetrics_every = 100\n\
         dt_conditioning = false\naction_scale = 1.0\n[learner.sampler]\nmode = \"adaptive\"\n[evaluation]\nepisodes = 2\n",
        run_dir.display(),
        door_open_actors("actors", 2)
    );
    let path = tmp.path().join("door-open.toml");
    std::fs::write(&path, config)?;
    let mut run = ChildGuard::spawn("run", &["run", path.to_str().unwrap()], &tmp.path().join("run.log"))?;
    let status = run.wait(Duration::from_secs(300))?;
    ensure!(status.success(), "{}", run.log());
    let result = stride_deploy::run_result::RunResult::read(&run_dir)?;
    let dts: Vec<f64> = result.per_dt.iter().map(|r| r.dt).collect();
    ensure!(dts == [0.0125, 0.025], "δt from MuJoCo (0.0025 s × frame skip 5, 10): {dts:?}");
    for row in &result.per_dt {
        for (what, m) in [("behaviour", &row.behaviour), ("random", &row.random), ("learned", &row.learned)] {
            let ok = m.max_success.is_some_and(|s| (0.0..=1.0).contains(&s)) && m.episodes >= 2;
            ensure!(ok, "δt {}: {what} scored by max success: {m:?}", row.dt);
        }
    }
    ensure!(run.log().contains("episodes that succeeded at some step"), "the table reports success");
    // A Python actor's config as written holds only what applies to it.
    let written = std::fs::read_to_string(run_dir.join("actor-0.toml"))?;
    ensure!(!written.contains("pendulum") && !written.contains("[env.reward]"), "{written}");
    ensure!(written.contains("gym_id = \"door-open\""), "{written}");
    // The recording alone, copied away from the run: its provenance, and every
    // episode re-simulated in fresh envs (each with its own door position).
    let shared = tmp.path().join("shared");
    std::fs::create_dir(&shared)?;
    let recorded = stride_replay::dataset::expand_patterns(&[format!("{}/data/**/*.mcap", run_dir.display())])?;
    for (i, path) in recorded.iter().enumerate() {
        std::fs::copy(path, shared.join(format!("{i}.mcap")))?;
    }
    std::fs::remove_dir_all(&run_dir)?;
    let pattern = format!("{}/*.mcap", shared.display());
    let stride_out = |args: &[&str]| -> anyhow::Result<(bool, String)> {
        let out = std::process::Command::new(stride_tests::stride_bin()).args(args).output()?;
        Ok((
            out.status.success(),
            format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)),
        ))
    };
    let (ok, inspect) = stride_out(&["inspect", &pattern])?;
    ensure!(ok && inspect.contains("provenance: 2 actor process(es), 0 episode(s) without a record"), "{inspect}");
    for wanted in [
        "gymnasium `door-open-v3`",
        "frame skip 5, simulator timestep 0.0025 s",
        "metaworld 3.1.1",
        "mujoco 3.3.0",
        "\"mt1_seed\":30",
    ] {
        ensure!(inspect.contains(wanted), "`{wanted}` in {inspect}");
    }
    let (ok, checked) = stride_out(&["resimulate", &pattern])?;
    ensure!(ok, "{checked}");
    ensure!(checked.contains("re-simulated 4 episode(s): 4 bit for bit"), "{checked}");
    // And shared as Minari datasets, one per frame skip.
    let minari = tmp.path().join("minari");
    let (ok, exported) =
        stride_out(&["export", "--minari", "door", "--minari-dir", minari.to_str().unwrap(), &pattern])?;
    ensure!(ok, "{exported}");
    for id in ["door/door-open-dt12500us-v0", "door/door-open-dt25000us-v0"] {
        ensure!(exported.contains(id) && minari.join(id).join("data/metadata.json").exists(), "{id}: {exported}");
    }
    Ok(())
}

#[test]
fn a_tiny_door_open_experiment_is_scored_by_max_success() -> anyhow::Result<()> {
    // The venv and the extension first (minutes on a fresh clone), outside the test's deadlines.
    python();
    let tmp = tempfile::tempdir()?;
    let exp = tmp.path().join("exp");
    let spec = format!(
        "dir = \"{}\"\nmethods = [\"naive\", \"adaptive\"]\nseeds = 1\nupdates = 200\neval_every = 100\n\
         eval_episodes = 2\nslots = 2\nreference_episodes = 2\n\n[replay]\nlisten = \"127.0.0.1:0\"\nmin_size = 64\n\n\
         [learner]\nhidden = [16, 16]\nbatch_size = 64\nmetrics_every = 100\ndt_conditioning = false\naction_scale = 1.0\n\n{}",
        exp.display(),
        door_open_actors("dataset.actors", 2)
    );
    let path = tmp.path().join("door.toml");
    std::fs::write(&path, spec)?;
    let mut run =
        ChildGuard::spawn("experiment", &["experiment", path.to_str().unwrap()], &tmp.path().join("exp.log"))?;
    let status = run.wait(Duration::from_secs(400))?;
    ensure!(status.success(), "{}", run.log());
    let reference: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(exp.join("reference.json"))?)?;
    ensure!(reference["score"] == "max_success", "{reference}");
    let results = stride_analysis::analyse_experiment(&exp)?;
    ensure!(
        results.score == stride_proto::experiment_records::TaskScore::MaxSuccess,
        "door-open is scored by max success"
    );
    for method in ["naive", "adaptive"] {
        let m = results.method(method).with_context(|| format!("{method} missing"))?;
        let dts: Vec<f64> = m.per_dt.iter().map(|c| c.dt.seconds()).collect();
        ensure!(dts == [0.025, 0.0125], "{method}: both frame skips scored: {dts:?}");
        for cell in &m.per_dt {
            ensure!((0.0..=100.0).contains(&cell.summary.mean), "{method} {:?}: {:?}", cell.dt, cell.summary);
        }
    }
    let scripted = results.references.iter().find(|r| r.policy == "scripted").context("scripted reference")?;
    // In 1-s episodes the noise-free script opens the door at frame skip 5; at 10
    // the hand moves half as far per second and is not there yet.
    let at = |dt: f64| scripted.per_dt.iter().find(|(d, _)| d.seconds() == dt).map(|(_, s)| s.mean);
    ensure!(at(0.0125) == Some(100.0) && at(0.025).is_some_and(|m| (0.0..=100.0).contains(&m)), "{scripted:?}");
    let md = std::fs::read_to_string(exp.join("results.md"))?;
    ensure!(md.contains("max success"), "results.md says what the score is");
    for figure in ["eval_average.png", "eval_per_dt.png", "q_per_dt.png"] {
        ensure!(exp.join("figures").join(figure).exists(), "{figure}");
    }
    ensure!(!exp.join("runs").join("adaptive-s0").join("q-grid.jsonl").exists(), "no pendulum Q grid for door-open");
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_9_of_the_replay_loses_and_duplicates_no_python_actor_step() {
    // The venv and the extension first (minutes on a fresh clone), outside the test's deadlines.
    python();
    use stride_tests::start_service_on;
    within(ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let prefix = unique_prefix("python-crash");
        let record = dir.path().join("data");
        let record_arg = record.to_str().context("utf-8")?.to_owned();
        let replay_args = ["replay", "--service-prefix", &prefix, "--record-dir", &record_arg, "--resume", "--min-size", "1"];
        // The same port after every restart, as a remote actor's address stays the same.
        let listen = format!("127.0.0.1:{}", std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port());
        let (mut replay, mut addr) = start_service_on("replay-0", dir.path(), &replay_args, &listen)?;
        // Real-time door-open actors (one step per 25 ms), 8 steps per chunk: one
        // over iceoryx2, one over Insert.
        let (episodes, seconds) = (2u64, 3.0);
        let mut actors = Vec::new();
        for (id, target) in [(1u32, format!("service_prefix = \"{prefix}\"")), (2, format!("replay = \"http://{listen}\""))] {
            let config = format!(
                "actor_id = {id}\nseed = {}\nepisodes = {episodes}\nrealtime = true\nchunk_steps = 8\n{target}\n\
                 env = {{ episode_seconds = {seconds} }}\npython = {{ gym_id = \"door-open\", frame_skip = 10, noise_std = 0.5 }}\n",
                60 + id
            );
            let path = dir.path().join(format!("actor-{id}.toml"));
            std::fs::write(&path, config)?;
            let log = dir.path().join(format!("actor-{id}.log"));
            actors.push(ChildGuard::spawn(&format!("actor-{id}"), &["actor", "--config", path.to_str().context("utf-8")?], &log)?);
        }
        for crash in 1..=2 {
            let deadline = std::time::Instant::now() + Duration::from_secs(60);
            loop {
                let mut client = connect_replay(&addr).await;
                let taken = match &mut client {
                    Ok(c) => c.info(pb::InfoRequest {}).await.map_or(0, |i| {
                        let i = i.into_inner();
                        i.accepted_chunks - i.resumed_chunks
                    }),
                    Err(_) => 0,
                };
                if taken >= 8 {
                    break;
                }
                ensure!(std::time::Instant::now() < deadline, "no chunks before crash {crash}:\n{}", replay.log());
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            Command::new("kill").arg("-KILL").arg(replay.pid().context("running")?.to_string()).status()?;
            ensure!(!replay.wait(Duration::from_secs(10))?.success());
            let (next, next_addr) = start_service_on(&format!("replay-{crash}"), dir.path(), &replay_args, &listen)?;
            (replay, addr) = (next, next_addr);
        }
        for actor in &mut actors {
            let status = actor.wait(Duration::from_secs(120))?;
            ensure!(status.success(), "a Python actor lost chunks:\n{}", actor.log());
        }
        let mut client = connect_replay(&addr).await?;
        let info = client.info(pb::InfoRequest {}).await?.into_inner();
        ensure!(info.replay_restarts == 2, "{info:?}");
        // Whole episodes in the tables: no chunk reached a restarted replay before an older one.
        for a in &info.actors {
            ensure!(a.sequence_gaps == 0, "actor {}: chunks arrived out of order: {info:?}", a.actor_id);
        }
        let stored: u64 = info.tables.iter().map(|t| t.episodes).sum();
        ensure!(stored == 2 * episodes, "{stored} episodes stored: {info:?}");
        drop(client);
        replay.stop_cleanly()?;
        let steps = recorded_steps(&record)?;
        let twice: Vec<_> = steps.iter().filter(|&(_, &n)| n > 1).map(|(k, _)| k).collect();
        ensure!(twice.is_empty(), "recorded more than once: {twice:?}");
        let per_episode = stride_actor::TimeLimit::new(stride_actor::EpisodeLength::Seconds(seconds), 0.025)?.max_steps();
        for id in [1u32, 2] {
            let have = steps.keys().filter(|k| k.0 == id).count() as u64;
            ensure!(have == episodes * per_episode, "actor {id}: {have} of {} steps recorded", episodes * per_episode);
        }
        Ok(())
    })
    .await
    .unwrap();
}

/// A Python actor publishes to a TLS-only replay that requires a token
/// (`https://` address, `--tls-ca`, `--token-file`), as a remote actor would;
/// with a CA that did not sign the replay's certificate, or a wrong token, it
/// gets nowhere and exits at once with an error naming the refusal (S11).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_actor_publishes_over_tls_with_a_token() {
    within(ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let write_cert = |name: &str| -> anyhow::Result<(PathBuf, PathBuf)> {
            let rcgen::CertifiedKey { cert, signing_key } =
                rcgen::generate_simple_self_signed(vec!["localhost".to_owned(), "127.0.0.1".to_owned()])?;
            let (cert_path, key_path) =
                (dir.path().join(format!("{name}.pem")), dir.path().join(format!("{name}.key")));
            std::fs::write(&cert_path, cert.pem())?;
            std::fs::write(&key_path, signing_key.serialize_pem())?;
            Ok((cert_path, key_path))
        };
        let (cert, key) = write_cert("replay")?;
        let (other_ca, _) = write_cert("other")?;
        let token = dir.path().join("token");
        std::fs::write(&token, "a-token-for-the-python-tls-test")?;
        let path = |p: &Path| p.to_str().context("utf-8 path").map(str::to_owned);
        let prefix = unique_prefix("python-tls");
        let (cert_arg, key_arg, token_arg) = (path(&cert)?, path(&key)?, path(&token)?);
        let (mut replay, addr) = start_service(
            "replay",
            dir.path(),
            &[
                "replay",
                "--service-prefix",
                &prefix,
                "--no-shm",
                "--tls-cert",
                &cert_arg,
                "--tls-key",
                &key_arg,
                "--token-file",
                &token_arg,
            ],
        )?;
        let url = format!("https://{addr}");
        let actor = |id: u32, ca: &Path, token: &str| -> anyhow::Result<PyActor> {
            Ok(PyActor {
                id,
                env: "Pendulum-v1",
                frame_skip: 1,
                episodes: 2,
                seconds: 1.0,
                policy: "random",
                target: vec![
                    "--replay".into(),
                    url.clone(),
                    "--tls-ca".into(),
                    path(ca)?,
                    "--token-file".into(),
                    token.to_owned(),
                    "--confirm-timeout".into(),
                    "3".into(),
                ],
            })
        };
        let mut good = actor(7, &cert, &token_arg)?.spawn(dir.path())?;
        ensure!(good.wait(Duration::from_secs(120))?.success(), "{}", good.log());
        // S11: a wrong token is final too, named by the replay's status.
        let wrong_token = dir.path().join("wrong-token");
        std::fs::write(&wrong_token, "a-token-that-is-not-the-replays")?;
        let mut unauthorised = actor(9, &cert, &path(&wrong_token)?)?.spawn(dir.path())?;
        ensure!(!unauthorised.wait(Duration::from_secs(120))?.success(), "a wrong token must fail");
        ensure!(unauthorised.log().contains("refused the chunks: insert: Unauthenticated"), "{}", unauthorised.log());
        let mut wrong = actor(8, &other_ca, &token_arg)?.spawn(dir.path())?;
        let status = wrong.wait(Duration::from_secs(120))?;
        ensure!(!status.success(), "a wrong CA must fail:\n{}", wrong.log());
        // S11: final, named, and not the confirm timeout's "confirmed none".
        ensure!(wrong.log().contains("refused the chunks: TLS: invalid peer certificate"), "{}", wrong.log());

        let channel = stride_service::auth::client_endpoint(&url, Some(&cert))?.connect().await?;
        // Reads need the token too.
        let interceptor =
            stride_service::auth::TokenInterceptor::new(Some(stride_service::auth::BearerToken::from_file(&token)?));
        let mut client = pb::replay_service_client::ReplayServiceClient::with_interceptor(channel, interceptor);
        let info = client.info(pb::InfoRequest {}).await?.into_inner();
        let actors: Vec<u32> = info.actors.iter().map(|a| a.actor_id).collect();
        ensure!(actors == [7], "only the actor with the right CA got through: {info:?}");
        let complete: u64 = info.tables.iter().map(|t| t.complete_episodes).sum();
        ensure!(complete == 2, "{info:?}");
        drop(client);
        replay.stop_cleanly()?;
        Ok(())
    })
    .await
    .unwrap();
}

/// A replay killed with `kill -9` mid-episode and restarted 0.8 s later (after
/// the new replay's own dead-node clean-up, before the actor's silence timer):
/// the restarted replay must get the Python actor's unconfirmed backlog before
/// any newer chunk, so its tables hold whole episodes. (With a publisher that
/// sent the next chunk first, three of four such runs split an episode into
/// pieces and lost a transition per piece.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_replay_gets_a_python_actors_backlog_before_newer_chunks() {
    // The venv and the extension first (minutes on a fresh clone), outside the test's deadlines.
    python();
    use stride_tests::start_service_on;
    within(ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let prefix = unique_prefix("python-order");
        let record = dir.path().join("data");
        let record_arg = record.to_str().context("utf-8")?.to_owned();
        let replay_args = ["replay", "--service-prefix", &prefix, "--record-dir", &record_arg, "--min-size", "1"];
        let listen = format!("127.0.0.1:{}", std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port());
        let (mut replay, addr) = start_service_on("replay-0", dir.path(), &replay_args, &listen)?;
        // Pendulum-v1 (δt 0.05 s) in real time, 8 steps per chunk: a chunk every 0.4 s.
        let config = format!(
            "actor_id = 7\nseed = 0\nservice_prefix = \"{prefix}\"\nrealtime = true\nchunk_steps = 8\nepisodes = 3\n\
             env = {{ episode_seconds = 5.0 }}\npython = {{ gym_id = \"Pendulum-v1\", frame_skip = 1 }}\n\
             [policy]\nkind = \"random\"\n"
        );
        let path = dir.path().join("actor.toml");
        std::fs::write(&path, config)?;
        let mut actor = ChildGuard::spawn(
            "actor",
            &["actor", "--config", path.to_str().context("utf-8")?],
            &dir.path().join("actor.log"),
        )?;
        let deadline = std::time::Instant::now() + Duration::from_secs(60);
        loop {
            let taken = match connect_replay(&addr).await {
                Ok(mut c) => c.info(pb::InfoRequest {}).await.map_or(0, |i| i.into_inner().accepted_chunks),
                Err(_) => 0,
            };
            if taken >= 5 {
                break;
            }
            ensure!(std::time::Instant::now() < deadline, "no chunks:\n{}", replay.log());
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        replay.kill9()?;
        tokio::time::sleep(Duration::from_millis(800)).await;
        let resume: Vec<&str> = replay_args.iter().copied().chain(["--resume"]).collect();
        let (mut replay, addr) = start_service_on("replay-1", dir.path(), &resume, &listen)?;
        ensure!(actor.wait(Duration::from_secs(120))?.success(), "{}", actor.log());
        let mut client = connect_replay(&addr).await?;
        let info = client.info(pb::InfoRequest {}).await?.into_inner();
        let gaps: u64 = info.actors.iter().map(|a| a.sequence_gaps).sum();
        let (episodes, transitions): (u64, u64) =
            info.tables.iter().fold((0, 0), |(e, t), table| (e + table.episodes, t + table.transitions));
        ensure!((episodes, transitions, gaps) == (3, 300, 0), "episodes, transitions, gaps: {info:?}");
        drop(client);
        replay.stop_cleanly()?;
        Ok(())
    })
    .await
    .unwrap();
}

/// SIGTERM reaches a Python actor that is still waiting for the learner's first
/// policy version (here a learner nobody serves): it stops cleanly instead of
/// waiting out its 60 s.
#[test]
fn sigterm_stops_a_python_actor_waiting_for_its_first_policy() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let learner = format!("http://127.0.0.1:{port}");
    let args = [
        "-m",
        "stride_actor",
        "--actor-id",
        "3",
        "--seed",
        "1",
        "--env",
        "Pendulum-v1",
        "--policy",
        "learned",
        "--learner",
        &learner,
        "--no-publish",
        "--episodes",
        "1",
    ];
    let mut actor = ChildGuard::spawn_program("python actor", &python(), &args, &dir.path().join("actor.log"))?;
    // Until it has logged its wait, SIGTERM would only test interpreter start-up.
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while !actor.log().contains("waiting for the learner's first policy version") {
        ensure!(std::time::Instant::now() < deadline, "never waited for the learner:\n{}", actor.log());
        std::thread::sleep(Duration::from_millis(50));
    }
    let status = actor.terminate(Duration::from_secs(20))?;
    ensure!(status.success(), "{}", actor.log());
    ensure!(actor.log().contains("\"interrupted\": true"), "{}", actor.log());
    Ok(())
}

/// `kill -9` of a `stride actor` that runs a Python actor leaves it no chance to
/// forward a signal: the Python actor notices its parent is gone and stops by
/// itself instead of running on as an orphan.
#[test]
fn a_python_actor_stops_when_its_stride_actor_is_killed() -> anyhow::Result<()> {
    // The venv and the extension first (minutes on a fresh clone), outside the test's deadlines.
    python();
    let dir = tempfile::tempdir()?;
    let config = dir.path().join("actor.toml");
    // Real time and no replay needed: an evaluator that would play for minutes.
    std::fs::write(
        &config,
        "actor_id = 4\nseed = 4\nrealtime = true\npublish = false\nepisodes = 100\n\
         env = { episode_seconds = 60.0 }\npython = { gym_id = \"Pendulum-v1\", frame_skip = 1 }\n[policy]\nkind = \"random\"\n",
    )?;
    let mut actor = ChildGuard::spawn(
        "actor",
        &["actor", "--config", config.to_str().context("utf-8")?],
        &dir.path().join("actor.log"),
    )?;
    let parent = actor.pid().context("running")?;
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let child = loop {
        if let Some(&pid) = stride_tests::children_of(parent).first()
            && actor.log().contains("actor starting")
        {
            break pid;
        }
        ensure!(std::time::Instant::now() < deadline, "no Python actor started:\n{}", actor.log());
        std::thread::sleep(Duration::from_millis(50));
    };
    actor.kill9()?;
    // Running: its /proc entry exists and it is not a zombie (exited, not yet reaped by its new parent).
    let alive = |pid: u32| {
        std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .is_ok_and(|stat| stat.rsplit(')').next().and_then(|rest| rest.split_whitespace().next()) != Some("Z"))
    };
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while alive(child) {
        if std::time::Instant::now() > deadline {
            let _ = Command::new("kill").arg("-KILL").arg(child.to_string()).status();
            anyhow::bail!("the orphaned Python actor {child} kept running:\n{}", actor.log());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    ensure!(actor.log().contains("is gone; stopping"), "{}", actor.log());
    Ok(())
}
