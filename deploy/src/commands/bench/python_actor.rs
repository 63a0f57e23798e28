//! A Python actor's publishing cost: control steps per second of Meta-World
//! door-open with its scripted policy, stepping only, then publishing every
//! step to a real replay (in this process, recording to MCAP, so every
//! receipt means durable) over iceoryx2 and over gRPC `Insert`. The loop and
//! the timing are `python -m stride_actor.bench` (best of three alternated
//! rounds per mode); the target is publishing ≤ 10 % of the env's own step time.

use std::fmt::Write as _;
use std::process::Command;

use anyhow::{Context, ensure};
use stride_replay::ReplayConfig;
use stride_replay::config::RecordConfig;

use super::local_replay::LocalReplay;
use super::machine::{CpuTicks, steal_since};

/// The Python actor block of the report.
pub fn report(out: &mut String) -> anyhow::Result<()> {
    let python = stride_actor::python::interpreter()?;
    let prefix = format!("stride/bench-python-{}", std::process::id());
    let record_dir = std::env::temp_dir().join(prefix.replace('/', "-"));
    let config = ReplayConfig {
        service_prefix: prefix.clone(),
        record: Some(RecordConfig { dir: record_dir.clone(), ..RecordConfig::default() }),
        ..ReplayConfig::default()
    };
    let replay = LocalReplay::start(config)?;
    let t = CpuTicks::now();
    let result = Command::new(&python)
        .args(["-m", "stride_actor.bench", "--service-prefix", &prefix, "--replay"])
        .arg(format!("http://{}", replay.addr()))
        .current_dir(stride_actor::python::package_dir())
        .output()
        .context("running python -m stride_actor.bench")?;
    let steal = steal_since(t);
    replay.stop()?;
    let _ = std::fs::remove_dir_all(&record_dir);
    ensure!(result.status.success(), "stride_actor.bench failed: {}", String::from_utf8_lossy(&result.stderr));
    let line = String::from_utf8(result.stdout)?;
    let v: serde_json::Value = serde_json::from_str(line.trim()).context("stride_actor.bench output")?;
    let rate = |mode: &str| v["steps_per_second"][mode].as_f64().unwrap_or(f64::NAN);
    let (step, shm, insert) = (rate("step"), rate("iceoryx2"), rate("insert"));
    // Cost of publishing as a share of one step's own time: 1/shm − 1/step over 1/step.
    let cost = |with: f64| 100.0 * (step / with - 1.0);
    let _ = writeln!(
        out,
        "\n| Python actor, {} frame skip {} (δt {} s), scripted policy | steps/s | publishing cost per step |\n|---|---|---|",
        v["env"].as_str().unwrap_or("?"),
        v["frame_skip"],
        v["dt"]
    );
    let _ = writeln!(out, "| env step + policy only | {step:.0} | — |");
    let _ = writeln!(out, "| publishing over iceoryx2 (receipts) | {shm:.0} | {:.1} % (target ≤ 10 %) |", cost(shm));
    let _ = writeln!(out, "| publishing over gRPC Insert (durable replies) | {insert:.0} | {:.1} % |", cost(insert));
    let _ = writeln!(out, "steal during the Python actor benchmark: {steal}");
    Ok(())
}
